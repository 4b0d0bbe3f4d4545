"""The Monte Carlo sweep: many uncertain robots, reproducible, on every device.

The sweep is one compiled program per (experiment, device set, chunk size): `shard_map` over a
1-D mesh of all `jax.devices()` (axis "samples") of a `vmap` over sample ids of
sample -> rollout -> per-robot metrics. Each device derives its own ids from the chunk start, so
the only inputs are replicated scalars: the same code runs on one device, on several host
devices and on several processes joined by `jax.distributed` (then `jax.devices()` spans every
process; results are gathered with `multihost_utils.process_allgather`).

Guarantees:
- sample i is drawn from `fold_in(key(seed), i)` (see `uncertainty`) and simulated on its own, so
  its metrics do not depend on the sample count, the chunk size or the device count (the tests
  check bit-identity);
- memory is bounded by the chunk: only per-sample metrics and sampled values come back; full
  trajectories only for the ids asked for (`trajectories`, `replay`);
- a bad sample (invalid parameters, a fall, a non-finite state) gets its status and never
  touches the others (see `sim.scan`).

Multi-process (e.g. two processes on one machine, or one per host):

    twsbr montecarlo ... --coordinator 10.0.0.1:4711 --num-processes 2 --process-id 0
    twsbr montecarlo ... --coordinator 10.0.0.1:4711 --num-processes 2 --process-id 1

or, from Python, `init_distributed(coordinator, num_processes, process_id)` before anything
else touches JAX. Every process runs the same sweep; process 0 writes the results.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from twsbr_jax.montecarlo.experiment import Experiment, one_metrics, override_table
from twsbr_jax.montecarlo.programs import (
    AXIS, DEFAULT_CHUNK_PER_DEVICE, check_seed, compile_cached, device_mesh, map_robots, padded_batch, replicated, to_host,
)


def sweep_program(exp: Experiment, mesh: Mesh, chunk: int):
    n_local = chunk // mesh.size

    def local(data, seed, start, table):
        ids = start + jax.lax.axis_index(AXIS).astype(jnp.int32) * n_local + jnp.arange(n_local, dtype=jnp.int32)
        metrics, sampled = map_robots(lambda i: one_metrics(exp, data, seed, i, table), ids)
        return ids, metrics, sampled

    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=P(), out_specs=P(AXIS), check_vma=False))


def chunk_size(samples: int, n_devices: int, chunk: int | None = None) -> int:
    """The chunk actually used: no bigger than needed, rounded up per device (`padded_batch`)."""
    if chunk is None:
        chunk = DEFAULT_CHUNK_PER_DEVICE * n_devices
    if isinstance(chunk, bool) or not (isinstance(chunk, (int, np.integer)) and chunk > 0):
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    return padded_batch(min(int(chunk), samples), n_devices)


class SweepResult(NamedTuple):
    """Per-sample arrays and run facts of one sweep.

    samples: dict of numpy arrays, each (n,): sample_id, status, every metric of
        `sim.scan.summarize` (metrics.json names), every Params field, and the randomized
        disturbance / initial-state quantities.
    """

    samples: dict
    seed: int
    n: int
    chunk: int
    n_devices: int
    compile_seconds: float
    wall_seconds: float
    samples_per_second: float
    steps_per_second: float


def run_sweep(
    exp: Experiment,
    samples: int,
    seed: int = 0,
    *,
    chunk: int | None = None,
    devices=None,
    overrides: dict | None = None,
    progress: bool | None = None,
) -> SweepResult:
    """Simulate sample ids 0..samples-1 of `seed`: metrics and sampled values of every sample.

    Args:
        exp: the experiment.
        samples: number of samples (ids 0..samples-1).
        seed: integer in [0, 2^32).
        chunk: samples per compiled call, all devices together (default
            DEFAULT_CHUNK_PER_DEVICE per device); rounded up to a multiple of the device count.
            The last chunk is padded with the following ids, whose results are dropped.
        devices: devices to shard over (default: `jax.devices()`, every process's).
        overrides: {sample_id: {Params field: value}} forced values (see `override_table`).
        progress: show a tqdm bar with samples/s (default: when there are several chunks).

    Returns:
        SweepResult. Compiles once per call (`samples` and `chunk` fix the program).
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples <= 0:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    if samples >= 2**31:
        raise ValueError(f"samples {samples} must be < 2^31 (sample ids are int32)")
    seed = check_seed(seed)
    mesh = device_mesh(devices)
    chunk = chunk_size(samples, mesh.size, chunk)
    n_chunks = -(-samples // chunk)
    data = replicated(mesh, exp.data)
    seed_a = replicated(mesh, np.uint32(seed))
    table = replicated(mesh, override_table(overrides, exp.dtype))
    starts = [replicated(mesh, np.int32(c * chunk)) for c in range(n_chunks)]
    compiled, compile_s = compile_cached(
        ("sweep", exp.cfg, exp.spec, mesh, chunk), lambda: sweep_program(exp, mesh, chunk),
        (data, seed_a, starts[0], table),
    )

    out: dict = {}
    bar = None
    if progress is None:
        progress = n_chunks > 1
    if progress and jax.process_index() == 0:
        from tqdm.auto import tqdm

        bar = tqdm(total=samples, unit="sample", unit_scale=True, desc="montecarlo", smoothing=0.1)

    def collect(c, res):
        ids, metrics, sampled = to_host(res)
        lo, hi = c * chunk, min((c + 1) * chunk, samples)
        keep = hi - lo  # the padding ids (>= samples) are dropped
        if not out:
            out["sample_id"] = np.empty(samples, ids.dtype)
            for k, v in {**metrics, **sampled}.items():
                out[k] = np.empty((samples,) + v.shape[1:], v.dtype)
        out["sample_id"][lo:hi] = ids[:keep]
        for k, v in {**metrics, **sampled}.items():
            out[k][lo:hi] = v[:keep]
        if bar is not None:
            bar.update(keep)

    t0 = time.perf_counter()
    pending = None
    for c in range(n_chunks):
        res = compiled(data, seed_a, starts[c], table)  # dispatched asynchronously
        if pending is not None:
            collect(*pending)
        pending = (c, res)
    collect(*pending)
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    # Order the columns: ids and status first, then metrics, then sampled values.
    ordered = {"sample_id": out.pop("sample_id"), "status": out.pop("status")}
    ordered.update(out)
    return SweepResult(
        ordered, seed, samples, chunk, mesh.size, compile_s, wall, samples / wall, samples * exp.robot_steps / wall
    )


