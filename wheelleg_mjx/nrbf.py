"""NRBF Q-function and its Q-learning update (paper section IV, eqs. 3-9)."""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from wheelleg_mjx import symmetry
from wheelleg_mjx.params import LearnerParams

N_ACTIONS = symmetry.N_ACTIONS


class Grid(NamedTuple):
    """NRBF units: centres ``[N, 4]`` in the symmetric state space of eq. (7), widths σ ``[N]``."""

    centres: jax.Array
    widths: jax.Array


def make_grid(force_scale: float, n_force: int = 5, n_pivot: int = 3) -> Grid:
    """The unit layout of paper section IV-B (N = 5·5·5·3 = 375 with the defaults).

    Each of the three force dimensions of s gets ``n_force`` centres evenly spaced on
    [−force_scale, force_scale], symmetric around zero (force_scale·{−1, −0.5, 0, 0.5, 1}).
    The pivot dimension (ν β ≥ 0, already on the force scale through ν) gets ``n_pivot``
    centres on [0, force_scale]: the one at zero and the positive ones (force_scale·{0, 0.5, 1}).
    Every unit has σ = half the spacing of the force centres (force_scale / 4 by default, which
    is also half the pivot spacing with the defaults).

    Unit order is ``itertools.product`` order over (d1, d2, d3, d4): unit
    k = ((i1·n_force + i2)·n_force + i3)·n_pivot + i4 has centre (g[i1], g[i2], g[i3], p[i4]),
    the last (pivot) index varying fastest. Returns float32 arrays, centres ``[N, 4]``,
    widths ``[N]``.
    """
    if n_force < 2 or n_pivot < 2 or not force_scale > 0:
        raise ValueError("make_grid needs n_force >= 2, n_pivot >= 2 and force_scale > 0")
    g = np.linspace(-force_scale, force_scale, n_force)
    p = np.linspace(0.0, force_scale, n_pivot)
    centres = np.array(list(itertools.product(g, g, g, p)))
    sigma = 0.5 * (g[1] - g[0])
    widths = np.full(len(centres), sigma)
    return Grid(jnp.asarray(centres, jnp.float32), jnp.asarray(widths, jnp.float32))


def init_weights(n_units: int = 375, q0: jax.Array | None = None) -> jax.Array:
    """Initial NRBF weights ``[n_units, 7]`` float32: Q(s, a) = q0[a] everywhere (eq. 8).

    The features of eq. (8) sum to 1, so a unit's weights equal to ``q0`` (``[7]``, symmetric
    frame) make Q(s, ·) = q0 at every state; ``q0=None`` is all zeros.
    """
    if q0 is None:
        return jnp.zeros((n_units, N_ACTIONS), jnp.float32)
    q0 = jnp.asarray(q0, jnp.float32)
    return jnp.broadcast_to(q0, (n_units, N_ACTIONS)).astype(jnp.float32)


def features(s: jax.Array, grid: Grid) -> jax.Array:
    """Normalised RBF activations of eq. (8): s ``[..., 4]`` -> φ ``[..., N]`` (sums to 1)."""
    return symmetry.nrbf_features(s, grid.centres, grid.widths, xp=jnp)


def q_values(weights: jax.Array, s: jax.Array, grid: Grid) -> jax.Array:
    """Q(s, ·) of eq. (8): weights ``[N, 7]``, s ``[..., 4]`` -> ``[..., 7]``."""
    return symmetry.q_values(weights, s, grid.centres, grid.widths, xp=jnp)


def greedy_action(weights: jax.Array, s: jax.Array, grid: Grid) -> jax.Array:
    """π(s) = argmax_a Q(s, a), eq. (3): s ``[..., 4]`` -> ``[...]`` int32 (symmetric frame).

    First maximum on ties; map to the robot's action with ``symmetry.physical_action``.
    """
    return symmetry.greedy_action(weights, s, grid.centres, grid.widths, xp=jnp)


def boltzmann_probs(q: jax.Array, temperature: float | jax.Array) -> jax.Array:
    """P_s(a) = exp(Q(s,a)/t) / Σ_i exp(Q(s,i)/t), eq. (6): q ``[..., 7]`` -> ``[..., 7]``."""
    return jax.nn.softmax(q / temperature, axis=-1)


def boltzmann_action(key: jax.Array, q: jax.Array, temperature: float | jax.Array) -> jax.Array:
    """Sample an action from the Boltzmann distribution of eq. (6).

    q ``[..., 7]`` -> ``[...]`` int32; each leading index draws independently from ``key``.
    """
    return jax.random.categorical(key, q / temperature, axis=-1)


def trial_temperature(
    p: LearnerParams, temperature: float | jax.Array, trials_done: int | jax.Array
) -> jax.Array:
    """The temperature t of eq. (6) for a trial after ``trials_done`` completed ones.

    The paper keeps one t (``p.temperature_decay`` = 1, the default). Below 1 is an option
    beyond the paper, a temperature schedule: t · temperature_decay^k, as α decays by
    alpha_decay per trial. A temperature of 0 (greedy) stays 0.
    """
    k = jnp.asarray(trials_done, jnp.float32)
    return jnp.asarray(temperature, jnp.float32) * jnp.float32(p.temperature_decay) ** k


def td_error(
    reward: jax.Array,
    q_sa: jax.Array,
    q_next: jax.Array,
    gamma: float | jax.Array,
    terminal: jax.Array,
    end_value: float | jax.Array = 0.0,
) -> jax.Array:
    """Temporal-difference error of eq. (5): δ = R + γ·V(s') − Q(s, a).

    V(s') = max_a' Q(s', a') while the returns go on, ``end_value`` where they end.

    reward ``[B]``, q_sa ``[B]`` = Q(s, a), q_next ``[B, 7]`` = Q(s', ·), terminal ``[B]`` bool
    -> δ ``[B]``. ``terminal`` is true when the trial's returns ended at s' (a failure, or a
    success with ``success_is_terminal``), so no value is bootstrapped from s' (q_next is then
    ignored, even if non-finite) and ``end_value`` (``[B]`` or a scalar) stands for it. A
    time-out is NOT terminal: the trial was cut, not finished, so it bootstraps as usual.
    """
    future = jnp.where(terminal, end_value, jnp.max(q_next, axis=-1))
    return reward + gamma * future - q_sa


def batched_increment(
    phi: jax.Array, actions: jax.Array, delta: jax.Array, valid: jax.Array
) -> jax.Array:
    """Weight increment per unit of α for B robots updating one Q-function, eq. (9).

    phi ``[B, N]`` (φ(s_b) of eq. 8), actions ``[B]`` int (the action a_b taken at s_b),
    delta ``[B]`` (δ_b of eq. 5), valid ``[B]`` bool -> ``[N, 7]``.

    Design decision of this project (the paper trains one robot): for unit i and action a let
    A_ia = Σ_b valid_b·[a_b = a]·φ_ib and D_ia = Σ_b valid_b·[a_b = a]·φ_ib·δ_b. The increment
    is Δw_ia = α · D_ia / max(1, A_ia), and this function returns D_ia / max(1, A_ia). With
    B = 1 this is exactly eq. (9), w_ia ← w_ia + α φ_i δ (as φ_i ≤ 1). When several robots load
    one unit with total activation above 1, the unit moves by α times their activation-weighted
    mean TD error, so B robots never overshoot the way a plain sum of B increments would; units
    touched by one robot (A_ia ≤ 1) move as in the sequential update.

    Masked entries (valid_b false) contribute nothing even if their φ or δ is NaN/inf, and
    their action id may be anything.
    """
    load, drive = load_and_drive(phi, actions, delta, valid)
    return drive / jnp.maximum(1.0, load)


def load_and_drive(
    phi: jax.Array, actions: jax.Array, delta: jax.Array, valid: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """A_ia and D_ia of :func:`batched_increment`, each ``[N, 7]`` (masked entries left out)."""
    valid = jnp.asarray(valid, bool)
    onehot = valid[:, None] & (actions[:, None] == jnp.arange(N_ACTIONS))  # [B, 7]
    onehot = onehot.astype(phi.dtype)
    phi_m = jnp.where(valid[:, None], phi, 0.0)  # [B, N]
    delta_m = jnp.where(valid, delta, 0.0)  # [B]
    return phi_m.T @ onehot, (phi_m * delta_m[:, None]).T @ onehot


def summed_increment(
    phi: jax.Array, actions: jax.Array, delta: jax.Array, valid: jax.Array, alpha: jax.Array
) -> jax.Array:
    """The ``sum`` batch rule: weight increment per unit of α, ``[N, 7]`` (shapes as
    :func:`batched_increment`).

    Δw_ia = α · D_ia / max(1, α·A_ia): the sum of the B robots' eq. (9) increments, as B
    serial updates against the same weights would add up, except where α·A_ia > 1, where it
    is capped at a full step to the activation-weighted mean of their TD targets (a sum would
    overshoot it). With B = 1 it is eq. (9) (α·φ_i ≤ 1). Returns D_ia / max(1, α·A_ia).
    """
    load, drive = load_and_drive(phi, actions, delta, valid)
    return drive / jnp.maximum(1.0, alpha * load)


def alpha_schedule(p: LearnerParams) -> optax.Schedule:
    """α(k) = alpha0 · alpha_decay^k after k completed trials (paper: 0.5 · 0.997^k, eq. 5).

    ``p`` must hold concrete numbers (close over it; do not pass it as a traced jit argument),
    as optax checks ``decay_rate`` in Python. The returned schedule accepts a traced k.
    """
    return optax.exponential_decay(
        init_value=p.alpha0, transition_steps=1, decay_rate=p.alpha_decay
    )


def make_optimizer(p: LearnerParams) -> optax.GradientTransformation:
    """Plain SGD whose learning rate is an injected hyperparameter, set per trial count."""
    return optax.inject_hyperparams(optax.sgd)(learning_rate=p.alpha0)


def apply_td_update(
    optimizer: optax.GradientTransformation,
    opt_state: optax.OptState,
    weights: jax.Array,
    increment: jax.Array,
    trials_done: jax.Array,
    p: LearnerParams,
) -> tuple[jax.Array, optax.OptState]:
    """Apply eq. (9): weights ← weights + α(trials_done) · increment, through optax.

    weights, increment ``[N, 7]`` (increment from :func:`batched_increment`); trials_done is the
    number of COMPLETED trials (int32, may be traced), not the optimizer step count. The
    learning rate of ``opt_state`` (from :func:`make_optimizer`) is set to
    ``alpha_schedule(p)(trials_done)`` and SGD is stepped with gradient −increment.
    Returns (new weights ``[N, 7]``, new opt_state). Jittable; ``p`` must be concrete.
    """
    old_lr = opt_state.hyperparams["learning_rate"]
    lr = jnp.asarray(alpha_schedule(p)(trials_done), dtype=jnp.result_type(old_lr))
    hyper = dict(opt_state.hyperparams)
    hyper["learning_rate"] = lr
    opt_state = opt_state._replace(hyperparams=hyper)
    grad = -increment.astype(weights.dtype)
    updates, opt_state = optimizer.update(grad, opt_state, weights)
    return optax.apply_updates(weights, updates), opt_state


# ----------------------------------------------------------------------------- the agent
# The two steps of one decision, for a batch of B robots sharing one Q-function. The MJX
# trainer (wheelleg_mjx.rollout) and the serial C-MuJoCo trainer (wheelleg_mjx.serial) both call
# these, so both learn with the same equations.


def select_actions(
    p: LearnerParams,
    grid: Grid,
    weights: jax.Array,
    fx: jax.Array,
    beta: jax.Array,
    learning: jax.Array,
    key: jax.Array,
    temperature: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Choose each robot's next action.

    fx ``[B, 4]`` filtered eq. (1) forces, beta ``[B]``, learning ``[B]`` bool (the robot has
    reached the start speed; before that it advances). Boltzmann exploration, eq. (6), at
    ``temperature`` > 0, the greedy policy of eq. (3) at 0. Returns (symmetric-frame action
    ``[B]``, physical action ``[B]``, symmetric state s ``[B, 4]`` of eq. (7), Q(s) ``[B, 7]``).
    """
    s = symmetry.symmetric_state(fx, beta, p.nu, xp=jnp)
    q = q_values(weights, s, grid)
    explore = boltzmann_action(key, q, jnp.maximum(temperature, 1e-6))
    a_sym = jnp.where(temperature > 0, explore, jnp.argmax(q, axis=-1))
    a_sym = jnp.where(learning, a_sym, 0).astype(jnp.int32)
    return a_sym, symmetry.physical_action(a_sym, beta, xp=jnp), s, q


def persist(
    p: LearnerParams,
    a_sym: jax.Array,
    a_phys: jax.Array,
    beta: jax.Array,
    prev_a: jax.Array,
    hold_left: jax.Array,
    learning: jax.Array,
    temperature: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Persistent exploration, an option beyond the paper (``p.explore_hold`` > 1).

    a_sym, a_phys ``[B]`` this decision's draw (:func:`select_actions`), beta ``[B]``, prev_a
    ``[B]`` the physical action of the previous decision (−1: none), hold_left ``[B]`` int
    (decisions the previous draw is still to be held), learning ``[B]`` bool, temperature
    (> 0: training). While training, a drawn action is kept for ``p.explore_hold`` decisions:
    the robot repeats ``prev_a`` while ``hold_left`` > 0, and its symmetric-frame id follows β
    (the mirror map of :func:`symmetry.physical_action` is its own inverse). Returns (a_sym,
    a_phys, hold_left). With ``explore_hold`` = 1 or at t = 0 it returns the draw unchanged.
    """
    keep = (p.explore_hold > 1) & (temperature > 0) & learning & (prev_a >= 0) & (hold_left > 0)
    a_phys = jnp.where(keep, prev_a, a_phys).astype(jnp.int32)
    a_sym = jnp.where(keep, symmetry.physical_action(prev_a, beta, xp=jnp), a_sym)
    hold_left = jnp.where(keep, hold_left - 1, p.explore_hold - 1)
    hold_left = jnp.where(learning, hold_left, 0).astype(jnp.int32)
    return a_sym.astype(jnp.int32), a_phys, hold_left


class LearnerState(NamedTuple):
    """The shared Q-function and what its updates depend on."""

    weights: jax.Array  # [N, 7] NRBF weights
    opt_state: optax.OptState  # optax state (the injected learning rate α)
    trials_done: jax.Array  # [] int32, completed trials (α follows them, not the update count)
    # [B, N, 7] each robot's eligibility traces in its current trial (``trace_lambda`` > 0,
    # beyond the paper, on by default; :func:`accumulate_traces`), None for the paper's eq. (9).
    traces: jax.Array | None = None


class Transition(NamedTuple):
    """B transitions (s, a, R, s') of one decision, as eqs. (5) and (9) read them."""

    s: jax.Array  # [B, 4] eq. (7) state where the action was chosen (select_actions)
    q: jax.Array  # [B, 7] Q(s, ·) then (select_actions)
    a_sym: jax.Array  # [B] symmetric-frame action
    reward: jax.Array  # [B] eq. (4) averaged over the period
    fx_next: jax.Array  # [B, 4] filtered forces at the end of the period
    beta_next: jax.Array  # [B] pivot angle at the end of the period
    terminal: jax.Array  # [B] bool: the returns end at s'
    valid: jax.Array  # [B] bool: which transitions count
    end_value: jax.Array  # [B] V(s') of a terminal transition (td_error)


def initial_traces(p: LearnerParams, b: int, n_units: int) -> jax.Array | None:
    """``[b, n_units, 7]`` zero eligibility traces for B robots' new trials with
    ``trace_lambda`` > 0 (Q(λ), beyond the paper), else None (the paper's eq. (9))."""
    return jnp.zeros((b, n_units, N_ACTIONS), jnp.float32) if p.trace_lambda > 0 else None


def accumulate_traces(
    p: LearnerParams,
    traces: jax.Array,
    phi: jax.Array,
    actions: jax.Array,
    valid: jax.Array,
    greedy: jax.Array | None = None,
) -> jax.Array:
    """Eligibility traces of Q(λ), beyond the paper (the default): e ← γλ·e + φ(s)·[a = a_t].

    traces ``[B, N, 7]`` (zero at a trial's start), phi ``[B, N]`` φ(s) of eq. (8) at the
    state where the action was chosen, actions ``[B]``, valid ``[B]`` bool -> ``[B, N, 7]``.
    Accumulating traces, decayed at every decision and, with ``p.trace_cut`` "naive", never
    cut at an exploratory action (naive Q(λ); Sutton & Barto, 2nd ed., 12.10); with
    "watkins", zeroed first where ``greedy`` ``[B]`` (a_t is eq. (3)'s action) is False, so
    that an exploratory action's TD errors reach back no further than itself. An invalid
    transition only decays them (NaN φ included). With λ = 0 the trace is φ(s)·[a = a_t],
    and eq. (9) follows.
    """
    valid = jnp.asarray(valid, bool)
    decay = p.gamma * p.trace_lambda * traces
    if p.trace_cut == "watkins" and greedy is not None:
        cut = valid & ~jnp.asarray(greedy, bool)
        decay = jnp.where(cut[:, None, None], 0.0, decay)
    onehot = valid[:, None] & (actions[:, None] == jnp.arange(N_ACTIONS))  # [B, 7]
    phi_m = jnp.where(valid[:, None], phi, 0.0)
    return decay + phi_m[:, :, None] * onehot[:, None, :]


def transition_traces(
    p: LearnerParams, traces: jax.Array, phi: jax.Array, t: Transition
) -> jax.Array:
    """:func:`accumulate_traces` for the B transitions ``t`` (φ(s) ``phi``), each action's
    greediness (eq. (3): the largest of ``t.q``, the values it was chosen from) for
    ``trace_cut``."""
    greedy = t.a_sym == jnp.argmax(t.q, axis=-1)
    return accumulate_traces(p, traces, phi, t.a_sym, t.valid, greedy)


def traced_increment(delta: jax.Array, valid: jax.Array, traces: jax.Array) -> jax.Array:
    """The weight increment per unit of α with eligibility traces, ``[N, 7]``.

    Δw = α · Σ_b δ_b·e_b · max(1, max_b e_b) / max(1, Σ_b e_b), the sums and the largest over
    the valid robots: each robot's TD error δ_b (eq. 5) moves every unit through its traces
    e_b (:func:`accumulate_traces`, already holding this transition), and the unit moves by
    the eligibility-weighted mean of those TD errors times the smaller of 1 and the robots'
    total eligibility there (times the largest trace, where one robot's alone exceeds 1).
    With B = 1 the factor is 1 and this is Q(λ)'s w ← w + α δ e; with λ = 0 (e_b = φ_b·[a =
    a_b] ≤ 1) it is :func:`batched_increment`'s mean rule. Normalising by the traces, not by
    this decision's load alone, matters where B robots stall at once: their TD errors reach
    back, through their traces, to units none of them loads now (flat driving's, say), which
    must move by their mean, not by their sum.
    """
    ok = jnp.asarray(valid, bool)
    delta_m = jnp.where(ok, delta, 0.0)
    e = jnp.where(ok[:, None, None], traces, 0.0)  # [B, N, 7], non-negative
    drive = jnp.einsum("b,bna->na", delta_m, e)
    # the factor first: exactly 1 for one robot, so that B = 1 is w + α δ e to the bit
    scale = jnp.maximum(1.0, jnp.max(e, axis=0)) / jnp.maximum(1.0, jnp.sum(e, axis=0))
    return drive * scale


def q_learning_step(
    p: LearnerParams,
    grid: Grid,
    optimizer: optax.GradientTransformation,
    learner: LearnerState,
    t: Transition,
) -> LearnerState:
    """Update the shared weights from B transitions ``t``, eqs. (5) and (9).

    α comes from ``learner.trials_done`` (optax schedule). ``p.batch_update`` picks how the B
    transitions combine (:func:`batched_increment` for "mean", :func:`summed_increment` for
    "sum", :func:`sequential_q_learning` for "sequential"); with B = 1 all are eq. (9)
    exactly. ``trials_done`` is returned as it came: the caller counts the trials.
    """
    s_next = symmetry.symmetric_state(t.fx_next, t.beta_next, p.nu, xp=jnp)
    if p.batch_update == "sequential":
        return sequential_q_learning(p, grid, optimizer, learner, t, s_next)
    w = learner.weights
    q_next = q_values(w, s_next, grid)
    q_sa = jnp.take_along_axis(t.q, t.a_sym[:, None], axis=-1)[:, 0]
    delta = td_error(t.reward, q_sa, q_next, p.gamma, t.terminal, t.end_value)  # eq. (5)
    phi = features(t.s, grid)
    if learner.traces is not None:  # Q(λ), beyond the paper; "sum" moves as "mean" with it
        traces = transition_traces(p, learner.traces, phi, t)
        inc = traced_increment(delta, t.valid, traces)
        w, opt_state = apply_td_update(optimizer, learner.opt_state, w, inc, learner.trials_done, p)
        return learner._replace(weights=w, opt_state=opt_state, traces=traces)
    if p.batch_update == "sum":
        alpha = alpha_schedule(p)(learner.trials_done)
        inc = summed_increment(phi, t.a_sym, delta, t.valid, alpha)  # eq. (9), summed
    else:
        inc = batched_increment(phi, t.a_sym, delta, t.valid)  # eq. (9), batched
    w, opt_state = apply_td_update(optimizer, learner.opt_state, w, inc, learner.trials_done, p)
    return learner._replace(weights=w, opt_state=opt_state)


def sequential_q_learning(
    p: LearnerParams,
    grid: Grid,
    optimizer: optax.GradientTransformation,
    learner: LearnerState,
    t: Transition,
    s_next: jax.Array,
) -> LearnerState:
    """Eqs. (5) and (9) applied to B transitions ``t`` one after another, robot 0 first.

    s_next ``[B, 4]``: the eq. (7) states at the end of the period (``t.fx_next`` and
    ``t.beta_next`` are not read; ``t.q`` only for ``trace_cut``). Transition b
    is the single-robot update of :func:`q_learning_step` against the weights that
    transitions 0 … b−1 left: Q(s_b, a_b) and max Q(s'_b, ·) are evaluated then, not when the
    actions were chosen. This is the paper's algorithm with B trials' experience interleaved
    (asynchronous one-step Q-learning: the actions of one decision were all chosen from the
    weights before it), so that B robots make B updates per decision, as B trials run one
    after another would, where the "mean" rule makes one. All B use α(trials_done). Invalid
    transitions change nothing, even with non-finite entries. A ``lax.scan`` over the batch:
    it costs B small sequential steps per decision. Serial over the robots, it is refused
    where the trainer would split a run's robots over devices
    (:func:`wheelleg_mjx.rollout.compiled_chunk`).
    """
    phi, phi_next = features(t.s, grid), features(s_next, grid)  # [B, N]; independent of w
    trials_done = learner.trials_done
    traces = learner.traces  # Q(λ) (beyond the paper): each robot's, this transition included
    if traces is not None:
        traces = transition_traces(p, traces, phi, t)

    def one(carry, x):
        w, st = carry
        phi_b, phi_next_b, a, r, end, ok, v_end, e_b = x
        q_sa = jnp.where(ok, phi_b, 0.0) @ w[:, a]
        q_next = jnp.where(ok, phi_next_b, 0.0) @ w  # [7]
        delta = td_error(r[None], q_sa[None], q_next[None], p.gamma, end[None], v_end)  # eq. (5)
        if e_b is None:
            inc = batched_increment(phi_b[None], a[None], delta, ok[None])  # eq. (9), B = 1
        else:
            inc = traced_increment(delta, ok[None], e_b[None])
        return apply_td_update(optimizer, st, w, inc, trials_done, p), None

    end_value = jnp.broadcast_to(jnp.asarray(t.end_value, t.reward.dtype), t.reward.shape)
    xs = (phi, phi_next, t.a_sym, t.reward, t.terminal, t.valid, end_value, traces)
    init = (learner.weights, learner.opt_state)
    (weights, opt_state), _ = jax.lax.scan(one, init, xs)
    return learner._replace(weights=weights, opt_state=opt_state, traces=traces)
