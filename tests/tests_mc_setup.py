"""The small experiment shared by test_montecarlo.py and its subprocess helper (mc_worker.py)."""

from twsbr_jax import montecarlo as mc
from twsbr_jax.model.params import Params
from twsbr_jax.scenarios.named import scenario


def experiment(duration: float = 1.0, **kw):
    """Set-point balancing from a 0.1 rad tilt, +-20 % on the default fields, float32."""
    sc = scenario("setpoint", None, duration)
    return mc.make_experiment(Params.paper(), sc.reference, duration=sc.duration, alpha0=sc.alpha0, name="setpoint", **kw)
