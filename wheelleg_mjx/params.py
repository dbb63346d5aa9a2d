"""The parameter table: every number of the robot, its control and its learner, in one place.

Each field carries its unit and its source: ``paper`` for a figure that Bouton, Grand & Ben Amar
(ICRA 2017) publish, ``assumed, because ...`` for a value chosen here. The MJCF builder, the
controller and the learner read their numbers from these dataclasses (or from the compiled
model), never from a second copy. ``docs/parameters.md`` is the table of them
(:mod:`wheelleg_mjx.paramdoc` writes it), and a test keeps the two in sync. This module imports
nothing of the package.

Sign and frame conventions used throughout the package:

* Robot frame: x forward, y left, z up. Legs are numbered as in the paper (section IV-B):
  0 = front-left (f_x1), 1 = front-right (f_x2), 2 = rear-left (f_x3), 3 = rear-right (f_x4).
* θ_b (upper segment): 0 when horizontal, positive when the knee moves down, i.e. a positive
  SEA torque τ_b pushes the wheel into the ground and so carries load.
* θ_c (lower segment): deviation from the chassis vertical, positive when the wheel moves
  towards the chassis centre (inward). Each leg's own frame points outward along its upper
  segment (front legs forward, rear legs backward); in that frame eq. (1) holds with the + sign.
* β (steering pivot): angle of the front half about the vertical, relative to the rear half;
  positive turns the front half to the left.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax


def param(value: Any, unit: str, source: str, doc: str) -> Any:
    """A dataclass field with its unit, source and meaning attached as metadata."""
    return dataclasses.field(default=value, metadata={"unit": unit, "source": source, "doc": doc})


def _pytree_floats(cls):
    """Frozen dataclass registered as a JAX pytree: its float fields are leaves, the rest static.

    The MJX trainer closes over one robot as constants; the feasibility sweep passes a batch of
    robots through the same control law, one per variant, as traced leaves.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if type(f.default) is float]
    meta = [f.name for f in fields if type(f.default) is not float]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


@_pytree_floats
class RobotParams:
    """Mechanism of the robot (paper section II, Fig. 1)."""

    total_mass: float = param(10.0, "kg", "paper", "total mass; the split below adds up to it")
    wheelbase: float = param(0.58, "m", "paper", "front to rear wheel axle, legs at rest")
    track: float = param(0.36, "m", "paper", "left to right wheel centre")
    wheel_radius: float = param(0.075, "m", "paper", "R; the paper gives a 0.15 m diameter")
    leg_height: float = param(
        0.21,
        "m",
        "paper",
        "initial leg height, read as L_c: hip axis to wheel axle with the lower segment vertical",
    )
    friction: float = param(0.5, "-", "paper", "ground friction coefficient μ (Coulomb)")
    cone: str = param(
        "pyramidal",
        "-",
        "paper: 'a pyramidal approximation for the friction model' (ODE's dContactApprox1). "
        "MuJoCo's pyramidal cone bounds |f1| + |f2| ≤ μN (a diamond inside the Coulomb "
        "circle), ODE's bounds each axis by μN (a square around it); 'elliptic' is the exact "
        "Coulomb cone",
        "friction cone (MJCF: pyramidal or elliptic)",
    )
    impratio: float = param(
        1.0,
        "-",
        "assumed: MuJoCo's default, friction as soft as the normal contact",
        "ratio of frictional to normal constraint impedance",
    )
    timestep: float = param(0.001, "s", "paper", "simulation step")
    contact_timeconst: float = param(
        0.01,
        "s",
        "assumed (the paper's ODE contact parameters are not published): 10 time steps; a "
        "standing robot's wheels sink 0.06 mm into the ground. Until 2026-12-14 it was 0.005 s; "
        "0.01 s passes every model and controller test and made the trainer 13% faster on an "
        "H100 (2.88 → 3.24 M steps/s at 16,384 robots, one machine), while MuJoCo's default "
        "0.02 s fails four of them (docs/decisions.md, measured 2026-12-14)",
        "contact solref time constant",
    )
    contact_dampratio: float = param(
        1.0, "-", "assumed: critical damping, MuJoCo's default", "contact solref damping ratio"
    )
    upper_length: float = param(
        0.14,
        "m",
        "assumed, because it puts the hips 0.15 m from the pivot and gives ±0.11 m "
        "of wheel travel over the θ_b range",
        "L_b, upper segment from hip to knee",
    )
    upper_mass: float = param(0.3, "kg", "assumed, a light aluminium lever", "upper segment")
    lower_mass: float = param(
        0.1,
        "kg",
        "calibrated (C3, docs/calibration.md): a 21 cm aluminium link with its pulley. A relieved "
        "front wheel climbs the step by wall friction against the weight of the wheel, this link "
        "and half the upper one; with the wheel below, a stalled front wheel rises 5 cm after 6 "
        "held decisions instead of 10 (C MuJoCo, 2026-12-16)",
        "lower segment",
    )
    wheel_mass: float = param(
        0.2,
        "kg",
        "calibrated (C3, docs/calibration.md): a 15 cm wheel with a small geared hub motor; "
        "together with the lower segment above, it brings the climb from 10 to 6 decisions, and "
        "to 3 with the crossing V_d below",
        "wheel",
    )
    chassis_half_length: float = param(
        0.24,
        "m",
        "assumed, to reach just past the hips",
        "length of each chassis half along x",
    )
    chassis_width: float = param(
        0.26,
        "m",
        "assumed, leaves room for the wheels inside the 0.36 m track",
        "chassis width",
    )
    chassis_thickness: float = param(0.06, "m", "assumed", "chassis plate thickness")
    wheel_width: float = param(0.04, "m", "assumed", "visual cylinder width of a wheel")
    r_b: float = param(0.03, "m", "assumed", "R_b, upper-segment pulley radius (SEA)")
    r_m: float = param(0.015, "m", "assumed", "R_m, motor pulley radius (SEA)")
    k_v: float = param(
        9700.0,
        "N/m",
        "assumed, because 2 R_b² k_v = 17.5 N·m/rad deflects 0.2 rad under a quarter of the weight",
        "k_v, SEA spring stiffness",
    )
    r_c: float = param(0.02, "m", "assumed", "R_c, lower-segment pulley radius")
    k_h: float = param(
        26000.0,
        "N/m",
        "assumed, because 2 R_c² k_h = 20.8 N·m/rad lets a 30 N horizontal "
        "push deflect the lower segment by 0.3 rad",
        "k_h, antagonist spring stiffness",
    )
    upper_range: float = param(0.9, "rad", "assumed, ±52° of lever travel", "|θ_b| limit")
    lower_range: float = param(
        1.2,
        "rad",
        "assumed",
        "|θ_c − θ_b| limit of the knee hinge (relative angle)",
    )
    motor_range: float = param(
        3.0,
        "rad",
        "assumed, covers θ_b range plus spring deflection through R_b/R_m = 2",
        "|θ_m| limit of the SEA motor pulley",
    )
    motor_speed: float = param(6.0, "rad/s", "assumed, a geared DC motor", "SEA motor speed limit")
    hip_torque: float = param(
        10.0,
        "N·m",
        "assumed, 70 N at the wheel, three times a static wheel load",
        "largest SEA torque the controller asks for",
    )
    joint_damping: float = param(
        0.05,
        "N·m·s/rad",
        "assumed, bearing friction",
        "damping of hip and knee hinges",
    )
    joint_armature: float = param(
        0.002,
        "kg·m²",
        "assumed, reflected pulley inertia",
        "armature of hip and knee hinges",
    )
    wheel_torque: float = param(
        1.5,
        "N·m",
        "assumed, because more than μ·m·g·R/4 ≈ 0.9 N·m only spins the wheel",
        "wheel motor torque limit",
    )
    wheel_gain: float = param(
        10.0,
        "N·m·s/rad",
        "assumed, a stiff speed loop that saturates when the wheel stalls",
        "wheel velocity servo gain",
    )
    wheel_armature: float = param(
        0.005,
        "kg·m²",
        "assumed, reflected rotor inertia of a geared hub motor",
        "wheel armature",
    )
    pivot_range: float = param(0.5, "rad", "assumed, ±29°", "|β| limit of the steering pivot")
    pivot_kp: float = param(60.0, "N·m/rad", "assumed", "steering pivot position servo stiffness")
    pivot_kv: float = param(6.0, "N·m·s/rad", "assumed", "steering pivot servo damping")
    pivot_torque: float = param(15.0, "N·m", "assumed", "steering pivot torque limit")
    leg_collisions: bool = param(
        False,
        "-",
        "assumed: off, because the lower segment ends inside the wheel and cannot "
        "reach an obstacle edge before the wheel does unless θ_c passes ~0.5 rad; each obstacle "
        "adds 8 capsule-box pairs, the costliest collisions of a GPU step",
        "lower legs collide with obstacles",
    )
    solver_iterations: int = param(
        8,
        "-",
        "assumed: a cap, not a target. From its warm start a converged step needed at most 7 "
        "(36 s of the hand rule, C MuJoCo); a cap of 4 left 1% of steps off by more than "
        "0.19 rad/s after one step (docs/decisions.md, measured 2026-12-14)",
        "constraint solver iterations, at most",
    )
    ls_iterations: int = param(
        4,
        "-",
        "assumed: 4 instead of 8 made the trainer 8% faster on an H100 (2.65 → 2.86 M steps/s "
        "at 16,384 robots, one machine) with every model and controller test passing at "
        "tolerance 1e-6 (docs/decisions.md, measured 2026-12-14)",
        "line-search iterations of the solver",
    )
    integrator: str = param(
        "implicitfast",
        "-",
        "assumed: MuJoCo's recommended integrator for velocity servos such as the wheel drives "
        "(their k_v damping is integrated implicitly). Euler passes the tests and is 3% "
        "faster, but a wheel's servo has dt·k_v/I = 1.71, near explicit Euler's limit of 2",
        "numerical integrator (MJCF: Euler or implicitfast)",
    )
    solver_tolerance: float = param(
        1e-6,
        "-",
        "assumed, 100× MuJoCo's default 1e-8: a batched MJX solver iterates until its slowest "
        "robot converges, and 1e-6 made the trainer 16% faster on an H100 (2.27 → 2.63 M "
        "steps/s at 16,384 robots, one machine) with every model and controller test passing "
        "(docs/decisions.md, measured 2026-12-14)",
        "constraint solver tolerance (cost improvement and gradient)",
    )

    @property
    def chassis_half_mass(self) -> float:
        """Mass of each chassis half: what the total leaves after the four legs."""
        return (self.total_mass - 4 * (self.upper_mass + self.lower_mass + self.wheel_mass)) / 2

    @property
    def sea_stiffness(self) -> float:
        """2 R_b² k_v: rotational stiffness of the SEA seen by the hip (paper, after eq. 1)."""
        return 2.0 * self.r_b**2 * self.k_v

    @property
    def lower_stiffness(self) -> float:
        """2 R_c² k_h: rotational stiffness holding the lower segment vertical (after eq. 1)."""
        return 2.0 * self.r_c**2 * self.k_h


@_pytree_floats
class ControlParams:
    """Gains, rates and limits of the control layer (paper sections II-C and III)."""

    speed: float = param(
        0.3,
        "m/s",
        "paper",
        "V_d, desired velocity (the 'initial speed' of section IV-C)",
    )
    crossing_speed_factor: float = param(
        0.7,
        "-",
        "calibrated (C3, docs/calibration.md): the paper slows V_d in actions 2-7 'e.g. by 70%' "
        "(IV-A) and leaves the value open. Measured from a stall at the step (C MuJoCo, "
        "2026-12-16): 0.3 lifts the relieved front wheel 5 cm after 10 held decisions, 0.5 "
        "after 5, 0.7 after 4 (3 with the lighter wheel and lower segment). On flat ground a "
        "crossing action still earns 0.7² = 49% of action 1's eq. (4) reward, so the regular "
        "mode keeps its priority there",
        "factor on V_d in actions 2-7 (section IV-A)",
    )
    k_omega: float = param(
        2.0,
        "1/rad",
        "assumed, +40% wheel speed at 0.2 rad of lag",
        "k_ω, wheel speed adaptation gain of eq. (2)",
    )
    roll_kp: float = param(60.0, "N·m/rad", "assumed, ≈15 rad/s for 0.25 kg·m²", "posture PD, roll")
    roll_kd: float = param(4.0, "N·m·s/rad", "assumed, well damped", "posture PD, roll rate")
    pitch_kp: float = param(
        100.0, "N·m/rad", "assumed, ≈14 rad/s for 0.5 kg·m²", "posture PD, pitch"
    )
    pitch_kd: float = param(8.0, "N·m·s/rad", "assumed, well damped", "posture PD, pitch rate")
    height_kp: float = param(800.0, "N/m", "assumed, ≈9 rad/s for 10 kg", "posture PD, elevation")
    height_kd: float = param(60.0, "N·s/m", "assumed, well damped", "posture PD, elevation rate")
    sea_gain: float = param(
        40.0,
        "1/s",
        "assumed, SEA loop 3× faster than the posture loop",
        "motor speed per rad of motor-angle error in the SEA torque loop",
    )
    torque_margin: float = param(
        0.02,
        "N·m",
        "assumed: just positive, as the paper asks (≈0.15 N of wheel load); measured with the "
        "vertical force servo: a relieved front wheel climbs the wheel-diameter step at 0.02 "
        "and 0.15 N·m (in 2.8 and 3.6 s), not at 0.5",
        "least hip torque of a relieved leg (actions 2-3) and of a supporting leg (actions 4-5)",
    )
    bend_pitch: float = param(
        0.12,
        "rad",
        "assumed",
        "actions 4-5: nose-down pitch that moves the CoM forward",
    )
    bend_roll: float = param(
        0.12,
        "rad",
        "assumed",
        "actions 4-5: roll that moves the CoM away from the freed leg",
    )
    pivot_rate: float = param(0.25, "rad/s", "assumed", "actions 6-7: steering pivot speed")
    course_k_y: float = param(1.5, "rad/m", "assumed", "action 1 steering: gain on lateral offset")
    course_k_psi: float = param(1.5, "rad/rad", "assumed", "action 1 steering: gain on heading")
    course_max: float = param(
        0.5,
        "rad",
        "assumed: the pivot's whole range, as before this limit existed. Actions 2-5 hold the "
        "pivot where action 1 left it (III-A), and a crossing mode entered with the pivot "
        "turned far curves the robot off the track; a smaller limit keeps action 1's "
        "corrections small",
        "action 1 steering: largest |β| of the course-keeping set-point",
    )
    course_rate: float = param(
        0.5,
        "rad/s",
        "assumed",
        "action 1 steering: largest rate of the pivot reference",
    )


@_pytree_floats
class LearnerParams:
    """Q-learning with an NRBF Q-function (paper section IV)."""

    decision_period: float = param(0.3, "s", "paper", "time between two decisions and updates")
    gamma: float = param(0.7, "-", "paper", "γ, discount factor")
    alpha0: float = param(0.5, "-", "paper", "α at the first trial")
    alpha_decay: float = param(0.997, "-", "paper", "α is multiplied by this after every trial")
    temperature: float = param(
        0.01,
        "m²/s²",
        "assumed, the size of the reward gap (≈0.01-0.1) between a stalled action 1 and a "
        "crossing action. Not calibrated: C3 (docs/calibration.md) asks t ≤ 2.2·10⁻³, the "
        "first effect of the right crossing action from the front stall, but C6 prefers 0.01: "
        "measured 2026-12-18 with the serial learner (C MuJoCo, 500 trials of 40 s, seeds 0 "
        "and 1 paired, greedy trials of 60 s), t = 0.002 succeeded 3.3 times as often in "
        "training (317 against 97 trials) and its greedy policies crossed fewer of the paper's "
        "cases (14 against 20 of 28) and track yaws (31 against 35 of 64), as it had with the "
        "trainer whose step stayed at yaw 0 (seeds 0, 1, 2, 4: 33 against 40 of 56 cases); "
        "seeds 2 and 3 with the corrected trainer (2026-12-22): 14 against 22 of 28 cases, 10 "
        "against 45 of 64 yaws; t = 0.015 with λ = 0.5 (seeds 0, 1, 3-6 on the CPU cores of "
        "an H100 host, 2026-12-22): 61 against 80 of 84 cases, 138 against 170 of 192 yaws: "
        "docs/calibration.md, 'The corrected trainer', 'The temperature' and 'The defaults on "
        "more seeds and another CPU'",
        "t, Boltzmann temperature of eq. (6)",
    )
    temperature_decay: float = param(
        1.0,
        "-",
        "paper: eq. (6) has one temperature. Below 1 is an option beyond the paper (a "
        "temperature schedule): the t of a training trial is t · temperature_decay^k after k "
        "completed trials, as α follows alpha_decay, so that the last trials are nearly "
        "greedy and the greedy policy's own loops are met, and unlearned, in training. "
        "Measured 2026-12-18 with the serial learner whose step stayed at yaw 0 (C MuJoCo, 500 "
        "trials of 40 s, seeds 0-4 "
        "paired with the defaults): at 0.99, 960 against 553 training successes, and greedy "
        "policies crossing 40 against 48 of the paper's 70 cases (docs/calibration.md); with the "
        "corrected trainer at 0.997 (t = 0.0022 by trial 500), seeds 0-1, 245 against 97 "
        "training successes and 15 against 20 of 28 cases, 13 against 35 of 64 track yaws; "
        "with force filter 0.15 s at 0.998 (t = 0.0037 by trial 500), seeds 0-1, 253 against "
        "403 training successes, 13 against 19 of 28 cases, 24 against 46 of 64 yaws",
        "factor on t of eq. (6) after every completed trial",
    )
    force_scale: float = param(
        40.0,
        "N",
        "assumed from measured distributions: `python -m wheelleg_mjx.calibrate` (6 random-action "
        "trials) gave 95th percentiles of |s| of 14, 16 and 36 N (f2−f4: the thin block), "
        "rounded up. Finer grids, measured with the serial learner (C MuJoCo, seeds 0 and 1, "
        "500 trials of 40 s): 20 N (2026-12-18, the trainer whose step stayed at yaw 0) and "
        "25 N (2026-12-22, the corrected trainer, ν scaled with it) "
        "succeeded 0-1 times in 326-361 training trials, where 40 N succeeds 8-27 times in "
        "its first 345; a coarser 60 N (ν 120 N/rad, 2026-12-22, seeds 0-6 paired on the "
        "CPU cores of an H100 host, λ = 0.5): 1,013 against 1,829 training successes, 66 "
        "against 86 of 98 cases (docs/decisions.md)",
        "half-width of the NRBF grid in each force dimension",
    )
    nu: float = param(
        80.0,
        "N/rad",
        "assumed: force_scale / pivot_range, so the pivot's whole range spans the grid",
        "ν, dilatation of β in eq. (7)",
    )
    start_speed: float = param(
        0.27,
        "m/s",
        "assumed, 90% of V_d, since a velocity servo approaches V_d asymptotically",
        "learning updates begin once the robot's forward speed has reached this",
    )
    lateral_limit: float = param(
        0.5, "m", "paper", "trial ends when the CoM deviates this sideways"
    )
    tip_limit: float = param(0.8, "rad", "assumed, 46°", "trial fails past this roll or pitch")
    max_trial_time: float = param(
        40.0,
        "s",
        "calibrated (C6, docs/calibration.md; the paper gives no maximum time). A success "
        "takes 20-35 s. Measured 2026-12-18 with the serial learner (C MuJoCo, 500 trials, "
        "greedy trials of 60 s, seeds 0 and 1 paired): with 60 s training trials the greedy "
        "policies crossed 7 of the paper's 28 cases and 16 of 64 track yaws × sides, against "
        "20 and 35 with 40 s, although training succeeded more often (240 against 97 trials), "
        "and left the corridor sideways in 63 of their last 200 trials (40 s: 28); with 30 s "
        "(seed 0) 8 against 9 of 14 cases, 32 against 55 training successes. The trainer "
        "whose step stayed at yaw 0 had shown the same for 60 s over seeds 0-7 (82 against 93 "
        "of 112 cases)",
        "a training trial ends after this (a time-out)",
    )
    eval_trial_time: float = param(
        60.0,
        "s",
        "assumed: the paper's Fig. 6 gives each obstacle 'a finite amount of time'; 1.5 times "
        "the training trial, so that a greedy policy is not cut off where training would be",
        "a greedy evaluation's trial ends after this",
    )
    success_is_terminal: bool = param(
        False,
        "-",
        "assumed: the paper ends a trial when all four wheels are on the step but does not say "
        "how eq. (5) treats that last transition. The track ends there, not the robot's "
        "returns (it would drive on at V_d), so a success bootstraps from Q(s', ·) like a "
        "time-out; only a failure (sideways, tipped) ends them. True makes reaching the top "
        "worth no more than stalling below it",
        "a success ends the returns of eq. (5) (no γ·max Q(s', ·) term)",
    )
    initial_q: str = param(
        "flat",
        "-",
        "calibrated (C6, docs/calibration.md; the paper does not give the initial weights). "
        "'flat': each action starts at its return on flat ground, R/(1 − γ) with R of eq. (4) "
        "at its own V_d (the full V_d for action 1, the slowed one for actions 2-7): the "
        "regular mode is preferred wherever nothing was learned, and a crossing action is "
        "tried where the regular mode has been found to stall, the prior the paper's rule "
        "'any other action only when the robot is likely to be blocked' states. 'zero': every "
        "Q-value starts at 0. 'regular' (an option): action 1 as in 'flat', the crossing "
        "actions at 0, the return of a robot that makes no progress. Measured 2026-12-17 "
        "with the serial learner (C MuJoCo, eq. (6) "
        "at t = 0.01, 500 trials of 40 s; docs/calibration.md), both with failure_value 0, "
        "seeds 0-3: the greedy policies crossed 42 of the paper's 56 cases with 'flat', 24 "
        "with 'zero' (benchmarks/results/serial-cpu-2026-12-17/), with the trainer whose step "
        "stayed at yaw 0. Measured again 2026-12-22 with the corrected trainer (seeds 0 and 1, "
        "failure_value −0.3): 'regular' succeeded in training 269 times against 97 and its "
        "greedy policies crossed 15 against 20 of the paper's 28 cases, 18 against 35 of 64 "
        "track yaws × sides",
        "initial NRBF weights",
    )
    failure_value: float = param(
        -0.3,
        "m²/s²",
        "calibrated (C6, docs/calibration.md; eq. (5) does not say what a trial that ends by "
        "failure, the CoM 0.5 m sideways or tipped over, is worth after its last transition). "
        "−0.3 is minus the return of driving on at full speed, 0.3²/(1 − γ) = 0.09/0.3: a "
        "failure costs what the rest of the trial would have earned. 0 ends the returns there, "
        "as if the robot stood still for ever after, so that at an obstacle, where stalling is "
        "worth about 0, leaving the corridor costs nothing and earns v_x² on the way. Measured "
        "2026-12-17 with the serial learner (as for initial_q; initial_q flat, eight seeds): C6 "
        "does not separate the two (greedy policies crossing 82 against 79 of 112 cases), but "
        "with −0.3 training succeeds more (median 105.5 against 94 of 500 trials) and leaves "
        "the corridor half as often (median 9 against 17.5 of the last 100 trials), with the "
        "trainer whose step stayed at yaw 0. Measured again 2026-12-22 with the corrected "
        "trainer (seeds 0 and 1): with 0, 149 against 97 training successes, greedy policies "
        "crossing 16 against 20 of 28 cases and 24 against 35 of 64 track yaws × sides; seeds "
        "2 and 3 as well: 141 against 149, 15 against 22 of 28 cases, 20 against 45 of 64",
        "V(s') in the TD target of eq. (5) when a trial ends by failure",
    )
    batch_update: str = param(
        "mean",
        "-",
        "assumed (the paper trains one robot, so the question does not arise there). 'mean': "
        "each unit moves by α times the mean TD error of the robots that loaded it, so B "
        "robots make one update per decision (200 in 60 s), where B trials run one after "
        "another make 200·B. 'sequential': eq. (9) robot after robot, each against the "
        "weights the one before left (asynchronous one-step Q-learning), which gives the "
        "paper's number of updates per trial. 'sum' (an option, not yet measured): the sum of "
        "the B robots' eq. (9) increments, capped where α times a unit's total activation "
        "exceeds 1 at a full step to their mean TD target; as cheap as 'mean', as many "
        "updates as 'sequential' where the robots load different units. With eligibility "
        "traces (trace_lambda > 0) 'mean' moves each unit by the eligibility-weighted mean of "
        "the robots' traced TD errors, at most a full step, and 'sum' moves as 'mean'",
        "how the B transitions of one decision update the shared Q-function",
    )
    explore_hold: int = param(
        1,
        "decisions",
        "paper: eq. (6) draws a new action at every 300 ms decision. Larger values are an "
        "option beyond the paper (persistent exploration): while training, each action drawn "
        "from eq. (6) is kept for this many decisions before the next draw. The update of eq. "
        "(5) still runs at every decision, so Q keeps its one-decision meaning, and the greedy "
        "policy (evaluation, t = 0) is unaffected. Measured 2026-12-22 with the serial learner "
        "(C MuJoCo, seeds 0-1 paired, 500 trials of 40 s): at 2, 131 against 97 training "
        "successes and greedy policies crossing 10 against 20 of the paper's 28 cases "
        "(docs/calibration.md, 'The corrected trainer')",
        "decisions an exploratory draw of eq. (6) is held",
    )
    trace_lambda: float = param(
        0.5,
        "-",
        "beyond the paper, chosen by C6 (docs/calibration.md, 'Eligibility traces'; "
        "docs/decisions.md). The paper's eq. (5) is one-step Q-learning: `--set "
        "learner.trace_lambda=0` runs it. Above 0, eligibility traces: every decision's TD "
        "error of eq. (5) also updates the state-action pairs of the trial's earlier decisions,"
        " each through its trace, decayed by γλ per decision (0.35 at 0.5) and cut at an "
        "exploratory action (learner.trace_cut). A crossing that needs one action held for 3-6 "
        "decisions, whose first effect is small, is then credited to the decisions that started"
        " it, not only one decision back. In the MJX trainer each robot keeps its own traces, "
        "reset when its next trial starts, and the robots' traced TD errors move a unit by "
        "their mean (learner.batch_update). Measured 2026-12-22 with the serial learner and "
        "traces never cut (C MuJoCo, 500 trials of 40 s, greedy trials of 60 s, seeds 0-7 "
        "paired with λ = 0, this project's 2-core CPU): at 0.5 the greedy policies crossed 90 "
        "against 77 of the paper's 112 cases (2 seeds at least 13 of 14, against none) and 191 "
        "against 148 of 256 track yaws × sides, with 1,738 against 1,298 training successes; "
        "seeds 8-15, never used for tuning, run once after: 98 against 86 of 112 cases, 233 "
        "against 171 of 256 yaws × sides. λ = 0.7, seeds 0-3: 43 against 44 of 56 cases, 92 "
        "against 90 of 128 yaws × sides; seeds 0-6 on the CPU cores of an H100 host: 78 against"
        " 86 of 98 cases, 165 against 200 of 224 yaws × sides. λ = 0.9 "
        "(2026-12-18, force filter 0.05 s, seeds 0-3): 35 against 42 of 56 cases. With the "
        "traces cut (watkins), λ = 0.8 against 0.5, seeds 0-7 on the CPU cores of an H100 "
        "host: 97 against 91 of 112 cases, 229 against 178 of 256 yaws × sides; not yet run "
        "on this project's CPU",
        "λ of the eligibility traces, 0: eq. (9) as the paper writes it",
    )
    trace_cut: str = param(
        "watkins",
        "-",
        "beyond the paper, with trace_lambda > 0, chosen by C6 (docs/calibration.md, "
        "'Watkins's Q(λ)'). 'watkins' (Watkins's Q(λ); Sutton & Barto, 2nd ed., 12.10): a "
        "trial's traces are zeroed before a decision whose action is not the greedy one of "
        "eq. (3), so that an exploratory action's outcome is not credited to the decisions "
        "before it (flat driving's action 1, when a drawn crossing action stalls at the "
        "step). 'naive' (an option, naive Q(λ)): the traces are never cut. Measured "
        "2026-12-22 with the serial learner (C MuJoCo, 500 trials of 40 s, greedy trials of "
        "60 s, this project's 2-core CPU): seeds 0-7, watkins against naive, 100 against 90 "
        "of 112 cases, 212 against 191 of 256 track yaws × sides; seeds 23-30, never used "
        "for tuning, run once after: 93 against 80 of 112 cases, 214 against 133 of 256 "
        "yaws × sides. On the CPU cores of an H100 host, seeds 0-6: 80 against 86 of 98 "
        "cases, 151 against 200 of 224 yaws × sides",
        "when the eligibility traces are cut",
    )
    blowup_speed: float = param(
        1e3,
        "m/s or rad/s",
        "assumed, far beyond anything this robot does",
        "a generalised velocity above this ends the trial as a physics blow-up",
    )
    blowup_distance: float = param(
        1e2,
        "m",
        "assumed, far beyond the track",
        "a chassis farther than this is a blow-up",
    )
    force_filter: float = param(
        0.15,
        "s",
        "calibrated (C7, then C6; docs/calibration.md, 'A policy of the state alone'). C7 asks "
        "that a policy of the eq. (7) state alone cross the track: the hand rule without its "
        "memory (`evaluate --policy memoryless`) crosses the training track at 12 of 16 yaws × "
        "2 sides with 0.05 s (the value before), 22 with 0.1 s, 28 with 0.15 s, 27 with 0.2 and "
        "0.3 s (C MuJoCo, 2026-12-22). C6, the serial learner (500 trials of 40 s, greedy "
        "trials of 60 s, 15 seeds paired: 0-7 on this project's 2-core CPU, 16-22 on the "
        "CPU cores of an H100 host, 2026-12-22): the greedy policies crossed 141 of the "
        "paper's 210 cases against 133 with 0.05 s and 257 of 480 track yaws × sides against "
        "210, with 2,203 training successes against 994; 2 of the 15 seeds stopped taking "
        "action 1 on flat ground (0.05 s: none of these, 1 of seeds 8-15). Seeds 8-15, never "
        "used for tuning, run once after: 86 against 61 of 112 cases, 171 against 73 of 256 "
        "track yaws × sides, the beam heap 2 against 9 of 16. 0.2 s, seeds 0-1: 16 against "
        "19 of 28 cases, 26 against 46 of 64 yaws × sides. Half the decision "
        "period; a first-order filter of 0.05-0.3 s on a force read from spring deflections "
        "is plausible for this robot (C5)",
        "time constant of the low-pass filter on the eq. (1) forces of the state",
    )
    velocity_filter: float = param(
        0.05,
        "s",
        "assumed, as force_filter: a wheel chattering against the step has 1 ms finite-"
        "difference velocities of 0.075 m/s rms, whose max(0, v_z)² would reward a stalled "
        "robot more than a climbing one",
        "time constant of the low-pass filter on the wheel velocities of eq. (4)",
    )


PARAMETER_CLASSES: tuple[type, ...] = (RobotParams, ControlParams, LearnerParams)


def deg(x: float) -> float:
    """Degrees to radians (scene specs take degrees, as the paper quotes them)."""
    return x * math.pi / 180.0


if __name__ == "__main__":
    import sys

    sys.stderr.write(
        "python -m wheelleg_mjx.params: error: the parameter table is written by "
        "python -m wheelleg_mjx.paramdoc > docs/parameters.md\n"
    )
    sys.exit(2)
