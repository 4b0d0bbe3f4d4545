"""Throughput and scaling benchmarks of twsbr-jax (not imported by the library).

`twsbr bench [--quick] [--out DIR]` (twsbr_jax.benchmarks.command) runs twsbr_jax.benchmarks.suite, which measures
the JAX rollout against a numba `prange` implementation of the same work (twsbr_jax.benchmarks.numba_sim)
and a plain-Python loop, and writes bench.json, bench.md and bench.png (twsbr_jax.benchmarks.report).
"""
