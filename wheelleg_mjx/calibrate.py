"""Measure the state's force distributions on the training track, to size the NRBF grid (IV-B).

The unit grid of eq. (8) spans [−force_scale, force_scale] in each force dimension of eq. (7),
and ν maps the pivot angle onto the same scale. This drives the robot (C MuJoCo, the package's
controller) along the training track with random actions, records the filtered eq. (1) forces
and β at every decision, and prints the percentiles from which LearnerParams.force_scale and
LearnerParams.nu were chosen: force_scale ≈ the largest of the three dimensions' 95th
percentiles of |s|, rounded up, so that the outer units sit where the large differences of
obstacle contacts are (the thin block loads f2 − f4 most) and the inner ones resolve the small
ones; ν = force_scale / pivot_range, so that the pivot's whole range spans the grid.

    python -m wheelleg_mjx.calibrate --trials 8 --seconds 15
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from wheelleg_mjx import configure_jax, symmetry
from wheelleg_mjx.env import EnvConfig, make_env
from wheelleg_mjx.model.scenes import pose_c_training_step
from wheelleg_mjx.serial import SerialRobot


def sample_states(trials: int, seconds: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Filtered forces ``[n, 4]`` and pivot angles ``[n]`` at random-action decisions."""
    rng = np.random.default_rng(seed)
    env = make_env(EnvConfig())
    robot = SerialRobot(env.mj_model, env.config)
    forces, betas = [], []
    decisions = int(seconds / env.config.learner.decision_period)
    for _ in range(trials):
        yaw = rng.uniform(0, env.config.yaw_max)
        pose_c_training_step(
            robot.m, robot.d, env.step_geom, env.config.track, yaw, env.config.robot
        )
        robot.reset()
        for k in range(decisions):
            info = robot.decide(0 if k < 3 else int(rng.integers(symmetry.N_ACTIONS)))
            forces.append(info.fx)
            betas.append(info.beta)
    return np.array(forces), np.array(betas)


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=8, help="random-action trials (default 8)")
    p.add_argument("--seconds", type=float, default=15.0, help="simulated seconds per trial")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.trials <= 0 or not 0.3 <= args.seconds <= 600:
        p.exit(2, "error: --trials must be positive and --seconds in [0.3, 600]\n")
    fx, beta = sample_states(args.trials, args.seconds, args.seed)
    s = symmetry.symmetric_state(fx, beta, 1.0)
    cfg = EnvConfig()
    print(f"{len(fx)} decisions from {args.trials} random-action trials of {args.seconds} s")
    for name, col in (("f3-f4", 0), ("f1-f3", 1), ("f2-f4", 2)):
        q = np.percentile(np.abs(s[:, col]), [50, 90, 95, 99])
        print(f"|{name}| percentiles 50/90/95/99: " + " ".join(f"{v:6.1f}" for v in q) + " N")
    qb = np.percentile(np.abs(beta), [50, 90, 95, 99])
    print("|β| percentiles 50/90/95/99:     " + " ".join(f"{v:6.3f}" for v in qb) + " rad")
    scale = float(np.max(np.percentile(np.abs(s[:, :3]), 95, axis=0)))
    print(
        f"suggested force_scale ≈ {scale:.0f} N (in use: {cfg.learner.force_scale:g} N); "
        f"ν = force_scale / pivot_range = {scale / cfg.robot.pivot_range:.0f} N/rad "
        f"(in use: {cfg.learner.nu:g} N/rad)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
