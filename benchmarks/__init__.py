"""Throughput and scaling benchmarks of twsbr-jax (not imported by the library).

`twsbr bench [--quick] [--out DIR]` (benchmarks.command) runs benchmarks.suite, which measures
the JAX rollout against a numba `prange` implementation of the same work (benchmarks.numba_sim)
and a plain-Python loop, and writes bench.json, bench.md and bench.png (benchmarks.report).
"""
