"""An LQR baseline on the upright linearization, with nominal inverse-dynamics feed-forward,
as a `Controller` (no controller state)."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.control.protocol import ControlOut
from twsbr_jax.model import dynamics as dyn
from twsbr_jax.model.params import Params


class LQRParams(NamedTuple):
    nominal: Params  # the model of the feed-forward and of the linearization
    gain: Any  # K (2, 6) on [theta, s, alpha, omega, v, alpha_dot] errors


@dataclasses.dataclass(frozen=True)
class LQRController:
    mode: str = "underactuated"

    def __post_init__(self):
        if self.mode != "underactuated":
            raise ValueError("the LQR baseline drives the two wheel torques: use mode 'underactuated'")

    def init(self, params: LQRParams, dtype):
        return ()

    def step(self, params: LQRParams, x, ref, state, period: float) -> ControlOut:
        p0 = params.nominal
        err = (
            x.theta - ref.theta,
            x.s - ref.s,
            x.alpha - ref.alpha,
            x.omega - ref.omega,
            x.v - ref.v,
            x.alpha_dot - ref.alpha_dot,
        )
        k = params.gain
        fb = [-sum(k[i, j] * err[j] for j in range(6)) for i in range(2)]
        m11, m22, m23, _ = dyn._mass_terms(p0, ref.alpha)
        h1, h2, _ = dyn._bias(p0, ref.alpha, ref.omega, ref.v, ref.alpha_dot)
        q1, q2, _ = dyn._friction(p0, ref.omega, ref.v, ref.alpha_dot)
        tau_yaw = m11 * ref.omega_dot + h1 - q1
        force = m22 * ref.v_dot + m23 * ref.alpha_ddot + h2 - q2
        rad, b = p0.wheel_radius, p0.track / 2
        tau_r = dyn.saturate(p0, rad * force / 2 + rad * tau_yaw / (2 * b) + fb[0])
        tau_l = dyn.saturate(p0, rad * force / 2 - rad * tau_yaw / (2 * b) + fb[1])
        zero = jnp.zeros_like(tau_r)
        return ControlOut((tau_r, tau_l, zero), (), (zero, zero, zero, zero))


def upright_linearization(p: Params):
    """(A, B) of [theta, s, alpha, omega, v, alpha_dot] at upright rest, by jax.jacfwd."""
    p = p.astype(jnp.float64) if jax.config.jax_enable_x64 else p

    def f(z, u):
        acc = dyn.accel_scalars(p, z[2], z[3], z[4], z[5], u[0], u[1])
        return jnp.concatenate([z[3:], jnp.stack(acc)])

    z0, u0 = jnp.zeros(6), jnp.zeros(2)
    return np.asarray(jax.jacfwd(f, 0)(z0, u0)), np.asarray(jax.jacfwd(f, 1)(z0, u0))


def lqr_gain(p: Params, q=(10.0, 10.0, 100.0, 1.0, 1.0, 1.0), r=(1.0, 1.0)):
    """Continuous-time LQR gain K (2, 6) for u = -K (x - x_d) at upright (scipy's Riccati)."""
    from scipy.linalg import solve_continuous_are

    a, b = upright_linearization(p)
    qm, rm = np.diag(q), np.diag(r)
    s = solve_continuous_are(a, b, qm, rm)
    return np.linalg.solve(rm, b.T @ s)


