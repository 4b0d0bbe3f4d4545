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

# Robots per device are always a multiple of this, and more than ROBOT_BLOCK of them run as a
# loop over blocks of exactly ROBOT_BLOCK robots (`map_robots`). Together the two make a sample's
# result independent of the chunk, the device count and the batch it runs in, with XLA:CPU's
# fused multiply-adds on (host.py). XLA:CPU vectorizes the batch axis (16 float32 lanes with
# AVX-512) and runs a remainder that does not fill a vector with other code; and a rollout loop
# of few enough bytes is compiled into one function, where LLVM forms fused multiply-adds in
# other places than in a loop whose kernels are launched one by one. Measured on the 2-core
# AVX-512 machine (realistic profile, 0.5 s, FMAs on, tests/mc_worker.py): per-device batches of
# 16, 32, 48, 64, 128, 512 and 1024 agree bit for bit, while 8 (half a vector) and 2048 or 4096
# in one block (past the one-function threshold) differed in the last float32 bit of up to 3430
# of 4096 samples. Since a control period's integration steps are a loop of their own (sim/scan.py,
# 2026-12-22), 2048 robots in one block agree with blocks of 256 (measured, realistic and ideal
# experiments of tests/mc_worker.py): the integration's loop stays under the threshold. The
# blocks stay, as the guard for a step loop that does not.
MIN_LOCAL_BATCH = 16
ROBOT_BLOCK = 256


def local_batch(n: int) -> int:
    """`n` robots per device rounded up to what runs whole: a multiple of MIN_LOCAL_BATCH, and
    of ROBOT_BLOCK beyond one block."""
    quantum = MIN_LOCAL_BATCH if n <= ROBOT_BLOCK else ROBOT_BLOCK
    return -(-max(n, 1) // quantum) * quantum


def padded_batch(n: int, n_devices: int) -> int:
    """The program batch for `n` robots over `n_devices` devices: `local_batch` robots on each."""
    return local_batch(-(-n // n_devices)) * n_devices


def map_robots(fn, xs, block: int | None = None):
    """`jax.vmap(fn)(xs)` over the leading axis of `xs` (a pytree; one device's robots, a count
    that `local_batch` returns), run as a loop over blocks of `block` (default ROBOT_BLOCK)
    robots when there are more: every robot is then computed by the same compiled block,
    whatever the batch."""
    block = ROBOT_BLOCK if block is None else block
    n = jax.tree.leaves(xs)[0].shape[0]
    if n <= block:
        return jax.vmap(fn)(xs)
    if n % block:
        raise ValueError(f"{n} robots per device is not a whole number of blocks of {block}")
    blocks = jax.tree.map(lambda a: a.reshape((n // block, block) + a.shape[1:]), xs)
    out = jax.lax.map(jax.vmap(fn), blocks)
    return jax.tree.map(lambda a: a.reshape((n,) + a.shape[2:]), out)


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
    device, and to a power-of-two local batch so that a few program shapes serve every call
    (whole blocks of ROBOT_BLOCK beyond one: both are powers of two)."""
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
