"""Named scenarios: a reference, a duration and a starting tilt, shared by every command."""

from __future__ import annotations

import math
from typing import NamedTuple

from twsbr_jax.scenarios.references import REFERENCE_PARAMS, Excite, Figure8, Line, SetPoint


class Scenario(NamedTuple):
    name: str
    reference: object
    duration: float  # [s]
    alpha0: float  # initial tilt offset from the reference [rad]


# name -> (reference factory, default duration [s], initial tilt [rad], description)
SCENARIOS = {
    "setpoint": (lambda: SetPoint(), 15.0, 0.1, "paper scenario 1: all set values zero from a 0.1 rad tilt"),
    "setpoint-nonzero": (
        lambda: SetPoint(heading=3.14, distance=1.0),
        15.0,
        0.1,
        "paper scenario 2: heading 3.14 rad and 1 m forward, from a 0.1 rad tilt",
    ),
    "figure8": (lambda: Figure8(amplitude=1.0, period=20.0), 40.0, 0.0, "1 m / 20 s figure eight, two laps"),
    "line": (lambda: Line(speed=0.5, heading=0.0), 10.0, 0.0, "straight line at 0.5 m/s"),
    "turn": (lambda: SetPoint(heading=math.pi / 2, blend_time=3.0), 10.0, 0.0, "turn on the spot by 90 degrees"),
    "excite": (lambda: Excite(), 20.0, 0.0,
               "identification motion: back and forth at up to 0.3 m/s while the heading swings at up to 1 rad/s"),
}


def scenario(name: str, ref_params: dict | None = None, duration: float | None = None) -> Scenario:
    """A scenario by name, with reference parameters overridden by `ref_params`.

    Raises ValueError naming an unknown scenario or reference parameter, or a bad value.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}")
    make, dur, alpha0, _ = SCENARIOS[name]
    ref = make()
    ref_params = dict(ref_params or {})
    allowed = REFERENCE_PARAMS[type(ref)]
    for k, v in ref_params.items():
        if k not in allowed:
            raise ValueError(f"unknown reference parameter {k!r} for scenario {name!r}; allowed: {list(allowed)}")
        if not math.isfinite(v):
            raise ValueError(f"reference parameter {k}={v} must be finite")
        if k in ("period", "blend_time", "amplitude") and v <= 0:
            raise ValueError(f"reference parameter {k}={v} must be > 0")
    ref = ref._replace(**ref_params)
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be finite and > 0, got {duration}")
        dur = duration
    return Scenario(name, ref, float(dur), alpha0)
