"""Time to a learned policy: wall time from a cold start until the greedy policy crosses.

For each batch size (``--sizes``) and seed, on whatever machine runs it:

1. build and compile the training chunk and the greedy evaluation's (compile time counted:
   a user waits for it);
2. train chunk after chunk (flowing trials, a chunk as long as one full trial); after each,
   run the greedy policy (t = 0, no learning) at ``--eval-yaws`` evenly spaced step yaws in
   [0, yaw_max] of the training track;
3. stop when the greedy success reaches ``--target`` (default 0.9) or after ``--max-trials``.

The figure is the wall time to the first evaluation that meets the target, compile and the
evaluations included, as median and range over seeds. Seeds after the first reuse the
compiled programs; their time adds the measured compile time, so every seed counts as a cold
start.

The serial trainer of the paper's setting (one robot, C MuJoCo, one core) is measured in the
same run on this machine's CPU: ``--serial-trials`` timed trials give its seconds per trial,
and its time to a policy is projected as that times the trials the parallel runs needed
(median), plus the same greedy evaluation run serially. It is a projection, labelled as one:
the serial trainer is not run to the target here.

    python benchmarks/time_to_policy.py --sizes 256,1024,4096 --seeds 4     # a GPU
    python benchmarks/time_to_policy.py --quick                             # CPU smoke run
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import platform
import statistics
import sys
import time

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from wheelleg_mjx import configure_jax  # noqa: E402
from wheelleg_mjx import env as E  # noqa: E402
from wheelleg_mjx import rollout as R  # noqa: E402
from wheelleg_mjx.cli import (  # noqa: E402
    Parser,
    add_set_flag,
    apply_overrides,
    parse_sizes,
    run_record,
)
from wheelleg_mjx.serial import SerialTrainer  # noqa: E402

PAPER_MINUTES = 50  # "500 trials ... approximately 50 minutes of computation using a single core"


@dataclasses.dataclass
class Programs:
    """The compiled training chunk at one batch size and the greedy evaluation's trainer."""

    train: R.Trainer
    train_chunk: object
    evaluator: R.Trainer
    compile_s: float


def compile_programs(env: E.EnvConfig, num_envs: int, eval_yaws: int, trials: int) -> Programs:
    """Both programs, compiled; one serves both when the sizes agree."""
    t = time.perf_counter()
    chunk = env.decisions_per_trial
    trainer = R.make_trainer(
        R.TrainConfig(env=env, num_envs=num_envs, trials=trials, chunk_decisions=chunk)
    )
    train_chunk = R.compiled_chunk(trainer)
    evaluator = R.make_trainer(
        R.TrainConfig(env=env, num_envs=eval_yaws, trials=eval_yaws, chunk_decisions=chunk)
    )
    R.compiled_chunk(evaluator)
    return Programs(trainer, train_chunk, evaluator, time.perf_counter() - t)


def greedy_success(programs: Programs, ts: R.TrainState) -> float:
    """Greedy success rate at the evaluation's evenly spaced yaws."""
    m = R.greedy_evaluation(programs.evaluator, ts)
    return float(np.asarray(m.outcomes)[E.SUCCESS]) / float(np.asarray(m.trials))


def time_one_seed(programs: Programs, env: E.EnvConfig, seed: int, args, on_eval=None) -> dict:
    """Train one seed until the greedy policy meets the target; the wall-time record.

    ``args`` gives ``max_trials`` and ``target``; ``on_eval(evaluations)`` is called after each
    greedy evaluation with the evaluations so far.
    """
    ts = R.init_train_state(programs.train, seed)
    robots = R.waiting_robots(programs.train)
    temperature = jnp.float32(env.learner.temperature)
    t0 = time.perf_counter()
    evals = []
    reached = None
    while int(ts.trials_done) < args.max_trials:
        ts, robots, _, _ = programs.train_chunk(ts, robots, temperature, True, jnp.int32(R.FLOW))
        success = greedy_success(programs, ts)
        elapsed = time.perf_counter() - t0
        evals.append({"trials": int(ts.trials_done), "seconds": elapsed, "greedy": success})
        print(
            f"    seed {seed}: {int(ts.trials_done)} trials, greedy {success:.1%}, "
            f"{elapsed + programs.compile_s:.1f} s",
            flush=True,
        )
        if on_eval is not None:
            on_eval(evals)
        if success >= args.target:
            reached = elapsed
            break
    return {
        "seed": seed,
        "reached": reached is not None,
        "seconds_to_policy": None if reached is None else reached + programs.compile_s,
        "trials_to_policy": evals[-1]["trials"] if reached is not None else None,
        "evaluations": evals,
    }


def summarise(runs: list[dict]) -> dict:
    times = [r["seconds_to_policy"] for r in runs if r["reached"]]
    trials = [r["trials_to_policy"] for r in runs if r["reached"]]
    return {
        "seeds_reached": len(times),
        "seeds": len(runs),
        "median_s": statistics.median(times) if times else None,
        "min_s": min(times) if times else None,
        "max_s": max(times) if times else None,
        "median_trials": statistics.median(trials) if trials else None,
    }


def bench_serial(env: E.EnvConfig, trials: int, eval_yaws: int, trials_needed) -> dict:
    """Seconds per serial trial on one core, and the projected serial time to a policy."""
    with jax.default_device(jax.devices("cpu")[0]):
        trainer = SerialTrainer(env, seed=0)
        t = time.perf_counter()
        trainer.trial(env.learner.temperature, yaw=0.0)  # compiles the jitted pieces
        compile_s = time.perf_counter() - t
        t = time.perf_counter()
        for _ in range(trials):
            trainer.trial(env.learner.temperature)
        per_trial = (time.perf_counter() - t) / trials
    row = {"compile_s": compile_s, "timed_trials": trials, "seconds_per_trial": per_trial}
    if trials_needed is not None:
        # each evaluation after a chunk of the parallel run becomes eval_yaws serial trials
        row["projected_seconds_to_policy"] = compile_s + per_trial * (trials_needed + eval_yaws)
    return row


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = Parser(prog="benchmarks/time_to_policy.py", description=__doc__.splitlines()[0])
    p.add_argument(
        "--sizes",
        default=None,
        help="comma-separated robots in parallel (default 256,1024,4096; 2 with --quick)",
    )
    p.add_argument("--seeds", type=int, default=4, help="seeds per size (default 4)")
    p.add_argument(
        "--target",
        type=float,
        default=0.9,
        help="greedy success that counts as learned (default 0.9)",
    )
    p.add_argument(
        "--eval-yaws",
        type=int,
        default=64,
        help="evenly spaced yaws of the greedy evaluation (default 64)",
    )
    p.add_argument(
        "--max-trials",
        type=int,
        default=4096,
        help="give a seed up after this many training trials (default 4096)",
    )
    p.add_argument(
        "--max-trial-time",
        type=float,
        default=None,
        help="seconds of each training and greedy trial (default: the package's, 40 and 60)",
    )
    p.add_argument(
        "--serial-trials",
        type=int,
        default=3,
        help="timed serial trials for the baseline (0: skip it)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="CPU smoke run: 2 robots, 1 seed, 2 evaluation yaws, 0.9 s trials",
    )
    add_set_flag(p)
    p.add_argument(
        "--out", type=pathlib.Path, default=pathlib.Path("time_to_policy.json"), help="JSON output"
    )
    args = p.parse_args(argv)
    if args.quick:
        args.sizes = args.sizes or "2"
        args.seeds, args.eval_yaws, args.serial_trials = 1, 2, min(args.serial_trials, 1)
        args.max_trials = min(args.max_trials, 4)
        args.max_trial_time = args.max_trial_time or 0.9
    try:
        sizes = parse_sizes(args.sizes or "256,1024,4096")
    except ValueError as e:
        p.error(str(e))
    if args.seeds <= 0 or args.eval_yaws <= 0 or args.max_trials <= 0 or args.serial_trials < 0:
        p.error("--seeds, --eval-yaws and --max-trials must be positive, --serial-trials >= 0")
    if not 0 < args.target <= 1:
        p.error(f"--target must be in (0, 1], got {args.target}")
    if args.out.is_dir():
        p.error(f"--out {args.out} is a folder; give a .json file path")
    try:
        env = apply_overrides(E.EnvConfig(), args.set)
        if args.max_trial_time is not None:
            # the greedy evaluations' trials too (learner.eval_trial_time otherwise)
            lp = dataclasses.replace(
                env.learner,
                max_trial_time=args.max_trial_time,
                eval_trial_time=args.max_trial_time,
            )
            env = dataclasses.replace(env, learner=lp)
            R.TrainConfig(env=env)  # checks the trial time
    except ValueError as e:
        p.error(str(e))

    device = jax.devices()[0].device_kind
    result = {
        **run_record(),
        "cpu": platform.processor() or platform.machine(),
        "target": args.target,
        "eval_yaws": args.eval_yaws,
        "max_trials": args.max_trials,
        "trial_time_s": env.learner.max_trial_time,
        "set": args.set,
        "sizes": [],
    }

    def save() -> None:
        args.out.write_text(json.dumps(result, indent=2))

    print(f"device: {device}; target {args.target:.0%} of {args.eval_yaws} yaws", flush=True)
    measure(env, sizes, args, result, save)
    print(table(result))
    print(f"wrote {args.out}")
    return 0


def measure(env: E.EnvConfig, sizes: list[int], args, result: dict, save) -> dict:
    """Every size's seeds, then the serial baseline, into ``result`` (``sizes``, ``serial``).

    ``args`` gives ``seeds``, ``eval_yaws``, ``max_trials``, ``target`` and ``serial_trials``
    (the flags of :func:`main`); ``save()`` is called after each greedy evaluation, so that a
    run cut short keeps what it measured (the seed under way as ``partial_run``).
    """
    result.setdefault("sizes", [])
    for b in sizes:
        programs = compile_programs(env, b, args.eval_yaws, args.max_trials)
        print(f"  {b} robots: compiled in {programs.compile_s:.1f} s", flush=True)
        runs = []
        entry = {"num_envs": b, "compile_s": programs.compile_s, "runs": runs}
        result["sizes"].append(entry)
        for seed in range(args.seeds):

            def on_eval(evals, seed=seed, entry=entry):
                entry["partial_run"] = {"seed": seed, "evaluations": evals}
                save()

            runs.append(time_one_seed(programs, env, seed, args, on_eval))
            entry.pop("partial_run", None)
            entry.update(summarise(runs))
            save()
    needed = [e["median_trials"] for e in result["sizes"] if e["median_trials"] is not None]
    if args.serial_trials:
        result["serial"] = bench_serial(
            env, args.serial_trials, args.eval_yaws, min(needed) if needed else None
        )
        save()
    return result


def table(result: dict) -> str:
    lines = [f"{'robots':>7} {'seeds ok':>9} {'median s':>9} {'range s':>15} {'trials':>7}"]
    for e in result["sizes"]:
        rng = f"{e['min_s']:.0f}-{e['max_s']:.0f}" if e["median_s"] is not None else "-"
        med = f"{e['median_s']:.0f}" if e["median_s"] is not None else "-"
        trials = f"{e['median_trials']:.0f}" if e["median_trials"] is not None else "-"
        lines.append(
            f"{e['num_envs']:>7} {e['seeds_reached']:>4}/{e['seeds']:<4} {med:>9} "
            f"{rng:>15} {trials:>7}"
        )
    serial = result.get("serial")
    if serial:
        lines.append(f"serial, one core: {serial['seconds_per_trial']:.1f} s per trial")
        if "projected_seconds_to_policy" in serial:
            lines.append(f"  projected to a policy: {serial['projected_seconds_to_policy']:.0f} s")
    lines.append(f"(the paper: about {PAPER_MINUTES} min of learning)")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
