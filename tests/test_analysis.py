"""Margins of the linearized loop: against loops whose margins are known in closed form, against
python-control on textbook loops, and the linearization against finite differences."""

import math

import numpy as np
import pytest

control = pytest.importorskip("control")

from twsbr_jax.analysis import margins as mg  # noqa: E402
from twsbr_jax.analysis.linearize import Linearization  # noqa: E402

T = 1e-3


def test_pure_gain_with_a_delay_has_the_analytic_gain_margin():
    """L(z) = k z^-N: |L| = k everywhere, phase -w N T: the first phase crossover at pi / (N T),
    gain margin exactly 1 / k there."""
    k, n = 0.5, 10
    L = control.tf([k], [1] + [0] * n, T)
    m = mg.siso_margins(L, mg.frequency_grid(T, 20000))
    # the crossing is interpolated linearly between grid points on the circle |L| = k: the chord
    # lies inside it by a relative (d phase)^2 / 8, about 1e-7 on this grid (3e-7 dB seen)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(1 / k), abs=1e-6)
    assert m.phase_crossover_rad_s == pytest.approx(math.pi / (n * T), rel=1e-3)  # grid interpolation
    assert m.phase_margin_deg is None  # |L| < 1: no gain crossover
    # negative control: another gain moves the margin by exactly its ratio
    assert mg.siso_margins(control.tf([1.6 * k], [1] + [0] * n, T), mg.frequency_grid(T, 20000)).gain_margin_db == \
        pytest.approx(20 * math.log10(1 / (1.6 * k)), abs=1e-6)


@pytest.mark.parametrize("K, tau, delay", [(4.0, 0.05, 0.0), (4.0, 0.05, 0.01), (10.0, 0.2, 0.02)])
def test_first_order_lag_with_delay_matches_python_control_and_the_formula(K, tau, delay):
    """L = K / (tau s + 1) e^{-s d}, discretized with a zero-order hold (1 ms), delay as z^-N.
    Continuous formula: w_c = sqrt(K^2 - 1) / tau, phase margin 180 - atan(w_c tau) - w_c d
    (deg); the hold adds a phase lag of w_c T / 2 (rad), so the discrete margin is that much
    lower, to O((w_c T)^2)."""
    n = round(delay / T)
    G = control.c2d(control.tf([K], [tau, 1]), T, "zoh")
    L = G * control.tf([1], [1] + [0] * n, T)
    m = mg.siso_margins(L, mg.frequency_grid(T, 20000))
    gm, pm, _, wpc, wgc, _ = control.stability_margins(L)
    assert m.phase_margin_deg == pytest.approx(pm, abs=1e-3) and m.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-4)
    if math.isfinite(gm):
        assert m.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=1e-3)
    wc = math.sqrt(K * K - 1) / tau
    analytic = 180 - math.degrees(math.atan(wc * tau)) - math.degrees(wc * (delay + T / 2))
    assert m.phase_margin_deg == pytest.approx(analytic, abs=0.05)
    assert m.delay_margin_s == pytest.approx(math.radians(m.phase_margin_deg) / m.gain_crossover_rad_s, rel=1e-12)


def test_disk_margin_equals_python_control_on_siso_loops():
    w = mg.frequency_grid(T, 4000)
    for L in (control.c2d(control.tf([4.0], [0.05, 1]), T, "zoh"),
              control.c2d(control.tf([25.0], [1, 2, 0]), T, "zoh")):
        dm, dgm, dpm = control.disk_margins(L, w, skew=0.0)
        mine = mg.disk_margin(L, w)
        assert mine.disk_margin == pytest.approx(float(dm), rel=1e-9)
        assert mine.disk_gain_margin_db == pytest.approx(float(dgm), rel=1e-9)
        assert mine.disk_phase_margin_deg == pytest.approx(float(dpm), rel=1e-9)


@pytest.mark.slow  # 40 s: 630 delays scanned, the command buffer up to 160 periods long
def test_delay_margin_of_an_integrator_loop():
    """x_dot = u, u = -k x: a delay d destabilizes it at d = pi / (2 k); the hold adds T / 2, so
    in discrete time the margin is pi / (2 k) - T / 2, to O(k T^2)."""
    k = 10.0
    lin = Linearization(A=np.zeros((1, 1)), B=np.ones((1, 1)), Ak=np.zeros((0, 0)), Bk=np.zeros((0, 1)),
                        Ck=np.zeros((1, 0)), Dk=np.array([[-k]]), period=T, inputs=("u",))
    dm = mg.delay_margin_all_inputs(lin)
    assert dm == pytest.approx(math.pi / (2 * k) - T / 2, abs=2 * k * T * T)
    assert mg.spectral_radius(lin, 0.9 * dm) < 1 < mg.spectral_radius(lin, 1.1 * dm)  # negative control
    # a fractional delay is exact too: the radius moves continuously through the margin
    assert abs(mg.spectral_radius(lin, dm) - 1) < 1e-5


@pytest.mark.slow  # moved out of the fast tier (3-minute budget): compiles its own runs
def test_linearization_matches_finite_differences_of_the_plant(x64):
    import jax.numpy as jnp

    from twsbr_jax.analysis.linearize import linearize
    from twsbr_jax.model import dynamics as dyn
    from twsbr_jax.model.params import Params
    from twsbr_jax.scenarios.references import SetPoint
    from twsbr_jax.sim.setup import make_setup

    p = Params.paper()
    lin = linearize(make_setup(p, SetPoint(), duration=1.0, dtype=jnp.float64))
    h = 1e-6
    # the tilt column: d(alpha_ddot)/d(alpha) by central differences of the model's accelerations
    f = lambda a: float(dyn.accel_scalars(p, a, 0.0, 0.0, 0.0, 0.0, 0.0)[2])  # noqa: E731
    assert lin.A[7, 4] == pytest.approx((f(h) - f(-h)) / (2 * h), rel=1e-7)
    g = lambda u: float(dyn.accel_scalars(p, 0.0, 0.0, 0.0, 0.0, u, u)[1])  # noqa: E731
    assert lin.B[6].sum() == pytest.approx((g(h) - g(-h)) / (2 * h), rel=1e-7)
    assert lin.A[7, 4] > 0  # negative control: the open loop is unstable (an inverted pendulum)


@pytest.mark.slow
def test_the_reported_delay_margin_separates_a_settling_robot_from_one_that_does_not(tmp_path, capsys):
    """The honest test on this robot: the delay margin that `twsbr analyze` reports for a delay on
    both wheels, then the nonlinear robot (1 kHz control, integrated at 0.1 ms so that 0.8x and
    1.3x of the margin are whole integration steps) with 0.8x of it settles and with 1.3x it
    does not. The mode that the delay destabilizes is the yaw loop's 15 Hz oscillation, so the
    scenario asks for a small heading change (a pure tilt start never excites the differential
    mode); past the margin the switching term's saturation turns the linear growth into a
    sustained oscillation."""
    import json

    from twsbr_jax.cli.main import main

    hw = ["--dt", "1e-4", "--hw-param", "control_rate=1000"]
    assert main(["analyze", *hw, "--no-plots", "--out", str(tmp_path / "a")]) == 0
    margin = json.loads((tmp_path / "a" / "analysis.json").read_text())["delay_margin_s"]
    assert 0.005 < margin < 0.05
    tail = {}
    for factor in (0.8, 1.3):
        delay = round(factor * margin, 4)  # on the 0.1 ms integration grid
        out = tmp_path / f"d{factor}"
        assert main(["simulate", "--scenario", "setpoint-nonzero", "--ref-param", "heading=0.05", "--ref-param",
                     "distance=0", *hw, "--hw-param", f"delay={delay}", "--duration", "10", "--no-plots",
                     "--out", str(out)]) == 0
        z = np.load(out / "trajectory.npz")
        last = z["t"] > 9.0
        tail[factor] = max(np.abs(z["state"][last, 2] - z["reference"][last, 2]).max(),
                           np.abs(z["state"][last, 4]).max())
    assert tail[0.8] < 1e-5  # settled: the heading and the tilt at rest
    assert tail[1.3] > 1e-3  # still oscillating after 9 s, 100x above


def _linear_prediction(lin, setup, steps):
    """The states x_0 .. x_steps of the linearized closed loop from the setup's x0 (delay line
    empty, the estimator and the controller as the rollout starts them)."""
    import jax.numpy as jnp

    from twsbr_jax.analysis.linearize import closed_loop
    from twsbr_jax.control import estimator as est_mod
    from twsbr_jax.model import hardware as hwm
    from twsbr_jax.model import sensors
    from twsbr_jax.model.integrators import State

    M = closed_loop(lin, lin.delay)
    z = np.zeros(M.shape[0])
    x0 = State(*(jnp.asarray(v) for v in setup.data.x0))
    z[:8] = np.asarray(x0.to_vector(), float)
    if "estimator" in lin.loop_includes:
        r, b = setup.data.plant.wheel_radius, setup.data.plant.track / 2
        # The linear model's encoders count from the rest state (its operating point), the
        # rollout's from x0: the estimator's memory of the last angles is x0's angles since rest.
        right0, left0 = sensors.wheel_angles(r, b, x0)
        est = est_mod.init(x0, hwm.wheel_rates(r, b, x0.omega, x0.v, x0.alpha_dot))._replace(
            angle_right=right0, angle_left=left0)
        first = M.shape[0] - len(lin.controller_states)
        for i, name in enumerate(lin.controller_states):
            if name.startswith("estimator."):
                z[first + i] = float(getattr(est, name.split(".", 1)[1]))
    out = [z[:8]]
    for _ in range(steps):
        z = M @ z
        out.append(z[:8])
    return np.array(out)


@pytest.mark.slow  # two float64 realistic-profile compiles
def test_the_linearization_through_the_estimator_and_motors_predicts_the_nonlinear_robot(x64):
    """The loop that `twsbr analyze` linearizes on the realistic profile (200 Hz, 5 ms delay, DC
    motors with back-EMF, the complementary filter and the low-passed encoder rates) against the
    nonlinear rollout of that robot from a 1e-4 rad tilt and heading offset: the linear loop's
    states follow the rollout's to O(eps) relative (measured 1e-9: the residue is the model's
    second-order terms). Noise off, exact encoders and zero biases: the linearization point.
    Negative control: the loop linearized as if the controller saw the true state (sensors off,
    the analysis before it went through the estimator) misses the same robot by about 10 %."""
    import jax.numpy as jnp

    from twsbr_jax.analysis.linearize import linearize
    from twsbr_jax.model import hardware as hwm
    from twsbr_jax.model.integrators import State
    from twsbr_jax.model.params import Params
    from twsbr_jax.sim.setup import make_setup
    from twsbr_jax.sim.simulate import simulate

    eps = 1e-4
    hw = hwm.realistic("paper").replace(encoder_cpr=None, gyro_noise_density=0.0, accel_noise_density=0.0,
                                         gyro_bias_pitch=0.0, gyro_bias_yaw=0.0)
    x0 = State(X=0.0, Y=0.0, theta=eps, s=0.0, alpha=eps, omega=0.0, v=0.0, alpha_dot=0.0)

    def setup_for(h):
        return make_setup(Params.paper(), duration=1.0, x0=x0, hardware=h, save_every=1, dtype=jnp.float64)

    setup = setup_for(hw)
    xs = simulate(setup, save_every=1).trajectory["state"]
    scale = np.abs(xs).max(0)
    # The states the start moves to first order: all but Y (second order: v theta ~ eps^2).
    moving = scale > 1e-3 * eps
    assert moving.sum() == 7 and not moving[1]

    def rel_error(lin):
        pred = _linear_prediction(lin, setup, xs.shape[0] - 1)
        return float((np.abs(pred - xs).max(0)[moving] / scale[moving]).max())

    lin = linearize(setup)
    assert lin.loop_includes == ("delay", "motors", "estimator")
    assert rel_error(lin) < 10 * eps  # second-order residue: relative error O(eps)
    assert rel_error(linearize(setup_for(hw.replace(sensors=False)))) > 0.03  # negative control
