"""wheelleg_mjx: massively parallel obstacle-negotiation learning for a wheel-on-leg robot."""

from wheelleg_mjx import _cpu_lapack

_cpu_lapack.install()
