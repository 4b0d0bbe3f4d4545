"""The fields `identify` can fit: where each lives (the plant's `Params` or its `Hardware`), the
coordinate the fit moves it in, and how far the fit may take it before the result is refused.

Positive physical constants are fitted in log space: a step of the solver is then a relative
change, the field can never cross zero, and its standard error in log space is its relative
standard error. Signed or possibly-zero fields (gyro biases, viscous friction that may be 0) are
fitted as they are, with a scale that says what "huge" means for their standard error. No jax.
"""

from __future__ import annotations

import math
from typing import NamedTuple

# The log-space fit may move a field at most this factor from its start value. A mass or length
# off by 10x is not a robot the preset describes: it is a log in other units (counts read as
# radians, degrees as radians) or a log of another robot; the fit then reports the field by name
# instead of returning a number (docs/identification.md, "Units that do not fit").
MAX_FACTOR = 10.0


class FitField(NamedTuple):
    """name: the Params or Hardware field; owner: 'plant' or 'hardware'; log: fitted in log
    space (positive fields) or linearly; unit: its SI unit; scale: for linear fields, the
    standard error [unit] above which it is reported as not identifiable (unused for log fields: a relative
    standard error above `HUGE_RELATIVE`); bound: for linear fields, |value| allowed [unit];
    lower: for linear fields, the smallest allowed value (None: none)."""

    name: str
    owner: str
    log: bool
    unit: str
    scale: float = 0.0
    bound: float = math.inf
    lower: float | None = None


# A relative standard error above 50 %: the data say the field lies somewhere within a factor
# of two or more, which no tuning can use as a nominal value.
HUGE_RELATIVE = 0.5

_PLANT = [
    ("body_mass", "kg"), ("wheel_mass", "kg"), ("wheel_radius", "m"), ("track", "m"), ("com_height", "m"),
    ("body_inertia_roll", "kg m^2"), ("body_inertia_pitch", "kg m^2"), ("body_inertia_yaw", "kg m^2"),
    ("wheel_inertia_axle", "kg m^2"), ("wheel_inertia_diameter", "kg m^2"),
]
_MOTOR = [("torque_constant", "N m/A"), ("back_emf_constant", "V s/rad"), ("resistance", "ohm")]

FITTABLE = {
    **{n: FitField(n, "plant", True, u) for n, u in _PLANT},
    # Viscous friction may be 0 (the presets have none): fitted linearly, kept >= 0. 1e-3 N m s/rad
    # is a fifth of a typical small geared motor's viscous friction; a std error above it means
    # the log cannot tell friction from none.
    "motor_friction": FitField("motor_friction", "plant", False, "N m s/rad", scale=1e-3, bound=1.0, lower=0.0),
    **{n: FitField(n, "hardware", True, u) for n, u in _MOTOR},
    # A MEMS gyro's uncalibrated bias is up to ~0.35 rad/s (MPU-6050: +-20 deg/s); 0.01 rad/s is
    # twice the profiles' residual bias after calibration: a std error above it identifies nothing.
    "gyro_bias_pitch": FitField("gyro_bias_pitch", "hardware", False, "rad/s", scale=0.01, bound=0.5),
    "gyro_bias_yaw": FitField("gyro_bias_yaw", "hardware", False, "rad/s", scale=0.01, bound=0.5),
}

# Fields a user may ask for that cannot be fitted here, and why (the error names the field).
NOT_FITTABLE = {
    "delay": "the delay is a whole number of integration steps in the simulator (not differentiable); "
             "compare a few candidate delays with --hw-param delay=... instead",
    "gravity": "gravity is known (set it with --param gravity=...)",
    "torque_limit": "a saturation limit has no gradient while unsaturated",
    "gear_ratio": "the gear ratio is known from the gearbox and only scales the motor constants",
    "encoder_cpr": "the encoder's counts per revolution are a whole number from its datasheet",
}


# For a field a log did not identify: the motion that would (the excitation hint `identify`
# prints and writes). `twsbr simulate --scenario excite` drives both kinds at once.
_TURNING = "turning, with yaw accelerations of both signs"
_ACCELERATING = "driving forward and backward with accelerations at several frequencies"
EXCITATION = {
    **{n: _ACCELERATING for n in ("body_mass", "wheel_mass", "wheel_radius", "com_height", "body_inertia_pitch",
                                  "wheel_inertia_axle", "motor_friction", "torque_constant", "back_emf_constant",
                                  "resistance", "gyro_bias_pitch")},
    **{n: _TURNING for n in ("track", "body_inertia_yaw", "wheel_inertia_diameter", "gyro_bias_yaw")},
    "body_inertia_roll": "turning while driving (the roll inertia acts through the lean in turns)",
}


def excitation_hint(name: str, scenario: str = "") -> str:
    """One line: what motion identifies `name`, and the scenario that provides it (`scenario`:
    the log's; an excite log gets the advice to make it longer or stronger instead)."""
    if scenario == "excite":
        return (f"{name}: {EXCITATION[name]} identifies it; this excite log was not enough: log longer, or "
                "stronger (--ref-param speed=... turn_rate=...), or fit fewer fields")
    return (f"{name}: a log of {EXCITATION[name]} would identify it: try `twsbr simulate --scenario excite` "
            "(or drive the robot so) and identify from that log")


def parse_fit(text: str, motors: bool) -> tuple[FitField, ...]:
    """`--fit FIELD,...` as FitFields (ValueError naming a bad, repeated or unavailable field)."""
    names = [n.strip() for n in text.split(",")]
    if not names or any(not n for n in names):
        raise ValueError(f"--fit {text!r} must be a comma-separated list of fields, e.g. body_mass,com_height")
    out = []
    for n in names:
        if n in NOT_FITTABLE:
            raise ValueError(f"--fit {n}: cannot be fitted: {NOT_FITTABLE[n]}")
        if n not in FITTABLE:
            raise ValueError(f"--fit {n}: unknown field; fittable fields are {sorted(FITTABLE)}")
        if n in (f.name for f in out):
            raise ValueError(f"--fit {n}: named twice")
        f = FITTABLE[n]
        if f.owner == "hardware" and f.name in dict(_MOTOR) and not motors:
            raise ValueError(f"--fit {n}: the hardware has no DC motors (--hw-param motors=true, or --hardware realistic)")
        out.append(f)
    return tuple(out)


def to_coordinate(f: FitField, value: float) -> float:
    """The fit's coordinate of a field's value (log for log fields)."""
    if f.log:
        if not value > 0:
            raise ValueError(f"--fit {f.name}: its start value {value!r} {f.unit} must be > 0 to be fitted in log space")
        return math.log(value)
    return float(value)
