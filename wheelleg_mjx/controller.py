"""The control layer (paper sections II and III): force sensing, posture control, the seven actions.

Everything here is a pure function of (parameters, sensed state, action) with no Python branch on
a traced value, written for one robot: the physics scan calls :func:`control` at every 1 ms step,
and ``jax.vmap`` over the batch happens once, above it. The sensed state comes from generalised
coordinates only (joint angles and rates, the SEA motor angles, the IMU's orientation and rates),
so the same :func:`sense` runs on a C ``mujoco.MjData`` and on an ``mjx.Data``.

Action ids are 0-based (paper action k is id k − 1). In the robot's own frame:

====  =============  ==========================================================================
 id   paper action   effect
====  =============  ==========================================================================
 0    1              regular advance: even distribution τ = G⁺w, chassis upright, pivot steers
 1    2              kernel modulation +u₀: relieves the front-right / rear-left diagonal
 2    3              kernel modulation −u₀: relieves the front-left / rear-right diagonal
 3    4              CoM displacement freeing the rear-left wheel (bend forward and right)
 4    5              CoM displacement freeing the rear-right wheel (bend forward and left)
 5    6              pivot rotation, β increasing (front half turns left)
 6    7              pivot rotation, β decreasing (front half turns right)
====  =============  ==========================================================================

Every action computes a torque distribution τ with w = Gτ, G counting each hip torque as the
vertical wheel force τ / (L_b cos θ_b) it gives with a straight lower segment. :func:`control`
then realises those vertical forces through the leg's full statics under the sensed
lower-spring torque (:func:`sea_torque_for_vertical_force`, the paper's "vertical projected
force servoing"), so that a wheel pushed back by an obstacle keeps the vertical load its action
asks for: a relieved wheel stays relieved while it pushes on a wall.

The learner picks actions in the symmetric frame of eq. (7) and maps them to these physical ids
with :func:`wheelleg_mjx.symmetry.physical_action` (pairs (1,2), (3,4), (5,6) swap when β < 0).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wheelleg_mjx.model import robot
from wheelleg_mjx.params import ControlParams, RobotParams

ADVANCE, RELIEVE_FR_RL, RELIEVE_FL_RR, FREE_RL, FREE_RR, PIVOT_LEFT, PIVOT_RIGHT = range(7)
ACTION_NAMES: tuple[str, ...] = (
    "advance",
    "relieve FR+RL",
    "relieve FL+RR",
    "free RL",
    "free RR",
    "pivot left",
    "pivot right",
)
OUTWARD = np.array([1.0, 1.0, -1.0, -1.0])  # +1 front legs (point forward), −1 rear legs
SIDE = np.array([1.0, -1.0, 1.0, -1.0])  # +1 left legs, −1 right legs


@dataclasses.dataclass(frozen=True)
class RobotIndex:
    """Addresses of the robot's joints and actuators in a compiled model, resolved once by name."""

    hip_q: tuple[int, ...]
    knee_q: tuple[int, ...]
    spin_q: tuple[int, ...]
    pivot_q: int
    hip_v: tuple[int, ...]
    knee_v: tuple[int, ...]
    spin_v: tuple[int, ...]
    pivot_v: int
    sea: tuple[int, ...]
    drive: tuple[int, ...]
    pivot_servo: int
    wheel_body: tuple[int, ...]
    nu: int

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> RobotIndex:
        def q(name: str) -> int:
            return int(m.joint(name).qposadr[0])

        def v(name: str) -> int:
            return int(m.joint(name).dofadr[0])

        def legs(fn, suffix: str) -> tuple[int, ...]:
            return tuple(fn(f"{n}_{suffix}") for n in robot.LEG_NAMES)

        def act(name: str) -> int:
            return int(m.actuator(name).id)

        sea = legs(act, "sea")
        if list(sea) != list(range(4)) or m.na != 4:
            raise ValueError("the SEA actuators must come first and own the model's 4 activations")
        return cls(
            hip_q=legs(q, "hip"),
            knee_q=legs(q, "knee"),
            spin_q=legs(q, "spin"),
            pivot_q=q("pivot"),
            hip_v=legs(v, "hip"),
            knee_v=legs(v, "knee"),
            spin_v=legs(v, "spin"),
            pivot_v=v("pivot"),
            sea=sea,
            drive=legs(act, "drive"),
            pivot_servo=act("pivot_servo"),
            wheel_body=tuple(int(m.body(f"{n}_wheel").id) for n in robot.LEG_NAMES),
            nu=int(m.nu),
        )


class Sensors(NamedTuple):
    """What the robot measures, per step (angles in rad, rates in rad/s, lengths in m)."""

    theta_b: jax.Array  # [4] upper segments (hip encoders)
    theta_c: jax.Array  # [4] lower segments to the chassis vertical (hip + knee encoders)
    theta_m: jax.Array  # [4] SEA motor pulleys
    theta_b_dot: jax.Array  # [4]
    theta_c_dot: jax.Array  # [4]
    beta: jax.Array  # [] steering pivot
    roll: jax.Array  # [] chassis roll (mean frame of the two halves), positive left side up
    pitch: jax.Array  # [] chassis pitch, positive nose down
    roll_rate: jax.Array  # []
    pitch_rate: jax.Array  # []
    lateral: jax.Array  # [] sideways offset of the pivot from the track's centreline (odometry)
    heading: jax.Array  # [] yaw of the chassis mean frame to the track (odometry)


class ControllerState(NamedTuple):
    """What the controller carries from one physics step to the next."""

    beta_ref: jax.Array  # [] steering pivot set-point


def init_controller_state() -> ControllerState:
    return ControllerState(beta_ref=jnp.zeros((), jnp.float32))


def _quat_to_mat(q: jax.Array, xp: Any = jnp) -> jax.Array:
    """Rotation matrix [3, 3] of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return xp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _chassis_frame(quat: Any, beta: Any, xp: Any = jnp) -> tuple[Any, Any]:
    """(chassis rotation [3, 3], Rz(β/2) [3, 3]) from the free joint's quaternion and β.

    The chassis frame is the rear half's frame turned by β/2: the mean of the two halves.
    """
    c, s = xp.cos(beta / 2), xp.sin(beta / 2)
    rz = xp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return _quat_to_mat(quat, xp) @ rz, rz


def _roll_pitch_of(rot: Any, xp: Any = jnp) -> tuple[Any, Any]:
    pitch = xp.arcsin(xp.clip(-rot[2, 0], -1.0, 1.0))
    roll = xp.arctan2(rot[2, 1], rot[2, 2])
    return roll, pitch


def roll_pitch(quat: Any, beta: Any, xp: Any = jnp) -> tuple[Any, Any]:
    """(roll, pitch) of the chassis mean frame (rad), as :func:`sense` reports them.

    ``xp`` is ``jax.numpy`` or ``numpy`` (for a C-MuJoCo loop that reads them every step).
    """
    return _roll_pitch_of(_chassis_frame(quat, beta, xp)[0], xp)


def sense(ix: RobotIndex, qpos: Any, qvel: Any, act: Any) -> Sensors:
    """Proprioception and IMU from the generalised state (works on MjData and mjx.Data arrays)."""
    qpos, qvel, act = jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(act)
    theta_b = qpos[np.array(ix.hip_q)]
    theta_c = theta_b + qpos[np.array(ix.knee_q)]
    theta_b_dot = qvel[np.array(ix.hip_v)]
    theta_c_dot = theta_b_dot + qvel[np.array(ix.knee_v)]
    beta = qpos[ix.pivot_q]
    rot, rz = _chassis_frame(qpos[3:7], beta)
    roll, pitch = _roll_pitch_of(rot)
    omega = rz.T @ qvel[3:6]  # the free joint's angular velocity is in the rear-half frame
    return Sensors(
        theta_b=theta_b,
        theta_c=theta_c,
        theta_m=act[np.array(ix.sea)],
        theta_b_dot=theta_b_dot,
        theta_c_dot=theta_c_dot,
        beta=beta,
        roll=roll,
        pitch=pitch,  # arcsin(−R20): the x axis dips below the horizon, nose down
        roll_rate=omega[0],
        pitch_rate=omega[1],
        lateral=qpos[1],
        heading=jnp.arctan2(rot[1, 0], rot[0, 0]),
    )


def sea_torque(rp: RobotParams, theta_m: jax.Array, theta_b: jax.Array) -> jax.Array:
    """τ_b = 2 R_b² k_v (R_m/R_b θ_m − θ_b): the SEA torque on the upper segment (after eq. 1)."""
    return rp.sea_stiffness * (rp.r_m / rp.r_b * theta_m - theta_b)


def lower_spring_torque(rp: RobotParams, theta_c: jax.Array) -> jax.Array:
    """τ_c = −2 R_c² k_h θ_c: the antagonist springs on the lower segment (after eq. 1)."""
    return -rp.lower_stiffness * theta_c


def horizontal_forces(rp: RobotParams, s: Sensors) -> jax.Array:
    """f_x ``[4]`` on each wheel, eq. (1), in N, positive pushing the wheel forward.

    f_x = ±(L_c sin θ_c τ_b + L_b cos θ_b τ_c) / (L_b L_c cos(θ_b − θ_c)). With this package's
    conventions (module docstring of params) the bracket is the force along each leg's own
    outward axis, so the ± is + for front legs and − for rear legs. Only joint angles and the
    SEA deflection enter: no contact force is read.
    """
    lb, lc = rp.upper_length, rp.leg_height
    tau_b = sea_torque(rp, s.theta_m, s.theta_b)
    tau_c = lower_spring_torque(rp, s.theta_c)
    along_leg = (lc * jnp.sin(s.theta_c) * tau_b + lb * jnp.cos(s.theta_b) * tau_c) / (
        lb * lc * jnp.cos(s.theta_b - s.theta_c)
    )
    return OUTWARD * along_leg


def vertical_forces(rp: RobotParams, s: Sensors) -> jax.Array:
    """f_z ``[4]``: the ground's vertical force on each wheel, in N, from the same leg statics.

    Eq. (1) is the first row of the leg's static inverse (τ_b, τ_c) → (f_x, f_z); this is the
    second: f_z = (L_c cos θ_c τ_b − L_b sin θ_b τ_c) / (L_b L_c cos(θ_b − θ_c)).
    """
    lb, lc = rp.upper_length, rp.leg_height
    tau_b = sea_torque(rp, s.theta_m, s.theta_b)
    tau_c = lower_spring_torque(rp, s.theta_c)
    return (lc * jnp.cos(s.theta_c) * tau_b - lb * jnp.sin(s.theta_b) * tau_c) / (
        lb * lc * jnp.cos(s.theta_b - s.theta_c)
    )


def sea_torque_for_vertical_force(rp: RobotParams, s: Sensors, f_z: jax.Array) -> jax.Array:
    """τ_b ``[4]`` that gives the vertical wheel forces ``f_z`` under the sensed τ_c (III-A).

    The inverse of :func:`vertical_forces` in τ_b: the paper's "vertical projected force
    servoing". A wheel pushed back by an obstacle bends the lower segment, and the k_h springs'
    torque τ_c then loads the wheel by −L_b sin θ_b τ_c / (L_b L_c cos(θ_b − θ_c)); the SEA
    torque subtracts it, so that a relieved wheel is relieved even while it pushes on a wall.
    """
    lb, lc = rp.upper_length, rp.leg_height
    tau_c = lower_spring_torque(rp, s.theta_c)
    return (f_z * lb * lc * jnp.cos(s.theta_b - s.theta_c) + lb * jnp.sin(s.theta_b) * tau_c) / (
        lc * jnp.cos(s.theta_c)
    )


def wheel_positions(rp: RobotParams, s: Sensors) -> jax.Array:
    """Horizontal positions ``[4, 2]`` (x, y) of the wheel axles in the chassis mean frame."""
    x_half = OUTWARD * (
        robot.hip_x(rp) + rp.upper_length * jnp.cos(s.theta_b) - rp.leg_height * jnp.sin(s.theta_c)
    )
    y_half = SIDE * rp.track / 2
    # front half turned by +β/2, rear half by −β/2 about the pivot
    half_angle = jnp.where(OUTWARD > 0, 0.5, -0.5) * s.beta
    c, sn = jnp.cos(half_angle), jnp.sin(half_angle)
    return jnp.stack([c * x_half - sn * y_half, sn * x_half + c * y_half], axis=-1)


def wrench_matrix(rp: RobotParams, s: Sensors) -> jax.Array:
    """G ``[3, 4]`` with w = G τ (section III-A): roll torque, pitch torque, vertical force.

    A hip torque τ_i pushes its wheel down with f_z = τ_i / (L_b cos θ_b); that force acts on the
    chassis at the wheel's horizontal position (x_i, y_i): roll torque y_i f_z (left side up),
    pitch torque −x_i f_z (nose down), and the vertical force f_z itself.
    """
    xy = wheel_positions(rp, s)
    k = 1.0 / (rp.upper_length * jnp.cos(s.theta_b))
    return jnp.stack([xy[:, 1] * k, -xy[:, 0] * k, k])


def _inv3(a: jax.Array) -> jax.Array:
    """Inverse of a 3×3 matrix by its adjugate: cheaper than a generic solve every millisecond."""
    cof = jnp.array(
        [
            [
                a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1],
                a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2],
                a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0],
            ],
            [
                a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2],
                a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0],
                a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1],
            ],
            [
                a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1],
                a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2],
                a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0],
            ],
        ]
    )
    det = a[0, 0] * cof[0, 0] + a[0, 1] * cof[0, 1] + a[0, 2] * cof[0, 2]
    return cof.T / det


def _det3(a: jax.Array) -> jax.Array:
    return (
        a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
        - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
        + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
    )


def pseudo_inverse(g: jax.Array) -> jax.Array:
    """G⁺ = Gᵀ (G Gᵀ)⁻¹ ``[4, 3]``: the distribution of least quadratic torque sum (III-A)."""
    return g.T @ _inv3(g @ g.T)


def kernel_vector(g: jax.Array) -> jax.Array:
    """Unit u₀ ``[4]`` spanning ker(G) (III-B), in closed form, oriented to load FL and RR.

    For a 3×4 G of rank 3, u_j = (−1)^j det(G without column j) is orthogonal to every row.
    The sign is fixed so that +u₀ adds load to the front-left / rear-right diagonal.
    """
    cols = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))
    minors = jnp.stack([_det3(g[:, c]) for c in cols])
    u = minors * jnp.array([1.0, -1.0, 1.0, -1.0])
    u = u * jnp.sign(jnp.dot(u, jnp.array([1.0, -1.0, -1.0, 1.0])) + 1e-30)
    return u / jnp.linalg.norm(u)


def posture_wrench(
    cp: ControlParams, rp: RobotParams, s: Sensors, roll_ref: jax.Array, pitch_ref: jax.Array
) -> jax.Array:
    """w ``[3]``: PD on roll, pitch and elevation, plus the weight the hips carry (III-A)."""
    lb, lc = rp.upper_length, rp.leg_height
    height = jnp.mean(lb * jnp.sin(s.theta_b) + lc * jnp.cos(s.theta_c))
    height_rate = jnp.mean(
        lb * jnp.cos(s.theta_b) * s.theta_b_dot - lc * jnp.sin(s.theta_c) * s.theta_c_dot
    )
    weight = robot.GRAVITY * 4 * robot.carried_mass(rp)
    return jnp.stack(
        [
            cp.roll_kp * (roll_ref - s.roll) - cp.roll_kd * s.roll_rate,
            cp.pitch_kp * (pitch_ref - s.pitch) - cp.pitch_kd * s.pitch_rate,
            weight + cp.height_kp * (lc - height) - cp.height_kd * height_rate,
        ]
    )


def _bounds(base: jax.Array, direction: jax.Array, floor: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The interval [lo, hi] of λ with base + λ·direction ≥ floor element-wise."""
    safe = jnp.where(direction == 0, 1.0, direction)
    edge = (floor - base) / safe
    lo = jnp.max(jnp.where(direction > 0, edge, -jnp.inf))
    hi = jnp.min(jnp.where(direction < 0, edge, jnp.inf))
    return lo, hi


def modulate(tau: jax.Array, u: jax.Array, margin: float) -> jax.Array:
    """τ' = τ + λ u with the largest λ ≥ 0 keeping every τ'_i ≥ margin (III-B), ``[4]``.

    w = Gτ is unchanged since Gu = 0; the least-loaded leg of the relieved pair ends at the
    margin. Where a torque is already below the margin, λ = 0.
    """
    _, hi = _bounds(tau, u, jnp.full_like(tau, margin))
    lam = jnp.maximum(hi, 0.0)
    return tau + jnp.where(jnp.isfinite(lam), lam, 0.0) * u


def shift_com(
    cp: ControlParams,
    rp: RobotParams,
    s: Sensors,
    pinv: jax.Array,
    u: jax.Array,
    freed: jax.Array,
    roll_ref: jax.Array,
    pitch_ref: jax.Array,
) -> jax.Array:
    """τ ``[4]`` of actions 4/5 (III-C): posture on three legs, the freed one unloaded.

    ``pinv`` = G⁺ and ``u`` = u₀ (:func:`kernel_vector`) of the current G, which the caller has.

    The posture is regulated to the bent reference (forward and away from the freed leg).
    Every τ with G τ = w lies on the line τ = G⁺w + λu₀; the one with no torque on the freed leg
    is the paper's "column of G set to zero" solution. It is taken whenever the three supporting
    legs can all still push (τ ≥ margin), which is when the CoM lies above their support
    triangle. Where it does not yet (the pivot turned towards the freed side puts the diagonal
    of the two remaining corner wheels in front of the CoM), λ stops at the bound the supports
    allow: the freed wheel keeps the least load that holds the robot up, and w is still met. A
    rigid chassis on three legs outside that triangle would fall over its edge; the paper's
    linear-inverted-pendulum argument assumes the bend has brought the CoM inside first.
    """
    tau0 = pinv @ posture_wrench(cp, rp, s, roll_ref, pitch_ref)
    keep = freed == 0
    free_tau, free_u = jnp.sum(jnp.where(keep, 0.0, tau0)), jnp.sum(jnp.where(keep, 0.0, u))
    lam_free = -free_tau / jnp.where(free_u == 0, 1.0, free_u)
    lo, hi = _bounds(tau0, u, jnp.where(keep, cp.torque_margin, -jnp.inf))
    # If no λ keeps all three supports at the margin (an extreme wrench), hi < lo and hi wins.
    lam = jnp.minimum(jnp.maximum(lam_free, lo), hi)
    return tau0 + lam * u


def hip_torques(cp: ControlParams, rp: RobotParams, s: Sensors, action: jax.Array) -> jax.Array:
    """Desired SEA torques τ ``[4]`` for ``action`` (sections III-A to III-C)."""
    g = wrench_matrix(rp, s)
    w_level = posture_wrench(cp, rp, s, jnp.zeros(()), jnp.zeros(()))
    pinv, u = pseudo_inverse(g), kernel_vector(g)  # once per step, shared by actions 1-5
    level = pinv @ w_level
    # Actions 2/3: move τ along ker(G) towards the relieved diagonal.
    sign = jnp.where(action == RELIEVE_FR_RL, 1.0, -1.0)
    modulated = modulate(level, sign * u, cp.torque_margin)
    # Actions 4/5: bend forward and away from the freed rear leg, posture on three legs.
    free_rl, free_rr = action == FREE_RL, action == FREE_RR
    freed = (
        jnp.zeros(4).at[2].set(jnp.where(free_rl, 1.0, 0.0)).at[3].set(jnp.where(free_rr, 1.0, 0.0))
    )
    roll_ref = jnp.where(free_rl, cp.bend_roll, 0.0) - jnp.where(free_rr, cp.bend_roll, 0.0)
    shifted = shift_com(cp, rp, s, pinv, u, freed, roll_ref, jnp.asarray(cp.bend_pitch))
    tau = jnp.where((action == RELIEVE_FR_RL) | (action == RELIEVE_FL_RR), modulated, level)
    tau = jnp.where(free_rl | free_rr, shifted, tau)
    return jnp.clip(tau, -rp.hip_torque, rp.hip_torque)


def sea_motor_speeds(cp: ControlParams, rp: RobotParams, s: Sensors, tau: jax.Array) -> jax.Array:
    """Motor speeds ``[4]`` that drive the SEA deflection towards the one producing τ."""
    theta_m_ref = rp.r_b / rp.r_m * (s.theta_b + tau / rp.sea_stiffness)  # inverts sea_torque
    return jnp.clip(cp.sea_gain * (theta_m_ref - s.theta_m), -rp.motor_speed, rp.motor_speed)


def wheel_speeds(cp: ControlParams, rp: RobotParams, s: Sensors, action: jax.Array) -> jax.Array:
    """ω ``[4]`` = (1 + k_ω θ_c) V_d / R, eq. (2), V_d slowed by 70% in actions 2-7 (IV-A).

    θ_c enters as the wheel's lag behind its rest position (positive when pushed backward), so a
    wheel held back by an obstacle turns faster. Each side's speed is also scaled for the
    turning radius the pivot sets (section II-B: no slip "if each wheel speed is properly
    adapted in accordance with the pivot control").
    """
    v = cp.speed * jnp.where(action == ADVANCE, 1.0, cp.crossing_speed_factor)
    lag = OUTWARD * s.theta_c
    turn = 1.0 - SIDE * (rp.track / 2) * jnp.tan(s.beta / 2) / (rp.wheelbase / 2)
    return (1.0 + cp.k_omega * lag) * turn * v / rp.wheel_radius


def pivot_reference(
    cp: ControlParams, rp: RobotParams, s: Sensors, state: ControllerState, action: jax.Array
) -> ControllerState:
    """Steering set-point: course keeping in action 1, held in 2-5, ramped in 6-7 (III-A, III-D)."""
    dt = rp.timestep
    limit = jnp.minimum(cp.course_max, rp.pivot_range)
    target = jnp.clip(-cp.course_k_y * s.lateral - cp.course_k_psi * s.heading, -limit, limit)
    step = cp.course_rate * dt
    steer = state.beta_ref + jnp.clip(target - state.beta_ref, -step, step)
    ramp = (
        cp.pivot_rate
        * dt
        * (jnp.where(action == PIVOT_LEFT, 1.0, 0.0) - jnp.where(action == PIVOT_RIGHT, 1.0, 0.0))
    )
    beta_ref = jnp.where(action == ADVANCE, steer, state.beta_ref + ramp)
    return ControllerState(beta_ref=jnp.clip(beta_ref, -rp.pivot_range, rp.pivot_range))


def control(
    cp: ControlParams,
    rp: RobotParams,
    ix: RobotIndex,
    s: Sensors,
    state: ControllerState,
    action: jax.Array,
) -> tuple[jax.Array, ControllerState]:
    """Actuator commands ``[nu]`` for one physics step, and the controller's next state."""
    # G's torques are the vertical forces times L_b cos θ_b (wrench_matrix); realise those forces.
    f_z = hip_torques(cp, rp, s, action) / (rp.upper_length * jnp.cos(s.theta_b))
    tau = jnp.clip(sea_torque_for_vertical_force(rp, s, f_z), -rp.hip_torque, rp.hip_torque)
    state = pivot_reference(cp, rp, s, state, action)
    ctrl = jnp.zeros(ix.nu)
    ctrl = ctrl.at[np.array(ix.sea)].set(sea_motor_speeds(cp, rp, s, tau))
    ctrl = ctrl.at[np.array(ix.drive)].set(wheel_speeds(cp, rp, s, action))
    ctrl = ctrl.at[ix.pivot_servo].set(state.beta_ref)
    return ctrl, state
