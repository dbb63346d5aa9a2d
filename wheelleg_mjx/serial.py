"""One robot in C MuJoCo, driven by the same jitted control step as the MJX environment.

This is the program a researcher would write without MJX: ``mujoco.mj_step`` on one CPU core,
with the package's own controller, force filter and reward (:func:`wheelleg_mjx.env.control_step`)
at every 1 ms step. By default each 300 ms decision is one compiled program, the control step and
C ``mj_step`` (an XLA custom call, :mod:`wheelleg_mjx._mj_step_ffi`) in one ``jax.lax.scan``, so
that no Python runs between two steps; ``SerialRobot(..., fused=False)`` calls the jitted control
step from Python every step instead. The scripted experiments, the physics tests of the
controller and the serial baseline of ``benchmarks/throughput.py`` all run through it.

:class:`SerialTrainer` is the paper's serial learner on that robot, and :func:`train` runs it
into the run folder that ``train --out`` writes (``train --backend serial`` and
``python -m wheelleg_mjx.serial``), checkpoints every ``--checkpoint-every`` trials and
bit-identical ``--resume`` included. :func:`greedy_training_track` and
:func:`greedy_paper_suite` evaluate a learned policy greedily, with the share of action 1 away
from the obstacles (:func:`touching_obstacle`, C MuJoCo's counterpart of
:func:`wheelleg_mjx.env.touching_obstacle`).

    python -m wheelleg_mjx.serial --trials 500 --max-trial-time 40 --out runs/s
    python -m wheelleg_mjx.serial --resume runs/s --trials 1000
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import functools
import json
import pathlib
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wheelleg_mjx import _mj_step_ffi, configure_jax, interrupt, nrbf, runner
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
from wheelleg_mjx.policy import POLICY_FILENAME, save_policy
from wheelleg_mjx.rollout import ChunkMetrics, TrainConfig, TrainState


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


class TrialStats(NamedTuple):
    """What one trial of :meth:`SerialTrainer.trial` adds to its block's metrics (NumPy)."""

    outcome: int  # env.OUTCOME_NAMES index, never RUNNING (a time-out is TIMEOUT)
    reward_sum: float  # sum of eq. (4) over the valid (learning) decisions
    updates: int  # valid decisions
    action_counts: np.ndarray  # [7] physical actions of the valid decisions
    free_action_counts: np.ndarray  # [7] the same, where no wheel touched an obstacle
    switches: int  # valid decisions whose action differs from the previous decision's
    best_x: float  # furthest chassis x reached (m)
    decisions: int  # decisions run


def obstacle_pairs(m: mujoco.MjModel) -> tuple[tuple[int, int], ...]:
    """(robot geom, obstacle geom) pairs that can touch: the contacts that
    :func:`wheelleg_mjx.env.touching_obstacle` looks at in MJX."""
    obstacles = scenes.obstacle_geoms(m)
    pairs = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == 0:
            continue
        for o in obstacles:
            if (m.geom_contype[g] & m.geom_conaffinity[o]) or (
                m.geom_contype[o] & m.geom_conaffinity[g]
            ):
                pairs.append((g, o))
    return tuple(pairs)


def touching_obstacle(m: mujoco.MjModel, d: mujoco.MjData, pairs: Any) -> bool:
    """A wheel touches an obstacle: one of ``pairs`` (:func:`obstacle_pairs`) is closer than
    :data:`wheelleg_mjx.env.OBSTACLE_CONTACT_DISTANCE` (C MuJoCo's signed geom distance, as
    MJX's contact distance; both at the kinematics of the last step's start)."""
    dmax = E.OBSTACLE_CONTACT_DISTANCE
    return any(mujoco.mj_geomDistance(m, d, g, o, dmax, None) < dmax for g, o in pairs)


@functools.lru_cache(maxsize=8)
def _shared_robot(config: E.EnvConfig) -> tuple[E.Env, SerialRobot]:
    """The training track of ``config`` and its C-MuJoCo robot, built (and its decision program
    compiled) once per process: the trainers of one config share them, each trial resets the
    robot and poses the step."""
    env = E.make_env(config)
    return env, SerialRobot(env.mj_model, env.config)


class SerialTrainer:
    """The paper's setting: one robot, one trial after another, C MuJoCo on one core.

    Same model, controller (:func:`wheelleg_mjx.env.control_step`), trial rules
    (:func:`wheelleg_mjx.env.trial_outcome`) and learner (:func:`wheelleg_mjx.nrbf.select_actions`,
    :func:`wheelleg_mjx.nrbf.q_learning_step`) as the MJX trainer with one environment; only the
    physics engine and the Python loop around it differ. Its state (:attr:`state`) is a
    :class:`wheelleg_mjx.rollout.TrainState` whose chunk counts trials; :func:`train` runs it
    into a run folder.
    """

    def __init__(self, config: E.EnvConfig | None = None, seed: int = 0):
        self.env, self.robot = _shared_robot(config or E.EnvConfig())
        cfg = self.env.config
        lp = cfg.learner
        self.grid = nrbf.make_grid(lp.force_scale)
        self.optimizer = nrbf.make_optimizer(lp)
        self.weights = E.initial_weights(cfg, self.grid.centres.shape[0])
        self.opt_state = self.optimizer.init(self.weights)
        self.trials_done = 0
        self.key = jax.random.PRNGKey(seed)
        self.physics_steps = 0
        self.last: TrialStats | None = None  # the latest trial's stats
        self._pairs = obstacle_pairs(self.env.mj_model)
        self._choose, self._learn = _learner_steps(cfg)

    @property
    def state(self) -> TrainState:
        """The learner's state as the MJX trainer's checkpoints hold it (chunk: trials)."""
        n = jnp.int32(self.trials_done)
        return TrainState(self.weights, self.opt_state, n, self.key, n)

    def load_state(self, ts: TrainState) -> None:
        """Continue from ``ts`` (:attr:`state`, e.g. a restored checkpoint)."""
        self.weights, self.opt_state, self.key = ts.weights, ts.opt_state, ts.key
        self.trials_done = int(ts.trials_done)

    def _set_yaw(self, yaw: float) -> None:
        cfg, r = self.env.config, self.robot
        scenes.pose_c_training_step(r.m, r.d, self.env.step_geom, cfg.track, yaw, cfg.robot)

    def trial(
        self, temperature: float, yaw: float | None = None, learn: bool = True
    ) -> dict[str, Any]:
        """Run one trial (learning as it goes); returns its outcome, reward and stage (the
        furthest crossing milestone reached, :func:`wheelleg_mjx.model.scenes.stage_record`).

        With ``learn`` False (a greedy evaluation at ``temperature`` 0 and a given ``yaw``) the
        weights, the trial count and the PRNG key stay as they are. :attr:`last` holds the
        trial's :class:`TrialStats`.
        """
        cfg, r = self.env.config, self.robot
        if learn:
            self.key, k_yaw, k_act = jax.random.split(self.key, 3)
        else:
            k_yaw, k_act = jax.random.split(self.key)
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
        counts, free_counts = np.zeros(nrbf.N_ACTIONS, int), np.zeros(nrbf.N_ACTIONS, int)
        switches, best_x, decisions = 0, 0.0, 0
        prev_a, hold = np.asarray([-1], np.int32), np.asarray([0], np.int32)
        t = np.float32(nrbf.trial_temperature(cfg.learner, temperature, self.trials_done))
        # Q(λ)'s traces (an option beyond the paper) start from zero in every trial.
        traces = nrbf.initial_traces(cfg.learner, 1, self.grid.centres.shape[0])
        learner = nrbf.LearnerState(
            self.weights, self.opt_state, np.int32(self.trials_done), traces
        )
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
            free = not touching_obstacle(r.m, r.d, self._pairs)
            action = int(a_phys[0])
            switched = action != int(prev_a[0])
            prev_a = a_phys
            info = r.decide(action)
            self.physics_steps += cfg.physics_steps_per_decision
            decisions += 1
            state, valid, updated = self._learn(
                learner, state, self._kinematics(), r.carry, s, q, a_sym
            )
            if learn:
                learner = updated
            if bool(valid):
                rewards.append(info.reward)
                actions.append(action)
                counts[action] += 1
                free_counts[action] += free
                switches += switched
            wheels = r.d.xpos[r._wheels]
            stage = max(stage, int(scenes.stage_index(cfg.track, wheels, cfg.robot, yaw=yaw)))
            x = float(r.d.qpos[0])
            if np.isfinite(x):
                best_x = max(best_x, x)
            if int(state.outcome) != E.RUNNING:
                break
        if learn:
            self.weights, self.opt_state = learner.weights, learner.opt_state
            self.trials_done += 1
        outcome = int(state.outcome) or E.TIMEOUT
        self.last = TrialStats(
            outcome,
            float(np.sum(rewards)),
            len(rewards),
            counts,
            free_counts,
            switches,
            best_x,
            decisions,
        )
        return {
            "outcome": E.OUTCOME_NAMES[outcome],
            "mean_reward": float(np.mean(rewards)) if rewards else 0.0,
            "yaw": yaw,
            "stage": scenes.stage_record(cfg.track, stage),
            "actions": actions,
        }

    def greedy_policy(self) -> Any:
        """The current weights as a :class:`wheelleg_mjx.policy.Policy` (eq. (3) on eq. (8))."""
        from wheelleg_mjx.policy import Policy

        lp, g = self.env.config.learner, self.grid
        return Policy(
            np.asarray(self.weights, np.float64),
            np.asarray(g.centres),
            np.asarray(g.widths),
            lp.force_scale,
            lp.nu,
        )

    def _kinematics(self) -> E.Kinematics:
        d = self.robot.d
        return E.Kinematics(d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.xpos.copy())


# ----------------------------------------------------------------------------- the run folder

CHECKPOINT_EVERY = 50  # trials between checkpoints (all kept: Fig. 6 reads every one)
TRIALS_FILE = "trials.jsonl"
GREEDY_PAPER_FILE = "greedy-paper.jsonl"  # the final greedy policy on the paper's 14 cases
EVAL_TRIAL_TIME = LearnerParams().eval_trial_time  # s: the greedy evaluations' trials (60 s)


def serial_config(
    env: E.EnvConfig, trials: int, seed: int, checkpoint_every: int = CHECKPOINT_EVERY
) -> TrainConfig:
    """The :class:`TrainConfig` of a serial run: one robot, a chunk is one trial."""
    return TrainConfig(
        env=env,
        num_envs=1,
        trials=trials,
        seed=seed,
        checkpoint_every=checkpoint_every,
        backend="serial",
    )


class _Block:
    """The metrics of the trials since the last checkpoint, as a :class:`ChunkMetrics`."""

    def __init__(self) -> None:
        self.stats: list[TrialStats] = []
        self.start = time.perf_counter()

    def metrics(self, alpha: float) -> ChunkMetrics:
        st = self.stats
        outcomes = np.bincount([x.outcome for x in st], minlength=len(E.OUTCOME_NAMES))
        return ChunkMetrics(
            trials=len(st),
            outcomes=outcomes,
            reward_sum=sum(x.reward_sum for x in st),
            updates=sum(x.updates for x in st),
            action_counts=np.sum([x.action_counts for x in st], axis=0),
            free_action_counts=np.sum([x.free_action_counts for x in st], axis=0),
            switches=sum(x.switches for x in st),
            progress_sum=sum(x.best_x for x in st),
            alpha=alpha,
            final_outcomes=np.asarray([x.outcome for x in st]),
            decisions=sum(x.decisions for x in st),
            running=sum(x.decisions for x in st),  # one robot, running in every decision
        )


def format_duration(seconds: float) -> str:
    """``42 s``, ``3.5 min`` or ``1.2 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


def _read_jsonl(path: pathlib.Path) -> list[dict[str, Any]]:
    """The rows of a JSON-lines file; a last line cut short (a killed run) is left out."""
    if not path.is_file():
        return []
    rows = []
    lines = [x for x in path.read_text().splitlines() if x.strip()]
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except ValueError:
            if i < len(lines) - 1:
                raise
    return rows


def _write_jsonl(path: pathlib.Path, rows: list[dict[str, Any]]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def train(
    config: TrainConfig,
    out: pathlib.Path | None,
    resume: bool = False,
    log: Callable[[str], None] = print,
) -> SerialTrainer:
    """Run (or, with ``resume``, continue) the serial run ``config`` into the folder ``out``.

    ``out`` gets what ``train --out`` writes (:mod:`wheelleg_mjx.runner`): ``config.json``,
    ``metrics.jsonl`` (a ``train`` row per ``config.checkpoint_every`` trials), orbax
    ``checkpoints/<trials>/`` at trial 0, every ``checkpoint_every`` trials and the last (all
    kept), ``policy.npz``, and ``trials.jsonl`` (one line per trial). ``resume`` continues
    from the last checkpoint, bit-identically to a run never stopped; lines written after it
    are dropped. ``out`` None: nothing is written. Returns the trainer after the last trial.
    """
    trainer = SerialTrainer(config.env, seed=config.seed)
    lp = config.env.learner
    rows: list[dict[str, Any]] = []
    mngr = None
    if out is not None:
        out = pathlib.Path(out)
        trials_file, metrics_file = out / TRIALS_FILE, out / runner.METRICS_FILE
        if resume:
            for tmp in (out / runner.CHECKPOINT_DIR).glob("*.orbax-checkpoint-tmp*"):
                shutil.rmtree(tmp, ignore_errors=True)  # a save the kill cut short
            trainer.load_state(runner.restore_checkpoint(out, trainer.state)[0])
            done = trainer.trials_done
            rows = _read_jsonl(trials_file)[:done]
            if len(rows) != done:
                raise runner.UsageError(
                    f"--resume {out}: {TRIALS_FILE} has {len(rows)} trials, the checkpoint {done}"
                )
            metrics = [r for r in _read_jsonl(metrics_file) if r["trials_done"] <= done]
            _write_jsonl(trials_file, rows)
            _write_jsonl(metrics_file, metrics)
            log(f"resumed {out} at trial {done}")
        else:
            out.mkdir(parents=True, exist_ok=True)
            trials_file.write_text("")
            metrics_file.write_text("")
        (out / runner.CONFIG_FILE).write_text(json.dumps(config.to_json(), indent=2))
        mngr = runner.checkpointer(out, max_to_keep=None)
        if not resume:
            runner.save_checkpoint(mngr, trainer.state, step=0)

    def save_policy_file() -> None:
        if out is not None:
            w, g = np.asarray(trainer.weights), trainer.grid
            save_policy(
                out / POLICY_FILENAME,
                w,
                np.asarray(g.centres),
                np.asarray(g.widths),
                lp.force_scale,
                lp.nu,
            )

    counts = collections.Counter(r["outcome"] for r in rows)
    start, first = time.perf_counter(), trainer.trials_done
    block = _Block()
    n = config.trials
    while trainer.trials_done < n:
        res = trainer.trial(lp.temperature)
        k = trainer.trials_done
        counts[res["outcome"]] += 1
        block.stats.append(trainer.last)
        elapsed = time.perf_counter() - start
        left = elapsed / (k - first) * (n - k)
        log(
            f"trial {k}/{n}: {res['outcome']} at x = {trainer.robot.d.qpos[0]:.2f} m "
            f"(step yaw {res['yaw']:.1f}°), mean reward {res['mean_reward']:.4f} m²/s², "
            f"{counts['success']} successes, {elapsed:.0f} s, {format_duration(left)} left"
        )
        if out is None:
            continue
        row = {key: v for key, v in res.items() if key != "actions"}
        row.update(trial=k, x=float(trainer.robot.d.qpos[0]), actions=res["actions"])
        with open(out / TRIALS_FILE, "a") as f:
            f.write(json.dumps(row) + "\n")
        save_policy_file()
        if k % config.checkpoint_every == 0 or k >= n:
            seconds = time.perf_counter() - block.start
            alpha = float(nrbf.alpha_schedule(lp)(k))
            m = runner.metrics_row("train", trainer.state, block.metrics(alpha), seconds, config)
            with open(out / runner.METRICS_FILE, "a") as f:
                f.write(json.dumps(m) + "\n")
            runner.save_checkpoint(mngr, trainer.state, step=k)
            log(
                f"  checkpoint {k}: {m['successes']} successes in the last {m['trials']} "
                f"trials, α {m['alpha']:.4f}, {m['steps_per_s'] / 1e3:.1f} K steps/s"
            )
            block = _Block()
    save_policy_file()
    summary = ", ".join(f"{c} {name}" for name, c in sorted(counts.items()))
    log(f"{trainer.trials_done} trials in {time.perf_counter() - start:.0f} s: {summary}")
    return trainer


# ----------------------------------------------------------------------------- greedy evaluation


def eval_config(env: E.EnvConfig, trial_time: float, mirror: bool = False) -> E.EnvConfig:
    """``env`` with greedy trials of ``trial_time`` seconds, on the track's side ``mirror``."""
    lp = dataclasses.replace(env.learner, max_trial_time=trial_time)
    track = dataclasses.replace(env.track, mirror=mirror)
    return dataclasses.replace(env, learner=lp, track=track)


def greedy_training_track(weights: Any, env: E.EnvConfig, yaws: Sequence[float]) -> dict[str, Any]:
    """The greedy policy of ``weights`` (t = 0, no learning) on the training track of ``env``
    at each of ``yaws``, as the MJX trainer's greedy evaluation runs it (:func:`eval_config`
    gives the trial time and the side).

    Returns per yaw: ``outcomes`` (names), ``progress_m`` (furthest x), and in all:
    ``reward_sum``, ``updates``, ``action_counts`` and ``free_action_counts`` ``[7]``.
    """
    trainer = SerialTrainer(env)
    trainer.weights = jnp.asarray(weights, jnp.float32)
    out: dict[str, Any] = {"yaws": [float(y) for y in yaws], "outcomes": [], "progress_m": []}
    reward, updates = 0.0, 0
    counts, free = np.zeros(nrbf.N_ACTIONS, int), np.zeros(nrbf.N_ACTIONS, int)
    for yaw in yaws:
        trainer.trial(0.0, yaw=float(yaw), learn=False)
        st = trainer.last
        out["outcomes"].append(E.OUTCOME_NAMES[st.outcome])
        out["progress_m"].append(st.best_x)
        reward, updates = reward + st.reward_sum, updates + st.updates
        counts, free = counts + st.action_counts, free + st.free_action_counts
    out.update(
        reward_sum=reward,
        updates=updates,
        action_counts=counts.tolist(),
        free_action_counts=free.tolist(),
    )
    return out


def greedy_paper_suite(
    policy: Any, env: E.EnvConfig, log: Callable[[str], None] | None = None
) -> list[dict[str, Any]]:
    """The greedy ``policy`` (a :class:`wheelleg_mjx.policy.Policy`) on the paper's 14 cases
    (:func:`wheelleg_mjx.evaluate.paper_suite`) in C MuJoCo with ``env``'s trial time: the
    rows of ``evaluate --json``, each with ``free_actions`` ``[7]`` (its learning decisions
    taken where no wheel touched an obstacle)."""
    from wheelleg_mjx import evaluate as ev

    evaluator, results = ev.Evaluator(env), []
    for case in ev.paper_suite():
        greedy = ev.Greedy(policy, env.learner.start_speed)
        free = np.zeros(nrbf.N_ACTIONS, int)
        pairs: dict[int, Any] = {}

        def tally(robot: SerialRobot, action: int, greedy=greedy, free=free, pairs=pairs):
            if greedy.learning:
                p = pairs.setdefault(id(robot.m), obstacle_pairs(robot.m))
                free[action] += not touching_obstacle(robot.m, robot.d, p)

        r = evaluator.run(greedy, case, on_decision=tally)
        r["free_actions"] = free.tolist()
        results.append(r)
        if log is not None:
            log(f"  {case.label}: {r['outcome']} after {r['time_s']:.1f} s ({r['wall_s']:.0f} s)")
    return results


def final_evaluation(
    trainer: SerialTrainer,
    out: pathlib.Path | None,
    trial_time: float = EVAL_TRIAL_TIME,
    log: Callable[[str], None] | None = None,
) -> str:
    """The trainer's greedy policy on the paper's 14 cases (``trial_time`` s each): the rows
    go to ``out/greedy-paper.jsonl`` (``evaluate --json``'s), evaluate's table is returned."""
    from wheelleg_mjx import evaluate as ev

    policy = trainer.greedy_policy()
    env = eval_config(trainer.env.config, trial_time, trainer.env.config.track.mirror)
    results = greedy_paper_suite(policy, env, log=log)
    name = f"learned ({out})" if out is not None else "learned"
    if out is not None:
        _write_jsonl(out / GREEDY_PAPER_FILE, [{"policy": name, **r} for r in results])
    return ev.table(results, name)


# ----------------------------------------------------------------------------- the CLI


def add_run_flags(p: argparse.ArgumentParser) -> None:
    """``--checkpoint-every`` and ``--resume`` of the serial run folder."""
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=CHECKPOINT_EVERY,
        metavar="K",
        help=f"trials between checkpoints, all kept (default {CHECKPOINT_EVERY}); "
        "python -m wheelleg_mjx.fig6 --run DIR draws every one",
    )
    p.add_argument(
        "--resume",
        type=pathlib.Path,
        default=None,
        metavar="DIR",
        help="continue the run in DIR from its last checkpoint with its saved config "
        "(only --trials may be changed); bit-identical to a run never stopped",
    )


def resume_config(out: pathlib.Path, trials: int | None) -> TrainConfig:
    """The saved config of the serial run in ``out`` (``trials`` replacing its own if given);
    UsageError if there is none or it is not a serial run."""
    file = out / runner.CONFIG_FILE
    if not file.is_file():
        raise runner.UsageError(f"--resume {out}: no {runner.CONFIG_FILE} there")
    try:
        config = TrainConfig.from_json(json.loads(file.read_text()))
        if trials is not None:
            config = dataclasses.replace(config, trials=trials)
    except (ValueError, KeyError, TypeError) as e:
        raise runner.UsageError(f"--resume {out}: unreadable {runner.CONFIG_FILE} ({e})") from None
    if config.backend != "serial":
        raise runner.UsageError(
            f"--resume {out}: a {config.backend} run; continue it with python -m wheelleg_mjx.train"
        )
    return config


def main(argv: list[str] | None = None) -> int:
    """``python -m wheelleg_mjx.serial``: the paper's own setting, one trial after another."""
    configure_jax()
    p = Parser(
        prog="python -m wheelleg_mjx.serial",
        description="Serial Q-learning in C MuJoCo on one CPU core (the paper's setting): one "
        "robot, one trial after another, the same controller and learner as the MJX trainer.",
    )
    lp = LearnerParams()
    p.add_argument("--trials", type=int, default=None, help="trials to run (default 500)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    p.add_argument(
        "--out",
        type=pathlib.Path,
        default=None,
        help="run folder: config.json, metrics.jsonl, checkpoints/, policy.npz (the weights "
        "after the latest trial) and trials.jsonl (one line per trial), as train --out writes, "
        "for evaluate, fig6 and render --run; default: none",
    )
    add_run_flags(p)
    add_learner_flags(p, lp)
    add_set_flag(p)
    args = p.parse_args(argv)
    if args.trials is not None and args.trials <= 0:
        p.error(f"--trials must be a positive integer, got {args.trials}")
    if args.checkpoint_every <= 0:
        p.error(f"--checkpoint-every must be a positive integer, got {args.checkpoint_every}")
    if (problem := learner_flags_error(args)) is not None:
        p.error(problem)
    try:
        if args.resume is not None:
            out = args.resume
            config = resume_config(out, args.trials)
        else:
            out = args.out
            try:
                env = env_config_from_flags(E.EnvConfig(), args)
            except ValueError as e:
                raise runner.UsageError(str(e)) from None
            config = serial_config(env, args.trials or 500, args.seed, args.checkpoint_every)
            if out is not None and out.exists() and not out.is_dir():
                raise runner.UsageError(f"--out {out} is a file, not a folder")
            if out is not None and (out / runner.CHECKPOINT_DIR).exists():
                raise runner.UsageError(f"--out {out} already holds a run; use --resume {out}")
            if out is not None:
                try:
                    out.mkdir(parents=True, exist_ok=True)
                except OSError as e:
                    raise runner.UsageError(f"--out {out}: {e.strerror}") from None
        train(config, out, resume=args.resume is not None, log=lambda x: print(x, flush=True))
    except runner.UsageError as e:
        p.error(str(e))
    except KeyboardInterrupt:
        return interrupt.report("wheelleg_mjx.serial", args.resume or args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
