"""benchmarks/step_latency.py: its flags and its table (the timed run itself is a GPU job)."""

from __future__ import annotations

import importlib.util
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).parents[1]


@pytest.fixture(scope="module")
def sl():
    spec = importlib.util.spec_from_file_location(
        "step_latency", ROOT / "benchmarks" / "step_latency.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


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
def test_bad_flags_get_one_line_and_exit_2(sl, argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        sl.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_table_gives_each_stage_per_size_with_its_share(sl):
    row = lambda b, ms: {  # noqa: E731
        "num_envs": b,
        "stages": {
            "mjx.step": {"step_ms": ms, "share_of_mjx_step": 1.0},
            "solver": {"step_ms": ms / 4, "share_of_mjx_step": 0.25},
        },
    }
    text = sl.table({"rows": [row(256, 1.2), row(1024, 2.0)]})
    lines = text.splitlines()
    assert lines[0].split() == ["stage", "256", "1024"]
    assert "0.300 (25%)" in lines[2] and "0.500 (25%)" in lines[2]
    assert lines[1].startswith("mjx.step") and "(100%)" in lines[1]
