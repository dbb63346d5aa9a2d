"""Many seeds in one program: each seed is the single-seed trainer's run; resume; the CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_train import CONFIG, assert_one_line_error, run_cli

from wheelleg_mjx import env as E
from wheelleg_mjx import reproduce as R
from wheelleg_mjx import train as T

SEEDS = 2


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    """Two seeds (CONFIG.seed, CONFIG.seed + 1) of CONFIG's two rounds, uninterrupted."""
    out = tmp_path_factory.mktemp("repro")
    results = R.reproduce(CONFIG, SEEDS, out, log=lambda *_: None)
    return out, results


def test_each_seed_is_the_single_seed_run(reproduction, tmp_path):
    out, results = reproduction
    weights = np.load(out / "weights.npy")
    assert weights.shape == (SEEDS, 375, 7)
    assert not np.allclose(weights[0], weights[1]), "two seeds learned the same weights"
    # The second seed, trained alone by the trainer the CLI runs (--seed CONFIG.seed + 1).
    alone = T.train(
        dataclasses.replace(CONFIG, seed=CONFIG.seed + 1), tmp_path, log=lambda *_: None
    )
    np.testing.assert_allclose(weights[1], np.asarray(alone.weights), rtol=1e-4, atol=1e-6)
    rows = [json.loads(x) for x in (tmp_path / T.METRICS_FILE).read_text().splitlines()]
    train_rows = [r for r in rows if r["kind"] == "train"]
    assert len(results["rounds"]) == len(train_rows) == 2
    for mine, theirs in zip(results["rounds"], train_rows, strict=True):
        seed1 = mine["per_seed"][1]
        for key in ("trials_done", "outcomes", "updates", "action_usage"):
            assert seed1[key] == theirs[key], key
        assert seed1["mean_reward"] == pytest.approx(theirs["mean_reward"], rel=1e-4, abs=1e-7)
    # The greedy evaluation: the trainer's evaluation round, one outcome per yaw and seed.
    g = results["greedy"]
    assert g["yaws"] == pytest.approx(list(np.linspace(0, CONFIG.env.yaw_max, CONFIG.num_envs)))
    assert g["trials_done_per_seed"] == [4, 4]
    for counts in g["outcomes_per_seed"]:
        assert sum(counts.values()) == CONFIG.num_envs
    evaluation = [r for r in rows if r["kind"] == "eval"][-1]
    assert g["outcomes_per_seed"][1] == evaluation["outcomes"]


def test_resume_equals_uninterrupted(reproduction, tmp_path):
    out, results = reproduction
    R.reproduce(dataclasses.replace(CONFIG, trials=2), SEEDS, tmp_path, log=lambda *_: None)
    first = json.loads((tmp_path / R.RESULTS_FILE).read_text())
    assert len(first["rounds"]) == 1
    resumed = R.reproduce(CONFIG, SEEDS, tmp_path, resume=True, log=lambda *_: None)
    np.testing.assert_array_equal(np.load(tmp_path / "weights.npy"), np.load(out / "weights.npy"))
    assert len(resumed["rounds"]) == 2
    assert resumed["greedy"]["outcomes_per_seed"] == results["greedy"]["outcomes_per_seed"]


def test_greedy_summary_by_hand():
    outcomes = np.array(
        [
            [E.SUCCESS, E.SUCCESS, E.TIMEOUT, E.LATERAL, E.SUCCESS, E.TIPPED],
            [E.TIMEOUT, E.TIMEOUT, E.TIMEOUT, E.SUCCESS, E.TIMEOUT, E.TIMEOUT],
        ]
    )
    yaws = np.linspace(0.0, 15.0, 6)  # 0, 3, 6, 9, 12, 15: bins [0,5) [5,10) [10,15]
    g = R.greedy_summary(outcomes, yaws, 15.0)
    assert g["success_rate_per_seed"] == pytest.approx([0.5, 1 / 6])
    assert [b["yaw_deg"] for b in g["by_yaw"]] == [[0, 5], [5, 10], [10, 15]]
    assert [b["success_rate_per_seed"] for b in g["by_yaw"]] == [[1.0, 0.0], [0.0, 0.5], [0.5, 0]]
    assert g["outcomes_per_seed"][0] == {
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
        (["--resume", "/nonexistent/run"], "no results.json there"),
    ],
)
def test_cli_rejects_bad_input_in_one_line(args, message):
    assert_one_line_error(run_cli(*args, module="wheelleg_mjx.reproduce", timeout=120), message)
