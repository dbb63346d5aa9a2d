"""The learning tables of reproductions, made from their ``results.json``: one source for the docs.

    python -m wheelleg_mjx.report benchmarks/results/reproduce-h100-2026-12-14-tc20
    python -m wheelleg_mjx.report --check README.md benchmarks/RESULTS.md
    python -m wheelleg_mjx.report --update benchmarks/RESULTS.md

A reproduction folder holds ``results.json`` (:mod:`wheelleg_mjx.reproduce` writes it) and,
for a serial reproduction, one folder per run: ``seed-S/``, or ``seed-S-tT/`` where several
temperatures were run. For each run (temperature, seed) the table gives the successes in
training, the greedy cases crossed on the paper's suite (both mirror sides, where
``results.json`` holds them), the greedy success over the step yaws on each side, and action
1's share of the greedy decisions taken away from the obstacles. Where stage data is present,
a second table counts the failures by stage (:func:`wheelleg_mjx.model.scenes.stage_index`,
the furthest crossing milestone a trial reached), summed over seeds.

What it reads from ``results.json``: ``runs`` (each ``temperature``, ``seed``), ``chunks``
(``per_run``: each run's training chunk, ``successes`` and ``trials_done``; None for a run
that had completed its trials), ``greedy``
(``outcomes_per_run`` over the yaws, ``regular_share_away_from_obstacles_per_run``, and the
same under ``mirrored``), ``config`` and ``device``. Optional: ``greedy.paper_per_run``, per run
the JSON objects of ``evaluate --suite paper --json`` (each with ``success`` and ``stage``); a
run folder's ``trials.jsonl`` (one line per training trial with ``outcome`` and ``stage``).
Files written before the keys were named per run (``seeds``, ``per_seed``, ``*_per_seed``)
and files of the trainer's rounds (``rounds`` in place of ``chunks``) are read too.

A Markdown file keeps a generated table between two comments naming the folders (relative to
the repository's root, the folder of ``pyproject.toml`` above the file)::

    <!-- report: benchmarks/results/reproduce-h100-2026-12-14-tc20 -->
    ...
    <!-- /report -->

``--check`` says which tables differ from a fresh report (exit code 1); ``--update`` rewrites
them; files without a block are passed over, but one of the files must have one. Bad input
(a missing folder, a damaged file) is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import gzip
import json
import pathlib
import re
import statistics
import sys
from collections.abc import Sequence
from typing import Any

from wheelleg_mjx.cli import Parser

RESULTS_FILE = "results.json"
TRIALS_FILE = "trials.jsonl"
DASH = "–"
BLOCK = re.compile(
    r"^<!-- report: (?P<dirs>[^>]*?) -->\n(?P<body>.*?)^<!-- /report -->$", re.M | re.S
)
SCENE_NAMES = {"training": "training track", "cylinder": "cylinder", "beams": "beam heap"}


class ReportError(Exception):
    """Bad input: reported as one line, exit code 2."""


# ----------------------------------------------------------------------------- reading


def _renamed(value: Any) -> Any:
    """``value`` with the keys of files written before the runs had names: ``per_seed`` and
    ``*_per_seed`` become ``per_run`` and ``*_per_run``."""
    if isinstance(value, dict):
        return {k.replace("per_seed", "per_run"): _renamed(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_renamed(v) for v in value]
    return value


def load_results(folder: pathlib.Path) -> dict[str, Any]:
    """A reproduction's ``results.json``, with ``runs`` as a list of {temperature, seed}.

    ReportError (one line) when the folder or the file is missing or unreadable.
    """
    file = pathlib.Path(folder) / RESULTS_FILE
    if not file.is_file():
        raise ReportError(f"{folder}: no {RESULTS_FILE} there")
    try:
        results = _renamed(json.loads(file.read_text()))
        if "runs" not in results:  # one temperature, its seeds
            t = results["config"]["env"]["learner"]["temperature"]
            results["runs"] = [{"temperature": t, "seed": s} for s in results.pop("seeds")]
        runs = [
            {"temperature": float(r["temperature"]), "seed": int(r["seed"])}
            for r in results["runs"]
        ]
        if "rounds" in results:  # written when the trainer ran rounds: one row per round
            results["chunks"] = results.pop("rounds")
        for rnd in results.get("chunks", []):
            if len(rnd["per_run"]) != len(runs):
                raise ValueError("a chunk has not one row per run")
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise ReportError(f"{file}: unreadable ({type(e).__name__}: {e})") from None
    results["runs"] = runs
    return results


def run_folder(
    folder: pathlib.Path, run: dict[str, Any], runs: Sequence[dict]
) -> pathlib.Path | None:
    """The folder of ``run`` in a serial reproduction (``seed-S``, or ``seed-S-tT`` where
    ``runs`` hold several temperatures), or None if there is none."""
    folder = pathlib.Path(folder)
    several = len({r["temperature"] for r in runs}) > 1
    if not several and (folder / f"seed-{run['seed']}").is_dir():
        return folder / f"seed-{run['seed']}"
    for candidate in sorted(folder.glob(f"seed-{run['seed']}-t*")):
        try:
            t = float(candidate.name.split("-t", 1)[1])
        except ValueError:
            continue
        if candidate.is_dir() and abs(t - run["temperature"]) <= 1e-9 * max(1.0, abs(t)):
            return candidate
    return None


def read_trials(folder: pathlib.Path | None) -> list[dict[str, Any]]:
    """The training trials of a run folder's trials.jsonl, or of its gzipped copy
    trials.jsonl.gz (as some committed results keep it; [] if it has neither)."""
    if folder is None:
        return []
    file = folder / TRIALS_FILE
    packed = folder / f"{TRIALS_FILE}.gz"
    if not file.is_file() and not packed.is_file():
        return []
    try:
        if file.is_file():
            text = file.read_text()
        else:
            file = packed
            text = gzip.decompress(packed.read_bytes()).decode()
        rows = [json.loads(line) for line in text.splitlines() if line.strip()]
        for row in rows:
            if "outcome" not in row or not isinstance(row.get("stage", {}), dict):
                raise ValueError("a line without an outcome, or with a stage that is no object")
    except (ValueError, KeyError, TypeError, AttributeError, OSError, EOFError) as e:
        raise ReportError(f"{file}: unreadable ({type(e).__name__}: {e})") from None
    return rows


# ----------------------------------------------------------------------------- one run's numbers


def _side(greedy: dict[str, Any] | None, i: int) -> tuple[int, int] | None:
    """(successes, yaws) of run ``i`` on one side of the greedy evaluation."""
    if not greedy or "outcomes_per_run" not in greedy:
        return None
    counts = greedy["outcomes_per_run"][i]
    return int(counts.get("success", 0)), int(sum(counts.values()))


def _share(greedy: dict[str, Any] | None, i: int) -> float | None:
    if not greedy:
        return None
    shares = greedy.get("regular_share_away_from_obstacles_per_run")
    return None if shares is None else shares[i]


def run_rows(folder: pathlib.Path, results: dict[str, Any]) -> list[dict[str, Any]]:
    """Per run: temperature, seed, training successes and trials, greedy paper cases crossed
    (or None), each side's (successes, yaws) (or None), action 1's shares, and the stages of
    its failed training trials and greedy cases."""
    greedy = results.get("greedy") or {}
    mirrored = greedy.get("mirrored")
    paper = greedy.get("paper_per_run")
    rows = []
    for i, run in enumerate(results["runs"]):
        train = [rnd["per_run"][i] for rnd in results.get("chunks", [])]
        train = [r for r in train if r is not None and r.get("kind", "train") == "train"]
        cases = paper[i] if paper is not None else None
        trials = read_trials(run_folder(folder, run, results["runs"]))
        try:
            row = {
                **run,
                "successes": sum(int(r["successes"]) for r in train),
                "trials": int(train[-1]["trials_done"]) if train else 0,
                "paper": None
                if cases is None
                else (sum(bool(c["success"]) for c in cases), len(cases)),
                "side": _side(greedy, i),
                "mirrored": _side(mirrored, i),
                "share": _share(greedy, i),
                "share_mirrored": _share(mirrored, i),
                "train_failures": [
                    ("training", r["stage"])
                    for r in trials
                    if r["outcome"] != "success" and "stage" in r
                ],
                "greedy_failures": [
                    (c["scene"], c["stage"])
                    for c in cases or []
                    if not c["success"] and "stage" in c
                ],
            }
        except (ValueError, KeyError, TypeError, IndexError) as e:
            raise ReportError(
                f"{folder / RESULTS_FILE}: unreadable ({type(e).__name__}: {e})"
            ) from None
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------- the tables


def _of(k: int, n: int) -> str:
    return f"{k} of {n}"


def _pct(x: float | None) -> str:
    return DASH if x is None else f"{x:.0%}"


def _median(xs: Sequence[float]) -> str:
    return f"{statistics.median(xs):g}"


def _range(xs: Sequence[int]) -> str:
    return f"{min(xs)}-{max(xs)}"


def _sum_pairs(pairs: Sequence[tuple[int, int] | None]) -> tuple[int, int] | None:
    if any(p is None for p in pairs):
        return None
    return sum(p[0] for p in pairs), sum(p[1] for p in pairs)  # type: ignore[index]


def _cells(row: dict[str, Any]) -> list[str]:
    share = _pct(row["share"])
    if row["mirrored"] is not None:
        share = f"{share} / {_pct(row['share_mirrored'])}"
    return [
        f"{row['temperature']:g}",
        str(row["seed"]),
        _of(row["successes"], row["trials"]),
        DASH if row["paper"] is None else _of(*row["paper"]),
        DASH if row["side"] is None else _of(*row["side"]),
        DASH if row["mirrored"] is None else _of(*row["mirrored"]),
        share,
    ]


def _summary(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The row over the seeds of one temperature: medians and ranges, totals."""
    successes = [r["successes"] for r in rows]
    paper = _sum_pairs([r["paper"] for r in rows])
    side, mirrored = (
        _sum_pairs([r["side"] for r in rows]),
        _sum_pairs([r["mirrored"] for r in rows]),
    )
    cells = [
        f"{rows[0]['temperature']:g}",
        f"{len(rows)} seeds",
        f"median {_median(successes)} ({_range(successes)}) of {rows[0]['trials']}",
        DASH,
        DASH if side is None else _of(*side),
        DASH if mirrored is None else _of(*mirrored),
        DASH,
    ]
    if paper is not None:
        crossed = [r["paper"][0] for r in rows]
        cells[3] = f"{_of(*paper)} (median {_median(crossed)}, {_range(crossed)})"
    means = []
    for key in ("share", "share_mirrored") if mirrored is not None else ("share",):
        shares = [r[key] for r in rows if r[key] is not None]
        means.append(_pct(statistics.fmean(shares)) if shares else DASH)
    if any(m != DASH for m in means):
        cells[6] = "mean " + " / ".join(means)
    return cells


def _table(head: Sequence[str], rows: Sequence[Sequence[str]], right: int = 2) -> list[str]:
    """A Markdown table; columns from ``right`` on are right-aligned."""
    align = ["---" if k < right else "---:" for k in range(len(head))]
    return [
        "| " + " | ".join(head) + " |",
        "|" + "|".join(align) + "|",
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def _caption(name: str, results: dict[str, Any]) -> str:
    config = results.get("config", {})
    words = [f"`{name}`"]
    if results.get("device"):
        words.append(results["device"])
    if config.get("backend") == "serial":
        words.append("the serial trainer (one robot in C MuJoCo)")
    elif config.get("num_envs") and config.get("schedule") == "flow":
        words.append(f"{config['num_envs']} robots, flowing trials")
    elif config.get("num_envs"):  # the rounds schedule, and the files of round trainers
        words.append(f"{config['num_envs']} robots a round")
    greedy = results.get("greedy") or {}
    if greedy.get("yaws"):
        yaw_max = config.get("env", {}).get("yaw_max", 15.0)
        words.append(f"greedy policies at {len(greedy['yaws'])} yaws in [0, {yaw_max:g}]° a side")
    else:
        words.append("no greedy evaluation yet")
    return ", ".join(words) + "."


def _stage_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Failures by (scene, stage), training trials and greedy paper cases, summed over seeds."""
    counts: dict[tuple[str, int, str], list[int]] = {}
    for r in rows:
        for column, key in ((0, "train_failures"), (1, "greedy_failures")):
            for scene, stage in r[key]:
                cell = counts.setdefault((scene, int(stage["index"]), stage["name"]), [0, 0])
                cell[column] += 1
    if not counts:
        return []
    order = {s: k for k, s in enumerate(SCENE_NAMES)}
    keys = sorted(counts, key=lambda k: (order.get(k[0], len(order)), k[0], k[1]))
    has_train = any(r["train_failures"] for r in rows)
    has_greedy = any(r["greedy_failures"] for r in rows)
    body = []
    for scene, index, name in keys:
        train, greedy = counts[(scene, index, name)]
        body.append(
            [
                f"{SCENE_NAMES.get(scene, scene)}: {index} {name}",
                str(train) if has_train else DASH,
                str(greedy) if has_greedy else DASH,
            ]
        )
    head = [
        "furthest milestone reached",
        "failed training trials",
        "failed greedy cases (paper suite)",
    ]
    return _table(head, body, right=1)


def markdown(folders: Sequence[str], root: pathlib.Path = pathlib.Path(".")) -> str:
    """The learning tables of the reproductions ``folders`` (as written; read under ``root``)."""
    out: list[str] = []
    for name in folders:
        path = root / name
        results = load_results(path)
        rows = run_rows(path, results)
        body: list[list[str]] = []
        for t in dict.fromkeys(r["temperature"] for r in rows):
            group = [r for r in rows if r["temperature"] == t]
            body += [_cells(r) for r in group]
            if len(group) > 1:
                body.append(_summary(group))
        head = [
            "t",
            "seed",
            "training successes",
            "greedy: paper suite, both sides",
            "greedy: training track, yaws",
            "mirrored",
            "action 1 away from obstacles",
        ]
        keep = [k for k in range(len(head)) if k < 3 or any(row[k] != DASH for row in body)]
        head, body = [head[k] for k in keep], [[row[k] for k in keep] for row in body]
        out += [_caption(name, results), "", *_table(head, body), ""]
        for t in dict.fromkeys(r["temperature"] for r in rows):
            stages = _stage_table([r for r in rows if r["temperature"] == t])
            if stages:
                out += [f"Failures by stage, t = {t:g}, summed over the seeds:", "", *stages, ""]
    return "\n".join(out).rstrip("\n") + "\n"


# ----------------------------------------------------------------------------- the docs' blocks


def repository_root(file: pathlib.Path) -> pathlib.Path:
    """The folder of ``pyproject.toml`` above ``file`` (else the file's own folder)."""
    file = pathlib.Path(file).resolve()
    for parent in file.parents:
        if (parent / "pyproject.toml").is_file():
            return parent
    return file.parent


def render_blocks(text: str, root: pathlib.Path) -> str:
    """``text`` with every report block regenerated from its folders."""

    def fresh(match: re.Match) -> str:
        folders = match.group("dirs").split()
        if not folders:
            raise ReportError("a report block names no folder")
        return (
            f"<!-- report: {' '.join(folders)} -->\n\n{markdown(folders, root)}\n<!-- /report -->"
        )

    return BLOCK.sub(fresh, text)


def stale_blocks(file: pathlib.Path) -> list[str]:
    """The folders of each report block of ``file`` that differs from a fresh report."""
    text = _read(file)
    root = repository_root(file)
    fresh = {m.group("dirs"): m.group(0) for m in BLOCK.finditer(render_blocks(text, root))}
    return [m.group("dirs") for m in BLOCK.finditer(text) if fresh[m.group("dirs")] != m.group(0)]


def blocks(file: pathlib.Path) -> list[str]:
    """The folders named by each report block of ``file``."""
    return [m.group("dirs") for m in BLOCK.finditer(_read(file))]


def _read(file: pathlib.Path) -> str:
    try:
        return pathlib.Path(file).read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"{file}: cannot read it ({e})") from None


# ----------------------------------------------------------------------------- the CLI


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m wheelleg_mjx.report", description=__doc__.split("\n\n")[0])
    p.add_argument("dirs", nargs="*", metavar="DIR", help="reproduction folders with results.json")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--check",
        nargs="+",
        metavar="FILE",
        help="Markdown files: exit 1 if a report block differs from a fresh report",
    )
    g.add_argument(
        "--update", nargs="+", metavar="FILE", help="Markdown files: rewrite their report blocks"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    try:
        if args.check or args.update:
            if args.dirs:
                raise ReportError("--check and --update take Markdown files, no DIR")
            stale, files = 0, args.check or args.update
            if not any(blocks(file) for file in files):
                raise ReportError(f"no <!-- report: DIR --> block in {', '.join(files)}")
            for file in files:
                if args.update:
                    text = _read(file)
                    new = render_blocks(text, repository_root(file))
                    if new != text:
                        pathlib.Path(file).write_text(new)
                        print(f"updated {file}")
                    continue
                for dirs in stale_blocks(file):
                    stale += 1
                    fix = f"python -m wheelleg_mjx.report --update {file}"
                    print(f"{file}: the table of {dirs} is stale ({fix})")
            return 1 if stale else 0
        if not args.dirs:
            raise ReportError("give reproduction folders (DIR ...), or --check / --update FILE")
        sys.stdout.write(markdown(args.dirs))
    except ReportError as e:
        p.error(str(e))
    return 0


if __name__ == "__main__":
    sys.exit(main())
