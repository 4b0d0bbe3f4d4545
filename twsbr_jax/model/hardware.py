"""The hardware description of a robot: the controller's loop rate and delay, and its DC motors.

One user-facing record, `Hardware` (a validated frozen dataclass: what a profile, a TOML file or
`--hw-param` sets), is split by `make_setup` into
- `HardwareConfig` (static, a field of `RolloutConfig`): which elements are on and the length of
  the delay line; part of the compiled program;
- `HardwareData` (a pytree, `SetupData.hardware` for the robot and `SetupData.hardware_nominal`
  for the controller's own model of it): every number, so that the Monte Carlo can draw them per
  robot, vmap batches them and grad differentiates through them.

`ideal()` is the paper's idealization (control at every integration step, no delay, wheel torques
applied as commanded): with it the rollout is the program it was before hardware existed.
`realistic(preset)` is each preset's real robot, values and sources in docs/hardware.md.

The DC motor of each wheel (armature inductance neglected: the electrical time constant L/R is
far below the control period of these robots):

    i = clip((V - Kb N w) / R, -I_max, I_max),    tau_wheel = N Kt i,

with V the applied voltage (clipped at the supply, +-V_max), w the wheel's rate relative to the
body [rad/s], N the gear ratio (motor turns per wheel turn), Kt, Kb, R the motor's torque
constant, back-EMF constant and armature resistance. The torque-speed line of a wheel is thus
tau = N Kt (V - Kb N w) / R, flat at +-N Kt I_max where the driver limits the current.

Sensors (`sensors = True`; the readings in `model.sensors`, the controller's estimator in
`control.estimator`): wheel encoders of `encoder_cpr` counts per wheel revolution, a gyro (pitch
and yaw rate: white noise of density `gyro_noise_density`, a constant bias per robot) and an
accelerometer (white noise of density `accel_noise_density`); the controller then sees only the
estimate of the state. Each robot's noise stream comes from its `sensor_seed`. The odometry
uses the controller's nominal wheel radius and track, or (`calibrated_odometry`, the realistic
profiles) the robot's own as a calibration measured them, with the calibration's residual errors.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from twsbr_jax.model.params import PRESETS

# The numeric fields (leaves of HardwareData), with their units. New fields go at the end: the
# Monte Carlo's random stream of a field is its index here (montecarlo/uncertainty.py).
MOTOR_FIELDS = ("torque_constant", "back_emf_constant", "resistance", "gear_ratio", "voltage_limit", "current_limit")
# The sensors' physics (the plant's: drawn per robot in a study) ...
SENSOR_FIELDS = ("gyro_noise_density", "gyro_bias_pitch", "gyro_bias_yaw", "accel_noise_density")
# ... and the estimator's own parameters (the controller's: read from hardware_nominal).
ESTIMATOR_FIELDS = ("encoder_cpr", "speed_filter_hz", "tilt_filter_tau")
# The residual errors of this robot's odometry calibration (the robot's: drawn per robot; used
# with calibrated_odometry, see `Hardware`).
ODOMETRY_FIELDS = ("odometry_radius_error", "odometry_track_error")
NUMERIC_FIELDS = ("delay",) + MOTOR_FIELDS + SENSOR_FIELDS + ESTIMATOR_FIELDS + ODOMETRY_FIELDS
# The fields a Monte Carlo study may draw per robot (the estimator's parameters are the
# controller's design, the encoder's count a whole number: not drawn).
DRAWABLE_FIELDS = ("delay",) + MOTOR_FIELDS + SENSOR_FIELDS + ODOMETRY_FIELDS
# Validity rule per numeric field: (predicate, words).
_RULES = {
    "delay": (lambda v: math.isfinite(v) and v >= 0, "finite and >= 0"),
    "current_limit": (lambda v: v > 0, "> 0 (inf for none)"),
    "gyro_noise_density": (lambda v: math.isfinite(v) and v >= 0, "finite and >= 0"),
    "accel_noise_density": (lambda v: math.isfinite(v) and v >= 0, "finite and >= 0"),
    "gyro_bias_pitch": (math.isfinite, "finite"),
    "gyro_bias_yaw": (math.isfinite, "finite"),
    "speed_filter_hz": (lambda v: v > 0, "> 0 (inf for no filter)"),
}
# The odometry's relative errors stay within +-ODOMETRY_ERROR_BOUND (the geometry > 0).
ODOMETRY_ERROR_BOUND = 0.5
_RULES.update({name: (lambda v: math.isfinite(v) and abs(v) < ODOMETRY_ERROR_BOUND,
                      f"finite and between -{ODOMETRY_ERROR_BOUND} and {ODOMETRY_ERROR_BOUND}")
               for name in ODOMETRY_FIELDS})
_POSITIVE_RULE = (lambda v: math.isfinite(v) and v > 0, "finite and > 0")
UNITS = {
    "control_rate": "Hz",
    "delay": "s",
    "motors": "-",
    "torque_constant": "N m/A",
    "back_emf_constant": "V s/rad",
    "resistance": "ohm",
    "gear_ratio": "-",
    "voltage_limit": "V",
    "current_limit": "A",
    "sensors": "-",
    "encoder_cpr": "counts/rev",
    "speed_filter_hz": "Hz",
    "gyro_noise_density": "rad/s/sqrt(Hz)",
    "gyro_bias_pitch": "rad/s",
    "gyro_bias_yaw": "rad/s",
    "accel_noise_density": "m/s^2/sqrt(Hz)",
    "tilt_filter_tau": "s",
    "calibrated_odometry": "-",
    "odometry_radius_error": "-",
    "odometry_track_error": "-",
    "sensor_seed": "-",
}
# The switches (true or false).
BOOL_FIELDS = ("motors", "sensors", "calibrated_odometry")
# Fields that take None (`--hw-param NAME=none`, `NAME = "none"` in TOML).
NONE_FIELDS = ("control_rate", "encoder_cpr")


@dataclasses.dataclass(frozen=True)
class Hardware:
    """A robot's hardware (units in `UNITS`; docs/hardware.md).

    control_rate [Hz]: the controller's rate, zero-order hold in between; None: one control
        period per `substeps` integration steps (the default: every integration step). Must
        divide into the integration rate 1/dt.
    delay [s]: measurement-to-actuation delay: the command computed from the measurement at t_k
        acts from t_k + delay to t_{k+1} + delay (whole and fractional control periods; applied
        on the integration grid, so exact when delay is a multiple of dt, else rounded to it).
        Before the first command arrives the wheels get no torque (with motors: the driver's
        outputs are off, no current flows).
    motors: False: the commanded wheel torques act directly (the paper's torque source);
        True: DC motors (the fields below), driven by the voltage the controller computes from
        its torque command through its own (nominal) motor model.
    torque_constant Kt [N m/A], back_emf_constant Kb [V s/rad], resistance R [ohm]: the motor;
    gear_ratio N: motor turns per wheel turn; voltage_limit [V]: the supply (the applied voltage
    is clipped to +-voltage_limit); current_limit [A]: the driver's limit (inf: none).
    sensors: False: the controller measures the true state (or the `noise` disturbance's noisy
        one); True: it sees only the estimate built from the sensors below (docs/hardware.md).
    encoder_cpr [counts/rev]: encoder counts per wheel revolution (a whole number > 0), None:
        exact wheel angles; speed_filter_hz [Hz]: cut-off of the first-order low-pass on the
        wheel rates differenced from the encoder angles (inf: no filter);
    gyro_noise_density [rad/s/sqrt(Hz)]: white noise of the gyro's pitch and yaw rates (std per
        control sample: density * sqrt(control rate)); gyro_bias_pitch, gyro_bias_yaw [rad/s]:
        their constant bias (one per robot); accel_noise_density [m/s^2/sqrt(Hz)]: white noise of
        each accelerometer axis; tilt_filter_tau [s]: the complementary filter's time constant;
    calibrated_odometry: False: the odometry uses the controller's nominal wheel radius r0 and
        half track b0 (a robot whose wheels were never measured); True: the robot's own, as its
        calibration found them: r (1 + odometry_radius_error) and b (1 + odometry_track_error),
        the errors being what the calibration left (relative, per robot; 0: exact).
    sensor_seed: the robot's noise stream (an integer in [0, 2^32)); the Monte Carlo draws one
        per sample.
    """

    control_rate: float | None = None
    delay: float = 0.0
    motors: bool = False
    torque_constant: float = 0.317
    back_emf_constant: float = 0.468
    resistance: float = 6.69
    gear_ratio: float = 1.0
    voltage_limit: float = 8.0
    current_limit: float = math.inf
    sensors: bool = False
    encoder_cpr: float | None = None
    speed_filter_hz: float = math.inf
    gyro_noise_density: float = 0.0
    gyro_bias_pitch: float = 0.0
    gyro_bias_yaw: float = 0.0
    accel_noise_density: float = 0.0
    tilt_filter_tau: float = 0.5
    calibrated_odometry: bool = False
    odometry_radius_error: float = 0.0
    odometry_track_error: float = 0.0
    sensor_seed: int = 0

    def __post_init__(self):
        if self.control_rate is not None:
            r = self.control_rate
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not (math.isfinite(r) and r > 0):
                raise ValueError(f"hardware control_rate={r!r} must be a finite number of Hz > 0")
            object.__setattr__(self, "control_rate", float(r))
        for name in BOOL_FIELDS:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"hardware {name}={getattr(self, name)!r} must be true or false")
        cpr = self.encoder_cpr
        if cpr is not None:
            if (isinstance(cpr, bool) or not isinstance(cpr, (int, float)) or not math.isfinite(cpr) or cpr < 1
                    or cpr != int(cpr)):
                raise ValueError(f"hardware encoder_cpr={cpr!r} must be a whole number of counts per revolution "
                                 ">= 1 (none: exact wheel angles)")
            object.__setattr__(self, "encoder_cpr", float(cpr))
        seed = self.sensor_seed
        if isinstance(seed, float) and seed.is_integer():
            seed = int(seed)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
            raise ValueError(f"hardware sensor_seed={self.sensor_seed!r} must be an integer in [0, 2^32)")
        object.__setattr__(self, "sensor_seed", seed)
        for name in NUMERIC_FIELDS:
            if name == "encoder_cpr":
                continue
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"hardware {name}={v!r} must be a number [{UNITS[name]}]")
            v = float(v)
            ok, rule = _RULES.get(name, _POSITIVE_RULE)
            if not ok(v):
                raise ValueError(f"hardware {name}={v!r} must be {rule} [{UNITS[name]}]")
            object.__setattr__(self, name, v)

    def replace(self, **changes) -> "Hardware":
        """A copy with some fields changed (validated); unknown fields raise naming them."""
        unknown = sorted(set(changes) - set(FIELDS))
        if unknown:
            raise ValueError(f"unknown hardware field {unknown[0]!r}; fields are {list(FIELDS)}")
        return dataclasses.replace(self, **changes)

    @property
    def is_ideal(self) -> bool:
        return self.control_rate is None and self.delay == 0.0 and not self.motors and not self.sensors

    def data(self) -> "HardwareData":
        """The numbers (encoder_cpr None: 0.0, unused: `HardwareConfig.encoders` is then off;
        sensor_seed as a uint32 array)."""
        values = {n: getattr(self, n) for n in NUMERIC_FIELDS}
        values["encoder_cpr"] = 0.0 if self.encoder_cpr is None else self.encoder_cpr
        return HardwareData(**values, sensor_seed=np.uint32(self.sensor_seed))

    def config(self, delay_slots: int, sensor_noise: bool = False) -> "HardwareConfig":
        """The static part, with a delay line of `delay_slots` periods; `sensor_noise` also
        switches the sensor noise on (a study that draws a noise density from 0)."""
        noisy = self.gyro_noise_density > 0 or self.accel_noise_density > 0 or sensor_noise
        return HardwareConfig(delay_slots=delay_slots, motors=self.motors, sensors=self.sensors,
                              encoders=self.sensors and self.encoder_cpr is not None,
                              sensor_noise=self.sensors and noisy,
                              calibrated_odometry=self.sensors and self.calibrated_odometry)

    def to_dict(self) -> dict:
        return {n: getattr(self, n) for n in FIELDS}


FIELDS = tuple(f.name for f in dataclasses.fields(Hardware))


class HardwareData(NamedTuple):
    """The numbers of a `Hardware` (a pytree: each leaf may be batched per robot)."""

    delay: Any
    torque_constant: Any
    back_emf_constant: Any
    resistance: Any
    gear_ratio: Any
    voltage_limit: Any
    current_limit: Any
    gyro_noise_density: Any
    gyro_bias_pitch: Any
    gyro_bias_yaw: Any
    accel_noise_density: Any
    encoder_cpr: Any
    speed_filter_hz: Any
    tilt_filter_tau: Any
    odometry_radius_error: Any
    odometry_track_error: Any
    sensor_seed: Any  # uint32: not cast to the simulation dtype, never differentiated


@dataclasses.dataclass(frozen=True)
class HardwareConfig:
    """The static part of the hardware (a field of `RolloutConfig`).

    delay_slots: length of the delay line in control periods (0: no delay line: every command
        acts at once); a delay of up to delay_slots periods minus one integration step is exact
        (longer ones are clipped there). motors: DC motors on (see `Hardware`). sensors: the
        controller sees the estimator's state; encoders: the wheel angles are quantized (else
        exact); sensor_noise: the gyro and accelerometer noise is drawn (skipped when False);
        calibrated_odometry: the odometry uses the robot's calibrated geometry (see `Hardware`).
    """

    delay_slots: int = 0
    motors: bool = False
    sensors: bool = False
    encoders: bool = False
    sensor_noise: bool = False
    calibrated_odometry: bool = False

    def __post_init__(self):
        if not (isinstance(self.delay_slots, int) and self.delay_slots >= 0):
            raise ValueError(f"delay_slots must be an integer >= 0, got {self.delay_slots!r}")
        if (self.encoders or self.sensor_noise or self.calibrated_odometry) and not self.sensors:
            raise ValueError("encoders, sensor_noise and calibrated_odometry need sensors = True")

    @property
    def is_ideal(self) -> bool:
        return self.delay_slots == 0 and not self.motors and not self.sensors


def delay_slots(max_delay: float, control_period: float, dt: float) -> int:
    """Delay-line length (control periods) that holds a delay of up to `max_delay` seconds."""
    if max_delay <= 0:
        return 0
    n = int(round(max_delay / dt))  # the delay in integration steps
    substeps = int(round(control_period / dt))
    return n // substeps + 1


def substeps_for(control_rate: float | None, dt: float, substeps: int) -> int:
    """Integration steps per control period for a control rate [Hz] (None: `substeps`); a
    ValueError naming the values when the rate does not divide into 1/dt."""
    if control_rate is None:
        return substeps
    n = 1.0 / (control_rate * dt)
    k = int(round(n))
    if k < 1 or abs(n - k) > 1e-6 * k:
        raise ValueError(f"hardware control_rate={control_rate:g} Hz does not divide into the integration rate "
                         f"1/dt = {1 / dt:g} Hz (needs a whole number of integration steps per control period)")
    if substeps not in (1, k):
        raise ValueError(f"substeps={substeps} contradicts hardware control_rate={control_rate:g} Hz at dt={dt:g} s")
    return k


def check_run(hw: Hardware, duration: float, dt: float, substeps: int = 1) -> int:
    """The checks of a hardware against a run (ValueError naming the value); returns the
    integration steps per control period."""
    substeps = substeps_for(hw.control_rate, dt, substeps)
    if hw.delay > duration:
        raise ValueError(f"hardware delay={hw.delay:g} s is longer than the run ({duration:g} s)")
    n_delay = hw.delay / dt
    if abs(n_delay - round(n_delay)) > 1e-6 * max(1.0, n_delay):
        raise ValueError(f"hardware delay={hw.delay:g} s is not a whole number of integration steps (dt = {dt:g} s)")
    return substeps


# ------------------------------------------------------------------ the motor
def wheel_rates(r, b, omega, v, alpha_dot):
    """(right, left) wheel rates relative to the body [rad/s]: what the motors turn at."""
    return (v + b * omega) / r - alpha_dot, (v - b * omega) / r - alpha_dot


def current_demand(hw: HardwareData, volts, w):
    """Armature current [A] that applied voltage `volts` [V] drives at wheel rate `w` [rad/s]
    (steady state: inductance neglected) before the driver's current limit."""
    return (volts - hw.back_emf_constant * hw.gear_ratio * w) / hw.resistance


def motor_current(hw: HardwareData, volts, w):
    """Armature current [A] at applied voltage `volts` [V] and wheel rate `w` [rad/s], clipped at
    the driver's current limit (see `current_demand`)."""
    return jnp.clip(current_demand(hw, volts, w), -hw.current_limit, hw.current_limit)


def motor_torque(hw: HardwareData, volts, w):
    """Wheel torque [N m] of one motor: N Kt i (see `motor_current`)."""
    return hw.gear_ratio * hw.torque_constant * motor_current(hw, volts, w)


def applied_voltage(hw: HardwareData, volts):
    """The voltage the supply can give: clipped at +-voltage_limit."""
    return jnp.clip(volts, -hw.voltage_limit, hw.voltage_limit)


def voltage_demand(hw_nominal: HardwareData, tau, w):
    """The voltage [V] the controller's own (nominal) motor model asks for to make wheel torque
    `tau` [N m] at measured wheel rate `w`: V = R tau / (N Kt) + Kb N w, before any limit."""
    n = hw_nominal.gear_ratio
    return hw_nominal.resistance * tau / (n * hw_nominal.torque_constant) + hw_nominal.back_emf_constant * n * w


def torque_to_voltage(hw_nominal: HardwareData, tau, w):
    """The controller's voltage command [V]: `voltage_demand` clipped at the nominal supply."""
    return applied_voltage(hw_nominal, voltage_demand(hw_nominal, tau, w))


# ----------------------------------------------------------------- profiles
def ideal() -> Hardware:
    """The paper's idealization: control at every integration step, no delay, torque source."""
    return Hardware()


def realistic(preset: str) -> Hardware:
    """The real robot of a preset (values and their sources: docs/hardware.md)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {list(PRESETS)}")
    return REALISTIC[preset]


# The IMU of the TWIPR and paper robots: an MPU-6050 (its datasheet, PS-MPU-6000A-00 rev. 3.4:
# rate noise spectral density 0.005 deg/s/sqrt(Hz), accelerometer 400 ug/sqrt(Hz)).
MPU6050_GYRO_DENSITY = math.radians(0.005)  # rad/s/sqrt(Hz)
MPU6050_ACCEL_DENSITY = 400e-6 * 9.80665  # m/s^2/sqrt(Hz)
# The NXTway-GS's HiTechnic gyro reads whole deg/s (about 0.92 deg/s per ADC count): taken as
# uniform quantization noise, std 0.92 / sqrt(12) deg/s per 250 Hz sample, i.e. that / sqrt(250 Hz).
HITECHNIC_GYRO_DENSITY = math.radians(0.92 / math.sqrt(12)) / math.sqrt(250.0)  # rad/s/sqrt(Hz)

# Every realistic profile has calibrated odometry (assumption): a robot one builds has its wheel
# radius and track measured (a caliper, or a drive-and-turn calibration), while its masses,
# inertias and friction stay the +-20 % unknowns the robust controller is for. The residuals are
# 0 here; a study gives them a spread ([hardware] odometry_radius_error = { abs = 0.005 }).
REALISTIC = {
    # NXTway-GS (Yamamoto, "NXTway-GS Model-Based Design", 2008): 4 ms loop, NXT motor constants
    # (Kt 0.317 N m/A, Kb 0.468 V s/rad, R 6.69 ohm, constants at the output shaft: N = 1);
    # supply 8 V (assumed: six AA cells under load); delay 1 ms and no current limit beyond V/R
    # (assumptions). Sensors: the NXT encoders' 360 counts/rev (published, same document), the
    # HiTechnic gyro (noise from its resolution, above; 0.01 rad/s residual bias after its start-up
    # offset calibration: assumption); the robot has no accelerometer, so one of the MPU-6050's
    # noise is assumed for the complementary filter; filters 10 Hz and 0.5 s (assumptions).
    "nxtway": Hardware(control_rate=250.0, delay=0.001, motors=True, torque_constant=0.317, back_emf_constant=0.468,
                       resistance=6.69, gear_ratio=1.0, voltage_limit=8.0, current_limit=math.inf,
                       sensors=True, encoder_cpr=360, speed_filter_hz=10.0, gyro_noise_density=HITECHNIC_GYRO_DENSITY,
                       gyro_bias_pitch=0.01, gyro_bias_yaw=0.01, accel_noise_density=MPU6050_ACCEL_DENSITY,
                       tilt_filter_tau=0.5, calibrated_odometry=True),
    # TWIPR: no published motor data found; assumed geared DC motors on a 4S lithium pack
    # (14.8 V), 100 Hz loop, one period of delay (docs/hardware.md lists each assumption).
    # Sensors (assumptions): 11-pulse Hall encoders in quadrature behind the 30:1 gear (1320
    # counts/rev), an MPU-6050 with 0.005 rad/s residual bias, filters 10 Hz and 0.5 s.
    "twipr": Hardware(control_rate=100.0, delay=0.01, motors=True, torque_constant=0.02, back_emf_constant=0.02,
                      resistance=2.0, gear_ratio=30.0, voltage_limit=14.8, current_limit=3.0,
                      sensors=True, encoder_cpr=1320, speed_filter_hz=10.0, gyro_noise_density=MPU6050_GYRO_DENSITY,
                      gyro_bias_pitch=0.005, gyro_bias_yaw=0.005, accel_noise_density=MPU6050_ACCEL_DENSITY,
                      tilt_filter_tau=0.5, calibrated_odometry=True),
    # The paper's robot: the paper gives no hardware; assumed 200 Hz loop, one period of delay,
    # geared 12 V DC motors with a 5 A driver limit; sensors as the TWIPR's, speed filter 20 Hz.
    "paper": Hardware(control_rate=200.0, delay=0.005, motors=True, torque_constant=0.03, back_emf_constant=0.03,
                      resistance=2.0, gear_ratio=30.0, voltage_limit=12.0, current_limit=5.0,
                      sensors=True, encoder_cpr=1320, speed_filter_hz=20.0, gyro_noise_density=MPU6050_GYRO_DENSITY,
                      gyro_bias_pitch=0.005, gyro_bias_yaw=0.005, accel_noise_density=MPU6050_ACCEL_DENSITY,
                      tilt_filter_tau=0.5, calibrated_odometry=True),
}


def profile(spec: str, preset: str) -> Hardware:
    """`--hardware`: 'ideal', 'realistic' (of `preset`) or a TOML file (see `load_hardware`)."""
    if spec == "ideal":
        return ideal()
    if spec == "realistic":
        return realistic(preset)
    if spec.endswith(".toml"):
        return load_hardware(spec, preset)
    raise ValueError(f"--hardware {spec!r} must be ideal, realistic or FILE.toml")


def from_dict(d: dict, base: Hardware | None = None, where: str = "hardware") -> Hardware:
    """`base` (default ideal) with the fields of `d` (a TOML table); unknown keys raise."""
    base = ideal() if base is None else base
    if not isinstance(d, dict):
        raise ValueError(f"[{where}] must be a table, got {d!r}")
    unknown = sorted(set(d) - set(FIELDS) - {"profile"})
    if unknown:
        raise ValueError(f"[{where}]: unknown key {unknown[0]!r}; allowed: {['profile', *FIELDS]}")
    # TOML has no null: "none" stands for None where a field takes it.
    none = {k: None for k, v in d.items() if k in NONE_FIELDS and isinstance(v, str) and v.lower() == "none"}
    return base.replace(**{**{k: v for k, v in d.items() if k != "profile"}, **none})


def load_hardware(path, preset: str) -> Hardware:
    """A hardware TOML file: a `[hardware]` table (or top-level keys) of `Hardware` fields,
    optionally `profile = "realistic"` to start from the preset's real robot (else ideal)."""
    import tomllib

    try:
        with open(path, "rb") as f:
            d = tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"hardware file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"hardware file {str(path)!r} is not valid TOML: {e}") from None
    table = d["hardware"] if "hardware" in d else d
    try:
        if "hardware" in d and len(d) > 1:
            raise ValueError(f"unknown key {sorted(set(d) - {'hardware'})[0]!r} beside [hardware]")
        start = table.get("profile", "ideal") if isinstance(table, dict) else "ideal"
        if start not in ("ideal", "realistic"):
            raise ValueError(f"profile = {start!r} must be 'ideal' or 'realistic'")
        return from_dict(table, ideal() if start == "ideal" else realistic(preset))
    except ValueError as e:
        raise ValueError(f"hardware file {str(path)!r}: {e}") from None


def parse_value(name: str, text: str):
    """The value of `--hw-param NAME=VALUE` (numbers; 'none' for control_rate and encoder_cpr;
    true/false/1/0 for motors, sensors and calibrated_odometry; an integer for sensor_seed)."""
    if name not in FIELDS:
        raise ValueError(f"--hw-param: unknown hardware field {name!r}; fields are {list(FIELDS)}")
    t = text.strip().lower()
    if name in BOOL_FIELDS:
        if t in ("true", "1", "yes", "on"):
            return True
        if t in ("false", "0", "no", "off"):
            return False
        raise ValueError(f"--hw-param {name}={text!r} must be true or false")
    if name in NONE_FIELDS and t == "none":
        return None
    if name == "sensor_seed":
        try:
            return int(t)
        except ValueError:
            raise ValueError(f"--hw-param sensor_seed={text!r} must be an integer in [0, 2^32)") from None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"--hw-param {name}={text!r}: {text!r} is not a number") from None
