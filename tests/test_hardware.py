"""The hardware description: the ideal default, sampled-data control, the exact delay, DC motors,
the command-line flags and the Monte Carlo's hardware draws.

Short horizons (tenths of a second) keep the file fast; float64 where values are compared across
two differently compiled programs. The tests that compile a realistic sweep, a gradient or every
preset's profile are in the slow tier.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twsbr_jax.control.protocol import ControlOut
from twsbr_jax.model import hardware as hwm
from twsbr_jax.model.params import Params
from twsbr_jax.scenarios.named import scenario
from twsbr_jax.sim.scan import rollout, summarize
from twsbr_jax.sim.setup import make_setup
from twsbr_jax.sim.simulate import simulate
from twsbr_jax.sim.status import FELL, OK


@dataclasses.dataclass(frozen=True)
class StepTorque:
    """Open loop: the same wheel torques from t = 0 on (a step), whatever is measured."""

    mode: str = "underactuated"

    def init(self, params, dtype):
        return ()

    def step(self, params, measurement, reference, state, period):
        tau = params * jnp.ones_like(measurement.v)
        return ControlOut((tau, tau, jnp.zeros_like(tau)), state, ())


def _step_run(hardware, dt=1e-3, duration=0.04, dtype=jnp.float64, save_every=1, max_delay=None):
    s = make_setup(Params.paper(), controller=StepTorque(), controller_params=0.2, duration=duration, dt=dt,
                   hardware=hardware, save_every=save_every, dtype=dtype, max_delay=max_delay)
    res = simulate(s)
    return res.trajectory["t"], res.trajectory["state"]


# ------------------------------------------------------------------ the ideal default
@pytest.mark.slow  # moved out of the fast tier (3-minute budget): compiles its own runs
def test_ideal_is_the_default_and_compiles_the_old_program():
    a = make_setup(Params.paper(), duration=0.2, alpha0=0.1)
    b = make_setup(Params.paper(), duration=0.2, alpha0=0.1, hardware=hwm.ideal())
    assert a.config == b.config and a.config.hardware.is_ideal
    fa, _ = jax.jit(rollout, static_argnums=0)(a.config, a.data)
    fb, _ = jax.jit(rollout, static_argnums=0)(b.config, b.data)
    assert fa.hw == () and fb.hw == ()  # the ideal path adds nothing to the carry
    for x, y in zip(fa.x, fb.x):
        np.testing.assert_array_equal(x, y)
    # Negative control: any non-ideal field reaches the program.
    c = make_setup(Params.paper(), duration=0.2, alpha0=0.1, hardware=hwm.ideal().replace(delay=0.002))
    assert not c.config.hardware.is_ideal
    fc, _ = rollout(c.config, c.data)
    assert float(fc.x.alpha) != float(fa.x.alpha)
    # The ideal metrics have no motor keys; the motor ones appear with motors (not as 0).
    assert "max_abs_voltage_V" not in summarize(a.config, a.data.reference, fa)


# ----------------------------------------------------------- sampled-data control
def test_control_rate_sets_the_zero_order_hold():
    s = make_setup(Params.paper(), duration=0.1, dt=1e-3, hardware=hwm.ideal().replace(control_rate=250.0))
    assert s.config.substeps == 4 and s.config.control_period == pytest.approx(4e-3)
    assert s.config.steps == 25


@pytest.mark.slow  # moved out of the fast tier (3-minute budget): compiles its own runs
def test_step_response_is_delayed_by_exactly_the_delay(x64):
    """A torque step at t = 0: with delay D the state is exactly at rest up to D, and from then on
    it is the undelayed response shifted by D, for whole and fractional control periods."""
    dt = 1e-3
    t_ref, x_ref = _step_run(hwm.ideal(), dt=dt)  # control and record at every dt
    for periods in (1.0, 2.0, 1.5, 0.25):
        hw = hwm.ideal().replace(control_rate=250.0, delay=periods * 4e-3)  # 4 integration steps per period
        t, x = _step_run(hw, dt=dt, max_delay=8e-3)  # one delay line (one program) for every delay
        shift = int(round(periods * 4))  # the delay in integration steps
        k_rest = t <= hw.delay + 1e-12
        assert t[0] == 0.0 and k_rest.sum() == int(math.floor(periods)) + 1  # t = 0, 4, 8, ... ms up to D
        np.testing.assert_array_equal(x[k_rest], 0.0)  # at rest until the command arrives
        moved = ~k_rest
        assert np.all(np.abs(x[moved][:, 6]) > 0)  # v responds right after
        # x(t) = x_ref(t - D); the reference run has a record every dt (index round(t / dt)).
        idx = np.round(t[moved] / dt).astype(int) - shift
        # Two compiled programs (4 integration steps per scan step vs 1): the same operations in
        # the same order, so equal to float64 rounding; 1e-13 relative allows a reassociated add.
        np.testing.assert_allclose(x[moved], x_ref[idx], rtol=1e-13, atol=1e-16)
    # Negative control: without the delay the response starts in the first period.
    t0, x0 = _step_run(hwm.ideal().replace(control_rate=250.0), dt=dt)
    assert np.abs(x0[1, 6]) > 0  # moving at t = 4 ms, where every delayed run above was at rest


def test_delay_must_be_on_the_integration_grid_and_inside_the_run():
    with pytest.raises(ValueError, match="delay=0.0015 s is not a whole number of integration steps"):
        make_setup(Params.paper(), duration=1.0, hardware=hwm.ideal().replace(delay=0.0015))
    with pytest.raises(ValueError, match="delay=2 s is longer than the run"):
        make_setup(Params.paper(), duration=1.0, hardware=hwm.ideal().replace(delay=2.0))
    with pytest.raises(ValueError, match="control_rate=300 Hz does not divide into the integration rate"):
        make_setup(Params.paper(), duration=1.0, hardware=hwm.ideal().replace(control_rate=300.0))


@pytest.mark.parametrize("field,value,msg", [
    ("delay", -0.004, "delay=-0.004 must be finite and >= 0"),
    ("voltage_limit", 0.0, "voltage_limit=0.0 must be finite and > 0"),
    ("resistance", -1.0, "resistance=-1.0 must be finite and > 0"),
    ("current_limit", 0.0, "current_limit=0.0 must be > 0"),
    ("control_rate", 0.0, "control_rate=0.0 must be a finite number of Hz > 0"),
    ("motors", 1, "motors=1 must be true or false"),
    ("encoder", 3, "unknown hardware field 'encoder'"),
])
def test_bad_hardware_fields_are_refused_naming_the_value(field, value, msg):
    with pytest.raises(ValueError, match=msg):
        hwm.ideal().replace(**{field: value})


# --------------------------------------------------------------------- DC motors
def test_motor_torque_speed_line_and_its_limits():
    hw = hwm.realistic("paper").data()  # N 30, Kt = Kb 0.03, R 2 ohm, 12 V, 5 A
    n, kt, kb, r = hw.gear_ratio, hw.torque_constant, hw.back_emf_constant, hw.resistance
    w = np.linspace(-20.0, 20.0, 9)
    for volts in (3.0, 12.0):
        want = n * kt * np.clip((volts - kb * n * w) / r, -hw.current_limit, hw.current_limit)
        np.testing.assert_allclose(hwm.motor_torque(hw, volts, w), want, rtol=1e-6)
    # The line: at a speed where the current is below the limit, torque = N Kt (V - Kb N w) / R.
    np.testing.assert_allclose(hwm.motor_torque(hw, 3.0, 2.0), n * kt * (3.0 - kb * n * 2.0) / r, rtol=1e-6)
    # Stalled at 12 V the line gives N Kt 12 / 2 = 5.4 N m, but the current limit caps it at N Kt 5 A.
    assert float(hwm.motor_torque(hw, 12.0, 0.0)) == pytest.approx(n * kt * 5.0, rel=1e-6)
    # Negative control: without a current limit the stall torque is the line's.
    free = hw._replace(current_limit=math.inf)
    assert float(hwm.motor_torque(free, 12.0, 0.0)) == pytest.approx(n * kt * 12.0 / r, rel=1e-6)
    # Available torque falls with speed: at no-load speed V / (Kb N) it is zero.
    assert float(hwm.motor_torque(hw, 12.0, 12.0 / (kb * n))) == pytest.approx(0.0, abs=1e-6)
    # The supply clips the voltage.
    assert float(hwm.applied_voltage(hw, 30.0)) == 12.0 and float(hwm.applied_voltage(hw, -30.0)) == -12.0


def test_nominal_motor_model_inverts_the_motor():
    hw = hwm.realistic("twipr").data()
    tau, w = np.array([-0.3, 0.0, 0.2]), np.array([3.0, -1.0, 0.5])
    v = hwm.torque_to_voltage(hw, tau, w)
    np.testing.assert_allclose(hwm.motor_torque(hw, v, w), tau, rtol=1e-5, atol=1e-7)


@pytest.mark.slow  # moved out of the fast tier (3-minute budget): compiles its own runs
def test_motor_run_reports_voltage_and_current_within_limits():
    sc = scenario("setpoint", None, 0.5)
    hw = hwm.realistic("paper")
    s = make_setup(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0, hardware=hw)
    m = simulate(s).metrics
    assert int(m["status"]) == OK
    assert 0 < float(m["max_abs_voltage_V"]) <= hw.voltage_limit
    assert 0 < float(m["max_abs_current_A"]) <= hw.current_limit * (1 + 1e-6)
    # What was asked for: at least what was applied (equal while no limit acts).
    assert float(m["max_abs_voltage_demand_V"]) >= float(m["max_abs_voltage_V"])
    assert float(m["max_abs_current_demand_A"]) >= float(m["max_abs_current_A"])
    # Negative control: the ideal run of the same robot commands other torques (no motor).
    m0 = simulate(make_setup(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0)).metrics
    assert "max_abs_voltage_V" not in m0 and float(m0["max_abs_torque_Nm"]) != float(m["max_abs_torque_Nm"])


@pytest.mark.slow  # moved out of the fast tier (3-minute budget): compiles its own runs
def test_a_motor_too_weak_to_hold_the_robot_is_a_fell_sample():
    sc = scenario("setpoint", None, 3.0)
    weak = hwm.realistic("paper").replace(voltage_limit=0.05)
    m = simulate(make_setup(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0, hardware=weak)).metrics
    assert int(m["status"]) == FELL
    assert float(m["max_abs_voltage_V"]) == pytest.approx(0.05)
    # The demand shows the saturation that the applied voltage hides: far above the 0.05 V supply.
    assert float(m["max_abs_voltage_demand_V"]) > 10 * 0.05


@pytest.mark.slow  # compiles two motor runs
def test_the_motor_driver_is_off_until_the_first_command_arrives(x64):
    # A robot that starts moving (the figure eight starts on its reference at 0.44 m/s): until the
    # first delayed command arrives the driver's outputs are off, so no current flows and the
    # wheels get no torque, exactly as with the torque source's zero torque. (Zero volts instead
    # would short the spinning motors: Kb N w / R, about 4 A of braking here.)
    sc = scenario("figure8", None, 1.0)
    hw = hwm.realistic("paper").replace(sensors=False, delay=0.01)  # two 5 ms control periods

    def run(hardware, duration):
        s = make_setup(Params.paper(), sc.reference, duration=duration, hardware=hardware, dtype=jnp.float64,
                       save_every=1)
        res = simulate(s)
        return res.metrics, res.trajectory["state"][-1]

    m, x_motor = run(hw, 0.01)
    _, x_torque = run(hw.replace(motors=False), 0.01)
    assert float(m["max_abs_current_A"]) == 0.0 and float(m["max_abs_voltage_V"]) == 0.0
    np.testing.assert_allclose(x_motor, x_torque, rtol=0, atol=1e-12)
    w = 0.44 / Params.paper().wheel_radius
    shorted = abs(float(hwm.current_demand(hw.data(), 0.0, w)))
    assert shorted > 3.0  # what zero volts would have drawn
    # Negative control: once the commands arrive, current flows and the two runs part.
    m2, x_motor2 = run(hw, 0.02)
    _, x_torque2 = run(hw.replace(motors=False), 0.02)
    assert float(m2["max_abs_current_A"]) > 1e-3  # 0.028 A: the feed-forward of a robot rolling on its path
    assert np.max(np.abs(x_motor2 - x_torque2)) > 1e-6


@pytest.mark.slow  # compiles three motor runs
def test_undelivered_torque_counts_what_the_supply_and_driver_could_not_give():
    """Metrics.sum_sq_undelivered_torque (the tuner's penalty on asking more than the motors
    have): at least the worst step's own share, ((max voltage asked - supply) N Kt / R)^2, when
    the supply is too small; exactly 0 when no limit is reached."""
    sc = scenario("setpoint", None, 0.5)

    def run(hw):
        final, _ = rollout(*_cfg_data(make_setup(Params.paper(), sc.reference, duration=sc.duration,
                                                  alpha0=sc.alpha0, hardware=hw)))
        return final

    hw = hwm.realistic("paper")
    per_volt = hw.gear_ratio * hw.torque_constant / hw.resistance
    weak = run(hw.replace(voltage_limit=2.0))
    vd = float(weak.hw.max_abs_voltage_demand)
    assert vd > 2.0 and float(weak.metrics.sum_sq_undelivered_torque) >= ((vd - 2.0) * per_volt) ** 2 * (1 - 1e-5)
    # Negative control: limits no command reaches give exactly nothing undelivered (the term cannot
    # be on without a limit acting), and neither does an ideal run (no motors).
    ample = run(hw.replace(voltage_limit=1e3, current_limit=1e3))
    assert float(ample.hw.max_abs_voltage_demand) < 1e3 and float(ample.metrics.sum_sq_undelivered_torque) == 0.0
    ideal, _ = rollout(*_cfg_data(make_setup(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0)))
    assert float(ideal.metrics.sum_sq_undelivered_torque) == 0.0
    # The driver's current limit counts too: ample voltage, a 0.3 A driver.
    cut = run(hw.replace(voltage_limit=1e3, current_limit=0.3))
    assert float(cut.hw.max_abs_current_demand) > 0.3 and float(cut.metrics.sum_sq_undelivered_torque) > 0.0


def _cfg_data(setup):
    return setup.config, setup.data


def test_motors_need_the_underactuated_mode():
    with pytest.raises(ValueError, match="use mode 'underactuated'"):
        make_setup(Params.paper(), duration=0.1, mode="fully-actuated", hardware=hwm.realistic("paper"))


@pytest.mark.slow
def test_gradient_through_the_realistic_rollout_matches_finite_differences(x64):
    """d(sum of squared position errors)/d(body mass) with the realistic profile (sampled control,
    delay, motors, sensors with their noise and biases, the estimator) against a central
    difference.

    The encoders' angles are exact here (encoder_cpr none): with quantization the rollout is
    piecewise constant in the encoder angles, its true derivative through them is 0 almost
    everywhere, while the straight-through quantizer differentiates as if the angles were exact
    (model.sensors): a finite difference would then compare two different derivatives. Exact
    angles make the two models the same function, so the difference tests everything else."""
    sc = scenario("setpoint", None, 0.5)
    hw = hwm.realistic("paper").replace(encoder_cpr=None)
    assert hw.sensors and hw.gyro_noise_density > 0 and hw.gyro_bias_pitch != 0
    s = make_setup(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0, hardware=hw,
                   dtype=jnp.float64)
    assert s.config.hardware.sensor_noise and not s.config.hardware.encoders

    def loss(mass, data):
        final, _ = rollout(s.config, data._replace(plant=data.plant.replace(body_mass=mass)))
        return final.metrics.sum_sq_position_error

    m0 = 2.5
    g = float(jax.jit(jax.grad(loss))(jnp.asarray(m0), s.data))
    h = 1e-5
    f = jax.jit(loss)
    fd = (float(f(jnp.asarray(m0 + h), s.data)) - float(f(jnp.asarray(m0 - h), s.data))) / (2 * h)
    assert g != 0.0
    # Central difference error ~ h^2 f''' plus rounding ~ 1e-16 / h: 1e-6 relative is ample.
    assert g == pytest.approx(fd, rel=1e-6)
    # Negative control: the sensors are in the program: another noise stream is another loss.
    other = s.data._replace(hardware=s.data.hardware._replace(sensor_seed=np.uint32(1)))
    assert float(f(jnp.asarray(m0), s.data)) != float(f(jnp.asarray(m0), other))


# ------------------------------------------------------------------- command line
def _cli(argv, capsys):
    from twsbr_jax.cli.main import main

    try:
        status = main(argv)
    except SystemExit as e:  # argparse's own errors
        status = e.code
    return status, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


@pytest.mark.parametrize("command", [["simulate", "--no-plots"], ["montecarlo", "--samples", "8", "--no-plots"],
                                     ["tune", "--iterations", "1", "--no-plots"], ["reproduce"]])
@pytest.mark.parametrize("flags,needle", [
    (["--hw-param", "delay=-0.004"], "delay=-0.004 must be finite and >= 0"),
    (["--hw-param", "delay=50"], "delay=50 s is longer than the run"),
    (["--hw-param", "encoder_cpr=0"], "encoder_cpr=0.0 must be a whole number of counts per revolution"),
    (["--hw-param", "encoder=3"], "unknown hardware field 'encoder'"),
    (["--hw-param", "tilt_filter_tau=0"], "tilt_filter_tau=0.0 must be finite and > 0"),
    (["--hw-param", "sensor_seed=1.5"], "sensor_seed='1.5' must be an integer"),
    (["--hw-param", "control_rate=300"], "control_rate=300 Hz does not divide"),
    (["--hw-param", "voltage_limit=0"], "voltage_limit=0.0 must be finite and > 0"),
    (["--hardware", "bogus"], "--hardware 'bogus' must be ideal, realistic or FILE.toml"),
])
def test_bad_hardware_flags_exit_2_in_one_line_before_any_work(command, flags, needle, tmp_path, capsys):
    scen = [] if command[0] == "reproduce" else ["--scenario", "setpoint", "--duration", "2"]
    out = tmp_path / "out"
    status, err = _cli([command[0], *scen, *command[1:], *flags, "--out", str(out)], capsys)
    assert status == 2 and len(err) == 1 and needle in err[0], err
    assert not out.exists()  # refused before --out was even created


def test_hardware_toml_file_and_its_unknown_keys(tmp_path):
    f = tmp_path / "hw.toml"
    f.write_text('[hardware]\nprofile = "realistic"\ndelay = 0.002\n')
    hw = hwm.profile(str(f), "nxtway")
    assert hw == hwm.realistic("nxtway").replace(delay=0.002)
    f.write_text("[hardware]\ndelay = 0.002\nencoder = 3\n")
    with pytest.raises(ValueError, match="unknown key 'encoder'"):
        hwm.profile(str(f), "paper")
    f.write_text("[hardware]\ndelay = 0.002\n[other]\nx = 1\n")
    with pytest.raises(ValueError, match="unknown key 'other' beside"):
        hwm.profile(str(f), "paper")


@pytest.mark.slow
def test_realistic_profiles_exist_for_every_preset_and_balance_briefly():
    from twsbr_jax.model.params import PRESETS

    for preset in PRESETS:
        hw = hwm.realistic(preset)
        assert hw.motors and hw.control_rate and hw.delay > 0 and hw.sensors and hw.encoder_cpr
        # Without its sensors every profile balances; with them the default gains keep only the
        # paper robot up (the TWIPR and NXTway-GS fall: docs/hardware.md says why).
        sc = scenario("setpoint", None, 1.0)
        m = simulate(make_setup(Params.preset(preset), sc.reference, duration=sc.duration, alpha0=sc.alpha0,
                                hardware=hw.replace(sensors=False))).metrics
        assert int(m["status"]) == OK, preset
    m = simulate(make_setup(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0,
                            hardware=hwm.realistic("paper"))).metrics
    assert int(m["status"]) == OK


# ------------------------------------------------------------------- Monte Carlo
# Samples of the chunk-size tests: more than two blocks' worth per device at the biggest chunk, so
# that chunk 1024 runs each device's robots as a loop over blocks (programs.ROBOT_BLOCK) while
# chunk 32 runs 16 robots per device in one vector-wide batch.
HW_SAMPLES = 544


@pytest.fixture(scope="module")
def hw_sweeps():
    import sys
    from pathlib import Path

    from twsbr_jax import montecarlo as mc

    sys.path.insert(0, str(Path(__file__).parent))
    from tests_mc_setup import hardware_experiment

    exp = hardware_experiment(0.5)
    return exp, {c: mc.run_sweep(exp, HW_SAMPLES, 5, chunk=c, progress=False) for c in (32, 1024)}


@pytest.mark.slow
def test_hardware_draws_are_bit_identical_across_chunk_sizes(hw_sweeps):
    from twsbr_jax.montecarlo import programs

    exp, runs = hw_sweeps
    a, b = runs[32].samples, runs[1024].samples
    n_dev = runs[32].n_devices
    assert runs[32].chunk // n_dev <= programs.ROBOT_BLOCK < runs[1024].chunk // n_dev and set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # Non-vacuous: the hardware really differs per robot, and so do the motor metrics; the
    # sensors are on, with a gyro bias drawn per robot (and a noise stream per robot).
    assert np.unique(a["hardware_delay"]).size == HW_SAMPLES and np.unique(a["hardware_resistance"]).size == HW_SAMPLES
    hc = exp.cfg.hardware
    assert hc.sensors and hc.encoders and hc.sensor_noise
    assert np.unique(a["hardware_gyro_bias_pitch"]).size == HW_SAMPLES
    assert np.unique(a["hardware_gyro_noise_density"]).size == HW_SAMPLES
    assert np.all(a["hardware_delay"] >= 0) and np.all(a["hardware_delay"] <= 0.005 + 0.004 + 1e-6)
    assert np.unique(a["max_abs_voltage_V"]).size > HW_SAMPLES // 2
    # The delay line holds the longest draw: 5 ms + 4 ms at 200 Hz is under 2 periods: 2 slots.
    assert exp.cfg.hardware.delay_slots == 2


@pytest.mark.slow
def test_tuning_robots_carry_the_monte_carlo_hardware_draws(hw_sweeps):
    """The tuner's robots with hardware spreads (delay, motor constants, gyro bias and noise
    density per robot) are the sweep's, every drawn field bit for bit (test_montecarlo.py has the
    plant-only case and the op-by-op draws that failed it)."""
    from tests_mc_setup import assert_tuning_robots_are_the_sweeps  # on sys.path: the hw_sweeps fixture

    exp, runs = hw_sweeps
    assert_tuning_robots_are_the_sweeps(runs[32].samples, exp.spec, 5, hardware=exp.data.hardware, sensors=True)


def _cpu_has_fma() -> bool:
    import platform
    from pathlib import Path

    info = Path("/proc/cpuinfo")
    return platform.machine().lower() in ("x86_64", "amd64") and info.exists() and " fma" in info.read_text()


def _worker(tmp_path, name, *extra):
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / f"{name}.npz"
    p = subprocess.run([sys.executable, str(Path(__file__).parent / "mc_worker.py"), "--seed", "5", "--duration", "0.5",
                        "--hardware", "--out", str(out), *map(str, extra)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    return np.load(out)


@pytest.mark.slow
@pytest.mark.skipif(not _cpu_has_fma(), reason="needs an x86-64 CPU with FMA (the bits then depend on the code's shape)")
def test_negative_control_without_whole_vectors_the_batch_changes_last_bits(tmp_path):
    """Why the montecarlo programs run whole vectors (programs.py): with XLA:CPU's fused
    multiply-adds and its loop unrolling on (configure()'s flags until 2026-12-22), 8 robots per
    device (half an AVX-512 vector; on an AVX2 host a full vector, and still other bits: AMD Zen 3
    host, 2026-12-22) give other last float32 bits than the same samples at 16 robots per device,
    so the checks of chunk sizes and device counts above can fail. Both sides run in that
    setting here (the chunks above run in the current one). With loop unrolling off, as
    configure() sets it now, the same two runs agreed on the AMD host (all 33 float fields), so
    it is the unrolled loops' code shape, as LLVM contracts FMAs in it, that the blocks guard
    against; the blocks stay for hosts where other code shapes differ. (2048 robots per device
    in one block, past XLA's one-function threshold, used to differ as well: up to 3430 of 4096
    samples. Since a control period's integration steps are a loop of their own they agree
    with blocks of 256, measured over all 2048 samples.) Without FMAs
    (`--xla_cpu_max_isa=AVX`) no batch shape changed a bit (measured before the blocks existed:
    docs/montecarlo.md, "Reproducibility")."""
    unrolling_on = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=20000000"
    whole = _worker(tmp_path, "whole", "--devices", 2, "--samples", 32, "--chunk", 32, f"--xla-flags={unrolling_on}")
    half_vector = _worker(tmp_path, "half", "--devices", 2, "--samples", 32, "--chunk", 16, "--min-local", 8,
                          f"--xla-flags={unrolling_on}")
    keys = [k for k in whole.files if np.issubdtype(whole[k].dtype, np.floating)]
    differ = [k for k in keys if not np.array_equal(half_vector[k], whole[k][:len(half_vector[k])], equal_nan=True)]
    assert differ, "8 robots per device agreed with loop unrolling on: whole vectors are not what makes them agree"


@pytest.mark.slow
def test_hardware_draws_are_bit_identical_with_1_and_2_devices(hw_sweeps, tmp_path):
    _, runs = hw_sweeps
    outs = {d: _worker(tmp_path, f"d{d}", "--devices", d, "--samples", 32, "--chunk", 32) for d in (1, 2)}
    assert int(outs[1]["n_devices"]) == 1 and int(outs[2]["n_devices"]) == 2
    for k in runs[32].samples:
        np.testing.assert_array_equal(outs[1][k], outs[2][k], err_msg=k)
        np.testing.assert_array_equal(outs[1][k], runs[32].samples[k][:32], err_msg=k)


def test_hardware_section_of_the_uncertainty_file_and_its_bad_keys():
    from twsbr_jax.montecarlo import uncertainty as unc

    spec = unc.UncertaintySpec.from_dict({"hardware": {"delay": {"abs": 0.002}, "resistance": 0.1}})
    assert spec.hardware_fields == ("delay", "resistance")
    assert spec.randomized_outputs[-2:] == ("hardware_delay", "hardware_resistance")
    assert spec.max_delay(0.005) == pytest.approx(0.007)
    for bad, msg in (({"encoder": 0.1}, "unknown hardware field 'encoder'"),
                     ({"tilt_filter_tau": 0.1}, "tilt_filter_tau is not drawn per robot"),
                     ({"sensors": 0.1}, "sensors is static"),
                     ({"control_rate": 0.1}, "control_rate is static"),
                     ({"delay": {"abs": 0.1, "width": 2}}, "unknown key")):
        with pytest.raises(ValueError, match=msg):
            unc.UncertaintySpec.from_dict({"hardware": bad})
    # Motor spreads need motors: refused rather than silently doing nothing.
    from twsbr_jax import montecarlo as mc

    with pytest.raises(ValueError, match="has no motors"):
        mc.make_experiment(Params.paper(), duration=0.5, spec=unc.UncertaintySpec.from_dict({"hardware": {"resistance": 0.1}}))
    with pytest.raises(ValueError, match="draws sensor field 'gyro_bias_pitch' but the hardware has no sensors"):
        mc.make_experiment(Params.paper(), duration=0.5,
                           spec=unc.UncertaintySpec.from_dict({"hardware": {"gyro_bias_pitch": {"abs": 0.01}}}))
    # The odometry's residual errors need calibrated odometry (the realistic profiles have it).
    spec = unc.UncertaintySpec.from_dict({"hardware": {"odometry_radius_error": {"abs": 0.005}}})
    uncalibrated = hwm.realistic("paper").replace(calibrated_odometry=False)
    with pytest.raises(ValueError, match="draws odometry field 'odometry_radius_error' but the odometry is not calibrated"):
        mc.make_experiment(Params.paper(), duration=0.5, spec=spec, hardware=uncalibrated)
    assert mc.make_experiment(Params.paper(), duration=0.5, spec=spec, hardware=hwm.realistic("paper"))


@pytest.mark.slow
def test_trajectories_of_hardware_samples_replay_the_drawn_robot(hw_sweeps):
    from twsbr_jax import montecarlo as mc

    exp, runs = hw_sweeps
    trajs = mc.trajectories(exp, 5, [3, mc.NOMINAL], points=50)
    s = runs[32].samples
    assert float(trajs[0]["sampled"]["hardware_delay"]) == float(s["hardware_delay"][3])
    assert float(trajs[0]["sampled"]["hardware_resistance"]) == float(s["hardware_resistance"][3])
    for t in trajs:
        assert np.all(np.isfinite(t["state"])) and "max_abs_voltage_V" in t["metrics"]
    # The centre robot runs the profile's own hardware: another robot than sample 3.
    assert not np.array_equal(trajs[0]["state"], trajs[1]["state"])
