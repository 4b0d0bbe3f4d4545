"""Uncertain plant batches for the robust objectives.

Sample `i` of seed `s` is drawn from `fold_in(key(s), i)` (the Monte Carlo convention), so a
training batch of N robots is ids 0..N-1 and the held-out validation batch is ids
VALIDATION_OFFSET + 0..M-1 of the same seed: disjoint by construction, and the same robots
whatever N or M.

The robots come from the Monte Carlo specification itself, an `UncertaintySpec` (by default
`UncertaintySpec.default(frac)`: +-frac uniform on masses, inertias, lengths and motor friction;
`twsbr tune --identified` gives the identified box) and `sample_one`, so a tuned robot
and a Monte Carlo robot with the same seed and id are the same robot, measurement-noise stream
included: when the run has measurement noise, each robot keeps the noise seed its sample id
draws. The noise is then a common random number: a training robot sees the same noise at every
iteration (the optimiser compares gains, not noise draws), and the held-out robots, other ids,
see other noise.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import twsbr_jax as tw
from twsbr_jax.montecarlo import uncertainty as unc
from twsbr_jax.sim.setup import cast_floats

VALIDATION_OFFSET = 1_000_000
# The corners' noise streams: the noise seeds of sample ids CORNER_OFFSET + j, apart from the
# random training ids (0..) and the held-out ones (VALIDATION_OFFSET + ..).
CORNER_OFFSET = 2_000_000

# The uncertain fields, in the order of the corner design's columns.
_FIELDS = unc.DEFAULT_FIELDS


class Robots(NamedTuple):
    """A batch of robots (a leading batch axis on every leaf)."""

    plant: tw.Params
    noise_seed: Any = None  # (N,) uint32: each robot's measurement-noise seed; None: the run's own
    sensor_seed: Any = None  # (N,) uint32: each robot's sensor-noise seed (hardware with sensors); None: the run's own
    hardware: Any = None  # HardwareData with (N,) leaves: each robot's drawn hardware (spreads on hardware fields); None: the run's


def as_spec(spread) -> unc.UncertaintySpec:
    """An `UncertaintySpec`, or a float: the default spec's +-fraction on masses, inertias, lengths
    and motor friction."""
    return spread if isinstance(spread, unc.UncertaintySpec) else unc.UncertaintySpec.default(spread)


def sample_robots(plant: tw.Params, spread, seed: int, ids, dtype=jnp.float32, noise: bool = False,
                  sensors: bool = False, hardware=None) -> Robots:
    """One uncertain robot per sample id.

    Args:
        plant: the centre of the distribution (the nominal robot).
        spread: an `UncertaintySpec` (its params and hardware spreads are drawn), or a float: the
            relative half-width of the default uniform spread (0.2 = +-20 %).
        seed: the study's seed; ids: sample ids (a concrete int array: the draws run in blocks
            of DRAW_BLOCK ids, so this is not called inside a trace).
        dtype: float dtype of the leaves.
        noise: whether the run has measurement noise: then each robot gets its sample's noise
            seed (else `noise_seed` is None and nothing per robot is added to the program).
        sensors: whether the run's hardware has sensors: then each robot gets its sample's
            sensor seed (`uncertainty.sensor_seed`), else `sensor_seed` is None.
        hardware: the run's `HardwareData` (the centre of hardware spreads); needed when the
            spec has any, then each robot carries its drawn `hardware`.
    """
    ids = np.asarray(ids, np.uint32).reshape(-1)
    spec = as_spec(spread)
    if spec.hardware and hardware is None:
        raise ValueError(f"hardware spreads {list(spec.hardware_fields)} need the run's hardware")
    plant_c = cast_floats(plant, dtype)
    hw_c = cast_floats(hardware, dtype) if spec.hardware else None
    # Fixed blocks of ids (the last one padded with repeats of its first id, dropped after): one
    # compiled draw for every batch size, where drawing op by op compiled some eighty single
    # operations for each new batch size (the training, corner and held-out batches differ).
    n = len(ids)
    pad = -n % DRAW_BLOCK if n else DRAW_BLOCK  # no ids (every training robot a corner): one block, all dropped
    padded = np.concatenate([ids, np.full(pad, ids[0] if n else 0, np.uint32)])
    seed = np.uint32(seed)
    blocks = [_draw_block(spec, noise, sensors, jnp.dtype(dtype), plant_c, hw_c, seed, padded[i:i + DRAW_BLOCK])
              for i in range(0, len(padded), DRAW_BLOCK)]
    return jax.tree.map(lambda *b: jnp.concatenate(b)[:n], *blocks)


# Robots drawn per compiled call of `sample_robots`.
DRAW_BLOCK = 64


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _draw_block(spec: unc.UncertaintySpec, noise: bool, sensors: bool, dtype, plant_c, hw_c, seed, ids) -> Robots:
    # dtype is the simulation's, not a leaf's: cast_floats leaves a Python int field an int.
    x0 = tw.State(*([jnp.zeros((), dtype)] * 8))
    base = tw.Disturbance()

    def one(i):
        key = unc.sample_key(seed, i)
        s = unc.sample_one(spec, key, plant_c, base, x0, hw_c, sensors)
        return Robots(s.params, s.disturbance.noise_seed if noise else None, unc.sensor_seed(key) if sensors else None,
                      s.hardware)

    return jax.vmap(one)(ids)


def sampler_name() -> str:
    return "twsbr_jax.uncertainty.sample_one(ProblemSpec.robot_spread())"


def plackett_burman_12():
    """The 12-run Plackett-Burman design for 11 two-level factors, entries +-1 (rows: runs).
    Every field sits at each end of its range in 6 runs and every pair of fields is balanced."""
    import numpy as np

    gen = np.array([1, 1, -1, 1, 1, 1, -1, -1, -1, 1, -1])
    rows = [np.roll(gen, k) for k in range(11)] + [-np.ones(11, int)]
    return np.array(rows)


def corner_plants(plant: tw.Params, spread, n: int, dtype=jnp.float32) -> tw.Params:
    """n corners of the box (`spread`: an UncertaintySpec or a fraction, as `sample_robots`) on
    its uncertain fields among the design's: the 12 runs of a Plackett-Burman design, then their
    mirror images (24 at most), with a leading batch axis. Other fields stay at the centre."""
    import numpy as np

    pb = plackett_burman_12()
    design = np.concatenate([pb, -pb])[:n]
    if n > len(design):
        raise ValueError(f"at most {len(design)} corners")
    spreads = dict(as_spec(spread).params)
    fields = {}
    for name in tw.field_names():
        base = jnp.asarray(getattr(plant, name), dtype)
        if name in _FIELDS and name in spreads:
            # The sampler's formula at z = +-1 (a normal spread's corner is at one standard deviation).
            col = jnp.asarray(design[:, _FIELDS.index(name)], dtype)
            sp = spreads[name]
            fields[name] = unc.clip_param(name, base * (1 + sp.rel * col) + sp.abs * col, base)
        else:
            fields[name] = jnp.broadcast_to(base, (n,) + base.shape)
    return tw.unchecked(**fields, body_reaction=plant.body_reaction)


def corner_robots(plant: tw.Params, spread, n: int, seed: int, dtype=jnp.float32, noise: bool = False,
                  sensors: bool = False, hardware=None) -> Robots:
    """The robots of `corner_plants`; with `noise` / `sensors`, corner j has the noise streams
    of sample id CORNER_OFFSET + j (streams of its own, as every sampled robot has), and with
    hardware spreads the hardware that sample draws (the corners span the plant's box only)."""
    streams = sample_robots(plant, spread, seed, CORNER_OFFSET + jnp.arange(n), dtype, noise, sensors, hardware)
    return streams._replace(plant=corner_plants(plant, spread, n, dtype))
