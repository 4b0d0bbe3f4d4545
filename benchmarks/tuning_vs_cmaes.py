"""Gradients against the derivative-free baseline, and robust against nominal tuning.

    python benchmarks/tuning_vs_cmaes.py [--out benchmarks/results] [--quick] [--corners K] [--only cvar]

`--corners K` (default 12): K of the 64 cvar training robots are corners of the +-20 % box
(Plackett-Burman, tuning/sampling.py) instead of random draws; the held-out robots stay random.
Without corners every method overfits the 64 draws (measured in an earlier session: the held-out
cost of LM stays at its start, CMA-ES's falls 2.2x where it falls 23x with corners).

Two problems, each tuned from the default gains by every gradient method (Levenberg-Marquardt
with a forward-mode Jacobian, L-BFGS and Adam with reverse-mode gradients) and by CMA-ES (pycma,
population 12, simulated at once with vmap), on the same loss; the clock counts the optimiser's
own steps (validation excluded), after a warm-up compile that is timed and reported separately:

1. nominal: the paper figure eight (40 s, 1 ms), one nominal robot, in float64 (the nominal
   default: float32 rounding is as large as the differences between the best gains).
2. cvar: CVaR_0.9 over 64 robots with +-20 % parameter uncertainty, validated on 128 held-out
   robots; one lap of the figure eight (20 s) at dt 2 ms while tuning, to keep the CMA-ES run
   affordable on a 2-core machine; float32 (the robust default), and every run's returned gains
   re-costed in float64 afterwards.

For each: the baseline's best validation cost and the time it needed to reach it, the time each
gradient method needed to reach the same cost, and the ratio (the issue asks for <= 1/3 for the
default method, `tuning.optimize.default_method`). One
PNG shows validation cost against wall time, both methods, both problems.

Robustness: gains tuned with `nominal` and with `cvar` (same horizon, dt and start) are
evaluated on a fresh held-out batch of 256 robots (+-20 %), full 40 s figure eight at 1 ms:
p95 of the max position error after 5 s, and the success rate (no fall, finite).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import platform
from pathlib import Path

from twsbr_jax.host import configure

configure()  # before jax is imported: this script is a process of its own

import twsbr_jax as tw  # noqa: E402
import jax
import numpy as np

from twsbr_jax.tuning.optimize import default_method, tune
from twsbr_jax.tuning.problem import Problem, ProblemSpec


def _curve(res):
    h = res["history"][1:]
    return [(r["wall_s"], r["val"]) for r in h]


def _time_to(curve, target):
    for t, v in curve:
        if v <= target:
            return t
    return None


def _best_time(curve):
    best = min(v for _, v in curve)
    return best, _time_to(curve, best)


def _seed_ratios(curve, seeds):
    """For each baseline seed (seed, its best cost, its time to it): the curve's time to that
    cost and its ratio to the seed's time (None: never); and the median ratio over the seeds
    (None when infinite: most seeds never reached)."""
    per = []
    for sd, best, t_best in seeds:
        t = _time_to(curve, best)
        per.append(dict(seed=sd, time_to_cmaes_best_s=t, ratio=t / t_best if t is not None and t_best else None))
    med = float(np.median([x["ratio"] if x["ratio"] is not None else math.inf for x in per]))
    return per, (med if math.isfinite(med) else None)


@functools.lru_cache(maxsize=None)
def _problem(spec: ProblemSpec) -> Problem:
    """One Problem per spec: building one samples its robots, and its jitted functions compile
    on first use, so the re-evaluations below share them. A float64 problem switches x64 on for
    this process (as the library did before it stopped doing so behind the caller's back), at
    the moment the first one is built, so the float32 runs before it keep a float32-only process."""
    if spec.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    return Problem(spec)


# The gradient methods, each with its settings for this benchmark (Adam's learning rate 0.3 was
# the best of 0.1 and 0.3 on the cvar problem; a larger step is what lets it reach the box edge).
GRADIENT_METHODS = {"lm": {}, "trf": {}, "lbfgs": {}, "adam": {"lr": 0.3}}
LABELS = {"lm": "Levenberg-Marquardt", "trf": "bounded trust region (scipy TRF)", "lbfgs": "L-BFGS (optax)", "adam": "Adam, lr 0.3", "cmaes": "CMA-ES, population 12 (vmap)"}


def compare(name, spec, iters, cma_budget, log, cma_seeds=(0,)):
    """Every gradient method and CMA-ES on one problem, from the default gains, same loss.

    CMA-ES is random: its time to its best moved by 30x between runs of earlier sessions (2.6 s
    to 79 s on the nominal problem). With several `cma_seeds` each seed is a baseline run of its
    own; a gradient method's ratio is its time to that seed's best over the seed's time to it
    (infinite when it never gets there), and the reported ratio is the median over the seeds.
    """
    pr = _problem(spec)
    runs = {}
    for m, kw in GRADIENT_METHODS.items():
        log(f"[{name}] {m} ...")
        r = tune(pr, m, iters[m], progress=False, warmup=True, patience=15, method_kwargs=kw)
        log(f"[{name}] {m}: best val {r['best_val']:.4g} in {r['wall_s']:.1f} s ({r['iterations']} it, {r['stopped']}), "
            f"compile {r['compile_s']:.1f} s")
        runs[m] = r
    cmas = []
    for sd in cma_seeds:
        log(f"[{name}] CMA-ES seed {sd} ...")
        cma = tune(pr, "cmaes", 100000, seed=sd, progress=False, warmup=True, patience=10**9, time_budget=cma_budget)
        best, t = _best_time(_curve(cma))
        log(f"[{name}] CMA-ES seed {sd}: best val {best:.4g} at {t:.1f} s, stopped at {cma['wall_s']:.1f} s "
            f"({cma['iterations']} gen, {cma['stopped']}), compile {cma['compile_s']:.1f} s")
        cmas.append(dict(seed=sd, run=cma, best=best, t=t))
    runs["cmaes"] = cmas[0]["run"]
    curves = {m: _curve(r) for m, r in runs.items()}
    runs["cmaes_seeds"] = [c["run"] for c in cmas]
    curves["cmaes_other_seeds"] = [_curve(c["run"]) for c in cmas[1:]]
    cma0 = cmas[0]
    default = default_method(spec.objective)
    row = dict(problem=name, default_method=default, start_val=runs["lm"]["history"][0]["val"],
               cmaes_best_val=cma0["best"], cmaes_time_to_best_s=cma0["t"], cmaes_wall_s=cma0["run"]["wall_s"],
               cmaes_generations=cma0["run"]["iterations"], cmaes_rollouts=cma0["run"]["history"][-1]["evals"],
               cmaes_compile_s=cma0["run"]["compile_s"],
               cmaes_seeds=[dict(seed=c["seed"], best_val=c["best"], time_to_best_s=c["t"], wall_s=c["run"]["wall_s"],
                                 generations=c["run"]["iterations"]) for c in cmas],
               methods={})
    for m in GRADIENT_METHODS:
        r = runs[m]
        per_seed, med = _seed_ratios(curves[m], [(c["seed"], c["best"], c["t"]) for c in cmas])
        row["methods"][m] = dict(best_val=r["best_val"], time_to_cmaes_best_s=per_seed[0]["time_to_cmaes_best_s"],
                                 wall_s=r["wall_s"], iterations=r["iterations"], compile_s=r["compile_s"],
                                 ratio=per_seed[0]["ratio"], ratio_median_over_seeds=med,
                                 per_seed=per_seed, best_z=np.asarray(r["best_z"]).tolist())
        log(f"[{name}] {m}: time to CMA-ES best (seed {cma0['seed']}) {per_seed[0]['time_to_cmaes_best_s']}, ratio "
            f"{per_seed[0]['ratio']}; ratios per seed {[x['ratio'] for x in per_seed]}, median {med}")
    row["cmaes_best_z"] = np.asarray(cma0["run"]["best_z"]).tolist()
    row["rounding_noise"] = {"at CMA-ES seed 0's best": rounding_noise(spec, cma0["run"]["best_z"]),
                             f"at {default}'s best": rounding_noise(spec, runs[default]["best_z"])}
    log(f"[{name}] rounding: " + "; ".join(f"{k}: float32 rel std {v['float32_rel_std']:.2g}, float64 "
                                           f"{v['float64_rel_std']:.2g}, float32 - float64 {v['float32_minus_float64_rel']:+.2g}"
                                           for k, v in row["rounding_noise"].items()))
    return row, {**curves, "start": row["start_val"]}, runs


# Relative size of the gain moves that probe float32 rounding in the validation cost: far below
# any step an optimiser takes near its end, far above float64 rounding.
NOISE_MOVE = 1e-6


def rounding_noise(spec, z, n=16, seed=0):
    """The validation cost at z and at n points moved by NOISE_MOVE (relative) from it, in
    float32 and in float64 (needs x64 enabled): how much of a cost difference is rounding."""
    rng = np.random.default_rng(seed)
    zs = [np.asarray(z, float)] + [np.asarray(z, float) * (1 + NOISE_MOVE * rng.standard_normal(len(z)))
                                  for _ in range(n)]
    out = dict(move=NOISE_MOVE)
    for dt in ("float32", "float64"):
        p = _problem(dataclasses.replace(spec, dtype=dt))
        v = np.array([float(p.validate(jax.numpy.asarray(x, p.dtype))) for x in zs])
        out[f"{dt}_rel_std"] = float(np.std(v) / np.mean(v))
        out[dt] = v.tolist()
    out["float32_minus_float64_rel"] = float((out["float32"][0] - out["float64"][0]) / out["float64"][0])
    return out


def _returned(history):
    """(wall time, named gains) each time a run's best-so-far validation cost improved: the
    gains the run would return if stopped from then on (tune's best tracking)."""
    out, best = [], math.inf
    for r in history:
        if r["val"] < best:
            best = r["val"]
            out.append((r["wall_s"], r["gains"]))
    return out


def float64_tables(specs_runs, rows, log):
    """The comparison of each float32 problem again, every run's returned gains re-costed in
    float64.

    float32 rounding moves a cost by 1e-4 or more (relative std) between gains 1e-6 apart
    (row["rounding_noise"]), and CMA-ES, which keeps the minimum of thousands of noisy values, is
    favoured by it: the re-costing checks that a comparison does not rest on it. A run's float64
    curve is the float64 cost of the gains it would return at each time (it need
    not fall monotonically); a baseline seed's target is the lowest float64 cost among its
    returned gains (the strictest choice), reached at the first time its returned gains are
    that good.
    """
    out = {}
    for row in rows:
        spec, runs = specs_runs[row["problem"]]
        if spec.dtype != "float32":
            continue
        p64 = _problem(dataclasses.replace(spec, dtype="float64"))
        cache = {}

        def cost(named):
            key = tuple(sorted(named.items()))
            if key not in cache:
                z = p64.gmap.encode(p64.gmap.from_named(named))
                cache[key] = float(p64.validate(jax.numpy.asarray(z)))
            return cache[key]

        def curve(run):
            return [(t, cost(g)) for t, g in _returned(run["history"])]

        curves = {m: curve(runs[m]) for m in GRADIENT_METHODS}
        seed_curves = [curve(r) for r in runs["cmaes_seeds"]]
        curves["cmaes"], curves["cmaes_other_seeds"] = seed_curves[0], seed_curves[1:]
        seeds = []
        for c, sd in zip(seed_curves, row["cmaes_seeds"]):
            best = min(v for _, v in c)
            seeds.append(dict(seed=sd["seed"], best_val=best, time_to_best_s=_time_to(c, best)))
        methods = {}
        for m in GRADIENT_METHODS:
            per, med = _seed_ratios(curves[m], [(x["seed"], x["best_val"], x["time_to_best_s"]) for x in seeds])
            methods[m] = dict(best_val=min(v for _, v in curves[m]), final_val=curves[m][-1][1], per_seed=per,
                              ratio_median_over_seeds=med)
            log(f"[float64 {row['problem']}] {m}: best {methods[m]['best_val']:.6g}, ratios per seed "
                f"{[x['ratio'] for x in per]}, median {med}")
        log(f"[float64 {row['problem']}] CMA-ES seeds' best {[format(x['best_val'], '.6g') for x in seeds]}")
        out[row["problem"]] = dict(cmaes_seeds=seeds, methods=methods, curves=curves)
    return out


def robustness(spec_nom, spec_cvar, z_nom, z_cvar: dict, g0, n_eval, seed, log):
    """Gain sets on a fresh held-out batch, full figure eight at 1 ms: tuned on the nominal robot
    (LM), the default gains, and tuned on cvar by each method (z_cvar: {method: z})."""
    ev_spec = ProblemSpec(objective="mean", samples=1, val_samples=n_eval, seed=seed, dtype="float32",
                          switching=spec_cvar.switching)
    pr = Problem(ev_spec)
    out = {}
    sets = {f"nominal ({default_method('nominal').upper()})": (spec_nom, z_nom), "default": (spec_nom, None)}
    sets.update({f"cvar ({LABELS[m].split(',')[0]})": (spec_cvar, z) for m, z in z_cvar.items()})
    for label, (spec, z) in sets.items():
        gains = g0 if z is None else _problem(spec).gmap.gains(z)
        zz = pr.gmap.encode(gains)
        ev = pr.evaluate(zz)
        ok = ev.status == 0
        err = np.where(ok, ev.max_error_after_settle, np.inf)  # a fallen robot counts as infinite error
        out[label] = dict(
            gains=gains.to_dict(),
            p95_max_error_after_settle_m=float(np.quantile(err, 0.95, method="higher")),
            p50_max_error_after_settle_m=float(np.quantile(err, 0.50, method="higher")),
            success_rate=float(np.mean(ok)),
            cvar90_loss=float(np.mean(np.sort(ev.losses)[-max(1, int(round(0.1 * len(ev.losses)))):])),
            nominal_max_error_after_settle_m=float(
                tw.simulate(tw.Params.paper(), pr.setup.data.reference, gains=gains, switching=spec_cvar.switching,
                            duration=40.0, save_every=0).metrics["max_position_error_after_settle_m"]),
        )
        log(f"[robustness] {label}: {out[label]['p95_max_error_after_settle_m'] * 1e3:.3f} mm p95 (inf: a fall), "
            f"success {out[label]['success_rate']:.1%}")
    return out


def plot(curves, path):
    """Best validation cost so far against wall time, a panel per problem, and for the nominal
    problem a second panel of the same curves as the excess over the lowest cost any run found
    (its differences, ~1 %, are invisible on the first)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = dict(curves)
    for name, c in curves.items():
        if name.startswith("nominal"):
            floor = min(p[1] for k in c if k in LABELS for p in c[k])
            floor = min([floor] + [p[1] for o in c.get("cmaes_other_seeds", []) for p in o])
            panels[f"{name}: excess over the lowest cost found"] = {**c, "floor": floor}

    def best_so_far(ax, curve, start, floor=None, **style):
        t = np.array([p[0] for p in curve])
        v = np.minimum.accumulate(np.array([p[1] for p in curve]))
        v = np.r_[start, v]
        if floor is not None:  # relative excess, the lowest cost itself drawn at 1e-6
            v = np.maximum((v - floor) / floor, 1e-6)
        ax.semilogy(np.r_[0.0, t], v, "-", drawstyle="steps-post", **style)

    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.5))
    for ax, (name, c) in zip(np.atleast_1d(axes), panels.items()):
        floor = c.get("floor")
        for key, col in zip(LABELS, ("C0", "C4", "C2", "C1", "C3")):
            if key not in c:
                continue
            lab = LABELS[key] + (" (default)" if key == c.get("default") else "")
            best_so_far(ax, c[key], c["start"], floor, color=col, lw=1.8, label=lab)
        for k, other in enumerate(c.get("cmaes_other_seeds", [])):
            best_so_far(ax, other, c["start"], floor, color="C3", lw=0.8, alpha=0.4,
                        label="CMA-ES, other seeds" if k == 0 else None)
        best = min(p[1] for p in c["cmaes"])
        ax.axhline(best if floor is None else (best - floor) / floor, color="C3", ls=":", lw=1,
                   label="CMA-ES best (seed 0)" if c.get("cmaes_other_seeds") else "CMA-ES best")
        # symlog: the nominal problem is decided in seconds, the baseline runs on for a minute
        ax.set_xscale("symlog", linthresh=1.0, linscale=0.5)
        ax.set_xlim(left=0.0)
        ax.set_xlabel("optimiser wall time [s] (after compile; linear below 1 s, log above)")
        ax.set_ylabel("best validation cost so far" if floor is None else
                      "(best so far - lowest found) / lowest found")
        ax.set_title(name if len(name) < 60 else name.replace(": ", ":\n", 1), fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="best", framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--quick", action="store_true", help="short horizons and budgets (a smoke test)")
    ap.add_argument("--cma-budget-nominal", type=float, default=150.0, help="CMA-ES wall budget [s]")
    ap.add_argument("--cma-budget-cvar", type=float, default=300.0, help="CMA-ES wall budget [s]")
    ap.add_argument("--corners", type=int, default=12,
                    help="cvar problem: this many of the 64 training robots are corners of the box (default 12)")
    ap.add_argument("--only", choices=["nominal", "cvar"], default=None)
    ap.add_argument("--cma-seeds-nominal", type=int, default=5,
                    help="CMA-ES runs with seeds 0..K-1 on the nominal problem (default 5; one on cvar, 220 s each)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = []

    def log(s):
        print(s, flush=True)
        lines.append(s)

    q = args.quick
    specs = {
        # each problem in its default dtype (tuning.problem.resolve_dtype), every method alike
        "nominal figure eight (40 s, 1 ms, float64)": ProblemSpec(objective="nominal", dtype="float64",
                                                                  duration=8.0 if q else None),
        "cvar 0.9 over 64 robots (+-20 %, 20 s, 2 ms, float32)": ProblemSpec(
            objective="cvar", samples=8 if q else 64, val_samples=16 if q else 128, uncertainty=0.2,
            corners=min(args.corners, 8 if q else 64),
            dtype="float32", duration=4.0 if q else 20.0, dt=2e-3, save_every=5),
    }
    budgets = [({"lm": 40, "trf": 40, "lbfgs": 60, "adam": 150}, 20.0 if q else args.cma_budget_nominal),
               ({"lm": 20, "trf": 20, "lbfgs": 60, "adam": 150}, 20.0 if q else args.cma_budget_cvar)]
    if q:
        budgets = [({m: 5 for m in GRADIENT_METHODS}, b) for _, b in budgets]
    table, curves, runs = [], {}, {}
    # The float32 problem first, in a process without float64 enabled, as `twsbr tune` runs it:
    # enabling float64 changes a float32 run's rounding slightly (a few constants are then
    # computed in float64), and Adam's cvar path with it (its run in a float64-enabled process
    # early-stopped after 36 iterations at 4.0e-5 instead of 82 at 3.1e-5).
    order = sorted(zip(specs.items(), budgets), key=lambda x: x[0][1].dtype != "float32")
    for (name, spec), (iters, budget) in order:
        if args.only and not name.startswith(args.only):
            continue
        seeds = range(args.cma_seeds_nominal if name.startswith("nominal") and not q else 1)
        row, c, r = compare(name, spec, iters, budget, log, cma_seeds=tuple(seeds))
        c["default"] = row["default_method"]
        table.append(row)
        curves[name] = c
        runs[name] = (spec, r)
    table.sort(key=lambda row: list(specs).index(row["problem"]))
    curves = {k: curves[k] for k in specs if k in curves}
    result = {"device": jax.devices()[0].device_kind, "platform": platform.platform(), "table": table,
              "curves": curves}

    if not args.only or args.only == "cvar":
        cname = list(specs)[1]
        spec_cvar = specs[cname]
        spec_nom = ProblemSpec(objective="nominal", dtype="float64", duration=spec_cvar.duration, dt=spec_cvar.dt,
                               save_every=spec_cvar.save_every)
        log("[robustness] nominal tuning (the default method) on the same horizon/dt as cvar ...")
        nom = tune(_problem(spec_nom), default_method("nominal"), 30, progress=False, patience=15)
        z_cvar = {m: runs[cname][1][m]["best_z"] for m in (*GRADIENT_METHODS, "cmaes")}
        result["robustness"] = robustness(spec_nom, spec_cvar, nom["best_z"], z_cvar,
                                          tw.Gains.default(tw.Params.paper()), 32 if q else 256, 12345, log)
        result["robustness_setup"] = (f"nominal: tuned from the default gains with {default_method('nominal')} on the cvar problem's horizon and dt; "
                                      "cvar: each method's best gains of the comparison above; "
                                      "evaluated on 256 fresh robots (+-20 %, seed 12345, ids 1000000+), "
                                      "full 40 s figure eight at 1 ms, tanh switching")
    log("[float64] the float32 problems' returned gains re-costed in float64 ...")
    result["float64"] = float64_tables(runs, table, log)
    plot(curves, out / "tuning_vs_cmaes.png")
    from twsbr_jax.io import write_json_atomic

    write_json_atomic(out / "tuning_vs_cmaes.json", result)
    (out / "tuning_vs_cmaes.log").write_text("\n".join(lines) + "\n")
    print(json.dumps(result["table"], indent=1))


if __name__ == "__main__":
    main()
