"""The training loop around the jitted core: rounds, greedy evaluations, metrics, checkpoints.

One loop (:func:`train`) serves a single run (the ``train`` command) and R independent runs
stacked along a leading axis and trained as one ``vmap``-ped program (the ``reproduce``
command). Every run writes the same outputs into its folder: ``config.json``,
``metrics.jsonl`` (a row per training round and per greedy evaluation), orbax ``checkpoints/``
and, at the end, ``policy.npz``. Progress reaches the caller through callbacks: ``log`` for
lines of text, ``progress_fn`` after every training round and ``eval_fn`` after every greedy
evaluation (as Brax's ``progress_fn``); the decision-by-decision lines inside a long round come
from a :class:`DecisionPrinter` set on the trainer's hook for the length of the run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wheelleg_mjx import env as E
from wheelleg_mjx.policy import POLICY_FILENAME, save_policy
from wheelleg_mjx.rollout import (
    RoundMetrics,
    TrainConfig,
    TrainState,
    compiled_rounds,
    init_train_state,
    make_trainer,
)

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
CHECKPOINT_DIR = "checkpoints"
RUNS_DIR = "runs"  # a stacked training's per-run folders, under its output folder

# progress_fn(ts, rows, seconds): after each training round; rows has one metrics row per run.
ProgressFn = Callable[[TrainState, list[dict[str, Any]], float], None]
# eval_fn(ts, metrics, final, seconds): after each greedy evaluation, with its round's metrics.
EvalFn = Callable[[TrainState, RoundMetrics, bool, float], None]


class UsageError(Exception):
    """Bad input: reported as one line, exit code 2."""


@dataclasses.dataclass(frozen=True)
class Run:
    """One independent training run of a stacked training."""

    temperature: float
    seed: int

    def config(self, base: TrainConfig) -> TrainConfig:
        """``base`` with this run's temperature and seed."""
        learner = dataclasses.replace(base.env.learner, temperature=self.temperature)
        env = dataclasses.replace(base.env, learner=learner)
        return dataclasses.replace(base, seed=self.seed, env=env)

    def folder(self, index: int) -> str:
        """The run's folder name under :data:`RUNS_DIR`."""
        return f"{index:02d}-t{self.temperature:g}-seed{self.seed}"


class DecisionPrinter:
    """Prints progress inside a long round (called from the jitted round after every decision).

    A line is printed for a round's first and last decision and otherwise at most every
    ``interval`` seconds of wall time, so that a slow CPU round shows life within seconds and a
    fast GPU round does not flood the log. Under a ``vmap`` over ``group`` independent runs the
    callback runs once per run and decision; the calls of one decision are summed into one line.
    """

    def __init__(self, interval: float = 10.0, group: int = 1) -> None:
        self.group = group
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


# ----------------------------------------------------------------------------- checkpoints


def checkpointer(out: pathlib.Path, max_to_keep: int | None = 2):
    """The orbax manager of ``out``'s checkpoint folder (the last ``max_to_keep`` kept; None:
    all)."""
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager((pathlib.Path(out) / CHECKPOINT_DIR).resolve(), options=options)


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
        mngr = checkpointer(out)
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


# ----------------------------------------------------------------------------- metrics


def regular_share(free_action_counts: Any) -> float | None:
    """Share of action 1 (code id 0) among the decisions taken away from the obstacles.

    The paper gives the regular mode priority wherever nothing blocks the robot (III-A).
    None when no such decision was taken.
    """
    c = np.asarray(free_action_counts)
    return float(c[0]) / float(c.sum()) if c.sum() > 0 else None


def metrics_row(kind: str, ts: TrainState, m: RoundMetrics, seconds: float, steps: int):
    """One line of ``metrics.jsonl``: a round of one run (``kind`` "train" or "eval")."""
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


def mean_sd(xs: Sequence[float]) -> str:
    """``"m% ± s%"`` of rates over runs."""
    a = np.asarray(xs, float)
    return f"{a.mean():.1%} ± {a.std():.1%}"


def _append(folder: pathlib.Path, row: dict[str, Any]) -> None:
    with open(folder / METRICS_FILE, "a") as f:
        f.write(json.dumps(row) + "\n")


# ----------------------------------------------------------------------------- the loop


def train(
    config: TrainConfig,
    out: pathlib.Path,
    resume: bool = False,
    log: Callable[[str], None] = print,
    progress_fn: ProgressFn | None = None,
    eval_fn: EvalFn | None = None,
    runs: Sequence[Run] | None = None,
) -> TrainState:
    """Run (or resume) training of ``config`` into ``out``; returns the final state.

    With ``runs``, trains those independent runs at once (one ``vmap``-ped program; each
    run's temperature and seed replace ``config``'s): each writes the outputs of a single run
    into ``out/runs/<Run.folder>``, ``out`` holds the stacked checkpoints, from which
    ``resume`` continues, and the state returned is stacked along a leading run axis.
    """
    out = pathlib.Path(out)
    runs = None if runs is None else list(runs)
    trainer = make_trainer(config)
    stacked = runs is not None
    if stacked:
        n = len(runs)
        states = [init_train_state(trainer, r.seed) for r in runs]
        ts = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
        run_configs = [r.config(config) for r in runs]
        folders = [out / RUNS_DIR / r.folder(i) for i, r in enumerate(runs)]
        temperature = jnp.asarray([r.temperature for r in runs], jnp.float32)
        greedy_t = jnp.zeros(n, jnp.float32)

        def one(tree: Any, i: int) -> Any:
            return jax.tree.map(lambda x: x[i], tree)

        def rounds_done(ts: TrainState) -> int:
            return int(ts.round[0])
    else:
        n = 1
        ts = init_train_state(trainer, config.seed)
        run_configs, folders = [config], [out]
        temperature = jnp.float32(config.env.learner.temperature)
        greedy_t = jnp.float32(0.0)

        def one(tree: Any, i: int) -> Any:
            return tree

        def rounds_done(ts: TrainState) -> int:
            return int(ts.round)

    if resume:
        ts = restore_checkpoint(out, ts)
        if stacked:
            log(f"resumed {n} runs at round {rounds_done(ts)}")
        else:
            log(f"resumed from round {int(ts.round)} ({int(ts.trials_done)} trials)")
    for folder, c in zip(folders, run_configs, strict=True):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / CONFIG_FILE).write_text(json.dumps(c.to_json(), indent=2))
    managers = [checkpointer(folder) for folder in folders]
    stacked_manager = checkpointer(out) if stacked else None
    rpc = config.rounds_per_call
    device = jax.devices()[0].platform

    def save_checkpoints(ts: TrainState) -> None:
        step = rounds_done(ts)
        if stacked_manager is not None:
            save_checkpoint(stacked_manager, ts, step=step)
        for i, mngr in enumerate(managers):
            save_checkpoint(mngr, one(ts, i), step=step)

    def evaluate(ts: TrainState, final: bool) -> None:
        t = time.perf_counter()
        _, m = compiled(ts, greedy_t, False, True)
        jax.block_until_ready(m)
        dt = time.perf_counter() - t
        first = jax.tree.map(lambda x: x[:, 0] if stacked else x[0], m)  # the call's 1st round
        decisions = np.asarray(m.decisions).sum(axis=-1)  # [R] or [], over the call's rounds
        for i, folder in enumerate(folders):
            steps = config.physics_steps(one(decisions, i))
            row = metrics_row("eval", one(ts, i), one(first, i), dt, steps)
            _append(folder, row)
        if not stacked:
            log(
                f"  greedy evaluation: success {row['success_rate']:.1%}, "
                f"reward {row['mean_reward']:.4f}, progress {row['mean_progress_m']:.2f} m"
            )
        if eval_fn is not None:
            eval_fn(ts, first, final, dt)

    with trainer.on_decision.calling(DecisionPrinter(group=n)):
        t0 = time.perf_counter()
        compiled = compiled_rounds(trainer, n if stacked else None)
        if stacked:
            log(
                f"compiled {n} runs × {config.num_envs} robots in "
                f"{time.perf_counter() - t0:.1f} s ({device})"
            )
        else:
            log(
                f"compiled the training round in {time.perf_counter() - t0:.1f} s "
                f"({config.num_envs} robots on {device})"
            )
        while rounds_done(ts) < config.rounds:
            t = time.perf_counter()
            ts, m = compiled(ts, temperature, True, False)
            jax.block_until_ready(ts.weights)
            dt = time.perf_counter() - t
            for r in range(rpc):
                m_r = jax.tree.map(lambda x, r=r: x[:, r] if stacked else x[r], m)
                rows = [
                    metrics_row(
                        "train",
                        one(ts, i),
                        one(m_r, i),
                        dt / rpc,
                        config.physics_steps(one(m_r, i).decisions),
                    )
                    for i in range(n)
                ]
                for folder, row in zip(folders, rows, strict=True):
                    _append(folder, row)
                if progress_fn is not None:
                    progress_fn(ts, rows, dt)
            if stacked:
                steps = config.physics_steps(np.asarray(m.decisions).sum())
                log(
                    f"[round {rounds_done(ts)}/{config.rounds}] {n} runs | training "
                    f"success {mean_sd([r['success_rate'] for r in rows])} | "
                    f"{steps / dt / 1e6:.3f} M steps/s"
                )
            else:
                row = rows[0]
                log(
                    f"[round {int(ts.round)}/{config.rounds}] trials {int(ts.trials_done)} | "
                    f"success {row['success_rate']:.1%} | reward {row['mean_reward']:.4f} | "
                    f"α {row['alpha']:.4f} | {row['steps_per_s'] / 1e6:.3f} M steps/s | "
                    f"blow-ups {row['blowups']}"
                )
            if not bool(jnp.all(jnp.isfinite(ts.weights))):
                raise RuntimeError("the weights stopped being finite; this is a bug")
            done = rounds_done(ts)
            if done % config.checkpoint_every == 0 or done >= config.rounds:
                save_checkpoints(ts)
            if config.eval_every and done % config.eval_every == 0:
                evaluate(ts, final=False)
        evaluate(ts, final=True)

    lp = config.env.learner
    for i, folder in enumerate(folders):
        save_policy(
            folder / POLICY_FILENAME,
            np.asarray(one(ts, i).weights),
            np.asarray(trainer.grid.centres),
            np.asarray(trainer.grid.widths),
            lp.force_scale,
            lp.nu,
        )
    if not stacked:
        log(
            f"done: {int(ts.trials_done)} trials in {time.perf_counter() - t0:.1f} s; "
            f"outputs in {out}"
        )
    return ts
