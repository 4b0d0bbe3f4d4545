"""`twsbr analyze`: the closed loop linearized at the upright equilibrium, its eigenvalues and
margins, and the nonlinear response to a small set-point step.

    twsbr analyze --gains tuned --out analysis
        -> analysis/analysis.json, bode.png, nyquist.png, step_response.png
"""

from __future__ import annotations

import math

import numpy as np

from twsbr_jax.cli import options as cli


def add_arguments(p) -> None:
    cli.add_common(p, scenario_default="setpoint")
    p.set_defaults(dtype="float64")  # the linearization and its margins are validation work
    p.add_argument("--step", type=cli.positive_float, default=0.05, help="set-point step in distance [m]")
    p.add_argument("--step-duration", type=cli.positive_float, default=10.0, help="step response length [s]")
    p.add_argument("--step-blend", type=cli.positive_float, default=2.0,
                   help="the step is blended over this time [s] (minimum jerk): a raw step asks an inverted "
                        "pendulum for an unbounded lean")
    p.add_argument("--max-delay", type=cli.positive_float, default=1.0, help="delay-margin search limit [s]")
    p.add_argument("--out", default="analysis", help="output directory")
    p.add_argument("--no-plots", action="store_true")


def step_metrics(t, s, target: float) -> dict:
    """Rise time (10 % to 90 %), settling time (last exit from the 2 % band) and overshoot [%] of
    s(t) towards `target` (s(0) = 0)."""
    t, s = np.asarray(t, float), np.asarray(s, float)
    frac = s / target
    above10, above90 = np.flatnonzero(frac >= 0.1), np.flatnonzero(frac >= 0.9)
    rise = float(t[above90[0]] - t[above10[0]]) if above10.size and above90.size else None
    outside = np.flatnonzero(np.abs(frac - 1.0) > 0.02)
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] == len(t) - 1:
        settle = None  # never settles within the run
    else:
        settle = float(t[outside[-1] + 1])
    return {"rise_time_s": rise, "settling_time_s": settle,
            "overshoot_percent": float(max(0.0, frac.max() - 1.0) * 100.0)}


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # float64: the user asked for an analysis
    import jax.numpy as jnp

    from twsbr_jax.analysis import margins as mg
    from twsbr_jax.analysis.linearize import linearize
    from twsbr_jax.io import staged_results, write_json_atomic
    from twsbr_jax.scenarios.references import SetPoint
    from twsbr_jax.sim.simulate import simulate
    from twsbr_jax.sim.status import STATUS_NAMES

    args.dtype = "float64"
    opts = cli.setup_options(args)
    out = cli.prepare_out(args.out)
    if args.switching == "sign":
        raise cli.UserError("--switching sign has no linearization (its derivative is 0 almost everywhere); "
                            "analyze sat (default) or tanh")
    setup = cli.build_setup(args, opts, dtype=jnp.float64)
    lin = linearize(setup)
    eig = mg.eigenvalues(lin)
    stable = all(e.stable for e in eig)
    omega = mg.frequency_grid(lin.period)
    L = mg.loop_transfer(lin)
    loops = {}
    if stable:
        for i, name in enumerate(lin.inputs):
            loops[name] = mg.siso_margins(mg.single_loop(L, i), omega)._asdict()
        both = mg.disk_margin(L, omega)
        loops["all_inputs"] = {**both._asdict(), "delay_margin_s": mg.delay_margin_all_inputs(lin, args.max_delay)}
    per = [v for k, v in loops.items() if k != "all_inputs"]

    def worst(key):
        vals = [v[key] for v in per if v.get(key) is not None]
        return min(vals) if vals else None

    # The nonlinear closed loop: a small set-point step in distance from rest, upright.
    ref = SetPoint(distance=args.step, blend_time=args.step_blend)
    res = simulate(cli.build_setup(args, opts, reference=ref, duration=args.step_duration, alpha0=0.0,
                                   save_every=1, dtype=jnp.float64))
    tr = res.trajectory
    from twsbr_jax.sim.columns import ST

    status = STATUS_NAMES[int(res.metrics["status"])]
    step = {"step_m": args.step, "blend_time_s": args.step_blend, "status": status,
            **(step_metrics(tr["t"], tr["state"][:, ST["s"]], args.step) if status == "ok" else
               {"rise_time_s": None, "settling_time_s": None, "overshoot_percent": None})}
    record = {
        "stable": stable,
        "gain_margin_db": worst("gain_margin_db") if stable else None,
        "phase_margin_deg": worst("phase_margin_deg") if stable else None,
        "delay_margin_s": loops["all_inputs"]["delay_margin_s"] if stable else None,
        "disk_margin": loops["all_inputs"]["disk_margin"] if stable else None,
        "closed_loop_eigenvalues": [_eig_record(e) for e in eig],
        "unstable_eigenvalues": [_eig_record(e) for e in eig if not e.stable],
        "loops": loops,
        "step_response": step,
        "linearization": {
            "control_period_s": lin.period, "inputs": list(lin.inputs), "mode": setup.config.mode,
            "hardware_delay_s": lin.delay, "loop_includes": list(lin.loop_includes),
            "controller_side_states": list(lin.controller_states),
            "switching": args.switching, "preset": args.preset, "gains": args.gains, "param": list(args.param),
            "note": "loops broken at the plant input, L = -K P (python-control's negative feedback); "
                    "delay_margin_s: a delay on every input at once (the measurement), from the "
                    "exact discrete-time loop; per-input delay margins in loops.* are phase margin / "
                    "gain crossover; a gain margin is the distance to the phase crossover nearest the "
                    "unstable open loop (python-control's stability_margins); with DC motors the loop "
                    "is broken at the applied voltages; with sensors the controller side includes the "
                    "sensors and the estimator, linearized without noise, at zero gyro bias, with the "
                    "encoder quantizer as the identity (docs/analysis.md)",
        },
    }
    with staged_results(out, "analysis.json", ("analysis.json", "bode.png", "nyquist.png", "step_response.png")) as st:
        if not args.no_plots:
            from twsbr_jax.plots import analysis as pa

            singles = [mg.single_loop(L, i) for i in range(len(lin.inputs))]
            pa.bode(singles, list(lin.inputs), omega, st / "bode.png")
            pa.nyquist(singles, list(lin.inputs), omega, st / "nyquist.png")
            pa.step_response(tr, args.step, step, st / "step_response.png")
        write_json_atomic(st / "analysis.json", record)
    _print(record, lin, out)
    return 0


def _eig_record(e) -> dict:
    return {"z_real": e.z.real, "z_imag": e.z.imag, "abs_z": abs(e.z), "s_real_per_s": e.s.real,
            "s_imag_rad_s": e.s.imag, "damping": e.damping, "frequency_hz": e.frequency_hz, "stable": e.stable}


def _fmt(v, unit, digits=3):
    return "n/a" if v is None else f"{v:.{digits}g} {unit}"


def _print(rec, lin, out) -> None:
    eig = rec["closed_loop_eigenvalues"]
    slow = eig[0]
    print(f"closed loop ({len(eig)} eigenvalues, control period {lin.period:g} s): "
          + ("stable" if rec["stable"] else f"UNSTABLE, {len(rec['unstable_eigenvalues'])} eigenvalue(s) outside the unit circle")
          + f"; slowest |z| = {slow['abs_z']:.6f} ({_fmt(slow['frequency_hz'], 'Hz')}, damping "
          + ("n/a" if slow["damping"] is None else f"{slow['damping']:.3g}") + ")")
    if rec["stable"]:
        for name, m in rec["loops"].items():
            if name == "all_inputs":
                print(f"  all inputs at once: disk margin {m['disk_margin']:.3g} (gain +-{m['disk_gain_margin_db']:.3g} dB, "
                      f"phase +-{m['disk_phase_margin_deg']:.3g} deg), delay margin {_fmt(m['delay_margin_s'], 's', 4)}")
            else:
                print(f"  {name}: gain margin {_fmt(m['gain_margin_db'], 'dB')}, phase margin {_fmt(m['phase_margin_deg'], 'deg')} "
                      f"at {_fmt(m['gain_crossover_rad_s'], 'rad/s')}, delay margin {_fmt(m['delay_margin_s'], 's')}, "
                      f"disk margin {m['disk_margin']:.3g}")
    st = rec["step_response"]
    print(f"  step of {st['step_m']:g} m ({st['status']}): rise {_fmt(st['rise_time_s'], 's')}, settling "
          f"{_fmt(st['settling_time_s'], 's')}, overshoot {_fmt(st['overshoot_percent'], '%')}")
    print(f"wrote {out / 'analysis.json'}")
    if not math.isfinite(slow["abs_z"]):
        raise ValueError("non-finite eigenvalue")
