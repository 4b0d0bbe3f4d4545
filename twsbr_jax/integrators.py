"""The 8-number robot state, its time derivative, and integrators as higher-order functions.

An integrator takes an acceleration function `accel(t, x) -> (omega_dot, v_dot, alpha_ddot)`
and returns `step(t, x, dt) -> x_next`. Inputs held constant over a step (zero-order hold)
are closed over by `accel`, so one integrator serves open-loop runs, the closed loop and tests.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class State(NamedTuple):
    """Full state, one scalar per field (vmap turns each into a contiguous (batch,) array).

    X, Y [m]: axle midpoint in the world; theta [rad]: heading (CCW, 0 faces +X);
    s [m]: distance rolled; alpha [rad]: tilt (positive: centre of mass ahead);
    omega, v, alpha_dot: their rates [rad/s, m/s, rad/s].
    """

    X: jax.Array
    Y: jax.Array
    theta: jax.Array
    s: jax.Array
    alpha: jax.Array
    omega: jax.Array
    v: jax.Array
    alpha_dot: jax.Array

    @classmethod
    def from_vector(cls, x) -> "State":
        x = jnp.asarray(x)
        return cls(*(x[..., i] for i in range(8)))

    def to_vector(self):
        return jnp.stack(self, axis=-1)

    @classmethod
    def zeros(cls, dtype=jnp.float32) -> "State":
        return cls(*(jnp.zeros((), dtype) for _ in range(8)))


Accel = Callable[[jax.Array, State], tuple]


def state_derivative(x: State, acc: tuple) -> State:
    """x_dot given the accelerations; X_dot = v cos(theta), Y_dot = v sin(theta)."""
    w_dot, v_dot, a_dd = acc
    return State(
        X=x.v * jnp.cos(x.theta),
        Y=x.v * jnp.sin(x.theta),
        theta=x.omega,
        s=x.v,
        alpha=x.alpha_dot,
        omega=w_dot,
        v=v_dot,
        alpha_dot=a_dd,
    )


def _axpy(a, dx: State, x: State) -> State:
    return State(*(xi + a * di for xi, di in zip(x, dx)))


def rk4(accel: Accel):
    """Classical 4th-order Runge-Kutta step."""

    def step(t, x: State, dt) -> State:
        k1 = state_derivative(x, accel(t, x))
        k2 = state_derivative(_axpy(dt / 2, k1, x), accel(t + dt / 2, _axpy(dt / 2, k1, x)))
        x3 = _axpy(dt / 2, k2, x)
        k3 = state_derivative(x3, accel(t + dt / 2, x3))
        x4 = _axpy(dt, k3, x)
        k4 = state_derivative(x4, accel(t + dt, x4))
        return State(
            *(xi + dt / 6 * (a + 2 * b + 2 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4))
        )

    return step


def semi_implicit_euler(accel: Accel):
    """Symplectic (semi-implicit) Euler: velocities first, then positions with the new ones."""

    def step(t, x: State, dt) -> State:
        w_dot, v_dot, a_dd = accel(t, x)
        omega, v, alpha_dot = x.omega + dt * w_dot, x.v + dt * v_dot, x.alpha_dot + dt * a_dd
        theta = x.theta + dt * omega
        return State(
            X=x.X + dt * v * jnp.cos(x.theta),
            Y=x.Y + dt * v * jnp.sin(x.theta),
            theta=theta,
            s=x.s + dt * v,
            alpha=x.alpha + dt * alpha_dot,
            omega=omega,
            v=v,
            alpha_dot=alpha_dot,
        )

    return step


INTEGRATORS = {"rk4": rk4, "euler": semi_implicit_euler}


def get_integrator(name: str):
    if name not in INTEGRATORS:
        raise ValueError(f"unknown integrator {name!r}; choose one of {sorted(INTEGRATORS)}")
    return INTEGRATORS[name]
