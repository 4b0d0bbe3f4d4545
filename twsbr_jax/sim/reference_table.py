"""The reference as the controller sees it, and as a table of rows computed per block of steps.

The reference is a function of time (plus its integrated path s_d, X_d, Y_d), usually shared by a
whole batch of robots. Evaluated inside the loop body it would be some fifty scalar kernels per
step that each cost a launch on XLA:CPU (half of all kernels of a 64-robot step); as a table it
costs a few vector kernels per block and the loop reads one row per step, as the numba baseline
does. Same formulas (vector and scalar sine may differ in the last bit).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.model.params import Params
from twsbr_jax.scenarios.references import RefSample, flat_derivatives, lean_angle, time_derivatives

# Control steps whose reference rows are computed together. Measured on the CPU (64 robots,
# 2000 steps): blocks of 25 to 100 steps cost 5.3-5.5 us per step, blocks of 200 to 1000 steps
# 11-15 us (a per-step cost that grows with the table); it also bounds the table's memory when a
# caller batches the reference itself.
REF_BLOCK = 100


def reference_sample(cfg, nominal: Params, reference, t, ref_int) -> RefSample:
    """The reference at time t (lean feed-forward included); `cfg` is the RolloutConfig."""
    (th, om, om_d), (v, v_d, _) = flat_derivatives(reference, t, 2)
    if cfg.mode == "fully-actuated":
        al = time_derivatives(reference.tilt_at, t, 2)
    elif cfg.lean_feedforward:

        def alpha_of(tt):
            (_, w), (_, a) = flat_derivatives(reference, tt, 1)
            return lean_angle(nominal, a, w)

        al = time_derivatives(alpha_of, t, 2)
    else:
        z = jnp.zeros_like(th)
        al = [z, z, z]
    s_d, x_d, y_d = ref_int
    return RefSample(th, om, om_d, s_d, v, v_d, al[0], al[1], al[2], x_d, y_d)


def _simpson_increment(reference, t, h):
    """Increments of (s_d, X_d, Y_d) over [t, t + h] by Simpson's rule (RK4 for a pure function
    of time)."""

    def rates(tt):
        th, v = reference.flat(tt)
        return v, v * jnp.cos(th), v * jnp.sin(th)

    a, b, c = rates(t), rates(t + h / 2), rates(t + h)
    return tuple(h / 6 * (ai + 4 * bi + ci) for ai, bi, ci in zip(a, b, c))


class RefRow(NamedTuple):
    """What one control step needs from the reference, a function of time only."""

    sample: RefSample  # at t_k; its s, X, Y are zero (they come from the integrated carry)
    theta_next: Any  # reference heading at t_{k+1} (for the heading metric)
    increment: tuple  # increments of (s_d, X_d, Y_d) over [t_k, t_{k+1}]


def _reference_rows(cfg, nominal: Params, reference, k0, n: int, dtype) -> RefRow:
    """The reference rows of control steps k0 .. k0 + n - 1, computed at once (vmap over time)."""
    tc = cfg.control_period

    def row(k):
        t = k.astype(dtype) * tc
        zero = jnp.zeros_like(t)
        sample = reference_sample(cfg, nominal, reference, t, (zero, zero, zero))
        inc = (zero, zero, zero)
        for j in range(cfg.substeps):
            inc = tuple(a + b for a, b in zip(inc, _simpson_increment(reference, t + j * cfg.dt, cfg.dt)))
        theta_next, _ = reference.flat(t + tc)
        return RefRow(sample, theta_next, inc)

    return jax.vmap(row)(k0 + jnp.arange(n, dtype=jnp.int32))


# A nested jit: the reference (nested jvp of the lean feed-forward, the largest part of a step's
# program) is then one call in the loop body, whose inner program the scan's batching and
# differentiation passes look up in their caches instead of re-tracing it on every pass.
reference_rows = jax.jit(_reference_rows, static_argnums=(0, 4, 5))
