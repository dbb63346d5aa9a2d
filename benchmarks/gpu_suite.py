"""Every measurement the GPU has to make, in one device call, most valuable first, in a budget.

One process runs the measurements below in this order (``--only NAME,...`` picks some; the
order stays). Before each it estimates its time (the table below, scaled by how the
measurements done so far compared with their estimates) and skips it, saying so, if the
estimate does not fit what is left of ``--budget-s``. The first one of the list always starts:
it is what the call is for. Each result is written as soon as it is known, one flat JSON file
per measurement in ``--out``, with the card, the versions, the date, the suite's command, the
equivalent stand-alone command and the numbers; a measurement still running at
``--limit-s`` is cut there, its partial results kept, and the suite prints its table and exits.

=============== ============================================================ ========= =====
name            what it runs (the same functions as the command)              GPU est.  quick
=============== ============================================================ ========= =====
learning        ``python -m wheelleg_mjx.reproduce --seeds 8 --num-envs 256``   560 s    92 s
                (500 flowing trials per run, then every greedy policy on both
                sides)
train           ``python -m wheelleg_mjx.train --num-envs 256`` (the README)    310 s    22 s
time_to_policy  ``benchmarks/time_to_policy.py --sizes 1024 --seeds 1            490 s     5 s
                --max-trials 2048 --serial-trials 3``
evaluate        ``evaluate --backend mjx --suite paper`` for the rule, the      1200 s    20 s
                committed serial policy (seed 1, 2026-12-17) and this call's     (120 s a
                learned policy, one MJX program per scene, scene after scene     scene)
                while the budget lasts
throughput      ``benchmarks/throughput.py --sizes 16384 --trial-time 1.5        190 s     4 s
                --serial-trials 1 --compare-envs 0`` (trainer, both ceilings,
                the fused serial trainer, bare ``mj_step``)
step_latency    ``benchmarks/step_latency.py --sizes 256,1024,4096``             420 s    32 s
precision       the trainer at 16,384 robots, 1.5 s trials, with
                ``jax_default_matmul_precision`` highest (the package's) and     90 s    33 s
                default, one after the other
=============== ============================================================ ========= =====

The GPU estimates are for an NVIDIA H100, from the figures of benchmarks/RESULTS.md: a batched
1 ms step of real trials costs 1.5 ms + 0.22 µs per robot (256 robots: 92 s a round of 60 s
trials in the rounds schedule, H200, 2026-12-16; 16,384 robots: 3.24 M steps/s, H100,
2026-12-14), a trainer, evaluation or stage program compiles in 15-45 s (24-32 s for the
trainer, 13-16 s for bare ``mjx.step``, H100, 2026-12-13/14; 37-45 s for ``reproduce``'s
stacked program). Training to T trials with B robots is counted as T / B trials of the full
length on every robot, rounded up to whole chunks (the run stops at the end of the chunk that
reaches T): an upper bound, since flowing trials that end early make room for the next at
once. Each is computed from its settings by the ``estimate_*`` functions below. The quick ones
are the CPU seconds each took in a ``--quick`` run on this project's 2-core CPU, measured with
other work on both cores (2026-12-18): 205-212 s in all, and as much wall time, its process
having about one core (412 s of CPU before ``--quick`` compiled without XLA's CPU fusion
emitters and the trainer traced its robots' state shapes once per program).
``--estimate NAME=S`` replaces one, ``--plan`` prints the plan and runs nothing. At these
estimates the whole list takes about 3,300 s of GPU: the default budget runs ``learning``
alone, and the suite prints the ``--only`` list of what it skipped, for the next call.

``--serial-jobs N`` starts a second process at once, beside the GPU measurements:
``python -m wheelleg_mjx.reproduce --backend serial --seeds N --jobs N`` (with
``--serial-args``, default ``--max-trial-time 40`` as the committed serial runs), on N of the
machine's CPU cores (the suite keeps the others), with ``JAX_PLATFORMS=cpu``. It needs
``reproduce`` to have a serial backend (probed with ``--help``; without one the suite says so
and skips it). Its ``results.json`` is collected into ``--out`` as ``serial_reproduce.json``
when it ends, or when the GPU measurements are done and the budget has ended, or at
``--limit-s``.

The device command (benchmarks/RESULTS.md; the wheels of /work/shared/DEVICE.md in
``.wheels``, carried):

    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \\
        --target .site .wheels/*.whl && export PYTHONPATH=$PWD/.site:$PWD && \\
      XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 \\
      python3 benchmarks/gpu_suite.py --out $OUT --serial-jobs 12

and the next calls the same with ``--only`` the list the previous one printed. On a CPU:

    python3 benchmarks/gpu_suite.py --quick --out /tmp/suite     # every measurement, toy size

``--quick`` checks that every measurement runs and writes its file; its numbers mean nothing.
It runs 2 robots (2 runs of 2 for ``learning``) in 0.9 s trials, with XLA's optimisations off
(``jax_disable_most_optimizations``: compiling, not running, is what costs on a CPU) and
without its CPU fusion emitters (``--xla_cpu_use_fusion_emitters=false`` added to
``XLA_FLAGS``: half the compile of an MJX program), the throughput without its two ceilings
and the step latency of ``mjx.step`` alone (each is one more compile; tests/test_benchmark.py
runs them), ``train`` with ``--backend mjx`` (on a CPU ``auto`` picks the serial trainer) and
chunks of one trial (3 decisions); its programs are shared where the sizes agree (train,
time_to_policy, throughput and precision compile one training chunk).

Files in ``--out``: at most 8 (what the device returns), names of letters, digits and ``._-``:
``<name>.json`` for each measurement that ran, ``serial_reproduce.json``, and, when there is
room for them, the learning curve and the throughput plot (PNG) and ``learning_runs.tar.gz``:
every learning run's ``config.json``, ``metrics.jsonl`` and ``policy.npz`` (refreshed with
each checkpoint, so a cut run's policy comes back too), which ``tar xzf`` turns into folders
that ``python -m wheelleg_mjx.evaluate --run runs/<name> --suite paper`` evaluates in C
MuJoCo. Every JSON also holds the
suite's plan at the time it was written (``suite``), so the last one written says what was
skipped. Nothing is installed. Exit code: 0, or 1 if a measurement failed (its JSON holds the
error; the others still run), 2 on bad input, 3 if ``--limit-s`` cut a measurement.
"""

from __future__ import annotations

import time

T0 = time.monotonic()  # the budget counts from the start of the process

import argparse  # noqa: E402
import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import importlib.metadata  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import shlex  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tarfile  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import traceback  # noqa: E402
import types  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

from wheelleg_mjx.cli import Parser, add_set_flag  # noqa: E402
from wheelleg_mjx.params import LearnerParams  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
MAX_FILES = 8  # the device returns at most this many files from $OUT
DEFAULT_BUDGET_S = 540.0
DEFAULT_LIMIT_S = 580.0  # a device command may run 600 s, the wheels' install included
REFERENCE_POLICY = ROOT / "benchmarks/results/serial-cpu-2026-12-17/defaults-seed1"
SERIAL_FILE = "serial_reproduce.json"
POLL_S = 10.0  # how often a running measurement's files are copied into --out
# --quick: XLA's CPU compiler without its MLIR fusion emitters, which halves the compile of
# an MJX program (train's quick chunk: 18 s of CPU against 39 s, measured with other work on
# the cores, 2026-12-18)
QUICK_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"

# ----------------------------------------------------------------------------- cost model (GPU)

DT = 1e-3  # s, the physics time step
STEP_S_FLOOR = 1.5e-3  # s, a batched 1 ms step of real trials, few robots
STEP_S_PER_ROBOT = 0.22e-6  # s, what each robot adds to it
COMPILE_S = 30.0  # a trainer chunk, an evaluation scene, the replay recorder
COMPILE_STACKED_S = 45.0  # reproduce's chunk, stacked over its runs
DECISION_S = 0.3  # s of simulated time per decision (a chunk is --chunk-decisions of them)
COMPILE_STAGE_S = 15.0  # one stage of step_latency, bare mjx.step
SERIAL_BENCH_S = 40.0  # throughput's serial rows: the fused trainer's build and compile


def step_s(robots: int) -> float:
    """Seconds of one batched 1 ms step of ``robots`` robots in real trials (H100)."""
    return STEP_S_FLOOR + STEP_S_PER_ROBOT * robots


def sim_s(robots: int, seconds: float) -> float:
    """Seconds for ``robots`` robots side by side to run ``seconds`` of simulated time."""
    return seconds / DT * step_s(robots)


def training_s(robots: int, trials: int, trial_s: float, chunk_s: float) -> float:
    """Seconds of flowing trials until ``trials`` have ended, at most: ``trials / robots``
    trials of the full ``trial_s`` one after another on every robot (a robot starts its next
    trial at the decision its last one ended), rounded up to whole chunks of ``chunk_s`` (the
    run stops at the end of the chunk that reaches them). Trials that end early shorten it."""
    full = math.ceil(trials / robots) * trial_s
    return sim_s(robots, math.ceil(full / chunk_s - 1e-9) * chunk_s)


def estimate_learning(
    seeds: int, num_envs: int, trials: int, trial_s: float, chunk_s: float = 15.0
) -> float:
    # one program for training and the greedy evaluation, one for the mirrored evaluation
    robots = seeds * num_envs
    greedy = 2 * sim_s(robots, trial_s)
    return 2 * COMPILE_STACKED_S + training_s(robots, trials * seeds, trial_s, chunk_s) + greedy


def estimate_train(num_envs: int, trials: int, trial_s: float, chunk_s: float = 15.0) -> float:
    greedy = sim_s(num_envs, trial_s)
    return COMPILE_S + training_s(num_envs, trials, trial_s, chunk_s) + greedy


def estimate_time_to_policy(
    sizes: list[int], seeds: int, eval_yaws: int, max_trials: int, trial_s: float
) -> float:
    total = SERIAL_BENCH_S
    for b in sizes:  # at most max_trials / b chunks of a trial, each and a greedy evaluation
        chunks = math.ceil(max_trials / b)
        total += 2 * COMPILE_S + seeds * chunks * (sim_s(b, trial_s) + sim_s(eval_yaws, trial_s))
    return total


def estimate_evaluate_scene(robots: int, trial_s: float) -> float:
    """One scene's program: compile, then every robot's full trial (the scan does not stop)."""
    return COMPILE_S + sim_s(robots, trial_s)


def estimate_throughput(b: int, trial_s: float) -> float:
    steps = trial_s / DT
    trainer = COMPILE_S + 2 * steps * step_s(b)  # a warm-up chunk and the timed one
    ceiling = COMPILE_STAGE_S + (1 + trial_s / 0.3) * 300 * step_s(b)
    replay = 2 * COMPILE_S + 3 * steps * step_s(b)  # record, then replay twice
    return SERIAL_BENCH_S + trainer + ceiling + replay


def estimate_step_latency(sizes: list[int], stages: int, steps: int, repeats: int, warmup_s):
    total = 0.0
    for b in sizes:
        total += COMPILE_S + warmup_s / DT * step_s(b)  # the robots' warm-up
        total += stages * (COMPILE_STAGE_S + (repeats + 1) * steps * step_s(b))
    return total


def estimate_precision(b: int, trial_s: float) -> float:
    return 2 * (COMPILE_S + 2 * trial_s / DT * step_s(b))


# ----------------------------------------------------------------------------- settings


@dataclasses.dataclass(frozen=True)
class Settings:
    """What each measurement runs: the GPU sizes, or the toy ones of ``--quick``."""

    quick: bool
    sets: tuple[str, ...] = ()

    # learning and train: the command lines' own flags
    @property
    def learning_argv(self) -> list[str]:
        argv = ["--seeds", "8", "--num-envs", "256"]
        if self.quick:  # chunks of one trial: 3 decisions
            argv = ["--seeds", "2", "--num-envs", "2", "--trials", "4", "--max-trial-time", "0.9"]
            argv += ["--eval-trial-time", "0.9", "--chunk-decisions", "3"]
        return argv + [x for s in self.sets for x in ("--set", s)]

    @property
    def train_argv(self) -> list[str]:
        argv = ["--num-envs", "256"]
        if self.quick:  # MJX (auto picks the serial trainer on a CPU); chunks of one trial,
            # the program of time_to_policy, throughput and precision
            argv = ["--backend", "mjx", "--num-envs", "2", "--trials", "4"]
            argv += ["--max-trial-time", "0.9", "--eval-trial-time", "0.9"]
            argv += ["--chunk-decisions", "3"]
        return argv + [x for s in self.sets for x in ("--set", s)]

    @property
    def ttp(self) -> types.SimpleNamespace:
        if self.quick:  # time_to_policy.py --quick
            return types.SimpleNamespace(
                sizes=[2],
                seeds=1,
                eval_yaws=2,
                max_trials=4,
                target=0.9,
                serial_trials=1,
                trial_s=0.9,
            )
        return types.SimpleNamespace(
            sizes=[1024],
            seeds=1,
            eval_yaws=64,
            max_trials=2048,
            target=0.9,
            serial_trials=3,
            trial_s=None,
        )

    @property
    def evaluate_trial_s(self) -> float | None:
        return 0.9 if self.quick else None

    @property
    def throughput(self) -> tuple[list[int], float, int]:
        """Sizes, trial time (s), timed serial trials."""
        return ([2], 0.9, 1) if self.quick else ([16384], 1.5, 1)  # quick: train's program

    @property
    def throughput_ceilings(self) -> bool:
        """Quick: no ceilings (three compiles; tests/test_benchmark.py runs them)."""
        return not self.quick

    @property
    def step_latency(self) -> types.SimpleNamespace:
        if self.quick:  # one stage: each costs a compile
            return types.SimpleNamespace(
                sizes=[2], steps=5, repeats=1, warmup=0.05, stages=["mjx.step"]
            )
        return types.SimpleNamespace(
            sizes=[256, 1024, 4096], steps=50, repeats=3, warmup=2.0, stages=None
        )

    @property
    def precision(self) -> tuple[int, float]:
        """Robots and trial time (s)."""
        return (2, 0.9) if self.quick else (16384, 1.5)  # quick: train's program

    def set_flags(self) -> str:
        return "".join(f" --set {shlex.quote(s)}" for s in self.sets)


def _trial_s(argv: list[str], default: float = LearnerParams().max_trial_time) -> float:
    return (
        float(argv[argv.index("--max-trial-time") + 1]) if "--max-trial-time" in argv else default
    )


def _flag(argv: list[str], flag: str, default: int) -> int:
    return int(argv[argv.index(flag) + 1]) if flag in argv else default


# ----------------------------------------------------------------------------- the measurements


@dataclasses.dataclass(frozen=True)
class Measurement:
    name: str
    what: str
    command: Callable[[Settings], str]  # the equivalent stand-alone command
    gpu_estimate: Callable[[Settings], float]
    quick_estimate: float  # s on a 2-core CPU, measured
    run: Callable[[Suite, Recorder], dict]
    headline: Callable[[dict], str]
    # A measurement that checks the budget between its parts starts when its first part fits.
    first_part: Callable[[Settings], float] | None = None


def _load_script(name: str):
    """``benchmarks/<name>.py`` as a module (registered, so that its dataclasses work)."""
    key = f"_gpu_suite_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, ROOT / "benchmarks" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key]


def _read_json(path: pathlib.Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _read_jsonl(path: pathlib.Path) -> list[dict]:
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return []
    rows = []
    for line in lines:
        with contextlib.suppress(ValueError):
            rows.append(json.loads(line))
    return rows


def _median(xs: list[float]) -> float | None:
    xs = sorted(x for x in xs if x is not None)
    if not xs:
        return None
    n = len(xs)
    return xs[n // 2] if n % 2 else (xs[n // 2 - 1] + xs[n // 2]) / 2


# -- learning


def learning_payload(folder: pathlib.Path) -> dict:
    """What ``reproduce`` has written so far into ``folder``, summarised.

    ``results.json`` holds the chunks and, at the end, the greedy evaluation on both sides;
    each run's ``metrics.jsonl`` holds its greedy evaluation on the unmirrored side as soon as
    that has run (kept in ``greedy_rows`` for a run cut during the mirrored evaluation).
    """
    results = _read_json(folder / "results.json")
    greedy_rows = {
        run.name: rows[-1]
        for run in sorted((folder / "runs").glob("*"))
        if (rows := [r for r in _read_jsonl(run / "metrics.jsonl") if r.get("kind") == "eval"])
    }
    summary: dict[str, Any] = {}
    if results:
        chunks = results.get("chunks", [])
        summary["runs"] = results.get("runs")
        summary["chunks_done"] = len(chunks)
        summary["chunk_seconds"] = [c.get("seconds") for c in chunks]
        # a run's row is None in the chunks after it has stopped; its rate None in a chunk
        # in which none of its trials ended
        summary["training_success_per_chunk"] = [
            [p and p.get("success_rate") for p in c["per_run"]] for c in chunks
        ]
        summary["trials_done_per_chunk"] = [
            [p and p.get("trials_done") for p in c["per_run"]] for c in chunks
        ]
        g = results.get("greedy")
        if g:
            both = g["success_rate_both_sides_per_run"]
            summary["greedy_success_per_run"] = g["success_rate_per_run"]
            summary["greedy_success_mirrored_per_run"] = g["mirrored"]["success_rate_per_run"]
            summary["greedy_success_both_sides_per_run"] = both
            summary["greedy_success_both_sides_median"] = _median(both)
            summary["greedy_runs_crossing_every_yaw_both_sides"] = sum(x == 1.0 for x in both)
            summary["greedy_by_yaw"] = g["by_yaw"]
            summary["greedy_seconds"] = g.get("seconds")
            summary["regular_share_away_from_obstacles_per_run"] = g[
                "regular_share_away_from_obstacles_per_run"
            ]
    if greedy_rows:
        summary["greedy_unmirrored_from_metrics"] = {
            k: r["success_rate"] for k, r in greedy_rows.items()
        }
    return {"summary": summary, "greedy_rows": greedy_rows, "results": results}


RUNS_ARCHIVE = "learning_runs.tar.gz"
RUN_FILES = ("config.json", "metrics.jsonl", "policy.npz")  # what evaluate --run reads


def pack_runs(folder: pathlib.Path, dest: pathlib.Path) -> bool:
    """``runs/<name>/`` of the reproduce folder ``folder``, each run's :data:`RUN_FILES` only
    (its orbax checkpoints are too deep to come back from the device), as one archive
    ``dest``; written whole or not at all. False when no run has a policy yet."""
    files = sorted(
        f for name in RUN_FILES for f in (folder / "runs").glob(f"*/{name}") if f.is_file()
    )
    if not any(f.name == "policy.npz" for f in files):
        return False
    part = dest.with_name(f".{dest.name}.part")  # a dot file: not counted as one of --out's
    with tarfile.open(part, "w:gz") as tar:
        for f in files:
            tar.add(f, arcname=str(f.relative_to(folder)))
    os.replace(part, dest)
    return True


def run_learning(suite: Suite, rec: Recorder) -> dict:
    from wheelleg_mjx import reproduce

    folder = suite.work / "learning"

    def payload() -> dict:
        # each run's policy.npz (written with every checkpoint) comes back in one archive,
        # for `evaluate --run runs/<name> --suite paper` in C MuJoCo
        if (RUNS_ARCHIVE in suite.extras or suite.room_for_extra()) and pack_runs(
            folder, suite.out / RUNS_ARCHIVE
        ):
            if RUNS_ARCHIVE not in suite.extras:
                suite.extras.append(RUNS_ARCHIVE)
        return learning_payload(folder)

    rec.poll(payload)
    code = reproduce.main([*suite.settings.learning_argv, "--out", str(folder)])
    if code != 0:
        raise RuntimeError(f"reproduce exited with code {code}")
    suite.extra_file(folder / reproduce.CURVE_FILE, "learning_curve.png")
    runs = sorted((folder / "runs").glob("*-seed0"))
    if runs and suite.learned_policy is None:
        suite.learned_policy = runs[0]
    return payload()


def learning_headline(p: dict) -> str:
    s = p.get("summary", {})
    if "greedy_success_both_sides_median" in s:
        n = len(s["greedy_success_both_sides_per_run"])
        return (
            f"greedy, both sides: median {s['greedy_success_both_sides_median']:.0%} of yaws "
            f"({n} runs; {s['greedy_runs_crossing_every_yaw_both_sides']} cross every yaw)"
        )
    return f"{s.get('chunks_done', 0)} chunks done, no greedy evaluation yet"


# -- train


def train_payload(folder: pathlib.Path, learning: dict | None) -> dict:
    rows = _read_jsonl(folder / "metrics.jsonl")
    train = [r for r in rows if r.get("kind") == "train"]
    evals = [r for r in rows if r.get("kind") == "eval"]
    summary: dict[str, Any] = {
        "chunks_done": len(train),
        "chunk_seconds": [r["seconds"] for r in train],
        "trials_done": [r.get("trials_done") for r in train],
        "steps_per_s": [r["steps_per_s"] for r in train],
        "running_steps_per_s": [r.get("running_steps_per_s") for r in train],
        "training_success": [r["success_rate"] for r in train],
    }
    if evals:
        summary["greedy_success"] = evals[-1]["success_rate"]
        summary["greedy_outcomes"] = evals[-1]["outcomes"]
        summary["greedy_seconds"] = evals[-1]["seconds"]
    # The README command is run 0 of reproduce's seeds (same seed and temperature): compare.
    if learning and evals:
        seed0 = {
            k: v
            for k, v in learning.get("summary", {})
            .get("greedy_unmirrored_from_metrics", {})
            .items()
            if k.endswith("-seed0")
        }
        if seed0:
            summary["reproduce_seed0_greedy_success"] = next(iter(seed0.values()))
    return {"summary": summary, "metrics": rows}


def run_train(suite: Suite, rec: Recorder) -> dict:
    from wheelleg_mjx import train as T

    folder = suite.work / "train"
    learning = suite.payloads.get("learning")
    rec.poll(lambda: train_payload(folder, learning))
    code = T.main([*suite.settings.train_argv, "--out", str(folder)])
    if code != 0:
        raise RuntimeError(f"train exited with code {code}")
    suite.learned_policy = folder  # the README command's policy first
    return train_payload(folder, learning)


def train_headline(p: dict) -> str:
    s = p.get("summary", {})
    secs = s.get("chunk_seconds") or []
    text = f"{len(secs)} chunks, {sum(secs) / max(len(secs), 1):.0f} s a chunk"
    if s.get("trials_done"):
        text += f", {s['trials_done'][-1]} trials"
    if "greedy_success" in s:
        text += f", greedy {s['greedy_success']:.0%} of yaws"
    return text


# -- time to a policy


def run_time_to_policy(suite: Suite, rec: Recorder) -> dict:
    ttp = _load_script("time_to_policy")
    o = suite.settings.ttp
    env = suite.env_config(o.trial_s)
    result: dict[str, Any] = {
        "target": o.target,
        "eval_yaws": o.eval_yaws,
        "max_trials": o.max_trials,
        "trial_time_s": env.learner.max_trial_time,
        "sizes": [],
        "note": "compile_s is near 0 where an earlier measurement of the call compiled the "
        "same program",
    }
    ttp.measure(env, o.sizes, o, result, save=lambda: rec.update(result))
    print(ttp.table(result), flush=True)
    return result


def ttp_headline(p: dict) -> str:
    parts = []
    for e in p.get("sizes", []):
        if e.get("median_s") is not None:
            parts.append(
                f"{e['num_envs']} robots: {e['median_s']:.0f} s ({e['median_trials']:.0f} trials)"
            )
        else:
            parts.append(f"{e['num_envs']} robots: not reached")
    serial = p.get("serial", {})
    if "projected_seconds_to_policy" in serial:
        parts.append(f"serial projected {serial['projected_seconds_to_policy']:.0f} s")
    return "; ".join(parts) or "nothing measured"


# -- the MJX evaluation of the paper's suite


def _scene_key(case) -> tuple:
    """The cases of one MJX program of evaluate_mjx: the training track of one mirror side
    (the step's yaw is traced), or one scene with its options."""
    options = dict(case.options)
    if case.scene == "training":
        return ("training", bool(options.get("mirror")))
    return (case.scene, tuple(sorted(options.items())))


def run_evaluate(suite: Suite, rec: Recorder) -> dict:
    from wheelleg_mjx import evaluate as V

    config = suite.env_config(suite.settings.evaluate_trial_s)
    cases = V.paper_suite()
    if suite.settings.quick:  # one program: the training track at 0°, unmirrored
        cases = [c for c in cases if _scene_key(c) == ("training", False)][:1]
    policies: list[tuple[str, str, Any, str]] = [("rule", "rule", None, "--policy rule")]
    ref = V.run_policy(REFERENCE_POLICY)
    rel = REFERENCE_POLICY.relative_to(ROOT)
    policies.append(("serial seed 1 (committed)", "learned", ref, f"--run {rel}"))
    if suite.learned_policy is not None:
        learned = V.run_policy(suite.learned_policy)
        policies.append(("learned in this call", "learned", learned, "--run DIR"))
    c_mujoco = {
        r["case"]: r["success"] for r in _read_jsonl(REFERENCE_POLICY / "greedy-paper.jsonl")
    }
    groups: dict[tuple, list] = {}
    for case in cases:
        groups.setdefault(_scene_key(case), []).append(case)
    trial_s = config.learner.max_trial_time
    flags = suite.settings.set_flags()
    if suite.settings.evaluate_trial_s is not None:
        flags += f" --max-trial-time {trial_s:g}"
    result: dict[str, Any] = {
        "trial_time_s": trial_s,
        "policies": [
            {
                "name": name,
                "command": f"python -m wheelleg_mjx.evaluate --backend mjx --suite paper "
                f"{flag}{flags}",
            }
            for name, _, _, flag in policies
        ],
        "scenes": [],
        "scenes_skipped": [],
        "cases": [],
        "c_mujoco_reference": {
            "serial seed 1 (committed)": c_mujoco,
            "rule": "14 of 14 (benchmarks/RESULTS.md, 2026-12-18)",
        },
    }
    for key, group in groups.items():
        robots = len(group) * len(policies)
        estimate = estimate_evaluate_scene(robots, trial_s)
        if suite.settings.quick:
            estimate = rec.measurement.quick_estimate
        if result["scenes"] and not suite.fits(estimate):
            result["scenes_skipped"].append(
                {
                    "scene": group[0].obstacle if key[0] != "training" else "training track",
                    "mirror": bool(dict(group[0].options).get("mirror")),
                    "estimate_s": estimate,
                }
            )
            print(
                f"  evaluate: skipped {group[0].label} (estimated {estimate:.0f} s, "
                f"{suite.left():.0f} s left)",
                flush=True,
            )
            rec.update(result)
            continue
        kinds = [kind for _, kind, _, _ in policies for _ in group]
        pols = [pol for _, _, pol, _ in policies for _ in group]
        reps = [case for _ in policies for case in group]
        t = time.perf_counter()
        rows = V.evaluate_mjx(kinds, reps, config, pols, log=lambda s: print(s, flush=True))
        wall = time.perf_counter() - t
        result["scenes"].append(
            {
                "cases": [c.label for c in group],
                "robots": robots,
                "wall_s_with_compile": wall,
                "estimate_s": estimate,
            }
        )
        for i, row in enumerate(rows):
            name = policies[i // len(group)][0]
            row = {"policy": name, **row}
            if name.startswith("serial") and row["case"] in c_mujoco:
                row["c_mujoco_success"] = c_mujoco[row["case"]]
            result["cases"].append(row)
        rec.update(result)
    result["crossed"] = {
        name: f"{sum(r['success'] for r in result['cases'] if r['policy'] == name)} of "
        f"{sum(r['policy'] == name for r in result['cases'])}"
        for name, *_ in policies
    }
    ref_rows = [r for r in result["cases"] if "c_mujoco_success" in r]
    result["serial_policy_agrees_with_c_mujoco"] = (
        f"{sum(r['success'] == r['c_mujoco_success'] for r in ref_rows)} of {len(ref_rows)}"
    )
    return result


def evaluate_headline(p: dict) -> str:
    crossed = p.get("crossed", {})
    text = "; ".join(f"{k}: {v}" for k, v in crossed.items())
    if p.get("scenes_skipped"):
        text += f" ({len(p['scenes_skipped'])} scenes skipped)"
    return text or "nothing measured"


# -- throughput


def run_throughput(suite: Suite, rec: Recorder) -> dict:
    import jax

    tp = _load_script("throughput")
    sizes, trial_s, serial_trials = suite.settings.throughput
    config = suite.env_config(trial_s)
    result: dict[str, Any] = {
        "trial_time_s": trial_s,
        "matmul_precision": jax.config.jax_default_matmul_precision,
        "rows": [],
    }

    def save(rows: list[dict]) -> None:
        tp.derive(rows, config)
        result["rows"] = rows
        rec.update(result)

    ceiling = suite.settings.throughput_ceilings
    rows = tp.measure(config, sizes, serial_trials, ceiling=ceiling, on_row=save)
    print(tp.table(rows), flush=True)
    if suite.room_for_extra():
        png = suite.out / "throughput.png"
        if tp.plot(rows, png, suite.card):
            suite.extras.append(png.name)
    return result


def throughput_headline(p: dict) -> str:
    rows = p.get("rows", [])
    trainer = [r for r in rows if r.get("name") == "MJX trainer" and "steps_per_s" in r]
    serial = next((r for r in rows if r.get("name") == "serial C MuJoCo trainer"), None)
    parts = [f"trainer {r['steps_per_s'] / 1e6:.3g} M steps/s @ {r['num_envs']}" for r in trainer]
    if trainer and "speedup_over_serial" in trainer[-1]:
        parts.append(f"{trainer[-1]['speedup_over_serial']:.0f}× serial")
    if trainer and "fraction_of_replay_ceiling" in trainer[-1]:
        parts.append(f"{trainer[-1]['fraction_of_replay_ceiling']:.0%} of replay")
    if serial:
        parts.append(f"serial {serial['steps_per_s'] / 1e3:.3g} K")
    return ", ".join(parts) or "nothing measured"


# -- step latency


def run_step_latency(suite: Suite, rec: Recorder) -> dict:
    from wheelleg_mjx import env as E

    sl = _load_script("step_latency")
    o = suite.settings.step_latency
    result: dict[str, Any] = {"warmup_s": o.warmup, "steps": o.steps, "repeats": o.repeats}
    env = E.make_env(suite.env_config())
    stages = o.stages or list(sl.STAGE_NAMES)
    sl.measure(env, o.sizes, o, stages, result, save=lambda: rec.update(result))
    print(sl.table(result), flush=True)
    return result


def step_latency_headline(p: dict) -> str:
    parts = []
    for r in p.get("rows", []):
        s = r.get("stages", {})
        if "trainer step" in s:
            parts.append(f"{r['num_envs']}: trainer step {s['trainer step']['step_ms']:.2f} ms")
        if "mjx.step" in s:
            parts.append(f"{r['num_envs']}: mjx.step {s['mjx.step']['step_ms']:.2f} ms")
    return ", ".join(parts) or "nothing measured"


# -- full-precision matmuls


def run_precision(suite: Suite, rec: Recorder) -> dict:
    import hashlib

    import jax

    from wheelleg_mjx import rollout

    tp = _load_script("throughput")
    b, trial_s = suite.settings.precision
    config = suite.env_config(trial_s)
    package = jax.config.jax_default_matmul_precision
    result: dict[str, Any] = {"num_envs": b, "trial_time_s": trial_s, "rows": []}
    hashes = []
    try:
        for precision in ("highest", "default"):
            if precision != jax.config.jax_default_matmul_precision:
                jax.config.update("jax_default_matmul_precision", precision)
                # compiled_chunk caches by the program's values, not by JAX's precision
                rollout._compiled.cache_clear()
            row, _ = tp.bench_trainer(config, b)
            # bench_trainer's program: a chunk as long as one trial
            chunk = config.decisions_per_trial
            cfg = rollout.TrainConfig(env=config, num_envs=b, trials=b, chunk_decisions=chunk)
            text = rollout.compiled_chunk(rollout.make_trainer(cfg)).as_text() or ""
            hashes.append(hashlib.sha256(text.encode()).hexdigest())
            result["rows"].append({"matmul_precision": precision, **row})
            rec.update(result)
    finally:
        if jax.config.jax_default_matmul_precision != package:
            jax.config.update("jax_default_matmul_precision", package)
            rollout._compiled.cache_clear()
    highest, default = (r["steps_per_s"] for r in result["rows"])
    result["highest_over_default"] = highest / default
    result["programs_differ"] = hashes[0] != hashes[1]
    return result


def precision_headline(p: dict) -> str:
    rows = p.get("rows", [])
    if len(rows) < 2:
        return "nothing measured"
    h, d = rows[0]["steps_per_s"], rows[1]["steps_per_s"]
    same = "" if p.get("programs_differ", True) else " (same program: precision ignored)"
    return f"highest {h / 1e6:.3g} M, default {d / 1e6:.3g} M steps/s: {h / d:.1%}{same}"


# -- the list, most valuable first


def _ttp_command(s: Settings) -> str:
    o = s.ttp
    cmd = (
        "python3 benchmarks/time_to_policy.py --quick"
        if s.quick
        else (
            f"python3 benchmarks/time_to_policy.py --sizes {','.join(map(str, o.sizes))} "
            f"--seeds {o.seeds} --max-trials {o.max_trials} --serial-trials {o.serial_trials}"
        )
    )
    return cmd + s.set_flags()


def _throughput_command(s: Settings) -> str:
    sizes, trial_s, serial = s.throughput
    ceiling = "" if s.throughput_ceilings else " --no-ceiling"
    return (
        f"python3 benchmarks/throughput.py --sizes {','.join(map(str, sizes))} "
        f"--trial-time {trial_s:g} --serial-trials {serial}{ceiling} --compare-envs 0"
        f"{s.set_flags()}"
    )


def _step_latency_command(s: Settings) -> str:
    o = s.step_latency
    stages = f" --stages {','.join(o.stages)}" if o.stages else ""
    return (
        f"python3 benchmarks/step_latency.py --sizes {','.join(map(str, o.sizes))} "
        f"--steps {o.steps} --repeats {o.repeats} --warmup {o.warmup:g}{stages}{s.set_flags()}"
    )


def _precision_command(s: Settings) -> str:
    b, trial_s = s.precision
    return (
        f"python3 benchmarks/throughput.py --sizes {b} --trial-time {trial_s:g} "
        f"--serial-trials 0 --no-ceiling --compare-envs 0 --matmul-precision highest|default"
        f"{s.set_flags()}"
    )


def _gpu_ttp(s: Settings) -> float:
    o = s.ttp
    return estimate_time_to_policy(
        o.sizes, o.seeds, o.eval_yaws, o.max_trials, o.trial_s or LearnerParams().max_trial_time
    )


def _training_shape(argv: list[str]) -> tuple[int, int, float, float]:
    """Robots, trials, trial and chunk seconds of a ``train`` or ``reproduce`` command line."""
    return (
        _flag(argv, "--num-envs", 256),
        _flag(argv, "--trials", 500),
        _trial_s(argv),
        _flag(argv, "--chunk-decisions", 50) * DECISION_S,
    )


def _gpu_step_latency(s: Settings) -> float:
    o = s.step_latency
    return estimate_step_latency(
        o.sizes, len(o.stages) if o.stages else 7, o.steps, o.repeats, o.warmup
    )


MEASUREMENTS: tuple[Measurement, ...] = (
    Measurement(
        "learning",
        "the MJX trainer's learning over its seeds, then each greedy policy on both sides",
        lambda s: "python -m wheelleg_mjx.reproduce " + shlex.join(s.learning_argv),
        lambda s: estimate_learning(
            _flag(s.learning_argv, "--seeds", 8), *_training_shape(s.learning_argv)
        ),
        92.0,
        run_learning,
        learning_headline,
    ),
    Measurement(
        "train",
        "the README's main command: its chunks' wall time and its greedy policy",
        lambda s: "python -m wheelleg_mjx.train " + shlex.join(s.train_argv),
        lambda s: estimate_train(*_training_shape(s.train_argv)),
        22.0,
        run_train,
        train_headline,
    ),
    Measurement(
        "time_to_policy",
        "wall time from a cold start until the greedy policy crosses, serial projection",
        _ttp_command,
        _gpu_ttp,
        5.0,
        run_time_to_policy,
        ttp_headline,
    ),
    Measurement(
        "evaluate",
        "the paper's 14 cases in MJX: the rule, the committed serial policy, this call's",
        lambda s: (
            "python -m wheelleg_mjx.evaluate --backend mjx --suite paper "
            "--policy rule | --run DIR" + s.set_flags()
        ),
        lambda s: 10 * estimate_evaluate_scene(9, s.evaluate_trial_s or 60.0),
        20.0,
        run_evaluate,
        evaluate_headline,
        first_part=lambda s: estimate_evaluate_scene(9, s.evaluate_trial_s or 60.0),
    ),
    Measurement(
        "throughput",
        "the trainer at the defaults, both ceilings and the fused serial trainer, one call",
        _throughput_command,
        lambda s: estimate_throughput(s.throughput[0][0], s.throughput[1]),
        4.0,
        run_throughput,
        throughput_headline,
    ),
    Measurement(
        "step_latency",
        "one batched 1 ms step and its stages at 256, 1024 and 4096 robots",
        _step_latency_command,
        _gpu_step_latency,
        32.0,
        run_step_latency,
        step_latency_headline,
    ),
    Measurement(
        "precision",
        "the trainer's speed at full-precision (highest) against default matmuls",
        _precision_command,
        lambda s: estimate_precision(*s.precision),
        33.0,
        run_precision,
        precision_headline,
    ),
)
NAMES = tuple(m.name for m in MEASUREMENTS)


# ----------------------------------------------------------------------------- the plan


def scale(done: list[tuple[float, float]]) -> float:
    """The factor for the next estimates from the (estimate, wall) of the measurements done:
    their total wall time over their total estimate, clamped to [0.5, 2]."""
    est = sum(e for e, _ in done)
    if est <= 0:
        return 1.0
    return min(2.0, max(0.5, sum(w for _, w in done) / est))


def quick_xla_flags(flags: str) -> str:
    """``XLA_FLAGS`` for ``--quick``: ``flags`` with :data:`QUICK_XLA_FLAG` added, unless
    they set that option already (the caller's choice stands)."""
    from wheelleg_mjx import with_xla_flag

    return with_xla_flag(flags, QUICK_XLA_FLAG)


def should_run(estimate_s: float, left_s: float, first: bool) -> bool:
    """The first measurement of the list always starts; the others when they fit."""
    return first or estimate_s <= left_s


# ----------------------------------------------------------------------------- the record


def card_name() -> str:
    """The GPU's name from nvidia-smi, else JAX's device kind (the CPU's, with its cores)."""
    try:
        r = subprocess.run(
            ["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        names = [x.strip() for x in r.stdout.splitlines() if x.strip()]
        if r.returncode == 0 and names:
            return ", ".join(
                f"{n} ×{names.count(n)}" if names.count(n) > 1 else n for n in dict.fromkeys(names)
            )
    except (OSError, subprocess.SubprocessError):
        pass
    import jax

    d = jax.devices()[0]
    if d.platform == "cpu":
        return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
    return d.device_kind


def versions() -> dict[str, str]:
    import jax
    import jaxlib
    import mujoco

    out = {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "mujoco": mujoco.__version__,
    }
    for dist in ("mujoco-mjx", "jax-cuda12-plugin", "jax-cuda13-plugin"):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            out[dist] = importlib.metadata.version(dist)
    return out


def _write_json(path: pathlib.Path, data: Any) -> None:
    """Write ``data`` as JSON, atomically (a reader never sees half a file)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str))
    os.replace(tmp, path)


class Recorder:
    """One measurement's JSON file: rewritten at every update, status and plan included."""

    def __init__(self, suite: Suite, measurement: Measurement, estimate_s: float):
        self.suite, self.measurement, self.estimate_s = suite, measurement, estimate_s
        self.payload: dict = {}
        self.poll_fn: Callable[[], dict] | None = None
        self.started = time.monotonic()
        self.cpu0 = time.process_time()
        self.last: dict = {}

    @property
    def path(self) -> pathlib.Path:
        return self.suite.out / f"{self.measurement.name}.json"

    def poll(self, fn: Callable[[], dict]) -> None:
        """``fn()`` gives the payload from the files the measurement writes; the suite calls
        it every POLL_S seconds while it runs, and when the limit cuts it."""
        self.poll_fn = fn

    def refresh(self) -> None:
        if self.poll_fn is not None:
            with contextlib.suppress(Exception):
                self.update(self.poll_fn())

    def update(self, payload: dict, status: str = "running", error: str | None = None) -> None:
        self.payload = payload
        s, m = self.suite, self.measurement
        data = {
            "measurement": m.name,
            "what": m.what,
            "status": status,
            "card": s.card,
            "versions": s.versions,
            "date": s.date,
            "quick": s.settings.quick,
            "command": m.command(s.settings),
            "suite_command": shlex.join([sys.executable, *s.argv]),
            "estimate_s": self.estimate_s,
            "wall_s": time.monotonic() - self.started,
            "cpu_s": time.process_time() - self.cpu0,  # this process's threads, all cores
            "result": payload,
        }
        if error:
            data["error"] = error
        self.last = data
        self.restamp()

    def restamp(self) -> None:
        """Rewrite the last record with the suite's plan as it stands now."""
        with self.suite.lock:
            self.last["suite"] = self.suite.plan_record()
            _write_json(self.path, self.last)


# ----------------------------------------------------------------------------- serial seeds


class SerialSeeds:
    """The second process: ``reproduce --backend serial`` on the CPU cores beside the GPU."""

    def __init__(self, suite: Suite, jobs: int, extra: list[str], cores: list[int] | None):
        self.suite, self.jobs, self.extra, self.cores = suite, jobs, extra, cores
        self.folder = suite.work / "serial"
        self.log = suite.work / "serial.log"
        self.proc: subprocess.Popen | None = None
        self.status = "probing"
        self.started: float | None = None
        self.argv: list[str] = []
        self.thread = threading.Thread(target=self._start, daemon=True)
        self.collected = False

    def start(self) -> None:
        self.write()
        self.thread.start()

    def _env(self) -> dict[str, str]:
        path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
        return {**os.environ, "PYTHONPATH": path, "JAX_PLATFORMS": "cpu"}

    def probe(self) -> str | None:
        """None when ``reproduce`` has a serial backend and ``--jobs``; else why not."""
        try:
            r = subprocess.run(
                [sys.executable, "-m", "wheelleg_mjx.reproduce", "--help"],
                capture_output=True,
                text=True,
                timeout=180,
                cwd=ROOT,
                env=self._env(),
            )
        except (OSError, subprocess.SubprocessError) as e:
            return f"reproduce --help failed ({e})"
        text = " ".join(r.stdout.split())
        if r.returncode != 0:
            return f"reproduce --help exited with {r.returncode}"
        if not re.search(r"--backend \{[^}]*\bserial\b", text) or "--jobs" not in text:
            return "this checkout's reproduce has no --backend serial and --jobs"
        return None

    def _start(self) -> None:
        reason = self.probe()
        if reason is not None:
            self.status = f"skipped: {reason}"
            print(f"serial seeds: {self.status}", flush=True)
            self.write()
            return
        n = str(self.jobs)
        self.argv = ["-m", "wheelleg_mjx.reproduce", "--backend", "serial", "--seeds", n]
        self.argv += ["--jobs", n, *self.extra, *self.suite.set_argv, "--no-fig6"]
        self.argv += ["--out", str(self.folder)]  # Fig. 6: afterwards, from its checkpoints
        with self.suite.lock:
            if self.collected:
                return
            log = open(self.log, "w")  # noqa: SIM115 - the child writes it
            self.proc = subprocess.Popen(
                [sys.executable, *self.argv],
                stdout=log,
                stderr=subprocess.STDOUT,
                cwd=ROOT,
                env=self._env(),
                start_new_session=True,  # its own group, so that its workers stop with it
            )
        if self.cores:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(self.proc.pid, self.cores)
        self.started = time.monotonic()
        self.status = "running"
        cores = f" on cores {self.cores[0]}-{self.cores[-1]}" if self.cores else ""
        print(f"serial seeds: started {shlex.join(self.argv)}{cores}", flush=True)
        self.write()

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def finish(self, until: float) -> None:
        """Wait for the child until ``until`` (monotonic), stop it if it still runs, collect."""
        self.thread.join(timeout=max(0.0, until - time.monotonic()))
        if self.proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=max(0.0, until - time.monotonic()))
        self.stop()

    def stop(self) -> None:
        with self.suite.lock:
            if self.collected:
                return
            self.collected = True
        if self.running():
            self.status = "stopped at the budget"
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        elif self.proc is not None:
            code = self.proc.returncode
            self.status = "done" if code == 0 else f"exited with code {code}"
        elif self.status == "probing":
            self.status = "skipped: the probe did not finish in time"
        self.write()

    def write(self) -> None:
        s = self.suite
        tail = ""
        with contextlib.suppress(OSError):
            tail = self.log.read_text()[-4000:]
        data = {
            "measurement": "serial",
            "what": "serial seeds on the CPU cores, in the same call",
            "status": self.status,
            "card": s.card,
            "cpu_cores": self.cores or os.cpu_count(),
            "versions": s.versions,
            "date": s.date,
            "command": shlex.join(["python", *self.argv]) if self.argv else None,
            "suite_command": shlex.join([sys.executable, *s.argv]),
            "wall_s": None if self.started is None else time.monotonic() - self.started,
            "result": _read_json(self.folder / "results.json"),
            "log_tail": tail,
        }
        with s.lock:
            _write_json(s.out / SERIAL_FILE, data)

    def headline(self) -> str:
        return self.status


# ----------------------------------------------------------------------------- the suite


class Suite:
    def __init__(self, args, argv: list[str]):
        self.args, self.argv = args, argv
        self.settings = Settings(quick=args.quick, sets=tuple(args.set))
        self.set_argv = [x for s in args.set for x in ("--set", s)]
        self.out: pathlib.Path = args.out
        self.work = pathlib.Path(".")  # a new folder, made by run()
        self.budget_end = T0 + args.budget_s
        self.limit_end = T0 + args.limit_s
        self.lock = threading.RLock()
        self.closing = False
        self.chosen = [m for m in MEASUREMENTS if m.name in args.only]
        self.overrides = dict(args.estimate)
        self.plan: dict[str, dict] = {
            m.name: {"status": "pending", "estimate_s": self.estimate(m, 1.0)} for m in self.chosen
        }
        self.done: list[tuple[float, float]] = []
        self.payloads: dict[str, dict] = {}
        self.learned_policy: pathlib.Path | None = None
        self.extras: list[str] = []
        self.current: Recorder | None = None
        self.last_rec: Recorder | None = None
        self.serial: SerialSeeds | None = None
        self.card = "?"
        self.versions: dict[str, str] = {}
        self.date = time.strftime("%Y-%m-%d %H:%M %Z")
        self.failed = False

    # -- time

    def left(self) -> float:
        return self.budget_end - time.monotonic()

    def estimate(self, m: Measurement, factor: float | None = None) -> float:
        if m.name in self.overrides:
            return self.overrides[m.name]
        base = m.quick_estimate if self.settings.quick else m.gpu_estimate(self.settings)
        return base * (scale(self.done) if factor is None else factor)

    def fits(self, estimate_s: float) -> bool:
        return estimate_s * scale(self.done) <= self.left()

    def env_config(self, trial_s: float | None = None):
        """The package's defaults with ``--set``, and the trial length if given."""
        from wheelleg_mjx import env as E
        from wheelleg_mjx.cli import apply_overrides

        config = apply_overrides(E.EnvConfig(), self.args.set)
        if trial_s is not None:
            # training and greedy trials alike (the quick programs are shared)
            lp = dataclasses.replace(
                config.learner, max_trial_time=trial_s, eval_trial_time=trial_s
            )
            config = dataclasses.replace(config, learner=lp)
        return config

    # -- files

    def room_for_extra(self) -> bool:
        """Whether one more file fits under --out beside every JSON the suite may still write."""
        pending = [n for n, p in self.plan.items() if p["status"] in ("pending", "running")]
        files = {p.name for p in self.out.iterdir() if p.is_file() and not p.name.startswith(".")}
        files |= {f"{n}.json" for n in pending}
        if self.serial is not None:
            files.add(SERIAL_FILE)
        return len(files) < MAX_FILES

    def extra_file(self, src: pathlib.Path, name: str) -> None:
        if src.is_file() and self.room_for_extra():
            shutil.copyfile(src, self.out / name)
            self.extras.append(name)

    def plan_record(self) -> dict:
        """The plan as it stands (call it holding the lock: the plan changes under it)."""
        return {
            "budget_s": self.args.budget_s,
            "limit_s": self.args.limit_s,
            "elapsed_s": time.monotonic() - T0,
            "measurements": json.loads(json.dumps(self.plan)),
            "serial": None if self.serial is None else self.serial.status,
            "extras": self.extras,
        }

    # -- running

    def run(self) -> int:
        self.out.mkdir(parents=True, exist_ok=True)
        if self.args.work is not None:
            self.args.work.mkdir(parents=True, exist_ok=True)
        self.work = pathlib.Path(tempfile.mkdtemp(prefix="gpu_suite-", dir=self.args.work))
        cores = self._split_cores()
        if self.settings.quick:  # before JAX starts its CPU client, which reads them
            os.environ["XLA_FLAGS"] = quick_xla_flags(os.environ.get("XLA_FLAGS", ""))
        from wheelleg_mjx import configure_jax

        configure_jax()
        import jax

        if self.settings.quick:  # toy sizes: compiling costs more than running unoptimised
            jax.config.update("jax_disable_most_optimizations", True)
        if self.args.compile_cache is not None:
            jax.config.update("jax_compilation_cache_dir", str(self.args.compile_cache))
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        self.card, self.versions = card_name(), versions()
        print(
            f"gpu_suite: {self.card}; {self._versions_line()}; {self.date}; budget "
            f"{self.args.budget_s:.0f} s, limit {self.args.limit_s:.0f} s; work folder "
            f"{self.work}",
            flush=True,
        )
        if self.args.serial_jobs:
            self.serial = SerialSeeds(self, self.args.serial_jobs, self.args.serial_args, cores)
            self.serial.start()
        watchdog = threading.Timer(max(0.0, self.limit_end - time.monotonic()), self._cut)
        watchdog.daemon = True
        watchdog.start()
        poller = threading.Thread(target=self._poll, daemon=True)
        poller.start()
        try:
            for i, m in enumerate(self.chosen):
                self._one(m, first=i == 0)
            with self.lock:
                self.closing = True  # the limit no longer cuts: what is left ends by itself
            if self.serial is not None:
                if self.serial.running() or self.serial.thread.is_alive():
                    print("serial seeds: waiting for them until the budget ends", flush=True)
                self.serial.finish(until=min(self.budget_end, self.limit_end))
        finally:
            with self.lock:
                self.closing = True
            watchdog.cancel()
            if self.serial is not None:
                self.serial.stop()
        print(self.table(), flush=True)
        return 1 if self.failed else 0

    def _split_cores(self) -> list[int] | None:
        """With --serial-jobs N: the last N cores for the serial process, the rest for this
        one (None, and no pinning, when fewer than N + 2 cores are there)."""
        n = self.args.serial_jobs
        if not n or not hasattr(os, "sched_getaffinity"):
            return None
        cores = sorted(os.sched_getaffinity(0))
        if len(cores) < n + 2:
            print(
                f"serial seeds: {len(cores)} cores for {n} jobs; no pinning, the serial "
                "rows of the GPU measurements share the cores",
                flush=True,
            )
            return None
        os.sched_setaffinity(0, cores[:-n])
        return cores[-n:]

    def _mark(self, name: str, **fields: Any) -> None:
        with self.lock:
            self.plan[name].update(fields)

    def _one(self, m: Measurement, first: bool) -> None:
        estimate = self.estimate(m)
        start_estimate = estimate
        if m.first_part is not None and m.name not in self.overrides and not self.settings.quick:
            start_estimate = m.first_part(self.settings) * scale(self.done)
        left = self.left()
        self._mark(m.name, estimate_s=estimate)
        if not should_run(start_estimate, left, first):
            reason = f"skipped: estimated {start_estimate:.0f} s, {max(left, 0):.0f} s left"
            self._mark(m.name, status=reason)
            print(f"[{m.name}] {reason} of the {self.args.budget_s:.0f} s budget", flush=True)
            if self.last_rec is not None:  # the last file written says what was skipped
                self.last_rec.restamp()
            return
        note = "" if start_estimate <= left else " (over the budget: the first of the list runs)"
        print(
            f"[{m.name}] {m.what}; estimated {estimate:.0f} s, {left:.0f} s left{note}", flush=True
        )
        print(f"[{m.name}] same as: {m.command(self.settings)}", flush=True)
        rec = Recorder(self, m, estimate)
        self._mark(m.name, status="running")
        with self.lock:
            self.current = self.last_rec = rec
        rec.update({})
        t = time.monotonic()
        try:
            payload = m.run(self, rec)
        except Exception as e:  # noqa: BLE001 - one failure must not lose the call
            wall = time.monotonic() - t
            self.failed = True
            err = f"{type(e).__name__}: {e}"
            self._mark(m.name, status=f"failed: {err}"[:300], wall_s=wall)
            rec.refresh()
            rec.update(rec.payload, status="failed", error=traceback.format_exc()[-6000:])
            print(f"[{m.name}] failed after {wall:.0f} s: {err}", flush=True)
        else:
            wall = time.monotonic() - t
            self.payloads[m.name] = payload
            self._mark(m.name, status="done", wall_s=wall, headline=m.headline(payload))
            self.done.append((self.estimate(m, 1.0), wall))
            rec.update(payload, status="done")
            print(f"[{m.name}] done in {wall:.0f} s: {self.plan[m.name]['headline']}", flush=True)
        finally:
            with self.lock:
                self.current = None

    def _poll(self) -> None:
        while True:
            time.sleep(POLL_S)
            with self.lock:
                rec = self.current
            if rec is not None:
                rec.refresh()

    def _cut(self) -> None:
        """At --limit-s: keep what the running measurement has, stop the serial process,
        print the table and end the process (whatever goes wrong on the way)."""
        try:
            with self.lock:
                if self.closing:
                    return
                self.closing = True
                rec = self.current
                for p in self.plan.values():
                    if p["status"] == "pending":
                        p["status"] = "not started: the limit came first"
                if rec is not None:
                    self.plan[rec.measurement.name].update(
                        status=f"cut at the {self.args.limit_s:.0f} s limit",
                        wall_s=time.monotonic() - rec.started,
                    )
                    rec.refresh()
                    rec.update(rec.payload, status="cut")
            print(f"gpu_suite: the {self.args.limit_s:.0f} s limit; stopping", flush=True)
            if self.serial is not None:
                self.serial.stop()
            print(self.table(), flush=True)
        except BaseException:  # noqa: BLE001 - the process must end here all the same
            traceback.print_exc()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(3)

    # -- the table

    def _versions_line(self) -> str:
        return ", ".join(f"{k} {v}" for k, v in self.versions.items())

    def table(self) -> str:
        lines = [
            f"card: {self.card}",
            f"versions: {self._versions_line()}",
            f"date: {self.date}; {time.monotonic() - T0:.0f} s of the {self.args.budget_s:.0f} s "
            f"budget{' (--quick)' if self.settings.quick else ''}",
            f"{'measurement':<15} {'wall s':>7} {'est. s':>7}  result",
        ]
        for name, p in self.plan.items():
            wall = f"{p['wall_s']:7.0f}" if "wall_s" in p else f"{'-':>7}"
            result = p.get("headline") if p["status"] == "done" else p["status"]
            lines.append(f"{name:<15} {wall} {p['estimate_s']:7.0f}  {result}")
        if self.serial is not None:
            lines.append(f"{'serial seeds':<15} {'':>7} {'':>7}  {self.serial.headline()}")
        rest = [
            n for n, p in self.plan.items() if p["status"].startswith(("skipped", "not st", "cut"))
        ]
        if rest:
            lines.append(f"next call: --only {','.join(rest)}")
        lines.append(
            f"files in {self.out}: {', '.join(sorted(p.name for p in self.out.iterdir()))}"
        )
        return "\n".join(lines)

    def print_plan(self) -> str:
        lines = [f"{'measurement':<15} {'est. s':>7}  same as"]
        for m in self.chosen:
            lines.append(f"{m.name:<15} {self.estimate(m, 1.0):7.0f}  {m.command(self.settings)}")
        total = sum(self.estimate(m, 1.0) for m in self.chosen)
        lines.append(f"{'total':<15} {total:7.0f}  (budget {self.args.budget_s:.0f} s)")
        return "\n".join(lines)


# ----------------------------------------------------------------------------- the CLI


def _parser() -> Parser:
    doc = __doc__.split("The device command")[1].split("Files in")[0]
    p = Parser(
        prog="benchmarks/gpu_suite.py",
        description=__doc__.splitlines()[0],
        epilog="The device command" + doc,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--out",
        type=pathlib.Path,
        default=pathlib.Path("gpu_suite_out"),
        help="folder of the JSON files, one per measurement (default gpu_suite_out)",
    )
    p.add_argument(
        "--only",
        default=",".join(NAMES),
        help=f"comma-separated measurements, run in this order whatever the order "
        f"given (default all: {','.join(NAMES)})",
    )
    p.add_argument(
        "--budget-s",
        type=float,
        default=DEFAULT_BUDGET_S,
        help=f"seconds from the start in which to start measurements "
        f"(default {DEFAULT_BUDGET_S:.0f})",
    )
    p.add_argument(
        "--limit-s",
        type=float,
        default=DEFAULT_LIMIT_S,
        help=f"seconds from the start at which a running measurement is cut, its "
        f"partial results kept (default {DEFAULT_LIMIT_S:.0f})",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="every measurement at a toy size, for a CPU (about 3.5 CPU minutes on 2 cores)",
    )
    p.add_argument(
        "--estimate",
        action="append",
        default=[],
        metavar="NAME=SECONDS",
        help="replace one measurement's estimate (repeatable)",
    )
    p.add_argument(
        "--plan", action="store_true", help="print the plan and its estimates; run nothing"
    )
    p.add_argument(
        "--serial-jobs",
        type=int,
        default=0,
        help="start reproduce --backend serial --seeds N --jobs N beside the GPU "
        "measurements, on N CPU cores (default 0: no)",
    )
    p.add_argument(
        "--serial-args",
        default="--max-trial-time 40",
        help="more flags for the serial reproduce (default: --max-trial-time 40)",
    )
    p.add_argument(
        "--compile-cache",
        type=pathlib.Path,
        default=None,
        metavar="DIR",
        help="JAX's persistent compilation cache in DIR: a second run there skips the compiles "
        "of the evaluation and the latency stages (JAX keeps no program with a host callback, "
        "as the trainer's chunks are: they compile every time)",
    )
    p.add_argument(
        "--work",
        type=pathlib.Path,
        default=None,
        help="folder for the runs' own outputs (default: a new temporary folder)",
    )
    add_set_flag(p)
    return p


def parse_args(argv: list[str] | None):
    p = _parser()
    args = p.parse_args(argv)
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in NAMES]
    if unknown or not names:
        p.error(
            f"--only: unknown {', '.join(map(repr, unknown)) or 'empty list'} "
            f"(names: {', '.join(NAMES)})"
        )
    args.only = set(names)
    for flag in ("budget_s", "limit_s"):
        v = getattr(args, flag)
        if not (math.isfinite(v) and v > 0):
            p.error(f"--{flag.replace('_', '-')} must be a positive number of seconds, got {v}")
    if args.budget_s > args.limit_s:
        p.error(f"--budget-s {args.budget_s:g} exceeds --limit-s {args.limit_s:g}")
    if args.serial_jobs < 0:
        p.error(f"--serial-jobs must be >= 0, got {args.serial_jobs}")
    try:
        args.serial_args = shlex.split(args.serial_args)
    except ValueError as e:
        p.error(f"--serial-args: {e}")
    estimates = {}
    for text in args.estimate:
        name, eq, value = text.partition("=")
        try:
            seconds = float(value)
        except ValueError:
            seconds = float("nan")
        if not eq or name not in NAMES or not (math.isfinite(seconds) and seconds > 0):
            p.error(
                f"--estimate {text!r}: expected NAME=SECONDS with NAME one of "
                f"{', '.join(NAMES)} and SECONDS > 0"
            )
        estimates[name] = seconds
    args.estimate = estimates
    if args.out.exists() and not args.out.is_dir():
        p.error(f"--out {args.out} is a file, not a folder")
    if args.compile_cache is not None and args.compile_cache.is_file():
        p.error(f"--compile-cache {args.compile_cache} is a file, not a folder")
    if args.work is not None and args.work.exists() and not args.work.is_dir():
        p.error(f"--work {args.work} is a file, not a folder")
    if args.set:
        from wheelleg_mjx import env as E
        from wheelleg_mjx.cli import apply_overrides

        try:
            apply_overrides(E.EnvConfig(), args.set)
        except ValueError as e:
            p.error(str(e))
    return args


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    suite = Suite(args, [str(pathlib.Path(__file__).relative_to(ROOT)), *argv])
    if args.plan:
        print(suite.print_plan())
        return 0
    return suite.run()


if __name__ == "__main__":
    sys.exit(main())
