"""The serial robot's fused decision against its per-step path: same commands, same trajectory.

The fused path (:meth:`SerialRobot.run_fused`) runs the jitted control step and C ``mj_step``
in one compiled scan; the per-step path calls the jitted control step from Python every
millisecond. Both compile once per module (fixtures with module scope).
"""

import dataclasses

import jax
import numpy as np
import pytest

from wheelleg_mjx import _mj_step_ffi
from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx.serial import SerialRobot, SerialTrainer

pytestmark = pytest.mark.skipif(
    not _mj_step_ffi.available(),
    reason=f"the mj_step custom call is unavailable: {_mj_step_ffi.unavailable_reason()}",
)

# float32 control arithmetic in two differently fused XLA programs.
RTOL, ATOL = 1e-5, 1e-5
# Every action once, after three of regular advance to get the robot moving.
ACTIONS = (ctl.ADVANCE,) * 3 + tuple(range(7))


@pytest.fixture(scope="module")
def env() -> E.Env:
    return E.make_env()


@pytest.fixture(scope="module")
def fused(env) -> SerialRobot:
    return SerialRobot(env.mj_model, env.config, fused=True)


@pytest.fixture(scope="module")
def per_step(env) -> SerialRobot:
    return SerialRobot(env.mj_model, env.config, fused=False)


def _at(tree, k: int):
    return jax.tree.map(lambda x: x[k], tree)


def test_fused_commands_match_the_jitted_step_on_recorded_states(fused):
    """Each step's recorded state and carry, fed to the per-step jitted control step, gives the
    commands and the next carry that the fused program computed."""
    fused.reset()
    for action in ACTIONS:
        rec = fused.run_fused(action, record=True)
        n = rec.ctrl.shape[0]
        assert n == fused.config.physics_steps_per_decision
        for k in range(0, n, 7):  # a spread of the period's steps, each compared whole
            ctrl, nxt = fused._step(
                _at(rec.carry, k),
                rec.qpos[k],
                rec.qvel[k],
                rec.act[k],
                rec.wheel_pos[k],
                np.int32(action),
            )
            np.testing.assert_allclose(
                ctrl, rec.ctrl[k], RTOL, ATOL, err_msg=f"ctrl, action {action}, step {k}"
            )
            if k + 1 < n:
                for name, got, want in zip(
                    E.StepCarry._fields,
                    jax.tree.leaves(nxt),
                    jax.tree.leaves(_at(rec.carry, k + 1)),
                    strict=True,
                ):
                    np.testing.assert_allclose(
                        got, want, RTOL, ATOL, err_msg=f"carry.{name}, action {action}, step {k}"
                    )


def test_fused_decisions_follow_the_per_step_trajectory(fused, per_step):
    """Decision by decision from the home pose: the same state, forces, reward and commands."""
    fused.reset()
    per_step.reset()
    for action in ACTIONS:
        a, b = fused.decide(action), per_step.decide(action)
        for field in ("qpos", "qvel", "act", "ctrl", "time"):
            np.testing.assert_allclose(
                getattr(fused.d, field),
                getattr(per_step.d, field),
                RTOL,
                ATOL,
                err_msg=f"d.{field} after action {action}",
            )
        np.testing.assert_allclose(a.fx, b.fx, RTOL, 1e-3, err_msg=f"fx, action {action}")
        np.testing.assert_allclose(a.reward, b.reward, RTOL, ATOL, err_msg=f"reward {action}")
        np.testing.assert_allclose(a.beta, b.beta, RTOL, ATOL, err_msg=f"beta {action}")


def test_on_step_runs_every_step_on_a_fused_robot(fused):
    """A caller that watches every step gets the per-step path: 300 calls per decision."""
    fused.reset()
    seen = []
    fused.decide(ctl.ADVANCE, on_step=lambda r: seen.append(r.d.time))
    assert len(seen) == fused.config.physics_steps_per_decision
    np.testing.assert_allclose(np.diff(seen), fused.config.robot.timestep)


def test_serial_trial_is_the_same_on_both_paths():
    """One learning trial, fixed seed: the same outcome, actions, reward and weights."""
    base = E.EnvConfig()
    config = dataclasses.replace(
        base, learner=dataclasses.replace(base.learner, max_trial_time=2.4)
    )
    runs = []
    for fused in (True, False):
        trainer = SerialTrainer(config, seed=3)
        trainer.robot = SerialRobot(trainer.env.mj_model, config, fused=fused)
        runs.append((trainer, trainer.trial(config.learner.temperature)))
    (t_fused, r_fused), (t_step, r_step) = runs
    assert r_fused["outcome"] == r_step["outcome"]
    assert r_fused["actions"] == r_step["actions"]
    assert len(r_fused["actions"]) > 0, "no learning decision happened"
    np.testing.assert_allclose(r_fused["mean_reward"], r_step["mean_reward"], RTOL, ATOL)
    np.testing.assert_allclose(t_fused.weights, t_step.weights, RTOL, ATOL, err_msg="weights")
