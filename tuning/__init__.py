"""Gradient-based gain tuning on the public twsbr_jax API."""

# First, so that `from twsbr_jax.tuning.problem import Problem` alone, before any jax import, gets
# twsbr_jax's XLA flags (one host device per core, one-function rollout loops).
import twsbr_jax  # noqa: F401
