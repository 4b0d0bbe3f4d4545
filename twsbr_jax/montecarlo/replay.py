"""Full trajectories of chosen samples, and the replay of one sample with its exact sweep metrics."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from twsbr_jax.model.integrators import State
from twsbr_jax.montecarlo import uncertainty as unc
from twsbr_jax.montecarlo.experiment import Experiment, draw, override_table, sample_data
from twsbr_jax.montecarlo.programs import (
    AXIS, check_seed, compile_cached, device_mesh, map_robots, padded_batch, padded_ids, replicated,
)
from twsbr_jax.montecarlo.sweep import sweep_program
from twsbr_jax.sim.scan import rollout, summarize
from twsbr_jax.sim.setup import RolloutConfig
from twsbr_jax.sim.simulate import trajectory_arrays

# The id of the undrawn centre robot in `trajectories`.
NOMINAL = -1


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
            s = draw(exp, data, seed, jnp.maximum(i, 0), table)
            # NOMINAL (-1): the centre robot, undrawn (it keeps the drawn noise and sensor seeds).
            hw = data.hardware if data.hardware is None else data.hardware._replace(sensor_seed=s.hardware.sensor_seed)
            centre = unc.Sample(
                data.plant, data.disturbance._replace(noise_seed=s.disturbance.noise_seed), data.x0,
                jax.tree.map(jnp.zeros_like, s.drawn), hw,
            )
            s = jax.tree.map(lambda a, b: jnp.where(i == NOMINAL, a, b), centre, s)
            final, recs = rollout(cfg, sample_data(data, s))
            return summarize(cfg, data.reference, final), recs, s.x0, unc.sampled_outputs(s)

        return map_robots(one, ids)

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
        One dict per id: `sim.simulate.trajectory_arrays` output (t, state, reference, torque,
        sliding, status, position_error) plus `sample_id`, `metrics` (of this recorded run)
        and `sampled` (the drawn values).
    """
    seed = check_seed(seed)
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
    padded = padded_ids(ids, mesh.size)
    args = (
        replicated(mesh, exp.data), replicated(mesh, np.uint32(seed)),
        jax.device_put(padded, NamedSharding(mesh, P(AXIS))), replicated(mesh, override_table(overrides, exp.dtype)),
    )
    program, _ = compile_cached(("trajectory", cfg, exp.spec, mesh), lambda: _trajectory_program(exp, cfg, mesh), args)
    res = program(*args)
    metrics, recs, x0, sampled = jax.tree.map(np.asarray, res)
    ref = exp.setup.data.reference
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
    seed = check_seed(seed)
    if isinstance(sample_id, bool) or not isinstance(sample_id, (int, np.integer)) or not 0 <= sample_id < 2**31:
        raise ValueError(f"sample id {sample_id!r} must be an integer in [0, 2^31)")
    mesh = device_mesh(jax.local_devices())
    chunk = padded_batch(1, mesh.size)  # the sweep's program for one robot
    args = (
        replicated(mesh, exp.data), replicated(mesh, np.uint32(seed)), replicated(mesh, np.int32(sample_id)),
        replicated(mesh, override_table(overrides, exp.dtype)),
    )
    program, _ = compile_cached(("sweep", exp.cfg, exp.spec, mesh, chunk), lambda: sweep_program(exp, mesh, chunk), args)
    res = program(*args)
    ids, metrics, sampled = jax.tree.map(np.asarray, res)
    assert int(ids[0]) == sample_id
    pick = lambda t: {k: v[0] for k, v in t.items()}  # noqa: E731
    trajs = trajectories(exp, seed, [sample_id] + ([NOMINAL] if with_nominal else []), points=points, overrides=overrides)
    return Replay(int(sample_id), seed, pick(metrics), pick(sampled), trajs[0], trajs[1] if with_nominal else None)


