"""The hand-vectorized native baseline (benchmarks/native_sim.c) does the JAX rollout's work, and
the bench reports a machine without a C compiler instead of failing.

No timing assertions: speed is reported as ratios in bench.json, never tested.
"""

import numpy as np
import pytest

import jax
import jax.numpy as jnp

import twsbr_jax as tw
from twsbr_jax.benchmarks import native_sim as nat
from twsbr_jax.benchmarks import numba_sim as ns
from twsbr_jax.sim.scan import Metrics, rollout
from twsbr_jax.sim.setup import SetupData, cast_floats, initial_state
from tests_baseline_case import baseline_case
from twsbr_jax.sim.status import OK, SLIP

# mu = 0.18: two of the five robots need more friction than that at some step (status slip,
# frozen there), three never do; robots 1 and 3 saturate (torque limits 0.8 and 1.5 N m).
MU = 0.18
STEPS = 400


def _case(mu=MU, steps=STEPS, batch=5):
    return baseline_case(batch, steps, mu)


def _jax(cfg, plants, cp, ref, dist, dtype):
    """(final state (B, 8), status, metrics (B, 16): those the native code has, x0) of the JAX rollout in `dtype`."""
    cpd, refd, distd, pld = cast_floats((cp, ref, dist, plants), dtype)
    x0 = initial_state(cfg, cpd.nominal, refd, 0.02, dtype)
    data = SetupData(cpd.nominal, cpd.nominal, cpd, refd, distd, x0)
    final = jax.jit(jax.vmap(lambda pl: rollout(cfg, data._replace(plant=pl))[0]))(pld)
    state = np.stack([np.asarray(v) for v in final.x], -1)
    metrics = np.stack([np.asarray(v) for v in final.metrics], -1)
    # The native code has every metric but the DC motors' undelivered torque (the last), which is
    # exactly 0 on this ideal hardware.
    assert Metrics._fields[nat.N_METRICS:] == ("sum_sq_undelivered_torque",) and not np.any(metrics[:, nat.N_METRICS:])
    return state, np.asarray(final.status), metrics[:, :nat.N_METRICS], np.array([float(v) for v in x0])


def _native(build, dtype, cfg, plants, cp, ref, dist, x0, **kw):
    pl, nom, gains, amp, per, d = ns.pack(plants, cp, ref, dist)
    return nat.simulate(build, dtype, pl, nom, gains, x0, amp, per, d, cfg.dt, cfg.steps, cfg.fall_angle,
                        cfg.settle_time, cfg.friction_coefficient, **kw)


@pytest.fixture(scope="module")
def build():
    b = nat.build()
    if isinstance(b, nat.NativeUnavailable):
        pytest.skip(b.reason)
    return b


@pytest.mark.slow
def test_native_matches_jax_rollout_float64(x64, build):
    case = _case()
    js, jst, jm, x0 = _jax(*case, jnp.float64)
    st, status, met = _native(build, np.float64, *case, x0)
    # float64 rounding, not a modelling difference: the C code does the JAX code's operations in
    # the same order (measured: 1e-15 relative); 1e-10 leaves room for the last bits of sin and
    # of the reference's derivatives (Taylor jets here, nested jvp there), amplified over 400 steps.
    np.testing.assert_allclose(st, js, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(status, jst)
    assert met.shape[1] == nat.N_METRICS == 16  # every metric of an ideal robot, the contact ones included
    np.testing.assert_allclose(met, jm, rtol=1e-10, atol=1e-12)
    # the work compared includes saturation, the contact check and its freeze
    assert set(status.tolist()) == {OK, SLIP}
    assert np.max(jm[:, Metrics._fields.index("sum_sq_torque_excess")]) > 0
    assert np.max(jm[:, Metrics._fields.index("contact_barrier")]) > 0
    # negative controls: the float32 variant of the same run is outside these tolerances (they
    # separate float64 rounding from float32's), and the same robots with mu = 0.8 never slip
    s32, _, m32 = _native(build, np.float32, *case, x0.astype(np.float32))
    assert not np.allclose(m32, jm, rtol=1e-10, atol=1e-12)
    _, status_08, _ = _native(build, np.float64, *_case(mu=0.8), x0)
    assert set(status_08.tolist()) == {OK} and not np.array_equal(status_08, jst)


@pytest.mark.slow
def test_native_float32_agreement(build):
    """float32 against the JAX rollout in float32: the agreement docs/performance.md states."""
    case = _case()
    js, jst, jm, x0 = _jax(*case, jnp.float32)
    st, status, met = _native(build, np.float32, *case, x0.astype(np.float32))
    np.testing.assert_array_equal(status, jst)
    # float32 rounding (6e-8 an operation) through 400 steps of a stable loop, each side rounding
    # differently (its own sin, the reference's derivatives by jets or by jvp, which products XLA
    # fuses): measured up to 7.2e-7 of each state's largest value over the robots and 1.2e-6 of each
    # metric's; 2e-5 leaves more than a 10x margin. (With C multiply-adds left unfused the settle
    # boundary moved by one step: the sum after settle differed by 4e-4.)
    def scaled(a, b):
        return np.max(np.abs(a - b) / np.maximum(np.max(np.abs(b), 0), 1e-30), 0)

    assert np.all(scaled(st, js) < 2e-5), scaled(st, js)
    assert np.all(scaled(met, jm) < 2e-5), scaled(met, jm)
    # negative control: a 1 % larger torque limit of the robot that saturates most (0.8 N m) is seen
    # (0.14 of a metric's largest value, measured)
    cfg, plants, cp, ref, dist = case
    fields = {n: getattr(plants, n) for n in tw.field_names()}
    other = tw.unchecked(**{**fields, "torque_limit": np.array([20.0, 0.808, 20.0, 1.5, 20.0])}, body_reaction=True)
    _, _, met_other = _native(build, np.float32, cfg, other, cp, ref, dist, x0.astype(np.float32))
    assert not np.all(scaled(met_other, jm) < 2e-5)


@pytest.mark.slow
def test_native_results_do_not_depend_on_threads_or_chunks(build):
    """Each robot is computed alone: one thread or two, one chunk or three with a remainder of one
    robot (the vector loop's epilogue) give bitwise the same numbers, row by row."""
    case = _case(steps=200)
    x0 = np.zeros(8)
    a = _native(build, np.float64, *case, x0, threads=1, chunk=256)
    b = _native(build, np.float64, *case, x0, threads=2, chunk=2)
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)
    # negative control: the rows differ from one another, so a robot written to another's row
    # (a wrong chunk offset) would be seen
    assert len({tuple(r) for r in a[2]}) == 5


@pytest.mark.slow
def test_branch_free_sincos_accuracy(build):
    x = np.concatenate([np.linspace(-10, 10, 20001), np.arange(-40, 41) * np.pi / 4, [1e3, -1e3]])
    s, c = nat.sincos(build, x)
    # float64: within half an ulp of 1 (1.1e-16) of the C library's sin and cos on |x| <= 1e3
    # (fdlibm's kernels, three-part reduction); measured 1.1e-16
    assert np.max(np.abs(s - np.sin(x))) <= 2.3e-16 and np.max(np.abs(c - np.cos(x))) <= 2.3e-16
    # float32: measured 1.5e-7 and 2.3e-7 against the float64 sin of the same float32 argument,
    # a few float32 ulps of 1 (6e-8)
    x32 = x.astype(np.float32)
    s32, c32 = nat.sincos(build, x32)
    x64 = x32.astype(np.float64)
    assert np.max(np.abs(s32 - np.sin(x64))) <= 5e-7 and np.max(np.abs(c32 - np.cos(x64))) <= 5e-7
    # non-finite arguments give NaN, as sin does (the freeze then sees a non-finite state)
    sn, cn = nat.sincos(build, np.array([np.nan, np.inf, -np.inf]))
    assert np.all(np.isnan(sn)) and np.all(np.isnan(cn))
    # negative control: a float32 sine misses the float64 tolerance by far
    assert np.max(np.abs(np.sin(x32).astype(np.float64) - np.sin(x64))) > 2.3e-16 * 100


def test_without_a_compiler_the_native_rows_are_skipped_with_one_line_reason(monkeypatch):
    from twsbr_jax.benchmarks import report, suite

    monkeypatch.setenv("CC", "/nonexistent/cc")
    b = nat.build()
    assert isinstance(b, nat.NativeUnavailable)
    assert "\n" not in b.reason and "/nonexistent/cc" in b.reason and b.reason.startswith("native baseline skipped")
    e32 = suite.native_throughput(b, jnp.float32, 4, 20, repeats=1)
    assert e32["value"] is None and e32["skipped"] == b.reason and e32["dtype"] == "float32"
    # the ratios with a native side are skipped, the others still measured
    entries = {"jax_f32": {"dtype": "float32"}, "jax_f64": {"dtype": "float64"}, "numba_f64": {"dtype": "float64"}}
    rounds = [{"jax_f32": 1.0, "jax_f64": 2.0, "numba_f64": 3.0}, {"jax_f32": 1.0, "jax_f64": 2.0, "numba_f64": 5.0}]
    r = suite.headline_ratios(rounds, entries)
    assert r["jax_f64_over_numba_f64"]["value"] == 2.0  # median of 1.5 and 2.5
    assert r["jax_f32_over_native_f32"]["value"] is None and r["native_f64_over_numba_f64"]["value"] is None
    md = report.markdown({
        "environment": {"cpu": {"model": "x", "cores": 2, "load_average_1min": 0.0}, "jax_version": "j",
                        "numba_version": "n"},
        "jax_steps_per_second": {"value": 1e6, "batch": 4, "horizon_steps": 20, "dtype": "float32", "device": "cpu"},
        "numba_steps_per_second": {"value": 1e6, "batch": 4, "horizon_steps": 20, "dtype": "float64", "device": "cpu"},
        "python_steps_per_second": {"value": 1e3, "batch": 1, "horizon_steps": 20, "dtype": "float64", "device": "cpu"},
        "native_f32_steps_per_second": e32, "headline_ratios": r,
        "grad_over_forward": {"value": 2.0, "batch": 2, "horizon_steps": 20, "dtype": "float32", "checkpoint": 1},
        "compile_seconds": {"value": 1.0, "horizon_steps": 20, "dtype": "float32", "entry_point": "x", "details": {}},
        "gradient": {"batch": 2}, "throughput_vs_batch": {"batches": [], "horizon_steps": 20},
    })
    assert f"skipped: {b.reason}" in md and "| JAX f32 / native f32 | float32 | skipped" in md
    # negative control: with $CC unset a compiler is found on this machine's PATH
    monkeypatch.delenv("CC")
    if nat.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    assert nat.find_compiler()


def test_a_ratio_of_two_dtypes_is_refused():
    from twsbr_jax.benchmarks import suite

    rounds = [{"jax_f32": 1.0, "native_f32": 2.0, "jax_f64": 1.0, "numba_f64": 1.0, "native_f64": 1.0}]
    same = {k: {"dtype": "float32" if k.endswith("32") else "float64"} for k in rounds[0]}
    assert suite.headline_ratios(rounds, same)["jax_f32_over_native_f32"]["value"] == 2.0
    # negative control: a float64 numerator against a float32 denominator
    mixed = dict(same, jax_f32={"dtype": "float64"})
    with pytest.raises(ValueError, match="JAX f32 / native f32: float64 against float32"):
        suite.headline_ratios(rounds, mixed)


def test_native_refuses_invalid_plants_and_chunks():
    pl = np.ones((2, 13))
    nat.check_plants(pl)
    bad = pl.copy()
    bad[1, 0] = -1.0  # a negative body mass
    with pytest.raises(ValueError, match="robot 1 has invalid parameters"):
        nat.check_plants(bad)
    fake = nat.NativeBuild("cc", "", (), True, "", {"float64": None, "float32": None})
    with pytest.raises(ValueError, match="steps must be a positive integer, got 0"):
        nat.simulate(fake, np.float64, pl, np.ones(14), np.ones(14), np.zeros(8), 1.0, 20.0, np.zeros(8), 1e-3, 0)
    with pytest.raises(ValueError, match="chunk 2000 outside"):
        nat.simulate(fake, np.float64, pl, np.ones(14), np.ones(14), np.zeros(8), 1.0, 20.0, np.zeros(8), 1e-3, 10,
                     chunk=2000)
