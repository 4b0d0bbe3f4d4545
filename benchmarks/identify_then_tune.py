"""The closed loop of issue 19: log -> identify -> tune for what was identified -> verify, on a
robot whose true parameters lie outside the paper preset's +-20 % box, against tuning on the preset.

The true robot: the paper preset with body_mass 3.5 kg (x1.4) and com_height 0.26 m (x0.74), gyro
bias 0.008 rad/s, on the realistic hardware profile. Steps, each a `twsbr` command (main()):
1. `simulate --scenario excite --duration 20 --log` of the true robot with the default gains;
2. `identify` body_mass, com_height and gyro_bias_pitch from that log;
3. `tune` twice, the same options (objective, samples, iterations, seed): once on the preset, once
   with `--identified`;
4. both tuned gain sets and the default gains on the true robot: `montecarlo --uncertainty 0`
   over --eval-samples sensor-noise streams (seed 1, not the tuning's), figure eight; the
   p50 / p95 / max of the max position error after 5 s.

    python -m benchmarks.identify_then_tune [--objective nominal] [--iterations 20] [--duration 20]
        [--work /tmp/itt] [--out benchmarks/results]

writes identify_then_tune_<objective>.json and .md to --out.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

TRUE_PLANT = {"body_mass": 3.5, "com_height": 0.26}
TRUE_HW = {"gyro_bias_pitch": 0.008}
FIT = "body_mass,com_height,gyro_bias_pitch"


def _truth_flags():
    return ([a for k, v in TRUE_PLANT.items() for a in ("--param", f"{k}={v}")]
            + [a for k, v in TRUE_HW.items() for a in ("--hw-param", f"{k}={v}")])


def _run(argv):
    from twsbr_jax.cli.main import main

    t0 = time.perf_counter()
    print("$ twsbr " + " ".join(argv), flush=True)
    if main(argv) != 0:
        raise SystemExit(f"failed: twsbr {' '.join(argv)}")
    return time.perf_counter() - t0


def _verify(gains: str, work: Path, samples: int, duration: float) -> dict:
    out = work / f"verify_{Path(gains).parent.name or gains}"
    _run(["montecarlo", "--scenario", "figure8", "--duration", str(duration), "--hardware", "realistic",
          *_truth_flags(), "--gains", gains, "--uncertainty", "0", "--samples", str(samples), "--seed", "1",
          "--grad-samples", "0", "--no-plots", "--no-progress", "--out", str(out)])
    s = np.load(out / "samples.npz")
    ok = s["status"] == 0
    err = s["max_position_error_after_settle_m"]
    return {"gains": gains, "success": float(ok.mean()), "p50_mm": float(np.quantile(err, 0.5) * 1e3),
            "p95_mm": float(np.quantile(err, 0.95) * 1e3), "max_mm": float(err.max() * 1e3),
            "max_abs_voltage_demand_V": float(np.max(s["max_abs_voltage_demand_V"]))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--objective", default="nominal", choices=["nominal", "cvar"])
    p.add_argument("--fit", default=FIT, help=f"the fields identify fits (default {FIT})")
    p.add_argument("--samples", type=int, default=16, help="training robots (cvar)")
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--duration", type=float, default=20.0, help="tuning and verification horizon [s] (figure eight)")
    p.add_argument("--eval-samples", type=int, default=32)
    p.add_argument("--work", default="/tmp/identify_then_tune")
    p.add_argument("--out", default="benchmarks/results")
    argv = sys.argv[1:] if argv is None else list(argv)
    a = p.parse_args(argv)
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    times = {}
    times["log_s"] = _run(["simulate", "--scenario", "excite", "--duration", "20", "--hardware", "realistic",
                           *_truth_flags(), "--log", "--no-plots", "--out", str(work / "log")])
    times["identify_s"] = _run(["identify", "--data", str(work / "log" / "log.csv"), "--scenario", "excite",
                                "--hardware", "realistic", "--fit", a.fit, "--no-plots", "--out", str(work / "id")])
    ident = json.loads((work / "id" / "identified.json").read_text())
    tune = ["tune", "--scenario", "figure8", "--duration", str(a.duration), "--hardware", "realistic",
            "--objective", a.objective, "--iterations", str(a.iterations), "--seed", "0", "--no-plots", "--no-progress"]
    if a.objective != "nominal":
        tune += ["--samples", str(a.samples), "--val-samples", "32"]
    times["tune_preset_s"] = _run([*tune, "--out", str(work / "tune_preset")])
    times["tune_identified_s"] = _run([*tune, "--identified", str(work / "id" / "identified.json"),
                                       "--out", str(work / "tune_identified")])
    rows = [_verify(g, work, a.eval_samples, a.duration) for g in
            ("default", str(work / "tune_preset" / "gains.json"), str(work / "tune_identified" / "gains.json"))]
    factor = rows[1]["p95_mm"] / rows[2]["p95_mm"]
    rec = {"true_plant": TRUE_PLANT, "true_hardware": TRUE_HW, "fit": a.fit, "objective": a.objective,
           "iterations": a.iterations, "duration_s": a.duration, "eval_samples": a.eval_samples,
           "identified": {k: ident[k] for k in ("estimates", "std_errors", "identifiable", "reasons", "warnings")},
           "verification": dict(zip(("default", "tuned_on_preset", "tuned_on_identified"), rows)),
           "p95_factor_preset_over_identified": factor, "wall_s": times}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"identify_then_tune_{a.objective}" + ("" if a.fit == FIT else "_" + a.fit.replace(",", "-"))
    (out / f"{name}.json").write_text(json.dumps(rec, indent=2) + "\n")
    lines = ["| gains | success | p50 | p95 | max | max voltage asked |", "|---|---|---|---|---|---|"]
    for label, r in rec["verification"].items():
        lines.append(f"| {label} | {r['success']:.0%} | {r['p50_mm']:.2f} mm | {r['p95_mm']:.2f} mm | "
                     f"{r['max_mm']:.2f} mm | {r['max_abs_voltage_demand_V']:.1f} V |")
    est = ", ".join(f"{k} {v:.4g} +- {ident['std_errors'][k]:.2g}" for k, v in ident["estimates"].items())
    md = (f"# Identify, then tune: a robot outside the preset's box\n\nTrue robot: {TRUE_PLANT}, {TRUE_HW} "
          f"(realistic profile). Identified from a 20 s excite log: {est}.\n\nTuning: objective {a.objective}, "
          f"{a.iterations} iterations, figure eight {a.duration:g} s. Verified on the true robot over "
          f"{a.eval_samples} sensor-noise streams (max position error after 5 s):\n\n" + "\n".join(lines)
          + f"\n\np95 tuned on the preset / tuned on the identified robot: {factor:.2f}x. Wall times [s]: "
          + ", ".join(f"{k} {v:.0f}" for k, v in times.items()) + "\n\nCommand: `python -m benchmarks.identify_then_tune "
          + " ".join(argv) + "`\n")
    (out / f"{name}.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
