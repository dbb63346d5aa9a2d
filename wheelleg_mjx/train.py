"""Q-learning across hundreds of MJX robots: the jitted training round, the loop and the CLI.

The jitted core is a round of parallel trials: B robots start at the home pose, each before a
step of its own random yaw, and run one trial each (``lax.scan`` over 300 ms decisions, each a
``lax.scan`` over 1 ms physics steps). Robots whose trial ends early are parked (masked) until
the round ends; the trial count that drives α counts completed trials. A round is scanned
``rounds_per_call`` times inside one jitted call; a thin Python loop around it reports progress,
evaluates the greedy policy, writes metrics and orbax checkpoints, and can resume.

Batching rule for the shared weights: see :func:`wheelleg_mjx.nrbf.batched_increment`.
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
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wheelleg_mjx import env as E
from wheelleg_mjx import nrbf
from wheelleg_mjx.cli import (
    Parser,
    add_learner_flags,
    add_set_flag,
    env_config_from_flags,
    learner_flags_error,
)
from wheelleg_mjx.params import LearnerParams

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
CHECKPOINT_DIR = "checkpoints"


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run: the environment, the batch and how long to train."""

    env: E.EnvConfig = E.EnvConfig()
    num_envs: int = 256
    trials: int = 500
    seed: int = 0
    rounds_per_call: int = 1
    eval_every: int = 0  # rounds between greedy evaluations; 0: only at the end
    checkpoint_every: int = 1  # rounds between checkpoints

    def __post_init__(self):
        for name in ("num_envs", "trials", "rounds_per_call", "checkpoint_every"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.eval_every < 0:
            raise ValueError(f"eval_every must be >= 0, got {self.eval_every!r}")
        lp = self.env.learner
        if not (math.isfinite(lp.temperature) and lp.temperature >= 0):
            raise ValueError(f"temperature must be >= 0 (0: greedy), got {lp.temperature!r}")
        if not (math.isfinite(lp.max_trial_time) and lp.max_trial_time > 0):
            raise ValueError(f"max trial time must be positive, got {lp.max_trial_time!r}")

    @property
    def rounds(self) -> int:
        """Rounds needed for at least ``trials`` trials, in whole calls."""
        calls = math.ceil(self.trials / (self.num_envs * self.rounds_per_call))
        return calls * self.rounds_per_call

    @property
    def physics_steps_per_round(self) -> int:
        """Physics steps of one round: every robot runs the full trial length."""
        return self.num_envs * self.env.physics_steps_per_trial

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrainConfig:
        from wheelleg_mjx.model.scenes import TrainingSpec
        from wheelleg_mjx.params import ControlParams, RobotParams

        e = d["env"]
        env = E.EnvConfig(
            robot=RobotParams(**e["robot"]),
            control=ControlParams(**e["control"]),
            learner=LearnerParams(**e["learner"]),
            track=TrainingSpec(**e["track"]),
            yaw_max=e["yaw_max"],
        )
        return cls(**{**{k: v for k, v in d.items() if k != "env"}, "env": env})


class TrainState(NamedTuple):
    """What a run carries from round to round (and what a checkpoint holds)."""

    weights: jax.Array  # [375, 7] NRBF weights
    opt_state: Any  # optax state (the injected learning rate α)
    trials_done: jax.Array  # [] int32, completed trials
    key: jax.Array  # PRNG key
    round: jax.Array  # [] int32, rounds completed


class RoundMetrics(NamedTuple):
    """Counts and sums of one round (summed over robots and decisions)."""

    trials: jax.Array
    outcomes: jax.Array  # [6] trials ended per outcome (env.OUTCOME_NAMES)
    reward_sum: jax.Array  # sum of eq. (4) rewards over learning decisions
    updates: jax.Array  # learning decisions (transitions that updated the weights)
    action_counts: jax.Array  # [7] physical actions taken in learning decisions
    free_action_counts: jax.Array  # [7] the same, where no wheel touched an obstacle
    switches: jax.Array  # learning decisions whose action differs from the robot's previous one
    progress_sum: jax.Array  # sum over robots of the furthest x reached (m)
    alpha: jax.Array  # α at the end of the round
    final_outcomes: jax.Array  # [B] int32, how each robot's trial ended (env.OUTCOME_NAMES)


class Trainer(NamedTuple):
    config: TrainConfig
    env: E.Env
    grid: nrbf.Grid
    optimizer: Any
    rollout: Any  # (ts, states, temperature, learn) -> (ts, states, metrics), one round
    reset: Any  # (yaws [B]) -> batched EnvState at the start of a trial
    run_rounds: Any  # (ts, temperature, learn, evaluate) -> (ts, metrics [rounds_per_call])


def evaluation_yaws(yaw_max: float, num_envs: int) -> np.ndarray:
    """The step yaws of a greedy evaluation round: ``num_envs`` evenly spaced in [0, yaw_max]."""
    return np.linspace(0.0, yaw_max, num_envs, dtype=np.float32)


def init_train_state(trainer: Trainer, seed: int) -> TrainState:
    weights = E.initial_weights(trainer.env.config, trainer.grid.centres.shape[0])
    return TrainState(
        weights=weights,
        opt_state=trainer.optimizer.init(weights),
        trials_done=jnp.zeros((), jnp.int32),
        key=jax.random.PRNGKey(seed),
        round=jnp.zeros((), jnp.int32),
    )


class _Progress:
    """Prints progress inside a long round (called from the jitted scan after every decision).

    A line is printed for a round's first and last decision and otherwise at most every
    ``interval`` seconds of wall time, so that a slow CPU round shows life within seconds and a
    fast GPU round does not flood the log. Under a ``vmap`` over ``group`` independent runs
    (:mod:`wheelleg_mjx.reproduce`) the callback runs once per run and decision; the calls of
    one decision are summed into one line.
    """

    def __init__(self, interval: float = 10.0) -> None:
        self.group = 1
        self.interval = interval
        self._k, self._calls, self._running = -1, 0, 0
        self._last = -math.inf  # wall time of the last line

    def __call__(self, k, n, running) -> None:
        if int(k) != self._k:
            self._k, self._calls, self._running = int(k), 0, 0
        self._calls += 1
        self._running += int(running)
        if self._calls < self.group:
            return
        now = time.perf_counter()
        if int(k) in (1, int(n)) or now - self._last >= self.interval:
            self._last = now
            print(
                f"  ... decision {int(k)}/{int(n)} of the round, "
                f"{self._running} robots still running",
                file=sys.stderr,
                flush=True,
            )


PROGRESS = _Progress()


def _count_actions(mask: jax.Array, actions: jax.Array) -> jax.Array:
    """[7] int: how many of the masked robots took each physical action."""
    return jnp.sum(mask[:, None] & (actions[:, None] == jnp.arange(7)), 0)


def _park(env: E.Env, state: E.EnvState, home: E.EnvState) -> E.EnvState:
    """A robot whose trial has ended waits at home (masked) until the round ends."""
    done = state.outcome != E.RUNNING  # [B]

    def pick(h, s):
        return jnp.where(done.reshape(done.shape + (1,) * (s.ndim - done.ndim)), h, s)

    parked = jax.tree.map(pick, home, state)
    return parked._replace(outcome=state.outcome)


def make_trainer(config: TrainConfig) -> Trainer:
    """Build the environment, the NRBF grid, the optimizer and the jitted round functions.

    Trainers are cached by what shapes the program (environment, batch, rounds per call), so
    runs that differ only in their length, seed or output folder share one compilation.
    """
    return _make_trainer(config.env, config.num_envs, config.rounds_per_call)._replace(
        config=config
    )


@functools.lru_cache(maxsize=4)
def _make_trainer(env_config: E.EnvConfig, num_envs: int, rounds_per_call: int) -> Trainer:
    config = TrainConfig(env=env_config, num_envs=num_envs, rounds_per_call=rounds_per_call)
    env = E.make_env(config.env)
    lp = env.config.learner
    grid = nrbf.make_grid(lp.force_scale)
    optimizer = nrbf.make_optimizer(lp)
    b = config.num_envs
    pivot_q = env.ix.pivot_q

    def rollout(ts: TrainState, states: E.EnvState, temperature, learn):
        """One round from the given robot states: decisions until every trial has ended."""
        home = jax.vmap(E.reset, in_axes=(None, 0))(env, states.yaw)
        key, k_act = jax.random.split(ts.key)

        def decision(carry, k):
            w, opt_state, trials_done, states, best_x, m, prev_a, hold = carry
            beta = states.data.qpos[:, pivot_q]
            k_dec = jax.random.fold_in(k_act, k)
            a_sym, a_phys, s, q = nrbf.select_actions(
                lp, grid, w, states.carry.fx, beta, states.learning, k_dec, temperature
            )
            a_sym, a_phys, hold = nrbf.persist(
                lp, a_sym, a_phys, beta, prev_a, hold, states.learning, temperature
            )
            active = states.outcome == E.RUNNING
            free = ~jax.vmap(E.touching_obstacle, in_axes=(None, 0))(env, states.data)
            new_states, dec = jax.vmap(E.decide, in_axes=(None, 0, 0))(env, states, a_phys)
            valid = active & states.learning & (new_states.outcome != E.BLOWUP)
            new_w, new_opt = nrbf.q_learning_step(
                lp,
                grid,
                optimizer,
                w,
                opt_state,
                trials_done,
                s,
                q,
                a_sym,
                dec.reward,
                dec.fx,
                dec.beta,
                dec.terminal,
                valid,
                dec.end_value,
            )
            w = jnp.where(learn, new_w, w)
            opt_state = jax.tree.map(lambda n, o: jnp.where(learn, n, o), new_opt, opt_state)
            ended = active & (new_states.outcome != E.RUNNING)
            trials_done = trials_done + jnp.sum(ended).astype(jnp.int32)
            x = new_states.data.qpos[:, 0]
            m = m._replace(
                outcomes=m.outcomes
                + jnp.sum(ended[:, None] & (new_states.outcome[:, None] == jnp.arange(6)), 0),
                reward_sum=m.reward_sum + jnp.sum(jnp.where(valid, dec.reward, 0.0)),
                updates=m.updates + jnp.sum(valid),
                action_counts=m.action_counts + _count_actions(valid, a_phys),
                free_action_counts=m.free_action_counts + _count_actions(valid & free, a_phys),
                switches=m.switches + jnp.sum(valid & (a_phys != prev_a)),
            )
            best_x = jnp.where(active & jnp.isfinite(x), jnp.maximum(best_x, x), best_x)
            new_states = _park(env, new_states, home)
            running = jnp.sum(new_states.outcome == E.RUNNING)
            jax.debug.callback(PROGRESS, k + 1, n, running)
            prev_a = jnp.where(new_states.outcome == E.RUNNING, a_phys, -1)
            return (w, opt_state, trials_done, new_states, best_x, m, prev_a, hold), None

        n = env.config.decisions_per_trial
        m0 = RoundMetrics(
            trials=jnp.asarray(b, jnp.int32),
            outcomes=jnp.zeros(6, jnp.int32),
            reward_sum=jnp.zeros((), jnp.float32),
            updates=jnp.zeros((), jnp.int32),
            action_counts=jnp.zeros(7, jnp.int32),
            free_action_counts=jnp.zeros(7, jnp.int32),
            switches=jnp.zeros((), jnp.int32),
            progress_sum=jnp.zeros((), jnp.float32),
            alpha=jnp.zeros((), jnp.float32),
            final_outcomes=jnp.zeros(b, jnp.int32),
        )
        best_x = jnp.zeros(b, jnp.float32)
        prev_a = jnp.full(b, -1, jnp.int32)
        hold = jnp.zeros(b, jnp.int32)
        carry = (ts.weights, ts.opt_state, ts.trials_done, states, best_x, m0, prev_a, hold)
        (w, opt_state, trials_done, states, best_x, m, _, _), _ = jax.lax.scan(
            decision, carry, jnp.arange(n)
        )
        timeouts = jnp.sum(states.outcome == E.RUNNING).astype(jnp.int32)
        trials_done = trials_done + timeouts
        m = m._replace(
            outcomes=m.outcomes.at[E.TIMEOUT].add(timeouts),
            progress_sum=jnp.sum(best_x),
            final_outcomes=jnp.where(states.outcome == E.RUNNING, E.TIMEOUT, states.outcome),
            alpha=nrbf.alpha_schedule(lp)(trials_done).astype(jnp.float32),
        )
        ts = TrainState(w, opt_state, trials_done, key, ts.round + 1)
        return ts, states, m

    def one_round(ts: TrainState, temperature, learn, evaluate):
        key, k_yaw = jax.random.split(ts.key)
        drawn = jax.random.uniform(k_yaw, (b,), minval=0.0, maxval=env.config.yaw_max)
        even = jnp.asarray(evaluation_yaws(env.config.yaw_max, b))
        yaws = jnp.where(evaluate, even, drawn)
        states = jax.vmap(E.reset, in_axes=(None, 0))(env, yaws)
        ts, _, m = rollout(ts._replace(key=key), states, temperature, learn)
        return ts, m

    def run_rounds(ts: TrainState, temperature, learn, evaluate):
        def body(ts, _):
            return one_round(ts, temperature, learn, evaluate)

        return jax.lax.scan(body, ts, None, length=config.rounds_per_call)

    return Trainer(
        config=config,
        env=env,
        grid=grid,
        optimizer=optimizer,
        rollout=jax.jit(rollout),
        reset=jax.jit(jax.vmap(functools.partial(E.reset, env))),
        run_rounds=jax.jit(run_rounds),
    )


# ----------------------------------------------------------------------------- the run loop

_COMPILED: dict[int, Any] = {}


def compiled_rounds(trainer: Trainer, ts: TrainState) -> Any:
    """``trainer.run_rounds`` compiled ahead of time, once per program, so that compile time
    is measured apart from run time."""
    k = id(trainer.run_rounds)
    if k not in _COMPILED:
        _COMPILED[k] = trainer.run_rounds.lower(ts, jnp.float32(0.0), True, False).compile()
    return _COMPILED[k]


class UsageError(Exception):
    """Bad input: reported as one line, exit code 2."""


def _checkpointer(out: pathlib.Path):
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=2, create=True)
    return ocp.CheckpointManager((out / CHECKPOINT_DIR).resolve(), options=options)


def save_checkpoint(mngr, ts: TrainState, step: int | None = None) -> None:
    """Save ``ts`` as checkpoint ``step`` (default: its round; give it for stacked states)."""
    import orbax.checkpoint as ocp

    step = int(ts.round) if step is None else step
    mngr.save(step, args=ocp.args.StandardSave(ts._asdict()))
    mngr.wait_until_finished()


def restore_checkpoint(out: pathlib.Path, template: TrainState) -> TrainState:
    """The last checkpoint in ``out``; UsageError if there is none or it cannot be read."""
    import orbax.checkpoint as ocp

    if not (out / CHECKPOINT_DIR).is_dir():
        raise UsageError(f"--resume {out}: no checkpoint folder {out / CHECKPOINT_DIR}")
    try:
        mngr = _checkpointer(out)
        step = mngr.latest_step()
        if step is None:
            raise UsageError(f"--resume {out}: no checkpoint in {out / CHECKPOINT_DIR}")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template._asdict())
        restored = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    except UsageError:
        raise
    except Exception as e:  # orbax raises many kinds on a damaged folder
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UsageError(f"--resume {out}: cannot read the checkpoint ({first[:160]})") from None
    ts = TrainState(**restored)
    if not bool(jnp.all(jnp.isfinite(ts.weights))):
        raise UsageError(f"--resume {out}: the checkpoint's weights are not finite")
    return ts


def regular_share(free_action_counts: Any) -> float | None:
    """Share of action 1 (code id 0) among the decisions taken away from the obstacles.

    The paper gives the regular mode priority wherever nothing blocks the robot (III-A).
    None when no such decision was taken.
    """
    c = np.asarray(free_action_counts)
    return float(c[0]) / float(c.sum()) if c.sum() > 0 else None


def _metrics_row(kind: str, ts: TrainState, m: RoundMetrics, seconds: float, steps: int):
    m = jax.tree.map(np.asarray, m)
    trials = int(m.trials)
    updates = max(int(m.updates), 1)
    return {
        "kind": kind,
        "round": int(ts.round),
        "trials_done": int(ts.trials_done),
        "trials": trials,
        "successes": int(m.outcomes[E.SUCCESS]),
        "success_rate": float(m.outcomes[E.SUCCESS]) / trials,
        "outcomes": {n: int(c) for n, c in zip(E.OUTCOME_NAMES[1:], m.outcomes[1:], strict=True)},
        "mean_reward": float(m.reward_sum) / updates,
        "updates": int(m.updates),
        "alpha": float(m.alpha),
        "action_usage": [int(c) for c in m.action_counts],
        "action_usage_away_from_obstacles": [int(c) for c in m.free_action_counts],
        "regular_share_away_from_obstacles": regular_share(m.free_action_counts),
        "mean_action_run": int(m.updates) / max(int(m.switches), 1),
        "mean_progress_m": float(m.progress_sum) / trials,
        "seconds": seconds,
        "physics_steps": steps,
        "steps_per_s": steps / seconds if seconds > 0 else None,
        "blowups": int(m.outcomes[E.BLOWUP]),
    }


def train(config: TrainConfig, out: pathlib.Path, resume: bool = False, log=print) -> TrainState:
    """Run (or resume) training into ``out``; returns the final state."""
    out = pathlib.Path(out)
    trainer = make_trainer(config)
    ts = init_train_state(trainer, config.seed)
    if resume:
        ts = restore_checkpoint(out, ts)
        log(f"resumed from round {int(ts.round)} ({int(ts.trials_done)} trials)")
    out.mkdir(parents=True, exist_ok=True)
    (out / CONFIG_FILE).write_text(json.dumps(config.to_json(), indent=2))
    mngr = _checkpointer(out)
    lp = config.env.learner
    steps_per_round = config.physics_steps_per_round
    temperature = jnp.float32(lp.temperature)

    t0 = time.perf_counter()
    compiled = compiled_rounds(trainer, ts)
    log(
        f"compiled the training round in {time.perf_counter() - t0:.1f} s "
        f"({config.num_envs} robots on {jax.devices()[0].platform})"
    )

    def evaluate(ts: TrainState) -> None:
        t = time.perf_counter()
        _, m = compiled(ts, jnp.float32(0.0), False, True)
        jax.block_until_ready(m)
        dt = time.perf_counter() - t
        first = jax.tree.map(lambda x: x[0], m)
        row = _metrics_row("eval", ts, first, dt, steps_per_round * config.rounds_per_call)
        _append(out, row)
        log(
            f"  greedy evaluation: success {row['success_rate']:.1%}, "
            f"reward {row['mean_reward']:.4f}, progress {row['mean_progress_m']:.2f} m"
        )

    while int(ts.round) < config.rounds:
        t = time.perf_counter()
        ts, m = compiled(ts, temperature, True, False)
        jax.block_until_ready(ts.weights)
        dt = time.perf_counter() - t
        for r in range(config.rounds_per_call):
            row = _metrics_row(
                "train",
                ts,
                jax.tree.map(lambda x, r=r: x[r], m),
                dt / config.rounds_per_call,
                steps_per_round,
            )
            _append(out, row)
        log(
            f"[round {int(ts.round)}/{config.rounds}] trials {int(ts.trials_done)} | "
            f"success {row['success_rate']:.1%} | reward {row['mean_reward']:.4f} | "
            f"α {row['alpha']:.4f} | {row['steps_per_s'] / 1e6:.3f} M steps/s | "
            f"blow-ups {row['blowups']}"
        )
        if not bool(jnp.all(jnp.isfinite(ts.weights))):
            raise RuntimeError("the weights stopped being finite; this is a bug")
        if int(ts.round) % config.checkpoint_every == 0 or int(ts.round) >= config.rounds:
            save_checkpoint(mngr, ts)
        if config.eval_every and int(ts.round) % config.eval_every == 0:
            evaluate(ts)
    evaluate(ts)
    from wheelleg_mjx.policy import save_policy

    save_policy(
        out / "policy.npz",
        np.asarray(ts.weights),
        np.asarray(trainer.grid.centres),
        np.asarray(trainer.grid.widths),
        lp.force_scale,
        lp.nu,
    )
    log(f"done: {int(ts.trials_done)} trials in {time.perf_counter() - t0:.1f} s; outputs in {out}")
    return ts


def _append(out: pathlib.Path, row: dict[str, Any]) -> None:
    with open(out / METRICS_FILE, "a") as f:
        f.write(json.dumps(row) + "\n")


# ----------------------------------------------------------------------------- the CLI


def _parser() -> argparse.ArgumentParser:
    d = TrainConfig()
    lp = d.env.learner
    p = Parser(
        prog="python -m wheelleg_mjx.train",
        description="Learn obstacle negotiation with many MJX robots in parallel "
        "(Bouton et al., ICRA 2017). Runs on the GPU when JAX finds one.",
    )
    p.add_argument(
        "--num-envs",
        type=int,
        default=d.num_envs,
        help=f"robots simulated in parallel, one trial each per round (default {d.num_envs})",
    )
    p.add_argument(
        "--trials",
        type=int,
        default=d.trials,
        help=f"training trials in all; rounded up to whole rounds "
        f"(default {d.trials}, as in the paper)",
    )
    p.add_argument("--seed", type=int, default=d.seed, help="PRNG seed (default 0)")
    p.add_argument(
        "--out",
        type=pathlib.Path,
        default=None,
        help="output folder: config.json, metrics.jsonl, checkpoints/, policy.npz "
        "(default runs/<date-time>)",
    )
    p.add_argument(
        "--resume",
        type=pathlib.Path,
        default=None,
        metavar="DIR",
        help="continue the run in DIR from its last checkpoint, with its saved "
        "config; only --trials may be changed",
    )
    add_learner_flags(p, lp)
    p.add_argument(
        "--yaw-max",
        type=float,
        default=d.env.yaw_max,
        help=f"step yaw drawn in [0, YAW_MAX] degrees (default {d.env.yaw_max})",
    )
    p.add_argument(
        "--rounds-per-call",
        type=int,
        default=d.rounds_per_call,
        help="rounds scanned inside one jitted call (default 1: report each round)",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=0,
        help="rounds between greedy evaluations (default 0: only at the end)",
    )
    add_set_flag(p)
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The run's config from the flags; UsageError on a bad value."""
    d = TrainConfig()
    for flag, value in (
        ("--num-envs", args.num_envs),
        ("--trials", args.trials),
        ("--rounds-per-call", args.rounds_per_call),
    ):
        if value <= 0:
            raise UsageError(f"{flag} must be a positive integer, got {value}")
    if args.eval_every < 0:
        raise UsageError(f"--eval-every must be >= 0, got {args.eval_every}")
    if not (math.isfinite(args.yaw_max) and 0 <= args.yaw_max <= 90):
        raise UsageError(f"--yaw-max must lie in [0, 90] degrees, got {args.yaw_max}")
    if (problem := learner_flags_error(args)) is not None:
        raise UsageError(problem)
    try:
        env = dataclasses.replace(env_config_from_flags(d.env, args), yaw_max=args.yaw_max)
        return TrainConfig(
            env=env,
            num_envs=args.num_envs,
            trials=args.trials,
            seed=args.seed,
            rounds_per_call=args.rounds_per_call,
            eval_every=args.eval_every,
        )
    except ValueError as e:  # a value the config dataclasses refuse
        raise UsageError(str(e)) from None


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        if args.resume is not None:
            out = args.resume
            if not (out / CONFIG_FILE).is_file():
                raise UsageError(f"--resume {out}: no {CONFIG_FILE} there")
            try:
                config = TrainConfig.from_json(json.loads((out / CONFIG_FILE).read_text()))
                if args.trials != TrainConfig().trials:
                    config = dataclasses.replace(config, trials=args.trials)
            except (ValueError, KeyError, TypeError) as e:
                raise UsageError(f"--resume {out}: unreadable {CONFIG_FILE} ({e})") from None
        else:
            config = config_from_args(args)
            out = args.out or pathlib.Path("runs") / time.strftime("%Y%m%d-%H%M%S")
            if out.exists() and not out.is_dir():
                raise UsageError(f"--out {out} is a file, not a folder")
            if (out / CHECKPOINT_DIR).exists():
                raise UsageError(f"--out {out} already holds a run; use --resume {out}")
        train(config, out, resume=args.resume is not None)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
