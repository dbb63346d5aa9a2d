"""``python -m wheelleg_mjx.train``: the command line of one training run.

Maps the flags onto a :class:`wheelleg_mjx.rollout.TrainConfig` and runs
:func:`wheelleg_mjx.runner.train`: the jitted chunk of flowing trials is
:mod:`wheelleg_mjx.rollout`'s, the loop, metrics and checkpoints :mod:`wheelleg_mjx.runner`'s.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import time

from wheelleg_mjx import configure_jax
from wheelleg_mjx.cli import (
    Parser,
    add_learner_flags,
    add_set_flag,
    env_config_from_flags,
    learner_flags_error,
)
from wheelleg_mjx.rollout import SCHEDULES, TrainConfig
from wheelleg_mjx.runner import CHECKPOINT_DIR, CONFIG_FILE, METRICS_FILE, UsageError, train

__all__ = [
    "CHECKPOINT_DIR",
    "CONFIG_FILE",
    "METRICS_FILE",
    "TrainConfig",
    "UsageError",
    "config_from_args",
    "main",
    "parser",
    "train",
]


# ----------------------------------------------------------------------------- the CLI


def parser() -> argparse.ArgumentParser:
    """The flags of ``train`` (``reproduce`` adds its own to them)."""
    d = TrainConfig()
    lp = d.env.learner
    p = Parser(
        prog="python -m wheelleg_mjx.train",
        description="Learn obstacle negotiation with many MJX robots in parallel "
        "(Bouton et al., ICRA 2017). Runs on the GPU when JAX finds one.",
    )
    p.add_argument(
        "--num-envs",
        type=int,
        default=d.num_envs,
        help=f"robots simulated in parallel, each starting its next trial as soon as one "
        f"ends (default {d.num_envs})",
    )
    p.add_argument(
        "--trials",
        type=int,
        default=d.trials,
        help=f"completed training trials; the run stops after the chunk in which the count "
        f"reaches it (default {d.trials}, as in the paper)",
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
    add_set_flag(p)
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The run's config from the flags; UsageError on a bad value."""
    d = TrainConfig()
    for flag, value in (
        ("--num-envs", args.num_envs),
        ("--trials", args.trials),
        ("--chunk-decisions", args.chunk_decisions),
    ):
        if value <= 0:
            raise UsageError(f"{flag} must be a positive integer, got {value}")
    if args.eval_every < 0:
        raise UsageError(f"--eval-every must be >= 0, got {args.eval_every}")
    if not (math.isfinite(args.yaw_max) and 0 <= args.yaw_max <= 90):
        raise UsageError(f"--yaw-max must lie in [0, 90] degrees, got {args.yaw_max}")
    if (problem := learner_flags_error(args)) is not None:
        raise UsageError(problem)
    try:
        env = dataclasses.replace(env_config_from_flags(d.env, args), yaw_max=args.yaw_max)
        return TrainConfig(
            env=env,
            num_envs=args.num_envs,
            trials=args.trials,
            seed=args.seed,
            chunk_decisions=args.chunk_decisions,
            schedule=args.schedule,
            eval_every=args.eval_every,
        )
    except ValueError as e:  # a value the config dataclasses refuse
        raise UsageError(str(e)) from None


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    configure_jax()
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
        else:
            config = config_from_args(args)
            out = args.out or pathlib.Path("runs") / time.strftime("%Y%m%d-%H%M%S")
            if out.exists() and not out.is_dir():
                raise UsageError(f"--out {out} is a file, not a folder")
            if (out / CHECKPOINT_DIR).exists():
                raise UsageError(f"--out {out} already holds a run; use --resume {out}")
        train(config, out, resume=args.resume is not None)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
