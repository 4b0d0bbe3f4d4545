"""`twsbr simulate`: one scenario, written as metrics.json, trajectory.npz and figures."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import cli


def add_arguments(p) -> None:
    cli.add_common(p)
    p.add_argument("--out", default="run", help="output directory (created if missing)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--save-every", type=cli.positive_int, default=10, help="record every N control steps")


def metrics_record(metrics: dict) -> dict:
    """metrics.json content from `simulate`'s metrics (status by name, numbers as floats)."""
    from .rollout import STATUS_NAMES

    out = {k: float(v) for k, v in metrics.items() if k not in ("fell", "status")}
    out["fell"] = bool(metrics["fell"])
    out["status"] = STATUS_NAMES[int(metrics["status"])]
    return out


def run_setup(setup: cli.Setup, save_every: int = 10):
    """Simulate a Setup (the shared options) and return the SimResult."""
    from .rollout import simulate

    return simulate(
        setup.plant,
        setup.scenario.reference,
        nominal=setup.nominal,
        gains=setup.gains,
        kind=setup.kind,
        mode=setup.mode,
        switching=setup.switching,
        lean_feedforward=setup.lean_feedforward,
        disturbance=setup.disturbance,
        duration=setup.scenario.duration,
        dt=setup.dt,
        save_every=save_every,
        alpha0=setup.scenario.alpha0,
        dtype=setup.dtype,
    )


def run(args) -> int:
    from .io import write_json_atomic, write_npz_atomic
    from .plots import plot_run

    setup = cli.build_setup(args)
    t0 = time.perf_counter()
    res = run_setup(setup, args.save_every)
    wall = time.perf_counter() - t0
    out = Path(args.out)
    rec = metrics_record(res.metrics)
    rec.update(
        scenario=setup.scenario.name,
        preset=args.preset,
        mode=setup.mode,
        controller=setup.kind,
        switching=setup.switching,
        lean_feedforward=setup.lean_feedforward,
        disturbance=args.disturbance,
        duration_s=res.config.duration,
        dt_s=setup.dt,
        dtype=args.dtype,
        gains=setup.gains.to_dict(),
        plant=setup.plant.to_dict(),
        wall_seconds=wall,
    )
    write_npz_atomic(out / "trajectory.npz", **res.trajectory)
    write_json_atomic(out / "metrics.json", rec)
    plots = [] if args.no_plots else plot_run(res.trajectory, out, title=setup.scenario.name, mode=setup.mode)
    print(
        f"{setup.scenario.name} on '{args.preset}' ({setup.mode}, {setup.kind}): status {rec['status']}, "
        f"max position error {rec['max_position_error_m'] * 1e3:.2f} mm "
        f"({rec['max_position_error_after_settle_m'] * 1e3:.2f} mm after 5 s), "
        f"max |tilt| {rec['max_abs_tilt_rad']:.3f} rad, max |torque| {rec['max_abs_torque_Nm']:.3f} N m"
    )
    print(f"wrote {out / 'metrics.json'}, {out / 'trajectory.npz'}" + (f" and {len(plots)} figures" if plots else ""))
    return 0 if np.isfinite(rec["max_position_error_m"]) else 1
