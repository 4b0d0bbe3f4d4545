"""Uncertain plant batches for the robust objectives.

Sample `i` of seed `s` is drawn from `fold_in(key(s), i)` (the Monte Carlo convention), so a
training batch of N robots is ids 0..N-1 and the held-out validation batch is ids
VALIDATION_OFFSET + 0..M-1 of the same seed: disjoint by construction, and the same robots
whatever N or M.

The robots come from the Monte Carlo specification itself, `UncertaintySpec.default(frac)` and
`sample_one` (+-frac uniform on masses, inertias, lengths and motor friction), so a tuned robot
and a Monte Carlo robot with the same seed and id are the same robot.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

import twsbr_jax as tw
from twsbr_jax.montecarlo import uncertainty as unc
from twsbr_jax.sim.setup import cast_floats

VALIDATION_OFFSET = 1_000_000

# The uncertain fields, in the order of the corner design's columns.
_FIELDS = unc.DEFAULT_FIELDS


def sample_plants(plant: tw.Params, frac: float, seed: int, ids, dtype=jnp.float32) -> tw.Params:
    """A Params pytree with a leading batch axis: one uncertain robot per sample id.

    Args:
        plant: the centre of the distribution (the nominal robot).
        frac: relative half-width of the uniform spread (0.2 = +-20 %).
        seed: the study's seed; ids: sample ids (int array).
        dtype: float dtype of the leaves.
    """
    ids = jnp.asarray(ids, jnp.uint32)
    spec = unc.UncertaintySpec.default(frac)
    plant_c = cast_floats(plant, dtype)
    x0 = tw.State(*([jnp.zeros((), dtype)] * 8))
    base = tw.Disturbance()

    def one(i):
        return unc.sample_one(spec, unc.sample_key(seed, i), plant_c, base, x0).params

    return jax.vmap(one)(ids)


def sampler_name() -> str:
    return "twsbr_jax.uncertainty.sample_one(UncertaintySpec.default(frac))"


def plackett_burman_12():
    """The 12-run Plackett-Burman design for 11 two-level factors, entries +-1 (rows: runs).
    Every field sits at each end of its range in 6 runs and every pair of fields is balanced."""
    import numpy as np

    gen = np.array([1, 1, -1, 1, 1, 1, -1, -1, -1, 1, -1])
    rows = [np.roll(gen, k) for k in range(11)] + [-np.ones(11, int)]
    return np.array(rows)


def corner_plants(plant: tw.Params, frac: float, n: int, dtype=jnp.float32) -> tw.Params:
    """n corners of the +-frac box (on the same fields as the sampler): the 12 runs of a
    Plackett-Burman design, then their mirror images (24 at most), with a leading batch axis."""
    import numpy as np

    pb = plackett_burman_12()
    design = np.concatenate([pb, -pb])[:n]
    if n > len(design):
        raise ValueError(f"at most {len(design)} corners")
    names = tw.field_names()
    fields = {}
    for name in names:
        base = jnp.asarray(getattr(plant, name), dtype)
        if name in _FIELDS:
            col = jnp.asarray(design[:, _FIELDS.index(name)], dtype)
            fields[name] = base * (1 + frac * col)
        else:
            fields[name] = jnp.broadcast_to(base, (n,) + base.shape)
    return tw.unchecked(**fields, body_reaction=plant.body_reaction)
