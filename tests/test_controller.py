"""The paper's controller in both modes, its stability conditions, references and the CLI."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twsbr_jax as tw
from twsbr_jax.scenarios.references import min_jerk


def _lyapunov(p_nominal, traj, gains, dt):
    """V_k = 1/2 r^T M1 r + 1/2 I^T Ki I at each control step, rebuilt from the records.

    With save_every = 1, sliding[k + 1] holds r_k (computed at t_k from state[k]) and the
    controller's integral before step k is dt * sum_{i<k} r_i.
    """
    r = traj["sliding"][1:, :3]
    st = traj["state"][:-1]
    integ = np.concatenate([np.zeros((1, 3)), np.cumsum(r, 0)[:-1]]) * dt
    m1 = np.asarray(jax.vmap(tw.mass_matrix, (None, 0))(p_nominal, jnp.asarray(st[:, 2:5])))
    return 0.5 * np.einsum("ki,kij,kj->k", r, m1, r) + 0.5 * np.sum(np.asarray(gains.ki) * integ**2, 1)


def _max_rise(v):
    """Largest increase of V above its running minimum."""
    return float(np.max(v - np.minimum.accumulate(v)))


def _fa_run(plant, nominal, switching, dt):
    # The Lyapunov function is a property of the control law in the fully-actuated idealization,
    # checked on a floor that holds the wheels (mu = 1e6): on the default mu = 0.8 the law's first
    # pitch torque against the 0.1 rad start needs friction 1.66, and the run stops at once with
    # status slip (the wheel-contact check; no wheel lifts off here).
    res = tw.simulate(
        plant, tw.SetPoint(heading=1.0, distance=0.5), nominal=nominal, mode="fully-actuated",
        switching=switching, alpha0=0.1, duration=5.0, dt=dt, save_every=1, dtype=jnp.float64,
        friction_coefficient=1e6,
    )
    assert int(res.metrics["status"]) == tw.OK
    return _lyapunov(nominal, res.trajectory, tw.Gains.default(nominal), dt)


@pytest.mark.slow
def test_lyapunov_function_never_increases_in_fully_actuated_mode(x64):
    p = tw.Params.paper()
    # Boundary-layer switching: V_dot = -r^T Kp r - sum Kr r sat(r/phi) <= 0 holds exactly,
    # so the sampled loop may only add rounding.
    v = _fa_run(p, p, "sat", 1e-3)
    assert _max_rise(v) <= 1e-12 * v[0]
    assert v[-1] < 1e-2 * v[0]  # and it does converge (to 0.16 % of V0 in 5 s here)
    # The paper's sgn: the zero-order hold makes it chatter; the rise is O(dt) and shrinks.
    rises = [_max_rise(_fa_run(p, p, "sign", dt)) for dt in (2e-3, 1e-3, 5e-4)]
    print("sign switching: max rise of V", rises, "V0", v[0])
    assert rises[0] < 1e-4 * v[0]
    assert rises[0] > 1.5 * rises[1] > 2.25 * rises[2]


@pytest.mark.slow
def test_lyapunov_check_detects_model_error(x64):
    # Negative control: a plant 30 % off the nominal model breaks V_dot <= 0 visibly, so the
    # check above is able to fail.
    nominal = tw.Params.paper()
    plant = nominal.replace(body_mass=1.3 * nominal.body_mass, com_height=1.3 * nominal.com_height)
    v = _fa_run(plant, nominal, "sat", 1e-3)
    assert _max_rise(v) > 1e-6 * v[0]


PRESETS = ["paper", "twipr", "nxtway"]


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("ref", [tw.SetPoint(), tw.SetPoint(heading=3.14, distance=1.0)], ids=["sc1", "sc2"])
def test_underactuated_balances_and_settles(preset, ref):
    p = tw.Params.preset(preset)
    m = tw.simulate(p, ref, alpha0=0.1, duration=15.0, save_every=0).metrics
    if preset == "paper" and ref.heading:
        # The wheel-contact check: the paper robot's fast half turn (its Iw = 0.051 kg m^2 makes
        # a large gyroscopic roll moment) needs the inner wheel nearly unloaded (0.5 N of 15 N)
        # and friction 0.81 > mu = 0.8 at t = 1.7 s: the run stops there with status slip (on a
        # floor with mu = 100 the same wheel lifts off). It balanced before the check existed.
        assert int(m["status"]) == tw.SLIP and float(m["min_normal_force_N"]) < 1.0
        return
    assert int(m["status"]) == tw.OK
    assert abs(float(m["final_distance_error_m"])) < 0.01
    assert abs(float(m["final_heading_error_rad"])) < 0.01
    assert abs(float(m["final_tilt_rad"])) < 0.01


def test_stability_condition_on_c_is_real():
    p = tw.Params.paper()
    cc = float(tw.critical_c(p))
    ref = tw.SetPoint(heading=3.14, distance=1.0)
    good = tw.Gains.default(p)
    assert good.c < cc
    bad = good.replace(c=1.05 * cc)
    with pytest.raises(ValueError, match="Gains.c"):
        tw.simulate(p, ref, gains=bad, duration=1.0)
    m = tw.simulate(p, ref, gains=bad, alpha0=0.1, duration=15.0, save_every=0, validate_gains=False).metrics
    assert int(m["status"]) != tw.OK or abs(float(m["final_tilt_rad"])) > 0.5


def test_critical_c_matches_design_values():
    # docs/control.md: 1/a ~ 7.8 with the body reaction, ~ 2.4 without, for the paper preset.
    assert float(tw.critical_c(tw.Params.paper())) == pytest.approx(7.8, abs=0.05)
    assert float(tw.critical_c(tw.Params.paper(body_reaction=False))) == pytest.approx(2.4, abs=0.05)
    assert float(tw.sigma_gain(tw.Params.paper(), 4.0)) < 0


@pytest.mark.slow
def test_figure_eight_with_and_without_lean_feedforward():
    p = tw.Params.paper()
    with_ff = tw.simulate(p, tw.Figure8(), duration=40.0, save_every=0).metrics
    without = tw.simulate(p, tw.Figure8(), duration=40.0, save_every=0, lean_feedforward=False).metrics
    e_ff = float(with_ff["max_position_error_after_settle_m"])
    e_no = float(without["max_position_error_after_settle_m"])
    print(f"figure eight: {e_ff * 1e3:.2f} mm with lean feed-forward, {e_no * 1e3:.2f} mm without")
    assert e_ff <= 0.01
    assert e_no > 5 * e_ff


@pytest.mark.slow
def test_lqr_baseline_balances():
    p = tw.Params.paper()
    m = tw.simulate(p, tw.SetPoint(heading=1.0, distance=0.5), controller="lqr", alpha0=0.1, duration=15.0, save_every=0).metrics
    assert int(m["status"]) == tw.OK
    assert abs(float(m["final_distance_error_m"])) < 0.01
    assert abs(float(m["final_tilt_rad"])) < 0.01


def test_switching_functions(x64):
    from twsbr_jax.control.paper import switch

    r = jnp.array([-1.0, -0.01, 0.0, 0.02, 1.0])
    np.testing.assert_allclose(switch("sign", r, 0.05), [-1, -1, 0, 1, 1])
    np.testing.assert_allclose(switch("sat", r, 0.05), [-1, -0.2, 0, 0.4, 1])
    np.testing.assert_allclose(switch("tanh", r, 0.05), np.tanh(np.asarray(r) / 0.05))


@pytest.mark.slow  # moved out of the fast tier (3-minute budget): compiles its own runs
def test_references(x64):
    assert float(min_jerk(0.0)) == 0.0 and float(min_jerk(1.0)) == 1.0 and float(min_jerk(2.0)) == 1.0
    f8 = tw.Figure8(amplitude=1.0, period=20.0)
    th0, v0 = f8.flat(0.0)
    assert float(th0) == pytest.approx(np.pi / 4)
    assert float(v0) == pytest.approx(np.hypot(1, 1) * 2 * np.pi / 20)
    # The heading branch never jumps over two laps.
    ts = np.linspace(0, 40, 4001)
    th = np.array([float(f8.flat(t)[0]) for t in ts[::10]])
    assert np.max(np.abs(np.diff(th))) < 0.2
    # Figure-eight position integrated in the rollout follows the closed-form lemniscate.
    res = tw.simulate(tw.Params.paper(), f8, duration=10.0, dtype=jnp.float64)
    t, ref = res.trajectory["t"], res.trajectory["reference"]
    w = 2 * np.pi / 20
    np.testing.assert_allclose(ref[:, 0], np.sin(w * t), atol=1e-9)
    np.testing.assert_allclose(ref[:, 1], 0.5 * np.sin(2 * w * t), atol=1e-9)


def test_lean_angle_balances_the_unactuated_combination():
    p = tw.Params.paper()
    a, w = 0.4, 0.3
    alpha = float(tw.lean_angle(p, a, w))
    # Residual of (r m22 + M l cos alpha) a + r h2 + h3 = 0 at alpha_dot = 0.
    h = tw.bias_forces(p, [0, 0, alpha], [w, 0.0, 0.0])
    m = tw.mass_matrix(p, [0, 0, alpha])
    r = p.wheel_radius
    resid = (r * m[1, 1] + m[1, 2]) * a + r * h[1] + h[2]
    assert abs(float(resid)) < 1e-10
    assert alpha > 0  # accelerating forward means leaning forward


@pytest.mark.slow
def test_lean_angle_derivatives_match_finite_differences(x64):
    """lean_angle differentiates by the implicit function theorem (custom_jvp): its first and
    second derivatives in accel and omega, and its derivative in a model parameter, against
    central differences of the Newton solution itself (float64, conftest)."""
    p = tw.Params.paper()

    def of(acc, om, mass):
        return tw.lean_angle(p.replace(body_mass=mass), acc, om)

    x = (jnp.float64(0.4), jnp.float64(0.3), jnp.float64(p.body_mass))
    h = 1e-5
    for i in range(3):
        up, dn = list(x), list(x)
        up[i], dn[i] = x[i] + h, x[i] - h
        fd = (of(*up) - of(*dn)) / (2 * h)
        # central differences: truncation ~ h^2 |f'''| ~ 1e-10, rounding ~ 1e-16 / h = 1e-11
        np.testing.assert_allclose(float(jax.grad(of, i)(*x)), float(fd), rtol=1e-7, atol=1e-10)
    h = 1e-4
    fd2 = (of(x[0] + h, x[1], x[2]) - 2 * of(*x) + of(x[0] - h, x[1], x[2])) / h**2
    # second differences: truncation ~ h^2, rounding ~ 1e-16 / h^2 = 1e-8
    np.testing.assert_allclose(float(jax.grad(jax.grad(of, 0), 0)(*x)), float(fd2), rtol=1e-5, atol=1e-7)


def test_infeasible_tilt_reference_is_rejected_in_underactuated_mode():
    p = tw.Params.paper()
    ref = tw.SetPoint(heading=3.14, distance=1.0, tilt=1.57)
    with pytest.raises(ValueError, match="infeasible"):
        tw.simulate(p, ref, duration=1.0)
    m = tw.simulate(p, ref, mode="fully-actuated", duration=10.0, fall_angle=2.0, save_every=0).metrics
    # The fully-actuated idealization leans the body to 1.57 rad with its pitch torque, which
    # needs the floor to push the robot harder than mu = 0.8 allows: it stops with status slip
    # at 0.26 rad (before the wheel-contact check it reached 1.57 rad within 0.01).
    assert int(m["status"]) == tw.SLIP and 0.1 < float(m["final_tilt_rad"]) < 1.0


@pytest.mark.slow
def test_disturbances_are_applied_and_noise_is_seeded():
    p = tw.Params.paper()
    from twsbr_jax.scenarios.disturbances import named

    clean = tw.simulate(p, tw.SetPoint(), duration=4.0, save_every=0).metrics
    push = tw.simulate(p, tw.SetPoint(), duration=4.0, save_every=0, disturbance=named("push")).metrics
    assert float(push["max_abs_tilt_rad"]) > 10 * float(clean["max_abs_tilt_rad"]) + 1e-3
    n1 = tw.simulate(p, tw.SetPoint(), duration=2.0, save_every=0, disturbance=named("noise")).metrics
    n2 = tw.simulate(p, tw.SetPoint(), duration=2.0, save_every=0, disturbance=named("noise")).metrics
    n3 = tw.simulate(p, tw.SetPoint(), duration=2.0, save_every=0,
                     disturbance=named("noise")._replace(noise_seed=1)).metrics
    assert float(n1["max_abs_torque_Nm"]) == float(n2["max_abs_torque_Nm"])
    assert float(n1["max_abs_torque_Nm"]) != float(n3["max_abs_torque_Nm"])


# ----------------------------------------------------------------- gains
def test_gains_validation_names_the_field():
    g = tw.Gains.default()
    for field, value in [("kp", (1.0, -1.0, 1.0)), ("ki", (1.0, float("nan"), 1.0)), ("kr", (0.0, 1.0, 1.0)),
                         ("c", 0.0), ("phi", float("inf")), ("lam", (1.0, 2.0))]:
        with pytest.raises(ValueError, match=f"Gains.{field}"):
            g.replace(**{field: value})
    with pytest.raises(ValueError, match="lambda_alpha"):
        g.replace(lam=(5.0, 3.0, 2.0))


def test_gains_json_round_trip_and_validation(tmp_path):
    p = tw.Params.paper()
    g = tw.Gains.default(p)
    path = tmp_path / "g.json"
    tw.save_gains(path, g, note="test")
    assert tw.load_gains(path, p) == g
    d = json.loads(path.read_text())
    d["c"] = 10.0
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="Gains.c"):
        tw.load_gains(path, p)
    d["c"] = 1.0
    d["kp"] = [1.0, "x", 2.0]
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="Gains.kp"):
        tw.load_gains(path, p)


def test_default_gains_are_valid_for_every_preset():
    for name in PRESETS:
        p = tw.Params.preset(name)
        g = tw.Gains.default(p)
        assert 0 < g.c < float(tw.critical_c(p))


# ----------------------------------------------------------------- command line
def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "twsbr_jax.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--scenario", "figure9"], "figure9"),
        (["--scenario", "figure8", "--preset", "segway"], "segway"),
        (["--scenario", "figure8", "--param", "body_mass=-1"], "body_mass"),
        (["--scenario", "figure8", "--param", "wheel_size=1"], "wheel_size"),
        (["--scenario", "figure8", "--param", "body_mass"], "body_mass"),
        (["--scenario", "figure8", "--ref-param", "period=0"], "period"),
        (["--scenario", "figure8", "--ref-param", "speed=1"], "speed"),
        (["--scenario", "setpoint-nonzero", "--ref-param", "tilt=1.57"], "infeasible"),
        (["--scenario", "figure8", "--gains", "/nonexistent.json"], "nonexistent"),
        (["--scenario", "figure8", "--dt", "-1"], "-1"),
        (["--scenario", "figure8", "--duration", "nan"], "nan"),
        (["--scenario", "figure8", "--disturbance", "earthquake"], "earthquake"),
        (["--scenario", "figure8", "--mode", "magic"], "magic"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(args, needle, tmp_path, capsys):
    # In this process (a fresh one per case cost 3-5 s of jax import each); the exit status of a
    # real process is checked by test_cli_bad_gains_file.
    from twsbr_jax.cli.main import main

    try:
        status = main(["simulate", *args, "--out", str(tmp_path / "o"), "--no-plots"])
    except SystemExit as e:  # argparse's own errors
        status = e.code
    err = capsys.readouterr().err
    assert status == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1, err
    assert needle in lines[0]
    assert not (tmp_path / "o" / "metrics.json").exists()


@pytest.mark.slow  # moved out of the fast tier (3-minute budget): compiles its own runs
def test_cli_bad_gains_file(tmp_path):
    g = tw.Gains.default().to_dict()
    g["c"] = 100.0
    f = tmp_path / "g.json"
    f.write_text(json.dumps(g))
    r = _cli("simulate", "--scenario", "setpoint", "--gains", str(f), "--out", str(tmp_path / "o"), "--no-plots")
    assert r.returncode == 2 and "Gains.c" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_cli_simulate_writes_results(tmp_path):
    out = tmp_path / "run"
    r = _cli("simulate", "--scenario", "turn", "--duration", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    for key in ["max_position_error_m", "max_position_error_after_settle_m", "rms_position_error_m",
                "max_abs_tilt_rad", "final_heading_error_rad", "final_distance_error_m", "max_abs_torque_Nm",
                "fell", "status"]:
        assert key in m
    assert m["status"] == "ok" and m["fell"] is False
    traj = np.load(out / "trajectory.npz")
    assert traj["state"].shape[1] == 8 and np.all(np.isfinite(traj["state"]))
    for png in ["path_xy.png", "states.png", "control.png"]:
        assert (out / png).stat().st_size > 10_000


@pytest.mark.slow
def test_gradient_is_finite_when_the_robot_starts_on_its_reference():
    # Zero position error used to give sqrt'(0) = inf -> NaN gradients (float32 Monte Carlo
    # sensitivities). At rest on a set-point the error stays exactly 0 at every step.
    from twsbr_jax.sim.scan import rollout, summarize

    p = tw.Params.paper()

    def grad_of_error(ref):
        setup = tw.make_setup(p, ref, duration=0.3, dtype=jnp.float32)
        cfg, data = setup.config, setup.data
        p32 = data.plant

        def metric(mass):
            fields = {n: getattr(p32, n) for n in tw.field_names()}
            plant = tw.unchecked(**{**fields, "body_mass": mass}, body_reaction=p.body_reaction)
            final, _ = rollout(cfg, data._replace(plant=plant))
            m = summarize(cfg, data.reference, final)
            return m["rms_position_error_m"] + m["max_position_error_m"]

        return float(jax.jit(jax.grad(metric))(jnp.float32(2.6)))

    assert grad_of_error(tw.SetPoint()) == 0.0  # nothing moves: finite and exactly zero
    g = grad_of_error(tw.Figure8())
    assert np.isfinite(g) and g != 0.0


@pytest.mark.slow
def test_vmap_of_grad_equals_a_loop_of_grads(x64):
    # The rollout copies the gains per robot so that reverse mode accumulates their cotangents
    # inside the loop (sim/scan.py); batching must not change any robot's gradient. Four robots
    # (two of them saturating their torque), gradients w.r.t. the gains and the body mass.
    from twsbr_jax.scenarios.disturbances import NAMED
    from twsbr_jax.sim.scan import rollout
    from twsbr_jax.sim.setup import cast_floats

    p = tw.Params.paper(motor_friction=1e-3, torque_limit=20.0)
    setup = tw.make_setup(p, tw.Figure8(amplitude=1.0, period=20.0), disturbance=NAMED["sine"], duration=0.3,
                          dtype=jnp.float64)
    cfg, data = setup.config, setup.data
    cp64 = data.controller
    rng = np.random.default_rng(3)
    fields = {n: float(getattr(p, n)) * (1 + 0.2 * rng.uniform(-1, 1, 4)) for n in tw.field_names()}
    fields["torque_limit"] = np.array([20.0, 0.8, 20.0, 1.5])
    plants = cast_floats(tw.unchecked(**fields, body_reaction=True), jnp.float64)

    def loss(gains, mass, plant):
        final, _ = rollout(cfg, data._replace(plant=plant.replace(body_mass=mass), controller=cp64._replace(gains=gains)))
        m = final.metrics
        return (m.sum_sq_position_error + 1e-3 * m.sum_sq_effort + m.torque_variation) / cfg.steps

    grad = jax.grad(loss, argnums=(0, 1))
    batched = jax.jit(jax.vmap(grad, in_axes=(None, 0, 0)))(cp64.gains, plants.body_mass, plants)
    one = jax.jit(grad)
    for i in range(4):
        plant_i = jax.tree.map(lambda a: a[i], plants)
        g_i = one(cp64.gains, plant_i.body_mass, plant_i)
        leaves_i = [np.asarray(a) for a in jax.tree.leaves(g_i)]
        assert g_i[1] != 0 and sum(np.count_nonzero(a) for a in leaves_i) > 10  # gradients that act
        for a, b in zip(leaves_i, jax.tree.leaves(batched)):
            b = np.asarray(b)[i]
            assert np.all(np.isfinite(b))
            # Same operations in both programs; only XLA's fusion (and so the order of a few
            # float64 additions) differs: measured up to 6e-14 relative after 300 steps, where a
            # mix-up between robots (plants 20 % apart) would show as 1e-2 or more.
            np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12 * np.max(np.abs(a)))


def test_excite_reference_is_the_documented_motion():
    from twsbr_jax.scenarios.named import scenario
    from twsbr_jax.scenarios.references import flat_derivatives

    ref = scenario("excite").reference
    (th, om, _), (v, _, _) = flat_derivatives(ref, jnp.asarray(0.0), 2)
    # At rest in speed with heading 0, turning at the peak yaw rate (0.7 + 0.3 of turn_rate).
    assert float(th) == 0.0 and float(v) == 0.0 and float(om) == pytest.approx(ref.turn_rate, rel=1e-6)
    t = jnp.linspace(0.0, 20.0, 4001)
    speeds = jax.vmap(lambda s: ref.flat(s)[1])(t)
    rates = jax.vmap(lambda s: flat_derivatives(ref, s, 1)[0][1])(t)
    # Both directions of driving and of turning, within the stated peaks.
    assert float(jnp.max(jnp.abs(speeds))) <= ref.speed and float(jnp.min(speeds)) < -0.5 * ref.speed
    assert float(jnp.max(jnp.abs(rates))) <= ref.turn_rate * (1 + 1e-6) and float(jnp.min(rates)) < -0.5 * ref.turn_rate
    # Negative control: --ref-param changes it.
    assert scenario("excite", {"speed": 0.1}).reference.speed == 0.1


@pytest.mark.slow  # 9 s: twelve starts compiled and twelve run op by op, per dtype
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_compiled_start_is_the_op_by_op_start(dtype, x64):
    """`initial_state` is one compiled program (it was sixty single operations): every named
    scenario's start, in both modes, equals the op-by-op start bit for bit, but one, documented:
    the excite scenario's float32 lean at t = 0, where fused multiply-adds move it by one ulp."""
    from twsbr_jax.scenarios.named import SCENARIOS, scenario
    from twsbr_jax.sim.setup import initial_state

    p = tw.Params.paper()
    moved = []
    for name in SCENARIOS:
        for mode in ("underactuated", "fully-actuated"):
            st = tw.make_setup(p, scenario(name).reference, mode=mode, duration=0.1, dtype=dtype)
            args = (st.config, st.data.nominal, st.data.reference, 0.02, jnp.dtype(dtype))
            compiled = np.array(initial_state(*args))
            with jax.disable_jit():
                eager = np.array(initial_state(*args))
            assert compiled.dtype == eager.dtype == np.dtype(dtype)
            if not np.array_equal(compiled, eager):
                np.testing.assert_array_max_ulp(compiled, eager, maxulp=1)
                moved.append((name, mode))
            # non-vacuous: the start depends on the requested tilt
            assert np.array(initial_state(*args[:3], 0.03, jnp.dtype(dtype)))[4] != compiled[4]
    assert moved == ([("excite", "underactuated")] if dtype == "float32" else []), moved
