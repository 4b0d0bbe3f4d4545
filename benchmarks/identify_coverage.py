"""Coverage and speed of `identify` on simulated logs whose truth is known.

coverage: 20 logs (5 s figure eight, the paper's realistic robot with body_mass x1.15,
com_height x0.9 and gyro bias 0.008 rad/s), one per sensor seed 0..19; each fitted for
body_mass, com_height and gyro_bias_pitch from the preset; per field, how many of the 20 95 %
intervals (estimate +- 1.96 standard errors, the sandwich's and Gauss-Newton's) hold the truth.
speed: one 20 s log at 1 kHz (control_rate 1000) of the same robot, five fields fitted; the
wall time (compile included and apart), iterations and evaluations, and the host's load.

    python -m benchmarks.identify_coverage [--seeds 20] [--scenario figure8 --duration 5] [--skip-speed]
        [--out benchmarks/results]

writes identify_coverage.json there (other scenarios or lengths: identify_coverage_<scenario>_<T>s.json).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

TRUTH = {"body_mass": 2.5 * 1.15, "com_height": 0.35 * 0.9, "gyro_bias_pitch": 0.008}


def _log_and_setup(duration: float, seed: int, hw_changes: dict, scenario_name: str = "figure8"):
    from twsbr_jax.identification.simulated import simulated_log
    from twsbr_jax.model import hardware as hwm
    from twsbr_jax.model.params import Params
    from twsbr_jax.scenarios.named import scenario
    from twsbr_jax.sim.setup import make_setup
    from twsbr_jax.sim.simulate import simulate

    nominal = Params.paper()
    hw = hwm.realistic("paper").replace(**hw_changes)
    sc = scenario(scenario_name, None, duration)
    truth_plant = nominal.replace(body_mass=TRUTH["body_mass"], com_height=TRUTH["com_height"])
    logged = make_setup(truth_plant, sc.reference, nominal=nominal, duration=duration, alpha0=sc.alpha0, save_every=1,
                        hardware=hw.replace(gyro_bias_pitch=TRUTH["gyro_bias_pitch"], sensor_seed=seed))
    log = simulated_log(logged, simulate(logged).trajectory)
    replay = make_setup(nominal, sc.reference, nominal=nominal, duration=duration, alpha0=sc.alpha0, hardware=hw)
    return log, replay


def coverage(seeds: int, scenario_name: str = "figure8", duration: float = 5.0) -> dict:
    from twsbr_jax.identification.fields import parse_fit
    from twsbr_jax.identification.fit import identify

    fields = parse_fit(",".join(TRUTH), motors=True)
    runs = []
    for seed in range(seeds):
        log, replay = _log_and_setup(duration, seed, {}, scenario_name)
        t0 = time.perf_counter()
        res = identify(replay, log, fields)
        runs.append({"seed": seed, "seconds": time.perf_counter() - t0, "iterations": res.iterations,
                     "estimates": res.estimates, "std_errors": res.std_errors,
                     "std_errors_gauss_newton": res.std_errors_gauss_newton, "identifiable": res.identifiable})
        print(seed, {k: round(v, 5) for k, v in res.estimates.items()}, flush=True)

    def covered(kind, name):
        return sum(1 for r in runs if r[kind][name] is not None
                   and abs(r["estimates"][name] - TRUTH[name]) <= 1.96 * r[kind][name])

    return {"truth": TRUTH, "scenario": scenario_name, "duration_s": duration, "seeds": seeds, "runs": runs,
            "covered_95": {n: covered("std_errors", n) for n in TRUTH},
            "covered_95_gauss_newton": {n: covered("std_errors_gauss_newton", n) for n in TRUTH},
            "flagged_not_identifiable": {n: sum(not r["identifiable"][n] for r in runs) for n in TRUTH}}


def speed() -> dict:
    from twsbr_jax.identification.fields import parse_fit
    from twsbr_jax.identification.fit import identify

    log, replay = _log_and_setup(20.0, 0, {"control_rate": 1000.0})
    fields = parse_fit("body_mass,com_height,body_inertia_pitch,gyro_bias_pitch,gyro_bias_yaw", motors=True)
    load0 = os.getloadavg()
    res = identify(replay, log, fields)
    return {"rows": log.rows, "control_rate_hz": 1000.0, "fields": [f.name for f in fields],
            "seconds": res.seconds, "compile_seconds": res.compile_seconds, "iterations": res.iterations,
            "evaluations": res.evaluations, "converged": res.converged, "estimates": res.estimates,
            "std_errors": res.std_errors, "warnings": res.warnings, "load_before": load0, "load_after": os.getloadavg(),
            "cpus": os.cpu_count()}


def main(argv=None) -> None:
    import twsbr_jax

    twsbr_jax.configure()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--scenario", default="figure8", help="the logs' scenario (figure8, excite, ...)")
    p.add_argument("--duration", type=float, default=5.0, help="the logs' length [s]")
    p.add_argument("--skip-speed", action="store_true")
    p.add_argument("--skip-coverage", action="store_true")
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args(argv)
    from twsbr_jax.io import write_json_atomic

    out = {}
    if not args.skip_coverage:
        out["coverage"] = coverage(args.seeds, args.scenario, args.duration)
        print("covered (95 %):", out["coverage"]["covered_95"], "Gauss-Newton:", out["coverage"]["covered_95_gauss_newton"])
    if not args.skip_speed:
        out["speed"] = speed()
        s = out["speed"]
        print(f"speed: {s['rows']} rows, 5 fields: {s['seconds']:.1f} s ({s['compile_seconds']:.1f} s compile), "
              f"{s['iterations']} iterations, load {s['load_before']}")
    default = args.scenario == "figure8" and args.duration == 5.0
    name = ("identify_speed.json" if args.skip_coverage else
            "identify_coverage.json" if default else f"identify_coverage_{args.scenario}_{args.duration:g}s.json")
    write_json_atomic(Path(args.out) / name, out)


if __name__ == "__main__":
    main()
