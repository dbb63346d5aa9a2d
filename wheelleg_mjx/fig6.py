"""Fig. 6 of the paper: the greedy policy's mean reward per obstacle against the learning trials.

    python -m wheelleg_mjx.fig6 --run runs/a
    python -m wheelleg_mjx.fig6 --run runs/s0 --run runs/s1 --run runs/s2   # spread over seeds
    python -m wheelleg_mjx.fig6 --run runs/repro                            # a reproduce folder

Every saved checkpoint of every run (and the run's starting weights, at 0 trials) is evaluated
greedily, without learning, on the paper's suite (:func:`wheelleg_mjx.evaluate.paper_suite`:
the training track at three yaws, the cylinder at 10°, 20° and 30°, the beam heap; both mirror
sides) in C MuJoCo. A ``reproduce`` folder counts as one run per seed. The points go to
``fig6.json`` and the plot to ``fig6.png`` beside the run (several runs: in their common
folder): one line per obstacle, the mean over the runs; circles where at least half of the
obstacle's trials crossed, crosses where fewer did; the runs' min-max band shaded. matplotlib
draws it (``pip install -e ".[plot]"``). Only the checkpoints a run kept can be drawn
(``train`` keeps its last two).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from wheelleg_mjx import configure_jax
from wheelleg_mjx import evaluate as ev
from wheelleg_mjx.cli import Parser, max_trial_time_error

DATA_FILE = "fig6.json"
PLOT_FILE = "fig6.png"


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


def summarise(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per obstacle: mean eq. (4) reward and the share of its cases that crossed."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault(obstacle_name(r), []).append(r)
    return {
        name: {
            "mean_reward": float(np.mean([r["mean_reward"] for r in rs])),
            "success_rate": float(np.mean([r["success"] for r in rs])),
            "cases": len(rs),
        }
        for name, rs in groups.items()
    }


def collect(
    runs: Sequence[pathlib.Path],
    cases: Sequence[ev.Case],
    max_trial_time: float | None = None,
    log: Callable[[str], None] = print,
    backend: str = "mujoco",
) -> list[dict[str, Any]]:
    """Evaluate every checkpoint of every run on ``cases``: one point per (run, checkpoint).

    Each point: ``run`` (folder, with ``#i`` for the i-th run of a reproduce folder),
    ``trials`` (the learning trials behind the policy) and ``obstacles`` (:func:`summarise`).
    ``backend`` ``mjx`` evaluates all the checkpoints of a run at once
    (:func:`wheelleg_mjx.evaluate.evaluate_mjx`), ``mujoco`` one trial after another.
    """
    import dataclasses

    points = []
    for run in runs:
        config = ev.run_config(run)
        if max_trial_time is not None:
            lp = dataclasses.replace(config.learner, max_trial_time=max_trial_time)
            config = dataclasses.replace(config, learner=lp)
        steps = ev.checkpoint_steps(run)
        if not steps:
            raise ev.UsageError(f"--run {run}: no checkpoint there")
        stages = [ev.checkpoint_policies(run, config, step) for step in steps]
        n = len(stages[0][0])
        stages.insert(0, ([ev.initial_policy(config)] * n, [0] * n))
        jobs = [  # (name, trials, policy)
            (str(run) if n == 1 else f"{run}#{i}", t, policy)
            for policies, trials in stages
            for i, (policy, t) in enumerate(zip(policies, trials, strict=True))
        ]
        if backend == "mjx":
            log(f"{run}: {len(jobs)} greedy policies × {len(cases)} cases in MJX")
            every = [c for _ in jobs for c in cases]
            policies = [p for _, _, p in jobs for _ in cases]
            flat = ev.evaluate_mjx(["learned"] * len(every), every, config, policies, log=log)
            chunks = [flat[k * len(cases) : (k + 1) * len(cases)] for k in range(len(jobs))]
        else:
            evaluator, start = ev.Evaluator(config), config.learner.start_speed
            chunks = []
            for name, t, policy in jobs:
                log(f"{name}: greedy policy after {t} trials")
                chunks.append(
                    ev.evaluate(
                        lambda seed, p=policy, s=start: ev.Greedy(p, s),
                        cases,
                        evaluator=evaluator,
                        log=log,
                    )
                )
        for (name, t, _), results in zip(jobs, chunks, strict=True):
            points.append({"run": name, "trials": t, "obstacles": summarise(results)})
    return points


def plot(points: Sequence[dict[str, Any]], out: pathlib.Path, title: str = "") -> None:
    """Draw ``points`` (:func:`collect`) in the style of Fig. 6 and save the PNG ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    obstacles = list(dict.fromkeys(o for p in points for o in p["obstacles"]))
    runs = sorted({p["run"] for p in points})
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    for k, name in enumerate(obstacles):
        colour = f"C{k}"
        by_trials: dict[int, list[dict[str, float]]] = {}
        for p in points:
            if name in p["obstacles"]:
                by_trials.setdefault(int(p["trials"]), []).append(p["obstacles"][name])
        x = np.array(sorted(by_trials))
        rewards = [np.array([o["mean_reward"] for o in by_trials[t]]) for t in x]
        success = np.array([np.mean([o["success_rate"] for o in by_trials[t]]) for t in x])
        mean = np.array([r.mean() for r in rewards])
        ax.plot(x, mean, color=colour, label=name, lw=1.5)
        if len(runs) > 1:
            lo, hi = np.array([r.min() for r in rewards]), np.array([r.max() for r in rewards])
            ax.fill_between(x, lo, hi, color=colour, alpha=0.18, lw=0)
        crossed = success >= 0.5
        ax.scatter(x[crossed], mean[crossed], marker="o", facecolors="none", edgecolors=colour)
        ax.scatter(x[~crossed], mean[~crossed], marker="x", color=colour)
    ax.set_xlabel("learning trials on the training track")
    ax.set_ylabel("greedy mean reward ⟨R⟩ (m²/s², eq. 4)")
    seeds = f"{len(runs)} runs, min-max shaded" if len(runs) > 1 else "1 run"
    ax.set_title(title or f"Greedy policy on the paper's obstacles ({seeds}; o crossed, x failed)")
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def default_folder(runs: Sequence[pathlib.Path]) -> pathlib.Path:
    """Where the figure goes: the run's folder, or the runs' common folder."""
    if len(runs) == 1:
        return runs[0]
    return pathlib.Path(os.path.commonpath([str(r.resolve()) for r in runs]))


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m wheelleg_mjx.fig6", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--run",
        type=pathlib.Path,
        action="append",
        required=True,
        metavar="DIR",
        help="a train or reproduce output folder with checkpoints; repeat for several seeds",
    )
    p.add_argument(
        "--max-trial-time",
        type=float,
        default=None,
        help="seconds per evaluation trial (default: the run's, 60 s)",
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
        help="mujoco: C MuJoCo, one trial after another (default); mjx: every checkpoint of "
        "a run at once in MJX, on the GPU where JAX finds one",
    )
    p.add_argument(
        "--replot",
        action="store_true",
        help=f"redraw {PLOT_FILE} from the folder's {DATA_FILE} without evaluating",
    )
    return p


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
        if args.replot:
            if not (folder / DATA_FILE).is_file():
                raise ev.UsageError(f"--replot: no {DATA_FILE} in {folder}")
            points = json.loads((folder / DATA_FILE).read_text())["points"]
        else:
            for run in args.run:
                ev.run_config(run)
                if not ev.checkpoint_steps(run):
                    raise ev.UsageError(f"--run {run}: no checkpoint there")
            log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
            points = collect(args.run, ev.paper_suite(), args.max_trial_time, log, args.backend)
            folder.mkdir(parents=True, exist_ok=True)
            data = {"runs": [str(r) for r in args.run], "points": points}
            (folder / DATA_FILE).write_text(json.dumps(data, indent=1))
    except ev.UsageError as e:
        p.error(str(e))
    plot(points, folder / PLOT_FILE)
    print(f"wrote {folder / PLOT_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
