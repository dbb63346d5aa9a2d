"""One robot in C MuJoCo, driven by the same jitted control step as the MJX environment.

This is the program a researcher would write without MJX: ``mujoco.mj_step`` on one CPU core,
with the package's own controller, force filter and reward (:func:`wheelleg_mjx.env.control_step`)
at every 1 ms step. By default each 300 ms decision is one compiled program, the control step and
C ``mj_step`` (an XLA custom call, :mod:`wheelleg_mjx._mj_step_ffi`) in one ``jax.lax.scan``, so
that no Python runs between two steps; ``SerialRobot(..., fused=False)`` calls the jitted control
step from Python every step instead. The scripted experiments, the physics tests of the
controller and the serial baseline of ``benchmarks/throughput.py`` all run through it.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import json
import pathlib
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wheelleg_mjx import _mj_step_ffi, configure_jax, nrbf
from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx.cli import (
    Parser,
    add_learner_flags,
    add_set_flag,
    env_config_from_flags,
    learner_flags_error,
)
from wheelleg_mjx.model import LEG_NAMES, scenes
from wheelleg_mjx.params import LearnerParams
from wheelleg_mjx.policy import save_policy


class StepInfo(NamedTuple):
    """What one decision period gives back (NumPy)."""

    reward: float  # eq. (4) averaged over the period
    fx: np.ndarray  # [4] filtered eq. (1) forces at the end
    beta: float


class FusedRecord(NamedTuple):
    """What each step of a fused decision saw and commanded (leading axis: the steps)."""

    carry: E.StepCarry  # the control step's carry before the step
    qpos: jax.Array  # [n, nq] float32, as the control step read them
    qvel: jax.Array  # [n, nv]
    act: jax.Array  # [n, na]
    wheel_pos: jax.Array  # [n, 4, 3]
    ctrl: jax.Array  # [n, nu] the commands given to mj_step


class SerialRobot:
    """A C-MuJoCo robot on any scene, stepped with :func:`wheelleg_mjx.env.control_step`.

    Two ways to run a decision, with the same control law (the jitted
    :func:`wheelleg_mjx.env.control_step`) and the same ``mj_step``:

    * fused (``fused=True``, the default where a C++ compiler is found): :meth:`decide` runs
      the whole decision period in one compiled program, a ``jax.lax.scan`` of the control step
      and C ``mj_step`` (:mod:`wheelleg_mjx._mj_step_ffi`), with no Python between two steps;
    * per step (``fused=False``, and :meth:`step`, and :meth:`decide` with ``on_step``): Python
      calls the jitted control step, then ``mj_step``, every millisecond. The serial baseline
      before the fused path, kept for comparison and for callers that watch every step.
    """

    def __init__(
        self, m: mujoco.MjModel, config: E.EnvConfig | None = None, fused: bool | None = None
    ):
        self.m = m
        self.d = mujoco.MjData(m)
        self.config = config or E.EnvConfig()
        self.ix = ctl.RobotIndex.from_model(m)
        self._wheels = np.array(self.ix.wheel_body)
        if fused is None:
            fused = _mj_step_ffi.available()
        self.fused = fused
        cfg, ix = self.config, self.ix
        self._step = jax.jit(
            lambda carry, qpos, qvel, act, wheels, a: E.control_step(
                cfg, ix, carry, qpos, qvel, act, wheels, a
            )
        )
        self._decision = jax.jit(self._fused_decision, static_argnames="record")
        # The custom call runs on the CPU backend only; elsewhere the program is put there.
        cpu = jax.devices("cpu")[0]
        on_cpu = jax.default_backend() == "cpu"
        self._on_cpu = contextlib.nullcontext if on_cpu else lambda: jax.default_device(cpu)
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
        n = self.config.physics_steps_per_decision
        if self.fused and on_step is None:
            self.run_fused(action)
        else:
            self.carry = self.carry._replace(reward_sum=jnp.zeros((), jnp.float32))
            for _ in range(n):
                self.step(action)
                if on_step is not None:
                    on_step(self)
        return StepInfo(
            reward=float(self.carry.reward_sum) / n,
            fx=np.asarray(self.carry.fx),
            beta=float(self.d.qpos[self.ix.pivot_q]),
        )

    def run_fused(self, action: int, record: bool = False) -> Any:
        """One decision period in one compiled program (control step and C ``mj_step``).

        Advances ``self.d`` and ``self.carry`` as :meth:`decide` does (the carry's reward sum
        restarts from zero, then ``physics_steps_per_decision`` calls of :meth:`step`). With
        ``record``, returns what each step saw and did: a :class:`FusedRecord` of arrays with a
        leading axis of the period's steps.
        """
        with self._on_cpu():
            d = self.d
            carry, rec = self._decision(
                self.carry,
                d.qpos,
                d.qvel,
                d.act,
                d.xpos[self._wheels],
                np.int32(action),
                record=record,
            )
            self.carry = jax.block_until_ready(carry)  # mj_step writes self.d until then
        return rec

    def _fused_decision(self, carry, qpos, qvel, act, wheels, action, record: bool):
        """Traced: the scan of :meth:`run_fused` from qpos ``[nq]``, qvel ``[nv]``, act ``[na]``
        and the wheel centres ``[4, 3]``; returns the carry after the period and the record."""
        cfg, ix = self.config, self.ix
        wheel_ids = tuple(int(b) for b in self._wheels)

        def body(c, _):
            carry, obs = c
            ctrl, new_carry = E.control_step(cfg, ix, carry, *obs, action)
            new_obs = _mj_step_ffi.mj_step(self.m, self.d, wheel_ids, ctrl)
            out = FusedRecord(carry, *obs, ctrl) if record else None
            return (new_carry, new_obs), out

        f32 = jnp.float32
        carry = carry._replace(reward_sum=jnp.zeros((), f32))
        obs = tuple(jnp.asarray(x, f32) for x in (qpos, qvel, act, wheels))
        (carry, _), rec = jax.lax.scan(
            body, (carry, obs), None, length=cfg.physics_steps_per_decision
        )
        return carry, rec

    def wheel_normal_forces(self) -> np.ndarray:
        """[4] total normal contact force on each wheel (N), from MuJoCo's contacts."""
        out = np.zeros(4)
        force = np.zeros(6)
        geoms = [self.m.geom(f"{n}_wheel_collision").id for n in LEG_NAMES]
        for i in range(self.d.ncon):
            c = self.d.contact[i]
            for leg, g in enumerate(geoms):
                if g in (c.geom1, c.geom2):
                    mujoco.mj_contactForce(self.m, self.d, i, force)
                    out[leg] += force[0]
        return out


@functools.cache
def _learner_steps(cfg: E.EnvConfig) -> tuple[Any, Any]:
    """The serial trainer's two jitted steps for one config, compiled once for all its trainers.

    ``choose`` draws the decision's action (eq. 6, then :func:`nrbf.persist`); ``learn`` does
    the decision's bookkeeping (:func:`env.end_decision`) and its eq. (5) update. Two calls per
    decision around the physics, with NumPy in and out, keep Python's share of a serial trial
    small.
    """
    env = E.make_env(cfg)
    lp = cfg.learner
    grid, optimizer = nrbf.make_grid(lp.force_scale), nrbf.make_optimizer(lp)

    def choose(weights, fx, beta, learning, key, k, temperature, prev_a, hold):
        beta, learning = beta[None], learning[None]
        key = jax.random.fold_in(key, k)
        a_sym, a_phys, s, q = nrbf.select_actions(
            lp, grid, weights, fx[None], beta, learning, key, temperature
        )
        a_sym, a_phys, hold = nrbf.persist(
            lp, a_sym, a_phys, beta, prev_a, hold, learning, temperature
        )
        return a_sym, a_phys, s, q, hold

    def learn(learner, state, kinematics, carry, s, q, a_sym):
        state, dec = E.end_decision(env, state, kinematics, carry)
        b = jax.tree.map(lambda x: jnp.asarray(x)[None], dec)  # B = 1
        transition = nrbf.Transition(
            s, q, a_sym, b.reward, b.fx, b.beta, b.terminal, b.valid, b.end_value
        )
        return state, dec.valid, nrbf.q_learning_step(lp, grid, optimizer, learner, transition)

    return jax.jit(choose), jax.jit(learn)


class SerialTrainer:
    """The paper's setting: one robot, one trial after another, C MuJoCo on one core.

    Same model, controller (:func:`wheelleg_mjx.env.control_step`), trial rules
    (:func:`wheelleg_mjx.env.trial_outcome`) and learner (:func:`wheelleg_mjx.nrbf.select_actions`,
    :func:`wheelleg_mjx.nrbf.q_learning_step`) as the MJX trainer with one environment; only the
    physics engine and the Python loop around it differ.
    """

    def __init__(self, config: E.EnvConfig | None = None, seed: int = 0):
        self.env = E.make_env(config)
        cfg = self.env.config
        self.robot = SerialRobot(self.env.mj_model, cfg)
        lp = cfg.learner
        self.grid = nrbf.make_grid(lp.force_scale)
        self.optimizer = nrbf.make_optimizer(lp)
        self.weights = E.initial_weights(cfg, self.grid.centres.shape[0])
        self.opt_state = self.optimizer.init(self.weights)
        self.trials_done = 0
        self.key = jax.random.PRNGKey(seed)
        self.physics_steps = 0
        self._choose, self._learn = _learner_steps(cfg)

    def _set_yaw(self, yaw: float) -> None:
        m = self.robot.m
        pos, quat = scenes.training_step_pose(self.env.config.track, yaw, self.env.config.robot)
        m.geom_pos[self.env.step_geom] = pos
        m.geom_quat[self.env.step_geom] = quat

    def trial(self, temperature: float, yaw: float | None = None) -> dict[str, Any]:
        """Run one trial (learning as it goes); returns its outcome, reward and stage (the
        furthest crossing milestone reached, :func:`wheelleg_mjx.model.scenes.stage_record`)."""
        cfg, r = self.env.config, self.robot
        self.key, k_yaw, k_act = jax.random.split(self.key, 3)
        if yaw is None:
            yaw = float(jax.random.uniform(k_yaw, (), minval=0.0, maxval=cfg.yaw_max))
        self._set_yaw(yaw)
        r.reset()
        # The trial's state as the MJX environment keeps it, with the C data's kinematics.
        state = E.EnvState(
            data=self._kinematics(),
            carry=r.carry,
            yaw=jnp.float32(yaw),
            time=jnp.zeros((), jnp.float32),
            learning=jnp.zeros((), bool),
            outcome=jnp.int32(E.RUNNING),
        )
        rewards, actions, stage = [], [], 0
        prev_a, hold = np.asarray([-1], np.int32), np.asarray([0], np.int32)
        t = np.float32(temperature)
        learner = nrbf.LearnerState(self.weights, self.opt_state, np.int32(self.trials_done))
        for k in range(cfg.decisions_per_trial):
            a_sym, a_phys, s, q, hold = self._choose(
                learner.weights,
                state.carry.fx,
                np.float32(r.d.qpos[r.ix.pivot_q]),
                state.learning,
                k_act,
                np.int32(k),
                t,
                prev_a,
                hold,
            )
            prev_a = a_phys
            action = int(a_phys[0])
            info = r.decide(action)
            self.physics_steps += cfg.physics_steps_per_decision
            state, valid, learner = self._learn(
                learner, state, self._kinematics(), r.carry, s, q, a_sym
            )
            if bool(valid):
                rewards.append(info.reward)
                actions.append(action)
            wheels = r.d.xpos[r._wheels]
            stage = max(stage, int(scenes.stage_index(cfg.track, wheels, cfg.robot, yaw=yaw)))
            if int(state.outcome) != E.RUNNING:
                break
        self.weights, self.opt_state = learner.weights, learner.opt_state
        self.trials_done += 1
        outcome = int(state.outcome)
        return {
            "outcome": E.OUTCOME_NAMES[outcome if outcome else E.TIMEOUT],
            "mean_reward": float(np.mean(rewards)) if rewards else 0.0,
            "yaw": yaw,
            "stage": scenes.stage_record(cfg.track, stage),
            "actions": actions,
        }

    def _kinematics(self) -> E.Kinematics:
        d = self.robot.d
        return E.Kinematics(d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.xpos.copy())


def main(argv: list[str] | None = None) -> int:
    """``python -m wheelleg_mjx.serial``: the paper's own setting, one trial after another."""
    configure_jax()
    p = Parser(
        prog="python -m wheelleg_mjx.serial",
        description="Serial Q-learning in C MuJoCo on one CPU core (the paper's setting): one "
        "robot, one trial after another, the same controller and learner as the MJX trainer.",
    )
    lp = LearnerParams()
    p.add_argument("--trials", type=int, default=500, help="trials to run (default 500)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    p.add_argument(
        "--out",
        type=pathlib.Path,
        default=None,
        help="folder for trials.jsonl (one line per trial) and policy.npz (the weights after "
        "the latest trial, for python -m wheelleg_mjx.evaluate --run); default: none",
    )
    add_learner_flags(p, lp)
    add_set_flag(p)
    args = p.parse_args(argv)
    if args.trials <= 0:
        p.error(f"--trials must be a positive integer, got {args.trials}")
    if (problem := learner_flags_error(args)) is not None:
        p.error(problem)
    try:
        config = env_config_from_flags(E.EnvConfig(), args)
    except ValueError as e:
        p.error(str(e))
    lp = config.learner
    trainer = SerialTrainer(config, seed=args.seed)
    if args.out is not None:
        try:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "trials.jsonl").write_text("")
        except OSError as e:
            p.error(f"--out {args.out}: {e.strerror}")
    counts: collections.Counter[str] = collections.Counter()
    start = time.perf_counter()
    for k in range(args.trials):
        res = trainer.trial(lp.temperature)
        counts[res["outcome"]] += 1
        print(
            f"trial {k + 1}/{args.trials}: {res['outcome']} at x = {trainer.robot.d.qpos[0]:.2f} m "
            f"(step yaw {res['yaw']:.1f}°), mean reward {res['mean_reward']:.4f} m²/s², "
            f"{time.perf_counter() - start:.0f} s",
            flush=True,
        )
        if args.out is not None:
            row = {k: v for k, v in res.items() if k != "actions"}
            row.update(trial=k + 1, x=float(trainer.robot.d.qpos[0]), actions=res["actions"])
            with open(args.out / "trials.jsonl", "a") as f:
                f.write(json.dumps(row) + "\n")
            save_policy(
                args.out / "policy.npz",
                np.asarray(trainer.weights),
                np.asarray(trainer.grid.centres),
                np.asarray(trainer.grid.widths),
                lp.force_scale,
                lp.nu,
            )
    summary = ", ".join(f"{n} {name}" for name, n in sorted(counts.items()))
    print(f"{args.trials} trials in {time.perf_counter() - start:.0f} s: {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
