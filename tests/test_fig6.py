"""Fig. 6 over seeds: reproduction folders (per-run checkpoints and stacked ones), parallel
evaluation, the summary over seeds, the plot, and bad input."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wheelleg_mjx import env as E
from wheelleg_mjx import evaluate as ev
from wheelleg_mjx import fig6, nrbf, rollout, runner
from wheelleg_mjx import train as T

pytest.importorskip("matplotlib", reason="the plot needs matplotlib (extra 'plot')")

FAST = ["--max-trial-time", "0.9", "--obstacles", "beams"]  # 3 decisions on 2 cases


def _state(weights, trials, seed: int) -> rollout.TrainState:
    opt = nrbf.make_optimizer(E.EnvConfig().learner)
    w = jnp.asarray(weights)
    return rollout.TrainState(
        w, opt.init(w), jnp.int32(trials), jax.random.PRNGKey(seed), jnp.int32(trials // 4)
    )


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[str, pathlib.Path]:
    """A serial reproduction (results.json, seed-0/ and seed-1/ with two checkpoints each) and
    an MJX one (results.json, one stacked checkpoint of the two runs), from initial weights."""
    root = tmp_path_factory.mktemp("fig6")
    cfg = T.TrainConfig()
    grid = nrbf.make_grid(cfg.env.learner.force_scale)
    w0 = np.asarray(E.initial_weights(cfg.env, grid.centres.shape[0]))
    runs = [{"temperature": 0.01, "seed": 0}, {"temperature": 0.01, "seed": 1}]
    results = json.dumps({"config": cfg.to_json(), "runs": runs, "rounds": []})
    serial = root / "serial"
    serial.mkdir()
    (serial / "results.json").write_text(results)
    for seed in (0, 1):
        run = serial / f"seed-{seed}"
        run.mkdir()
        (run / T.CONFIG_FILE).write_text(json.dumps(dataclasses.replace(cfg, seed=seed).to_json()))
        mngr = runner.checkpointer(run)
        for trials in (4, 8):
            runner.save_checkpoint(mngr, _state(w0, trials, seed))
    mjx = root / "mjx"
    mjx.mkdir()
    (mjx / "results.json").write_text(results)
    stacked = jax.tree.map(lambda *x: jnp.stack(x), _state(w0, 4, 0), _state(w0 * 0.5, 4, 1))
    runner.save_checkpoint(runner.checkpointer(mjx), stacked, step=1)
    return {"serial": serial, "mjx": mjx, "root": root}


def _data(folder: pathlib.Path) -> dict:
    return json.loads((folder / fig6.DATA_FILE).read_text())


def test_fig6_over_the_seeds_of_a_serial_reproduction(folders, capsys):
    serial = folders["serial"]
    assert fig6.main(["--run", str(serial), *FAST, "--jobs", "1"]) == 0
    assert (serial / fig6.PLOT_FILE).stat().st_size > 10_000
    data = _data(serial)
    points = data["points"]
    assert [(p["seed"], p["trials"]) for p in points] == [(s, t) for s in (0, 1) for t in (0, 4, 8)]
    assert {p["temperature"] for p in points} == {0.01}
    for p in points:
        assert set(p["obstacles"]) == {"beam heap"}
        assert p["obstacles"]["beam heap"]["cases"] == 2  # both mirror sides
        assert [c["stage"] for c in p["cases"]] == ["start", "start"]  # 0.9 s: still at home
    (rows,) = data["summary"]["0.01"].values()
    assert [(r["trials"], r["runs"], r["crossed_share"]) for r in rows] == [
        (0, 2, 0.0),
        (4, 2, 0.0),
        (8, 2, 0.0),
    ]
    # every checkpoint holds the starting weights: one greedy trial, seed after seed
    assert len({p["obstacles"]["beam heap"]["mean_reward"] for p in points}) == 1
    assert rows[0]["min"] == rows[0]["mean"] == rows[0]["max"]


def test_parallel_jobs_give_the_same_points(folders):
    """Two spawned processes, one checkpoint per task: the same numbers as this process (one
    case, so that each process compiles one scene)."""
    (case,) = [c for c in ev.paper_suite() if c.scene == "beams" and not dict(c.options)["mirror"]]
    run = [folders["serial"]]
    one = fig6.collect(run, [case], max_trial_time=0.9, log=lambda s: None, jobs=1)
    two = fig6.collect(run, [case], max_trial_time=0.9, log=lambda s: None, jobs=2)
    assert len(one) == 6 and two == one


def test_fig6_of_a_stacked_mjx_reproduction(folders):
    mjx = folders["mjx"]
    assert fig6.main(["--run", str(mjx), *FAST, "--jobs", "1"]) == 0
    points = _data(mjx)["points"]
    assert [(p["run"].split()[-1], p["trials"]) for p in points] == [
        ("0", 0),
        ("0", 4),
        ("1", 0),
        ("1", 4),
    ]
    assert fig6.main(["--run", str(mjx), "--replot"]) == 0


def test_plot_from_points(tmp_path):
    """Points of two temperatures, two seeds each: two panels, the spread shaded."""

    def point(seed, t, trials, reward, crossed):
        beams = {"mean_reward": reward / 2, "success_rate": 0.0, "crossed": False}
        track = {"mean_reward": reward, "success_rate": float(crossed), "crossed": crossed}
        obstacles = {"training track": track, "beam heap": beams}
        return {"run": f"r{seed}", "seed": seed, "temperature": t, "trials": trials,
                "obstacles": obstacles}  # fmt: skip

    points = [point(s, t, n, 0.01 * n / 256 + 0.001 * s, n > 256 and s == 0) for t in (0.01, 0.003)
              for s in (0, 1) for n in (0, 256, 512)]  # fmt: skip
    summary = fig6.over_seeds(points)
    assert set(summary) == {"0.01", "0.003"}
    last = summary["0.01"]["training track"][-1]
    assert (last["trials"], last["runs"], last["crossed_share"]) == (512, 2, 0.5)
    assert last["min"] == pytest.approx(0.02) and last["max"] == pytest.approx(0.021)
    out = tmp_path / "fig6.png"
    fig6.plot(points, out)
    assert out.stat().st_size > 10_000


def test_summarise_each_obstacle_over_its_cases():
    rows = [
        {"scene": "training", "options": {"yaw": 0.0}, "mean_reward": 0.1, "success": True},
        {"scene": "training", "options": {"yaw": 15.0}, "mean_reward": 0.3, "success": False},
        {"scene": "cylinder", "options": {"angle": 20.0}, "mean_reward": 0.2, "success": True},
    ]
    s = fig6.summarise(rows)
    assert s["training track"]["mean_reward"] == pytest.approx(0.2)
    assert s["training track"]["success_rate"] == 0.5 and not s["training track"]["crossed"]
    assert s["cylinder at 20°"]["success_rate"] == 1.0 and s["cylinder at 20°"]["crossed"]


def _bad(folders: dict[str, pathlib.Path], tmp_path: pathlib.Path, what: str) -> list[str]:
    import shutil

    if what == "no folder":
        return ["--run", str(tmp_path / "nowhere")]
    if what == "no run folder":
        shutil.copytree(folders["serial"], tmp_path / "r")
        shutil.rmtree(tmp_path / "r" / "seed-1")
        return ["--run", str(tmp_path / "r")]
    if what == "damaged results":
        shutil.copytree(folders["serial"], tmp_path / "r")
        (tmp_path / "r" / "results.json").write_text("{")
        return ["--run", str(tmp_path / "r")]
    if what == "damaged checkpoint":
        shutil.copytree(folders["serial"], tmp_path / "r")
        for f in (tmp_path / "r" / "seed-0" / "checkpoints").rglob("*"):
            if f.is_file():
                f.write_bytes(b"\x00garbage")
        return ["--run", str(tmp_path / "r"), *FAST]
    if what == "too few stacked runs":
        shutil.copytree(folders["mjx"], tmp_path / "r")
        results = json.loads((tmp_path / "r" / "results.json").read_text())
        results["runs"].append({"temperature": 0.01, "seed": 2})
        (tmp_path / "r" / "results.json").write_text(json.dumps(results))
        return ["--run", str(tmp_path / "r"), *FAST]
    if what == "replot without data":
        return ["--run", str(tmp_path), "--replot"]
    run = ["--run", str(folders["serial"])]
    return {
        "jobs 0": [*run, "--jobs", "0"],
        "obstacles": [*run, "--obstacles", "moon"],
        "trial time": [*run, "--max-trial-time", "0"],
    }[what]


@pytest.mark.parametrize(
    "what",
    [
        "no folder",
        "no run folder",
        "damaged results",
        "damaged checkpoint",
        "too few stacked runs",
        "replot without data",
        "jobs 0",
        "obstacles",
        "trial time",
    ],
)
def test_bad_input_is_one_line_and_exit_2(folders, tmp_path, what, capsys):
    with pytest.raises(SystemExit) as e:
        fig6.main(_bad(folders, tmp_path, what))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("python -m wheelleg_mjx.fig6: error:")
