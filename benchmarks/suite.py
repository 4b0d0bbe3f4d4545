"""The benchmark suite: every figure of bench.json, measured in one process, side by side.

    results = run_suite(quick=True)        # or quick=False for the full sizes

Headline figures (docs/performance.md keys), each {"value", "batch", "horizon_steps", "dtype",
"device", ...}:
- jax_steps_per_second: forward robot-steps per second, float32, 4096 robots, figure eight,
  full simulator, all host devices (one per core), blocks of 256 robots per device
  (`montecarlo.programs.ROBOT_BLOCK`, as the Monte Carlo sweep runs them);
  jax_f64_steps_per_second: the same in float64.
- native_f32_steps_per_second / native_f64_steps_per_second: the same work in hand-vectorized C
  (twsbr_jax.benchmarks.native_sim), threads over chunks; {"value": None, "skipped": reason}
  without a C compiler.
- numba_steps_per_second (float64) / python_steps_per_second: the same work
  (twsbr_jax.benchmarks.numba_sim).
- headline_ratios: throughput ratios of two implementations at the same dtype, timed in the same
  interleaved rounds (JAX f32 / native f32, JAX f64 / numba f64, JAX f64 / native f64, native
  f64 / numba f64).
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

from . import native_sim as nat
from . import numba_sim as ns
from . import timing as tm
from . import workload as wl
from twsbr_jax.montecarlo.programs import ROBOT_BLOCK

HEADLINE_BATCH = 4096
HEADLINE_STEPS = 2000
CHUNK = ROBOT_BLOCK  # robots per block on each device, as the Monte Carlo sweep runs them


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
def jax_throughput(batch, steps, dtype, repeats, n_dev=None, chunk=CHUNK, hardware=None) -> dict:
    n_dev = wl.device_count() if n_dev is None else n_dev
    work = wl.make_work(batch, steps, hardware=hardware)
    fn, args = wl.jax_forward(work, dtype, n_dev=n_dev, chunk=chunk)
    compiled, comp_s = tm.compile_jax(fn, args)
    r = tm.time_jax(compiled, args, repeats)
    out = compiled(*args)
    status = np.asarray(out[1])[:batch]
    mpe = np.asarray(out[0], np.float64)[:batch]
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
        "_result": (mpe, status),
    }


def numba_args(work: wl.Work, dtype=jnp.float64):
    """The baselines' arguments; the initial state as the JAX rollout computes it in `dtype`."""
    pl, nom, gains, amp, per, dist = ns.pack(work.plants, work.cp, work.reference, work.disturbance)
    x0 = initial_x0(work, dtype)
    return pl, nom, gains, x0, amp, per, dist, work.cfg.dt, work.cfg.steps


def initial_x0(work: wl.Work, dtype=jnp.float64):
    return np.array([float(v) for v in work.data(dtype).x0])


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


def native_throughput(build, dtype, batch, steps, repeats, chunk=nat.DEFAULT_CHUNK) -> dict:
    """The hand-vectorized C baseline at `dtype`; without a compiler (`build` a NativeUnavailable)
    an entry with value None and the one-line reason."""
    name = jnp.dtype(dtype).name
    if isinstance(build, nat.NativeUnavailable):
        return {"value": None, "skipped": build.reason, "batch": batch, "horizon_steps": steps, "dtype": name,
                "device": None}
    args = numba_args(wl.make_work(batch, steps), dtype)
    threads = nat.usable_threads() if build.openmp else 1
    call = lambda: nat.simulate(build, dtype, *args, threads=threads, chunk=chunk)  # noqa: E731
    r = tm.time_runs(call, repeats)
    return {
        "value": batch * steps / r["median_s"],
        "batch": batch,
        "horizon_steps": steps,
        "dtype": name,
        "device": f"cpu, C (OpenMP, {threads} threads)" if build.openmp else "cpu, C, 1 thread",
        "compiler": build.compiler_version,
        "flags": " ".join(build.flags),
        "note": build.note,
        "chunk": min(chunk, batch),
        "timing": r,
        "_call": call,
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


# The headline ratios: (name, numerator entry, denominator entry, dtype), each the throughput of
# the first over the second, measured in the same rounds.
RATIOS = (
    ("jax_f32_over_native_f32", "JAX f32 / native f32", "jax_f32", "native_f32", "float32"),
    ("jax_f64_over_numba_f64", "JAX f64 / numba f64", "jax_f64", "numba_f64", "float64"),
    ("jax_f64_over_native_f64", "JAX f64 / native f64", "jax_f64", "native_f64", "float64"),
    ("native_f64_over_numba_f64", "native f64 / numba f64", "native_f64", "numba_f64", "float64"),
)
# bench.json keys of the entries named in RATIOS
ENTRY_KEYS = {"jax_f32": "jax_steps_per_second", "jax_f64": "jax_f64_steps_per_second",
              "numba_f64": "numba_steps_per_second", "native_f32": "native_f32_steps_per_second",
              "native_f64": "native_f64_steps_per_second"}


def headline_ratios(rounds_s: list, entries: dict) -> dict:
    """Every same-dtype ratio of RATIOS whose two entries were timed (value None otherwise, with
    the reason), from the interleaved rounds."""
    out = {}
    for key, name, num, den, dtype in RATIOS:
        r = {"name": name, "dtype": dtype, "numerator": ENTRY_KEYS[num], "denominator": ENTRY_KEYS[den],
             "rounds": len(rounds_s)}
        if num in entries and den in entries:
            if not entries[num]["dtype"] == entries[den]["dtype"] == dtype:
                raise ValueError(f"{name}: {entries[num]['dtype']} against {entries[den]['dtype']}, not {dtype} for both")
            r.update(tm.round_ratio(rounds_s, num, den))
        else:
            r.update(value=None, skipped="native baseline not built")
        out[key] = r
    return out


def native_agreement(jx32, jx64, nat32, nat64) -> dict:
    """How far the native baseline's results at the headline are from JAX's at each dtype: the
    largest difference of the per-robot max position error (the figure the JAX bench program
    returns) over the largest such error, and whether every status is the same. Not a test
    (tests/test_native.py is): a sanity check written beside every measurement."""
    out = {}
    for name, j, c in (("float32", jx32, nat32), ("float64", jx64, nat64)):
        mpe_j, st_j = j["_result"]
        _, st_c, met_c = c["_call"]()
        mpe_c = met_c[:, 0].astype(np.float64)
        out[name] = {"max_diff_over_largest": float(np.max(np.abs(mpe_c - mpe_j)) / np.max(np.abs(mpe_j))),
                     "statuses_equal": bool(np.array_equal(st_c, st_j))}
    return out


# ----------------------------------------------------------------------------- gradients
def grad_point(batch, steps, checkpoint, repeats, forward=None, hardware=None) -> dict:
    """Compile value_and_grad of the tuning loss with RolloutConfig.checkpoint = `checkpoint`;
    memory always, time (and its ratio to the plain forward `forward` = (compiled, args)) when
    `forward` is given."""
    work = wl.make_work(batch, steps, checkpoint=checkpoint, hardware=hardware)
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


def forward_loss(batch, steps, hardware=None):
    """(compiled, compile seconds) of the plain forward of the tuning loss (the denominator)."""
    loss, gains = wl.tuning_loss(wl.make_work(batch, steps, hardware=hardware), jnp.float32)
    return tm.compile_jax(jax.jit(loss), (gains,))


def hardware_cost(batch, steps, repeats, gbatch, gsteps) -> dict:
    """The paper robot's realistic hardware profile (200 Hz control, 5 ms delay, DC motors,
    encoders, IMU with noise, estimator) against the ideal robot on the same figure-eight work,
    float32, all devices: the forward time of each over the same robot-steps (integration
    steps), timed in alternate rounds, and value_and_grad / forward of the tuning loss for each
    (one device, per-step checkpointing). The ideal programs are compiled and timed here again,
    beside the headline's, so that both sides of each ratio come from the same rounds."""
    from twsbr_jax.model import hardware as hwm

    real = hwm.realistic("paper")
    ideal_fwd = jax_throughput(batch, steps, jnp.float32, 1)
    real_fwd = jax_throughput(batch, steps, jnp.float32, 1, hardware=real)
    pr = tm.paired_rounds(ideal_fwd["_call"], real_fwd["_call"], repeats + 2)
    out = {"batch": batch, "horizon_steps": steps, "dtype": "float32", "device": ideal_fwd["device"],
           "forward_time_ratio": pr["ratio_b_over_a"], "ideal_forward_s": pr["a_median_s"],
           "realistic_forward_s": pr["b_median_s"], "realistic_all_ok": real_fwd["all_ok"],
           "realistic_compile_s": real_fwd["compile_s"]}
    grads = {}
    for name, hw in (("ideal", None), ("realistic", real)):
        g = grad_point(gbatch, gsteps, 1, repeats, forward=forward_loss(gbatch, gsteps, hardware=hw), hardware=hw)
        grads[name] = {k: g[k] for k in ("ratio", "forward_s", "value_and_grad_s", "grad_compile_s")}
    out["gradient"] = {"batch": gbatch, "horizon_steps": gsteps, "checkpoint": 1, **grads,
                       "ratio_growth": grads["realistic"]["ratio"] / grads["ideal"]["ratio"]}
    return out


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
    _log("native baseline: build (or cache)")
    build = nat.build()
    _log(f"  {build.reason}" if isinstance(build, nat.NativeUnavailable)
         else f"  {build.compiler_version}: {' '.join(build.flags)}{'; ' + build.note if build.note else ''}")
    _log(f"headline: JAX float32 and float64, {HEADLINE_BATCH} robots x {steps} steps, {n_dev} devices")
    jx = jax_throughput(HEADLINE_BATCH, steps, jnp.float32, reps)
    _log(f"  JAX f32 {jx['value'] / 1e6:.2f} M steps/s")
    jx64 = jax_throughput(HEADLINE_BATCH, steps, jnp.float64, reps)
    _log(f"  JAX f64 {jx64['value'] / 1e6:.2f} M steps/s")
    nb = numba_throughput(HEADLINE_BATCH, steps, reps)
    _log(f"  numba f64 {nb['value'] / 1e6:.2f} M steps/s")
    nat32 = native_throughput(build, jnp.float32, HEADLINE_BATCH, steps, reps)
    nat64 = native_throughput(build, jnp.float64, HEADLINE_BATCH, steps, reps)
    if nat32["value"] is not None:
        _log(f"  native f32 {nat32['value'] / 1e6:.2f}, f64 {nat64['value'] / 1e6:.2f} M steps/s")
        res["native_agreement"] = native_agreement(jx, jx64, nat32, nat64)
    py = python_throughput(sz["py_steps"], max(1, reps - 1))
    _log(f"  python {py['value'] / 1e6:.4f} M steps/s")
    one_dev = None
    if n_dev > 1:
        one_dev = jax_throughput(HEADLINE_BATCH, steps, jnp.float32, reps, n_dev=1)
        _log(f"  JAX 1 device {one_dev['value'] / 1e6:.2f} M steps/s")
    # The machine may be shared: every implementation is timed once per round, in turn, and a
    # ratio is the median of its per-round ratios (each figure is also the median of its rounds).
    # Ratios compare one dtype only: float32 against float64 would mix the precision's own factor
    # (about 2x: half the vector lanes) into the implementation's.
    entries = {"jax_f32": jx, "jax_f64": jx64, "numba_f64": nb}
    if nat32["value"] is not None:
        entries.update(native_f32=nat32, native_f64=nat64)
    rounds = tm.interleaved_rounds({k: e["_call"] for k, e in entries.items()}, reps + 2)
    for k, e in entries.items():
        e["value"] = HEADLINE_BATCH * steps / rounds["median_s"][k]
        e["interleaved_rounds_s"] = [r[k] for r in rounds["rounds_s"]]
    res["headline_ratios"] = ratios = headline_ratios(rounds["rounds_s"], entries)
    _log("  interleaved: " + ", ".join(f"{k} {e['value'] / 1e6:.2f}" for k, e in entries.items()) + " M steps/s")
    _log("  ratios: " + ", ".join(f"{r['name']} {r['value']:.2f}" for r in ratios.values() if r["value"] is not None))
    res["jax_steps_per_second"] = jx
    res["jax_f64_steps_per_second"] = jx64
    res["numba_steps_per_second"] = nb
    res["native_f32_steps_per_second"] = nat32
    res["native_f64_steps_per_second"] = nat64
    res["python_steps_per_second"] = py
    res["jax_one_device_steps_per_second"] = one_dev

    # throughput against batch size
    batches, sweep_steps = sz["batches"], sz["sweep_steps"]
    sweep = {"batches": batches, "horizon_steps": sweep_steps, "jax_float32": [], "jax_float64": [], "numba_float64": [],
             "native_float32": [], "native_float64": [], "python_float64": py["value"]}
    headline = {jnp.float32: (jx, nat32), jnp.float64: (jx64, nat64)}
    for b in batches:
        at_headline = (b, sweep_steps) == (HEADLINE_BATCH, steps)
        for dt in (jnp.float32, jnp.float64):
            key = jnp.dtype(dt).name
            rj, rc = headline[dt] if at_headline else (jax_throughput(b, sweep_steps, dt, max(1, reps - 1)),
                                                       native_throughput(build, dt, b, sweep_steps, max(1, reps - 1)))
            sweep[f"jax_{key}"].append(rj["value"])
            sweep[f"native_{key}"].append(rc["value"])
        rn = nb if at_headline else numba_throughput(b, sweep_steps, max(1, reps - 1))
        sweep["numba_float64"].append(rn["value"])
        nat_txt = "" if sweep["native_float32"][-1] is None else (
            f", native f32 {sweep['native_float32'][-1] / 1e6:.2f}, f64 {sweep['native_float64'][-1] / 1e6:.2f}")
        _log(f"batch {b}: JAX f32 {sweep['jax_float32'][-1] / 1e6:.2f}, f64 {sweep['jax_float64'][-1] / 1e6:.2f}, "
             f"numba {rn['value'] / 1e6:.2f}{nat_txt} M steps/s")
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

    # The realistic hardware profile's cost against the ideal robot (forward and gradient)
    hwc = hardware_cost(HEADLINE_BATCH, steps, reps, gbatch, max(timed))
    res["hardware_cost"] = hwc
    _log(f"realistic hardware: forward time / ideal's {hwc['forward_time_ratio']:.2f}, value_and_grad / forward "
         f"{hwc['gradient']['realistic']['ratio']:.2f} against the ideal's {hwc['gradient']['ideal']['ratio']:.2f} "
         f"(x{hwc['gradient']['ratio_growth']:.2f})")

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
