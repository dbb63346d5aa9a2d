"""The MJX environment counts a success where it happens: a crossing ends in SUCCESS."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx import experiments as X
from wheelleg_mjx.model import load_scene, scenes


@pytest.fixture(scope="module")
def env() -> E.Env:
    return E.make_env(E.EnvConfig())


@pytest.fixture(scope="module")
def decide(env):
    return jax.jit(lambda state, a: E.decide(env, state, a))


@pytest.fixture(scope="module")
def reset(env):
    """One program: unjitted, MJX's forward pass dispatches (and compiles) op by op."""
    return jax.jit(lambda yaw: E.reset(env, yaw))


def test_the_hand_rule_crossing_in_mjx_ends_in_success(env, decide, reset):
    """The rule of ``experiments.force_rule`` drives one MJX robot down the track (yaw 0).

    ``trial_outcome`` must say SUCCESS at the decision where all four wheels are on the step
    (measured in C MuJoCo with the defaults: about 20 s), and not before.
    """
    state = reset(jnp.float32(0.0))
    rear, outcomes = X.NO_REAR, []
    for k in range(env.config.decisions_per_trial):
        fx = np.asarray(state.carry.fx)
        beta = float(state.data.qpos[env.ix.pivot_q])
        action, rear = X.force_rule(fx, beta, rear) if k else (ctl.ADVANCE, X.NO_REAR)
        state, dec = decide(state, jnp.int32(action))
        outcomes.append(int(state.outcome))
        if outcomes[-1] != E.RUNNING:
            break
    assert outcomes[-1] == E.SUCCESS, (E.OUTCOME_NAMES[outcomes[-1]], len(outcomes))
    wheels = np.asarray(state.data.xpos[np.array(env.ix.wheel_body)])
    on = scenes.training_wheels_on_step(env.config.track, 0.0, wheels, env.config.robot)
    assert on.all()
    assert not bool(dec.terminal)  # a success bootstraps by default (success_is_terminal)
    assert 10.0 < len(outcomes) * env.config.learner.decision_period < 40.0


# ----------------------------------------------------------------------------- against C MuJoCo


@pytest.mark.parametrize("yaw", [0.0, 7.5, 15.0])
def test_step_model_poses_the_step_as_the_c_scene_does(env, yaw):
    """The traced step pose of a trial equals the one C MuJoCo compiles from the scene's XML."""
    m = load_scene("training", yaw=yaw)
    mx = E.step_model(env, jnp.float32(yaw))
    g = env.step_geom
    assert m.geom(g).name == scenes.STEP_GEOM
    # The XML writes 6 significant digits: 5e-6 m at the step's 4 m.
    np.testing.assert_allclose(np.asarray(mx.geom_pos[g]), m.geom_pos[g], atol=1e-5, err_msg="pos")
    np.testing.assert_allclose(
        np.asarray(mx.geom_quat[g]), m.geom_quat[g], atol=2e-6, err_msg="quat"
    )


@pytest.mark.parametrize("mirror", [False, True])
def test_a_moved_step_is_where_its_yaw_puts_it_in_every_engine(env, reset, mirror):
    """The serial trainer moves the step of one compiled C model from trial to trial, the MJX
    trainer writes it into its model: both must collide with the step a model compiled at that
    yaw has. C MuJoCo keeps a static geom's pose with the model's constants, so the move has to
    recompute them (a step left at its compiled yaw is what this guards against)."""
    from wheelleg_mjx.serial import SerialTrainer

    spec = dataclasses.replace(env.config.track, mirror=mirror)
    config = dataclasses.replace(env.config, track=spec)
    yaw, g = 15.0, env.step_geom
    compiled = load_scene("training", yaw=yaw, mirror=mirror)
    want = mujoco.MjData(compiled)
    mujoco.mj_forward(compiled, want)
    trainer = SerialTrainer(config)
    trainer._set_yaw(0.0)
    trainer._set_yaw(yaw)
    trainer.robot.reset()
    got = trainer.robot.d
    np.testing.assert_allclose(got.geom_xmat[g], want.geom_xmat[g], atol=1e-6)
    np.testing.assert_allclose(got.geom_xpos[g], want.geom_xpos[g], atol=1e-5)
    if not mirror:  # MJX, through the environment's reset (the module's compiled program)
        data = reset(jnp.float32(yaw)).data
        xmat = np.asarray(data.geom_xmat[g]).ravel()
        np.testing.assert_allclose(xmat, want.geom_xmat[g], atol=1e-5)
        np.testing.assert_allclose(np.asarray(data.geom_xpos[g]), want.geom_xpos[g], atol=1e-4)


def _inside_step(m: mujoco.MjModel, d: mujoco.MjData, point: np.ndarray) -> bool:
    """The point lies over the step box's footprint and above its top (C MuJoCo's geometry)."""
    g = m.geom(scenes.STEP_GEOM).id
    local = d.geom_xmat[g].reshape(3, 3).T @ (point - d.geom_xpos[g])
    size = m.geom_size[g]
    return bool(abs(local[0]) < size[0] and abs(local[1]) < size[1] and local[2] > size[2])


@pytest.mark.parametrize("yaw", [0.0, 15.0])
@pytest.mark.parametrize("where", ["home", "front_on", "all_on", "lateral", "tipped", "nan"])
def test_trial_outcome_against_the_c_scene(env, yaw, where):
    """The trial rules read a C MuJoCo state of the scene at that yaw: SUCCESS exactly where
    every wheel centre stands over the step (C MuJoCo's box), LATERAL, TIPPED, BLOWUP."""
    m = load_scene("training", yaw=yaw)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    ix, track, rp = env.ix, env.config.track, env.config.robot
    wheels = np.array(ix.wheel_body)
    near = scenes.obstacle_x(track.step_distance, rp)
    front_x, rear_x = d.xpos[wheels][:2, 0].max(), d.xpos[wheels][2:, 0].max()
    # past the near face (yaw 15°: the face turns, so leave room for the robot's width)
    shift = {"front_on": near + 0.12 - front_x + 0.1 * yaw / 15, "all_on": near + 0.4 - rear_x}
    if where in shift:
        d.qpos[0] += shift[where] + (0.25 if yaw and where == "all_on" else 0.0)
        d.qpos[2] += track.height
    if where == "lateral":
        d.qpos[1] = env.config.learner.lateral_limit + 0.05
    if where == "tipped":
        a = env.config.learner.tip_limit + 0.1  # roll about x
        d.qpos[3:7] = [np.cos(a / 2), np.sin(a / 2), 0.0, 0.0]
    if where == "nan":
        d.qvel[0] = np.nan
    mujoco.mj_forward(m, d)
    state = E.EnvState(
        data=E.Kinematics(d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.xpos.copy()),
        carry=E.init_step_carry(d.xpos[wheels]),
        yaw=jnp.float32(yaw),
        time=jnp.float32(0.3),
        learning=jnp.asarray(True),
        outcome=jnp.int32(E.RUNNING),
    )
    got = int(E.trial_outcome(env, state))
    on = [_inside_step(m, d, d.xpos[w]) for w in wheels]
    expected = {
        "home": E.RUNNING,
        "front_on": E.RUNNING,
        "all_on": E.SUCCESS,
        "lateral": E.LATERAL,
        "tipped": E.TIPPED,
        "nan": E.BLOWUP,
    }[where]
    assert got == expected, (E.OUTCOME_NAMES[got], on)
    if where == "all_on":
        assert all(on), on
    if where == "front_on":
        assert on[:2] == [True, True] and not any(on[2:]), on
    # Once ended, a trial's outcome stays.
    assert int(E.trial_outcome(env, state._replace(outcome=jnp.int32(E.TIMEOUT)))) == E.TIMEOUT
    if where == "home":
        # The clock: training trials time out at max_trial_time, greedy ones at their own limit.
        lp = env.config.learner
        late = state._replace(time=jnp.float32(lp.max_trial_time))
        assert int(E.trial_outcome(env, late)) == E.TIMEOUT
        limit = jnp.float32(lp.eval_trial_time)
        assert int(E.trial_outcome(env, late, limit)) == E.RUNNING
        assert int(E.trial_outcome(env, late._replace(time=limit), limit)) == E.TIMEOUT


def test_greedy_trials_have_their_own_time_limit():
    """The MJX chunk's greedy mode (ONCE) and every C-MuJoCo evaluation run eval_trial_time."""
    from wheelleg_mjx import evaluate as ev
    from wheelleg_mjx import rollout

    lp = E.EnvConfig().learner
    assert lp.eval_trial_time > lp.max_trial_time  # 60 s against the training trials' 40 s
    limits = [float(rollout.trial_time_limit(lp, jnp.int32(m))) for m in range(3)]
    assert limits[rollout.ONCE] == lp.eval_trial_time
    assert limits[rollout.FLOW] == limits[rollout.ROUNDS] == lp.max_trial_time
    config = ev.evaluation_config(E.EnvConfig())
    assert config.learner.max_trial_time == lp.eval_trial_time
    assert ev.evaluation_config(E.EnvConfig(), 7.5).learner.max_trial_time == 7.5
    assert config.eval_decisions_per_trial == round(lp.eval_trial_time / lp.decision_period)
