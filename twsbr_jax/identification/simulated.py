"""A sensor log from a simulated robot: the readings its sensors gave at every control step,
with the noise, quantization and biases of its hardware (what `twsbr simulate --log` writes)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.identification.log import SensorLog, from_simulation
from twsbr_jax.model import sensors
from twsbr_jax.model.integrators import State
from twsbr_jax.sim.setup import Setup


def check_loggable(setup: Setup) -> None:
    """A log needs sensors with encoders (ValueError saying which option gives them)."""
    hwc = setup.config.hardware
    if not hwc.sensors:
        raise ValueError("--log needs the robot's sensors: --hardware realistic, or --hw-param sensors=true")
    if not hwc.encoders:
        raise ValueError("--log needs encoders that count (--hw-param encoder_cpr=N, not none)")
    if setup.config.save_every != 1:
        raise ValueError(f"--log records every control step: --save-every must be 1, got {setup.config.save_every}")


@functools.partial(jax.jit, static_argnums=(0, 1))
def _readings(hwc, control_period, hw, plant, x, x0, k):
    return jax.vmap(lambda xi, ki: sensors.raw_readings(hwc, hw, plant, xi, x0, ki, control_period))(x, k)


def log_readings(setup: Setup, trajectory: dict) -> dict:
    """The raw readings of steps 0 .. steps-1 of a run recorded at every step (`trajectory` from
    `simulate`, save_every = 1): exactly what the rollout's estimator received (the noise is a
    pure function of the robot's sensor_seed and the step)."""
    cfg = setup.config
    st = jnp.asarray(trajectory["state"][: cfg.steps], setup.dtype)
    x = State(*(st[:, i] for i in range(8)))
    k = jnp.arange(cfg.steps, dtype=jnp.int32)
    x0 = State(*(jnp.asarray(v, setup.dtype) for v in setup.data.x0))
    rd = _readings(cfg.hardware, cfg.control_period, setup.data.hardware, setup.data.plant, x, x0, k)
    return {name: np.asarray(v, np.float64) for name, v in rd._asdict().items()}


def simulated_log(setup: Setup, trajectory: dict, truth: bool = True) -> SensorLog:
    """The `SensorLog` of a simulated run (see `log_readings`), with ground truth if asked."""
    check_loggable(setup)
    return from_simulation(trajectory, log_readings(setup, trajectory), truth=truth)
