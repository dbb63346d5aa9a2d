"""One robot in C MuJoCo, driven by the same jitted control step as the MJX environment.

This is the program a researcher would write without MJX: ``mujoco.mj_step`` on one CPU core,
with the package's own controller, force filter and reward (:func:`wheelleg_mjx.env.control_step`)
called at every 1 ms step. The scripted experiments, the physics tests of the controller and the
serial baseline of ``benchmarks/throughput.py`` all run through it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E


class StepInfo(NamedTuple):
    """What one decision period gives back (NumPy)."""

    reward: float  # eq. (4) averaged over the period
    fx: np.ndarray  # [4] filtered eq. (1) forces at the end
    beta: float


class SerialRobot:
    """A C-MuJoCo robot on any scene, stepped with :func:`wheelleg_mjx.env.control_step`."""

    def __init__(self, m: mujoco.MjModel, config: E.EnvConfig | None = None):
        self.m = m
        self.d = mujoco.MjData(m)
        self.config = config or E.EnvConfig()
        self.ix = ctl.RobotIndex.from_model(m)
        self._wheels = np.array(self.ix.wheel_body)
        cfg, ix = self.config, self.ix
        self._step = jax.jit(
            lambda carry, qpos, qvel, act, wheels, a: E.control_step(
                cfg, ix, carry, qpos, qvel, act, wheels, a
            )
        )
        self.reset()

    def reset(self) -> None:
        """Home pose, at rest, controller state cleared."""
        mujoco.mj_resetDataKeyframe(self.m, self.d, self.m.key("home").id)
        mujoco.mj_forward(self.m, self.d)
        self.carry = E.init_step_carry(self.d.xpos[self._wheels])

    @property
    def sensors(self) -> ctl.Sensors:
        return ctl.sense(self.ix, self.d.qpos, self.d.qvel, self.d.act)

    def step(self, action: int) -> None:
        """One physics step holding ``action`` (physical id)."""
        ctrl, self.carry = self._step(
            self.carry,
            self.d.qpos,
            self.d.qvel,
            self.d.act,
            self.d.xpos[self._wheels],
            jnp.int32(action),
        )
        self.d.ctrl[:] = np.asarray(ctrl)
        mujoco.mj_step(self.m, self.d)

    def decide(self, action: int, on_step: Any = None) -> StepInfo:
        """Hold ``action`` for one decision period; ``on_step(robot)`` runs after each step."""
        self.carry = self.carry._replace(reward_sum=jnp.zeros((), jnp.float32))
        n = self.config.physics_steps_per_decision
        for _ in range(n):
            self.step(action)
            if on_step is not None:
                on_step(self)
        return StepInfo(
            reward=float(self.carry.reward_sum) / n,
            fx=np.asarray(self.carry.fx),
            beta=float(self.d.qpos[self.ix.pivot_q]),
        )

    def wheel_normal_forces(self) -> np.ndarray:
        """[4] total normal contact force on each wheel (N), from MuJoCo's contacts."""
        out = np.zeros(4)
        force = np.zeros(6)
        geoms = [self.m.geom(f"{n}_wheel_collision").id for n in ("fl", "fr", "rl", "rr")]
        for i in range(self.d.ncon):
            c = self.d.contact[i]
            for leg, g in enumerate(geoms):
                if g in (c.geom1, c.geom2):
                    mujoco.mj_contactForce(self.m, self.d, i, force)
                    out[leg] += force[0]
        return out
