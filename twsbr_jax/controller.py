"""The robust nominal-model controller of Cuong & Co (2024), and an LQR baseline.

    tau = tau_m + Kp r + Ki int(r) + Kr sw(r / phi),   r = e_dot + Lambda e,
    tau_m = M0 zeta_dd_r + C0 zeta_d_r + G0 + F0       (the controller's own nominal Params)

Two modes (CONTROL.md):
- 'fully-actuated': tau in R^3 applied as a generalized force (the paper's idealization, the
  case its Lyapunov proof covers).
- 'underactuated' (default): yaw by the paper's law on r_theta; the (s, alpha) pair through the
  forward force F on the combined sliding variable sigma = r_alpha + c r_s; two wheel torques out,
  saturated at the nominal torque limit.

Gain vectors have one entry per coordinate [theta, s, alpha]. In underactuated mode entry 0
drives yaw and entry 1 drives sigma (the channel of the forward force); entry 2 is unused.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import dynamics as dyn
from ._pytree import is_concrete, register_validated_dataclass
from .params import Params

MODES = ("underactuated", "fully-actuated")
SWITCHING = ("sat", "tanh", "sign")
KINDS = ("paper", "lqr")


@dataclasses.dataclass(frozen=True)
class Gains:
    """Controller gains (a pytree; every entry a leaf, so populations of gains vmap).

    Attributes:
        lam: (lambda_theta, lambda_s, lambda_alpha) of r = e_dot + Lambda e [1/s].
        c: weight of r_s in sigma = r_alpha + c r_s (underactuated mode) [rad/m].
            Stable iff 0 < c < 1/a (see `critical_c`).
        kp, ki, kr: proportional, integral and robust (switching) gains, one per
            coordinate [theta, s, alpha]; see the module docstring for underactuated mode.
        phi: boundary-layer width of the switching function.
    """

    lam: Any
    c: Any
    kp: Any
    ki: Any
    kr: Any
    phi: Any

    def __post_init__(self):
        for name in ("lam", "kp", "ki", "kr"):
            v = getattr(self, name)
            if not all(is_concrete(x) for x in jax.tree.leaves(v)):
                return
            a = np.asarray(v, dtype=float)
            if a.shape[-1:] != (3,):
                raise ValueError(f"Gains.{name} needs 3 entries (theta, s, alpha), got {v!r}")
            _positive(f"Gains.{name}", a)
        for name in ("c", "phi"):
            v = getattr(self, name)
            if is_concrete(v):
                _positive(f"Gains.{name}", np.asarray(v, dtype=float))
        lam = np.asarray(self.lam, dtype=float)
        if np.any(lam[..., 2] <= lam[..., 1]):
            raise ValueError(
                f"Gains.lam: lambda_alpha ({lam[..., 2]}) must exceed lambda_s ({lam[..., 1]}) "
                "for the underactuated zero dynamics to be stable"
            )

    def replace(self, **changes) -> "Gains":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        def conv(v):
            a = np.asarray(v, dtype=float)
            return a.tolist() if a.ndim else float(a)

        return {f.name: conv(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "Gains":
        names = {f.name for f in dataclasses.fields(cls)}
        missing, extra = names - set(d), set(d) - names - {"comment", "command", "preset", "meta"}
        if missing:
            raise ValueError(f"gains are missing field(s) {sorted(missing)}")
        if extra:
            raise ValueError(f"unknown gains field(s) {sorted(extra)}")
        vals = {}
        for n in names:
            v = d[n]
            try:
                a = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"Gains.{n} must be numeric, got {v!r}") from None
            vals[n] = tuple(float(x) for x in a) if a.ndim else float(a)
        return cls(**vals)

    @classmethod
    def default(cls, params: Params | None = None) -> "Gains":
        """Gains that balance and track on every preset.

        The paper preset's values (CONTROL.md's prototype, slightly firmer yaw) are rescaled for
        another robot so that the closed-loop rates stay the same: yaw gains by the nominal yaw
        inertia, sigma gains by 1/|beta| (the forward-force-to-sigma gain), and c by the robot's
        stability bound 1/a (keeping c a = 0.51).
        """
        base = Params.paper()
        params = base if params is None else params
        c_base = 4.0
        c = c_base * critical_c(params) / critical_c(base)
        s_yaw = float(_yaw_inertia(params) / _yaw_inertia(base))
        s_sig = float(abs(sigma_gain(base, c_base)) / abs(sigma_gain(params, c)))
        return cls(
            lam=(5.0, 2.0, 5.0),
            c=float(c),
            kp=(20.0 * s_yaw, 50.0 * s_sig, 50.0),
            ki=(1.0 * s_yaw, 5.0 * s_sig, 5.0),
            kr=(0.5 * s_yaw, 1.0 * s_sig, 1.0),
            phi=0.05,
        )


register_validated_dataclass(Gains)


def _positive(name, a):
    bad = a[~(np.isfinite(a) & (a > 0))]
    if bad.size:
        raise ValueError(f"{name} must be finite and > 0, got {bad.flat[0]!r}")


def _yaw_inertia(p: Params):
    return dyn._mass_terms(p, 0.0)[0]


def critical_c(p: Params):
    """1/a: sigma = r_alpha + c r_s is stable on sigma = 0 iff 0 < c < 1/a (and
    lambda_alpha > lambda_s > 0). a = (m33 + r M l)/(r m22 + M l) with body reaction,
    m33 / (M l) without."""
    _, m22, m23, m33 = dyn._mass_terms(p, 0.0)
    r = p.wheel_radius
    if p.body_reaction:
        return (r * m22 + m23) / (m33 + r * m23)
    return m23 / m33


def sigma_gain(p: Params, c, alpha=0.0):
    """beta = d(sigma_dot)/dF under the nominal model (negative when 0 < c < 1/a)."""
    _, m22, m23, m33 = dyn._mass_terms(p, alpha)
    rho = 1.0 if p.body_reaction else 0.0
    r = p.wheel_radius
    det = m22 * m33 - m23**2
    b_s = (m33 + rho * r * m23) / det
    b_a = (-rho * r * m22 - m23) / det
    return b_a + c * b_s


def check_gains(gains: Gains, params: Params, mode: str = "underactuated") -> Gains:
    """Validate the gains against the nominal robot (c inside (0, 1/a) in underactuated mode)."""
    if mode == "underactuated":
        cc = float(critical_c(params))
        c = np.asarray(gains.c, dtype=float)
        if np.any(c >= cc):
            raise ValueError(
                f"Gains.c = {float(np.max(c)):.4g} must lie in (0, 1/a) = (0, {cc:.4g}) for this "
                "robot: at c >= 1/a the sigma surface is unstable"
            )
    return gains


def save_gains(path, gains: Gains, **meta) -> None:
    from .io import write_json_atomic

    write_json_atomic(path, {**gains.to_dict(), **({"meta": meta} if meta else {})})


def load_gains(path, params: Params | None = None, mode: str = "underactuated") -> Gains:
    """Read a gains JSON file (as written by `save_gains`), validated."""
    try:
        with open(path) as f:
            d = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"gains file {str(path)!r} does not exist") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"gains file {str(path)!r} is not valid JSON: {e}") from None
    if not isinstance(d, dict):
        raise ValueError(f"gains file {str(path)!r} must hold a JSON object")
    g = Gains.from_dict(d)
    return check_gains(g, params, mode) if params is not None else g


# --------------------------------------------------------------------- the law
@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Static choices of the controller (they change the compiled program)."""

    kind: str = "paper"
    mode: str = "underactuated"
    switching: str = "sat"
    lean_feedforward: bool = True

    def __post_init__(self):
        for name, allowed in (("kind", KINDS), ("mode", MODES), ("switching", SWITCHING)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"unknown controller {name} {getattr(self, name)!r}; choose one of {list(allowed)}")
        if self.kind == "lqr" and self.mode != "underactuated":
            raise ValueError("the LQR baseline drives the two wheel torques: use mode 'underactuated'")


class ControllerParams(NamedTuple):
    """The controller's numbers: its own nominal model, gains, and the LQR gain (2, 6)."""

    nominal: Params
    gains: Gains
    lqr_gain: Any = None


def switch(kind: str, r, phi):
    if kind == "sign":
        return jnp.sign(r)
    if kind == "sat":
        return jnp.clip(r / phi, -1.0, 1.0)
    return jnp.tanh(r / phi)


class ControlOut(NamedTuple):
    u: tuple  # (tau_R, tau_L, 0) in underactuated mode; generalized force (3) when fully actuated
    integrand: tuple  # d/dt of the integral state (r_theta, r_s or sigma, r_alpha or 0)
    sliding: tuple  # (r_theta, r_s, r_alpha, sigma)


def _nominal_terms(p0: Params, x, zr_d):
    """M0 blocks, C0 zeta_d_r, and G0 - Q_friction0 at the measured state."""
    m11, m22, m23, m33 = dyn._mass_terms(p0, x.alpha)
    M, l = p0.body_mass, p0.com_height
    J = p0.body_inertia_roll - p0.body_inertia_yaw + M * l**2
    s, c = jnp.sin(x.alpha), jnp.cos(x.alpha)
    c1 = J * s * c * x.alpha_dot * zr_d[0] + M * l * s * x.omega * zr_d[1] + J * s * c * x.omega * zr_d[2]
    c2 = -M * l * s * x.omega * zr_d[0] - M * l * s * x.alpha_dot * zr_d[2]
    c3 = -J * s * c * x.omega * zr_d[0]
    g3 = -M * p0.gravity * l * s
    f1, f2, f3 = dyn._friction(p0, x.omega, x.v, x.alpha_dot)
    return (m11, m22, m23, m33), (c1, c2, c3 + g3), (-f1, -f2, -f3)


def _identity(v):
    return v


def paper_control(cfg: ControllerConfig, cp: ControllerParams, x, ref, integral, mat=_identity) -> ControlOut:
    """The paper's law at measured state x (a State), reference sample ref (RefSample).

    `mat` marks values read by several outputs so that the rollout can have XLA compute them
    once (see `rollout._materializer`); it is the identity for any other caller.
    """
    g, p0 = cp.gains, cp.nominal
    lam = g.lam
    e = (ref.theta - x.theta, ref.s - x.s, ref.alpha - x.alpha)
    ed = (ref.omega - x.omega, ref.v - x.v, ref.alpha_dot - x.alpha_dot)
    refdd = (ref.omega_dot, ref.v_dot, ref.alpha_ddot)
    refd = (ref.omega, ref.v, ref.alpha_dot)
    r = tuple(ed[i] + lam[i] * e[i] for i in range(3))
    zr_d = tuple(refd[i] + lam[i] * e[i] for i in range(3))
    zr_dd = tuple(refdd[i] + lam[i] * ed[i] for i in range(3))
    (m11, m22, m23, m33), cg, f0 = _nominal_terms(p0, x, zr_d)

    def pi_robust(i, sv):
        return g.kp[i] * sv + g.ki[i] * integral[i] + g.kr[i] * switch(cfg.switching, sv, g.phi)

    if cfg.mode == "fully-actuated":
        tm = (
            m11 * zr_dd[0] + cg[0] + f0[0],
            m22 * zr_dd[1] + m23 * zr_dd[2] + cg[1] + f0[1],
            m23 * zr_dd[1] + m33 * zr_dd[2] + cg[2] + f0[2],
        )
        u = tuple(tm[i] + pi_robust(i, r[i]) for i in range(3))
        zero = jnp.zeros_like(r[0])
        return ControlOut(u, r, (r[0], r[1], r[2], zero))

    # Underactuated. Yaw: the paper's law on r_theta gives the yaw torque.
    tau_yaw = m11 * zr_dd[0] + cg[0] + f0[0] + pi_robust(0, r[0])
    # (s, alpha): nominal accelerations are affine in F: s_dd = b_s F + f_s, a_dd = b_a F + f_a.
    rho = 1.0 if p0.body_reaction else 0.0
    rad = p0.wheel_radius
    det = m22 * m33 - m23**2
    # Q_friction - h at the measured state, rows 2 and 3 (h with the actual rates, not zeta_d_r).
    _, h2, h3 = dyn._bias(p0, x.alpha, x.omega, x.v, x.alpha_dot)
    q2, q3 = -f0[1] - h2, -f0[2] - h3
    b_s, f_s = (m33 + rho * rad * m23) / det, (m33 * q2 - m23 * q3) / det
    b_a, f_a = (-rho * rad * m22 - m23) / det, (m22 * q3 - m23 * q2) / det
    beta = b_a + g.c * b_s
    sigma = r[2] + g.c * r[1]
    f_m = (zr_dd[2] + g.c * zr_dd[1] - f_a - g.c * f_s) / beta
    force = mat(f_m + jnp.sign(beta) * pi_robust(1, sigma))
    tau_yaw = mat(tau_yaw)
    b = p0.track / 2
    tau_r = dyn.saturate(p0, rad * force / 2 + rad * tau_yaw / (2 * b))
    tau_l = dyn.saturate(p0, rad * force / 2 - rad * tau_yaw / (2 * b))
    zero = jnp.zeros_like(sigma)
    return ControlOut((tau_r, tau_l, zero), (r[0], sigma, zero), (r[0], r[1], r[2], sigma))


def lqr_control(cfg: ControllerConfig, cp: ControllerParams, x, ref, integral, mat=_identity) -> ControlOut:
    """LQR on the upright linearization plus nominal inverse-dynamics feed-forward."""
    p0 = cp.nominal
    err = (
        x.theta - ref.theta,
        x.s - ref.s,
        x.alpha - ref.alpha,
        x.omega - ref.omega,
        x.v - ref.v,
        x.alpha_dot - ref.alpha_dot,
    )
    k = cp.lqr_gain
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
    return ControlOut((tau_r, tau_l, zero), (zero, zero, zero), (zero, zero, zero, zero))


def control(cfg: ControllerConfig, cp: ControllerParams, x, ref, integral, mat=_identity) -> ControlOut:
    law = lqr_control if cfg.kind == "lqr" else paper_control
    return law(cfg, cp, x, ref, integral, mat)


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


def make_controller(
    nominal: Params,
    gains: Gains | None = None,
    *,
    kind: str = "paper",
    mode: str = "underactuated",
    switching: str = "sat",
    lean_feedforward: bool = True,
    validate: bool = True,
):
    """(ControllerConfig, ControllerParams) ready for the rollout.

    `validate=False` skips the 0 < c < 1/a check (to demonstrate that the condition is real).
    """
    cfg = ControllerConfig(kind=kind, mode=mode, switching=switching, lean_feedforward=lean_feedforward)
    gains = Gains.default(nominal) if gains is None else gains
    if validate:
        check_gains(gains, nominal, mode)
    k = lqr_gain(nominal) if kind == "lqr" else None
    return cfg, ControllerParams(nominal=nominal, gains=gains, lqr_gain=k)


__all__ = [
    "Gains",
    "ControllerConfig",
    "ControllerParams",
    "make_controller",
    "critical_c",
    "sigma_gain",
    "check_gains",
    "save_gains",
    "load_gains",
    "lqr_gain",
    "upright_linearization",
]
