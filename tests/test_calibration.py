"""The calibrated values' criteria that are cheap to check (docs/calibration.md), in C MuJoCo."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
from test_train import load_script

from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx.model import load_scene, scenes
from wheelleg_mjx.serial import SerialRobot

HOLD = load_script(pathlib.Path(__file__).parent.parent / "benchmarks" / "hold_at_step.py")
CONFIG = E.EnvConfig()


@pytest.fixture(scope="module")
def bot() -> SerialRobot:
    """The 0.15 m step 0.3 m ahead, as benchmarks/hold_at_step.py builds it."""
    return SerialRobot(load_scene("step", CONFIG.robot, distance=0.3, yaw=0.0), CONFIG)


def _first_two(bot: SerialRobot, stall, action: int) -> np.ndarray:
    """Eq. (4) rewards of the first two decisions of ``action`` held from the stall."""
    bot.reset()
    stall()
    rewards, _ = HOLD.hold(bot, HOLD._snapshot(bot), [action] * 2, slice(0, 2))
    return rewards


def test_c3_front_stall_the_crossing_action_shows_within_two_decisions(bot):
    """C3, which the temperature t of eq. (6) is calibrated to: from the front wheels' stall,
    relieving FR+RL earns at least t in one of its first two decisions; action 1 earns less."""
    t = CONFIG.learner.temperature
    assert _first_two(bot, lambda: HOLD.stall_front(bot), ctl.RELIEVE_FR_RL).max() >= t
    assert _first_two(bot, lambda: HOLD.stall_front(bot), ctl.ADVANCE).max() < t


def test_c3_rear_stall_the_crossing_action_shows_within_two_decisions(bot):
    """C3 from the rear wheels' stall: freeing RR earns at least t within two decisions."""
    t = CONFIG.learner.temperature
    top = scenes.StepSpec().height + CONFIG.robot.wheel_radius - 0.01
    stall = lambda: HOLD.stall_rear(bot, top)  # noqa: E731
    assert _first_two(bot, stall, ctl.FREE_RR).max() >= t
    assert _first_two(bot, stall, ctl.ADVANCE).max() < t
