"""Can the model be crossed, and can exploration find the crossing? Batched checks in MJX.

For each parameter set (a variant: ``--set`` assignments on top of the defaults) this measures,
with every variant × yaw × mirror side × policy run as one robot of one jitted program:

- **crossing**: whether the hand rule (:func:`wheelleg_mjx.experiments.force_rule`) gets all
  four wheels onto the training track's step at each yaw, on both mirror sides, within the
  trial time and without leaving the 0.5 m corridor (C2);
- **action 1 alone**: whether it ever gets all four wheels up (C1 wants never), its largest
  lateral offset between the block and the step, and its offset when the front wheels reach
  the step (C4: it recentres there);
- **random exploration**: uniformly random actions from the start speed on (what Boltzmann
  exploration does while the Q-values differ by less than the temperature): the share of
  trials in which a front wheel gets onto the step, and the share in which all four do;
- **the stall**: from the front wheels stalled against a step (yaw 0), the decisions each
  held action needs before a front wheel is ``LIFT`` higher, and the eq. (4) reward of its
  first two decisions (C3 wants one that pays at least the temperature within two).

Variants that share their static settings (cone, integrator, solver iterations, learner) run
in one program: their MJX models are stacked along a batch axis and their robot and control
parameters enter the control law as traced leaves. Each group compiles two programs (the
training track and the stall); a GPU sweeps hundreds of variants in minutes.

    python -m wheelleg_mjx.feasibility --grid robot.wheel_torque=1.5,2.5 --json out.json
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import pathlib
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wheelleg_mjx import configure_jax
from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx._mjx import mjx
from wheelleg_mjx.cli import Parser, apply_overrides
from wheelleg_mjx.experiments import NO_REAR, force_rule
from wheelleg_mjx.model import scenes

N_ACTIONS = len(ctl.ACTION_NAMES)
ADVANCE_ONLY, RULE, RANDOM, HOLD = range(4)  # what a robot of the sweep does
LIFT = 0.05  # m: a front wheel this much higher than at the stall has started to climb
STALL_APPROACH = 7  # decisions of action 0 from the home pose to a stall (step at 0.3 m)
STALL_DISTANCE = 0.3  # m, front axle to the step in the stall scene
RECENTRED = 0.1  # m: |y| below this when the front wheels reach the step counts as recentred


class Params(NamedTuple):
    """The traced parameters of one variant, in the shape :func:`env.control_step` reads."""

    robot: Any
    control: Any
    learner: Any


class Variant(NamedTuple):
    """One parameter set: its name (the assignments) and its environment configuration."""

    name: str
    config: E.EnvConfig


class Probe(NamedTuple):
    """What one robot's trial recorded, decision by decision summarised (all ``[]``)."""

    success_time: jax.Array  # s at which all four wheels were on the step (inf: never)
    front_on_step: jax.Array  # bool: a front wheel got onto the step
    exit_time: jax.Array  # s at which the CoM left the corridor or the robot tipped (inf)
    max_y_between: jax.Array  # largest |y| with the rear wheels past the block, front before step
    y_at_step: jax.Array  # |y| when a front wheel first reached the step's foot (nan: never)
    lift_time: jax.Array  # s of holding after the stall until a front wheel rose LIFT (inf)
    hold_reward: jax.Array  # largest eq. (4) reward of the first two held decisions (m²/s²)


def make_variants(base: E.EnvConfig, sets: list[str], grid: list[str]) -> list[Variant]:
    """The cartesian product of ``grid`` (``SECTION.NAME=V1,V2,...`` each) over ``base + sets``.

    ValueError with a one-line message on a bad assignment (as ``--set``).
    """
    base = apply_overrides(base, sets)
    axes = []
    for text in grid:
        key, eq, values = text.partition("=")
        if not (eq and values.strip()):
            raise ValueError(f"--grid {text!r}: expected SECTION.NAME=V1,V2,...")
        axes.append([f"{key.strip()}={v.strip()}" for v in values.split(",") if v.strip()])
    out = []
    for combo in itertools.product(*axes) if axes else [()]:
        out.append(Variant(" ".join(combo) or "defaults", apply_overrides(base, list(combo))))
    return out


def _static_key(cfg: E.EnvConfig) -> tuple:
    """What must be equal for variants to share one program."""
    rp = cfg.robot
    meta = tuple(
        getattr(rp, f.name) for f in dataclasses.fields(rp) if type(f.default) is not float
    )
    return (meta, cfg.learner, cfg.track, cfg.yaw_max)


def group_variants(variants: list[Variant]) -> list[list[int]]:
    """Indices of the variants, grouped by :func:`_static_key` (one program per group)."""
    groups: dict[tuple, list[int]] = {}
    for i, v in enumerate(variants):
        groups.setdefault(_static_key(v.config), []).append(i)
    return list(groups.values())


def _stack(trees: list[Any]) -> Any:
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


class _Scene(NamedTuple):
    """A stack of one scene's MJX models, one per variant, and what a rollout needs of them."""

    mx: Any  # mjx.Model with a leading variant axis on every array
    params: Params  # [V] leaves
    home_qpos: jax.Array  # [V, nq]
    home_act: jax.Array  # [V, na]
    ix: ctl.RobotIndex
    block_geom: int
    step_geom: int


def _scene(configs: list[E.EnvConfig], spec_of) -> _Scene:
    models = [
        mujoco.MjModel.from_xml_string(scenes.scene_xml(spec_of(c), c.robot)) for c in configs
    ]
    m0 = models[0]
    key = m0.key("home").id
    qpos, act = [], []
    for m in models:
        qpos.append(np.array(m.key_qpos[key]))
        act.append(np.array(m.key_act[key]))
    block = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_GEOM, "block")
    return _Scene(
        mx=_stack([mjx.put_model(m) for m in models]),
        params=_stack([Params(c.robot, c.control, c.learner) for c in configs]),
        home_qpos=jnp.asarray(np.stack(qpos), jnp.float32),
        home_act=jnp.asarray(np.stack(act), jnp.float32),
        ix=ctl.RobotIndex.from_model(m0),
        block_geom=int(block),
        step_geom=int(m0.geom(scenes.STEP_GEOM).id),
    )


def _start(mx: Any, qpos: jax.Array, act: jax.Array, ix: ctl.RobotIndex):
    data = mjx.make_data(mx).replace(qpos=qpos, act=act)
    data = mjx.forward(mx, data)
    return data, E.init_step_carry(data.xpos[np.array(ix.wheel_body)])


def _decision(cfg: E.EnvConfig, ix, mx, params: Params, data, carry, action):
    """Hold ``action`` for one decision period (the trainer's physics step, traced params)."""

    def step(c, _):
        d, k = c
        wheels = d.xpos[np.array(ix.wheel_body)]
        ctrl, k = E.control_step(params, ix, k, d.qpos, d.qvel, d.act, wheels, action)
        return (mjx.step(mx, d.replace(ctrl=ctrl)), k), None

    carry = carry._replace(reward_sum=jnp.zeros((), jnp.float32))
    (data, carry), _ = jax.lax.scan(step, (data, carry), None, cfg.physics_steps_per_decision)
    return data, carry


def _trial(cfg: E.EnvConfig, sc: _Scene, decisions: int):
    """One robot's trial: f(mx, params, qpos, act, case, key) -> Probe.

    Training-track cases drive the track with the step at the case's yaw and mirror side.
    Stall cases (policy HOLD) move the block out of the way and the step to ``STALL_DISTANCE``
    (yaw 0), drive into it with action 0 for ``STALL_APPROACH`` decisions, then hold the case's
    action: one program serves both.
    """
    lp, track, rp0 = cfg.learner, cfg.track, cfg.robot
    block_clear = rp0.wheelbase / 2 + track.block_distance + track.block_thickness
    block_clear += rp0.wheel_radius  # a wheel centre past this has left the block
    touch = -(rp0.wheel_radius + 0.03)  # m before the face: a front wheel at the step's foot
    wheel_ids = np.array(sc.ix.wheel_body)
    away = jnp.array([-10.0, 0.0, track.height / 2])  # behind the start, out of every path

    def run(mx, params, qpos, act, case: Case, key):
        stall = case.policy == HOLD
        sign = jnp.where(case.mirror, -1.0, 1.0)
        signed_yaw = jnp.where(stall, 0.0, sign * case.yaw)
        distance = jnp.where(stall, STALL_DISTANCE, track.step_distance)
        pos, quat = scenes.step_pose(
            signed_yaw, track.height, distance, track.step_depth, rp0, xp=jnp
        )
        block = mx.geom_pos[sc.block_geom] * jnp.array([1.0, 1.0, 1.0]).at[1].set(sign)
        mx = mx.replace(
            geom_pos=mx.geom_pos.at[sc.step_geom]
            .set(pos)
            .at[sc.block_geom]
            .set(jnp.where(stall, away, block)),
            geom_quat=mx.geom_quat.at[sc.step_geom].set(quat),
        )
        data, carry = _start(mx, qpos, act, sc.ix)
        inf = jnp.asarray(jnp.inf, jnp.float32)
        zero = jnp.float32(0)
        probe = Probe(inf, jnp.asarray(False), inf, zero, jnp.float32(jnp.nan), inf, zero)
        z_stall = jnp.zeros(2, jnp.float32)

        def decision(c, k):
            data, carry, rear, learning, z_stall, probe = c
            beta = data.qpos[sc.ix.pivot_q]
            a_rule, new_rear = force_rule(carry.fx, beta, rear, xp=jnp)
            a_rule = jnp.where(k == 0, ctl.ADVANCE, a_rule)
            rear = jnp.where(k == 0, NO_REAR, new_rear)
            a_rand = jax.random.randint(jax.random.fold_in(key, k), (), 0, N_ACTIONS)
            a_rand = jnp.where(learning, a_rand, ctl.ADVANCE)
            a_hold = jnp.where(k < STALL_APPROACH, ctl.ADVANCE, case.hold_action)
            action = jnp.select(
                [case.policy == RULE, case.policy == RANDOM, stall],
                [a_rule, a_rand, a_hold],
                ctl.ADVANCE,
            ).astype(jnp.int32)
            data, carry = _decision(cfg, sc.ix, mx, params, data, carry, action)
            t = (k + 1) * lp.decision_period
            learning = learning | (data.qvel[0] >= params.learner.start_speed)
            wheels = data.xpos[wheel_ids]
            on = scenes.wheels_on_step(wheels, signed_yaw, track.height, distance, rp0, xp=jnp)
            face = scenes.step_face_distance(wheels, signed_yaw, distance, rp0, xp=jnp)
            s = ctl.sense(sc.ix, data.qpos, data.qvel, data.act)
            y = jnp.abs(data.qpos[1])
            tipped = (jnp.abs(s.roll) > lp.tip_limit) | (jnp.abs(s.pitch) > lp.tip_limit)
            fail = (y > lp.lateral_limit) | tipped | ~jnp.all(jnp.isfinite(data.qpos))
            racing = ~jnp.isfinite(probe.exit_time) & ~jnp.isfinite(probe.success_time)
            between = (jnp.min(wheels[2:, 0]) > block_clear) & (jnp.max(face[:2]) < touch)
            at_step = jnp.max(face[:2]) >= touch
            z_stall = jnp.where(k == STALL_APPROACH - 1, wheels[:2, 2], z_stall)
            lifted = (k >= STALL_APPROACH) & jnp.any(wheels[:2, 2] > z_stall + LIFT)
            early = (k >= STALL_APPROACH) & (k < STALL_APPROACH + 2)
            reward = carry.reward_sum / cfg.physics_steps_per_decision
            probe = Probe(
                success_time=jnp.where(racing & jnp.all(on), t, probe.success_time),
                front_on_step=probe.front_on_step | (racing & jnp.any(on[:2])),
                exit_time=jnp.where(racing & fail, t, probe.exit_time),
                max_y_between=jnp.where(
                    racing & between, jnp.maximum(probe.max_y_between, y), probe.max_y_between
                ),
                y_at_step=jnp.where(
                    racing & at_step & jnp.isnan(probe.y_at_step), y, probe.y_at_step
                ),
                lift_time=jnp.where(
                    lifted & ~jnp.isfinite(probe.lift_time),
                    t - STALL_APPROACH * lp.decision_period,
                    probe.lift_time,
                ),
                hold_reward=jnp.where(
                    early, jnp.maximum(probe.hold_reward, reward), probe.hold_reward
                ),
            )
            return (data, carry, rear, learning, z_stall, probe), None

        init = (data, carry, jnp.int32(NO_REAR), jnp.asarray(False), z_stall, probe)
        (*_, probe), _ = jax.lax.scan(decision, init, jnp.arange(decisions))
        return probe

    return run


@dataclasses.dataclass(frozen=True)
class Plan:
    """What to run for every variant."""

    yaws: tuple[float, ...] = tuple(np.linspace(0.0, 15.0, 16).tolist())
    mirrors: tuple[bool, ...] = (False, True)
    random_runs: int = 4  # random-action trials per yaw and side
    trial_time: float = 40.0  # s
    hold_decisions: int = 12
    seed: int = 0


class Case(NamedTuple):
    """One robot of a variant (each field ``[C]`` for the batch)."""

    yaw: Any  # deg
    mirror: Any  # bool
    policy: Any  # ADVANCE_ONLY, RULE, RANDOM or HOLD
    hold_action: Any  # the action HOLD holds after the approach


def make_cases(plan: Plan) -> Case:
    """Every variant's robots: per yaw and side action 1 alone, the rule and R random runs;
    then one stall case per action."""
    rows = []
    for yaw, mirror in itertools.product(plan.yaws, plan.mirrors):
        rows += [(yaw, mirror, ADVANCE_ONLY, 0), (yaw, mirror, RULE, 0)]
        rows += [(yaw, mirror, RANDOM, 0)] * plan.random_runs
    rows += [(0.0, False, HOLD, a) for a in range(N_ACTIONS)]
    cols = list(zip(*rows, strict=True))
    return Case(
        yaw=np.asarray(cols[0], np.float32),
        mirror=np.asarray(cols[1], bool),
        policy=np.asarray(cols[2], np.int32),
        hold_action=np.asarray(cols[3], np.int32),
    )


def run_group(variants: list[Variant], plan: Plan, log=print) -> list[dict[str, Any]]:
    """Run every check for variants sharing one static configuration; one dict per variant."""
    configs = [v.config for v in variants]
    cfg = configs[0]
    period = cfg.learner.decision_period
    trial_decisions = int(math.ceil(plan.trial_time / period - 1e-9))
    decisions = max(trial_decisions, STALL_APPROACH + plan.hold_decisions)
    sc = _scene(configs, lambda c: dataclasses.replace(c.track, yaw=0.0, mirror=False))
    cases = make_cases(plan)
    n_v, n_c = len(configs), len(cases.yaw)
    keys = jax.random.split(jax.random.PRNGKey(plan.seed), n_v * n_c).reshape(n_v, n_c, -1)
    per_case = jax.vmap(_trial(cfg, sc, decisions), in_axes=(None, None, None, None, 0, 0))
    fn = jax.jit(jax.vmap(per_case, in_axes=(0, 0, 0, 0, None, 0)))
    t0 = time.perf_counter()
    args = (sc.mx, sc.params, sc.home_qpos, sc.home_act)
    probes = jax.block_until_ready(fn(*args, jax.tree.map(jnp.asarray, cases), keys))
    wall = time.perf_counter() - t0
    steps = n_v * n_c * decisions * cfg.physics_steps_per_decision
    log(
        f"{n_v} variants × {n_c} robots × {decisions * period:.1f} s: {wall:.1f} s "
        f"with compilation ({steps / wall / 1e6:.2f} M physics steps/s)"
    )
    probes = jax.tree.map(np.asarray, probes)
    return [
        summarise(
            variants[v].name,
            jax.tree.map(lambda x, v=v: x[v], probes),
            cases,
            period,
            trial_decisions * period,
            plan.hold_decisions,
            cfg.learner.temperature,
        )
        for v in range(n_v)
    ]


def summarise(
    name: str,
    probe: Probe,
    cases: Case,
    period: float,
    trial_time: float,
    hold: int,
    temperature: float,
) -> dict[str, Any]:
    """One variant's row: criteria C1-C4 and the numbers behind them.

    probe: the variant's :class:`Probe` ``[C]`` (NumPy); cases: :func:`make_cases`; period: the
    decision period; trial_time: the track trials' length; hold: the stall cases' decisions;
    temperature: the learner's t of eq. (6).

    C1: action 1 alone gets all four wheels onto the step at no yaw. C2: the rule crosses at
    every yaw and side. C3: from the stall, some crossing action earns an eq. (4) reward of at
    least t within its first two decisions (a reward Boltzmann exploration can tell from
    stalling). C4: action 1 leaves the corridor nowhere, reaches the step at every yaw and is
    within ``RECENTRED`` of the centreline when it does.
    """
    success = probe.success_time <= trial_time + 1e-6
    crossed = success & ~(probe.exit_time < probe.success_time)
    adv, rule, rnd = (cases.policy == p for p in (ADVANCE_ONLY, RULE, RANDOM))
    stall = np.flatnonzero(cases.policy == HOLD)
    lifts = [probe.lift_time[i] for i in stall[np.argsort(cases.hold_action[stall])]]
    to_lift = [int(round(t / period)) if t <= hold * period + 1e-6 else None for t in lifts]
    best = min((h for h in to_lift[1:] if h is not None), default=None)
    order = stall[np.argsort(cases.hold_action[stall])]
    early = [float(probe.hold_reward[i]) for i in order]
    y_at = probe.y_at_step[adv]
    row = {
        "variant": name,
        "rule_crossed": int(crossed[rule].sum()),
        "rule_cases": int(rule.sum()),
        "rule_failed": sorted(
            (float(y), bool(m))
            for y, m, c in zip(cases.yaw[rule], cases.mirror[rule], crossed[rule], strict=True)
            if not c
        ),
        "rule_mean_time": float(np.mean(probe.success_time[rule & crossed]))
        if (rule & crossed).any()
        else None,
        "advance_crossed": int(crossed[adv].sum()),
        "advance_exits": int((probe.exit_time[adv] <= trial_time + 1e-6).sum()),
        "advance_max_y_between": float(np.max(probe.max_y_between[adv])),
        "advance_y_at_step": float(np.nanmax(y_at)) if np.isfinite(y_at).any() else None,
        "advance_reached_step": int(np.isfinite(y_at).sum()),
        "random_front_on_step": float(probe.front_on_step[rnd].mean()) if rnd.any() else None,
        "random_crossed": float(crossed[rnd].mean()) if rnd.any() else None,
        "hold_decisions_to_lift": dict(zip(ctl.ACTION_NAMES, to_lift, strict=True)),
        "best_hold_decisions": best,
        "hold_reward_first_two": dict(zip(ctl.ACTION_NAMES, early, strict=True)),
        "best_hold_reward": max(early[1:]),
        "temperature": temperature,
    }
    row["C1"] = row["advance_crossed"] == 0
    row["C2"] = row["rule_crossed"] == row["rule_cases"]
    row["C3"] = row["best_hold_reward"] >= temperature
    row["C4"] = (
        row["advance_exits"] == 0
        and row["advance_reached_step"] == int(adv.sum())
        and row["advance_y_at_step"] is not None
        and row["advance_y_at_step"] < RECENTRED
    )
    return row


def _share(x: float | None) -> str:
    return "–" if x is None else f"{x:.0%}"


def table(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    head = (
        "| variant | C1 | C2 | C3 | C4 | rule crossed | action-1 crossed | action-1 max |y| "
        "between / at step (m) | random: front up, all up | hold decisions to lift (a1..a7) "
        "| best reward in two held decisions (10⁻³ m²/s²) |"
    )
    lines = [head, "|---|---|---|---|---|---:|---:|---|---|---|---:|"]
    ok = {True: "yes", False: "no"}
    for r in rows:
        holds = " ".join("–" if h is None else str(h) for h in r["hold_decisions_to_lift"].values())
        at = r["advance_y_at_step"]
        lines.append(
            f"| {r['variant']} | {ok[r['C1']]} | {ok[r['C2']]} | {ok[r['C3']]} | {ok[r['C4']]} "
            f"| {r['rule_crossed']}/{r['rule_cases']} | {r['advance_crossed']} "
            f"| {r['advance_max_y_between']:.2f} / {'–' if at is None else f'{at:.2f}'} "
            f"| {_share(r['random_front_on_step'])}, {_share(r['random_crossed'])} | {holds} "
            f"| {r['best_hold_reward'] * 1e3:.1f} |"
        )
    return "\n".join(lines)


def feasibility(variants: list[Variant], plan: Plan, log=print) -> list[dict[str, Any]]:
    """Every check for every variant (one program per group of static settings)."""
    rows: list[dict[str, Any] | None] = [None] * len(variants)
    for group in group_variants(variants):
        for i, row in zip(group, run_group([variants[i] for i in group], plan, log), strict=True):
            rows[i] = row
    return rows  # type: ignore[return-value]


def _yaws(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"--yaws {text!r}: expected comma-separated degrees") from None
    if not values or not all(math.isfinite(v) and 0 <= v <= 90 for v in values):
        raise ValueError(f"--yaws {text!r}: every yaw must lie in [0, 90] degrees")
    return values


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = Parser(prog="python -m wheelleg_mjx.feasibility", description=__doc__.splitlines()[0])
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.NAME=VALUE",
        help="a parameter for every variant (as in train); repeatable",
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="SECTION.NAME=V1,V2,...",
        help="sweep a parameter; several --grid make a cartesian product",
    )
    p.add_argument(
        "--yaws",
        default="",
        help="comma-separated step yaws in degrees (default: 16 evenly spaced in [0, 15])",
    )
    p.add_argument("--one-side", action="store_true", help="the unmirrored track only")
    p.add_argument(
        "--random-runs",
        type=int,
        default=4,
        help="random-action trials per yaw and side (default 4)",
    )
    p.add_argument("--trial-time", type=float, default=40.0, help="seconds per trial (40)")
    p.add_argument("--hold", type=int, default=12, help="decisions of each held action (12)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=pathlib.Path, default=None, help="write the rows here")
    args = p.parse_args(argv)
    try:
        variants = make_variants(E.EnvConfig(), args.set, args.grid)
        yaws = _yaws(args.yaws) if args.yaws else Plan().yaws
    except ValueError as e:
        p.error(str(e))
    if not 0 <= args.random_runs <= 64:
        p.error(f"--random-runs must be in [0, 64], got {args.random_runs}")
    if not (math.isfinite(args.trial_time) and 1.0 <= args.trial_time <= 120.0):
        p.error(f"--trial-time must be in [1, 120] s, got {args.trial_time}")
    if not 1 <= args.hold <= 100:
        p.error(f"--hold must be in [1, 100], got {args.hold}")
    plan = Plan(
        yaws=yaws,
        mirrors=(False,) if args.one_side else (False, True),
        random_runs=args.random_runs,
        trial_time=args.trial_time,
        hold_decisions=args.hold,
        seed=args.seed,
    )
    rows = feasibility(variants, plan, log=lambda s: print(s, file=sys.stderr, flush=True))
    print(table(rows))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        meta = {"device": jax.devices()[0].device_kind, "plan": dataclasses.asdict(plan)}
        args.json.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
