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


def paired_rounds(call_a, call_b, rounds: int) -> dict:
    """Time `call_a` and `call_b` alternately, `rounds` times (both warmed up first): on a shared,
    noisy machine a slow spell then hits both sides of a round, and the median of the per-round
    ratios b / a is steadier than a ratio of separate medians."""
    call_a()
    call_b()
    pairs = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        call_a()
        t1 = time.perf_counter()
        call_b()
        pairs.append((t1 - t0, time.perf_counter() - t1))
    return {"a_median_s": statistics.median(p[0] for p in pairs), "b_median_s": statistics.median(p[1] for p in pairs),
            "ratio_b_over_a": statistics.median(p[1] / p[0] for p in pairs), "rounds_s": pairs}
