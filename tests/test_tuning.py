"""The gain tuner (tuning/): shipped gains, fall-safe loss, gradients, robustness of the
optimisation, checkpoint/resume.

The cvar-vs-nominal robustness comparison and the wall-time comparison with CMA-ES are
benchmarks (benchmarks/tuning_vs_cmaes.py), not timed tests.
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twsbr_jax as tw
from twsbr_jax.cli.options import SHIPPED_GAINS
from twsbr_jax.scenarios.named import scenario
from twsbr_jax.tuning.loss import cvar_exact, cvar_smooth
from twsbr_jax.tuning.optimize import tune
from twsbr_jax.tuning.params import GainMap
from twsbr_jax.tuning.problem import Problem, ProblemSpec

PAPER = tw.Params.paper()


# ------------------------------------------------------------------ parameterization
def test_parameterization_keeps_stability_conditions(x64):
    g0 = tw.Gains.default(PAPER)
    gm = GainMap(g0, PAPER)
    cmax = float(tw.critical_c(PAPER))
    rng = np.random.default_rng(0)
    for z in [np.zeros(gm.size), *rng.normal(0, 5, (50, gm.size)), np.full(gm.size, 50.0), np.full(gm.size, -50.0)]:
        g = gm.decode(jnp.asarray(z))
        lam = np.asarray(g.lam, float)
        assert np.all(lam > 0) and lam[2] > lam[1]
        assert 0 < float(g.c) < cmax
        for k in ("kp", "ki", "kr"):
            assert np.all(np.asarray(getattr(g, k), float) > 0)
        assert float(g.phi) > 0
    z = rng.normal(0, 1, gm.size)
    np.testing.assert_allclose(gm.encode(gm.gains(z)), z, rtol=1e-7, atol=1e-7)
    # the box: every gain within e^3 of its start, c at most 0.954 / a (a stability margin)
    g = gm.decode(jnp.full(gm.size, 1e3))
    assert float(g.c) <= 0.955 * cmax and float(g.kp[1]) <= math.exp(3) * g0.kp[1] * (1 + 1e-9)
    np.testing.assert_allclose(gm.encode(g0), 0.0, atol=1e-12)


@pytest.mark.parametrize("mode", ["underactuated", "fully-actuated"])
def test_named_gains_round_trip(x64, mode):
    """history.json's named gains give back the gains they came from (benchmarks re-evaluate
    them in float64), untuned entries from g0."""
    g0 = tw.Gains.default(PAPER)
    gm = GainMap(g0, PAPER, mode)
    z = np.random.default_rng(1).normal(0, 1, gm.size)
    back, ref = gm.from_named(gm.named(z)).to_dict(), gm.gains(z).to_dict()
    assert back.keys() == ref.keys()
    for k in ref:
        np.testing.assert_allclose(back[k], ref[k], rtol=1e-12)


@pytest.mark.slow
def test_cvar_helpers(x64):
    x = jnp.arange(1.0, 101.0)
    # mean of the worst 10 of 1..100 is 95.5; the RU estimator at the empirical quantile
    # (90.1 by linear interpolation) gives 90.1 + (0.9 + ... + 9.9) / 100 / 0.1 = 95.5 too
    assert abs(float(cvar_exact(x, 0.9)) - 95.5) < 1e-9
    # smoothing only adds (softplus >= hinge, and min over t of the hinge form is the exact
    # CVaR), by at most tau log 2 / (1 - level) with tau = kappa * mean(x) = 0.505
    s = float(cvar_smooth(x, 0.9, 0.01))
    assert float(cvar_exact(x, 0.9)) <= s <= float(cvar_exact(x, 0.9)) + 0.01 * 50.5 * math.log(2) / 0.1
    # value and gradient agree (t* is the exact minimiser, so its own dependence drops out):
    # compare the gradient with central differences of the value, in float64
    y = jnp.asarray(np.random.default_rng(3).lognormal(0, 1, 64))
    g = np.asarray(jax.grad(lambda v: cvar_smooth(v, 0.9, 0.1))(y))
    h = 1e-6
    fd = np.array([(float(cvar_smooth(y.at[i].add(h), 0.9, 0.1)) - float(cvar_smooth(y.at[i].add(-h), 0.9, 0.1)))
                   / (2 * h) for i in range(64)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)  # the quantile-held version is off by 0.1


# ------------------------------------------------------------------ shipped gains
def _tuned(which="tuned-nominal"):
    with open(SHIPPED_GAINS[which]) as f:
        d = json.load(f)
    return tw.Gains.from_dict(d), d["meta"]


@pytest.mark.parametrize("which", sorted(SHIPPED_GAINS))
def test_shipped_gains_record_their_command(which):
    _, meta = _tuned(which)
    assert meta["command"].startswith("twsbr tune ")
    assert meta["preset"] == "paper" and meta["objective"] in ("nominal", "mean", "cvar")
    # `tuned` is tuned for the realistic robot, over uncertain robots; `tuned-nominal` for the ideal nominal one
    robust = which == "tuned"
    assert (meta["objective"] == "cvar") == robust and ("--hardware realistic" in meta["command"]) == robust


@pytest.mark.parametrize("switching", ["sat", "tanh"])
def test_shipped_gains_meet_paper_claim(x64, switching):
    """Paper figure eight, nominal plant, ideal hardware, 1 ms: max position error after 5 s
    <= 2 mm (the paper's claim), with the switching function used for tuning (tanh) and the
    default (sat). Only `tuned-nominal` meets it: the robust `tuned` set, tuned for the
    realistic robot, does not (docs/tuning.md, "The shipped gains", gives its figure)."""
    gains, _ = _tuned("tuned-nominal")
    sc = scenario("figure8")
    res = tw.simulate(PAPER, sc.reference, gains=gains, switching=switching, duration=sc.duration,
                      dt=1e-3, save_every=0, dtype=jnp.float64)
    assert int(res.metrics["status"]) == tw.OK
    assert float(res.metrics["max_position_error_after_settle_m"]) <= 2e-3


def test_shipped_gains_cost_ten_times_below_default(x64):
    """The tuning loss (default weights, full 40 s horizon, 1 ms, float64) of the gains tuned
    for the nominal robot is at least 10x below that of the default gains."""
    gains, meta = _tuned()
    pr = Problem(ProblemSpec(objective="nominal", dtype="float64", switching=meta["switching_while_tuning"]))
    c_default = float(pr.validate(jnp.zeros(pr.gmap.size)))
    c_tuned = float(pr.validate(jnp.asarray(pr.gmap.encode(gains))))
    assert math.isfinite(c_tuned) and c_tuned > 0
    assert c_default / c_tuned >= 10.0, (c_default, c_tuned)


# ------------------------------------------------------------------ short-horizon problems
@pytest.fixture(scope="module")
def short_problem(x64_module):
    """Nominal paper figure eight, first 1.5 s, float64."""
    return Problem(ProblemSpec(objective="nominal", dtype="float64", duration=1.5))


@pytest.mark.slow
def test_gradient_matches_central_differences(short_problem):
    pr = short_problem
    rng = np.random.default_rng(1)
    z = jnp.asarray(rng.normal(0, 0.3, pr.gmap.size))
    val, grad = pr.loss_value_and_grad(z)  # d log(objective) / dz, reverse mode (per-step checkpointing)
    f = lambda zz: float(jnp.log(pr.loss_value(zz)))  # noqa: E731
    assert abs(float(val) - f(z)) < 1e-12
    h = 1e-5
    fd = np.array([(f(z.at[i].add(h)) - f(z.at[i].add(-h))) / (2 * h) for i in range(pr.gmap.size)])
    # central differences: truncation O(h^2 f''') ~ 1e-10 and round-off ~ 1e-16 / h ~ 1e-11 for
    # an O(1) log-loss; 1e-6 relative to the largest component leaves margin for both.
    np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)))
    # the LM residual Jacobian (materialised forward mode) agrees with the same gradient:
    # d sum(rho^2) = 2 J^T rho, and sum(rho^2) ~ the streaming loss (decimated), so compare
    # against central differences of sum(rho^2) itself.
    r = jax.jit(pr.residuals)
    jac = jax.jit(jax.jacfwd(pr.residuals))(z)
    g_ls = 2 * jac.T @ r(z)
    s = lambda zz: float(jnp.sum(r(zz) ** 2))  # noqa: E731
    fd_ls = np.array([(s(z.at[i].add(h)) - s(z.at[i].add(-h))) / (2 * h) for i in range(pr.gmap.size)])
    np.testing.assert_allclose(np.asarray(g_ls), fd_ls, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd_ls)))


def _falling_problem(objective="nominal", **kw):
    """Default gains (c = 4) on a paper robot whose wheels have a tenth of the nominal inertia
    (the plant's own bound 1/a drops to 3.06 < c, so the sigma surface is unstable for it),
    paper scenario 1 (0.1 rad start): the robot falls, with torques far from any limit."""
    plant = tw.Params.paper(wheel_inertia_axle=0.005)
    spec = ProblemSpec(scenario="setpoint", objective=objective, dtype="float64", duration=3.0, **kw)
    # Since the wheel-contact check this robot's wheels slip before it passes the fall angle (and
    # on a floor that holds them, mu = 1e6, a wheel lifts off): it fails with status slip, frozen
    # at its tilt then, which the fall barrier and the contact-failure term both see.
    return Problem(spec, plant=plant)


@pytest.fixture(scope="module")
def falling_problem(x64_module):
    return _falling_problem()


@pytest.mark.slow
def test_fall_gives_finite_loss_with_useful_gradient(falling_problem):
    pr = falling_problem
    z = jnp.zeros(pr.gmap.size)
    ev = pr.evaluate(z)
    assert int(ev.status[0]) == tw.SLIP  # was FELL before the wheel-contact check (see above)
    logv, g = pr.loss_value_and_grad(z)
    assert np.isfinite(float(logv)) and np.all(np.isfinite(np.asarray(g)))
    gn = float(jnp.linalg.norm(g))
    assert gn > 0
    # useful: a small step against the gradient lowers the loss
    lower = float(pr.loss_value(z - 0.05 * g / gn))
    assert lower < float(jnp.exp(logv))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["lm", "trf", "lbfgs", "adam"])
def test_tuning_from_falling_gains_lowers_loss(falling_problem, method):
    pr = falling_problem
    res = tune(pr, method, 6, progress=False, patience=100, method_kwargs={"lr": 0.1})
    h = res["history"]
    assert res["best_val"] < h[0]["val"]
    for rec in h:
        assert all(math.isfinite(v) for v in rec["gains"].values())
    g = pr.gmap.gains(res["best_z"])  # validated Gains: finite, positive, stable by construction
    assert 0 < float(g.c) < float(tw.critical_c(pr.nominal))


@pytest.mark.slow
def test_lm_runs_a_float32_problem_beside_float64(x64):
    """A float32 problem with float64 enabled (a float64 nominal tuning and a float32 robust one
    in one process, as in benchmarks/tuning_vs_cmaes.py): optimistix made LM's trust-region state
    float64, and LM then failed on mixed dtypes (the benchmark ran every method this way)."""
    assert jax.config.jax_enable_x64  # tests/conftest.py
    pr = Problem(ProblemSpec(objective="nominal", dtype="float32", duration=0.5, save_every=5))
    res = tune(pr, "lm", 2, progress=False, patience=100)
    assert res["iterations"] == 2 and np.all(np.isfinite(res["best_z"]))
    assert math.isfinite(res["best_val"]) and res["best_val"] <= res["history"][0]["val"]


def test_default_dtype_follows_the_objective(x64):
    """float64 for one robot (float32 rounding is as large as the last improvements), float32
    for the robust objectives; an explicit dtype wins; a bad one is named."""
    assert ProblemSpec(objective="nominal").dtype == "float64"
    assert ProblemSpec(objective="cvar").dtype == ProblemSpec(objective="mean").dtype == "float32"
    assert ProblemSpec(objective="nominal", dtype="float32").dtype == "float32"
    with pytest.raises(ValueError, match="float16"):
        ProblemSpec(dtype="float16")


@pytest.mark.slow
@pytest.mark.parametrize("method", ["lm", "lbfgs", "cmaes"])
def test_resume_continues_where_it_stopped(short_problem, tmp_path, method):
    pr = short_problem
    full = tune(pr, method, 4, out_dir=tmp_path / "a", checkpoint_every=2, progress=False, patience=100)
    part = tune(pr, method, 2, out_dir=tmp_path / "b", checkpoint_every=2, progress=False, patience=100)
    assert part["iterations"] == 2
    resumed = tune(pr, method, 4, out_dir=tmp_path / "b", checkpoint_every=2, progress=False, patience=100,
                   resume=True)
    assert resumed["iterations"] == 4 and len(resumed["history"]) == len(full["history"]) == 5
    for a, b in zip(full["history"], resumed["history"]):
        assert a["iteration"] == b["iteration"]
        np.testing.assert_allclose(a["loss"], b["loss"], rtol=1e-12)
        np.testing.assert_allclose(list(a["gains"].values()), list(b["gains"].values()), rtol=1e-12)
    np.testing.assert_allclose(full["best_z"], resumed["best_z"], rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="different run"):
        tune(pr, "adam", 4, out_dir=tmp_path / "b", progress=False, resume=True)


@pytest.mark.slow
def test_box_residuals_are_the_residuals_of_the_box_point(short_problem):
    """The bounded method's residuals (of u) are LM's (of z) at u = Z_MAX tanh(z / Z_MAX), and an
    edge of the box maps back to a finite z with the same gains."""
    pr = short_problem
    z = np.linspace(-4.0, 2.0, pr.gmap.size)
    u = pr.gmap.box_point(z)
    r_box, jac_box = pr.box_residuals_and_jacobian(jnp.asarray(u))
    np.testing.assert_allclose(r_box, pr.residuals(jnp.asarray(z)), rtol=1e-12, atol=1e-15)
    # chain rule: dr/dz = dr/du * du/dz, du/dz = sech^2(z / Z_MAX)
    jac_z = jax.jacfwd(pr.residuals)(jnp.asarray(z))
    np.testing.assert_allclose(jac_box * (1 - np.tanh(z / 3.0) ** 2), jac_z, rtol=1e-9, atol=1e-12 * float(jnp.max(jnp.abs(jac_z))))
    edge = np.where(np.arange(pr.gmap.size) % 2 == 0, 3.0, -3.0)
    ze = pr.gmap.from_box(edge)
    assert np.all(np.isfinite(ze))
    np.testing.assert_allclose(pr.gmap.box_point(ze), edge, rtol=1e-8)


def test_compressed_least_squares_is_the_same_problem(x64):
    """What scipy's TRF is given instead of (r, J): n + 1 residuals with the same sum of squares,
    the same gradient and the same Gauss-Newton model |K p + f|^2 = |J p + r|^2, also when J has
    a zero column and columns scaled over 10 decades (as the tuning Jacobians are). rtol 1e-10:
    float64, the model's value is carried by its large directions."""
    from twsbr_jax.tuning.methods.trf import compress_least_squares

    rng = np.random.default_rng(3)
    jac = rng.normal(size=(3000, 11)) * np.logspace(0, -10, 11)
    jac[:, 4] = 0.0
    r = rng.normal(size=3000) + jac @ rng.normal(size=11)
    f, k = compress_least_squares(r, jac)
    assert f.shape == (12,) and k.shape == (12, 11)
    np.testing.assert_allclose(f @ f, r @ r, rtol=1e-12)
    np.testing.assert_allclose(k.T @ f, jac.T @ r, rtol=1e-10, atol=1e-12 * np.abs(jac.T @ r).max())
    for p in rng.normal(size=(5, 11)) * np.logspace(0, 3, 11):
        np.testing.assert_allclose(np.sum((k @ p + f) ** 2), np.sum((jac @ p + r) ** 2), rtol=1e-10)


@pytest.mark.slow
def test_trf_reports_loss_and_gradient_as_lm_does(short_problem):
    """TRF's per-iteration loss is sum(rho^2) / scale^2 and its gradient norm |d sum(rho^2)/dz|
    / scale^2 at the point it reports, in the units of LM's, and a converged run ends without a
    repeated last record."""
    from twsbr_jax.tuning.methods.trf import TRF

    pr = short_problem
    m = TRF(pr)
    st = m.init(pr.z0())
    try:
        for _ in range(2):
            st, info = m.step(st)
    finally:
        m.close()
    z = jnp.asarray(info["z"])
    r = pr.residuals(z)
    s2 = pr.residual_scale**2
    np.testing.assert_allclose(info["loss"], float(jnp.sum(r**2)) / s2, rtol=1e-9)
    g = 2.0 * jax.jacfwd(pr.residuals)(z).T @ r
    np.testing.assert_allclose(info["grad_norm"], float(jnp.linalg.norm(g)) / s2, rtol=1e-6)
    assert info["evals"] >= 1 and not info["done"]

    res = tune(pr, "trf", 200, progress=False, patience=1000)
    assert res["stopped"] == "converged"
    h = res["history"]
    assert h[-1]["gains"] != h[-2]["gains"] and all(r["grad_norm"] is not None for r in h[1:])


@pytest.mark.slow
def test_trf_resume_restarts_from_the_checkpointed_point(short_problem, tmp_path):
    """TRF's trust radius lives inside scipy, so a resumed run restarts the solver at the saved
    point: the history up to the checkpoint is kept as it was and the loss never rises after it
    (TRF accepts only steps that lower the cost)."""
    pr = short_problem
    full = tune(pr, "trf", 2, out_dir=tmp_path / "a", checkpoint_every=2, progress=False, patience=100)
    resumed = tune(pr, "trf", 4, out_dir=tmp_path / "a", checkpoint_every=2, progress=False, patience=100,
                   resume=True)
    h = resumed["history"]
    assert [r["iteration"] for r in h] == list(range(len(h))) and 3 <= len(h) <= 5
    for a, b in zip(full["history"], h):
        np.testing.assert_allclose(a["loss"], b["loss"], rtol=1e-12)
    assert all(r["loss"] <= h[2]["loss"] * (1 + 1e-12) for r in h[3:])


def test_solver_thread_steps_stops_and_surfaces_errors():
    """The worker thread that lets scipy own its loop: one iteration per next(), close() ends a
    solve that is still running, and an exception in the solver reaches the caller."""
    from twsbr_jax.tuning.methods.trf import _SolverThread

    seen = []

    def solve(callback):
        for k in range(100):
            seen.append(k)
            callback(k)
        return "finished"

    th = _SolverThread(solve)
    assert th.next() == ("iteration", 0) and th.next() == ("iteration", 1)
    th.close()  # the solver raises StopIteration in its callback and the thread ends
    assert not th._thread.is_alive() and seen == [0, 1]

    short = _SolverThread(lambda cb: (cb(0), "finished")[1])
    assert short.next() == ("iteration", 0) and short.next() == ("done", "finished")
    assert short.next() == ("done", "finished")  # after the end, the end again (no hang)
    short.close()

    def broken(callback):
        raise FloatingPointError("bad residual")

    with pytest.raises(FloatingPointError, match="bad residual"):
        _SolverThread(broken).next()


@pytest.mark.slow
def test_cvar_objective_and_heldout_batch_are_disjoint(x64):
    pr = Problem(ProblemSpec(objective="cvar", samples=4, val_samples=3, dtype="float64", duration=0.5, save_every=5))
    tr, va = pr.train_robots.plant.body_mass, pr.val_robots.plant.body_mass
    assert tr.shape == (4,) and va.shape == (3,)
    assert not np.any(np.isin(np.asarray(va), np.asarray(tr)))
    assert np.all(np.abs(np.asarray(tr) / PAPER.body_mass - 1) <= 0.2 + 1e-12)
    z = jnp.zeros(pr.gmap.size)
    # LM residuals reproduce the smooth CVaR of the decimated per-robot losses
    r = pr.residuals(z) / pr.residual_scale
    assert np.isfinite(float(jnp.sum(r**2)))
    np.testing.assert_allclose(float(jnp.sum(r**2)), float(pr.loss_value(z)), rtol=0.05)


@pytest.mark.slow
def test_robots_split_over_devices_give_the_same_objective_gradient_and_residuals(x64):
    """The robot batch is split over the local devices (padded when uneven: 5 robots on 2
    devices): value, gradient, residuals and per-robot evaluation equal the one-device run up to
    float64 summation order."""
    if jax.local_device_count() < 2:
        pytest.skip("needs two host devices (twsbr_jax exposes one per core)")
    spec = ProblemSpec(objective="cvar", samples=5, val_samples=5, dtype="float64", duration=0.5, save_every=5)
    one, split = Problem(spec, devices=jax.local_devices()[:1]), Problem(spec, devices=jax.local_devices()[:2])
    assert (one.mesh.size, split.mesh.size) == (1, 2)
    z = 0.1 * jnp.arange(one.gmap.size, dtype=jnp.float64) / one.gmap.size
    (v1, g1), (v2, g2) = one.loss_value_and_grad(z), split.loss_value_and_grad(z)
    assert float(v1) == pytest.approx(float(v2), rel=1e-12)
    np.testing.assert_allclose(np.asarray(g2), np.asarray(g1), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(np.asarray(split.train_residuals(z)), np.asarray(one.train_residuals(z)),
                               rtol=1e-10, atol=1e-14)
    e1, e2 = one.evaluate(z), split.evaluate(z)
    assert e2.losses.shape == (5,)
    np.testing.assert_allclose(e2.losses, e1.losses, rtol=1e-12)
    np.testing.assert_array_equal(e2.status, e1.status)


@pytest.mark.slow
def test_first_order_steps_on_robots_split_over_devices_compile_once():
    """With the robots split over two devices, Adam's and L-BFGS's jitted steps return z and the
    optimiser state replicated over them; fed back, they must hit the step's compile cache
    (first_order._Optax._placed puts the start there). Negative control: the start as plain
    arrays, as before, makes the second step compile again."""
    if jax.local_device_count() < 2:
        pytest.skip("needs two host devices (twsbr_jax exposes one per core)")
    from tuning.methods import make_method

    pr = Problem(ProblemSpec(objective="cvar", samples=4, val_samples=2, duration=0.1))
    assert pr.robots_split and pr.mesh.size == 2
    z0 = np.zeros(pr.gmap.size)
    for name in ("adam", "lbfgs"):
        m = make_method(name, pr, 3)
        st = m.init(z0)
        for _ in range(3):
            st, _ = m.step(st)
        assert m._step._cache_size() == 1, (name, m._step._cache_size())
    m = make_method("adam", pr, 3, lr=0.2)  # another cache key: a step compiled afresh
    z = jnp.asarray(z0, pr.dtype)
    st = {"z": z, "state": m.opt.init(z)}  # not placed
    for _ in range(2):
        st, _ = m.step(st)
    assert m._step._cache_size() == 2


@pytest.mark.slow
def test_nominal_robot_splits_jacobian_tangents_and_population_over_devices(x64):
    """One robot cannot be split over the devices: TRF's Jacobian tangents and CMA-ES's
    population are, padded when uneven (11 tangents, 5 gain vectors on 2 devices). The same
    operations per tangent and per vector, so equal to the one-device run up to rounding."""
    if jax.local_device_count() < 2:
        pytest.skip("needs two host devices (twsbr_jax exposes one per core)")
    spec = ProblemSpec(objective="nominal", dtype="float64", duration=0.5, save_every=5)
    one, split = Problem(spec, devices=jax.local_devices()[:1]), Problem(spec, devices=jax.local_devices()[:2])
    assert not split.robots_split
    u = 0.1 * jnp.arange(one.gmap.size, dtype=jnp.float64) / one.gmap.size
    (r1, j1), (r2, j2) = one.box_residuals_and_jacobian(u), split.box_residuals_and_jacobian(u)
    assert j2.shape == j1.shape == (r1.shape[0], one.gmap.size)
    assert float(jnp.max(jnp.abs(j1))) > 0
    np.testing.assert_allclose(np.asarray(r2), np.asarray(r1), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.asarray(j2), np.asarray(j1), rtol=1e-10, atol=1e-14)
    zs = jnp.stack([u * k for k in range(5)])
    p1, p2 = one.loss_population(zs), split.loss_population(zs)
    assert p2.shape == (5,)
    np.testing.assert_allclose(np.asarray(p2), np.asarray(p1), rtol=1e-12)


@pytest.mark.slow
def test_corner_robots_in_the_training_batch(x64):
    from twsbr_jax.tuning.sampling import plackett_burman_12

    pb = plackett_burman_12()
    np.testing.assert_array_equal(pb.T @ pb, 12 * np.eye(11))  # balanced, orthogonal columns
    spec = ProblemSpec(objective="cvar", samples=14, corners=12, val_samples=3, dtype="float64", duration=0.5,
                       save_every=5)
    pr = Problem(spec)
    rel = np.asarray(pr.train_robots.plant.body_mass) / PAPER.body_mass - 1
    assert rel.shape == (14,)
    np.testing.assert_allclose(np.abs(rel[:12]), 0.2, rtol=1e-12)  # the corners
    assert np.all(np.abs(rel[12:]) < 0.2)  # then random robots 0, 1
    plain = Problem(ProblemSpec(objective="cvar", samples=2, val_samples=3, dtype="float64", duration=0.5,
                                save_every=5))
    np.testing.assert_array_equal(np.asarray(pr.train_robots.plant.body_mass)[12:], np.asarray(plain.train_robots.plant.body_mass))
    np.testing.assert_array_equal(np.asarray(pr.val_robots.plant.body_mass), np.asarray(plain.val_robots.plant.body_mass))
    assert "corners" not in plain.spec.to_dict() and spec.to_dict()["corners"] == 12
    assert np.isfinite(float(pr.loss_value(jnp.zeros(pr.gmap.size))))
    with pytest.raises(ValueError):
        ProblemSpec(objective="cvar", samples=8, corners=9)


@pytest.mark.slow
def test_cli_tune_writes_outputs(x64, tmp_path):
    from twsbr_jax.cli.main import main

    out = tmp_path / "t"
    rc = main(["tune", "--scenario", "figure8", "--duration", "6", "--iterations", "2", "--out", str(out),
               "--no-progress", "--dtype", "float64"])
    assert rc == 0
    for f in ("gains.json", "history.json", "loss.png", "gains.png", "before_after.png", "checkpoint.npz"):
        assert (out / f).exists(), f
    g = tw.load_gains(out / "gains.json", PAPER)
    assert g.c > 0
    hist = json.loads((out / "history.json").read_text())
    assert len(hist["history"]) == 3
    assert {"loss", "val", "grad_norm", "gains", "wall_s"} <= set(hist["history"][1])
    assert main(["tune", "--out", str(tmp_path / "none"), "--resume", "--duration", "2"]) == 2


@pytest.mark.slow
def test_a_resumed_run_counts_one_compilation_in_its_optimiser_clock(short_problem, tmp_path, monkeypatch):
    """A method whose first step in a process compiles for 1 s (what jit does) and is instant
    otherwise: the resumed run's optimiser wall time holds one compilation, like the
    uninterrupted run's, not one per resume (the recompile runs as a warm-up, timed apart)."""
    import time

    import twsbr_jax.tuning.optimize as opt

    compile_s = 1.0

    class Compiling:
        def __init__(self):
            self.compiled = False

        def warmup(self, st):
            time.sleep(compile_s)
            self.compiled = True

        def init(self, z0):
            return {"z": np.asarray(z0, float)}

        def step(self, st):
            if not self.compiled:
                self.warmup(st)
            z = st["z"] + 0.01
            return {"z": z}, dict(z=z, loss=1.0, grad_norm=None, done=False, evals=1)

        def dump(self, st):
            return {"z": st["z"]}

        def load(self, d, z0):
            return {"z": np.asarray(d["z"], float)}

    monkeypatch.setattr(opt, "make_method", lambda *a, **k: Compiling())
    kw = dict(checkpoint_every=1, progress=False, patience=100)
    full = opt.tune(short_problem, "adam", 4, out_dir=tmp_path / "a", **kw)
    opt.tune(short_problem, "adam", 2, out_dir=tmp_path / "b", **kw)
    resumed = opt.tune(short_problem, "adam", 4, out_dir=tmp_path / "b", resume=True, **kw)
    assert full["wall_s"] >= compile_s and resumed["compile_s"] >= compile_s
    # the negative case, a second compilation in the clock, would add compile_s (1 s)
    assert resumed["wall_s"] < full["wall_s"] + 0.5 * compile_s
    assert [h["iteration"] for h in resumed["history"]] == [0, 1, 2, 3, 4]


@pytest.mark.slow
def test_measurement_noise_is_a_common_random_number_of_each_robot():
    """With measurement noise, each training robot keeps its own noise stream (the seed its
    Monte Carlo sample id draws) at every evaluation; the corners and the held-out robots have
    streams of their own; without noise nothing per robot is added."""
    from twsbr_jax.montecarlo import uncertainty as unc
    from twsbr_jax.scenarios.disturbances import named

    spec = ProblemSpec(objective="cvar", samples=4, corners=2, val_samples=3, duration=0.5, save_every=5)
    pr = Problem(spec, disturbance=named("noise"))
    train, val = np.asarray(pr.train_robots.noise_seed), np.asarray(pr.val_robots.noise_seed)
    assert train.shape == (4,) and val.shape == (3,)
    assert len(set(train.tolist()) | set(val.tolist())) == 7  # seven streams
    # the random training robots 0 and 1 (after the two corners) are Monte Carlo samples 0 and 1
    x0 = tw.State(*([jnp.zeros((), jnp.float32)] * 8))
    mc = [int(unc.sample_one(unc.UncertaintySpec.default(0.2), unc.sample_key(0, i), PAPER, tw.Disturbance(),
                             x0).disturbance.noise_seed) for i in (0, 1)]
    assert train[2:].tolist() == mc
    z = jnp.full(pr.gmap.size, 0.05, jnp.float32)
    e1, e2 = pr.evaluate(z, pr.train_robots), pr.evaluate(z, pr.train_robots)
    np.testing.assert_array_equal(e1.losses, e2.losses)  # the same noise every time
    # negative control: the streams matter (one shared seed gives other losses)
    shared = pr.evaluate(z, pr.train_robots._replace(noise_seed=jnp.zeros(4, jnp.uint32)))
    assert np.all(shared.losses != e1.losses)
    quiet = Problem(ProblemSpec(objective="cvar", samples=2, val_samples=2, duration=0.5, save_every=5))
    assert quiet.train_robots.noise_seed is None and quiet.val_robots.noise_seed is None


def test_the_loss_charges_torque_the_motors_could_not_give():
    import jax.numpy as jnp

    from tuning.loss import LossWeights, robot_loss
    from twsbr_jax.sim.scan import Metrics

    w = LossWeights()
    zero = Metrics.zeros(jnp.zeros(()))
    assert float(robot_loss(zero, 100, 1.0, w)) == 0.0  # negative control: nothing asked, nothing charged
    m = zero._replace(sum_sq_undelivered_torque=jnp.asarray(2.0))
    # Like torque beyond a torque limit: the same weight, per control step.
    assert float(robot_loss(m, 100, 1.0, w)) == pytest.approx(w.torque_excess * 2.0 / 100)
    assert float(robot_loss(m, 100, 1.0, w)) == float(robot_loss(zero._replace(sum_sq_torque_excess=jnp.asarray(2.0)),
                                                                 100, 1.0, w))


def test_no_progress_hint_only_when_the_start_stays_best():
    from twsbr_jax.tuning.command import no_progress_hint

    stuck = {"best_iteration": 0, "start_val": 3.96e-4}
    hint = no_progress_hint(stuck, "adam")
    assert hint.startswith("twsbr tune: warning:") and "lbfgs" in hint and "--lr" in hint and "\n" not in hint
    assert "adam" not in hint.split("--method")[1]  # it suggests the other methods
    assert "--lr" not in no_progress_hint(stuck, "lbfgs")  # a learning rate only where there is one
    # negative control: a run whose best point is not its start gets no warning
    assert no_progress_hint({"best_iteration": 3, "start_val": 3.96e-4}, "adam") is None


@pytest.mark.slow
def test_cli_tune_warns_when_no_point_beats_the_start(tmp_path, capsys):
    """Adam at a learning rate of 30 (every gain scaled by e^30 in its first step) finds nothing
    better than the start on the set-point problem: the run ends normally, writes the start
    gains, and says so on stderr. Negative control: the default learning rate improves on the
    same problem in 3 iterations (best at 3, validation cost 4.27e-4 -> 2.23e-4 when written) and
    prints no warning."""
    from twsbr_jax.cli.main import main

    base = ["tune", "--scenario", "setpoint", "--duration", "2", "--method", "adam", "--iterations", "3",
            "--patience", "2", "--no-plots", "--no-progress"]
    assert main(base + ["--lr", "30", "--out", str(tmp_path / "stuck")]) == 0
    err = capsys.readouterr().err
    assert "twsbr tune: warning: no point better than the start" in err, err
    hist = json.loads((tmp_path / "stuck" / "history.json").read_text())
    assert hist["summary"]["best_iteration"] == 0
    assert main(base + ["--lr", "0.3", "--out", str(tmp_path / "ok")]) == 0
    err = capsys.readouterr().err
    assert "no point better than the start" not in err, err
    assert json.loads((tmp_path / "ok" / "history.json").read_text())["summary"]["best_iteration"] > 0
