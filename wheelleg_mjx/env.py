"""The learning environment: one robot on the training track, one 300 ms decision at a time.

Paper sections IV-A and IV-C. Written for one robot; the trainer vmaps it over the batch once.
The per-physics-step body :func:`control_step` (sensing, eq. (1) filtering, the controller, the
eq. (4) reward) is shared by the MJX rollout here and the serial C-MuJoCo loop in
:mod:`wheelleg_mjx.serial`, so both run the same equations.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wheelleg_mjx import controller as ctl
from wheelleg_mjx import nrbf
from wheelleg_mjx._mjx import mjx
from wheelleg_mjx.model import scenes
from wheelleg_mjx.params import ControlParams, LearnerParams, RobotParams

# Trial outcomes (EnvState.outcome).
RUNNING, SUCCESS, LATERAL, TIPPED, TIMEOUT, BLOWUP = range(6)
OUTCOME_NAMES = ("running", "success", "lateral", "tipped", "timeout", "blowup")


MJX_INTEGRATORS = ("Euler", "implicitfast")  # MJCF spellings; what both MJX and C MuJoCo run
BATCH_UPDATES = ("mean", "sum", "sequential")  # LearnerParams.batch_update
TRACE_CUTS = ("naive", "watkins")  # LearnerParams.trace_cut
CONES = ("pyramidal", "elliptic")  # RobotParams.cone, MJCF spellings
INITIAL_Q = ("zero", "flat", "regular")  # LearnerParams.initial_q
OBSTACLE_CONTACT_DISTANCE = 1e-3  # m: a wheel this close to an obstacle touches it


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Everything that defines the environment (static: it is baked into the compiled program)."""

    robot: RobotParams = RobotParams()
    control: ControlParams = ControlParams()
    learner: LearnerParams = LearnerParams()
    track: scenes.TrainingSpec = scenes.TrainingSpec()
    yaw_max: float = 15.0  # deg; each trial draws its step yaw in [0, yaw_max] (paper IV-C)
    unroll: int = 1  # physics steps per iteration of the decision's scan (speed only)

    def __post_init__(self):
        if not (math.isfinite(self.yaw_max) and 0 <= self.yaw_max <= 90):
            raise ValueError(f"yaw range must lie in [0, 90] degrees, got [0, {self.yaw_max}]")
        if not (isinstance(self.unroll, int) and self.unroll >= 1):
            raise ValueError(f"unroll must be a positive integer, got {self.unroll!r}")
        rp, lp, dt = self.robot, self.learner, self.robot.timestep
        if rp.integrator not in MJX_INTEGRATORS:
            raise ValueError(
                f"robot.integrator must be one of {', '.join(MJX_INTEGRATORS)}, "
                f"got {rp.integrator!r}"
            )
        if not (rp.contact_timeconst >= 2 * rp.timestep and rp.contact_dampratio > 0):
            # MuJoCo would silently raise a shorter time constant to 2 time steps, and replace
            # a negative one (its "direct" solref format) with its default.
            raise ValueError(
                f"robot.contact_timeconst must be at least 2 time steps ({2 * rp.timestep} s) "
                f"and robot.contact_dampratio positive, got {rp.contact_timeconst} and "
                f"{rp.contact_dampratio}"
            )
        if rp.cone not in CONES:
            raise ValueError(f"robot.cone must be one of {', '.join(CONES)}, got {rp.cone!r}")
        if not rp.impratio >= 1:
            raise ValueError(f"robot.impratio must be at least 1, got {rp.impratio}")
        if lp.initial_q not in INITIAL_Q:
            raise ValueError(
                f"learner.initial_q must be one of {', '.join(INITIAL_Q)}, got {lp.initial_q!r}"
            )
        if lp.batch_update not in BATCH_UPDATES:
            raise ValueError(
                f"learner.batch_update must be one of {', '.join(BATCH_UPDATES)}, "
                f"got {lp.batch_update!r}"
            )
        if lp.trace_cut not in TRACE_CUTS:
            raise ValueError(
                f"learner.trace_cut must be one of {', '.join(TRACE_CUTS)}, got {lp.trace_cut!r}"
            )
        if not (isinstance(lp.explore_hold, int) and lp.explore_hold >= 1):
            raise ValueError(
                f"learner.explore_hold must be a whole number of decisions >= 1, "
                f"got {lp.explore_hold!r}"
            )
        if not lp.max_trial_time >= lp.decision_period:
            raise ValueError("max trial time must be at least one decision period")
        if not lp.eval_trial_time >= lp.decision_period:
            raise ValueError(
                "learner.eval_trial_time must be at least one decision period, "
                f"got {lp.eval_trial_time}"
            )
        # The ranges eq. (5) states, and a decision period of whole physics steps.
        if not 0 <= lp.gamma < 1:
            raise ValueError(f"learner.gamma must lie in [0, 1), got {lp.gamma}")
        if not (0 < lp.alpha0 <= 1 and 0 < lp.alpha_decay <= 1):
            raise ValueError(
                f"learner.alpha0 and learner.alpha_decay must lie in (0, 1], got {lp.alpha0} "
                f"and {lp.alpha_decay}"
            )
        if not 0 <= lp.trace_lambda <= 1:
            raise ValueError(f"learner.trace_lambda must lie in [0, 1], got {lp.trace_lambda}")
        if not 0 < lp.temperature_decay <= 1:
            raise ValueError(
                f"learner.temperature_decay must lie in (0, 1], got {lp.temperature_decay}"
            )
        steps = lp.decision_period / dt
        if not (dt > 0 and steps >= 1 and abs(steps - round(steps)) < 1e-6):
            raise ValueError(
                f"learner.decision_period ({lp.decision_period} s) must be a whole number of "
                f"physics steps of robot.timestep ({dt} s)"
            )

    @property
    def physics_steps_per_decision(self) -> int:
        return int(round(self.learner.decision_period / self.robot.timestep))

    def decisions_in(self, seconds: float) -> int:
        """Decisions of a trial of ``seconds``: its last one may end past them."""
        return int(math.ceil(seconds / self.learner.decision_period - 1e-9))

    @property
    def decisions_per_trial(self) -> int:
        return self.decisions_in(self.learner.max_trial_time)

    @property
    def eval_decisions_per_trial(self) -> int:
        """Decisions of a greedy evaluation's trial (``learner.eval_trial_time``)."""
        return self.decisions_in(self.learner.eval_trial_time)

    @property
    def physics_steps_per_trial(self) -> int:
        """Physics steps of a full-length trial."""
        return self.decisions_per_trial * self.physics_steps_per_decision


class StepCarry(NamedTuple):
    """What one physics step hands to the next inside a decision."""

    ctrl_state: ctl.ControllerState
    fx: jax.Array  # [4] eq. (1) forces, low-pass filtered (N)
    wheel_pos: jax.Array  # [4, 3] wheel centres at the previous step (m)
    wheel_vel: jax.Array  # [4, 3] wheel centre velocities, low-pass filtered (m/s)
    reward_sum: jax.Array  # [] sum of eq. (4) over the decision's steps


class Kinematics(NamedTuple):
    """The fields of a robot's data that the trial rules read, under ``mjx.Data``'s names.

    An ``mjx.Data`` has them; the serial trainer copies a C ``MjData``'s into one.
    """

    qpos: Any
    qvel: Any
    act: Any
    xpos: Any


class EnvState(NamedTuple):
    """One robot's trial."""

    data: mjx.Data  # or Kinematics, for the serial C-MuJoCo trainer
    carry: StepCarry
    yaw: jax.Array  # [] step yaw of this trial (deg)
    time: jax.Array  # [] seconds since the trial started
    learning: jax.Array  # [] bool: the robot has reached the start speed (IV-C)
    outcome: jax.Array  # [] int32: RUNNING until the trial ends


class Decision(NamedTuple):
    """What one decision period returns to the learner."""

    reward: jax.Array  # [] eq. (4) averaged over the period
    fx: jax.Array  # [4] filtered forces at the end of the period
    beta: jax.Array  # [] pivot angle at the end of the period
    terminal: jax.Array  # [] bool: the trial ended here and so did its returns (ends_returns)
    end_value: jax.Array  # [] V(s') of eq. (5) where terminal (end_value)
    valid: jax.Array  # [] bool: the transition counts (learning, running, not blown up)


@dataclasses.dataclass(frozen=True)
class Env:
    """The compiled training track and the robot's addresses in it."""

    config: EnvConfig
    mj_model: mujoco.MjModel = dataclasses.field(repr=False, hash=False, compare=False)
    mx: Any = dataclasses.field(repr=False, hash=False, compare=False)
    ix: ctl.RobotIndex = dataclasses.field(hash=False, compare=False)
    step_geom: int = 0
    obstacle_geoms: tuple[int, ...] = ()
    home_qpos: np.ndarray = dataclasses.field(repr=False, hash=False, compare=False, default=None)
    home_act: np.ndarray = dataclasses.field(repr=False, hash=False, compare=False, default=None)
    # Another scene's spec (cylinder, beams, step, or a training track with its yaw baked in),
    # or None for the training track of ``config.track`` with each trial's yaw in EnvState.
    scene: Any = None


def make_env(config: EnvConfig | None = None, scene: Any = None) -> Env:
    """Compile the training track (or the scene of spec ``scene``) for C MuJoCo and MJX.

    With a ``scene``, a trial succeeds when every wheel is past its obstacle
    (:func:`scenes.wheels_past_obstacle`) and the trial's yaw leaves the model unchanged.
    """
    config = config or EnvConfig()
    spec = config.track if scene is None else scene
    m = mujoco.MjModel.from_xml_string(scenes.scene_xml(spec, config.robot))
    key = m.key("home")
    return Env(
        config=config,
        mj_model=m,
        mx=mjx.put_model(m),
        ix=ctl.RobotIndex.from_model(m),
        step_geom=int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, scenes.STEP_GEOM)),
        obstacle_geoms=scenes.obstacle_geoms(m),
        home_qpos=np.array(key.qpos),
        home_act=np.array(key.act),
        scene=scene,
    )


def reward_rate(fx: jax.Array, wheel_vel: jax.Array) -> jax.Array:
    """Eq. (4) at one instant: R = sign(v_x)·v_x² + max(0, v_z)², in m²/s².

    v_x, v_z are the world-frame forward and vertical velocities of the wheel with the largest
    horizontal force opposing the desired velocity (the most negative f_x), re-elected at every
    step. fx ``[4]``, wheel_vel ``[4, 3]``.
    """
    v = wheel_vel[jnp.argmin(fx)]
    return jnp.sign(v[0]) * v[0] ** 2 + jnp.maximum(0.0, v[2]) ** 2


def init_step_carry(wheel_pos: jax.Array) -> StepCarry:
    return StepCarry(
        ctrl_state=ctl.init_controller_state(),
        fx=jnp.zeros(4, jnp.float32),
        wheel_pos=jnp.asarray(wheel_pos, jnp.float32),
        wheel_vel=jnp.zeros((4, 3), jnp.float32),
        reward_sum=jnp.zeros((), jnp.float32),
    )


def control_step(
    config: EnvConfig,
    ix: ctl.RobotIndex,
    carry: StepCarry,
    qpos: jax.Array,
    qvel: jax.Array,
    act: jax.Array,
    wheel_pos: jax.Array,
    action: jax.Array,
) -> tuple[jax.Array, StepCarry]:
    """One millisecond: sense, filter eq. (1), score eq. (4), and command the actuators.

    The forces and the wheel velocities are first-order low-pass filtered (time constants
    ``force_filter`` and ``velocity_filter``); eq. (4) is scored on the filtered velocities.
    """
    dt, lp = config.robot.timestep, config.learner
    s = ctl.sense(ix, qpos, qvel, act)
    fx = low_pass(carry.fx, ctl.horizontal_forces(config.robot, s), dt, lp.force_filter)
    wheel_pos = jnp.asarray(wheel_pos, jnp.float32)
    wheel_vel = low_pass(
        carry.wheel_vel, (wheel_pos - carry.wheel_pos) / dt, dt, lp.velocity_filter
    )
    reward = reward_rate(fx, wheel_vel)
    ctrl, ctrl_state = ctl.control(config.control, config.robot, ix, s, carry.ctrl_state, action)
    return ctrl, StepCarry(ctrl_state, fx, wheel_pos, wheel_vel, carry.reward_sum + reward)


def low_pass(y: jax.Array, x: jax.Array, dt: float, tau: float) -> jax.Array:
    """One step of the first-order filter y ← y + dt/(τ + dt)·(x − y) (τ = 0: y = x)."""
    return y + dt / (tau + dt) * (x - y)


def step_model(env: Env, yaw: jax.Array) -> Any:
    """The MJX model of the track with the step turned by ``yaw`` degrees (traced)."""
    if env.scene is not None:
        return env.mx
    return scenes.pose_training_step(env.mx, env.step_geom, env.config.track, yaw, env.config.robot)


def reset(env: Env, yaw: jax.Array) -> EnvState:
    """A new trial: the robot at its home pose, at rest, before a step turned by ``yaw``."""
    mx = step_model(env, yaw)
    data = mjx.make_data(mx).replace(
        qpos=jnp.asarray(env.home_qpos, jnp.float32), act=jnp.asarray(env.home_act, jnp.float32)
    )
    data = mjx.forward(mx, data)
    wheels = data.xpos[np.array(env.ix.wheel_body)]
    return EnvState(
        data=data,
        carry=init_step_carry(wheels),
        yaw=jnp.asarray(yaw, jnp.float32),
        time=jnp.zeros((), jnp.float32),
        learning=jnp.zeros((), bool),
        outcome=jnp.asarray(RUNNING, jnp.int32),
    )


def _wheels_on_step(env: Env, yaw: jax.Array, wheel_pos: jax.Array) -> jax.Array:
    """[] bool: all four wheels on the training step (:func:`scenes.training_wheels_on_step`)."""
    t, p = env.config.track, env.config.robot
    if env.scene is not None:
        return jnp.all(scenes.wheels_past_obstacle(env.scene, wheel_pos, p, xp=jnp))
    return jnp.all(scenes.training_wheels_on_step(t, yaw, wheel_pos, p, xp=jnp))


def touching_obstacle(env: Env, data: mjx.Data) -> jax.Array:
    """[] bool: a wheel touches an obstacle (block, step, ...; a contact closer than 1 mm).

    "Away from the obstacles" is its negation: where the paper gives the regular mode priority.
    """
    c = data._impl.contact
    obstacle = jnp.any(jnp.isin(c.geom, jnp.asarray(env.obstacle_geoms, jnp.int32)), axis=-1)
    return jnp.any(obstacle & (c.dist < OBSTACLE_CONTACT_DISTANCE))


def trial_outcome(env: Env, state: EnvState, time_limit: jax.Array | None = None) -> jax.Array:
    """[] int32: how the trial stands at the end of a decision (IV-C, plus tip-over and blow-up).

    The trial times out at ``time_limit`` seconds (may be traced), by default the training
    trials' ``learner.max_trial_time``."""
    d, lp = state.data, env.config.learner
    limit = lp.max_trial_time if time_limit is None else time_limit
    finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
    absurd = (jnp.max(jnp.abs(d.qvel)) > lp.blowup_speed) | (
        jnp.max(jnp.abs(d.qpos[:3])) > lp.blowup_distance
    )
    s = ctl.sense(env.ix, d.qpos, d.qvel, d.act)
    tipped = (jnp.abs(s.roll) > lp.tip_limit) | (jnp.abs(s.pitch) > lp.tip_limit)
    wheels = d.xpos[np.array(env.ix.wheel_body)]
    outcome = jnp.where(state.time >= limit - 1e-6, TIMEOUT, RUNNING)
    outcome = jnp.where(jnp.abs(d.qpos[1]) > lp.lateral_limit, LATERAL, outcome)
    outcome = jnp.where(_wheels_on_step(env, state.yaw, wheels), SUCCESS, outcome)
    outcome = jnp.where(tipped, TIPPED, outcome)
    outcome = jnp.where(finite & ~absurd, outcome, BLOWUP)
    return jnp.where(state.outcome == RUNNING, outcome, state.outcome).astype(jnp.int32)


def physics_step(
    env: Env, mx: Any, action: jax.Array, data: mjx.Data, carry: StepCarry
) -> tuple[mjx.Data, StepCarry, jax.Array]:
    """One 1 ms step of one robot: :func:`control_step`, then ``mjx.step`` of model ``mx``.

    Returns the new data, the new carry and the actuator commands applied.
    """
    wheels = data.xpos[np.array(env.ix.wheel_body)]
    ctrl, carry = control_step(
        env.config, env.ix, carry, data.qpos, data.qvel, data.act, wheels, action
    )
    return mjx.step(mx, data.replace(ctrl=ctrl)), carry, ctrl


def ends_returns(lp: LearnerParams, outcome: jax.Array) -> jax.Array:
    """Whether a trial ending with ``outcome`` also ends the robot's returns in eq. (5).

    A failure (sideways, tipped, blow-up) does; a time-out does not (the trial was cut short);
    a success does only if ``lp.success_is_terminal`` (by default the robot at the end of the
    track would drive on, so its transition bootstraps from Q(s', ·)).
    """
    failure = (outcome == LATERAL) | (outcome == TIPPED) | (outcome == BLOWUP)
    return failure | ((outcome == SUCCESS) & lp.success_is_terminal)


def flat_ground_returns(config: EnvConfig) -> np.ndarray:
    """``[7]`` Q-values each action would have on flat ground, held for ever: R / (1 − γ).

    R is eq. (4) at the action's own desired velocity: V_d² for action 1, (factor·V_d)² for
    actions 2-7 (section IV-A's slow-down). Symmetric-frame order (pairs have equal values).
    """
    cp, lp = config.control, config.learner
    v = np.full(7, cp.speed * cp.crossing_speed_factor)
    v[ctl.ADVANCE] = cp.speed
    return (v**2 / (1.0 - lp.gamma)).astype(np.float32)


def initial_weights(config: EnvConfig, n_units: int) -> jax.Array:
    """The NRBF weights ``[n_units, 7]`` a run starts from (``learner.initial_q``).

    "zero": every Q-value 0. "flat": every action at its flat-ground return
    (:func:`flat_ground_returns`). "regular": action 1 at its flat-ground return, the crossing
    actions 2-7 at 0, the return of a robot that makes no progress.
    """
    kind = config.learner.initial_q
    if kind == "zero":
        return nrbf.init_weights(n_units, None)
    q0 = flat_ground_returns(config)
    if kind == "regular":
        q0 = np.where(np.arange(q0.shape[0]) == ctl.ADVANCE, q0, 0.0).astype(np.float32)
    return nrbf.init_weights(n_units, q0)


def end_value(lp: LearnerParams, outcome: jax.Array) -> jax.Array:
    """[] V(s') that eq. (5) uses where a trial's returns end with ``outcome``.

    ``lp.failure_value`` for a failure (sideways, tipped, blow-up), 0 for a terminal success.
    """
    failure = (outcome == LATERAL) | (outcome == TIPPED) | (outcome == BLOWUP)
    return jnp.where(failure, lp.failure_value, 0.0).astype(jnp.float32)


def decide(
    env: Env,
    state: EnvState,
    action: jax.Array,
    record: bool = False,
    time_limit: jax.Array | None = None,
) -> tuple[EnvState, Decision] | tuple[EnvState, Decision, jax.Array]:
    """Hold ``action`` (physical id) for one decision period of 1 ms physics steps (IV-A).

    With ``record`` (static) it also returns the actuator commands of every step ``[n, nu]``.
    ``time_limit``: as :func:`trial_outcome`'s.
    """
    cfg = env.config
    mx = step_model(env, state.yaw)

    def step(c: tuple[mjx.Data, StepCarry], _):
        d, carry, ctrl = physics_step(env, mx, action, *c)
        return (d, carry), (ctrl if record else None)

    carry0 = state.carry._replace(reward_sum=jnp.zeros((), jnp.float32))
    (data, carry), ctrls = jax.lax.scan(
        step,
        (state.data, carry0),
        None,
        length=cfg.physics_steps_per_decision,
        unroll=cfg.unroll,
    )
    state, out = end_decision(env, state, data, carry, time_limit)
    return (state, out, ctrls) if record else (state, out)


def end_decision(
    env: Env, state: EnvState, data: Any, carry: StepCarry, time_limit: jax.Array | None = None
) -> tuple[EnvState, Decision]:
    """A decision's bookkeeping once its physics has run: the trial's clock, the learning flag
    (IV-C), the outcome and the transition it makes for eq. (5).

    ``state`` is the trial before the decision; ``data`` (``mjx.Data`` or :class:`Kinematics`)
    and ``carry`` after its physics steps, by MJX (:func:`decide`) or by C MuJoCo
    (:mod:`wheelleg_mjx.serial`). ``time_limit``: as :func:`trial_outcome`'s.
    """
    cfg = env.config
    speed = data.qvel[0]  # forward velocity of the chassis (world x)
    before = state
    state = state._replace(
        data=data,
        carry=carry,
        time=state.time + cfg.learner.decision_period,
        learning=state.learning | (speed >= cfg.learner.start_speed),
    )
    outcome = trial_outcome(env, state, time_limit)
    running = before.outcome == RUNNING
    ended = running & (outcome != RUNNING)
    terminal = ended & ends_returns(cfg.learner, outcome)
    state = state._replace(outcome=outcome)
    out = Decision(
        reward=carry.reward_sum / cfg.physics_steps_per_decision,
        fx=carry.fx,
        beta=data.qpos[env.ix.pivot_q],
        terminal=terminal,
        end_value=end_value(cfg.learner, outcome),
        valid=running & before.learning & (outcome != BLOWUP),
    )
    return state, out
