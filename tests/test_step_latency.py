"""benchmarks/step_latency.py: its flags and its table (the timed run itself is a GPU job)."""

from __future__ import annotations

import pathlib

import pytest
from test_train import assert_one_line_error, load_script, run_script

SCRIPT = pathlib.Path(__file__).parents[1] / "benchmarks" / "step_latency.py"


@pytest.fixture(scope="module")
def sl():
    return load_script(SCRIPT)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--sizes", "0"], "--sizes must be positive"),
        (["--sizes", "x"], "comma-separated integers"),
        (["--steps", "0"], "must be positive integers"),
        (["--warmup", "-1"], "--warmup must be in"),
        (["--stages", "solver,nope"], "unknown 'nope'"),
        (["--set", "control.nope=1"], "no parameter 'nope'"),
    ],
)
def test_bad_flags_get_one_line_and_exit_2(argv, message):
    assert_one_line_error(run_script(SCRIPT, *argv), message)
