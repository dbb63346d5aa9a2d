"""The robot model and the scenes: published figures, MJX support, MJX vs C MuJoCo, batching."""

from __future__ import annotations

import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from wheelleg_mjx import paramdoc
from wheelleg_mjx._mjx import mjx
from wheelleg_mjx.model import LEG_NAMES, TrainingSpec, batch_step_yaw, load_scene
from wheelleg_mjx.params import RobotParams

P = RobotParams()
SCENES = {
    "flat": {},
    "training": {"yaw": 7.5},
    "cylinder": {"angle": 20},
    "beams": {},
    "step": {"height": 0.1, "yaw": 10},
}


def home_data(m: mujoco.MjModel) -> mujoco.MjData:
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    return d


@pytest.fixture(scope="module")
def jit_step():
    return jax.jit(mjx.step)


@pytest.mark.parametrize("name", list(SCENES))
def test_scene_steps_in_mjx(name, jit_step):
    """put_model succeeds (every colliding pair has an MJX collider) and a jitted step runs."""
    m = load_scene(name, **SCENES[name])
    d = home_data(m)
    mx = mjx.put_model(m)
    dx = jit_step(mx, mjx.put_data(m, d))
    assert np.all(np.isfinite(np.asarray(dx.qpos))), name
    wheel_bodies = [m.body(i).name for i in range(m.nbody) if "wheel" in m.body(i).name]
    assert len(wheel_bodies) == 4


def test_published_figures():
    m = load_scene("flat")
    d = home_data(m)
    assert sum(m.body_mass) == pytest.approx(P.total_mass, rel=0.05)
    xyz = {n: d.body(f"{n}_wheel").xpos for n in LEG_NAMES}
    assert xyz["fl"][0] - xyz["rl"][0] == pytest.approx(P.wheelbase, abs=1e-6)
    assert xyz["fr"][0] - xyz["rr"][0] == pytest.approx(P.wheelbase, abs=1e-6)
    assert xyz["fl"][1] - xyz["fr"][1] == pytest.approx(P.track, abs=1e-6)
    for n in LEG_NAMES:
        collision = m.geom(f"{n}_wheel_collision")
        visual = m.geom(f"{n}_wheel_visual")
        assert collision.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert collision.size[0] == pytest.approx(0.075)
        assert visual.type[0] == mujoco.mjtGeom.mjGEOM_CYLINDER
        assert 2 * visual.size[0] == pytest.approx(0.15)
        # the hip sits leg_height above the axle with the lower segment vertical
        hip = d.body(f"{n}_upper").xpos
        lower = d.body(f"{n}_lower").xpos
        assert lower[2] - xyz[n][2] == pytest.approx(P.leg_height, abs=1e-6)
        assert hip[2] == pytest.approx(lower[2], abs=1e-9)  # upper segment horizontal at rest
    assert m.opt.timestep == pytest.approx(0.001)
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert m.geom("floor").friction[0] == pytest.approx(0.5)


def test_sea_torque_is_the_papers_formula():
    """τ_b = 2 R_b² k_v (R_m/R_b θ_m − θ_b), read from the compiled actuator force."""
    m = load_scene("flat")
    d = home_data(m)
    rng = np.random.default_rng(0)
    for _ in range(5):
        theta_b = rng.uniform(-0.5, 0.5, 4)
        theta_m = rng.uniform(-2, 2, 4)
        for i, n in enumerate(LEG_NAMES):
            d.qpos[m.joint(f"{n}_hip").qposadr[0]] = theta_b[i]
        d.act[:4] = theta_m
        mujoco.mj_forward(m, d)
        expect = 2 * P.r_b**2 * P.k_v * (P.r_m / P.r_b * theta_m - theta_b)
        np.testing.assert_allclose(d.actuator_force[:4], expect, rtol=1e-9, atol=1e-9)


def test_kh_springs_hold_lower_segment_to_body_vertical():
    """τ_c = −2 R_c² k_h θ_c on the lower segment, nothing on the hip, θ_c = θ_b + θ_knee."""
    m = load_scene("flat")
    d = home_data(m)
    hip, knee = m.joint("fl_hip").dofadr[0], m.joint("fl_knee").dofadr[0]
    d.qpos[m.joint("fl_hip").qposadr[0]] = 0.3
    d.qpos[m.joint("fl_knee").qposadr[0]] = -0.1
    mujoco.mj_forward(m, d)
    theta_c = 0.2
    spring = -2 * P.r_c**2 * P.k_h * theta_c
    assert d.qfrc_spring[knee] == pytest.approx(spring, rel=1e-9)
    assert d.qfrc_spring[hip] == pytest.approx(spring, rel=1e-9)  # in (θ_b, θ_c) terms: none


def test_settles_on_four_wheels_with_motors_held():
    m = load_scene("flat")
    d = home_data(m)
    d.ctrl[:] = 0.0  # motors still, wheels held at zero speed, pivot at zero
    mujoco.mj_step(m, d, nstep=2000)
    assert np.all(np.isfinite(d.qpos))
    wheel_geoms = {m.geom(f"{n}_wheel_collision").id for n in LEG_NAMES}
    touching = {int(g) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2)} & wheel_geoms
    assert touching == wheel_geoms
    quat = d.qpos[3:7]
    tilt = 2 * math.asin(min(1.0, math.hypot(quat[1], quat[2])))
    assert tilt < 0.02
    assert np.abs(d.qvel).max() < 1e-2  # at rest
    assert d.qpos[2] == pytest.approx(P.wheel_radius + P.leg_height, abs=0.02)


def test_mjx_matches_c_mujoco_on_flat():
    """300 steps of a driven robot: MJX (float32) and C MuJoCo (float64) agree per field.

    The wheels are driven gently (1 rad/s, below the torque limit): a step command that
    saturates the drives makes the wheels slip, and slip is where the two solvers differ most.
    """
    m = load_scene("flat")
    d = home_data(m)
    d.ctrl[:] = np.array([0.5, -0.5, 0.3, -0.3, 1.0, 1.0, 1.0, 1.0, 0.1])
    mx = mjx.put_model(m)
    dx = mjx.put_data(m, d)

    def rollout(dx):
        return jax.lax.scan(lambda c, _: (mjx.step(mx, c), None), dx, None, length=300)[0]

    dx = jax.jit(rollout)(dx)
    mujoco.mj_step(m, d, nstep=300)
    # Measured: 0.35 mm / 0.4 mrad apart, 0.004 in qvel. Spin angles integrate rolling slip,
    # where the float32 contact solve differs most, so they get a relative tolerance.
    spin = [m.joint(f"{n}_spin").qposadr[0] for n in LEG_NAMES]
    rest = np.setdiff1d(np.arange(m.nq), spin)
    qpos = np.asarray(dx.qpos)
    np.testing.assert_allclose(qpos[rest], d.qpos[rest], atol=2e-3, err_msg="qpos (no spin)")
    np.testing.assert_allclose(qpos[spin], d.qpos[spin], rtol=2e-2, err_msg="qpos (spin)")
    np.testing.assert_allclose(np.asarray(dx.qvel), d.qvel, atol=2e-2, err_msg="qvel")
    np.testing.assert_allclose(np.asarray(dx.act), d.act, atol=1e-4, err_msg="act")


def test_training_yaw_is_batched_without_recompiling():
    """Different step yaws share one program, and each gives the step pose C MuJoCo builds."""
    m = load_scene("training", yaw=0.0)
    mx = mjx.put_model(m)
    dx0 = mjx.put_data(m, home_data(m))
    traces = []

    def kin(model, data):
        traces.append(1)
        out = mjx.kinematics(model, data)
        return out.geom_xmat, out.geom_xpos

    spec = TrainingSpec()
    _, in_axes = batch_step_yaw(mx, m, jnp.zeros(3), spec)
    fn = jax.jit(jax.vmap(kin, in_axes=(in_axes, None)))
    gid = m.geom("step").id
    for yaws in ([0.0, 15.0, 7.5], [3.0, 11.0, 14.0]):
        bm, _ = batch_step_yaw(mx, m, jnp.asarray(yaws), spec)
        xmat, xpos = fn(bm, dx0)
        for b, yaw in enumerate(yaws):
            dc = home_data(load_scene("training", yaw=yaw))
            np.testing.assert_allclose(np.asarray(xpos[b, gid]), dc.geom_xpos[gid], atol=1e-5)
            np.testing.assert_allclose(
                np.asarray(xmat[b, gid]).reshape(9), dc.geom_xmat[gid], atol=1e-5
            )
    assert len(traces) == 1, "a second batch of yaws recompiled"


@pytest.mark.parametrize(
    "name, options, match",
    [
        ("nowhere", {}, "unknown scene"),
        ("training", {"yaw": 120}, "yaw must be in"),
        ("training", {"yaw": -3}, "yaw must be in"),
        ("training", {"height": -0.1}, "height must be"),
        ("step", {"height": 2.0}, "height must be"),
        ("cylinder", {"angle": float("nan")}, "angle must be"),
        ("beams", {"radius": 1}, "takes no option radius"),
        ("training", {"step_distance": 1.2}, "step_distance"),
    ],
)
def test_bad_scene_values_raise(name, options, match):
    with pytest.raises(ValueError, match=match):
        load_scene(name, **options)


def test_mirror_swaps_sides():
    m = load_scene("training", yaw=10)
    mm = load_scene("training", yaw=10, mirror=True)
    d, dm = home_data(m), home_data(mm)
    for g in ("block", "step"):
        a, b = d.geom(g).xpos, dm.geom(g).xpos
        np.testing.assert_allclose([a[0], -a[1], a[2]], b, atol=1e-9)
    assert d.geom("block").xpos[1] < 0  # before the right wheels


def test_parameter_docs_are_generated_from_the_table():
    path = pathlib.Path(__file__).parents[1] / "docs" / "parameters.md"
    assert path.read_text() == paramdoc.parameter_table_markdown(), (
        f"docs/parameters.md is stale: {paramdoc.COMMAND}"
    )


def test_params_imports_nothing_of_the_package():
    """params.py is the leaf every module reads its numbers from: it imports no package module."""
    import ast

    source = pathlib.Path(paramdoc.__file__).with_name("params.py").read_text()
    imported = [
        node.module if isinstance(node, ast.ImportFrom) else alias.name
        for node in ast.walk(ast.parse(source))
        if isinstance(node, (ast.Import, ast.ImportFrom))
        for alias in node.names
    ]
    assert not [m for m in imported if m and m.startswith("wheelleg_mjx")], imported
