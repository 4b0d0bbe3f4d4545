"""Throughput and scaling benchmarks of twsbr-jax (installed as `twsbr_jax.benchmarks`; the
library never imports them).

`twsbr bench [--quick] [--out DIR]` (`command`) runs `suite`, which measures the JAX rollout
against a numba `prange` implementation of the same work (`numba_sim`) and a plain-Python loop,
and writes bench.json, bench.md and bench.png (`report`).
"""
