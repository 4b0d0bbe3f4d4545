"""Timing helpers: compile apart from run, every timed call blocks until ready, the first run
is dropped, the figure is the median of several runs."""

from __future__ import annotations

import statistics
import time

import jax


def compile_jax(fn, args):
    """(compiled, seconds to trace + lower + compile) for a jitted `fn` at `args`."""
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    compiled = lowered.compile()
    return compiled, time.perf_counter() - t0


def time_runs(call, repeats: int = 5) -> dict:
    """Run `call()` (which must block until its result is ready) 1 + repeats times; drop the
    first; return median, min, max and all times in seconds."""
    call()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        ts.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(ts), "min_s": min(ts), "max_s": max(ts), "runs_s": ts}


def time_jax(compiled, args, repeats: int = 5) -> dict:
    return time_runs(lambda: jax.block_until_ready(compiled(*args)), repeats)
