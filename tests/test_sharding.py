"""The trainer split over several devices: the same weights as on one, the intended shardings,
one-line errors where the robots cannot be split.

Four CPU devices need ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` before JAX
starts, so the comparison runs in a subprocess: this file run as a script. It runs one chunk of
a tiny run on one device and on four, in one process (two compilations, unoptimised), and
prints what the tests check as JSON.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import pytest

DEVICES = 4
# Four robots, one per device; trials of three 300 ms decisions, a chunk of one trial: the
# chunk completes four trials.
TRIAL_TIME, NUM_ENVS, SEED, CHUNK = 0.9, 4, 3, 3


def _config():
    from wheelleg_mjx import env as E
    from wheelleg_mjx import rollout

    learner = dataclasses.replace(
        E.EnvConfig().learner, max_trial_time=TRIAL_TIME, eval_trial_time=TRIAL_TIME
    )
    env = dataclasses.replace(E.EnvConfig(), learner=learner)
    return rollout.TrainConfig(
        env=env, num_envs=NUM_ENVS, trials=NUM_ENVS, seed=SEED, chunk_decisions=CHUNK
    )


ROOT = pathlib.Path(__file__).parents[1]
THROUGHPUT = ROOT / "benchmarks" / "throughput.py"


def _cli(main, argv: list[str]) -> dict:
    """A command's ``main(argv)`` run here: its exit code and stderr."""
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse's errors
            code = e.code
    return {"code": code, "stderr": err.getvalue()}


def compare() -> dict:
    """What the tests read, on :data:`DEVICES` CPU devices (run as the script's main).

    The two programs compile at once, in two threads (XLA's compiler does not hold Python's
    lock): compiling, not running, is what costs here."""
    from concurrent.futures import ThreadPoolExecutor

    import jax
    import jax.numpy as jnp
    import numpy as np
    from test_train import load_script

    from wheelleg_mjx import reproduce as R
    from wheelleg_mjx import rollout
    from wheelleg_mjx import train as T

    # configure_jax's precision, not its CPU Cholesky workaround: LAPACK's kernel deadlocks
    # only on batches large enough to split (a device here factorises one robot's matrix),
    # and the unrolled factorisation costs a quarter of each compilation.
    jax.config.update("jax_default_matmul_precision", "highest")
    jax.config.update("jax_disable_most_optimizations", True)
    config = _config()
    trainers = {n: rollout.make_trainer(config, n) for n in (1, DEVICES)}
    with ThreadPoolExecutor(2) as pool:
        programs = pool.map(rollout.compiled_chunk, trainers.values())
        compiled = dict(zip(trainers, programs, strict=True))
    # One chunk from the same start on one device and on four, as the runner's loop calls
    # it: from arrays of one device. Every robot completes a trial in it.
    start = rollout.init_train_state(trainers[1], SEED)
    temperature = jnp.float32(config.env.learner.temperature)
    after = {}
    for n, program in compiled.items():
        robots = rollout.waiting_robots(trainers[n])
        after[n] = program(start, robots, temperature, True, jnp.int32(rollout.FLOW))
    (ts1, _, m1, _), (ts, robots, m, _) = after[1], after[DEVICES]
    one, many = np.asarray(ts1.weights), np.asarray(ts.weights)

    def where(x) -> dict:
        return {
            "spec": [None if a is None else str(a) for a in x.sharding.spec],
            "devices": len(x.sharding.device_set),
            "replicated": bool(x.sharding.is_fully_replicated),
            "shard_shapes": sorted({tuple(s.data.shape) for s in x.addressable_shards}),
        }

    tmp = tempfile.mkdtemp()
    return {
        "local_devices": jax.local_device_count(),
        "max_weight_change": float(np.abs(one - np.asarray(start.weights)).max()),
        "max_weight_diff": float(np.abs(one - many).max()),
        "trials_done": [int(ts1.trials_done), int(ts.trials_done)],
        "outcomes": [np.asarray(m1.outcomes).tolist(), np.asarray(m.outcomes).tolist()],
        "weights": where(ts.weights),
        "qpos": where(robots.states.data.qpos),
        "outcome": where(robots.states.outcome),
        "all_reduce": "all-reduce" in compiled[DEVICES].as_text(),
        "errors": {
            "train": _cli(T.main, ["--backend", "mjx", "--num-envs", "6", "--out", tmp]),
            "train_devices": _cli(T.main, ["--backend", "mjx", "--devices", "8", "--out", tmp]),
            "reproduce": _cli(
                R.main, ["--num-envs", "3", "--seeds", "2", "--devices", "4", "--out", tmp]
            ),
            "sequential": _cli(
                T.main,
                ["--backend", "mjx", "--set", "learner.batch_update=sequential", "--out", tmp],
            ),
            "throughput": _cli(
                load_script(THROUGHPUT).main, ["--sizes", "8,6", "--devices", "1,4"]
            ),
        },
    }


@pytest.fixture(scope="module")
def four_devices():
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={DEVICES}"
    env = dict(os.environ, XLA_FLAGS=flags.strip())
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *sys.path])
    r = subprocess.run(
        [sys.executable, __file__], env=env, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_one_and_four_devices_learn_the_same_weights(four_devices):
    r = four_devices
    assert r["local_devices"] == DEVICES
    assert r["max_weight_change"] > 1e-3, "the weights never changed: nothing to compare"
    assert r["max_weight_diff"] <= 1e-5 * max(1.0, r["max_weight_change"]), r
    assert r["trials_done"] == [NUM_ENVS, NUM_ENVS]
    assert r["outcomes"][0] == r["outcomes"][1]


def test_the_robots_are_split_and_the_weights_replicated(four_devices):
    r = four_devices
    assert r["weights"]["replicated"] and r["weights"]["devices"] == DEVICES, r["weights"]
    for name in ("qpos", "outcome"):
        where = r[name]
        assert where["spec"][0] == "robots" and not where["replicated"], where
        assert where["devices"] == DEVICES and len(where["shard_shapes"]) == 1, where
        assert where["shard_shapes"][0][0] == NUM_ENVS // DEVICES, where
    assert r["all_reduce"], "the update does not combine the devices' increments"


@pytest.mark.parametrize(
    "name, message",
    [
        ("train", "--num-envs 6 cannot be split evenly over 4 devices"),
        ("train_devices", "--devices 8: this machine has 4 local device(s)"),
        ("reproduce", "--num-envs 3 of 2 runs cannot be split evenly over 4 devices"),
        ("throughput", "--sizes 6 cannot be split evenly over 4 devices"),
        ("sequential", "batch_update=sequential applies a run's robots one after another"),
    ],
)
def test_robots_that_cannot_be_split_get_one_line_and_exit_2(four_devices, name, message):
    r = four_devices["errors"][name]
    lines = [x for x in r["stderr"].strip().splitlines() if "warp" not in x.lower()]
    assert r["code"] == 2, r["stderr"]
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r["stderr"], r


def test_devices_beyond_this_machine_get_one_line_and_exit_2(tmp_path):
    import jax
    from test_train import assert_one_line_error, run_cli, run_script

    n = jax.local_device_count() + 1
    for devices, message in ((n, f"--devices {n}: this machine has"), (0, "--devices must be")):
        args = ("--backend", "mjx", "--devices", str(devices), "--out", str(tmp_path))
        assert_one_line_error(run_cli(*args), message)
        args = (*args[2:], "--seeds", "2")
        assert_one_line_error(run_cli(*args, module="wheelleg_mjx.reproduce"), message)
    assert_one_line_error(run_script(THROUGHPUT, "--devices", str(n)), f"--devices {n}: this")
    assert_one_line_error(run_script(THROUGHPUT, "--devices", "0"), "--devices must be positive")


if __name__ == "__main__":
    print(json.dumps(compare()))
