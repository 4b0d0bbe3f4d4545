"""twsbr-jax: a differentiable JAX simulator of a two-wheeled self-balancing robot and of the
robust nominal-model controller of Cuong & Co (2024).

`import twsbr_jax` changes no global state and imports nothing heavy: the names below are
loaded from their modules on first use. Call `twsbr_jax.configure()` before jax is imported to
get one XLA host device per usable core and the XLA:CPU settings this project is tuned for (the
command line does it for you). docs/architecture.md maps the modules.
"""

from twsbr_jax.host import configure

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "twsbr_jax.model.params": ("Params", "PRESETS", "field_names", "validity_mask", "unchecked"),
    "twsbr_jax.model.dynamics": ("accelerations", "mass_matrix", "coriolis_matrix", "gravity_vector",
                                 "bias_forces", "input_matrix", "friction_forces", "energy"),
    "twsbr_jax.model.contact": ("ContactForces", "contact_forces_of", "friction_ratios"),
    "twsbr_jax.model.integrators": ("State", "rk4", "semi_implicit_euler", "state_derivative"),
    "twsbr_jax.scenarios.references": ("SetPoint", "Figure8", "Line", "Excite", "Turn", "lean_angle", "RefSample"),
    "twsbr_jax.scenarios.disturbances": ("Disturbance",),
    "twsbr_jax.scenarios.named": ("scenario", "SCENARIOS"),
    "twsbr_jax.control.protocol": ("Controller", "ControlOut"),
    "twsbr_jax.control.gains": ("Gains", "critical_c", "sigma_gain", "check_gains", "load_gains", "save_gains"),
    "twsbr_jax.control.paper": ("PaperController", "ControllerParams", "make_controller"),
    "twsbr_jax.control.lqr": ("LQRController", "LQRParams", "lqr_gain", "upright_linearization"),
    "twsbr_jax.sim.setup": ("Setup", "SetupData", "RolloutConfig", "make_setup", "initial_state"),
    "twsbr_jax.sim.scan": ("rollout", "summarize", "Record"),
    "twsbr_jax.sim.status": ("OK", "FELL", "NONFINITE", "INVALID", "LIFTOFF", "SLIP", "STATUS_NAMES"),
    "twsbr_jax.sim.simulate": ("simulate", "SimResult"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = ["configure", *_WHERE]


def __getattr__(name):
    import importlib

    if name not in _WHERE:
        raise AttributeError(f"module 'twsbr_jax' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
