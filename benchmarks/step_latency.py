"""Latency of one batched 1 ms step, and the share of each stage of it.

For each batch size (``--sizes``), on whatever machine runs it: B robots on the training track,
each before a step of its own yaw in [0, yaw_max], are driven in the regular mode for
``--warmup`` seconds so that their wheels touch the floor and, for the far ones, the block.
From that state each stage below runs ``--steps`` times in one jitted loop (its output fed back
as its input, so nothing can be hoisted out of the loop), and its time per step is reported:

- ``trainer step``: the controller and ``mjx.step``, as the trainer runs them (env.physics_step)
- ``mjx.step``: the physics alone
- ``controller``: sensing, the eq. (1) filter, eq. (4) and the posture controller (env.control_step)
- ``fwd_position``: kinematics, inertia, collision and the constraint rows
- ``collision``: the contact candidates and their narrow phase (mjx.collision)
- ``constraint rows``: mjx.make_constraint
- ``solver``: the constraint solver (mjx.solve)

Compile time is reported apart. The stages overlap (``fwd_position`` holds ``collision``), so
the shares of ``mjx.step`` do not sum to one.

    python benchmarks/step_latency.py --sizes 256,1024,4096          # a GPU
    python benchmarks/step_latency.py --sizes 2 --steps 5 --warmup 0.05   # CPU smoke run
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import time

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from wheelleg_mjx import configure_jax  # noqa: E402
from wheelleg_mjx import env as E  # noqa: E402
from wheelleg_mjx.cli import (  # noqa: E402
    Parser,
    add_set_flag,
    apply_overrides,
    parse_sizes,
    run_record,
)

REGULAR = 0  # code id of action 1, the regular mode
STAGE_NAMES = (
    "trainer step",
    "mjx.step",
    "controller",
    "fwd_position",
    "collision",
    "constraint rows",
    "solver",
)


def warm_states(env: E.Env, b: int, seconds: float) -> E.EnvState:
    """B robots after ``seconds`` of the regular mode, each before its own step yaw."""
    yaws = jnp.linspace(0.0, env.config.yaw_max, b)
    states = jax.jit(jax.vmap(lambda y: E.reset(env, y)))(yaws)
    steps = max(1, round(seconds / env.config.robot.timestep))

    def one(state: E.EnvState) -> E.EnvState:
        mx = E.step_model(env, state.yaw)

        def body(_, c):
            d, carry, _ = E.physics_step(env, mx, jnp.int32(REGULAR), *c)
            return d, carry

        d, carry = jax.lax.fori_loop(0, steps, body, (state.data, state.carry))
        return state._replace(data=d, carry=carry)

    return jax.block_until_ready(jax.jit(jax.vmap(one))(states))


def stages(env: E.Env) -> dict:
    """Each stage as f(yaw, data, carry) -> (data, carry), for one robot."""
    ix, cfg = env.ix, env.config
    wheels = np.array(ix.wheel_body)

    def trainer_step(yaw, d, c):
        d, c, _ = E.physics_step(env, E.step_model(env, yaw), jnp.int32(REGULAR), d, c)
        return d, c

    def controller(yaw, d, c):
        ctrl, c = E.control_step(
            cfg, ix, c, d.qpos, d.qvel, d.act, d.xpos[wheels], jnp.int32(REGULAR)
        )
        return d.replace(ctrl=ctrl), c

    def physics(stage):
        return lambda yaw, d, c: (stage(E.step_model(env, yaw), d), c)

    fns = {
        "trainer step": trainer_step,
        "mjx.step": physics(mjx.step),
        "controller": controller,
        "fwd_position": physics(mjx.fwd_position),
        "collision": physics(mjx.collision),
        "constraint rows": physics(mjx.make_constraint),
        "solver": physics(mjx.solve),
    }
    assert tuple(fns) == STAGE_NAMES
    return fns


def time_stage(stage, states: E.EnvState, steps: int, repeats: int) -> dict:
    """Compile time, and the best of ``repeats`` runs of ``steps`` applications, per step."""

    def loop(yaw, d, c):
        return jax.lax.fori_loop(0, steps, lambda _, x: stage(yaw, *x), (d, c))

    fn = jax.jit(jax.vmap(loop))
    args = (states.yaw, states.data, states.carry)
    t = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t
    jax.block_until_ready(compiled(*args))  # first run: allocation, autotuning
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t)
    return {"compile_s": compile_s, "step_ms": 1e3 * best / steps}


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = Parser(prog="benchmarks/step_latency.py", description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="256,1024,4096", help="comma-separated batch sizes")
    p.add_argument("--steps", type=int, default=50, help="steps per timed loop (default 50)")
    p.add_argument("--repeats", type=int, default=3, help="timed loops; the best counts")
    p.add_argument(
        "--warmup", type=float, default=2.0, help="seconds of the regular mode first (default 2)"
    )
    p.add_argument(
        "--stages",
        default=None,
        help="comma-separated stages to time (default: all; mjx.step is always timed)",
    )
    add_set_flag(p)
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("step_latency.json"))
    args = p.parse_args(argv)
    try:
        sizes = parse_sizes(args.sizes)
    except ValueError as e:
        p.error(str(e))
    if args.steps <= 0 or args.repeats <= 0:
        p.error("--steps and --repeats must be positive integers")
    if not 0 < args.warmup <= 60:
        p.error(f"--warmup must be in (0, 60] s, got {args.warmup}")
    known = list(STAGE_NAMES)
    chosen = known if args.stages is None else [n.strip() for n in args.stages.split(",")]
    unknown = [n for n in chosen if n not in known]
    if unknown:
        p.error(f"--stages: unknown {', '.join(map(repr, unknown))} (one of {', '.join(known)})")
    chosen = [n for n in known if n in chosen or n == "mjx.step"]
    if args.out.is_dir():
        p.error(f"--out {args.out} is a folder; give a .json file path")
    try:
        config = apply_overrides(E.EnvConfig(), args.set)
    except ValueError as e:
        p.error(str(e))

    env = E.make_env(config)
    device = jax.devices()[0].device_kind
    result = {
        **run_record(),
        "set": args.set,
        "warmup_s": args.warmup,
        "steps": args.steps,
        "rows": [],
    }
    print(f"device: {device}", flush=True)
    measure(
        env,
        sizes,
        args,
        chosen,
        result,
        save=lambda: args.out.write_text(json.dumps(result, indent=2)),
    )
    print(table(result))
    return 0


def measure(env: E.Env, sizes: list[int], args, chosen: list[str], result: dict, save) -> dict:
    """Every size's stages into ``result["rows"]``, ``save()`` after each stage.

    ``args`` gives ``warmup``, ``steps`` and ``repeats`` (the flags of :func:`main`);
    ``chosen`` names the stages to time (of :data:`STAGE_NAMES`; it must hold mjx.step, which
    the shares are of).
    """
    result.setdefault("rows", [])
    for b in sizes:
        states = warm_states(env, b, args.warmup)
        contacts = int(jnp.sum(states.data._impl.contact.dist < 0))
        row = {"num_envs": b, "penetrating_contacts": contacts, "stages": {}}
        result["rows"].append(row)
        for name, stage in stages(env).items():
            if name not in chosen:
                continue
            row["stages"][name] = time_stage(stage, states, args.steps, args.repeats)
            r = row["stages"][name]
            print(
                f"  {b:>6} robots  {name:<16} {r['step_ms']:8.3f} ms per step "
                f"(compile {r['compile_s']:.1f} s)",
                flush=True,
            )
            save()
        whole = row["stages"]["mjx.step"]["step_ms"]
        for r in row["stages"].values():
            r["share_of_mjx_step"] = r["step_ms"] / whole
        save()
    return result


def table(result: dict) -> str:
    names = list(result["rows"][0]["stages"]) if result["rows"] else []
    lines = ["stage            " + "".join(f"{r['num_envs']:>14}" for r in result["rows"])]
    for n in names:
        cells = "".join(
            f"{r['stages'][n]['step_ms']:8.3f} ({r['stages'][n]['share_of_mjx_step']:.0%})".rjust(
                14
            )
            for r in result["rows"]
        )
        lines.append(f"{n:<17}{cells}")
    lines.append("ms per batched 1 ms step (share of mjx.step)")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
