"""Gradients of a smooth metric with respect to the uncertain parameters, per sample, through
the simulator (forward or reverse mode)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from twsbr_jax.model.params import field_names
from twsbr_jax.montecarlo.experiment import Experiment, _with_fields, draw, override_table, sample_data
from twsbr_jax.montecarlo.programs import (
    AXIS, check_seed, compile_cached, device_mesh, map_robots, padded_ids, replicated,
)
from twsbr_jax.sim.scan import rollout, summarize


def _gradient_program(exp: Experiment, mesh: Mesh, fields: tuple, metric: str, mode: str):
    def local(data, seed, ids, table):
        def one(i):
            s = draw(exp, data, seed, i, table)
            theta0 = jnp.stack([getattr(s.params, f) for f in fields])

            def f(theta):
                p = _with_fields(s.params, {name: theta[j] for j, name in enumerate(fields)})
                final, _ = rollout(exp.cfg, sample_data(data, s)._replace(plant=p))
                m = summarize(exp.cfg, data.reference, final)
                return m[metric], (m[metric], final.status)

            if mode == "forward":
                g, (value, status) = jax.jacfwd(f, has_aux=True)(theta0)
            else:
                g, (value, status) = jax.grad(f, has_aux=True)(theta0)
            return g, value, status

        return map_robots(one, ids)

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
        metric: a smooth metric of `sim.scan.summarize` (rms errors are; maxima are only
            piecewise smooth).
        mode: "forward" (`jax.jacfwd`: memory independent of the horizon, cost ~ one run per
            field; the default, as a study has few parameters and long horizons) or "reverse"
            (`jax.grad`: one backward pass, memory grows with the horizon).
    """
    seed = check_seed(seed)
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
    padded = padded_ids(ids, mesh.size)
    args = (
        replicated(mesh, exp.data), replicated(mesh, np.uint32(seed)),
        jax.device_put(padded, NamedSharding(mesh, P(AXIS))), replicated(mesh, override_table(None, exp.dtype)),
    )
    program, _ = compile_cached(
        ("gradient", exp.cfg, exp.spec, mesh, fields, metric, mode),
        lambda: _gradient_program(exp, mesh, fields, metric, mode), args,
    )
    g, value, status = jax.tree.map(np.asarray, program(*args))
    k = len(ids)
    return Gradients(np.array(ids, np.int32), fields, metric, g[:k], value[:k], status[:k])


