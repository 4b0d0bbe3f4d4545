"""References: pure functions of time, with derivatives from nested `jax.jvp`.

Each reference gives the flat outputs heading theta_d(t) and forward speed v_d(t); the rolled
distance s_d and the planar position (X_d, Y_d) are integrated alongside in the rollout (no
closed form for the figure eight's arc length). An optional tilt set-point (fully-actuated mode
only) comes from `tilt(t)`. The underactuated controller adds the lean feed-forward alpha_d(t)
computed from the nominal model (`lean_angle`).

References are NamedTuples: their numbers are pytree leaves (they can be batched or traced);
the class picks the formula.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp


def time_derivatives(f, t, order: int):
    """[f(t), f'(t), ..., f^(order)(t)] for a scalar t, by nested forward mode.

    One nested evaluation gives them all (each level's primal outputs are the lower orders): the
    program holds 2^order copies of f, not the 2^(order+1) - 1 of evaluating each order apart
    (the lean feed-forward, a Newton solve inside, is most of a rollout step's program).
    """

    def lift(g):
        def derivs(tt):
            lower, tangent = jax.jvp(g, (tt,), (jnp.ones_like(tt),))
            return (*lower, tangent[-1])

        return derivs

    g = lambda tt: (f(tt),)
    for _ in range(order):
        g = lift(g)
    return list(g(t))


def min_jerk(tau):
    """Minimum-jerk blend 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1], clamped outside."""
    u = jnp.clip(tau, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


class SetPoint(NamedTuple):
    """Set-point (paper scenarios 1 and 2), blended from the start values by minimum jerk.

    heading [rad], distance [m], tilt [rad] (non-zero only in fully-actuated mode),
    blend_time [s] over which the step is smoothed (a raw step gives absurd torques).
    """

    heading: float = 0.0
    distance: float = 0.0
    tilt: float = 0.0
    blend_time: float = 4.0

    def flat(self, t):
        b = min_jerk(t / self.blend_time)
        # v_d is the derivative of the blended distance; written out so s_d integrates exactly.
        return self.heading * b, self.distance * _min_jerk_rate(t, self.blend_time)

    def tilt_at(self, t):
        return self.tilt * min_jerk(t / self.blend_time)

    def start(self):
        return 0.0, 0.0


def _min_jerk_rate(t, T):
    u = jnp.clip(t / T, 0.0, 1.0)
    return 30 * u**2 * (1 - u) ** 2 / T


class Figure8(NamedTuple):
    """Lemniscate X = A sin(W t), Y = (A/2) sin(2 W t), W = 2 pi / period.

    amplitude [m], period [s] of one lap. Heading by differential flatness, on a branch that
    never wraps: the heading of this curve spans [-5pi/4, pi/4], so it is measured from -pi/2.
    """

    amplitude: float = 1.0
    period: float = 20.0

    def _xy_rate(self, t):
        w = 2 * jnp.pi / self.period
        return self.amplitude * w * jnp.cos(w * t), self.amplitude * w * jnp.cos(2 * w * t)

    def flat(self, t):
        xd, yd = self._xy_rate(t)
        theta = -jnp.pi / 2 + jnp.arctan2(xd, -yd)
        return theta, jnp.sqrt(xd**2 + yd**2)

    def tilt_at(self, t):
        return jnp.zeros_like(t)

    def start(self):
        return 0.0, 0.0


class Line(NamedTuple):
    """Straight line at constant speed [m/s] along heading [rad], started at speed."""

    speed: float = 0.5
    heading: float = 0.0

    def flat(self, t):
        return self.heading + 0 * t, self.speed + 0 * t

    def tilt_at(self, t):
        return jnp.zeros_like(t)

    def start(self):
        return 0.0, 0.0


class Excite(NamedTuple):
    """A motion that excites what a straight line or a figure eight leaves unidentified
    (`twsbr simulate --scenario excite`, docs/identification.md): forward and backward driving
    with two incommensurate frequencies (the accelerations that tell the body's mass from its
    centre-of-mass height) while the heading swings with two others (yaw accelerations: the yaw
    inertia, the track). speed [m/s] and turn_rate [rad/s]: peak forward speed and yaw rate;
    period [s]: of the slowest component. Starts at rest in speed, heading 0."""

    speed: float = 0.3
    turn_rate: float = 1.0
    period: float = 5.0

    def flat(self, t):
        w = 2 * jnp.pi / self.period
        v = self.speed * (0.6 * jnp.sin(w * t) + 0.4 * jnp.sin(2.3 * w * t))
        # yaw rate = turn_rate (0.7 cos(1.3 w t) + 0.3 cos(3.1 w t)), peak turn_rate at t = 0
        theta = self.turn_rate * (0.7 * jnp.sin(1.3 * w * t) / (1.3 * w) + 0.3 * jnp.sin(3.1 * w * t) / (3.1 * w))
        return theta, v

    def tilt_at(self, t):
        return jnp.zeros_like(t)

    def start(self):
        return 0.0, 0.0


def Turn(angle: float = jnp.pi / 2, blend_time: float = 3.0) -> SetPoint:
    """Turn on the spot by `angle` [rad] (default 90 degrees)."""
    return SetPoint(heading=angle, distance=0.0, tilt=0.0, blend_time=blend_time)


REFERENCE_PARAMS = {
    SetPoint: ("heading", "distance", "tilt", "blend_time"),
    Figure8: ("amplitude", "period"),
    Line: ("speed", "heading"),
    Excite: ("speed", "turn_rate", "period"),
}


class RefSample(NamedTuple):
    """The reference at one instant, as the controller sees it (all scalars)."""

    theta: jax.Array
    omega: jax.Array
    omega_dot: jax.Array
    s: jax.Array
    v: jax.Array
    v_dot: jax.Array
    alpha: jax.Array
    alpha_dot: jax.Array
    alpha_ddot: jax.Array
    X: jax.Array
    Y: jax.Array


def flat_derivatives(ref, t, order: int = 2):
    """([theta, omega, omega_dot, ...], [v, v_dot, v_ddot, ...]) up to `order` derivatives."""
    derivs = time_derivatives(lambda tt: jnp.stack(ref.flat(tt)), t, order)
    return [d[0] for d in derivs], [d[1] for d in derivs]


def _lean_coefficients(p):
    """(M l, rho r m22, rho r M l, M g l, J) of the lean equation (rho = 1 when the motors react
    on the body, else 0)."""
    M, l, r = p.body_mass, p.com_height, p.wheel_radius
    rho = 1.0 if p.body_reaction else 0.0
    m22 = M + 2 * p.wheel_mass + 2 * p.wheel_inertia_axle / r**2
    return M * l, rho * r * m22, rho * r * M * l, M * p.gravity * l, p.body_inertia_roll - p.body_inertia_yaw + M * l**2


def _lean_residual(p, a, accel, omega):
    """(rho r m22 + M l cos a) accel + rho r h2 + h3 at alpha_dot = 0: zero at the lean angle."""
    ml, rm22, rml, mgl, J = _lean_coefficients(p)
    w2 = omega**2
    sa, ca = jnp.sin(a), jnp.cos(a)
    return (rm22 + ml * ca) * accel - rml * sa * w2 - sa * (mgl + w2 * J * ca)


def _lean_residual_and_slope(p, a, accel, omega):
    """(F, dF/da) of the lean equation at tilt a."""
    return jax.jvp(lambda aa: _lean_residual(p, aa, accel, omega), (a,), (jnp.ones_like(a),))


@functools.partial(jax.custom_jvp, nondiff_argnums=(3,))
def lean_angle(p, accel, omega, iterations: int = 3):
    """Quasi-static lean alpha_d that lets an underactuated robot accelerate at `accel` [m/s^2]
    while turning at `omega` [rad/s] (docs/control.md, lean feed-forward).

    Solves (rho r m22 + M l cos a) accel + rho r h2 + h3 = 0 with alpha_dot = 0 (rho = 1 when
    the motors react on the body, else 0) by Newton's method from the small-angle solution; a
    fixed number of iterations keeps it a static program.

    Derivatives (any order, any argument) by the implicit function theorem at the solution,
    da = -dF / F_a, rather than through the Newton iterations: exact for the solved equation
    and a much smaller program under the nested jvp of the feed-forward's alpha_dot and
    alpha_ddot (the rollout computes those for every control step).
    """
    ml, rm22, rml, mgl, J = _lean_coefficients(p)
    w2 = omega**2
    a = (rm22 + ml) * accel / (mgl + rml * w2 + w2 * J)
    for _ in range(iterations):
        fa, dfa = _lean_residual_and_slope(p, a, accel, omega)
        a = a - fa / dfa
    return a


@lean_angle.defjvp
def _lean_angle_jvp(iterations, primals, tangents):
    p, accel, omega = primals
    dp, daccel, domega = tangents
    a = lean_angle(p, accel, omega, iterations)
    _, f_a = _lean_residual_and_slope(p, a, accel, omega)
    _, df = jax.jvp(lambda pp, ac, om: _lean_residual(pp, a, ac, om), (p, accel, omega), (dp, daccel, domega))
    return a, -df / f_a
