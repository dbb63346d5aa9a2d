"""Fig. 6 of the paper: the greedy policy's mean reward per obstacle against the learning trials.

    python -m wheelleg_mjx.fig6 --run runs/a                       # one run's checkpoints
    python -m wheelleg_mjx.fig6 --run runs/repro --jobs 8          # a reproduction, over seeds
    python -m wheelleg_mjx.fig6 --run runs/s0 --run runs/s1        # several runs

Every saved checkpoint of every run (and the run's starting weights, at 0 trials) is evaluated
greedily, without learning, on the paper's suite (:func:`wheelleg_mjx.evaluate.paper_suite`:
the training track at three yaws, the cylinder at 10°, 20° and 30°, the beam heap; both mirror
sides) in C MuJoCo, one checkpoint per task on ``--jobs`` processes. ``--run`` takes a
``train`` run (``config.json`` and ``checkpoints/``) or a reproduction folder
(``results.json``): its stacked ``checkpoints/`` (``reproduce`` on MJX, one run per seed and
temperature along a leading axis) or its per-run folders ``seed-S/`` or ``seed-S-tT/``, each
with ``checkpoints/`` (a serial reproduction).

The figure has one panel per temperature: for each of the five obstacles, the mean eq. (4)
reward over the seeds against the trials behind the policy, the seeds' min-max band shaded;
the marker's area is the share of the seeds whose policy crossed the obstacle in every one of
its cases (a cross where none did). ``fig6.json`` holds every seed's numbers and the summary
over seeds; ``fig6.png`` the plot, beside the run (several runs: in their common folder).
matplotlib draws it (``pip install -e ".[plot]"``). Only the checkpoints a run kept can be
drawn (``train`` keeps its last two).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import multiprocessing
import os
import pathlib
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from wheelleg_mjx import configure_jax
from wheelleg_mjx import evaluate as ev
from wheelleg_mjx.cli import Parser, max_trial_time_error

DATA_FILE = "fig6.json"
PLOT_FILE = "fig6.png"
OBSTACLE_SCENES = ("training", "cylinder", "beams")  # --obstacles: the suite's scene kinds


def obstacle_name(result: dict[str, Any]) -> str:
    """The Fig. 6 line a case belongs to: training track, cylinder at 10°/20°/30°, beam heap."""
    scene, options = result["scene"], result["options"]
    if scene == "training":
        return "training track"
    if scene == "cylinder":
        return f"cylinder at {options.get('angle', 10.0):g}°"
    if scene == "beams":
        return "beam heap"
    return ev.Case(scene, tuple(sorted(options.items()))).obstacle


def summarise(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per obstacle: mean eq. (4) reward, the share of its cases that crossed, and whether
    all of them did (``crossed``)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault(obstacle_name(r), []).append(r)
    return {
        name: {
            "mean_reward": float(np.mean([r["mean_reward"] for r in rs])),
            "success_rate": float(np.mean([r["success"] for r in rs])),
            "crossed": bool(all(r["success"] for r in rs)),
            "cases": len(rs),
        }
        for name, rs in groups.items()
    }


# ----------------------------------------------------------------------------- what to evaluate


@dataclasses.dataclass(frozen=True)
class Source:
    """One training run whose checkpoints are drawn."""

    name: str  # how fig6.json names it
    checkpoints: pathlib.Path  # the folder whose checkpoints/ holds its weights
    index: int | None  # the run's index along a stacked checkpoint's leading axis, or None
    config_folder: pathlib.Path  # where evaluate.run_config reads its config
    temperature: float | None
    seed: int | None


def _train_run(folder: pathlib.Path, name: str | None = None) -> Source:
    """A folder written like ``train --out`` (config.json, checkpoints/)."""
    from wheelleg_mjx import train as T

    temperature = seed = None
    file = folder / T.CONFIG_FILE
    if file.is_file():
        try:
            config = T.TrainConfig.from_json(json.loads(file.read_text()))
        except (ValueError, KeyError, TypeError) as e:
            raise ev.UsageError(f"--run {folder}: unreadable {T.CONFIG_FILE} ({e})") from None
        temperature, seed = config.env.learner.temperature, config.seed
    return Source(name or str(folder), folder, None, folder, temperature, seed)


def sources(folder: pathlib.Path) -> list[Source]:
    """The runs of ``--run folder``: a train run, or every run of a reproduction folder.

    UsageError (one line) when a run or its checkpoints cannot be found or read.
    """
    from wheelleg_mjx import report
    from wheelleg_mjx import reproduce as R

    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise ev.UsageError(f"--run {folder}: no such folder")
    if not (folder / R.RESULTS_FILE).is_file():
        found = [_train_run(folder)]
    else:
        try:
            runs = report.load_results(folder)["runs"]
        except report.ReportError as e:
            raise ev.UsageError(f"--run {e}") from None
        several = len({r["temperature"] for r in runs}) > 1
        found = []
        for i, run in enumerate(runs):
            label = f"{folder} t={run['temperature']:g} seed {run['seed']}"
            label = label if several else f"{folder} seed {run['seed']}"
            if ev.checkpoint_steps(folder):  # stacked: reproduce on MJX
                t, s = run["temperature"], run["seed"]
                found.append(Source(label, folder, i, folder, t, s))
                continue
            sub = report.run_folder(folder, run, runs)
            if sub is None:
                want = f"seed-{run['seed']}" + (f"-t{run['temperature']:g}" if several else "")
                raise ev.UsageError(f"--run {folder}: no checkpoints/ and no run folder {want}/")
            source = _train_run(sub, label)
            if not (sub / "config.json").is_file():  # the reproduction's config
                source = dataclasses.replace(source, config_folder=folder)
            found.append(
                dataclasses.replace(source, temperature=run["temperature"], seed=run["seed"])
            )
    for source in found:
        ev.run_config(source.config_folder)  # readable, or UsageError
        if not ev.checkpoint_steps(source.checkpoints):
            raise ev.UsageError(f"--run {source.checkpoints}: no checkpoint there")
    return found


@dataclasses.dataclass(frozen=True)
class Task:
    """One greedy policy to evaluate on the cases: a run's checkpoint (or its start)."""

    source: int  # index into the sources
    trials: int  # the learning trials behind the policy
    policy: Any  # wheelleg_mjx.policy.Policy
    config: Any  # the run's wheelleg_mjx.env.EnvConfig


def tasks(found: Sequence[Source], max_trial_time: float | None = None) -> list[Task]:
    """Every checkpoint of every source, and its starting weights (0 trials)."""
    out, loaded = [], {}
    for k, source in enumerate(found):
        config = ev.evaluation_config(ev.run_config(source.config_folder), max_trial_time)
        out.append(Task(k, 0, ev.initial_policy(config), config))
        for step in ev.checkpoint_steps(source.checkpoints):
            if step == 0:  # the starting weights (a serial run's checkpoint 0), just added
                continue
            key = (source.checkpoints, step)  # a stacked checkpoint is read once for its runs
            if key not in loaded:
                loaded[key] = ev.checkpoint_policies(source.checkpoints, config, step)
            policies, trials = loaded[key]
            i = 0 if source.index is None else source.index
            if i >= len(policies):
                raise ev.UsageError(
                    f"--run {source.checkpoints}: checkpoint {step} holds {len(policies)} runs, "
                    f"results.json {i + 1} or more"
                )
            out.append(Task(k, trials[i], policies[i], config))
    return out


def _evaluate_task(task: Task, cases: Sequence[ev.Case]) -> tuple[list[dict[str, Any]], float]:
    """One policy greedily on ``cases`` in C MuJoCo; the results and the wall time.

    Each process compiles each scene once (:func:`wheelleg_mjx.evaluate.scene_robot`) and
    reuses it for every task it runs.
    """
    start = time.perf_counter()
    speed = task.config.learner.start_speed
    results = ev.evaluate(
        lambda seed: ev.Greedy(task.policy, speed), cases, evaluator=ev.Evaluator(task.config)
    )
    return results, time.perf_counter() - start


def _worker_init() -> None:
    configure_jax()


def evaluate_tasks(
    todo: Sequence[Task],
    cases: Sequence[ev.Case],
    jobs: int = 1,
    log: Callable[[str], None] = print,
    names: Sequence[str] = (),
    backend: str = "mujoco",
) -> list[list[dict[str, Any]]]:
    """The results of every task on ``cases``, in the tasks' order.

    ``jobs`` > 1 runs one task at a time on each of that many processes (spawned; each keeps
    its compiled scenes for the tasks that follow). ``backend`` ``mjx`` evaluates all the
    tasks of one config at once (:func:`wheelleg_mjx.evaluate.evaluate_mjx`).
    """

    def done(k: int, results: list[dict[str, Any]], wall: float) -> None:
        name = names[todo[k].source] if names else f"task {k}"
        wins = sum(r["success"] for r in results)
        log(f"{name}, {todo[k].trials} trials: {wins}/{len(results)} crossed ({wall:.0f} s)")

    out: list[list[dict[str, Any]] | None] = [None] * len(todo)
    if backend == "mjx":
        groups: dict[Any, list[int]] = {}
        for k, task in enumerate(todo):
            groups.setdefault(task.config, []).append(k)
        for config, idx in groups.items():
            every = [c for _ in idx for c in cases]
            policies = [todo[k].policy for k in idx for _ in cases]
            log(f"{len(idx)} greedy policies × {len(cases)} cases in MJX")
            flat = ev.evaluate_mjx(["learned"] * len(every), every, config, policies, log=log)
            for j, k in enumerate(idx):
                out[k] = flat[j * len(cases) : (j + 1) * len(cases)]
        return out  # type: ignore[return-value]
    if jobs <= 1 or len(todo) <= 1:
        for k, task in enumerate(todo):
            out[k], wall = _evaluate_task(task, cases)
            done(k, out[k], wall)  # type: ignore[arg-type]
        return out  # type: ignore[return-value]
    context = multiprocessing.get_context("spawn")  # JAX's threads do not survive a fork
    with concurrent.futures.ProcessPoolExecutor(
        min(jobs, len(todo)), mp_context=context, initializer=_worker_init
    ) as pool:
        futures = {pool.submit(_evaluate_task, task, cases): k for k, task in enumerate(todo)}
        for future in concurrent.futures.as_completed(futures):
            k = futures[future]
            out[k], wall = future.result()
            done(k, out[k], wall)  # type: ignore[arg-type]
    return out  # type: ignore[return-value]


def collect(
    runs: Sequence[pathlib.Path],
    cases: Sequence[ev.Case],
    max_trial_time: float | None = None,
    log: Callable[[str], None] = print,
    backend: str = "mujoco",
    jobs: int = 1,
) -> list[dict[str, Any]]:
    """Evaluate every checkpoint of every run (:func:`sources`) on ``cases``.

    One point per (run, checkpoint): ``run`` (its name), ``temperature``, ``seed``,
    ``trials`` (the learning trials behind the policy), ``obstacles`` (:func:`summarise`)
    and ``cases`` (each case's label, success, mean reward and stage).
    """
    found = [s for run in runs for s in sources(run)]
    todo = tasks(found, max_trial_time)
    log(f"{len(found)} runs, {len(todo)} greedy policies × {len(cases)} cases, {jobs} jobs")
    names = [s.name for s in found]
    chunks = evaluate_tasks(todo, cases, jobs, log, names, backend)
    points = []
    for task, results in zip(todo, chunks, strict=True):
        source = found[task.source]
        points.append(
            {
                "run": source.name,
                "temperature": source.temperature,
                "seed": source.seed,
                "trials": task.trials,
                "obstacles": summarise(results),
                "cases": [
                    {
                        "case": r["case"],
                        "success": r["success"],
                        "mean_reward": r["mean_reward"],
                        "stage": r["stage"]["name"],
                    }
                    for r in results
                ],
            }
        )
    return points


# ----------------------------------------------------------------------------- over seeds


def _temperature_key(point: dict[str, Any]) -> str:
    t = point.get("temperature")
    return "-" if t is None else f"{t:g}"


def over_seeds(points: Sequence[dict[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """Per temperature, per obstacle, per trials count: the spread of the runs' points.

    {t: {obstacle: [{trials, runs, mean, min, max, q25, q75, crossed_share}, ...]}}, where
    ``crossed_share`` is the share of the runs whose policy crossed every case of the obstacle.
    """
    out: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for t in dict.fromkeys(_temperature_key(p) for p in points):
        group = [p for p in points if _temperature_key(p) == t]
        obstacles = list(dict.fromkeys(o for p in group for o in p["obstacles"]))
        out[t] = {}
        for name in obstacles:
            by_trials: dict[int, list[dict[str, Any]]] = {}
            for p in group:
                if name in p["obstacles"]:
                    by_trials.setdefault(int(p["trials"]), []).append(p["obstacles"][name])
            rows = []
            for trials in sorted(by_trials):
                o = by_trials[trials]
                r = np.array([x["mean_reward"] for x in o])
                crossed = [x.get("crossed", x["success_rate"] >= 1.0) for x in o]
                rows.append(
                    {
                        "trials": trials,
                        "runs": len(o),
                        "mean": float(r.mean()),
                        "min": float(r.min()),
                        "max": float(r.max()),
                        "q25": float(np.percentile(r, 25)),
                        "q75": float(np.percentile(r, 75)),
                        "crossed_share": float(np.mean(crossed)),
                    }
                )
            out[t][name] = rows
    return out


def plot(points: Sequence[dict[str, Any]], out: pathlib.Path, title: str = "") -> None:
    """Draw ``points`` (:func:`collect`) in the style of Fig. 6, one panel per temperature,
    and save the PNG ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = over_seeds(points)
    fig, axes = plt.subplots(
        1, len(summary), figsize=(7 * len(summary), 4.4), dpi=120, sharey=True, squeeze=False
    )
    for ax, (t, obstacles) in zip(axes[0], summary.items(), strict=True):
        runs = max((row["runs"] for rows in obstacles.values() for row in rows), default=1)
        for k, (name, rows) in enumerate(obstacles.items()):
            colour = f"C{k}"
            x = np.array([row["trials"] for row in rows])
            mean = np.array([row["mean"] for row in rows])
            share = np.array([row["crossed_share"] for row in rows])
            ax.plot(x, mean, color=colour, label=name, lw=1.5)
            if runs > 1:
                lo, hi = [row["min"] for row in rows], [row["max"] for row in rows]
                ax.fill_between(x, lo, hi, color=colour, alpha=0.18, lw=0)
            some = share > 0
            ax.scatter(
                x[some], mean[some], s=15 + 85 * share[some], facecolors="none", edgecolors=colour
            )
            ax.scatter(x[~some], mean[~some], marker="x", s=20, color=colour)
        spread = f"{runs} seeds, min-max shaded" if runs > 1 else "1 run"
        head = f"t = {t}, {spread}" if t != "-" else spread
        ax.set_title(f"{head}; marker area: share of seeds crossing (x: none)", fontsize=9)
        ax.set_xlabel("learning trials on the training track")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("greedy mean reward ⟨R⟩ (m²/s², eq. 4)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def default_folder(runs: Sequence[pathlib.Path]) -> pathlib.Path:
    """Where the figure goes: the run's folder, or the runs' common folder."""
    if len(runs) == 1:
        return runs[0]
    return pathlib.Path(os.path.commonpath([str(r.resolve()) for r in runs]))


def draw(
    runs: Sequence[pathlib.Path],
    folder: pathlib.Path,
    max_trial_time: float | None = None,
    log: Callable[[str], None] = print,
    backend: str = "mujoco",
    jobs: int = 1,
    scenes: Sequence[str] = OBSTACLE_SCENES,
) -> list[dict[str, Any]]:
    """Fig. 6 of ``runs`` (:func:`collect` on the paper's cases of ``scenes``): writes
    ``folder``/fig6.json (the runs, the summary over seeds, every point) and, where matplotlib
    is installed, ``folder``/fig6.png; returns the points."""
    cases = [c for c in ev.paper_suite() if c.scene in scenes]
    points = collect(runs, cases, max_trial_time, log, backend, jobs=jobs)
    folder.mkdir(parents=True, exist_ok=True)
    data = {"runs": [str(r) for r in runs], "summary": over_seeds(points), "points": points}
    (folder / DATA_FILE).write_text(json.dumps(data, indent=1))
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        log(f"no {PLOT_FILE}: matplotlib is missing (pip install -e '.[plot]')")
    else:
        plot(points, folder / PLOT_FILE)
    return points


# ----------------------------------------------------------------------------- the CLI


def parse_obstacles(text: str) -> list[str]:
    """``--obstacles``: comma-separated scene kinds of the suite; UsageError otherwise."""
    names = [w.strip() for w in text.split(",") if w.strip()]
    bad = [n for n in names if n not in OBSTACLE_SCENES]
    if not names or bad:
        raise ev.UsageError(
            f"--obstacles takes {', '.join(OBSTACLE_SCENES)} (comma-separated), got {text!r}"
        )
    return names


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m wheelleg_mjx.fig6", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--run",
        type=pathlib.Path,
        action="append",
        required=True,
        metavar="DIR",
        help="a train run with checkpoints, or a reproduction folder (results.json with stacked "
        "checkpoints/, or with per-run folders seed-S*/ holding checkpoints/); repeatable",
    )
    p.add_argument(
        "--max-trial-time",
        type=float,
        default=None,
        help="seconds per evaluation trial (default: the run's learner.eval_trial_time, 60 s)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help="processes evaluating the checkpoints, one checkpoint per task (default: the "
        "CPU count); each compiles every scene once",
    )
    p.add_argument(
        "--obstacles",
        default=",".join(OBSTACLE_SCENES),
        help="the suite's scene kinds to draw, comma-separated (default: "
        f"{','.join(OBSTACLE_SCENES)}: all five obstacles)",
    )
    p.add_argument(
        "--out",
        type=pathlib.Path,
        default=None,
        help=f"folder for {DATA_FILE} and {PLOT_FILE} (default: beside the run)",
    )
    p.add_argument(
        "--backend",
        choices=("mujoco", "mjx"),
        default="mujoco",
        help="mujoco: C MuJoCo on --jobs processes (default); mjx: every checkpoint at once in "
        "MJX, on the GPU where JAX finds one",
    )
    p.add_argument(
        "--replot",
        action="store_true",
        help=f"redraw {PLOT_FILE} from the folder's {DATA_FILE} without evaluating",
    )
    return p


def _read_points(file: pathlib.Path) -> list[dict[str, Any]]:
    try:
        points = json.loads(file.read_text())["points"]
        if not all(
            isinstance(p["trials"], int) and isinstance(p["obstacles"], dict) for p in points
        ):
            raise ValueError("a point without its trials or obstacles")
        return points
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ev.UsageError(f"--replot: unreadable {file} ({type(e).__name__}: {e})") from None


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = _parser()
    args = p.parse_args(argv)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        p.error('drawing needs matplotlib: pip install -e ".[plot]"')
    folder = args.out or default_folder(args.run)
    try:
        if args.max_trial_time is not None:
            if (problem := max_trial_time_error(args.max_trial_time)) is not None:
                raise ev.UsageError(problem)
        if args.jobs < 1:
            raise ev.UsageError(f"--jobs must be a positive integer, got {args.jobs}")
        scenes = parse_obstacles(args.obstacles)
        if args.replot:
            if not (folder / DATA_FILE).is_file():
                raise ev.UsageError(f"--replot: no {DATA_FILE} in {folder}")
            points = _read_points(folder / DATA_FILE)
        else:
            for run in args.run:
                sources(run)  # every run readable before the first evaluation
            log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
            draw(args.run, folder, args.max_trial_time, log, args.backend, args.jobs, scenes)
            print(f"wrote {folder / DATA_FILE} and {folder / PLOT_FILE}")
            return 0
    except ev.UsageError as e:
        p.error(str(e))
    plot(points, folder / PLOT_FILE)
    print(f"wrote {folder / PLOT_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
