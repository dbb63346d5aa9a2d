"""Scripted proof of the controller: action 0 alone against a hand-written eq. (1) rule."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from wheelleg_mjx import configure_jax
from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx.cli import Parser, add_set_flag, apply_overrides
from wheelleg_mjx.model import TrainingSpec, load_scene, scenes
from wheelleg_mjx.params import RobotParams
from wheelleg_mjx.serial import SerialRobot, StepInfo

RP = RobotParams()
TRACK = TrainingSpec()
BLOCK_FAR = scenes.training_block_far_x(TRACK, RP)  # m, block far face
BLOCK_CLEAR = BLOCK_FAR + RP.wheel_radius  # m, a wheel centre past this has left the block
STEP_NEAR = scenes.obstacle_x(TRACK.step_distance, RP)  # m, step's near face on the centreline
THRESHOLD = 4.0  # N, |f_x| above which the rule sees a wheel as held back
PIVOT_LEAD = 0.35  # rad, |β| up to which the rule turns the pivot when both front wheels are held
MAX_SECONDS = 600.0

Policy = Callable[[StepInfo | None, SerialRobot], int]


def advance_only(info: StepInfo | None, robot: SerialRobot) -> int:
    """Action 0 at every decision."""
    return ctl.ADVANCE


NO_REAR = -1  # force_rule's memory when it is freeing no rear wheel
FREE_CAP = 12  # decisions (3.6 s) the rule frees one rear wheel before it turns the pivot


def force_rule(fx: Any, beta: Any, memory: Any, xp=np) -> tuple[Any, Any]:
    """One decision of the hand-written rule on the filtered eq. (1) forces ``fx`` ``[4]``.

    lo = argmin f_x. If f_x[lo] > −THRESHOLD N, action 0. A front wheel held back: action 5
    (pivot left) when both front wheels are held and |β| < PIVOT_LEAD, else relieve the
    diagonal of the held wheel (action 1 for FR, 2 for FL). A rear wheel held back: free it
    (action 3 for RL, 4 for RR) and keep freeing it while it is still held (f_x below
    −THRESHOLD/2), even if the other rear wheel meets a larger force meanwhile: a rear wheel
    half-way up the step's edge pushes less than the one still at its foot, and turning away
    from it drops it back down. A rear wheel still held after FREE_CAP decisions of freeing
    is not climbing: the rule then turns the pivot towards it for one decision (action 6 for
    RR, 5 for RL), which moves the other wheels of its side, and starts again.

    ``memory`` is the rule's only state: ``NO_REAR``, or leg + 4·n while it has freed rear
    leg ``leg`` (2 or 3) for n decisions. Returns (action, memory). Pure: ``xp`` is numpy (the
    C-MuJoCo experiments) or jax.numpy (the batched feasibility checks).
    """
    th = THRESHOLD
    lo = xp.argmin(fx)
    held = memory >= 0
    leg = xp.where(held, memory % 4, 0)
    n = xp.where(held, memory // 4, 0)
    keep = held & (fx[leg] < -th / 2)
    free = xp.where(lo == 2, ctl.FREE_RL, ctl.FREE_RR)
    both_front = (fx[0] < -th) & (fx[1] < -th) & (xp.abs(beta) < PIVOT_LEAD)
    relieve = xp.where(lo == 1, ctl.RELIEVE_FR_RL, ctl.RELIEVE_FL_RR)
    front = xp.where(both_front, ctl.PIVOT_LEFT, relieve)
    action = xp.where(fx[lo] > -th, ctl.ADVANCE, xp.where(lo < 2, front, free))
    new_rear = xp.where((fx[lo] <= -th) & (lo >= 2), lo, NO_REAR)
    escape = keep & (n + 1 >= FREE_CAP)
    action = xp.where(keep, xp.where(leg == 2, ctl.FREE_RL, ctl.FREE_RR), action)
    action = xp.where(escape, xp.where(leg == 3, ctl.PIVOT_RIGHT, ctl.PIVOT_LEFT), action)
    memory = xp.where(keep, leg + 4 * (n + 1), new_rear)
    return action, xp.where(escape, NO_REAR, memory)


class ForceRule:
    """:func:`force_rule` as a policy for :func:`run_experiment`: action 0 at the first decision.

    ``memory=False`` is the rule without its memory (``NO_REAR`` at every decision): a function
    of the filtered eq. (7) forces and β alone, the kind of policy eq. (3) can express. What it
    crosses is a lower bound on what a policy of the learner's state can cross
    (docs/calibration.md, C7).
    """

    def __init__(self, memory: bool = True):
        self.memory = memory
        self.rear = NO_REAR

    def __call__(self, info: StepInfo | None, robot: SerialRobot) -> int:
        if info is None:
            self.rear = NO_REAR
            return ctl.ADVANCE
        action, rear = force_rule(info.fx, info.beta, self.rear)
        self.rear = int(rear) if self.memory else NO_REAR
        return int(action)


# Each experiment builds a fresh policy (the rule carries state between decisions).
POLICIES: dict[str, Callable[[], Policy]] = {
    "action 0 only": lambda: advance_only,
    "eq. (1) rule": ForceRule,
}


def _on_step(yaw: float, mirror: bool = False) -> Callable[[SerialRobot, dict], None]:
    track = dataclasses.replace(TRACK, mirror=mirror)

    def record(robot: SerialRobot, log: dict) -> None:
        d, ix = robot.d, robot.ix
        t = d.time
        roll, pitch = ctl.roll_pitch(d.qpos[3:7], float(d.qpos[ix.pivot_q]), xp=np)
        log["max_roll"] = max(log["max_roll"], abs(roll))
        log["max_pitch"] = max(log["max_pitch"], abs(pitch))
        log["max_y"] = max(log["max_y"], abs(float(d.qpos[1])))
        log["max_x"] = max(log["max_x"], float(d.qpos[0]))
        drive, sea = d.actuator_force[list(ix.drive)], d.actuator_force[list(ix.sea)]
        log["max_drive"] = max(log["max_drive"], float(np.max(np.abs(drive))))
        log["max_sea"] = max(log["max_sea"], float(np.max(np.abs(sea))))
        wheels = d.xpos[list(ix.wheel_body)]
        milestones = log["milestones"]
        if "front wheels past block" not in milestones and np.all(wheels[:2, 0] > BLOCK_CLEAR):
            milestones["front wheels past block"] = t
        if "rear wheels past block" not in milestones and np.all(wheels[2:, 0] > BLOCK_CLEAR):
            milestones["rear wheels past block"] = t
        on = scenes.training_wheels_on_step(track, yaw, wheels, robot.config.robot)
        if "first wheel on step" not in milestones and np.any(on):
            milestones["first wheel on step"] = t
        if "all wheels on step" not in milestones and np.all(on):
            milestones["all wheels on step"] = t

    return record


MILESTONES = (
    "front wheels past block",
    "rear wheels past block",
    "first wheel on step",
    "all wheels on step",
)


def run_experiment(
    policy: Policy | str,
    seconds: float,
    yaw: float = 0.0,
    robot: SerialRobot | None = None,
    mirror: bool = False,
) -> dict[str, Any]:
    """Run ``policy`` for ``seconds`` simulated on the training track with the step at ``yaw``.

    ``policy(info, robot) -> action`` is called every decision period (``info`` is None at the
    first one), or a name of :data:`POLICIES` (a fresh one is built). A ``robot`` built on the
    same track (and ``mirror`` side) may be passed to reuse its compiled step. Returns max x,
    max |y|, max |roll|, |pitch|, the largest drive and SEA torques, the actions' histogram and
    the milestone times (s, or None if not reached).
    """
    if isinstance(policy, str):
        policy = POLICIES[policy]()
    robot = robot or SerialRobot(load_scene("training", yaw=yaw, mirror=mirror))
    robot.reset()
    log: dict[str, Any] = dict(
        max_roll=0.0,
        max_pitch=0.0,
        max_y=0.0,
        max_x=-math.inf,
        max_drive=0.0,
        max_sea=0.0,
        milestones={},
    )
    record = _on_step(yaw, mirror)
    counts = np.zeros(7, int)
    info = None
    decisions = int(round(seconds / robot.config.learner.decision_period))
    start = time.perf_counter()
    for _ in range(decisions):
        action = int(policy(info, robot))
        counts[action] += 1
        info = robot.decide(action, on_step=lambda r: record(r, log))
    log["wall_s"] = time.perf_counter() - start
    log["seconds"] = decisions * robot.config.learner.decision_period
    log["final_x"] = float(robot.d.qpos[0])
    log["actions"] = counts.tolist()
    log["milestones"] = {k: log["milestones"].get(k) for k in MILESTONES}
    return log


def _fmt_time(t: float | None) -> str:
    return "never" if t is None else f"{t:.1f} s"


def report(results: dict[str, dict[str, Any]], yaw: float) -> str:
    """Side-by-side table of the experiments' results and a conclusion drawn from them."""
    names = list(results)
    rows = [("simulated time", lambda r: f"{r['seconds']:.1f} s")]
    rows += [("max chassis x", lambda r: f"{r['max_x']:.2f} m")]
    rows += [(k, lambda r, k=k: _fmt_time(r["milestones"][k])) for k in MILESTONES]
    rows += [
        ("max |y|", lambda r: f"{r['max_y']:.2f} m"),
        ("max |roll|", lambda r: f"{r['max_roll']:.3f} rad"),
        ("max |pitch|", lambda r: f"{r['max_pitch']:.3f} rad"),
        ("max |drive torque|", lambda r: f"{r['max_drive']:.2f} N·m"),
        ("max |SEA torque|", lambda r: f"{r['max_sea']:.2f} N·m"),
        ("actions 0..6", lambda r: " ".join(str(c) for c in r["actions"])),
        ("wall time", lambda r: f"{r['wall_s']:.0f} s"),
    ]
    w0 = max(len(r[0]) for r in rows)
    w = max(16, *(len(n) for n in names))
    lines = [
        f"Training track, step yaw {yaw:g} deg; block far face x = {BLOCK_FAR:.3f} m, "
        f"step at x = {STEP_NEAR:.2f} m",
        f"{'':<{w0}}  " + "  ".join(f"{n:>{w}}" for n in names),
    ]
    lines += [
        f"{label:<{w0}}  " + "  ".join(f"{fn(results[n]):>{w}}" for n in names)
        for label, fn in rows
    ]
    lines.append("Conclusion: " + conclusion(results))
    return "\n".join(lines)


def conclusion(results: dict[str, dict[str, Any]]) -> str:
    """One sentence computed from the milestones of the two runs."""
    (na, a), (nb, b) = list(results.items())[:2]
    ta = a["milestones"]["rear wheels past block"]
    tb = b["milestones"]["rear wheels past block"]
    if ta is None and tb is None:
        text = "neither run cleared the block"
    elif tb is not None and (ta is None or tb < ta):
        text = f"the {nb} cleared the block in {tb:.1f} s, " + (
            f"{ta / tb:.1f}x faster than {na} ({ta:.1f} s)" if ta else f"{na} never did"
        )
    else:
        text = f"{na} cleared the block first ({ta:.1f} s vs {_fmt_time(tb)})"
    steps = [n for n, r in results.items() if r["milestones"]["all wheels on step"] is not None]
    text += "; " + (
        f"{' and '.join(steps)} got all wheels onto the step"
        if steps
        else "neither got all four wheels onto the step"
    )
    return text + "."


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and 0.3 <= v <= MAX_SECONDS):
        raise argparse.ArgumentTypeError(f"must be in [0.3, {MAX_SECONDS:g}] s, got {text}")
    return v


def _yaw(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and 0 <= v <= 90):
        raise argparse.ArgumentTypeError(f"must be in [0, 90] degrees, got {text}")
    return v


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = Parser(prog="python -m wheelleg_mjx.experiments", description=__doc__)
    p.add_argument(
        "--seconds",
        type=_positive_seconds,
        default=None,
        help="simulated seconds of each run (default: 40 each)",
    )
    p.add_argument("--yaw", type=_yaw, default=0.0, help="step yaw in degrees, [0, 90]")
    p.add_argument("--mirror", action="store_true", help="the block before the left wheels")
    add_set_flag(p)
    args = p.parse_args(argv)
    try:
        config = apply_overrides(E.EnvConfig(), args.set)
    except ValueError as e:
        p.error(str(e))
    scene = load_scene("training", config.robot, yaw=args.yaw, mirror=args.mirror)
    robot = SerialRobot(scene, config)
    durations = {"action 0 only": 40.0, "eq. (1) rule": 40.0}
    results = {}
    for name, default in durations.items():
        seconds = args.seconds if args.seconds is not None else default
        results[name] = run_experiment(name, seconds, args.yaw, robot, args.mirror)
    print(report(results, args.yaw))
    return 0


if __name__ == "__main__":
    sys.exit(main())
