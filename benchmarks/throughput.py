"""Throughput of the parallel MJX trainer against serial C-MuJoCo training, in one run.

Measures, on whatever machine runs it:

1. serial training, the paper's setting: one robot, trials one after another, C MuJoCo
   (``mujoco.mj_step``) on one core with the package's controller and learner
   (:class:`wheelleg_mjx.serial.SerialTrainer`, each decision one compiled program of control
   and physics: the baseline every "× serial" is against); the same trainer calling the
   jitted control step from Python every millisecond (its earlier, slower form); and bare
   ``mj_step`` as the serial ceiling (the "of ceiling" column of the serial rows);
2. the MJX trainer with one environment;
3. the MJX trainer at larger batches (``--sizes``), until memory runs out; with ``--devices``
   at each batch size split over each of those numbers of local devices (GPUs) too, each
   row's ``scaling_efficiency`` its steps/s ÷ (N × the one-device row's steps/s at the same
   batch) and ``weak_scaling_efficiency`` the same against one device at batch ÷ N;
4. the ceiling: bare ``mjx.step`` rollouts of the same model at the same batch sizes, two
   ways: robots at rest (zero commands, as in every earlier measurement), and robots replaying
   commands recorded from the controller under the trainer's own policy ("replay": the
   trainer's kind of motion, which costs the batched constraint solver more iterations than
   standing still);
5. the two schedules of the trainer on the same real training-track trials (``--compare-*``:
   a few robots, trials of a short time limit, so that some end before it): flowing trials
   (an ended robot starts its next trial at the next decision) against rounds (ended robots
   wait for the last one), from the same seed, counting only the steps of running robots.

For each: compile time (apart), physics steps/s, decisions/s, trials/s and projected wall time
for 500 trials of the full trial length, peak device memory, speed-up over (1) and the
trainer's fraction of both ceilings. Prints a table, writes JSON and a log-log plot.

    python benchmarks/throughput.py                 # full sweep (for a GPU)
    python benchmarks/throughput.py --quick         # CPU run: one size, five XLA programs
    python benchmarks/throughput.py --sizes 16384,131072 --devices 1,2,4,8 --serial-trials 0 \
        --no-ceiling --compare-envs 0               # scaling over 1, 2, 4 and 8 GPUs
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import sys
import time
from collections.abc import Callable, Sequence

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wheelleg_mjx import configure_jax, nrbf, rollout  # noqa: E402
from wheelleg_mjx import env as E  # noqa: E402
from wheelleg_mjx._mjx import mjx  # noqa: E402
from wheelleg_mjx.cli import (  # noqa: E402
    Parser,
    add_set_flag,
    apply_overrides,
    parse_sizes,
    run_record,
)
from wheelleg_mjx.serial import SerialRobot, SerialTrainer  # noqa: E402

PAPER_TRIALS = 500
DEFAULT_SIZES = (1, 16, 64, 256, 1024, 4096, 16384)


def _peak_memory() -> int | None:
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def _is_oom(e: Exception) -> bool:
    text = str(e)
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def _row(name: str, b: int, compile_s: float, run_s: float, steps: int) -> dict:
    """One measurement: compile and run time, steps and device memory."""
    return {
        "name": name,
        "num_envs": b,
        "compile_s": compile_s,
        "run_s": run_s,
        "physics_steps": steps,
        "steps_per_s": steps / run_s,
        "peak_bytes": _peak_memory(),
    }


def bench_serial(config: E.EnvConfig, trials: int) -> list[dict]:
    """(1) the serial C-MuJoCo trainer, its per-step baseline and bare mj_step, on the CPU.

    Three rows: the trainer as it runs (each decision one compiled program of control and
    physics, :meth:`wheelleg_mjx.serial.SerialRobot.run_fused`), the same trainer calling the
    jitted control step from Python every millisecond (``fused=False``, the serial baseline
    before), and bare ``mj_step`` of the same model (no controller, no learner). Run under
    ``taskset -c 0`` for one core. The small jitted functions run on the CPU backend even where
    a GPU is present: a GPU round trip every millisecond would only slow the serial program.
    """
    with jax.default_device(jax.devices("cpu")[0]):
        rows = [
            _bench_serial(config, trials, fused=True),
            _bench_serial(config, trials, fused=False),
            _bench_bare_mj_step(config),
        ]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    for r in rows:
        r["cpu_cores"] = cores
        r["fraction_of_bare_mj_step"] = r["steps_per_s"] / rows[2]["steps_per_s"]
    return rows


def _bench_serial(config: E.EnvConfig, trials: int, fused: bool) -> dict:
    t0 = time.perf_counter()
    trainer = SerialTrainer(config, seed=0)
    trainer.robot = SerialRobot(trainer.env.mj_model, config, fused=fused)
    trainer.trial(config.learner.temperature)  # compiles the jitted pieces, yaw draw included
    compile_s = time.perf_counter() - t0
    steps0 = trainer.physics_steps
    t = time.perf_counter()
    for _ in range(trials):
        trainer.trial(config.learner.temperature)
    run_s = time.perf_counter() - t
    steps = trainer.physics_steps - steps0
    name = "serial C MuJoCo trainer" if fused else "serial, per-step jit"
    return _row(name, 1, compile_s, run_s, steps) | {"peak_bytes": None}


def _bench_bare_mj_step(config: E.EnvConfig, n: int = 20000) -> dict:
    """Bare ``mj_step`` of the training model from the home pose, commands zero."""
    m = E.make_env(config).mj_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    t = time.perf_counter()
    mujoco.mj_step(m, d, nstep=n)
    return _row("bare mj_step", 1, 0.0, time.perf_counter() - t, n) | {"peak_bytes": None}


def _action_shares(counts) -> list[float]:
    counts = np.asarray(counts, float)
    return (counts / max(counts.sum(), 1.0)).round(4).tolist()


def trainer_name(devices: int) -> str:
    """The row name of the MJX trainer split over ``devices`` local devices."""
    return "MJX trainer" if devices == 1 else f"MJX trainer, {devices} devices"


def bench_trainer(config: E.EnvConfig, b: int, devices: int = 1) -> tuple[dict, jax.Array]:
    """(2)/(3) one jitted chunk of the MJX trainer at batch ``b`` (flowing trials, a chunk as
    long as one full trial), after a warm-up chunk; the robots split over ``devices`` local
    devices (:func:`wheelleg_mjx.rollout.mesh_shape`).

    Returns the row and the weights the timed chunk started from (the warm-up chunk has
    learned), which the replay ceiling drives its robots with. The row's ``action_shares`` are
    the physical actions taken in the timed chunk's learning decisions: on flat ground the
    warm-up chunk has already taught the learner that advancing pays best.
    """
    cfg = rollout.TrainConfig(
        env=config, num_envs=b, trials=b, chunk_decisions=config.decisions_per_trial
    )
    trainer = rollout.make_trainer(cfg, devices)
    ts = rollout.init_train_state(trainer, 0)
    robots = rollout.waiting_robots(trainer)
    t = time.perf_counter()
    compiled = rollout.compiled_chunk(trainer)
    compile_s = time.perf_counter() - t
    temperature = jnp.float32(config.learner.temperature)
    flow = jnp.int32(rollout.FLOW)
    ts, robots, m, _ = compiled(ts, robots, temperature, True, flow)  # warm-up chunk
    jax.block_until_ready(ts.weights)
    weights = ts.weights
    t = time.perf_counter()
    ts, robots, m, _ = compiled(ts, robots, temperature, True, flow)
    jax.block_until_ready(ts.weights)
    run_s = time.perf_counter() - t
    steps = cfg.physics_steps(np.asarray(m.decisions))
    row = _row(trainer_name(devices), b, compile_s, run_s, steps)
    row["devices"] = devices
    row["blowups"] = int(np.asarray(m.outcomes)[E.BLOWUP])
    row["action_shares"] = _action_shares(np.asarray(m.action_counts))
    return row, weights


def bench_schedules(config: E.EnvConfig, b: int, chunks: int) -> list[dict]:
    """(5) flowing trials against rounds: the same program, seed and trials, ``chunks`` chunks
    (each one full trial long) of each schedule, after one untimed chunk.

    A row's ``steps_per_s`` counts only the physics steps of robots whose trial was running
    (``useful_share`` of all the steps the batch ran: in rounds, robots that wait for the last
    one step too); ``completed_trials_per_s`` the trials that ended in the timed chunks;
    ``compile_s`` the time to get the one program of both (about 0 where an earlier row of the
    same shape compiled it).
    """
    cfg = rollout.TrainConfig(
        env=config, num_envs=b, trials=b, chunk_decisions=config.decisions_per_trial
    )
    trainer = rollout.make_trainer(cfg)
    t = time.perf_counter()
    compiled = rollout.compiled_chunk(trainer)
    compile_s = time.perf_counter() - t
    temperature = jnp.float32(config.learner.temperature)
    rows = []
    for schedule in rollout.SCHEDULES:
        mode = jnp.int32(dataclasses.replace(cfg, schedule=schedule).mode)
        ts = rollout.init_train_state(trainer, 0)
        robots = rollout.waiting_robots(trainer)
        ts, robots, _, _ = compiled(ts, robots, temperature, True, mode)  # the first trials
        jax.block_until_ready(ts.weights)
        running = decisions = trials = 0
        t = time.perf_counter()
        for _ in range(chunks):
            ts, robots, m, _ = compiled(ts, robots, temperature, True, mode)
            running += int(m.running)
            decisions += int(m.decisions)
            trials += int(m.trials)
        run_s = time.perf_counter() - t
        useful = running * config.physics_steps_per_decision
        row = _row(f"MJX trainer, {schedule}", b, compile_s, run_s, useful)
        row["useful_share"] = useful / cfg.physics_steps(decisions)
        row["completed_trials"] = trials
        row["completed_trials_per_s"] = trials / run_s
        row["trial_time_s"] = config.learner.max_trial_time
        rows.append(row)  # both schedules: the compile time of their one program
    return rows


def bench_ceiling(config: E.EnvConfig, b: int) -> dict:
    """(4) bare mjx.step rollouts of the same model: no controller, no learner."""
    env = E.make_env(config)
    n = config.physics_steps_per_decision
    reset = jax.jit(jax.vmap(lambda y: E.reset(env, y)))
    data = reset(jnp.linspace(0.0, config.yaw_max, b)).data
    mx = env.mx

    def rollout(d):
        step = jax.vmap(lambda d: mjx.step(mx, d))
        final, _ = jax.lax.scan(
            lambda d, _: (step(d), None), d, None, length=n, unroll=config.unroll
        )
        return final

    t = time.perf_counter()
    compiled = jax.jit(rollout).lower(data).compile()
    compile_s = time.perf_counter() - t
    data = compiled(data)
    jax.block_until_ready(data.qpos)
    reps = max(1, config.decisions_per_trial)
    t = time.perf_counter()
    for _ in range(reps):
        data = compiled(data)
    jax.block_until_ready(data.qpos)
    run_s = time.perf_counter() - t
    steps = b * n * reps
    return _row("bare mjx.step", b, compile_s, run_s, steps)


REPLAY_MAX_BYTES = 4 * 2**30  # recorded commands of the replay ceiling, at most


def record_commands(env: E.Env, b: int, weights: jax.Array, seed: int = 0):
    """Robots driven as in the trainer's timed round, their actuator commands recorded.

    The actions come from :func:`wheelleg_mjx.nrbf.select_actions` (action 0 until the start
    speed, then Boltzmann exploration at the configured temperature) on ``weights`` held fixed:
    the weights the trainer's timed round started from. Returns the robots' starting data,
    step yaws, the commands of every step ``[T, B, nu]``, their data at the end and the
    physical actions of the learning decisions, counted ``[7]``.
    """
    config, lp = env.config, env.config.learner
    grid = nrbf.make_grid(lp.force_scale)
    yaws = jnp.linspace(0.0, config.yaw_max, b)
    states = jax.jit(jax.vmap(lambda y: E.reset(env, y)))(yaws)
    temperature = jnp.float32(lp.temperature)

    def decision(states: E.EnvState, key: jax.Array):
        beta = states.data.qpos[:, env.ix.pivot_q]
        _, action, _, _ = nrbf.select_actions(
            lp, grid, weights, states.carry.fx, beta, states.learning, key, temperature
        )
        counts = jnp.sum(
            states.learning[:, None] & (action[:, None] == jnp.arange(nrbf.N_ACTIONS)), 0
        )
        new_states, _, ctrls = jax.vmap(lambda st, a: E.decide(env, st, a, record=True))(
            states, action
        )
        return new_states, (ctrls, counts)

    keys = jax.random.split(jax.random.PRNGKey(seed), config.decisions_per_trial)
    final, (ctrls, counts) = jax.jit(lambda s, k: jax.lax.scan(decision, s, k))(states, keys)
    ctrls = jnp.swapaxes(ctrls, 1, 2).reshape(-1, b, ctrls.shape[-1])  # [D, B, n, nu] -> [T, B, nu]
    return states.data, yaws, ctrls, final.data, jnp.sum(counts, 0)


def bench_replay_ceiling(config: E.EnvConfig, b: int, weights: jax.Array) -> dict:
    """(4') bare mjx.step replaying recorded commands: the trainer's physics without its code.

    Robots at rest (:func:`bench_ceiling`) converge in fewer solver iterations than robots that
    drive, bend and lift wheels, and a batched solver iterates until its slowest robot has
    converged. This ceiling steps the trainer's kind of motion (the commands of
    :func:`record_commands`, driven by the trainer's own ``weights``, each robot on its own
    yawed step) with no controller and no learner in the timed program, so that the trainer's
    fraction of it is the cost of the controller, the reward and the learner alone. The row
    records how far the replayed robots end from the recorded ones (``replay_max_qpos_diff``:
    float rounding differs between the two programs, and contacts amplify it), how far they
    drove (``replay_final_mean_x``) and the recorded actions' shares (``action_shares``).
    """
    env = E.make_env(config)
    need = b * config.physics_steps_per_trial * env.mj_model.nu * 4
    name = "bare mjx.step, replay"
    if need > REPLAY_MAX_BYTES:
        error = f"skipped: its commands would need {need / 2**30:.1f} GiB (shorten --trial-time)"
        return {"name": name, "num_envs": b, "error": error}
    data0, yaws, ctrls, recorded, counts = record_commands(env, b, weights)

    # Each robot's yawed step, posed once (the trainer poses it once per decision).
    def pose(yaw):
        mx = E.step_model(env, yaw)
        return mx.geom_pos, mx.geom_quat

    geom_pos, geom_quat = jax.jit(jax.vmap(pose))(yaws)

    def replay(data, ctrls):
        def one(pos, quat, d, u):
            return mjx.step(env.mx.replace(geom_pos=pos, geom_quat=quat), d.replace(ctrl=u))

        step = jax.vmap(one)
        final, _ = jax.lax.scan(
            lambda d, u: (step(geom_pos, geom_quat, d, u), None), data, ctrls, unroll=config.unroll
        )
        return final

    t = time.perf_counter()
    compiled = jax.jit(replay).lower(data0, ctrls).compile()
    compile_s = time.perf_counter() - t
    jax.block_until_ready(compiled(data0, ctrls).qpos)  # warm-up
    t = time.perf_counter()
    final = compiled(data0, ctrls)
    jax.block_until_ready(final.qpos)
    run_s = time.perf_counter() - t
    row = _row(name, b, compile_s, run_s, b * ctrls.shape[0])
    # The replay must retrace the recorded motion, or it is not the trainer's workload.
    row["replay_max_qpos_diff"] = float(jnp.max(jnp.abs(final.qpos - recorded.qpos)))
    row["replay_final_mean_x"] = float(jnp.mean(final.qpos[:, 0]))
    row["action_shares"] = _action_shares(counts)
    return row


def derive(rows: list[dict], config: E.EnvConfig) -> None:
    """Add decisions/s, trials/s, projected wall time, speed-up and fraction of the ceiling."""
    full = E.EnvConfig()  # the package's full-length trial, not the benchmark's short one
    steps_per_trial = full.physics_steps_per_trial
    serial = next((r for r in rows if r["name"].startswith("serial")), None)
    ceiling = {r["num_envs"]: r["steps_per_s"] for r in rows if r["name"] == "bare mjx.step"}
    replay = {
        r["num_envs"]: r["steps_per_s"]
        for r in rows
        if r["name"] == "bare mjx.step, replay" and "steps_per_s" in r
    }
    one_device = {r["num_envs"]: r["steps_per_s"] for r in rows if r["name"] == "MJX trainer"}
    for r in rows:
        if "steps_per_s" not in r:
            continue
        sps = r["steps_per_s"]
        r["decisions_per_s"] = sps / config.physics_steps_per_decision
        r["trials_per_s"] = sps / steps_per_trial
        r["projected_500_trials_s"] = PAPER_TRIALS / r["trials_per_s"]
        if serial is not None:
            r["speedup_over_serial"] = sps / serial["steps_per_s"]
        if r["name"] == "MJX trainer" and r["num_envs"] in ceiling:
            r["fraction_of_ceiling"] = sps / ceiling[r["num_envs"]]
        if r["name"] == "MJX trainer" and r["num_envs"] in replay:
            r["fraction_of_replay_ceiling"] = sps / replay[r["num_envs"]]
        n = r.get("devices", 1)
        if n > 1 and r["num_envs"] in one_device:
            r["scaling_efficiency"] = sps / (n * one_device[r["num_envs"]])
        if n > 1 and r["num_envs"] // n in one_device:
            r["weak_scaling_efficiency"] = sps / (n * one_device[r["num_envs"] // n])


def measure(
    config: E.EnvConfig,
    sizes: Sequence[int],
    serial_trials: int,
    ceiling: bool = True,
    on_row: Callable[[list[dict]], None] | None = None,
    compare_envs: int = 0,
    compare_trial_time: float | None = None,
    compare_chunks: int = 2,
    devices: Sequence[int] = (1,),
) -> list[dict]:
    """Every measurement of one run, in order: the serial rows (:func:`bench_serial`, with
    ``serial_trials`` ≥ 1), then at each batch size the MJX trainer and, with ``ceiling``, both
    bare-physics ceilings, until device memory runs out (an ``error`` row says where); the
    trainer once per number of local ``devices``, in order (the ceilings on one device; where
    one number runs out of memory the next is still tried); then,
    with ``compare_envs`` ≥ 1 and memory left, flowing trials against rounds
    (:func:`bench_schedules`: ``compare_envs`` robots, ``compare_chunks`` timed chunks of
    trials limited to ``compare_trial_time`` s, default the package's).

    ``on_row(rows)`` is called after each row, so that a sweep cut short still leaves what it
    measured. Returns the rows of :func:`_row`; :func:`derive` adds the ratios.
    """
    rows: list[dict] = []
    if serial_trials:
        rows.extend(bench_serial(config, serial_trials))
        for r in rows:
            print(
                f"  {r['name']}: {r['steps_per_s']:.3g} steps/s, "
                f"{r['fraction_of_bare_mj_step']:.0%} of bare mj_step",
                flush=True,
            )
        if on_row is not None:
            on_row(rows)
    for b in sizes:
        weights = nrbf.init_weights()  # replaced by the trainer's, once it has run at b
        trainers = [trainer_name(n) for n in devices]
        for name in (*trainers, "bare mjx.step", "bare mjx.step, replay"):
            if name not in trainers and not ceiling:
                continue
            try:
                if name in trainers:
                    row, trained = bench_trainer(config, b, devices[trainers.index(name)])
                    weights = trained if name == trainers[0] else weights
                elif name == "bare mjx.step":
                    row = bench_ceiling(config, b)
                else:
                    row = bench_replay_ceiling(config, b, weights)
                rows.append(row)
                if "error" in row:
                    print(f"  {name} @ {b}: {row['error']}", flush=True)
                    continue
                print(
                    f"  {name} @ {b}: {row['steps_per_s']:.3g} steps/s "
                    f"(compile {row['compile_s']:.0f} s)",
                    flush=True,
                )
            except Exception as e:  # noqa: BLE001 - report where memory stops the sweep
                if not _is_oom(e):
                    raise
                rows.append({"name": name, "num_envs": b, "error": "out of device memory"})
                if name in trainers[:-1]:  # more devices, more memory: they may still fit
                    print(f"  {name} @ {b}: out of device memory", flush=True)
                    continue
                print(f"  {name} @ {b}: out of device memory; stopping the sweep", flush=True)
                return rows
            finally:
                if on_row is not None:
                    on_row(rows)
    if compare_envs:
        trial_time = compare_trial_time or E.EnvConfig().learner.max_trial_time
        lp = dataclasses.replace(config.learner, max_trial_time=trial_time)
        compared = bench_schedules(
            dataclasses.replace(config, learner=lp), compare_envs, compare_chunks
        )
        rows.extend(compared)
        for r in compared:
            print(
                f"  {r['name']} @ {r['num_envs']}, {r['trial_time_s']:g} s trials: "
                f"{r['steps_per_s']:.3g} steps/s of running robots ({r['useful_share']:.0%} "
                f"of the steps), {r['completed_trials']} trials completed",
                flush=True,
            )
        if on_row is not None:
            on_row(rows)
    return rows


def table(rows: list[dict]) -> str:
    head = (
        f"{'what':26s} {'envs':>6s} {'compile s':>9s} {'steps/s':>11s} {'decisions/s':>11s} "
        f"{'500 trials':>10s} {'peak MiB':>8s} {'× serial':>9s} {'of ceiling':>10s} "
        f"{'of replay':>9s}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['name']:26s} {r['num_envs']:6d}  {r['error']}")
            continue
        peak = f"{r['peak_bytes'] / 2**20:8.0f}" if r.get("peak_bytes") else f"{'-':>8s}"
        of = r.get("fraction_of_ceiling", r.get("fraction_of_bare_mj_step"))
        frac = f"{of:10.0%}" if of is not None else f"{'':>10s}"
        if "fraction_of_replay_ceiling" in r:
            frac += f" {r['fraction_of_replay_ceiling']:9.0%}"
        if "scaling_efficiency" in r:
            frac += f"  efficiency {r['scaling_efficiency']:.0%}"
        speedup = f"{r['speedup_over_serial']:8.1f}×" if "speedup_over_serial" in r else " " * 9
        lines.append(
            f"{r['name']:26s} {r['num_envs']:6d} {r['compile_s']:9.1f} {r['steps_per_s']:11.3g} "
            f"{r['decisions_per_s']:11.3g} {r['projected_500_trials_s']:9.0f}s {peak} "
            f"{speedup} {frac}"
        )
    return "\n".join(lines)


def plot(rows: list[dict], path: pathlib.Path, device: str) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(6, 4))
    split = sorted({r["devices"] for r in rows if r.get("devices", 1) > 1})
    for name, marker in (
        ("MJX trainer", "o-"),
        *((trainer_name(n), "o-") for n in split),
        ("bare mjx.step", "s--"),
        ("bare mjx.step, replay", "^:"),
    ):
        pts = sorted(
            (r["num_envs"], r["steps_per_s"])
            for r in rows
            if r["name"] == name and "steps_per_s" in r
        )
        if pts:
            ax.plot(*zip(*pts, strict=True), marker, label=name)
    serial = next((r for r in rows if r["name"].startswith("serial")), None)
    if serial is not None:
        ax.axhline(serial["steps_per_s"], color="gray", ls=":", label="serial C MuJoCo trainer")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("parallel robots")
    ax.set_ylabel("physics steps / s")
    ax.set_title(f"wheelleg_mjx throughput on {device}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return True


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = Parser(prog="benchmarks/throughput.py", description=__doc__.splitlines()[0])
    p.add_argument(
        "--sizes",
        type=str,
        default=None,
        help="comma-separated batch sizes for the MJX trainer and the ceiling "
        f"(default {','.join(map(str, DEFAULT_SIZES))}; 1 with --quick)",
    )
    p.add_argument(
        "--trial-time",
        type=float,
        default=3.0,
        help="simulated seconds of each benchmark trial (default 3: 10 decisions)",
    )
    p.add_argument(
        "--serial-trials", type=int, default=3, help="timed serial trials (0: skip the serial run)"
    )
    p.add_argument(
        "--no-ceiling", action="store_true", help="skip the bare mjx.step runs (both ceilings)"
    )
    p.add_argument(
        "--serial-only",
        action="store_true",
        help="only the serial rows (fused trainer, per-step trainer, bare mj_step): no MJX",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="CPU run: size 1, 0.6 s trials, one serial trial; the schedules compared on "
        "4 robots, 2 chunks of 20 s trials",
    )
    compare = p.add_argument_group("flowing trials against rounds (5)")
    compare.add_argument(
        "--compare-envs",
        type=int,
        default=None,
        help="robots of the comparison (default 256; 4 with --quick; 0: skip it)",
    )
    compare.add_argument(
        "--compare-trial-time",
        type=float,
        default=None,
        help="time limit of the comparison's trials, s (default 60, the package's; 20 with "
        "--quick, long enough for some trials to end before it)",
    )
    compare.add_argument(
        "--compare-chunks",
        type=int,
        default=2,
        help="timed chunks of each schedule, each one trial long (default 2)",
    )
    p.add_argument(
        "--devices",
        type=str,
        default="1",
        metavar="N1,N2,...",
        help="comma-separated numbers of local devices (GPUs) to split the MJX trainer's "
        "robots over, each row's steps/s set against one device's (default 1; each must "
        "divide every size)",
    )
    tuning = p.add_argument_group("tuning knobs (defaults are the package's)")
    tuning.add_argument("--iterations", type=int, default=None, help="constraint solver iterations")
    tuning.add_argument("--ls-iterations", type=int, default=None, help="line-search iterations")
    tuning.add_argument(
        "--tolerance",
        type=float,
        default=None,
        help="constraint solver tolerance (package: 1e-6, MuJoCo: 1e-8)",
    )
    add_set_flag(tuning)
    tuning.add_argument("--unroll", type=int, default=1, help="physics steps per scan iteration")
    tuning.add_argument(
        "--matmul-precision",
        choices=("highest", "default"),
        default="highest",
        help="JAX matmul precision (default: highest, as the package sets it)",
    )
    p.add_argument(
        "--out",
        type=pathlib.Path,
        default=pathlib.Path("benchmark.json"),
        help="JSON output (the plot goes next to it as .png)",
    )
    args = p.parse_args(argv)
    if args.sizes is None:
        args.sizes = "1" if args.quick else ",".join(map(str, DEFAULT_SIZES))
    try:
        sizes = parse_sizes(args.sizes)
    except ValueError as e:
        p.error(str(e))
    try:
        devices = parse_sizes(args.devices)
    except ValueError as e:
        p.error(str(e).replace("--sizes", "--devices"))
    local = jax.local_device_count()
    for n in devices:
        if n > local:
            p.error(f"--devices {n}: this machine has {local} local device(s)")
        for b in sizes:
            if b % n:
                p.error(f"--sizes {b} cannot be split evenly over {n} devices (--devices {n})")
    if args.quick:
        args.trial_time, args.serial_trials = 0.6, 1
    if args.compare_envs is None:
        args.compare_envs = 4 if args.quick else 256
    if args.compare_trial_time is None:
        args.compare_trial_time = 20.0 if args.quick else E.EnvConfig().learner.max_trial_time
    if args.compare_envs < 0 or args.compare_chunks <= 0:
        p.error("--compare-envs must be >= 0 and --compare-chunks positive")
    if not 0.3 <= args.compare_trial_time <= 600:
        p.error("--compare-trial-time must be in [0.3, 600] s")
    if not 0.3 <= args.trial_time <= 60 or args.serial_trials < 0:
        p.error("--trial-time must be in [0.3, 60] s and --serial-trials ≥ 0")
    if args.serial_only and not args.serial_trials:
        p.error("--serial-only needs --serial-trials ≥ 1")
    for flag in ("iterations", "ls_iterations"):
        if getattr(args, flag) is not None and getattr(args, flag) <= 0:
            p.error(f"--{flag.replace('_', '-')} must be a positive integer")
    if args.unroll <= 0:
        p.error("--unroll must be a positive integer")
    if args.tolerance is not None and not (math.isfinite(args.tolerance) and args.tolerance > 0):
        p.error(f"--tolerance must be a positive number, got {args.tolerance}")
    if args.out.exists() and args.out.is_dir():
        p.error(f"--out {args.out} is a folder; give a .json file path")

    # The solver flags are shorthands for --set assignments, applied after them.
    shorthands = [
        f"robot.{name}={value!r}"
        for name, value in (
            ("solver_iterations", args.iterations),
            ("ls_iterations", args.ls_iterations),
            ("solver_tolerance", args.tolerance),
        )
        if value is not None
    ]
    try:
        base = apply_overrides(E.EnvConfig(), args.set + shorthands)
    except ValueError as e:
        p.error(str(e))
    jax.config.update("jax_default_matmul_precision", args.matmul_precision)
    config = dataclasses.replace(
        base,
        learner=dataclasses.replace(  # no greedy trial here; equal, the programs are shared
            base.learner, max_trial_time=args.trial_time, eval_trial_time=args.trial_time
        ),
        unroll=args.unroll,
    )
    device = jax.devices()[0].device_kind
    print(
        f"device: {device} ({jax.devices()[0].platform}); trial {args.trial_time} s = "
        f"{config.decisions_per_trial} decisions of {config.physics_steps_per_decision} steps",
        flush=True,
    )

    def save(rows: list[dict]) -> None:
        """Write what has been measured so far: a sweep cut short still leaves its rows."""
        derive(rows, config)
        result = {
            **run_record(),
            "trial_time_s": args.trial_time,
            "knobs": {
                "solver_iterations": config.robot.solver_iterations,
                "ls_iterations": config.robot.ls_iterations,
                "solver_tolerance": config.robot.solver_tolerance,
                "set": args.set,
                "unroll": config.unroll,
                "matmul_precision": args.matmul_precision,
                "xla_flags": os.environ.get("XLA_FLAGS", ""),
            },
            "devices": devices,
            "compare": {
                "num_envs": args.compare_envs,
                "trial_time_s": args.compare_trial_time,
                "chunks": args.compare_chunks,
            },
            "rows": rows,
        }
        args.out.write_text(json.dumps(result, indent=2))

    rows = measure(
        config,
        [] if args.serial_only else sizes,
        args.serial_trials,
        ceiling=not args.no_ceiling,
        on_row=save,
        compare_envs=0 if args.serial_only else args.compare_envs,
        compare_trial_time=args.compare_trial_time,
        compare_chunks=args.compare_chunks,
        devices=devices,
    )
    print(table(rows))
    png = args.out.with_suffix(".png")
    print(f"wrote {args.out}" + (f" and {png}" if plot(rows, png, device) else " (no matplotlib)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
