"""The training loop around the jitted core: chunks, greedy evaluations, metrics, checkpoints.

One loop (:func:`train`) serves a single run (the ``train`` command) and R independent runs
stacked along a leading axis and trained as one ``vmap``-ped program (the ``reproduce``
command). It runs chunks of decisions (:mod:`wheelleg_mjx.rollout`) until the run has
completed its trials. Every run writes the same outputs into its folder: ``config.json``,
``metrics.jsonl`` (a row per training chunk and per greedy evaluation), orbax
``checkpoints/`` (the learner and the robots, so that a resumed run goes on bit for bit) and
``policy.npz``, the greedy policy of the last checkpoint (written with each checkpoint, so
that a run stopped during its final greedy evaluation keeps its learned policy). Progress
reaches the caller through callbacks: ``log`` for lines of text, ``progress_fn`` after every
training chunk and ``eval_fn`` after every greedy evaluation (as Brax's ``progress_fn``); the
decision-by-decision lines inside a long chunk come from a :class:`DecisionPrinter` set on the
trainer's hook for the length of the run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wheelleg_mjx import env as E
from wheelleg_mjx.interrupt import Interrupted, stop_requests
from wheelleg_mjx.policy import POLICY_FILENAME, save_policy
from wheelleg_mjx.rollout import (
    SEQUENTIAL_UNSPLIT,
    ChunkMetrics,
    Robots,
    TrainConfig,
    TrainState,
    compiled_chunk,
    greedy_evaluation,
    init_train_state,
    make_trainer,
    mesh_shape,
    place,
    stack,
    waiting_robots,
)

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
CHECKPOINT_DIR = "checkpoints"
RUNS_DIR = "runs"  # a stacked training's per-run folders, under its output folder

# progress_fn(ts, rows, seconds): after each training chunk; rows has one metrics row per run
# (None for a stacked run that had already completed its trials and so did not train).
ProgressFn = Callable[[TrainState, list[dict[str, Any] | None], float], None]
# eval_fn(ts, metrics, final, seconds): after each greedy evaluation, with its metrics.
EvalFn = Callable[[TrainState, ChunkMetrics, bool, float], None]


class UsageError(Exception):
    """Bad input: reported as one line, exit code 2."""


def check_devices(
    devices: int | None, num_envs: int, runs: int | None = None, sequential: bool = False
) -> int:
    """The local devices a training is split over, ``devices`` or (None) all of them; a
    UsageError naming the numbers where they are not there or the robots (of each of the
    ``runs``) cannot be split evenly over them (:func:`wheelleg_mjx.rollout.mesh_shape`), or
    where the ``sequential`` batch rule would have its robots split."""
    local = jax.local_device_count()
    n = local if devices is None else devices
    if n < 1:
        raise UsageError(f"--devices must be a positive integer, got {n}")
    if n > local:
        raise UsageError(f"--devices {n}: this machine has {local} local device(s)")
    try:
        shape = mesh_shape(n, num_envs, runs)
    except ValueError:
        if runs is None:
            raise UsageError(
                f"--num-envs {num_envs} cannot be split evenly over {n} devices: give a "
                f"multiple of {n}, or --devices"
            ) from None
        across_runs = math.gcd(runs, n)
        raise UsageError(
            f"--num-envs {num_envs} of {runs} runs cannot be split evenly over {n} devices "
            f"(the runs go over {across_runs} of them, each run's robots over "
            f"{n // across_runs}): give a multiple of {n // across_runs}, or --devices"
        ) from None
    if sequential and shape is not None and shape[1] > 1:
        raise UsageError(f"{SEQUENTIAL_UNSPLIT} (--devices {n})")
    return n


@dataclasses.dataclass(frozen=True)
class Run:
    """One independent training run of a stacked training."""

    temperature: float
    seed: int

    def config(self, base: TrainConfig) -> TrainConfig:
        """``base`` with this run's temperature and seed."""
        learner = dataclasses.replace(base.env.learner, temperature=self.temperature)
        env = dataclasses.replace(base.env, learner=learner)
        return dataclasses.replace(base, seed=self.seed, env=env)

    def folder(self, index: int) -> str:
        """The run's folder name under :data:`RUNS_DIR`."""
        return f"{index:02d}-t{self.temperature:g}-seed{self.seed}"


class DecisionPrinter:
    """Prints progress inside a long chunk (called from the jitted chunk after every decision).

    A line is printed for a chunk's first and last decision and otherwise at most every
    ``interval`` seconds of wall time, so that a slow CPU chunk shows life within seconds and a
    fast GPU chunk does not flood the log. Under a ``vmap`` over ``group`` independent runs the
    callback runs once per run and decision; the calls of one decision are summed into one line.
    """

    def __init__(self, interval: float = 10.0, group: int = 1) -> None:
        self.group = group
        self.interval = interval
        self._k, self._calls, self._running, self._trials = -1, 0, 0, 0
        self._last = -math.inf  # wall time of the last line

    def __call__(self, k, n, running, trials_done) -> None:
        if int(k) != self._k:
            self._k, self._calls, self._running, self._trials = int(k), 0, 0, 0
        self._calls += 1
        self._running += int(running)
        self._trials += int(trials_done)
        if self._calls < self.group:
            return
        now = time.perf_counter()
        if int(k) in (1, int(n)) or now - self._last >= self.interval:
            self._last = now
            print(
                f"  ... decision {int(k)}/{int(n)} of the chunk, "
                f"{self._running} robots running, {self._trials} trials completed",
                file=sys.stderr,
                flush=True,
            )


# ----------------------------------------------------------------------------- checkpoints


def checkpointer(out: pathlib.Path, max_to_keep: int | None = 2):
    """The orbax manager of ``out``'s checkpoint folder (the last ``max_to_keep`` kept; None:
    all)."""
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager((pathlib.Path(out) / CHECKPOINT_DIR).resolve(), options=options)


def save_checkpoint(mngr, ts: TrainState, robots: Robots | None = None, step: int | None = None):
    """Save ``ts`` and the ``robots`` as checkpoint ``step`` (default: its chunk; give it for
    stacked states). The robots' pytree is saved as the list of its non-empty leaves (orbax
    saves no empty array; MJX's data has some)."""
    import orbax.checkpoint as ocp

    step = int(ts.chunk) if step is None else step
    tree = ts._asdict()
    if robots is not None:
        tree["robots"] = [x for x in jax.tree.leaves(robots) if x.size]
    mngr.save(step, args=ocp.args.StandardSave(tree))
    mngr.wait_until_finished()


def restore_checkpoint(
    out: pathlib.Path, template: TrainState, robots: Robots | None = None
) -> tuple[TrainState, Robots | None]:
    """The last checkpoint in ``out``, shaped as ``template`` and ``robots``; UsageError if
    there is none or it cannot be read. Without ``robots`` (a serial run's checkpoints, which
    hold none) only the learner's state is read, and None is returned for the robots."""
    import orbax.checkpoint as ocp

    if not (out / CHECKPOINT_DIR).is_dir():
        raise UsageError(f"--resume {out}: no checkpoint folder {out / CHECKPOINT_DIR}")
    try:
        mngr = checkpointer(out)
        step = mngr.latest_step()
        if step is None:
            raise UsageError(f"--resume {out}: no checkpoint in {out / CHECKPOINT_DIR}")
        tree = template._asdict()
        if robots is not None:
            tree["robots"] = [x for x in jax.tree.leaves(robots) if x.size]
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)
        restored = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    except UsageError:
        raise
    except Exception as e:  # orbax raises many kinds on a damaged folder
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UsageError(f"--resume {out}: cannot read the checkpoint ({first[:160]})") from None
    saved = iter(restored.pop("robots", []))
    ts = TrainState(**restored)
    if not bool(jnp.all(jnp.isfinite(ts.weights))):
        raise UsageError(f"--resume {out}: the checkpoint's weights are not finite")
    if robots is None:
        return ts, None
    leaves = [next(saved) if x.size else x for x in jax.tree.leaves(robots)]
    return ts, jax.tree.unflatten(jax.tree.structure(robots), leaves)


# ----------------------------------------------------------------------------- metrics


def regular_share(free_action_counts: Any) -> float | None:
    """Share of action 1 (code id 0) among the decisions taken away from the obstacles.

    The paper gives the regular mode priority wherever nothing blocks the robot (III-A).
    None when no such decision was taken.
    """
    c = np.asarray(free_action_counts)
    return float(c[0]) / float(c.sum()) if c.sum() > 0 else None


def metrics_row(kind: str, ts: TrainState, m: ChunkMetrics, seconds: float, config: TrainConfig):
    """One line of ``metrics.jsonl``: a chunk of one run (``kind`` "train" or "eval").

    ``trials`` are the trials completed in the chunk; the rates and means are over them (None
    when none ended). ``physics_steps`` counts every robot's steps, ``running_steps`` those of
    robots whose trial was running (the useful ones: in the rounds schedule, parked robots
    step too)."""
    m = jax.tree.map(np.asarray, m)
    trials = int(m.trials)
    updates = max(int(m.updates), 1)
    steps = config.physics_steps(m.decisions)
    running = int(m.running) * config.env.physics_steps_per_decision

    def per_second(n: int) -> float | None:
        return n / seconds if seconds > 0 else None

    return {
        "kind": kind,
        "chunk": int(ts.chunk),
        "trials_done": int(ts.trials_done),
        "trials": trials,
        "successes": int(m.outcomes[E.SUCCESS]),
        "success_rate": float(m.outcomes[E.SUCCESS]) / trials if trials else None,
        "outcomes": {n: int(c) for n, c in zip(E.OUTCOME_NAMES[1:], m.outcomes[1:], strict=True)},
        "mean_reward": float(m.reward_sum) / updates,
        "updates": int(m.updates),
        "alpha": float(m.alpha),
        "action_usage": [int(c) for c in m.action_counts],
        "action_usage_away_from_obstacles": [int(c) for c in m.free_action_counts],
        "regular_share_away_from_obstacles": regular_share(m.free_action_counts),
        "mean_action_run": int(m.updates) / max(int(m.switches), 1),
        "mean_progress_m": float(m.progress_sum) / trials if trials else None,
        "decisions": int(m.decisions),
        "seconds": seconds,
        "physics_steps": steps,
        "steps_per_s": per_second(steps),
        "running_steps": running,
        "running_steps_per_s": per_second(running),
        "blowups": int(m.outcomes[E.BLOWUP]),
    }


def mean_sd(xs: Sequence[float]) -> str:
    """``"m% ± s%"`` of rates over runs."""
    a = np.asarray(xs, float)
    return f"{a.mean():.1%} ± {a.std():.1%}"


def _append(folder: pathlib.Path, row: dict[str, Any]) -> None:
    with open(folder / METRICS_FILE, "a") as f:
        f.write(json.dumps(row) + "\n")


# ----------------------------------------------------------------------------- the loop


def train(
    config: TrainConfig,
    out: pathlib.Path,
    resume: bool = False,
    log: Callable[[str], None] = print,
    progress_fn: ProgressFn | None = None,
    eval_fn: EvalFn | None = None,
    runs: Sequence[Run] | None = None,
    devices: int | None = None,
) -> TrainState:
    """Run (or resume) training of ``config`` into ``out``; returns the final state.

    Chunk after chunk until ``config.trials`` trials have been completed: the chunk in which
    the count reaches it is the last (trials still running then are not counted).

    With ``runs``, trains those independent runs at once (one ``vmap``-ped program; each
    run's temperature and seed replace ``config``'s): each writes the outputs of a single run
    into ``out/runs/<Run.folder>``, ``out`` holds the stacked checkpoints, from which
    ``resume`` continues, and the state returned is stacked along a leading run axis. A run
    that has completed its trials keeps its state while the others go on, so that each is
    the run ``train`` would make alone.

    The robots (and the runs) are split over ``devices`` local devices (None: all of them;
    :func:`check_devices`); up to float rounding, the run does not depend on how many.
    """
    out = pathlib.Path(out)
    runs = None if runs is None else list(runs)
    sequential = config.env.learner.batch_update == "sequential"
    devices = check_devices(
        devices, config.num_envs, None if runs is None else len(runs), sequential
    )
    trainer = make_trainer(config, devices)
    stacked = runs is not None
    mode = jnp.int32(config.mode)
    if stacked:
        n = len(runs)
        ts = stack([init_train_state(trainer, r.seed) for r in runs])
        robots = stack([waiting_robots(trainer)] * n)
        run_configs = [r.config(config) for r in runs]
        folders = [out / RUNS_DIR / r.folder(i) for i, r in enumerate(runs)]
        temperature = jnp.asarray([r.temperature for r in runs], jnp.float32)

        def one(tree: Any, i: int) -> Any:
            return jax.tree.map(lambda x: x[i], tree)
    else:
        n = 1
        ts = init_train_state(trainer, config.seed)
        robots = waiting_robots(trainer)
        run_configs, folders = [config], [out]
        temperature = jnp.float32(config.env.learner.temperature)

        def one(tree: Any, i: int) -> Any:
            return tree

    def chunks_done(ts: TrainState) -> int:
        return int(np.max(ts.chunk))

    def trials_done(ts: TrainState) -> np.ndarray:
        return np.asarray(ts.trials_done).reshape(-1)  # [R]

    if resume:
        ts, robots = restore_checkpoint(out, ts, robots)
        if stacked:
            log(f"resumed {n} runs at chunk {chunks_done(ts)}")
        else:
            log(f"resumed from chunk {int(ts.chunk)} ({int(ts.trials_done)} trials)")
    for folder, c in zip(folders, run_configs, strict=True):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / CONFIG_FILE).write_text(json.dumps(c.to_json(), indent=2))
    managers = [checkpointer(folder) for folder in folders]
    stacked_manager = checkpointer(out) if stacked else None
    device = jax.devices()[0].platform
    if devices > 1:
        device = f"{devices} {device} devices"

    lp = config.env.learner

    def save_checkpoints(ts: TrainState, robots: Robots) -> None:
        step = chunks_done(ts)
        if stacked_manager is not None:
            save_checkpoint(stacked_manager, ts, robots, step=step)
        for i, (folder, mngr) in enumerate(zip(folders, managers, strict=True)):
            save_checkpoint(mngr, one(ts, i), one(robots, i), step=step)
            save_policy(
                folder / POLICY_FILENAME,
                np.asarray(one(ts, i).weights),
                np.asarray(trainer.grid.centres),
                np.asarray(trainer.grid.widths),
                lp.force_scale,
                lp.nu,
            )

    def evaluate(ts: TrainState, final: bool) -> None:
        t = time.perf_counter()
        m = greedy_evaluation(trainer, ts, n if stacked else None)
        jax.block_until_ready(m)
        dt = time.perf_counter() - t
        for i, folder in enumerate(folders):
            row = metrics_row("eval", one(ts, i), one(m, i), dt, config)
            _append(folder, row)
        if not stacked:
            log(
                f"  greedy evaluation: success {row['success_rate']:.1%}, "
                f"reward {row['mean_reward']:.4f}, progress {row['mean_progress_m']:.2f} m"
            )
        if eval_fn is not None:
            eval_fn(ts, m, final, dt)

    with trainer.on_decision.calling(DecisionPrinter(group=n)):
        t0 = time.perf_counter()
        compiled = compiled_chunk(trainer, n if stacked else None)
        what = f"{n} runs × {config.num_envs} robots" if stacked else f"{config.num_envs} robots"
        log(
            f"compiled the chunk of {config.chunk_decisions} decisions in "
            f"{time.perf_counter() - t0:.1f} s ({what} on {device}, {config.schedule} schedule)"
        )
        ts, robots = place(compiled, ts, robots)  # a restored checkpoint's too
        with stop_requests() as stopping:  # Ctrl-C: stop at the next checkpoint
            while np.any(trials_done(ts) < config.trials):
                training = trials_done(ts) < config.trials  # [R]: the runs still training
                t = time.perf_counter()
                new_ts, new_robots, m, _ = compiled(ts, robots, temperature, True, mode)
                if stacked and not training.all():  # the runs that are done keep their state
                    pick = functools.partial(_pick, jnp.asarray(training))
                    new_ts = jax.tree.map(pick, new_ts, ts)
                    new_robots = jax.tree.map(pick, new_robots, robots)
                ts, robots = new_ts, new_robots
                jax.block_until_ready(ts.weights)
                dt = time.perf_counter() - t
                rows = [
                    metrics_row("train", one(ts, i), one(m, i), dt, config) if training[i] else None
                    for i in range(n)
                ]
                for folder, row in zip(folders, rows, strict=True):
                    if row is not None:
                        _append(folder, row)
                if progress_fn is not None:
                    progress_fn(ts, rows, dt)
                done = chunks_done(ts)
                if stacked:
                    live = [r for r in rows if r is not None]
                    steps = sum(r["physics_steps"] for r in live)
                    rates = [r["success_rate"] or 0.0 for r in live]
                    lo, hi = int(trials_done(ts).min()), int(trials_done(ts).max())
                    log(
                        f"[chunk {done}] {len(live)} of {n} runs training, trials "
                        f"{lo}-{hi}/{config.trials} | training success {mean_sd(rates)} | "
                        f"{steps / dt:.3g} steps/s"
                    )
                else:
                    row = rows[0]
                    rate = "-" if row["success_rate"] is None else f"{row['success_rate']:.1%}"
                    log(
                        f"[chunk {done}] trials {int(ts.trials_done)}/{config.trials} "
                        f"(+{row['trials']}) | success {rate} | reward {row['mean_reward']:.4f} | "
                        f"α {row['alpha']:.4f} | {row['steps_per_s']:.3g} steps/s | "
                        f"blow-ups {row['blowups']}"
                    )
                if not bool(jnp.all(jnp.isfinite(ts.weights))):
                    raise RuntimeError("the weights stopped being finite; this is a bug")
                finished = not np.any(trials_done(ts) < config.trials)
                if done % config.checkpoint_every == 0 or finished or stopping():
                    save_checkpoints(ts, robots)
                if stopping() and not finished:
                    raise Interrupted(
                        f"stopped by Ctrl-C after chunk {done} "
                        f"({int(trials_done(ts).min())} trials), its checkpoint written in {out}"
                    )
                if config.eval_every and done % config.eval_every == 0 and not finished:
                    evaluate(ts, final=False)
        evaluate(ts, final=True)

    if not stacked:
        log(
            f"done: {int(ts.trials_done)} trials in {time.perf_counter() - t0:.1f} s; "
            f"outputs in {out}"
        )
    return ts


def _pick(keep: jax.Array, new: jax.Array, old: jax.Array) -> jax.Array:
    """Per run, ``new`` where ``keep`` ``[R]`` else ``old``."""
    return jnp.where(keep.reshape(keep.shape + (1,) * (new.ndim - 1)), new, old)
