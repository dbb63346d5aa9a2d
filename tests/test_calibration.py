"""The calibrated values' criteria that are cheap to check (docs/calibration.md), in C MuJoCo."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pytest
from test_train import load_script

from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx import evaluate as ev
from wheelleg_mjx.model import load_scene, scenes
from wheelleg_mjx.serial import SerialRobot

HOLD = load_script(pathlib.Path(__file__).parent.parent / "benchmarks" / "hold_at_step.py")
CONFIG = E.EnvConfig()
PROBE = HOLD.probe_config()  # the stall probe's: the defaults, its way to the stall read as C3's


@pytest.fixture(scope="module")
def bot() -> SerialRobot:
    """The 0.15 m step 0.3 m ahead, as benchmarks/hold_at_step.py builds it."""
    return SerialRobot(load_scene("step", PROBE.robot, distance=0.3, yaw=0.0), PROBE)


def _first_two(bot: SerialRobot, stall, action: int) -> np.ndarray:
    """Eq. (4) rewards of the first two decisions of ``action`` held from the stall."""
    bot.reset()
    stall()
    rewards, _ = HOLD.hold(bot, HOLD._snapshot(bot), [action] * 2, slice(0, 2))
    return rewards


def test_c3_front_stall_first_effect_of_the_crossing_action(bot):
    """C3's measurement from the front wheels' stall (docs/calibration.md): relieving FR+RL
    earns 2.2·10⁻³ m²/s² in its second decision, the largest temperature C3 allows; action 1
    held earns nothing."""
    front = _first_two(bot, lambda: HOLD.stall_front(bot), ctl.RELIEVE_FR_RL)
    np.testing.assert_allclose(front, [0.9e-3, 2.2e-3], atol=0.3e-3)
    assert _first_two(bot, lambda: HOLD.stall_front(bot), ctl.ADVANCE).max() < 0.2e-3


def test_c3_rear_stall_first_effect_of_the_crossing_action(bot):
    """C3's measurement from the rear wheels' stall: freeing RR earns 3.5·10⁻³ m²/s² in its
    second decision; action 1 held earns nothing."""
    top = scenes.StepSpec().height + CONFIG.robot.wheel_radius - 0.01
    stall = lambda: HOLD.stall_rear(bot, top)  # noqa: E731
    np.testing.assert_allclose(_first_two(bot, stall, ctl.FREE_RR), [0.0, 3.5e-3], atol=0.3e-3)
    assert _first_two(bot, stall, ctl.ADVANCE).max() < 0.2e-3


@pytest.mark.parametrize("force_filter, crosses", [(0.05, False), (0.15, True)])
def test_c7_a_policy_of_the_state_alone_crosses_with_a_slower_force_filter(force_filter, crosses):
    """C7's measurement (docs/calibration.md): the hand rule without its memory, a policy of
    the eq. (7) state as the learner's are, crosses in about 20 s at yaw 4° with the default
    force filter (0.15 s, calibrated to C7), and is still at the step after 30 s with the
    value before (0.05 s; it leaves the corridor there later)."""
    lp = dataclasses.replace(CONFIG.learner, force_filter=force_filter, max_trial_time=30.0)
    (r,) = ev.evaluate(
        ev.baseline("memoryless"),
        [ev.Case.of("training", yaw=4.0)],
        config=dataclasses.replace(CONFIG, learner=lp),
    )
    assert r["success"] == crosses, r
    assert r["stage"]["index"] >= 3, r  # it reached the step
    if crosses:
        assert r["time_s"] < 25.0, r
