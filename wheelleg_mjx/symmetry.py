"""Symmetric state (eq. 7), NRBF Q-function (eq. 8) and greedy action (eq. 3), NumPy-only."""

# This module imports only NumPy so that it runs on the robot's own computer. Every function
# takes ``xp`` (default numpy); the JAX learner (wheelleg_mjx.nrbf) calls the same code with
# ``xp=jax.numpy``, so eqs. (7) and (8) exist once in the package. The functions use xp.where
# rather than Python branches on values, so they trace under jax.jit / jax.vmap.
#
# Conventions (paper section IV-B): legs 0 = front-left (f_x1), 1 = front-right (f_x2),
# 2 = rear-left (f_x3), 3 = rear-right (f_x4). Actions are 0-based ids 0..6 for the paper's
# actions 1..7: 0 regular advance, (1, 2) torque distribution, (3, 4) CoM displacement,
# (5, 6) pivot rotation; the members of each pair exchange meaning under the left/right mirror.

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

N_ACTIONS = 7
N_LEGS = 4
STATE_DIM = 4

# Mirror of each action under the sagittal-plane symmetry: paper actions (2,3), (4,5), (6,7)
# exchange meaning; action 1 (regular advance) is its own mirror.
ACTION_MIRROR: tuple[int, ...] = (0, 2, 1, 4, 3, 6, 5)
# Mirror of each leg: front-left <-> front-right, rear-left <-> rear-right.
LEG_MIRROR: tuple[int, ...] = (1, 0, 3, 2)


def symmetric_state(fx: Any, beta: Any, nu: Any, xp: ModuleType = np) -> Any:
    """Symmetric state of eq. (7) from the four horizontal wheel forces and the pivot angle.

    fx ``[..., 4]`` (N, legs ordered as in the module docstring), beta ``[...]`` (rad),
    nu (N/rad, scalar or broadcastable to ``[...]``) -> s ``[..., 4]``:

    * β ≥ 0: s = (f_x3 − f_x4, f_x1 − f_x3, f_x2 − f_x4, ν β)
    * β < 0: s = (f_x4 − f_x3, f_x2 − f_x4, f_x1 − f_x3, −ν β)

    so s[..., 3] ≥ 0 always. A state and its mirror (forces permuted by ``LEG_MIRROR``, −β)
    map to the same s whenever β ≠ 0; at β = 0 exactly the β ≥ 0 branch is used for both.
    """
    fx = xp.asarray(fx)
    beta = xp.asarray(beta)
    f1, f2, f3, f4 = fx[..., 0], fx[..., 1], fx[..., 2], fx[..., 3]
    pos = beta >= 0
    s0 = xp.where(pos, f3 - f4, f4 - f3)
    s1 = xp.where(pos, f1 - f3, f2 - f4)
    s2 = xp.where(pos, f2 - f4, f1 - f3)
    s3 = xp.where(pos, nu * beta, -nu * beta)
    return xp.stack([s0, s1, s2, s3], axis=-1)


def physical_action(a: Any, beta: Any, xp: ModuleType = np) -> Any:
    """Action the robot executes for action ``a`` picked in the symmetric frame of eq. (7).

    a ``[...]`` int ids 0..6, beta ``[...]`` (rad) -> ``[...]`` int: ``a`` if β ≥ 0,
    else ``ACTION_MIRROR[a]``.
    """
    a = xp.asarray(a)
    mirrored = xp.asarray(ACTION_MIRROR)[a]
    return xp.where(xp.asarray(beta) >= 0, a, mirrored)


def nrbf_exponents(s: Any, centres: Any, widths: Any, xp: ModuleType = np) -> Any:
    """Exponents −‖s − c_i‖² / σ_i² of the Gaussian units of eq. (8).

    s ``[..., 4]``, centres ``[N, 4]``, widths ``[N]`` (σ_i) -> ``[..., N]``.
    """
    s = xp.asarray(s)
    diff = s[..., None, :] - xp.asarray(centres)
    return -xp.sum(diff * diff, axis=-1) / xp.asarray(widths) ** 2


def nrbf_features(s: Any, centres: Any, widths: Any, xp: ModuleType = np) -> Any:
    """Normalised RBF activations of eq. (8), φ_i(s) = exp(e_i) / Σ_j exp(e_j).

    s ``[..., 4]``, centres ``[N, 4]``, widths ``[N]`` -> φ ``[..., N]``, with
    e_i = −‖s − c_i‖² / σ_i². Computed as a softmax with the largest exponent subtracted,
    so a state far from every centre still gives finite activations that sum to 1 (the
    nearest unit takes the weight: the NRBF property the paper cites from [14]).
    """
    e = nrbf_exponents(s, centres, widths, xp=xp)
    z = xp.exp(e - xp.max(e, axis=-1, keepdims=True))
    return z / xp.sum(z, axis=-1, keepdims=True)


def q_from_features(weights: Any, phi: Any) -> Any:
    """Q(s, ·) = Σ_i w_i,· φ_i(s), eq. (8): weights ``[N, 7]``, phi ``[..., N]`` -> ``[..., 7]``."""
    return phi @ weights


def q_values(weights: Any, s: Any, centres: Any, widths: Any, xp: ModuleType = np) -> Any:
    """Q-values of the 7 actions at symmetric state s, eq. (8).

    weights ``[N, 7]``, s ``[..., 4]``, centres ``[N, 4]``, widths ``[N]`` -> ``[..., 7]``.
    """
    return q_from_features(xp.asarray(weights), nrbf_features(s, centres, widths, xp=xp))


def greedy_from_q(q: Any, xp: ModuleType = np) -> Any:
    """π(s) = argmax_a Q(s, a), eq. (3): q ``[..., 7]`` -> ``[...]`` int (first maximum on ties)."""
    return xp.argmax(xp.asarray(q), axis=-1)


def greedy_action(weights: Any, s: Any, centres: Any, widths: Any, xp: ModuleType = np) -> Any:
    """Greedy action of eq. (3) in the symmetric frame at state s.

    weights ``[N, 7]``, s ``[..., 4]``, centres ``[N, 4]``, widths ``[N]`` -> ``[...]`` int
    ids 0..6 (first maximum on ties). Map it to the robot with :func:`physical_action`.
    """
    return greedy_from_q(q_values(weights, s, centres, widths, xp=xp), xp=xp)
