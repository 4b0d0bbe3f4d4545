"""Monte Carlo robustness sweeps: many uncertain robots, reproducible, on every device.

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
  touches the others (see `rollout`).

Multi-process (e.g. two processes on one machine, or one per host):

    twsbr montecarlo ... --coordinator 10.0.0.1:4711 --num-processes 2 --process-id 0
    twsbr montecarlo ... --coordinator 10.0.0.1:4711 --num-processes 2 --process-id 1

or, from Python, `init_distributed(coordinator, num_processes, process_id)` before anything
else touches JAX. Every process runs the same sweep; process 0 writes the results.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from . import controller as ctl
from . import uncertainty as unc
from .disturbances import Disturbance
from .integrators import State
from .params import Params, field_names
from .rollout import (
    FELL,
    INVALID,
    NONFINITE,
    OK,
    STATUS_NAMES,
    RolloutConfig,
    cast_floats,
    check_reference,
    initial_state,
    rollout,
    summarize,
    trajectory_arrays,
)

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

# Fixed size of the per-sample override table (poisoning, what-if studies): a fixed shape keeps
# one compiled program whether or not overrides are used.
MAX_OVERRIDES = 16

# The id of the undrawn centre robot in `trajectories`.
NOMINAL = -1


def init_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join a multi-process run (call before anything else touches JAX).

    On the CPU, cross-process collectives need gloo; the setting is harmless on accelerators.
    Afterwards `jax.devices()` lists every process's devices and `run_sweep` shards over all.
    """
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)


# ------------------------------------------------------------------ experiment
@dataclasses.dataclass(frozen=True)
class Experiment:
    """Everything a sweep needs but the seed and the sample ids.

    Attributes:
        cfg: the static rollout configuration (metrics only: save_every = 0).
        spec: the uncertainty specification.
        plant: the centre of the sampled robots [SI]; the controller keeps `cp.nominal`.
        cp: controller parameters (nominal model, gains).
        reference: the reference to track.
        disturbance: the base disturbance (after the spec's fixed replacements).
        x0: the nominal initial state.
        dtype: simulation float dtype.
        name: a label (the scenario name).
    """

    cfg: RolloutConfig
    spec: unc.UncertaintySpec
    plant: Params
    cp: ctl.ControllerParams
    reference: Any
    disturbance: Disturbance
    x0: State
    dtype: Any = jnp.float32
    name: str = ""

    @property
    def data(self):
        """The numeric inputs of the compiled programs, as host numpy leaves."""
        tree = (self.plant, self.cp, self.reference, self.disturbance, self.x0)
        return jax.tree.map(np.asarray, cast_floats(tree, self.dtype))

    @property
    def robot_steps(self) -> int:
        """Integration steps per robot."""
        return self.cfg.steps * self.cfg.substeps


def make_experiment(
    plant: Params,
    reference,
    *,
    spec: unc.UncertaintySpec | None = None,
    nominal: Params | None = None,
    gains: ctl.Gains | None = None,
    kind: str = "paper",
    mode: str = "underactuated",
    switching: str = "sat",
    lean_feedforward: bool = True,
    disturbance: Disturbance | None = None,
    duration: float = 10.0,
    dt: float = 1e-3,
    alpha0: float = 0.0,
    settle_time: float = 5.0,
    fall_angle: float = 1.0,
    integrator: str = "rk4",
    dtype=jnp.float32,
    name: str = "",
) -> Experiment:
    """Build an Experiment (the arguments mirror `rollout.simulate`).

    Args:
        plant: centre of the sampled plants; nominal: the controller's model (default: plant).
        spec: what is uncertain (default: `UncertaintySpec.default(0.2)`).
        duration [s], dt [s]: horizon and step; alpha0 [rad]: initial tilt offset.
    """
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True) first")
    spec = unc.UncertaintySpec.default(0.2) if spec is None else spec
    nominal = plant if nominal is None else nominal
    ccfg, cp = ctl.make_controller(
        nominal, gains, kind=kind, mode=mode, switching=switching, lean_feedforward=lean_feedforward
    )
    check_reference(reference, ccfg)
    base = spec.base_disturbance(Disturbance() if disturbance is None else disturbance)
    steps = int(round(duration / dt))
    if steps < 1:
        raise ValueError(f"duration {duration} s is shorter than one step dt = {dt} s")
    cfg = RolloutConfig(
        steps=steps, dt=dt, integrator=integrator, fall_angle=fall_angle, settle_time=settle_time,
        controller=ccfg, sensor_noise=base.has_noise,
    )
    cp_c, ref_c = cast_floats((cp, reference), dtype)
    x0 = initial_state(ccfg, cp_c.nominal, ref_c, alpha0, dtype)
    return Experiment(cfg, spec, plant, cp, reference, base, x0, dtype, name)


def experiment_from_setup(setup, spec: unc.UncertaintySpec) -> Experiment:
    """An Experiment from the command line's `cli.Setup`."""
    sc = setup.scenario
    return make_experiment(
        setup.plant, sc.reference, spec=spec, nominal=setup.nominal, gains=setup.gains, kind=setup.kind,
        mode=setup.mode, switching=setup.switching, lean_feedforward=setup.lean_feedforward,
        disturbance=setup.disturbance, duration=sc.duration, dt=setup.dt, alpha0=sc.alpha0,
        dtype=setup.dtype, name=sc.name,
    )


# -------------------------------------------------------------------- overrides
def override_table(overrides: dict | None, dtype) -> tuple:
    """{sample_id: {field: value}} as the fixed-size table the programs take.

    Lets a caller force parameter values on chosen samples (e.g. inject a NaN or a negative mass
    to check that one bad sample is contained) without recompiling.
    """
    names = field_names()
    rows = []
    for sid, changes in (overrides or {}).items():
        if not (isinstance(sid, (int, np.integer)) and 0 <= sid < 2**31):
            raise ValueError(f"override sample id {sid!r} must be an integer in [0, 2^31)")
        for field, value in changes.items():
            if field not in names:
                raise ValueError(f"override field {field!r} is not a Params field; fields are {list(names)}")
            rows.append((int(sid), names.index(field), float(value)))
    if len(rows) > MAX_OVERRIDES:
        raise ValueError(f"at most {MAX_OVERRIDES} overrides per sweep, got {len(rows)}")
    ids = np.full(MAX_OVERRIDES, -1, np.int32)
    fields = np.zeros(MAX_OVERRIDES, np.int32)
    vals = np.zeros(MAX_OVERRIDES, np.dtype(dtype))
    for k, (sid, f, v) in enumerate(rows):
        ids[k], fields[k], vals[k] = sid, f, v
    return ids, fields, vals


def _apply_overrides(p: Params, sample_id, table) -> Params:
    ids, fields, vals = table
    hit = ids == sample_id
    changes = {}
    for j, name in enumerate(field_names()):
        sel = hit & (fields == j)
        v = getattr(p, name)
        # Only samples that are hit see a different value; the sum over the table is exact there.
        changes[name] = jnp.where(jnp.any(sel), jnp.sum(jnp.where(sel, vals, 0.0)).astype(v.dtype), v)
    return _with_fields(p, changes)


def _with_fields(p: Params, changes: dict) -> Params:
    """p with some leaves replaced, without validation (values may be tracers or invalid)."""
    leaves = {n: changes.get(n, getattr(p, n)) for n in field_names()}
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(p), [leaves[n] for n in field_names()])


# ---------------------------------------------------------------- the programs
def _draw(exp: Experiment, data, seed, sample_id, table) -> unc.Sample:
    plant, cp, ref, dist, x0 = data
    s = unc.sample_one(exp.spec, unc.sample_key(seed, sample_id), plant, dist, x0)
    return s._replace(params=_apply_overrides(s.params, sample_id, table))


def _one_metrics(exp: Experiment, data, seed, sample_id, table):
    _, cp, ref, _, _ = data
    s = _draw(exp, data, seed, sample_id, table)
    final, _ = rollout(exp.cfg, s.params, cp, ref, s.disturbance, s.x0)
    return summarize(exp.cfg, ref, final), unc.sampled_outputs(s)


def device_mesh(devices=None) -> Mesh:
    """A 1-D mesh (axis "samples") over `devices` (default: every device of every process)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.array(devices), (AXIS,))


def _sweep_program(exp: Experiment, mesh: Mesh, chunk: int):
    n_local = chunk // mesh.size

    def local(data, seed, start, table):
        ids = start + jax.lax.axis_index(AXIS).astype(jnp.int32) * n_local + jnp.arange(n_local, dtype=jnp.int32)
        metrics, sampled = jax.vmap(lambda i: _one_metrics(exp, data, seed, i, table))(ids)
        return ids, metrics, sampled

    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=P(), out_specs=P(AXIS), check_vma=False))


def _replicated(mesh: Mesh, tree):
    return jax.device_put(tree, NamedSharding(mesh, P()))


def _to_host(tree):
    """Global arrays as numpy on every process (an all-gather when they span processes)."""

    def get(a):
        if getattr(a, "is_fully_addressable", True):
            return np.asarray(a)
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(a, tiled=True))

    return jax.tree.map(get, tree)


def chunk_size(samples: int, n_devices: int, chunk: int | None = None) -> int:
    """The chunk actually used: no bigger than needed, MIN_LOCAL_BATCH-multiple per device."""
    if chunk is None:
        chunk = DEFAULT_CHUNK_PER_DEVICE * n_devices
    if isinstance(chunk, bool) or not (isinstance(chunk, (int, np.integer)) and chunk > 0):
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    chunk = min(int(chunk), samples)
    local = -(-chunk // n_devices)
    return -(-local // MIN_LOCAL_BATCH) * MIN_LOCAL_BATCH * n_devices


def _padded_ids(ids: list[int], n_devices: int) -> np.ndarray:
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


def _compile(key, build, args):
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


class SweepResult(NamedTuple):
    """Per-sample arrays and run facts of one sweep.

    samples: dict of numpy arrays, each (n,): sample_id, status, every metric of
        `rollout.summarize` (metrics.json names), every Params field, and the randomized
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


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise ValueError(f"seed {seed!r} must be an integer in [0, 2^32)")
    return int(seed)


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
    seed = _check_seed(seed)
    mesh = device_mesh(devices)
    chunk = chunk_size(samples, mesh.size, chunk)
    n_chunks = -(-samples // chunk)
    data = _replicated(mesh, exp.data)
    seed_a = _replicated(mesh, np.uint32(seed))
    table = _replicated(mesh, override_table(overrides, exp.dtype))
    starts = [_replicated(mesh, np.int32(c * chunk)) for c in range(n_chunks)]
    compiled, compile_s = _compile(
        ("sweep", exp.cfg, exp.spec, mesh, chunk), lambda: _sweep_program(exp, mesh, chunk),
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
        ids, metrics, sampled = _to_host(res)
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


# --------------------------------------------------------- trajectories, replay
def _save_every(steps: int, points: int) -> int:
    """A divisor of `steps` giving about `points` records (at least points / 2)."""
    want = max(1, steps // max(points, 1))
    for d in range(want, 0, -1):
        if steps % d == 0 and steps // d <= 2 * points:
            return d
    return 1 if steps <= 2 * points else want


def _trajectory_program(exp: Experiment, cfg: RolloutConfig, mesh: Mesh):
    def local(data, seed, ids, table):
        def one(i):
            plant, cp, ref, dist, x0 = data
            s = _draw(exp, data, seed, jnp.maximum(i, 0), table)
            # NOMINAL (-1): the centre robot, undrawn (it keeps a drawn sensor-noise seed).
            centre = unc.Sample(
                plant, dist._replace(noise_seed=s.disturbance.noise_seed), x0, jax.tree.map(jnp.zeros_like, s.drawn)
            )
            s = jax.tree.map(lambda a, b: jnp.where(i == NOMINAL, a, b), centre, s)
            final, recs = rollout(cfg, s.params, cp, ref, s.disturbance, s.x0)
            return summarize(cfg, ref, final), recs, s.x0, unc.sampled_outputs(s)

        return jax.vmap(one)(ids)

    return jax.jit(
        jax.shard_map(local, mesh=mesh, in_specs=(P(), P(), P(AXIS), P()), out_specs=P(AXIS), check_vma=False)
    )


def trajectories(
    exp: Experiment,
    seed: int,
    ids,
    *,
    points: int = 500,
    overrides: dict | None = None,
    devices=None,
) -> list[dict]:
    """Full trajectories of the given sample ids (one compiled call on the local devices).

    Args:
        ids: sample ids (any order, repeats allowed); `NOMINAL` (-1) is the undrawn centre robot.
        points: about how many time points to record (a divisor of the step count is used;
            when the step count has none near it, the horizon is cut to a multiple of the
            recording interval, so the trajectory metrics can differ from the sweep's).

    Returns:
        One dict per id: `rollout.trajectory_arrays` output (t, state, reference, torque,
        sliding, status, position_error) plus `sample_id`, `metrics` (of this recorded run)
        and `sampled` (the drawn values).
    """
    seed = _check_seed(seed)
    ids = [int(i) for i in ids]
    if not ids:
        return []
    for i in ids:
        if not (i == NOMINAL or 0 <= i < 2**31):
            raise ValueError(f"sample id {i} must be in [0, 2^31) (or NOMINAL = -1)")
    every = _save_every(exp.cfg.steps, points)
    steps = exp.cfg.steps - exp.cfg.steps % every
    cfg = dataclasses.replace(exp.cfg, steps=steps, save_every=every)
    mesh = device_mesh(jax.local_devices())
    padded = _padded_ids(ids, mesh.size)
    args = (
        _replicated(mesh, exp.data), _replicated(mesh, np.uint32(seed)),
        jax.device_put(padded, NamedSharding(mesh, P(AXIS))), _replicated(mesh, override_table(overrides, exp.dtype)),
    )
    program, _ = _compile(("trajectory", cfg, exp.spec, mesh), lambda: _trajectory_program(exp, cfg, mesh), args)
    res = program(*args)
    metrics, recs, x0, sampled = jax.tree.map(np.asarray, res)
    ref = cast_floats(exp.reference, exp.dtype)
    out = []
    for k, sid in enumerate(ids):
        pick = lambda t: jax.tree.map(lambda a: a[k], t)  # noqa: E731
        x0_k = State(*pick(x0))
        traj = trajectory_arrays(cfg, x0_k, ref, pick(recs))
        traj["sample_id"] = sid
        traj["metrics"] = pick(metrics)
        traj["sampled"] = pick(sampled)
        out.append(traj)
    return out


class Replay(NamedTuple):
    """One sample re-run from (seed, id).

    metrics: exactly the sweep's metrics of that sample (the same program); trajectory: the
    recorded run (`trajectories`); sampled: the drawn values.
    """

    sample_id: int
    seed: int
    metrics: dict
    sampled: dict
    trajectory: dict
    nominal: dict | None = None


def replay(
    exp: Experiment, seed: int, sample_id: int, *, points: int = 1000, overrides: dict | None = None,
    with_nominal: bool = False,
) -> Replay:
    """Re-run one sample from (seed, sample_id): its exact sweep metrics and its trajectory
    (and the centre robot's, recorded alongside, when `with_nominal`)."""
    seed = _check_seed(seed)
    if isinstance(sample_id, bool) or not isinstance(sample_id, (int, np.integer)) or not 0 <= sample_id < 2**31:
        raise ValueError(f"sample id {sample_id!r} must be an integer in [0, 2^31)")
    mesh = device_mesh(jax.local_devices())
    chunk = MIN_LOCAL_BATCH * mesh.size
    args = (
        _replicated(mesh, exp.data), _replicated(mesh, np.uint32(seed)), _replicated(mesh, np.int32(sample_id)),
        _replicated(mesh, override_table(overrides, exp.dtype)),
    )
    program, _ = _compile(("sweep", exp.cfg, exp.spec, mesh, chunk), lambda: _sweep_program(exp, mesh, chunk), args)
    res = program(*args)
    ids, metrics, sampled = jax.tree.map(np.asarray, res)
    assert int(ids[0]) == sample_id
    pick = lambda t: {k: v[0] for k, v in t.items()}  # noqa: E731
    trajs = trajectories(exp, seed, [sample_id] + ([NOMINAL] if with_nominal else []), points=points, overrides=overrides)
    return Replay(int(sample_id), seed, pick(metrics), pick(sampled), trajs[0], trajs[1] if with_nominal else None)


# ----------------------------------------------------------- gradient sensitivity
def _gradient_program(exp: Experiment, mesh: Mesh, fields: tuple, metric: str, mode: str):
    def local(data, seed, ids, table):
        def one(i):
            _, cp, ref, _, _ = data
            s = _draw(exp, data, seed, i, table)
            theta0 = jnp.stack([getattr(s.params, f) for f in fields])

            def f(theta):
                p = _with_fields(s.params, {name: theta[j] for j, name in enumerate(fields)})
                final, _ = rollout(exp.cfg, p, cp, ref, s.disturbance, s.x0)
                m = summarize(exp.cfg, ref, final)
                return m[metric], (m[metric], final.status)

            if mode == "forward":
                g, (value, status) = jax.jacfwd(f, has_aux=True)(theta0)
            else:
                g, (value, status) = jax.grad(f, has_aux=True)(theta0)
            return g, value, status

        return jax.vmap(one)(ids)

    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(P(), P(), P(AXIS), P()), out_specs=P(AXIS), check_vma=False))


class Gradients(NamedTuple):
    """d metric / d parameter at each sample: grads (n, len(fields)), value (n,), status (n,)."""

    ids: np.ndarray
    fields: tuple
    metric: str
    grads: np.ndarray
    value: np.ndarray
    status: np.ndarray


def gradient_sensitivity(
    exp: Experiment,
    seed: int,
    ids,
    *,
    fields: tuple | None = None,
    metric: str = "rms_position_error_m",
    mode: str = "forward",
) -> Gradients:
    """Gradients of a smooth metric w.r.t. the uncertain parameters, through the simulator.

    Evaluated at each given sample's own parameters (its disturbance and initial state too), on
    the local devices. Pass ok samples only: a fall freezes the state and the gradient of a
    frozen run says nothing about robustness.

    Args:
        fields: Params fields (default: the spec's uncertain fields).
        metric: a smooth metric of `rollout.summarize` (rms errors are; maxima are only
            piecewise smooth).
        mode: "forward" (`jax.jacfwd`: memory independent of the horizon, cost ~ one run per
            field; the default, as a study has few parameters and long horizons) or "reverse"
            (`jax.grad`: one backward pass, memory grows with the horizon).
    """
    seed = _check_seed(seed)
    fields = tuple(exp.spec.param_fields if fields is None else fields)
    bad = [f for f in fields if f not in field_names()]
    if bad:
        raise ValueError(f"unknown Params field {bad[0]!r}; fields are {list(field_names())}")
    if mode not in ("forward", "reverse"):
        raise ValueError(f"gradient mode {mode!r} must be 'forward' or 'reverse'")
    ids = [int(i) for i in ids]
    if not ids or not fields:
        return Gradients(np.array(ids, np.int32), fields, metric, np.zeros((len(ids), len(fields))), np.zeros(len(ids)), np.zeros(len(ids), np.int32))
    mesh = device_mesh(jax.local_devices())
    padded = _padded_ids(ids, mesh.size)
    args = (
        _replicated(mesh, exp.data), _replicated(mesh, np.uint32(seed)),
        jax.device_put(padded, NamedSharding(mesh, P(AXIS))), _replicated(mesh, override_table(None, exp.dtype)),
    )
    program, _ = _compile(
        ("gradient", exp.cfg, exp.spec, mesh, fields, metric, mode),
        lambda: _gradient_program(exp, mesh, fields, metric, mode), args,
    )
    g, value, status = jax.tree.map(np.asarray, program(*args))
    k = len(ids)
    return Gradients(np.array(ids, np.int32), fields, metric, g[:k], value[:k], status[:k])


# -------------------------------------------------------------------- summaries
def metric_names(samples: dict) -> list[str]:
    """Float metric columns of a samples dict (metrics.json names), in summarize() order."""
    keys = [
        "max_position_error_m", "max_position_error_after_settle_m", "rms_position_error_m",
        "rms_position_error_after_settle_m", "max_abs_tilt_rad", "final_heading_error_rad",
        "final_distance_error_m", "final_tilt_rad", "max_abs_torque_Nm",
    ]
    return [k for k in keys if k in samples]


def cvar(x, level: float = 0.95) -> float:
    """Conditional value at risk: the mean of the worst (largest) ceil((1 - level) n) values."""
    x = np.asarray(x, float)
    k = max(1, int(math.ceil((1 - level) * x.size - 1e-9)))
    return float(np.mean(np.partition(x, x.size - k)[x.size - k:]))


def _stats(x) -> dict:
    x = np.asarray(x, float)
    q = np.quantile(x, [0.5, 0.95, 0.99])
    return {
        "mean": float(np.mean(x)),
        "std": float(np.std(x)),
        "p50": float(q[0]),
        "p95": float(q[1]),
        "p99": float(q[2]),
        "max": float(np.max(x)),
        "cvar95": cvar(x, 0.95),
    }


def _finite_or_none(v):
    v = float(v)
    return v if math.isfinite(v) else None


def summarize_samples(
    samples: dict,
    *,
    uncertain: tuple = (),
    metric: str = "max_position_error_m",
    sensitivity_metric: str = "rms_position_error_m",
    worst: int = 5,
    nominal: Params | None = None,
    centres: dict | None = None,
) -> dict:
    """Study summary from per-sample arrays (a SweepResult's `samples`, or samples.npz).

    Statistics are over ok samples only (status 0): falls, non-finite runs and invalid
    parameters are counted and excluded, so no statistic is NaN; the summary says how many were
    excluded. With no ok sample the statistics are None.

    Args:
        uncertain: the sampled quantities to rank (Params fields and randomized outputs).
        metric: the headline metric (top-level quantiles, cvar95, worst samples).
        sensitivity_metric: a second metric for the rank correlations (the smooth one the
            gradients use).
        worst: how many worst samples to list.
        nominal: the plant at the centre, to report worst samples' relative deviations and to
            rank against |p - nominal|.
        centres: centres of the other sampled quantities (`uncertainty.centres`), same use.

    Returns:
        A JSON-ready dict; see the keys below (ARCHITECTURE.md lists the required ones).
    """
    status = np.asarray(samples["status"])
    n = int(status.size)
    ok = status == OK
    n_ok = int(ok.sum())
    counts = {STATUS_NAMES[c]: int((status == c).sum()) for c in (OK, FELL, NONFINITE, INVALID)}
    excluded = n - n_ok
    names = metric_names(samples)
    per_metric = {m: (_stats(np.asarray(samples[m])[ok]) if n_ok else None) for m in names}
    head = per_metric.get(metric)
    out = {
        "samples": n,
        "ok": n_ok,
        "success_rate": n_ok / n,
        "fell": counts["fell"],
        "nonfinite": counts["nonfinite"],
        "invalid": counts["invalid"],
        "excluded": {
            "count": excluded,
            "by_status": {k: v for k, v in counts.items() if k != "ok"},
            "note": (
                f"statistics are over the {n_ok} ok samples; {excluded} excluded "
                f"({counts['fell']} fell, {counts['nonfinite']} non-finite, {counts['invalid']} invalid parameters)"
            ),
        },
        "metric": metric,
        "quantiles": None if head is None else {k: head[k] for k in ("p50", "p95", "p99", "max")},
        "cvar95": None if head is None else head["cvar95"],
        "metrics": per_metric,
    }

    # Worst samples: failures first (fell, non-finite; by id), then ok ones by the metric.
    failed = np.flatnonzero((status == FELL) | (status == NONFINITE))
    order = list(failed[:worst])
    if len(order) < worst and n_ok:
        ok_idx = np.flatnonzero(ok)
        vals = np.asarray(samples[metric])[ok_idx]
        order += list(ok_idx[np.argsort(-vals, kind="stable")][: worst - len(order)])
    entries = []
    for i in order:
        e = {
            "sample_id": int(samples["sample_id"][i]),
            "status": STATUS_NAMES[int(status[i])],
            metric: _finite_or_none(samples[metric][i]),
            sensitivity_metric: _finite_or_none(samples[sensitivity_metric][i]) if sensitivity_metric in samples else None,
            "params": {f: _jsonable_value(samples[f][i]) for f in uncertain if f in samples},
        }
        if nominal is not None:
            e["relative_deviation"] = {
                f: _finite_or_none(samples[f][i] / getattr(nominal, f) - 1)
                for f in uncertain
                if f in field_names() and float(getattr(nominal, f)) not in (0.0, math.inf)
            }
        entries.append(e)
    out["worst_samples"] = entries

    # Rank correlations of each uncertain quantity with the metrics, over ok samples.
    from scipy.stats import spearmanr

    sens = {}
    for f in uncertain:
        if f not in samples or np.asarray(samples[f]).ndim != 1:
            continue
        x = np.asarray(samples[f], float)[ok]
        row = {}
        for m in dict.fromkeys((metric, sensitivity_metric)):
            y = np.asarray(samples[m], float)[ok] if m in samples else None
            if y is None or n_ok < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
                row[f"spearman_{m}"] = None
            else:
                row[f"spearman_{m}"] = _finite_or_none(spearmanr(x, y).statistic)
        # The controller keeps the nominal model, so errors often grow with the mismatch in
        # either direction (a U shape that a plain rank correlation misses): rank against
        # |p - nominal| too.
        if centres is not None and f in centres:
            centre = centres[f]
        elif nominal is not None and f in field_names():
            centre = float(getattr(nominal, f))
        else:
            centre = None
        for m in dict.fromkeys((metric, sensitivity_metric)):
            key = f"spearman_absdev_{m}"
            if centre is None or m not in samples or n_ok < 3:
                row[key] = None
                continue
            dev = np.abs(x - centre)
            y = np.asarray(samples[m], float)[ok]
            row[key] = _finite_or_none(spearmanr(dev, y).statistic) if np.ptp(dev) > 0 and np.ptp(y) > 0 else None
        # Success against the parameter over every simulated sample (a point-biserial rank view).
        sim = status != INVALID
        xs, ys = np.asarray(samples[f], float)[sim], ok[sim].astype(float)
        row["spearman_success"] = (
            _finite_or_none(spearmanr(xs, ys).statistic) if xs.size >= 3 and np.ptp(xs) > 0 and np.ptp(ys) > 0 else None
        )
        sens[f] = row
    out["sensitivity"] = sens
    out["sensitivity_ranking"] = rank_sensitivity(sens, metric)
    return out


def rank_sensitivity(sens: dict, metric: str) -> list[str]:
    """Uncertain quantities by decreasing rank correlation with the metric: the larger of
    |rho(p, metric)| and |rho(|p - nominal|, metric)| (None counts as 0)."""

    def score(f):
        return max(abs(sens[f].get(f"spearman_{metric}") or 0.0), abs(sens[f].get(f"spearman_absdev_{metric}") or 0.0))

    return sorted(sens, key=lambda f: -score(f))


def gradient_summary(g: Gradients, samples: dict) -> dict:
    """Per field: mean gradient, and the first-order change of the metric for a one-std change
    of the parameter (mean |grad| x std over the sweep), which is comparable across fields."""
    out = {}
    for j, f in enumerate(g.fields):
        col = g.grads[:, j]
        fin = np.isfinite(col)
        std = float(np.std(np.asarray(samples[f], float)[np.asarray(samples["status"]) == OK])) if f in samples else 0.0
        out[f] = {
            "gradient_mean": _finite_or_none(np.mean(col[fin])) if fin.any() else None,
            "gradient_abs_mean": _finite_or_none(np.mean(np.abs(col[fin]))) if fin.any() else None,
            "effect_per_std": _finite_or_none(np.mean(np.abs(col[fin])) * std) if fin.any() else None,
            "samples": int(fin.sum()),
        }
    ranking = sorted(out, key=lambda f: -(out[f]["effect_per_std"] or 0.0))
    finite_rows = int(np.isfinite(g.grads).all(axis=1).sum()) if g.grads.size else 0
    return {
        "metric": g.metric, "samples": int(len(g.ids)), "finite_samples": finite_rows,
        "note": "non-finite gradients are excluded from the means", "per_field": out, "ranking": ranking,
    }


def _jsonable_value(v):
    a = np.asarray(v)
    return float(a) if a.ndim == 0 else a.tolist()
