"""The MJX environment counts a success where it happens: a crossing ends in SUCCESS."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx import experiments as X
from wheelleg_mjx.model import scenes


@pytest.fixture(scope="module")
def env() -> E.Env:
    return E.make_env(E.EnvConfig())


@pytest.fixture(scope="module")
def decide(env):
    return jax.jit(lambda state, a: E.decide(env, state, a))


def test_the_hand_rule_crossing_in_mjx_ends_in_success(env, decide):
    """The rule of ``experiments.force_rule`` drives one MJX robot down the track (yaw 0).

    ``trial_outcome`` must say SUCCESS at the decision where all four wheels are on the step
    (measured in C MuJoCo with the defaults: about 20 s), and not before.
    """
    state = E.reset(env, jnp.float32(0.0))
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
