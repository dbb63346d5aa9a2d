"""The pure core of training: the learner's state and the jitted chunk of flowing trials.

B robots run on the training track, each before a step of its own yaw, and share one
Q-function. The jitted unit is a *chunk*: ``chunk_decisions`` 300 ms decisions (a
``lax.scan``), each a ``lax.scan`` over 1 ms physics steps, ``vmap``-ped over the robots once.
How a robot's next trial starts is the *mode*, a traced argument of the one program:

- ``FLOW`` (training, the default schedule): a robot whose trial has ended (success,
  sideways, tipped, blow-up, time-out) starts its next trial at the next decision, from the
  home pose, before a newly drawn step yaw. The batch stays full and the robots spread over
  every phase of a trial, as in Brax's or PureJaxRL's auto-reset.
- ``ROUNDS`` (training, the other schedule): ended robots wait, parked at home and masked,
  until every robot's trial has ended; then all start their next trial together.
- ``ONCE`` (the greedy evaluation): each robot runs the one trial it was given, of
  ``learner.eval_trial_time`` rather than the training trials' ``max_trial_time``
  (:func:`trial_time_limit`), and then stays parked; decisions after the last robot has ended
  are skipped.

Each decision updates the shared weights from the transitions of the robots that ran in it,
with α = α(trials completed before the decision), and counts the trials that ended in it. The
chunk carries the robots (:class:`Robots`) to the next chunk, so that training, checkpoints
and resume go chunk by chunk. Nothing here writes files: the loop, the checkpoints and the
metrics are :mod:`wheelleg_mjx.runner`'s.

Batching rule for the shared weights: see :func:`wheelleg_mjx.nrbf.q_learning_step`.

Several devices (``devices`` of :func:`make_trainer`): the chunk program is split over a
:class:`jax.sharding.Mesh` of the first ``devices`` local devices, with axes ``runs`` and
``robots`` (:func:`mesh_shape`). The robots' arrays are sharded over the robot axis (and, for
R stacked runs, their leading axis over the run axis); the learner's state is replicated, a
stacked one split over the run axis, so that each run's NRBF weights sit on every device that
holds its robots. Each device steps its own robots: the per-robot functions run under one
``shard_map`` over the robot axis (:func:`per_robot`), so that no part of the physics, a
batched Cholesky factorisation included, is replicated. The rest (action choice, the batched
Q-update, the counts) is written for the whole batch and partitioned by ``jit``: the sums over
the robots of the update's loads and drives (eq. 9) and of the metrics become all-reduces
over the robot axis. The result is that of one device up to float rounding (the order of the
sums); the random draws do not depend on the split (``jax_threefry_partitionable``). With one
device nothing of this is in the program.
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
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from wheelleg_mjx import env as E
from wheelleg_mjx import nrbf
from wheelleg_mjx.params import LearnerParams

SCHEDULES = ("flow", "rounds")  # TrainConfig.schedule
BACKENDS = ("mjx", "serial")  # TrainConfig.backend
FLOW, ROUNDS, ONCE = range(3)  # the chunk's mode (traced)
NOT_STARTED = -1  # EnvState.outcome of a robot that waits for its first trial
RUNS, ROBOTS = "runs", "robots"  # the axes of the device mesh
SEQUENTIAL_UNSPLIT = (
    "learner.batch_update=sequential applies a run's robots one after another and is not "
    "split over devices: give --devices 1 (reproduce: a number of devices that divides the runs)"
)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run: the environment, the batch, the schedule and how long to train."""

    env: E.EnvConfig = E.EnvConfig()
    num_envs: int = 256
    trials: int = 500  # completed trials after which the run stops (at the end of a chunk)
    seed: int = 0
    chunk_decisions: int = 50  # decisions per jitted call (15 s of every robot's trials)
    schedule: str = "flow"  # SCHEDULES
    eval_every: int = 0  # chunks between greedy evaluations; 0: only at the end
    checkpoint_every: int = 1  # chunks between checkpoints
    # The trainer that runs it: "mjx" (num_envs robots in chunks of decisions, this module) or
    # "serial" (one robot in C MuJoCo, wheelleg_mjx.serial: num_envs 1, a chunk is one trial).
    backend: str = "mjx"

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        for name in ("num_envs", "trials", "chunk_decisions", "checkpoint_every"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(
                f"schedule must be one of {', '.join(SCHEDULES)}, got {self.schedule!r}"
            )
        if self.eval_every < 0:
            raise ValueError(f"eval_every must be >= 0, got {self.eval_every!r}")
        lp = self.env.learner
        if not (math.isfinite(lp.temperature) and lp.temperature >= 0):
            raise ValueError(f"temperature must be >= 0 (0: greedy), got {lp.temperature!r}")
        if not (math.isfinite(lp.max_trial_time) and lp.max_trial_time > 0):
            raise ValueError(f"max trial time must be positive, got {lp.max_trial_time!r}")

    @property
    def mode(self) -> int:
        """The chunk mode of this run's training (:data:`FLOW` or :data:`ROUNDS`)."""
        return FLOW if self.schedule == "flow" else ROUNDS

    def physics_steps(self, decisions: int) -> int:
        """Physics steps the batch ran in ``decisions`` decisions: every robot steps in every
        decision, the ones that wait (parked) too."""
        return int(decisions) * self.num_envs * self.env.physics_steps_per_decision

    @property
    def program(self) -> tuple[E.EnvConfig, int, int]:
        """What shapes the compiled program: the environment (its temperature aside, which the
        chunk takes as an argument), the batch and the decisions per chunk. Runs that differ
        only in their temperature, length, seed, schedule or output folder share one
        compilation."""
        learner = dataclasses.replace(self.env.learner, temperature=0.0)
        env = dataclasses.replace(self.env, learner=learner)
        return env, self.num_envs, self.chunk_decisions

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrainConfig:
        """The config saved by :meth:`to_json`. A learner field the saved config lacks (a run
        older than the field) takes the value the run was made with
        (:data:`LEARNER_BEFORE_FIELD`), not today's default."""
        from wheelleg_mjx.model.scenes import TrainingSpec
        from wheelleg_mjx.params import ControlParams, LearnerParams, RobotParams

        e = d["env"]
        env = E.EnvConfig(
            robot=RobotParams(**e["robot"]),
            control=ControlParams(**e["control"]),
            learner=LearnerParams(**{**LEARNER_BEFORE_FIELD, **e["learner"]}),
            track=TrainingSpec(**e["track"]),
            yaw_max=e["yaw_max"],
        )
        retired = ("env", "rounds_per_call")  # rounds_per_call: the configs of round trainers
        return cls(**{**{k: v for k, v in d.items() if k not in retired}, "env": env})


# What a run whose config predates a learner field was trained with: eq. (9) without traces
# before trace_lambda, traces never cut before trace_cut (whose default is now 'watkins').
LEARNER_BEFORE_FIELD: dict[str, Any] = {"trace_lambda": 0.0, "trace_cut": "naive"}


class TrainState(NamedTuple):
    """The learner's part of what a run carries from chunk to chunk (and checkpoints)."""

    weights: jax.Array  # [375, 7] NRBF weights
    opt_state: Any  # optax state (the injected learning rate α)
    trials_done: jax.Array  # [] int32, completed trials
    key: jax.Array  # PRNG key
    chunk: jax.Array  # [] int32, chunks completed

    @property
    def learner(self) -> nrbf.LearnerState:
        return nrbf.LearnerState(self.weights, self.opt_state, self.trials_done)


class Robots(NamedTuple):
    """The robots' part of what a run carries from chunk to chunk (and checkpoints)."""

    states: E.EnvState  # [B] each robot's trial (outcome != RUNNING: ended, waiting)
    best_x: jax.Array  # [B] furthest x reached in the current trial (m)
    prev_a: jax.Array  # [B] int32 physical action of the previous decision (−1: none)
    hold: jax.Array  # [B] int32 decisions the current exploratory draw is still held
    # [B, 375, 7] each robot's eligibility traces in its trial (learner.trace_lambda > 0,
    # beyond the paper, the default), None for the paper's eq. (9): a checkpoint then holds none.
    traces: jax.Array | None = None


class ChunkMetrics(NamedTuple):
    """Counts and sums of one chunk (over robots and decisions)."""

    trials: jax.Array  # [] trials completed in the chunk
    outcomes: jax.Array  # [6] of them per outcome (env.OUTCOME_NAMES)
    reward_sum: jax.Array  # sum of eq. (4) rewards over learning decisions
    updates: jax.Array  # learning decisions (transitions that updated the weights)
    action_counts: jax.Array  # [7] physical actions taken in learning decisions
    free_action_counts: jax.Array  # [7] the same, where no wheel touched an obstacle
    switches: jax.Array  # learning decisions whose action differs from the robot's previous one
    progress_sum: jax.Array  # sum over the completed trials of the furthest x reached (m)
    alpha: jax.Array  # α at the end of the chunk, α(trials completed)
    final_outcomes: jax.Array  # [B] int32 how each robot's last trial ended in it (0: none)
    decisions: jax.Array  # [] int32 decisions run (all B robots at once; ONCE skips the rest)
    running: jax.Array  # [] robot-decisions of running robots (the useful share of the steps)


class DecisionTrace(NamedTuple):
    """What each decision of a chunk reports, ``[chunk_decisions]`` each."""

    trials_done: jax.Array  # trials completed before the decision
    alpha: jax.Array  # α(trials_done): the learning rate of the decision's update
    running: jax.Array  # robots running in the decision


class ChunkCarry(NamedTuple):
    """What one decision of a chunk hands to the next."""

    learner: nrbf.LearnerState
    robots: Robots
    metrics: ChunkMetrics
    k: jax.Array  # [] int32 decisions of the chunk so far


class DecisionHook:
    """The host function the jitted chunk calls after every decision,
    ``fn(k, n, running, trials_done)``.

    The compiled program is shared by every run of its shape, so the function is not part of
    it: the runner sets it for the length of a run (:meth:`calling`); by default nothing runs.
    """

    def __init__(self) -> None:
        self.fn: Callable[[Any, Any, Any, Any], None] | None = None

    def __call__(self, k, n, running, trials_done) -> None:
        if self.fn is not None:
            self.fn(k, n, running, trials_done)

    def calling(self, fn: Callable[[Any, Any, Any, Any], None] | None):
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
    # (ts, robots, temperature, learn, mode) -> (ts, robots, ChunkMetrics, DecisionTrace)
    run_chunk: Any
    on_decision: DecisionHook
    devices: int = 1  # local devices the chunk program is split over (mesh_shape)


def evaluation_yaws(yaw_max: float, num_envs: int) -> np.ndarray:
    """The step yaws of a greedy evaluation: ``num_envs`` evenly spaced in [0, yaw_max]."""
    return np.linspace(0.0, yaw_max, num_envs, dtype=np.float32)


def init_train_state(trainer: Trainer, seed: int) -> TrainState:
    weights = E.initial_weights(trainer.env.config, trainer.grid.centres.shape[0])
    return TrainState(
        weights=weights,
        opt_state=trainer.optimizer.init(weights),
        trials_done=jnp.zeros((), jnp.int32),
        key=jax.random.PRNGKey(seed),
        chunk=jnp.zeros((), jnp.int32),
    )


@functools.cache
def _robot_shapes(program: tuple[E.EnvConfig, int, int]) -> E.EnvState:
    """The shapes and dtypes of ``program``'s B robots' states (of :func:`wheelleg_mjx.env.reset`),
    traced once per program: tracing the reset costs seconds, and every greedy evaluation and
    every start of a run asks for them."""
    env, b = _trainer_for(program, None).env, program[1]
    return jax.eval_shape(lambda y: jax.vmap(E.reset, (None, 0))(env, y), jnp.zeros(b))


def waiting_robots(trainer: Trainer, yaws: Any = None) -> Robots:
    """B robots that wait for their first trial: it starts at the next decision, before the
    step yaw ``yaws`` ``[B]`` in the ``ONCE`` mode, a newly drawn one in training."""
    b = trainer.config.num_envs
    shapes = _robot_shapes(trainer.config.program)
    states = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    yaws = jnp.zeros(b) if yaws is None else jnp.asarray(yaws, jnp.float32)
    states = states._replace(yaw=yaws, outcome=jnp.full(b, NOT_STARTED, jnp.int32))
    return Robots(
        states=states,
        best_x=jnp.zeros(b, jnp.float32),
        prev_a=jnp.full(b, -1, jnp.int32),
        hold=jnp.zeros(b, jnp.int32),
        traces=nrbf.initial_traces(trainer.env.config.learner, b, trainer.grid.centres.shape[0]),
    )


def count_actions(mask: jax.Array, actions: jax.Array) -> jax.Array:
    """[7] int: how many of the masked robots took each physical action."""
    return jnp.sum(mask[:, None] & (actions[:, None] == jnp.arange(7)), 0)


def select(mask: jax.Array, a: Any, b: Any) -> Any:
    """Per robot, ``a`` where ``mask`` ``[B]`` else ``b`` (pytrees of ``[B, ...]`` arrays)."""

    def pick(x, y):
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y)

    return jax.tree.map(pick, a, b)


def starts(mode: jax.Array, outcome: jax.Array) -> jax.Array:
    """[B] bool: which robots start a trial at this decision, in chunk ``mode``.

    outcome ``[B]``: how each robot's trial stands (RUNNING, an ended trial, NOT_STARTED).
    """
    waiting = outcome != E.RUNNING
    return jnp.where(
        mode == FLOW,
        waiting,
        jnp.where(mode == ROUNDS, waiting & jnp.all(waiting), outcome == NOT_STARTED),
    )


def mesh_shape(devices: int, num_envs: int, runs: int | None = None) -> tuple[int, int] | None:
    """How a chunk program of ``num_envs`` robots (and ``runs`` stacked runs) is split over
    ``devices`` local devices: the mesh's (run axis, robot axis) sizes, or None for one device
    (no mesh: the program of a single device).

    The runs go over gcd(runs, devices) devices (1 without runs): independent runs need no
    communication. Each run's robots go over the rest, devices // gcd, which must divide
    ``num_envs``; ValueError where it does not, or ``devices`` is not in [1, local devices].
    """
    local = jax.local_device_count()
    if not (isinstance(devices, int) and 1 <= devices <= local):
        raise ValueError(f"devices must be between 1 and the {local} local devices, got {devices}")
    if devices == 1:
        return None
    across_runs = 1 if runs is None else math.gcd(runs, devices)
    across_robots = devices // across_runs
    if num_envs % across_robots:
        raise ValueError(f"{num_envs} robots cannot be split evenly over {across_robots} devices")
    return across_runs, across_robots


def device_mesh(shape: tuple[int, int]) -> Mesh:
    """The mesh of :func:`mesh_shape` ``shape`` over the first local devices, axes
    (:data:`RUNS`, :data:`ROBOTS`)."""
    runs, robots = shape
    devices = np.asarray(jax.local_devices()[: runs * robots]).reshape(runs, robots)
    return Mesh(devices, (RUNS, ROBOTS))


def trial_time_limit(lp: LearnerParams, mode: jax.Array) -> jax.Array:
    """[] seconds after which a trial of chunk ``mode`` (traced) times out: the greedy
    evaluation's ``eval_trial_time`` in :data:`ONCE`, the training trials' ``max_trial_time``
    otherwise."""
    return jnp.where(mode == ONCE, lp.eval_trial_time, lp.max_trial_time).astype(jnp.float32)


def decide(env: E.Env, state: E.EnvState, action: jax.Array, time_limit: jax.Array) -> Any:
    """:func:`wheelleg_mjx.env.decide` of one robot with a traced ``time_limit``."""
    return E.decide(env, state, action, time_limit=time_limit)


def per_robot(fn: Callable[..., Any], env: E.Env, mesh: Mesh | None, *xs: Any) -> Any:
    """``fn(env, *x)``, written for one robot, over the B robots of ``xs`` (pytrees of
    ``[B, ...]`` arrays): the trainer's one ``vmap``. With a ``mesh``, each device maps its
    own robots (a ``shard_map`` over :data:`ROBOTS`; a ``vmap`` over stacked runs with
    ``spmd_axis_name=RUNS`` adds the run axis to it)."""
    mapped = jax.vmap(fn, in_axes=(None, *[0] * len(xs)))
    if mesh is None:
        return mapped(env, *xs)
    spec = P(ROBOTS)
    # No collective inside, every output per robot: the varying-axes check (which would ask
    # MJX's scans to mark their constant initial carries as varying) has nothing to find.
    local = jax.shard_map(
        lambda *ys: mapped(env, *ys),
        mesh=mesh,
        in_specs=(spec,) * len(xs),
        out_specs=spec,
        check_vma=False,
    )
    return local(*xs)


def make_trainer(config: TrainConfig, devices: int = 1) -> Trainer:
    """Build the environment, the NRBF grid, the optimizer and the jitted chunk.

    ``trainer.run_chunk`` is the program of one device; :func:`compiled_chunk` compiles it
    split over ``devices`` local devices, for a single run or stacked runs
    (:func:`mesh_shape`). Cached on ``config.program`` (values, not identities): runs of one
    shape share one trainer and so one compilation.
    """
    return _trainer_for(config.program, None)._replace(config=config, devices=devices)


@functools.cache
def _hook_for(program: tuple[E.EnvConfig, int, int]) -> DecisionHook:
    """The one hook of every program of ``program``'s shape, whatever its split."""
    return DecisionHook()


@functools.cache
def _trainer_for(
    program: tuple[E.EnvConfig, int, int], shape: tuple[int, int] | None = None
) -> Trainer:
    env_config, b, n_chunk = program
    config = TrainConfig(env=env_config, num_envs=b, chunk_decisions=n_chunk)
    env = E.make_env(config.env)
    lp = env.config.learner
    grid = nrbf.make_grid(lp.force_scale)
    optimizer = nrbf.make_optimizer(lp)
    alpha = nrbf.alpha_schedule(lp)
    pivot_q = env.ix.pivot_q
    n_outcomes = len(E.OUTCOME_NAMES)
    on_decision = _hook_for(program)
    mesh = None if shape is None else device_mesh(shape)

    def decision(c: ChunkCarry, key: jax.Array, temperature, learn, mode) -> ChunkCarry:
        """One decision of all B robots: start the trials due, choose, step, learn, count."""
        r, m = c.robots, c.metrics
        k_yaw, k_act = jax.random.split(key)

        # The trials that start here: from the home pose, before their step. A robot that
        # does not start is parked at the home of its own trial if it has ended.
        start = starts(mode, r.states.outcome)
        drawn = jax.random.uniform(k_yaw, (b,), minval=0.0, maxval=env.config.yaw_max)
        yaw = jnp.where(start & (mode != ONCE), drawn, r.states.yaw)
        home = per_robot(E.reset, env, mesh, yaw)
        states = select(start, home, r.states)
        best_x = jnp.where(start, 0.0, r.best_x)
        prev_a = jnp.where(start, -1, r.prev_a)
        hold = jnp.where(start, 0, r.hold)
        traces = None if r.traces is None else select(start, jnp.zeros_like(r.traces), r.traces)

        beta = states.data.qpos[:, pivot_q]
        temperature = nrbf.trial_temperature(lp, temperature, c.learner.trials_done)
        a_sym, a_phys, s, q = nrbf.select_actions(
            lp, grid, c.learner.weights, states.carry.fx, beta, states.learning, k_act, temperature
        )
        a_sym, a_phys, hold = nrbf.persist(
            lp, a_sym, a_phys, beta, prev_a, hold, states.learning, temperature
        )
        active = states.outcome == E.RUNNING
        free = ~per_robot(E.touching_obstacle, env, mesh, states.data)
        limit = jnp.full((b,), trial_time_limit(lp, mode), jnp.float32)
        new_states, dec = per_robot(decide, env, mesh, states, a_phys, limit)
        valid = dec.valid
        t = nrbf.Transition(
            s, q, a_sym, dec.reward, dec.fx, dec.beta, dec.terminal, valid, dec.end_value
        )
        # α of this update: α(trials completed before this decision), eq. (5).
        updated = nrbf.q_learning_step(lp, grid, optimizer, c.learner._replace(traces=traces), t)
        traces, updated = updated.traces, updated._replace(traces=None)
        learner = jax.tree.map(lambda u, o: jnp.where(learn, u, o), updated, c.learner)
        ended = active & (new_states.outcome != E.RUNNING)
        learner = learner._replace(
            trials_done=learner.trials_done + jnp.sum(ended).astype(jnp.int32)
        )
        x = new_states.data.qpos[:, 0]
        best_x = jnp.where(active & jnp.isfinite(x), jnp.maximum(best_x, x), best_x)
        m = m._replace(
            trials=m.trials + jnp.sum(ended),
            outcomes=m.outcomes
            + jnp.sum(ended[:, None] & (new_states.outcome[:, None] == jnp.arange(n_outcomes)), 0),
            reward_sum=m.reward_sum + jnp.sum(jnp.where(valid, dec.reward, 0.0)),
            updates=m.updates + jnp.sum(valid),
            action_counts=m.action_counts + count_actions(valid, a_phys),
            free_action_counts=m.free_action_counts + count_actions(valid & free, a_phys),
            switches=m.switches + jnp.sum(valid & (a_phys != prev_a)),
            progress_sum=m.progress_sum + jnp.sum(jnp.where(ended, best_x, 0.0)),
            final_outcomes=jnp.where(ended, new_states.outcome, m.final_outcomes),
            decisions=m.decisions + 1,
            running=m.running + jnp.sum(active),
        )
        # Robots whose trial is over wait at home (masked) until theirs starts again.
        waiting = new_states.outcome != E.RUNNING
        new_states = select(waiting, home._replace(outcome=new_states.outcome), new_states)
        prev_a = jnp.where(waiting, -1, a_phys)
        robots = Robots(new_states, best_x, prev_a, hold, traces)
        return ChunkCarry(learner, robots, m, c.k + 1)

    def run_chunk(ts: TrainState, robots: Robots, temperature, learn, mode):
        """``chunk_decisions`` decisions from ``robots``, in chunk ``mode`` (traced: one
        program for both schedules and the greedy evaluation); ``learn`` (traced) off leaves
        the weights as they are. Returns the new state, the robots, the chunk's metrics and
        its per-decision trace."""
        key, k_chunk = jax.random.split(ts.key)
        m0 = ChunkMetrics(
            trials=jnp.zeros((), jnp.int32),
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
            running=jnp.zeros((), jnp.int32),
        )

        def body(c: ChunkCarry, _):
            k_dec = jax.random.fold_in(k_chunk, c.k)  # this decision's, split by purpose
            trace = DecisionTrace(
                trials_done=c.learner.trials_done,
                alpha=alpha(c.learner.trials_done).astype(jnp.float32),
                running=jnp.sum(starts(mode, c.robots.states.outcome))
                + jnp.sum(c.robots.states.outcome == E.RUNNING),
            )
            # In the greedy evaluation, the decisions after the last trial has ended are skipped.
            go = (mode != ONCE) | (trace.running > 0)
            c = jax.lax.cond(
                go,
                lambda c: decision(c, k_dec, temperature, learn, mode),
                lambda c: c._replace(k=c.k + 1),
                c,
            )
            jax.debug.callback(on_decision, c.k, n_chunk, trace.running, c.learner.trials_done)
            return c, trace

        c0 = ChunkCarry(ts.learner, robots, m0, jnp.zeros((), jnp.int32))
        c, trace = jax.lax.scan(body, c0, None, length=n_chunk)
        learner = c.learner
        m = c.metrics._replace(alpha=alpha(learner.trials_done).astype(jnp.float32))
        ts = TrainState(learner.weights, learner.opt_state, learner.trials_done, key, ts.chunk + 1)
        return ts, c.robots, m, trace

    return Trainer(
        config=config,
        env=env,
        grid=grid,
        optimizer=optimizer,
        run_chunk=jax.jit(run_chunk),
        on_decision=on_decision,
    )


@functools.cache
def _compiled(program: tuple[E.EnvConfig, int, int], runs: int | None, devices: int = 1) -> Any:
    shape = mesh_shape(devices, program[1], runs)
    if shape is not None and shape[1] > 1 and program[0].learner.batch_update == "sequential":
        raise ValueError(SEQUENTIAL_UNSPLIT)
    trainer = _trainer_for(program, shape)
    ts = init_train_state(trainer, 0)
    robots = waiting_robots(trainer)
    if runs is None:
        fn, temperature = trainer.run_chunk, jnp.float32(0.0)
    else:
        spmd = None if shape is None else RUNS
        fn = jax.vmap(trainer.run_chunk, in_axes=(0, 0, 0, None, None), spmd_axis_name=spmd)
        ts, robots = stack([ts] * runs), stack([robots] * runs)
        temperature = jnp.zeros(runs, jnp.float32)
    if shape is None:
        fn = fn if runs is None else jax.jit(fn)
        return fn.lower(ts, robots, temperature, True, jnp.int32(FLOW)).compile()
    placed = chunk_shardings(device_mesh(shape), runs is not None)
    fn = jax.jit(
        fn,
        in_shardings=(
            placed.per_run,
            placed.per_robot,
            placed.per_run,
            placed.replicated,
            placed.replicated,
        ),
        out_shardings=(placed.per_run, placed.per_robot, placed.per_run, placed.per_run),
    )
    compiled = fn.lower(ts, robots, temperature, True, jnp.int32(FLOW)).compile()
    return ShardedChunk(compiled, placed)


class ChunkShardings(NamedTuple):
    """Where the arrays of a chunk program split over a mesh live."""

    per_run: NamedSharding  # the learner, temperatures, metrics: replicated; stacked: [R] split
    per_robot: NamedSharding  # the robots [B, ...] split over ROBOTS ([R, B, ...]: and RUNS)
    replicated: NamedSharding  # the chunk's mode


def chunk_shardings(mesh: Mesh, stacked: bool) -> ChunkShardings:
    """The shardings of a chunk program on ``mesh``, ``stacked`` with a leading run axis."""
    lead = (RUNS,) if stacked else ()
    return ChunkShardings(
        per_run=NamedSharding(mesh, P(*lead)),
        per_robot=NamedSharding(mesh, P(*lead, ROBOTS)),
        replicated=NamedSharding(mesh, P()),
    )


class ShardedChunk:
    """A chunk program compiled for a mesh. Called as the program itself, it first puts its
    arguments where the program expects them (a no-op for those already there), so that the
    loop may hand it arrays of one device (a fresh state, a restored checkpoint)."""

    def __init__(self, compiled: Any, shardings: ChunkShardings) -> None:
        self.compiled, self.shardings = compiled, shardings

    def __call__(self, ts: TrainState, robots: Robots, temperature, learn, mode):
        ts, robots = self.place(ts, robots)
        temperature = jax.device_put(temperature, self.shardings.per_run)
        mode = jax.device_put(mode, self.shardings.replicated)
        return self.compiled(ts, robots, temperature, learn, mode)

    def place(self, ts: TrainState, robots: Robots) -> tuple[TrainState, Robots]:
        """The learner and the robots where the program keeps them."""
        s = self.shardings
        return jax.device_put(ts, s.per_run), jax.device_put(robots, s.per_robot)

    def __getattr__(self, name: str) -> Any:  # as_text, cost_analysis, ...
        return getattr(self.compiled, name)


def compiled_chunk(trainer: Trainer, runs: int | None = None) -> Any:
    """``trainer.run_chunk`` compiled ahead of time, so that compile time is measured apart
    from run time: ``(ts, robots, temperature, learn, mode) -> (ts, robots, ChunkMetrics,
    DecisionTrace)``; ``mode`` an int32 (:data:`FLOW`, :data:`ROUNDS`, :data:`ONCE`).

    With ``runs``, ``vmap``-ped over a leading axis of ``runs`` independent runs (of ``ts``,
    the robots and the temperatures). Cached on the program's values, ``runs`` and the
    trainer's devices; one program serves both schedules and the greedy evaluation. On
    several devices it is a :class:`ShardedChunk`, split as :func:`mesh_shape` says for
    ``runs`` (ValueError where the robots cannot be). The ``sequential`` batch rule is refused
    where a run's robots would be split (ValueError): its B updates run one after another,
    so there is nothing to split; stacked runs of it may still go over devices of their own.
    """
    return _compiled(trainer.config.program, runs, trainer.devices)


def place(compiled: Any, ts: TrainState, robots: Robots) -> tuple[TrainState, Robots]:
    """``ts`` and ``robots`` where the chunk program ``compiled`` keeps them: as they are on
    one device, split as the program is on several (:class:`ShardedChunk`)."""
    if isinstance(compiled, ShardedChunk):
        return compiled.place(ts, robots)
    return ts, robots


def stack(trees: list[Any]) -> Any:
    """Pytrees stacked along a new leading axis (one entry per run)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def add_metrics(a: ChunkMetrics, b: ChunkMetrics) -> ChunkMetrics:
    """Two chunks' metrics as one: counts and sums added, α and the last outcomes of ``b``
    where it has them."""
    return ChunkMetrics(
        **{f: getattr(a, f) + getattr(b, f) for f in ChunkMetrics._fields},
    )._replace(
        alpha=b.alpha,
        final_outcomes=jnp.where(b.final_outcomes != E.RUNNING, b.final_outcomes, a.final_outcomes),
    )


def greedy_evaluation(trainer: Trainer, ts: TrainState, runs: int | None = None) -> ChunkMetrics:
    """Every robot's one greedy trial (t = 0, no learning) before the evenly spaced yaws of
    :func:`evaluation_yaws`, chunk after chunk until the last has ended: its metrics (one
    trial per robot; ``final_outcomes`` how each ended).

    With ``runs``, ``ts`` is stacked over that many runs and so are the metrics. The training
    state is left as it was (its key included).
    """
    compiled = compiled_chunk(trainer, runs)
    yaws = evaluation_yaws(trainer.config.env.yaw_max, trainer.config.num_envs)
    robots = waiting_robots(trainer, yaws)
    greedy = jnp.float32(0.0)
    if runs is not None:
        robots, greedy = stack([robots] * runs), jnp.zeros(runs, jnp.float32)
    total = None
    for _ in range(
        math.ceil(trainer.env.config.eval_decisions_per_trial / trainer.config.chunk_decisions)
    ):
        _, robots, m, _ = compiled(ts, robots, greedy, False, jnp.int32(ONCE))
        total = m if total is None else add_metrics(total, m)
        if not bool(jnp.any(robots.states.outcome == E.RUNNING)):
            break
    return total
