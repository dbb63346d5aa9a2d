"""The CPU Cholesky workaround (wheelleg_mjx._cpu_lapack) against NumPy, and that it is in force."""

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np
import pytest

import wheelleg_mjx  # noqa: F401  (installs the workaround)
from wheelleg_mjx import _cpu_lapack


def _spd(n, batch, seed=0):
    a = np.random.default_rng(seed).normal(size=(batch, n, n))
    return (a @ np.swapaxes(a, -1, -2) + n * np.eye(n)).astype(np.float32)


@pytest.mark.parametrize("n", [1, 2, 19])
def test_unrolled_cholesky_matches_numpy(n):
    x = _spd(n, 5)
    np.testing.assert_allclose(
        np.asarray(_cpu_lapack.unrolled_cholesky(jnp.asarray(x))),
        np.linalg.cholesky(x.astype(np.float64)),
        rtol=2e-5,
        atol=2e-5,
    )


def test_unrolled_cholesky_is_nan_where_not_positive_definite():
    x = _spd(3, 2)
    x[1] = -np.eye(3)
    out = np.asarray(_cpu_lapack.unrolled_cholesky(jnp.asarray(x)))
    assert np.isfinite(out[0]).all() and np.isnan(out[1]).any()


def test_version_gate():
    assert _cpu_lapack.needs_workaround("0.10.2") and _cpu_lapack.needs_workaround("0.4.38")
    assert not _cpu_lapack.needs_workaround("0.11.2") and not _cpu_lapack.needs_workaround("1.0")


@pytest.mark.skipif(
    jax.default_backend() != "cpu" or not _cpu_lapack.needs_workaround(jaxlib.__version__),
    reason="the workaround applies to the CPU with jaxlib < 0.11 only",
)
def test_batched_cho_factor_compiles_without_the_lapack_kernel():
    """What MJX calls per robot, vmapped: no LAPACK potrf left in the CPU program."""
    x = jnp.asarray(_spd(19, 256))
    f = jax.jit(jax.vmap(lambda m: jax.scipy.linalg.cho_factor(m)[0]))
    assert "lapack_spotrf" not in f.lower(x).compile().as_text()
    upper = np.swapaxes(np.linalg.cholesky(np.asarray(x, np.float64)), -1, -2)  # cho_factor's
    np.testing.assert_allclose(np.triu(np.asarray(f(x))), upper, atol=2e-5)
