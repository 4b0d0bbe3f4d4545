"""The trade-off between the two shipped gain sets: gains on the line between them, in log space.

`tuned` (robust, for the realistic robot) keeps every +-20 % realistic robot up but misses the
paper's 2 mm on the nominal ideal robot; `tuned-nominal` meets the 2 mm and keeps none of the
realistic robots up. This scans g(t) = exp((1 - t) log g_tuned + t log g_tuned_nominal) for each
gain entry (c included: both ends lie below 1/a, so every point does) and reports, per t, the
nominal ideal robot's max position error after 5 s and the realistic robots' success rate, as
`benchmarks.shipped_gains` measures them (the same fresh robots, seed 7):

    python -m benchmarks.gain_frontier [--samples 64] [--steps 0,0.2,0.4,0.5,0.6,0.7,0.8,1] [--out benchmarks/results]

writes gain_frontier.json there. One line of a convex-looking family, not a search of the gain
space: it shows how steep the trade-off is along it, not that no other set does better.
About 40 s per point at 64 robots on 2 cores.

`--to FILE.json` puts another gain set at t = 1 (for example the CVaR set tuned on the ideal
robot, benchmarks/results/tune_figure8_cvar/gains.json: how far towards it the realistic robots
follow) and writes gain_frontier_<its directory or stem>.json; each row then also has the
realistic robots' p50 and the largest voltage asked.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from twsbr_jax.benchmarks.shipped_gains import study
from twsbr_jax.cli.options import gains_path


def interpolated(t: float, to: str = "tuned-nominal") -> dict:
    """The gains JSON of g(t) (t = 0: `tuned`, t = 1: `to`, a shipped name or a gains file)."""
    a, b = (json.loads(Path(gains_path(k)).read_text()) for k in ("tuned", to))
    g = {k: np.exp((1 - t) * np.log(np.asarray(a[k], float)) + t * np.log(np.asarray(b[k], float))).tolist()
         for k in a if k != "meta"}
    g["meta"] = {"note": f"log-space interpolation t = {t} between tuned (0) and {to} (1)"}
    return g


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.gain_frontier", description=__doc__.split("\n")[0])
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--steps", default="0,0.2,0.4,0.5,0.6,0.7,0.8,1")
    p.add_argument("--to", default="tuned-nominal", help="the gain set at t = 1: tuned-nominal or a gains file")
    p.add_argument("--out", default=str(Path(__file__).parent / "results"))
    a = p.parse_args(argv)
    other_end = a.to != "tuned-nominal"  # a gains file at t = 1: more columns, its own output file
    if other_end and not Path(a.to).is_file():
        p.error(f"--to {a.to!r} must be tuned-nominal or an existing gains file")
    try:
        steps = [float(s) for s in a.steps.split(",")]
    except ValueError:
        p.error(f"--steps {a.steps!r} must be comma-separated numbers")
    if a.samples < 1 or not all(0.0 <= s <= 1.0 for s in steps):
        p.error(f"--samples {a.samples} must be >= 1 and every --steps value in [0, 1], got {a.steps!r}")
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for t in steps:
            path = Path(work) / f"gains_{t:g}.json"
            path.write_text(json.dumps(interpolated(t, a.to)))
            real, ideal = (study(str(path), profile, a.samples, Path(work)) for profile in ("realistic", "ideal"))
            row = {"t": t, "ideal_nominal_error_m": ideal["nominal_max_error_after_settle_m"],
                   "ideal_nominal_status": ideal["nominal_status"], "ideal_success_rate": ideal["success_rate"],
                   "realistic_success_rate": real["success_rate"], "realistic_p95_m": real["p95_m"],
                   "realistic_samples_asking_over_the_limits": real["samples_asking_over_the_limits"],
                   "realistic_nominal_error_m": real["nominal_max_error_after_settle_m"]}
            if other_end:
                row |= {"realistic_p50_m": real["p50_m"], "realistic_max_voltage_asked_V": real["max_abs_voltage_demand_V"],
                        "ideal_p95_m": ideal["p95_m"]}
            rows.append(row)
            print(f"t {t:g}: nominal ideal robot {1e3 * row['ideal_nominal_error_m']:.2f} mm, realistic robots up "
                  f"{row['realistic_success_rate']:.1%}, over the motor limits "
                  f"{row['realistic_samples_asking_over_the_limits']} of {a.samples}", flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from twsbr_jax.io import write_json_atomic

    to = Path(a.to)
    name = "gain_frontier.json" if not other_end else \
        f"gain_frontier_{to.parent.name if to.stem == 'gains' else to.stem}.json"
    write_json_atomic(out / name, {"rows": rows, "samples": a.samples, "to": a.to, "doc": __doc__})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
