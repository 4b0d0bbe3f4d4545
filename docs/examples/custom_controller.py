"""Bring your own controller: a cascaded PID, run by `simulate`, the Monte Carlo and the tuner,
without touching the package.

A controller is a hashable object with `mode`, `init(params, dtype)` and
`step(params, measurement, reference, state, period) -> ControlOut` (see
twsbr_jax/control/protocol.py), plus a params pytree with its numbers. This one is the classic
two-loop balance controller:

    outer loop (position):  alpha_cmd = alpha_ref - kp_pos (s - s_ref) - kd_pos (v - v_ref)
    inner loop (tilt, PID): F = kp_tilt e + ki_tilt int(e) + kd_tilt (alpha_dot - alpha_dot_ref),
                            e = alpha - alpha_cmd
    yaw (PD):               D = kp_yaw (theta_ref - theta) + kd_yaw (omega_ref - omega)
    wheels:                 tau_R = (F + D) / 2,  tau_L = (F - D) / 2

Its default gains are the upright LQR of the paper preset written in cascade form (F's
coefficients on alpha, alpha_dot, s and v, and D's on theta and omega), so it balances by
construction; the reference's lean feed-forward (alpha_ref) does the rest.

    python docs/examples/custom_controller.py            # 40 s figure eight, 1024 robots, 30 tuning steps
    python docs/examples/custom_controller.py --quick    # seconds (what the test runs)
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import NamedTuple

import twsbr_jax as tw

tw.configure()  # before jax is imported: one XLA host device per core

import jax.numpy as jnp  # noqa: E402

from twsbr_jax import montecarlo as mc  # noqa: E402
from twsbr_jax.tuning.optimize import tune  # noqa: E402
from twsbr_jax.tuning.problem import Problem, ProblemSpec  # noqa: E402


class PIDGains(NamedTuple):
    """The numbers of the cascaded PID (every one positive: the signs are in the law)."""

    kp_tilt: float = 27.09  # [N m / rad]
    ki_tilt: float = 1.0  # [N m / (rad s)]
    kd_tilt: float = 4.98  # [N m s / rad]
    kp_pos: float = 0.165  # [rad / m]
    kd_pos: float = 0.31  # [rad s / m]
    kp_yaw: float = 4.47  # [N m / rad]
    kd_yaw: float = 1.98  # [N m s / rad]


@dataclasses.dataclass(frozen=True)
class CascadedPID:
    """Two wheel torques from a position loop around a tilt PID, plus a yaw PD."""

    mode: str = "underactuated"

    def init(self, params: PIDGains, dtype):
        return jnp.zeros((), dtype)  # the integral of the tilt error

    def step(self, params: PIDGains, x, ref, integral, period: float) -> tw.ControlOut:
        g = params
        alpha_cmd = ref.alpha - g.kp_pos * (x.s - ref.s) - g.kd_pos * (x.v - ref.v)
        e = x.alpha - alpha_cmd
        force = g.kp_tilt * e + g.ki_tilt * integral + g.kd_tilt * (x.alpha_dot - ref.alpha_dot)
        yaw = g.kp_yaw * (ref.theta - x.theta) + g.kd_yaw * (ref.omega - x.omega)
        command = ((force + yaw) / 2, (force - yaw) / 2, jnp.zeros_like(force))
        return tw.ControlOut(command, integral + period * e, (alpha_cmd,))


def make(duration: float, gains: PIDGains = PIDGains()) -> tw.Setup:
    """The paper robot tracking the 1 m / 20 s figure eight with the cascaded PID."""
    return tw.make_setup(tw.Params.paper(), tw.Figure8(amplitude=1.0, period=20.0), controller=CascadedPID(),
                         controller_params=gains, duration=duration, name="figure8")


def run_simulate(duration: float) -> dict:
    res = tw.simulate(make(duration).with_config(save_every=10))
    return {k: float(res.metrics[k]) for k in ("max_position_error_m", "max_abs_tilt_rad", "max_abs_torque_Nm")} | {
        "status": tw.STATUS_NAMES[int(res.metrics["status"])]}


def run_montecarlo(duration: float, samples: int) -> dict:
    exp = mc.make_experiment(make(duration), spec=mc.uncertainty.UncertaintySpec.default(0.2))
    res = mc.run_sweep(exp, samples, seed=0, progress=False)
    summary = mc.summarize_samples(res.samples, uncertain=exp.spec.param_fields)
    return {"samples": samples, "success_rate": summary["success_rate"], "p95_max_position_error_m": summary["quantiles"]["p95"]}


def run_tune(duration: float, iterations: int) -> dict:
    """Adam on the nominal tracking cost, over the PID's own params pytree (all seven gains)."""
    problem = Problem(ProblemSpec(objective="nominal", dtype="float32"), make(duration))
    res = tune(problem, "adam", iterations, progress=False, method_kwargs={"lr": 0.1})
    start, best = res["history"][0]["val"], res["best_val"]
    return {"tuned": list(problem.gmap.names), "start_cost": start, "tuned_cost": best,
            "tuned_gains": problem.gmap.named(res["best_z"])}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short horizon, few robots and iterations")
    args = ap.parse_args(argv)
    duration, samples, iterations = (6.0, 64, 4) if args.quick else (40.0, 1024, 30)
    out = {"simulate": run_simulate(duration), "montecarlo": run_montecarlo(duration, samples),
           "tune": run_tune(duration, iterations)}
    s, m, t = out["simulate"], out["montecarlo"], out["tune"]
    print(f"simulate: {s['status']}, max position error {s['max_position_error_m'] * 1e3:.1f} mm, "
          f"max |tilt| {s['max_abs_tilt_rad']:.3f} rad, max |torque| {s['max_abs_torque_Nm']:.2f} N m")
    print(f"montecarlo: {m['samples']} robots +-20 %, success {m['success_rate']:.1%}, "
          f"p95 max position error {m['p95_max_position_error_m'] * 1e3:.1f} mm")
    print(f"tune: {len(t['tuned'])} gains ({', '.join(t['tuned'])}), cost {t['start_cost']:.4g} -> {t['tuned_cost']:.4g}")
    return out


if __name__ == "__main__":
    main()
