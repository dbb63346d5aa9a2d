"""The paper's learning result over many seeds, in one GPU program (section V, Fig. 6).

A reproduction is a set of *runs*: every Boltzmann temperature of ``--temperatures`` (default:
the one of ``--temperature``) with each of ``--seeds`` seeds. Each run is one complete,
independent training run of :mod:`wheelleg_mjx.train` (its own weights, α schedule, PRNG stream
and ``--num-envs`` robots); the runs are stacked and the trainer's jitted chunk of flowing
trials is ``vmap``-ped over them, so R runs of B robots cost one batch of R·B robots, split
over the local devices (``--devices``: the runs first, then each run's robots). The run
(t, seed) is the same computation as ``python -m wheelleg_mjx.train --temperature t --seed
seed`` with the same other flags (tested). Every temperature gets the same seeds, so
temperatures compare paired.

After the training (and every ``--eval-every`` chunks), every run's greedy policy (t = 0,
no learning) runs on the training track and on its mirror image, with the step turned to B
evenly spaced yaws in [0, yaw_max], as in the paper's claim that the learned policy "reach[es]
the top of the last obstacle for any approach angle". It also reports the share of action 1
among the greedy decisions taken away from the obstacles (the paper's priority to the regular
mode, III-A).

    python -m wheelleg_mjx.reproduce --seeds 8 --num-envs 512 --out runs/repro
    python -m wheelleg_mjx.reproduce --seeds 4 --temperatures 0.01,0.003,0.001

Writes ``results.json`` in the output folder after every chunk (per run and chunk: the training
chunk's outcomes, reward and α; greedy success per run and per yaw), ``learning_curve.png`` and
orbax checkpoints of the stacked training state; ``--resume DIR`` continues an interrupted
reproduction. Each run also writes what ``train`` writes (``config.json``, ``metrics.jsonl``,
``checkpoints/``, ``policy.npz``) into ``runs/<NN>-t<T>-seed<S>/``: the loop is
:mod:`wheelleg_mjx.runner`'s, shared with ``train``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import pathlib
import sys
import time
import warnings
from typing import Any

import jax
import numpy as np

from wheelleg_mjx import configure_jax, interrupt
from wheelleg_mjx import env as E
from wheelleg_mjx import train as T
from wheelleg_mjx.interrupt import Interrupted
from wheelleg_mjx.rollout import (
    ChunkMetrics,
    TrainConfig,
    TrainState,
    evaluation_yaws,
    greedy_evaluation,
    make_trainer,
)
from wheelleg_mjx.runner import (
    CHECKPOINT_DIR,
    Run,
    UsageError,
    check_devices,
    checkpointer,
    mean_sd,
    regular_share,
    train,
)

RESULTS_FILE = "results.json"
CURVE_FILE = "learning_curve.png"
WEIGHTS_FILE = "weights.npy"  # every run's final weights, stacked [R, 375, 7]
YAW_BINS = 3  # the greedy evaluation's yaws are reported in this many equal bins

__all__ = ["Run", "make_runs", "mirrored", "reproduce", "main"]


def mirrored(config: TrainConfig) -> TrainConfig:
    """The same run on the mirrored training track (block before the left wheels)."""
    track = dataclasses.replace(config.env.track, mirror=not config.env.track.mirror)
    return dataclasses.replace(config, env=dataclasses.replace(config.env, track=track))


def make_runs(temperatures: list[float], first_seed: int, seeds: int) -> list[Run]:
    """Every temperature with seeds first_seed … first_seed + seeds − 1, temperature-major."""
    return [Run(float(t), first_seed + i) for t in temperatures for i in range(seeds)]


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


def _by_temperature(runs: list[Run], values: list[float]) -> dict[float, list[float]]:
    groups: dict[float, list[float]] = {}
    for r, v in zip(runs, values, strict=True):
        groups.setdefault(r.temperature, []).append(v)
    return groups


def _side_summary(first: ChunkMetrics, config: TrainConfig) -> dict[str, Any]:
    """The greedy summary of one side from its evaluation's metrics (stacked over runs)."""
    first = jax.tree.map(np.asarray, first)
    yaws = evaluation_yaws(config.env.yaw_max, config.num_envs)
    summary = greedy_summary(first.final_outcomes, yaws, config.env.yaw_max)
    summary["mean_progress_m_per_run"] = [float(x) for x in first.progress_sum / len(yaws)]
    summary["mean_reward_per_run"] = [
        float(r) / max(int(u), 1) for r, u in zip(first.reward_sum, first.updates, strict=True)
    ]
    summary["regular_share_away_from_obstacles_per_run"] = [
        regular_share(c) for c in first.free_action_counts
    ]
    return summary


def reproduce(
    config: TrainConfig,
    runs: list[Run],
    out: pathlib.Path,
    resume: bool = False,
    log=print,
    devices: int | None = None,
) -> dict[str, Any]:
    """Train the independent ``runs`` of ``config`` at once, then evaluate each greedily.

    ``config.env.learner.temperature`` and ``config.seed`` are ignored: each run has its own.
    The training is :func:`wheelleg_mjx.runner.train` with ``runs``; this adds the summary over runs
    (``results.json``), the greedy evaluation on the mirrored track and the learning curve.
    The runs and their robots are split over ``devices`` local devices (None: all of them;
    :func:`wheelleg_mjx.rollout.mesh_shape`).
    """
    out = pathlib.Path(out)
    sequential = config.env.learner.batch_update == "sequential"
    devices = check_devices(devices, config.num_envs, len(runs), sequential)
    results: dict[str, Any] = {
        "config": config.to_json(),
        "runs": [dataclasses.asdict(r) for r in runs],
        "device": jax.devices()[0].device_kind,
        "devices": devices,
        "chunks": [],
    }
    if resume:
        if (out / RESULTS_FILE).is_file():
            results = json.loads((out / RESULTS_FILE).read_text())
        chunks = _checkpointed_chunks(out)
        results["chunks"] = results["chunks"][:chunks]

    def save() -> None:
        out.mkdir(parents=True, exist_ok=True)
        (out / RESULTS_FILE).write_text(json.dumps(results, indent=1))

    def on_chunk(ts: TrainState, rows: list[dict[str, Any] | None], seconds: float) -> None:
        results["chunks"].append({"per_run": rows, "seconds": seconds})
        save()

    def on_eval(ts: TrainState, first: ChunkMetrics, final: bool, seconds: float) -> None:
        t = time.perf_counter()
        summary = _side_summary(first, config)
        m = greedy_evaluation(make_trainer(mirrored(config), devices), ts, len(runs))
        summary["mirrored"] = _side_summary(m, config)
        summary["success_rate_both_sides_per_run"] = [
            (a + b) / 2
            for a, b in zip(
                summary["success_rate_per_run"],
                summary["mirrored"]["success_rate_per_run"],
                strict=True,
            )
        ]
        summary["trials_done_per_run"] = [int(x) for x in ts.trials_done]
        summary["seconds"] = seconds + time.perf_counter() - t
        if final:
            results["greedy"] = summary
        else:
            results["chunks"][-1]["greedy"] = summary
            report(summary, "    ")
        save()

    def report(g: dict[str, Any], indent: str = "  ") -> None:
        for key, label in (
            ("success_rate_per_run", "greedy success"),
            ("success_rate_both_sides_per_run", "both mirror sides"),
        ):
            for temp, rates in _by_temperature(runs, g[key]).items():
                log(f"{indent}t = {temp:g}: {label} {mean_sd(rates)} over {len(rates)} seeds")
        shares = [
            x if x is not None else float("nan")
            for x in g["regular_share_away_from_obstacles_per_run"]
        ]
        for temp, vals in _by_temperature(runs, shares).items():
            log(f"{indent}t = {temp:g}: action 1 away from the obstacles {mean_sd(vals)}")

    ts = train(
        config, out, resume, log, progress_fn=on_chunk, eval_fn=on_eval, runs=runs, devices=devices
    )
    np.save(out / WEIGHTS_FILE, np.asarray(ts.weights))
    g = results["greedy"]
    log(f"greedy evaluation ({config.num_envs} yaws in [0, {config.env.yaw_max}]°):")
    report(g)
    for b in g["by_yaw"]:
        lo, hi = b["yaw_deg"]
        for temp, rates in _by_temperature(runs, b["success_rate_per_run"]).items():
            log(f"  yaw {lo:4.1f}–{hi:4.1f}°, t = {temp:g}: {mean_sd(rates)}")
    log(f"results in {out / RESULTS_FILE}")
    if plot_learning_curve(results, out / CURVE_FILE):
        log(f"learning curve in {out / CURVE_FILE}")
    else:
        log("no learning curve: matplotlib is missing (pip install -e '.[plot]')")
    return results


def _checkpointed_chunks(out: pathlib.Path) -> int:
    """The chunk of the last stacked checkpoint in ``out`` (0 if none)."""
    if not (out / CHECKPOINT_DIR).is_dir():
        return 0
    return checkpointer(out).latest_step() or 0


def learning_curve(results: dict[str, Any]) -> dict[float, dict[str, np.ndarray]]:
    """Training success against trials, per temperature: mean and spread over the seeds.

    Returns {t: {"trials": [K], "mean": [K], "sd": [K], "runs": [R, K]}} for K chunks, where
    "trials" counts the trials completed by the end of each chunk (mean over runs) and the
    success is the share of that chunk's completed trials that reached the top of the step.
    A run that had completed its trials (no row) or completed none in a chunk counts as NaN
    there, and the mean and spread are over the other runs.
    """
    runs = [Run(**r) for r in results["runs"]]

    def column(key: str) -> np.ndarray:
        return np.array(
            [
                [np.nan if r is None or r[key] is None else r[key] for r in rnd["per_run"]]
                for rnd in results["chunks"]
            ],
            float,
        )

    rates, done = column("success_rate"), column("trials_done")
    curves: dict[float, dict[str, np.ndarray]] = {}
    for t in dict.fromkeys(r.temperature for r in runs):
        cols = [i for i, r in enumerate(runs) if r.temperature == t]
        y = rates[:, cols].T  # [R, K]
        with warnings.catch_warnings():  # a chunk in which no run of t has a value: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            curves[t] = {
                "trials": np.nanmean(done[:, cols], axis=1),
                "mean": np.nanmean(y, axis=0),
                "sd": np.nanstd(y, axis=0),
                "runs": y,
            }
    return curves


def plot_learning_curve(results: dict[str, Any], path: pathlib.Path) -> bool:
    """Draw :func:`learning_curve` (and the final greedy success on both mirror sides) as a
    PNG. False, drawing nothing, when matplotlib is not installed or no chunk has been
    recorded (runs whose folders hold no metrics.jsonl)."""
    if not results["chunks"]:
        return False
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
        raise UsageError(f"--temperatures must be comma-separated numbers, got {text!r}") from None
    if not values or not all(math.isfinite(v) and v >= 0 for v in values):
        raise UsageError(f"--temperatures must be numbers >= 0, got {text!r}")
    if len(set(values)) != len(values):
        raise UsageError(f"--temperatures repeats a value: {text!r}")
    return values


def _parser() -> argparse.ArgumentParser:
    p = T.parser(default_backend="")
    p.set_defaults(backend=None)  # mjx, unless --resume finds a serial reproduction
    p.prog = "python -m wheelleg_mjx.reproduce"
    p.description = (
        "Train many independent runs of the paper's learner (seeds × temperatures) at once in "
        "one program over the local GPUs (--backend mjx), or as serial runs, one process per "
        "CPU core (--backend serial), then evaluate each greedy policy over the step yaws."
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
    p.add_argument("--first-seed", type=int, dest="seed", help="the first seed (as --seed)")
    devices = next(a for a in p._actions if a.dest == "devices")
    devices.help = (
        "mjx: local devices (GPUs) the runs and their robots are split over: the runs over "
        "gcd(runs, N) of them, each run's robots over the rest, which must divide --num-envs "
        "(default: every local device)"
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="serial: runs trained at once, one process per core (default: os.cpu_count())",
    )
    p.add_argument(
        "--fig6",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="at the end, draw the paper's Fig. 6 over the runs (python -m wheelleg_mjx.fig6 "
        "on OUT, --eval-trial-time seconds per case, on --jobs processes) into OUT/fig6.png "
        "and fig6.json (default: on with --backend serial, off with mjx, whose runs keep only "
        "their last two checkpoints)",
    )
    return p


def draw_fig6(out: pathlib.Path, max_trial_time: float, jobs: int, trials: int, log=print) -> None:
    """Fig. 6 of the reproduction in ``out`` (:func:`wheelleg_mjx.fig6.draw`): every kept
    checkpoint of every run, greedy in C MuJoCo on the paper's cases, on ``jobs`` processes.
    Not again where ``out`` holds a Fig. 6 whose every run reaches ``trials`` (a resumed
    reproduction that had finished)."""
    from wheelleg_mjx import fig6

    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        points = json.loads((out / fig6.DATA_FILE).read_text())["points"]
        last: dict[str, int] = {}
        for point in points:
            last[point["run"]] = max(last.get(point["run"], 0), point["trials"])
        if last and min(last.values()) >= trials:
            log(f"Fig. 6 already in {out / fig6.DATA_FILE}")
            return
    log(f"Fig. 6: every checkpoint's greedy policy on the paper's cases, {jobs} jobs")
    fig6.draw([out], out, max_trial_time, log, jobs=jobs)
    log(f"Fig. 6 in {out / fig6.PLOT_FILE} (its numbers in {out / fig6.DATA_FILE})")


def _saved_backend(out: pathlib.Path) -> str | None:
    """The backend of the reproduction in ``out`` (None where its results.json is unreadable)."""
    try:
        return json.loads((out / RESULTS_FILE).read_text()).get("backend", "mjx")
    except (OSError, ValueError, AttributeError):
        return None


def read_saved(out: pathlib.Path, trials: int) -> tuple[TrainConfig, list[Run], dict[str, Any]]:
    """The config, the runs and the whole results.json of the reproduction to resume in
    ``out`` (either backend), ``trials`` replacing its count where it is not the default;
    UsageError where there is none or it cannot be read."""
    if not (out / RESULTS_FILE).is_file():
        raise UsageError(f"--resume {out}: no {RESULTS_FILE} there")
    try:
        saved = json.loads((out / RESULTS_FILE).read_text())
        config = TrainConfig.from_json(saved["config"])
        runs = [Run(**r) for r in saved["runs"]]
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"--resume {out}: unreadable {RESULTS_FILE} ({e})") from None
    if trials != TrainConfig().trials:
        config = dataclasses.replace(config, trials=trials)
    return config, runs, saved


def _runs_from_args(args: argparse.Namespace) -> list[Run]:
    """The runs of ``--seeds`` from ``--seed``, each at every temperature of ``--temperatures``
    (default: ``--temperature`` alone)."""
    temperatures = [args.temperature]
    if args.temperatures is not None:
        temperatures = parse_temperatures(args.temperatures)
    return make_runs(temperatures, args.seed, args.seeds)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    configure_jax()
    out = None
    try:
        if args.seeds <= 0:
            raise UsageError(f"--seeds must be a positive integer, got {args.seeds}")
        if args.jobs is not None and args.jobs <= 0:
            raise UsageError(f"--jobs must be a positive integer, got {args.jobs}")
        saved = None if args.resume is None else _saved_backend(args.resume)
        if saved is not None and args.backend not in (None, "auto", saved):
            raise UsageError(f"--resume {args.resume}: a {saved} reproduction, not {args.backend}")
        backend = saved or T.choose_backend(args.backend or "mjx")[0]
        if backend == "serial":
            from wheelleg_mjx import serial_reproduce

            return serial_reproduce.main_from_args(args, _runs_from_args(args))
        if args.resume is not None:
            out = args.resume
            config, runs, _ = read_saved(out, args.trials)
        else:
            config = T.config_from_args(args)
            runs = _runs_from_args(args)
            out = args.out or pathlib.Path("runs") / f"reproduce-{time.strftime('%Y%m%d-%H%M%S')}"
            if (out / RESULTS_FILE).exists():
                raise UsageError(f"--out {out} already holds a reproduction; use --resume {out}")
        reproduce(config, runs, out, resume=args.resume is not None, devices=args.devices)
        if args.fig6:
            draw_fig6(out, args.eval_trial_time, args.jobs or os.cpu_count() or 1, config.trials)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (Interrupted, KeyboardInterrupt) as e:
        return interrupt.report("wheelleg_mjx.reproduce", out, e)
    return 0


if __name__ == "__main__":
    sys.exit(main())
