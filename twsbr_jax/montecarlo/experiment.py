"""A Monte Carlo experiment: a Setup (the centre robot and everything else about the run) plus
the uncertainty specification, and how one sample is drawn and simulated.

Sample i is drawn from `fold_in(key(seed), i)` (see `uncertainty`) and simulated on its own, so
its metrics do not depend on the sample count, the chunk size or the device count.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.model import hardware as hwm
from twsbr_jax.model.params import Params, field_names
from twsbr_jax.montecarlo import uncertainty as unc
from twsbr_jax.sim.scan import rollout, summarize
from twsbr_jax.sim.setup import RolloutConfig, Setup, SetupData, make_setup

# Fixed size of the per-sample override table (poisoning, what-if studies): a fixed shape keeps
# one compiled program whether or not overrides are used.
MAX_OVERRIDES = 16


@dataclasses.dataclass(frozen=True)
class Experiment:
    """Everything a sweep needs but the seed and the sample ids.

    Attributes:
        setup: the centre robot's run (metrics only, save_every = 0), its disturbance already the
            spec's base disturbance; the controller keeps its own nominal model.
        spec: the uncertainty specification.
    """

    setup: Setup
    spec: unc.UncertaintySpec

    @property
    def cfg(self) -> RolloutConfig:
        return self.setup.config

    @property
    def dtype(self):
        return self.setup.dtype

    @property
    def name(self) -> str:
        return self.setup.name

    @property
    def data(self) -> SetupData:
        """The numeric inputs of the compiled programs, as host numpy leaves."""
        return jax.tree.map(np.asarray, self.setup.data)

    @property
    def robot_steps(self) -> int:
        """Integration steps per robot."""
        return self.cfg.steps * self.cfg.substeps


def make_experiment(setup: Setup | Params | None = None, reference=None, *,
                    spec: unc.UncertaintySpec | None = None, **options) -> Experiment:
    """An Experiment from a Setup, or from `make_setup`'s arguments (`plant, reference,
    nominal=..., duration=..., ...`); `spec` says what is uncertain (default
    `UncertaintySpec.default(0.2)`)."""
    spec = unc.UncertaintySpec.default(0.2) if spec is None else spec
    if not isinstance(setup, Setup):
        setup = make_setup(setup, reference, **options)
    elif reference is not None or options:
        raise TypeError("make_experiment(setup, spec=...) takes no further options: change the Setup instead")
    base = spec.base_disturbance(setup.data.disturbance)
    setup = setup.with_config(save_every=0, sensor_noise=base.has_noise)
    setup = with_hardware_spreads(setup, spec)
    return Experiment(setup._replace(data=setup.data._replace(disturbance=base)), spec)


def with_hardware_spreads(setup: Setup, spec: unc.UncertaintySpec) -> Setup:
    """`setup` ready for the spec's hardware draws (ValueError naming a field the hardware lacks):
    the sensor noise switched on when a noise density is drawn, the delay line long enough for
    the longest delay a draw can give. Unchanged when the spec draws no hardware field (shared
    with the tuner's sampled robots, `tuning.problem`)."""
    if not spec.hardware:
        return setup
    hw, cfg = setup.data.hardware, setup.config
    if hw is None:
        raise ValueError("the uncertainty spec draws hardware fields but the setup has no hardware (make_setup)")
    motor = [n for n in spec.hardware_fields if n in hwm.MOTOR_FIELDS]
    sensor = [n for n in spec.hardware_fields if n in hwm.SENSOR_FIELDS]
    if sensor and not cfg.hardware.sensors:
        raise ValueError(f"the uncertainty spec draws sensor field {sensor[0]!r} but the hardware has no sensors "
                         "(use --hardware realistic or --hw-param sensors=true)")
    if any(n.endswith("noise_density") for n in sensor) and not cfg.hardware.sensor_noise:
        # Noise drawn from a noiseless profile: the program must draw the noise.
        setup = setup.with_config(hardware=dataclasses.replace(cfg.hardware, sensor_noise=True))
        cfg = setup.config
    odometry = [n for n in spec.hardware_fields if n in hwm.ODOMETRY_FIELDS]
    if odometry and not cfg.hardware.calibrated_odometry:
        raise ValueError(f"the uncertainty spec draws odometry field {odometry[0]!r} but the odometry is not "
                         "calibrated (use --hardware realistic or --hw-param calibrated_odometry=true)")
    if motor and not cfg.hardware.motors:
        raise ValueError(f"the uncertainty spec draws motor field {motor[0]!r} but the hardware has no motors "
                         "(use --hardware realistic or --hw-param motors=true)")
    # The delay line must hold the longest delay a draw can give.
    slots = hwm.delay_slots(spec.max_delay(float(hw.delay)), cfg.control_period, cfg.dt)
    if slots > cfg.hardware.delay_slots:
        setup = setup.with_config(hardware=dataclasses.replace(cfg.hardware, delay_slots=slots))
    return setup


def override_table(overrides: dict | None, dtype) -> tuple:
    """{sample_id: {field: value}} as the fixed-size table the programs take.

    Lets a caller force parameter values on chosen samples (e.g. inject a NaN or a negative mass
    to check that one bad sample is contained) without recompiling.
    """
    names = field_names()
    rows = []
    for sid, changes in (overrides or {}).items():
        if not (isinstance(sid, (int, np.integer)) and 0 <= sid < 2**31):
            raise ValueError(f"override sample id {sid!r} must be an integer in [0, 2^31)")
        for field, value in changes.items():
            if field not in names:
                raise ValueError(f"override field {field!r} is not a Params field; fields are {list(names)}")
            rows.append((int(sid), names.index(field), float(value)))
    if len(rows) > MAX_OVERRIDES:
        raise ValueError(f"at most {MAX_OVERRIDES} overrides per sweep, got {len(rows)}")
    ids = np.full(MAX_OVERRIDES, -1, np.int32)
    fields = np.zeros(MAX_OVERRIDES, np.int32)
    vals = np.zeros(MAX_OVERRIDES, np.dtype(dtype))
    for k, (sid, f, v) in enumerate(rows):
        ids[k], fields[k], vals[k] = sid, f, v
    return ids, fields, vals


def _apply_overrides(p: Params, sample_id, table) -> Params:
    ids, fields, vals = table
    hit = ids == sample_id
    changes = {}
    for j, name in enumerate(field_names()):
        sel = hit & (fields == j)
        v = getattr(p, name)
        # Only samples that are hit see a different value; the sum over the table is exact there.
        changes[name] = jnp.where(jnp.any(sel), jnp.sum(jnp.where(sel, vals, 0.0)).astype(v.dtype), v)
    return _with_fields(p, changes)


def _with_fields(p: Params, changes: dict) -> Params:
    """p with some leaves replaced, without validation (values may be tracers or invalid)."""
    leaves = {n: changes.get(n, getattr(p, n)) for n in field_names()}
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(p), [leaves[n] for n in field_names()])


def draw(exp: Experiment, data: SetupData, seed, sample_id, table) -> unc.Sample:
    """Sample `sample_id` of `seed`: its plant, disturbance and initial state (overrides applied)."""
    s = unc.sample_one(exp.spec, unc.sample_key(seed, sample_id), data.plant, data.disturbance, data.x0, data.hardware,
                       sensors=exp.cfg.hardware.sensors)
    return s._replace(params=_apply_overrides(s.params, sample_id, table))


def sample_data(data: SetupData, s: unc.Sample) -> SetupData:
    """The run of one drawn sample."""
    return data._replace(plant=s.params, disturbance=s.disturbance, x0=s.x0, hardware=s.hardware)


def one_metrics(exp: Experiment, data: SetupData, seed, sample_id, table):
    """(metrics, sampled values) of one sample: what a sweep computes per sample."""
    s = draw(exp, data, seed, sample_id, table)
    final, _ = rollout(exp.cfg, sample_data(data, s))
    return summarize(exp.cfg, data.reference, final), unc.sampled_outputs(s)
