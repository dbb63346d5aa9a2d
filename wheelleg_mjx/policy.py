"""A learned greedy policy saved as ``policy.npz`` and run with NumPy only, e.g. on the robot."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from wheelleg_mjx import symmetry

FORMAT_VERSION = 1
POLICY_FILENAME = "policy.npz"
_ARRAYS = ("weights", "centres", "widths", "force_scale", "nu", "format_version")


def _policy_file(path: str | os.PathLike[str]) -> Path:
    """``path`` itself, or ``path/policy.npz`` when ``path`` is a directory."""
    p = Path(path)
    return p / POLICY_FILENAME if p.is_dir() else p


def _validated(
    weights: Any, centres: Any, widths: Any, force_scale: Any, nu: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """The five policy arrays as float64 NumPy, or ValueError naming the first problem."""
    w = np.asarray(weights, dtype=np.float64)
    c = np.asarray(centres, dtype=np.float64)
    s = np.asarray(widths, dtype=np.float64)
    fs = np.asarray(force_scale, dtype=np.float64)
    n = np.asarray(nu, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != symmetry.N_ACTIONS or w.shape[0] < 1:
        raise ValueError(f"weights must have shape [N, {symmetry.N_ACTIONS}], got {w.shape}")
    n_units = w.shape[0]
    if c.shape != (n_units, symmetry.STATE_DIM):
        raise ValueError(f"centres must have shape [{n_units}, 4], got {c.shape}")
    if s.shape != (n_units,):
        raise ValueError(f"widths must have shape [{n_units}], got {s.shape}")
    if fs.shape != () or n.shape != ():
        raise ValueError(f"force_scale and nu must be scalars, got {fs.shape} and {n.shape}")
    for name, arr in (
        ("weights", w),
        ("centres", c),
        ("widths", s),
        ("force_scale", fs),
        ("nu", n),
    ):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains non-finite values")
    if np.any(s <= 0) or fs <= 0 or n <= 0:
        raise ValueError("widths, force_scale and nu must be positive")
    return w, c, s, float(fs), float(n)


@dataclasses.dataclass(frozen=True, eq=False)
class Policy:
    """Greedy NRBF policy: weights ``[N, 7]``, centres ``[N, 4]``, widths ``[N]``, ν in N/rad.

    ``force_scale`` (N) is the grid half-width the policy was trained with, kept as a record.
    The arrays are read-only float64.
    """

    weights: np.ndarray
    centres: np.ndarray
    widths: np.ndarray
    force_scale: float
    nu: float

    def __post_init__(self) -> None:
        w, c, s, fs, n = _validated(
            self.weights, self.centres, self.widths, self.force_scale, self.nu
        )
        for name, value in (("weights", w), ("centres", c), ("widths", s)):
            value = value.copy()
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "force_scale", fs)
        object.__setattr__(self, "nu", n)

    def q_values(self, fx: Any, beta: float) -> np.ndarray:
        """Q-values ``[7]`` in the symmetric frame: eq. (7) then eq. (8).

        fx ``[4]`` measured horizontal wheel forces (N, legs FL, FR, RL, RR), beta (rad).
        Raises ValueError on a wrong shape or a non-finite input.
        """
        fx = np.asarray(fx, dtype=np.float64)
        if fx.shape != (symmetry.N_LEGS,):
            raise ValueError(f"fx must have shape [4], got {fx.shape}")
        if not (np.all(np.isfinite(fx)) and np.isfinite(beta)):
            raise ValueError("fx and beta must be finite")
        s = symmetry.symmetric_state(fx, float(beta), self.nu)
        return symmetry.q_values(self.weights, s, self.centres, self.widths)

    def act(self, fx: Any, beta: float) -> int:
        """Physical action id 0..6 for forces fx ``[4]`` (N) and pivot angle beta (rad).

        eq. (7) -> eq. (8) -> eq. (3) in the symmetric frame, then mirrored back when β < 0.
        """
        a = symmetry.greedy_from_q(self.q_values(fx, beta))
        return int(symmetry.physical_action(a, float(beta)))


def save_policy(
    path: str | os.PathLike[str],
    weights: Any,
    centres: Any,
    widths: Any,
    force_scale: float,
    nu: float,
) -> Path:
    """Write the policy arrays to ``path`` (or ``path/policy.npz`` if a directory); return it.

    weights ``[N, 7]``, centres ``[N, 4]``, widths ``[N]``, force_scale (N), nu (N/rad); the
    file also records ``format_version``. Raises ValueError if the arrays are invalid.
    """
    w, c, s, fs, n = _validated(weights, centres, widths, force_scale, nu)
    out = _policy_file(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as f:  # a file object, so NumPy does not append another ".npz"
        np.savez(
            f,
            weights=w,
            centres=c,
            widths=s,
            force_scale=np.float64(fs),
            nu=np.float64(n),
            format_version=np.int64(FORMAT_VERSION),
        )
    return out


def load_policy(path: str | os.PathLike[str]) -> Policy:
    """Read a policy written by :func:`save_policy` (a file, or a directory holding one).

    Raises ValueError with a one-line message if the file is missing, unreadable, of another
    format version, or holds arrays of the wrong shape or non-finite values.
    """
    file = _policy_file(path)
    if not file.is_file():
        raise ValueError(f"no policy file at {file}")
    try:
        with np.load(file, allow_pickle=False) as z:
            missing = [k for k in _ARRAYS if k not in z.files]
            if missing:
                raise ValueError(f"policy file {file} lacks arrays {missing}")
            arrays = {k: np.array(z[k]) for k in _ARRAYS}
    except ValueError as e:
        raise ValueError(f"cannot read policy file {file}: {e}".splitlines()[0]) from e
    except Exception as e:  # zipfile.BadZipFile, EOFError, OSError, zlib.error, ...
        raise ValueError(
            f"cannot read policy file {file}: {type(e).__name__}: {e}".splitlines()[0]
        ) from e
    version = arrays.pop("format_version")
    if version.shape != () or version.dtype.kind not in "iu" or int(version) != FORMAT_VERSION:
        raise ValueError(
            f"policy file {file} has format_version {version!r}, expected {FORMAT_VERSION}"
        )
    try:
        return Policy(**arrays)
    except (ValueError, TypeError) as e:
        raise ValueError(f"invalid policy file {file}: {e}".splitlines()[0]) from e
