"""Uncertainty specification and per-sample sampling for Monte Carlo studies.

A study draws, for every sample id, one uncertain robot: plant parameters spread around the
plant (the controller keeps its nominal model), optionally randomized disturbances (sine
amplitude, frequency and phase, push size, time and duration, sensor-noise level and seed) and
a randomized initial state.

Reproducibility contract: sample `i` of seed `s` uses the key `fold_in(key(s), i)` and nothing
else, and each uncertain quantity folds in its own fixed stream number, so sample `i` is the same
robot whatever the sample count, the chunk size, the device count, and whatever other quantities
are uncertain.

Spec (`UncertaintySpec`, hashable: it is part of the compiled program):

- params: per Params field a `Spread`: `value = nominal * (1 + rel * z) + abs * z` with
  z ~ U(-1, 1) ("uniform": rel is the relative half-width) or z ~ N(0, 1) ("normal": rel is the
  relative standard deviation), then clipped to valid values: a field that must be > 0 is kept
  >= `POSITIVE_FLOOR` x its nominal, a field that must be >= 0 is kept >= 0. An infinite nominal
  (no torque limit) stays infinite.
- disturbance: uniform ranges (lo, hi) for the scalar disturbance fields, and scale ranges for
  the sine amplitude vector and the sensor-noise std vector of the base disturbance.
- initial: per State field an absolute `Spread` added to the nominal initial state.
- hardware: per drawable hardware field (`model.hardware.DRAWABLE_FIELDS`: delay, the motor
  constants, the supply and current limits, the gyro's and accelerometer's noise densities, the
  gyro's biases and the odometry calibration's residual errors) a `Spread` around the run's
  hardware, clipped like a positive parameter (delay and noise densities: kept >= 0; biases: not
  clipped; odometry errors: kept within +-0.5; an infinite current limit stays infinite). The
  controller keeps its nominal hardware model. The loop rate, whether there are motors or
  sensors, and the estimator's parameters are not drawn. With sensors, every sample
  also gets its own sensor-noise seed (`sensor_seed`).

`--uncertainty 0.2` is `UncertaintySpec.default(0.2)`: +-20 % uniform on masses, inertias,
lengths and motor friction (not on gravity or the torque limit). A TOML file gives anything
finer (`load_spec`); see `TOML_EXAMPLE`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.model import hardware as hwm
from twsbr_jax.scenarios.disturbances import Disturbance
from twsbr_jax.model.integrators import State
from twsbr_jax.model.params import BODY_INERTIAS, WHEEL_INERTIAS, Params, field_names, inertia_bounds, unchecked
from twsbr_jax.model.params import _NON_NEGATIVE, _POSITIVE

DISTRIBUTIONS = ("uniform", "normal")

MASSES = ("body_mass", "wheel_mass")
INERTIAS = (
    "body_inertia_roll",
    "body_inertia_pitch",
    "body_inertia_yaw",
    "wheel_inertia_axle",
    "wheel_inertia_diameter",
)
LENGTHS = ("wheel_radius", "track", "com_height")
FRICTION = ("motor_friction",)
DEFAULT_FIELDS = MASSES + INERTIAS + LENGTHS + FRICTION

# A clipped positive parameter stays at least this fraction of its nominal: a robot with a
# 0.1 %-scale wheel is not a robot, and 0 would be invalid.
POSITIVE_FLOOR = 1e-3

# Scalar disturbance fields that can take a uniform range (lo, hi), and the vector fields that
# take a scale range on the base disturbance's vector.
DIST_RANGES = ("sine_frequency", "sine_phase", "push_torque", "push_time", "push_duration")
DIST_SCALES = ("sine_amplitude_scale", "noise_scale")

# Stream numbers folded into a sample's key, fixed forever (changing one changes every draw of
# that quantity). Params fields use their index in field_names().
_STREAM_DIST = {name: 100 + i for i, name in enumerate(DIST_RANGES + DIST_SCALES)}
_STREAM_NOISE_SEED = 150
_STREAM_INITIAL = {name: 200 + i for i, name in enumerate(State._fields)}
# The hardware fields' streams (400 + index): apart from the Params fields' (their index), the
# disturbance's and initial state's, and the inertia redraws' (300 + group).
_STREAM_HARDWARE = {name: 400 + i for i, name in enumerate(hwm.NUMERIC_FIELDS)}
# A sample's sensor-noise seed (`HardwareData.sensor_seed`), drawn when the run has sensors.
_STREAM_SENSOR_SEED = 450
# Redraws of a robot whose inertias no rigid body has (see `_possible_inertias`): try k of group g
# folds in _STREAM_REDRAW + g, then k, then the field's index.
_STREAM_REDRAW = 300
# Tries per group before the fallback projection: at +-20 % on the paper preset (on the wheel's
# bound) half the first draws are impossible, so 2^-32 of the samples would need the fallback.
MAX_REDRAWS = 32
INERTIA_GROUPS = (WHEEL_INERTIAS, BODY_INERTIAS)

TOML_EXAMPLE = """\
# twsbr montecarlo --uncertainty-file spec.toml
uncertainty = 0.2                  # optional: +-20 % uniform on the default fields (else --uncertainty)

[params]                           # override or add fields (0 removes one)
body_mass = 0.3                    # +-30 % uniform
com_height = { rel = 0.1, dist = "normal" }   # 10 % standard deviation, clipped to > 0
motor_friction = { abs = 1e-3 }    # +-1e-3 N m s/rad around the nominal (clipped to >= 0)

[disturbance]                      # randomizes the --disturbance base; absent: as the base
push_torque = [-3.0, 3.0]          # N m, uniform
push_time = [1.0, 4.0]             # s
push_duration = 0.1                # a single number is a fixed value
sine_amplitude = [0.05, 0.5, 0.2]  # fixed base vector ...
sine_amplitude_scale = [0.0, 1.0]  # ... scaled per sample by U(0, 1)
sine_phase = [0.0, 6.283185]       # rad
noise_std = [1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2]   # sensor noise, per state entry
noise_scale = [0.5, 2.0]

[initial]                          # absolute spreads added to the initial state
alpha = 0.05                       # rad, +-0.05 uniform
alpha_dot = { abs = 0.1, dist = "normal" }

[hardware]                         # spreads around the --hardware profile (docs/hardware.md)
delay = { abs = 0.002 }            # s, +-2 ms uniform around the profile's delay (clipped to >= 0)
# resistance = 0.1                 # +-10 % uniform: motor fields need motors (--hardware realistic)
# torque_constant = { rel = 0.05, dist = "normal" }
# gyro_bias_pitch = { abs = 0.01 } # rad/s, +-0.01 around the profile's bias: sensor fields need sensors
# odometry_radius_error = { abs = 0.005 }  # +-0.5 % left by the wheel calibration (calibrated_odometry)
"""


@dataclasses.dataclass(frozen=True)
class Spread:
    """One uncertain scalar: value = center * (1 + rel * z) + abs * z.

    dist: "uniform" (z ~ U(-1, 1)) or "normal" (z ~ N(0, 1)); rel: relative half-width or std
    (params only); abs: absolute half-width or std, in the quantity's unit.
    """

    dist: str = "uniform"
    rel: float = 0.0
    abs: float = 0.0

    def __post_init__(self):
        if self.dist not in DISTRIBUTIONS:
            raise ValueError(f"unknown distribution {self.dist!r}; choose one of {list(DISTRIBUTIONS)}")
        for name in ("rel", "abs"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"spread {name}={v!r} must be a finite number >= 0")
        if self.rel >= 1.0:
            # uniform: masses down to (1 - rel) x nominal, i.e. zero or negative; normal: a
            # standard deviation of the whole value. Clipping would hide it: refused everywhere.
            raise ValueError(f"relative spread rel={self.rel!r} must be < 1 (100 %): it makes masses zero or negative")
        object.__setattr__(self, "rel", float(self.rel))
        object.__setattr__(self, "abs", float(self.abs))

    @property
    def is_zero(self) -> bool:
        return self.rel == 0.0 and self.abs == 0.0


def _range(name, v) -> tuple[float, float]:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = (v, v)
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v)):
        raise ValueError(f"disturbance {name} must be a number or a range [lo, hi], got {v!r}")
    lo, hi = float(v[0]), float(v[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"disturbance {name} range [{lo}, {hi}] must be finite with lo <= hi")
    return lo, hi


@dataclasses.dataclass(frozen=True)
class UncertaintySpec:
    """What is uncertain in a study (hashable; see the module docstring).

    Attributes:
        params: ((field, Spread), ...) over Params fields.
        disturbance_ranges: ((field, (lo, hi)), ...) uniform draws of scalar Disturbance fields,
            or scale ranges "sine_amplitude_scale" / "noise_scale" of the base vectors.
        disturbance_base: ((field, value), ...) fixed replacements of the base disturbance
            (vectors as tuples) applied before randomization.
        initial: ((State field, Spread), ...) absolute spreads on the initial state.
        hardware: ((numeric hardware field, Spread), ...) around the run's hardware.
    """

    params: tuple = ()
    disturbance_ranges: tuple = ()
    disturbance_base: tuple = ()
    initial: tuple = ()
    hardware: tuple = ()

    def __post_init__(self):
        pf = set(field_names())
        for name, sp in self.params:
            if name not in pf:
                raise ValueError(f"unknown Params field {name!r} in the uncertainty spec; fields are {list(field_names())}")
            if not isinstance(sp, Spread):
                raise ValueError(f"spread of {name!r} must be a Spread, got {sp!r}")
        for name, _ in self.disturbance_ranges:
            if name not in DIST_RANGES + DIST_SCALES:
                raise ValueError(
                    f"unknown disturbance range {name!r}; allowed: {list(DIST_RANGES + DIST_SCALES)}"
                )
        for name, sp in self.initial:
            if name not in State._fields:
                raise ValueError(f"unknown initial-state field {name!r}; fields are {list(State._fields)}")
            if sp.rel:
                raise ValueError(f"initial {name}: only absolute spreads (abs=) make sense for a state")
        for name, sp in self.hardware:
            if name in ("control_rate",) + hwm.BOOL_FIELDS:
                raise ValueError(f"hardware {name} is static (part of the compiled program): it cannot be drawn per robot")
            if name in hwm.ESTIMATOR_FIELDS or name == "sensor_seed":
                raise ValueError(f"hardware {name} is not drawn per robot (the estimator's parameters are the "
                                 "controller's; every sample draws its own sensor_seed)")
            if name not in hwm.DRAWABLE_FIELDS:
                raise ValueError(f"unknown hardware field {name!r} in the uncertainty spec; fields are "
                                 f"{list(hwm.DRAWABLE_FIELDS)}")
            if not isinstance(sp, Spread):
                raise ValueError(f"spread of hardware {name!r} must be a Spread, got {sp!r}")
        object.__setattr__(self, "hardware", tuple(sorted((n, s) for n, s in self.hardware if not s.is_zero)))
        object.__setattr__(self, "params", tuple(sorted((n, s) for n, s in self.params if not s.is_zero)))
        object.__setattr__(self, "initial", tuple(sorted((n, s) for n, s in self.initial if not s.is_zero)))
        object.__setattr__(self, "disturbance_ranges", tuple(sorted(self.disturbance_ranges)))
        object.__setattr__(self, "disturbance_base", tuple(sorted(self.disturbance_base)))

    # ------------------------------------------------------------- constructors
    @classmethod
    def default(cls, fraction: float = 0.2) -> "UncertaintySpec":
        """+-fraction uniform (relative) on masses, inertias, lengths and motor friction."""
        if not (isinstance(fraction, (int, float)) and math.isfinite(fraction) and fraction >= 0):
            raise ValueError(f"uncertainty fraction {fraction!r} must be a finite number >= 0")
        return cls(params=tuple((f, Spread("uniform", rel=float(fraction))) for f in DEFAULT_FIELDS))

    @classmethod
    def from_dict(cls, d: dict, fraction: float = 0.2) -> "UncertaintySpec":
        """From the TOML structure (see TOML_EXAMPLE); `fraction` is the default spread unless
        the dict sets `uncertainty`."""
        d = dict(d)
        extra = set(d) - {"uncertainty", "params", "disturbance", "initial", "hardware"}
        if extra:
            raise ValueError(f"unknown uncertainty-file key(s) {sorted(extra)}; allowed: uncertainty, params, disturbance, "
                             "initial, hardware")
        fraction = d.get("uncertainty", fraction)
        if isinstance(fraction, bool) or not isinstance(fraction, (int, float)):
            raise ValueError(f"uncertainty = {fraction!r} must be a number")
        params = dict(cls.default(float(fraction)).params)
        for name, v in _table(d, "params").items():
            params[name] = _spread(f"params.{name}", v)
        ranges, base = {}, {}
        for name, v in _table(d, "disturbance").items():
            if name in DIST_RANGES + DIST_SCALES:
                lo, hi = _range(name, v)
                if name in DIST_RANGES and lo == hi:
                    base[name] = lo
                else:
                    ranges[name] = (lo, hi)
                if name in ("push_duration", "sine_frequency") and lo < 0:
                    raise ValueError(f"disturbance {name} must be >= 0, got {lo}")
                if name in DIST_SCALES and lo < 0:
                    raise ValueError(f"disturbance {name} must be >= 0, got {lo}")
            elif name in ("sine_amplitude", "noise_std"):
                n = 3 if name == "sine_amplitude" else 8
                if not (isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) for x in v)):
                    raise ValueError(f"disturbance {name} must be a list of {n} numbers, got {v!r}")
                if name == "noise_std" and any(x < 0 for x in v):
                    raise ValueError(f"disturbance noise_std must be >= 0, got {v!r}")
                base[name] = tuple(float(x) for x in v)
            else:
                raise ValueError(
                    f"unknown disturbance key {name!r}; allowed: "
                    f"{list(DIST_RANGES + DIST_SCALES + ('sine_amplitude', 'noise_std'))}"
                )
        initial = {}
        for name, v in _table(d, "initial").items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                v = {"abs": v}
            initial[name] = _spread(f"initial.{name}", v)
        hardware = {name: _spread(f"hardware.{name}", v) for name, v in _table(d, "hardware").items()}
        return cls(
            params=tuple(params.items()),
            disturbance_ranges=tuple(ranges.items()),
            disturbance_base=tuple(base.items()),
            initial=tuple(initial.items()),
            hardware=tuple(hardware.items()),
        )

    # ---------------------------------------------------------------- queries
    @property
    def param_fields(self) -> tuple[str, ...]:
        """Params fields that are uncertain (sorted)."""
        return tuple(n for n, _ in self.params)

    def base_disturbance(self, base: Disturbance) -> Disturbance:
        """The base disturbance with the spec's fixed replacements."""
        return base._replace(**dict(self.disturbance_base)) if self.disturbance_base else base

    @property
    def randomized_outputs(self) -> tuple[str, ...]:
        """Names of the non-Params sampled quantities reported per sample."""
        return tuple(f"disturbance_{n}" for n, _ in self.disturbance_ranges) + tuple(
            f"initial_{n}" for n, _ in self.initial
        ) + tuple(f"hardware_{n}" for n, _ in self.hardware)

    @property
    def hardware_fields(self) -> tuple[str, ...]:
        """Hardware fields that are drawn per robot (sorted)."""
        return tuple(n for n, _ in self.hardware)

    def max_delay(self, delay: float) -> float:
        """The largest delay [s] a draw can give around `delay`: the delay line's length. A normal
        spread is cut at 4 standard deviations (the scan clips a longer draw to the line)."""
        sp = dict(self.hardware).get("delay")
        if sp is None:
            return delay
        k = 1.0 if sp.dist == "uniform" else 4.0
        return delay * (1 + k * sp.rel) + k * sp.abs

    def to_dict(self) -> dict:
        return {
            "params": {n: dataclasses.asdict(s) for n, s in self.params},
            "disturbance_ranges": {n: list(r) for n, r in self.disturbance_ranges},
            "disturbance_base": {n: (list(v) if isinstance(v, tuple) else v) for n, v in self.disturbance_base},
            "initial": {n: dataclasses.asdict(s) for n, s in self.initial},
            "hardware": {n: dataclasses.asdict(s) for n, s in self.hardware},
        }


def _table(d, key) -> dict:
    t = d.get(key, {})
    if not isinstance(t, dict):
        raise ValueError(f"[{key}] must be a table, got {t!r}")
    return t


def _spread(where: str, v) -> Spread:
    if isinstance(v, bool):
        raise ValueError(f"{where} = {v!r} must be a number or a table {{rel=, abs=, dist=}}")
    if isinstance(v, (int, float)):
        return Spread("uniform", rel=float(v))
    if not isinstance(v, dict):
        raise ValueError(f"{where} = {v!r} must be a number or a table {{rel=, abs=, dist=}}")
    extra = set(v) - {"rel", "abs", "dist"}
    if extra:
        raise ValueError(f"{where}: unknown key(s) {sorted(extra)}; allowed: rel, abs, dist")
    try:
        return Spread(v.get("dist", "uniform"), rel=v.get("rel", 0.0), abs=v.get("abs", 0.0))
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def load_spec(path, fraction: float = 0.2) -> UncertaintySpec:
    """Read a TOML uncertainty file (see TOML_EXAMPLE). Raises ValueError naming the problem."""
    from twsbr_jax.io import read_text

    try:
        d = tomllib.loads(read_text(path, "uncertainty file"))
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"uncertainty file {str(path)!r} is not valid TOML: {e}") from None
    try:
        return UncertaintySpec.from_dict(d, fraction)
    except ValueError as e:
        raise ValueError(f"uncertainty file {str(path)!r}: {e}") from None


# ------------------------------------------------------------------ sampling
class Sample(NamedTuple):
    """One sampled robot: plant Params, Disturbance and initial State (scalar leaves), and
    `drawn`: the randomized non-Params quantities by name (`UncertaintySpec.randomized_outputs`:
    disturbance_<field> values, scale factors for the *_scale ranges, initial_<field> offsets,
    hardware_<field> values); hardware: the robot's `HardwareData` (None: the run has none)."""

    params: Params
    disturbance: Disturbance
    x0: State
    drawn: dict
    hardware: Any = None
    redraws: jax.Array = 0  # int32: impossible inertia draws replaced (`_possible_inertias`)


def sensor_seed(key):
    """The sensor-noise seed (uint32) of the sample whose key is `key`: `HardwareData.sensor_seed`
    of a Monte Carlo sample. A tuner that gives training robot i the seed
    `sensor_seed(sample_key(seed, i))` gives it the noise of Monte Carlo sample i, fixed across
    iterations (common random numbers)."""
    return jax.random.bits(jax.random.fold_in(key, _STREAM_SENSOR_SEED), (), jnp.uint32)


def sample_key(seed, sample_id):
    """The key of one sample: fold_in(key(seed), sample_id). seed: uint32 scalar."""
    return jax.random.fold_in(jax.random.key(jnp.asarray(seed, jnp.uint32)), jnp.asarray(sample_id, jnp.uint32))


# Every draw is made in float32 and then cast to the simulation dtype: jax.random's float64
# draws use other bits of the key, so drawing in the simulation dtype would make sample i of a
# float32 study a different robot from sample i replayed (or validated) in float64.
DRAW_DTYPE = jnp.float32


def _z(key, dist, dtype):
    if dist == "uniform":
        z = jax.random.uniform(key, (), DRAW_DTYPE, -1.0, 1.0)
    else:
        z = jax.random.normal(key, (), DRAW_DTYPE)
    return z.astype(dtype)


def _spread_value(key, sp: Spread, center, dtype):
    z = _z(key, sp.dist, dtype)
    return center * (1 + sp.rel * z) + sp.abs * z


def sample_one(spec: UncertaintySpec, key, plant: Params, disturbance: Disturbance, x0: State,
               hardware=None, sensors: bool = False) -> Sample:
    """Draw one robot from the key of its sample (pure; vmap over keys).

    plant, disturbance, x0, hardware (a `HardwareData` or None): the centres (scalar leaves of
    the simulation dtype); disturbance is the base after `spec.base_disturbance`. The noise seed
    of a sample is drawn from its key, and so is its sensor seed when `sensors` (static: the
    run has sensors, `HardwareConfig.sensors`).
    """
    dtype = jnp.result_type(x0[0])
    names = field_names()
    centre = {n: getattr(plant, n) for n in names}
    fields = dict(centre)
    for name, sp in spec.params:
        fields[name] = _param_value(key, name, sp, jnp.asarray(centre[name], dtype), dtype)
    fields, redraws = _possible_inertias(spec, key, centre, fields, dtype)
    params = unchecked(**fields, body_reaction=plant.body_reaction)

    d = disturbance
    changes, drawn = {}, {}
    for name, (lo, hi) in spec.disturbance_ranges:
        u = jax.random.uniform(jax.random.fold_in(key, _STREAM_DIST[name]), (), DRAW_DTYPE, lo, hi).astype(dtype)
        drawn[f"disturbance_{name}"] = u
        if name == "sine_amplitude_scale":
            changes["sine_amplitude"] = tuple(a * u for a in d.sine_amplitude)
        elif name == "noise_scale":
            changes["noise_std"] = tuple(s * u for s in d.noise_std)
        else:
            changes[name] = u
    seed = jax.random.bits(jax.random.fold_in(key, _STREAM_NOISE_SEED), (), jnp.uint32)
    changes["noise_seed"] = seed
    d = d._replace(**changes)

    x = dict(x0._asdict())
    for name, sp in spec.initial:
        dx = _spread_value(jax.random.fold_in(key, _STREAM_INITIAL[name]), sp, 0.0, dtype)
        drawn[f"initial_{name}"] = dx
        x[name] = x[name] + dx

    # A run without hardware numbers (a hand-made SetupData) draws none; make_experiment refuses
    # such a run for a spec with hardware spreads.
    if hardware is not None and spec.hardware:
        hw = dict(hardware._asdict())
        for name, sp in spec.hardware:
            center = jnp.asarray(hw[name], dtype)
            v = clip_hardware(name, _spread_value(jax.random.fold_in(key, _STREAM_HARDWARE[name]), sp, center, dtype),
                              center)
            drawn[f"hardware_{name}"] = v
            hw[name] = v
        hardware = type(hardware)(**hw)
    if hardware is not None and sensors:
        hardware = hardware._replace(sensor_seed=sensor_seed(key))
    return Sample(params, d, State(**x), drawn, hardware, redraws)


def _param_value(key, name, sp: Spread, center, dtype):
    """One Params field's draw from `key` (its stream: the field's index), clipped to valid."""
    return clip_param(name, _spread_value(jax.random.fold_in(key, field_names().index(name)), sp, center, dtype), center)


def clip_param(name: str, v, center):
    """A Params field's value `v` (spread around `center`) clipped to valid values: the sampler's
    rule, shared with the worst-case search (`montecarlo.worstcase`)."""
    if name in _POSITIVE:
        return jnp.maximum(v, POSITIVE_FLOOR * center)
    if name in _NON_NEGATIVE:
        return jnp.maximum(v, 0.0)
    # torque_limit: > 0, may be inf (inf * (1 + rel z) is inf unless z hits -1/rel)
    return jnp.where(jnp.isfinite(center), jnp.maximum(v, POSITIVE_FLOOR * center), center)


def clip_hardware(name: str, v, center):
    """A hardware field's value `v` (spread around `center`) clipped to valid values (delay and
    noise densities >= 0, biases of either sign, odometry errors within +-0.5, the others > 0; an
    infinite current limit stays infinite)."""
    if name in ("delay", "gyro_noise_density", "accel_noise_density"):
        return jnp.maximum(v, 0.0)
    if name in ("gyro_bias_pitch", "gyro_bias_yaw"):
        return v  # a bias of either sign
    if name in hwm.ODOMETRY_FIELDS:
        # A relative error of either sign, the geometry kept > 0.
        return jnp.clip(v, -hwm.ODOMETRY_ERROR_BOUND, hwm.ODOMETRY_ERROR_BOUND)
    return jnp.where(jnp.isfinite(center), jnp.maximum(v, POSITIVE_FLOOR * center), center)


def _possible_inertias(spec: UncertaintySpec, key, centre: dict, fields: dict, dtype):
    """Only robots that exist: (fields, redraws) with the inertias redrawn where they break the
    rigid-body bounds (`model.params.inertia_bounds`: wheel Iw <= 2 Iwd, body triangle).

    Each group (the wheel's two inertias, the body's three) is drawn again, all of its uncertain
    fields together, from streams of its own, until it meets its bound; the first draw that does
    is kept. So the group's distribution is the spread's distribution conditioned on a possible
    robot (rejection sampling), and a sample whose first draw was possible is the same robot as
    before this rule existed. After MAX_REDRAWS impossible draws (2^-32 of the samples at the
    default spread) the first draw is projected onto the bound instead (Iwd raised to Iw / 2, or
    the body's largest inertia lowered to the sum of the other two). `redraws` (int32) counts the
    impossible draws of both groups (MAX_REDRAWS for a projected group).
    """
    uncertain = dict(spec.params)
    redraws = jnp.zeros((), jnp.int32)
    for g, group in enumerate(INERTIA_GROUPS):
        drawn = [n for n in group if n in uncertain]
        if not drawn:
            continue  # a fixed group is the centre's, which Params validated

        def attempt(k, group=group, drawn=drawn, g=g):
            kk = jax.random.fold_in(jax.random.fold_in(key, _STREAM_REDRAW + g), k)
            return {n: _param_value(kk, n, uncertain[n], jnp.asarray(centre[n], dtype), dtype) for n in drawn}

        tries = jax.vmap(attempt)(jnp.arange(1, MAX_REDRAWS, dtype=jnp.uint32))
        cand = {n: jnp.concatenate([fields[n][None], tries[n]]) if n in drawn else
                jnp.broadcast_to(jnp.asarray(fields[n], dtype), (MAX_REDRAWS,)) for n in group}
        ok = _group_ok(group, cand)
        first = jnp.argmax(ok).astype(jnp.int32)  # 0 when none is possible: the fallback below
        found = jnp.any(ok)
        chosen = {n: cand[n][first] for n in group}
        projected = project_inertias(group, {n: cand[n][0] for n in group})
        for n in drawn:
            fields[n] = jnp.where(found, chosen[n], projected[n])
        redraws = redraws + jnp.where(found, first, MAX_REDRAWS)
    return fields, redraws


def _group_ok(group, v: dict):
    wheel_or_body = inertia_bounds(
        v.get("wheel_inertia_axle", 0.0), v.get("wheel_inertia_diameter", 0.0),
        v.get("body_inertia_roll", 0.0), v.get("body_inertia_pitch", 0.0), v.get("body_inertia_yaw", 0.0))
    return wheel_or_body[0] if group == WHEEL_INERTIAS else wheel_or_body[1]


def project_inertias(group, v: dict) -> dict:
    """The nearest point on the group's bound, moving one inertia (the fallback of the redraws)."""
    if group == WHEEL_INERTIAS:
        iw, iwd = v["wheel_inertia_axle"], v["wheel_inertia_diameter"]
        return {"wheel_inertia_axle": iw, "wheel_inertia_diameter": jnp.maximum(iwd, iw / 2)}
    out = dict(v)
    for n in group:  # at most one principal inertia can exceed the sum of the other two
        rest = [v[m] for m in group if m != n]
        out[n] = jnp.minimum(v[n], rest[0] + rest[1])
    return out


def sampled_outputs(s: Sample) -> dict:
    """The per-sample values reported with the metrics: every Params field by name, the
    randomized disturbance and initial-state quantities, and `inertia_redraws` (the impossible
    inertia draws the sample replaced, 0 for most)."""
    return {**{n: getattr(s.params, n) for n in field_names()}, **s.drawn,
            "inertia_redraws": jnp.asarray(s.redraws, jnp.int32)}


def centres(spec: UncertaintySpec, hardware=None) -> dict:
    """The centre of each randomized non-Params output: the middle of a disturbance range, 0 for
    an initial-state offset, the run's value for a hardware field (`hardware`: its
    `HardwareData`) (the reference point of the |deviation| rank correlation)."""
    out = {f"disturbance_{n}": (lo + hi) / 2 for n, (lo, hi) in spec.disturbance_ranges}
    out.update({f"initial_{n}": 0.0 for n, _ in spec.initial})
    if hardware is not None:
        out.update({f"hardware_{n}": float(getattr(hardware, n)) for n, _ in spec.hardware})
    return out
