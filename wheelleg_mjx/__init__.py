"""wheelleg_mjx: massively parallel obstacle-negotiation learning for a wheel-on-leg robot."""
