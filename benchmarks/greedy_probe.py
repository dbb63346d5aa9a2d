"""Two probes of how far one greedy trial tells what a learned policy does (C MuJoCo).

``--paths``: the greedy policy (t = 0, no learning) on the training track at 16 evenly spaced
yaws in [0°, 15°], direct side, run twice: by the serial trainer (``SerialTrainer.trial``, one
model whose step is moved to each yaw, as in training) and by ``evaluate`` (a model compiled
for each yaw's scene). The two models differ only by float rounding of the step's pose (about
3·10⁻⁶ m); the row gives both successes, and the first decision where the action sequences
part, at the first yaw where the outcomes differ.

``--temperature T`` (and ``--repeats R``): the learned policy frozen, actions drawn by eq. (6)
at temperature T as in training but with no update, on the same 16 yaws (direct side), R
trials each: how much of the training trials' success the frozen policy keeps. A training
trial also learns while it runs: at a stall each update lowers the value of the action that
does nothing, and the next draw moves on.

``--trace YAW`` (and ``--mirror``): one greedy trial on the training track, one line per
decision: x, the filtered eq. (1) forces, β, the seven Q-values in the symmetric frame of
eq. (7), the action taken and the eq. (4) reward it earned over its period, to read where a
greedy policy loops and what the loop is worth.

``--floor F`` (with ``--margin``'s run): the paper's 14 cases with every NRBF weight below F
raised to F, a diagnostic of the weights that eq. (9) pushes below any return eq. (4) allows.

``--margin M`` (and ``--hold K``): the paper's 14 cases under a greedy policy with hysteresis,
an evaluation beyond eq. (3): the previous action is kept while its Q-value is within M
(m²/s²) of the largest, and a crossing action once chosen is kept for K decisions. M = 0,
K = 1 is eq. (3) itself. One JSON line per run folder::

    python benchmarks/greedy_probe.py --paths RUN...
    python benchmarks/greedy_probe.py --margin 0.003 RUN...
    python benchmarks/greedy_probe.py --temperature 0.01 --repeats 2 RUN...
    python benchmarks/greedy_probe.py --trace 15 RUN
    python benchmarks/greedy_probe.py --floor -0.3 RUN...
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

import jax.numpy as jnp
import numpy as np

from wheelleg_mjx import configure_jax, nrbf, serial, symmetry
from wheelleg_mjx import controller as ctl
from wheelleg_mjx import evaluate as EV
from wheelleg_mjx.cli import Parser
from wheelleg_mjx.policy import Policy, load_policy

YAWS = np.linspace(0.0, 15.0, 16)


def config(run: pathlib.Path, seconds: float = 60.0) -> EV.E.EnvConfig:
    """The environment ``run`` trained in (its force filter, grid and ν), with greedy trials
    of ``seconds``."""
    return EV.evaluation_config(EV.trained_env(run), seconds)


class Sticky(EV.Greedy):
    """:class:`evaluate.Greedy` with hysteresis: keep the previous physical action while its
    Q-value is within ``margin`` of the largest; hold a crossing action ``hold`` decisions."""

    def __init__(self, policy: Policy, start_speed: float, margin: float, hold: int = 1):
        super().__init__(policy, start_speed)
        self.margin, self.hold = margin, hold
        self.prev, self.left = -1, 0

    def __call__(self, info, robot) -> int:
        if info is None:
            self.prev, self.left = -1, 0
            return super().__call__(info, robot)
        if super().__call__(info, robot) == ctl.ADVANCE and not self.learning:
            return ctl.ADVANCE
        if self.left > 0:
            self.left -= 1
            return self.prev
        q = self.policy.q_values(info.fx, info.beta)
        a = int(symmetry.greedy_from_q(q))
        if self.prev >= 0:
            kept = int(symmetry.physical_action(self.prev, info.beta))  # its symmetric id
            if q[kept] >= q[a] - self.margin:
                a = kept
        action = int(symmetry.physical_action(a, info.beta))
        if action != self.prev and action != ctl.ADVANCE:
            self.left = self.hold - 1
        self.prev = action
        return action


class Frozen(EV.Greedy):
    """The learned policy with eq. (6)'s draw at ``temperature`` and no learning."""

    def __init__(self, policy: Policy, start_speed: float, temperature: float, seed: int):
        super().__init__(policy, start_speed)
        self.temperature, self.rng = temperature, np.random.default_rng(seed)

    def __call__(self, info, robot) -> int:
        if super().__call__(info, robot) == ctl.ADVANCE and not self.learning:
            return ctl.ADVANCE
        q = self.policy.q_values(info.fx, info.beta)
        p = np.asarray(nrbf.boltzmann_probs(jnp.asarray(q), self.temperature), np.float64)
        a = int(self.rng.choice(len(q), p=p / p.sum()))  # eq. (6)
        return int(symmetry.physical_action(a, info.beta))


def frozen_row(run: pathlib.Path, temperature: float, repeats: int) -> dict:
    cfg, policy = config(run), load_policy(run)
    ev = EV.Evaluator(cfg)
    outcomes = [
        [
            ev.run(
                Frozen(policy, cfg.learner.start_speed, temperature, 1000 * k + i),
                EV.Case.of("training", 0, yaw=float(yaw)),
            )["outcome"]
            for k in range(repeats)
        ]
        for i, yaw in enumerate(YAWS)
    ]
    crossed = sum(o == "success" for row in outcomes for o in row)
    return {
        "run": str(run),
        "temperature": temperature,
        "yaws": YAWS.tolist(),
        "outcomes": outcomes,
        "crossed": crossed,
        "of": len(YAWS) * repeats,
    }


def trace(run: pathlib.Path, yaw: float, mirror: bool) -> None:
    cfg, policy = config(run), load_policy(run)
    greedy = EV.Greedy(policy, cfg.learner.start_speed)
    rows = []

    def traced(info, robot) -> int:
        action = greedy(info, robot)
        if info is not None and greedy.learning:
            q = policy.q_values(info.fx, info.beta)
            rows.append((float(robot.d.qpos[0]), info.fx, info.beta, q, action, info.reward))
        return action

    r = EV.Evaluator(cfg).run(traced, EV.Case.of("training", 0, yaw=yaw, mirror=mirror))
    side = " mirrored" if mirror else ""
    print(
        f"{run}: yaw {yaw:g}{side}: {r['outcome']} after {r['time_s']:.1f} s, {r['stage']['name']}"
    )
    print(
        "x (m)  | f_x FL, FR, RL, RR (N)      | β (rad) "
        "| Q, symmetric frame (10⁻³ m²/s²)       | action | its R (10⁻³ m²/s²)"
    )
    # The reward a decision reports is eq. (4) over the period that just ended: the previous
    # decision's action earned it.
    earned = [f"{r[5] * 1e3:7.2f}" for r in rows[1:]] + ["      -"] * bool(rows)
    for (x, fx, beta, q, a, _), rew in zip(rows, earned, strict=True):
        fxs = " ".join(f"{f:6.1f}" for f in fx)
        qs = " ".join(f"{v * 1e3:6.1f}" for v in q)
        print(f"{x:6.3f} | {fxs} | {beta:+.3f}  | {qs} | {a}      | {rew}")


def margin_row(run: pathlib.Path, margin: float, hold: int, floor: float | None = None) -> dict:
    cfg, policy = config(run), load_policy(run)
    if floor is not None:
        policy = dataclasses.replace(policy, weights=np.maximum(policy.weights, floor))
    ev, cases = EV.Evaluator(cfg), EV.paper_suite()
    rows = [ev.run(Sticky(policy, cfg.learner.start_speed, margin, hold), c) for c in cases]
    return {
        "run": str(run),
        "margin": margin,
        "floor": floor,
        "hold": hold,
        "crossed": sum(r["success"] for r in rows),
        "failed": [r["case"] for r in rows if not r["success"]],
    }


def paths_row(run: pathlib.Path) -> dict:
    cfg, policy = config(run), load_policy(run)
    trainer = serial.SerialTrainer(cfg)
    trainer.weights = jnp.asarray(policy.weights, jnp.float32)
    ev = EV.Evaluator(cfg)
    out: dict = {"run": str(run), "yaws": YAWS.tolist(), "trainer": [], "evaluate": []}
    parted = None
    for yaw in YAWS:
        r = trainer.trial(0.0, yaw=float(yaw), learn=False)
        greedy, seen = EV.Greedy(policy, cfg.learner.start_speed), []

        def on_decision(robot, action, greedy=greedy, seen=seen):
            if greedy.learning:
                seen.append(action)

        e = ev.run(greedy, EV.Case.of("training", 0, yaw=float(yaw)), on_decision=on_decision)
        out["trainer"].append(r["outcome"])
        out["evaluate"].append(e["outcome"])
        if parted is None and (r["outcome"] == "success") != e["success"]:
            pairs = enumerate(zip(r["actions"], seen, strict=False))
            k = next((i for i, (a, b) in pairs if a != b), None)
            parted = {"yaw": float(yaw), "decision": k}
    out["trainer_successes"] = out["trainer"].count("success")
    out["evaluate_successes"] = out["evaluate"].count("success")
    out["first_parting"] = parted
    return out


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = Parser(prog="benchmarks/greedy_probe.py", description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders (policy.npz)")
    p.add_argument("--paths", action="store_true", help="trainer's path against evaluate's")
    p.add_argument("--margin", type=float, default=0.0, help="hysteresis margin (m²/s²)")
    p.add_argument("--hold", type=int, default=1, help="decisions a crossing action is held")
    p.add_argument("--floor", type=float, help="the weights clipped below at this (m²/s²)")
    p.add_argument("--temperature", type=float, help="frozen policy with eq. (6) at this t")
    p.add_argument("--repeats", type=int, default=1, help="--temperature: trials per yaw")
    p.add_argument(
        "--trace", type=float, metavar="YAW", help="one greedy trial, decision by decision"
    )
    p.add_argument("--mirror", action="store_true", help="--trace: the mirrored track")
    args = p.parse_args(argv)
    if args.temperature is not None and not (
        np.isfinite(args.temperature) and args.temperature > 0
    ):
        p.error(f"--temperature must be > 0, got {args.temperature}")
    if args.floor is not None and not np.isfinite(args.floor):
        p.error(f"--floor must be finite, got {args.floor}")
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.trace is not None and not 0.0 <= args.trace <= 15.0:
        p.error(f"--trace must be a yaw in [0, 15] degrees, got {args.trace}")
    if not (np.isfinite(args.margin) and args.margin >= 0):
        p.error(f"--margin must be >= 0, got {args.margin}")
    if args.hold < 1:
        p.error(f"--hold must be >= 1, got {args.hold}")
    for run in args.runs:
        if not (run / "policy.npz").is_file():
            p.error(f"{run}: no policy.npz")
    for run in args.runs:
        if args.trace is not None:
            trace(run, args.trace, args.mirror)
            continue
        if args.paths:
            row = paths_row(run)
        elif args.temperature is not None:
            row = frozen_row(run, args.temperature, args.repeats)
        else:
            row = margin_row(run, args.margin, args.hold, args.floor)
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
