"""The closed-loop rollout: one `lax.scan` of reference -> measurement -> controller ->
saturation -> integrator, with streaming metrics in the scan carry.

Design for the heavy users (Monte Carlo, tuning):
- every number arrives as an argument (plant, controller params, reference, disturbance,
  initial state), so `vmap` over any of them batches robots; static choices live in the hashable
  `RolloutConfig`.
- the state is a tuple of scalars, so a batch is eight contiguous arrays.
- metrics are accumulated in the carry: no trajectory is stored unless asked for
  (`save_every > 0` records every save_every control steps).
- a fall (|alpha| > fall_angle) or a non-finite state freezes the state from then on and sets
  the status, so nothing downstream sees NaN.

Status codes: OK = 0, FELL = 1, NONFINITE = 2, INVALID = 3 (invalid parameters).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import controller as ctl
from . import dynamics as dyn
from .disturbances import Disturbance
from .integrators import State, get_integrator, rk4_step
from .params import Params, validity_mask
from .references import RefSample, flat_derivatives, lean_angle, time_derivatives

OK, FELL, NONFINITE, INVALID = 0, 1, 2, 3
# Control steps whose reference rows are computed together (see `_reference_rows`). Measured on
# the CPU (64 robots, 2000 steps): blocks of 25 to 100 steps cost 5.3-5.5 us per step, blocks of
# 200 to 1000 steps 11-15 us (a per-step cost that grows with the table); it also bounds the
# table's memory when a caller batches the reference itself.
REF_BLOCK = 100
STATUS_NAMES = {OK: "ok", FELL: "fell", NONFINITE: "nonfinite", INVALID: "invalid"}


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static description of a run (hashable: part of the compiled program).

    steps: number of control periods; dt: integration step [s]; substeps: integration steps
    per control period (zero-order hold, control period = substeps * dt); save_every: record
    the trajectory every this many control steps (0: metrics only); fall_angle [rad]: |alpha|
    beyond which the robot has fallen (1.0 rad, about 57 degrees: past it no TWSBR recovers with
    bounded torque, and the frozen state keeps every number finite); settle_time [s]: errors
    "after settle" start here; sensor_noise: generate measurement noise (skipped when False);
    checkpoint (what reverse mode keeps): 1 (default) rematerializes each step under
    `jax.checkpoint` (one carry per step is kept and the step recomputed: the fastest gradient,
    memory linear in steps but small); 0 differentiates the scan as is (every step's hundreds
    of intermediates are stored: 14x the memory and about twice the gradient time, measured);
    k > 1 also groups the steps in segments of k under a second `jax.checkpoint`, so only one
    carry per segment lives across the horizon (memory ~ steps / k + k carries plus the
    unbatched reference table, sublinear for k ~ sqrt(steps); one more forward pass). Pick k
    dividing steps (a remainder runs as one more segment, a second compiled copy). The forward
    pass and forward mode compile to the same program whatever the setting (checked on the HLO),
    so the default costs plain simulations nothing. Ignored when save_every > 0.
    """

    steps: int
    dt: float = 1e-3
    substeps: int = 1
    integrator: str = "rk4"
    save_every: int = 0
    fall_angle: float = 1.0
    settle_time: float = 5.0
    controller: ctl.ControllerConfig = ctl.ControllerConfig()
    sensor_noise: bool = False
    checkpoint: int = 1

    def __post_init__(self):
        if not (isinstance(self.steps, int) and self.steps > 0):
            raise ValueError(f"steps must be a positive integer, got {self.steps!r}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {self.dt!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        if not (isinstance(self.checkpoint, int) and self.checkpoint >= 0):
            raise ValueError(f"checkpoint must be an integer >= 0, got {self.checkpoint!r}")
        if self.save_every and self.steps % self.save_every:
            raise ValueError(f"steps ({self.steps}) must be a multiple of save_every ({self.save_every})")
        get_integrator(self.integrator)

    @property
    def control_period(self) -> float:
        return self.dt * self.substeps

    @property
    def duration(self) -> float:
        return self.steps * self.control_period


class Metrics(NamedTuple):
    """Streaming metrics (scalars per robot), accumulated once per control step."""

    max_position_error: Any
    max_position_error_after_settle: Any
    sum_sq_position_error: Any
    sum_sq_position_error_after_settle: Any
    max_abs_tilt: Any
    max_abs_torque: Any
    sum_sq_heading_error: Any
    sum_sq_tilt_error: Any
    sum_sq_effort: Any
    sum_sq_torque_excess: Any
    torque_variation: Any
    sum_sq_tilt_excess: Any
    alive_steps: Any

    @classmethod
    def zeros(cls, zero):
        """Every metric starts at `zero` (a scalar, or a batched zero under vmap)."""
        return cls(*([zero] * len(cls._fields)))


class Carry(NamedTuple):
    x: State
    ref_int: tuple  # integrated (s_d, X_d, Y_d)
    integral: tuple  # integral of the sliding variables
    u_prev: tuple
    status: Any
    k: Any
    metrics: Metrics


def reference_sample(cfg: ctl.ControllerConfig, nominal: Params, reference, t, ref_int) -> RefSample:
    """The reference as the controller sees it at time t (lean feed-forward included)."""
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


def _reference_rows(cfg: RolloutConfig, nominal: Params, reference, k0, n: int, dtype) -> RefRow:
    """The reference rows of control steps k0 .. k0 + n - 1, computed at once (vmap over time).

    Why: the reference is a function of time, usually shared by the whole batch (unbatched under
    vmap), so evaluated inside the step it is some fifty scalar kernels per step that each cost
    a launch (half of all kernels of a 64-robot step). As a table it costs a few vector kernels
    per block and the loop reads one row per step, as the numba baseline does. Same formulas
    (vector and scalar sine may differ in the last bit).
    """
    tc = cfg.control_period

    def row(k):
        t = k.astype(dtype) * tc
        zero = jnp.zeros_like(t)
        sample = reference_sample(cfg.controller, nominal, reference, t, (zero, zero, zero))
        inc = (zero, zero, zero)
        for j in range(cfg.substeps):
            inc = tuple(a + b for a, b in zip(inc, _simpson_increment(reference, t + j * cfg.dt, cfg.dt)))
        theta_next, _ = reference.flat(t + tc)
        return RefRow(sample, theta_next, inc)

    return jax.vmap(row)(k0 + jnp.arange(n, dtype=jnp.int32))


# A nested jit: the reference (nested jvp of the lean feed-forward, the largest part of a step's
# program) is then one call in the loop body, whose inner program the scan's batching and
# differentiation passes look up in their caches instead of re-tracing it on every pass.
_reference_rows_call = jax.jit(_reference_rows, static_argnums=(0, 4, 5))


def _plant_accel(cfg: RolloutConfig, plant: Params, disturbance: Disturbance, u, consts=None, materialize=None):
    fully = cfg.controller.mode == "fully-actuated"
    if not fully and consts is not None:
        # The hot path: constants precomputed per robot, B1 sat(u) once per control period.
        uf = tuple(materialize(q) for q in dyn.input_forces(consts, u[0], u[1]))

        def accel_fast(t, x: State):
            d = disturbance.force(t)
            return dyn.accel_fast(consts, x.alpha, x.omega, x.v, x.alpha_dot, uf, d, materialize)

        return accel_fast

    def accel(t, x: State):
        d1, d2, d3 = disturbance.force(t)
        if fully:
            return dyn.accel_generalized_force(plant, x.alpha, x.omega, x.v, x.alpha_dot, *u, d1, d2, d3)
        return dyn.accel_scalars(plant, x.alpha, x.omega, x.v, x.alpha_dot, u[0], u[1], d1, d2, d3)

    return accel


def _materializer(like):
    """A function v -> v / one, with `one` a runtime array of ones shaped like `like`.

    Why: XLA's CPU fusion pass copies every cheap producer into each consumer's loop (there is
    no multi-output loop fusion on the CPU), so a value read by ten consumers, e.g. an RK4 stage,
    is computed ten times per robot, and `optimization_barrier` is removed before fusion. A
    division is "expensive" for the fusion pass, so its result is computed once and stored; by
    a runtime 1 (XLA cannot fold it away) it is exact for every input, NaN and inf included, and
    costs one vector division. Batched `like` (any carry entry) makes `one` batched, which keeps
    XLA from rewriting the division by a broadcast scalar into a multiplication.
    """
    one = jax.lax.stop_gradient(1 + 0 * like)
    return lambda v: v / one


def _where_tree(pred, a, b):
    return jax.tree.map(lambda u, v: jnp.where(pred, u, v), a, b)


def rollout(cfg: RolloutConfig, plant: Params, cp: ctl.ControllerParams, reference, disturbance: Disturbance, x0: State):
    """Simulate one robot. Pure; jit with `cfg` static, vmap over any numeric argument.

    Returns:
        (final Carry, records) where records is None when cfg.save_every == 0, else a dict of
        arrays with a leading time axis (cfg.steps // cfg.save_every + 1 entries, t = 0 first).
    """
    dtype = jnp.result_type(x0[0])
    tc = cfg.control_period
    step_fn = get_integrator(cfg.integrator)
    ccfg = cfg.controller
    valid = validity_mask(plant)
    # An invalid sample is simulated with the nominal parameters (so no NaN is ever computed)
    # and reported by status; its numbers are discarded by the caller.
    plant = _where_tree(valid, plant, cp.nominal)
    limit = plant.torque_limit
    # Loop invariants, computed once per robot rather than inside every fused loop of every step.
    consts = dyn.plant_constants(plant)
    # Per-robot copies of the gains (batched like the plant under vmap, unchanged otherwise):
    # reverse mode then accumulates their cotangents per robot inside the loop and sums over the
    # batch once, after it, instead of two reduction kernels per gain and step (42 of the 239
    # kernels of a backward step, measured).
    per_robot = jax.lax.stop_gradient(0 * plant.body_mass)
    cp = cp._replace(gains=jax.tree.map(lambda g: g + per_robot, cp.gains))

    def control_step(carry: Carry, row: RefRow):
        x, k = carry.x, carry.k
        t = k.astype(dtype) * tc
        s_d, x_d, y_d = carry.ref_int
        ref = row.sample._replace(s=s_d, X=x_d, Y=y_d)
        meas = disturbance.measure(x, k) if cfg.sensor_noise else x
        mat = _materializer(x.X)
        out = ctl.control(ccfg, cp, meas, ref, carry.integral, mat)
        out = out._replace(u=tuple(mat(ui) for ui in out.u))
        accel = _plant_accel(cfg, plant, disturbance, out.u, consts, mat)
        xn = x
        for j in range(cfg.substeps):
            tj = t + j * cfg.dt
            if cfg.integrator == "rk4":
                xn = rk4_step(accel, tj, xn, cfg.dt, mat)
            else:
                xn = step_fn(accel)(tj, xn, cfg.dt)
        ref_int = tuple(a + b for a, b in zip(carry.ref_int, row.increment))
        xn = State(*(mat(v) for v in xn))
        integral = tuple(i + tc * g for i, g in zip(carry.integral, out.integrand))

        alive = carry.status == OK
        finite = jnp.all(jnp.stack([jnp.isfinite(v) for v in xn]))
        fell = finite & (jnp.abs(xn.alpha) > cfg.fall_angle)
        status = jnp.where(alive, jnp.where(finite, jnp.where(fell, FELL, OK), NONFINITE), carry.status)
        # Computed once and stored (as 0/1), not once per frozen field.
        accept = mat(jnp.where(alive & finite, 1.0, 0.0).astype(dtype)) != 0
        x_new = _where_tree(accept, xn, x)
        integral = _where_tree(accept, integral, carry.integral)
        u = _where_tree(accept, out.u, carry.u_prev)  # not the torques of a step that went non-finite

        # Metrics at t_{k+1}, against the reference at the same time.
        t1 = t + tc
        th_d = row.theta_next
        pos_sq = (x_new.X - ref_int[1]) ** 2 + (x_new.Y - ref_int[2]) ** 2
        pos_err = safe_sqrt(pos_sq)
        settled = t1 > cfg.settle_time
        m = carry.metrics
        used = 2 if ccfg.mode == "underactuated" else 3
        abs_u = jnp.max(jnp.stack([jnp.abs(ui) for ui in u[:used]]))
        excess = sum(jnp.maximum(jnp.abs(ui) - limit, 0.0) ** 2 for ui in u[:used])
        metrics = Metrics(
            max_position_error=jnp.maximum(m.max_position_error, pos_err),
            max_position_error_after_settle=jnp.where(
                settled, jnp.maximum(m.max_position_error_after_settle, pos_err), m.max_position_error_after_settle
            ),
            sum_sq_position_error=m.sum_sq_position_error + pos_sq,
            sum_sq_position_error_after_settle=m.sum_sq_position_error_after_settle
            + jnp.where(settled, pos_sq, 0.0),
            max_abs_tilt=jnp.maximum(m.max_abs_tilt, jnp.abs(x_new.alpha)),
            max_abs_torque=jnp.maximum(m.max_abs_torque, abs_u),
            sum_sq_heading_error=m.sum_sq_heading_error + (th_d - x_new.theta) ** 2,
            sum_sq_tilt_error=m.sum_sq_tilt_error + (ref.alpha - x.alpha) ** 2,
            sum_sq_effort=m.sum_sq_effort + sum(ui**2 for ui in u[:used]),
            sum_sq_torque_excess=m.sum_sq_torque_excess + excess,
            torque_variation=m.torque_variation
            + sum(jnp.abs(a - b) for a, b in zip(u[:used], carry.u_prev[:used])) * (k > 0),
            sum_sq_tilt_excess=m.sum_sq_tilt_excess + jnp.maximum(jnp.abs(x_new.alpha) - 0.5 * cfg.fall_angle, 0.0) ** 2,
            alive_steps=m.alive_steps + (status == OK),
        )
        new = Carry(x_new, ref_int, integral, u, status, k + 1, metrics)
        rec = None
        if cfg.save_every:
            rec = dict(
                state=x_new,
                ref=(ref_int[1], ref_int[2], th_d, ref_int[0], ref.alpha),
                u=u,
                sliding=out.sliding,
                status=status,
            )
        return new, rec

    # The carry starts as it will be after one step, so that the scans' batching and
    # differentiation rules settle in one pass over the step instead of re-processing it (the
    # inner scan up to three times): batched like the plant (per_robot is a batched zero under
    # vmap), and, for what depends on the gains, with their (zero) tangent: a select rather than
    # 0 * gain, so that a non-finite gain (a bad sample) cannot make the start itself NaN.
    zero = per_robot.astype(dtype)
    zero_g = zero + jnp.where(False, sum(jax.tree.leaves(cp.gains)), 0.0).astype(dtype)
    x0 = State(*(jnp.asarray(v, dtype) + zero_g for v in x0))
    px, py = reference.start()
    carry0 = Carry(
        x=x0,
        ref_int=(zero, zero + px, zero + py),
        integral=(zero_g, zero_g, zero_g),
        u_prev=(zero_g, zero_g, zero_g),
        status=jnp.where(valid, OK, INVALID).astype(jnp.int32),
        k=jnp.zeros((), jnp.int32),
        metrics=Metrics.zeros(zero_g)._replace(alive_steps=zero),  # a count: no gain tangent
    )
    def rows_from(k0, n):
        """The reference rows of control steps k0 .. k0 + n - 1."""
        return _reference_rows_call(cfg, cp.nominal, reference, k0, n, dtype)

    if cfg.save_every:
        se, n_rec = cfg.save_every, cfg.steps // cfg.save_every
        # Records sharing one reference table: a table per record would be some thirty kernels
        # every save_every steps (a third of a step's kernels at save_every = 10).
        per = _largest_divisor(n_rec, max(REF_BLOCK // se, 1))

        def record(carry, rows):
            carry, recs = jax.lax.scan(control_step, carry, rows)
            return carry, jax.tree.map(lambda a: a[-1], recs)

        def block(carry, _):
            rows = rows_from(carry.k, per * se)
            return jax.lax.scan(record, carry, jax.tree.map(lambda a: a.reshape((per, se) + a.shape[1:]), rows))

        final, recs = jax.lax.scan(block, carry0, None, length=n_rec // per)
        return final, jax.tree.map(lambda a: a.reshape((n_rec,) + a.shape[2:]), recs)
    return _segmented_scan(rows_from, control_step, carry0, cfg.steps, cfg.checkpoint), None


def _segmented_scan(rows_from, step, carry, steps: int, checkpoint: int):
    """`steps` applications of `step`, in segments that share one reference table.

    checkpoint 0: segments of REF_BLOCK steps (or fewer: a divisor of `steps` when there is a
    good one, so that no remainder segment is compiled as a second copy of the step).
    checkpoint >= 1: every step is rematerialized under `jax.checkpoint` (reverse mode keeps a
    step's carry, not its hundreds of intermediates); checkpoint k > 1 also makes each segment of
    k steps a `jax.checkpoint`, whose boundary carries alone are kept across the horizon (its
    reference table is computed outside that checkpoint: kept, not recomputed, in the backward
    pass). Same forward values in every case.
    """
    if checkpoint:
        # prevent_cse=False is safe inside a scan (JAX docs) and lets XLA share work across steps.
        step = jax.checkpoint(step, prevent_cse=False)
    segment = checkpoint if checkpoint > 1 else _block_size(steps)

    def steps_over(c, rows):
        return jax.lax.scan(step, c, rows)[0]

    if checkpoint > 1:
        steps_over = jax.checkpoint(steps_over)

    def run(n):
        def seg(c, _):
            return steps_over(c, rows_from(c.k, n)), None

        return seg

    n_seg, rest = divmod(steps, segment)
    if n_seg == 1 and not rest:
        return run(segment)(carry, None)[0]
    if n_seg:
        carry, _ = jax.lax.scan(run(segment), carry, None, length=n_seg)
    if rest:
        carry, _ = run(rest)(carry, None)
    return carry


def _block_size(steps: int) -> int:
    """Steps per reference table: all of them up to REF_BLOCK, else the largest divisor of
    `steps` in [REF_BLOCK / 4, REF_BLOCK], else REF_BLOCK (with a remainder segment)."""
    if steps <= REF_BLOCK:
        return steps
    return _largest_divisor(steps, REF_BLOCK, REF_BLOCK // 4) or REF_BLOCK


def _largest_divisor(n: int, hi: int, lo: int = 1) -> int | None:
    """The largest divisor of n in [lo, hi], or None."""
    return next((d for d in range(hi, lo - 1, -1) if n % d == 0), None)


def safe_sqrt(x, floor=0.0):
    """sqrt whose gradient at 0 is 0 instead of inf (values at or below `floor` give 0).

    A robot that starts on its reference has exactly zero position error, where sqrt's derivative
    is infinite: times a zero cotangent that gives NaN gradients (seen on float32 figure-eight
    sensitivities). The double `where` keeps both the value and the gradient finite.
    """
    pos = x > floor
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def summarize(cfg: RolloutConfig, reference, final: Carry) -> dict:
    """Per-robot scalar metrics (the metrics.json keys) from the final carry. Works batched."""
    m = final.metrics
    steps = cfg.steps
    n_settled = max(steps - int(np.ceil(cfg.settle_time / cfg.control_period - 1e-9)), 1)
    t_end = jnp.asarray(cfg.duration, final.x.theta.dtype)
    th_d, _ = reference.flat(t_end)
    return {
        "max_position_error_m": m.max_position_error,
        "max_position_error_after_settle_m": m.max_position_error_after_settle,
        "rms_position_error_m": safe_sqrt(m.sum_sq_position_error / steps),
        "rms_position_error_after_settle_m": safe_sqrt(m.sum_sq_position_error_after_settle / n_settled),
        "max_abs_tilt_rad": m.max_abs_tilt,
        "final_heading_error_rad": th_d - final.x.theta,
        "final_distance_error_m": final.ref_int[0] - final.x.s,
        "final_tilt_rad": final.x.alpha,
        "max_abs_torque_Nm": m.max_abs_torque,
        "fell": final.status == FELL,
        "status": final.status,
    }


def initial_state(ccfg: ctl.ControllerConfig, nominal: Params, reference, alpha0=0.0, dtype=jnp.float32) -> State:
    """The robot on its reference at t = 0 (pose, speeds, feed-forward lean), tilted by alpha0."""
    t0 = jnp.zeros((), dtype)
    px, py = reference.start()
    ref = reference_sample(ccfg, nominal, reference, t0, (t0, t0 + px, t0 + py))
    return State(
        X=ref.X,
        Y=ref.Y,
        theta=ref.theta,
        s=ref.s,
        alpha=ref.alpha + alpha0,
        omega=ref.omega,
        v=ref.v,
        alpha_dot=ref.alpha_dot,
    )


def cast_floats(tree, dtype):
    """Every floating leaf of `tree` as a `dtype` array; integer leaves (seeds) untouched."""

    def conv(x):
        if isinstance(x, (bool, np.bool_)) or (hasattr(x, "dtype") and not jnp.issubdtype(x.dtype, jnp.floating)):
            return x
        if isinstance(x, int):
            return x
        return jnp.asarray(x, dtype)

    return jax.tree.map(conv, tree)


_rollout_jit = jax.jit(rollout, static_argnums=0)


class SimResult(NamedTuple):
    metrics: dict
    trajectory: dict | None
    config: RolloutConfig


def simulate(
    plant: Params,
    reference,
    *,
    nominal: Params | None = None,
    gains: ctl.Gains | None = None,
    kind: str = "paper",
    mode: str = "underactuated",
    switching: str = "sat",
    lean_feedforward: bool = True,
    disturbance: Disturbance | None = None,
    duration: float = 10.0,
    dt: float = 1e-3,
    substeps: int = 1,
    integrator: str = "rk4",
    save_every: int = 10,
    fall_angle: float = 1.0,
    settle_time: float = 5.0,
    x0: State | None = None,
    alpha0: float = 0.0,
    dtype=jnp.float32,
    validate_gains: bool = True,
    jit: bool = True,
) -> SimResult:
    """Simulate one closed-loop run: the convenient front door to `rollout`.

    Args:
        plant: the robot that is simulated.
        reference: a reference (SetPoint, Figure8, Line, ...).
        nominal: the controller's own model (default: the plant itself).
        gains: controller gains (default: `Gains.default(nominal)`).
        kind, mode, switching, lean_feedforward: the controller (see `controller`).
        disturbance: generalized forces and sensor noise (default: none).
        duration [s], dt [s], substeps: horizon, integration step, steps per control period.
        save_every: record every this many control steps (0: metrics only).
        x0: initial state (default: on the reference, tilted by alpha0 [rad]).
        dtype: float32 (default) or float64 (needs jax_enable_x64).

    Returns:
        SimResult(metrics dict of numpy scalars, trajectory dict of numpy arrays or None, config).
    """
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True) first")
    nominal = plant if nominal is None else nominal
    ccfg, cp = ctl.make_controller(
        nominal, gains, kind=kind, mode=mode, switching=switching, lean_feedforward=lean_feedforward,
        validate=validate_gains,
    )
    check_reference(reference, ccfg)
    disturbance = Disturbance() if disturbance is None else disturbance
    steps = int(round(duration / (dt * substeps)))
    if save_every:
        steps -= steps % save_every
    cfg = RolloutConfig(
        steps=steps, dt=dt, substeps=substeps, integrator=integrator, save_every=save_every,
        fall_angle=fall_angle, settle_time=settle_time, controller=ccfg,
        sensor_noise=disturbance.has_noise,
    )
    plant_c, cp_c, ref_c, dist_c = cast_floats((plant, cp, reference, disturbance), dtype)
    if x0 is None:
        x0 = initial_state(ccfg, cp_c.nominal, ref_c, alpha0, dtype)
    x0 = State(*(jnp.asarray(v, dtype) for v in x0))
    fn = _rollout_jit if jit else rollout
    final, recs = fn(cfg, plant_c, cp_c, ref_c, dist_c, x0)
    metrics = {k: np.asarray(v) for k, v in summarize(cfg, ref_c, final).items()}
    traj = None
    if recs is not None:
        traj = trajectory_arrays(cfg, x0, ref_c, recs)
    return SimResult(metrics, traj, cfg)


def trajectory_arrays(cfg: RolloutConfig, x0: State, reference, recs) -> dict:
    """Records as named numpy arrays, with t = 0 prepended."""
    n = cfg.steps // cfg.save_every
    t = np.arange(n + 1) * cfg.save_every * cfg.control_period
    st = np.concatenate([np.asarray(State(*x0).to_vector())[None], np.stack([np.asarray(v) for v in recs["state"]], -1)])
    th0, _ = reference.flat(jnp.zeros((), x0[0].dtype))
    px, py = reference.start()
    ref0 = np.array([px, py, float(th0), 0.0, float(x0.alpha)])
    ref = np.concatenate([ref0[None], np.stack([np.asarray(v) for v in recs["ref"]], -1)])
    u = np.stack([np.asarray(v) for v in recs["u"]], -1)
    sl = np.stack([np.asarray(v) for v in recs["sliding"]], -1)
    u = np.concatenate([u[:1], u])
    sl = np.concatenate([sl[:1], sl])
    status = np.concatenate([[0], np.asarray(recs["status"])])
    return {
        "t": t,
        "state": st,
        "reference": ref,
        "torque": u,
        "sliding": sl,
        "status": status,
        "position_error": np.hypot(st[:, 0] - ref[:, 0], st[:, 1] - ref[:, 1]),
    }


def check_reference(reference, ccfg: ctl.ControllerConfig) -> None:
    """Reject references an underactuated robot cannot follow (a constant non-zero tilt)."""
    tilt = getattr(reference, "tilt", 0.0)
    try:
        tilt = float(tilt)
    except TypeError:
        return
    if ccfg.mode == "underactuated" and tilt != 0.0:
        raise ValueError(
            f"tilt set-point {tilt} rad is infeasible in underactuated mode: with two wheel torques "
            "the robot cannot hold a constant non-zero tilt (it would have to accelerate forever); "
            "use --mode fully-actuated for the paper's idealization"
        )
