"""Many runs in one program: each (temperature, seed) is the single trainer's run; resume; CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_train import CONFIG, assert_one_line_error, run_cli

from wheelleg_mjx import env as E
from wheelleg_mjx import report, rollout, runner, symmetry
from wheelleg_mjx import reproduce as R
from wheelleg_mjx import train as T
from wheelleg_mjx.policy import load_policy

# A second temperature next to CONFIG's, far enough from it that the runs' few learning
# decisions (0.9 s trials) explore differently: at t = 1 action 1 is drawn 16% of the time.
OTHER_T = 1.0
RUNS = R.make_runs([CONFIG.env.learner.temperature, OTHER_T], CONFIG.seed, 2)


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    """Two temperatures × two seeds of CONFIG's two chunks, uninterrupted."""
    out = tmp_path_factory.mktemp("repro")
    results = R.reproduce(CONFIG, RUNS, out, log=lambda *_: None)
    return out, results


def _run_folders(out):
    return sorted((out / runner.RUNS_DIR).iterdir())


def test_runs_are_temperature_major_with_the_same_seeds():
    t0 = CONFIG.env.learner.temperature
    s = CONFIG.seed
    assert RUNS == [R.Run(t0, s), R.Run(t0, s + 1), R.Run(OTHER_T, s), R.Run(OTHER_T, s + 1)]


def _mirror_pairs(usage: list[int]) -> list[int]:
    """Action counts with each action and its mirror (``symmetry.ACTION_MIRROR``) together.

    An action picked in the symmetric frame of eq. (7) is mirrored where β < 0. On the
    straight track β is 0 up to rounding at the home pose, so which action of a mirror pair
    the robot takes there depends on how XLA compiled the program (the stacked one or the
    single one); its update in the symmetric frame is the same, as the weights show."""
    together = [0] * len(usage)
    for a, n in enumerate(usage):
        together[min(a, symmetry.ACTION_MIRROR[a])] += n
    return together


def test_each_run_is_the_single_trainer_run(reproduction, tmp_path):
    out, results = reproduction
    weights = np.load(out / "weights.npy")
    assert weights.shape == (len(RUNS), 375, 7)
    assert not np.allclose(weights[2], weights[3]), "two seeds learned the same weights"
    assert not np.allclose(weights[1], weights[3]), "two temperatures learned the same weights"
    # The last run (OTHER_T, seed + 1), trained alone by the trainer the CLI runs.
    run = RUNS[-1]
    learner = dataclasses.replace(CONFIG.env.learner, temperature=run.temperature)
    alone_config = dataclasses.replace(
        CONFIG, seed=run.seed, env=dataclasses.replace(CONFIG.env, learner=learner)
    )
    alone = T.train(alone_config, tmp_path, log=lambda *_: None)
    np.testing.assert_allclose(weights[-1], np.asarray(alone.weights), rtol=1e-4, atol=1e-6)
    rows = [json.loads(x) for x in (tmp_path / T.METRICS_FILE).read_text().splitlines()]
    train_rows = [r for r in rows if r["kind"] == "train"]
    assert len(results["chunks"]) == len(train_rows) == 2
    for mine, theirs in zip(results["chunks"], train_rows, strict=True):
        last = mine["per_run"][-1]
        for key in ("trials_done", "outcomes", "updates"):
            assert last[key] == theirs[key], key
        assert _mirror_pairs(last["action_usage"]) == _mirror_pairs(theirs["action_usage"])
        assert last["mean_reward"] == pytest.approx(theirs["mean_reward"], rel=1e-4, abs=1e-7)
    # The greedy evaluation: the trainer's, one outcome per yaw and run.
    g = results["greedy"]
    assert g["yaws"] == pytest.approx(list(np.linspace(0, CONFIG.env.yaw_max, CONFIG.num_envs)))
    assert g["trials_done_per_run"] == [4] * len(RUNS)
    for counts in g["outcomes_per_run"]:
        assert sum(counts.values()) == CONFIG.num_envs
    evaluation = [r for r in rows if r["kind"] == "eval"][-1]
    assert g["outcomes_per_run"][-1] == evaluation["outcomes"]
    # Each run wrote what train writes, in its own folder: the same rows as the summary's.
    for i, (r, folder) in enumerate(zip(RUNS, _run_folders(out), strict=True)):
        assert folder.name == r.folder(i)
        saved = T.TrainConfig.from_json(json.loads((folder / T.CONFIG_FILE).read_text()))
        assert saved == r.config(CONFIG)
        np.testing.assert_array_equal(load_policy(folder / "policy.npz").weights, weights[i])
        assert (folder / T.CHECKPOINT_DIR).is_dir()
        run_rows = [json.loads(x) for x in (folder / T.METRICS_FILE).read_text().splitlines()]
        assert [x["kind"] for x in run_rows] == ["train", "train", "eval"]
        assert [x for x in run_rows if x["kind"] == "train"] == [
            rnd["per_run"][i] for rnd in results["chunks"]
        ]
        assert run_rows[-1]["outcomes"] == g["outcomes_per_run"][i]


def test_resume_equals_uninterrupted(reproduction, tmp_path, monkeypatch):
    out, results = reproduction
    # Each run's policy.npz is written with its checkpoint, before the final greedy
    # evaluation: a run stopped there (a device call's time limit) keeps its policy.
    at_evaluation = []

    def spy(trainer, ts, n=None):
        at_evaluation.append(
            [load_policy(f / "policy.npz").weights for f in _run_folders(tmp_path)]
        )
        np.testing.assert_array_equal(np.stack(at_evaluation[-1]), np.asarray(ts.weights))
        return rollout.greedy_evaluation(trainer, ts, n)

    monkeypatch.setattr(runner, "greedy_evaluation", spy)
    R.reproduce(dataclasses.replace(CONFIG, trials=2), RUNS, tmp_path, log=lambda *_: None)
    monkeypatch.undo()
    assert len(at_evaluation) == 1 and len(at_evaluation[0]) == len(RUNS)
    first = json.loads((tmp_path / R.RESULTS_FILE).read_text())
    assert len(first["chunks"]) == 1
    resumed = R.reproduce(CONFIG, RUNS, tmp_path, resume=True, log=lambda *_: None)
    np.testing.assert_array_equal(np.load(tmp_path / "weights.npy"), np.load(out / "weights.npy"))
    assert len(resumed["chunks"]) == 2
    assert resumed["greedy"]["outcomes_per_run"] == results["greedy"]["outcomes_per_run"]


def test_a_run_that_has_completed_its_trials_waits_for_the_others(reproduction, tmp_path):
    """Stacked runs stop together, at the chunk in which the last one reaches the trials: a run
    that got there earlier keeps its state (and writes no row), the others train on as they
    would alone."""
    out, _ = reproduction
    first = tmp_path / "first"
    runner.train(dataclasses.replace(CONFIG, trials=2), first, log=lambda *_: None, runs=RUNS)
    trainer = rollout.make_trainer(CONFIG)
    template = rollout.stack([rollout.init_train_state(trainer, 0)] * len(RUNS))
    robots = rollout.stack([rollout.waiting_robots(trainer)] * len(RUNS))
    ts, robots = runner.restore_checkpoint(first, template, robots)
    assert np.asarray(ts.trials_done).tolist() == [2] * len(RUNS)
    # Run 0 as if it had completed its 4 trials already.
    ts = ts._replace(trials_done=ts.trials_done.at[0].set(CONFIG.trials))
    resumed = tmp_path / "resumed"
    runner.save_checkpoint(runner.checkpointer(resumed), ts, robots, step=1)
    rows = []
    final = runner.train(
        CONFIG,
        resumed,
        resume=True,
        log=lambda *_: None,
        progress_fn=lambda ts, r, dt: rows.append(r),
        runs=RUNS,
    )
    assert len(rows) == 1 and rows[0][0] is None and all(r is not None for r in rows[0][1:])
    np.testing.assert_array_equal(np.asarray(final.weights[0]), np.asarray(ts.weights[0]))
    assert np.asarray(final.chunk).tolist() == [1, 2, 2, 2]
    weights = np.load(out / "weights.npy")  # the uninterrupted runs
    np.testing.assert_array_equal(np.asarray(final.weights[1:]), weights[1:])


def _key_paths(tree, prefix=""):
    """Every key of nested dicts (a list's items read through its first), as paths."""
    if isinstance(tree, dict):
        paths = set()
        for k, v in tree.items():
            paths |= {f"{prefix}/{k}"} | _key_paths(v, f"{prefix}/{k}")
        return paths
    if isinstance(tree, list) and tree:
        return _key_paths(tree[0], f"{prefix}[]")
    return set()


def test_serial_backend_writes_the_mjx_backends_keys(reproduction, tmp_path):
    """reproduce --backend serial: results.json has every key of the MJX backend's, with the
    same meaning, so that one reader and one learning curve serve both."""
    from test_serial_run import serial_reproduction

    from wheelleg_mjx import serial as S

    _, mjx = reproduction
    config = S.serial_config(CONFIG.env, trials=2, seed=CONFIG.seed, checkpoint_every=1)
    runs = R.make_runs([CONFIG.env.learner.temperature], CONFIG.seed, 1)
    serial = serial_reproduction(tmp_path, runs, config, CONFIG.num_envs)
    missing = _key_paths(mjx) - _key_paths(serial)
    assert not missing, sorted(missing)
    assert serial["backend"] == "serial" and serial["runs"] == [dataclasses.asdict(runs[0])]
    assert [r["per_run"][0]["trials_done"] for r in serial["chunks"]] == [1, 2]
    g = serial["greedy"]
    assert g["yaws"] == mjx["greedy"]["yaws"] and g["trials_done_per_run"] == [2]
    for side in (g, g["mirrored"]):
        assert sum(side["outcomes_per_run"][0].values()) == CONFIG.num_envs
    assert g["paper_suite"]["cases"] == ["beams"] and len(g["paper_suite"]["success_per_run"]) == 1
    assert [[c["case"] for c in cases] for cases in g["paper_per_run"]] == [["beams"]]
    curve = R.learning_curve(serial)
    np.testing.assert_array_equal(curve[CONFIG.env.learner.temperature]["trials"], [1, 2])
    T.TrainConfig.from_json(serial["config"])  # evaluate --run reads it
    (tmp_path / R.RESULTS_FILE).write_text(json.dumps(serial))
    (row,) = report.run_rows(
        tmp_path, report.load_results(tmp_path)
    )  # the docs' tables read it too
    assert row["trials"] == 2 and row["paper"][1] == 1 and row["side"][1] == CONFIG.num_envs


def test_greedy_summary_by_hand():
    outcomes = np.array(
        [
            [E.SUCCESS, E.SUCCESS, E.TIMEOUT, E.LATERAL, E.SUCCESS, E.TIPPED],
            [E.TIMEOUT, E.TIMEOUT, E.TIMEOUT, E.SUCCESS, E.TIMEOUT, E.TIMEOUT],
        ]
    )
    yaws = np.linspace(0.0, 15.0, 6)  # 0, 3, 6, 9, 12, 15: bins [0,5) [5,10) [10,15]
    g = R.greedy_summary(outcomes, yaws, 15.0)
    assert g["success_rate_per_run"] == pytest.approx([0.5, 1 / 6])
    assert [b["yaw_deg"] for b in g["by_yaw"]] == [[0, 5], [5, 10], [10, 15]]
    assert [b["success_rate_per_run"] for b in g["by_yaw"]] == [[1.0, 0.0], [0.0, 0.5], [0.5, 0]]
    assert g["outcomes_per_run"][0] == {
        "success": 3,
        "lateral": 1,
        "tipped": 1,
        "timeout": 1,
        "blowup": 0,
    }


@pytest.mark.parametrize(
    "args, message",
    [
        (["--seeds", "0"], "--seeds must be a positive integer"),
        (["--seeds", "two"], "invalid int value"),
        (["--num-envs", "-3"], "--num-envs must be a positive integer"),
        (["--temperatures", "0.01,x"], "--temperatures must be comma-separated numbers"),
        (["--temperatures", "0.01,-1"], "--temperatures must be numbers >= 0"),
        (["--temperatures", "0.01,0.01"], "--temperatures repeats a value"),
        (["--resume", "/nonexistent/run"], "no results.json there"),
    ],
)
def test_cli_rejects_bad_input_in_one_line(args, message):
    assert_one_line_error(run_cli(*args, module="wheelleg_mjx.reproduce", timeout=120), message)


def test_progress_prints_one_line_per_report_for_all_runs(capsys):
    # Under the vmap over runs the callback runs once per run; one line sums their robots.
    progress = runner.DecisionPrinter(interval=0.0, group=2)
    for k, running, trials in ((10, 3, 5), (10, 4, 6), (20, 1, 7), (20, 0, 8)):
        progress(k, 200, running, trials)
    runner.DecisionPrinter(interval=0.0)(30, 200, 5, 9)  # a single run
    assert capsys.readouterr().err.splitlines() == [
        "  ... decision 10/200 of the chunk, 7 robots running, 11 trials completed",
        "  ... decision 20/200 of the chunk, 1 robots running, 15 trials completed",
        "  ... decision 30/200 of the chunk, 5 robots running, 9 trials completed",
    ]


def test_progress_is_rate_limited_but_shows_each_chunks_first_and_last_decision(capsys):
    progress = runner.DecisionPrinter(interval=3600.0)
    for k in (1, 2, 3, 200, 1, 2, 200):  # two chunks of 200 decisions
        progress(k, 200, 4, 0)
    lines = capsys.readouterr().err.splitlines()
    assert [line.split()[2] for line in lines] == ["1/200", "200/200", "1/200", "200/200"]


def test_learning_curve_by_hand(tmp_path):
    """Mean and spread over seeds of the training success, per temperature; the PNG is drawn.
    A run without a row (it had completed its trials) is left out of that chunk's mean."""
    runs = [{"temperature": t, "seed": k} for t in (0.01, 0.003) for k in (0, 1)]
    rates = [(0.0, 0.2, 0.0, 0.0), (0.4, 0.6, 0.1, 0.3), (None, 0.8, 0.5, 0.5)]  # chunks × runs
    chunks = [
        {
            "per_run": [
                None if r is None else {"success_rate": r, "trials_done": 256 * (i + 1)}
                for r in row
            ]
        }
        for i, row in enumerate(rates)
    ]
    results = {"runs": runs, "chunks": chunks,
               "greedy": {"success_rate_both_sides_per_run": [0.5, 0.7, 0.0, 0.2]}}  # fmt: skip
    c = R.learning_curve(results)
    assert list(c) == [0.01, 0.003]
    np.testing.assert_allclose(c[0.01]["trials"], [256, 512, 768])
    np.testing.assert_allclose(c[0.01]["mean"], [0.1, 0.5, 0.8])
    np.testing.assert_allclose(c[0.01]["sd"], [0.1, 0.1, 0.0])
    np.testing.assert_allclose(c[0.003]["mean"], [0.0, 0.2, 0.5])
    np.testing.assert_allclose(c[0.003]["runs"], [[0.0, 0.1, 0.5], [0.0, 0.3, 0.5]])
    pytest.importorskip("matplotlib", reason="the plot needs matplotlib (extra 'plot')")
    png = tmp_path / R.CURVE_FILE
    assert R.plot_learning_curve(results, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # runs whose folders recorded no chunk (no metrics.jsonl): nothing drawn, no error
    empty = tmp_path / "empty.png"
    assert not R.plot_learning_curve({**results, "chunks": []}, empty)
    assert not empty.exists()
