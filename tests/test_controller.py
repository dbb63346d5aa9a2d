"""Tests of the control layer against NumPy and C MuJoCo: G, G⁺, u₀, eq. (1), eq. (2), actions.

Physics runs in C MuJoCo (SerialRobot), never MJX; each jitted function compiles once per module.
"""

from __future__ import annotations

import dataclasses
import math
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx import experiments as X
from wheelleg_mjx.model import FlatSpec, load_scene, robot, scene_xml
from wheelleg_mjx.params import ControlParams, LearnerParams, RobotParams
from wheelleg_mjx.serial import SerialRobot

RP, CP = RobotParams(), ControlParams()
OUT = np.array([1.0, 1.0, -1.0, -1.0])  # front legs point forward, rear legs backward
SIDE = np.array([1.0, -1.0, 1.0, -1.0])  # left legs +, right legs −
FL, FR, RL, RR = range(4)
TILT_BOUND = 0.35  # rad, realism guard: nothing in these runs should tilt the chassis near this
# N·m: the spring realises τ, and a fast external knock deflects it quicker than the 6 rad/s
# motor follows (measured 1.07 N·m over the limit under the 30 N·m knock below)
SEA_SLACK = 1.5
LEG_WEIGHT = robot.GRAVITY * (RP.wheel_mass + RP.lower_mass + RP.upper_mass / 2)  # ≈ 4.4 N


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def flat_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(scene_xml(FlatSpec()))


@pytest.fixture(scope="module")
def ix(flat_model) -> ctl.RobotIndex:
    return ctl.RobotIndex.from_model(flat_model)


@pytest.fixture(scope="module")
def fns(ix):
    """The controller's functions, jitted once for the module."""
    return dict(
        G=jax.jit(lambda s: ctl.wrench_matrix(RP, s)),
        xy=jax.jit(lambda s: ctl.wheel_positions(RP, s)),
        pinv=jax.jit(ctl.pseudo_inverse),
        kernel=jax.jit(ctl.kernel_vector),
        modulate=jax.jit(ctl.modulate, static_argnums=2),
        fx=jax.jit(lambda q, v, a: ctl.horizontal_forces(RP, ctl.sense(ix, q, v, a))),
        fz=jax.jit(lambda q, v, a: ctl.vertical_forces(RP, ctl.sense(ix, q, v, a))),
        sense=jax.jit(lambda q, v, a: ctl.sense(ix, q, v, a)),
    )


@pytest.fixture(scope="module")
def bot(flat_model) -> SerialRobot:
    return SerialRobot(flat_model)


@pytest.fixture(scope="module")
def driving(bot):
    """Snapshot after 1.5 s of action 0 on flat ground, and the last 100 ms' normal forces."""
    bot.reset()
    guard = Guard(bot)
    forces = []
    for k in range(1500):
        bot.step(ctl.ADVANCE)
        guard(bot)
        if k >= 1400:
            forces.append(bot.wheel_normal_forces())
    guard.check()
    snap = mujoco.MjData(bot.m)
    mujoco.mj_copyData(snap, bot.m, bot.d)
    return snap, bot.carry, np.mean(forces, axis=0)


def restore(bot: SerialRobot, driving) -> None:
    snap, carry, _ = driving
    mujoco.mj_copyData(bot.d, bot.m, snap)
    bot.carry = carry


# ----------------------------------------------------------------------------- helpers


def random_sensors(rng: np.random.Generator, batch: tuple[int, ...] = ()) -> ctl.Sensors:
    """A valid sensed state: θ_b in ±0.6, θ_c in ±0.3, β in ±0.4 rad, the rest small."""

    def u(lim, *shape):
        return rng.uniform(-lim, lim, batch + shape).astype(np.float32)

    return ctl.Sensors(
        theta_b=u(0.6, 4),
        theta_c=u(0.3, 4),
        theta_m=u(0.5, 4),
        theta_b_dot=u(1.0, 4),
        theta_c_dot=u(1.0, 4),
        beta=u(0.4),
        roll=u(0.2),
        pitch=u(0.2),
        roll_rate=u(1.0),
        pitch_rate=u(1.0),
        lateral=u(0.3),
        heading=u(0.3),
    )


def numpy_wrench_matrix(s: ctl.Sensors) -> np.ndarray:
    """G written from the wrench_matrix docstring, in float64 NumPy."""
    tb, tc, beta = (np.asarray(a, np.float64) for a in (s.theta_b, s.theta_c, s.beta))
    lb, lc = RP.upper_length, RP.leg_height
    hip_x = RP.wheelbase / 2 - lb
    x_half = OUT * (hip_x + lb * np.cos(tb) - lc * np.sin(tc))
    y_half = SIDE * RP.track / 2
    half = np.where(OUT > 0, beta / 2, -beta / 2)  # front half +β/2, rear half −β/2
    x = np.cos(half) * x_half - np.sin(half) * y_half
    y = np.sin(half) * x_half + np.cos(half) * y_half
    k = 1.0 / (lb * np.cos(tb))
    return np.stack([y * k, -x * k, k])


def mujoco_wheel_xy(m: mujoco.MjModel, ix: ctl.RobotIndex, s: ctl.Sensors) -> np.ndarray:
    """Wheel axle (x, y) [4, 2] in the chassis mean frame, from MuJoCo's own kinematics."""
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[3:7] = (1, 0, 0, 0)
    d.qpos[list(ix.hip_q)] = s.theta_b
    d.qpos[list(ix.knee_q)] = np.asarray(s.theta_c) - np.asarray(s.theta_b)
    d.qpos[ix.pivot_q] = s.beta
    mujoco.mj_kinematics(m, d)
    rel = d.xpos[list(ix.wheel_body)] - d.xpos[m.body("rear_chassis").id]
    c, sn = np.cos(float(s.beta) / 2), np.sin(float(s.beta) / 2)
    to_mean = np.array([[c, sn], [-sn, c]])  # Rz(−β/2): rear-half frame → mean frame
    return rel[:, :2] @ to_mean.T


class Guard:
    """Realism guard, called after every physics step: tilt, drive/SEA torques, motor speeds."""

    def __init__(self, bot: SerialRobot):
        self.ix = bot.ix
        self.max_tilt = 0.0
        self.max_drive = 0.0
        self.max_sea = 0.0
        self.max_motor = 0.0

    def __call__(self, bot: SerialRobot) -> None:
        d, ix = bot.d, self.ix
        roll, pitch = ctl.roll_pitch(d.qpos[3:7], float(d.qpos[ix.pivot_q]), xp=np)
        self.max_tilt = max(self.max_tilt, abs(roll), abs(pitch))
        self.max_drive = max(self.max_drive, float(np.abs(d.actuator_force[list(ix.drive)]).max()))
        self.max_sea = max(self.max_sea, float(np.abs(d.actuator_force[list(ix.sea)]).max()))
        self.max_motor = max(self.max_motor, float(np.abs(d.ctrl[list(ix.sea)]).max()))

    def check(self) -> None:
        assert self.max_tilt < TILT_BOUND, self.max_tilt
        assert self.max_drive <= RP.wheel_torque + 1e-9, self.max_drive
        assert self.max_sea <= RP.hip_torque + SEA_SLACK, self.max_sea
        assert self.max_motor <= RP.motor_speed + 1e-6, self.max_motor


def tilt(bot: SerialRobot) -> tuple[float, float]:
    return ctl.roll_pitch(bot.d.qpos[3:7], float(bot.d.qpos[bot.ix.pivot_q]), xp=np)


def numpy_wheel_speeds(qpos: np.ndarray, ix: ctl.RobotIndex, action: int) -> np.ndarray:
    """Eq. (2) from the wheel_speeds docstring: lag = θ_c outward-signed, side speeds for β."""
    theta_c = qpos[list(ix.hip_q)] + qpos[list(ix.knee_q)]
    beta = qpos[ix.pivot_q]
    v = CP.speed * (1.0 if action == ctl.ADVANCE else CP.crossing_speed_factor)
    lag = OUT * theta_c  # positive when the wheel is pushed backward
    turn = 1.0 - SIDE * (RP.track / 2) * np.tan(beta / 2) / (RP.wheelbase / 2)
    return (1.0 + CP.k_omega * lag) * turn * v / RP.wheel_radius


# ----------------------------------------------------------------------------- G, G⁺, u₀


def _numpy_roll_pitch(qpos: np.ndarray, beta: float) -> tuple[float, float]:
    """Roll and pitch of the chassis mean frame, by hand: row 2 of R(q) @ Rz(β/2)."""
    w, x, y, z = qpos[3:7]
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    c, s = math.cos(beta / 2), math.sin(beta / 2)
    m20 = r20 * c + r21 * s
    m21 = -r20 * s + r21 * c
    return math.atan2(m21, r22), math.asin(max(-1.0, min(1.0, -m20)))


def test_sense_roll_pitch_matches_numpy_helper(fns, flat_model):
    # The guard's NumPy roll/pitch must be the controller's own; float32 JAX → 1e-5 rad.
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = np.array(flat_model.qpos0)
        quat = rng.normal(size=4) * np.array([1.0, 0.2, 0.2, 0.5]) + np.array([1.0, 0, 0, 0])
        q[3:7] = quat / np.linalg.norm(quat)
        q[flat_model.joint("pivot").qposadr[0]] = rng.uniform(-0.4, 0.4)
        s = fns["sense"](q, np.zeros(flat_model.nv), np.zeros(4))
        roll, pitch = _numpy_roll_pitch(q, float(s.beta))
        assert abs(roll - float(s.roll)) < 1e-5 and abs(pitch - float(s.pitch)) < 1e-5
        np.testing.assert_allclose(ctl.roll_pitch(q[3:7], float(s.beta), xp=np), (roll, pitch))


def test_wheel_positions_match_mujoco_kinematics(fns, flat_model, ix):
    # Same geometry two ways (closed form vs MuJoCo's body tree); float32 → 1e-5 m.
    rng = np.random.default_rng(0)
    for _ in range(10):
        s = random_sensors(rng)
        np.testing.assert_allclose(
            np.asarray(fns["xy"](s)), mujoco_wheel_xy(flat_model, ix, s), atol=1e-5
        )


def test_wrench_matrix_against_numpy_and_statics(fns, flat_model, ix):
    rng = np.random.default_rng(1)
    for _ in range(20):
        s = random_sensors(rng)
        g = np.asarray(fns["G"](s), np.float64)
        # float32 vs float64 of the same formula: entries are O(1), so 1e-5 relative.
        np.testing.assert_allclose(g, numpy_wrench_matrix(s), rtol=1e-5, atol=1e-5)
        # G τ = w from the statics: f_z = τ/(L_b cos θ_b) at MuJoCo's wheel positions.
        tau = rng.uniform(0.0, 5.0, 4)
        fz = tau / (RP.upper_length * np.cos(np.asarray(s.theta_b, np.float64)))
        xy = mujoco_wheel_xy(flat_model, ix, s)
        w = np.array([np.sum(xy[:, 1] * fz), -np.sum(xy[:, 0] * fz), np.sum(fz)])
        np.testing.assert_allclose(g @ tau, w, rtol=1e-4, atol=1e-4)  # float32 geometry
        # G⁺ against NumPy's SVD pseudo-inverse; float32 3×3 adjugate inverse → 1e-4.
        np.testing.assert_allclose(
            np.asarray(fns["pinv"](jnp.asarray(g, jnp.float32))),
            np.linalg.pinv(g),
            rtol=1e-4,
            atol=1e-4,
        )


def test_kernel_vector(fns):
    rng = np.random.default_rng(2)
    for _ in range(20):
        s = random_sensors(rng)
        g = fns["G"](s)
        u = np.asarray(fns["kernel"](g), np.float64)
        g64 = np.asarray(g, np.float64)
        # Gu = 0 up to float32 rounding of the 3×3 minors (entries of G are ≤ ~2).
        assert np.abs(g64 @ u).max() < 1e-5
        assert abs(np.linalg.norm(u) - 1.0) < 1e-6
        assert u @ np.array([1.0, -1.0, -1.0, 1.0]) > 0.0
        # parallel to NumPy's null space (last right singular vector)
        assert abs(abs(u @ np.linalg.svd(g64)[2][-1]) - 1.0) < 1e-5


def test_modulate_keeps_wrench_and_margin(fns):
    rng = np.random.default_rng(3)
    margin = CP.torque_margin
    weight = robot.GRAVITY * 4 * robot.carried_mass(RP)
    for _ in range(20):
        s = random_sensors(rng)
        g = fns["G"](s)
        u = fns["kernel"](g)
        w = jnp.array([rng.uniform(-1, 1), rng.uniform(-1, 1), weight], jnp.float32)
        tau = fns["pinv"](g) @ w
        assert np.all(np.asarray(tau) > margin)  # every leg loaded: λ > 0 must follow
        for sign, relieved, loaded in ((1.0, [FR, RL], [FL, RR]), (-1.0, [FL, RR], [FR, RL])):
            t2 = np.asarray(fns["modulate"](tau, sign * u, margin))
            np.testing.assert_array_equal(np.asarray(sign * u) < 0, np.isin(range(4), relieved))
            # w unchanged: |Gτ| ~ 73 N, float32 → 1e-3.
            np.testing.assert_allclose(np.asarray(g @ t2), np.asarray(g @ tau), atol=1e-3)
            assert abs(t2[relieved].min() - margin) < 1e-5  # float32 on torques of a few N·m
            assert np.all(t2 >= margin - 1e-5)
            assert np.all(t2[loaded] > np.asarray(tau)[loaded])
        # a torque already below the margin: λ = 0, τ unchanged
        low = tau.at[FR].set(margin / 2)
        np.testing.assert_array_equal(np.asarray(fns["modulate"](low, u, margin)), low)


def test_shift_com_against_numpy(fns):
    # Independent reference: NumPy's solve on the three support columns (the paper's zeroed
    # column) where its torques all push, else a dense scan of G τ = w's solution line.
    rng = np.random.default_rng(4)
    margin = CP.torque_margin
    shift = jax.jit(
        lambda s, g, freed, r, p: ctl.shift_com(
            CP, RP, s, ctl.pseudo_inverse(g), ctl.kernel_vector(g), freed, r, p
        )
    )
    wrench = jax.jit(lambda s, r, p: ctl.posture_wrench(CP, RP, s, r, p))
    branches = {"zeroed column": 0, "least load": 0, "infeasible": 0}
    for k in range(40):
        freed_leg = RL if k % 2 else RR
        freed = np.zeros(4, np.float32)
        freed[freed_leg] = 1.0
        ref = (CP.bend_roll if freed_leg == RL else -CP.bend_roll, CP.bend_pitch)
        # the chassis near its bent posture, the pivot anywhere in its range
        small = rng.uniform(-0.03, 0.03, 4).astype(np.float32)
        s = random_sensors(rng)._replace(
            beta=np.float32(rng.uniform(-RP.pivot_range, RP.pivot_range)),
            roll=np.float32(ref[0] + small[0]),
            pitch=np.float32(ref[1] + small[1]),
            roll_rate=small[2],
            pitch_rate=small[3],
        )
        g = np.asarray(fns["G"](s), np.float64)
        w = np.asarray(wrench(s, *ref), np.float64)
        tau = np.asarray(shift(s, fns["G"](s), freed, *ref), np.float64)
        keep = [i for i in range(4) if i != freed_leg]
        np.testing.assert_allclose(g @ tau, w, atol=2e-3)  # w met (|w| ~ 75 N; float32)
        three = np.linalg.solve(g[:, keep], w)
        if three.min() >= margin:
            branches["zeroed column"] += 1
            assert abs(tau[freed_leg]) < 1e-4
            np.testing.assert_allclose(tau[keep], three, atol=1e-4)
        else:
            null = np.linalg.svd(g)[2][-1]
            lam = np.linspace(-50.0, 50.0, 200001)
            line = np.linalg.pinv(g) @ w + lam[:, None] * null
            ok = np.all(line[:, keep] >= margin, axis=1)
            if not ok.any():  # a wrench three pushing legs cannot give (large tilt error)
                branches["infeasible"] += 1
                continue
            branches["least load"] += 1
            best = np.abs(line[ok, freed_leg]).min()
            assert abs(abs(tau[freed_leg]) - best) < 1e-3, (tau, best)
            assert tau[keep].min() > margin - 1e-4
    assert branches["zeroed column"] >= 5 and branches["least load"] >= 5, branches


def test_control_vmapped_equals_one_at_a_time(flat_model, ix):
    rng = np.random.default_rng(4)
    s = random_sensors(rng, (8,))
    state = ctl.ControllerState(beta_ref=rng.uniform(-0.3, 0.3, 8).astype(np.float32))
    actions = jnp.array([0, 1, 2, 3, 4, 5, 6, 0], jnp.int32)
    batched = jax.jit(
        jax.vmap(ctl.control, in_axes=(None, None, None, 0, 0, 0)), static_argnums=(1, 2)
    )
    single = jax.jit(ctl.control, static_argnums=(1, 2))
    ctrl_b, state_b = batched(CP, RP, ix, s, state, actions)
    assert ctrl_b.shape == (8, flat_model.nu)
    for i in range(8):
        one = jax.tree_util.tree_map(lambda a, i=i: a[i], (s, state))
        ctrl_i, state_i = single(CP, RP, ix, one[0], one[1], actions[i])
        np.testing.assert_allclose(np.asarray(ctrl_b[i]), np.asarray(ctrl_i), atol=1e-5)
        np.testing.assert_allclose(float(state_b.beta_ref[i]), float(state_i.beta_ref), atol=1e-6)
    assert len({tuple(np.round(np.asarray(c), 4)) for c in ctrl_b}) == 8  # states really differ


# ----------------------------------------------------------------------------- eq. (1)


@pytest.fixture(scope="module")
def hung_model() -> mujoco.MjModel:
    """The flat scene with the chassis welded 0.5 m up: the wheels hang free."""
    xml = scene_xml(FlatSpec())
    z = robot.start_height(RP)
    high = f"{z + 0.5:.6g}"
    xml, n = re.subn(r'(<body name="rear_chassis" pos="0 0 )[0-9.]+"', rf'\g<1>{high}"', xml)
    assert n == 1
    xml, n = re.subn(r'(<key name="home" qpos="0 0 )[0-9.]+', rf"\g<1>{high}", xml)
    assert n == 1
    xml = xml.replace("</mujoco>", '<equality><weld body1="rear_chassis"/></equality>\n</mujoco>')
    # Test rig only: 10x the hinges' bearing damping so the hanging legs settle in 3 s
    # (damping adds no static torque, so the equilibrium that eq. (1) reads is unchanged).
    xml, n = re.subn(f'damping="{RP.joint_damping}"', f'damping="{10 * RP.joint_damping}"', xml)
    assert n == 8
    return mujoco.MjModel.from_xml_string(xml)


CASES = [(leg, fx) for leg in (FL, FR, RL, RR) for fx in (-20.0, -10.0, 10.0)]


@pytest.mark.parametrize("gravity", [True, False], ids=["gravity", "no-gravity"])
def test_horizontal_forces_against_applied_force(hung_model, fns, ix, gravity):
    m, fz = hung_model, 20.0
    d = mujoco.MjData(m)
    g0 = m.opt.gravity.copy()
    m.opt.gravity[:] = g0 if gravity else 0.0
    try:
        for leg, fx in CASES:
            mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
            d.ctrl[:] = 0.0  # SEA motors still, wheel drives at 0, pivot held at 0
            d.xfrc_applied[ix.wheel_body[leg]] = [fx, 0.0, fz, 0.0, 0.0, 0.0]
            for _ in range(3000):
                mujoco.mj_step(m, d)
            assert np.abs(d.qvel).max() < 1e-3  # quasi-static
            est = np.asarray(fns["fx"](d.qpos, d.qvel, d.act))
            est_z = np.asarray(fns["fz"](d.qpos, d.qvel, d.act))
            # the applied force in the leg's chassis-half frame (the weld yields a little)
            half = "front_chassis" if leg < 2 else "rear_chassis"
            local = d.xmat[m.body(half).id].reshape(3, 3).T @ [fx, 0.0, fz]
            fx = float(local[0])
            if not gravity:  # the second row of the same statics: f_z, exact likewise
                assert abs(est_z[leg] - local[2]) < 1e-3 * fz + 1e-3, (leg, local, est_z)
            if gravity:
                # The legs' own weight (≈ 6 N each, vs 20 N applied) also loads the joints and
                # eq. (1) reads part of it as wheel force: measured ≈ 3 % of f_x, bound 5 %.
                tol, rest = 0.05 * abs(fx), 0.2
            else:
                # Without gravity the leg statics are those eq. (1) is derived from: exact up to
                # float32 and the last 1e-3 rad/s of motion.
                tol, rest = 1e-3 * abs(fx) + 1e-3, 1e-3
            assert abs(est[leg] - fx) < tol, (leg, fx, est)
            others = [i for i in range(4) if i != leg]
            assert np.abs(est[others]).max() < rest, est  # the unloaded legs read ≈ 0
    finally:
        m.opt.gravity[:] = g0


# ----------------------------------------------------------------------------- posture


def test_posture_recovers_from_a_push(bot):
    bot.reset()
    guard = Guard(bot)
    for _ in range(500):
        bot.step(ctl.ADVANCE)
        guard(bot)
    body = bot.m.body("rear_chassis").id
    peak, late = np.zeros(2), 0.0
    for k in range(2000):
        # a 30 N·m knock about world x and y for 50 ms (1.5 N·m·s of angular impulse)
        bot.d.xfrc_applied[body, 3:5] = 30.0 if k < 50 else 0.0
        bot.step(ctl.ADVANCE)
        guard(bot)
        rp = np.abs(tilt(bot))
        peak = np.maximum(peak, rp)
        if k >= 1800:
            late = max(late, rp.max())
    bot.d.xfrc_applied[:] = 0.0
    assert peak[0] > 0.1 and peak[1] > 0.05, peak  # the knock really tilted the chassis
    assert late < 0.01, late  # 2 s later the PD has levelled it (measured ≈ 0.005 rad)
    guard.check()


@pytest.fixture(scope="module")
def step_bot() -> SerialRobot:
    """A 0.15 m step (the wheel diameter) square across the track, 0.3 m ahead of the front axle."""
    return SerialRobot(load_scene("step", distance=0.3))


@pytest.fixture(scope="module")
def bump_bot() -> SerialRobot:
    """Flat ground with a 5 cm × 12 cm × 60 cm box on the front-left wheel's line."""
    box = (
        '<geom name="bump" type="box" pos="0.9 0.18 0.025" size="0.3 0.06 0.025" '
        f'contype="{robot.OBSTACLE_CONTYPE}" conaffinity="0"/>'
    )
    xml = scene_xml(FlatSpec()).replace("</worldbody>", box + "\n  </worldbody>")
    return SerialRobot(mujoco.MjModel.from_xml_string(xml))


def test_posture_level_with_one_wheel_on_a_5cm_block(bump_bot):
    b = bump_bot
    b.reset()
    guard = Guard(b)
    on_since, window_tilt, window_force, max_lag, eq2_err = None, 0.0, np.inf, 0.0, 0.0
    for k in range(2600):
        q = b.d.qpos.copy()
        b.step(ctl.ADVANCE)
        guard(b)
        lag = OUT * (q[list(b.ix.hip_q)] + q[list(b.ix.knee_q)])
        max_lag = max(max_lag, float(np.abs(lag).max()))
        want = numpy_wheel_speeds(q, b.ix, ctl.ADVANCE)
        eq2_err = max(eq2_err, float(np.abs(b.d.ctrl[list(b.ix.drive)] - want).max()))
        wheel = b.d.xpos[b.ix.wheel_body[FL]]
        if on_since is None and wheel[2] > 0.05 + RP.wheel_radius - 0.005 and wheel[0] > 0.6:
            on_since = k
        if on_since is not None and k > on_since + 300 and k % 10 == 0:
            roll, pitch = tilt(b)
            window_tilt = max(window_tilt, abs(roll), abs(pitch))
            window_force = min(window_force, float(b.wheel_normal_forces().min()))
    assert on_since is not None and on_since < 2000, on_since  # action 0 climbs 5 cm
    assert b.d.xpos[b.ix.wheel_body[FL], 2] > 0.12  # and the wheel is still up there
    assert b.d.xpos[b.ix.wheel_body[RL], 0] < 0.6 - RP.wheel_radius  # rear one not yet at it
    # A rigid chassis with one wheel 5 cm up would tilt ≈ 0.07 rad in roll: the legs take it.
    assert window_tilt < 0.02, window_tilt
    assert window_force > 1.0, window_force  # all four wheels stay loaded
    # Eq. (2) while the block deflects the lower segment: the commanded speeds are the NumPy
    # formula of the sensed θ_c (float32 → 1e-3 rad/s on ≈ 4 rad/s), and k_ω is exercised.
    assert max_lag > 0.1, max_lag
    assert eq2_err < 1e-3, eq2_err
    guard.check()


# ----------------------------------------------------------------------------- actions


def hold(bot: SerialRobot, driving, action: int, steps: int = 1000):
    """From the driving snapshot, hold ``action``: the last 100 ms' normal forces, the guard,
    β and height per step."""
    restore(bot, driving)
    guard = Guard(bot)
    forces, beta, height, tilts = [], [], [], []
    for k in range(steps):
        bot.step(action)
        guard(bot)
        beta.append(float(bot.d.qpos[bot.ix.pivot_q]))
        height.append(float(bot.d.qpos[2]))
        tilts.append(tilt(bot))
        if k >= steps - 100:
            forces.append(bot.wheel_normal_forces())
    guard.check()
    return np.mean(forces, axis=0), np.array(beta), np.array(height), np.array(tilts)


def test_driving_baseline_is_even(driving):
    base = driving[2]
    weight = RP.total_mass * robot.GRAVITY
    assert abs(base.sum() - weight) < 0.02 * weight  # contacts carry the weight (2 %: dynamics)
    assert np.ptp(base) < 1.0, base  # G⁺w spreads it evenly (N)


@pytest.mark.parametrize(
    "action, lowered, raised",
    [(ctl.RELIEVE_FR_RL, [FR, RL], [FL, RR]), (ctl.RELIEVE_FL_RR, [FL, RR], [FR, RL])],
)
def test_kernel_modulation_moves_load_between_diagonals(bot, driving, action, lowered, raised):
    base = driving[2]
    forces, _, height, tilts = hold(bot, driving, action)
    # The relieved pair keeps ≈ its own leg weight (4.4 N) plus the 0.02 N·m margin: ≥ 10 N less
    # than the even 24.5 N; the other diagonal takes it. The wrench, hence posture, is unchanged.
    assert np.all(forces[lowered] < base[lowered] - 10.0), forces
    assert np.all(forces[raised] > base[raised] + 10.0), forces
    assert np.all(forces[lowered] < LEG_WEIGHT + 2.0), forces
    assert np.abs(tilts[-100:]).max() < 0.01  # level: w = Gτ did not change
    assert np.ptp(height) < 0.01  # m


@pytest.mark.parametrize("action, freed", [(ctl.FREE_RL, RL), (ctl.FREE_RR, RR)])
def test_com_displacement_frees_a_rear_wheel(bot, driving, action, freed):
    forces, _, height, tilts = hold(bot, driving, action)
    # τ = 0 on the freed hip leaves the wheel with only its own leg's weight (4.4 N) plus the
    # SEA loop's lag and the moving chassis: measured ≈ 7 N, bound 2 N above the leg weight.
    assert forces[freed] < LEG_WEIGHT + 2.0, forces
    others = [i for i in range(4) if i != freed]
    assert np.all(forces[others] > 10.0), forces  # the other three carry the robot
    end_roll, end_pitch = tilts[-100:].mean(axis=0)
    assert end_pitch > 0.05  # bent forward (nose down) ...
    assert np.sign(end_roll) == (1.0 if freed == RL else -1.0)  # ... and away from the freed leg
    assert np.abs(tilts).max() < 0.25  # the robot stays up (rad)
    assert height.min() > 0.25 and height.max() < 0.32  # m, home height 0.285


@pytest.mark.parametrize(
    "pivot, action, freed", [(ctl.PIVOT_LEFT, ctl.FREE_RR, RR), (ctl.PIVOT_RIGHT, ctl.FREE_RL, RL)]
)
def test_com_displacement_with_the_pivot_turned_keeps_the_robot_up(
    bot, driving, pivot, action, freed
):
    # The pivot at its limit towards the freed side puts the CoM in front of the diagonal of the
    # two remaining corner wheels: a zeroed G column alone tipped this robot over (0.67 rad, the
    # opposite front wheel in the air). The least-load rule keeps it up while the bend moves the
    # CoM over the triangle, and the freed wheel still ends unloaded.
    restore(bot, driving)
    guard = Guard(bot)
    for _ in range(2400):  # 2.4 s at 0.25 rad/s: β at its ±0.5 rad stop
        bot.step(pivot)
        guard(bot)
    assert abs(abs(bot.d.qpos[bot.ix.pivot_q]) - RP.pivot_range) < 0.05
    forces = []
    for k in range(3000):
        bot.step(action)
        guard(bot)
        if k >= 2900:
            forces.append(bot.wheel_normal_forces())
    guard.check()  # tilt < 0.35 rad, torques within limits
    forces = np.mean(forces, axis=0)
    assert forces[freed] < LEG_WEIGHT + 2.0, forces
    assert np.all(np.delete(forces, freed) > 3.0), forces  # three wheels on the ground


def test_vertical_force_servo_inverts_the_leg_statics(fns):
    # τ_b from sea_torque_for_vertical_force, put into the SEA's motor angle, reads back as f_z.
    rng = np.random.default_rng(6)
    servo = jax.jit(lambda s, f: ctl.sea_torque_for_vertical_force(RP, s, f))
    for _ in range(20):
        s = random_sensors(rng)
        want = rng.uniform(0.0, 40.0, 4).astype(np.float32)
        tau_b = np.asarray(servo(s, want), np.float64)
        theta_m = RP.r_b / RP.r_m * (np.asarray(s.theta_b) + tau_b / RP.sea_stiffness)
        got = ctl.vertical_forces(RP, s._replace(theta_m=jnp.asarray(theta_m, jnp.float32)))
        np.testing.assert_allclose(np.asarray(got), want, atol=2e-3)


@pytest.mark.parametrize("action, climber", [(ctl.RELIEVE_FR_RL, FR), (ctl.RELIEVE_FL_RR, FL)])
def test_relieved_front_wheel_climbs_a_wheel_diameter_step(step_bot, action, climber):
    # Both front wheels meet a 0.15 m step square; relieving one diagonal lets that front wheel
    # climb the wall by friction (measured: on top within 3 s). Without the vertical force servo
    # the bent lower segment's spring pressed the relieved wheel down and it never rose.
    step_bot.reset()
    guard = Guard(step_bot)
    z = []
    for k in range(6000):
        step_bot.step(ctl.ADVANCE if k < 1800 else action)
        guard(step_bot)
        z.append(step_bot.d.xpos[step_bot.ix.wheel_body[climber], 2])
    guard.check()
    other = FL if climber == FR else FR
    assert max(z) > 0.15 + 0.5 * RP.wheel_radius, max(z)  # the centre well above the top
    assert step_bot.d.xpos[step_bot.ix.wheel_body[other], 2] < RP.wheel_radius + 0.01


def test_eq4_rewards_climbing_the_step_not_stalling_against_it(step_bot):
    # Front wheels against the step after 1.8 s, then 14 decisions of action 0 (stalled) or of
    # action 1 (FR climbs: on top within about 3 s). The wheel chattering against the wall has
    # 1 ms velocities of ~0.075 m/s rms; scored unfiltered, their max(0, v_z)² earned the
    # stalled robot 0.048 against 0.030 for the climb. Filtered (velocity_filter): 0.0002 and
    # 0.026, the ordering eq. (4) is meant to give.
    total = {}
    for action in (ctl.ADVANCE, ctl.RELIEVE_FR_RL):
        step_bot.reset()
        for _ in range(6):
            step_bot.decide(ctl.ADVANCE)
        total[action] = sum(step_bot.decide(action).reward for _ in range(14))
    climb, stall = total[ctl.RELIEVE_FR_RL], total[ctl.ADVANCE]
    assert climb > 0.015, total  # about (0.15 m / 3 s)² = 0.0025 m²/s² per climbing decision
    assert stall < 0.2 * climb, total


def test_c3_the_climbing_action_shows_its_effect_within_two_decisions(step_bot):
    # Criterion C3 of the calibration (docs/calibration.md): a 300 ms decision period presumes
    # that the right crossing action shows its effect within one or two decisions. From the
    # front wheels stalled against the step, relieving the FR+RL diagonal must raise FR and pay
    # eq. (4) within two decisions, where holding action 1 pays nothing, and have it 5 cm up
    # by the third.
    rewards, heights = {}, {}
    for action in (ctl.ADVANCE, ctl.RELIEVE_FR_RL):
        step_bot.reset()
        for _ in range(7):
            step_bot.decide(ctl.ADVANCE)
        z0 = step_bot.d.xpos[step_bot.ix.wheel_body[FR], 2]
        rewards[action], heights[action] = [], []
        for _ in range(3):
            rewards[action].append(step_bot.decide(action).reward)
            heights[action].append(step_bot.d.xpos[step_bot.ix.wheel_body[FR], 2] - z0)
    climb, stall = rewards[ctl.RELIEVE_FR_RL], rewards[ctl.ADVANCE]
    assert sum(climb[:2]) > 1e-3 and max(stall) < 1e-4, rewards
    assert heights[ctl.RELIEVE_FR_RL][1] > 0.005 and heights[ctl.RELIEVE_FR_RL][2] > 0.05, heights
    assert max(heights[ctl.ADVANCE]) < 0.005, heights


def test_low_pass_by_hand():
    # y ← y + dt/(τ + dt)(x − y): with dt = 1 ms, τ = 4 ms the blend is 0.2.
    y = E.low_pass(jnp.float32(1.0), jnp.float32(6.0), 0.001, 0.004)
    assert float(y) == pytest.approx(2.0)
    assert float(E.low_pass(jnp.float32(1.0), jnp.float32(6.0), 0.001, 0.0)) == 6.0


@pytest.mark.parametrize("success_is_terminal", [False, True])
def test_which_outcomes_end_the_returns(success_is_terminal):
    lp = dataclasses.replace(LearnerParams(), success_is_terminal=success_is_terminal)
    ends = {name: bool(E.ends_returns(lp, k)) for k, name in enumerate(E.OUTCOME_NAMES)}
    assert ends == {
        "running": False,
        "success": success_is_terminal,  # the track ends; by default the robot's returns don't
        "lateral": True,
        "tipped": True,
        "timeout": False,  # cut short, not finished
        "blowup": True,
    }
    traced = jax.jit(lambda o: E.ends_returns(lp, o))(jnp.arange(6))
    assert traced.tolist() == list(ends.values())


def test_end_value_is_the_failure_value_for_failures_only():
    lp = dataclasses.replace(LearnerParams(), failure_value=-0.3)
    values = jax.jit(lambda o: E.end_value(lp, o))(jnp.arange(6)).tolist()
    expected = {"lateral": -0.3, "tipped": -0.3, "blowup": -0.3}
    assert values == pytest.approx([expected.get(n, 0.0) for n in E.OUTCOME_NAMES])


@pytest.mark.parametrize("action, sign", [(ctl.PIVOT_LEFT, 1.0), (ctl.PIVOT_RIGHT, -1.0)])
def test_pivot_actions_ramp_beta(bot, driving, action, sign):
    _, beta, _, _ = hold(bot, driving, action)
    t = np.arange(beta.size) * RP.timestep
    slope = np.polyfit(t[200:], beta[200:], 1)[0]  # skip the servo's first 200 ms
    # The position servo tracks the ramp with a lag and some wheel scrub: 20 % on the rate.
    assert abs(slope - sign * CP.pivot_rate) < 0.2 * CP.pivot_rate, slope


@pytest.mark.parametrize("action", [ctl.ADVANCE, ctl.RELIEVE_FR_RL])
def test_wheel_speeds_follow_eq2(bot, driving, action):
    restore(bot, driving)
    guard = Guard(bot)
    drive, spin = list(bot.ix.drive), list(bot.ix.spin_v)
    err, cmd, meas = 0.0, [], []
    for k in range(1000):
        q = bot.d.qpos.copy()
        bot.step(action)
        guard(bot)
        want = numpy_wheel_speeds(q, bot.ix, action)
        err = max(err, float(np.abs(bot.d.ctrl[drive] - want).max()))
        if k >= 800:
            cmd.append(bot.d.ctrl[drive].copy())
            meas.append(bot.d.qvel[spin].copy())
    guard.check()
    assert err < 1e-3, err  # commanded = NumPy eq. (2) of the sensed state (float32)
    v = CP.speed * (1.0 if action == ctl.ADVANCE else CP.crossing_speed_factor)
    cmd, meas = np.mean(cmd, axis=0), np.mean(meas, axis=0)
    np.testing.assert_allclose(cmd, v / RP.wheel_radius, rtol=0.05)  # θ_c, β ≈ 0 on flat ground
    # The velocity servo (10 N·m·s/rad) holds the command against rolling losses: 3 %.
    np.testing.assert_allclose(meas, cmd, rtol=0.03)


# ----------------------------------------------------------------------------- experiments


@pytest.fixture(scope="module")
def track_bot() -> SerialRobot:
    return SerialRobot(load_scene("training", yaw=0))


A0_SECONDS = 15.0  # s: action 0 clears the block only at ≈ 20 s
RULE_SECONDS = 36.0  # s: the rule clears the block at ≈ 7.5 s and has all wheels up at ≈ 20 s


def test_rule_crosses_the_track_where_action_0_gets_stuck(track_bot):
    a0 = X.run_experiment("action 0 only", A0_SECONDS, 0.0, track_bot)
    rule = X.run_experiment("eq. (1) rule", RULE_SECONDS, 0.0, track_bot)
    t_rule = rule["milestones"]["rear wheels past block"]
    assert t_rule is not None and t_rule < A0_SECONDS, rule
    assert a0["milestones"]["rear wheels past block"] is None, a0
    assert (
        rule["milestones"]["front wheels past block"] < a0["milestones"]["front wheels past block"]
    )
    # The paper's success: all four wheels on the wheel-diameter step, which action 0 never
    # gives (criterion C1: it stalls at the step's foot, `python -m wheelleg_mjx.experiments`).
    assert rule["milestones"]["all wheels on step"] is not None, rule
    assert sum(rule["actions"][1:]) > 0  # the rule really used other actions
    # Bounded: neither run tilts the chassis anywhere near tipping (measured: action 0 0.07 rad,
    # the rule 0.24 rad of roll, the bent posture of actions 3/4 included).
    for r in (a0, rule):
        assert r["max_roll"] < TILT_BOUND and r["max_pitch"] < TILT_BOUND, r
        assert r["max_drive"] <= RP.wheel_torque + 1e-9
        assert r["max_sea"] <= RP.hip_torque + SEA_SLACK


def test_cli_rejects_bad_values(capsys):
    for argv in (["--seconds", "-1"], ["--seconds", "abc"], ["--yaw", "100"], ["--yaw", "nan"]):
        with pytest.raises(SystemExit) as e:
            X.main(argv)
        assert e.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "error" in err and "Traceback" not in err
