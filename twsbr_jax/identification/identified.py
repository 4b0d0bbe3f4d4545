"""An `identified.json` as the robot to tune for and to study: `twsbr tune --identified` and
`twsbr montecarlo --identified` (docs/identification.md, "From identification to tuning").

What it becomes:
- the nominal model: every fitted field the fit determined (a finite standard error, not at the
  edge of its range) takes its estimate, both in the robot that is simulated (the centre of the
  sampled robots) and in the controller's model (the paper law's nominal model, the motor model
  that turns torques into volts);
- the uncertainty box: such a field is drawn uniformly within estimate +- STD_MULTIPLE standard
  errors (never wider than +-MAX_RELATIVE of a positive field's estimate); every other uncertain
  field keeps the preset's spread (`--uncertainty`, +-20 % by default).
- A fitted field the fit did not determine (no standard error, a standard error `identify` calls
  too large, or run to the edge of its range) keeps the preset's value and spread: it is listed in
  `Identified.kept`, and the commands say so.
  Fields flagged only for a correlation with another one keep their estimates and marginal boxes:
  the product of the marginal intervals holds the correlated combination the log fixes (and
  robots off it, so the box is conservative).

No jax at import.
"""

from __future__ import annotations

import json
import math
from typing import NamedTuple

from twsbr_jax.identification.fields import FITTABLE

# The box's half-width in standard errors: a uniform box of +-3 sigma holds the truth wherever a
# normal estimate's 99.7 % interval does.
STD_MULTIPLE = 3.0
# A positive field's box is at most +-50 % of its estimate: a wider one would reach masses and
# lengths near zero, robots no log of this one describes (the sampler clips at 1e-3 x anyway).
MAX_RELATIVE = 0.5


class Identified(NamedTuple):
    """What `load_identified` read: path and preset of the file; plant / hardware: field ->
    estimate for the fields it determined; half_widths: field -> half-width of its uniform box
    [the field's unit]; kept: fitted fields left at the preset's value and spread, with why."""

    path: str
    preset: str
    plant: dict
    hardware: dict
    half_widths: dict
    kept: dict

    def apply_plant(self, params):
        """`params` (the preset's Params) with the identified plant fields."""
        return params.replace(**self.plant) if self.plant else params

    def apply_hardware(self, hardware):
        """`hardware` (the run's Hardware) with the identified hardware fields; ValueError naming a
        field the run's hardware does not have (a motor constant without motors, a bias without
        sensors)."""
        from twsbr_jax.model.hardware import MOTOR_FIELDS, SENSOR_FIELDS

        for name in self.hardware:
            if name in SENSOR_FIELDS and not hardware.sensors:
                raise ValueError(f"--identified {self.path!r} holds {name}, but the run's hardware has no sensors "
                                 "(pass the hardware it was identified with, e.g. --hardware realistic)")
            if name in MOTOR_FIELDS and not hardware.motors:
                raise ValueError(f"--identified {self.path!r} holds {name}, but the run's hardware has no DC motors "
                                 "(pass the hardware it was identified with, e.g. --hardware realistic)")
        return hardware.replace(**self.hardware) if self.hardware else hardware

    def uncertainty(self, fraction: float):
        """The `UncertaintySpec` of the box: the preset's +-fraction on the default fields, the
        identified fields' boxes instead where they have one."""
        from twsbr_jax.montecarlo.uncertainty import Spread, UncertaintySpec

        base = dict(UncertaintySpec.default(fraction).params)
        params = {**base, **{n: Spread("uniform", abs=w) for n, w in self.half_widths.items() if n in self.plant}}
        hardware = {n: Spread("uniform", abs=w) for n, w in self.half_widths.items() if n in self.hardware}
        return UncertaintySpec(params=tuple(params.items()), hardware=tuple(hardware.items()))

    def describe(self) -> list[str]:
        """What the run takes from the file, one line per field (printed by tune and montecarlo)."""
        lines = [f"--identified {self.path}: {n} = {v:.6g} +- {self.half_widths[n]:.3g} (uniform box: {STD_MULTIPLE:g} "
                 f"standard errors, at most {MAX_RELATIVE:.0%} of a positive field)" for n, v in {**self.plant, **self.hardware}.items()]
        lines += [f"--identified {self.path}: {n} keeps the preset's value and spread ({why})" for n, why in self.kept.items()]
        return lines

    def to_dict(self) -> dict:
        return {"path": self.path, "std_multiple": STD_MULTIPLE, "max_relative": MAX_RELATIVE,
                "plant": self.plant, "hardware": self.hardware, "half_widths": self.half_widths, "kept": self.kept}


def load_identified(path, preset: str) -> Identified:
    """Read an `identified.json` written by `twsbr identify` for the preset `preset` (its
    `reasons`, field -> why it is not identifiable, decide whether a field was determined);
    ValueError in one line naming the file and what is wrong with it."""
    from twsbr_jax.identification.fit import REASONS
    from twsbr_jax.io import read_text

    where = f"--identified {str(path)!r}"
    try:
        rec = json.loads(read_text(path, "--identified file"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{where} is not JSON: {e}") from None
    need = ("fields", "estimates", "std_errors", "identifiable", "warnings", "preset")
    missing = [k for k in need if not isinstance(rec, dict) or k not in rec]
    if missing:
        raise ValueError(f"{where} has no {missing[0]!r}: it is not an identified.json written by twsbr identify")
    if "reasons" not in rec:
        raise ValueError(f"{where} has no 'reasons': it was written by an earlier twsbr identify; run identify again")
    reasons = rec["reasons"]
    bad = [(k, v) for k, v in (reasons.items() if isinstance(reasons, dict) else [("reasons", reasons)])
           if v not in REASONS]
    if bad:
        raise ValueError(f"{where}: reason {bad[0][1]!r} for {bad[0][0]!r} is not one of {sorted(REASONS)}")
    if rec["preset"] != preset:
        raise ValueError(f"{where} identifies the {rec['preset']!r} preset, but the run's --preset is {preset!r}")
    plant, hardware, widths, kept = {}, {}, {}, {}
    for name in rec["fields"]:
        f = FITTABLE.get(name)
        if f is None:
            raise ValueError(f"{where}: unknown fitted field {name!r}")
        v, s = rec["estimates"].get(name), rec["std_errors"].get(name)
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"{where}: estimate of {name} is {v!r}, not a finite number")
        reason = reasons.get(name)
        if s is None or not (isinstance(s, (int, float)) and math.isfinite(s) and s >= 0) or reason == "uninformed":
            kept[name] = "no standard error: the log does not inform it"
            continue
        if reason == "at_edge":
            kept[name] = "the fit ran to the edge of its range"
            continue
        if reason == "standard_error_too_large":
            kept[name] = "its standard error is too large to use"
            continue
        # "correlated" fields are used: the box of their marginal intervals holds the combination.
        w = STD_MULTIPLE * s
        if f.log:
            w = min(w, MAX_RELATIVE * v)
        (plant if f.owner == "plant" else hardware)[name] = float(v)
        widths[name] = float(w)
    return Identified(str(path), preset, plant, hardware, widths, kept)
