"""Greedy evaluation of serial run folders and the Markdown table of docs/calibration.md.

For each run folder (``python -m wheelleg_mjx.serial --out DIR``: ``policy.npz`` and
``trials.jsonl``, or ``trials.jsonl.gz`` as committed results keep it) it evaluates the greedy
policy in C MuJoCo, unless the folder already holds ``greedy.jsonl``: the paper's 14 cases and
the training track at 16 evenly spaced yaws in [0°, 15°] on both sides, 60 s trials, and the
share of action 1 among the decisions taken with no wheel touching an obstacle (a contact
closer than 1 mm). Each case is one line of ``greedy.jsonl`` (``evaluate --json``'s object,
with ``set`` and the two counts). Then it prints one table row per run::

    python benchmarks/greedy_table.py [--evaluate] --runs "t = 0.002" RUN... [--runs NAME RUN...]
"""

from __future__ import annotations

import json
import pathlib
import sys

import numpy as np

from wheelleg_mjx import configure_jax, report
from wheelleg_mjx import evaluate as EV
from wheelleg_mjx.cli import Parser
from wheelleg_mjx.policy import load_policy

GREEDY = "greedy.jsonl"
YAWS = np.linspace(0.0, 15.0, 16)


def cases() -> list[tuple[str, EV.Case]]:
    """(set, case): the paper's suite, then the track at YAWS on both sides."""
    track = [EV.Case.of("training", 0, yaw=float(y), mirror=m) for m in (False, True) for y in YAWS]
    return [("paper", c) for c in EV.paper_suite()] + [("yaws16", c) for c in track]


def evaluate_run(run: pathlib.Path, seconds: float = 60.0) -> None:
    """Write ``run/greedy.jsonl``, one line per case, as it goes."""
    config = EV.evaluation_config(EV.trained_env(run), seconds)  # the run's own state
    policy = load_policy(run)
    ev = EV.Evaluator(config)
    with open(run / GREEDY, "w") as f:
        for name, case in cases():
            env, _, _ = ev.robot(case)
            obstacles = {int(g) for g in env.obstacle_geoms}
            greedy = EV.Greedy(policy, config.learner.start_speed)
            away = [0, 0]

            def on_decision(robot, action, greedy=greedy, away=away, obstacles=obstacles):
                if not greedy.learning:
                    return
                d = robot.d
                touch = any(
                    (d.contact[k].geom1 in obstacles or d.contact[k].geom2 in obstacles)
                    and d.contact[k].dist < EV.E.OBSTACLE_CONTACT_DISTANCE
                    for k in range(d.ncon)
                )
                if not touch:
                    away[0] += 1
                    away[1] += int(action == 0)

            r = ev.run(greedy, case, on_decision=on_decision)
            r.update(set=name, away_decisions=away[0], away_action1=away[1])
            f.write(json.dumps(r) + "\n")
            f.flush()


def row(label: str, run: pathlib.Path) -> str:
    trials = report.read_trials(run)
    greedy = [json.loads(line) for line in open(run / GREEDY) if line.strip()]
    last = trials[-100:]

    def n(*outcomes: str) -> int:
        return sum(t["outcome"] in outcomes for t in last)

    paper = [g for g in greedy if g["set"] == "paper"]
    track = [g for g in greedy if g["set"] == "yaws16"]
    away = sum(g.get("away_decisions", 0) for g in greedy)
    first = sum(g.get("away_action1", 0) for g in greedy)
    seed = run.name.rsplit("-s", 1)[-1]
    return (
        f"| {label} | {seed} | {sum(t['outcome'] == 'success' for t in trials)} | "
        f"{n('success')}, {n('lateral', 'tipped')}, {n('timeout')} | "
        f"{sum(g['success'] for g in paper)} of {len(paper)} | "
        + (f"{sum(g['success'] for g in track)} of {len(track)}" if track else "not run")
        + " | "
        + (f"{100 * first / away:.0f}%" if away else "not recorded")
        + " |"
    )


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = Parser(prog="benchmarks/greedy_table.py", description=__doc__.splitlines()[0])
    p.add_argument(
        "--runs",
        nargs="+",
        action="append",
        required=True,
        metavar="LABEL DIR",
        help="a row label, then its run folders (repeatable)",
    )
    p.add_argument("--evaluate", action="store_true", help="evaluate runs without greedy.jsonl")
    args = p.parse_args(argv)
    groups = []
    for label, *runs in args.runs:
        if not runs:
            p.error(f"--runs {label}: give the run folders after the label")
        groups.append((label, [pathlib.Path(r) for r in runs]))
    for _, runs in groups:
        for run in runs:
            try:
                trials = report.read_trials(run)
            except report.ReportError as e:
                p.error(str(e))
            if not (run / "policy.npz").is_file() or not trials:
                p.error(f"{run}: no policy.npz and trials.jsonl(.gz) (a serial --out folder)")
            if not (run / GREEDY).is_file():
                if not args.evaluate:
                    p.error(f"{run}: no {GREEDY}; pass --evaluate to make it")
                evaluate_run(run)
    print(
        "| learner | seed | successes in 500 | last 100: success, sideways, timed out | "
        "greedy: paper's 14 cases | greedy: track at 16 yaws × 2 sides | "
        "action 1 away from obstacles |"
    )
    print("|---|---:|---:|---|---:|---:|---:|")
    for label, runs in groups:
        for run in sorted(runs, key=lambda r: int(r.name.rsplit("-s", 1)[-1])):
            print(row(label, run))
    return 0


if __name__ == "__main__":
    sys.exit(main())
