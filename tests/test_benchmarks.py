"""The benchmark's baselines do the same work as the JAX rollout, and the bench code runs.

No timing assertions: speed is reported as ratios in bench.json, never tested.
"""

import json
from pathlib import Path

import numpy as np
import pytest

import jax
import jax.numpy as jnp

import twsbr_jax as tw
from twsbr_jax.sim.scan import Metrics, rollout
from tests_baseline_case import baseline_case
from twsbr_jax.sim.setup import RolloutConfig, SetupData, cast_floats, initial_state

ns = pytest.importorskip("twsbr_jax.benchmarks.numba_sim")
numba = pytest.importorskip("numba")


def _case(batch=5, steps=400):
    return baseline_case(batch, steps)


@pytest.mark.slow
def test_numba_matches_jax_rollout_float64(x64):
    cfg, plants, cp, ref, dist = _case()
    cp64, ref64, dist64, pl64 = cast_floats((cp, ref, dist, plants), jnp.float64)
    x0 = initial_state(cfg, cp64.nominal, ref64, 0.02, jnp.float64)
    data = SetupData(cp64.nominal, cp64.nominal, cp64, ref64, dist64, x0)
    final = jax.jit(jax.vmap(lambda pl: rollout(cfg, data._replace(plant=pl))[0]))(pl64)
    pl, nom, gains, amp, per, d = ns.pack(plants, cp, ref, dist)
    x0n = np.array([float(v) for v in x0])
    st, status, met = ns.simulate(pl, nom, gains, x0n, amp, per, d, cfg.dt, cfg.steps, cfg.fall_angle, cfg.settle_time)
    js = np.stack([np.asarray(v) for v in final.x], -1)
    np.testing.assert_allclose(st, js, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(status, np.asarray(final.status))
    jm = np.stack([np.asarray(v) for v in final.metrics], -1)
    # The numba baseline has no wheel-contact check: it computes the metrics before the three
    # contact ones (and its robots here never lift off or slip: the statuses above agree).
    assert met.shape[1] == Metrics._fields.index("min_normal_force")
    jm = jm[:, :met.shape[1]]
    np.testing.assert_allclose(met, jm, rtol=1e-9, atol=1e-12)
    # the torque limit was active for some robots: saturation is part of the compared work
    assert np.max(jm[:, Metrics._fields.index("sum_sq_torque_excess")]) > 0
    # the plain-Python baseline is the same source, interpreted
    sp, statp, mp = ns.simulate_python(pl[:1], nom, gains, x0n, amp, per, d, cfg.dt, 60, cfg.fall_angle, cfg.settle_time)
    s1, _, m1 = ns.simulate(pl[:1], nom, gains, x0n, amp, per, d, cfg.dt, 60, cfg.fall_angle, cfg.settle_time)
    np.testing.assert_allclose(sp, s1, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(mp, m1, rtol=1e-12, atol=1e-14)


@pytest.mark.slow
def test_numba_reference_table_matches_jax_reference(x64):
    from twsbr_jax.sim.reference_table import reference_sample

    cfg, plants, cp, ref, dist = _case()
    cp64, ref64 = cast_floats((cp, ref), jnp.float64)
    pl, nom, gains, amp, per, d = ns.pack(plants, cp, ref, dist)
    tab = ns.reference_table(amp, per, nom, 1e-3, 3000)
    for k in (0, 777, 2500, 3000):
        t = jnp.asarray(k * 1e-3, jnp.float64)
        r = reference_sample(cfg, cp64.nominal, ref64, t, (t * 0, t * 0, t * 0))
        got = tab[k]
        want = [r.theta, r.omega, r.omega_dot, None, r.v, r.v_dot, r.alpha, r.alpha_dot, r.alpha_ddot]
        for i, w in enumerate(want):
            if w is not None:
                np.testing.assert_allclose(got[i], float(w), rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_checkpointed_rollout_same_forward_and_gradient(x64):
    from twsbr_jax.benchmarks import workload as wl

    outs = []
    for ck in (0, 7):
        work = wl.make_work(2, 49, checkpoint=ck)
        loss, gains = wl.tuning_loss(work, jnp.float64)
        outs.append(jax.jit(jax.value_and_grad(loss))(gains))
    (v0, g0), (v1, g1) = outs
    assert float(v0) == pytest.approx(float(v1), rel=1e-12)
    for a, b in zip(jax.tree.leaves(g0), jax.tree.leaves(g1)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8, atol=1e-14)
    with pytest.raises(ValueError, match="checkpoint"):
        RolloutConfig(steps=10, controller=tw.PaperController(), checkpoint=-1)


@pytest.mark.slow
def test_bench_pieces_and_report_smoke(x64, tmp_path):
    from twsbr_jax.benchmarks import report, suite

    from twsbr_jax.benchmarks import native_sim, timing

    jx = suite.jax_throughput(4, 20, jnp.float32, repeats=1)
    nb = suite.numba_throughput(4, 20, repeats=1)
    py = suite.python_throughput(10, repeats=1)
    build = native_sim.build()
    n32, n64 = (suite.native_throughput(build, dt, 4, 20, repeats=1) for dt in (jnp.float32, jnp.float64))
    for r in (jx, nb, py) + ((n32, n64) if n32["value"] is not None else ()):
        assert r["value"] > 0 and {"value", "batch", "horizon_steps", "dtype", "device"} <= set(r)
    assert jx["all_ok"]
    entries = {"jax_f32": jx, "numba_f64": nb}
    if n32["value"] is not None:
        entries.update(native_f32=n32, native_f64=n64)
        assert suite.native_agreement(jx, jx, n32, n32)["float32"]["statuses_equal"]
    rounds = timing.interleaved_rounds({k: e["_call"] for k, e in entries.items()}, 1)
    ratios = suite.headline_ratios(rounds["rounds_s"], entries)
    # (the gradient points are compiled by the checkpoint test above; here a stand-in entry)
    g = {"batch": 2, "horizon_steps": 20, "checkpoint": 5, "grad_memory_bytes": 1e5, "ratio": 2.0,
         "forward_s": 0.1, "value_and_grad_s": 0.2}
    assert suite.sqrt_segment(2000) == 40 and 2000 % suite.sqrt_segment(2000) == 0
    grad = {"batch": 2, "horizons": [20], "plain": [g], "per_step": [g], "checkpointed": [g]}
    res = {
        "environment": suite.environment(), "quick": True,
        "jax_steps_per_second": jx, "numba_steps_per_second": nb, "python_steps_per_second": py,
        "native_f32_steps_per_second": n32, "native_f64_steps_per_second": n64, "headline_ratios": ratios,
        "jax_one_device_steps_per_second": None,
        "throughput_vs_batch": {"batches": [4], "horizon_steps": 20, "jax_float32": [jx["value"]],
                                "jax_float64": [jx["value"]], "numba_float64": [nb["value"]],
                                "native_float32": [n32["value"]], "native_float64": [n64["value"]],
                                "python_float64": py["value"]},
        "gradient": grad,
        "grad_over_forward": {"value": g["ratio"], "batch": 2, "horizon_steps": 20, "dtype": "float32",
                              "device": "cpu", "checkpoint": 5},
        "compile_seconds": {"value": 1.0, "batch": 4, "horizon_steps": 20, "dtype": "float32", "device": "cpu",
                            "entry_point": "x", "details": {"x": 1.0}},
    }
    from twsbr_jax.io import write_json_atomic

    suite._strip(res)
    write_json_atomic(tmp_path / "bench.json", res)
    json.loads((tmp_path / "bench.json").read_text())
    md, png = report.write_report(tmp_path)
    assert "numba" in md.read_text() and png.stat().st_size > 1000
    assert "realistic / ideal" not in md.read_text()  # no hardware_cost entry, no row
    res["hardware_cost"] = {"batch": 4, "horizon_steps": 20, "dtype": "float32", "forward_time_ratio": 1.07,
                            "ideal_forward_s": 0.1, "realistic_forward_s": 0.107,
                            "gradient": {"batch": 2, "horizon_steps": 20, "ideal": {"ratio": 4.0},
                                         "realistic": {"ratio": 4.4}, "ratio_growth": 1.1}}
    write_json_atomic(tmp_path / "bench.json", res)
    md, png = report.write_report(tmp_path)
    assert ("| native C |" in md.read_text()) == (n32["value"] is not None)
    assert "| JAX f32 / native f32 | float32 |" in md.read_text()
    assert "| 0.1 s | 0.107 s | 1.07 |" in md.read_text() and "| 4.00 | 4.40 | 1.10 |" in md.read_text()
    # with the Monte Carlo rows (one real, measured in its own process), the report gains their
    # table and the figure its fourth panel
    from twsbr_jax.benchmarks import montecarlo_scale

    rows = montecarlo_scale.measure([16], duration=0.5)
    assert rows[0]["samples"] == 16 and rows[0]["samples_per_second"] > 0 and rows[0]["success_rate"] == 1.0
    size = png.stat().st_size
    res["montecarlo_vs_samples"] = rows
    write_json_atomic(tmp_path / "bench.json", res)
    md, png = report.write_report(tmp_path)
    assert "| 16 |" in md.read_text() and png.stat().st_size > size


def test_bench_without_numba_exits_2_before_any_work(tmp_path, monkeypatch, capsys):
    import importlib.util

    from twsbr_jax.cli.main import main

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else real(name, *a))
    out = tmp_path / "b"
    assert main(["bench", "--quick", "--out", str(out)]) == 2
    assert "numba is not installed" in capsys.readouterr().err and not out.exists()


def test_bench_on_a_device_this_host_lacks_exits_2_before_any_work(tmp_path, capsys):
    """`twsbr bench --device gpu` is how the suite runs on a GPU; here there is none: one line
    naming --device, exit 2, nothing written, and JAX's platform choice left as it was."""
    import jax

    from twsbr_jax.cli.main import main

    before = jax.config.jax_platforms
    out = tmp_path / "b"
    assert main(["bench", "--quick", "--device", "gpu", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--device gpu" in err[0] and not out.exists(), err
    assert jax.config.jax_platforms == before and jax.devices()[0].platform == "cpu"


@pytest.mark.slow  # the realistic profile's gradient compiles for most of a minute
def test_hardware_cost_measures_the_realistic_profile_against_the_ideal(x64):
    """The bench's realistic-hardware row at a tiny size: both programs run the same robot-steps
    (40 integration steps: 8 control periods of the 200 Hz profile, 40 of the ideal), a work
    that is not whole control periods is refused, and every figure of the row is measured."""
    from twsbr_jax.benchmarks import suite, workload
    from twsbr_jax.model import hardware as hwm

    real = workload.make_work(8, 40, hardware=hwm.realistic("paper"))
    assert real.cfg.steps * real.cfg.substeps == workload.make_work(8, 40).cfg.steps == 40
    with pytest.raises(ValueError, match="steps=42"):
        workload.make_work(8, 42, hardware=hwm.realistic("paper"))  # not whole control periods
    r = suite.hardware_cost(8, 40, 1, 2, 40)
    assert r["forward_time_ratio"] > 0 and r["ideal_forward_s"] > 0 and r["realistic_forward_s"] > 0
    g = r["gradient"]
    assert g["ratio_growth"] == pytest.approx(g["realistic"]["ratio"] / g["ideal"]["ratio"])
    for v in (g["ideal"], g["realistic"]):
        assert v["ratio"] > 0 and v["forward_s"] > 0 and v["value_and_grad_s"] > 0 and v["grad_compile_s"] > 0


def test_gain_frontier_ends_are_the_shipped_sets_and_bad_steps_are_refused(capsys):
    from twsbr_jax.benchmarks.gain_frontier import interpolated, main
    from twsbr_jax.cli.options import SHIPPED_GAINS

    for t, name in ((0.0, "tuned"), (1.0, "tuned-nominal")):
        shipped = json.loads(SHIPPED_GAINS[name].read_text())
        g = interpolated(t)
        for k in ("lam", "c", "kp", "ki", "kr", "phi"):
            np.testing.assert_allclose(g[k], shipped[k], rtol=1e-12)
    # Negative control: the middle is neither end (the ends differ in every tuned entry).
    mid, end = interpolated(0.5), json.loads(SHIPPED_GAINS["tuned"].read_text())
    assert not np.allclose(mid["kp"][:2], end["kp"][:2], rtol=1e-3)
    for bad in ("0,2", "a"):
        with pytest.raises(SystemExit) as e:
            main(["--steps", bad])
        assert e.value.code == 2
    assert "--steps" in capsys.readouterr().err
    # --to: another set at t = 1 (here the ideal robot's CVaR set), a missing file refused.
    other = Path(__file__).parent.parent / "benchmarks/results/tune_figure8_cvar/gains.json"
    np.testing.assert_allclose(interpolated(1.0, str(other))["kp"], json.loads(other.read_text())["kp"], rtol=1e-12)
    with pytest.raises(SystemExit) as e:
        main(["--to", "nowhere.json"])
    assert e.value.code == 2 and "'nowhere.json'" in capsys.readouterr().err


def test_two_robot_tuning_refuses_bad_options_before_any_work(capsys):
    from twsbr_jax.benchmarks.two_robot_tuning import main

    for bad in (["--iterations", "0"], ["--lr", "-1"], ["--weight", "-0.5"]):
        with pytest.raises(SystemExit) as e:
            main(bad)
        assert e.value.code == 2
        assert bad[1] in capsys.readouterr().err


def test_bench_spread_takes_each_figure_of_the_runs_and_drops_one_a_run_lacks():
    """benchmarks.bench_spread's figures() reads the headline ratios, the best gradient mode and
    the slowest compile out of a bench.json (the committed one), and spread() gives each figure's
    median, range and per-run values; a figure that one run lacks (or has as null) is left out
    rather than spread over the runs that have it."""
    from pathlib import Path

    from benchmarks.bench_spread import figures, spread

    b = json.loads((Path(__file__).parent.parent / "benchmarks" / "results" / "bench.json").read_text())
    f = figures(b)
    assert f["jax_f32_over_native_f32"] == b["headline_ratios"]["jax_f32_over_native_f32"]["value"]
    assert f["grad_over_forward"] == min(b["grad_over_forward"]["all_modes"].values())
    assert f["slowest_compile_s"] == max(b["compile_seconds"]["details"].values())
    other = {k: 2 * v for k, v in f.items()}
    third = {k: 3 * v for k, v in f.items()}
    s = spread([f, other, third])
    r = s["jax_f32_over_native_f32"]
    assert r["median"] == 2 * f["jax_f32_over_native_f32"] and r["min"] == f["jax_f32_over_native_f32"]
    assert r["max"] == 3 * f["jax_f32_over_native_f32"] and len(r["per_run"]) == 3
    # negative control: one run without a figure, one with it null: it is not spread at all
    del other["grad_over_forward"]
    third["slowest_compile_s"] = None
    s = spread([f, other, third])
    assert "grad_over_forward" not in s and "slowest_compile_s" not in s and "jax_f32_over_native_f32" in s
