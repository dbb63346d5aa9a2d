"""What the learner faces at the step: each action held from a stall, decision by decision.

One robot in C MuJoCo (:class:`wheelleg_mjx.serial.SerialRobot`, the package's controller) on
the square-step scene drives into the step with action 0 until its front wheels are stalled
against it; from that same state, each action is then held for ``--decisions`` decisions, and a
few interrupted sequences are tried. For each decision it prints the eq. (4) reward (averaged
over the 300 ms, in 10⁻³ m²/s²) and the front wheels' heights: how many uninterrupted decisions
an action needs before it pays, which is what Boltzmann exploration has to stumble upon.
``--random K`` then tries K sequences of uniformly random actions (what a learner whose
Q-values differ by less than its temperature does) and counts those that lift a front wheel.

``--stage rear`` starts instead from the rear wheels stalled: the hand rule
(:class:`wheelleg_mjx.experiments.ForceRule`) drives until both front wheels are on top of the
step and a rear wheel is held back, then action 0 for four decisions presses the rear wheels
against the step; the heights printed are then the rear wheels' (RL, RR). The rule's way to
that stall depends on the force filter of the state it reads, and the stall with it (with the
0.15 s default the rule arrives with the front legs pulling, f_x ≈ +15 N, and no action climbs
from there in 6 decisions, though the rule itself crosses): the probe reads the forces through
``STALL_FORCE_FILTER`` (0.05 s), the filter C3's measurements were made with, unless ``--set
learner.force_filter=...`` asks otherwise. The held actions' rewards do not depend on it.

    python benchmarks/hold_at_step.py [--yaw DEG] [--stage front|rear] [--decisions N]
                                      [--random K] [--set ...]
"""

from __future__ import annotations

import dataclasses
import sys

import mujoco
import numpy as np

from wheelleg_mjx import configure_jax
from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx.cli import Parser, add_set_flag, apply_overrides
from wheelleg_mjx.experiments import THRESHOLD, ForceRule
from wheelleg_mjx.model import scenes
from wheelleg_mjx.model.scenes import load_scene
from wheelleg_mjx.serial import SerialRobot

APPROACH = 7  # decisions of action 0 from the home pose until the front wheels are stalled
LIFTED = 0.15  # m, a front wheel centre this high is half-way up the 0.15 m step
RISE = 0.05  # m: a front wheel this much higher than at the stall has started to climb
REAR_PRESS = 4  # decisions of action 0 that press the rear wheels against the step (--stage rear)
STALL_FORCE_FILTER = 0.05  # s, the state's force filter on the way to the stall (C3's)


def _snapshot(bot: SerialRobot):
    d = bot.d
    return d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.ctrl.copy(), bot.carry, d.time


def _restore(bot: SerialRobot, snap) -> None:
    mujoco.mj_resetData(bot.m, bot.d)
    bot.d.qpos[:], bot.d.qvel[:], bot.d.act[:], bot.d.ctrl[:], bot.carry, bot.d.time = snap
    mujoco.mj_forward(bot.m, bot.d)


def hold(
    bot: SerialRobot, snap, actions: list[int], wheels: slice = slice(0, 2)
) -> tuple[np.ndarray, np.ndarray]:
    """Rewards ``[K]`` and the heights ``[K, 2]`` of two wheels (default the front ones, FL and
    FR) of ``actions`` from ``snap``."""
    _restore(bot, snap)
    rewards, heights = [], []
    for a in actions:
        rewards.append(bot.decide(a).reward)
        heights.append(bot.d.xpos[np.array(bot.ix.wheel_body)][wheels, 2].copy())
    return np.array(rewards), np.array(heights)


def stall_front(bot: SerialRobot):
    """Action 0 from the home pose until the front wheels are stalled; the last StepInfo."""
    for _ in range(APPROACH):
        info = bot.decide(ctl.ADVANCE)
    return info


def stall_rear(bot: SerialRobot, top: float):
    """The hand rule until both front wheels are on top and a rear wheel is held back, then
    action 0 for REAR_PRESS decisions; the last StepInfo. A front wheel is on top when its
    centre is higher than ``top``. SystemExit if that never happens."""
    rule, info = ForceRule(), None
    for _ in range(200):
        z = bot.d.xpos[np.array(bot.ix.wheel_body)][:, 2]
        if info is not None and min(z[:2]) > top and min(info.fx[2:]) < -THRESHOLD:
            break
        info = bot.decide(rule(info, bot))
    else:
        raise SystemExit("the hand rule did not get both front wheels up in 60 s")
    for _ in range(REAR_PRESS):
        info = bot.decide(ctl.ADVANCE)
    return info


def probe_config() -> E.EnvConfig:
    """The defaults, with the state's force filter at :data:`STALL_FORCE_FILTER`."""
    c = E.EnvConfig()
    return dataclasses.replace(
        c, learner=dataclasses.replace(c.learner, force_filter=STALL_FORCE_FILTER)
    )


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = Parser(prog="benchmarks/hold_at_step.py", description=__doc__.splitlines()[0])
    p.add_argument("--yaw", type=float, default=0.0, help="step yaw in degrees (default 0)")
    p.add_argument(
        "--stage",
        choices=("front", "rear"),
        default="front",
        help="which wheels are stalled at the start: front (default) or rear",
    )
    p.add_argument("--decisions", type=int, default=12, help="decisions per sequence (12)")
    p.add_argument(
        "--random", type=int, default=0, help="random-action sequences to try (default 0)"
    )
    add_set_flag(p)
    args = p.parse_args(argv)
    try:
        config = apply_overrides(probe_config(), args.set)
    except ValueError as e:
        p.error(str(e))
    if not 0 <= args.yaw <= 45:
        p.error(f"--yaw must be in [0, 45] degrees, got {args.yaw}")
    if not 2 <= args.decisions <= 100:
        p.error(f"--decisions must be in [2, 100], got {args.decisions}")
    if not 0 <= args.random <= 1000:
        p.error(f"--random must be in [0, 1000], got {args.random}")
    scene = load_scene("step", config.robot, distance=0.3, yaw=args.yaw)
    bot = SerialRobot(scene, config)
    rear = args.stage == "rear"
    top = scenes.StepSpec().height + config.robot.wheel_radius - 0.01  # a wheel centre on top
    info = stall_rear(bot, top) if rear else stall_front(bot)
    wheels, names = (slice(2, 4), ("RL", "RR")) if rear else (slice(0, 2), ("FL", "FR"))
    print(f"{args.stage} wheels stalled after {bot.d.time:.1f} s: f_x = {np.round(info.fx, 1)} N")
    snap = _snapshot(bot)
    z_stall = bot.d.xpos[np.array(bot.ix.wheel_body)][wheels, 2].copy()
    n = args.decisions
    sequences = {name: [a] * n for a, name in enumerate(ctl.ACTION_NAMES)}
    half = [ctl.RELIEVE_FR_RL] * 3 + [ctl.ADVANCE] * 3
    sequences["relieve FR 3 on, 3 off"] = (half * n)[:n]
    sequences["relieve FR, FL alternately"] = ([ctl.RELIEVE_FR_RL, ctl.RELIEVE_FL_RR] * n)[:n]
    print(
        f"{'held from the stall':28s} reward per decision (10⁻³ m²/s²) | "
        f"{', '.join(names)} height (cm)"
    )
    for name, actions in sequences.items():
        r, z = hold(bot, snap, actions, wheels)
        print(f"{name:28s} " + " ".join(f"{v * 1e3:4.1f}" for v in r))
        for i, wheel in enumerate(names):
            print(f"{'':28s} {wheel} " + " ".join(f"{v * 100:4.1f}" for v in z[:, i]))
        risen = np.flatnonzero(np.any(z > z_stall + RISE, axis=1))
        first = f"after {risen[0] + 1} decisions" if risen.size else f"not in {n} decisions"
        print(f"{'':28s} a {args.stage} wheel {RISE * 100:.0f} cm higher {first}")
    rng = np.random.default_rng(0)
    lifted, totals = 0, []
    for _ in range(args.random):
        r, z = hold(bot, snap, rng.integers(0, len(ctl.ACTION_NAMES), n).tolist(), wheels)
        lifted += bool(np.any(z > LIFTED))
        totals.append(r.sum())
    if args.random:
        print(
            f"{args.random} sequences of {n} uniformly random actions: {lifted} lifted a "
            f"{args.stage} wheel above {LIFTED * 100:.0f} cm; summed reward {min(totals):.4f} to "
            f"{max(totals):.4f} m²/s²"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
