"""benchmarks/time_to_policy.py: the wall-time record of a tiny CPU run, and its summary."""

from __future__ import annotations

import json
import pathlib

import pytest
from test_train import assert_one_line_error, load_script, run_script

SCRIPT = pathlib.Path(__file__).parents[1] / "benchmarks" / "time_to_policy.py"


@pytest.fixture(scope="module")
def ttp():
    return load_script(SCRIPT)


def test_summary_counts_only_the_seeds_that_reached_the_target(ttp):
    runs = [
        {"reached": True, "seconds_to_policy": 30.0, "trials_to_policy": 512},
        {"reached": False, "seconds_to_policy": None, "trials_to_policy": None},
        {"reached": True, "seconds_to_policy": 50.0, "trials_to_policy": 1024},
        {"reached": True, "seconds_to_policy": 40.0, "trials_to_policy": 768},
    ]
    s = ttp.summarise(runs)
    assert (s["seeds_reached"], s["seeds"]) == (3, 4)
    assert (s["median_s"], s["min_s"], s["max_s"]) == (40.0, 30.0, 50.0)
    assert s["median_trials"] == 768
    none = ttp.summarise(runs[1:2])
    assert none["median_s"] is None and none["seeds_reached"] == 0


def test_quick_run_evaluates_after_every_chunk(ttp, tmp_path, capsys):
    out = tmp_path / "ttp.json"
    assert ttp.main(["--quick", "--serial-trials", "1", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["eval_yaws"] == 2 and r["trial_time_s"] == 0.9
    (size,) = r["sizes"]
    assert size["num_envs"] == 2 and size["compile_s"] > 0
    (run,) = size["runs"]
    # 4 trials of 2 robots whose trials end together: two chunks, each followed by a greedy
    # evaluation
    assert [e["trials"] for e in run["evaluations"]] == [2, 4]
    seconds = [e["seconds"] for e in run["evaluations"]]
    assert 0 < seconds[0] < seconds[1]
    for e in run["evaluations"]:
        assert 0.0 <= e["greedy"] <= 1.0
    # 0.9 s trials never cross the track: the target is not reached, and nothing is projected
    assert not run["reached"] and run["seconds_to_policy"] is None
    assert r["serial"]["seconds_per_trial"] > 0
    assert "projected_seconds_to_policy" not in r["serial"]
    assert "robots" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--sizes", "0"], "--sizes must be positive"),
        (["--sizes", "a,b"], "comma-separated integers"),
        (["--target", "1.5"], "--target must be in (0, 1]"),
        (["--seeds", "0"], "must be positive"),
        (["--set", "robot.nope=1"], "no parameter 'nope'"),
    ],
)
def test_bad_flags_get_one_line_and_exit_2(argv, message):
    assert_one_line_error(run_script(SCRIPT, *argv), message)
