"""wheelleg_mjx: massively parallel obstacle-negotiation learning for a wheel-on-leg robot."""


def configure_jax() -> None:
    """Set the process-wide JAX options the package is written for; call it before compiling.

    Every command line (and the test suite) calls it first; importing the package changes
    nothing. Two settings:

    - the CPU Cholesky workaround of :mod:`wheelleg_mjx._cpu_lapack` (jaxlib < 0.11 can deadlock
      in MJX's batched factorisation on the CPU);
    - full float32 matrix products (``jax_default_matmul_precision = "highest"``). On NVIDIA GPUs
      JAX may compute float32 products in TF32 (a 10-bit mantissa), coarse for the mass-matrix
      and constraint solves of the physics; this keeps GPU and CPU runs integrating the same
      equations. Its cost in speed has not been measured against the default.
    """
    import jax

    from wheelleg_mjx import _cpu_lapack

    _cpu_lapack.install()
    jax.config.update("jax_default_matmul_precision", "highest")
