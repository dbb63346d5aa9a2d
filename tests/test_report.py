"""The learning tables: the docs' generated tables match the committed data, a hand-made
serial reproduction gives the numbers put in it, bad input is one line and exit code 2."""

from __future__ import annotations

import gzip
import json
import pathlib
import subprocess
import sys

import pytest

from wheelleg_mjx import report

ROOT = pathlib.Path(__file__).parents[1]
DOCS = (ROOT / "README.md", ROOT / "benchmarks" / "RESULTS.md")


def test_committed_tables_are_the_reports_of_the_committed_data():
    """Every <!-- report: DIR --> block of README.md and benchmarks/RESULTS.md is what
    ``python -m wheelleg_mjx.report`` makes of DIR's results.json today."""
    named = [dirs for doc in DOCS for dirs in report.blocks(doc)]
    assert named, "no generated table in the docs"
    for doc in DOCS:
        assert report.stale_blocks(doc) == [], (
            f"stale tables in {doc.name}: python -m wheelleg_mjx.report --update {doc}"
        )


def _stage(index: int, name: str, of: int = 6) -> dict:
    return {"index": index, "name": name, "of": of}


def _case(scene: str, success: bool, stage: dict) -> dict:
    return {"scene": scene, "options": {}, "success": success, "stage": stage}


def _round(successes: list[int], trials_done: int) -> dict:
    rows = [
        {"kind": "train", "successes": k, "trials_done": trials_done, "trials": 2}
        for k in successes
    ]
    return {"per_run": rows, "seconds": 1.0}


@pytest.fixture
def serial_reproduction(tmp_path) -> pathlib.Path:
    """Two seeds at t = 0.01, in the keys of reproduce's results.json, with each run's
    trials.jsonl and its greedy policy on (part of) the paper's suite."""
    top = _stage(6, "all four wheels on the step")
    stall = _stage(2, "rear wheels over the block")
    over = _stage(4, "all four wheels over the heap", of=4)
    results = {
        "config": {"num_envs": 1, "env": {"yaw_max": 15.0}},
        "device": "cpu",
        "runs": [{"temperature": 0.01, "seed": 0}, {"temperature": 0.01, "seed": 1}],
        "rounds": [_round([1, 0], 2), _round([1, 1], 4)],
        "greedy": {
            "yaws": [0.0, 7.5, 15.0],
            "outcomes_per_run": [{"success": 2, "lateral": 1}, {"success": 0, "timeout": 3}],
            "regular_share_away_from_obstacles_per_run": [0.9, None],
            "mirrored": {
                "outcomes_per_run": [{"success": 3}, {"success": 1, "tipped": 2}],
                "regular_share_away_from_obstacles_per_run": [0.8, 0.5],
            },
            "paper_per_run": [
                [_case("training", True, top), _case("beams", True, over)],
                [_case("training", False, stall), _case("beams", True, over)],
            ],
        },
    }
    folder = tmp_path / "repro"
    folder.mkdir()
    (folder / "results.json").write_text(json.dumps(results))
    for seed, stages in ((0, [stall, top, stall, top]), (1, [stall, _stage(0, "start"), top, top])):
        (folder / f"seed-{seed}").mkdir()
        rows = [
            {"trial": k + 1, "outcome": "success" if s["index"] == 6 else "timeout", "stage": s}
            for k, s in enumerate(stages)
        ]
        (folder / f"seed-{seed}" / "trials.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in rows)
        )
    return folder


def test_report_of_a_serial_reproduction(serial_reproduction):
    text = report.markdown([str(serial_reproduction)])
    lines = text.splitlines()
    assert "| 0.01 | 0 | 2 of 4 | 2 of 2 | 2 of 3 | 3 of 3 | 90% / 80% |" in lines
    assert "| 0.01 | 1 | 1 of 4 | 1 of 2 | 0 of 3 | 1 of 3 | – / 50% |" in lines
    summary = "| 0.01 | 2 seeds | median 1.5 (1-2) of 4 | 3 of 4 (median 1.5, 1-2) | 2 of 6 "
    assert summary + "| 4 of 6 | mean 90% / 65% |" in lines, text
    # failures: training trials by their furthest milestone (seed 0: two stalls; seed 1: one
    # stall, one at the start), greedy cases (seed 1's training track, a stall)
    assert "| training track: 0 start | 1 | 0 |" in lines
    assert "| training track: 2 rear wheels over the block | 3 | 1 |" in lines
    assert not any("all four" in line for line in lines if line.startswith("| training track"))


def test_gzipped_trials_read_as_the_plain_file(serial_reproduction):
    """Committed results may keep trials.jsonl gzipped: the report is the same."""
    before = report.markdown([str(serial_reproduction)])
    for seed in (0, 1):
        plain = serial_reproduction / f"seed-{seed}" / "trials.jsonl"
        plain.with_name("trials.jsonl.gz").write_bytes(gzip.compress(plain.read_bytes()))
        plain.unlink()
    assert report.markdown([str(serial_reproduction)]) == before


def test_check_and_update_a_markdown_file(serial_reproduction, tmp_path, capsys):
    doc = tmp_path / "doc.md"
    name = serial_reproduction.name  # relative to the root: no pyproject.toml above tmp_path
    doc.write_text(f"# Results\n\n<!-- report: {name} -->\nold numbers\n<!-- /report -->\n\nEnd.\n")
    assert report.main(["--check", str(doc)]) == 1
    assert "is stale" in capsys.readouterr().out
    assert report.main(["--update", str(doc)]) == 0
    text = doc.read_text()
    assert "old numbers" not in text and text.endswith("<!-- /report -->\n\nEnd.\n")
    assert report.markdown([name], tmp_path) in text
    assert report.main(["--check", str(doc)]) == 0


def test_old_results_with_seeds_read_as_runs():
    """The H200 reproduction of 2026-12-13 named its runs by seed only (one temperature)."""
    folder = ROOT / "benchmarks" / "results" / "reproduce-h200-2026-12-13"
    results = report.load_results(folder)
    assert [r["seed"] for r in results["runs"]] == [0, 1, 2, 3]
    rows = report.run_rows(folder, results)
    assert [r["trials"] for r in rows] == [512] * 4
    assert rows[0]["side"] == (0, 512) and rows[0]["paper"] is None


def test_chunks_of_flowing_trials_are_read_with_the_rows_of_finished_runs_left_out(tmp_path):
    """reproduce writes a row per chunk; a run that had completed its trials has None there."""
    rows = [_round([1, 0], 2), _round([1, 1], 4)]
    rows[1]["per_run"][1] = None  # run 1 had completed its trials after the first chunk
    runs = [{"temperature": 0.01, "seed": 0}, {"temperature": 0.01, "seed": 1}]
    (tmp_path / "results.json").write_text(json.dumps({"runs": runs, "chunks": rows}))
    got = report.run_rows(tmp_path, report.load_results(tmp_path))
    assert [(r["successes"], r["trials"]) for r in got] == [(2, 4), (0, 2)]


def test_caption_names_the_trainer():
    """A serial reproduction, flowing trials and the rounds (of old files too) by their names."""
    serial = {"config": {"num_envs": 1, "backend": "serial"}, "device": "cpu"}
    assert "the serial trainer (one robot in C MuJoCo)" in report._caption("s", serial)
    flow = {"config": {"num_envs": 256, "schedule": "flow", "backend": "mjx"}}
    assert "256 robots, flowing trials" in report._caption("f", flow)
    for config in ({"num_envs": 8, "schedule": "rounds"}, {"num_envs": 8, "rounds_per_call": 1}):
        assert "8 robots a round" in report._caption("r", {"config": config})


def _damaged(tmp_path: pathlib.Path, what: str) -> list[str]:
    folder = tmp_path / what
    folder.mkdir()
    if what == "missing":
        return [str(folder)]
    if what == "json":
        (folder / "results.json").write_text('{"runs": [')
        return [str(folder)]
    if what == "rows":
        runs = [{"temperature": 0.01, "seed": 0}]
        (folder / "results.json").write_text(
            json.dumps({"runs": runs, "rounds": [{"per_run": []}]})
        )
        return [str(folder)]
    if what == "trials":
        runs = [{"temperature": 0.01, "seed": 0}]
        (folder / "results.json").write_text(json.dumps({"runs": runs, "rounds": []}))
        (folder / "seed-0").mkdir()
        (folder / "seed-0" / "trials.jsonl").write_text("{not json\n")
        return [str(folder)]
    if what == "gzip":
        runs = [{"temperature": 0.01, "seed": 0}]
        (folder / "results.json").write_text(json.dumps({"runs": runs, "rounds": []}))
        (folder / "seed-0").mkdir()
        (folder / "seed-0" / "trials.jsonl.gz").write_bytes(b"not gzip")
        return [str(folder)]
    if what == "no-block":
        (folder / "doc.md").write_text("# nothing generated here\n")
        return ["--check", str(folder / "doc.md")]
    if what == "both":
        return [str(folder), "--check", "README.md"]
    return []  # nothing at all


@pytest.mark.parametrize(
    "what", ["missing", "json", "rows", "trials", "gzip", "no-block", "both", "none"]
)
def test_bad_input_is_one_line_and_exit_2(what, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        report.main(_damaged(tmp_path, what))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("python -m wheelleg_mjx.report: error:")


def test_command_line():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "wheelleg_mjx.report",
            "benchmarks/results/reproduce-h200-2026-12-13",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "| 0.01 | 4 seeds | median 0 (0-0) of 512 |" in r.stdout
