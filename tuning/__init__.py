"""Gain tuning on the public twsbr_jax API (installed as `twsbr_jax.tuning`): a `problem.Problem`
on a Setup, the methods in `methods/`, the driver `optimize.tune`, the `twsbr tune` command."""
