"""Monte Carlo scaling benchmark: throughput and peak memory of `montecarlo.run_sweep`.

    python benchmarks/montecarlo_scale.py --out benchmarks/results/montecarlo_scale.json
        # 1 024 to 1 000 000 samples, 5 s set-point (about 4 minutes on 2 cores)
    python benchmarks/montecarlo_scale.py --samples 4096 --chunks 1024 2048 4096   # chunk sweep (per device)

Each configuration runs in a fresh process so that its peak resident memory (VmHWM, which
counts XLA's buffers; tracemalloc would not) is its own. Compilation is timed apart and
excluded from the throughput. Prints one JSON line per configuration and writes them to --out.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys


def _peak_rss_mib() -> float:
    """This process's peak resident memory, MiB: VmHWM, which starts afresh at exec (getrusage's
    maxrss carries the parent's peak across exec on Linux, so a child of a large process, e.g.
    of `twsbr bench`, would report its parent's)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def one(samples: int, chunk_per_device: int | None, duration: float, seed: int) -> dict:
    from twsbr_jax.host import configure

    configure()  # a fresh process of its own (see `measure`), before jax is imported
    import jax

    from twsbr_jax import montecarlo as mc
    from twsbr_jax.model.params import Params
    from twsbr_jax.scenarios.named import scenario

    sc = scenario("setpoint", None, duration)
    exp = mc.make_experiment(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0)
    n_dev = jax.device_count()
    chunk = None if chunk_per_device is None else chunk_per_device * n_dev
    rss_before = _peak_rss_mib()
    r = mc.run_sweep(exp, samples, seed, chunk=chunk, progress=False)
    rss = _peak_rss_mib()
    s = r.samples
    return {
        "samples": samples,
        "duration_s": duration,
        "steps_per_robot": exp.robot_steps,
        "devices": n_dev,
        "device_kind": jax.devices()[0].device_kind,
        "chunk": r.chunk,
        "compile_seconds": round(r.compile_seconds, 2),
        "wall_seconds": round(r.wall_seconds, 4),
        "samples_per_second": round(r.samples_per_second, 1),
        "robot_steps_per_second": round(r.steps_per_second),
        "peak_rss_MiB": round(rss, 1),
        "peak_rss_before_sweep_MiB": round(rss_before, 1),
        "success_rate": float((s["status"] == 0).mean()),
        "dtype": "float32",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[1024, 4096, 16_384, 100_000, 1_000_000])
    ap.add_argument("--chunks", type=int, nargs="+", default=[0], help="robots per device per chunk (0: default)")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="montecarlo_scale.json")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(one(a.samples[0], a.chunks[0] or None, a.duration, a.seed)))
        return
    rows = measure(a.samples, a.chunks, a.duration, a.seed, echo=True)
    with open(a.out, "w") as f:
        json.dump(rows, f, indent=2)


def measure(samples, chunks=(0,), duration: float = 5.0, seed: int = 0, echo: bool = False) -> list[dict]:
    """One row (the `one` dict) per (sample count, chunk), each measured in a fresh process."""
    rows = []
    for n in samples:
        for c in chunks:
            cmd = [sys.executable, __file__, "--one", "--samples", str(n), "--chunks", str(c),
                   "--duration", str(duration), "--seed", str(seed)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
            if echo:
                print(out, flush=True)
            rows.append(json.loads(out))
    return rows


if __name__ == "__main__":
    main()
