"""The command lines' shared parser: bad input gets one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import math
import sys

MAX_TRIAL_TIME_RANGE = (0.3, 3600.0)  # s: at least one decision period, at most an hour


def max_trial_time_error(seconds: float) -> str | None:
    """The one-line complaint about a ``--max-trial-time`` value, or None if it is valid."""
    lo, hi = MAX_TRIAL_TIME_RANGE
    if math.isfinite(seconds) and lo <= seconds <= hi:
        return None
    return f"--max-trial-time must be in [{lo:g}, {hi:g}] s, got {seconds}"


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage dump) and exit with code 2."""

    def error(self, message: str):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)
