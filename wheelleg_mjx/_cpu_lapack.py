"""Work around a deadlock of jaxlib < 0.11's batched Cholesky on the CPU backend.

MJX factorises a small matrix per robot with ``jax.scipy.linalg.cho_factor`` (the constraint
solver's Newton step, the implicitfast integrator). Batched by ``vmap``, on the CPU this lowers
to jaxlib's LAPACK FFI kernel ``lapack_spotrf_ffi``, which in jaxlib 0.10 splits a large batch
over XLA's intra-op thread pool and then blocks its pool thread until the pieces are done
(``jax::ParallelBatchMap``). When as many of these calls run at once as the pool has threads
(two on a 2-core machine), every pool thread waits for work that no thread is left to run, and
the program stops with the CPU idle. Seen here as a training round of 256 robots that stalled
at a random decision (gdb: both XLA threads in ``BlockingCounter::Wait`` under
``CholeskyFactorization::Kernel``); 64 robots, below the batch size at which the kernel splits,
never stalled. jaxlib 0.11 builds that parallel path out.

The fix: on the CPU, lower ``cholesky`` to :func:`unrolled_cholesky`, the textbook
column-by-column algorithm unrolled over the (static, small) matrix size, which XLA compiles
into plain vector code, as fast as LAPACK for MJX's 19 × 19 matrices. GPUs keep cuSOLVER, and
jaxlib >= 0.11 is left alone. :func:`install` runs from :func:`wheelleg_mjx.configure_jax`,
which every command line and the test suite call before anything is compiled; without JAX
(``wheelleg_mjx.policy`` on a robot's own computer) it does nothing.
"""

from __future__ import annotations

from typing import Any


def unrolled_cholesky(x: Any) -> Any:
    """Lower Cholesky factor L of ``x`` [..., n, n] (x = L Lᵀ), NaN where x is not positive."""
    import jax.numpy as jnp

    n = x.shape[-1]
    lower = jnp.zeros_like(x)
    for j in range(n):
        row = lower[..., j, :j]
        d = jnp.sqrt(x[..., j, j] - jnp.sum(row * row, -1))
        lower = lower.at[..., j, j].set(d)
        if j + 1 < n:
            below = jnp.einsum("...ik,...k->...i", lower[..., j + 1 :, :j], row)
            lower = lower.at[..., j + 1 :, j].set((x[..., j + 1 :, j] - below) / d[..., None])
    return lower


def needs_workaround(version: str) -> bool:
    """True for the jaxlib versions whose CPU Cholesky can deadlock (< 0.11)."""
    major, minor = (int(p) for p in version.split(".")[:2])
    return (major, minor) < (0, 11)


def install() -> bool:
    """Lower ``cholesky`` on the CPU to :func:`unrolled_cholesky` if this jaxlib needs it."""
    try:
        import jax  # noqa: F401
        import jaxlib
    except ImportError:  # NumPy-only use of the package: nothing is compiled
        return False
    if not needs_workaround(jaxlib.__version__):
        return False
    from jax._src.interpreters import mlir
    from jax._src.lax import linalg

    lowering = mlir.lower_fun(unrolled_cholesky, multiple_results=False)
    mlir.register_lowering(linalg.cholesky_p, lowering, platform="cpu")
    return True
