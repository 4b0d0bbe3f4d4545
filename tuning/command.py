"""`twsbr tune`: gradient-based gain tuning from the command line.

    twsbr tune --scenario figure8 --objective cvar --samples 64 --iterations 50 --seed 0 --out tuned

writes DIR/gains.json (best on validation, the exact command in its meta), DIR/history.json,
DIR/loss.png, DIR/gains.png, DIR/before_after.png and DIR/checkpoint.npz (for --resume; Ctrl-C writes
it too, then exits with status 130).
"""

from __future__ import annotations

import math
import shlex
import sys
import time

from twsbr_jax.cli.options import (UserError, add_common, add_identified, add_uncertainty, build_setup,
                                   check_save_every, fraction, identified, positive_float, positive_int, prepare_out,
                                   run_steps, setup_options, uncertainty_spec)


def _level(text: str) -> float:
    import argparse

    v = fraction(text)
    if v <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must lie in (0, 1)")
    return v


def add_arguments(p) -> None:
    from .methods import DEFAULTS, METHODS
    from .problem import OBJECTIVES

    add_common(p, scenario_default="figure8")
    # Gradients need a smooth switching function: tanh by default while tuning (--switching).
    # --dtype: float64 for the nominal objective, float32 for the robust ones (resolve_dtype).
    p.set_defaults(switching="tanh", dtype=None)
    p.add_argument("--objective", choices=OBJECTIVES, default="nominal",
                   help="nominal: one robot; mean / cvar: over --samples sampled robots")
    p.add_argument("--samples", type=positive_int, default=64, help="training robots (mean, cvar)")
    p.add_argument("--corners", type=int, default=None,
                   help="of the --samples training robots, this many (<= 24) are corners of the +-FRAC box "
                        "(Plackett-Burman design and mirror); the held-out robots stay random. Default for mean "
                        "and cvar: min(12, samples) (without corners a robust tuner overfits its random draws)")
    p.add_argument("--val-samples", type=positive_int, default=128, help="held-out validation robots (mean, cvar)")
    add_uncertainty(p, "finer box for the mean / cvar robots, as for montecarlo (its [params] and [hardware] "
                       "sections; no [disturbance] or [initial])")
    add_identified(p)
    p.add_argument("--cvar-level", type=_level, default=0.9, help="CVaR level: mean of the worst (1 - level) fraction")
    p.add_argument("--iterations", type=positive_int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--method", choices=METHODS, default=None,
                   help="trf: bounded trust-region least squares (scipy, the gain box as bounds) and lm: "
                        "Levenberg-Marquardt (both with a forward-mode Jacobian), lbfgs (optax L-BFGS) and adam "
                        "(reverse-mode gradients), cmaes (CMA-ES, population by vmap); default by objective, "
                        f"the fastest measured to the best held-out cost: {DEFAULTS}")
    p.add_argument("--lr", type=positive_float, default=0.3,
                   help="Adam peak learning rate (log-gain units, cosine decay; 0.3 measured best of 0.1 and 0.3)")
    p.add_argument("--popsize", type=positive_int, default=12, help="CMA-ES population")
    p.add_argument("--patience", type=positive_int, default=15, help="early stop after this many iterations without a better validation cost")
    p.add_argument("--checkpoint-every", type=positive_int, default=5)
    p.add_argument("--save-every", type=positive_int, default=10, help="least-squares residuals (trf, lm): one per this many steps")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--out", default="tune_out")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-progress", action="store_true")


# What a tuning run publishes into --out besides its checkpoint.
TUNE_FILES = ("gains.json", "history.json", "loss.png", "gains.png", "before_after.png")


def _mm(v) -> str:
    return "n/a (the run ends before the settle time)" if v is None else f"{v * 1e3:.3f} mm"


def no_progress_hint(summary: dict, method: str) -> str | None:
    """The warning for a run whose best point on the validation cost is its start (the gains it
    writes are the start gains), else None. Measured case: Adam at its default learning rate on
    the cvar benchmark problem on an AVX2 host, whose first step raised the cost 200-fold and
    which never came back, where L-BFGS reached CMA-ES's best (docs/tuning.md)."""
    if summary["best_iteration"] != 0:
        return None
    from .methods import METHODS

    others = [m for m in METHODS if m != method]
    lower_lr = " or a lower --lr" if method == "adam" else ""
    return (f"twsbr tune: warning: no point better than the start on the validation cost "
            f"({summary['start_val']:.4g}); gains.json holds the start gains. "
            f"Another --method ({', '.join(others)}){lower_lr} may get further")


def _simulate(args, opts, gains, switching):
    from twsbr_jax.sim.simulate import simulate

    # Recorded every 10 steps, or every gcd(steps, 10): the whole run, whatever its length.
    every = math.gcd(run_steps(opts), 10)
    return simulate(build_setup(args, opts, gains=gains, switching=switching, save_every=every))


def run(args) -> int:
    import jax.numpy as jnp
    import numpy as np

    from twsbr_jax.control.gains import save_gains
    from twsbr_jax.io import write_json_atomic

    from . import plots
    from .optimize import default_method, tune
    from .problem import Problem, ProblemSpec
    from .sampling import sampler_name

    if args.controller != "paper":
        raise UserError("--controller: only the paper's controller has gains to tune (lqr has none)")
    if args.switching == "sign":
        raise UserError("--switching sign has no useful gradient; tune with tanh (default) or sat")
    from .problem import resolve_dtype

    args.dtype = resolve_dtype(args.objective, args.dtype)
    opts = setup_options(args)
    check_save_every(opts, args.save_every)
    scen = opts["scenario"]
    out = prepare_out(args.out)
    if args.resume:
        from .optimize import load_checkpoint

        load_checkpoint(out)  # a missing, foreign or corrupt checkpoint: one line, before any work
    if sys.argv[1:2] == ["tune"]:
        # Without --resume: the recorded command reruns the whole study from scratch (a resumed
        # run ends where the uninterrupted one does).
        command = "twsbr " + " ".join(shlex.quote(a) for a in sys.argv[1:] if a != "--resume")
    else:  # called as a function (tests): no command line to record
        command = "twsbr tune (called from Python: twsbr_jax.cli.main.main)"

    ident = identified(args)
    if ident is not None:
        for line in ident.describe():
            print(line)
    spread = uncertainty_spec(args)  # a bad file or a clash with --identified: one line, before any work
    if args.corners is None:
        args.corners = 0 if args.objective == "nominal" else min(12, args.samples)
    try:
        spec = ProblemSpec(
            scenario=args.scenario, preset=args.preset, objective=args.objective, samples=args.samples,
            val_samples=args.val_samples, corners=args.corners, uncertainty=args.uncertainty, seed=args.seed,
            spread=spread,
            cvar_level=args.cvar_level, duration=scen.duration, dt=args.dt,
            save_every=args.save_every, mode=args.mode, switching=args.switching,
            lean_feedforward=not args.no_lean_feedforward, dtype=args.dtype,
        )
        problem = Problem(spec, build_setup(args, opts))
    except ValueError as e:
        raise UserError(str(e)) from None
    if problem.steps < 10 * args.save_every:
        raise UserError(f"--duration {scen.duration} s is too short for tuning at --dt {args.dt}")

    z0 = problem.z0()
    l0 = float(problem.loss_value(jnp.asarray(z0, problem.dtype)))
    if not math.isfinite(l0):
        raise UserError("the start gains give a non-finite loss")
    if args.method is None:
        args.method = default_method(args.objective)
    print(f"tuning {len(z0)} gains ({', '.join(problem.gmap.names)}) with {args.method} on "
          f"{args.scenario}, objective {args.objective}"
          + (f" over {problem.n_train} robots (+-{args.uncertainty:.0%}{' and the identified box' if ident else ''}"
             f"{' and the box of ' + args.uncertainty_file if args.uncertainty_file else ''}, "
             f"{args.val_samples} held out)"
             if args.objective != "nominal" else "") + f"; switching {args.switching}, dt {args.dt} s")
    t0 = time.perf_counter()
    res = tune(problem, args.method, args.iterations, seed=args.seed, out_dir=out,
               checkpoint_every=args.checkpoint_every, patience=args.patience, resume=args.resume,
               progress=not args.no_progress, meta={"command": command},
               method_kwargs={"lr": args.lr, "popsize": args.popsize})
    total = time.perf_counter() - t0
    best_z = res["best_z"]
    gains = problem.gmap.gains(best_z)

    ev0, ev1 = problem.evaluate(z0), problem.evaluate(best_z)
    # The errors "after settle" exist only for runs longer than the settle time (null otherwise).
    settled = problem.cfg.settled_steps > 0

    def p95(x):
        return float(np.quantile(x, 0.95)) if settled else None

    def after_settle(metrics):
        v = float(metrics["max_position_error_after_settle_m"])
        return v if math.isfinite(v) else None
    summary = {
        "start_val": float(res["history"][0]["val"]),
        "tuned_val": float(res["best_val"]),
        "val_ratio": float(res["history"][0]["val"] / res["best_val"]) if res["best_val"] > 0 else None,
        "best_iteration": int(res["best_iteration"]),
        "iterations": int(res["iterations"]),
        "stopped": res["stopped"],
        "optimizer_wall_s": float(res["wall_s"]),
        "total_wall_s": float(total),
        "validation_batch": {
            "robots": int(len(ev1.losses)),
            "start": {"p95_max_error_after_settle_m": p95(ev0.max_error_after_settle),
                      "success_rate": float(np.mean(ev0.status == 0))},
            "tuned": {"p95_max_error_after_settle_m": p95(ev1.max_error_after_settle),
                      "success_rate": float(np.mean(ev1.status == 0))},
        },
    }
    # The plant itself (nominal objective: the training robot) at the tuning dt, with the
    # tuning switching function and with the default `sat`.
    sims = {}
    for sw in dict.fromkeys([args.switching, "sat"]):
        sims[sw] = (_simulate(args, opts, opts["gains"], sw), _simulate(args, opts, gains, sw))
        summary[f"plant_{sw}"] = {
            "start_max_error_after_settle_m": after_settle(sims[sw][0].metrics),
            "tuned_max_error_after_settle_m": after_settle(sims[sw][1].metrics),
        }

    meta = {
        "command": command,
        "preset": args.preset,
        "scenario": args.scenario,
        "objective": args.objective,
        "method": args.method,
        "switching_while_tuning": args.switching,
        "mode": args.mode,
        "dt": args.dt,
        "dtype": args.dtype,
        "samples": args.samples if args.objective != "nominal" else 1,
        "uncertainty": args.uncertainty,
        "uncertainty_spec": None if spread is None else spread.to_dict(),
        "identified": None if ident is None else ident.to_dict(),
        "corners": args.corners if args.objective != "nominal" else 0,
        "seed": args.seed,
        "cvar_level": args.cvar_level,
        "sampler": sampler_name(),
        "loss_weights": problem.spec.weights.to_dict(),
        "start_gains": opts["gains"].to_dict(),
        "hardware": opts["hardware"].to_dict(),
        "summary": summary,
    }
    from twsbr_jax.io import staged_results

    # One unit (the checkpoint stays in --out: --resume reads it while the run is not complete).
    with staged_results(out, "history.json", TUNE_FILES) as stage:
        save_gains(stage / "gains.json", gains, **meta)
        if not args.no_plots:
            ttl = f"{args.method} on {args.scenario}, objective {args.objective}"
            plots.plot_loss(res["history"], stage / "loss.png", ttl, held_out=args.objective != "nominal")
            plots.plot_gains(res["history"], stage / "gains.png", f"gains over iterations ({ttl})")
            before, after = sims[args.switching]
            plots.plot_before_after(before.trajectory, after.trajectory, stage / "before_after.png",
                                    title=f"{args.scenario} on the {'given' if args.param else 'nominal'} plant, "
                                          f"switching {args.switching}, dt {args.dt} s")
        write_json_atomic(stage / "history.json", {"meta": {k: v for k, v in meta.items() if k != "summary"},
                                                   "gain_names": list(problem.gmap.names),
                                                   "summary": summary, "history": res["history"]})
    s = summary
    print(f"validation cost {s['start_val']:.4g} -> {s['tuned_val']:.4g} ({s['val_ratio']:.3g}x lower) "
          f"after {s['iterations']} iterations ({s['stopped']}), best at {s['best_iteration']}, "
          f"{s['total_wall_s']:.1f} s")
    hint = no_progress_hint(s, args.method)
    if hint:
        print(hint, file=sys.stderr)
    settle = f"after {problem.cfg.settle_time:g} s"
    for sw in sims:
        ps = s[f"plant_{sw}"]
        print(f"max position error {settle} ({sw}): {_mm(ps['start_max_error_after_settle_m'])} -> "
              f"{_mm(ps['tuned_max_error_after_settle_m'])}")
    if args.objective != "nominal":
        vb = s["validation_batch"]
        print(f"held-out batch ({vb['robots']} robots): p95 max error {settle} "
              f"{_mm(vb['start']['p95_max_error_after_settle_m'])} -> {_mm(vb['tuned']['p95_max_error_after_settle_m'])}, "
              f"success {vb['start']['success_rate']:.1%} -> {vb['tuned']['success_rate']:.1%}")
    print(f"wrote {out / 'gains.json'}, {out / 'history.json'}" + ("" if args.no_plots else ", loss.png, gains.png, before_after.png"))
    return 0
