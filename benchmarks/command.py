"""`twsbr bench [--quick] [--out DIR]`: run the benchmark suite, write DIR/bench.json, the
markdown table DIR/bench.md and the plot DIR/bench.png."""

from __future__ import annotations



def add_arguments(parser) -> None:
    parser.add_argument("--quick", action="store_true", help="fewer, smaller points (under 3 minutes)")
    parser.add_argument("--out", default="bench_out", help="output directory (default bench_out)")


def run(args) -> int:
    import importlib.util

    from twsbr_jax.cli.options import UserError, prepare_out
    from twsbr_jax.io import write_json_atomic

    from .report import write_report
    from .suite import run_suite

    if importlib.util.find_spec("numba") is None:  # the native baseline: fail before any work
        raise UserError("numba is not installed; the benchmarks need it: pip install -e '.[bench]'")
    out = prepare_out(args.out)
    res = run_suite(quick=args.quick)
    write_json_atomic(out / "bench.json", res)
    md, png = write_report(out)
    jx, nb = res["jax_steps_per_second"], res["numba_steps_per_second"]
    print(
        f"JAX {jx['value'] / 1e6:.2f} M robot-steps/s ({jx['dtype']}, {jx['batch']} robots) = "
        f"{jx.get('ratio_to_numba', jx['value'] / nb['value']):.2f}x numba ({nb['value'] / 1e6:.2f}, median of paired rounds); "
        f"value_and_grad/forward {res['grad_over_forward']['value']:.2f}; "
        f"slowest compile {res['compile_seconds']['value']:.2f} s"
    )
    print(f"wrote {out / 'bench.json'}, {md}, {png}")
    return 0
