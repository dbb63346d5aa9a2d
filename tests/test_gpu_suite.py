"""benchmarks/gpu_suite.py: its plan, its budget, its JSON files and its flags (CPU, toy size)."""

from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest
from test_train import assert_one_line_error, load_script, run_script

ROOT = pathlib.Path(__file__).parents[1]
SCRIPT = ROOT / "benchmarks" / "gpu_suite.py"


@pytest.fixture(scope="module")
def gs():
    return load_script(SCRIPT)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """``--quick`` with the MJX evaluation first and two more measurements after it, in a
    one-second budget: the first runs (the first of the list always starts), the others are
    skipped. ``--serial-jobs 1`` starts the serial backend beside it, at a toy size."""
    tmp = tmp_path_factory.mktemp("suite")
    out = tmp / "out"
    argv = ["--quick", "--only", "precision,evaluate,step_latency", "--budget-s", "1"]
    argv += ["--serial-jobs", "1", "--out", str(out), "--work", str(tmp / "work")]
    argv += ["--serial-args=--trials 1 --max-trial-time 0.3 --eval-trial-time 0.3"]
    r = subprocess.run(
        [sys.executable, str(SCRIPT), *argv],
        capture_output=True,
        text=True,
        timeout=600,
        env={
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        },
    )
    return r, out


def test_first_measurement_runs_and_writes_its_record(quick_run):
    r, out = quick_run
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    data = json.loads((out / "evaluate.json").read_text())
    assert data["status"] == "done" and data["quick"] is True
    assert data["card"].startswith("CPU") and data["date"]
    assert {"jax", "jaxlib", "mujoco"} <= set(data["versions"])
    assert data["command"].startswith("python -m wheelleg_mjx.evaluate --backend mjx")
    assert "gpu_suite.py" in data["suite_command"] and data["wall_s"] > 0
    result = data["result"]
    # quick: the training track at 0°, for the rule and the committed serial policy
    assert [c["policy"] for c in result["cases"]] == ["rule", "serial seed 1 (committed)"]
    for case in result["cases"]:
        assert case["case"] == "training yaw=0" and case["outcome"] in ("timeout", "success")
        assert case["time_s"] == pytest.approx(0.9)
    assert result["cases"][1]["c_mujoco_success"] is True  # the C MuJoCo run of 2026-12-17
    assert result["crossed"] == {"rule": "0 of 1", "serial seed 1 (committed)": "0 of 1"}


def test_the_others_are_skipped_and_say_so(quick_run):
    r, out = quick_run
    for name in ("step_latency", "precision"):
        assert re.search(rf"\[{name}\] skipped: estimated \d+ s, 0 s left", r.stdout), r.stdout
        assert not (out / f"{name}.json").exists()
    plan = json.loads((out / "evaluate.json").read_text())["suite"]["measurements"]
    assert list(plan) == ["evaluate", "step_latency", "precision"]  # by value, not as given
    assert plan["precision"]["status"].startswith("skipped")
    table = r.stdout[r.stdout.index("card: CPU") :]
    assert "versions: python" in table and "jax 0" in table and "date: " in table
    assert "next call: --only step_latency,precision" in table


def test_serial_seeds_are_probed_and_reported(quick_run):
    r, out = quick_run
    serial = json.loads((out / "serial_reproduce.json").read_text())
    # reproduce has a serial backend: the probe finds it, and the suite starts it with the
    # flags it has (it ends by itself or at the budget)
    assert serial["status"] in ("done", "stopped at the budget"), serial
    assert serial["command"].startswith(
        "python -m wheelleg_mjx.reproduce --backend serial --seeds 1 --jobs 1 --trials 1 "
    ), serial["command"]
    assert "serial seeds: started" in r.stdout


def test_out_holds_only_what_the_device_returns(quick_run):
    _, out = quick_run
    names = sorted(p.name for p in out.iterdir())
    assert 0 < len(names) <= 8 and all(p.is_file() for p in out.iterdir())
    assert all(re.fullmatch(r"[A-Za-z0-9._-]+", n) for n in names), names
    assert not any(n.startswith(".") for n in names)  # no temporary file left


def test_the_limit_cuts_the_running_measurement_and_keeps_its_record(
    gs, tmp_path, monkeypatch, capsys
):
    args = gs.parse_args(["--quick", "--only", "evaluate,train", "--out", str(tmp_path)])
    suite = gs.Suite(args, ["benchmarks/gpu_suite.py"])
    train = next(m for m in gs.MEASUREMENTS if m.name == "train")
    rec = gs.Recorder(suite, train, 20.0)
    rec.poll(lambda: {"chunks_done": 1})  # what the measurement has written so far
    suite.current = rec
    suite._mark("train", status="running")

    def exit_(code):
        raise SystemExit(code)

    monkeypatch.setattr(gs.os, "_exit", exit_)
    with pytest.raises(SystemExit) as e:
        suite._cut()
    assert e.value.code == 3
    data = json.loads((tmp_path / "train.json").read_text())
    assert data["status"] == "cut" and data["result"] == {"chunks_done": 1}
    plan = data["suite"]["measurements"]
    assert plan["train"]["status"] == "cut at the 580 s limit"
    assert plan["evaluate"]["status"] == "not started: the limit came first"
    assert "next call: --only train,evaluate" in capsys.readouterr().out


def test_plan_orders_by_value_and_takes_estimates(gs, capsys):
    assert gs.main(["--plan", "--only", "precision,learning", "--estimate", "learning=12"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split()[:2] == ["learning", "12"]
    assert lines[1].endswith("python -m wheelleg_mjx.reproduce --seeds 8 --num-envs 256")
    assert lines[2].split()[0] == "precision" and lines[3].startswith("total")


def test_estimates_scale_with_what_was_seen(gs):
    assert gs.scale([]) == 1.0
    assert gs.scale([(10.0, 15.0), (10.0, 15.0)]) == pytest.approx(1.5)
    assert gs.scale([(10.0, 100.0)]) == 2.0 and gs.scale([(10.0, 1.0)]) == 0.5  # clamped
    assert gs.should_run(100.0, 10.0, first=True)
    assert not gs.should_run(100.0, 10.0, first=False) and gs.should_run(5.0, 10.0, first=False)
    # the GPU estimates follow the settings: more seeds, longer
    assert gs.estimate_learning(8, 256, 512, 60.0) > gs.estimate_learning(1, 256, 512, 60.0)
    s = gs.Settings(quick=False)
    for m in gs.MEASUREMENTS:
        assert 30 < m.gpu_estimate(s) < 2000, m.name


def test_quick_adds_its_xla_flag_unless_given(gs):
    assert gs.quick_xla_flags("") == gs.QUICK_XLA_FLAG
    assert gs.quick_xla_flags("--xla_dump_to=/tmp/x") == f"--xla_dump_to=/tmp/x {gs.QUICK_XLA_FLAG}"
    mine = "--xla_cpu_use_fusion_emitters=true"
    assert gs.quick_xla_flags(mine) == mine


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--only", "learning,nope"], "--only: unknown 'nope'"),
        (["--only", ","], "--only: unknown empty list"),
        (["--budget-s", "0"], "--budget-s must be a positive number"),
        (["--budget-s", "-3"], "--budget-s must be a positive number"),
        (["--budget-s", "nan"], "--budget-s must be a positive number"),
        (["--budget-s", "600", "--limit-s", "500"], "exceeds --limit-s"),
        (["--serial-jobs", "-1"], "--serial-jobs must be >= 0"),
        (["--estimate", "learning=abc"], "expected NAME=SECONDS"),
        (["--estimate", "nope=3"], "expected NAME=SECONDS"),
        (["--set", "robot.nope=1"], "no parameter 'nope'"),
    ],
)
def test_bad_flags_get_one_line_and_exit_2(argv, message):
    assert_one_line_error(run_script(SCRIPT, *argv), message)


def test_learning_runs_come_back_as_one_archive_that_evaluate_reads(gs, tmp_path):
    import tarfile

    import numpy as np

    from wheelleg_mjx import env as E
    from wheelleg_mjx import evaluate as ev
    from wheelleg_mjx import nrbf
    from wheelleg_mjx.policy import save_policy

    folder = tmp_path / "learning"
    dest = tmp_path / "out" / gs.RUNS_ARCHIVE
    dest.parent.mkdir()
    run = folder / "runs" / "t0.01-seed0"
    (run / "checkpoints" / "3" / "default").mkdir(parents=True)
    (run / "checkpoints" / "3" / "default" / "x").write_text("deep")
    assert not gs.pack_runs(folder, dest) and not dest.exists()  # no policy yet
    lp = E.EnvConfig().learner
    grid = nrbf.make_grid(lp.force_scale)
    w = np.random.default_rng(0).normal(size=(375, 7))
    save_policy(run / "policy.npz", w, grid.centres, grid.widths, lp.force_scale, lp.nu)
    (run / "metrics.jsonl").write_text('{"kind": "train"}\n')
    assert gs.pack_runs(folder, dest)
    assert [p.name for p in dest.parent.iterdir()] == [gs.RUNS_ARCHIVE]  # no temporary left
    with tarfile.open(dest) as tar:
        names = sorted(tar.getnames())
        tar.extractall(tmp_path / "back", filter="data")
    assert names == ["runs/t0.01-seed0/metrics.jsonl", "runs/t0.01-seed0/policy.npz"]
    policy = ev.run_policy(tmp_path / "back" / "runs" / "t0.01-seed0")
    np.testing.assert_allclose(policy.weights, w)
