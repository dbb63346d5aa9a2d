"""MJCF of the compliant wheel-on-leg robot (paper section II, Fig. 1), built from RobotParams.

The mechanism, as modelled here:

* Two chassis halves joined by the steering pivot ``pivot`` (hinge about z, angle β). The rear
  half is the root body (free joint); the front half hangs off it at the pivot.
* Four legs, each in the vertical plane y = ±track/2. The upper segment (``*_upper``) turns on
  the hinge ``*_hip`` (θ_b) at the chassis and points outward (front legs forward, rear legs
  backward); the lower segment (``*_lower``) turns on ``*_knee`` at the end of the upper one and
  hangs down to the wheel (``*_wheel``, hinge ``*_spin``).
* The SEA of each hip is the actuator ``*_sea``: its activation is the motor-pulley angle θ_m
  (dyntype ``integrator``, so ctrl is the motor speed, limited to ``motor_speed``), and its force
  gain·θ_m + bias·θ_b is exactly τ_b = 2 R_b² k_v (R_m/R_b θ_m − θ_b) of the paper (after eq. 1):
  gain = 2 R_b R_m k_v, bias = −2 R_b² k_v. This keeps the motor angle a state of the physics
  (rate-limited like a real motor) while costing no extra bodies or constraints on the GPU.
* The antagonist springs k_h are the fixed tendon ``*_kh`` with length θ_b + θ_knee, which is the
  lower segment's angle θ_c to the chassis vertical, and stiffness 2 R_c² k_h: it produces
  τ_c = −2 R_c² k_h θ_c on θ_c and no torque on the hip, as the cable-and-pulley springs do.
  A tendon is cheaper and more exact than a third body with an equality constraint.
* Wheels are driven by velocity servos ``*_drive`` (torque-limited). Their collision shape is a
  sphere of the wheel radius, because MJX has no cylinder-box collider; a cylinder is kept for
  the picture (no collision, no mass).

Collision filtering (contype/conaffinity bits): the floor has contype 2, obstacles contype 4;
wheels have conaffinity 2|4 (floor and obstacles); lower legs have conaffinity 4 (obstacles
only) when ``RobotParams.leg_collisions`` is set, and none by default (see the parameter table
for why); nothing else on the robot collides. A scene with k obstacle geoms has 4 + 4k
candidate pairs by default, 4 + 8k with leg collisions.
"""

from __future__ import annotations

from wheelleg_mjx.params import RobotParams

LEG_NAMES: tuple[str, ...] = ("fl", "fr", "rl", "rr")
"""Legs in the paper's order: f_x1 front-left, f_x2 front-right, f_x3 rear-left, f_x4 rear-right."""

FLOOR_CONTYPE = 2
OBSTACLE_CONTYPE = 4
GRAVITY = 9.81


def leg_geometry(p: RobotParams, leg: int) -> tuple[float, float]:
    """(outward direction along x, y of the leg plane) of leg 0..3: +1 front, −1 rear."""
    front = leg < 2
    left = leg % 2 == 0
    return (1.0 if front else -1.0), (p.track / 2 if left else -p.track / 2)


def hip_x(p: RobotParams) -> float:
    """|x| of the hip axes from the pivot, so that the axles are a wheelbase apart at rest."""
    return p.wheelbase / 2 - p.upper_length


def start_height(p: RobotParams) -> float:
    """Height of the hip axes above flat ground with all four lower segments vertical."""
    return p.wheel_radius + p.leg_height


def carried_mass(p: RobotParams) -> float:
    """Mass each hip holds up at its lever's end, at rest on flat ground.

    Each wheel carries a quarter of the weight; the lower segment and wheel stand on the ground
    directly, and half the upper segment's weight rests on its own hinge.
    """
    return p.total_mass / 4 - p.lower_mass - p.wheel_mass - p.upper_mass / 2


def static_hip_torque(p: RobotParams) -> float:
    """Hip torque that holds the robot at rest on flat ground with θ_b = 0."""
    return GRAVITY * p.upper_length * carried_mass(p)


def home_motor_angle(p: RobotParams) -> float:
    """Motor-pulley angle θ_m that makes the SEA produce static_hip_torque at θ_b = 0."""
    return static_hip_torque(p) / (2 * p.r_b * p.r_m * p.k_v)


def _box_inertia(mass: float, sx: float, sy: float, sz: float) -> str:
    """Diagonal inertia of a solid box of full sizes sx, sy, sz."""
    return " ".join(f"{mass * (a * a + b * b) / 12:.6g}" for a, b in ((sy, sz), (sx, sz), (sx, sy)))


def _rod_inertia(mass: float, length: float, axis: str) -> str:
    """Diagonal inertia of a thin rod about its centre, along x or z."""
    i = mass * length * length / 12 + 1e-6
    return f"{i:.6g} {i:.6g} 1e-6" if axis == "z" else f"1e-6 {i:.6g} {i:.6g}"


def _leg_xml(p: RobotParams, leg: int) -> str:
    """One leg: upper segment, lower segment and wheel, nested bodies."""
    name = LEG_NAMES[leg]
    out, y = leg_geometry(p, leg)
    lb, lc, r = p.upper_length, p.leg_height, p.wheel_radius
    axis = f"0 {out:g} 0"  # positive θ_b moves the knee down, positive θ_c moves the wheel inward
    wheel_i = 0.5 * p.wheel_mass * r * r
    wheel_t = p.wheel_mass * (3 * r * r + p.wheel_width**2) / 12
    return f"""
      <body name="{name}_upper" pos="{out * hip_x(p):.6g} {y:.6g} 0">
        <joint name="{name}_hip" type="hinge" axis="{axis}" range="{-p.upper_range} {p.upper_range}"
               damping="{p.joint_damping}" armature="{p.joint_armature}"/>
        <inertial pos="{out * lb / 2:.6g} 0 0" mass="{p.upper_mass}"
                  diaginertia="{_rod_inertia(p.upper_mass, lb, "x")}"/>
        <geom name="{name}_upper_geom" type="capsule" fromto="0 0 0 {out * lb:.6g} 0 0" size="0.012"
              contype="0" conaffinity="0" rgba="0.35 0.35 0.4 1"/>
        <body name="{name}_lower" pos="{out * lb:.6g} 0 0">
          <joint name="{name}_knee" type="hinge" axis="{axis}"
                 range="{-p.lower_range} {p.lower_range}"
                 damping="{p.joint_damping}" armature="{p.joint_armature}"/>
          <inertial pos="0 0 {-lc / 2:.6g}" mass="{p.lower_mass}"
                    diaginertia="{_rod_inertia(p.lower_mass, lc, "z")}"/>
          <geom name="{name}_lower_geom" type="capsule" fromto="0 0 0 0 0 {-lc:.6g}" size="0.012"
                contype="0" conaffinity="{OBSTACLE_CONTYPE if p.leg_collisions else 0}"
                rgba="0.35 0.35 0.4 1"/>
          <body name="{name}_wheel" pos="0 0 {-lc:.6g}">
            <joint name="{name}_spin" type="hinge" axis="0 1 0" damping="0.001"
                   armature="{p.wheel_armature}"/>
            <inertial pos="0 0 0" mass="{p.wheel_mass}"
                      diaginertia="{wheel_t:.6g} {wheel_i:.6g} {wheel_t:.6g}"/>
            <geom name="{name}_wheel_collision" type="sphere" size="{r}" group="3"
                  contype="0" conaffinity="{FLOOR_CONTYPE | OBSTACLE_CONTYPE}"
                  rgba="0 0 0 0"/>
            <geom name="{name}_wheel_visual" type="cylinder" size="{r} {p.wheel_width / 2}"
                  quat="0.7071068 0.7071068 0 0" contype="0" conaffinity="0" mass="0"
                  rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>"""


def _hip_bracket_xml(p: RobotParams, out: float) -> str:
    """Visual cross-bar carrying the two hips of one chassis half."""
    x, y = out * hip_x(p), p.track / 2
    return (
        f'<geom type="capsule" fromto="{x:.6g} {-y:.6g} 0 {x:.6g} {y:.6g} 0" size="0.01" '
        'contype="0" conaffinity="0" mass="0" rgba="0.5 0.5 0.55 1"/>'
    )


def robot_body_xml(p: RobotParams) -> str:
    """The robot's body tree, to be placed in a scene's worldbody."""
    hl, w, t = p.chassis_half_length, p.chassis_width, p.chassis_thickness
    inertia = _box_inertia(p.chassis_half_mass, hl, w, t)
    legs_front = "".join(_leg_xml(p, i) for i in (0, 1))
    legs_rear = "".join(_leg_xml(p, i) for i in (2, 3))
    brackets = _hip_bracket_xml(p, 1.0)
    rear_brackets = _hip_bracket_xml(p, -1.0)
    return f"""
    <body name="rear_chassis" pos="0 0 {start_height(p):.6g}">
      <freejoint name="root"/>
      <inertial pos="{-hl / 2:.6g} 0 0" mass="{p.chassis_half_mass}" diaginertia="{inertia}"/>
      <geom name="rear_chassis_geom" type="box" size="{hl / 2:.6g} {w / 2:.6g} {t / 2:.6g}"
            pos="{-hl / 2:.6g} 0 0" contype="0" conaffinity="0" mass="0"
            rgba="0.2 0.45 0.7 1"/>
      {rear_brackets}
      <site name="imu" pos="0 0 0"/>
      {legs_rear}
      <body name="front_chassis" pos="0 0 0">
        <joint name="pivot" type="hinge" axis="0 0 1" range="{-p.pivot_range} {p.pivot_range}"
               damping="0.1" armature="0.01"/>
        <inertial pos="{hl / 2:.6g} 0 0" mass="{p.chassis_half_mass}" diaginertia="{inertia}"/>
        <geom name="front_chassis_geom" type="box" size="{hl / 2:.6g} {w / 2:.6g} {t / 2:.6g}"
              pos="{hl / 2:.6g} 0 0" contype="0" conaffinity="0" mass="0"
              rgba="0.25 0.55 0.8 1"/>
        {brackets}
        {legs_front}
      </body>
    </body>"""


def robot_tendon_actuator_xml(p: RobotParams) -> str:
    """Tendons (k_h springs) and actuators (SEAs, wheel drives, pivot servo)."""
    kc = p.lower_stiffness
    tendons = "".join(
        f"""
    <fixed name="{n}_kh" stiffness="{kc:.6g}" springlength="0 0">
      <joint joint="{n}_hip" coef="1"/>
      <joint joint="{n}_knee" coef="1"/>
    </fixed>"""
        for n in LEG_NAMES
    )
    gain = 2 * p.r_b * p.r_m * p.k_v
    seas = "".join(
        f"""
    <general name="{n}_sea" joint="{n}_hip" dyntype="integrator" gaintype="fixed"
             gainprm="{gain:.6g}" biastype="affine" biasprm="0 {-p.sea_stiffness:.6g} 0"
             ctrllimited="true" ctrlrange="{-p.motor_speed} {p.motor_speed}"
             actlimited="true" actrange="{-p.motor_range} {p.motor_range}"/>"""
        for n in LEG_NAMES
    )
    max_spin = 4 * p.motor_speed / p.wheel_radius  # generous: eq. (2) never asks this much
    drives = "".join(
        f"""
    <velocity name="{n}_drive" joint="{n}_spin" kv="{p.wheel_gain}" ctrllimited="true"
              ctrlrange="{-max_spin:.6g} {max_spin:.6g}" forcelimited="true"
              forcerange="{-p.wheel_torque} {p.wheel_torque}"/>"""
        for n in LEG_NAMES
    )
    pivot = f"""
    <position name="pivot_servo" joint="pivot" kp="{p.pivot_kp}" kv="{p.pivot_kv}"
              ctrllimited="true" ctrlrange="{-p.pivot_range} {p.pivot_range}"
              forcelimited="true" forcerange="{-p.pivot_torque} {p.pivot_torque}"/>"""
    return f"""
  <tendon>{tendons}
  </tendon>
  <actuator>{seas}{drives}{pivot}
  </actuator>"""


def home_keyframe_xml(p: RobotParams) -> str:
    """Keyframe ``home``: standing still at the start, SEA springs preloaded for the weight."""
    qpos = ["0", "0", f"{start_height(p):.6g}", "1", "0", "0", "0"]
    qpos += ["0"] * (1 + 4 * 3)  # pivot, then (hip, knee, spin) per leg
    act = " ".join([f"{home_motor_angle(p):.6g}"] * 4)
    return f"""
  <keyframe>
    <key name="home" qpos="{" ".join(qpos)}" act="{act}"/>
  </keyframe>"""
