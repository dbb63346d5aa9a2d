"""The serial trainer's run folder: every output of ``train --out``, resume bit for bit (also
after a kill), and the ``train``, ``serial`` and ``reproduce`` command lines on the serial
backend. Trials of three decisions; the trainers of one config share their compiled steps."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
from test_train import assert_one_line_error, run_cli

from wheelleg_mjx import env as E
from wheelleg_mjx import evaluate as ev
from wheelleg_mjx import nrbf, runner
from wheelleg_mjx import reproduce as R
from wheelleg_mjx import serial as S
from wheelleg_mjx import serial_reproduce as SR
from wheelleg_mjx import train as T
from wheelleg_mjx.policy import load_policy
from wheelleg_mjx.rollout import ChunkMetrics, TrainState

LEARNER = dataclasses.replace(E.EnvConfig().learner, max_trial_time=0.9, eval_trial_time=0.9)
ENV = dataclasses.replace(E.EnvConfig(), learner=LEARNER)
CONFIG = S.serial_config(ENV, trials=4, seed=3, checkpoint_every=2)
EVAL_TIME = 0.3  # s: one greedy decision


def _lines(path):
    return path.read_text().splitlines()


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """CONFIG's four trials, uninterrupted."""
    out = tmp_path_factory.mktemp("straight")
    return out, S.train(CONFIG, out, log=lambda *_: None)


def test_run_folder_holds_what_train_writes(straight):
    out, trainer = straight
    assert T.TrainConfig.from_json(json.loads((out / T.CONFIG_FILE).read_text())) == CONFIG
    assert CONFIG.backend == "serial" and CONFIG.num_envs == 1
    rows = [json.loads(x) for x in _lines(out / T.METRICS_FILE)]
    # The MJX runner's keys, from its own row writer.
    ones = ChunkMetrics(*(np.ones(n, int) for n in (1, 6, 1, 1, 7, 7, 1, 1, 1, 1, 1, 1)))
    row = runner.metrics_row("train", trainer.state, jax.tree.map(np.squeeze, ones), 1, CONFIG)
    keys = set(row)
    assert [r["kind"] for r in rows] == ["train", "train"] and set(rows[0]) == keys
    assert [(r["trials_done"], r["trials"]) for r in rows] == [(2, 2), (4, 2)]
    assert rows[1]["alpha"] == pytest.approx(0.5 * 0.997**4, rel=1e-5)
    for r in rows:
        assert sum(r["outcomes"].values()) == 2 and sum(r["action_usage"]) == r["updates"] > 0
        assert sum(r["action_usage_away_from_obstacles"]) <= r["updates"]
    trials = [json.loads(x) for x in _lines(out / S.TRIALS_FILE)]
    assert [t["trial"] for t in trials] == [1, 2, 3, 4]
    # Every checkpoint, as evaluate and fig6 read them.
    assert ev.checkpoint_steps(out) == [0, 2, 4]
    config = ev.run_config(out)
    (last,), done = ev.checkpoint_policies(out, config, 4)
    assert done == [4]
    np.testing.assert_array_equal(last.weights, load_policy(out).weights)
    np.testing.assert_array_equal(last.weights, np.asarray(trainer.weights, np.float64))
    (first,), done = ev.checkpoint_policies(out, config, 0)
    assert done == [0]
    np.testing.assert_array_equal(first.weights, ev.initial_policy(config).weights)


def _metrics(folder):
    rows = [json.loads(x) for x in _lines(folder / T.METRICS_FILE)]
    return [(r["trials_done"], r["successes"], r["updates"], r["action_usage"]) for r in rows]


def _same_run(a, b):
    """Two run folders hold the same trials, weights, checkpoints and metrics (wall time aside)."""
    assert (a / S.TRIALS_FILE).read_text() == (b / S.TRIALS_FILE).read_text()
    np.testing.assert_array_equal(load_policy(a).weights, load_policy(b).weights)
    assert ev.checkpoint_steps(a) == ev.checkpoint_steps(b)
    lp = ENV.learner
    w = E.initial_weights(ENV, nrbf.make_grid(lp.force_scale).centres.shape[0])
    template = TrainState(w, nrbf.make_optimizer(lp).init(w), 0, jax.random.PRNGKey(0), 0)
    sa, sb = (runner.restore_checkpoint(x, template)[0] for x in (a, b))
    for name, x, y in zip(sa._fields, sa, sb, strict=True):
        for u, v in zip(jax.tree.leaves(x), jax.tree.leaves(y), strict=True):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v), err_msg=name)
    assert _metrics(a) == _metrics(b)


def test_resume_equals_uninterrupted(straight, tmp_path):
    out, _ = straight
    S.train(dataclasses.replace(CONFIG, trials=2), tmp_path, log=lambda *_: None)
    assert ev.checkpoint_steps(tmp_path) == [0, 2]
    S.train(CONFIG, tmp_path, resume=True, log=lambda *_: None)
    _same_run(out, tmp_path)


def test_resume_after_a_kill_is_bit_identical(tmp_path):
    """A serial run killed after its first checkpoint, resumed: the run never stopped."""
    flags = ["--trials", "6", "--max-trial-time", "3", "--checkpoint-every", "2", "--seed", "1"]
    killed, straight = tmp_path / "killed", tmp_path / "straight"
    cmd = [sys.executable, "-m", "wheelleg_mjx.serial", *flags, "--out", str(killed)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not (killed / T.CHECKPOINT_DIR / "2").is_dir() and proc.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint after 300 s"
        time.sleep(0.005)
    proc.kill()
    assert proc.wait() == -9, "the run ended before it could be killed"
    assert ev.checkpoint_steps(killed)[-1] < 6
    r = run_cli("--resume", str(killed), module="wheelleg_mjx.serial")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "resumed" in r.stdout and r.stdout.strip().splitlines()[-1].startswith("6 trials in")
    r = run_cli(*flags, "--out", str(straight), module="wheelleg_mjx.serial")
    assert r.returncode == 0, r.stderr[-2000:]
    _same_run(killed, straight)
    assert ev.checkpoint_steps(killed) == [0, 2, 4, 6]


def test_auto_backend_is_mjx_on_an_accelerator_and_serial_on_a_cpu(monkeypatch):
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    backend, why = T.choose_backend("auto")
    assert backend == "mjx" and "gpu" in why and "--backend serial" in why
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    backend, why = T.choose_backend("auto")
    assert backend == "serial" and "no accelerator" in why and "--backend mjx" in why
    assert T.choose_backend("mjx")[0] == "mjx" and T.choose_backend("serial")[0] == "serial"


@pytest.fixture(scope="module")
def train_cli_run(tmp_path_factory):
    """``train`` on a CPU-only machine with the default backend: the serial trainer, then its
    greedy policy on (here) one of the paper's cases."""
    out = tmp_path_factory.mktemp("cli") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(jax, "default_backend", lambda: "cpu")
        mp.setattr(ev, "paper_suite", lambda seed=0: [ev.Case.of("beams", seed)])
        r = run_cli(
            *("--trials", "2", "--max-trial-time", "0.9", "--checkpoint-every", "1"),
            *("--num-envs", "8", "--eval-trial-time", str(EVAL_TIME), "--out", str(out)),
        )
    return out, r


def test_train_cli_runs_the_serial_backend_on_a_cpu(train_cli_run):
    out, r = train_cli_run
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("backend: serial (JAX found no accelerator")
    assert "--backend mjx" in lines[0]
    warnings = [x for x in r.stderr.splitlines() if x.startswith("warning")]
    assert len(warnings) == 1 and "--num-envs does not apply" in warnings[0]
    assert any(x.startswith("policy: learned") for x in lines)
    assert lines[-1].endswith("/1 cases crossed (mean reward in m²/s², eq. (4))")
    (row,) = [json.loads(x) for x in _lines(out / S.GREEDY_PAPER_FILE)]
    assert row["case"] == "beams" and row["time_s"] == pytest.approx(EVAL_TIME)
    assert ev.checkpoint_steps(out) == [0, 1, 2]


def test_evaluate_and_resume_read_a_serial_train_run(train_cli_run, capsys):
    out, _ = train_cli_run
    argv = ["--run", str(out), "--scene", "beams", "--max-trial-time", str(EVAL_TIME), "--json"]
    assert ev.main(argv) == 0
    assert json.loads(capsys.readouterr().out)["time_s"] == pytest.approx(EVAL_TIME)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ev, "paper_suite", lambda seed=0: [ev.Case.of("beams", seed)])
        r = run_cli("--resume", str(out), "--trials", "3", "--eval-trial-time", str(EVAL_TIME))
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith(f"backend: serial (the run in {out} was trained with it)")
    assert len(_lines(out / S.TRIALS_FILE)) == 3 and ev.checkpoint_steps(out) == [0, 1, 2, 3]
    assert_one_line_error(run_cli("--resume", str(out), "--backend", "mjx"), "a serial run")


@pytest.mark.parametrize(
    "module, args, message",
    [
        ("train", ["--backend", "foo"], "invalid choice: 'foo'"),
        ("train", ["--backend", "serial", "--checkpoint-every", "0"], "--checkpoint-every must"),
        ("train", ["--backend", "serial", "--eval-trial-time", "0"], "--eval-trial-time must"),
        ("serial", ["--checkpoint-every", "0"], "--checkpoint-every must be a positive integer"),
        ("serial", ["--resume", "/nonexistent/run"], "no config.json there"),
        ("reproduce", ["--backend", "foo"], "invalid choice: 'foo'"),
        ("reproduce", ["--backend", "serial", "--jobs", "0"], "--jobs must be a positive integer"),
        ("reproduce", ["--backend", "serial", "--seeds", "0"], "--seeds must be a positive"),
        ("reproduce", ["--backend", "serial", "--resume", "/nonexistent"], "no results.json"),
    ],
)
def test_bad_flags_give_one_line_and_exit_2(module, args, message):
    assert_one_line_error(run_cli(*args, module=f"wheelleg_mjx.{module}"), message)


def test_resume_of_an_mjx_reproduction_as_serial_is_refused(tmp_path):
    (tmp_path / R.RESULTS_FILE).write_text(json.dumps({"config": {}, "runs": []}))
    r = run_cli("--backend", "serial", "--resume", str(tmp_path), module="wheelleg_mjx.reproduce")
    assert_one_line_error(r, "a mjx reproduction, not serial")


def serial_reproduction(out, runs, config, yaws):
    """A serial reproduction of ``runs`` in ``out``, each run trained and evaluated in this
    process (as a worker would; the paper's suite cut to one case): its results.json."""
    folders = SR.prepare(config, runs, out)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ev, "paper_suite", lambda seed=0: [ev.Case.of("beams", seed)])
        for folder in folders:
            SR.run_one(folder, EVAL_TIME, yaws, log=lambda *_: None)
    base = SR.base_results(config, runs, folders, 1, EVAL_TIME)
    return SR.summarise(base, folders, config.env.yaw_max)


def test_run_folders_are_named_by_seed_and_temperature(tmp_path):
    one = R.make_runs([0.01], 3, 2)
    assert [f.name for f in SR.run_folders(tmp_path, one)] == ["seed-3", "seed-4"]
    two = R.make_runs([0.01, 0.05], 3, 1)
    assert [f.name for f in SR.run_folders(tmp_path, two)] == ["seed-3-t0.01", "seed-3-t0.05"]


def test_touching_obstacle_agrees_with_c_mujocos_contacts():
    """At home no wheel touches an obstacle; moved onto one, C MuJoCo finds the contact and so
    does touching_obstacle."""
    import mujoco

    env = E.make_env(ENV)
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    pairs = S.obstacle_pairs(m)
    assert pairs and {o for _, o in pairs} == set(env.obstacle_geoms)

    def place(shift):
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
        d.qpos[:2] += shift
        mujoco.mj_forward(m, d)
        return {c.geom1 for c in d.contact[: d.ncon]} | {c.geom2 for c in d.contact[: d.ncon]}

    assert not place(np.zeros(2)) & set(env.obstacle_geoms)
    assert not S.touching_obstacle(m, d, pairs)
    touched = 0
    for g, o in pairs:  # each robot geom moved onto the middle of each obstacle
        place(np.zeros(2))
        if o in place(m.geom_pos[o][:2] - d.geom_xpos[g][:2]):
            touched += 1
            assert S.touching_obstacle(m, d, pairs), (m.geom(g).name, m.geom(o).name)
    assert touched > 0, "no wheel could be put onto an obstacle"


def test_serial_reproduction_draws_fig6_once(tmp_path):
    """``reproduce --backend serial`` ends with Fig. 6 over its runs' checkpoints (here at 0 and 1
    trials); resuming the finished reproduction does not evaluate them again."""
    from wheelleg_mjx import fig6

    out = tmp_path / "repro"
    flags = ["--backend", "serial", "--seeds", "1", "--jobs", "1", "--trials", "1"]
    flags += ["--checkpoint-every", "1", "--max-trial-time", "0.6", "--eval-trial-time", "0.3"]
    r = run_cli(*flags, "--out", str(out), module="wheelleg_mjx.reproduce")
    assert r.returncode == 0, r.stderr[-2000:]
    points = json.loads((out / fig6.DATA_FILE).read_text())["points"]
    assert [(p["seed"], p["trials"]) for p in points] == [(0, 0), (0, 1)]
    assert set(points[0]["obstacles"]) == {
        "training track", "cylinder at 10°", "cylinder at 20°", "cylinder at 30°", "beam heap"
    }  # fmt: skip
    assert len(points[0]["cases"]) == len(ev.paper_suite()) == 14
    assert f"Fig. 6 in {out / fig6.PLOT_FILE}" in r.stdout
    # one job at a time is not pinned: two reproductions side by side do not share a core
    log = (out / "seed-0" / SR.LOG_FILE).read_text()
    assert f"cores: {sorted(os.sched_getaffinity(0))}" in log
    assert (out / fig6.PLOT_FILE).stat().st_size > 10_000
    r = run_cli("--resume", str(out), module="wheelleg_mjx.reproduce")
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"Fig. 6 already in {out / fig6.DATA_FILE}" in r.stdout
