"""The small experiment shared by test_montecarlo.py, test_hardware.py and their subprocess helper
(mc_worker.py), and the check that the tuner draws the sweep's robots."""

from twsbr_jax import montecarlo as mc
from twsbr_jax.model.params import Params
from twsbr_jax.scenarios.named import scenario


def experiment(duration: float = 1.0, **kw):
    """Set-point balancing from a 0.1 rad tilt, +-20 % on the default fields, float32."""
    sc = scenario("setpoint", None, duration)
    return mc.make_experiment(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0, name="setpoint", **kw)


def hardware_experiment(duration: float = 0.5):
    """The same robots with the paper robot's realistic hardware (with its sensors), its delay,
    motor constants, gyro bias and gyro noise density drawn per robot too (test_hardware.py)."""
    from twsbr_jax.model import hardware as hwm
    from twsbr_jax.montecarlo import uncertainty as unc

    spec = unc.UncertaintySpec.from_dict(
        {"hardware": {"delay": {"abs": 0.004}, "resistance": 0.2, "torque_constant": {"rel": 0.1, "dist": "normal"},
                      "gyro_bias_pitch": {"abs": 0.005}, "gyro_noise_density": 0.3}})
    sc = scenario("setpoint", None, duration)
    return mc.make_experiment(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0, name="setpoint",
                              hardware=hwm.realistic("paper"), spec=spec)


def assert_tuning_robots_are_the_sweeps(sweep: dict, spec, seed: int, hardware=None, sensors: bool = False):
    """Every Params field (and every drawn hardware field) of `tuning.sampling.sample_robots`'
    batch of ids 0..n-1 equals the Monte Carlo sweep's sampled value, bit for bit; the
    comparison's own negative control: one ulp of one robot's field is seen."""
    import numpy as np
    import pytest

    from twsbr_jax.model.params import field_names
    from twsbr_jax.tuning.sampling import sample_robots

    n = len(sweep["sample_id"])
    robots = sample_robots(Params.paper(), spec, seed, np.arange(n), hardware=hardware, sensors=sensors)
    drawn = {f: np.asarray(getattr(robots.plant, f)) for f in field_names()}
    drawn.update({f"hardware_{f}": np.asarray(getattr(robots.hardware, f)) for f in spec.hardware_fields})
    assert np.unique(drawn["body_mass"]).size == n  # non-vacuous: n different robots
    for k, v in drawn.items():
        assert v.shape == (n,) and v.dtype == sweep[k].dtype, k
        np.testing.assert_array_equal(v, sweep[k], err_msg=k)
    off = drawn["body_mass"].copy()
    off[n - 1] = np.nextafter(off[n - 1], np.inf)
    with pytest.raises(AssertionError):
        np.testing.assert_array_equal(off, sweep["body_mass"])
