"""The suite runs under the JAX options every command line sets (wheelleg_mjx.configure_jax)."""

from wheelleg_mjx import configure_jax

configure_jax()
