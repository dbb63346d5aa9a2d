"""Evaluate a policy on the paper's obstacles: success, distance, time, eq. (4) reward, actions.

Paper section V: the greedy policy learned on the training track is tried, without learning,
on the training track at any step yaw, on a cylinder lying at 10°, 20° and 30°, and on a heap
of three beams. A *case* is one trial of one policy on one scene; it succeeds when every wheel
is beyond the obstacle (:func:`wheelleg_mjx.model.scenes.wheels_past_obstacle`) within the time
limit, without leaving the 0.5 m corridor or tipping over (:func:`wheelleg_mjx.env.trial_outcome`).
A failed case says how far it got: its stage, the furthest of the scene's crossing milestones
(:func:`wheelleg_mjx.model.scenes.stage_index`) reached at any decision, and where the chassis and
each wheel were when it ended.

    python -m wheelleg_mjx.evaluate --policy rule --scene training --yaw 0
    python -m wheelleg_mjx.evaluate --run runs/a --suite paper --json
    python -m wheelleg_mjx.evaluate --policy regular --scene cylinder --angle 20 --mirror

A single robot runs in C MuJoCo on the CPU (:class:`wheelleg_mjx.serial.SerialRobot`, the
trainer's own jitted control step), one case after another.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import pathlib
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wheelleg_mjx import configure_jax
from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx.cli import (
    Parser,
    add_set_flag,
    apply_overrides,
    max_trial_time_error,
)
from wheelleg_mjx.model import LEG_NAMES, scenes
from wheelleg_mjx.params import RobotParams
from wheelleg_mjx.policy import POLICY_FILENAME, Policy, load_policy
from wheelleg_mjx.serial import SerialRobot, StepInfo

SCENES = ("training", "cylinder", "beams", "step")  # the scenes with an obstacle to cross
BASELINES = ("regular", "random", "rule", "memoryless")
PAPER_YAWS = (0.0, 7.5, 15.0)  # deg: the training track's step, over its training range
PAPER_ANGLES = (10.0, 20.0, 30.0)  # deg: the cylinder's approach angles (paper V)
N_ACTIONS = len(ctl.ACTION_NAMES)

# A policy is called at every 300 ms decision with what the last one measured (None at the
# first) and the robot; it returns the physical action id to hold for the next decision.
Controller = Callable[[StepInfo | None, SerialRobot], int]


class UsageError(Exception):
    """Bad input: reported as one line, exit code 2."""


@dataclasses.dataclass(frozen=True)
class Case:
    """One trial to run: a scene of :func:`scenes.load_scene` with its options, and a seed."""

    scene: str
    options: tuple[tuple[str, Any], ...] = ()  # sorted (name, value) pairs of the scene's spec
    seed: int = 0  # the random policy's stream

    @classmethod
    def of(cls, scene: str, seed: int = 0, **options: Any) -> Case:
        case = cls(scene, tuple(sorted(options.items())), seed)
        case.spec()  # validate now: ValueError with what is allowed
        return case

    def spec(self, track: scenes.TrainingSpec | None = None) -> Any:
        """The scene's spec; the training track takes its other fields from ``track``."""
        if self.scene not in SCENES:
            raise ValueError(f"unknown scene {self.scene!r}; choose one of {', '.join(SCENES)}")
        options = dict(self.options)
        if self.scene == "training" and track is not None:
            options = {**dataclasses.asdict(track), **options}
        return scenes.make_spec(self.scene, **options)

    @property
    def label(self) -> str:
        """e.g. ``cylinder angle=20 mirror``."""
        words = [self.scene]
        for name, value in self.options:
            if name != "mirror":
                words.append(f"{name}={value:g}" if isinstance(value, float) else f"{name}={value}")
        return " ".join(words + (["mirror"] if dict(self.options).get("mirror") else []))

    @property
    def obstacle(self) -> str:
        """The obstacle, mirror side aside (one line per obstacle in Fig. 6)."""
        return " ".join(w for w in self.label.split() if w != "mirror")


def paper_suite(seed: int = 0) -> list[Case]:
    """The paper's obstacles (V, Fig. 6) on both mirror sides: the training track at
    :data:`PAPER_YAWS`, the cylinder at :data:`PAPER_ANGLES`, the beam heap."""
    cases = []
    for mirror in (False, True):
        cases += [Case.of("training", seed, yaw=y, mirror=mirror) for y in PAPER_YAWS]
        cases += [Case.of("cylinder", seed, angle=a, mirror=mirror) for a in PAPER_ANGLES]
        cases.append(Case.of("beams", seed, mirror=mirror))
    return cases


# ----------------------------------------------------------------------------- policies


def regular(info: StepInfo | None, robot: SerialRobot) -> int:
    """Always the paper's action 1, the regular mode (code id 0)."""
    return ctl.ADVANCE


class RandomPolicy:
    """Uniform over the seven actions at every decision, from its own seeded stream."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def __call__(self, info: StepInfo | None, robot: SerialRobot) -> int:
        return int(self.rng.integers(N_ACTIONS))


class Greedy:
    """A learned policy as the trainer's greedy evaluation runs it: action 1 until the robot
    has reached the start speed (IV-C), then eq. (3) on the filtered eq. (1) forces."""

    def __init__(self, policy: Policy, start_speed: float):
        self.policy, self.start_speed = policy, start_speed
        self.learning = False

    def __call__(self, info: StepInfo | None, robot: SerialRobot) -> int:
        if info is None:
            self.learning = False
            return ctl.ADVANCE
        self.learning = self.learning or float(robot.d.qvel[0]) >= self.start_speed
        return self.policy.act(info.fx, info.beta) if self.learning else ctl.ADVANCE


def baseline(name: str) -> Callable[[int], Controller]:
    """A factory ``seed -> controller`` of the named baseline (regular, random, rule,
    memoryless)."""
    from wheelleg_mjx.experiments import ForceRule

    factories: dict[str, Callable[[int], Controller]] = {
        "regular": lambda seed: regular,
        "random": RandomPolicy,
        "rule": lambda seed: ForceRule(),
        "memoryless": lambda seed: ForceRule(memory=False),
    }
    if name not in factories:
        raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(factories)}")
    return factories[name]


# ----------------------------------------------------------------------------- trained runs


def run_config(run: pathlib.Path) -> E.EnvConfig:
    """The environment a run trained in: a ``train`` run's config.json, or the ``config``
    of a ``reproduce`` folder's results.json."""
    from wheelleg_mjx import reproduce as R
    from wheelleg_mjx import train as T

    for name, read in (
        (T.CONFIG_FILE, lambda d: d),
        (R.RESULTS_FILE, lambda d: d["config"]),
    ):
        file = run / name
        if file.is_file():
            try:
                return T.TrainConfig.from_json(read(json.loads(file.read_text()))).env
            except (ValueError, KeyError, TypeError) as e:
                raise UsageError(f"--run {run}: unreadable {name} ({e})") from None
    raise UsageError(f"--run {run}: no {T.CONFIG_FILE} (train) or {R.RESULTS_FILE} (reproduce)")


def trained_env(run: pathlib.Path) -> E.EnvConfig:
    """The environment to evaluate ``run``'s policy in: :func:`run_config`, or the defaults
    for a folder holding only a policy.npz (``serial --out`` of an old version keeps no
    config). A policy is only meaningful in the state it was trained on (the force filter,
    the grid's scale and ν are in the config), so every evaluation of a run starts here."""
    if not any((run / f).is_file() for f in ("config.json", "results.json")):
        return E.EnvConfig()
    return run_config(run)


def checkpoint_steps(run: pathlib.Path) -> list[int]:
    """The chunks at which ``run`` saved a checkpoint, oldest first."""
    from wheelleg_mjx import train as T

    folder = run / T.CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    return sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and p.name.isdigit())


def checkpoint_policies(
    run: pathlib.Path, config: E.EnvConfig, step: int
) -> tuple[list[Policy], list[int]]:
    """The greedy policies of checkpoint ``step`` and their trial counts.

    One policy for a ``train`` run; one per run for a ``reproduce`` folder, whose checkpoints
    stack the runs along a leading axis.
    """
    import orbax.checkpoint as ocp

    from wheelleg_mjx import nrbf
    from wheelleg_mjx import train as T

    try:
        mngr = ocp.CheckpointManager((run / T.CHECKPOINT_DIR).resolve())
        saved = mngr.restore(step, args=ocp.args.StandardRestore())
    except Exception as e:  # orbax raises many kinds on a damaged folder
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UsageError(f"--run {run}: cannot read checkpoint {step} ({first[:160]})") from None
    weights = np.asarray(saved["weights"], np.float64)
    trials = np.asarray(saved["trials_done"]).reshape(-1)
    if weights.ndim == 2:
        weights = weights[None]
    lp = config.learner
    grid = nrbf.make_grid(lp.force_scale)
    centres, widths = np.asarray(grid.centres), np.asarray(grid.widths)
    try:
        policies = [Policy(w, centres, widths, lp.force_scale, lp.nu) for w in weights]
    except ValueError as e:
        raise UsageError(f"--run {run}: checkpoint {step}: {e}") from None
    return policies, [int(t) for t in trials]


def initial_policy(config: E.EnvConfig) -> Policy:
    """The greedy policy of a run before its first trial (``learner.initial_q``)."""
    from wheelleg_mjx import nrbf

    lp = config.learner
    grid = nrbf.make_grid(lp.force_scale)
    w = np.asarray(E.initial_weights(config, grid.centres.shape[0]))
    return Policy(w, np.asarray(grid.centres), np.asarray(grid.widths), lp.force_scale, lp.nu)


def run_policy(run: pathlib.Path) -> Policy:
    """A run's learned policy: its policy.npz, else its latest checkpoint (first run of a
    ``reproduce`` folder)."""
    if (run / POLICY_FILENAME).is_file():
        try:
            return load_policy(run)
        except ValueError as e:
            raise UsageError(f"--run {run}: {e}") from None
    steps = checkpoint_steps(run)
    if not steps:
        raise UsageError(f"--run {run}: neither {POLICY_FILENAME} nor a checkpoint there")
    return checkpoint_policies(run, run_config(run), steps[-1])[0][0]


# ----------------------------------------------------------------------------- one trial


def stage_fields(
    spec: Any, stage: int, wheel_pos: Any, qpos: Any, p: RobotParams
) -> dict[str, Any]:
    """A case's ``stage`` (:func:`wheelleg_mjx.model.scenes.stage_record`: the furthest
    crossing milestone reached at any decision) and ``end``: the chassis position ``x_m``,
    ``y_m`` (m) and each wheel's place (:func:`wheelleg_mjx.model.scenes.wheel_zones`) when
    the trial ended. ``wheel_pos`` ``[4, 3]`` and ``qpos`` at the end."""
    zones = scenes.zone_names(spec)
    where = scenes.wheel_zones(spec, np.asarray(wheel_pos, np.float64), p)
    return {
        "stage": scenes.stage_record(spec, stage),
        "end": {
            "x_m": float(qpos[0]),
            "y_m": float(qpos[1]),
            "wheels": {leg: zones[int(z)] for leg, z in zip(LEG_NAMES, where, strict=True)},
        },
    }


class _Arrays(NamedTuple):
    """The fields of a C MjData that :func:`wheelleg_mjx.env.trial_outcome` reads."""

    qpos: Any
    qvel: Any
    act: Any
    xpos: Any


@functools.lru_cache(maxsize=16)
def scene_robot(config: E.EnvConfig, spec: Any) -> tuple[E.Env, SerialRobot, Any]:
    """The environment of scene ``spec``, its C-MuJoCo robot and its jitted trial rules.

    Cached: each (config, scene) is compiled once per process; the robot is reset per trial.
    """
    env = E.make_env(config, scene=spec)
    outcome = jax.jit(lambda state: E.trial_outcome(env, state))
    return env, SerialRobot(env.mj_model, config), outcome


class Evaluator:
    """Runs cases in C MuJoCo, one after another, with one environment config."""

    def __init__(self, config: E.EnvConfig | None = None):
        self.config = config or E.EnvConfig()

    def robot(self, case: Case) -> tuple[E.Env, SerialRobot, Any]:
        """:func:`scene_robot` of ``case``'s scene."""
        return scene_robot(self.config, case.spec(self.config.track))

    def run(
        self,
        controller: Controller,
        case: Case,
        on_step: Callable[[SerialRobot], None] | None = None,
        on_decision: Callable[[SerialRobot, int], None] | None = None,
    ) -> dict[str, Any]:
        """One trial of ``controller`` on ``case``: the JSON object of :func:`evaluate`.

        ``on_step(robot)`` runs after every physics step, ``on_decision(robot, action)``
        before every decision (for the renderer).
        """
        env, robot, outcome_of = self.robot(case)
        cfg, lp = self.config, self.config.learner
        spec, wheels = case.spec(cfg.track), np.array(env.ix.wheel_body)
        robot.reset()
        x0 = float(robot.d.qpos[0])
        counts = np.zeros(N_ACTIONS, int)
        rewards: list[float] = []
        info, t, outcome, stage = None, 0.0, E.RUNNING, 0
        start = time.perf_counter()
        for _ in range(cfg.decisions_per_trial):
            action = int(controller(info, robot))
            if on_decision is not None:
                on_decision(robot, action)
            counts[action] += 1
            info = robot.decide(action, on_step=on_step)
            rewards.append(info.reward)
            t += lp.decision_period
            d = robot.d
            stage = max(stage, int(scenes.stage_index(spec, d.xpos[wheels], cfg.robot)))
            state = E.EnvState(
                data=_Arrays(d.qpos, d.qvel, d.act, d.xpos),
                carry=None,
                yaw=jnp.float32(0.0),  # unused: the scene's spec holds the obstacle's pose
                time=jnp.float32(t),
                learning=jnp.asarray(True),
                outcome=jnp.int32(E.RUNNING),
            )
            outcome = int(outcome_of(state))
            if outcome != E.RUNNING:
                break
        outcome = E.TIMEOUT if outcome == E.RUNNING else outcome
        return {
            "case": case.label,
            "scene": case.scene,
            "options": dict(case.options),
            "seed": case.seed,
            "success": outcome == E.SUCCESS,
            "outcome": E.OUTCOME_NAMES[outcome],
            "distance_m": float(robot.d.qpos[0]) - x0,
            "time_s": round(t, 6),
            "mean_reward": float(np.mean(rewards)),
            "actions": counts.tolist(),
            **stage_fields(spec, stage, robot.d.xpos[wheels], robot.d.qpos, cfg.robot),
            "wall_s": time.perf_counter() - start,
        }


def evaluate(
    factory: Callable[[int], Controller],
    cases: Sequence[Case],
    config: E.EnvConfig | None = None,
    evaluator: Evaluator | None = None,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Run a fresh controller ``factory(case.seed)`` on every case, one after another.

    Each result: ``case``, ``scene``, ``options``, ``seed``, ``success`` (every wheel beyond
    the obstacle in time, within the corridor, upright), ``outcome`` (success, lateral,
    tipped, timeout, blowup), ``distance_m`` (chassis x gained), ``time_s`` (simulated time
    until the trial ended), ``mean_reward`` (eq. (4), m²/s², over all its decisions),
    ``actions`` ``[7]`` (decisions per physical action, paper's actions 1..7), ``stage``
    and ``end`` (:func:`stage_fields`: the furthest crossing milestone reached, and where the
    chassis and each wheel were when the trial ended), ``wall_s``.
    """
    evaluator = evaluator or Evaluator(config)
    results = []
    for case in cases:
        r = evaluator.run(factory(case.seed), case)
        results.append(r)
        if log is not None:
            log(f"  {case.label}: {r['outcome']} after {r['time_s']:.1f} s ({r['wall_s']:.0f} s)")
    return results


# ----------------------------------------------------------------------------- many trials in MJX


class _Tally(NamedTuple):
    """Per robot, what a batched evaluation adds up while its trial runs."""

    counts: jax.Array  # [B, 7] decisions per physical action
    reward: jax.Array  # [B] sum of the decisions' eq. (4) rewards
    decisions: jax.Array  # [B] decisions taken
    x: jax.Array  # [B] chassis x after the last decision (m)
    y: jax.Array  # [B] chassis y after the last decision (m)
    wheels: jax.Array  # [B, 4, 3] wheel centres after the last decision (m)
    stage: jax.Array  # [B] int32: the furthest crossing milestone reached (scenes.stage_index)
    ended_at: jax.Array  # [B] trial time at the end (s)


def _program_key(case: Case, config: E.EnvConfig) -> Any:
    """Cases with equal keys share one MJX program: a training track of one mirror side
    (the step's yaw is traced), or one scene of another kind."""
    spec = case.spec(config.track)
    return dataclasses.replace(spec, yaw=0.0) if case.scene == "training" else spec


KINDS = (*BASELINES, "learned")  # the policies of the batched path, by id


@functools.lru_cache(maxsize=16)
def _mjx_trials(config: E.EnvConfig, key_spec: Any):
    """A jitted batch of trials, one scene program for every policy kind:
    ``(kinds [B], yaws [B], keys [B, 2], weights [B, N, 7], centres, widths) -> (tally,
    outcomes [B])``, vmapping :func:`wheelleg_mjx.env.reset` and
    :func:`wheelleg_mjx.env.decide` over the robots; ``kinds`` index :data:`KINDS`."""
    from wheelleg_mjx import nrbf
    from wheelleg_mjx.experiments import NO_REAR, force_rule

    if isinstance(key_spec, scenes.TrainingSpec):
        env = E.make_env(dataclasses.replace(config, track=key_spec))
    else:
        env = E.make_env(config, scene=key_spec)
    lp, n = config.learner, config.decisions_per_trial
    pivot, wheel_body = env.ix.pivot_q, np.array(env.ix.wheel_body)
    training = isinstance(key_spec, scenes.TrainingSpec)

    def stage_now(wheels, yaw):
        """[] the milestone of one robot now; a training track's step at the robot's yaw."""
        return scenes.stage_index(
            key_spec, wheels, config.robot, xp=jnp, yaw=yaw if training else None
        ).astype(jnp.int32)

    regular_id, random_id, rule_id, memoryless_id, _ = range(len(KINDS))

    def act(k, kinds, keys, states, rear, weights, grid):
        """Every robot's action under its own policy kind (all computed, one selected)."""
        fx, beta = states.carry.fx, states.data.qpos[:, pivot]

        def one(kind, key, f, bt, learning, r, w):
            rand = jax.random.randint(jax.random.fold_in(key, k), (), 0, N_ACTIONS)
            # ForceRule: action 1 at the first decision, then force_rule with its memory; the
            # memoryless rule is the same, its memory never kept (r stays NO_REAR, below)
            rule, new_r = force_rule(f, bt, r, xp=jnp)
            rule = jnp.where(k == 0, ctl.ADVANCE, rule)
            new_r = jnp.where(k == 0, NO_REAR, new_r)
            _, greedy, _, _ = nrbf.select_actions(
                lp, grid, w, f[None], bt[None], learning[None], key, jnp.float32(0.0)
            )
            a = jnp.select(
                [
                    kind == regular_id,
                    kind == random_id,
                    (kind == rule_id) | (kind == memoryless_id),
                ],
                [ctl.ADVANCE, rand, rule],
                greedy[0],
            )
            return a.astype(jnp.int32), jnp.where(kind == rule_id, new_r, NO_REAR)

        return jax.vmap(one)(kinds, keys, fx, beta, states.learning, rear, weights)

    def trials(kinds, yaws, keys, weights, centres, widths):
        grid = nrbf.Grid(centres, widths)
        states = jax.vmap(E.reset, in_axes=(None, 0))(env, yaws)
        b = yaws.shape[0]
        tally = _Tally(
            counts=jnp.zeros((b, N_ACTIONS), jnp.int32),
            reward=jnp.zeros(b, jnp.float32),
            decisions=jnp.zeros(b, jnp.int32),
            x=states.data.qpos[:, 0],
            y=states.data.qpos[:, 1],
            wheels=states.data.xpos[:, wheel_body],
            stage=jnp.zeros(b, jnp.int32),
            ended_at=jnp.full(b, lp.max_trial_time, jnp.float32),
        )

        def decision(carry, k):
            states, rear, tally = carry
            a, rear = act(k, kinds, keys, states, rear, weights, grid)
            active = states.outcome == E.RUNNING
            new, dec = jax.vmap(E.decide, in_axes=(None, 0, 0))(env, states, a)
            ended = active & (new.outcome != E.RUNNING)
            wheels = new.data.xpos[:, wheel_body]
            stage = jnp.maximum(tally.stage, jax.vmap(stage_now)(wheels, yaws))
            tally = _Tally(
                counts=tally.counts + (active[:, None] & (a[:, None] == jnp.arange(N_ACTIONS))),
                reward=tally.reward + jnp.where(active, dec.reward, 0.0),
                decisions=tally.decisions + active,
                x=jnp.where(active, new.data.qpos[:, 0], tally.x),
                y=jnp.where(active, new.data.qpos[:, 1], tally.y),
                wheels=jnp.where(active[:, None, None], wheels, tally.wheels),
                stage=jnp.where(active, stage, tally.stage),
                ended_at=jnp.where(ended, new.time, tally.ended_at),
            )
            return (new, rear, tally), None

        rear0 = jnp.full(b, NO_REAR, jnp.int32)
        (states, _, tally), _ = jax.lax.scan(decision, (states, rear0, tally), jnp.arange(n))
        return tally, states.outcome

    return env, jax.jit(trials)


def evaluate_mjx(
    kinds: Sequence[str],
    cases: Sequence[Case],
    config: E.EnvConfig | None = None,
    policies: Sequence[Policy | None] | None = None,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """:func:`evaluate` for many robots at once in MJX (on the GPU where JAX finds one).

    Robot i runs policy ``kinds[i]`` (a baseline, regular, random or rule, or ``learned``
    with the greedy ``policies[i]``; learned policies of one grid) on ``cases[i]``. All the
    robots of one training-track side share one program, each with its own step yaw and
    policy; every other scene is a program of its own. The random baseline draws from JAX
    keys, not the C path's NumPy stream. The result fields are :func:`evaluate`'s.
    """
    config = config or E.EnvConfig()
    policies = list(policies) if policies is not None else [None] * len(cases)
    if not (len(kinds) == len(cases) == len(policies)):
        raise ValueError("one policy kind (and one policy or None) per case")
    for kind, policy in zip(kinds, policies, strict=True):
        if kind not in KINDS or (kind == "learned") != (policy is not None):
            raise ValueError(f"kind {kind!r}: one of {', '.join(KINDS)}; a policy with learned")
    groups: dict[Any, list[int]] = {}
    for i, case in enumerate(cases):
        groups.setdefault(_program_key(case, config), []).append(i)
    ref = next((p for p in policies if p is not None), None) or initial_policy(config)
    centres, widths = jnp.asarray(ref.centres, jnp.float32), jnp.asarray(ref.widths, jnp.float32)
    zero = np.zeros(ref.weights.shape)
    results: list[dict[str, Any] | None] = [None] * len(cases)
    for key_spec, idx in groups.items():
        env, trials = _mjx_trials(config, key_spec)
        kind_ids = jnp.asarray([KINDS.index(kinds[i]) for i in idx], jnp.int32)
        yaws = jnp.asarray([dict(cases[i].options).get("yaw", 0.0) for i in idx], jnp.float32)
        keys = jnp.stack([jax.random.PRNGKey(cases[i].seed) for i in idx])
        w = [zero if policies[i] is None else policies[i].weights for i in idx]
        weights = jnp.asarray(np.stack(w), jnp.float32)
        x0 = float(env.home_qpos[0])
        start = time.perf_counter()
        out = trials(kind_ids, yaws, keys, weights, centres, widths)
        tally, outcomes = jax.block_until_ready(out)
        wall = time.perf_counter() - start
        tally, outcomes = jax.tree.map(np.asarray, tally), np.asarray(outcomes)
        for j, i in enumerate(idx):
            o = int(outcomes[j]) if outcomes[j] != E.RUNNING else E.TIMEOUT
            case = cases[i]
            results[i] = {
                "case": case.label,
                "scene": case.scene,
                "options": dict(case.options),
                "seed": case.seed,
                "success": o == E.SUCCESS,
                "outcome": E.OUTCOME_NAMES[o],
                "distance_m": float(tally.x[j]) - x0,
                "time_s": round(float(tally.ended_at[j]), 6),
                "mean_reward": float(tally.reward[j]) / max(int(tally.decisions[j]), 1),
                "actions": [int(c) for c in tally.counts[j]],
                **stage_fields(
                    case.spec(config.track),
                    int(tally.stage[j]),
                    tally.wheels[j],
                    (tally.x[j], tally.y[j]),
                    config.robot,
                ),
                "wall_s": wall / len(idx),
            }
        if log is not None:
            log(f"  {len(idx)} robots on {cases[idx[0]].obstacle}: {wall:.1f} s (with compile)")
    return results  # type: ignore[return-value]


def table(results: Sequence[dict[str, Any]], policy: str) -> str:
    """The results as a fixed-width text table, one row per case, and the success count."""
    head = ("case", "success", "outcome", "stage", "distance", "time", "reward", "actions 1..7")
    rows = [
        (
            r["case"],
            "yes" if r["success"] else "no",
            r["outcome"],
            f"{r['stage']['index']}/{r['stage']['of']} {r['stage']['name']}",
            f"{r['distance_m']:.2f} m",
            f"{r['time_s']:.1f} s",
            f"{r['mean_reward']:.4f}",
            " ".join(str(c) for c in r["actions"]),
        )
        for r in results
    ]
    widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
    fmt = lambda row: "  ".join(  # noqa: E731
        f"{x:<{w}}" if i in (0, 2, 3, 7) else f"{x:>{w}}"
        for i, (x, w) in enumerate(zip(row, widths, strict=True))
    )
    wins = sum(r["success"] for r in results)
    lines = [f"policy: {policy}", *(fmt(row).rstrip() for row in (head, *rows))]
    lines.append(f"{wins}/{len(results)} cases crossed (mean reward in m²/s², eq. (4))")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- the CLI


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return v


def add_policy_flags(p: argparse.ArgumentParser) -> None:
    """``--run DIR`` or ``--policy regular|random|rule|memoryless`` (one of them)."""
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument(
        "--run",
        type=pathlib.Path,
        metavar="DIR",
        help="a trained run: its policy.npz, else its latest checkpoint; the run's config "
        "(robot, controller) is used",
    )
    g.add_argument(
        "--policy",
        choices=BASELINES,
        help="a baseline: regular (always action 1), random (uniform over the seven), rule "
        "(the hand-written eq. (1) rule of wheelleg_mjx.experiments), memoryless (the same "
        "rule without its memory: a function of the eq. (7) state alone, as a learned policy is)",
    )


def add_scene_flags(p: argparse.ArgumentParser, suite: bool = True) -> None:
    """``--scene`` and its options (``--yaw``, ``--angle``, ``--height``, ``--mirror``)."""
    if suite:
        p.add_argument(
            "--suite",
            choices=("paper",),
            help="paper: the training track at yaws "
            f"{', '.join(f'{y:g}' for y in PAPER_YAWS)}°, the cylinder at "
            f"{', '.join(f'{a:g}' for a in PAPER_ANGLES)}° and the beam heap, both mirror sides",
        )
    p.add_argument("--scene", choices=SCENES, help="one scene (with the options below)")
    p.add_argument("--yaw", type=_finite, help="step yaw in degrees (training, step)")
    p.add_argument("--angle", type=_finite, help="approach angle in degrees (cylinder)")
    p.add_argument("--height", type=_finite, help="obstacle height in metres")
    p.add_argument("--mirror", action="store_true", help="the scene's mirror image")


def cases_from_flags(args: argparse.Namespace, seeds: int = 1) -> list[Case]:
    """The cases the scene flags name, once per seed; UsageError on a bad combination."""
    options = {k: v for k in ("yaw", "angle", "height") if (v := getattr(args, k)) is not None}
    if args.mirror:
        options["mirror"] = True
    suite = getattr(args, "suite", None)
    if suite is not None:
        if args.scene is not None or options:
            raise UsageError("--suite takes no --scene, --yaw, --angle, --height or --mirror")
        return [c for s in range(seeds) for c in paper_suite(seed=s)]
    if args.scene is None:
        raise UsageError("give --scene (training, cylinder, beams, step) or --suite paper")
    try:
        return [Case.of(args.scene, s, **options) for s in range(seeds)]
    except ValueError as e:
        raise UsageError(str(e).replace("scene ", "--scene ", 1)) from None


def controller_from_flags(
    args: argparse.Namespace,
) -> tuple[Callable[[int], Controller], E.EnvConfig, str]:
    """The controller factory, the environment config and a name, from the policy flags."""
    if args.run is not None:
        policy = run_policy(args.run)
        config = trained_env(args.run)
        start = config.learner.start_speed
        return (lambda seed: Greedy(policy, start)), config, f"learned ({args.run})"
    return baseline(args.policy), E.EnvConfig(), args.policy


def _parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="python -m wheelleg_mjx.evaluate",
        description="Evaluate a policy on the paper's obstacles in C MuJoCo (one robot on "
        "the CPU): success, distance gained, time, mean eq. (4) reward, actions used.",
    )
    add_policy_flags(p)
    add_scene_flags(p)
    p.add_argument(
        "--seeds", type=int, default=1, help="trials per case, seeds 0..N-1 (random policy)"
    )
    p.add_argument(
        "--max-trial-time",
        type=float,
        default=None,
        help="seconds before a trial ends as a time-out (default: learner.eval_trial_time, 60 s)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per case, no table")
    p.add_argument(
        "--backend",
        choices=("mujoco", "mjx"),
        default="mujoco",
        help="mujoco: one robot after another in C MuJoCo on the CPU (default); mjx: all the "
        "cases at once in MJX, on the GPU where JAX finds one",
    )
    add_set_flag(p)
    return p


def evaluation_config(config: E.EnvConfig, seconds: float | None = None) -> E.EnvConfig:
    """``config`` with the trials of a greedy evaluation: ``seconds`` long, by default its
    ``learner.eval_trial_time`` (60 s) rather than the training trials' ``max_trial_time``."""
    lp = config.learner
    lp = dataclasses.replace(lp, max_trial_time=lp.eval_trial_time if seconds is None else seconds)
    return dataclasses.replace(config, learner=lp)


def config_with_flags(config: E.EnvConfig, args: argparse.Namespace) -> E.EnvConfig:
    """``config`` with ``--set`` and ``--max-trial-time`` applied; UsageError on a bad value."""
    try:
        config = apply_overrides(config, args.set)
        if args.max_trial_time is not None:
            if (problem := max_trial_time_error(args.max_trial_time)) is not None:
                raise UsageError(problem)
        config = evaluation_config(config, args.max_trial_time)
    except ValueError as e:
        raise UsageError(str(e)) from None
    return config


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = _parser()
    args = p.parse_args(argv)
    try:
        if args.seeds <= 0:
            raise UsageError(f"--seeds must be a positive integer, got {args.seeds}")
        cases = cases_from_flags(args, args.seeds)
        factory, config, name = controller_from_flags(args)
        config = config_with_flags(config, args)
    except UsageError as e:
        p.error(str(e))
    log = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    if args.backend == "mjx":
        policies = [None if args.run is None else run_policy(args.run)] * len(cases)
        kinds = [args.policy or "learned"] * len(cases)
        results = evaluate_mjx(kinds, cases, config, policies, log=log)
    else:
        results = evaluate(factory, cases, config, log=log)
    if args.json:
        for r in results:
            print(json.dumps({"policy": name, **r}))
    else:
        print(table(results, name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
