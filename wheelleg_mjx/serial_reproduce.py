"""The serial backend of ``reproduce``: many serial runs at once, one process per CPU core.

    python -m wheelleg_mjx.reproduce --backend serial --seeds 8 --jobs 2 --out runs/repro-s
    python -m wheelleg_mjx.reproduce --resume runs/repro-s

Each run (a seed, or a seed × temperature of ``--temperatures``) is the paper's serial trainer
(:func:`wheelleg_mjx.serial.train`: one robot in C MuJoCo, one trial after another) in a
process of its own with XLA's CPU thread pool off, ``--jobs`` processes at a time, each pinned
to one of the cores this process may use (``taskset``) when ``--jobs`` is above 1. Each writes
a full run folder, ``DIR/seed-S`` (``DIR/seed-S-tT`` with several temperatures), as ``train
--backend serial --out`` does, so that ``evaluate``, ``fig6`` and ``render --run`` read it. The
same process then runs the run's greedy policy on the training track at :data:`EVAL_YAWS`
evenly spaced yaws in [0, yaw_max] on both mirror sides (as the MJX trainer's greedy
evaluation) and on the paper's 14 cases (:func:`wheelleg_mjx.evaluate.paper_suite`),
``--eval-trial-time`` seconds each, and writes them to the folder's ``greedy.json``. This
process prints the runs' progress and writes ``DIR/results.json`` with the keys of the MJX
backend's (:mod:`wheelleg_mjx.reproduce`; a chunk there is a block of ``--checkpoint-every``
trials here) plus the paper suite's, and the learning curve. ``--resume DIR`` skips the runs
that finished and continues the others from their last checkpoint."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from wheelleg_mjx import env as E
from wheelleg_mjx import interrupt, runner
from wheelleg_mjx.reproduce import (
    CURVE_FILE,
    RESULTS_FILE,
    Run,
    draw_fig6,
    greedy_summary,
    mean_sd,
    plot_learning_curve,
    read_saved,
)
from wheelleg_mjx.rollout import TrainConfig, evaluation_yaws
from wheelleg_mjx.runner import UsageError
from wheelleg_mjx.serial import TRIALS_FILE, format_duration

GREEDY_FILE = "greedy.json"  # a run's greedy evaluation; present once the run has finished
LOG_FILE = "serial.log"  # a run's process output
EVAL_YAWS = 16  # training-track yaws of the greedy evaluation, per mirror side
PROGRESS_INTERVAL = 30.0  # s between progress lines
# One core per process: XLA's CPU thread pool off, and the learner on the CPU.
WORKER_ENV = {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false", "JAX_PLATFORMS": "cpu"}


def folder_name(run: Run, several_temperatures: bool) -> str:
    """``seed-S``, or ``seed-S-tT`` when the reproduction has several temperatures."""
    name = f"seed-{run.seed}"
    return f"{name}-t{run.temperature:g}" if several_temperatures else name


def run_folders(out: pathlib.Path, runs: Sequence[Run]) -> list[pathlib.Path]:
    several = len({r.temperature for r in runs}) > 1
    return [out / folder_name(r, several) for r in runs]


# ----------------------------------------------------------------------------- one run (worker)


def run_one(
    folder: pathlib.Path,
    eval_trial_time: float,
    eval_yaws: int = EVAL_YAWS,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train the run of ``folder/config.json`` (from its last checkpoint if it has one), then
    evaluate its greedy policy; writes and returns ``folder/greedy.json``."""
    from wheelleg_mjx import serial

    config = serial.resume_config(folder, None)
    resume = bool(runner.checkpointer(folder, max_to_keep=None).all_steps())
    trainer = serial.train(config, folder, resume=resume, log=log)
    start = time.perf_counter()
    env = config.env
    yaws = evaluation_yaws(env.yaw_max, eval_yaws)
    sides = {}
    for side, mirror in (("direct", env.track.mirror), ("mirrored", not env.track.mirror)):
        log(f"greedy policy on the training track, {side} side, {eval_yaws} yaws")
        sides[side] = serial.greedy_training_track(
            trainer.weights, serial.eval_config(env, eval_trial_time, mirror), yaws
        )
    log("greedy policy on the paper's 14 cases")
    policy = trainer.greedy_policy()
    paper_env = serial.eval_config(env, eval_trial_time, env.track.mirror)
    paper = serial.greedy_paper_suite(policy, paper_env, log=log)
    greedy = {
        "trials_done": trainer.trials_done,
        "eval_trial_time": eval_trial_time,
        "training_track": sides,
        "paper_suite": paper,
        "seconds": time.perf_counter() - start,
    }
    (folder / GREEDY_FILE).write_text(json.dumps(greedy, indent=1))
    log(f"greedy evaluation in {greedy['seconds']:.0f} s: {folder / GREEDY_FILE}")
    return greedy


def _pin_to_one_core(cpu: int | None) -> None:
    """This process on core ``cpu`` only, and ended when its parent ends (Linux; else a no-op)."""
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass
    try:
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def worker_main(argv: list[str] | None = None) -> int:
    """``python -m wheelleg_mjx.serial_reproduce FOLDER``: one run's process (started by
    :func:`reproduce_serial`)."""
    p = argparse.ArgumentParser(prog="python -m wheelleg_mjx.serial_reproduce")
    p.add_argument("folder", type=pathlib.Path)
    p.add_argument("--eval-trial-time", type=float, required=True)
    p.add_argument("--eval-yaws", type=int, default=EVAL_YAWS)
    p.add_argument("--cpu", type=int, default=None)
    args = p.parse_args(argv)
    _pin_to_one_core(args.cpu)
    if hasattr(os, "sched_getaffinity"):
        print(f"cores: {sorted(os.sched_getaffinity(0))}", flush=True)
    from wheelleg_mjx import configure_jax

    configure_jax()
    try:
        log = lambda s: print(s, flush=True)  # noqa: E731
        run_one(args.folder, args.eval_trial_time, args.eval_yaws, log=log)
    except KeyboardInterrupt:  # Ctrl-C reaches every process of the terminal's group
        print("interrupted", flush=True)
        return interrupt.EXIT_CODE
    return 0


# ----------------------------------------------------------------------------- results.json


def _trials_so_far(folder: pathlib.Path) -> tuple[int, int]:
    """(trials done, successes) from a run's trials.jsonl, as far as it is written."""
    try:
        lines = (folder / TRIALS_FILE).read_text().splitlines()
    except OSError:
        return 0, 0
    lines = [x for x in lines if x.endswith("}")]
    return len(lines), sum('"outcome": "success"' in x for x in lines)


def _side_summary(sides: list[dict[str, Any]], yaw_max: float) -> dict[str, Any]:
    """The MJX backend's greedy summary of one side (:func:`reproduce._side_summary`) from the
    runs' :func:`wheelleg_mjx.serial.greedy_training_track` results."""
    outcomes = np.array([[E.OUTCOME_NAMES.index(o) for o in s["outcomes"]] for s in sides])
    summary = greedy_summary(outcomes, np.asarray(sides[0]["yaws"]), yaw_max)
    summary["mean_progress_m_per_run"] = [float(np.mean(s["progress_m"])) for s in sides]
    summary["mean_reward_per_run"] = [s["reward_sum"] / max(s["updates"], 1) for s in sides]
    summary["regular_share_away_from_obstacles_per_run"] = [
        runner.regular_share(s["free_action_counts"]) for s in sides
    ]
    return summary


def summarise(
    base: dict[str, Any], folders: Sequence[pathlib.Path], yaw_max: float
) -> dict[str, Any]:
    """``results.json`` from the run folders: ``base`` (config, runs, ...) with ``chunks`` (the
    blocks of trials every run has finished) and, once every run has, ``greedy``."""
    results = dict(base)
    rows = [
        [r for r in serial_rows(f / runner.METRICS_FILE) if r["kind"] == "train"] for f in folders
    ]
    blocks = min(len(r) for r in rows)
    results["chunks"] = [
        {
            "per_run": [r[i] for r in rows],
            "seconds": max(r[i]["seconds"] for r in rows),  # the slowest run's block
        }
        for i in range(blocks)
    ]
    greedy_files = [f / GREEDY_FILE for f in folders]
    if not all(g.is_file() for g in greedy_files):
        return results
    gs = [json.loads(g.read_text()) for g in greedy_files]
    g = _side_summary([x["training_track"]["direct"] for x in gs], yaw_max)
    g["mirrored"] = _side_summary([x["training_track"]["mirrored"] for x in gs], yaw_max)
    g["success_rate_both_sides_per_run"] = [
        (a + b) / 2
        for a, b in zip(
            g["success_rate_per_run"], g["mirrored"]["success_rate_per_run"], strict=True
        )
    ]
    g["trials_done_per_run"] = [x["trials_done"] for x in gs]
    g["seconds"] = max(x["seconds"] for x in gs)  # the slowest run's evaluation
    paper = [x["paper_suite"] for x in gs]
    g["paper_suite"] = {
        "cases": [r["case"] for r in paper[0]],
        "eval_trial_time": gs[0]["eval_trial_time"],
        "success_per_run": [[r["success"] for r in rs] for rs in paper],
        "successes_per_run": [sum(r["success"] for r in rs) for rs in paper],
        "mean_reward_per_run": [float(np.mean([r["mean_reward"] for r in rs])) for rs in paper],
        "regular_share_away_from_obstacles_per_run": [
            runner.regular_share(np.sum([r["free_actions"] for r in rs], axis=0)) for rs in paper
        ],
    }
    g["paper_per_run"] = paper  # per run, the rows of evaluate --suite paper --json
    results["greedy"] = g
    return results


def serial_rows(path: pathlib.Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def prepare(config: TrainConfig, runs: Sequence[Run], out: pathlib.Path) -> list[pathlib.Path]:
    """The runs' folders under ``out``, each with its ``config.json``."""
    folders = run_folders(out, runs)
    for r, folder in zip(runs, folders, strict=True):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / runner.CONFIG_FILE).write_text(json.dumps(r.config(config).to_json(), indent=2))
    return folders


def base_results(
    config: TrainConfig,
    runs: Sequence[Run],
    folders: Sequence[pathlib.Path],
    jobs: int,
    eval_trial_time: float,
) -> dict[str, Any]:
    """What ``results.json`` holds before any run has finished a block."""
    return {
        "config": config.to_json(),
        "runs": [dataclasses.asdict(r) for r in runs],
        "device": "cpu",
        "devices": 1,  # each run on one core of its own process; no accelerator is split
        "backend": "serial",
        "jobs": jobs,
        "run_folders": [f.name for f in folders],
        "eval_trial_time": eval_trial_time,
        "chunks": [],
    }


# ----------------------------------------------------------------------------- the jobs


@dataclasses.dataclass
class _Job:
    index: int
    folder: pathlib.Path
    proc: subprocess.Popen | None = None
    cpu: int | None = None
    started: float = 0.0
    state: str = "queued"  # queued, training, evaluating, done, failed
    trials_at_start: int = 0


def _finished(folder: pathlib.Path, trials: int) -> bool:
    file = folder / GREEDY_FILE
    if not file.is_file():
        return False
    try:
        return json.loads(file.read_text())["trials_done"] >= trials
    except (ValueError, KeyError):
        return False


def reproduce_serial(
    config: TrainConfig,
    runs: list[Run],
    out: pathlib.Path,
    jobs: int,
    eval_trial_time: float,
    resume: bool = False,
    log: Callable[[str], None] = print,
    eval_yaws: int = EVAL_YAWS,
    interval: float = PROGRESS_INTERVAL,
) -> dict[str, Any]:
    """Train and evaluate ``runs`` of the serial ``config``, ``jobs`` processes at a time, into
    ``out``; returns (and writes) ``results.json``. RuntimeError if a run's process failed."""
    out = pathlib.Path(out)
    folders = prepare(config, runs, out)
    base = base_results(config, runs, folders, jobs, eval_trial_time)

    def save() -> dict[str, Any]:
        results = summarise(base, folders, config.env.yaw_max)
        (out / RESULTS_FILE).write_text(json.dumps(results, indent=1))
        return results

    save()
    todo = [_Job(i, f) for i, f in enumerate(folders) if not _finished(f, config.trials)]
    done_before = len(folders) - len(todo)
    if resume:
        log(f"resumed {out}: {done_before} of {len(folders)} runs finished")
    # Several jobs: one core each, of the cores this process may use. One job: no pinning, so
    # that reproductions started side by side (each with --jobs 1) do not share one core.
    pin = jobs > 1 and hasattr(os, "sched_getaffinity")
    allowed = sorted(os.sched_getaffinity(0)) if pin else []
    log(
        f"{len(folders)} serial runs of {config.trials} trials, {jobs} at a time "
        f"(one process per core, C MuJoCo); logs in {out}/<run>/{LOG_FILE}"
    )
    env = {**os.environ, **WORKER_ENV}
    if os.environ.get("XLA_FLAGS"):
        env["XLA_FLAGS"] = f"{os.environ['XLA_FLAGS']} {WORKER_ENV['XLA_FLAGS']}"
    queue, running, finished = list(todo), [], []
    t0 = last = time.perf_counter()
    eval_seconds: list[float] = []

    def start(job: _Job) -> None:
        used = {j.cpu for j in running}
        free = [c for c in allowed if c not in used]
        job.cpu = free[0] if free else None
        job.trials_at_start = _trials_so_far(job.folder)[0]
        cmd = [sys.executable, "-m", "wheelleg_mjx.serial_reproduce", str(job.folder)]
        cmd += ["--eval-trial-time", repr(eval_trial_time), "--eval-yaws", str(eval_yaws)]
        if job.cpu is not None:
            cmd += ["--cpu", str(job.cpu)]
        with open(job.folder / LOG_FILE, "a") as f:
            job.proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
        job.started, job.state = time.perf_counter(), "training"
        running.append(job)

    def progress() -> str:
        parts, trained, remaining = [], 0, 0
        for job in sorted(running + queue + finished, key=lambda j: j.index):
            n, ok = _trials_so_far(job.folder)
            trained += max(0, n - job.trials_at_start) if job.state != "queued" else 0
            remaining += max(0, config.trials - n)
            if job.state == "training" and n >= config.trials:
                job.state = "evaluating"
            state = "" if job.state == "training" else f" {job.state}"
            parts.append(f"{job.folder.name} {n}/{config.trials} ({ok} successes){state}")
        elapsed = time.perf_counter() - t0
        left = ""
        if trained:
            seconds = remaining * elapsed / trained
            evals = sum(j.state != "done" for j in running + queue)
            if eval_seconds:
                seconds += np.mean(eval_seconds) * evals / jobs
            left = f" | about {format_duration(seconds)} left"
            if evals and not eval_seconds and remaining:  # no evaluation timed yet
                left = f" | about {format_duration(seconds)} of training left, then evaluations"
            elif evals and not eval_seconds:
                left = " | the greedy evaluations left"
        return f"[{format_duration(elapsed)}] " + " | ".join(parts) + left

    try:
        while queue or running:
            while queue and len(running) < jobs:
                start(queue.pop(0))
            time.sleep(0.2)
            for job in list(running):
                rc = job.proc.poll()
                if rc is None:
                    continue
                running.remove(job)
                finished.append(job)
                if rc == 0:
                    job.state = "done"
                    g = json.loads((job.folder / GREEDY_FILE).read_text())
                    eval_seconds.append(g["seconds"])
                    wins = sum(r["success"] for r in g["paper_suite"])
                    log(
                        f"{job.folder.name} done: {g['trials_done']} trials, its greedy "
                        f"policy crosses {wins} of the paper's {len(g['paper_suite'])} cases"
                    )
                else:
                    job.state = "failed"
                    log(
                        f"{job.folder.name} failed (exit code {rc}); its log: "
                        f"{job.folder / LOG_FILE}"
                    )
                save()
            if time.perf_counter() - last >= interval:
                last = time.perf_counter()
                log(progress())
                save()
    finally:
        for job in running:  # interrupted: end the processes this function started
            job.proc.terminate()
        for job in running:
            job.proc.wait()
    results = save()
    failed = [j.folder.name for j in finished if j.state == "failed"]
    if failed:
        raise RuntimeError(f"{len(failed)} runs failed ({', '.join(failed)}); see their logs")
    report(results, runs, log)
    log(f"results in {out / RESULTS_FILE}")
    if plot_learning_curve(results, out / CURVE_FILE):
        log(f"learning curve in {out / CURVE_FILE}")
    else:
        log("no learning curve: matplotlib is missing (pip install -e '.[plot]')")
    return results


def report(results: dict[str, Any], runs: Sequence[Run], log: Callable[[str], None]) -> None:
    """The greedy evaluation over the runs, per temperature."""
    g = results["greedy"]
    by_t: dict[float, list[int]] = {}
    for i, r in enumerate(runs):
        by_t.setdefault(r.temperature, []).append(i)
    n = len(g["yaws"])
    for t, idx in by_t.items():
        both = [g["success_rate_both_sides_per_run"][i] for i in idx]
        wins = [g["paper_suite"]["successes_per_run"][i] for i in idx]
        cases = len(g["paper_suite"]["cases"])
        shares = [g["regular_share_away_from_obstacles_per_run"][i] for i in idx]
        shares = [x if x is not None else float("nan") for x in shares]
        log(
            f"t = {t:g}, {len(idx)} seeds: training track ({n} yaws, both sides) "
            f"{mean_sd(both)}; paper's cases crossed {sum(wins)} of {cases * len(idx)} "
            f"(per seed {', '.join(map(str, wins))}); action 1 away from the obstacles "
            f"{mean_sd(shares)}"
        )


# ----------------------------------------------------------------------------- the CLI


def main_from_args(args: argparse.Namespace, runs: list[Run] | None) -> int:
    """``reproduce --backend serial``: the parsed flags of :mod:`wheelleg_mjx.reproduce` (its
    runs, or None on ``--resume``); UsageError on bad input."""
    from wheelleg_mjx import train as T

    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if jobs <= 0:
        raise UsageError(f"--jobs must be a positive integer, got {jobs}")
    if args.resume is None and (warning := T.serial_warning(args)):
        print(warning, file=sys.stderr)
    if args.resume is not None:
        out = args.resume
        config, runs, saved = read_saved(out, args.trials)
        eval_trial_time = saved.get("eval_trial_time", args.eval_trial_time)
    else:
        config = T.config_from_args(args, "serial")
        eval_trial_time = args.eval_trial_time
        out = args.out or pathlib.Path("runs") / f"reproduce-{time.strftime('%Y%m%d-%H%M%S')}"
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out} is a file, not a folder")
        if (out / RESULTS_FILE).exists():
            raise UsageError(f"--out {out} already holds a reproduction; use --resume {out}")
    try:
        reproduce_serial(
            config, runs, out, jobs, eval_trial_time, resume=args.resume is not None,
            log=lambda s: print(s, flush=True),
        )  # fmt: skip
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return interrupt.report("wheelleg_mjx.reproduce", out)
    if args.fig6 is not False:
        draw_fig6(out, eval_trial_time, jobs, config.trials, log=lambda s: print(s, flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(worker_main())
