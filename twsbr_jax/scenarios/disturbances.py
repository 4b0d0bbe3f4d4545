"""Disturbances: generalized forces on the plant and noise on the measured state.

One `Disturbance` pytree holds all of them; every number is a leaf, so a Monte Carlo study can
batch amplitudes, phases, push times and noise seeds per sample. Zero values switch a part off.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Disturbance(NamedTuple):
    """Generalized disturbance D1 = [yaw torque N m, forward force N, pitch torque N m].

    Attributes:
        sine_amplitude: (3,) amplitudes of D1 = a sin(2 pi f t + phase).
        sine_frequency: f [Hz].
        sine_phase: phase [rad].
        push_torque: pitch torque of a push [N m] (0: no push).
        push_time: start of the push [s].
        push_duration: its length [s].
        noise_std: (8,) standard deviation of the noise added to the measured state
            [X, Y, theta, s, alpha, omega, v, alpha_dot] (0: exact measurements).
        noise_seed: integer seed of the noise (one stream per control step via fold_in).
    """

    sine_amplitude: tuple = (0.0, 0.0, 0.0)
    sine_frequency: float = 0.5
    sine_phase: float = 0.0
    push_torque: float = 0.0
    push_time: float = 2.0
    push_duration: float = 0.1
    noise_std: tuple = (0.0,) * 8
    noise_seed: int = 0

    def force(self, t):
        """D1 at time t, as three scalars."""
        s = jnp.sin(2 * jnp.pi * self.sine_frequency * t + self.sine_phase)
        on = (t >= self.push_time) & (t < self.push_time + self.push_duration)
        push = jnp.where(on, self.push_torque, 0.0)
        a = self.sine_amplitude
        return a[0] * s, a[1] * s, a[2] * s + push

    def measure(self, x, step):
        """The measured state: x plus seeded Gaussian noise for control step `step`."""
        key = jax.random.fold_in(jax.random.key(self.noise_seed), step)
        # drawn in float32 whatever the dtype, so a float64 replay sees the same noise
        z = jax.random.normal(key, (8,), dtype=jnp.float32).astype(jnp.result_type(x[0]))
        return type(x)(*(xi + self.noise_std[i] * z[i] for i, xi in enumerate(x)))

    @property
    def has_noise(self) -> bool:
        """Static test used to skip noise generation entirely (needs concrete noise_std)."""
        try:
            return any(float(s) != 0.0 for s in self.noise_std)
        except (TypeError, jax.errors.ConcretizationTypeError):
            return True


NONE = Disturbance()

# Named disturbances for the command line and the report.
NAMED = {
    "none": NONE,
    # A slow sinusoidal generalized force on every coordinate, of the order the paper suggests.
    "sine": Disturbance(sine_amplitude=(0.05, 0.5, 0.2), sine_frequency=0.5),
    # A 0.1 s pitch-torque pulse at t = 2 s.
    "push": Disturbance(push_torque=2.0, push_time=2.0, push_duration=0.1),
    # Sensor noise: 1 mm on positions, 1 mrad on angles, 10x that on rates.
    "noise": Disturbance(noise_std=(1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2), noise_seed=0),
}


def named(name: str) -> Disturbance:
    if name not in NAMED:
        raise ValueError(f"unknown disturbance {name!r}; choose one of {sorted(NAMED)}")
    return NAMED[name]
