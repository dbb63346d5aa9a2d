"""The trainer: a tiny CPU run, resume equals uninterrupted, blow-up isolation, the CLI."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import importlib.util
import io
import json
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from wheelleg_mjx import env as E
from wheelleg_mjx import rollout
from wheelleg_mjx import train as T
from wheelleg_mjx.model import scenes
from wheelleg_mjx.policy import load_policy
from wheelleg_mjx.serial import SerialTrainer

# Three 300 ms decisions per trial, two robots: the smallest run that exercises learning.
LEARNER = dataclasses.replace(E.EnvConfig().learner, max_trial_time=0.9)
ENV = dataclasses.replace(E.EnvConfig(), learner=LEARNER)
CONFIG = T.TrainConfig(env=ENV, num_envs=2, trials=4, seed=3)


def run_cli(
    *args: str, timeout: float | None = None, module: str = "wheelleg_mjx.train"
) -> subprocess.CompletedProcess:
    """``python -m module args``, run in this process through ``main(argv)``.

    Its stdout and stderr are captured and its exit code is ``main``'s return value or the
    code of a SystemExit (argparse's errors and --help). An exception main lets escape fails
    the test, as the traceback of the command would. ``timeout`` is not enforced.
    """
    return run_main(importlib.import_module(module).main, [module, *args])


def load_script(path: pathlib.Path):
    """A script (``benchmarks/x.py``) imported as a module, registered so dataclasses work."""
    spec = importlib.util.spec_from_file_location(f"_script_{path.stem}", path)
    script = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = script
    spec.loader.exec_module(script)
    return script


def run_script(path: pathlib.Path, *args: str) -> subprocess.CompletedProcess:
    """A script's ``main(argv)`` (``python path args``) in this process, as :func:`run_cli`."""
    return run_main(load_script(path).main, [str(path), *args])


def run_main(main, argv: list[str]) -> subprocess.CompletedProcess:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv[1:])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def assert_one_line_error(r: subprocess.CompletedProcess, message: str) -> None:
    """Bad input: exit code 2 and one line on stderr naming the problem, no traceback."""
    lines = [x for x in r.stderr.strip().splitlines() if "warp" not in x.lower()]  # MJX's notes
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr, r.stderr


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """Two rounds of two robots, uninterrupted."""
    out = tmp_path_factory.mktemp("full")
    ts = T.train(CONFIG, out, log=lambda *_: None)
    return out, ts


def test_tiny_run_learns_and_writes_every_output(full_run):
    out, ts = full_run
    assert int(ts.trials_done) == 4 and int(ts.round) == 2
    w = np.asarray(ts.weights)
    assert np.all(np.isfinite(w)) and np.abs(w).max() > 0, "the weights never changed"
    config = json.loads((out / T.CONFIG_FILE).read_text())
    assert T.TrainConfig.from_json(config) == CONFIG
    rows = [json.loads(line) for line in (out / T.METRICS_FILE).read_text().splitlines()]
    assert [r["kind"] for r in rows] == ["train", "train", "eval"]
    for key in ("trials", "successes", "mean_reward", "alpha", "action_usage", "steps_per_s"):
        assert key in rows[0]
    assert len(rows[0]["action_usage"]) == 7
    assert rows[1]["alpha"] == pytest.approx(0.5 * 0.997**4, rel=1e-5)
    assert (out / T.CHECKPOINT_DIR).is_dir()
    policy = load_policy(out / "policy.npz")
    np.testing.assert_allclose(policy.weights, w, rtol=1e-6)


def test_resume_equals_uninterrupted(full_run, tmp_path):
    _, uninterrupted = full_run
    half = dataclasses.replace(CONFIG, trials=2)
    T.train(half, tmp_path, log=lambda *_: None)
    resumed = T.train(CONFIG, tmp_path, resume=True, log=lambda *_: None)
    assert int(resumed.round) == 2
    for field in ("weights", "trials_done", "key"):
        np.testing.assert_array_equal(
            np.asarray(getattr(resumed, field)),
            np.asarray(getattr(uninterrupted, field)),
            err_msg=field,
        )


def test_the_runner_trains_what_the_core_computes(full_run):
    """train() is the compiled rounds of the core, run from init_train_state: bit for bit."""
    _, ts = full_run
    trainer = rollout.make_trainer(CONFIG)
    compiled = rollout.compiled_rounds(trainer)
    ref = rollout.init_train_state(trainer, CONFIG.seed)
    for _ in range(CONFIG.rounds):
        ref, _ = compiled(ref, jnp.float32(CONFIG.env.learner.temperature), True, False)
    for field in ("weights", "trials_done", "key", "round"):
        np.testing.assert_array_equal(
            np.asarray(getattr(ts, field)), np.asarray(getattr(ref, field)), err_msg=field
        )


def test_programs_are_cached_by_value_and_the_temperature_is_an_argument():
    """Configs that differ only in their temperature, seed or length share one program; another
    shape gets another one (no identity of a freed object can bring back a stale program)."""
    learner = dataclasses.replace(LEARNER, temperature=0.05)
    other = dataclasses.replace(
        CONFIG, seed=9, trials=100, env=dataclasses.replace(ENV, learner=learner)
    )
    a, b = rollout.make_trainer(CONFIG), rollout.make_trainer(other)
    assert a.run_rounds is b.run_rounds and a.config == CONFIG and b.config == other
    assert rollout.make_trainer(dataclasses.replace(CONFIG, num_envs=3)).run_rounds is not (
        a.run_rounds
    )


def test_importing_the_package_leaves_jax_alone_and_prints_nothing():
    """configure_jax() is explicit: an import sets no JAX option, and MJX's notes that the
    optional warp-lang is missing are not printed."""
    code = (
        "import jax, wheelleg_mjx.train, wheelleg_mjx.reproduce, wheelleg_mjx.evaluate;"
        "print(jax.config.jax_default_matmul_precision);"
        "wheelleg_mjx.configure_jax();"
        "print(jax.config.jax_default_matmul_precision)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["None", "highest"], r.stdout
    assert "warp" not in r.stdout + r.stderr, r.stdout + r.stderr


def test_a_blown_up_robot_does_not_poison_the_shared_weights():
    """NaN in one robot: its trial fails, its increments are masked, the others are untouched.

    The learning rule (CONFIG's "mean") only sees the decision's Transition; that an invalid
    NaN transition changes neither rule's update is test_nrbf's, without physics."""
    trainer = rollout.make_trainer(CONFIG)
    ts = rollout.init_train_state(trainer, 0)
    ts = ts._replace(weights=jnp.full_like(ts.weights, 0.01))
    states = trainer.reset(jnp.array([2.0, 9.0]))
    states = states._replace(learning=jnp.ones(2, bool))  # learn from the first decision on
    qvel = states.data.qvel
    poisoned = states._replace(data=states.data.replace(qvel=qvel.at[0].set(jnp.nan)))
    # The clean reference: robot 0 takes no part (its trial counts as already over).
    parked = states._replace(outcome=states.outcome.at[0].set(E.TIMEOUT))
    t = jnp.float32(0.01)
    ts_bad, st_bad, m_bad = trainer.rollout(ts, poisoned, t, True, False)
    ts_ref, st_ref, _ = trainer.rollout(ts, parked, t, True, False)
    assert np.all(np.isfinite(np.asarray(ts_bad.weights)))
    assert int(m_bad.outcomes[E.BLOWUP]) == 1
    assert int(st_bad.outcome[0]) == E.BLOWUP
    # Robot 1 changes the weights the same way in both runs; the only difference is that the
    # blown-up trial counts as a completed trial, so later steps use α·0.997 (a 0.3% change).
    inc_bad = np.asarray(ts_bad.weights - ts.weights)
    inc_ref = np.asarray(ts_ref.weights - ts.weights)
    assert np.abs(inc_ref).max() > 0
    np.testing.assert_allclose(inc_bad, inc_ref, rtol=4e-3, atol=1e-9)
    np.testing.assert_array_equal(
        np.asarray(st_bad.data.qpos[1]), np.asarray(st_ref.data.qpos[1]), err_msg="qpos"
    )
    assert int(m_bad.updates) > 0, "robot 1 never updated the weights"


def test_a_round_stops_once_every_robot_has_ended():
    """Both robots leave the corridor in the first decision: the round stops after it, with
    the state, the learner and the metrics of the round that runs all its decisions."""
    trainer = rollout.make_trainer(CONFIG)
    ts = rollout.init_train_state(trainer, 0)
    ts = ts._replace(weights=jnp.full_like(ts.weights, 0.01))
    states = trainer.reset(jnp.array([2.0, 9.0]))
    qpos = states.data.qpos.at[:, 1].set(jnp.array([0.7, -0.7]))  # beyond the 0.5 m corridor
    states = states._replace(data=states.data.replace(qpos=qpos), learning=jnp.ones(2, bool))
    t = jnp.float32(0.01)
    # fixed_length passed, traced: one program for this module's calls of rollout
    early = trainer.rollout(ts, states, t, True, False)
    full = trainer.rollout(ts, states, t, True, True)  # fixed_length: the same program
    assert int(early[2].decisions) == 1
    assert int(full[2].decisions) == CONFIG.env.decisions_per_trial == 3
    assert int(early[2].outcomes[E.LATERAL]) == 2 and int(early[2].updates) == 2
    assert np.abs(np.asarray(early[0].weights - ts.weights)).max() > 0, "no update happened"
    strip = lambda r: (r[0], r[1], r[2]._replace(decisions=0))  # noqa: E731
    for path, a, b in zip(
        [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_leaves_with_path(strip(full))],
        jax.tree.leaves(strip(early)),
        jax.tree.leaves(strip(full)),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)


def test_serial_c_mujoco_trainer_learns_like_the_mjx_trainer():
    """Same model, controller and learner: one greedy trial from the same weights gives the same
    actions and nearly the same update; only float32 MJX vs float64 C contact physics differ."""
    trainer = rollout.make_trainer(CONFIG)
    ts = rollout.init_train_state(trainer, 0)
    w0 = jax.random.normal(jax.random.PRNGKey(5), ts.weights.shape) * 0.01
    ts = ts._replace(weights=w0)
    states = trainer.reset(jnp.array([4.0, 4.0]))
    states = states._replace(outcome=states.outcome.at[1].set(E.TIMEOUT))  # one robot only
    ts_mjx, _, m = trainer.rollout(ts, states, jnp.float32(0.0), True, False)
    serial = SerialTrainer(ENV)
    serial.weights = w0
    result = serial.trial(0.0, yaw=4.0)

    # Physical actions are compared up to the left/right mirror: near β = 0 the sign of a
    # 1e-9 rad pivot angle (which differs between the engines) picks the mirrored twin.
    def pairs(counts):
        c = np.asarray(counts)
        return [c[0], c[1] + c[2], c[3] + c[4], c[5] + c[6]]

    assert pairs(np.bincount(result["actions"], minlength=7)) == pairs(m.action_counts)
    inc_mjx = np.asarray(ts_mjx.weights - w0)
    inc_serial = np.asarray(serial.weights - w0)
    assert np.abs(inc_mjx).max() > 1e-3, "no update happened"
    # Measured: 7% apart. The learner is identical; the physics engines differ in precision.
    assert np.linalg.norm(inc_serial - inc_mjx) < 0.15 * np.linalg.norm(inc_mjx)


def test_cli_runs_end_to_end(tmp_path):
    out = tmp_path / "run"
    # CONFIG's program (2 robots, 0.9 s trials): compiled once for the module, by full_run.
    r = run_cli(
        *("--backend", "mjx", "--num-envs", "2", "--trials", "2", "--max-trial-time", "0.9"),
        *("--out", str(out)),
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "[round 1/1]" in r.stdout
    for name in (T.CONFIG_FILE, T.METRICS_FILE, "policy.npz", T.CHECKPOINT_DIR):
        assert (out / name).exists(), name


def test_help_explains_every_flag():
    r = run_cli("--help")
    assert r.returncode == 0
    for flag in (
        "--num-envs",
        "--trials",
        "--seed",
        "--out",
        "--resume",
        "--temperature",
        "--max-trial-time",
        "--yaw-max",
    ):
        assert flag in r.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["--num-envs", "0"], "--num-envs must be a positive integer"),
        (["--trials", "-5"], "--trials must be a positive integer"),
        (["--yaw-max", "120"], "--yaw-max must lie in [0, 90]"),
        (["--temperature", "-1"], "--temperature must be >= 0"),
        (["--max-trial-time", "0"], "--max-trial-time must be in"),
        (["--num-envs", "abc"], "invalid int value"),  # argparse's own errors: one line too
        (["--no-such-flag"], "unrecognized arguments"),
        (["--set", "control.k_omegax=1"], "control has no parameter 'k_omegax'"),
        (["--set", "robot.wheel_mass=-1"], "MuJoCo cannot compile the robot"),
    ],
)
def test_bad_flags_give_one_line_and_exit_2(args, message):
    assert_one_line_error(run_cli(*args, timeout=120), message)


def test_set_changes_parameters_and_is_kept_in_the_config():
    """--set reaches the parameter table, the compiled robot and config.json (hence --resume)."""
    args = T.parser().parse_args(
        ["--set", "control.k_omega=0.5", "--set", "robot.wheel_mass=0.35"]
        + ["--set", "robot.leg_collisions=true", "--set", "control.k_omega=1.5"]  # last one wins
        + ["--set", "robot.integrator=Euler", "--set", "robot.contact_timeconst=0.02"]
        + ["--set", "learner.batch_update=sequential"]
    )
    config = T.config_from_args(args)
    assert config.env.control.k_omega == 1.5 and config.env.robot.leg_collisions is True
    assert config.env.robot.wheel_mass == 0.35 != E.EnvConfig().robot.wheel_mass
    assert dataclasses.replace(config.env.control, k_omega=2.0) == E.EnvConfig().control
    m = mujoco.MjModel.from_xml_string(scenes.scene_xml(config.env.track, config.env.robot))
    assert config.env.learner.batch_update == "sequential"
    assert m.body_mass[m.body("fl_wheel").id] == pytest.approx(0.35)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    np.testing.assert_allclose(m.geom_solref, [[0.02, 1.0]] * m.ngeom)
    again = T.TrainConfig.from_json(json.loads(json.dumps(config.to_json())))
    assert again == config
    # Fields with a flag of their own are refused, so that a run has one source for each.
    for text, flag in (("learner.temperature=0.1", "--temperature"), ("track.yaw=5", "--yaw-max")):
        with pytest.raises(T.UsageError, match=flag):
            T.config_from_args(T.parser().parse_args(["--set", text]))
    # Values outside eq. (5)'s ranges, or a decision period of no whole number of 1 ms steps.
    for text, problem in (
        ("learner.gamma=1", r"gamma must lie in \[0, 1\)"),
        ("learner.alpha_decay=1.2", r"must lie in \(0, 1\]"),
        ("learner.decision_period=0.0015", "whole number of physics steps"),
        ("robot.integrator=RK4", "integrator must be one of Euler, implicitfast"),
        ("robot.contact_timeconst=0.001", "contact_timeconst must be at least 2 time steps"),
        ("robot.contact_dampratio=-1", "contact_dampratio positive"),
        ("learner.batch_update=median", "batch_update must be one of mean, sequential"),
    ):
        with pytest.raises(T.UsageError, match=problem):
            T.config_from_args(T.parser().parse_args(["--set", text]))


def test_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = run_cli("--out", str(f), timeout=120)
    assert r.returncode == 2 and "is a file" in r.stderr and "Traceback" not in r.stderr


def test_resume_without_checkpoint_is_refused(tmp_path):
    r = run_cli("--resume", str(tmp_path), timeout=120)
    assert r.returncode == 2 and "--resume" in r.stderr and "Traceback" not in r.stderr


def test_resume_of_a_corrupt_checkpoint_is_refused(full_run, tmp_path):
    src, _ = full_run
    dst = tmp_path / "corrupt"
    subprocess.run(["cp", "-r", str(src), str(dst)], check=True)
    for f in pathlib.Path(dst / T.CHECKPOINT_DIR).rglob("*"):
        if f.is_file():
            f.write_bytes(b"\x00garbage")
    r = run_cli("--resume", str(dst), timeout=300)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "cannot read the checkpoint" in r.stderr and "Traceback" not in r.stderr


def run_serial_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return run_cli(*args, timeout=timeout, module="wheelleg_mjx.serial")


def test_serial_cli_runs_trials(tmp_path):
    out = tmp_path / "serial"
    r = run_serial_cli("--trials", "2", "--max-trial-time", "0.6", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [x for x in r.stdout.strip().splitlines() if "warp" not in x]  # MJX's import notes
    assert lines[0].startswith("trial 1/2: ") and lines[1].startswith("trial 2/2: ")
    assert lines[-1].startswith("2 trials in ") and "timeout" in lines[-1]
    rows = [json.loads(x) for x in (out / "trials.jsonl").read_text().splitlines()]
    assert [row["trial"] for row in rows] == [1, 2]
    assert all(row["stage"] == {"index": 0, "name": "start", "of": 6} for row in rows)  # 0.6 s
    assert all(
        row["outcome"] == "timeout" and f"x = {row['x']:.2f} m" in line
        for row, line in zip(rows, lines, strict=False)
    )
    policy = load_policy(out)  # the weights after the last trial, readable by evaluate --run
    assert policy.weights.shape == (375, 7) and np.all(np.isfinite(policy.weights))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--trials", "0"], "--trials must be a positive integer"),
        (["--max-trial-time", "nan"], "--max-trial-time must be in"),
        (["--seed", "x"], "invalid int value"),
        (["--temperature", "-0.1"], "--temperature must be >= 0"),
        (["--set", "control.k_omega=abc"], "control.k_omega takes a number"),
    ],
)
def test_serial_cli_bad_flags(args, message):
    assert_one_line_error(run_serial_cli(*args, timeout=120), message)
