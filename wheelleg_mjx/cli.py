"""The command lines' shared parser: bad input gets one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

MAX_TRIAL_TIME_RANGE = (0.3, 3600.0)  # s: at least one decision period, at most an hour


def max_trial_time_error(seconds: float) -> str | None:
    """The one-line complaint about a ``--max-trial-time`` value, or None if it is valid."""
    lo, hi = MAX_TRIAL_TIME_RANGE
    if math.isfinite(seconds) and lo <= seconds <= hi:
        return None
    return f"--max-trial-time must be in [{lo:g}, {hi:g}] s, got {seconds}"


def temperature_error(t: float) -> str | None:
    """The one-line complaint about a ``--temperature`` value, or None if it is valid."""
    if math.isfinite(t) and t >= 0:
        return None
    return f"--temperature must be >= 0, got {t}"


def add_learner_flags(p: argparse.ArgumentParser, lp: Any) -> None:
    """``--temperature`` and ``--max-trial-time``, shared by the trainers (defaults from ``lp``,
    a :class:`wheelleg_mjx.params.LearnerParams`); check them with :func:`learner_flags_error`."""
    p.add_argument(
        "--temperature",
        type=float,
        default=lp.temperature,
        help=f"Boltzmann temperature t of eq. (6), 0 for greedy (default {lp.temperature})",
    )
    p.add_argument(
        "--max-trial-time",
        type=float,
        default=lp.max_trial_time,
        help=f"seconds before a trial ends as a time-out (default {lp.max_trial_time})",
    )


def learner_flags_error(args: argparse.Namespace) -> str | None:
    """The first problem with the flags of :func:`add_learner_flags`, or None."""
    return temperature_error(args.temperature) or max_trial_time_error(args.max_trial_time)


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage dump) and exit with code 2."""

    def error(self, message: str):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)
