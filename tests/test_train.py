"""The trainer: a tiny CPU run, trials that flow, resume equals uninterrupted (also after a
Ctrl-C), blow-up isolation, the CLI."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import importlib.util
import io
import json
import os
import pathlib
import signal
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from wheelleg_mjx import env as E
from wheelleg_mjx import rollout, runner
from wheelleg_mjx import train as T
from wheelleg_mjx.interrupt import Interrupted
from wheelleg_mjx.model import scenes
from wheelleg_mjx.policy import load_policy
from wheelleg_mjx.serial import SerialTrainer

# Three 300 ms decisions per trial, two robots: the smallest run that exercises learning.
# A chunk of three decisions, one trial's: each chunk completes both robots' trials.
LEARNER = dataclasses.replace(E.EnvConfig().learner, max_trial_time=0.9, eval_trial_time=0.9)
ENV = dataclasses.replace(E.EnvConfig(), learner=LEARNER)
CONFIG = T.TrainConfig(env=ENV, num_envs=2, trials=4, seed=3, chunk_decisions=3)
ONCE, FLOW, ROUNDS = (jnp.int32(m) for m in (rollout.ONCE, rollout.FLOW, rollout.ROUNDS))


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
    """Two chunks of two robots, uninterrupted."""
    out = tmp_path_factory.mktemp("full")
    ts = T.train(CONFIG, out, log=lambda *_: None)
    return out, ts


@pytest.fixture(scope="module")
def compiled():
    """The chunk program of CONFIG, the one full_run trains with."""
    return rollout.compiled_chunk(rollout.make_trainer(CONFIG))


def at_home(compiled, yaws, seed: int = 0):
    """Two robots at the home pose before steps of ``yaws``, running, learning from the first
    decision on; and a learner whose weights every update changes. The home states are made
    by the chunk program itself: a greedy trial leaves each robot parked at its home."""
    trainer = rollout.make_trainer(CONFIG)
    ts = rollout.init_train_state(trainer, seed)
    ts = ts._replace(weights=jnp.full_like(ts.weights, 0.01))
    robots = rollout.waiting_robots(trainer, jnp.asarray(yaws, jnp.float32))
    _, robots, _, _ = compiled(ts, robots, jnp.float32(0.0), False, ONCE)
    states = robots.states
    assert np.all(np.asarray(states.outcome) == E.TIMEOUT) and np.all(np.asarray(states.time) == 0)
    states = states._replace(outcome=jnp.zeros(2, jnp.int32), learning=jnp.ones(2, bool))
    return ts, robots._replace(states=states)


def test_tiny_run_learns_and_writes_every_output(full_run):
    out, ts = full_run
    assert int(ts.trials_done) == 4 and int(ts.chunk) == 2
    w = np.asarray(ts.weights)
    assert np.all(np.isfinite(w)) and np.abs(w).max() > 0, "the weights never changed"
    config = json.loads((out / T.CONFIG_FILE).read_text())
    assert T.TrainConfig.from_json(config) == CONFIG
    rows = [json.loads(line) for line in (out / T.METRICS_FILE).read_text().splitlines()]
    assert [r["kind"] for r in rows] == ["train", "train", "eval"]
    for key in ("trials", "successes", "mean_reward", "alpha", "action_usage", "steps_per_s"):
        assert key in rows[0]
    assert [r["trials"] for r in rows] == [2, 2, 2] and [r["chunk"] for r in rows] == [1, 2, 2]
    assert rows[0]["running_steps"] == rows[0]["physics_steps"] == 2 * 3 * 300
    assert len(rows[0]["action_usage"]) == 7
    assert rows[1]["alpha"] == pytest.approx(0.5 * 0.997**4, rel=1e-5)
    assert (out / T.CHECKPOINT_DIR).is_dir()
    policy = load_policy(out / "policy.npz")
    np.testing.assert_allclose(policy.weights, w, rtol=1e-6)


def test_resume_equals_uninterrupted(full_run, tmp_path):
    """Two chunks, or one chunk and, resumed from its checkpoint, a second one: the same
    learner and the same robots, bit for bit."""
    out, uninterrupted = full_run
    half = dataclasses.replace(CONFIG, trials=2)
    T.train(half, tmp_path, log=lambda *_: None)
    resumed = T.train(CONFIG, tmp_path, resume=True, log=lambda *_: None)
    assert int(resumed.chunk) == 2
    for field in ("weights", "trials_done", "key", "opt_state"):
        for a, b in zip(
            jax.tree.leaves(getattr(resumed, field)),
            jax.tree.leaves(getattr(uninterrupted, field)),
            strict=True,
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=field)
    trainer = rollout.make_trainer(CONFIG)
    template = rollout.init_train_state(trainer, 0), rollout.waiting_robots(trainer)
    _, robots = runner.restore_checkpoint(tmp_path, *template)
    _, robots_ref = runner.restore_checkpoint(out, *template)
    assert np.all(np.asarray(robots.states.outcome) != rollout.NOT_STARTED)
    for (path, a), b in zip(
        jax.tree_util.tree_leaves_with_path(robots), jax.tree.leaves(robots_ref), strict=True
    ):
        np.testing.assert_array_equal(
            np.asarray(a), np.asarray(b), err_msg=jax.tree_util.keystr(path)
        )


def test_ctrl_c_stops_the_mjx_trainer_at_a_checkpoint_that_resumes_bit_for_bit(tmp_path):
    """Ctrl-C in the first chunk: the run stops after it with its checkpoint written, and
    --resume then ends where an uninterrupted run ends."""

    def ctrl_c(ts, rows, dt):  # called after each chunk, in the main thread
        os.kill(os.getpid(), signal.SIGINT)

    stopped = tmp_path / "stopped"
    with pytest.raises(Interrupted, match="after chunk 1"):
        T.train(CONFIG, stopped, log=lambda *_: None, progress_fn=ctrl_c)
    rows = [json.loads(x) for x in (stopped / T.METRICS_FILE).read_text().splitlines()]
    assert [r["kind"] for r in rows] == ["train"]  # no evaluation of an unfinished run
    resumed = T.train(CONFIG, stopped, resume=True, log=lambda *_: None)
    whole = T.train(CONFIG, tmp_path / "whole", log=lambda *_: None)
    assert int(resumed.chunk) == int(whole.chunk) == 2
    np.testing.assert_array_equal(np.asarray(resumed.weights), np.asarray(whole.weights))


def test_the_runner_trains_what_the_core_computes(full_run, compiled):
    """train() is the compiled chunks of the core, run from init_train_state and robots
    waiting for their first trial, until the trials are done: bit for bit."""
    _, ts = full_run
    trainer = rollout.make_trainer(CONFIG)
    ref = rollout.init_train_state(trainer, CONFIG.seed)
    robots = rollout.waiting_robots(trainer)
    t = jnp.float32(CONFIG.env.learner.temperature)
    while int(ref.trials_done) < CONFIG.trials:
        ref, robots, _, _ = compiled(ref, robots, t, True, FLOW)
    for field in ("weights", "trials_done", "key", "chunk"):
        np.testing.assert_array_equal(
            np.asarray(getattr(ts, field)), np.asarray(getattr(ref, field)), err_msg=field
        )


def test_programs_are_cached_by_value_and_the_temperature_is_an_argument():
    """Configs that differ only in their temperature, seed, length or schedule share one
    program; another shape gets another one (no identity of a freed object can bring back a
    stale program)."""
    learner = dataclasses.replace(LEARNER, temperature=0.05)
    other = dataclasses.replace(
        CONFIG, seed=9, trials=100, schedule="rounds", env=dataclasses.replace(ENV, learner=learner)
    )
    a, b = rollout.make_trainer(CONFIG), rollout.make_trainer(other)
    assert a.run_chunk is b.run_chunk and a.config == CONFIG and b.config == other
    for shape in (dict(num_envs=3), dict(chunk_decisions=4)):
        c = rollout.make_trainer(dataclasses.replace(CONFIG, **shape))
        assert c.run_chunk is not a.run_chunk, shape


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


def test_a_blown_up_robot_does_not_poison_the_shared_weights(compiled):
    """NaN in one robot: its trial fails, its increments are masked, the others are untouched.

    The learning rule (CONFIG's "mean") only sees the decision's Transition; that an invalid
    NaN transition changes neither rule's update is test_nrbf's, without physics. The robots
    run one trial each (the ONCE mode), so that robot 0 does not start another."""
    ts, robots = at_home(compiled, [2.0, 9.0])
    states = robots.states
    qvel = states.data.qvel
    poisoned = states._replace(data=states.data.replace(qvel=qvel.at[0].set(jnp.nan)))
    # The clean reference: robot 0 takes no part (its trial counts as already over).
    parked = states._replace(outcome=states.outcome.at[0].set(E.TIMEOUT))
    t = jnp.float32(0.01)
    ts_bad, st_bad, m_bad, _ = compiled(ts, robots._replace(states=poisoned), t, True, ONCE)
    ts_ref, st_ref, m_ref, _ = compiled(ts, robots._replace(states=parked), t, True, ONCE)
    assert np.all(np.isfinite(np.asarray(ts_bad.weights)))
    assert int(m_bad.outcomes[E.BLOWUP]) == 1
    assert int(st_bad.states.outcome[0]) == E.BLOWUP
    # Robot 1 changes the weights the same way in both runs; the only difference is that the
    # blown-up trial counts as a completed trial, so later steps use α·0.997 (a 0.3% change).
    inc_bad = np.asarray(ts_bad.weights - ts.weights)
    inc_ref = np.asarray(ts_ref.weights - ts.weights)
    scale = np.abs(inc_ref).max()
    assert scale > 0
    # atol: float32 round-off where a unit's increment nearly cancels (with eligibility
    # traces, an increment sums several decisions' TD errors).
    np.testing.assert_allclose(inc_bad, inc_ref, rtol=4e-3, atol=1e-5 * scale)
    # Robot 1's trial is the same one, as rewarded (robot 0's transitions are masked).
    assert float(m_bad.reward_sum) == float(m_ref.reward_sum) != 0
    assert int(m_bad.updates) == int(m_ref.updates) > 0, "robot 1 never updated the weights"


def alpha(k) -> np.ndarray:
    return np.float32(LEARNER.alpha0) * np.float32(LEARNER.alpha_decay) ** np.asarray(k)


def test_an_ended_robot_starts_its_next_trial_at_the_next_decision(compiled):
    """Robot 0 leaves the corridor in the first decision: it starts a new trial at the second,
    from home, before a newly drawn yaw; robot 1 times out after the third and starts its next
    at the next chunk's first. α of every update is α(trials completed before it), exactly."""
    ts, robots = at_home(compiled, [2.0, 9.0])
    qpos = robots.states.data.qpos.at[0, 1].set(0.7)  # beyond the 0.5 m corridor
    robots = robots._replace(
        states=robots.states._replace(data=robots.states.data.replace(qpos=qpos))
    )
    t = jnp.float32(0.01)
    ts1, r1, m1, trace1 = compiled(ts, robots, t, True, FLOW)
    assert np.asarray(trace1.trials_done).tolist() == [0, 1, 1]
    assert np.asarray(trace1.running).tolist() == [2, 2, 2]
    np.testing.assert_allclose(np.asarray(trace1.alpha), alpha([0, 1, 1]), rtol=1e-6)
    lr = float(ts1.opt_state.hyperparams["learning_rate"])  # the last update's
    assert lr == pytest.approx(float(alpha(1)), rel=1e-6)
    assert float(m1.alpha) == pytest.approx(float(alpha(2)), rel=1e-6)
    assert int(ts1.trials_done) == int(m1.trials) == 2
    assert int(m1.outcomes[E.LATERAL]) == 1 and int(m1.outcomes[E.TIMEOUT]) == 1
    assert np.asarray(m1.final_outcomes).tolist() == [E.LATERAL, E.TIMEOUT]
    s = r1.states
    assert int(s.outcome[0]) == E.RUNNING and float(s.time[0]) == pytest.approx(0.6)
    assert float(s.yaw[0]) != 2.0 and 0.0 <= float(s.yaw[0]) <= CONFIG.env.yaw_max
    assert abs(float(s.data.qpos[0, 1])) < 0.1, "the new trial starts in the corridor"
    assert int(s.outcome[1]) == E.TIMEOUT and float(s.yaw[1]) == 9.0  # waits, parked at home
    # Robot 1 learns in its 3 decisions, robot 0 in its first and, once it has reached the
    # start speed again, in its new trial.
    assert int(m1.running) == 6 and int(m1.updates) >= 4
    # The next chunk: robot 1 starts at its first decision, robot 0 times out at it.
    ts2, r2, m2, trace2 = compiled(ts1, r1, t, True, FLOW)
    assert np.asarray(trace2.trials_done).tolist() == [2, 3, 3]
    np.testing.assert_allclose(np.asarray(trace2.alpha), alpha([2, 3, 3]), rtol=1e-6)
    assert int(ts2.trials_done) == 4 and float(r2.states.yaw[1]) not in (9.0, float(s.yaw[0]))
    assert int(r2.states.outcome[0]) == E.RUNNING and float(r2.states.time[0]) == pytest.approx(0.6)


def test_rounds_wait_for_the_last_robot_and_the_evaluation_stops_at_it(compiled):
    """In the rounds schedule an ended robot waits until every trial has ended; the greedy
    evaluation (ONCE) skips the decisions after the last robot has ended."""
    ts, robots = at_home(compiled, [2.0, 9.0])
    qpos = robots.states.data.qpos.at[0, 1].set(0.7)
    robots = robots._replace(
        states=robots.states._replace(data=robots.states.data.replace(qpos=qpos))
    )
    t = jnp.float32(0.01)
    _, r, m, trace = compiled(ts, robots, t, True, ROUNDS)
    assert np.asarray(trace.running).tolist() == [2, 1, 1]
    assert int(m.running) == 4 and int(m.trials) == 2
    assert np.asarray(r.states.outcome).tolist() == [E.LATERAL, E.TIMEOUT]  # both wait
    assert float(r.states.yaw[0]) == 2.0  # robot 0 has waited, parked before its own step
    # Both robots outside the corridor: their trials end in the first decision.
    qpos = robots.states.data.qpos.at[:, 1].set(jnp.array([0.7, -0.7]))
    robots = robots._replace(
        states=robots.states._replace(data=robots.states.data.replace(qpos=qpos))
    )
    ts_once, _, m, trace = compiled(ts, robots, t, True, ONCE)
    assert int(m.decisions) == 1 and np.asarray(trace.running).tolist() == [2, 0, 0]
    assert int(m.outcomes[E.LATERAL]) == 2 and int(m.updates) == 2
    assert np.abs(np.asarray(ts_once.weights - ts.weights)).max() > 0, "no update happened"


def test_serial_c_mujoco_trainer_learns_like_the_mjx_trainer(compiled):
    """Same model, controller and learner: one greedy trial from the same weights gives the same
    actions and nearly the same update; only float32 MJX vs float64 C contact physics differ."""
    ts, robots = at_home(compiled, [4.0, 4.0])
    w0 = jax.random.normal(jax.random.PRNGKey(5), ts.weights.shape) * 0.01
    ts = ts._replace(weights=w0)
    states = robots.states._replace(
        outcome=jnp.array([E.RUNNING, E.TIMEOUT], jnp.int32),  # one robot only
        learning=jnp.zeros(2, bool),  # it learns once it has reached the start speed
    )
    ts_mjx, _, m, _ = compiled(ts, robots._replace(states=states), jnp.float32(0.0), True, ONCE)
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
    """--trials 3 of two robots whose trials end together: the second chunk reaches 4 trials,
    which ends the run."""
    out = tmp_path / "run"
    # CONFIG's program (2 robots, 0.9 s trials): compiled once for the module, by full_run.
    r = run_cli(
        *("--backend", "mjx", "--num-envs", "2", "--trials", "3", "--max-trial-time", "0.9"),
        *("--eval-trial-time", "0.9", "--chunk-decisions", "3"),
        *("--out", str(out)),
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "[chunk 1] trials 2/3 (+2)" in r.stdout and "[chunk 2] trials 4/3 (+2)" in r.stdout
    assert "[chunk 3]" not in r.stdout
    for name in (T.CONFIG_FILE, T.METRICS_FILE, "policy.npz", T.CHECKPOINT_DIR):
        assert (out / name).exists(), name
    rows = [json.loads(line) for line in (out / T.METRICS_FILE).read_text().splitlines()]
    assert [(r["kind"], r["trials_done"]) for r in rows] == [
        ("train", 2),
        ("train", 4),
        ("eval", 4),
    ]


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
        "--chunk-decisions",
        "--schedule",
    ):
        assert flag in r.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["--num-envs", "0"], "--num-envs must be a positive integer"),
        (["--trials", "-5"], "--trials must be a positive integer"),
        (["--yaw-max", "120"], "--yaw-max must lie in [0, 90]"),
        (["--chunk-decisions", "0"], "--chunk-decisions must be a positive integer"),
        (["--schedule", "waves"], "invalid choice: 'waves'"),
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
    # The greedy evaluations' trials: --eval-trial-time, for both trainers.
    lp = T.config_from_args(T.parser().parse_args(["--eval-trial-time", "7.5"])).env.learner
    assert lp.eval_trial_time == 7.5 and lp.max_trial_time == E.EnvConfig().learner.max_trial_time
    # Fields with a flag of their own are refused, so that a run has one source for each.
    for text, flag in (
        ("learner.temperature=0.1", "--temperature"),
        ("track.yaw=5", "--yaw-max"),
        ("learner.eval_trial_time=5", "--eval-trial-time"),
    ):
        with pytest.raises(T.UsageError, match=flag):
            T.config_from_args(T.parser().parse_args(["--set", text]))
    # Values outside eq. (5)'s ranges, or a decision period of no whole number of 1 ms steps.
    for text, problem in (
        ("learner.gamma=1", r"gamma must lie in \[0, 1\)"),
        ("learner.alpha_decay=1.2", r"must lie in \(0, 1\]"),
        ("learner.temperature_decay=0", r"temperature_decay must lie in \(0, 1\]"),
        ("learner.decision_period=0.0015", "whole number of physics steps"),
        ("robot.integrator=RK4", "integrator must be one of Euler, implicitfast"),
        ("robot.contact_timeconst=0.001", "contact_timeconst must be at least 2 time steps"),
        ("robot.contact_dampratio=-1", "contact_dampratio positive"),
        ("learner.batch_update=median", "batch_update must be one of mean, sum, sequential"),
        ("learner.trace_lambda=1.5", r"trace_lambda must lie in \[0, 1\]"),
    ):
        with pytest.raises(T.UsageError, match=problem):
            T.config_from_args(T.parser().parse_args(["--set", text]))


def test_a_saved_config_older_than_a_learner_field_keeps_what_its_run_was_made_with():
    """A run saved before eligibility traces (and their cut) existed resumes as it was
    trained, one-step eq. (9), not with today's defaults; a current config keeps its own."""
    old = pathlib.Path(__file__).parents[1] / "benchmarks/results/serial-cpu-2026-12-18"
    saved = json.loads(next(old.glob("*/config.json")).read_text())
    assert not {"trace_lambda", "trace_cut"} & set(saved["env"]["learner"])
    lp = T.TrainConfig.from_json(saved).env.learner
    assert (lp.trace_lambda, lp.trace_cut) == (0.0, "naive")
    now = E.EnvConfig().learner
    assert (now.trace_lambda, now.trace_cut) == (0.5, "watkins")
    again = T.TrainConfig.from_json(json.loads(json.dumps(CONFIG.to_json()))).env.learner
    assert (again.trace_lambda, again.trace_cut) == (0.5, "watkins")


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
