"""MuJoCo MJX, imported without its two notes that the optional warp-lang is missing.

``mujoco.mjx.warp`` prints ``Failed to import warp: No module named 'warp'`` and the same for
``mujoco_warp`` to stdout (plain ``print``, not a warning or a log record) whenever warp-lang is
not installed, which this package never needs. Those two exact lines are dropped; anything
else printed during the import (warp installed but broken, say) is passed on to stderr, so
that stdout stays clean for ``--json`` output.
"""

from __future__ import annotations

import contextlib
import io
import sys

_MISSING = (
    "Failed to import warp: No module named 'warp'",
    "Failed to import mujoco_warp: No module named 'warp'",
)

_printed = io.StringIO()
with contextlib.redirect_stdout(_printed):
    from mujoco import mjx  # noqa: E402
for _line in _printed.getvalue().splitlines(keepends=True):
    if _line.rstrip("\n") not in _MISSING:
        sys.stderr.write(_line)
del _printed

__all__ = ["mjx"]
