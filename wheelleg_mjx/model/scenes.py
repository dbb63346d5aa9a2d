"""The obstacle scenes of the paper (Fig. 3, Fig. 5), built in code from small validated specs.

World frame: the robot starts at the origin facing +x, its front axle at x = wheelbase / 2; y is
to the robot's left. Distances in the specs are measured along x from the front axle at the
start to the obstacle's near face on the track's centreline (or on the wheels' line, for the
thin block). Angles are in degrees, as the paper quotes them. ``mirror`` swaps left and right.

The training step's yaw is the only obstacle parameter that varies from trial to trial. In C
MuJoCo it is baked into the model; for MJX, :func:`step_pose` computes the step's pose from a
(traced) yaw with the same code, and :func:`batch_step_yaw` writes a batch of poses into
``geom_pos`` / ``geom_quat`` so that robots with different yaws share one compiled program.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import mujoco
import numpy as np

from wheelleg_mjx.model import robot
from wheelleg_mjx.params import RobotParams, param

MAX_HEIGHT = 0.3  # m, twice the wheel diameter: taller is absurd for this robot
MAX_DISTANCE = 20.0  # m
STEP_GEOM = "step"
FLOOR_GEOM = "floor"
OBSTACLE_RGBA = "0.75 0.55 0.35 1"


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def _check_height(name: str, h: float) -> None:
    _check(
        isinstance(h, (int, float)) and math.isfinite(h) and 0 < h <= MAX_HEIGHT,
        f"{name} must be a height in (0, {MAX_HEIGHT}] m, got {h!r}",
    )


def _check_length(name: str, x: float, lo: float = 0.0, hi: float = MAX_DISTANCE) -> None:
    _check(
        isinstance(x, (int, float)) and math.isfinite(x) and lo < x <= hi,
        f"{name} must be in ({lo}, {hi}] m, got {x!r}",
    )


def _check_yaw(name: str, yaw: float) -> None:
    _check(
        isinstance(yaw, (int, float)) and math.isfinite(yaw) and 0 <= yaw <= 90,
        f"{name} must be in [0, 90] degrees (use mirror=True for the other side), got {yaw!r}",
    )


@dataclasses.dataclass(frozen=True)
class FlatSpec:
    """Flat ground only."""

    mirror: bool = param(False, "-", "-", "left/right swap (no effect on flat ground)")


@dataclasses.dataclass(frozen=True)
class TrainingSpec:
    """Training track of paper Fig. 3: thin block before the right wheels, then a yawed step."""

    yaw: float = param(0.0, "deg", "paper", "step rotation about the vertical, drawn in [0, 15]")
    height: float = param(0.15, "m", "paper", "block and step height: the wheel diameter")
    block_distance: float = param(
        1.0,
        "m",
        "paper (Fig. 3 reads 1 m)",
        "front axle at start to the block's near face",
    )
    block_thickness: float = param(
        0.05,
        "m",
        "assumed, thin enough that the front wheel lands before the rear one arrives",
        "block size along x",
    )
    block_width: float = param(
        0.30,
        "m",
        "assumed, covers the right wheels' path and stays 0.21 m clear of the left",
        "block size along y, centred on the right wheels' line",
    )
    step_distance: float = param(
        3.0,
        "m",
        "paper (Fig. 3 reads 3 m), read as from the start",
        "front axle to the step",
    )
    step_depth: float = param(1.5, "m", "assumed, room for all four wheels", "step size along x")
    step_width: float = param(4.0, "m", "assumed, wider than any excursion", "step size along y")
    mirror: bool = param(False, "-", "-", "block before the left wheels, step yawed the other way")

    def __post_init__(self):
        _check_yaw("yaw", self.yaw)
        _check_height("height", self.height)
        _check_length("block_distance", self.block_distance)
        _check_length("block_thickness", self.block_thickness, hi=0.3)
        _check_length("block_width", self.block_width, hi=0.5)
        _check_length("step_depth", self.step_depth)
        _check_length("step_width", self.step_width)
        _check(
            self.step_distance > self.block_distance + self.block_thickness + 1.0,
            f"step_distance must leave at least 1 m after the block, got {self.step_distance!r}",
        )


@dataclasses.dataclass(frozen=True)
class CylinderSpec:
    """A cylinder lying crosswise on the ground, like a fallen trunk (paper Fig. 5a)."""

    angle: float = param(10.0, "deg", "paper (10, 20, 30)", "approach angle, 0 = frontal")
    height: float = param(0.15, "m", "paper", "cylinder diameter: the wheel diameter")
    distance: float = param(1.0, "m", "assumed", "front axle to the cylinder on the centreline")
    length: float = param(4.0, "m", "assumed, its ends stay far from the robot", "cylinder length")
    mirror: bool = param(False, "-", "-", "approach angle to the other side")

    def __post_init__(self):
        _check(
            isinstance(self.angle, (int, float)) and math.isfinite(self.angle),
            f"angle must be a finite number of degrees, got {self.angle!r}",
        )
        _check(abs(self.angle) < 80, f"angle must be within ±80 degrees, got {self.angle!r}")
        _check_height("height", self.height)
        _check_length("distance", self.distance)
        _check_length("length", self.length)


@dataclasses.dataclass(frozen=True)
class BeamsSpec:
    """A fixed heap of three beams of square cross-section (paper Fig. 5b)."""

    height: float = param(0.075, "m", "paper", "beam cross-section side: the wheel radius")
    distance: float = param(1.0, "m", "assumed", "front axle to the first beam")
    length: float = param(1.2, "m", "assumed", "beam length")
    mirror: bool = param(False, "-", "-", "heap mirrored left/right")

    def __post_init__(self):
        _check_height("height", self.height)
        _check_length("distance", self.distance)
        _check_length("length", self.length, hi=5.0)


@dataclasses.dataclass(frozen=True)
class StepSpec:
    """A single step of given height and yaw."""

    height: float = param(0.15, "m", "paper", "step height")
    yaw: float = param(0.0, "deg", "-", "step rotation about the vertical")
    distance: float = param(1.0, "m", "assumed", "front axle to the step on the centreline")
    depth: float = param(1.5, "m", "assumed", "step size along x")
    width: float = param(4.0, "m", "assumed", "step size along y")
    mirror: bool = param(False, "-", "-", "yaw to the other side")

    def __post_init__(self):
        _check_yaw("yaw", self.yaw)
        _check_height("height", self.height)
        _check_length("distance", self.distance)
        _check_length("depth", self.depth)
        _check_length("width", self.width)


SPECS: dict[str, type] = {
    "flat": FlatSpec,
    "training": TrainingSpec,
    "cylinder": CylinderSpec,
    "beams": BeamsSpec,
    "step": StepSpec,
}
# The specs' fields are documented in docs/parameters.md (wheelleg_mjx.paramdoc writes it).
SPEC_CLASSES: tuple[type, ...] = tuple(SPECS.values())


def _quat_z(yaw_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))


def _box(name: str, pos, size, quat=(1.0, 0.0, 0.0, 0.0)) -> str:
    f = lambda v: " ".join(f"{x:.6g}" for x in v)  # noqa: E731
    return (
        f'<geom name="{name}" type="box" pos="{f(pos)}" size="{f(size)}" quat="{f(quat)}" '
        f'contype="{robot.OBSTACLE_CONTYPE}" conaffinity="0" rgba="{OBSTACLE_RGBA}"/>'
    )


def obstacle_x(distance: float, p: RobotParams) -> float:
    """x (m) of a point ``distance`` ahead of the front axle of the robot at its home pose.

    The one place that places a scene's obstacle along the track: every spec's ``distance``
    (block, step, cylinder, beams) is measured from there.
    """
    return p.wheelbase / 2 + distance


def training_block_far_x(spec: TrainingSpec, p: RobotParams) -> float:
    """x (m) of the training block's far face."""
    return obstacle_x(spec.block_distance, p) + spec.block_thickness


def step_pose(
    yaw_deg: Any, height: float, distance: float, depth: float, p: RobotParams, xp=np
) -> tuple[Any, Any]:
    """Centre ``[3]`` and quaternion ``[4]`` of a step box yawed by ``yaw_deg`` (may be traced).

    The step turns about the point where its near face crosses the track's centreline.
    ``xp`` is ``numpy`` for the C model and ``jax.numpy`` for a batch of MJX models.
    """
    yaw = xp.asarray(yaw_deg) * (math.pi / 180.0)
    x0 = obstacle_x(distance, p)
    pos = xp.stack([x0 + xp.cos(yaw) * depth / 2, xp.sin(yaw) * depth / 2, height / 2 + 0 * yaw])
    zero = 0 * yaw
    quat = xp.stack([xp.cos(yaw / 2), zero, zero, xp.sin(yaw / 2)])
    return pos, quat


def training_step_pose(spec: TrainingSpec, yaw_deg: Any, p: RobotParams, xp=np) -> tuple[Any, Any]:
    """Pose of the training track's step for a trial yaw (degrees, may be traced), mirror applied.

    The one place that turns a trial's yaw into the step's pose: the C models, the batched MJX
    models, the MJX environment and the serial trainer all call it.
    """
    yaw = -yaw_deg if spec.mirror else yaw_deg
    return step_pose(yaw, spec.height, spec.step_distance, spec.step_depth, p, xp=xp)


def pose_c_training_step(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    gid: int,
    spec: TrainingSpec,
    yaw_deg: float,
    p: RobotParams,
) -> None:
    """Turn the training step (geom ``gid``) of the C model ``m`` to ``yaw_deg``, in place.

    The one place that moves the step of a compiled C model (the serial trainer draws a yaw per
    trial). The step is fixed to the world body, and MuJoCo computes the pose of such a static
    geom, and the world body's bounding volumes, with the model's constants (``mj_setConst``),
    not at every ``mj_forward``: writing ``geom_pos`` and ``geom_quat`` alone leaves the
    physics with the step of the compiled yaw. ``d`` is then reset by the caller, as after any
    change of the model.
    """
    m.geom_pos[gid], m.geom_quat[gid] = training_step_pose(spec, yaw_deg, p)
    mujoco.mj_setConst(m, d)


def step_face_distance(
    wheel_pos: Any, signed_yaw_deg: Any, distance: float, p: RobotParams, xp=np
) -> Any:
    """``[4]`` signed distance (m) of each wheel centre beyond a step's near face, in plan view.

    The step is turned by ``signed_yaw_deg`` (the mirror's sign applied) about the point where
    its near face crosses the centreline, ``distance`` ahead of the front axle's start.
    wheel_pos ``[4, 3]`` (m); negative before the face.
    """
    yaw = xp.asarray(signed_yaw_deg) * (math.pi / 180.0)
    x0 = obstacle_x(distance, p)
    return (wheel_pos[:, 0] - x0) * xp.cos(yaw) + wheel_pos[:, 1] * xp.sin(yaw)


def wheels_on_step(
    wheel_pos: Any, signed_yaw_deg: Any, height: float, distance: float, p: RobotParams, xp=np
) -> Any:
    """``[4]`` bool: each wheel centre is past the step's near face and above its top.

    The one definition of a wheel "on the step" (paper IV-C: the trial ends when the four
    wheels are on it): the centre lies beyond the near face (:func:`step_face_distance`) and
    more than half a wheel radius above the top. wheel_pos ``[4, 3]`` (m).
    """
    past = step_face_distance(wheel_pos, signed_yaw_deg, distance, p, xp=xp) > 0.0
    return past & (wheel_pos[:, 2] > height + 0.5 * p.wheel_radius)


def training_wheels_on_step(
    spec: TrainingSpec, yaw_deg: Any, wheel_pos: Any, p: RobotParams, xp=np
) -> Any:
    """:func:`wheels_on_step` for the training track's step at a trial yaw (mirror applied)."""
    yaw = -yaw_deg if spec.mirror else yaw_deg
    return wheels_on_step(wheel_pos, yaw, spec.height, spec.step_distance, p, xp=xp)


def _step_xml(spec_yaw: float, mirror: bool, height, distance, depth, width, p) -> str:
    yaw = -spec_yaw if mirror else spec_yaw
    pos, quat = step_pose(yaw, height, distance, depth, p)
    return _box(STEP_GEOM, pos, (depth / 2, width / 2, height / 2), quat)


def _obstacles_xml(spec: Any, p: RobotParams) -> str:
    """The obstacle geoms of a scene, in the world body."""
    side = -1.0 if spec.mirror else 1.0
    if isinstance(spec, FlatSpec):
        return ""
    if isinstance(spec, TrainingSpec):
        h = spec.height
        block = _box(
            "block",
            (
                obstacle_x(spec.block_distance, p) + spec.block_thickness / 2,
                -side * p.track / 2,
                h / 2,
            ),
            (spec.block_thickness / 2, spec.block_width / 2, h / 2),
        )
        step = _step_xml(
            spec.yaw, spec.mirror, h, spec.step_distance, spec.step_depth, spec.step_width, p
        )
        return block + step
    if isinstance(spec, StepSpec):
        return _step_xml(
            spec.yaw, spec.mirror, spec.height, spec.distance, spec.depth, spec.width, p
        )
    if isinstance(spec, CylinderSpec):
        r = spec.height / 2
        a = math.radians(side * spec.angle)
        # Modelled as a long capsule: MJX collides spheres and capsules with capsules, and the
        # rounded ends lie far outside the robot's path.
        dx, dy = -math.sin(a) * spec.length / 2, math.cos(a) * spec.length / 2
        x0 = obstacle_x(spec.distance, p) + r
        return (
            f'<geom name="cylinder" type="capsule" size="{r:.6g}" '
            f'fromto="{x0 - dx:.6g} {-dy:.6g} {r:.6g} {x0 + dx:.6g} {dy:.6g} {r:.6g}" '
            f'contype="{robot.OBSTACLE_CONTYPE}" conaffinity="0" rgba="{OBSTACLE_RGBA}"/>'
        )
    if isinstance(spec, BeamsSpec):
        s, half = spec.height, spec.length / 2
        x0 = obstacle_x(spec.distance, p) + s / 2
        beams = (  # (x, y, z, yaw in degrees) of each beam centre: two on the ground, one on top
            (x0, 0.0, s / 2, 10.0),
            (x0 + 1.6 * s, 0.1, s / 2, -15.0),
            (x0 + 0.8 * s, -0.05, 1.5 * s, 25.0),
        )
        return "".join(
            _box(
                f"beam{i}",
                (x, side * y, z),
                (s / 2, half, s / 2),
                _quat_z(math.radians(side * yaw)),
            )
            for i, (x, y, z, yaw) in enumerate(beams)
        )
    raise TypeError(f"not a scene spec: {spec!r}")


def scene_xml(spec: Any, p: RobotParams | None = None) -> str:
    """The complete MJCF of ``spec``'s scene with the robot in its home pose."""
    p = p or RobotParams()
    return f"""<mujoco model="wheelleg_{type(spec).__name__.removesuffix("Spec").lower()}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep}" integrator="{p.integrator}" cone="{p.cone}"
          impratio="{p.impratio:g}"
          iterations="{p.solver_iterations}" ls_iterations="{p.ls_iterations}"
          tolerance="{p.solver_tolerance:g}"/>
  <default>
    <geom friction="{p.friction}" solref="{p.contact_timeconst:g} {p.contact_dampratio:g}"/>
  </default>
  <visual>
    <global offwidth="960" offheight="540"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.82" rgb2="0.7 0.7 0.7"
             width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" texuniform="true"/>
  </asset>
  <worldbody>
    <light pos="0 -2 4" dir="0 0.4 -1" directional="true"/>
    <geom name="{FLOOR_GEOM}" type="plane" size="0 0 0.05" material="grid"
          contype="{robot.FLOOR_CONTYPE}" conaffinity="0"/>
    {_obstacles_xml(spec, p)}
    {robot.robot_body_xml(p)}
  </worldbody>
  {robot.robot_tendon_actuator_xml(p)}
  {robot.home_keyframe_xml(p)}
</mujoco>
"""


def obstacle_geoms(m: mujoco.MjModel) -> tuple[int, ...]:
    """Ids of the obstacle geoms of a compiled scene: the world body's geoms but the floor."""
    return tuple(
        i for i in range(m.ngeom) if m.geom_bodyid[i] == 0 and m.geom(i).name != FLOOR_GEOM
    )


def make_spec(name: str, **options: Any) -> Any:
    """The validated spec of scene ``name`` with ``options`` (fields of its spec class)."""
    if name not in SPECS:
        raise ValueError(f"unknown scene {name!r}; choose one of {', '.join(SPECS)}")
    cls = SPECS[name]
    allowed = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(
            f"scene {name!r} takes no option {', '.join(unknown)}; allowed: {', '.join(allowed)}"
        )
    return cls(**options)


def load_scene(
    name: str, robot_params: RobotParams | None = None, **options: Any
) -> mujoco.MjModel:
    """Compile scene ``name`` ('flat', 'training', 'cylinder', 'beams', 'step') with C MuJoCo.

    ``options`` are the fields of the scene's spec, e.g. ``load_scene("training", yaw=7.5)``,
    ``load_scene("cylinder", angle=20, mirror=True)``. Bad values raise ValueError.
    """
    spec = make_spec(name, **options)
    return mujoco.MjModel.from_xml_string(scene_xml(spec, robot_params))


def pose_training_step(mx: Any, gid: int, spec: TrainingSpec, yaw_deg: Any, p: RobotParams) -> Any:
    """The MJX model ``mx`` with its training step (geom ``gid``) turned to ``yaw_deg`` (traced).

    The one place that writes a trial's step pose into an MJX model: the environment's
    :func:`wheelleg_mjx.env.step_model` and :func:`batch_step_yaw` call it.
    """
    import jax.numpy as jnp

    pos, quat = training_step_pose(spec, yaw_deg, p, xp=jnp)
    return mx.replace(
        geom_pos=mx.geom_pos.at[gid].set(pos), geom_quat=mx.geom_quat.at[gid].set(quat)
    )


def batch_step_yaw(
    mx: Any, m: mujoco.MjModel, yaws_deg: Any, spec: TrainingSpec, p: RobotParams | None = None
) -> tuple[Any, Any]:
    """A batch of MJX training models, one step yaw ``[B]`` (degrees) each, sharing one program.

    Returns ``(batched_model, in_axes)`` for ``jax.vmap(..., in_axes=(in_axes, ...))``: only
    ``geom_pos`` and ``geom_quat`` carry a batch axis.
    """
    import jax
    import jax.numpy as jnp

    p = p or RobotParams()
    gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, STEP_GEOM)
    if gid < 0:
        raise ValueError("the model has no step geom; build it with load_scene('training')")
    yaws = jnp.asarray(yaws_deg, dtype=jnp.float32)
    posed = jax.vmap(lambda y: pose_training_step(mx, gid, spec, y, p))(yaws)
    batched = mx.replace(geom_pos=posed.geom_pos, geom_quat=posed.geom_quat)
    in_axes = jax.tree_util.tree_map(lambda _: None, mx).replace(geom_pos=0, geom_quat=0)
    return batched, in_axes


# ----------------------------------------------------------------------------- crossing an obstacle


@functools.lru_cache(maxsize=32)
def _heap_x_range(spec: BeamsSpec, p: RobotParams) -> tuple[float, float]:
    """x (m) of the beam heap's nearest and furthest corners, read from the compiled scene's
    beam geoms."""
    m = mujoco.MjModel.from_xml_string(scene_xml(spec, p))
    near, far = math.inf, -math.inf
    for i in range(m.ngeom):
        if not m.geom(i).name.startswith("beam"):
            continue
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.geom_quat[i])
        corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        world = m.geom_pos[i] + (corners * m.geom_size[i]) @ rot.reshape(3, 3).T
        near, far = min(near, float(world[:, 0].min())), max(far, float(world[:, 0].max()))
    return near, far


def wheels_past_obstacle(spec: Any, wheel_pos: Any, p: RobotParams, xp=np) -> Any:
    """``[4]`` bool: each wheel centre is beyond the scene's obstacle. wheel_pos ``[4, 3]`` (m).

    The one definition, per scene kind, of "beyond the obstacle" that a crossing needs for
    every wheel (paper IV-C and V):

    - ``training``, ``step``: on the step (:func:`wheels_on_step`, the trainer's own rule);
    - ``cylinder``: in plan view, further beyond the trunk's axis than its radius plus a wheel
      radius, so the wheel no longer touches it;
    - ``beams``: further along x than the heap's furthest corner plus a wheel radius.

    A crossing also has to happen within the trial's time limit, without leaving the 0.5 m
    corridor or tipping over: :func:`wheelleg_mjx.env.trial_outcome` applies those rules.
    ``flat`` has no obstacle (ValueError).
    """
    if isinstance(spec, FlatSpec):
        raise ValueError("flat ground has no obstacle to cross")
    return _past_and_ahead(spec, wheel_pos, p, xp, getattr(spec, "yaw", None))[0]


# ----------------------------------------------------------------------------- how far a trial got

AT_OBSTACLE = 0.02  # m: a wheel centre this much further from a face than a wheel radius is at it

# The crossing milestones of each scene kind, in the order a crossing reaches them. Index 0
# ("start") always holds; the last is the crossing itself (every wheel beyond the obstacle).
_CROSSING = ("a front wheel {}", "both front wheels {}", "a rear wheel {}", "all four wheels {}")
MILESTONES: dict[type, tuple[str, ...]] = {
    FlatSpec: ("start",),
    TrainingSpec: (
        "start",
        "front wheels over the block",
        "rear wheels over the block",
        *(m.format("on the step") for m in _CROSSING),
    ),
    StepSpec: ("start", *(m.format("on the step") for m in _CROSSING)),
    CylinderSpec: ("start", *(m.format("over the cylinder") for m in _CROSSING)),
    BeamsSpec: ("start", *(m.format("over the heap") for m in _CROSSING)),
}
# Where a wheel can be, nearest the start first (:func:`wheel_zones`).
ZONES: dict[type, tuple[str, ...]] = {
    FlatSpec: ("on flat ground",),
    TrainingSpec: (
        "before the block",
        "at the block",
        "past the block",
        "at the step",
        "on the step",
    ),
    StepSpec: ("before the step", "at the step", "on the step"),
    CylinderSpec: ("before the cylinder", "at the cylinder", "over the cylinder"),
    BeamsSpec: ("before the heap", "at the heap", "over the heap"),
}


def _kind(spec: Any, table: dict[type, tuple[str, ...]]) -> tuple[str, ...]:
    if type(spec) not in table:
        raise TypeError(f"not a scene spec: {spec!r}")
    return table[type(spec)]


def milestone_names(spec: Any) -> tuple[str, ...]:
    """The crossing milestones of ``spec``'s scene kind, ``"start"`` first, the crossing last."""
    return _kind(spec, MILESTONES)


def zone_names(spec: Any) -> tuple[str, ...]:
    """The places a wheel can be on ``spec``'s scene, nearest the start first."""
    return _kind(spec, ZONES)


def _past_and_ahead(spec: Any, wheel_pos: Any, p: RobotParams, xp, yaw: Any) -> tuple[Any, Any]:
    """``[4]`` bool each: beyond the obstacle (:func:`wheels_past_obstacle`), and at it or
    beyond (within :data:`AT_OBSTACLE` of touching its near side)."""
    reach = p.wheel_radius + AT_OBSTACLE
    if isinstance(spec, (TrainingSpec, StepSpec)):
        if isinstance(spec, TrainingSpec):
            signed = -yaw if spec.mirror else yaw
            distance = spec.step_distance
        else:
            signed, distance = (-spec.yaw if spec.mirror else spec.yaw), spec.distance
        past = wheels_on_step(wheel_pos, signed, spec.height, distance, p, xp=xp)
        face = step_face_distance(wheel_pos, signed, distance, p, xp=xp)
        return past, past | (face > -reach)
    if isinstance(spec, CylinderSpec):
        r = spec.height / 2
        a = math.radians(-spec.angle if spec.mirror else spec.angle)
        x0 = obstacle_x(spec.distance, p) + r
        beyond = (wheel_pos[:, 0] - x0) * math.cos(a) + wheel_pos[:, 1] * math.sin(a)
        return beyond > r + p.wheel_radius, beyond > -(r + reach)
    if isinstance(spec, BeamsSpec):
        x, (near, far) = wheel_pos[:, 0], _heap_x_range(spec, p)
        return x > far + p.wheel_radius, x > near - reach
    raise TypeError(f"not a scene spec with an obstacle: {spec!r}")


def milestones_held(spec: Any, wheel_pos: Any, p: RobotParams, xp=np, yaw: Any = None) -> Any:
    """``[K]`` bool: which of :func:`milestone_names` hold for the wheel centres ``[4, 3]`` (m).

    Legs in :data:`wheelleg_mjx.model.LEG_NAMES` order (front left, front right, rear left,
    rear right). A wheel is over the training block once its centre is a wheel radius beyond
    the block's far face (whichever side it is on), on a step or over another obstacle as
    :func:`wheels_past_obstacle` says; the last milestone is that rule for all four wheels.
    ``yaw`` (degrees, may be traced) replaces a training track's ``spec.yaw``, for batches
    of trials with one step yaw each. Pure: ``xp`` is numpy or jax.numpy.
    """
    true = xp.asarray(True)
    if isinstance(spec, FlatSpec):
        return xp.stack([true])
    yaw = spec.yaw if yaw is None and isinstance(spec, TrainingSpec) else yaw
    past, _ = _past_and_ahead(spec, wheel_pos, p, xp, yaw)
    front, rear = past[:2], past[2:]
    held = [true, xp.any(front), xp.all(front), xp.any(rear), xp.all(past)]
    if isinstance(spec, TrainingSpec):
        clear = wheel_pos[:, 0] > training_block_far_x(spec, p) + p.wheel_radius
        held[1:1] = [xp.all(clear[:2]), xp.all(clear[2:])]
    return xp.stack(held)


def stage_index(spec: Any, wheel_pos: Any, p: RobotParams, xp=np, yaw: Any = None) -> Any:
    """``[]`` int: the furthest of :func:`milestone_names` that holds now (0: none but the start).

    A trial's *stage* is the largest value this takes over its decisions.
    Arguments as :func:`milestones_held`.
    """
    held = milestones_held(spec, wheel_pos, p, xp=xp, yaw=yaw)
    return xp.max(xp.where(held, xp.arange(held.shape[0]), 0))


def wheel_zones(spec: Any, wheel_pos: Any, p: RobotParams, xp=np, yaw: Any = None) -> Any:
    """``[4]`` int: where each wheel centre is, an index into :func:`zone_names`.

    *At* an obstacle is within :data:`AT_OBSTACLE` of touching its near side (a wheel stalled
    against a step's face, say) without being beyond it; on the training track, at the block
    is between a wheel radius before its near face and a wheel radius past its far face, in x,
    on either side. Arguments as :func:`milestones_held`.
    """
    zero = xp.zeros(wheel_pos.shape[0], dtype=xp.int32)
    if isinstance(spec, FlatSpec):
        return zero
    yaw = spec.yaw if yaw is None and isinstance(spec, TrainingSpec) else yaw
    past, ahead = _past_and_ahead(spec, wheel_pos, p, xp, yaw)
    if isinstance(spec, TrainingSpec):
        x, r = wheel_pos[:, 0], p.wheel_radius
        zone = xp.where(x > obstacle_x(spec.block_distance, p) - r - AT_OBSTACLE, 1, zero)
        zone = xp.where(x > training_block_far_x(spec, p) + r, 2, zone)
        return xp.where(past, 4, xp.where(ahead, 3, zone))
    return xp.where(past, 2, xp.where(ahead, 1, zero))


def stage_record(spec: Any, index: int) -> dict[str, Any]:
    """A trial's stage as JSON: ``index`` into :func:`milestone_names`, its ``name``, and
    ``of``, the index of the last milestone (the crossing)."""
    names = milestone_names(spec)
    return {"index": int(index), "name": names[int(index)], "of": len(names) - 1}
