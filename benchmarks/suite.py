"""The benchmark suite: every figure of bench.json, measured in one process, side by side.

    results = run_suite(quick=True)        # or quick=False for the full sizes

Headline figures (docs/architecture.md keys), each {"value", "batch", "horizon_steps", "dtype",
"device", ...}:
- jax_steps_per_second: forward robot-steps per second, float32, 4096 robots, figure eight,
  full simulator, all host devices (one per core), chunks of 512 robots per device.
- numba_steps_per_second / python_steps_per_second: the same work (twsbr_jax.benchmarks.numba_sim).
- grad_over_forward: value_and_grad of a tuning loss over the gains, time over the forward time.
- compile_seconds: the slowest compile among the public entry points (each one in "details").
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time

import numpy as np

import jax
import jax.numpy as jnp

from . import numba_sim as ns
from . import timing as tm
from . import workload as wl

HEADLINE_BATCH = 4096
HEADLINE_STEPS = 2000
CHUNK = 512


def cpu_info() -> dict:
    model = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = math.nan
    return {"model": model, "cores": os.cpu_count(), "machine": platform.machine(), "load_average_1min": load}


def environment() -> dict:
    import jaxlib

    try:
        import numba

        nb = numba.__version__
        threads = numba.get_num_threads()
    except ImportError:
        nb, threads = None, None
    d = jax.devices()
    return {
        "jax_version": jax.__version__,
        "jaxlib_version": jaxlib.__version__,
        "numba_version": nb,
        "numba_threads": threads,
        "numpy_version": np.__version__,
        "python": sys.version.split()[0],
        "cpu": cpu_info(),
        "jax_devices": len(d),
        "device_kind": f"{d[0].platform}:{d[0].device_kind}",
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def _device(n_dev: int) -> str:
    d = jax.devices()[0]
    return f"{n_dev} XLA {d.platform} device{'s' if n_dev > 1 else ''} ({os.cpu_count()} cores)"


def _log(msg):
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ----------------------------------------------------------------------------- forward
def jax_throughput(batch, steps, dtype, repeats, n_dev=None, chunk=CHUNK) -> dict:
    n_dev = wl.device_count() if n_dev is None else n_dev
    work = wl.make_work(batch, steps)
    fn, args = wl.jax_forward(work, dtype, n_dev=n_dev, chunk=chunk)
    compiled, comp_s = tm.compile_jax(fn, args)
    r = tm.time_jax(compiled, args, repeats)
    out = compiled(*args)
    status = np.asarray(out[1])[:batch]
    return {
        "value": batch * steps / r["median_s"],
        "batch": batch,
        "horizon_steps": steps,
        "dtype": jnp.dtype(dtype).name,
        "device": _device(n_dev),
        "chunk_per_device": wl.chunk_for(batch, n_dev, chunk)[0],
        "compile_s": comp_s,
        "timing": r,
        "all_ok": bool(np.all(status == 0)),
        "_call": lambda: jax.block_until_ready(compiled(*args)),
    }


def numba_args(work: wl.Work):
    pl, nom, gains, amp, per, dist = ns.pack(work.plants, work.cp, work.reference, work.disturbance)
    x0 = initial_x0(work)
    return pl, nom, gains, x0, amp, per, dist, work.cfg.dt, work.cfg.steps


def initial_x0(work: wl.Work):
    return np.array([float(v) for v in work.data(jnp.float64).x0])


def numba_throughput(batch, steps, repeats) -> dict:
    work = wl.make_work(batch, steps)
    args = numba_args(work)
    t0 = time.perf_counter()
    ns.simulate(args[0][:2], *args[1:-1], 2)  # compile (or load from cache)
    comp_s = time.perf_counter() - t0
    r = tm.time_runs(lambda: ns.simulate(*args), repeats)
    return {
        "value": batch * steps / r["median_s"],
        "batch": batch,
        "horizon_steps": steps,
        "dtype": "float64",
        "device": f"cpu, numba prange, {ns.numba.get_num_threads()} threads" if ns.HAVE_NUMBA else "cpu",
        "compile_or_cache_load_s": comp_s,
        "timing": r,
        "_call": lambda: ns.simulate(*args),
    }


def python_throughput(steps, repeats) -> dict:
    work = wl.make_work(1, steps)
    args = numba_args(work)
    r = tm.time_runs(lambda: ns.simulate_python(*args), repeats)
    return {
        "value": steps / r["median_s"],
        "batch": 1,
        "horizon_steps": steps,
        "dtype": "float64",
        "device": "cpu, CPython interpreter, 1 thread",
        "timing": r,
    }


# ----------------------------------------------------------------------------- gradients
def grad_point(batch, steps, checkpoint, repeats, forward=None) -> dict:
    """Compile value_and_grad of the tuning loss with RolloutConfig.checkpoint = `checkpoint`;
    memory always, time (and its ratio to the plain forward `forward` = (compiled, args)) when
    `forward` is given."""
    work = wl.make_work(batch, steps, checkpoint=checkpoint)
    loss, gains = wl.tuning_loss(work, jnp.float32)
    vg, vg_s = tm.compile_jax(jax.jit(jax.value_and_grad(loss)), (gains,))
    out = {"batch": batch, "horizon_steps": steps, "checkpoint": checkpoint, "dtype": "float32",
           "grad_compile_s": vg_s, "grad_memory_bytes": wl.memory_bytes(vg)}
    if forward is not None:
        # forward and value_and_grad alternately: the ratio is the median of per-round ratios
        pr = tm.paired_rounds(lambda: jax.block_until_ready(forward[0](gains)),
                              lambda: jax.block_until_ready(vg(gains)), repeats + 2)
        out.update(forward_s=pr["a_median_s"], value_and_grad_s=pr["b_median_s"], forward_compile_s=forward[1],
                   ratio=pr["ratio_b_over_a"], forward_memory_bytes=wl.memory_bytes(forward[0]))
    return out


def forward_loss(batch, steps):
    """(compiled, compile seconds) of the plain forward of the tuning loss (the denominator)."""
    loss, gains = wl.tuning_loss(wl.make_work(batch, steps), jnp.float32)
    return tm.compile_jax(jax.jit(loss), (gains,))


def sqrt_segment(steps: int) -> int:
    """The divisor of `steps` closest to sqrt(steps) (a remainder segment would be compiled as
    one more copy of the step)."""
    divs = [d for d in range(1, steps + 1) if steps % d == 0]
    return min(divs, key=lambda d: (abs(math.log(d) - 0.5 * math.log(steps)), d))


# ----------------------------------------------------------------------------- compile
def compile_rollout(steps) -> float:
    """Trace + lower + compile of the jit boundary of `simulate` (one robot)."""
    from twsbr_jax.sim.simulate import _rollout_jit

    work = wl.make_work(1, steps)
    plant = jax.tree.map(lambda a: jnp.asarray(a[0], jnp.float32), work.plants)
    data = work.data(jnp.float32)._replace(plant=plant)
    t0 = time.perf_counter()
    _rollout_jit.lower(work.cfg, data).compile()
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------- suite
def _strip(d):
    """Drop the private callables (not JSON)."""
    if isinstance(d, dict):
        for k in [k for k in d if isinstance(k, str) and k.startswith("_")]:
            del d[k]
        for v in d.values():
            _strip(v)
    elif isinstance(d, list):
        for v in d:
            _strip(v)


def sizes(quick: bool, tiny: bool = False) -> dict:
    """Problem sizes: full, quick (under 3 minutes) or tiny (the tests' smoke run)."""
    if tiny:
        return dict(batch=8, steps=40, reps=1, py_steps=20, batches=[1, 4], sweep_steps=20, gbatch=2,
                    horizons=[20, 40], timed={40}, mc_samples=[])
    if quick:
        return dict(batch=HEADLINE_BATCH, steps=HEADLINE_STEPS, reps=3, py_steps=100, batches=[1, 256, 4096],
                    sweep_steps=HEADLINE_STEPS, gbatch=256, horizons=[250, 1000], timed={250, 1000},
                    mc_samples=[1024, 8192])
    return dict(batch=HEADLINE_BATCH, steps=HEADLINE_STEPS, reps=5, py_steps=400,
                batches=[1, 16, 256, 1024, 4096, 16384, 65536], sweep_steps=1000, gbatch=256,
                horizons=[250, 500, 1000, 2000, 4000], timed={500, 2000}, other_gbatches=[64, 1024],
                mc_samples=[1024, 4096, 16384, 65536])


def run_suite(quick: bool = True, tiny: bool = False) -> dict:
    t_start = time.perf_counter()
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)  # float64 sweep; float32 paths cast explicitly
    sz = sizes(quick, tiny)
    reps = sz["reps"]
    steps = sz["steps"]
    HEADLINE_BATCH = sz["batch"]
    env = environment()
    res = {"environment": env, "quick": quick}
    n_dev = wl.device_count()

    _log("numba compile / warm-up")
    ns.simulate(*numba_args(wl.make_work(2, 10)))
    _log(f"headline: JAX float32, {HEADLINE_BATCH} robots x {steps} steps, {n_dev} devices")
    jx = jax_throughput(HEADLINE_BATCH, steps, jnp.float32, reps)
    _log(f"  {jx['value'] / 1e6:.2f} M steps/s")
    nb = numba_throughput(HEADLINE_BATCH, steps, reps)
    _log(f"  numba {nb['value'] / 1e6:.2f} M steps/s")
    py = python_throughput(sz["py_steps"], max(1, reps - 1))
    _log(f"  python {py['value'] / 1e6:.4f} M steps/s")
    one_dev = None
    if n_dev > 1:
        one_dev = jax_throughput(HEADLINE_BATCH, steps, jnp.float32, reps, n_dev=1)
        _log(f"  JAX 1 device {one_dev['value'] / 1e6:.2f} M steps/s")
    # The machine may be shared: time JAX and numba alternately and take the median of the
    # per-round ratios (each figure is also the median of its own rounds).
    pr = tm.paired_rounds(jx["_call"], nb["_call"], reps + 2)
    tj, tn = pr["a_median_s"], pr["b_median_s"]
    jx["value"], nb["value"] = HEADLINE_BATCH * steps / tj, HEADLINE_BATCH * steps / tn
    jx["paired_rounds_s"] = nb["paired_rounds_s"] = pr["rounds_s"]
    jx["ratio_to_numba"] = pr["ratio_b_over_a"]
    _log(f"  paired: JAX {jx['value'] / 1e6:.2f}, numba {nb['value'] / 1e6:.2f} M steps/s, "
         f"median ratio {jx['ratio_to_numba']:.2f}")
    res["jax_steps_per_second"] = jx
    res["numba_steps_per_second"] = nb
    res["python_steps_per_second"] = py
    res["jax_one_device_steps_per_second"] = one_dev

    # throughput against batch size
    batches, sweep_steps = sz["batches"], sz["sweep_steps"]
    sweep = {"batches": batches, "horizon_steps": sweep_steps, "jax_float32": [], "jax_float64": [], "numba_float64": [],
             "python_float64": py["value"]}
    for b in batches:
        if (b, sweep_steps) == (HEADLINE_BATCH, steps):
            r32 = jx  # the headline point itself
        else:
            r32 = jax_throughput(b, sweep_steps, jnp.float32, max(1, reps - 1))
        r64 = jax_throughput(b, sweep_steps, jnp.float64, max(1, reps - 1))
        rn = nb if (b, sweep_steps) == (HEADLINE_BATCH, steps) else numba_throughput(b, sweep_steps, max(1, reps - 1))
        sweep["jax_float32"].append(r32["value"])
        sweep["jax_float64"].append(r64["value"])
        sweep["numba_float64"].append(rn["value"])
        _log(f"batch {b}: JAX f32 {r32['value'] / 1e6:.2f}, f64 {r64['value'] / 1e6:.2f}, numba {rn['value'] / 1e6:.2f} M steps/s")
    res["throughput_vs_batch"] = sweep

    # gradients: time ratio and memory against the horizon, with and without checkpointing
    gbatch, horizons, timed = sz["gbatch"], sz["horizons"], sz["timed"]
    modes = (("plain", lambda n: 0), ("per_step", lambda n: 1), ("checkpointed", sqrt_segment))
    grad = {"batch": gbatch, "horizons": horizons, "plain": [], "per_step": [], "checkpointed": []}
    for n in horizons:
        fwd = forward_loss(gbatch, n) if n in timed else None
        for key, seg in modes:
            if key == "per_step" and quick and n not in timed:
                continue  # (quick: per-step checkpointing only where it is timed)
            g = grad_point(gbatch, n, seg(n), reps, forward=fwd)
            grad[key].append(g)
            _log(f"grad horizon {n} checkpoint {seg(n)}: memory {g['grad_memory_bytes'] / 1e6:.1f} MB"
                 + (f", value_and_grad / forward {g['ratio']:.2f}" if "ratio" in g else ""))
    res["gradient"] = grad
    cands = [g for k, _ in modes for g in grad[k] if "ratio" in g and g["horizon_steps"] == max(timed)]
    best = min(cands, key=lambda g: g["ratio"])
    res["grad_over_forward"] = {
        "value": best["ratio"], "batch": gbatch, "horizon_steps": best["horizon_steps"], "dtype": "float32",
        "device": _device(1) + ", one jit, no sharding", "checkpoint": best["checkpoint"],
        "forward_s": best["forward_s"], "value_and_grad_s": best["value_and_grad_s"],
        "all_modes": {str(g["checkpoint"]): g["ratio"] for g in cands},
    }

    # the same ratio at other batch sizes (per-step checkpointing, the longest timed horizon):
    # XLA:CPU launches one kernel per fusion, so small batches pay more per robot in the
    # backward pass, whose step has about three times the kernels of a forward step
    n = max(timed)
    keys = ("ratio", "checkpoint", "horizon_steps", "forward_s", "value_and_grad_s")
    vs_batch = {str(gbatch): {k: g[k] for k in keys} for g in grad["per_step"] if g["horizon_steps"] == n and "ratio" in g}
    for b in sz.get("other_gbatches", []):
        g = grad_point(b, n, 1, reps, forward=forward_loss(b, n))
        vs_batch[str(b)] = {k: g[k] for k in keys}
        _log(f"grad batch {b}, horizon {n}, checkpoint 1: value_and_grad / forward {g['ratio']:.2f}")
    res["grad_over_forward_vs_batch"] = vs_batch

    # Monte Carlo wall time and peak memory against the sample count (montecarlo_scale.py: a
    # fresh process per count, so that each peak resident memory is its own)
    if sz["mc_samples"]:
        from . import montecarlo_scale

        res["montecarlo_vs_samples"] = rows = montecarlo_scale.measure(sz["mc_samples"])
        for r in rows:
            _log(f"Monte Carlo {r['samples']} samples: {r['wall_seconds']:.2f} s, {r['samples_per_second']:.0f} samples/s, "
                 f"peak {r['peak_rss_MiB']:.0f} MiB")

    # compile time of each public entry point (the batched forward and the gradient were
    # compiled above: their measured compile times are reused)
    ct = {"rollout (simulate), 1 robot": compile_rollout(steps),
          f"batched forward, {HEADLINE_BATCH} robots, {n_dev} devices": jx["compile_s"]}
    for key, _ in modes:
        g = [x for x in grad[key] if x["horizon_steps"] == max(timed)][0]
        ct[f"value_and_grad of a tuning loss, {gbatch} robots, checkpoint={g['checkpoint']}"] = g["grad_compile_s"]
    ct[f"tuning loss forward, {gbatch} robots"] = g["forward_compile_s"]
    for k, v in ct.items():
        _log(f"compile {k}: {v:.2f} s")
    worst = max(ct, key=ct.get)
    res["compile_seconds"] = {"value": ct[worst], "batch": HEADLINE_BATCH, "horizon_steps": steps, "dtype": "float32",
                              "device": _device(n_dev), "entry_point": worst, "details": ct}
    res["total_seconds"] = time.perf_counter() - t_start
    _strip(res)
    _log(f"done in {res['total_seconds']:.0f} s")
    return res
