"""``python -m wheelleg_mjx.train``: the command line of one training run.

Maps the flags onto a :class:`wheelleg_mjx.rollout.TrainConfig` and runs one of two backends.
``mjx`` (:func:`wheelleg_mjx.runner.train`): the jitted chunk of flowing trials is
:mod:`wheelleg_mjx.rollout`'s, the loop, metrics and checkpoints :mod:`wheelleg_mjx.runner`'s.
``serial`` (:func:`wheelleg_mjx.serial.train`): one robot in C MuJoCo, one trial after another,
the paper's setting, then its greedy policy on the paper's 14 cases. ``auto`` (the default)
picks MJX where JAX finds an accelerator and the serial trainer on a CPU-only machine. Both
write the same run folder.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import time

from wheelleg_mjx import configure_jax, interrupt
from wheelleg_mjx.cli import (
    Parser,
    add_learner_flags,
    add_set_flag,
    env_config_from_flags,
    learner_flags_error,
    max_trial_time_error,
)
from wheelleg_mjx.interrupt import Interrupted
from wheelleg_mjx.rollout import SCHEDULES, TrainConfig
from wheelleg_mjx.runner import CHECKPOINT_DIR, CONFIG_FILE, METRICS_FILE, UsageError, train

__all__ = [
    "BACKENDS",
    "CHECKPOINT_DIR",
    "CONFIG_FILE",
    "METRICS_FILE",
    "TrainConfig",
    "UsageError",
    "choose_backend",
    "config_from_args",
    "main",
    "parser",
    "train",
]


# ----------------------------------------------------------------------------- the CLI


BACKENDS = ("auto", "mjx", "serial")


def choose_backend(requested: str) -> tuple[str, str]:
    """The backend ``--backend requested`` runs, and why (for the start line)."""
    import jax

    if requested != "auto":
        other = "serial" if requested == "mjx" else "mjx"
        return requested, f"asked for with --backend {requested}; --backend {other} for the other"
    platform = jax.default_backend()
    if platform != "cpu":
        return "mjx", f"JAX found a {platform} accelerator; --backend serial forces the other"
    return "serial", "JAX found no accelerator, only the CPU; --backend mjx forces the other"


def parser(default_backend: str = "auto") -> argparse.ArgumentParser:
    """The flags of ``train`` (``reproduce`` adds its own to them)."""
    from wheelleg_mjx.serial import CHECKPOINT_EVERY, EVAL_TRIAL_TIME

    d = TrainConfig()
    lp = d.env.learner
    p = Parser(
        prog="python -m wheelleg_mjx.train",
        description="Learn obstacle negotiation (Bouton et al., ICRA 2017): many MJX robots "
        "in parallel where JAX finds an accelerator, else the paper's serial trainer on one "
        "CPU core (--backend).",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default=default_backend,
        help="mjx: --num-envs robots in MJX, their trials flowing in chunks of decisions; "
        "serial: one robot in C MuJoCo, one trial after another (the paper's setting), then its "
        "greedy policy on the paper's 14 cases; auto: mjx where JAX finds an accelerator, else "
        "serial "
        f"(default {default_backend or 'mjx'})",
    )
    p.add_argument(
        "--num-envs",
        type=int,
        default=d.num_envs,
        help=f"robots simulated in parallel, each starting its next trial as soon as one "
        f"ends (default {d.num_envs})",
    )
    p.add_argument(
        "--devices",
        type=int,
        default=None,
        metavar="N",
        help="mjx: local devices (GPUs) the robots are split over; N must divide --num-envs "
        "(default: every local device)",
    )
    p.add_argument(
        "--trials",
        type=int,
        default=d.trials,
        help=f"completed training trials; mjx: the run stops after the chunk in which the "
        f"count reaches it (default {d.trials}, as in the paper)",
    )
    p.add_argument("--seed", type=int, default=d.seed, help="PRNG seed (default 0)")
    p.add_argument(
        "--out",
        type=pathlib.Path,
        default=None,
        help="output folder: config.json, metrics.jsonl, checkpoints/, policy.npz "
        "(default runs/<date-time>)",
    )
    p.add_argument(
        "--resume",
        type=pathlib.Path,
        default=None,
        metavar="DIR",
        help="continue the run in DIR from its last checkpoint, with its saved "
        "config; only --trials may be changed",
    )
    add_learner_flags(p, lp)
    p.add_argument(
        "--yaw-max",
        type=float,
        default=d.env.yaw_max,
        help=f"step yaw drawn in [0, YAW_MAX] degrees (default {d.env.yaw_max})",
    )
    p.add_argument(
        "--chunk-decisions",
        type=int,
        default=d.chunk_decisions,
        help=f"300 ms decisions per jitted call, each call reported and checkpointed "
        f"(default {d.chunk_decisions}: 15 s of every robot's trials)",
    )
    p.add_argument(
        "--schedule",
        choices=SCHEDULES,
        default=d.schedule,
        help="flow: a robot starts its next trial at the decision after its trial ends "
        "(default); rounds: ended robots wait until every robot's trial has ended",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=0,
        help="chunks between greedy evaluations (default 0: only at the end)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="K",
        help=f"mjx: chunks between checkpoints, the last two kept (default 1); serial: trials "
        f"between checkpoints, all kept (default {CHECKPOINT_EVERY})",
    )
    p.add_argument(
        "--eval-trial-time",
        type=float,
        default=EVAL_TRIAL_TIME,
        metavar="SECONDS",
        help="seconds of each greedy evaluation trial, learner.eval_trial_time (default "
        f"{EVAL_TRIAL_TIME:g}; training trials: --max-trial-time)",
    )
    add_set_flag(p)
    return p


def config_from_args(args: argparse.Namespace, backend: str = "mjx") -> TrainConfig:
    """The run's config from the flags for ``backend``; UsageError on a bad value."""
    d = TrainConfig()
    for flag, value in (
        ("--num-envs", args.num_envs),
        ("--trials", args.trials),
        ("--chunk-decisions", args.chunk_decisions),
        ("--checkpoint-every", 1 if args.checkpoint_every is None else args.checkpoint_every),
    ):
        if value <= 0:
            raise UsageError(f"{flag} must be a positive integer, got {value}")
    if (problem := max_trial_time_error(args.eval_trial_time)) is not None:
        raise UsageError(problem.replace("--max-trial-time", "--eval-trial-time"))
    if args.eval_every < 0:
        raise UsageError(f"--eval-every must be >= 0, got {args.eval_every}")
    if not (math.isfinite(args.yaw_max) and 0 <= args.yaw_max <= 90):
        raise UsageError(f"--yaw-max must lie in [0, 90] degrees, got {args.yaw_max}")
    if (problem := learner_flags_error(args)) is not None:
        raise UsageError(problem)
    try:
        env = dataclasses.replace(env_config_from_flags(d.env, args), yaw_max=args.yaw_max)
        lp = dataclasses.replace(env.learner, eval_trial_time=args.eval_trial_time)
        env = dataclasses.replace(env, learner=lp)
        if backend == "serial":
            from wheelleg_mjx.serial import CHECKPOINT_EVERY, serial_config

            k = CHECKPOINT_EVERY if args.checkpoint_every is None else args.checkpoint_every
            return serial_config(env, args.trials, args.seed, k)
        return TrainConfig(
            env=env,
            num_envs=args.num_envs,
            trials=args.trials,
            seed=args.seed,
            chunk_decisions=args.chunk_decisions,
            schedule=args.schedule,
            eval_every=args.eval_every,
            checkpoint_every=1 if args.checkpoint_every is None else args.checkpoint_every,
        )
    except ValueError as e:  # a value the config dataclasses refuse
        raise UsageError(str(e)) from None


def serial_warning(args: argparse.Namespace) -> str | None:
    """The one-line warning about MJX-only flags given on the serial backend, or None."""
    d = parser().parse_args([])
    flags = [
        flag
        for flag, name in (
            ("--num-envs", "num_envs"),
            ("--devices", "devices"),
            ("--chunk-decisions", "chunk_decisions"),
            ("--schedule", "schedule"),
            ("--eval-every", "eval_every"),
        )
        if getattr(args, name) != getattr(d, name)
    ]
    if not flags:
        return None
    verb = "does" if len(flags) == 1 else "do"
    return (
        f"warning: {', '.join(flags)} {verb} not apply to the serial backend (one robot, one "
        "trial after another); ignored"
    )


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    configure_jax()
    out = None
    try:
        if args.resume is not None:
            out = args.resume
            if not (out / CONFIG_FILE).is_file():
                raise UsageError(f"--resume {out}: no {CONFIG_FILE} there")
            try:
                config = TrainConfig.from_json(json.loads((out / CONFIG_FILE).read_text()))
                if args.trials != TrainConfig().trials:
                    config = dataclasses.replace(config, trials=args.trials)
            except (ValueError, KeyError, TypeError) as e:
                raise UsageError(f"--resume {out}: unreadable {CONFIG_FILE} ({e})") from None
            if args.backend not in ("auto", config.backend):
                raise UsageError(
                    f"--resume {out}: a {config.backend} run, not {args.backend}; "
                    f"drop --backend or pass --backend {config.backend}"
                )
            backend, why = config.backend, f"the run in {out} was trained with it"
        else:
            backend, why = choose_backend(args.backend)
            config = config_from_args(args, backend)
            out = args.out or pathlib.Path("runs") / time.strftime("%Y%m%d-%H%M%S")
            if out.exists() and not out.is_dir():
                raise UsageError(f"--out {out} is a file, not a folder")
            if (out / CHECKPOINT_DIR).exists():
                raise UsageError(f"--out {out} already holds a run; use --resume {out}")
        print(f"backend: {backend} ({why})", flush=True)
        if backend == "serial":
            from wheelleg_mjx import serial

            if warning := serial_warning(args):
                print(warning, file=sys.stderr)
            log = lambda s: print(s, flush=True)  # noqa: E731
            trainer = serial.train(config, out, resume=args.resume is not None, log=log)
            print(f"greedy policy after {trainer.trials_done} trials on the paper's cases:")
            err = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
            print(serial.final_evaluation(trainer, out, args.eval_trial_time, log=err))
        else:
            train(config, out, resume=args.resume is not None, devices=args.devices)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (Interrupted, KeyboardInterrupt) as e:
        return interrupt.report("wheelleg_mjx.train", out, e)
    return 0


if __name__ == "__main__":
    sys.exit(main())
