"""Tests of the symmetric state, the NRBF Q-function and its Q-learning update (eqs. 3-9)."""

from __future__ import annotations

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wheelleg_mjx import env as E
from wheelleg_mjx import nrbf, symmetry
from wheelleg_mjx.params import LearnerParams

P = LearnerParams()


@pytest.fixture(scope="module")
def grid() -> nrbf.Grid:
    return nrbf.make_grid(P.force_scale)


# --- grid -------------------------------------------------------------------------------------


def test_grid_layout(grid: nrbf.Grid) -> None:
    c = np.asarray(grid.centres)
    w = np.asarray(grid.widths)
    assert c.shape == (375, 4) and w.shape == (375,)
    assert c.dtype == np.float32 and w.dtype == np.float32
    for d in range(3):
        vals = np.unique(c[:, d])
        assert len(vals) == 5
        np.testing.assert_allclose(vals, -vals[::-1])  # symmetric around zero
        np.testing.assert_allclose(np.diff(vals), P.force_scale / 2)  # evenly spaced
        np.testing.assert_allclose(vals, P.force_scale * np.array([-1, -0.5, 0, 0.5, 1]))
    pivot = np.unique(c[:, 3])
    np.testing.assert_allclose(pivot, P.force_scale * np.array([0, 0.5, 1]))
    spacing = P.force_scale / 2
    np.testing.assert_allclose(w, spacing / 2)  # σ = half the distance between two units
    # itertools.product order over (d1, d2, d3, d4): the pivot index varies fastest.
    g = P.force_scale * np.array([-1, -0.5, 0, 0.5, 1])
    p = P.force_scale * np.array([0, 0.5, 1])
    np.testing.assert_allclose(c, np.array(list(itertools.product(g, g, g, p))))
    assert len({tuple(row) for row in c}) == 375


def test_grid_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError):
        nrbf.make_grid(0.0)
    with pytest.raises(ValueError):
        nrbf.make_grid(40.0, n_force=1)


# --- eq. (8) ----------------------------------------------------------------------------------


def test_q_two_units_by_hand() -> None:
    # Unit 1 at the origin with σ = 1, unit 2 at (1, 0, 0, 0) with σ = 2; state s = (1, 0, 0, 0).
    # Exponents: −‖s − c1‖²/σ1² = −1/1 = −1, −‖s − c2‖²/σ2² = 0.
    # φ1 = e⁻¹ / (e⁻¹ + 1) = 1 / (1 + e) = 0.2689414, φ2 = e / (1 + e) = 0.7310586.
    centres = jnp.array([[0.0, 0, 0, 0], [1.0, 0, 0, 0]])
    widths = jnp.array([1.0, 2.0])
    weights = jnp.array([[1.0, 0, 0, 0, 0, 0, -2.0], [3.0, 0, 0, 0, 0, 5.0, 0]])
    s = jnp.array([1.0, 0, 0, 0])
    phi1, phi2 = 1 / (1 + math.e), math.e / (1 + math.e)
    assert phi1 == pytest.approx(0.2689414, abs=1e-7)
    g = nrbf.Grid(centres, widths)
    np.testing.assert_allclose(nrbf.features(s, g), [phi1, phi2], rtol=1e-6)
    # Q(s, 0) = 1·φ1 + 3·φ2 = 2.4621172, Q(s, 5) = 5·φ2, Q(s, 6) = −2·φ1.
    expected = [1 * phi1 + 3 * phi2, 0, 0, 0, 0, 5 * phi2, -2 * phi1]
    assert expected[0] == pytest.approx(2.4621172, abs=1e-6)
    np.testing.assert_allclose(nrbf.q_values(weights, s, g), expected, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(
        symmetry.q_values(*(np.asarray(x, np.float64) for x in (weights, s, centres, widths))),
        expected,
        rtol=1e-12,
        atol=1e-12,
    )
    assert int(nrbf.greedy_action(weights, s, g)) == 5  # 5·0.731 > 2.462


def test_q_full_grid_against_double_loop(grid: nrbf.Grid) -> None:
    rng = np.random.default_rng(0)
    weights = rng.normal(size=(375, 7)).astype(np.float32)
    c = np.asarray(grid.centres, dtype=np.float64)
    sig = np.asarray(grid.widths, dtype=np.float64)
    for s in ([3.0, -17.0, 25.0, 11.0], [-55.0, 0.0, 8.0, 39.0], [0.0, 0.0, 0.0, 0.0]):
        num = [0.0] * 375
        for i in range(375):
            d2 = sum((s[k] - c[i][k]) ** 2 for k in range(4))
            num[i] = math.exp(-d2 / sig[i] ** 2)
        den = sum(num)
        expected = [sum(float(weights[i][a]) * num[i] / den for i in range(375)) for a in range(7)]
        got = nrbf.q_values(jnp.asarray(weights), jnp.asarray(s, jnp.float32), grid)
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
        assert int(nrbf.greedy_action(jnp.asarray(weights), jnp.asarray(s), grid)) == int(
            np.argmax(expected)
        )


def test_features_far_away_are_finite_and_normalised(grid: nrbf.Grid) -> None:
    s = jnp.array([[1e6, 0.0, 0.0, 20.0], [-1e6, 1e6, -1e6, 1e6]], jnp.float32)
    phi = np.asarray(nrbf.features(s, grid))
    assert phi.shape == (2, 375)
    assert np.all(np.isfinite(phi))
    np.testing.assert_allclose(phi.sum(axis=-1), 1.0, rtol=1e-6)
    # The nearest units (largest d1) take all the weight.
    c = np.asarray(grid.centres)
    assert phi[0, c[:, 0] == P.force_scale].sum() == pytest.approx(1.0, abs=1e-6)
    # The NumPy path (float64) is stable as well.
    phi_np = symmetry.nrbf_features(np.asarray(s, np.float64), c, np.asarray(grid.widths))
    assert np.all(np.isfinite(phi_np))
    np.testing.assert_allclose(phi_np.sum(axis=-1), 1.0)


def test_features_batch_shapes(grid: nrbf.Grid) -> None:
    s = jnp.zeros((3, 2, 4))
    assert nrbf.features(s, grid).shape == (3, 2, 375)
    assert nrbf.q_values(nrbf.init_weights(), s, grid).shape == (3, 2, 7)
    assert nrbf.greedy_action(nrbf.init_weights(), s, grid).shape == (3, 2)


def test_greedy_first_maximum_on_ties(grid: nrbf.Grid) -> None:
    w = nrbf.init_weights().at[:, 2].set(1.0).at[:, 5].set(1.0)
    assert int(nrbf.greedy_action(w, jnp.zeros(4), grid)) == 2
    assert int(nrbf.greedy_action(nrbf.init_weights(), jnp.zeros(4), grid)) == 0


# --- eq. (7) and the mirror ---------------------------------------------------------------------


def test_symmetric_state_by_hand() -> None:
    fx = np.array([10.0, 3.0, -5.0, 7.0])  # f_x1, f_x2, f_x3, f_x4
    # β ≥ 0: (f3 − f4, f1 − f3, f2 − f4, νβ) = (−12, 15, −4, 80·0.2)
    np.testing.assert_allclose(symmetry.symmetric_state(fx, 0.2, 80.0), [-12, 15, -4, 16])
    # β < 0: (f4 − f3, f2 − f4, f1 − f3, −νβ) = (12, −4, 15, 16)
    np.testing.assert_allclose(symmetry.symmetric_state(fx, -0.2, 80.0), [12, -4, 15, 16])
    np.testing.assert_allclose(symmetry.symmetric_state(fx, 0.0, 80.0), [-12, 15, -4, 0])


def test_symmetric_state_traces_under_jit_and_vmap() -> None:
    rng = np.random.default_rng(1)
    fx = rng.normal(scale=30, size=(64, 4)).astype(np.float32)
    beta = rng.uniform(-0.5, 0.5, size=64).astype(np.float32)
    f = jax.jit(jax.vmap(lambda f, b: symmetry.symmetric_state(f, b, P.nu, xp=jnp)))
    np.testing.assert_allclose(f(fx, beta), symmetry.symmetric_state(fx, beta, P.nu), rtol=1e-6)
    a = rng.integers(0, 7, size=64)
    g = jax.jit(lambda a, b: symmetry.physical_action(a, b, xp=jnp))
    np.testing.assert_array_equal(g(a, beta), symmetry.physical_action(a, beta))


def test_action_mirror_is_an_involution() -> None:
    m = symmetry.ACTION_MIRROR
    assert sorted(m) == list(range(7))
    assert all(m[m[a]] == a for a in range(7))
    assert m[0] == 0 and {(1, 2), (3, 4), (5, 6)} == {(a, m[a]) for a in (1, 3, 5)}
    lm = symmetry.LEG_MIRROR
    assert all(lm[lm[k]] == k for k in range(4)) and lm[0] == 1 and lm[2] == 3
    assert [int(symmetry.physical_action(a, 0.1)) for a in range(7)] == list(range(7))
    assert [int(symmetry.physical_action(a, -0.1)) for a in range(7)] == list(m)


def test_mirrored_situation_gives_mirrored_action(grid: nrbf.Grid) -> None:
    rng = np.random.default_rng(2)
    weights = jnp.asarray(rng.normal(size=(375, 7)), jnp.float32)
    fx = rng.normal(scale=30, size=(100, 4)).astype(np.float32)
    beta = rng.uniform(0.01, 0.5, size=100).astype(np.float32) * rng.choice([-1, 1], 100)
    fx_m = fx[:, list(symmetry.LEG_MIRROR)]  # left and right wheels swapped
    s = symmetry.symmetric_state(jnp.asarray(fx), jnp.asarray(beta), P.nu, xp=jnp)
    s_m = symmetry.symmetric_state(jnp.asarray(fx_m), jnp.asarray(-beta), P.nu, xp=jnp)
    np.testing.assert_array_equal(s, s_m)
    np.testing.assert_array_equal(
        nrbf.q_values(weights, s, grid), nrbf.q_values(weights, s_m, grid)
    )
    a = symmetry.physical_action(nrbf.greedy_action(weights, s, grid), beta, xp=jnp)
    a_m = symmetry.physical_action(nrbf.greedy_action(weights, s_m, grid), -beta, xp=jnp)
    np.testing.assert_array_equal(np.asarray(symmetry.ACTION_MIRROR)[np.asarray(a)], a_m)
    assert np.any(np.asarray(a) != np.asarray(a_m))  # the mirror is not the identity here


# --- eq. (5) ----------------------------------------------------------------------------------


def test_td_error_by_hand() -> None:
    # R = 0.1, γ = 0.7, Q(s, a) = 0.2, max_a' Q(s', a') = 0.3: δ = 0.1 + 0.21 − 0.2 = 0.11.
    q_next = jnp.array([[0.0, 0.3, -1.0, 0.1, 0.2, 0.0, 0.25], [jnp.nan] * 7])
    d = nrbf.td_error(
        jnp.array([0.1, 0.1]), jnp.array([0.2, 0.2]), q_next, 0.7, jnp.array([False, True])
    )
    # Terminal: δ = R − Q(s, a) = −0.1, whatever Q(s', ·) holds.
    np.testing.assert_allclose(d, [0.11, -0.1], rtol=1e-6)
    # A terminal transition worth V(s') = −0.3 (a failure's value): δ = 0.1 − 0.21 − 0.2 = −0.31;
    # the running one ignores it.
    d = nrbf.td_error(
        jnp.array([0.1, 0.1]), jnp.array([0.2, 0.2]), q_next, 0.7, jnp.array([False, True]), -0.3
    )
    np.testing.assert_allclose(d, [0.11, -0.31], rtol=1e-6)


# --- eq. (9) ----------------------------------------------------------------------------------


def _numpy_increment(phi, actions, delta, valid):
    """The documented rule D_ia / max(1, A_ia), written as a plain double loop."""
    n = phi.shape[1]
    out = np.zeros((n, 7))
    for i in range(n):
        for a in range(7):
            load = drive = 0.0
            for b in range(len(actions)):
                if valid[b] and actions[b] == a:
                    load += phi[b, i]
                    drive += phi[b, i] * delta[b]
            out[i, a] = drive / max(1.0, load)
    return out


def test_single_robot_update_is_eq9_by_hand() -> None:
    # φ = (0.25, 0.75), a = 2, δ = 0.4, α = 0.5 (first trial):
    # w_i,2 += α φ_i δ = (0.5·0.25·0.4, 0.5·0.75·0.4) = (0.05, 0.15); other actions unchanged.
    inc = nrbf.batched_increment(
        jnp.array([[0.25, 0.75]]), jnp.array([2]), jnp.array([0.4]), jnp.array([True])
    )
    expected_inc = np.zeros((2, 7))
    expected_inc[:, 2] = [0.1, 0.3]
    np.testing.assert_allclose(inc, expected_inc, rtol=1e-6)
    opt = nrbf.make_optimizer(P)
    w0 = jnp.full((2, 7), 1.0)
    w1, _ = nrbf.apply_td_update(opt, opt.init(w0), w0, inc, jnp.int32(0), P)
    expected = np.ones((2, 7))
    expected[:, 2] += [0.05, 0.15]
    np.testing.assert_allclose(w1, expected, rtol=1e-6)


def test_single_robot_update_on_full_grid(grid: nrbf.Grid) -> None:
    rng = np.random.default_rng(3)
    w0 = jnp.asarray(rng.normal(size=(375, 7)), jnp.float32)
    s, s_next = jnp.array([5.0, -12.0, 30.0, 8.0]), jnp.array([0.0, -3.0, 22.0, 9.0])
    a, reward = 4, 0.05
    q_sa = float(nrbf.q_values(w0, s, grid)[a])
    q_next = nrbf.q_values(w0, s_next, grid)
    delta = reward + P.gamma * float(jnp.max(q_next)) - q_sa
    phi = nrbf.features(s, grid)
    d = nrbf.td_error(
        jnp.array([reward]), jnp.array([q_sa]), q_next[None], P.gamma, jnp.array([False])
    )
    np.testing.assert_allclose(d, [delta], rtol=1e-5)
    inc = nrbf.batched_increment(phi[None], jnp.array([a]), d, jnp.array([True]))
    opt = nrbf.make_optimizer(P)
    w1, _ = nrbf.apply_td_update(opt, opt.init(w0), w0, inc, jnp.int32(7), P)
    alpha = 0.5 * 0.997**7
    expected = np.asarray(w0).copy()
    expected[:, a] += alpha * np.asarray(phi) * delta  # eq. (9), only the taken action
    np.testing.assert_allclose(w1, expected, rtol=1e-5, atol=1e-6)


def test_two_robots_on_one_unit_by_hand() -> None:
    # Both fully on the unit (A = 2): the unit moves by the mean δ, (0.2 + 0.4)/2 = 0.3.
    inc = nrbf.batched_increment(
        jnp.array([[1.0], [1.0]]), jnp.array([0, 0]), jnp.array([0.2, 0.4]), jnp.array([True, True])
    )
    assert float(inc[0, 0]) == pytest.approx(0.3)
    # Total load 0.3 + 0.5 = 0.8 ≤ 1: the sum of the sequential increments, 0.06 + 0.2 = 0.26.
    inc = nrbf.batched_increment(
        jnp.array([[0.3], [0.5]]), jnp.array([0, 0]), jnp.array([0.2, 0.4]), jnp.array([True, True])
    )
    assert float(inc[0, 0]) == pytest.approx(0.26)
    # Different actions never share a weight.
    inc = nrbf.batched_increment(
        jnp.array([[1.0], [1.0]]), jnp.array([0, 3]), jnp.array([0.2, 0.4]), jnp.array([True, True])
    )
    np.testing.assert_allclose(inc, [[0.2, 0, 0, 0.4, 0, 0, 0]], rtol=1e-6)


def test_summed_increment_by_hand() -> None:
    """The "sum" rule: the robots' eq. (9) increments added up, capped at a full step to their
    mean TD target where α·A > 1."""
    phi, actions, ok = jnp.array([[0.3], [0.5]]), jnp.array([0, 0]), jnp.array([True, True])
    delta = jnp.array([0.2, 0.4])
    # α·A = 0.5·0.8 = 0.4 ≤ 1: the sum, 0.3·0.2 + 0.5·0.4 = 0.26 (per unit of α).
    assert float(nrbf.summed_increment(phi, actions, delta, ok, 0.5)[0, 0]) == pytest.approx(0.26)
    # Ten robots fully on the unit, δ = 0.2 … 0.4 (mean 0.3): α·A = 5 > 1, so α·inc = 0.3.
    ten = nrbf.summed_increment(
        jnp.ones((10, 1)), jnp.zeros(10, int), jnp.linspace(0.2, 0.4, 10), jnp.ones(10, bool), 0.5
    )
    assert 0.5 * float(ten[0, 0]) == pytest.approx(0.3)
    # Two robots on the unit at α = 0.5: the sum (0.6), where the mean rule moves by 0.3.
    two = jnp.ones((2, 1)), jnp.zeros(2, int), delta, ok
    assert float(nrbf.summed_increment(*two, 0.5)[0, 0]) == pytest.approx(0.6)
    assert float(nrbf.batched_increment(*two)[0, 0]) == pytest.approx(0.3)
    # Masked robots add nothing, whatever they hold.
    nan = nrbf.summed_increment(
        jnp.array([[0.3], [jnp.nan]]),
        actions,
        jnp.array([0.2, jnp.inf]),
        jnp.array([True, False]),
        0.5,
    )
    assert float(nan[0, 0]) == pytest.approx(0.06)


def test_batched_increment_against_double_loop(grid: nrbf.Grid) -> None:
    rng = np.random.default_rng(4)
    b = 24
    s = rng.normal(scale=[25, 25, 25, 15], size=(b, 4)) + [0, 0, 0, 20]
    s[:8] = s[0]  # several robots in the same state load the same units
    phi = np.asarray(nrbf.features(jnp.asarray(s, jnp.float32), grid))
    actions = rng.integers(0, 7, size=b)
    actions[:8] = 3
    delta = rng.normal(size=b).astype(np.float32)
    valid = rng.random(b) < 0.8
    valid[:8] = True
    got = nrbf.batched_increment(
        jnp.asarray(phi), jnp.asarray(actions), jnp.asarray(delta), jnp.asarray(valid)
    )
    expected = _numpy_increment(phi, actions, delta, valid)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    assert expected[:, 3].max() > 0 or expected[:, 3].min() < 0
    assert np.asarray(phi)[:8].sum(axis=0).max() > 1  # the max(1, A) branch is exercised
    jitted = jax.jit(nrbf.batched_increment)
    np.testing.assert_allclose(jitted(phi, actions, delta, valid), got, rtol=1e-6, atol=1e-7)


def test_masked_nan_entries_do_not_contribute() -> None:
    phi = jnp.array([[0.4, 0.6], [jnp.nan, jnp.inf]])
    actions = jnp.array([1, 99])
    delta = jnp.array([0.5, jnp.nan])
    valid = jnp.array([True, False])
    inc = nrbf.batched_increment(phi, actions, delta, valid)
    expected = np.zeros((2, 7))
    expected[:, 1] = [0.2, 0.3]
    np.testing.assert_allclose(inc, expected, rtol=1e-6)
    opt = nrbf.make_optimizer(P)
    w0 = jnp.full((2, 7), 0.5)
    none_valid = nrbf.batched_increment(phi[1:], actions[1:], delta[1:], valid[1:])
    w1, _ = nrbf.apply_td_update(opt, opt.init(w0), w0, none_valid, jnp.int32(3), P)
    assert np.all(np.isfinite(w1))
    np.testing.assert_array_equal(w1, w0)


def _numpy_sequential(w, phi, phi_next, actions, rewards, terminal, valid, alpha):
    """Eqs. (5) and (9) for one transition after another, written out in NumPy (float64)."""
    w = np.array(w, np.float64)
    for b in range(len(actions)):
        if not valid[b]:
            continue
        a = actions[b]
        future = 0.0 if terminal[b] else np.max(phi_next[b] @ w)
        delta = rewards[b] + P.gamma * future - phi[b] @ w[:, a]
        w[:, a] += alpha * phi[b] * delta
    return w


def _numpy_deltas(w, phi, phi_next, actions, rewards, terminal):
    w = np.asarray(w, np.float64)
    future = np.where(terminal, 0.0, np.max(phi_next @ w, axis=1))
    return rewards + P.gamma * future - np.einsum("bn,nb->b", phi, w[:, actions])


def _sequential_case(b: int, seed: int):
    rng = np.random.default_rng(seed)
    s = rng.normal(scale=[25, 25, 25, 15], size=(b, 4)) + [0, 0, 0, 20]
    s_next = s + rng.normal(scale=5.0, size=(b, 4))
    s[: b // 2] = s[0]  # robots in one state: each update sees the ones before it
    s_next[: b // 2] = s[0]
    actions = rng.integers(0, 7, size=b)
    actions[: b // 2] = 5
    rewards = rng.normal(scale=0.05, size=b)
    terminal = rng.random(b) < 0.2
    valid = rng.random(b) < 0.8
    valid[: b // 2] = True
    w0 = rng.normal(scale=0.1, size=(375, 7))
    return tuple(np.asarray(x, np.float32) for x in (s, s_next, w0)) + (
        actions,
        rewards.astype(np.float32),
        terminal,
        valid,
    )


def test_sequential_update_against_numpy_loop(grid: nrbf.Grid) -> None:
    s, s_next, w0, actions, rewards, terminal, valid = _sequential_case(12, seed=5)
    s[~valid] = np.nan  # a blown-up robot's entries are masked out, whatever they hold
    rewards[~valid] = np.inf
    sp = dataclasses.replace(P, batch_update="sequential")
    opt = nrbf.make_optimizer(sp)
    got = jax.jit(
        lambda w, st: (
            nrbf.sequential_q_learning(
                sp,
                grid,
                opt,
                nrbf.LearnerState(w, st, jnp.int32(4)),
                nrbf.Transition(
                    s=jnp.asarray(s),
                    q=None,
                    a_sym=jnp.asarray(actions),
                    reward=jnp.asarray(rewards),
                    fx_next=None,
                    beta_next=None,
                    terminal=jnp.asarray(terminal),
                    valid=jnp.asarray(valid),
                    end_value=jnp.float32(0.0),
                ),
                jnp.asarray(s_next),
            ).weights
        )
    )(jnp.asarray(w0), opt.init(jnp.asarray(w0)))
    phi = np.asarray(nrbf.features(jnp.asarray(np.nan_to_num(s)), grid), np.float64)
    phi_next = np.asarray(nrbf.features(jnp.asarray(s_next), grid), np.float64)
    expected = _numpy_sequential(
        w0, phi, phi_next, actions, rewards, terminal, valid, alpha=0.5 * 0.997**4
    )
    assert np.all(np.isfinite(np.asarray(got)))
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6)
    # Not the mean rule: robots in one state make several updates, not one averaged one.
    mean = _numpy_increment(
        phi, actions, _numpy_deltas(w0, phi, phi_next, actions, rewards, terminal), valid
    )
    assert np.abs(expected - (w0 + 0.5 * 0.997**4 * mean)).max() > 1e-3


@pytest.mark.parametrize("rule", ["mean", "sum", "sequential"])
def test_one_robot_updates_alike_under_every_rule(grid: nrbf.Grid, rule: str) -> None:
    s, s_next, w0, actions, rewards, terminal, _ = _sequential_case(2, seed=6)
    rp = dataclasses.replace(P, batch_update=rule)
    opt = nrbf.make_optimizer(rp)
    w0 = jnp.asarray(w0)
    q = nrbf.q_values(w0, jnp.asarray(s[:1]), grid)
    # q_learning_step takes forces; s_next = eq. (7) of (fx, β) with β ≥ 0 and fx chosen so.
    fx_next = np.array([[s_next[0, 1] + s_next[0, 0], s_next[0, 2], s_next[0, 0], 0.0]])
    beta_next = np.array([abs(s_next[0, 3]) / P.nu])
    got = nrbf.q_learning_step(
        rp,
        grid,
        opt,
        nrbf.LearnerState(w0, opt.init(w0), jnp.int32(0)),
        nrbf.Transition(
            s=jnp.asarray(s[:1]),
            q=q,
            a_sym=jnp.asarray(actions[:1]),
            reward=jnp.asarray(rewards[:1]),
            fx_next=jnp.asarray(fx_next, jnp.float32),
            beta_next=jnp.asarray(beta_next, jnp.float32),
            terminal=jnp.asarray(terminal[:1]),
            valid=jnp.array([True]),
            end_value=jnp.float32(0.0),
        ),
    ).weights
    s_n = symmetry.symmetric_state(fx_next[0], float(beta_next[0]), P.nu)
    phi = np.asarray(nrbf.features(jnp.asarray(s[:1]), grid), np.float64)
    phi_next = np.asarray(nrbf.features(jnp.asarray(s_n[None], jnp.float32), grid), np.float64)
    expected = _numpy_sequential(
        w0, phi, phi_next, actions[:1], rewards[:1], terminal[:1], [True], alpha=0.5
    )
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("rule", ["mean", "sum", "sequential"])
def test_a_blown_up_robot_leaves_the_update_of_the_others_unchanged(grid, rule: str) -> None:
    """Robot 0's transition is NaN everywhere (its physics blew up) and invalid: the update
    equals robot 1's alone, under every rule (the MJX chunk builds this Transition)."""
    s, s_next, w0, actions, rewards, terminal, _ = _sequential_case(2, seed=7)
    rp = dataclasses.replace(P, batch_update=rule)
    opt = nrbf.make_optimizer(rp)
    w0 = jnp.asarray(w0)
    fx_next = np.stack([np.full(4, np.nan), [s_next[1, 1] + s_next[1, 0], s_next[1, 2], 0, 0]])
    beta_next = np.array([np.nan, 0.1])
    nan = np.full_like(s[0], np.nan)
    both = nrbf.Transition(
        s=jnp.asarray(np.stack([nan, s[1]])),
        q=jnp.stack([jnp.full(7, jnp.nan), nrbf.q_values(w0, jnp.asarray(s[1]), grid)]),
        a_sym=jnp.asarray(actions),
        reward=jnp.asarray([np.nan, rewards[1]], jnp.float32),
        fx_next=jnp.asarray(fx_next, jnp.float32),
        beta_next=jnp.asarray(beta_next, jnp.float32),
        terminal=jnp.asarray(terminal),
        valid=jnp.array([False, True]),
        end_value=jnp.asarray([np.nan, 0.0], jnp.float32),
    )
    alone = jax.tree.map(lambda x: x[1:] if x.ndim else x, both)
    learner = nrbf.LearnerState(w0, opt.init(w0), jnp.int32(3))
    step = jax.jit(lambda t: nrbf.q_learning_step(rp, grid, opt, learner, t).weights)
    got, want = np.asarray(step(both)), np.asarray(step(alone))
    assert np.all(np.isfinite(got)) and np.abs(want - np.asarray(w0)).max() > 0
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("k", [0, 1, 10, 500])
def test_alpha_follows_completed_trials(k: int) -> None:
    opt = nrbf.make_optimizer(P)
    w0 = nrbf.init_weights()
    step = jax.jit(lambda w, st, n: nrbf.apply_td_update(opt, st, w, jnp.ones_like(w), n, P))
    st = opt.init(w0)
    w1, st = step(w0, st, jnp.int32(k))
    np.testing.assert_allclose(w1 - w0, 0.5 * 0.997**k, rtol=5e-5)
    # A second update within the same trial uses the same α: optimizer steps do not decay it.
    w2, st = step(w1, st, jnp.int32(k))
    np.testing.assert_allclose(w2 - w1, 0.5 * 0.997**k, rtol=5e-5)
    assert float(nrbf.alpha_schedule(P)(k)) == pytest.approx(0.5 * 0.997**k, rel=5e-5)


@pytest.mark.parametrize("k", [0, 1, 10, 500])
def test_temperature_schedule_follows_completed_trials(k: int) -> None:
    # The paper's constant t, and the schedule option t · decay^k, by hand; 0 stays greedy.
    assert float(nrbf.trial_temperature(P, 0.01, k)) == pytest.approx(0.01, rel=1e-6)
    sched = dataclasses.replace(P, temperature_decay=0.99)
    assert float(nrbf.trial_temperature(sched, 0.01, k)) == pytest.approx(0.01 * 0.99**k, rel=1e-4)
    assert float(nrbf.trial_temperature(sched, 0.0, k)) == 0.0
    traced = jax.jit(lambda n: nrbf.trial_temperature(sched, 0.01, n))(jnp.int32(k))
    assert float(traced) == pytest.approx(0.01 * 0.99**k, rel=1e-4)


def test_apply_td_update_in_scan() -> None:
    opt = nrbf.make_optimizer(P)
    w0 = nrbf.init_weights(4)

    def body(carry, k):
        w, st = carry
        return nrbf.apply_td_update(opt, st, w, jnp.ones_like(w), k, P), None

    (w, _), _ = jax.lax.scan(body, (w0, opt.init(w0)), jnp.arange(3, dtype=jnp.int32))
    np.testing.assert_allclose(w, 0.5 * (1 + 0.997 + 0.997**2), rtol=1e-5)


# --- eq. (6) ----------------------------------------------------------------------------------


def test_boltzmann_frequencies_match_eq6() -> None:
    q = jnp.array([0.0, 0.01, 0.02, -0.01, 0.005, 0.0, 0.015])
    t = 0.01
    e = [math.exp(float(v) / t) for v in q]
    probs = [v / sum(e) for v in e]
    np.testing.assert_allclose(nrbf.boltzmann_probs(q, t), probs, rtol=1e-5)
    n = 20000
    samples = nrbf.boltzmann_action(jax.random.key(0), jnp.tile(q, (n, 1)), t)
    assert samples.shape == (n,)
    freq = np.bincount(np.asarray(samples), minlength=7) / n
    np.testing.assert_allclose(freq, probs, atol=0.02)


def test_boltzmann_small_temperature_is_greedy() -> None:
    q = jnp.array([0.1, 0.3, 0.2, 0.0, -0.5, 0.29, 0.1])
    samples = nrbf.boltzmann_action(jax.random.key(1), jnp.tile(q, (1000, 1)), 1e-5)
    assert np.all(np.asarray(samples) == 1)
    np.testing.assert_allclose(nrbf.boltzmann_probs(q, 1e-5), np.eye(7)[1], atol=1e-6)


# --- persistent exploration (an option beyond the paper) ---------------------------------------


def _persisted(p: LearnerParams, draws, betas, temperature: float, learning=None):
    """Run nrbf.persist over a sequence of one robot's draws; the physical actions executed."""
    prev, hold, out = jnp.asarray([-1]), jnp.asarray([0]), []
    learning = [True] * len(draws) if learning is None else learning
    for a, b, ok in zip(draws, betas, learning, strict=True):
        a_sym = jnp.asarray([a])
        a_phys = symmetry.physical_action(a_sym, jnp.asarray([b]), xp=jnp)
        a_sym, a_phys, hold = nrbf.persist(
            p, a_sym, a_phys, jnp.asarray([b]), prev, hold, jnp.asarray([ok]), temperature
        )
        # the symmetric id always names the executed action in the frame β sets
        assert int(symmetry.physical_action(a_sym, jnp.asarray([b]), xp=jnp)[0]) == int(a_phys[0])
        prev = a_phys
        out.append(int(a_phys[0]))
    return out


def test_persist_holds_each_draw_for_explore_hold_decisions():
    draws = [3, 5, 6, 1, 2, 0, 4, 4]
    betas = [0.1, 0.1, -0.1, -0.1, 0.2, 0.2, 0.2, 0.2]  # β changes sign while a draw is held
    held = _persisted(LearnerParams(explore_hold=3), draws, betas, 0.01)
    # draws 0, 3 and 6 are kept, the others ignored; draw 3 (id 1 at β < 0) is physical id 2,
    # and stays 2 after β turns positive
    assert held == [3, 3, 3, 2, 2, 2, 4, 4]
    # the paper (explore_hold = 1) and greedy evaluation (t = 0) keep every draw
    phys = [int(symmetry.physical_action(a, b)) for a, b in zip(draws, betas, strict=True)]
    assert _persisted(LearnerParams(), draws, betas, 0.01) == phys
    assert _persisted(LearnerParams(explore_hold=3), draws, betas, 0.0) == phys


def test_persist_starts_holding_at_the_first_learning_decision():
    draws, betas = [0, 0, 5, 2, 2, 2], [0.0] * 6
    learning = [False, False, True, True, True, True]
    assert _persisted(LearnerParams(explore_hold=2), draws, betas, 0.01, learning) == [
        0,
        0,
        5,
        5,
        2,
        2,
    ]


# --- Q(λ), an option beyond the paper ---------------------------------------------------------


def _traced_trial(
    grid: nrbf.Grid,
    lam: float,
    traces: bool,
    valid: np.ndarray,
    seed: int = 11,
    cut: str = "watkins",
):
    """One robot's trial of len(valid) decisions through q_learning_step, traces cut as
    ``cut`` says; with a terminal last transition. Returns (weights, the numpy Q(λ) loop's
    weights, the initial weights)."""
    rng = np.random.default_rng(seed)
    k = len(valid)
    fx = rng.uniform(-30, 30, (k + 1, 4)).astype(np.float32)
    beta = rng.uniform(0, 0.4, k + 1).astype(np.float32)
    actions = rng.integers(0, 7, k).astype(np.int32)
    rewards = rng.uniform(0, 0.1, k).astype(np.float32)
    terminal = np.arange(k) == k - 1
    lp = dataclasses.replace(P, trace_lambda=lam, trace_cut=cut)
    opt = nrbf.make_optimizer(lp)
    w = jnp.asarray(rng.normal(0, 0.1, (375, 7)), jnp.float32)
    w0 = np.asarray(w, np.float64)
    st = nrbf.LearnerState(w, opt.init(w), jnp.int32(3), jnp.zeros((1, 375, 7)) if traces else None)
    step = jax.jit(lambda st, t: nrbf.q_learning_step(lp, grid, opt, st, t))
    s = np.asarray(symmetry.symmetric_state(fx, beta, P.nu), np.float32)
    for i in range(k):
        q = nrbf.q_values(st.weights, jnp.asarray(s[i : i + 1]), grid)
        t = nrbf.Transition(
            s=jnp.asarray(s[i : i + 1]),
            q=q,
            a_sym=jnp.asarray(actions[i : i + 1]),
            reward=jnp.asarray(rewards[i : i + 1]),
            fx_next=jnp.asarray(fx[i + 1 : i + 2]),
            beta_next=jnp.asarray(beta[i + 1 : i + 2]),
            terminal=jnp.asarray(terminal[i : i + 1]),
            valid=jnp.asarray(valid[i : i + 1]),
            end_value=jnp.float32(-0.3),
        )
        st = step(st, t)
    # Q(λ) with accumulating traces, written out (Sutton & Barto, 2nd ed., 12.10): naive, or
    # Watkins's, whose traces start afresh at an action that is not the greedy one.
    phi = np.asarray(nrbf.features(jnp.asarray(s), grid), np.float64)
    alpha, e, wn = 0.5 * 0.997**3, np.zeros((375, 7)), w0.copy()
    for i in range(k):
        e *= P.gamma * lam
        if not valid[i]:
            continue
        if cut == "watkins" and actions[i] != np.argmax(phi[i] @ wn):
            e[:] = 0.0
        v_next = -0.3 if terminal[i] else (phi[i + 1] @ wn).max()
        delta = rewards[i] + P.gamma * v_next - phi[i] @ wn[:, actions[i]]
        e[:, actions[i]] += phi[i]
        wn = wn + alpha * delta * e
    return np.asarray(st.weights, np.float64), wn, w0


@pytest.mark.parametrize("cut", ["watkins", "naive"])
def test_eligibility_traces_against_numpy_q_lambda(grid: nrbf.Grid, cut: str) -> None:
    valid = np.array([False, True, True, True, True, True, True, True])
    got, expected, w0 = _traced_trial(grid, 0.8, True, valid, cut=cut)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6)
    # The traces reach back: one-step Q-learning on the same trial ends elsewhere.
    one_step, _, _ = _traced_trial(grid, 0.0, False, valid, cut=cut)
    assert np.abs(got - one_step).max() > 1e-3 and np.abs(got - w0).max() > 1e-3


def test_watkins_and_naive_traces_part_on_a_trial_with_exploratory_actions(grid) -> None:
    valid = np.ones(8, bool)
    watkins, _, _ = _traced_trial(grid, 0.8, True, valid, cut="watkins")
    naive, _, _ = _traced_trial(grid, 0.8, True, valid, cut="naive")
    assert np.abs(watkins - naive).max() > 1e-3


def test_zero_lambda_traces_are_eq9(grid: nrbf.Grid) -> None:
    valid = np.ones(6, bool)
    traced, expected, _ = _traced_trial(grid, 0.0, True, valid, seed=12)
    plain, _, _ = _traced_trial(grid, 0.0, False, valid, seed=12)
    np.testing.assert_allclose(traced, plain, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(traced, expected, rtol=1e-4, atol=1e-6)


def test_invalid_transitions_add_no_trace() -> None:
    lp = dataclasses.replace(P, trace_lambda=0.5)
    e = jnp.ones((2, 3, 7))
    phi = jnp.array([[jnp.nan, 1.0, 0.0], [0.2, 0.8, 0.0]])
    out = np.asarray(
        nrbf.accumulate_traces(lp, e, phi, jnp.array([2, 4]), jnp.array([False, True]))
    )
    np.testing.assert_allclose(out[0], 0.35)  # γλ = 0.35, nothing added
    np.testing.assert_allclose(out[1][:, 4], [0.55, 1.15, 0.35])
    np.testing.assert_allclose(np.delete(out[1], 4, axis=1), 0.35)


def test_watkins_traces_are_cut_at_an_exploratory_action() -> None:
    """trace_cut "watkins": a robot whose action is not eq. (3)'s starts its traces afresh;
    a greedy one decays them by γλ as naive Q(λ) does; an invalid transition cuts nothing."""
    lp = dataclasses.replace(P, trace_lambda=0.5, trace_cut="watkins")
    e = jnp.ones((3, 375, 7))
    phi = jnp.full((3, 375), 0.1)
    greedy = jnp.array([True, False, False])
    valid = jnp.array([True, True, False])
    out = np.asarray(nrbf.accumulate_traces(lp, e, phi, jnp.array([2, 4, 1]), valid, greedy))
    naive = np.asarray(
        nrbf.accumulate_traces(
            dataclasses.replace(lp, trace_cut="naive"), e, phi, jnp.array([2, 4, 1]), valid, greedy
        )
    )
    np.testing.assert_allclose(out[0], naive[0])  # greedy: decayed, not cut
    np.testing.assert_allclose(np.delete(out[1], 4, axis=1), 0.0)  # exploratory: cut
    np.testing.assert_allclose(out[1][:, 4], 0.1)  # ... then this transition's own trace
    np.testing.assert_allclose(out[2], 0.35)  # invalid: decayed only
    with pytest.raises(ValueError, match="learner.trace_cut"):
        E.EnvConfig(learner=dataclasses.replace(P, trace_cut="cut"))


@pytest.mark.parametrize("rule", ["mean", "sequential"])
def test_traces_of_several_robots(grid: nrbf.Grid, rule: str) -> None:
    """B = 3 robots with traces of their own: the sequential rule is each robot's Q(λ) step
    against the weights the one before left; the mean rule moves each unit by the
    eligibility-weighted mean of the traced TD errors, capped as eq. (9)'s mean rule is."""
    rng = np.random.default_rng(21)
    b = 3
    fx = rng.uniform(-30, 30, (2, b, 4)).astype(np.float32)
    beta = rng.uniform(0, 0.4, (2, b)).astype(np.float32)
    a = rng.integers(0, 7, b).astype(np.int32)
    r = rng.uniform(0, 0.1, b).astype(np.float32)
    valid = np.array([True, False, True])
    # naive traces: the rules, not the cut (which would zero e0 at the robots' random actions)
    lp = dataclasses.replace(P, trace_lambda=0.9, batch_update=rule, trace_cut="naive")
    opt = nrbf.make_optimizer(lp)
    w0 = rng.normal(0, 0.1, (375, 7))
    e0 = np.abs(rng.normal(0, 0.3, (b, 375, 7)))
    s = np.asarray(symmetry.symmetric_state(fx, beta, P.nu), np.float32)
    w = jnp.asarray(w0, jnp.float32)
    got = nrbf.q_learning_step(
        lp,
        grid,
        opt,
        nrbf.LearnerState(w, opt.init(w), jnp.int32(0), jnp.asarray(e0, jnp.float32)),
        nrbf.Transition(
            s=jnp.asarray(s[0]),
            q=nrbf.q_values(w, jnp.asarray(s[0]), grid),
            a_sym=jnp.asarray(a),
            reward=jnp.asarray(r),
            fx_next=jnp.asarray(fx[1]),
            beta_next=jnp.asarray(beta[1]),
            terminal=jnp.zeros(b, bool),
            valid=jnp.asarray(valid),
            end_value=jnp.float32(0.0),
        ),
    )
    phi = np.asarray(nrbf.features(jnp.asarray(s[0]), grid), np.float64)
    phi_n = np.asarray(nrbf.features(jnp.asarray(s[1]), grid), np.float64)
    e = e0 * P.gamma * 0.9
    for k in range(b):
        if valid[k]:
            e[k][:, a[k]] += phi[k]
    np.testing.assert_allclose(np.asarray(got.traces), e, rtol=1e-5, atol=1e-6)
    wn = w0.copy()
    if rule == "sequential":
        for k in np.flatnonzero(valid):
            delta = r[k] + P.gamma * (phi_n[k] @ wn).max() - phi[k] @ wn[:, a[k]]
            wn = wn + 0.5 * delta * e[k] / np.maximum(1.0, _load(phi[k : k + 1], a[k : k + 1]))
    else:
        deltas = [r[k] + P.gamma * (phi_n[k] @ w0).max() - phi[k] @ w0[:, a[k]] for k in range(b)]
        drive = sum(deltas[k] * e[k] for k in np.flatnonzero(valid))
        scale = np.maximum(1.0, e[valid].max(0)) / np.maximum(1.0, e[valid].sum(0))
        wn = w0 + 0.5 * drive * scale
    np.testing.assert_allclose(np.asarray(got.weights), wn, rtol=1e-4, atol=1e-5)


def test_robots_stalling_at_once_move_a_unit_by_their_mean(grid: nrbf.Grid) -> None:
    """B robots with the same TD error and traces, the mean rule: no unit moves by more than
    one full step α·δ (their mean), also the units their traces reach but this decision does
    not load (the flat ground they drove on before stalling). Summing them there, B·α·δ·e,
    drove action 1's value on flat ground far below the crossing actions' in the MJX trainer.
    """
    # naive traces: the stall's action need not be the greedy one for its error to reach back
    lp = dataclasses.replace(P, trace_lambda=0.5, batch_update="mean", trace_cut="naive")
    opt = nrbf.make_optimizer(lp)
    rng = np.random.default_rng(5)
    w0 = rng.normal(0, 0.1, (375, 7))
    w = jnp.asarray(w0, jnp.float32)
    fx_stall = np.array([30.0, 25.0, 0.0, 35.0], np.float32)  # forces at the step
    s_stall = np.asarray(symmetry.symmetric_state(fx_stall, np.float32(0.0), P.nu), np.float32)
    s_flat = np.zeros_like(s_stall)
    phi_flat = np.asarray(nrbf.features(jnp.asarray(s_flat[None]), grid), np.float64)[0]
    phi_stall = np.asarray(nrbf.features(jnp.asarray(s_stall[None]), grid), np.float64)[0]
    assert phi_flat @ phi_stall < 1e-3  # two states far apart on the grid
    e1 = np.zeros((375, 7), np.float32)
    e1[:, 0] = phi_flat  # action 1 on flat ground, decisions ago
    # eq. (5) for each robot: no reward, s' = s, action 3 (index 2) from the stall
    delta = P.gamma * (phi_stall @ w0).max() - phi_stall @ w0[:, 2]
    steps = {}
    for b in (1, 16):
        st = nrbf.LearnerState(w, opt.init(w), jnp.int32(0), jnp.asarray(np.stack([e1] * b)))
        stall = jnp.asarray(np.stack([s_stall] * b))
        t = nrbf.Transition(
            s=stall,
            q=nrbf.q_values(w, stall, grid),
            a_sym=jnp.full(b, 2, jnp.int32),
            reward=jnp.zeros(b, jnp.float32),
            fx_next=jnp.asarray(np.stack([fx_stall] * b)),
            beta_next=jnp.zeros(b, jnp.float32),
            terminal=jnp.zeros(b, bool),
            valid=jnp.ones(b, bool),
            end_value=jnp.float32(0.0),
        )
        got = nrbf.q_learning_step(lp, grid, opt, st, t).weights
        steps[b] = np.asarray(got, np.float64) - w0
    full = 0.5 * abs(delta)  # α = 0.5 at trial 0
    flat_unit = int(np.argmax(phi_flat))
    one = steps[1][flat_unit, 0]
    assert abs(one) == pytest.approx(full * P.gamma * 0.5 * phi_flat[flat_unit], rel=1e-3)
    assert np.abs(steps[16]).max() <= full * (1 + 1e-4)
    assert abs(steps[16][flat_unit, 0]) >= abs(one)  # 16 robots move it at least as one does


def _load(phi: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """[N, 7] Σ_b φ_b·[a = a_b]."""
    out = np.zeros((phi.shape[1], 7))
    for p_b, a_b in zip(phi, actions, strict=True):
        out[:, a_b] += p_b
    return out
