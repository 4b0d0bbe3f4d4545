"""The closed loop linearized at the upright equilibrium, by `jax.jacfwd` through the actual
plant, the actual hardware and the actual controller of a `Setup`.

- The plant in continuous time, x_dot = A x + B u (x: the 8 `State` fields; u: the wheel
  torques in underactuated mode, or with DC motors the two applied voltages, the torque then
  following each wheel's rate through the motor's torque-speed line, back-EMF included), from
  the model's own accelerations; it is discretized exactly for a zero-order hold over the
  control period T, with a measurement-to-actuation delay d = n T + f T split into the two
  parts of the period in which the older and the newer command act (`discrete_plant`).
- The controller side in discrete time, c+ = Ak c + Bk y, u = Ck c + Dk y (y: the true state at
  the sample, which the sensors read), from one call of the rollout's own pieces: with sensors,
  `model.sensors.read` and `control.estimator.update` (c then holds the estimator's memory
  before the controller's state), the controller's `step` with the reference of a set-point at
  the origin, and with motors the controller's torque-to-voltage model at the wheel rates it
  believes (the encoders' low-passed rates with sensors).

Linearized as: the encoders' quantizer as the identity (its straight-through derivative: the
small-signal view; a limit cycle of one count is not in a linear model), the sensor noise off
and the gyro biases at zero (a bias moves the equilibrium the robot settles at, not the loop's
derivatives while the controller stays in its linear region), no voltage or current limit
active (they are not at rest).

States that nothing else depends on and that never change (X and Y, which no controller here
reads, the estimator's dead-reckoned X and Y, and an integral the mode leaves unused) are
dropped from the closed loop: their eigenvalue 1 says nothing about stability (`reduce`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from twsbr_jax.control import estimator as est_mod
from twsbr_jax.model import dynamics as dyn
from twsbr_jax.model import hardware as hwm
from twsbr_jax.model import sensors
from twsbr_jax.model.integrators import State, state_derivative
from twsbr_jax.sim.reference_table import reference_sample
from twsbr_jax.sim.setup import Setup, cast_floats


class Linearization(NamedTuple):
    """The loop's pieces at the upright equilibrium (float64 NumPy arrays)."""

    A: np.ndarray  # (8, 8) plant, continuous time
    B: np.ndarray  # (8, m)
    Ak: np.ndarray  # (nc, nc) controller side, discrete time
    Bk: np.ndarray  # (nc, 8)
    Ck: np.ndarray  # (m, nc)
    Dk: np.ndarray  # (m, 8)
    period: float  # control period T [s]
    inputs: tuple  # names of the m plant inputs (the loop-break points)
    delay: float = 0.0  # the hardware's measurement-to-actuation delay [s], part of the loop
    controller_states: tuple = ()  # names of the nc controller-side states
    loop_includes: tuple = ()  # the hardware elements in the loop ("delay", "motors", "estimator")


def linearize(setup: Setup) -> Linearization:
    """jacfwd of the plant's ODE and of the controller side's step at the upright equilibrium
    (all states zero, a set-point at the origin). Run in float64 (needs jax_enable_x64)."""
    cfg, data = setup.config, setup.data
    if not jax.config.jax_enable_x64:
        raise ValueError("the linearization runs in float64: switch jax_enable_x64 on (twsbr analyze does)")
    f64 = jnp.float64
    plant, nominal, cparams = cast_floats((data.plant, data.nominal, data.controller), f64)
    hwc = cfg.hardware
    motors, with_sensors = hwc.motors, hwc.sensors
    if motors or with_sensors:
        # The linearization point: no sensor noise, zero gyro biases (see the module's docstring).
        hw = cast_floats(data.hardware, f64)._replace(gyro_bias_pitch=f64(0.0), gyro_bias_yaw=f64(0.0))
        hw_nom = cast_floats(data.hardware_nominal, f64)
        hwc = dataclasses.replace(hwc, sensor_noise=False)
    ctrl, T = cfg.controller, cfg.control_period
    n_u = 2 if cfg.mode == "underactuated" else 3
    r, b = plant.wheel_radius, plant.track / 2

    def ode(xv, u):
        x = State(*xv)
        if motors:  # u: the applied voltages; each wheel's torque follows its rate
            wr, wl = hwm.wheel_rates(r, b, x.omega, x.v, x.alpha_dot)
            tau = (hwm.motor_torque(hw, hwm.applied_voltage(hw, u[0]), wr),
                   hwm.motor_torque(hw, hwm.applied_voltage(hw, u[1]), wl))
            acc = dyn.accel_scalars(plant, x.alpha, x.omega, x.v, x.alpha_dot, *tau)
        elif cfg.mode == "underactuated":
            acc = dyn.accel_scalars(plant, x.alpha, x.omega, x.v, x.alpha_dot, u[0], u[1])
        else:
            z = jnp.zeros((), f64)
            acc = dyn.accel_generalized_force(plant, x.alpha, x.omega, x.v, x.alpha_dot, u[0], u[1], u[2], z, z, z)
        return jnp.stack(state_derivative(x, acc))

    x0, u0 = jnp.zeros(8, f64), jnp.zeros(n_u, f64)
    A, B = jax.jacfwd(ode, argnums=(0, 1))(x0, u0)
    if float(jnp.max(jnp.abs(ode(x0, u0)))) > 1e-12:
        raise ValueError("the upright state at rest is not an equilibrium of this plant (a constant force?)")

    # The reference of a set-point at the origin, as the rollout gives it to the controller.
    from twsbr_jax.scenarios.references import SetPoint

    z = jnp.zeros((), f64)
    ref = reference_sample(cfg, data.nominal, SetPoint(), z, (z, z, z))
    rest = State(*([z] * 8))
    est0 = est_mod.init(rest, (z, z)) if with_sensors else ()
    origin = sensors.encoder_origin(r, b, rest)
    side0 = (est0, ctrl.init(cparams, f64))
    leaves, treedef = jax.tree.flatten(side0)
    nc = len(leaves)
    r0, b0 = nominal.wheel_radius, nominal.track / 2
    # The odometry's geometry (with sensors: the nominal one, or the robot's as calibrated).
    r_odo, b_odo = est_mod.odometry_geometry(hwc, hw, r, b, r0, b0) if with_sensors else (r0, b0)

    def step(cv, yv):
        est, cstate = jax.tree.unflatten(treedef, [cv[i] for i in range(nc)])
        x = State(*yv)
        if with_sensors:  # as the rollout's control step: sensors -> estimator -> controller
            rd = sensors.read(hwc, hw, r, b, plant.gravity, x, origin, None, 0, T)
            est, estimate = est_mod.update(est, rd, hw_nom, r_odo, b_odo, T, jnp.asarray(False), rest)
            seen, rates = estimate.state, estimate.wheel_rates
        else:
            seen = x
            rates = hwm.wheel_rates(r0, b0, x.omega, x.v, x.alpha_dot) if motors else None
        out = ctrl.step(cparams, seen, ref, cstate, T)
        u = [jnp.asarray(v, f64) for v in out.command][:n_u]
        if motors:  # the controller's own motor model turns its torques into voltages
            u = [hwm.torque_to_voltage(hw_nom, u[i], rates[i]) for i in range(2)]
        new = jax.tree.leaves((est, out.state))
        c_next = jnp.stack([jnp.asarray(v, f64) for v in new]) if nc else jnp.zeros(0, f64)
        return c_next, jnp.stack(u)

    cz = jnp.stack([jnp.asarray(v, f64) for v in leaves]) if nc else jnp.zeros(0, f64)
    (Ak, Bk), (Ck, Dk) = jax.jacfwd(step, argnums=(0, 1))(cz, x0)
    names = (("voltage_right", "voltage_left") if motors else ("tau_right", "tau_left") if n_u == 2
             else ("yaw_torque", "forward_force", "pitch_torque"))
    n_est = len(jax.tree.leaves(est0))
    side_names = ([f"estimator.{f}" for f in est_mod.EstimatorState._fields][:n_est]
                  + [f"controller_{i}" for i in range(nc - n_est)])
    delay = float(np.asarray(data.hardware.delay)) if data.hardware is not None else 0.0
    includes = tuple(name for name, on in (("delay", delay > 0), ("motors", motors), ("estimator", with_sensors))
                     if on)
    return Linearization(*(np.asarray(m, float).reshape(s) for m, s in (
        (A, (8, 8)), (B, (8, n_u)), (Ak, (nc, nc)), (Bk, (nc, 8)), (Ck, (n_u, nc)), (Dk, (n_u, 8)))), T, names,
        delay, tuple(side_names), includes)


def _zoh(A, B, h):
    """(e^{A h}, integral_0^h e^{A s} ds B): the exact zero-order-hold discretization over h."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * h, B * h
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def discrete_plant(lin: Linearization, delay: float = 0.0):
    """(Phi, B_late, B_early, n): over one control period with delay d = n T + f T, the command
    of n periods ago acts for the last (1 - f) T (B_late) and the one of n + 1 periods ago for
    the first f T (B_early)."""
    T = lin.period
    if not (np.isfinite(delay) and delay >= 0):
        raise ValueError(f"delay must be finite and >= 0, got {delay!r}")
    n, f = divmod(delay / T, 1.0)
    n = int(n)
    if f > 1 - 1e-12:  # rounding of a whole number of periods
        n, f = n + 1, 0.0
    phi, g_late = _zoh(lin.A, lin.B, (1 - f) * T)
    phi_f, g_first = _zoh(lin.A, lin.B, f * T)
    return phi @ phi_f, g_late, phi @ g_first, n


def delayed_plant(lin: Linearization, delay: float = 0.0):
    """The plant over one control period with the delay's command buffer as states:
    (Ap, Bp, Cp) on (x, u_{k-1}, ..., u_{k-n-1}) with input u_k and output the measured x."""
    Phi, B_late, B_early, n = discrete_plant(lin, delay)
    nx, m = lin.B.shape
    N = n + 1  # commands kept
    size = nx + N * m
    Ap, Bp = np.zeros((size, size)), np.zeros((size, m))

    def slot(j):  # buffer slot j holds u_{k-1-j}
        return slice(nx + j * m, nx + (j + 1) * m)

    Ap[:nx, :nx] = Phi
    if n == 0:
        Bp[:nx] = B_late  # u_k acts for the last (1 - f) T
    else:
        Ap[:nx, slot(n - 1)] = B_late  # u_{k-n}
    Ap[:nx, slot(n)] += B_early  # u_{k-n-1} for the first f T
    Bp[slot(0)] = np.eye(m)
    for j in range(1, N):
        Ap[slot(j), slot(j - 1)] = np.eye(m)
    Cp = np.hstack([np.eye(nx), np.zeros((nx, N * m))])
    return Ap, Bp, Cp


def closed_loop(lin: Linearization, delay: float = 0.0) -> np.ndarray:
    """The closed loop's one-period map on (x, u_{k-1}, ..., u_{k-n-1}, c): the delayed plant
    with u_k = Ck c + Dk x."""
    Ap, Bp, Cp = delayed_plant(lin, delay)
    return np.block([[Ap + Bp @ lin.Dk @ Cp, Bp @ lin.Ck], [lin.Bk @ Cp, lin.Ak]])


def reduce(M: np.ndarray, names: list[str]):
    """Drop the states that nothing depends on and that never change (their column is e_j),
    repeatedly (dropping one can leave another with nothing depending on it)."""
    keep = np.arange(M.shape[0])
    while keep.size:
        sub = M[np.ix_(keep, keep)]
        idle = np.all(sub == np.eye(keep.size), axis=0)
        if not idle.any():
            break
        keep = keep[~idle]
    return M[np.ix_(keep, keep)], [names[i] for i in keep]


def state_names(lin: Linearization, delay: float = 0.0) -> list[str]:
    n = discrete_plant(lin, delay)[3]
    return (list(State._fields) + [f"{u}[k-{j + 1}]" for j in range(n + 1) for u in lin.inputs]
            + list(lin.controller_states or [f"controller_{i}" for i in range(lin.Ak.shape[0])]))
