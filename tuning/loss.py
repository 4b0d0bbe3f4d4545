"""The tuning loss: per-robot tracking cost, its residual-vector form, and risk measures.

Per robot, over the horizon (means over control steps, so the scale does not depend on the
horizon or dt):

    L = w_pos   mean |p - p_d|^2          position error [m^2]
      + w_head  mean (theta_d - theta)^2  heading error [rad^2]
      + w_tilt  mean (alpha_d - alpha)^2  tilt error against the lean feed-forward [rad^2]
      + w_eff   mean (tau_R^2 + tau_L^2)  control effort [(N m)^2]
      + w_exc   mean excess^2             torque beyond the torque limit, and with DC motors the
                                          torque the supply and the driver could not give [(N m)^2]
      + w_tv    TV(tau) / T               chattering: total variation of the torques per second
      + w_bar   mean (|alpha| - fall/2)_+^2   fall barrier [rad^2]
      + w_bar   0.25 x (steps frozen by a wheel liftoff or slip) / steps   contact failure

Default weights (`LossWeights`) and why:
- position 1 /m^2: the quantity the paper's claim is about; L is "mean squared position error
  plus small terms". Default gains on the paper figure eight give about 6.4e-6 m^2.
- heading and tilt 1e-2 /rad^2: 0.01 rad of heading or tilt error costs as much as 1 mm of
  position error (the prototype of docs/tuning.md used 0.01 on the tilt).
- effort 1e-6 /(N m)^2: a tie-breaker, not a trade-off driver. The torques on the figure eight
  are mostly the feed-forward the trajectory needs (mean square about 0.018 (N m)^2, i.e.
  1.8e-8 in L): a larger weight would make "track worse" the cheapest way to lower the loss.
- torque excess 1 /(N m)^2: 0.01 N m over the limit, held, costs as much as 10 mm of error.
  With DC motors the same term holds what the motors could not give: each volt the controller's
  motor model asks above the supply is N Kt / R of torque (0.45 N m/V on the paper's realistic
  profile), each ampere the driver cuts N Kt (0.9 N m/A). So a gain set that asks for more than
  the hardware has pays for it as for torque beyond a limit, whichever limit it is.
- chattering 1e-7 s/(N m): the default gains give about 0.2 N m/s (2e-8 in L); a chattering
  controller (TV one or two orders higher) is penalised at the level of the tracking cost.
- fall barrier 1 /rad^2: once the robot falls its state freezes past the fall angle
  (|alpha| > 1 rad), so the barrier accumulates about 0.25 per remaining step: a fall dominates
  every other term, stays finite, and its gradient (through the tilt at which the state froze
  and the time of the fall) points back towards gains that do not fall.
- contact failure, the same weight: a robot whose wheel lifts off or slips (statuses liftoff,
  slip) freezes where the floor gave out, often upright, where the fall barrier would not see it.
  It adds 0.25 per remaining step, the least a fall's barrier adds, so a contact failure counts
  like a fall. That term has no gradient (a step function of the failure's time): gradient
  methods see its value (line searches, the best-on-validation choice), CMA-ES sees it fully.
  It is exactly 0 for a robot that keeps its wheels down, so such losses are unchanged.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from twsbr_jax.sim.scan import safe_sqrt


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of the per-robot loss (see the module docstring for units and reasons)."""

    position: float = 1.0
    heading: float = 1e-2
    tilt: float = 1e-2
    effort: float = 1e-6
    torque_excess: float = 1.0
    chattering: float = 1e-7
    tilt_barrier: float = 1.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def robot_loss(metrics, steps: int, duration: float, w: LossWeights):
    """L from the streaming metrics of a final carry (works batched: scalars or (N,))."""
    m = metrics
    return (
        w.position * m.sum_sq_position_error / steps
        + w.heading * m.sum_sq_heading_error / steps
        + w.tilt * m.sum_sq_tilt_error / steps
        + w.effort * m.sum_sq_effort / steps
        + w.torque_excess * (m.sum_sq_torque_excess + m.sum_sq_undelivered_torque) / steps
        + w.chattering * m.torque_variation / duration
        + w.tilt_barrier * (m.sum_sq_tilt_excess + m.contact_barrier) / steps
    )


def robot_residuals(metrics, records, steps: int, duration: float, fall_angle: float, torque_limit, w: LossWeights,
                    motors: bool = False):
    """The residual vector r of one robot, sum(r^2) ~= L (for Gauss-Newton / LM).

    The tracking, effort, excess and barrier terms come from the decimated trajectory (one
    residual per saved step and component, scaled by sqrt(w / n)): their squares average the
    same quantities as the streaming means, sampled every save_every steps. The total variation
    is not a sum of squares; it enters as one residual sqrt(w_tv TV / T), the contact
    failure term as one residual sqrt(w_bar barrier / steps), and (`motors`: the run has DC
    motors) the torque they could not give as one residual sqrt(w_exc undelivered / steps).
    """
    st, ref, u = records.state, records.reference, records.command
    n = st.X.shape[-1]
    x_d, y_d, th_d, al_d = ref.X, ref.Y, ref.theta, ref.alpha
    sc = lambda wi: jnp.sqrt(wi / n)  # noqa: E731
    parts = [
        sc(w.position) * (st.X - x_d),
        sc(w.position) * (st.Y - y_d),
        sc(w.heading) * (th_d - st.theta),
        sc(w.tilt) * (al_d - st.alpha),
        sc(w.effort) * u[0],
        sc(w.effort) * u[1],
        sc(w.tilt_barrier) * jnp.maximum(jnp.abs(st.alpha) - 0.5 * fall_angle, 0.0),
    ]
    finite_limit = jnp.isfinite(torque_limit)
    lim = jnp.where(finite_limit, torque_limit, 0.0)
    for ui in u[:2]:
        parts.append(sc(w.torque_excess) * jnp.where(finite_limit, jnp.maximum(jnp.abs(ui) - lim, 0.0), 0.0))
    tv = safe_sqrt(w.chattering * metrics.torque_variation / duration, floor=1e-30)
    contact = safe_sqrt(w.tilt_barrier * metrics.contact_barrier / steps)  # liftoff / slip, like a fall
    extra = [tv, contact]
    if motors:  # (static) what DC motors could not give, one residual from the streaming sum; runs
        # without motors keep the residual vector they had (and their LM checkpoints with it)
        extra.append(safe_sqrt(w.torque_excess * metrics.sum_sq_undelivered_torque / steps))
    return jnp.concatenate([jnp.ravel(p) for p in parts] + [jnp.reshape(v, (1,)) for v in extra])


# ------------------------------------------------------------------ risk over a batch
def cvar_exact(losses, level: float):
    """Empirical CVaR_level (Rockafellar-Uryasev at the empirical quantile): the mean of the
    worst (1 - level) fraction of the losses. Used for validation and reports."""
    t = jnp.quantile(losses, level)
    return t + jnp.mean(jnp.maximum(losses - t, 0.0)) / (1.0 - level)


def cvar_terms(losses, level: float, kappa: float, iterations: int = 60):
    """(t*, smooth excess_i) of the smooth CVaR  min_t  t + mean(excess_i(t)) / (1 - level).

    Rockafellar-Uryasev with the hinge replaced by a softplus of temperature tau = kappa *
    mean(losses) (relative, so the smoothing follows the loss as it falls by orders of
    magnitude). The minimising t* is found exactly, by bisection on dF/dt = 1 - mean(sigmoid(
    (L - t) / tau)) / (1 - level) (monotone: F is convex in t), and held without gradient: by
    the envelope theorem the gradient of min_t F is dF/dz at t*, so the objective's value and its
    gradient agree, which a line search (L-BFGS) relies on. (Holding t at the empirical quantile
    instead, as an earlier version did, gives a gradient that is not the derivative of the
    value, and L-BFGS stalled on it.)
    """
    tau = kappa * jnp.mean(losses) + 1e-30
    lc, tc = jax.lax.stop_gradient(losses), jax.lax.stop_gradient(tau)

    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        slope = 1.0 - jnp.mean(jax.nn.sigmoid((lc - mid) / tc)) / (1.0 - level)
        return jnp.where(slope > 0, lo, mid), jnp.where(slope > 0, mid, hi)

    lo, hi = jax.lax.fori_loop(0, iterations, bisect, (jnp.min(lc) - 40 * tc, jnp.max(lc) + 40 * tc))
    t = 0.5 * (lo + hi)
    excess = tau * jax.nn.softplus((losses - t) / tau)
    return t, excess


def cvar_smooth(losses, level: float, kappa: float = 0.1):
    """Smooth CVaR_level of a batch of losses (what the optimisers minimise for `cvar`)."""
    t, excess = cvar_terms(losses, level, kappa)
    return t + jnp.mean(excess) / (1.0 - level)
