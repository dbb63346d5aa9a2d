"""The paper's learning result over many seeds, in one GPU program (section V, Fig. 6).

Each seed is one complete, independent training run of :mod:`wheelleg_mjx.train` (its own
weights, α schedule, PRNG stream and ``--num-envs`` robots); the seeds are stacked and the
jitted round is ``vmap``-ped over them, so S seeds of B robots cost one batch of S·B robots.
Seed ``i`` of a reproduction is the same computation as ``python -m wheelleg_mjx.train --seed
first+i`` with the same flags (tested).

After the training rounds, every seed's greedy policy (t = 0, no learning) runs on the training
track with the step turned to B evenly spaced yaws in [0, yaw_max], as in the paper's claim that
the learned policy "reach[es] the top of the last obstacle for any approach angle".

    python -m wheelleg_mjx.reproduce --seeds 8 --num-envs 512 --out runs/repro

Writes ``results.json`` in the output folder after every round (per seed and round: the
training round's outcomes, reward and α; at the end: greedy success per seed and per yaw) and
orbax checkpoints of the stacked training state; ``--resume DIR`` continues an interrupted
reproduction from its last round.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import pathlib
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wheelleg_mjx import env as E
from wheelleg_mjx import train as T

RESULTS_FILE = "results.json"
YAW_BINS = 3  # the greedy evaluation's yaws are reported in this many equal bins


def stacked_states(trainer: T.Trainer, first_seed: int, seeds: int) -> T.TrainState:
    """The initial training states of seeds first_seed … first_seed + seeds − 1, stacked."""
    states = [T.init_train_state(trainer, first_seed + i) for i in range(seeds)]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)


_COMPILED: dict[tuple[int, int], Any] = {}


def compiled_seed_rounds(trainer: T.Trainer, ts: T.TrainState) -> Any:
    """The trainer's round ``vmap``-ped over the leading seed axis of ``ts``, compiled once per
    program and number of seeds. One program serves training and the greedy evaluation."""
    k = (id(trainer.run_rounds), int(ts.round.shape[0]))
    if k not in _COMPILED:
        rounds = jax.jit(jax.vmap(trainer.run_rounds, in_axes=(0, None, None, None)))
        _COMPILED[k] = rounds.lower(ts, jnp.float32(0.0), True, False).compile()
    return _COMPILED[k]


@contextlib.contextmanager
def _progress_over(seeds: int):
    """One progress line per report for all seeds (the callback runs once per seed)."""
    T.PROGRESS.group = seeds
    try:
        yield
    finally:
        T.PROGRESS.group = 1


def evaluation_yaws(config: T.TrainConfig) -> np.ndarray:
    """B step yaws evenly spaced over [0, yaw_max] degrees, as in the trainer's evaluation."""
    return np.linspace(0.0, config.env.yaw_max, config.num_envs, dtype=np.float32)


def greedy_summary(outcomes: np.ndarray, yaws: np.ndarray, yaw_max: float) -> dict[str, Any]:
    """Success per seed and per yaw bin from the evaluation's final outcomes ``[S, B]``."""
    success = outcomes == E.SUCCESS
    edges = np.linspace(0.0, yaw_max, YAW_BINS + 1)
    bins = np.clip(np.digitize(yaws, edges[1:-1]), 0, YAW_BINS - 1)
    by_bin = [
        {
            "yaw_deg": [float(edges[i]), float(edges[i + 1])],
            "success_rate_per_seed": [float(x) for x in success[:, bins == i].mean(axis=1)],
        }
        for i in range(YAW_BINS)
        if np.any(bins == i)
    ]
    outcome_counts = [
        {n: int(np.sum(row == k)) for k, n in enumerate(E.OUTCOME_NAMES) if k != E.RUNNING}
        for row in outcomes
    ]
    return {
        "yaws": [float(y) for y in yaws],
        "success_rate_per_seed": [float(x) for x in success.mean(axis=1)],
        "outcomes_per_seed": outcome_counts,
        "by_yaw": by_bin,
    }


def _mean_sd(xs: list[float]) -> str:
    a = np.asarray(xs, float)
    return f"{a.mean():.1%} ± {a.std():.1%}"


def reproduce(
    config: T.TrainConfig,
    seeds: int,
    out: pathlib.Path,
    resume: bool = False,
    log=print,
) -> dict[str, Any]:
    """Train ``seeds`` independent runs of ``config`` at once, then evaluate each greedily."""
    out = pathlib.Path(out)
    trainer = T.make_trainer(config)
    ts = stacked_states(trainer, config.seed, seeds)
    results: dict[str, Any] = {
        "config": config.to_json(),
        "seeds": [config.seed + i for i in range(seeds)],
        "device": jax.devices()[0].device_kind,
        "rounds": [],
    }
    if resume:
        ts = T.restore_checkpoint(out, ts)
        results = json.loads((out / RESULTS_FILE).read_text())
        results["rounds"] = results["rounds"][: int(ts.round[0])]
        log(f"resumed {seeds} seeds at round {int(ts.round[0])}")
    out.mkdir(parents=True, exist_ok=True)
    mngr = T._checkpointer(out)
    temperature = jnp.float32(config.env.learner.temperature)
    steps = seeds * config.num_envs * config.env.decisions_per_trial
    steps *= config.env.physics_steps_per_decision

    def save() -> None:
        (out / RESULTS_FILE).write_text(json.dumps(results, indent=1))

    def greedy(ts: T.TrainState) -> dict[str, Any]:
        t = time.perf_counter()
        yaws = evaluation_yaws(config)
        # evaluate=True: the step at B evenly spaced yaws; t = 0 and no learning: greedy
        _, m = compiled(ts, jnp.float32(0.0), False, True)
        outcomes = np.asarray(m.final_outcomes[:, 0])  # [S, B], the call's first round
        summary = greedy_summary(outcomes, yaws, config.env.yaw_max)
        first = jax.tree.map(lambda x: np.asarray(x[:, 0]), m)
        summary["mean_progress_m_per_seed"] = [float(x) for x in first.progress_sum / len(yaws)]
        summary["mean_reward_per_seed"] = [
            float(r) / max(int(u), 1) for r, u in zip(first.reward_sum, first.updates, strict=True)
        ]
        summary["trials_done_per_seed"] = [int(x) for x in ts.trials_done]
        summary["seconds"] = time.perf_counter() - t
        return summary

    with _progress_over(seeds):
        t0 = time.perf_counter()
        compiled = compiled_seed_rounds(trainer, ts)
        log(
            f"compiled {seeds} seeds × {config.num_envs} robots in "
            f"{time.perf_counter() - t0:.1f} s ({jax.devices()[0].platform})"
        )
        while int(ts.round[0]) < config.rounds:
            t = time.perf_counter()
            ts, m = compiled(ts, temperature, True, False)
            jax.block_until_ready(ts.weights)
            dt = time.perf_counter() - t
            for r in range(config.rounds_per_call):
                per_seed = [
                    T._metrics_row(
                        "train",
                        jax.tree.map(lambda x, i=i: x[i], ts),
                        jax.tree.map(lambda x, i=i, r=r: x[i, r], m),
                        dt / config.rounds_per_call,
                        steps // seeds,
                    )
                    for i in range(seeds)
                ]
                results["rounds"].append({"per_seed": per_seed, "seconds": dt})
            log(
                f"[round {int(ts.round[0])}/{config.rounds}] {seeds} seeds | training success "
                f"{_mean_sd([r['success_rate'] for r in per_seed])} | "
                f"{steps * config.rounds_per_call / dt / 1e6:.3f} M steps/s"
            )
            if not bool(jnp.all(jnp.isfinite(ts.weights))):
                raise RuntimeError("the weights stopped being finite; this is a bug")
            if config.eval_every and int(ts.round[0]) % config.eval_every == 0:
                g = results["rounds"][-1]["greedy"] = greedy(ts)
                log(f"  greedy success {_mean_sd(g['success_rate_per_seed'])}")
            T.save_checkpoint(mngr, ts, step=int(ts.round[0]))
            save()

        results["greedy"] = greedy(ts)
        save()
    np.save(out / "weights.npy", np.asarray(ts.weights))
    g = results["greedy"]
    log(f"greedy evaluation ({config.num_envs} yaws in [0, {config.env.yaw_max}]°):")
    log(f"  success per seed: {' '.join(f'{x:.0%}' for x in g['success_rate_per_seed'])}")
    log(f"  mean ± sd over seeds: {_mean_sd(g['success_rate_per_seed'])}")
    for b in g["by_yaw"]:
        lo, hi = b["yaw_deg"]
        log(f"  yaw {lo:4.1f}–{hi:4.1f}°: {_mean_sd(b['success_rate_per_seed'])}")
    log(f"results in {out / RESULTS_FILE}")
    return results


def _parser() -> argparse.ArgumentParser:
    p = T._parser()
    p.prog = "python -m wheelleg_mjx.reproduce"
    p.description = (
        "Train many independent seeds of the paper's learner at once on one device, then "
        "evaluate each greedy policy over the step yaws."
    )
    p.add_argument(
        "--seeds", type=int, default=8, help="independent runs, seeds SEED … SEED+N−1 (default 8)"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.seeds <= 0:
            raise T.UsageError(f"--seeds must be a positive integer, got {args.seeds}")
        if args.resume is not None:
            out = args.resume
            if not (out / RESULTS_FILE).is_file():
                raise T.UsageError(f"--resume {out}: no {RESULTS_FILE} there")
            try:
                saved = json.loads((out / RESULTS_FILE).read_text())
                config = T.TrainConfig.from_json(saved["config"])
                seeds = len(saved["seeds"])
            except (ValueError, KeyError, TypeError) as e:
                raise T.UsageError(f"--resume {out}: unreadable {RESULTS_FILE} ({e})") from None
            if args.trials != T.TrainConfig().trials:
                config = dataclasses.replace(config, trials=args.trials)
        else:
            config = T.config_from_args(args)
            seeds = args.seeds
            out = args.out or pathlib.Path("runs") / f"reproduce-{time.strftime('%Y%m%d-%H%M%S')}"
            if (out / RESULTS_FILE).exists():
                raise T.UsageError(f"--out {out} already holds a reproduction; use --resume {out}")
        reproduce(config, seeds, out, resume=args.resume is not None)
    except T.UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
