"""`twsbr montecarlo`: a robustness study over uncertain robots.

    twsbr montecarlo --scenario figure8 --samples 4096 --uncertainty 0.2 --seed 0 --out mc
        -> mc/summary.json, mc/samples.npz, mc/*.png
    twsbr montecarlo --scenario figure8 --samples 4096 --uncertainty 0.2 --seed 0 --out mc --replay 17
        -> mc/replay_17/{metrics.json, trajectory.npz, replay.png}: sample 17 re-run with its trajectory

Multi-process: start the same command once per process with --coordinator HOST:PORT
--num-processes N --process-id I (see `montecarlo`); process 0 writes the results.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from twsbr_jax.cli import options as cli_options
from twsbr_jax.cli.options import UserError, add_common, build_setup, positive_int, prepare_out


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return v


def _seed(text: str) -> int:
    v = _non_negative_int(text)
    if v >= 2**32:
        raise argparse.ArgumentTypeError(f"{text!r} must be < 2^32")
    return v


def _sample_id(text: str) -> int:
    v = _non_negative_int(text)
    if v >= 2**31:
        raise argparse.ArgumentTypeError(f"{text!r} must be < 2^31")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common(p)
    p.add_argument("--samples", type=positive_int, default=1000, help="number of sampled robots (ids 0..N-1)")
    cli_options.add_uncertainty(p, "finer spec: per-field spreads, disturbance and initial-state randomization")
    cli_options.add_identified(p)
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--chunk", type=positive_int, default=None,
                   help="samples per compiled call, all devices together (default 2048 per device)")
    p.add_argument("--out", default="montecarlo", help="output directory")
    p.add_argument("--replay", type=_sample_id, default=None, metavar="ID",
                   help="re-run sample ID of this study with its full trajectory and plots")
    p.add_argument("--bands", type=_non_negative_int, default=64,
                   help="robots (ids 0..K-1) whose trajectories give the percentile bands")
    p.add_argument("--grad-samples", type=_non_negative_int, default=32,
                   help="ok samples on which the gradient sensitivity is computed (0: skip)")
    p.add_argument("--worst", type=_non_negative_int, default=5, help="worst samples listed in summary.json")
    p.add_argument("--no-plots", action="store_true")
    cli_options.add_animate(p)  # with --replay: the replayed robot moving
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="multi-process run: address of process 0's coordinator")
    p.add_argument("--num-processes", type=positive_int, default=None)
    p.add_argument("--process-id", type=_non_negative_int, default=None)


def _spec(args):
    from twsbr_jax.montecarlo.uncertainty import UncertaintySpec

    return cli_options.uncertainty_spec(args) or UncertaintySpec.default(args.uncertainty)


def _study(args, exp) -> dict:
    """What identifies the study (a replay compares against a sweep only if these agree)."""
    ident = cli_options.identified(args)
    return {
        "scenario": args.scenario,
        "preset": args.preset,
        "gains": args.gains,
        "mode": args.mode,
        "controller": args.controller,
        "switching": args.switching,
        "lean_feedforward": not args.no_lean_feedforward,
        "param": list(args.param),
        "ref_param": list(args.ref_param),
        "disturbance": args.disturbance,
        "dist_param": list(args.dist_param),
        "hardware": args.hardware,
        "hw_param": list(args.hw_param),
        "duration_s": exp.cfg.duration,
        "dt_s": exp.cfg.dt,
        "friction_coefficient": exp.cfg.friction_coefficient,
        "dtype": args.dtype,
        "seed": args.seed,
        "samples": args.samples,
        "uncertainty": exp.spec.to_dict(),
        "identified": None if ident is None else ident.to_dict(),
    }


def _init_distributed(args) -> None:
    given = [args.coordinator is not None, args.num_processes is not None, args.process_id is not None]
    if not any(given):
        return
    if not all(given):
        raise UserError("a multi-process run needs all of --coordinator, --num-processes and --process-id")
    if args.process_id >= args.num_processes:
        raise UserError(f"--process-id {args.process_id} must be < --num-processes {args.num_processes}")
    from twsbr_jax.montecarlo import init_distributed

    try:
        init_distributed(args.coordinator, args.num_processes, args.process_id)
    except Exception as e:  # noqa: BLE001  (any failure to join is a user-facing setup problem)
        raise UserError(f"cannot join the multi-process run at --coordinator {args.coordinator!r}: {e}") from None


def run(args) -> int:
    _init_distributed(args)
    import jax

    from twsbr_jax import montecarlo as mc

    spec = _spec(args)  # a bad file is found before anything is built
    ident = cli_options.identified(args)
    if ident is not None and jax.process_index() == 0:
        for line in ident.describe():
            print(line)
    if args.animate and args.replay is None:
        raise UserError("--animate goes with --replay ID (a study animates one replayed robot)")
    cli_options.check_animate(args)
    setup = build_setup(args)
    exp = mc.make_experiment(setup, spec=spec)
    out = prepare_out(args.out) if jax.process_index() == 0 else Path(args.out)
    if args.replay is not None:
        return _replay(args, setup, exp, out)

    if args.chunk is not None:
        from twsbr_jax.montecarlo.programs import MIN_LOCAL_BATCH, ROBOT_BLOCK
        from twsbr_jax.montecarlo.sweep import chunk_size

        n_dev = len(jax.devices())
        used = chunk_size(args.samples, n_dev, args.chunk)
        if used != args.chunk and jax.process_index() == 0:
            print(f"note: --chunk {args.chunk} runs as {used}: a multiple of {MIN_LOCAL_BATCH} robots (of {ROBOT_BLOCK} "
                  f"beyond {ROBOT_BLOCK}) on each of "
                  f"{n_dev} device(s) (so that no result depends on the chunk), and no more than --samples needs")
    res = mc.run_sweep(exp, args.samples, args.seed, chunk=args.chunk,
                       progress=False if args.no_progress else None)
    if jax.process_index() != 0:
        return 0
    s = res.samples
    uncertain = spec.param_fields + spec.randomized_outputs
    from twsbr_jax.montecarlo.uncertainty import centres

    summary = mc.summarize_samples(s, uncertain=uncertain, nominal=setup.data.plant, centres=centres(spec, setup.data.hardware),
                                   worst=args.worst)

    ok_ids = np.asarray(s["sample_id"])[np.asarray(s["status"]) == mc.OK][: args.grad_samples]
    if len(ok_ids) and spec.param_fields:
        g = mc.gradient_sensitivity(exp, args.seed, ok_ids.tolist())
        summary["gradient_sensitivity"] = mc.gradient_summary(g, s)
    summary["study"] = _study(args, exp)
    summary.update(
        devices=res.n_devices,
        processes=jax.process_count(),
        device_kind=jax.devices()[0].device_kind,
        chunk=res.chunk,
        steps_per_robot=exp.robot_steps,
        compile_seconds=res.compile_seconds,
        wall_seconds=res.wall_seconds,
        samples_per_second=res.samples_per_second,
        steps_per_second=res.steps_per_second,
        replay_hint="add --replay ID to this command to re-run sample ID with its trajectory",
    )
    from twsbr_jax.io import staged_results, write_json_atomic, write_npz_atomic

    with staged_results(out, "summary.json", STUDY_FILES) as stage:  # one unit: old study or new, never a mix
        write_npz_atomic(stage / "samples.npz", **s)
        pngs = []
        if not args.no_plots:
            pngs = _plots(args, setup, exp, s, summary, stage)
        write_json_atomic(stage / "summary.json", summary)
    _print_summary(args, exp, res, summary, out, pngs)
    return 0


# What a study writes into --out (an earlier study's files that the new one does not write are removed).
STUDY_FILES = ("samples.npz", "summary.json", "histogram_position_error.png", "percentile_bands.png",
               "success_vs_parameters.png", "worst_replays.png", "sensitivity.png")


def _plots(args, setup, exp, s, summary, out) -> list[str]:
    from twsbr_jax import montecarlo as mc
    from twsbr_jax.plots import montecarlo as pm

    out.mkdir(parents=True, exist_ok=True)
    made = []
    pm.histogram(s, summary, out / "histogram_position_error.png")
    made.append("histogram_position_error.png")

    points = 400
    band_ids = list(range(min(args.bands, args.samples)))
    worst_ids = [w["sample_id"] for w in summary["worst_samples"][:3]]
    trajs = mc.trajectories(exp, args.seed, band_ids + worst_ids + [mc.NOMINAL], points=points)
    nominal = trajs.pop()
    band_trajs = [tr for tr in trajs[: len(band_ids)] if int(s["status"][tr["sample_id"]]) != mc.INVALID]
    if band_trajs:
        pm.percentile_bands(band_trajs, out / "percentile_bands.png", nominal)
        made.append("percentile_bands.png")
    ranked = [f for f in summary["sensitivity_ranking"] if np.asarray(s[f]).ndim == 1]
    if ranked:
        pm.success_scatter(s, ranked[:2], out / "success_vs_parameters.png")
        made.append("success_vs_parameters.png")
    if worst_ids:
        pm.worst_replays(trajs[len(band_ids):], out / "worst_replays.png", nominal)
        made.append("worst_replays.png")
    if summary["sensitivity"]:
        pm.sensitivity(summary, out / "sensitivity.png")
        made.append("sensitivity.png")
    return made


def _fmt(v, unit=" m"):
    return "n/a" if v is None else f"{v:.4g}{unit}"


def _print_summary(args, exp, res, summary, out, pngs) -> None:
    q = summary["quantiles"] or {}
    ex = summary["excluded"]["by_status"]
    lines = [
        f"montecarlo {args.scenario}: {summary['samples']} samples (seed {args.seed}), "
        f"{len(exp.spec.param_fields)} uncertain parameters, {res.n_devices} device(s), chunk {res.chunk}",
        f"  success rate {summary['success_rate']:.2%} ({ex['fell']} fell, {ex['nonfinite']} non-finite, "
        f"{ex['liftoff']} wheel liftoff, {ex['slip']} wheel slip, {ex['invalid']} invalid; "
        f"statistics over the {summary['ok']} ok samples)",
        f"  max position error: p50 {_fmt(q.get('p50'))}, p95 {_fmt(q.get('p95'))}, p99 {_fmt(q.get('p99'))}, "
        f"max {_fmt(q.get('max'))}, CVaR95 {_fmt(summary['cvar95'])}",
    ]
    m = summary["metric"]
    rank = [f for f in summary["sensitivity_ranking"][:3] if summary["sensitivity"][f].get(f"spearman_{m}") is not None]
    if rank:

        def rho(f):
            r = summary["sensitivity"][f]
            a, b = r.get(f"spearman_{m}"), r.get(f"spearman_absdev_{m}")
            return f"rho {a:+.2f}" + (f", vs |deviation| {b:+.2f}" if b is not None else "") if a is not None else "n/a"

        lines.append("  most sensitive (rank correlation): " + "; ".join(f"{f} ({rho(f)})" for f in rank))
    g = summary.get("gradient_sensitivity")
    if g:
        lines.append("  largest gradient effect per std: " + ", ".join(
            f"{f} ({g['per_field'][f]['effect_per_std']:.2g} m)" for f in g["ranking"][:3]
            if g["per_field"][f]["effect_per_std"] is not None))
    if summary["worst_samples"]:
        w = summary["worst_samples"][0]
        lines.append(f"  worst: sample {w['sample_id']} ({w['status']}); re-run it with --replay {w['sample_id']}")
    lines.append(
        f"  {res.steps_per_second / 1e6:.2f} M robot-steps/s ({res.samples_per_second:.0f} samples/s), "
        f"compile {res.compile_seconds:.1f} s, sweep {res.wall_seconds:.1f} s"
    )
    lines.append(f"  wrote {out / 'summary.json'}, {out / 'samples.npz'}" + (f", {len(pngs)} plots" if pngs else ""))
    print("\n".join(lines))


def _replay(args, setup, exp, out: Path) -> int:
    import jax

    from twsbr_jax import montecarlo as mc
    from twsbr_jax.plots import montecarlo as pm
    from twsbr_jax.io import staged_results, write_json_atomic, write_npz_atomic
    from twsbr_jax.sim.status import STATUS_NAMES

    rep = mc.replay(exp, args.seed, args.replay, with_nominal=not args.no_plots)
    if jax.process_index() != 0:
        return 0
    d = out / f"replay_{args.replay}"
    metrics = {k: (v.item() if np.ndim(v) == 0 else np.asarray(v).tolist()) for k, v in rep.metrics.items()}
    metrics["status"] = STATUS_NAMES[int(rep.metrics["status"])]
    msg = _compare_with_sweep(args, exp, out, rep)
    record = {
        "sample_id": args.replay,
        "seed": args.seed,
        "metrics": metrics,
        "sampled": {k: np.asarray(v).tolist() for k, v in rep.sampled.items()},
        "matches_sweep": msg,
        "study": _study(args, exp),
    }
    tr = rep.trajectory
    with staged_results(d, "metrics.json", ("metrics.json", "trajectory.npz", "replay.png", "replay.gif",
                                            "replay.mp4")) as stage:
        write_npz_atomic(stage / "trajectory.npz",
                         **{k: np.asarray(v) for k, v in tr.items() if k not in ("metrics", "sampled")})
        if not args.no_plots:
            pm.replay_plot(tr, stage / "replay.png", rep.nominal)
        if args.animate:
            # the replayed robot's own wheel radius and CoM height (drawn, or the preset's)
            size = {f: float(np.asarray(rep.sampled.get(f, getattr(setup.data.plant, f))))
                    for f in ("wheel_radius", "com_height")}
            cli_options.write_animation(args, tr, stage / f"replay.{args.animate}", size,
                                        f"sample {args.replay} of seed {args.seed}")
        write_json_atomic(stage / "metrics.json", record)
    print(
        f"replay of sample {args.replay} (seed {args.seed}): {metrics['status']}, "
        f"max position error {float(rep.metrics['max_position_error_m']):.6g} m, "
        f"max |tilt| {float(rep.metrics['max_abs_tilt_rad']):.6g} rad\n  {msg}\n  wrote {d}"
    )
    return 0


def _short(v) -> str:
    text = json.dumps(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _compare_with_sweep(args, exp, out: Path, rep) -> str:
    """Compare the replayed metrics with the sweep's samples.npz in --out, if it is this study
    (its manifest, summary.json, lists that samples.npz, and its study record equals this one's)."""
    from twsbr_jax.io import check_manifest

    npz, js = out / "samples.npz", out / "summary.json"
    if not (npz.exists() or js.exists()):
        return f"no sweep in {out} to compare with"
    problem = check_manifest(out, "summary.json")
    if problem is not None:
        return f"{problem}; not compared"
    study = json.loads(js.read_text()).get("study") or {}
    mine = json.loads(json.dumps(_study(args, exp)))
    differ = [k for k in sorted(set(mine) | set(study)) if mine.get(k) != study.get(k)]
    if differ:
        what = ", ".join(f"{k} {_short(study.get(k))} there, {_short(mine.get(k))} here" for k in differ)
        return f"the sweep in {out} is a different study ({what}); not compared"
    with np.load(npz) as z:
        ids = z["sample_id"]
        where = np.flatnonzero(ids == args.replay)
        if not where.size:
            return f"sample {args.replay} is not in the sweep in {out} ({ids.size} samples)"
        i = int(where[0])
        diff = [k for k, v in rep.metrics.items() if k in z.files and not np.array_equal(z[k][i], v, equal_nan=True)]
    if diff:
        return f"differs from the sweep in {', '.join(diff)}"
    return "metrics identical (bit for bit) to the sweep's samples.npz"


if __name__ == "__main__":  # pragma: no cover
    from twsbr_jax.cli.main import main

    sys.exit(main(["montecarlo", *sys.argv[1:]]))
