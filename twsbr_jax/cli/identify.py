"""`twsbr identify`: fit plant and hardware fields to a sensor log (docs/identification.md)."""

from __future__ import annotations

import math
import sys

from twsbr_jax.cli import options as cli

# What a run writes into --out (an earlier run's files that the new one does not write are removed).
IDENTIFY_FILES = ("identified.json", "measured_vs_predicted.png")


def add_arguments(p) -> None:
    p.add_argument("--data", required=True, metavar="LOG", help="the log: log.csv or log.npz (docs/identification.md)")
    p.add_argument("--fit", required=True, metavar="FIELD,...",
                   help="the fields to fit, e.g. body_mass,com_height,gyro_bias_pitch")
    cli.add_common(p)
    p.add_argument("--max-iterations", type=cli.positive_int, default=30, help="per weighting pass (two passes)")
    p.add_argument("--out", default="identified", help="output directory (created if missing)")
    p.add_argument("--no-plots", action="store_true")


def _period(hardware, dt: float) -> float:
    return dt if hardware.control_rate is None else 1.0 / hardware.control_rate


def run(args) -> int:
    from twsbr_jax.identification.fields import excitation_hint, parse_fit
    from twsbr_jax.identification.fit import check_hardware, identify
    from twsbr_jax.identification.log import LogError, check_units, read_log
    from twsbr_jax.model.params import Params

    try:
        log = read_log(args.data)
        check_units(log, float(Params.preset(args.preset).gravity))
    except LogError as e:
        raise cli.UserError(str(e)) from None
    if args.duration is not None:
        raise cli.UserError("--duration: identify replays the whole log (its rows times the control period); "
                            "leave --duration out")
    hardware = cli.resolve_hardware(args, args.preset)
    tc = _period(hardware, args.dt)
    # The replay steps the controller once per row: the rows must be the hardware's control period
    # apart (1e-6 relative: the CSV's 10 significant digits).
    if abs(log.period - tc) > 1e-6 * tc:
        raise cli.UserError(f"log {args.data!r}: column 'time' steps {log.period:.6g} s, but the hardware's control "
                            f"period is {tc:.6g} s (--hardware/--hw-param control_rate, --dt)")
    args.duration = log.rows * tc
    opts = cli.setup_options(args)
    try:
        fields = parse_fit(args.fit, hardware.motors)
    except ValueError as e:
        raise cli.UserError(str(e)) from None
    out = cli.prepare_out(args.out)
    setup = cli.build_setup(args, opts)
    if setup.config.steps != log.rows:
        raise cli.UserError(f"log {args.data!r} has {log.rows} rows, the replay {setup.config.steps} control steps")
    try:
        check_hardware(setup)
    except ValueError as e:
        raise cli.UserError(str(e)) from None

    from twsbr_jax.io import staged_results, write_json_atomic

    try:
        res = identify(setup, log, fields, max_iterations=args.max_iterations)
    except RuntimeError as e:
        sys.stderr.write(f"twsbr identify: {e}\n")
        return 1
    misfit = res.units_misfit()
    if misfit is not None:  # no result: a number from a log in other units would be wrong
        raise cli.UserError(f"log {args.data!r}: {misfit}")
    rec = res.to_json()
    rec["excitation_hints"] = {f.name: excitation_hint(f.name, args.scenario) for f in fields if not res.identifiable[f.name]}
    rec.update(data=str(args.data), rows=log.rows, control_period_s=tc, scenario=setup.name, preset=args.preset,
               gains=opts["gains"].to_dict() if opts["gains"] is not None else None,
               plant_start=opts["plant"].to_dict(), hardware=hardware.to_dict(), dtype=args.dtype)
    with staged_results(out, "identified.json", IDENTIFY_FILES) as stage:
        if not args.no_plots:
            from twsbr_jax.plots.identification import plot_fit

            plot_fit(log.time, res.measured, res.predicted, res.predicted_torque, stage / "measured_vs_predicted.png",
                     title=f"{setup.name}: fit of {', '.join(f.name for f in fields)}")
        write_json_atomic(stage / "identified.json", rec)
    for f in fields:
        v, s = res.estimates[f.name], res.std_errors[f.name]
        se = "n/a" if s is None else f"{s:.3g}"
        print(f"{f.name} = {v:.6g} {f.unit} (std error {se}; start {res.start[f.name]:.6g})")
    for w in res.warnings:
        print(f"warning: {w}")
    for hint in rec["excitation_hints"].values():
        print(f"hint: {hint}")
    print(f"{res.iterations} iterations, {res.evaluations} evaluations, {res.seconds:.1f} s "
          f"({res.compile_seconds:.1f} s to the first Jacobian); residual std {res.residuals['residual_std']:.3f}"
          + ("" if res.converged else " (not converged: iteration limit)"))
    print(f"wrote {out / 'identified.json'}" + ("" if args.no_plots else f" and {out / 'measured_vs_predicted.png'}"))
    return 0 if all(math.isfinite(v) for v in res.estimates.values()) else 1
