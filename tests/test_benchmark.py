"""benchmarks/throughput.py --quick runs end to end and reports every measurement."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest
from test_train import assert_one_line_error, run_script

ROOT = pathlib.Path(__file__).parents[1]


def test_quick_benchmark_reports_every_row(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "throughput.py"),
            "--quick",
            "--sizes",
            "1",
            "--set",
            "robot.contact_timeconst=0.012",
            # the schedules compared on the trainer's own program: no further compilation
            "--compare-envs",
            "1",
            "--compare-trial-time",
            "0.6",
            "--compare-chunks",
            "1",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        # the checkout's package, not whichever one is installed
        env={
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        },
    )
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["knobs"]["set"] == ["robot.contact_timeconst=0.012"]
    names = [row["name"] for row in result["rows"]]
    assert names == [
        "serial C MuJoCo trainer",
        "serial, per-step jit",
        "bare mj_step",
        "MJX trainer",
        "bare mjx.step",
        "bare mjx.step, replay",
        "MJX trainer, flow",
        "MJX trainer, rounds",
    ]
    for row in result["rows"]:
        keys = ["steps_per_s", "decisions_per_s", "trials_per_s", "projected_500_trials_s"]
        keys += ["speedup_over_serial"]
        if row["name"] != "bare mj_step":  # C MuJoCo alone compiles nothing
            keys += ["compile_s"]
        for key in keys:
            assert row[key] > 0, (row["name"], key)
    rows = dict(zip(names, result["rows"], strict=True))
    trainer = rows["MJX trainer"]
    assert 0 < trainer["fraction_of_ceiling"]
    assert 0 < trainer["fraction_of_replay_ceiling"]
    for name in ("serial C MuJoCo trainer", "serial, per-step jit"):
        assert 0 < rows[name]["fraction_of_bare_mj_step"] < 1.5, rows[name]
    # The replay retraces the controller's motion (same commands, same physics, no controller):
    # it ends where the recording ended, and the robot has moved (0.6 s of advancing).
    replay = rows["bare mjx.step, replay"]
    assert replay["replay_max_qpos_diff"] < 1e-4, replay
    assert replay["replay_final_mean_x"] > 0.02, replay
    # Both report the shares of the seven actions in their learning decisions (none yet in
    # 0.6 s trials, which end before the start speed: all shares zero then).
    for row in (trainer, replay):
        shares = row["action_shares"]
        assert len(shares) == 7 and min(shares) >= 0, row
        assert abs(sum(shares) - 1) < 1e-3 or sum(shares) == 0, row
    # One robot's trials flow as rounds do: every step is a running robot's.
    for name in ("MJX trainer, flow", "MJX trainer, rounds"):
        row = rows[name]
        assert row["useful_share"] == 1 and row["completed_trials"] == 1, row
    assert "× serial" in r.stdout and result["device"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--sizes", "0,4"], "--sizes"),
        (["--sizes", "a"], "--sizes"),
        (["--iterations", "0"], "--iterations"),
        (["--iterations", "abc"], "--iterations"),
        (["--unroll", "0"], "--unroll"),
        (["--tolerance", "-1"], "--tolerance"),
        (["--matmul-precision", "tf32"], "--matmul-precision"),
        (["--set", "robot.contact_timeconst=0"], "contact_timeconst must be at least"),
        (["--set", "robot.no_such=1"], "robot has no parameter 'no_such'"),
        (["--serial-only", "--serial-trials", "0"], "--serial-only needs"),
        (["--compare-chunks", "0"], "--compare-chunks positive"),
        (["--compare-trial-time", "0.1"], "--compare-trial-time must be in"),
    ],
)
def test_bad_flags_are_refused_in_one_line(args, message):
    assert_one_line_error(run_script(ROOT / "benchmarks" / "throughput.py", *args), message)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--yaw", "50"], "--yaw"),
        (["--decisions", "1"], "--decisions"),
        (["--random", "-1"], "--random"),
        (["--random", "x"], "--random"),
    ],
)
def test_hold_at_step_refuses_bad_flags_in_one_line(args, message):
    assert_one_line_error(run_script(ROOT / "benchmarks" / "hold_at_step.py", *args), message)
