"""Markdown table and plot from bench.json (no measurement here).

    python -m twsbr_jax.benchmarks.report DIR     # DIR/bench.json -> DIR/bench.md, DIR/bench.png
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path


MODES = {"plain": "none", "per_step": "every step", "checkpointed": "segments of ~sqrt(steps), steps inside"}


def _m(v):
    return f"{v / 1e6:.2f}"


def _ratio_text(res: dict, *keys) -> str:
    """'1.23x numba f64' style cells for the headline ratios `keys` that were measured."""
    rs = res.get("headline_ratios") or {}
    parts = []
    for k in keys:
        r = rs.get(k)
        if r and r.get("value") is not None:
            parts.append(f"{r['value']:.2f}x {r['name'].split(' / ')[1]}")
    return ", ".join(parts)


def _row(label, e, ratio=""):
    """A table row of a throughput entry; None for an entry the run does not have."""
    if e is None:
        return None
    if e.get("value") is None:
        return f"| {label} | skipped: {e.get('skipped', '?')} | {e['dtype']} | | {e['batch']} | {e['horizon_steps']} | |"
    return (f"| {label} | {_m(e['value'])} | {e['dtype']} | {ratio} | {e['batch']} | {e['horizon_steps']} | "
            f"{e['device']} |")


def markdown(res: dict) -> str:
    env = res["environment"]
    jx, nb, py = res["jax_steps_per_second"], res["numba_steps_per_second"], res["python_steps_per_second"]
    jx64 = res.get("jax_f64_steps_per_second")
    n32, n64 = res.get("native_f32_steps_per_second"), res.get("native_f64_steps_per_second")
    one = res.get("jax_one_device_steps_per_second")
    gof, ct = res["grad_over_forward"], res["compile_seconds"]
    lines = [
        f"Machine: {env['cpu']['model']}, {env['cpu']['cores']} cores (load average {env['cpu']['load_average_1min']:.1f} "
        f"at the start); JAX {env['jax_version']}, numba {env['numba_version']}; "
        f"{'quick' if res.get('quick') else 'full'} suite. Work: figure eight, full simulator (friction, saturation, "
        "reference with lean feed-forward and disturbance in the loop, wheel contact), RK4, dt = 1 ms.",
        "",
        "Every ratio compares one dtype (float32 with float32, float64 with float64), from the same interleaved "
        "rounds (median of the per-round ratios).",
        "",
        "| figure, M robot-steps/s | value | dtype | same-dtype ratio | batch | horizon (steps) | device |",
        "|---|---|---|---|---|---|---|",
        _row("JAX forward", jx, _ratio_text(res, "jax_f32_over_native_f32")),
        _row("native C", n32, "1.00x native f32" if n32 and n32.get("value") else ""),
        _row("JAX forward", jx64, _ratio_text(res, "jax_f64_over_numba_f64", "jax_f64_over_native_f64")),
        _row("numba `prange`", nb, "1.00x numba f64"),
        _row("native C", n64, _ratio_text(res, "native_f64_over_numba_f64")),
        _row("JAX forward, one device", one),
        f"| plain Python | {py['value'] / 1e6:.4f} | {py['dtype']} | {py['value'] / nb['value']:.4f}x numba f64 "
        f"(separate medians) | {py['batch']} | {py['horizon_steps']} | {py['device']} |",
    ]
    lines = [ln for ln in lines if ln is not None] + [""]  # (an absent entry gives no row)
    rs = res.get("headline_ratios") or {}
    if rs:
        lines += ["| ratio (throughput) | dtype | median | lowest - highest round | rounds |", "|---|---|---|---|---|"]
        for r in rs.values():
            if r.get("value") is None:
                lines.append(f"| {r['name']} | {r['dtype']} | skipped ({r.get('skipped', '?')}) | | |")
            else:
                lines.append(f"| {r['name']} | {r['dtype']} | {r['value']:.2f} | {r['min']:.2f} - {r['max']:.2f} | "
                             f"{r['rounds']} |")
        lines.append("")
    if n64 and n64.get("value") is not None:
        ag = res.get("native_agreement") or {}
        agt = "; ".join(f"{k}: per-robot max position errors within {v['max_diff_over_largest']:.1e} of the largest "
                        f"from JAX's, statuses {'equal' if v['statuses_equal'] else 'DIFFERENT'}" for k, v in ag.items())
        lines += [f"Native C: {n64['compiler']}, `{n64['flags']}`, {n64['device']}, chunks of {n64['chunk']} robots"
                  f"{'; ' + n64['note'] if n64.get('note') else ''}. {agt}.", ""]
    lines += [
        "| figure | value | batch | horizon (steps) | dtype | device |",
        "|---|---|---|---|---|---|",
        f"| value_and_grad / forward | {gof['value']:.2f} | {gof['batch']} | {gof['horizon_steps']} | {gof['dtype']} | "
        f"checkpoint {gof['checkpoint']} |",
        f"| slowest compile, s | {ct['value']:.2f} | | {ct['horizon_steps']} | {ct['dtype']} | {ct['entry_point']} |",
        "",
        "| entry point | compile (trace + lower + compile), s |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v:.2f} |" for k, v in ct["details"].items()]
    g = res["gradient"]
    lines += ["", f"Gradients ({g['batch']} robots, float32): value_and_grad of a tuning loss over the gains; memory is "
              "XLA's accounting of the compiled program (temporaries + arguments + outputs).", "",
              "| horizon (steps) | checkpoint | grad memory (MB) | value_and_grad / forward |", "|---|---|---|---|"]
    for key in MODES:
        for a in g.get(key, []):
            ra = f"{a['ratio']:.2f}" if "ratio" in a else ""
            lines.append(f"| {a['horizon_steps']} | {a['checkpoint']} ({MODES[key]}) | {a['grad_memory_bytes'] / 1e6:.1f} | {ra} |")
    vb = res.get("grad_over_forward_vs_batch") or {}
    if vb:
        lines += ["", "value_and_grad / forward against the batch (checkpoint 1, "
                  f"{next(iter(vb.values()))['horizon_steps']} steps):", "", "| robots | value_and_grad / forward |",
                  "|---|---|"]
        lines += [f"| {b} | {vb[b]['ratio']:.2f} |" for b in sorted(vb, key=int)]
    hc = res.get("hardware_cost")
    if hc:
        g = hc["gradient"]
        lines += ["", f"The realistic hardware profile (paper robot: 200 Hz, 5 ms delay, DC motors, encoders, IMU, "
                  f"estimator) against the ideal robot, {hc['dtype']}, same work:", "",
                  "| figure | ideal | realistic | realistic / ideal |", "|---|---|---|---|",
                  f"| forward time, median of alternate rounds ({hc['batch']} robots x {hc['horizon_steps']} integration steps) "
                  f"| {hc['ideal_forward_s']:.4g} s | {hc['realistic_forward_s']:.4g} s | {hc['forward_time_ratio']:.2f} |",
                  f"| value_and_grad / forward ({g['batch']} robots, {g['horizon_steps']} steps, checkpoint 1) "
                  f"| {g['ideal']['ratio']:.2f} | {g['realistic']['ratio']:.2f} | {g['ratio_growth']:.2f} |"]
    mc = res.get("montecarlo_vs_samples") or []
    if mc:
        r0 = mc[0]
        lines += ["", f"Monte Carlo sweep ({r0['duration_s']:g} s balancing, {r0['steps_per_robot']} steps per robot, "
                  f"{r0['dtype']}, {r0['devices']} devices, a fresh process per count, compile apart):", "",
                  "| samples | wall time, s | samples/s | peak resident memory, MiB |", "|---|---|---|---|"]
        lines += [f"| {r['samples']} | {r['wall_seconds']:.2f} | {r['samples_per_second']:.0f} | {r['peak_rss_MiB']:.0f} |"
                  for r in sorted(mc, key=lambda r: r["samples"])]
    s = res["throughput_vs_batch"]
    cols = [("jax_float32", "JAX f32"), ("native_float32", "native f32"), ("jax_float64", "JAX f64"),
            ("numba_float64", "numba f64"), ("native_float64", "native f64")]
    cols = [(k, t) for k, t in cols if k in s]
    lines += ["", f"Throughput against the batch, M robot-steps/s, {s['horizon_steps']} steps (separate medians, not "
              "interleaved):", "", "| batch | " + " | ".join(t for _, t in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for i, b in enumerate(s["batches"]):
        cells = [("skipped" if s[k][i] is None else _m(s[k][i])) for k, _ in cols]
        lines.append(f"| {b} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> None:
    """The bench figures; bench.json's montecarlo_vs_samples, when there, adds the Monte Carlo panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mc_rows = res.get("montecarlo_vs_samples")
    fig, ax = plt.subplots(1, 4 if mc_rows else 3, figsize=(21 if mc_rows else 16, 4.6))
    s = res["throughput_vs_batch"]
    b = s["batches"]
    a = ax[0]
    a.loglog(b, [v / 1e6 for v in s["jax_float32"]], "o-", label="JAX float32")
    a.loglog(b, [v / 1e6 for v in s["jax_float64"]], "s-", label="JAX float64")
    a.loglog(b, [v / 1e6 for v in s["numba_float64"]], "^-", label="numba prange float64")
    for key, mk, label in (("native_float32", "o--", "native C float32"), ("native_float64", "s--", "native C float64")):
        if s.get(key) and None not in s[key]:
            a.loglog(b, [v / 1e6 for v in s[key]], mk, label=label)
    a.axhline(s["python_float64"] / 1e6, color="gray", ls=":", label="plain Python (1 robot)")
    a.set(xlabel="batch (robots)", ylabel="M robot-steps / s", title=f"Forward throughput ({s['horizon_steps']} steps)")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=8)
    g = res["gradient"]
    a = ax[1]
    for key, mk in (("plain", "o-"), ("per_step", "d-"), ("checkpointed", "s-")):
        pts = [(x["horizon_steps"], x["ratio"]) for x in g.get(key, []) if "ratio" in x]
        if pts:
            a.plot(*zip(*pts), mk, label=f"checkpoint: {MODES[key]}")
    a.axhline(3.0, color="r", ls="--", label="target 3x")
    a.set(xlabel="horizon (steps)", ylabel="value_and_grad time / forward time", title=f"Gradient cost ({g['batch']} robots)")
    a.set_ylim(bottom=0)
    a.grid(True, alpha=0.3)
    a.legend(fontsize=8)
    a = ax[2]
    for key, mk in (("plain", "o-"), ("per_step", "d-"), ("checkpointed", "s-")):
        pts = [(x["horizon_steps"], x["grad_memory_bytes"] / 1e6) for x in g.get(key, [])]
        if pts:
            a.loglog(*zip(*pts), mk, label=f"checkpoint: {MODES[key]}")
    a.set(xlabel="horizon (steps)", ylabel="memory of the compiled value_and_grad (MB)", title="Gradient memory")
    from matplotlib.ticker import NullFormatter

    a.xaxis.set_minor_formatter(NullFormatter())
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=8)
    if mc_rows:
        _plot_montecarlo(ax[3], mc_rows)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_montecarlo(a, rows: list) -> None:
    """Wall time (compile apart) and peak resident memory against the sample count."""
    rows = sorted(rows, key=lambda r: r["samples"])
    n = [r["samples"] for r in rows]
    a.loglog(n, [r["wall_seconds"] for r in rows], "o-", label="wall time (compile apart)")
    rate = statistics.median(r["samples"] / r["wall_seconds"] for r in rows)
    a.loglog(n, [k / rate for k in n], "k:", lw=1, label=f"linear: {rate:,.0f} samples/s (median)")
    r0 = rows[0]
    a.set(xlabel="samples", ylabel="wall time (s)",
          title=f"Monte Carlo sweep ({r0['duration_s']:g} s, {r0['steps_per_robot']} steps, {r0['devices']} devices)")
    a.grid(True, which="both", alpha=0.3)
    b = a.twinx()
    b.semilogx(n, [r["peak_rss_MiB"] for r in rows], "s--", color="tab:green", label="peak resident memory")
    b.set_ylabel("peak resident memory (MiB)")
    b.set_ylim(0, 1.3 * max(r["peak_rss_MiB"] for r in rows))
    h1, l1 = a.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")


def write_report(out_dir) -> tuple[Path, Path]:
    """DIR/bench.json -> DIR/bench.md, DIR/bench.png."""
    out = Path(out_dir)
    res = json.loads((out / "bench.json").read_text())
    md = out / "bench.md"
    png = out / "bench.png"
    md.write_text(markdown(res))
    plot(res, png)
    return md, png


if __name__ == "__main__":
    for p in write_report(sys.argv[1] if len(sys.argv) > 1 else "bench_out"):
        print(p)
