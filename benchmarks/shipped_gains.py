"""Validation of the shipped gain sets on robots they were not tuned on.

For each gain set (`default`, `tuned-nominal`, `tuned`) and each robot (`ideal`: the paper's
idealization; `realistic`: the paper preset's realistic hardware profile with its sensors,
their noise and the estimator), a Monte Carlo study of the figure eight over +-20 % robots:

    twsbr montecarlo --scenario figure8 --uncertainty 0.2 --samples 1024 --seed 7 --gains G --hardware H ...

(seed 7: the shipped gains were tuned on seed 0's robots and noise streams, so these robots and
their noise are fresh), and the nominal robot of the same profile (`twsbr simulate`). Each row
gives the success rate, the p50 / p95 / max of the max position error after 5 s, and the
largest torque, voltage and current over the robots.

The p95 and max count a failed robot (fell, wheel lifted off or slipped) as worse than any
that stayed up: where the quantile lands on a failure it is reported as "failed" (null in JSON),
never as the error the robot had when it was frozen.

    python -m benchmarks.shipped_gains [--samples 1024] [--out benchmarks/results]

writes shipped_gains.json and shipped_gains.md there (each study's own files in a temporary
directory). About 15 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

GAIN_SETS = ("default", "tuned-nominal", "tuned")
# The realistic profile brings its own sensors, noise and estimator (docs/hardware.md).
PROFILES = {"ideal": ["--hardware", "ideal"], "realistic": ["--hardware", "realistic"]}
SEED = 7
METRIC = "max_position_error_after_settle_m"


def _quantile_or_failed(err: np.ndarray, ok: np.ndarray, q: float):
    """The q-quantile of the errors with failures as +inf ('higher' method: an actual robot's
    value); None where it lands on a failure."""
    v = float(np.quantile(np.where(ok, err, np.inf), q, method="higher"))
    return v if np.isfinite(v) else None


def study(gains: str, profile: str, samples: int, work: Path) -> dict:
    from twsbr_jax.cli.main import main

    out = work / f"{profile}_{gains.replace('/', '_')}"  # a gains file's path: one directory, not a tree
    args = ["montecarlo", "--scenario", "figure8", "--uncertainty", "0.2", "--samples", str(samples),
            "--seed", str(SEED), "--gains", gains, *PROFILES[profile], "--bands", "0", "--grad-samples", "0",
            "--no-plots", "--no-progress", "--out", str(out)]
    t0 = time.perf_counter()
    if main(args) != 0:
        raise RuntimeError(f"twsbr {' '.join(args)} failed")
    wall = time.perf_counter() - t0
    s = np.load(out / "samples.npz")
    ok = np.asarray(s["status"]) == 0
    err = np.asarray(s[METRIC], float)

    def largest(key):
        return float(np.max(s[key])) if key in s.files else None

    nom_out = out.with_name(out.name + "_nominal")
    nom_args = ["simulate", "--scenario", "figure8", "--gains", gains, *PROFILES[profile], "--no-plots",
                "--out", str(nom_out)]
    if main(nom_args) != 0:
        raise RuntimeError(f"twsbr {' '.join(nom_args)} failed")
    nominal = json.loads((nom_out / "metrics.json").read_text())
    return {
        "gains": gains, "profile": profile, "samples": samples, "seed": SEED,
        "command": "twsbr " + " ".join(a for a in args if not a.startswith("--out") and a != str(out)),
        "success_rate": float(np.mean(ok)),
        "failures": int(np.sum(~ok)),
        "p50_m": _quantile_or_failed(err, ok, 0.50),
        "p95_m": _quantile_or_failed(err, ok, 0.95),
        "max_m": _quantile_or_failed(err, ok, 1.0),
        "max_abs_torque_Nm": largest("max_abs_torque_Nm"),
        "max_abs_voltage_V": largest("max_abs_voltage_V"),
        "max_abs_current_A": largest("max_abs_current_A"),
        "max_abs_voltage_demand_V": largest("max_abs_voltage_demand_V"),
        "max_abs_current_demand_A": largest("max_abs_current_demand_A"),
        "samples_asking_over_the_limits": _over_limits(s, profile),
        "nominal_status": nominal["status"],
        "nominal_max_error_after_settle_m": nominal[METRIC],
        "wall_s": wall,
    }


def _over_limits(s, profile: str):
    """How many samples asked for more voltage or current than their hardware allows (the
    demand metrics against each sample's limits; None without motors)."""
    if "max_abs_voltage_demand_V" not in s.files:
        return None
    from twsbr_jax.model import hardware as hwm

    hw = hwm.profile(profile, "paper")
    v_lim = s["hardware_voltage_limit"] if "hardware_voltage_limit" in s.files else hw.voltage_limit
    i_lim = s["hardware_current_limit"] if "hardware_current_limit" in s.files else hw.current_limit
    over = (np.asarray(s["max_abs_voltage_demand_V"]) > v_lim * (1 + 1e-6)) | (
        np.asarray(s["max_abs_current_demand_A"]) > i_lim * (1 + 1e-6))
    return int(np.sum(over))


def _mm(v):
    return "failed" if v is None else f"{v * 1e3:.2f} mm"


def _num(v, unit):
    return "n/a" if v is None else f"{v:.3g} {unit}"


def markdown(rows) -> str:
    lines = ["| robot | gains | success | p50 | p95 | max | max torque | max voltage (asked) | max current (asked) | "
             "samples asking over the limits | nominal robot |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        over = r.get("samples_asking_over_the_limits")
        lines.append(f"| {r['profile']} | {r['gains']} | {r['success_rate']:.1%} | {_mm(r['p50_m'])} | {_mm(r['p95_m'])} | "
                     f"{_mm(r['max_m'])} | {_num(r['max_abs_torque_Nm'], 'N m')} | {_num(r['max_abs_voltage_V'], 'V')} "
                     f"({_num(r.get('max_abs_voltage_demand_V'), 'V')}) | {_num(r['max_abs_current_A'], 'A')} "
                     f"({_num(r.get('max_abs_current_demand_A'), 'A')}) | {'n/a' if over is None else over} | "
                     f"{r['nominal_status']}, "
                     f"{_mm(r['nominal_max_error_after_settle_m'])} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.shipped_gains", description=__doc__.split("\n")[0])
    p.add_argument("--samples", type=int, default=1024)
    p.add_argument("--out", default=str(Path(__file__).parent / "results"))
    p.add_argument("--gains", default=",".join(GAIN_SETS), help="comma-separated gain sets")
    p.add_argument("--profiles", default=",".join(PROFILES), help="comma-separated: ideal, realistic")
    a = p.parse_args(argv)
    if a.samples < 1:
        p.error(f"--samples {a.samples} must be >= 1")
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for profile in a.profiles.split(","):
            for gains in a.gains.split(","):
                rows.append(study(gains, profile, a.samples, Path(work)))
                print(markdown(rows[-1:]).splitlines()[-1], flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from twsbr_jax.io import write_json_atomic, write_atomic

    write_json_atomic(out / "shipped_gains.json", {"rows": rows, "metric": METRIC, "doc": __doc__})
    table = markdown(rows)
    write_atomic(out / "shipped_gains.md", lambda f: f.write(
        f"# Shipped gains on fresh robots\n\n{__doc__.split(chr(10) + chr(10))[1]}\n\n{table}\n".encode()))
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
