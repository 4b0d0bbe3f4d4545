"""Gradient-based gain tuning on the public twsbr_jax API."""
