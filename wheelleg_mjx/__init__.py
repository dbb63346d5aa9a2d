"""wheelleg_mjx: massively parallel obstacle-negotiation learning for a wheel-on-leg robot."""


def with_xla_flag(flags: str, flag: str) -> str:
    """``XLA_FLAGS`` string ``flags`` with ``flag`` (``--name=value``) added, unless ``flags``
    set that option already (the caller's choice stands)."""
    name = flag.split("=")[0]
    if any(f.split("=")[0] == name for f in flags.split()):
        return flags
    return f"{flags} {flag}".strip()


def configure_jax() -> None:
    """Set the process-wide JAX options the package is written for; call it before compiling.

    Every command line (and the test suite) calls it first; importing the package changes
    nothing. Two settings:

    - the CPU Cholesky workaround of :mod:`wheelleg_mjx._cpu_lapack` (jaxlib < 0.11 can deadlock
      in MJX's batched factorisation on the CPU);
    - full float32 matrix products (``jax_default_matmul_precision = "highest"``). On NVIDIA GPUs
      JAX may compute float32 products in TF32 (a 10-bit mantissa), coarse for the mass-matrix
      and constraint solves of the physics; this keeps GPU and CPU runs integrating the same
      equations. It costs nothing measurable: 3.76 M physics steps/s against 3.63 M with JAX's
      default precision, 16,384 robots on an NVIDIA H100 in one call on 2026-12-22
      (``benchmarks/results/gpu-suite-2026-12-22/h100-precision.json``; docs/decisions.md).
    """
    import jax

    from wheelleg_mjx import _cpu_lapack

    _cpu_lapack.install()
    jax.config.update("jax_default_matmul_precision", "highest")
