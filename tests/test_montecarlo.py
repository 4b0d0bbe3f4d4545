"""Monte Carlo engine: reproducibility, containment of bad samples, summaries, compilation.

Short horizons (1 s of set-point balancing, float32, the product's dtype) keep the file fast;
the programs are cached across tests, so most tests reuse one compiled sweep.
"""

import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twsbr_jax import montecarlo as mc
from twsbr_jax.montecarlo import uncertainty as unc
from twsbr_jax.cli.main import main
from twsbr_jax.model.params import Params, field_names, validity_mask
from twsbr_jax.sim.status import FAILURES, INVALID, OK

sys.path.insert(0, str(Path(__file__).parent))
from tests_mc_setup import assert_tuning_robots_are_the_sweeps, experiment  # noqa: E402

HERE = Path(__file__).parent
SEED = 3


@pytest.fixture(scope="module")
def exp():
    return experiment(1.0)


@pytest.fixture(scope="module")
def sweeps(exp):
    return {
        "n8": mc.run_sweep(exp, 8, SEED),
        "c8": mc.run_sweep(exp, 64, SEED, chunk=8),
        "c64": mc.run_sweep(exp, 64, SEED, chunk=64),
    }


def _assert_rows_identical(a: dict, b: dict, rows):
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k])[rows], np.asarray(b[k])[rows], err_msg=k)


def test_samples_differ_and_ids_are_in_order(sweeps):
    s = sweeps["c64"].samples
    np.testing.assert_array_equal(s["sample_id"], np.arange(64))
    # Non-vacuous invariance: the robots really differ from one another.
    assert np.unique(s["body_mass"]).size == 64
    assert np.unique(s["max_position_error_m"]).size > 32
    assert np.all(s["status"] == OK)


def test_ids_0_7_bit_identical_across_sample_count_and_chunk(sweeps):
    base = sweeps["c64"].samples
    assert sweeps["c8"].chunk < sweeps["c64"].chunk
    # 8 vs 64 samples.
    _assert_rows_identical({k: v[:8] for k, v in base.items()}, sweeps["n8"].samples, slice(None))
    # Chunk 8 vs 64 on the whole 64: every id, not only 0..7.
    _assert_rows_identical(base, sweeps["c8"].samples, slice(None))


def _worker(out, devices, extra=(), env=None):
    cmd = [sys.executable, str(HERE / "mc_worker.py"), "--devices", str(devices), "--samples", "64", "--chunk", "64",
           "--seed", str(SEED), "--out", str(out), *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def _finish(procs):
    for p in procs:
        out, _ = p.communicate(timeout=300)
        assert p.returncode == 0, out


@pytest.mark.slow
def test_ids_bit_identical_with_1_and_2_xla_host_devices(tmp_path, sweeps):
    """XLA_FLAGS=--xla_force_host_platform_device_count=1 in a fresh process vs 2 devices.

    This process already runs on 2 host devices when the machine has 2 cores (twsbr_jax sets the
    same flag before jax starts); otherwise a second subprocess provides them.
    """
    counts = [1] if jax.device_count() == 2 else [1, 2]
    _finish([_worker(tmp_path / f"d{c}.npz", c) for c in counts])
    runs = {c: np.load(tmp_path / f"d{c}.npz") for c in counts}
    if 2 not in runs:
        assert sweeps["c64"].n_devices == 2
        runs[2] = sweeps["c64"].samples
    assert int(runs[1]["n_devices"]) == 1
    for k in sweeps["c64"].samples:
        np.testing.assert_array_equal(runs[1][k], runs[2][k], err_msg=k)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_with_jax_distributed_match_one_process(tmp_path, sweeps):
    """Two local processes (one device each) joined by jax.distributed over gloo: the same
    sharding code path, the same bits as one process."""
    port = _free_port()
    procs = [
        _worker(tmp_path / f"p{i}.npz", 1, ("--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                                            "--process-id", str(i)))
        for i in range(2)
    ]
    _finish(procs)
    r = np.load(tmp_path / "p0.npz")
    assert int(r["n_processes"]) == 2 and int(r["n_devices"]) == 2
    assert not (tmp_path / "p1.npz").exists()  # only process 0 writes
    for k, v in sweeps["c64"].samples.items():
        np.testing.assert_array_equal(r[k], v, err_msg=k)


@pytest.mark.slow
def test_replay_reproduces_sweep_metrics_exactly(exp, sweeps):
    s = sweeps["c64"].samples
    for sid in (5, 50):
        rep = mc.replay(exp, SEED, sid)
        for k, v in rep.metrics.items():
            np.testing.assert_array_equal(v, s[k][sid], err_msg=k)
        for k, v in rep.sampled.items():
            np.testing.assert_array_equal(v, s[k][sid], err_msg=k)
        tr = rep.trajectory
        assert tr["t"][-1] == pytest.approx(exp.cfg.duration)
        # The recorded run is a different program (a nested scan) of the same arithmetic; its
        # recorded position error peaks at the sweep's max (up to the recording grid) and its
        # metrics agree to float32 rounding of a 1000-step run.
        np.testing.assert_allclose(tr["metrics"]["max_position_error_m"], s["max_position_error_m"][sid], rtol=1e-5)
        assert np.max(tr["position_error"]) <= s["max_position_error_m"][sid] * (1 + 1e-5)


def _no_nan(obj, where="summary"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _no_nan(v, f"{where}.{k}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _no_nan(v, f"{where}[{i}]")
    elif isinstance(obj, float):
        assert math.isfinite(obj), where


@pytest.mark.slow
def test_poisoned_samples_are_contained_and_excluded(x64, exp, sweeps):
    clean = sweeps["c64"].samples
    poison = {5: {"body_mass": float("nan")}, 9: {"wheel_mass": -0.3}}
    r = mc.run_sweep(exp, 64, SEED, chunk=64, overrides=poison)
    s = r.samples
    assert s["status"][5] == INVALID and s["status"][9] == INVALID
    assert np.isnan(s["body_mass"][5]) and s["wheel_mass"][9] == np.float32(-0.3)
    others = np.setdiff1d(np.arange(64), [5, 9])
    _assert_rows_identical(clean, s, others)
    summ = mc.summarize_samples(s, uncertain=exp.spec.param_fields)
    assert summ["ok"] == 62 and summ["invalid"] == 2 and summ["excluded"]["count"] == 2
    assert "2 excluded" in summ["excluded"]["note"] and "2 invalid" in summ["excluded"]["note"]
    x = s["max_position_error_m"][others].astype(np.float64)
    assert summ["quantiles"]["max"] == float(np.max(x))
    assert summ["quantiles"]["p95"] == float(np.quantile(x, 0.95))
    assert all(w["sample_id"] not in (5, 9) for w in summ["worst_samples"])
    _no_nan(summ)
    json.dumps(summ, allow_nan=False)


def test_fell_samples_are_reported_and_listed_first(exp):
    """A robot with a tiny wheel radius (10 % of nominal) falls, one with a 3.5 m centre of mass
    too: a failure status, first in the worst list. (Since the wheel-contact check these two
    stop as a wheel slip before the fall angle; slip and liftoff count as failures like fell.)"""
    r = mc.run_sweep(exp, 64, SEED, chunk=64, overrides={7: {"com_height": 3.5}, 8: {"wheel_radius": 0.0048}})
    s = r.samples
    fell = np.flatnonzero(np.isin(s["status"], FAILURES))
    assert fell.size >= 1 and set(fell) <= {7, 8}
    summ = mc.summarize_samples(s, uncertain=exp.spec.param_fields)
    n_failed = summ["fell"] + summ["nonfinite"] + summ["liftoff"] + summ["slip"]
    assert n_failed == fell.size and summ["success_rate"] == (64 - fell.size) / 64
    assert [w["sample_id"] for w in summ["worst_samples"][: fell.size]] == fell.tolist()
    # frozen, not NaN (but the metrics that do not exist in this short study: NaN for every robot)
    assert all(np.isfinite(s[k][fell]).all() for k in mc.metric_names(s) if k not in summ["metrics_not_available"])
    assert all(np.isnan(s[k]).all() for k in summ["metrics_not_available"])


@pytest.mark.slow
def test_sweep_compiles_once(monkeypatch):
    from twsbr_jax.montecarlo import experiment as mc_experiment

    traces = []
    real = mc_experiment.rollout

    def counting(*a, **k):
        traces.append(1)
        return real(*a, **k)

    monkeypatch.setattr(mc_experiment, "rollout", counting)
    e = experiment(0.2)  # a new horizon: a new program
    r = mc.run_sweep(e, 72, SEED, chunk=32)
    assert r.chunk == 32 and -(-72 // r.chunk) == 3  # three chunks, the last one padded
    assert len(traces) == 1
    assert r.compile_seconds > 0
    np.testing.assert_array_equal(r.samples["sample_id"], np.arange(72))
    r2 = mc.run_sweep(e, 72, SEED + 1, chunk=32)  # another seed: the same program, no retrace
    assert len(traces) == 1 and r2.compile_seconds == 0.0
    assert not np.array_equal(r.samples["body_mass"], r2.samples["body_mass"])


@pytest.mark.slow
def test_cli_summary_equals_numpy_on_samples_npz_and_replay(x64, tmp_path, exp, sweeps, capsys):
    out = tmp_path / "mc"
    args = ["montecarlo", "--scenario", "setpoint", "--duration", "1", "--samples", "64", "--seed", str(SEED),
            "--chunk", "64", "--out", str(out), "--bands", "8", "--grad-samples", "4", "--no-progress"]
    assert main(args) == 0
    summ = json.loads((out / "summary.json").read_text())
    z = dict(np.load(out / "samples.npz"))
    for f in field_names():
        assert f in z
    for k in ("samples", "success_rate", "fell", "nonfinite", "quantiles", "cvar95", "worst_samples", "steps_per_second"):
        assert k in summ
    # The CLI sweep is the library sweep.
    for k, v in sweeps["c64"].samples.items():
        np.testing.assert_array_equal(z[k], v, err_msg=k)

    ok = z["status"] == 0
    assert summ["samples"] == z["status"].size
    assert summ["success_rate"] == ok.mean()
    assert summ["fell"] == int((z["status"] == 1).sum()) and summ["nonfinite"] == int((z["status"] == 2).sum())
    # A 1 s run has no step after the 5 s settle time: those metrics do not exist (NaN, None).
    assert summ["metrics_not_available"] == ["max_position_error_after_settle_m", "rms_position_error_after_settle_m"]
    for m, st in summ["metrics"].items():
        if m in summ["metrics_not_available"]:
            assert st is None and np.isnan(z[m]).all(), m
            continue
        x = z[m][ok].astype(np.float64)
        tail = np.sort(x)[-math.ceil(0.05 * x.size):]
        expect = {"mean": x.mean(), "std": x.std(), "p50": np.quantile(x, 0.5), "p95": np.quantile(x, 0.95),
                  "p99": np.quantile(x, 0.99), "max": x.max(), "cvar95": tail.mean()}
        for q, v in expect.items():
            # Same float64 numbers, summed in possibly another order: equal to 1 ulp-ish.
            assert st[q] == pytest.approx(v, rel=1e-12, abs=1e-15), (m, q)
    assert summ["quantiles"] == {q: summ["metrics"]["max_position_error_m"][q] for q in ("p50", "p95", "p99", "max")}
    assert summ["cvar95"] == summ["metrics"]["max_position_error_m"]["cvar95"]
    worst = np.argsort(-z["max_position_error_m"][ok], kind="stable")[:5]
    assert [w["sample_id"] for w in summ["worst_samples"]] == z["sample_id"][ok][worst].tolist()
    # Spearman rho = Pearson correlation of the ranks (no ties in continuous draws).
    rank = lambda a: np.argsort(np.argsort(a)).astype(float)  # noqa: E731
    for f in ("com_height", "body_mass"):
        rho = np.corrcoef(rank(z[f][ok]), rank(z["max_position_error_m"][ok]))[0, 1]
        assert summ["sensitivity"][f]["spearman_max_position_error_m"] == pytest.approx(rho, rel=1e-9)
    assert summ["sensitivity"]["motor_friction"]["spearman_max_position_error_m"] is None  # nominal 0: constant
    g = summ["gradient_sensitivity"]
    assert g["samples"] == 4 and g["per_field"]["com_height"]["gradient_mean"] is not None
    for png in ("histogram_position_error.png", "percentile_bands.png", "success_vs_parameters.png",
                "worst_replays.png", "sensitivity.png"):
        assert (out / png).stat().st_size > 10_000, png
    text = capsys.readouterr().out
    assert "success rate" in text and "p95" in text

    # Replay from the same command: exact match reported, trajectory written.
    assert main(args + ["--replay", "17", "--no-plots"]) == 0
    rec = json.loads((out / "replay_17" / "metrics.json").read_text())
    assert rec["matches_sweep"].startswith("metrics identical")
    assert rec["metrics"]["max_position_error_m"] == float(z["max_position_error_m"][17])
    tr = np.load(out / "replay_17" / "trajectory.npz")
    assert tr["state"].shape[1] == 8 and tr["t"].size == tr["state"].shape[0]


@pytest.mark.slow
def test_gradient_matches_central_differences_and_reverse_mode(x64):
    """d rms_position_error / d p by jax.jacfwd through the simulator vs central differences
    of the sweep itself (float64, forced values through the override table), and vs jax.grad."""
    e = experiment(0.3, dtype=jnp.float64)
    ids, fields = [0, 1], ("com_height", "body_mass")
    g = mc.gradient_sensitivity(e, SEED, ids, fields=fields)
    base = mc.run_sweep(e, 8, SEED).samples
    assert np.all(g.status == OK)
    np.testing.assert_array_equal(g.value, base["rms_position_error_m"][ids])
    for j, f in enumerate(fields):
        for k, sid in enumerate(ids):
            p = float(base[f][sid])
            h = 1e-5 * p
            up = mc.run_sweep(e, 8, SEED, overrides={sid: {f: p + h}}).samples["rms_position_error_m"][sid]
            dn = mc.run_sweep(e, 8, SEED, overrides={sid: {f: p - h}}).samples["rms_position_error_m"][sid]
            fd = (up - dn) / (2 * h)
            # Central differences: O(h^2) truncation plus eps/h roundoff ~ 1e-10 relative; the
            # saturated switching law makes the metric only piecewise smooth, so allow 1e-5.
            assert g.grads[k, j] == pytest.approx(fd, rel=1e-5), (f, sid)
            assert abs(fd) > 1e-6  # a real sensitivity, not 0 == 0
    # jax.grad (reverse mode) is the same derivative: equal up to float64 summation order.
    rv = mc.gradient_sensitivity(e, SEED, ids, fields=fields, mode="reverse")
    np.testing.assert_allclose(rv.grads, g.grads, rtol=1e-9, atol=1e-14)
    np.testing.assert_array_equal(rv.value, g.value)


# ------------------------------------------------------------------ the spec
def _draws(spec, ids, plant=None, e=None):
    e = experiment(1.0) if e is None else e
    d = e.data
    plant, dist, x0 = d.plant if plant is None else plant, d.disturbance, d.x0

    @jax.jit
    def f(ids):
        return jax.vmap(lambda i: unc.sampled_outputs(unc.sample_one(spec, unc.sample_key(SEED, i), plant, dist, x0)))(ids)

    return jax.tree.map(np.asarray, f(jnp.asarray(ids, jnp.int32)))


def test_default_spec_is_uniform_20_percent_on_masses_inertias_lengths_friction():
    spec = unc.UncertaintySpec.default(0.2)
    assert set(spec.param_fields) == set(unc.MASSES + unc.INERTIAS + unc.LENGTHS + unc.FRICTION)
    assert "gravity" not in spec.param_fields and "torque_limit" not in spec.param_fields
    nominal = Params.twipr()  # non-zero friction
    d = _draws(spec, np.arange(2000), jax.tree.map(lambda x: np.float32(x), nominal))
    for f in spec.param_fields:
        rel = d[f] / np.float32(getattr(nominal, f)) - 1
        assert np.all(np.abs(rel) <= 0.2 + 1e-6), f
        assert rel.min() < -0.18 and rel.max() > 0.18, f  # fills the range (2000 uniform draws)
    assert np.all(d["gravity"] == np.float32(9.81))


def test_a_sample_is_the_same_whatever_else_is_uncertain():
    a = _draws(unc.UncertaintySpec(params=(("body_mass", unc.Spread("uniform", rel=0.2)),)), np.arange(16))
    b = _draws(unc.UncertaintySpec.default(0.2), np.arange(16))
    np.testing.assert_array_equal(a["body_mass"], b["body_mass"])
    assert not np.array_equal(a["com_height"], b["com_height"])  # fixed in a, drawn in b


def test_normal_spread_is_clipped_to_valid_values():
    # A relative spread of 1 or more is refused (it makes masses zero or negative by design) ...
    with pytest.raises(ValueError, match="must be < 1"):
        unc.Spread("normal", rel=3.0)
    # ... but a normal draw below it still reaches them: P(1 + 0.9 z <= 0) = P(z < -1.11) = 13 %
    spec = unc.UncertaintySpec(params=(("body_mass", unc.Spread("normal", rel=0.9)),
                                       ("motor_friction", unc.Spread("normal", abs=1e-3))))
    d = _draws(spec, np.arange(500))
    floor = np.float32(unc.POSITIVE_FLOOR) * np.float32(2.5)  # clipped at the floor, not negative
    assert d["body_mass"].min() == floor and np.sum(d["body_mass"] == floor) > 30  # ~67 expected
    assert np.all(d["body_mass"] > 0) and np.all(d["motor_friction"] >= 0) and np.any(d["motor_friction"] == 0)
    p = Params.paper()
    batch = type(p).__new__(type(p))
    for f in field_names():
        object.__setattr__(batch, f, jnp.asarray(d[f]))
    object.__setattr__(batch, "body_reaction", True)
    assert bool(jnp.all(validity_mask(batch)))


def test_toml_example_parses_and_randomizes_disturbance_and_initial_state(tmp_path):
    f = tmp_path / "spec.toml"
    f.write_text(unc.TOML_EXAMPLE)
    spec = unc.load_spec(f)
    assert dict(spec.params)["body_mass"] == unc.Spread("uniform", rel=0.3)
    assert dict(spec.params)["com_height"] == unc.Spread("normal", rel=0.1)
    assert dict(spec.disturbance_ranges)["push_torque"] == (-3.0, 3.0)
    assert dict(spec.disturbance_base)["push_duration"] == 0.1
    assert "initial_alpha" in spec.randomized_outputs
    e = experiment(1.0, spec=spec)
    assert e.cfg.sensor_noise  # noise_std in the file switches sensor noise on
    d = _draws(spec, np.arange(300), plant=None)
    assert np.all((d["disturbance_push_torque"] >= -3) & (d["disturbance_push_torque"] <= 3))
    assert np.all(np.abs(d["initial_alpha"]) <= 0.05)
    assert np.unique(d["disturbance_push_time"]).size == 300


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[params]\nbody_mas = 0.2\n", "body_mas"),
        ("[params]\nbody_mass = {rel = 0.2, dist = 'cauchy'}\n", "cauchy"),
        ("[params]\nbody_mass = -0.2\n", "-0.2"),
        ("[disturbance]\npush_time = [3.0, 1.0]\n", "push_time"),
        ("[initial]\nalpha = {rel = 0.1}\n", "alpha"),
        ("[wind]\nspeed = 3\n", "wind"),
        ("uncertainty = 'x'\n", "'x'"),
        ("[params\n", "not valid TOML"),
    ],
)
def test_bad_uncertainty_file_is_rejected_naming_the_value(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=None) as e:
        unc.load_spec(f)
    assert needle in str(e.value)


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--samples", "0"], "'0'"),
        (["--uncertainty", "-0.1"], "'-0.1'"),
        (["--seed", "-1"], "'-1'"),
        (["--uncertainty-file", "/nonexistent/spec.toml"], "/nonexistent/spec.toml"),
        (["--replay", "x"], "'x'"),
        (["--coordinator", "127.0.0.1:1"], "--num-processes"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, extra, needle):
    args = ["montecarlo", "--scenario", "setpoint", "--samples", "8", "--out", str(tmp_path), *extra]
    try:
        rc = main(args)
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and needle in err, err


@pytest.mark.slow
def test_a_sample_is_the_same_robot_in_float32_and_float64(x64):
    """A float32 study's sample i replayed or validated in float64 is the same robot (and sees
    the same measurement noise), to float32 rounding of its draws: jax.random's float64 draws use
    other bits of the key, so every draw is made in float32."""
    spec = unc.UncertaintySpec(params=unc.UncertaintySpec.default(0.2).params,
                               disturbance_ranges=(("push_torque", (-3.0, 3.0)),),
                               initial=(("alpha", unc.Spread("normal", abs=0.05)),))
    ids = np.arange(64)
    e32, e64 = experiment(1.0), experiment(1.0, dtype=jnp.float64)
    d32, d64 = _draws(spec, ids, e=e32), _draws(spec, ids, e=e64)
    assert d64["body_mass"].dtype == np.float64
    for k in d32:
        if np.issubdtype(d32[k].dtype, np.floating):
            # one float32 rounding of the centre times (1 + rel z): a few ulp of float32
            np.testing.assert_allclose(d64[k], d32[k], rtol=4e-7, atol=1e-30, err_msg=k)
        else:
            np.testing.assert_array_equal(d64[k], d32[k], err_msg=k)
    from twsbr_jax.scenarios.disturbances import Disturbance
    from twsbr_jax.model.integrators import State

    dist = Disturbance(noise_std=(0.01,) * 8, noise_seed=7)
    m32 = dist.measure(State(*([jnp.zeros((), jnp.float32)] * 8)), 3)
    m64 = dist.measure(State(*([jnp.zeros((), jnp.float64)] * 8)), 3)
    np.testing.assert_allclose(np.array(m64), np.array(m32), rtol=1e-6)


def test_tuning_robots_are_the_monte_carlo_robots_bit_for_bit():
    """Sample i of a seed is one robot for the tuner and for the Monte Carlo sweep, to the last
    bit: at +-30 % (many draws redrawn for possible inertias) over two draw blocks, the second
    padded. Both draw in one compiled program; drawn op by op, as the tuner did before
    2026-12-24, XLA:CPU's fused multiply-adds are missing and 3 to 8 of these 70 robots per field
    differed in the last bit (this test failed). The hardware fields: test_hardware.py."""
    from twsbr_jax.tuning.sampling import DRAW_BLOCK

    spec = unc.UncertaintySpec.default(0.3)
    sweep = mc.run_sweep(experiment(0.01, spec=spec), DRAW_BLOCK + 6, SEED, progress=False).samples
    assert sweep["inertia_redraws"].max() > 0  # the redraws are exercised
    assert_tuning_robots_are_the_sweeps(sweep, spec, SEED)
    # No ids (a tuning problem whose training robots are all corners): an empty batch.
    from twsbr_jax.tuning.sampling import sample_robots

    empty = sample_robots(Params.paper(), spec, SEED, np.arange(0))
    assert {np.shape(a) for a in jax.tree.leaves(empty)} == {(0,)}
    # A field given as a Python int is drawn in the simulation's dtype, not as an int.
    robots = sample_robots(Params.paper().replace(body_mass=2), spec, SEED, np.arange(3))
    assert robots.plant.body_mass.dtype == jnp.float32 and np.unique(robots.plant.body_mass).size == 3
