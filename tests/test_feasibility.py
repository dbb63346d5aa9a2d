"""Tests of the feasibility sweep: the variants, the one program, and its criteria.

The MJX program compiles once for the module (one small group of two variants); the stall
measurement it makes is checked against the same held action in C MuJoCo.
"""

from __future__ import annotations

import numpy as np
import pytest

from wheelleg_mjx import controller as ctl
from wheelleg_mjx import env as E
from wheelleg_mjx import feasibility as F

PLAN = F.Plan(yaws=(0.0,), mirrors=(False,), random_runs=1, trial_time=2.4, hold_decisions=4)


def test_grid_is_a_cartesian_product_over_the_set_values():
    v = F.make_variants(
        E.EnvConfig(),
        ["control.k_omega=1"],
        ["robot.wheel_torque=1.5,2", "robot.cone=pyramidal,elliptic"],
    )
    assert [x.name for x in v] == [
        "robot.wheel_torque=1.5 robot.cone=pyramidal",
        "robot.wheel_torque=1.5 robot.cone=elliptic",
        "robot.wheel_torque=2 robot.cone=pyramidal",
        "robot.wheel_torque=2 robot.cone=elliptic",
    ]
    assert all(x.config.control.k_omega == 1.0 for x in v)
    assert v[3].config.robot.wheel_torque == 2.0 and v[3].config.robot.cone == "elliptic"
    # The cone is static in MJX: two programs, each holding one cone.
    groups = F.group_variants(v)
    assert sorted(groups) == [[0, 2], [1, 3]]
    assert F.make_variants(E.EnvConfig(), [], [])[0].name == "defaults"


@pytest.mark.parametrize(
    "grid, message",
    [
        (["robot.wheel_torque"], "expected SECTION.NAME=V1,V2"),
        (["robot.nothing=1,2"], "no parameter 'nothing'"),
        (["robot.cone=square"], "robot.cone must be one of"),
    ],
)
def test_bad_grid_is_refused(grid, message):
    with pytest.raises(ValueError, match=message):
        F.make_variants(E.EnvConfig(), [], grid)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--grid", "robot.wheel_torque"], "expected SECTION.NAME=V1,V2"),
        (["--yaws", "0,100"], "every yaw must lie in [0, 90]"),
        (["--trial-time", "0"], "--trial-time must be in [1, 120]"),
        (["--random-runs", "-1"], "--random-runs must be in [0, 64]"),
        (["--set", "robot.impratio=0.5"], "robot.impratio must be at least 1"),
    ],
)
def test_cli_refuses_bad_input_with_one_line(capsys, args, message):
    with pytest.raises(SystemExit) as e:
        F.main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def _probe(**fields):
    n = len(next(iter(fields.values())))
    base = dict(
        success_time=np.full(n, np.inf),
        front_on_step=np.zeros(n, bool),
        exit_time=np.full(n, np.inf),
        max_y_between=np.zeros(n),
        y_at_step=np.full(n, np.nan),
        lift_time=np.full(n, np.inf),
        hold_reward=np.zeros(n),
    )
    base.update({k: np.asarray(v) for k, v in fields.items()})
    return F.Probe(**base)


def test_summary_criteria_by_hand():
    plan = F.Plan(yaws=(0.0, 10.0), mirrors=(False,), random_runs=1, trial_time=30.0)
    cases = F.make_cases(plan)
    # Per yaw: advance, rule, random; then 7 stall cases, one per action.
    assert cases.policy.tolist() == [0, 1, 2, 0, 1, 2] + [F.HOLD] * 7
    assert cases.hold_action[6:].tolist() == list(range(7))
    inf = np.inf
    probe = _probe(
        # the rule crosses at 0° (in 20 s) and at 10° only after the trial time (fails)
        success_time=[inf, 20.0, 25.0, inf, 31.0, inf] + [inf] * 7,
        # the random robot at 0° left the corridor before it got up: not a crossing
        exit_time=[inf, inf, 10.0, inf, inf, inf] + [inf] * 7,
        front_on_step=[False, True, True, False, True, False] + [False] * 7,
        max_y_between=[0.2, 0.1, 0.3, 0.25, 0.1, 0.1] + [0.0] * 7,
        y_at_step=[0.05, 0.0, 0.0, 0.08, 0.0, 0.0] + [np.nan] * 7,
        # relieving FR+RL lifts a front wheel after 2 decisions, freeing RR after 5
        lift_time=[inf] * 6 + [inf, 0.6, inf, inf, 1.5, inf, inf],
        # and relieving FR+RL pays 0.012 m²/s² in one of its first two decisions
        hold_reward=[0.0] * 6 + [0.0, 0.012, 0.004, 0.0, 0.001, 0.0, 0.0],
    )
    row = F.summarise("x", probe, cases, 0.3, 30.0, 12, 0.01)
    assert row["rule_crossed"] == 1 and row["rule_cases"] == 2
    assert row["rule_failed"] == [(10.0, False)]
    assert row["random_crossed"] == 0.0 and row["random_front_on_step"] == 0.5
    assert row["hold_decisions_to_lift"]["relieve FR+RL"] == 2
    assert row["hold_decisions_to_lift"]["free RR"] == 5
    assert row["best_hold_decisions"] == 2 and row["best_hold_reward"] == pytest.approx(0.012)
    assert not F.summarise("x", probe, cases, 0.3, 30.0, 12, 0.02)["C3"]  # t above the reward
    assert row["advance_max_y_between"] == pytest.approx(0.25)
    assert row["advance_y_at_step"] == pytest.approx(0.08)
    assert (row["C1"], row["C2"], row["C3"], row["C4"]) == (True, False, True, True)
    assert "| x | yes | no | yes | yes | 1/2 |" in F.table([row])


@pytest.fixture(scope="module")
def swept():
    """The defaults and V_d slowed by 70% (factor 0.3), one program, two variants."""
    variants = F.make_variants(E.EnvConfig(), [], ["control.crossing_speed_factor=0.7,0.3"])
    return variants, F.feasibility(variants, PLAN, log=lambda s: None)


def _c_mujoco_decisions_to_lift(config: E.EnvConfig, action: int, decisions: int):
    """The stall of the sweep, in C MuJoCo: decisions of ``action`` until a front wheel rose."""
    from wheelleg_mjx.model import load_scene
    from wheelleg_mjx.serial import SerialRobot

    bot = SerialRobot(load_scene("step", config.robot, distance=F.STALL_DISTANCE), config)
    for _ in range(F.STALL_APPROACH):
        bot.decide(ctl.ADVANCE)
    z0 = bot.d.xpos[np.array(bot.ix.wheel_body)][:2, 2].copy()
    for k in range(decisions):
        bot.decide(action)
        if np.any(bot.d.xpos[np.array(bot.ix.wheel_body)][:2, 2] > z0 + F.LIFT):
            return k + 1
    return None


def test_sweep_runs_every_variant_in_mjx(swept):
    variants, rows = swept
    assert [r["variant"] for r in rows] == [v.name for v in variants]
    for r in rows:
        assert r["rule_cases"] == 1 and set(r) >= {"C1", "C2", "C3", "C4"}
        # 2.4 s from the start: nobody has reached the block, let alone the step
        assert r["rule_crossed"] == 0 and r["advance_crossed"] == 0 and r["C1"]
        assert r["hold_decisions_to_lift"]["advance"] is None  # action 1 stays stalled


def test_stall_in_mjx_matches_c_mujoco(swept):
    """The sweep's stall (block moved away, step at 0.3 m) against the same run in C MuJoCo.

    With the defaults, relieving the FR+RL diagonal lifts a front wheel by ``LIFT`` within a
    few decisions in both engines (within one decision of each other); with V_d slowed by
    70% it does not within ``PLAN.hold_decisions``.
    """
    variants, rows = swept
    action = ctl.RELIEVE_FR_RL
    name = ctl.ACTION_NAMES[action]
    want = _c_mujoco_decisions_to_lift(variants[0].config, action, PLAN.hold_decisions)
    got = rows[0]["hold_decisions_to_lift"][name]
    assert want is not None and got is not None and abs(got - want) <= 1, (got, want)
    assert rows[0]["best_hold_reward"] > rows[1]["best_hold_reward"]
    assert rows[1]["hold_decisions_to_lift"][name] is None
