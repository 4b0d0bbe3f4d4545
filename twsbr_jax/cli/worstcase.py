"""`twsbr worstcase`: the worst robot of a Monte Carlo study's uncertainty box, by projected
gradient ascent through the simulator, and the robust stability margin.

    twsbr worstcase --scenario figure8 --uncertainty 0.2 --out worst
        -> worst/worstcase.json (worst_params, worst_metric, replay_command, ...), worst/ascent.png

The options are the Monte Carlo's (the same box: --uncertainty, --uncertainty-file, --seed for
the pilot samples) plus the search's: --metric, --budget (ascent iterations), --starts, --pilot,
--learning-rate, --margin-steps, --margin-budget. The search is `montecarlo.worstcase`.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from twsbr_jax.cli import options as cli
from twsbr_jax.cli.montecarlo import _non_negative_int, _seed, _spec, _study
from twsbr_jax.cli.options import UserError

# What a search writes into --out (an earlier search's files that the new one does not write are removed).
FILES = ("worstcase.json", "ascent.png")


def _non_negative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (0 <= v < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite and >= 0")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    from twsbr_jax.montecarlo.worstcase import METRICS

    cli.add_common(p)
    cli.add_uncertainty(p, "finer spec, as for montecarlo (its [params] and [hardware] sections are searched)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the pilot Monte Carlo samples")
    p.add_argument("--metric", default="max_position_error_after_settle_m", choices=list(METRICS),
                   help="what makes a robot bad (falls: ascend max |tilt| until a robot falls)")
    p.add_argument("--budget", type=cli.positive_int, default=10,
                   help="most ascent iterations: evaluations of every start with its gradient (the first "
                        "evaluates the starts); the ascent stops earlier when the worst robot found has not got "
                        "worse for 3 iterations, or has failed")
    p.add_argument("--starts", type=cli.positive_int, default=16,
                   help="robots ascended together")
    p.add_argument("--pilot", type=_non_negative_int, default=63,
                   help="pilot Monte Carlo samples (ids 0..N-1 of --seed) whose worst become starts")
    p.add_argument("--learning-rate", type=_non_negative_float, default=0.25,
                   help="Adam step in box coordinates (the box is [-1, 1] per uncertain field)")
    p.add_argument("--margin-steps", type=_non_negative_int, default=4,
                   help="bisection steps of the robust stability margin (0: skip it)")
    p.add_argument("--margin-budget", type=cli.positive_int, default=4,
                   help="ascent iterations of each fall search of the margin's bisection")
    p.add_argument("--out", default="worstcase", help="output directory")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def replay_argv(args, out: Path, params: dict, hardware: dict, disturbance: dict) -> list[str]:
    """The `twsbr simulate` arguments that run the worst robot: the search's options, every
    --param of the user with the searched fields replaced by `params`, every --hw-param with
    the searched ones replaced by `hardware`, a --dist-param for every field of `disturbance`
    (the robot's fields that differ from --disturbance's); values as full-precision repr (exact
    round trip)."""
    argv = ["simulate", "--scenario", args.scenario, "--preset", args.preset, "--gains", args.gains,
            "--mode", args.mode, "--controller", args.controller, "--switching", args.switching]
    if args.no_lean_feedforward:
        argv.append("--no-lean-feedforward")
    for a in args.ref_param:
        argv += ["--ref-param", a]
    argv += ["--disturbance", args.disturbance]
    for k, v in disturbance.items():
        argv += ["--dist-param", f"{k}=" + ",".join(repr(float(x)) for x in np.atleast_1d(v))]
    if args.duration is not None:
        argv += ["--duration", repr(args.duration)]
    argv += ["--dt", repr(args.dt), "--dtype", args.dtype, "--max-steps", str(args.max_steps)]
    if args.friction_coefficient is not None:
        argv += ["--friction-coefficient", repr(args.friction_coefficient)]
    user = dict(cli.parse_assignment(a, "--param") for a in args.param)
    for k, v in {**{k: v for k, v in user.items() if k not in params}, **params}.items():
        argv += ["--param", f"{k}={float(v)!r}"]
    argv += ["--hardware", args.hardware]
    for a in args.hw_param:
        if a.split("=", 1)[0].strip() not in hardware:
            argv += ["--hw-param", a]
    for k, v in hardware.items():
        argv += ["--hw-param", f"{k}={float(v)!r}"]
    return argv + ["--out", str(out / "replay")]


def replay_metrics(argv: list[str]) -> dict:
    """metrics.json's metrics of `twsbr <argv>` (a simulate command), computed in this process by
    the code `twsbr simulate` runs (`cli.simulate.simulate_setup`), without writing anything."""
    from twsbr_jax.cli import simulate as sim_cli
    from twsbr_jax.cli.main import _Parser
    from twsbr_jax.sim.simulate import simulate

    p = _Parser(prog="twsbr simulate")
    sim_cli.add_arguments(p)
    a = p.parse_args(argv[1:])
    res = simulate(sim_cli.simulate_setup(a, cli.setup_options(a)))
    return sim_cli.metrics_record(res.metrics)


def _check(args, exp, box) -> None:
    """Before any work: what the search cannot do with these options."""
    from twsbr_jax.montecarlo.worstcase import AFTER_SETTLE

    if args.metric in AFTER_SETTLE and not exp.cfg.settled_steps:
        raise UserError(f"--metric {args.metric} does not exist for this run: --duration {exp.cfg.duration:g} s ends "
                        f"before the {exp.cfg.settle_time:g} s settle time (choose another metric or a longer run)")


def run(args) -> int:
    import jax

    from twsbr_jax import montecarlo as mc
    from twsbr_jax.montecarlo import worstcase as wc
    from twsbr_jax.sim.status import STATUS_NAMES

    t_start = time.perf_counter()
    spec = _spec(args)
    try:
        box = wc.SearchBox.from_spec(spec)
    except ValueError as e:
        raise UserError(str(e)) from None
    setup = cli.build_setup(args)
    exp = mc.make_experiment(setup, spec=spec)
    _check(args, exp, box)
    out = cli.prepare_out(args.out)

    ev = wc.Evaluator(exp, box, args.starts)
    show = not args.no_progress

    def progress(it, score):
        if show:
            print(f"  iteration {it + 1}/{args.budget}: worst {_fmt_score(args.metric, score)}", flush=True)

    if show:
        print(f"worstcase {args.scenario}: {len(box.dims)} uncertain fields, {ev.size} starts, pilot {args.pilot} "
              f"samples, budget {args.budget} iterations (the first call compiles the program)", flush=True)
    a = wc.search(ev, args.metric, seed=args.seed, budget=args.budget, pilot=args.pilot,
                  learning_rate=args.learning_rate, on_iteration=progress)
    t_search = time.perf_counter() - t_start

    margin, t_margin = None, time.perf_counter()
    if args.margin_steps:
        starts = np.concatenate([a.worst_robot["z"][None], a.z[-1]])[:ev.size]
        stays_up = wc.fall_search(ev, starts, budget=args.margin_budget, learning_rate=args.learning_rate)

        def noisy(scale):
            ok, detail = stays_up(scale)
            if show:
                print(f"  margin: box scale {scale:.4g}: " + ("the worst robot found stays up" if ok else
                      f"a robot found fails (status {STATUS_NAMES[detail['status']]}, max |tilt| "
                      f"{detail['max_abs_tilt_rad']:.3g} rad)"), flush=True)
            return ok, detail

        margin = wc.bisect_margin(noisy, box.max_scale, steps=args.margin_steps)
    t_margin = time.perf_counter() - t_margin

    worst = a.worst_robot
    # The searched fields, and any other that the inertias' projection onto the rigid-body bound moved.
    from twsbr_jax.model.params import field_names

    searched = {d.field for d in box.dims if d.kind == "param"}
    plant = setup.data.plant
    params = {n: worst["values"][n] for n in field_names()
              if n in searched or float(worst["values"][n]) != float(getattr(plant, n))}
    hardware = {d.field: worst["values"][d.label] for d in box.dims if d.kind == "hardware"}
    if "delay" in hardware:
        # The rollout applies a delay as a whole number of integration steps (round(delay / dt)),
        # and simulate takes only such delays: the replay gets the delay the search's robot had.
        # (n computed as the rollout computes it: in the run's dtype.)
        t = np.dtype(exp.dtype).type
        hardware["delay"] = int(np.round(t(hardware["delay"]) / t(exp.cfg.dt))) * exp.cfg.dt
    # The disturbance fields that differ from --disturbance's: the user's --dist-param, the spec's
    # fixed replacements and the searched ones, as the program held them.
    from twsbr_jax.scenarios.disturbances import named

    base = named(args.disturbance)
    dtype = np.dtype(exp.dtype)
    disturbance = {k: v for k, v in worst["values"]["disturbance"].items()
                   if not np.array_equal(np.asarray(v), np.asarray(getattr(base, k), dtype))}
    argv = replay_argv(args, out, params, hardware, disturbance)
    t_replay = time.perf_counter()
    replayed = replay_metrics(argv)
    t_replay = time.perf_counter() - t_replay
    record = _record(args, exp, box, a, margin, worst, params, hardware, disturbance, argv, replayed, ev,
                     {"search_seconds": t_search, "margin_seconds": t_margin, "replay_seconds": t_replay,
                      "wall_seconds": time.perf_counter() - t_start}, jax)

    from twsbr_jax.io import staged_results, write_json_atomic

    with staged_results(out, "worstcase.json", FILES) as stage:  # one unit: the old search or the new
        if not args.no_plots:
            _plot(args, box, a, margin, worst, stage / "ascent.png")
        write_json_atomic(stage / "worstcase.json", record)
    _print(args, record, out)
    return 0


def _fmt_score(metric, score) -> str:
    if score == float("inf"):
        return "a robot that fails"
    return f"{score:.6g} rad" if metric in ("falls", "max_abs_tilt_rad") else f"{score * 1e3:.2f} mm"


def _record(args, exp, box, a, margin, worst, params, hardware, disturbance, argv, replayed, ev, times: dict,
            jax) -> dict:
    from twsbr_jax.montecarlo import worstcase as wc
    from twsbr_jax.sim.status import STATUS_NAMES

    metric_key = "max_abs_tilt_rad" if args.metric == wc.FALLS else args.metric
    m = worst["metrics"]
    search_value = float(m[metric_key])
    data = exp.setup.data
    centre = {d.label: float(getattr(data.plant, d.field)) if d.kind == "param" else
              float(getattr(data.hardware, d.field)) if d.kind == "hardware" else sum(d.range) / 2 for d in box.dims}
    pilot_values = np.asarray(a.pilot.metrics[metric_key], float)
    pilot_ok = np.asarray(a.pilot.metrics["status"]) == wc.OK
    rec = {
        "metric": args.metric,
        "worst_metric": replayed[metric_key] if args.metric != wc.FALLS else replayed["max_abs_tilt_rad"],
        "worst_status": replayed["status"],
        "worst_fell": replayed["fell"],
        "worst_params": {k: float(v) for k, v in params.items()},
        "worst_hardware": {k: float(v) for k, v in hardware.items()},
        "worst_disturbance": {k: np.asarray(v).tolist() for k, v in disturbance.items()},
        "worst_box_coordinates": {lab: float(z) for lab, z in zip(box.labels, worst["z"])},
        "worst_found_at": {"stage": a.worst[0], "where": list(a.worst[1]) if isinstance(a.worst[1], tuple)
                           else a.worst[1]},
        "replay_command": "twsbr " + shlex.join(argv),
        "replay_metrics": replayed,
        "search_metric": search_value,
        "search_status": STATUS_NAMES[int(m["status"])],
        "search_note": "search_metric is the metric in the search's batched gradient program; worst_metric that of "
                       "the replay command's run (twsbr simulate's program), which the replay reproduces exactly",
        "box": [_box_entry(d, centre) for d in box.dims],
        "pilot": {
            "samples": int(args.pilot), "seed": int(args.seed),
            "worst_metric": float(np.max(np.where(pilot_ok, pilot_values, -np.inf))) if pilot_ok.any() else None,
            "failures": int(np.sum(~pilot_ok)),
            "centre_metric": float(pilot_values[0]),
            "metric_per_robot": [float(v) for v in pilot_values],  # the centre first, then samples 0..P-1
            "status_per_robot": [STATUS_NAMES[int(s)] for s in a.pilot.metrics["status"]],
        },
        "ascent": {
            "starts": list(a.start_kinds),
            "iterations": int(a.z.shape[0]),
            "learning_rate": args.learning_rate,
            "metric_per_iteration": [[None if not np.isfinite(v) else float(v) for v in row] for row in a.value],
            "status_per_iteration": [[STATUS_NAMES[int(s)] for s in row] for row in a.status],
            "nonfinite_gradients": a.nonfinite_gradients,
        },
        "robots_evaluated": int(ev.calls * ev.size),
        "program_calls": ev.calls,
        "compile_seconds": ev.compile_seconds,  # the search program's (inside search_seconds)
        **times,
        "devices": ev.mesh.size,
        "study": _study(argparse.Namespace(**vars(args), samples=args.pilot), exp),
        "options": {"budget": args.budget, "starts": ev.size, "pilot": args.pilot, "margin_steps": args.margin_steps,
                    "margin_budget": args.margin_budget},
    }
    if margin is not None:
        rec["robust_stability_margin"] = margin.margin
        rec["margin"] = {
            "robust_stability_margin": margin.margin,
            "fails_at_scale": margin.fails_at,
            "largest_scale": box.max_scale,
            "tests": [{"scale": t.scale, "stays_up": t.stays_up, "status": STATUS_NAMES[t.detail["status"]],
                       "max_abs_tilt_rad": t.detail["max_abs_tilt_rad"]} for t in margin.tests],
            "note": "the largest box scale (1: this box) at which the worst robot a fall search found stays up: an "
                    "estimate from a search, not a proof. A robot found failing at fails_at_scale is a real "
                    "counterexample, so the true margin is below it; a search that finds no failure does not prove "
                    "that none exists, so the true margin may also be below robust_stability_margin",
        }
    else:
        rec["robust_stability_margin"] = None
    return rec


def _box_entry(d, centre: dict) -> dict:
    if d.kind == "disturbance":
        return {"field": d.label, "kind": d.kind, "range": list(d.range), "z_limit": d.limit, "centre": centre[d.label]}
    return {"field": d.label, "kind": d.kind, "dist": d.spread.dist, "rel": d.spread.rel, "abs": d.spread.abs,
            "z_limit": d.limit, "centre": centre[d.label]}


def _plot(args, box, a, margin, worst, path) -> None:
    from twsbr_jax.montecarlo import worstcase as wc
    from twsbr_jax.plots.worstcase import ascent_plot

    key = "max_abs_tilt_rad" if args.metric == wc.FALLS else args.metric
    pv = np.asarray(a.pilot.metrics[key], float)
    angle = key == "max_abs_tilt_rad"
    tests = [(t.scale, t.stays_up, t.detail["max_abs_tilt_rad"]) for t in margin.tests] if margin else ()
    ascent_plot(a.value, a.status != wc.OK, pv, box.labels,
                worst["z"], box.limits, path, metric=key, unit_scale=1.0 if angle else 1e3,
                unit="rad" if angle else "mm", margin_tests=tests, margin=margin.margin if margin else None,
                pilot_failed=np.asarray(a.pilot.metrics["status"]) != wc.OK)


def _print(args, rec, out) -> None:
    lines = [f"worstcase {args.scenario}: worst {args.metric} {_fmt_score(args.metric, rec['worst_metric'])} "
             f"(status {rec['worst_status']}); pilot's worst "
             + ("n/a" if rec["pilot"]["worst_metric"] is None else _fmt_score(args.metric, rec["pilot"]["worst_metric"]))
             + f", centre {_fmt_score(args.metric, rec['pilot']['centre_metric'])}",
             f"  {rec['robots_evaluated']} robots evaluated with gradients in {rec['program_calls']} calls; compile "
             f"{rec['compile_seconds']:.1f} s, search {rec['search_seconds']:.1f} s (compile included), margin "
             f"{rec['margin_seconds']:.1f} s, replay check {rec['replay_seconds']:.1f} s, total {rec['wall_seconds']:.1f} s"]
    if rec["robust_stability_margin"] is not None:
        mg = rec["margin"]
        lines.append(f"  robust stability margin (estimate from a search): box scale {mg['robust_stability_margin']:.4g}"
                     + (f", a failing robot found at {mg['fails_at_scale']:.4g}" if mg["fails_at_scale"] is not None
                        else f" (no failure found up to the largest scale {mg['largest_scale']:.4g})"))
    lines.append(f"  replay: {rec['replay_command']}")
    lines.append(f"  wrote {out / 'worstcase.json'}" + ("" if args.no_plots else f", {out / 'ascent.png'}"))
    print("\n".join(lines))


if __name__ == "__main__":  # pragma: no cover
    from twsbr_jax.cli.main import main

    sys.exit(main(["worstcase", *sys.argv[1:]]))
