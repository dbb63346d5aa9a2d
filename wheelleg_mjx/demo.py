"""Show the model: settle the robot on each scene in C MuJoCo and MJX and print its state."""

from __future__ import annotations

import argparse
import sys

import mujoco
import numpy as np

from wheelleg_mjx.model import LEG_NAMES, SPECS, load_scene


def settle(name: str, seconds: float = 1.0) -> mujoco.MjData:
    """Set the robot on ``name``'s scene in its home pose, motors held, and simulate."""
    m = load_scene(name)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_step(m, d, nstep=int(seconds / m.opt.timestep))
    return m, d


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=1.0, help="simulated time per scene")
    args = parser.parse_args(argv)
    if not 0 < args.seconds <= 60:
        parser.exit(2, "error: --seconds must be in (0, 60]\n")
    for name in SPECS:
        m, d = settle(name, args.seconds)
        hips = [d.qpos[m.joint(f"{n}_hip").qposadr[0]] for n in LEG_NAMES]
        print(
            f"{name:9s} mass {sum(m.body_mass):5.2f} kg  chassis z {d.qpos[2]:.3f} m  "
            f"θ_b {np.round(hips, 3)}  contacts {d.ncon}  finite {np.isfinite(d.qpos).all()}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
