"""Evaluation in C MuJoCo: the crossing rule per scene, known crossings and failures, the CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wheelleg_mjx import env as E
from wheelleg_mjx import evaluate as ev
from wheelleg_mjx import nrbf, rollout, runner
from wheelleg_mjx import train as T
from wheelleg_mjx.model import scenes
from wheelleg_mjx.params import RobotParams
from wheelleg_mjx.policy import save_policy

RP = RobotParams()
FIELDS = {
    "policy",
    "case",
    "scene",
    "options",
    "seed",
    "success",
    "outcome",
    "distance_m",
    "time_s",
    "mean_reward",
    "actions",
    "stage",
    "end",
    "wall_s",
}


def _wheels(x_front: float, x_rear: float, y: float = 0.0, z: float = RP.wheel_radius):
    """[4, 3] wheel centres FL, FR, RL, RR of a square robot at the given axle positions."""
    h = RP.track / 2
    return np.array(
        [[x_front, y + h, z], [x_front, y - h, z], [x_rear, y + h, z], [x_rear, y - h, z]]
    )


# ----------------------------------------------------------------------------- the crossing rule


def test_cylinder_is_crossed_once_every_wheel_clears_it():
    """Hand geometry: a 0.15 m trunk at 0° lies across x = front axle + 1 m + r; a wheel on
    the ground is clear of it once its centre is r + R beyond the axis."""
    spec = scenes.CylinderSpec(angle=0.0)
    axis = RP.wheelbase / 2 + spec.distance + spec.height / 2
    clear = axis + spec.height / 2 + RP.wheel_radius
    past = scenes.wheels_past_obstacle(spec, _wheels(clear + 0.01, clear + 0.01), RP)
    assert past.all()
    touching = scenes.wheels_past_obstacle(spec, _wheels(clear + 0.6, clear - 0.01), RP)
    np.testing.assert_array_equal(touching, [True, True, False, False])


def test_cylinder_rule_follows_the_angle_and_the_mirror():
    """At 30° the trunk's far side runs further ahead on the left (y > 0) than on the right;
    mirrored, the other way round."""
    x = RP.wheelbase / 2 + 1.0 + 0.075 + 0.15 + 0.05  # just clear on the centreline at 0°
    w = _wheels(x, x - 10.0)  # rear wheels far behind: look at the front pair
    left, right = 0, 1
    at30 = scenes.wheels_past_obstacle(scenes.CylinderSpec(angle=30), w, RP)
    mirrored = scenes.wheels_past_obstacle(scenes.CylinderSpec(angle=30, mirror=True), w, RP)
    # (x - x0)·cos a + y·sin a with y = ±0.18: the left wheel is ahead of the trunk at +30°
    assert at30[left] and not at30[right]
    assert mirrored[right] and not mirrored[left]


def test_beam_heap_is_crossed_beyond_its_furthest_corner():
    """The far corner of the top beam (0.075 m, 1.2 m long, yawed 25°, centred 0.06 m past the
    first) lies at x0 + 0.06 + 0.6·sin 25° + 0.0375·cos 25° from the heap's start."""
    spec = scenes.BeamsSpec()
    s = spec.height
    x0 = RP.wheelbase / 2 + spec.distance + s / 2
    far = x0 + 0.8 * s + 0.6 * math.sin(math.radians(25)) + s / 2 * math.cos(math.radians(25))
    limit = far + RP.wheel_radius
    assert scenes.wheels_past_obstacle(spec, _wheels(limit + 0.5, limit + 0.01), RP).all()
    past = scenes.wheels_past_obstacle(spec, _wheels(limit + 0.5, limit - 0.01), RP)
    np.testing.assert_array_equal(past, [True, True, False, False])


def test_step_rule_is_the_trainers():
    """On the training track the rule is the trainer's own wheels-on-the-step test."""
    spec = scenes.TrainingSpec(yaw=10.0, mirror=True)
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = rng.uniform([2.5, -0.6, 0.0], [5.0, 0.6, 0.4], size=(4, 3))
        np.testing.assert_array_equal(
            scenes.wheels_past_obstacle(spec, w, RP),
            scenes.training_wheels_on_step(spec, 10.0, w, RP),
        )
    with pytest.raises(ValueError, match="no obstacle"):
        scenes.wheels_past_obstacle(scenes.FlatSpec(), w, RP)


def test_training_milestones_by_hand():
    """A robot placed by hand on the training track: its milestones and wheel places."""
    spec = scenes.TrainingSpec()
    far = scenes.training_block_far_x(spec, RP) + RP.wheel_radius  # a wheel is over beyond it
    step = scenes.obstacle_x(spec.step_distance, RP)  # the step's near face at yaw 0
    up = spec.height + RP.wheel_radius
    names = scenes.milestone_names(spec)
    assert names[0] == "start" and names[-1] == "all four wheels on the step"
    placed = [  # (front axle x, rear axle x, front z, rear z) -> stage, wheel places
        ((0.3, -0.3, 0.075, 0.075), 0, "before the block", "before the block"),
        ((far + 0.01, far - 0.1, 0.075, 0.075), 1, "past the block", "at the block"),
        ((step - 0.08, step - 0.66, 0.075, 0.075), 2, "at the step", "past the block"),
        ((step + 0.05, step - 0.53, up + 0.01, 0.075), 4, "on the step", "past the block"),
        ((step + 0.7, step + 0.05, up + 0.01, up + 0.01), 6, "on the step", "on the step"),
    ]
    zones = scenes.zone_names(spec)
    for (xf, xr, zf, zr), stage, front, rear in placed:
        w = _wheels(xf, xr)
        w[:2, 2], w[2:, 2] = zf, zr
        assert scenes.stage_index(spec, w, RP) == stage, (xf, xr)
        assert scenes.stage_index(spec, jnp.asarray(w), RP, xp=jnp) == stage
        where = [zones[z] for z in scenes.wheel_zones(spec, w, RP)]
        assert where == [front, front, rear, rear], (xf, xr)
        np.testing.assert_array_equal(
            scenes.wheel_zones(spec, jnp.asarray(w), RP, xp=jnp), scenes.wheel_zones(spec, w, RP)
        )
    # one front wheel up: the right one, 0.05 m past the face, the left one still at its foot
    w = _wheels(step - 0.08, step - 0.66)
    w[1] = [step + 0.05, -RP.track / 2, up + 0.01]
    assert names[scenes.stage_index(spec, w, RP)] == "a front wheel on the step"
    # the yaw of a batch replaces the spec's: at 15° the right wheels meet the step later
    w = _wheels(step + 0.02, step - 0.5, z=up + 0.01)
    assert scenes.stage_index(spec, w, RP, yaw=0.0) == 4
    assert scenes.stage_index(spec, w, RP, xp=jnp, yaw=jnp.float32(15.0)) == 3


def test_milestones_of_the_other_scenes():
    """Cylinder, beams and step: a front wheel, both, a rear, all four; flat ground: start."""
    for spec in (scenes.CylinderSpec(angle=0.0), scenes.BeamsSpec(), scenes.StepSpec()):
        names = scenes.milestone_names(spec)
        assert len(names) == 5 and names[0] == "start"
        for stage in range(5):  # wheels past the obstacle: none, FL, FL+FR, +RL, all
            past = np.arange(4) < [0, 1, 2, 3, 4][stage]
            w = _wheels(0.0, 0.0)
            w[past] = [20.0, 0.0, 0.3]  # far beyond any obstacle (and above a step)
            assert scenes.stage_index(spec, w, RP) == stage, (spec, stage)
        zones = scenes.zone_names(spec)
        assert [zones[z] for z in scenes.wheel_zones(spec, _wheels(0.3, -0.3), RP)] == [
            zones[0]
        ] * 4
    flat = scenes.FlatSpec()
    assert scenes.milestone_names(flat) == ("start",)
    assert scenes.stage_index(flat, _wheels(5.0, 4.4), RP) == 0
    assert scenes.stage_record(scenes.StepSpec(), 2) == {
        "index": 2,
        "name": "both front wheels on the step",
        "of": 4,
    }


def test_paper_suite_has_five_obstacles_on_both_sides():
    cases = ev.paper_suite()
    assert {c.obstacle for c in cases} >= {
        "cylinder angle=10",
        "cylinder angle=20",
        "cylinder angle=30",
        "beams",
    }
    assert sum(c.scene == "training" for c in cases) == 2 * len(ev.PAPER_YAWS)
    assert sum(dict(c.options).get("mirror", False) for c in cases) == len(cases) // 2


# ----------------------------------------------------------------------------- trials in C MuJoCo


def _config(seconds: float) -> E.EnvConfig:
    c = E.EnvConfig()
    return dataclasses.replace(c, learner=dataclasses.replace(c.learner, max_trial_time=seconds))


@pytest.fixture(scope="module")
def evaluator() -> ev.Evaluator:
    """One evaluator, 25 s trials: each scene's robot is compiled once for the module."""
    return ev.Evaluator(_config(25.0))


def test_rule_crosses_the_training_track_at_yaw_0(evaluator):
    """The hand rule gets all four wheels onto the step at yaw 0 in about 20 s (README)."""
    (r,) = ev.evaluate(ev.baseline("rule"), [ev.Case.of("training", yaw=0.0)], evaluator=evaluator)
    assert r["success"] and r["outcome"] == "success"
    assert 15.0 < r["time_s"] < 25.0
    assert r["distance_m"] > 3.0  # past the step's near face, 3.29 m from the start
    assert sum(r["actions"]) == round(r["time_s"] / 0.3)
    assert r["actions"][0] < sum(r["actions"])  # it used crossing actions
    assert r["stage"] == {"index": 6, "name": "all four wheels on the step", "of": 6}
    assert set(r["end"]["wheels"].values()) == {"on the step"}


def test_rule_crosses_the_training_track_at_yaw_7_5():
    """C2 on the paper's suite: at yaw 7.5° a rear wheel does not climb while it is freed;
    after ``FREE_CAP`` decisions the rule turns the pivot towards it, and the robot crosses
    (43.8 s, docs/evaluation.md)."""
    (r,) = ev.evaluate(ev.baseline("rule"), [ev.Case.of("training", yaw=7.5)], config=_config(50.0))
    assert r["success"], r
    assert r["actions"][5] + r["actions"][6] > 0  # it turned the pivot
    assert r["end"]["x_m"] == pytest.approx(r["distance_m"])  # the robot starts at x = 0


def test_memoryless_rule_forgets_the_rear_wheel_it_was_freeing():
    """The rule keeps freeing a rear wheel while it is still held (f_x below −THRESHOLD/2);
    without its memory it sees only the forces now, where RR's −3 N is not held."""
    from wheelleg_mjx import controller as ctl
    from wheelleg_mjx import experiments as X
    from wheelleg_mjx.serial import StepInfo

    held = StepInfo(0.0, np.array([0.0, 0.0, 0.0, -10.0]), 0.0)
    half_way = StepInfo(0.0, np.array([0.0, 0.0, 0.0, -3.0]), 0.0)
    assert X.THRESHOLD / 2 < 3.0 < X.THRESHOLD
    for memory, then in ((True, ctl.FREE_RR), (False, ctl.ADVANCE)):
        rule = ev.baseline("rule" if memory else "memoryless")(0)
        assert rule(None, None) == ctl.ADVANCE
        assert rule(held, None) == ctl.FREE_RR
        assert rule(half_way, None) == then
        assert rule(None, None) == ctl.ADVANCE and rule(half_way, None) == ctl.ADVANCE


def _probe_actions(evaluator, controller) -> list[int]:
    """Physical actions of ``controller`` on the training track at yaw 0 (25 s)."""
    seen: list[int] = []
    evaluator.run(
        controller, ev.Case.of("training", yaw=0.0), on_decision=lambda r, a: seen.append(a)
    )
    return seen


def test_greedy_with_hysteresis_is_eq3_at_margin_0_and_holds_at_a_large_one(evaluator):
    """benchmarks/greedy_probe.py: at margin 0 and no hold its greedy is evaluate's eq. (3),
    action for action, with a committed learned policy; with a margin larger than any Q-value
    gap it keeps the first learning decision's action for the whole trial; its frozen policy
    with eq. (6)'s draw at t → 0 is eq. (3) too."""
    from test_train import load_script

    from wheelleg_mjx.policy import load_policy

    root = pathlib.Path(__file__).parent.parent
    probe = load_script(root / "benchmarks" / "greedy_probe.py")
    policy = load_policy(root / "benchmarks/results/serial-cpu-2026-12-17/defaults-seed1")
    v0 = evaluator.config.learner.start_speed
    greedy = _probe_actions(evaluator, ev.Greedy(policy, v0))
    assert _probe_actions(evaluator, probe.Sticky(policy, v0, margin=0.0)) == greedy
    assert len(set(greedy)) > 2  # the greedy policy itself switches actions
    sticky = _probe_actions(evaluator, probe.Sticky(policy, v0, margin=10.0))
    first = next(i for i, a in enumerate(sticky) if a != sticky[0]) if len(set(sticky)) > 1 else 0
    assert len(set(sticky[first:])) == 1
    # the frozen policy of --temperature: eq. (6)'s draw, which at t → 0 is eq. (3)
    assert _probe_actions(evaluator, probe.Frozen(policy, v0, 1e-9, seed=0)) == greedy


def test_action_1_alone_fails_the_training_track_and_the_cylinder(evaluator):
    """Always action 1 never gets all four wheels over. On the track (25 s, where the
    README's 40 s run has no wheel up before 38 s) it stalls with its front wheels against
    the step, both rear wheels over the block; 12 s at the cylinder, reached after about 3 s."""
    track, cylinder = ev.Case.of("training", yaw=0.0), ev.Case.of("cylinder", angle=10.0)
    regular = ev.baseline("regular")
    (r_track,) = ev.evaluate(regular, [track], evaluator=evaluator)
    (r_cyl,) = ev.evaluate(regular, [cylinder], evaluator=ev.Evaluator(_config(12.0)))
    for r in (r_track, r_cyl):
        assert not r["success"]
        assert r["actions"][1:] == [0] * 6
    assert r_track["distance_m"] < 3.3  # never past the step's near face
    assert r_track["stage"] == {"index": 2, "name": "rear wheels over the block", "of": 6}
    wheels = r_track["end"]["wheels"]
    assert (wheels["fl"], wheels["fr"]) == ("at the step", "at the step"), wheels
    assert (wheels["rl"], wheels["rr"]) == ("past the block", "past the block"), wheels
    assert r_cyl["stage"]["index"] < r_cyl["stage"]["of"]
    cylinder_axis = RP.wheelbase / 2 + 1.0 + 0.075
    assert r_cyl["distance_m"] < cylinder_axis + 0.075 + RP.wheel_radius  # rear axle not over


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory) -> dict[str, pathlib.Path]:
    """Two tiny "trained" runs: one with a policy.npz, one with two orbax checkpoints only."""
    root = tmp_path_factory.mktemp("runs")
    cfg = T.TrainConfig()
    lp = cfg.env.learner
    grid = nrbf.make_grid(lp.force_scale)
    n = grid.centres.shape[0]
    w = np.random.default_rng(1).normal(size=(n, 7)).astype(np.float32)
    npz = root / "npz"
    npz.mkdir()
    (npz / T.CONFIG_FILE).write_text(json.dumps(cfg.to_json()))
    save_policy(npz, w, grid.centres, grid.widths, lp.force_scale, lp.nu)
    ckpt = root / "ckpt"
    ckpt.mkdir()
    (ckpt / T.CONFIG_FILE).write_text(json.dumps(cfg.to_json()))
    opt = nrbf.make_optimizer(lp)
    mngr = runner.checkpointer(ckpt)
    for step in (1, 2):
        weights = jnp.asarray(w * step)
        ts = rollout.TrainState(
            weights, opt.init(weights), jnp.int32(4 * step), jax.random.PRNGKey(0), jnp.int32(step)
        )
        runner.save_checkpoint(mngr, ts)
    repro = root / "repro"  # a reproduce folder: its config in results.json, runs stacked
    repro.mkdir()
    (repro / "results.json").write_text(json.dumps({"config": cfg.to_json(), "rounds": []}))
    stacked = jnp.stack([jnp.asarray(w), jnp.asarray(-w)])
    ts = rollout.TrainState(
        stacked,
        jax.vmap(opt.init)(stacked),
        jnp.asarray([4, 4], jnp.int32),
        jnp.stack([jax.random.PRNGKey(0)] * 2),
        jnp.asarray([1, 1], jnp.int32),
    )
    runner.save_checkpoint(runner.checkpointer(repro), ts, step=1)
    return {"npz": npz, "ckpt": ckpt, "repro": repro}


def test_checkpoint_policy_is_the_saved_weights(tiny_runs):
    run = tiny_runs["ckpt"]
    assert ev.checkpoint_steps(run) == [1, 2]
    (p,), trials = ev.checkpoint_policies(run, ev.run_config(run), 2)
    assert trials == [8]
    npz = ev.run_policy(tiny_runs["npz"])
    np.testing.assert_allclose(p.weights, 2 * npz.weights, rtol=1e-6)
    np.testing.assert_allclose(ev.run_policy(run).weights, p.weights)
    repro = tiny_runs["repro"]
    (a, b), trials = ev.checkpoint_policies(repro, ev.run_config(repro), 1)
    assert trials == [4, 4]
    np.testing.assert_allclose(b.weights, -a.weights)
    np.testing.assert_allclose(a.weights, npz.weights, rtol=1e-6)


def test_scripts_evaluate_a_run_in_the_state_it_trained_on(tmp_path):
    """benchmarks/greedy_probe.py and greedy_table.py run a policy with its run's config (its
    force filter, grid scale and ν), not the defaults: a policy of another state is garbage;
    a folder with a policy.npz only gets the defaults."""
    from test_train import load_script

    root = pathlib.Path(__file__).parent.parent
    probe = load_script(root / "benchmarks" / "greedy_probe.py")
    cfg = T.TrainConfig()
    lp = dataclasses.replace(cfg.env.learner, force_filter=0.3, force_scale=25.0, nu=50.0)
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, learner=lp))
    (tmp_path / T.CONFIG_FILE).write_text(json.dumps(cfg.to_json()))
    env = probe.config(tmp_path, 30.0)
    assert (env.learner.force_filter, env.learner.force_scale, env.learner.nu) == (0.3, 25, 50)
    assert env.learner.max_trial_time == 30.0
    assert ev.trained_env(tmp_path) == cfg.env
    (tmp_path / T.CONFIG_FILE).unlink()
    assert ev.trained_env(tmp_path) == E.EnvConfig()


def test_cli_json_has_every_field_for_a_run_and_the_baselines(tiny_runs, capsys):
    """A tiny run (policy.npz, then checkpoints only) and the baselines on two scenes."""
    policies = [
        ["--run", str(tiny_runs["npz"])],
        ["--run", str(tiny_runs["ckpt"])],
        ["--policy", "regular"],
        ["--policy", "random"],
        ["--policy", "rule"],
    ]
    rows = []
    for policy in policies:
        for scene in (["--scene", "cylinder", "--angle", "20"], ["--scene", "beams", "--mirror"]):
            code = ev.main([*policy, *scene, "--max-trial-time", "0.9", "--json"])
            assert code == 0
            lines = capsys.readouterr().out.strip().splitlines()
            assert len(lines) == 1
            rows.append(json.loads(lines[0]))
    for r in rows:
        assert set(r) == FIELDS
        assert r["outcome"] in E.OUTCOME_NAMES[1:]
        assert len(r["actions"]) == 7 and sum(r["actions"]) == 3
        assert r["time_s"] == pytest.approx(0.9)
        assert math.isfinite(r["distance_m"]) and math.isfinite(r["mean_reward"])
    (tiny_runs["npz"] / T.CONFIG_FILE).rename(tiny_runs["npz"] / "saved.json")
    try:  # a serial run's folder: policy.npz only, the default config
        assert ev.main(["--run", str(tiny_runs["npz"]), "--scene", "beams", "--json",
                        "--max-trial-time", "0.3"]) == 0  # fmt: skip
        assert json.loads(capsys.readouterr().out)["actions"] == [1, 0, 0, 0, 0, 0, 0]
    finally:
        (tiny_runs["npz"] / "saved.json").rename(tiny_runs["npz"] / T.CONFIG_FILE)
    assert rows[3]["options"] == {"mirror": True}
    assert rows[4]["actions"] == [3, 0, 0, 0, 0, 0, 0]  # regular: action 1 only


def test_cli_table(capsys):
    assert ev.main(["--policy", "regular", "--scene", "step", "--max-trial-time", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "step" in out and "0/1 cases crossed" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["--policy", "rule", "--scene", "flat"],
        ["--policy", "rule", "--scene", "moon"],
        ["--policy", "rule", "--scene", "beams", "--yaw", "5"],
        ["--policy", "rule", "--scene", "cylinder", "--angle", "95"],
        ["--policy", "rule", "--scene", "training", "--yaw", "-3"],
        ["--policy", "rule", "--scene", "step", "--height", "nan"],
        ["--policy", "rule", "--suite", "paper", "--mirror"],
        ["--policy", "rule", "--suite", "all"],
        ["--policy", "rule"],
        ["--scene", "beams"],
        ["--policy", "greedy", "--scene", "beams"],
        ["--run", "/nonexistent/run", "--scene", "beams"],
        ["--policy", "rule", "--scene", "beams", "--seeds", "0"],
        ["--policy", "rule", "--scene", "beams", "--max-trial-time", "0"],
        ["--policy", "rule", "--scene", "beams", "--set", "robot.no_such=1"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        ev.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("python -m wheelleg_mjx.evaluate: error:")
