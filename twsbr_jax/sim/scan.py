"""The closed loop as one `lax.scan`: reference row -> measurement -> controller -> integrator,
with streaming metrics in the carry.

Design for the heavy users (Monte Carlo, tuning):
- every number arrives in `SetupData` (plant, nominal model, controller params, reference,
  disturbance, initial state), so `vmap` over any of its leaves batches robots; static choices
  live in the hashable `RolloutConfig`.
- the state is a tuple of scalars, so a batch is eight contiguous arrays.
- metrics are accumulated in the carry: no trajectory is stored unless asked for
  (`save_every > 0` records every save_every control steps).
- a fall (|alpha| > fall_angle) or a non-finite state freezes the state and the controller state
  from then on and sets the status, so nothing downstream sees NaN.

Status codes: see `status`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.backend import materialize
from twsbr_jax.control import estimator as est_mod
from twsbr_jax.model import dynamics as dyn
from twsbr_jax.model import hardware as hwm
from twsbr_jax.model import sensors
from twsbr_jax.model.contact import contact_constants, contact_margins
from twsbr_jax.model.integrators import STEP_AND_ACCEL, State
from twsbr_jax.model.params import Params, validity_mask
from twsbr_jax.scenarios.disturbances import Disturbance
from twsbr_jax.sim.reference_table import REF_BLOCK, RefRow, reference_rows
from twsbr_jax.sim.setup import RolloutConfig, SetupData

from twsbr_jax.sim.status import FELL, INVALID, LIFTOFF, NONFINITE, OK, SLIP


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
    min_normal_force: Any  # [N], the smaller wheel's, over the steps run (starts at the largest float)
    max_friction_ratio_sq: Any  # the largest (|tangential| / normal force)^2 of a wheel (N > 0)
    contact_barrier: Any  # 0.25 per step frozen by liftoff or slip (the tuner's failure term)
    # With DC motors, per control step: the squared wheel torque [(N m)^2] the supply and the
    # driver could not give (`_hardware_substeps`); 0 without motors.
    sum_sq_undelivered_torque: Any

    @classmethod
    def zeros(cls, zero):
        """Every metric starts at `zero` (a scalar, or a batched zero under vmap)."""
        return cls(*([zero] * len(cls._fields)))


class Carry(NamedTuple):
    x: State
    ref_int: tuple  # integrated (s_d, X_d, Y_d)
    controller: Any  # the controller's state
    u_prev: tuple
    status: Any
    k: Any
    metrics: Metrics
    hw: Any = ()  # `HardwareCarry` when the hardware is not ideal, else ()


class HardwareCarry(NamedTuple):
    """What the hardware adds to the carry: the delay line (per command component, the commands
    of the last delay_slots periods, newest first; () without delay) and, with DC motors, the
    running max |applied voltage| [V] and max |armature current| [A] (None without motors);
    with sensors, the controller's estimator (`control.estimator.EstimatorState`, else None)."""

    history: tuple
    max_abs_voltage: Any = None
    max_abs_current: Any = None
    estimator: Any = None
    # With DC motors: the largest |voltage| the controller asked for before the supply's clip [V],
    # and |current| the applied voltage drove before the driver's limit [A] (None without motors).
    max_abs_voltage_demand: Any = None
    max_abs_current_demand: Any = None


class RefRecord(NamedTuple):
    """The reference recorded beside the state: position (X, Y), heading, distance, tilt."""

    X: Any
    Y: Any
    theta: Any
    s: Any
    alpha: Any


class Record(NamedTuple):
    """What a recording rollout stores every save_every control steps (leading time axis)."""

    state: State
    reference: RefRecord
    command: tuple
    info: tuple  # the controller's diagnostics (the paper law: r_theta, r_s, r_alpha, sigma)
    status: Any
    # With sensors: the State the controller saw at the start of the recorded step (its estimate
    # of the state one control period before `state`); () without.
    measured: Any = ()


def _plant_accel(cfg: RolloutConfig, plant: Params, disturbance: Disturbance, u, consts):
    if cfg.mode == "underactuated":
        # The hot path: constants precomputed per robot, B1 sat(u) once per control period.
        uf = tuple(materialize(q) for q in dyn.input_forces(consts, u[0], u[1]))

        def accel_fast(t, x: State):
            d = disturbance.force(t)
            return dyn.accel_fast(consts, x.alpha, x.omega, x.v, x.alpha_dot, uf, d)

        return accel_fast

    def accel(t, x: State):
        d1, d2, d3 = disturbance.force(t)
        return dyn.accel_generalized_force(plant, x.alpha, x.omega, x.v, x.alpha_dot, *u, d1, d2, d3)

    return accel


def _hardware_substeps(cfg: RolloutConfig, plant, nominal, disturbance, consts, kc, hw, hw_nom, step_and_accel, u,
                       meas, x, t, k, hcarry: "HardwareCarry", rates=None):
    """One control period's integration steps with the hardware: the delay line and DC motors.

    The actuator command of this period (wheel torques, or with motors the voltages the
    controller's nominal motor model gives for them at the measured wheel rates: `rates` from the
    encoders with sensors, else from the measured state `meas`) enters the
    delay line; integration step j of the period applies the command of period
    floor((k S + j - n) / S), n = round(delay / dt) integration steps of delay, S = substeps:
    a delay of whole periods shifts by whole periods, a fractional one switches commands inside
    the period. Before the first command arrives the wheels get no torque: zero torque, or with
    motors the driver's outputs off (no current), as a driver is until it is first commanded (a
    zero voltage would short the motors and brake a robot that starts moving). k: the control
    period's index. Returns the state, the hardware carry, the
    wheel contact's (smallest normal force, largest squared friction ratio) over the steps, and
    the squared wheel torque [(N m)^2] the motors could not give (summed over the wheels: the
    voltage asked above the supply times N Kt / R, and the mean over the steps of the current
    the driver cut times N Kt; 0 without motors): `Metrics.sum_sq_undelivered_torque`.
    """
    hwc = cfg.hardware
    S, dt = cfg.substeps, cfg.dt
    zero = jnp.zeros_like(u[0])
    act = u
    max_vd = hcarry.max_abs_voltage_demand  # None without motors
    undelivered_sq = zero
    if hwc.motors:
        # Without sensors, computed here exactly as before sensors existed (the same program).
        wr, wl = rates if rates is not None else hwm.wheel_rates(nominal.wheel_radius, nominal.track / 2, meas.omega,
                                                                 meas.v, meas.alpha_dot)
        demand = (hwm.voltage_demand(hw_nom, u[0], wr), hwm.voltage_demand(hw_nom, u[1], wl))
        act = (hwm.applied_voltage(hw_nom, demand[0]), hwm.applied_voltage(hw_nom, demand[1]), zero)
        max_vd = jnp.maximum(hcarry.max_abs_voltage_demand, jnp.maximum(jnp.abs(demand[0]), jnp.abs(demand[1])))
        # The torque the supply cannot give, as the controller's own motor model sees it: each
        # volt asked above the supply is N Kt / R of wheel torque not delivered.
        per_volt = hw_nom.gear_ratio * hw_nom.torque_constant / hw_nom.resistance
        undelivered_sq = sum((jnp.maximum(jnp.abs(d) - hw_nom.voltage_limit, 0.0) * per_volt) ** 2 for d in demand)
    act = tuple(materialize(a) for a in act)
    history = ()
    if hwc.delay_slots:
        L = hwc.delay_slots
        n = jnp.clip(jnp.round(hw.delay / dt), 0, L * S - 1).astype(jnp.int32)
        whole, frac = n // S, n % S
        lines = [jnp.stack((a,) + h) for a, h in zip(act, hcarry.history)]  # index i: i periods ago
        new = tuple(materialize(jnp.take(line, whole)) for line in lines)
        old = tuple(materialize(jnp.take(line, whole + 1)) for line in lines)
        per_step = [tuple(jnp.where(j < frac, o, w) for o, w in zip(old, new)) for j in range(S)]
        # Whether step j's command was computed at t >= 0 (period k - whole, or k - whole - 1).
        driven = [jnp.where(j < frac, k >= whole + 1, k >= whole) for j in range(S)]
        history = tuple((a,) + h[:-1] for a, h in zip(act, hcarry.history))
    else:
        per_step = [act] * S
        driven = [None] * S

    max_v, max_i, max_id = hcarry.max_abs_voltage, hcarry.max_abs_current, hcarry.max_abs_current_demand

    def substep(xj, tj, cmd, drv):
        """One integration step from xj at tj with the held command: (state, contact's smallest
        normal force and squared friction ratio at its start, with motors: largest |voltage|,
        largest |current| asked, squared torque the driver cut)."""
        motor = None
        if hwc.motors:
            volts = (hwm.applied_voltage(hw, cmd[0]), hwm.applied_voltage(hw, cmd[1]))
            accel = _motor_accel(consts, hw, disturbance, volts, drv)
            wr, wl = hwm.wheel_rates(consts.r, consts.b, xj.omega, xj.v, xj.alpha_dot)
            amps = (jnp.abs(hwm.current_demand(hw, volts[0], wr)), jnp.abs(hwm.current_demand(hw, volts[1], wl)))
            if drv is not None:  # outputs off: no voltage applied, no current
                volts = tuple(jnp.where(drv, v, 0.0) for v in volts)
                amps = tuple(jnp.where(drv, a, 0.0) for a in amps)
            # ... and each ampere the driver cuts is N Kt of wheel torque.
            per_amp = hw.gear_ratio * hw.torque_constant
            cut_sq = sum((jnp.maximum(a - hw.current_limit, 0.0) * per_amp) ** 2 for a in amps)
            motor = (jnp.maximum(jnp.abs(volts[0]), jnp.abs(volts[1])), jnp.maximum(*amps), cut_sq)
        else:
            accel = _plant_accel(cfg, plant, disturbance, cmd, consts)
        return _step_and_contact(step_and_accel, kc, disturbance, accel, tj, xj, dt) + (motor,)

    acc0 = (None, None, max_v, max_i, max_id, undelivered_sq)
    xn, acc = _over_substeps(cfg, substep, lambda c, o: _fold_substep(hw, S, c, o), x, acc0, t, per_step, driven)
    n_min, ratio_sq, max_v, max_i, max_id, undelivered_sq = acc
    return xn, HardwareCarry(history, max_v, max_i, None, max_vd, max_id), n_min, ratio_sq, undelivered_sq


def _fold_substep(hw, S: int, acc, out):
    """The period's running (n_min, ratio_sq, max_v, max_i, max_id, undelivered_sq) after one
    substep's `out` = (state, n, ratio_sq, motor) (`motor` None without motors, whose four
    running values then stay None). n_min and ratio_sq start as None: the first substep's own."""
    n_min, ratio_sq, max_v, max_i, max_id, und = acc
    _, nj, rj, motor = out
    if n_min is not None:
        nj, rj = jnp.minimum(n_min, nj), jnp.maximum(ratio_sq, rj)
    if motor is not None:
        v_abs, asked, cut_sq = motor
        max_v = jnp.maximum(max_v, v_abs)
        max_i = jnp.maximum(max_i, jnp.minimum(asked, hw.current_limit))  # |clip(i)| = min(|i|, limit)
        max_id = jnp.maximum(max_id, asked)
        und = und + cut_sq / S  # averaged over the substeps
    return nj, rj, max_v, max_i, max_id, und


def _over_substeps(cfg: RolloutConfig, substep, fold, x, acc, t, per_step, driven):
    """The control period's S integration steps: x through substep(x_j, t_j, per_step[j],
    driven[j]), t_j = t + j dt, folding each one's outputs into `acc` with fold(acc, out).

    S = 1: one call. S > 1: a `lax.scan` over j, its body one integration step, under
    `jax.checkpoint` when the rollout rematerializes (`cfg.checkpoint`). Unrolled, the S steps
    made one loop body S times larger: on the paper robot's 200 Hz profile (S = 5) its
    value_and_grad compiled in 62 s and ran 8.4 times its forward pass (measured 2026-12-22,
    docs/performance.md, "A control period's integration steps")."""
    S, dt = cfg.substeps, cfg.dt
    if S == 1:
        out = substep(x, t, per_step[0], driven[0])
        return out[0], fold(acc, out)
    # t_j - t as python's j * dt, so that t_j is the float the unrolled steps computed.
    offsets = jnp.asarray([j * dt for j in range(S)], jnp.result_type(t))
    commands = tuple(jnp.stack(c) for c in zip(*per_step))
    # A loop carry needs values: the smallest normal force from +max, the largest ratio from -inf;
    # their zero is batched like x and carries its tangent (a select), as they will after one
    # substep, so that the inner scan is batched and differentiated in one pass, not two.
    zero = jnp.where(False, x.alpha, 0.0)
    acc = (zero + jnp.finfo(zero.dtype).max, zero - jnp.inf) + tuple(acc[2:])
    driven = None if driven[0] is None else jnp.stack(driven)
    if cfg.remat_parts:
        substep = jax.checkpoint(substep, prevent_cse=False)  # inside a scan: safe (JAX docs)

    def body(c, xs):
        off, cmd, drv = xs
        out = substep(c[0], t + off, cmd, drv)
        return (out[0], fold(c[1], out)), None

    (x, acc), _ = jax.lax.scan(body, (x, acc), (offsets, commands, driven))
    return x, acc


def _motor_accel(consts, hw, disturbance: Disturbance, volts, driven=None):
    """Accelerations with the applied voltages held: each wheel's torque follows its rate at
    every integrator stage (the torque-speed line of `model.hardware`), then the torque limit.
    driven: False where the driver's outputs are still off (no torque); None: always on."""

    def accel(t, x: State):
        wr, wl = hwm.wheel_rates(consts.r, consts.b, x.omega, x.v, x.alpha_dot)
        tau = (hwm.motor_torque(hw, volts[0], wr), hwm.motor_torque(hw, volts[1], wl))
        if driven is not None:
            tau = tuple(jnp.where(driven, v, 0.0) for v in tau)
        uf = dyn.input_forces(consts, *tau)
        return dyn.accel_fast(consts, x.alpha, x.omega, x.v, x.alpha_dot, uf, disturbance.force(t))

    return accel


def _step_and_contact(step_and_accel, kc, disturbance: Disturbance, accel, t, x: State, dt):
    """(state after one integration step of dt from x at t, smaller normal force [N], squared
    friction ratio): the wheel contact at the start of every integration step, from the
    accelerations the step computed there (docs/model.md, "Wheel contact")."""
    xn, acc = step_and_accel(accel, t, x, dt)
    return (xn,) + _contact(kc, disturbance, t, x, acc)


def _contact(kc, disturbance: Disturbance, t, x: State, acc):
    """(smaller normal force [N], squared friction ratio needed) of the two wheels at state x,
    with the model's accelerations `acc` there (the integrator's first stage: no extra model
    evaluation); see `model.contact.contact_margins`."""
    # Only the disturbance is external: motor torques act between body and wheels, and so do the
    # fully-actuated idealization's yaw and forward forces (taken as produced through the wheels,
    # as the motors produce them; its pitch torque, a couple on the body, moves no contact force).
    return contact_margins(kc, x.alpha, x.omega, x.v, x.alpha_dot, acc, tuple(disturbance.force(t)))


def _where_tree(pred, a, b):
    return jax.tree.map(lambda u, v: jnp.where(pred, u, v), a, b)


def _floating_leaves(tree):
    return [v for v in jax.tree.leaves(tree) if jnp.issubdtype(jnp.result_type(v), jnp.floating)]


def _holds_model(cparams) -> bool:
    """Whether the controller params have a `nominal` field: the controller's model of the robot,
    one for the whole batch, left out of the per-robot copies and the start carry's tangents."""
    return hasattr(cparams, "_fields") and "nominal" in cparams._fields


def _tuned_part(cparams):
    """The controller params but their `nominal` field (see `_holds_model`)."""
    if _holds_model(cparams):
        return tuple(getattr(cparams, f) for f in cparams._fields if f != "nominal")
    return cparams


def _per_robot_copy(cparams, per_robot):
    """`cparams` with every floating leaf of `_tuned_part` plus a batched zero. Copying the shared
    nominal model too would batch the controller's model terms for nothing (and, measured, change
    the last float32 bits of the bench's work through XLA's fusion)."""
    add = lambda g: g + per_robot if jnp.issubdtype(jnp.result_type(g), jnp.floating) else g  # noqa: E731
    if _holds_model(cparams):
        return cparams._replace(**{f: jax.tree.map(add, getattr(cparams, f)) for f in cparams._fields if f != "nominal"})
    return jax.tree.map(add, cparams)


def rollout(cfg: RolloutConfig, data: SetupData):
    """Simulate one robot. Pure; jit with `cfg` static, vmap over any leaf of `data`.

    Returns:
        (final Carry, records) where records is None when cfg.save_every == 0, else a `Record`
        of arrays with a leading time axis (cfg.steps // cfg.save_every entries, t_1 first).
    """
    plant, nominal, cparams, reference, disturbance, x0 = data[:6]
    hwc = cfg.hardware
    hw, hw_nom = data.hardware, data.hardware_nominal
    if not hwc.is_ideal and (hw is None or hw_nom is None):
        raise ValueError("a RolloutConfig with hardware needs SetupData.hardware and hardware_nominal (make_setup)")
    dtype = jnp.result_type(x0[0])
    tc = cfg.control_period
    ctrl = cfg.controller
    valid = validity_mask(plant)
    # An invalid sample is simulated with the nominal parameters (so no NaN is ever computed)
    # and reported by status; its numbers are discarded by the caller.
    plant = _where_tree(valid, plant, nominal)
    limit = plant.torque_limit
    # Loop invariants, computed once per robot rather than inside every fused loop of every step.
    consts = dyn.plant_constants(plant)
    kc = contact_constants(plant)
    mu_sq = cfg.friction_coefficient**2
    step_and_accel = STEP_AND_ACCEL[cfg.integrator]
    # Per-robot copies of the controller's numbers (batched like the plant under vmap, unchanged
    # otherwise): reverse mode then accumulates their cotangents per robot inside the loop and
    # sums over the batch once, after it, instead of two reduction kernels per gain and step (42
    # of the 239 kernels of a backward step, measured).
    per_robot = jax.lax.stop_gradient(0 * plant.body_mass)
    cparams = _per_robot_copy(cparams, per_robot)
    # The robot's sensor-noise key, once per robot (a loop invariant).
    noise_key = sensors.noise_key(hw.sensor_seed) if hwc.sensor_noise else None
    # Where the encoders' counters read zero: the start state's wheel angles (a loop invariant).
    encoder_origin = (sensors.encoder_origin(consts.r, consts.b, State(*(jnp.asarray(v, dtype) for v in x0)))
                      if hwc.sensors else None)

    # The odometry's geometry (nominal, or the robot's as calibrated): a loop invariant.
    r_odo, b_odo = (est_mod.odometry_geometry(hwc, hw, consts.r, consts.b, nominal.wheel_radius, nominal.track / 2)
                    if hwc.sensors else (None, None))

    def control_step(carry: Carry, row: RefRow):
        x, k = carry.x, carry.k
        t = k.astype(dtype) * tc
        s_d, x_d, y_d = carry.ref_int
        ref = row.sample._replace(s=s_d, X=x_d, Y=y_d)

        def control_law(x, k, ref, est, cstate):
            seen, est_state, rates = x, None, None
            if hwc.sensors:
                # The sensors read the true state; the controller sees only the estimate.
                rd = sensors.read(hwc, hw, consts.r, consts.b, plant.gravity, x, encoder_origin, noise_key, k, tc)
                # x0: the start state as the carry starts from it (cast and batched below, before the scan).
                est_state, estimate = est_mod.update(est, rd, hw_nom, r_odo, b_odo, tc, k == 0, x0)
                seen = State(*(materialize(v) for v in estimate.state))
                rates = estimate.wheel_rates
            meas = disturbance.measure(seen, k) if cfg.sensor_noise else seen
            out = ctrl.step(cparams, meas, ref, cstate, tc)
            u = tuple(materialize(jnp.asarray(ui, dtype)) for ui in out.command)
            return u, out, est_state, meas, rates

        if cfg.remat_parts:
            # the law and each integration step (in `_over_substeps`) are rematerialized apart,
            # the period as a whole not (`_segmented_scan`): why in RolloutConfig.remat_parts
            control_law = jax.checkpoint(control_law, prevent_cse=False)
        u, out, est_state, meas, rates = control_law(x, k, ref, carry.hw.estimator if hwc.sensors else None,
                                                     carry.controller)
        if hwc.is_ideal:
            accel = _plant_accel(cfg, plant, disturbance, u, consts)

            def substep(xj, tj, cmd, drv):
                return _step_and_contact(step_and_accel, kc, disturbance, accel, tj, xj, cfg.dt) + (None,)

            acc0 = (None,) * 6
            xn, acc = _over_substeps(cfg, substep, lambda c, o: _fold_substep(None, cfg.substeps, c, o), x, acc0, t,
                                     [u] * cfg.substeps, [None] * cfg.substeps)
            n_min, ratio_sq = acc[:2]
            hw_new = ()
            undelivered_sq = None
        else:
            xn, hw_new, n_min, ratio_sq, undelivered_sq = _hardware_substeps(
                cfg, plant, nominal, disturbance, consts, kc, hw, hw_nom, step_and_accel, u, meas, x, t, k, carry.hw, rates)
            hw_new = hw_new._replace(estimator=est_state)
        ref_int = tuple(a + b for a, b in zip(carry.ref_int, row.increment))
        xn = State(*(materialize(v) for v in xn))

        alive = carry.status == OK
        finite = jnp.all(jnp.stack([jnp.isfinite(v) for v in xn]))
        fell = finite & (jnp.abs(xn.alpha) > cfg.fall_angle)
        # A contact failure at the step's start (or a substep's) freezes the robot at x, before
        # the step: the floor could not have produced that step.
        liftoff = n_min < 0
        slip = ~liftoff & (ratio_sq > mu_sq)
        status = jnp.where(
            alive,
            jnp.where(liftoff, LIFTOFF, jnp.where(slip, SLIP, jnp.where(finite, jnp.where(fell, FELL, OK), NONFINITE))),
            carry.status,
        )
        # Computed once and stored (as 0/1), not once per frozen field.
        accept = materialize(jnp.where(alive & finite & ~liftoff & ~slip, 1.0, 0.0).astype(dtype)) != 0
        x_new = _where_tree(accept, xn, x)
        cstate = _where_tree(accept, out.state, carry.controller)
        u = _where_tree(accept, u, carry.u_prev)  # not the torques of a step that went non-finite
        hw_new = _where_tree(accept, hw_new, carry.hw)

        # Metrics at t_{k+1}, against the reference at the same time.
        th_d = row.theta_next
        pos_sq = (x_new.X - ref_int[1]) ** 2 + (x_new.Y - ref_int[2]) ** 2
        pos_err = safe_sqrt(pos_sq)
        settled = k >= cfg.first_settled_step  # (k + 1) T > settle_time, in integers
        m = carry.metrics
        used = 2 if cfg.mode == "underactuated" else 3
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
            # Not from a step whose accelerations went non-finite (that run is reported nonfinite).
            min_normal_force=jnp.where(alive & ~jnp.isnan(n_min), jnp.minimum(m.min_normal_force, n_min),
                                       m.min_normal_force),
            max_friction_ratio_sq=jnp.where(alive & ~jnp.isnan(ratio_sq), jnp.maximum(m.max_friction_ratio_sq, ratio_sq),
                                            m.max_friction_ratio_sq),
            contact_barrier=m.contact_barrier + jnp.where((status == LIFTOFF) | (status == SLIP), 0.25, 0.0),
            sum_sq_undelivered_torque=m.sum_sq_undelivered_torque
            + (0.0 if undelivered_sq is None else jnp.where(alive, undelivered_sq, 0.0)),
        )
        new = Carry(x_new, ref_int, cstate, u, status, k + 1, metrics, hw_new)
        rec = None
        if cfg.save_every:
            rec = Record(
                state=x_new,
                reference=RefRecord(ref_int[1], ref_int[2], th_d, ref_int[0], ref.alpha),
                command=u,
                info=tuple(out.info),
                status=status,
                measured=meas if hwc.sensors else (),
            )
        return new, rec

    # The carry starts as it will be after one step, so that the scans' batching and
    # differentiation rules settle in one pass over the step instead of re-processing it (the
    # inner scan up to three times): batched like the plant (per_robot is a batched zero under
    # vmap), and, for what depends on the controller's numbers, with their (zero) tangent: a
    # select rather than 0 * gain, so that a non-finite gain (a bad sample) cannot make the start
    # itself NaN.
    zero = per_robot.astype(dtype)
    zero_g = zero + jnp.where(False, sum(jnp.sum(v) for v in _floating_leaves(_tuned_part(cparams))), 0.0).astype(dtype)
    x0 = State(*(jnp.asarray(v, dtype) + zero_g for v in x0))
    px, py = reference.start()
    cstate0 = jax.tree.map(lambda v: jnp.asarray(v, dtype) + zero_g, ctrl.init(cparams, dtype))
    carry0 = Carry(
        x=x0,
        ref_int=(zero, zero + px, zero + py),
        controller=cstate0,
        u_prev=(zero_g, zero_g, zero_g),
        status=jnp.where(valid, OK, INVALID).astype(jnp.int32),
        k=jnp.zeros((), jnp.int32),
        # alive_steps: a count, no gain tangent. The smallest normal force starts above any (the
        # largest finite number: the carry stays finite; `summarize` reports it as missing).
        metrics=Metrics.zeros(zero_g)._replace(alive_steps=zero, min_normal_force=zero_g + jnp.finfo(dtype).max),
        hw=() if hwc.is_ideal else HardwareCarry(
            history=tuple((zero_g,) * hwc.delay_slots for _ in range(3)) if hwc.delay_slots else (),
            max_abs_voltage=zero_g if hwc.motors else None,
            max_abs_current=zero_g if hwc.motors else None,
            estimator=_estimator_start(consts, x0, hw, hw_nom) if hwc.sensors else None,
            max_abs_voltage_demand=zero_g if hwc.motors else None,
            max_abs_current_demand=zero_g if hwc.motors else None,
        ),
    )

    def rows_from(k0, n):
        """The reference rows of control steps k0 .. k0 + n - 1."""
        return reference_rows(cfg, nominal, reference, k0, n, dtype)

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
    return _segmented_scan(rows_from, control_step, carry0, cfg.steps, cfg.checkpoint,
                           remat_steps=not cfg.remat_parts), None


def _estimator_start(consts, x0: State, hw, hw_nom):
    """The estimator before step 0: x0's pose and wheel rates, encoders at zero, and x0's tilt
    with the error a settled filter has: the controller's tau times the robot's gyro bias
    (control.estimator)."""
    rates = hwm.wheel_rates(consts.r, consts.b, x0.omega, x0.v, x0.alpha_dot)
    return est_mod.init(x0, rates, est_mod.steady_tilt_error(hw_nom.tilt_filter_tau, hw.gyro_bias_pitch))


def _segmented_scan(rows_from, step, carry, steps: int, checkpoint: int, remat_steps: bool = True):
    """`steps` applications of `step`, in segments that share one reference table.

    checkpoint 0: segments of REF_BLOCK steps (or fewer: a divisor of `steps` when there is a
    good one, so that no remainder segment is compiled as a second copy of the step).
    checkpoint >= 1: every step is rematerialized under `jax.checkpoint` (reverse mode keeps a
    step's carry, not its hundreds of intermediates), unless `remat_steps` is False (a step of
    several integration steps rematerializes its parts itself: `rollout`); checkpoint k > 1
    also makes each segment of k steps a `jax.checkpoint`, whose boundary carries alone are
    kept across the horizon (its
    reference table is computed outside that checkpoint: kept, not recomputed, in the backward
    pass). Same forward values in every case.
    """
    if checkpoint and remat_steps:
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
    """Per-robot scalar metrics (the metrics.json keys) from the final carry. Works batched.

    The metrics "after settle" are NaN (null in JSON) when the run ends before the settle time:
    they do not exist, and 0 would read as perfect tracking."""
    m = final.metrics
    steps = cfg.steps
    n_settled = cfg.settled_steps

    def after_settle(v):
        return v if n_settled else jnp.full_like(v, jnp.nan)

    t_end = jnp.asarray(cfg.duration, final.x.theta.dtype)
    th_d, _ = reference.flat(t_end)
    return {
        "max_position_error_m": m.max_position_error,
        "max_position_error_after_settle_m": after_settle(m.max_position_error_after_settle),
        "rms_position_error_m": safe_sqrt(m.sum_sq_position_error / steps),
        "rms_position_error_after_settle_m": after_settle(
            safe_sqrt(m.sum_sq_position_error_after_settle / max(n_settled, 1))),
        "max_abs_tilt_rad": m.max_abs_tilt,
        "final_heading_error_rad": th_d - final.x.theta,
        "final_distance_error_m": final.ref_int[0] - final.x.s,
        "final_tilt_rad": final.x.alpha,
        "max_abs_torque_Nm": m.max_abs_torque,
        # NaN (null in JSON) for a run whose contact was never evaluated (non-finite at once).
        "min_normal_force_N": jnp.where(m.min_normal_force == jnp.finfo(m.min_normal_force.dtype).max, jnp.nan,
                                        m.min_normal_force),
        "max_friction_ratio": safe_sqrt(m.max_friction_ratio_sq),
        **({"max_abs_voltage_V": final.hw.max_abs_voltage, "max_abs_current_A": final.hw.max_abs_current,
            # What the loop asked for before the limits (above the limit: the motors saturated).
            "max_abs_voltage_demand_V": final.hw.max_abs_voltage_demand,
            "max_abs_current_demand_A": final.hw.max_abs_current_demand}
           if cfg.hardware.motors else {}),
        "fell": final.status == FELL,
        "status": final.status,
    }


