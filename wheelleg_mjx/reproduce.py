"""The paper's learning result over many seeds, in one GPU program (section V, Fig. 6).

A reproduction is a set of *runs*: every Boltzmann temperature of ``--temperatures`` (default:
the one of ``--temperature``) with each of ``--seeds`` seeds. Each run is one complete,
independent training run of :mod:`wheelleg_mjx.train` (its own weights, α schedule, PRNG stream
and ``--num-envs`` robots); the runs are stacked and the trainer's jitted round is ``vmap``-ped
over them, so R runs of B robots cost one batch of R·B robots. The run (t, seed) is the same
computation as ``python -m wheelleg_mjx.train --temperature t --seed seed`` with the same
other flags (tested). Every temperature gets the same seeds, so temperatures compare paired.

After the training rounds (and every ``--eval-every`` rounds), every run's greedy policy (t = 0,
no learning) runs on the training track and on its mirror image, with the step turned to B
evenly spaced yaws in [0, yaw_max], as in the paper's claim that the learned policy "reach[es]
the top of the last obstacle for any approach angle". It also reports the share of action 1
among the greedy decisions taken away from the obstacles (the paper's priority to the regular
mode, III-A).

    python -m wheelleg_mjx.reproduce --seeds 8 --num-envs 512 --out runs/repro
    python -m wheelleg_mjx.reproduce --seeds 4 --temperatures 0.01,0.003,0.001

Writes ``results.json`` in the output folder after every round (per run and round: the training
round's outcomes, reward and α; greedy success per run and per yaw) and orbax checkpoints of the
stacked training state; ``--resume DIR`` continues an interrupted reproduction.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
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
CURVE_FILE = "learning_curve.png"
YAW_BINS = 3  # the greedy evaluation's yaws are reported in this many equal bins


@dataclasses.dataclass(frozen=True)
class Run:
    """One independent training run of a reproduction."""

    temperature: float
    seed: int


def mirrored(config: T.TrainConfig) -> T.TrainConfig:
    """The same run on the mirrored training track (block before the left wheels)."""
    track = dataclasses.replace(config.env.track, mirror=not config.env.track.mirror)
    return dataclasses.replace(config, env=dataclasses.replace(config.env, track=track))


def make_runs(temperatures: list[float], first_seed: int, seeds: int) -> list[Run]:
    """Every temperature with seeds first_seed … first_seed + seeds − 1, temperature-major."""
    return [Run(float(t), first_seed + i) for t in temperatures for i in range(seeds)]


def stacked_states(trainer: T.Trainer, runs: list[Run]) -> T.TrainState:
    """The runs' initial training states, stacked along a leading axis."""
    states = [T.init_train_state(trainer, r.seed) for r in runs]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)


_COMPILED: dict[tuple[int, int], Any] = {}


def compiled_run_rounds(trainer: T.Trainer, ts: T.TrainState) -> Any:
    """The trainer's round ``vmap``-ped over the leading run axis of ``ts`` and of the
    temperatures, compiled once per program and number of runs. One program serves training
    and the greedy evaluation."""
    n = int(ts.round.shape[0])
    k = (id(trainer.run_rounds), n)
    if k not in _COMPILED:
        rounds = jax.jit(jax.vmap(trainer.run_rounds, in_axes=(0, 0, None, None)))
        _COMPILED[k] = rounds.lower(ts, jnp.zeros(n, jnp.float32), True, False).compile()
    return _COMPILED[k]


@contextlib.contextmanager
def _progress_over(runs: int):
    """One progress line per report for all runs (the callback runs once per run)."""
    T.PROGRESS.group = runs
    try:
        yield
    finally:
        T.PROGRESS.group = 1


def greedy_summary(outcomes: np.ndarray, yaws: np.ndarray, yaw_max: float) -> dict[str, Any]:
    """Success per run and per yaw bin from the evaluation's final outcomes ``[R, B]``."""
    success = outcomes == E.SUCCESS
    edges = np.linspace(0.0, yaw_max, YAW_BINS + 1)
    bins = np.clip(np.digitize(yaws, edges[1:-1]), 0, YAW_BINS - 1)
    by_bin = [
        {
            "yaw_deg": [float(edges[i]), float(edges[i + 1])],
            "success_rate_per_run": [float(x) for x in success[:, bins == i].mean(axis=1)],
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
        "success_rate_per_run": [float(x) for x in success.mean(axis=1)],
        "outcomes_per_run": outcome_counts,
        "by_yaw": by_bin,
    }


def _mean_sd(xs: list[float]) -> str:
    a = np.asarray(xs, float)
    return f"{a.mean():.1%} ± {a.std():.1%}"


def _by_temperature(runs: list[Run], values: list[float]) -> dict[float, list[float]]:
    groups: dict[float, list[float]] = {}
    for r, v in zip(runs, values, strict=True):
        groups.setdefault(r.temperature, []).append(v)
    return groups


def reproduce(
    config: T.TrainConfig,
    runs: list[Run],
    out: pathlib.Path,
    resume: bool = False,
    log=print,
) -> dict[str, Any]:
    """Train the independent ``runs`` of ``config`` at once, then evaluate each greedily.

    ``config.env.learner.temperature`` and ``config.seed`` are ignored: each run has its own.
    """
    out = pathlib.Path(out)
    trainer = T.make_trainer(config)
    ts = stacked_states(trainer, runs)
    results: dict[str, Any] = {
        "config": config.to_json(),
        "runs": [dataclasses.asdict(r) for r in runs],
        "device": jax.devices()[0].device_kind,
        "rounds": [],
    }
    if resume:
        ts = T.restore_checkpoint(out, ts)
        results = json.loads((out / RESULTS_FILE).read_text())
        results["rounds"] = results["rounds"][: int(ts.round[0])]
        log(f"resumed {len(runs)} runs at round {int(ts.round[0])}")
    out.mkdir(parents=True, exist_ok=True)
    mngr = T._checkpointer(out)
    temperatures = jnp.asarray([r.temperature for r in runs], jnp.float32)
    greedy_t = jnp.zeros(len(runs), jnp.float32)
    steps_per_run = config.physics_steps_per_round

    def save() -> None:
        (out / RESULTS_FILE).write_text(json.dumps(results, indent=1))

    mirror_trainer = T.make_trainer(mirrored(config))

    def greedy_side(compiled_side, ts: T.TrainState) -> dict[str, Any]:
        yaws = T.evaluation_yaws(config.env.yaw_max, config.num_envs)
        # evaluate=True: the step at B evenly spaced yaws; t = 0 and no learning: greedy
        _, m = compiled_side(ts, greedy_t, False, True)
        first = jax.tree.map(lambda x: np.asarray(x[:, 0]), m)  # the call's first round
        summary = greedy_summary(first.final_outcomes, yaws, config.env.yaw_max)
        summary["mean_progress_m_per_run"] = [float(x) for x in first.progress_sum / len(yaws)]
        summary["mean_reward_per_run"] = [
            float(r) / max(int(u), 1) for r, u in zip(first.reward_sum, first.updates, strict=True)
        ]
        summary["regular_share_away_from_obstacles_per_run"] = [
            T.regular_share(c) for c in first.free_action_counts
        ]
        return summary

    def greedy(ts: T.TrainState) -> dict[str, Any]:
        t = time.perf_counter()
        summary = greedy_side(compiled, ts)
        summary["mirrored"] = greedy_side(compiled_run_rounds(mirror_trainer, ts), ts)
        summary["success_rate_both_sides_per_run"] = [
            (a + b) / 2
            for a, b in zip(
                summary["success_rate_per_run"],
                summary["mirrored"]["success_rate_per_run"],
                strict=True,
            )
        ]
        summary["trials_done_per_run"] = [int(x) for x in ts.trials_done]
        summary["seconds"] = time.perf_counter() - t
        return summary

    def report(g: dict[str, Any], indent: str = "  ") -> None:
        for key, label in (
            ("success_rate_per_run", "greedy success"),
            ("success_rate_both_sides_per_run", "both mirror sides"),
        ):
            for temp, rates in _by_temperature(runs, g[key]).items():
                log(f"{indent}t = {temp:g}: {label} {_mean_sd(rates)} over {len(rates)} seeds")
        shares = [
            x if x is not None else float("nan")
            for x in g["regular_share_away_from_obstacles_per_run"]
        ]
        for temp, vals in _by_temperature(runs, shares).items():
            log(f"{indent}t = {temp:g}: action 1 away from the obstacles {_mean_sd(vals)}")

    with _progress_over(len(runs)):
        t0 = time.perf_counter()
        compiled = compiled_run_rounds(trainer, ts)
        log(
            f"compiled {len(runs)} runs × {config.num_envs} robots in "
            f"{time.perf_counter() - t0:.1f} s ({jax.devices()[0].platform})"
        )
        while int(ts.round[0]) < config.rounds:
            t = time.perf_counter()
            ts, m = compiled(ts, temperatures, True, False)
            jax.block_until_ready(ts.weights)
            dt = time.perf_counter() - t
            for r in range(config.rounds_per_call):
                per_run = [
                    T._metrics_row(
                        "train",
                        jax.tree.map(lambda x, i=i: x[i], ts),
                        jax.tree.map(lambda x, i=i, r=r: x[i, r], m),
                        dt / config.rounds_per_call,
                        steps_per_run,
                    )
                    for i in range(len(runs))
                ]
                results["rounds"].append({"per_run": per_run, "seconds": dt})
            log(
                f"[round {int(ts.round[0])}/{config.rounds}] {len(runs)} runs | training "
                f"success {_mean_sd([r['success_rate'] for r in per_run])} | "
                f"{len(runs) * steps_per_run * config.rounds_per_call / dt / 1e6:.3f} M steps/s"
            )
            if not bool(jnp.all(jnp.isfinite(ts.weights))):
                raise RuntimeError("the weights stopped being finite; this is a bug")
            if config.eval_every and int(ts.round[0]) % config.eval_every == 0:
                results["rounds"][-1]["greedy"] = greedy(ts)
                report(results["rounds"][-1]["greedy"], "    ")
            T.save_checkpoint(mngr, ts, step=int(ts.round[0]))
            save()

        results["greedy"] = greedy(ts)
        save()
    np.save(out / "weights.npy", np.asarray(ts.weights))
    g = results["greedy"]
    log(f"greedy evaluation ({config.num_envs} yaws in [0, {config.env.yaw_max}]°):")
    report(g)
    for b in g["by_yaw"]:
        lo, hi = b["yaw_deg"]
        for temp, rates in _by_temperature(runs, b["success_rate_per_run"]).items():
            log(f"  yaw {lo:4.1f}–{hi:4.1f}°, t = {temp:g}: {_mean_sd(rates)}")
    log(f"results in {out / RESULTS_FILE}")
    if plot_learning_curve(results, out / CURVE_FILE):
        log(f"learning curve in {out / CURVE_FILE}")
    else:
        log("no learning curve: matplotlib is missing (pip install -e '.[plot]')")
    return results


def learning_curve(results: dict[str, Any]) -> dict[float, dict[str, np.ndarray]]:
    """Training success against trials, per temperature: mean and spread over the seeds.

    Returns {t: {"trials": [K], "mean": [K], "sd": [K], "runs": [R, K]}} for K rounds, where
    "trials" counts the trials completed by the end of each round (mean over runs) and the
    success is the share of that round's trials that reached the top of the step.
    """
    runs = [Run(**r) for r in results["runs"]]
    rates = np.array([[r["success_rate"] for r in rnd["per_run"]] for rnd in results["rounds"]])
    done = np.array([[r["trials_done"] for r in rnd["per_run"]] for rnd in results["rounds"]])
    curves: dict[float, dict[str, np.ndarray]] = {}
    for t in dict.fromkeys(r.temperature for r in runs):
        cols = [i for i, r in enumerate(runs) if r.temperature == t]
        y = rates[:, cols].T  # [R, K]
        curves[t] = {
            "trials": done[:, cols].mean(axis=1),
            "mean": y.mean(axis=0),
            "sd": y.std(axis=0),
            "runs": y,
        }
    return curves


def plot_learning_curve(results: dict[str, Any], path: pathlib.Path) -> bool:
    """Draw :func:`learning_curve` (and the final greedy success on both mirror sides) as a
    PNG. False, drawing nothing, when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    curves = learning_curve(results)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    greedy = results.get("greedy")
    runs = [Run(**r) for r in results["runs"]]
    for t, c in curves.items():
        (line,) = ax.plot(c["trials"], c["mean"], marker="o", label=f"training, t = {t:g}")
        ax.fill_between(
            c["trials"], c["mean"] - c["sd"], c["mean"] + c["sd"], alpha=0.2, color=line.get_color()
        )
        if greedy is not None:
            both = [
                v
                for r, v in zip(runs, greedy["success_rate_both_sides_per_run"], strict=True)
                if r.temperature == t
            ]
            ax.errorbar(
                c["trials"][-1],
                np.mean(both),
                yerr=np.std(both),
                marker="*",
                markersize=12,
                color=line.get_color(),
                linestyle="none",
                label=f"greedy, both sides, t = {t:g}",
            )
    n = len(next(iter(curves.values()))["runs"])
    ax.set(
        xlabel="trials",
        ylabel="success rate",
        ylim=(-0.02, 1.02),
        title=f"Learning on the training track ({n} seeds, mean ± s.d.)",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def parse_temperatures(text: str) -> list[float]:
    """``"0.01,0.003"`` -> [0.01, 0.003]; UsageError unless each is finite and ≥ 0 (0: greedy)."""
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise T.UsageError(
            f"--temperatures must be comma-separated numbers, got {text!r}"
        ) from None
    if not values or not all(math.isfinite(v) and v >= 0 for v in values):
        raise T.UsageError(f"--temperatures must be numbers >= 0, got {text!r}")
    if len(set(values)) != len(values):
        raise T.UsageError(f"--temperatures repeats a value: {text!r}")
    return values


def _parser() -> argparse.ArgumentParser:
    p = T._parser()
    p.prog = "python -m wheelleg_mjx.reproduce"
    p.description = (
        "Train many independent runs of the paper's learner (seeds × temperatures) at once on "
        "one device, then evaluate each greedy policy over the step yaws."
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=8,
        help="runs per temperature, seeds SEED … SEED+N−1 (default 8)",
    )
    p.add_argument(
        "--temperatures",
        type=str,
        default=None,
        metavar="T1,T2,...",
        help="Boltzmann temperatures to compare, each with every seed (default: --temperature)",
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
                runs = [Run(**r) for r in saved["runs"]]
            except (ValueError, KeyError, TypeError) as e:
                raise T.UsageError(f"--resume {out}: unreadable {RESULTS_FILE} ({e})") from None
            if args.trials != T.TrainConfig().trials:
                config = dataclasses.replace(config, trials=args.trials)
        else:
            config = T.config_from_args(args)
            temperatures = (
                [args.temperature]
                if args.temperatures is None
                else parse_temperatures(args.temperatures)
            )
            runs = make_runs(temperatures, args.seed, args.seeds)
            out = args.out or pathlib.Path("runs") / f"reproduce-{time.strftime('%Y%m%d-%H%M%S')}"
            if (out / RESULTS_FILE).exists():
                raise T.UsageError(f"--out {out} already holds a reproduction; use --resume {out}")
        reproduce(config, runs, out, resume=args.resume is not None)
    except T.UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
