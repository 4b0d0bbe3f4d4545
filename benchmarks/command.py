"""`twsbr bench [--quick] [--out DIR]`: run the benchmark suite, write DIR/bench.json, the
markdown table DIR/bench.md and the plot DIR/bench.png."""

from __future__ import annotations


# --device: the JAX platform the JAX rows run on (the numba and C baselines run on the host CPU).
PLATFORMS = {"cpu": "cpu", "gpu": "cuda", "tpu": "tpu"}


def add_arguments(parser) -> None:
    parser.add_argument("--quick", action="store_true", help="fewer, smaller points (under 3 minutes)")
    parser.add_argument("--device", choices=sorted(PLATFORMS), default="cpu",
                        help="where the JAX rows run (default cpu; gpu needs a CUDA jaxlib); the numba and "
                             "C baselines always run on this host's CPU")
    parser.add_argument("--out", default="bench_out", help="output directory (default bench_out)")


def run(args) -> int:
    import importlib.util

    from twsbr_jax.cli.options import UserError, prepare_out
    from twsbr_jax.io import staged_results, write_json_atomic

    from .report import write_report
    from .suite import run_suite

    if importlib.util.find_spec("numba") is None:  # the numba baseline: fail before any work
        raise UserError("numba is not installed; the benchmarks need it: pip install -e '.[bench]'")
    _select_device(args.device, UserError)
    out = prepare_out(args.out)
    res = run_suite(quick=args.quick)
    # One unit: the previous report or this one, never a mix (bench.json, the manifest, last).
    with staged_results(out, "bench.json", ("bench.json", "bench.md", "bench.png")) as stage:
        write_json_atomic(stage / "bench.json", res)
        write_report(stage)
    jx = res["jax_steps_per_second"]
    ratios = "; ".join(f"{r['name']} {r['value']:.2f}x" if r["value"] is not None else f"{r['name']} skipped"
                       for r in res["headline_ratios"].values())
    print(
        f"JAX {jx['value'] / 1e6:.2f} M robot-steps/s ({jx['dtype']}, {jx['batch']} robots); same-dtype ratios "
        f"(median of interleaved rounds): {ratios}; value_and_grad/forward {res['grad_over_forward']['value']:.2f}; "
        f"slowest compile {res['compile_seconds']['value']:.2f} s"
    )
    nat = res["native_f32_steps_per_second"]
    if nat["value"] is None:
        print(nat["skipped"])
    print(f"wrote {out / 'bench.json'}, {out / 'bench.md'}, {out / 'bench.png'}")
    return 0


def _select_device(device: str, error) -> None:
    """Make `device` JAX's default platform before any backend starts; `error` (one line, exit 2)
    when this JAX has no such backend. The CPU-only program tricks (`twsbr_jax.backend`) and XLA
    flags (`twsbr_jax.host`) then stay off by themselves: they apply to XLA:CPU only.

    Whether the backend exists is asked of a child process: a failed backend start leaves JAX's
    backend state broken in the process that tried (and a library caller's process keeps its own)."""
    import subprocess
    import sys

    import jax

    if device != "cpu":
        probe = (f"import jax; jax.config.update('jax_platforms', {PLATFORMS[device]!r}); "
                 "print(jax.devices()[0].platform)")
        try:
            r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
        except subprocess.TimeoutExpired:
            raise error(f"--device {device}: starting JAX's {device} backend took over 2 minutes") from None
        if r.returncode != 0 or r.stdout.strip() in ("", "cpu"):
            raise error(f"--device {device}: this JAX installation has no {device} backend "
                        f"(for a GPU: pip install 'jax[cuda12]'; for a TPU: 'jax[tpu]')")
    jax.config.update("jax_platforms", PLATFORMS[device])
    got = jax.devices()[0].platform  # a process whose backends had started keeps them (a library caller)
    if (got == "cpu") != (device == "cpu"):
        raise error(f"--device {device}: this process's JAX had already started on {got}; run twsbr bench "
                    "in a fresh process")
