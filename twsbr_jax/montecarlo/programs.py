"""The machinery the sweep, replay and gradient programs share: the device mesh, replicated
inputs, results back on the host (gathered across processes), padded id batches, and a cache of
compiled programs keyed by what fixes them.
"""

from __future__ import annotations

import time

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "samples"

# Robots per device and chunk. Measured on the 2-core CI machine (benchmarks/montecarlo_scale.py
# --samples 16384 --chunks 512 1024 2048 4096; 5 s set-point, float32, 2 host devices):
# 8.3, 7.1, 8.2, 8.4 M robot-steps/s, i.e. flat within the machine's noise from 512 up; 2048 is
# in the flat region and still gives a progress update every ~2.5 s on long horizons.
DEFAULT_CHUNK_PER_DEVICE = 2048

# Robots per device are always a multiple of this. XLA:CPU vectorizes the batch axis (8 float32
# lanes here) and runs a remainder that does not fill a vector with scalar code, whose last bits
# differ: measured on the 2-core AVX-512 machine, per-device batches 1 and 9 (and only samples in
# the scalar remainder) differ from a batch of 2048, while 8, 16, 48, 80, 512, 1024 agree bit for
# bit. Multiples of 8 make every sample's result independent of the chunk and the device count.
MIN_LOCAL_BATCH = 8


def init_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join a multi-process run (call before anything else touches JAX).

    On the CPU, cross-process collectives need gloo; the setting is harmless on accelerators.
    Afterwards `jax.devices()` lists every process's devices and `run_sweep` shards over all.
    """
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)


def device_mesh(devices=None) -> Mesh:
    """A 1-D mesh (axis "samples") over `devices` (default: every device of every process)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.array(devices), (AXIS,))


def replicated(mesh: Mesh, tree):
    return jax.device_put(tree, NamedSharding(mesh, P()))


def to_host(tree):
    """Global arrays as numpy on every process (an all-gather when they span processes)."""

    def get(a):
        if getattr(a, "is_fully_addressable", True):
            return np.asarray(a)
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(a, tiled=True))

    return jax.tree.map(get, tree)


def padded_ids(ids: list[int], n_devices: int) -> np.ndarray:
    """ids padded (with the last id) to a multiple of the device count, >= MIN_LOCAL_BATCH per
    device, and to a power-of-two local batch so that a few program shapes serve every call."""
    local = max(MIN_LOCAL_BATCH, -(-len(ids) // n_devices))
    local = 1 << (local - 1).bit_length()
    n = local * n_devices
    return np.array(ids + [ids[-1]] * (n - len(ids)), np.int32)


# Compiled programs, keyed by what fixes them (static config, mesh, shapes): a second sweep,
# replay or gradient call with the same experiment reuses them instead of recompiling.
_COMPILED: dict = {}
_MAX_COMPILED = 32


def compile_cached(key, build, args):
    """(compiled program, seconds spent compiling: 0 when cached)."""
    leaves, tree = jax.tree.flatten(args)
    full = (key, tree, tuple((np.shape(x), np.dtype(getattr(x, 'dtype', None) or np.result_type(x))) for x in leaves))
    if full in _COMPILED:
        return _COMPILED[full], 0.0
    t0 = time.perf_counter()
    compiled = build().lower(*args).compile()
    if len(_COMPILED) >= _MAX_COMPILED:
        _COMPILED.pop(next(iter(_COMPILED)))
    _COMPILED[full] = compiled
    return compiled, time.perf_counter() - t0


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise ValueError(f"seed {seed!r} must be an integer in [0, 2^32)")
    return int(seed)
