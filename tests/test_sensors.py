"""Sensors and the controller's estimator (model/sensors.py, control/estimator.py): the encoders'
quantization, the gyro's and accelerometer's noise, the complementary filter's documented bias
and noise, the per-robot noise streams, and bad sensor fields.

The tests call the sensor and estimator functions directly (one small scan at most, no
closed-loop rollout); those that compile noise programs are in the slow tier. The closed-loop
checks with sensors (gradient, Monte Carlo bit-identity, every preset) are in test_hardware.py.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twsbr_jax.control import estimator as est
from twsbr_jax.model import hardware as hwm
from twsbr_jax.model import sensors
from twsbr_jax.model.integrators import State
from twsbr_jax.model.params import Params

T = 0.005  # the paper robot's realistic control period [s]

# One compiled program per sensor configuration (eager calls compile every primitive anew).
_raw = jax.jit(sensors.raw_readings, static_argnums=(0, 6))


def _hw(**changes):
    """The paper robot's realistic sensors with some fields changed: (HardwareConfig, HardwareData)."""
    hw = hwm.realistic("paper").replace(**changes)
    return hw.config(0), hw.data()


def _rest(alpha=0.0, dtype=jnp.float64, n=None):
    """A robot at rest at tilt alpha (batched to n robots when n is given)."""
    z = jnp.zeros(() if n is None else (n,), dtype)
    return State(z, z, z, z, z + alpha, z, z, z)


# ------------------------------------------------------------------- encoders
def test_quantized_angles_are_multiples_of_the_count_angle(x64):
    cfg, hw = _hw()  # 1320 counts/rev
    p = Params.paper()
    r, b = p.wheel_radius, p.track / 2
    rng = np.random.default_rng(0)
    x = State(*(jnp.asarray(rng.uniform(-3, 3, 1000)) for _ in range(8)))
    step = 2 * math.pi / 1320
    zero = (0.0, 0.0)
    right, left = sensors.encoder_angles(cfg, hw, r, b, x, zero)
    exact_r, exact_l = sensors.wheel_angles(r, b, x)
    for q, exact in ((right, exact_r), (left, exact_l)):
        k = np.asarray(q) / step
        # float64: k is a whole number to rounding of |k| <= 1e4 counts (1e-16 relative).
        np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-9)
        # Floor: the quantized angle is at or below the exact one, by less than one count.
        d = np.asarray(exact) - np.asarray(q)
        assert np.all(d >= -1e-12) and np.all(d < step + 1e-12)
    # Negative control: without quantization (encoder_cpr none) the angles are not multiples.
    cfg0, hw0 = _hw(encoder_cpr=None)
    right0, _ = sensors.encoder_angles(cfg0, hw0, r, b, x, zero)
    k0 = np.asarray(right0) / step
    assert np.mean(np.abs(k0 - np.round(k0)) > 1e-3) > 0.9
    np.testing.assert_array_equal(right0, exact_r)


def test_straight_through_quantizer_passes_the_gradient(x64):
    # Its value is the count's angle, its derivative 1: the tuner's gradients cross the encoders.
    g = jax.vmap(jax.grad(lambda a: sensors.quantize(a, 360.0)))(jnp.linspace(-2.0, 2.0, 7))
    np.testing.assert_array_equal(g, 1.0)
    # Negative control: the plain floor quantizer has zero derivative.
    g0 = jax.vmap(jax.grad(lambda a: sensors.counts(a, 360.0) * (2 * math.pi / 360)))(jnp.linspace(-2.0, 2.0, 7))
    np.testing.assert_array_equal(g0, 0.0)


def test_odometry_starts_at_the_start_pose_on_a_robot_unlike_the_nominal(x64):
    # The figure eight starts at heading pi/4. On a robot whose wheel radius and track are not
    # the controller's (r0, b0), a heading read back from the wheels' absolute angles would be
    # theta0 r b0 / (r0 b): 0.17 rad wrong at t = 0 for a wheel 18 % small. The encoders count
    # from the start, and the estimator adds the pose it is told. (No gyro bias: the distance
    # s carries r0 times the tilt estimate's error, which a bias moves from the first step on.)
    cfg, hw = _hw(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_pitch=0.0)
    p = Params.paper()
    r0, b0 = p.wheel_radius, p.track / 2
    r, b = 0.82 * r0, 1.1 * b0  # the robot's own
    x0 = _rest()._replace(theta=jnp.asarray(math.pi / 4), s=jnp.asarray(0.3), X=jnp.asarray(0.2))
    origin = sensors.encoder_origin(r, b, x0)
    rd = sensors.read(cfg, hw, r, b, p.gravity, x0, origin, None, 0, T)
    assert float(rd.angle_right) == 0.0 and float(rd.angle_left) == 0.0
    _, seen = est.update(est.init(x0, (0.0, 0.0)), rd, hw, r0, b0, T, jnp.asarray(True), x0)
    assert float(seen.state.theta) == pytest.approx(math.pi / 4, abs=1e-15)
    assert float(seen.state.s) == pytest.approx(0.3, abs=1e-15)
    # A quarter turn in place later the heading has moved by r b0 / (r0 b) of it (the odometry's
    # own error, which no start offset removes), up to one count.
    x1 = x0._replace(theta=x0.theta + 0.5)
    rd1 = sensors.read(cfg, hw, r, b, p.gravity, x1, origin, None, 1, T)
    _, seen1 = est.update(est.init(x0, (0.0, 0.0)), rd1, hw, r0, b0, T, jnp.asarray(False), x0)
    count = 2 * math.pi / 1320
    assert abs(float(seen1.state.theta) - (math.pi / 4 + 0.5 * r0 * b / (r * b0))) < r0 / b0 * count
    # Negative control: counting from the state's origin (zero) reads the start heading scaled.
    rd_abs = sensors.read(cfg, hw, r, b, p.gravity, x0, (0.0, 0.0), None, 0, T)
    _, seen_abs = est.update(est.init(x0, (0.0, 0.0)), rd_abs, hw, r0, b0, T, jnp.asarray(True), _rest())
    assert abs(float(seen_abs.state.theta) - math.pi / 4 * r0 * b / (r * b0)) < r0 / b0 * count
    assert abs(float(seen_abs.state.theta) - math.pi / 4) > 0.1


def test_calibrated_odometry_uses_the_robots_geometry_with_its_residual_errors(x64):
    # The realistic profiles calibrate the odometry: the estimator computes with the robot's own
    # wheel radius and half track, times (1 + the calibration's residual error).
    cfg, hw = _hw(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_pitch=0.0)
    assert cfg.calibrated_odometry
    p = Params.paper()
    r0, b0 = p.wheel_radius, p.track / 2
    r, b = 0.82 * r0, 1.1 * b0  # the robot's own
    x0 = _rest()._replace(theta=jnp.asarray(math.pi / 4))
    origin = sensors.encoder_origin(r, b, x0)
    # Later: turned by 0.5 rad and rolled 0.3 m.
    x1 = x0._replace(theta=x0.theta + 0.5, s=x0.s + 0.3)
    count = 2 * math.pi / 1320

    def seen(cfg, hw_robot):
        rd = sensors.read(cfg, hw_robot, r, b, p.gravity, x1, origin, None, 1, T)
        r_odo, b_odo = est.odometry_geometry(cfg, hw_robot, r, b, r0, b0)
        _, e = est.update(est.init(x0, (0.0, 0.0)), rd, hw_robot, r_odo, b_odo, T, jnp.asarray(False), x0)
        return e.state

    # Exact calibration: the true turn and distance, up to one encoder count.
    e = seen(cfg, hw)
    assert abs(float(e.theta) - (math.pi / 4 + 0.5)) < r / b * count
    assert abs(float(e.s) - 0.3) < r * count
    # Residual errors e_r, e_b: distances scale by 1 + e_r, turns by (1 + e_r) / (1 + e_b).
    cfg_e, hw_e = _hw(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_pitch=0.0,
                      odometry_radius_error=0.02, odometry_track_error=-0.01)
    e = seen(cfg_e, hw_e)
    assert abs(float(e.theta) - (math.pi / 4 + 0.5 * 1.02 / 0.99)) < r / b * count
    assert abs(float(e.s) - 0.3 * 1.02) < r * count
    # Negative control: uncalibrated odometry computes with r0, b0 and mis-scales both.
    cfg_n, hw_n = _hw(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_pitch=0.0,
                      calibrated_odometry=False)
    assert not cfg_n.calibrated_odometry
    e = seen(cfg_n, hw_n)
    assert abs(float(e.theta) - (math.pi / 4 + 0.5 * r0 * b / (r * b0))) < r0 / b0 * count
    assert abs(float(e.s) - 0.3 * r0 / r) < r0 * count
    assert abs(float(e.s) - 0.3) > 0.05


@pytest.mark.slow  # 1-3 s on the shared host (the fast tier is at its budget)
def test_raw_readings_give_whole_counts_and_nan_without_an_encoder(x64):
    cfg, hw = _hw(gyro_noise_density=0.0, accel_noise_density=0.0)
    p = Params.paper()
    x = _rest(0.1)._replace(s=jnp.asarray(0.3), theta=jnp.asarray(0.2), alpha_dot=jnp.asarray(0.5))
    x0 = _rest(0.0)._replace(s=jnp.asarray(0.1), theta=jnp.asarray(0.7))  # the run's start
    raw = _raw(cfg, hw, p, x, x0, 3, T)
    phi_r, _ = sensors.wheel_angles(p.wheel_radius, p.track / 2, x)
    phi_r0, _ = sensors.wheel_angles(p.wheel_radius, p.track / 2, x0)
    # The counter reads zero at the start: counts of the angle turned since x0.
    assert float(raw.counts_right) == math.floor(float(phi_r - phi_r0) * 1320 / (2 * math.pi))
    assert float(_raw(cfg, hw, p, x0, x0, 3, T).counts_right) == 0.0
    # Negative control: counted from the state's origin instead, the reading differs.
    assert float(raw.counts_right) != math.floor(float(phi_r) * 1320 / (2 * math.pi))
    # No noise: the gyro is rate plus bias, the accelerometer gravity in the body's axes.
    assert float(raw.gyro_pitch) == pytest.approx(0.5 + 0.005, abs=1e-15)
    assert float(raw.accel_x) == pytest.approx(-p.gravity * math.sin(0.1), abs=1e-12)
    assert float(raw.accel_z) == pytest.approx(p.gravity * math.cos(0.1), abs=1e-12)
    cfg0, hw0 = _hw(encoder_cpr=None)
    assert math.isnan(float(_raw(cfg0, hw0, p, x, x0, 3, T).counts_right))  # no counts exist


# ----------------------------------------------------------------- IMU noise
def _readings_over_steps(cfg, hw, x, steps, seed=0):
    hw = hw._replace(sensor_seed=jnp.uint32(seed))
    p = Params.paper()
    return _read_steps(cfg, hw, p, x, steps)


def _read_steps(cfg, hw, p, x, steps):
    return jax.jit(_steps_program, static_argnums=(0, 4))(cfg, hw, p, x, steps)


def _steps_program(cfg, hw, p, x, steps):
    key = sensors.noise_key(hw.sensor_seed)
    origin = sensors.encoder_origin(p.wheel_radius, p.track / 2, x)
    return jax.vmap(lambda k: sensors.read(cfg, hw, p.wheel_radius, p.track / 2, p.gravity, x, origin, key, k, T))(
        jnp.arange(steps))


@pytest.mark.slow  # 1-3 s on the shared host (the fast tier is at its budget)
def test_gyro_noise_std_per_sample_is_density_times_root_rate(x64):
    density = 1e-3
    cfg, hw = _hw(gyro_noise_density=density, gyro_bias_pitch=0.0)
    rd = _readings_over_steps(cfg, hw, _rest(), 40_000)
    want = density * math.sqrt(1 / T)
    # 40 000 independent samples: the sample std's relative error is 1 / sqrt(2 n) = 0.35 %;
    # 2 % is over 5 of those, and the Nyquist-band convention (sqrt(rate / 2)) is 29 % off.
    assert np.std(rd.gyro_pitch) == pytest.approx(want, rel=0.02)
    assert np.std(rd.gyro_yaw) == pytest.approx(want, rel=0.02)
    assert abs(np.std(rd.gyro_pitch) - density * math.sqrt(1 / (2 * T))) > 0.1 * want  # negative control
    # The bias is constant: with it the mean moves by exactly the bias.
    rd_b = _readings_over_steps(cfg, hw._replace(gyro_bias_pitch=jnp.asarray(0.02)), _rest(), 40_000)
    np.testing.assert_allclose(np.asarray(rd_b.gyro_pitch) - np.asarray(rd.gyro_pitch), 0.02, atol=1e-15)


@pytest.mark.slow  # 1-3 s on the shared host (the fast tier is at its budget)
def test_noise_is_a_function_of_seed_and_step_only(x64):
    from twsbr_jax.scenarios.disturbances import Disturbance

    cfg, hw = _hw()
    p = Params.paper()
    x = _rest()
    d = Disturbance(noise_std=(1.0,) * 8, noise_seed=0)

    @jax.jit  # one program for both batches and the disturbance's stream
    def gyro_and_disturbance(seeds):
        gyro = jax.vmap(lambda s: sensors.raw_readings(cfg, hw._replace(sensor_seed=s), p, x, x, 7, T).gyro_pitch)(seeds)
        return gyro, d.measure(x, 7).alpha_dot

    seeds = jnp.arange(16, dtype=jnp.uint32)
    other = seeds.at[jnp.array([0, 5, 9])].set(jnp.array([99, 98, 97], jnp.uint32))  # other neighbours
    (a, z_dist), (b, _) = gyro_and_disturbance(seeds), gyro_and_disturbance(other)
    a, b = np.asarray(a), np.asarray(b)
    # A robot's readings depend on its seed and the step only, not on the robots beside it.
    keep = np.ones(16, bool)
    keep[[0, 5, 9]] = False
    np.testing.assert_array_equal(a[keep], b[keep])
    assert not np.any(a[~keep] == b[~keep])  # negative control: another seed is another stream
    assert np.unique(a).size == 16
    # Seed 0 is another stream than the `noise` disturbance's seed 0 (both the defaults).
    z_sens = (a[0] - hw.gyro_bias_pitch) / (hw.gyro_noise_density / math.sqrt(T))
    assert abs(float(z_sens) - float(z_dist)) > 1e-3


# ------------------------------------------------------------- the estimator
def _filter_run(cfg, hw, alpha, steps, n_robots, seed0=0, tilt_error=0.0):
    """The estimator of n_robots robots at rest at tilt alpha for `steps` control steps, started
    at alpha + tilt_error: the tilt estimate's error per step (steps, n_robots)."""
    p = Params.paper()
    x = _rest(alpha, n=n_robots)
    seeds = jnp.arange(n_robots, dtype=jnp.uint32) + seed0
    hw_b = hw._replace(sensor_seed=seeds)
    r, b = p.wheel_radius, p.track / 2

    def run(hw1, x1):
        key = sensors.noise_key(hw1.sensor_seed)
        origin = sensors.encoder_origin(r, b, x1)
        e0 = est.init(x1, (x1.v * 0, x1.v * 0), tilt_error)

        def step(e, k):
            rd = sensors.read(cfg, hw1, r, b, p.gravity, x1, origin, key, k, T)
            e, seen = est.update(e, rd, hw1, r, b, T, k == 0, x1)
            return e, seen.state.alpha - x1.alpha

        return jax.lax.scan(step, e0, jnp.arange(steps))[1]

    in_axes = hwm.HardwareData(*([None] * (len(hwm.HardwareData._fields) - 1)), 0)
    return jax.jit(jax.vmap(run, in_axes=(in_axes, 0), out_axes=1))(hw_b, x)


def test_complementary_filter_settles_at_tau_times_the_gyro_bias(x64):
    tau, bias = 0.5, 0.01
    cfg, hw = _hw(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_pitch=bias, tilt_filter_tau=tau)
    err = np.asarray(_filter_run(cfg, hw, 0.05, 2000, 1))[:, 0]  # 10 s = 20 time constants
    # Started at the true tilt, the error after step n is e_n = tau b (1 - a^(n+1)): the
    # documented steady error tau * b (5 mrad) approached geometrically. Exact but for float64
    # rounding over 2000 steps (1e-13).
    n = np.arange(2000)
    a = tau / (tau + T)
    np.testing.assert_allclose(err, est.steady_tilt_error(tau, bias) * (1 - a ** (n + 1)), rtol=1e-10, atol=1e-15)
    assert err[-1] == pytest.approx(est.steady_tilt_error(tau, bias), rel=1e-8)  # e^-20 of transient left
    # Negative control: twice the bias doubles the error (the formula is not vacuous).
    err2 = np.asarray(_filter_run(cfg, hw._replace(gyro_bias_pitch=jnp.asarray(2 * bias)), 0.05, 2000, 1))[:, 0]
    assert err2[-1] == pytest.approx(2 * est.steady_tilt_error(tau, bias), rel=1e-8)
    # Started settled (the rollout's start: x0's tilt plus tau b), the error is tau b from the
    # first step on; started at the true tilt it is a T b there, 100 times less (negative control).
    settled = np.asarray(_filter_run(cfg, hw, 0.05, 50, 1, tilt_error=est.steady_tilt_error(tau, bias)))[:, 0]
    np.testing.assert_allclose(settled, est.steady_tilt_error(tau, bias), rtol=1e-12)
    assert err[0] == pytest.approx(a * T * bias, rel=1e-12) and err[0] < 0.02 * settled[0]


@pytest.mark.slow  # two float64 realistic rollouts to compile (8-16 s): the fast tier is at its budget
def test_rollout_starts_the_estimator_settled_at_the_start_tilt(x64):
    # The rollout's estimator starts at x0's tilt plus the controller's tau times the robot's
    # gyro bias (what a filter that ran before the controller engaged holds): on a robot at rest
    # upright with noise-free sensors the estimate is tau b from the first control step on, the
    # true tilt 0. (Started from the first accelerometer sample, as before, it was 0 at step 0.)
    from tests.test_hardware import StepTorque
    from twsbr_jax.sim.setup import make_setup
    from twsbr_jax.sim.simulate import simulate

    tau, bias = 0.25, 0.004
    hw = hwm.realistic("paper").replace(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_pitch=bias,
                                        tilt_filter_tau=tau, delay=0.0)
    s = make_setup(Params.paper(), controller=StepTorque(), controller_params=0.0, duration=0.02, hardware=hw,
                   dtype=jnp.float64, save_every=1)
    # The controller's own numbers (hardware_nominal) differ from the robot's: its filter's tau
    # is 0.25 s and it believes in no bias, while the robot's gyro has 0.004 rad/s and the robot's
    # copy of tau says 1 s. The start is the controller's tau times the robot's bias: 1 mrad
    # (the robot's tau would give 4 mrad, the controller's bias 0).
    robot_hw = s.data.hardware._replace(tilt_filter_tau=jnp.asarray(1.0))
    ctrl_hw = s.data.hardware._replace(gyro_bias_pitch=jnp.asarray(0.0))
    s = s._replace(data=s.data._replace(hardware=robot_hw, hardware_nominal=ctrl_hw))
    tr = simulate(s).trajectory
    seen = np.asarray(tr["measured"])[1:, 4]  # the estimate's alpha per control step (row 0: t = 0, none yet)
    assert np.max(np.abs(np.asarray(tr["state"])[:, 4])) < 1e-12  # the robot stays upright at rest
    np.testing.assert_allclose(seen, est.steady_tilt_error(tau, bias), rtol=1e-9)
    # Negative control: a robot without gyro bias is estimated exactly.
    tr0 = simulate(make_setup(Params.paper(), controller=StepTorque(), controller_params=0.0, duration=0.02,
                              hardware=hw.replace(gyro_bias_pitch=0.0), dtype=jnp.float64, save_every=1)).trajectory
    assert np.max(np.abs(np.asarray(tr0["measured"])[1:, 4])) < 1e-12


@pytest.mark.slow  # 1-3 s on the shared host (the fast tier is at its budget)
def test_tilt_estimate_noise_std_matches_the_documented_formula(x64):
    # Gyro and accelerometer noise chosen so that both terms of the formula weigh about the same.
    tau, g = 0.5, Params.paper().gravity
    acc_density = 3.92e-3  # the MPU-6050's, m/s^2/sqrt(Hz)
    s_acc = acc_density / math.sqrt(T) / g  # accelerometer tilt noise per sample [rad]
    a = tau / (tau + T)
    s_g = (1 - a) * s_acc / (a * T)  # the gyro term equals the accelerometer term
    cfg, hw = _hw(gyro_noise_density=s_g * math.sqrt(T), accel_noise_density=acc_density, gyro_bias_pitch=0.0,
                  tilt_filter_tau=tau)
    err = np.asarray(_filter_run(cfg, hw, 0.05, 12_000, 64))[2000:]  # after 20 time constants
    want = est.tilt_noise_std(tau, T, s_g, s_acc)
    # 64 robots x 10 000 steps, correlated over 1 / (1 - a) = 101 steps: about 64 * 10 000 *
    # (1 - a) / (1 + a) = 3 200 independent samples, a relative std error of 1 / sqrt(2 * 3 200) =
    # 1.3 %; 5 % is nearly 4 of those. The first-order tilt of atan2 (noise / g) is exact to
    # (noise / g)^2 ~ 3e-3 relative.
    assert np.std(err) == pytest.approx(want, rel=0.05)
    assert abs(np.mean(err)) < 3 * want / math.sqrt(3200)  # no bias without a gyro bias
    # Negative control: either term alone is 29 % off (1 / sqrt(2)), far outside the tolerance.
    assert abs(np.std(err) - est.tilt_noise_std(tau, T, 0.0, s_acc)) > 0.2 * want
    assert abs(np.std(err) - est.tilt_noise_std(tau, T, s_g, 0.0)) > 0.2 * want


# -------------------------------------------------------------------- bad input
@pytest.mark.parametrize("field,value,msg", [
    ("encoder_cpr", 0, "encoder_cpr=0 must be a whole number of counts per revolution >= 1"),
    ("encoder_cpr", 2.5, "encoder_cpr=2.5 must be a whole number"),
    ("speed_filter_hz", 0.0, "speed_filter_hz=0.0 must be > 0 (inf for no filter)"),
    ("gyro_noise_density", -1e-3, "gyro_noise_density=-0.001 must be finite and >= 0"),
    ("gyro_bias_pitch", math.nan, "gyro_bias_pitch=nan must be finite"),
    ("accel_noise_density", math.inf, "accel_noise_density=inf must be finite and >= 0"),
    ("tilt_filter_tau", 0.0, "tilt_filter_tau=0.0 must be finite and > 0"),
    ("sensor_seed", -1, "sensor_seed=-1 must be an integer in"),
    ("sensor_seed", 2**32, "sensor_seed=4294967296 must be an integer in"),
    ("sensors", 1, "sensors=1 must be true or false"),
    ("calibrated_odometry", "yes", "calibrated_odometry='yes' must be true or false"),
    ("odometry_radius_error", 0.5, "odometry_radius_error=0.5 must be finite and between -0.5 and 0.5"),
    ("odometry_track_error", math.nan, "odometry_track_error=nan must be finite and between -0.5 and 0.5"),
])
def test_bad_sensor_fields_are_refused_naming_the_value(field, value, msg):
    with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        hwm.ideal().replace(**{field: value})


def test_sensor_fields_from_toml_and_hw_param(tmp_path):
    f = tmp_path / "hw.toml"
    f.write_text('[hardware]\nprofile = "realistic"\nencoder_cpr = "none"\ngyro_bias_pitch = 0.02\n')
    hw = hwm.profile(str(f), "paper")
    assert hw == hwm.realistic("paper").replace(encoder_cpr=None, gyro_bias_pitch=0.02)
    assert not hw.config(0).encoders and hw.config(0).sensors and hw.config(0).sensor_noise
    assert hwm.parse_value("encoder_cpr", "none") is None and hwm.parse_value("sensors", "off") is False
    assert hwm.parse_value("sensor_seed", "12") == 12
    f.write_text("[hardware]\nsensors = true\ngyro_bias = 0.02\n")
    with pytest.raises(ValueError, match="unknown key 'gyro_bias'"):
        hwm.profile(str(f), "paper")
    # Sensors off: the profile is the program without sensors (no sensor switch is on).
    off = hwm.realistic("paper").replace(sensors=False).config(1)
    assert not (off.sensors or off.encoders or off.sensor_noise)
    assert hwm.ideal().replace(sensors=True).is_ideal is False
