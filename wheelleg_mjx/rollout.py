"""The pure core of training: the learner's state and the jitted round of parallel trials.

A round: B robots start at the home pose, each before a step of its own random yaw, and run
one trial each (a loop over 300 ms decisions, each a ``lax.scan`` over 1 ms physics steps).
Robots whose trial ends early are parked (masked) until every robot's trial has ended, and
the round ends there (a ``lax.while_loop``: at the latest after the trial's decisions); the
trial count that drives α counts completed trials. ``rounds_per_call`` rounds are scanned
inside one jitted call. Nothing here writes files or keeps state between calls: the loop,
the checkpoints and the metrics are :mod:`wheelleg_mjx.runner`'s.

Batching rule for the shared weights: see :func:`wheelleg_mjx.nrbf.batched_increment`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wheelleg_mjx import env as E
from wheelleg_mjx import nrbf

BACKENDS = ("mjx", "serial")  # TrainConfig.backend


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run: the environment, the batch and how long to train."""

    env: E.EnvConfig = E.EnvConfig()
    num_envs: int = 256
    trials: int = 500
    seed: int = 0
    rounds_per_call: int = 1
    eval_every: int = 0  # rounds between greedy evaluations; 0: only at the end
    checkpoint_every: int = 1  # rounds between checkpoints
    # The trainer that runs it: "mjx" (num_envs robots per round, this module) or "serial"
    # (one robot in C MuJoCo, wheelleg_mjx.serial: num_envs 1, a round is one trial).
    backend: str = "mjx"

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        for name in ("num_envs", "trials", "rounds_per_call", "checkpoint_every"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.eval_every < 0:
            raise ValueError(f"eval_every must be >= 0, got {self.eval_every!r}")
        lp = self.env.learner
        if not (math.isfinite(lp.temperature) and lp.temperature >= 0):
            raise ValueError(f"temperature must be >= 0 (0: greedy), got {lp.temperature!r}")
        if not (math.isfinite(lp.max_trial_time) and lp.max_trial_time > 0):
            raise ValueError(f"max trial time must be positive, got {lp.max_trial_time!r}")

    @property
    def rounds(self) -> int:
        """Rounds needed for at least ``trials`` trials, in whole calls."""
        calls = math.ceil(self.trials / (self.num_envs * self.rounds_per_call))
        return calls * self.rounds_per_call

    def physics_steps(self, decisions: int) -> int:
        """Physics steps the batch ran in ``decisions`` decisions: a round runs until its last
        robot ends, and the robots already ended (parked) step too."""
        return int(decisions) * self.num_envs * self.env.physics_steps_per_decision

    @property
    def physics_steps_per_round(self) -> int:
        """Physics steps of a round in which every robot runs the full trial length."""
        return self.num_envs * self.env.physics_steps_per_trial

    @property
    def program(self) -> tuple[E.EnvConfig, int, int]:
        """What shapes the compiled program: the environment (its temperature aside, which the
        round takes as an argument), the batch and the rounds per call. Runs that differ only
        in their temperature, length, seed or output folder share one compilation."""
        learner = dataclasses.replace(self.env.learner, temperature=0.0)
        return dataclasses.replace(self.env, learner=learner), self.num_envs, self.rounds_per_call

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrainConfig:
        from wheelleg_mjx.model.scenes import TrainingSpec
        from wheelleg_mjx.params import ControlParams, LearnerParams, RobotParams

        e = d["env"]
        env = E.EnvConfig(
            robot=RobotParams(**e["robot"]),
            control=ControlParams(**e["control"]),
            learner=LearnerParams(**e["learner"]),
            track=TrainingSpec(**e["track"]),
            yaw_max=e["yaw_max"],
        )
        return cls(**{**{k: v for k, v in d.items() if k != "env"}, "env": env})


class TrainState(NamedTuple):
    """What a run carries from round to round (and what a checkpoint holds)."""

    weights: jax.Array  # [375, 7] NRBF weights
    opt_state: Any  # optax state (the injected learning rate α)
    trials_done: jax.Array  # [] int32, completed trials
    key: jax.Array  # PRNG key
    round: jax.Array  # [] int32, rounds completed

    @property
    def learner(self) -> nrbf.LearnerState:
        return nrbf.LearnerState(self.weights, self.opt_state, self.trials_done)


class RoundMetrics(NamedTuple):
    """Counts and sums of one round (summed over robots and decisions)."""

    trials: jax.Array
    outcomes: jax.Array  # [6] trials ended per outcome (env.OUTCOME_NAMES)
    reward_sum: jax.Array  # sum of eq. (4) rewards over learning decisions
    updates: jax.Array  # learning decisions (transitions that updated the weights)
    action_counts: jax.Array  # [7] physical actions taken in learning decisions
    free_action_counts: jax.Array  # [7] the same, where no wheel touched an obstacle
    switches: jax.Array  # learning decisions whose action differs from the robot's previous one
    progress_sum: jax.Array  # sum over robots of the furthest x reached (m)
    alpha: jax.Array  # α at the end of the round
    final_outcomes: jax.Array  # [B] int32, how each robot's trial ended (env.OUTCOME_NAMES)
    decisions: jax.Array  # [] int32, decisions the round ran (all B robots at once)


class RoundCarry(NamedTuple):
    """What one decision of a round hands to the next."""

    learner: nrbf.LearnerState
    states: E.EnvState  # [B] the robots (parked at home once their trial has ended)
    best_x: jax.Array  # [B] furthest x reached (m)
    metrics: RoundMetrics
    prev_a: jax.Array  # [B] int32 physical action of the previous decision (−1: none)
    hold: jax.Array  # [B] int32 decisions the current exploratory draw is still held
    k: jax.Array  # [] int32 decisions run so far


class DecisionHook:
    """The host function the jitted round calls after every decision, ``fn(k, n, running)``.

    The compiled program is shared by every run of its shape, so the function is not part of
    it: the runner sets it for the length of a run (:meth:`calling`); by default nothing runs.
    """

    def __init__(self) -> None:
        self.fn: Callable[[Any, Any, Any], None] | None = None

    def __call__(self, k, n, running) -> None:
        if self.fn is not None:
            self.fn(k, n, running)

    def calling(self, fn: Callable[[Any, Any, Any], None] | None):
        hook = self

        class _Scope:
            def __enter__(self):
                self.previous, hook.fn = hook.fn, fn

            def __exit__(self, *exc):
                hook.fn = self.previous

        return _Scope()


class Trainer(NamedTuple):
    config: TrainConfig
    env: E.Env
    grid: nrbf.Grid
    optimizer: Any
    rollout: Any  # (ts, states, temperature, learn) -> (ts, states, metrics), one round
    reset: Any  # (yaws [B]) -> batched EnvState at the start of a trial
    run_rounds: Any  # (ts, temperature, learn, evaluate) -> (ts, metrics [rounds_per_call])
    on_decision: DecisionHook


def evaluation_yaws(yaw_max: float, num_envs: int) -> np.ndarray:
    """The step yaws of a greedy evaluation round: ``num_envs`` evenly spaced in [0, yaw_max]."""
    return np.linspace(0.0, yaw_max, num_envs, dtype=np.float32)


def init_train_state(trainer: Trainer, seed: int) -> TrainState:
    weights = E.initial_weights(trainer.env.config, trainer.grid.centres.shape[0])
    return TrainState(
        weights=weights,
        opt_state=trainer.optimizer.init(weights),
        trials_done=jnp.zeros((), jnp.int32),
        key=jax.random.PRNGKey(seed),
        round=jnp.zeros((), jnp.int32),
    )


def count_actions(mask: jax.Array, actions: jax.Array) -> jax.Array:
    """[7] int: how many of the masked robots took each physical action."""
    return jnp.sum(mask[:, None] & (actions[:, None] == jnp.arange(7)), 0)


def park(state: E.EnvState, home: E.EnvState) -> E.EnvState:
    """A robot whose trial has ended waits at home (masked) until the round ends."""
    done = state.outcome != E.RUNNING  # [B]

    def pick(h, s):
        return jnp.where(done.reshape(done.shape + (1,) * (s.ndim - done.ndim)), h, s)

    parked = jax.tree.map(pick, home, state)
    return parked._replace(outcome=state.outcome)


def idle_updates(lp: Any, learner: nrbf.LearnerState, skipped: jax.Array) -> nrbf.LearnerState:
    """The learner as ``skipped`` decisions in which no robot runs would leave it.

    Such a decision changes no weight (every transition is invalid) and ends no trial, but it
    steps the optimizer: its update count, and α set from the completed trials. A round that
    stops early applies them here, so that its state is the full-length round's.
    """
    opt = learner.opt_state
    lr = opt.hyperparams["learning_rate"]
    alpha = jnp.asarray(nrbf.alpha_schedule(lp)(learner.trials_done), jnp.result_type(lr))
    hyper = {**opt.hyperparams, "learning_rate": jnp.where(skipped > 0, alpha, lr)}
    opt = opt._replace(count=opt.count + skipped.astype(opt.count.dtype), hyperparams=hyper)
    return learner._replace(opt_state=opt)


def make_trainer(config: TrainConfig) -> Trainer:
    """Build the environment, the NRBF grid, the optimizer and the jitted round functions.

    Cached on ``config.program`` (values, not identities): runs of one shape share one
    trainer and so one compilation.
    """
    return _trainer_for(config.program)._replace(config=config)


@functools.cache
def _trainer_for(program: tuple[E.EnvConfig, int, int]) -> Trainer:
    env_config, b, rounds_per_call = program
    config = TrainConfig(env=env_config, num_envs=b, rounds_per_call=rounds_per_call)
    env = E.make_env(config.env)
    lp = env.config.learner
    grid = nrbf.make_grid(lp.force_scale)
    optimizer = nrbf.make_optimizer(lp)
    pivot_q = env.ix.pivot_q
    n = env.config.decisions_per_trial
    n_outcomes = len(E.OUTCOME_NAMES)
    on_decision = DecisionHook()

    def rollout(ts: TrainState, states: E.EnvState, temperature, learn, fixed_length=False):
        """One round from the given robot states: decisions until every trial has ended.

        The round stops after the first decision that leaves no robot running; with
        ``fixed_length`` (a traced bool: the same program) it runs all ``decisions_per_trial``
        decisions, parked robots and all, and gives the same result.
        """
        home = jax.vmap(E.reset, in_axes=(None, 0))(env, states.yaw)
        key, k_act = jax.random.split(ts.key)

        def decision(c: RoundCarry) -> RoundCarry:
            states, m = c.states, c.metrics
            beta = states.data.qpos[:, pivot_q]
            k_dec = jax.random.fold_in(k_act, c.k)
            a_sym, a_phys, s, q = nrbf.select_actions(
                lp,
                grid,
                c.learner.weights,
                states.carry.fx,
                beta,
                states.learning,
                k_dec,
                temperature,
            )
            a_sym, a_phys, hold = nrbf.persist(
                lp, a_sym, a_phys, beta, c.prev_a, c.hold, states.learning, temperature
            )
            active = states.outcome == E.RUNNING
            free = ~jax.vmap(E.touching_obstacle, in_axes=(None, 0))(env, states.data)
            new_states, dec = jax.vmap(E.decide, in_axes=(None, 0, 0))(env, states, a_phys)
            valid = dec.valid
            t = nrbf.Transition(
                s, q, a_sym, dec.reward, dec.fx, dec.beta, dec.terminal, valid, dec.end_value
            )
            updated = nrbf.q_learning_step(lp, grid, optimizer, c.learner, t)
            learner = jax.tree.map(lambda u, o: jnp.where(learn, u, o), updated, c.learner)
            ended = active & (new_states.outcome != E.RUNNING)
            learner = learner._replace(
                trials_done=learner.trials_done + jnp.sum(ended).astype(jnp.int32)
            )
            x = new_states.data.qpos[:, 0]
            m = m._replace(
                outcomes=m.outcomes
                + jnp.sum(
                    ended[:, None] & (new_states.outcome[:, None] == jnp.arange(n_outcomes)), 0
                ),
                reward_sum=m.reward_sum + jnp.sum(jnp.where(valid, dec.reward, 0.0)),
                updates=m.updates + jnp.sum(valid),
                action_counts=m.action_counts + count_actions(valid, a_phys),
                free_action_counts=m.free_action_counts + count_actions(valid & free, a_phys),
                switches=m.switches + jnp.sum(valid & (a_phys != c.prev_a)),
                decisions=m.decisions + 1,
            )
            best_x = jnp.where(active & jnp.isfinite(x), jnp.maximum(c.best_x, x), c.best_x)
            new_states = park(new_states, home)
            running = jnp.sum(new_states.outcome == E.RUNNING)
            jax.debug.callback(on_decision, c.k + 1, n, running)
            prev_a = jnp.where(new_states.outcome == E.RUNNING, a_phys, -1)
            return RoundCarry(learner, new_states, best_x, m, prev_a, hold, c.k + 1)

        m0 = RoundMetrics(
            trials=jnp.asarray(b, jnp.int32),
            outcomes=jnp.zeros(n_outcomes, jnp.int32),
            reward_sum=jnp.zeros((), jnp.float32),
            updates=jnp.zeros((), jnp.int32),
            action_counts=jnp.zeros(nrbf.N_ACTIONS, jnp.int32),
            free_action_counts=jnp.zeros(nrbf.N_ACTIONS, jnp.int32),
            switches=jnp.zeros((), jnp.int32),
            progress_sum=jnp.zeros((), jnp.float32),
            alpha=jnp.zeros((), jnp.float32),
            final_outcomes=jnp.zeros(b, jnp.int32),
            decisions=jnp.zeros((), jnp.int32),
        )
        c0 = RoundCarry(
            learner=ts.learner,
            states=states,
            best_x=jnp.zeros(b, jnp.float32),
            metrics=m0,
            prev_a=jnp.full(b, -1, jnp.int32),
            hold=jnp.zeros(b, jnp.int32),
            k=jnp.zeros((), jnp.int32),
        )

        # The round ends as soon as every robot's trial has ended (unless ``fixed_length``).
        def more(c: RoundCarry) -> jax.Array:
            return (c.k < n) & (fixed_length | jnp.any(c.states.outcome == E.RUNNING))

        c = jax.lax.while_loop(more, decision, c0)
        idle = idle_updates(lp, c.learner, n - c.k)
        learner = jax.tree.map(lambda i, o: jnp.where(learn, i, o), idle, c.learner)
        c = c._replace(learner=learner)
        states, m = c.states, c.metrics
        timeouts = jnp.sum(states.outcome == E.RUNNING).astype(jnp.int32)
        trials_done = c.learner.trials_done + timeouts
        m = m._replace(
            outcomes=m.outcomes.at[E.TIMEOUT].add(timeouts),
            progress_sum=jnp.sum(c.best_x),
            final_outcomes=jnp.where(states.outcome == E.RUNNING, E.TIMEOUT, states.outcome),
            alpha=nrbf.alpha_schedule(lp)(trials_done).astype(jnp.float32),
        )
        w, opt_state = c.learner.weights, c.learner.opt_state
        ts = TrainState(w, opt_state, trials_done, key, ts.round + 1)
        return ts, states, m

    def one_round(ts: TrainState, temperature, learn, evaluate):
        key, k_yaw = jax.random.split(ts.key)
        drawn = jax.random.uniform(k_yaw, (b,), minval=0.0, maxval=env.config.yaw_max)
        even = jnp.asarray(evaluation_yaws(env.config.yaw_max, b))
        yaws = jnp.where(evaluate, even, drawn)
        states = jax.vmap(E.reset, in_axes=(None, 0))(env, yaws)
        ts, _, m = rollout(ts._replace(key=key), states, temperature, learn)
        return ts, m

    def run_rounds(ts: TrainState, temperature, learn, evaluate):
        def body(ts, _):
            return one_round(ts, temperature, learn, evaluate)

        return jax.lax.scan(body, ts, None, length=rounds_per_call)

    return Trainer(
        config=config,
        env=env,
        grid=grid,
        optimizer=optimizer,
        rollout=jax.jit(rollout),
        reset=jax.jit(jax.vmap(functools.partial(E.reset, env))),
        run_rounds=jax.jit(run_rounds),
        on_decision=on_decision,
    )


@functools.cache
def _compiled(program: tuple[E.EnvConfig, int, int], runs: int | None) -> Any:
    trainer = _trainer_for(program)
    ts = init_train_state(trainer, 0)
    if runs is None:
        fn, temperature = trainer.run_rounds, jnp.float32(0.0)
    else:
        fn = jax.jit(jax.vmap(trainer.run_rounds, in_axes=(0, 0, None, None)))
        ts = jax.tree.map(lambda x: jnp.stack([x] * runs), ts)
        temperature = jnp.zeros(runs, jnp.float32)
    return fn.lower(ts, temperature, True, False).compile()


def compiled_rounds(trainer: Trainer, runs: int | None = None) -> Any:
    """``trainer.run_rounds`` compiled ahead of time, so that compile time is measured apart
    from run time: ``(ts, temperature, learn, evaluate) -> (ts, metrics [rounds_per_call])``.

    With ``runs``, ``vmap``-ped over a leading axis of ``runs`` independent runs (of ``ts``
    and of the temperatures). Cached on the program's values and ``runs``; one program serves
    training and the greedy evaluation.
    """
    return _compiled(trainer.config.program, runs)
