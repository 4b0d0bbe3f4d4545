"""A gain parameterization that keeps the stability conditions true by construction.

Free vector z (unconstrained, z = 0 at the start gains g0) -> Gains:

    lam_theta = lam_theta0 exp(z)            lam_s = lam_s0 exp(z)
    lam_alpha = lam_s + gap0 exp(z)          (so lam_alpha > lam_s > 0 always)
    c         = (1/a) sigmoid(z + logit(c0 a))   (so 0 < c < 1/a always; underactuated only)
    kp_i, ki_i, kr_i, phi = value0 exp(z)     (positive; log scale, so z steps are relative)

where z enters through the smooth box  u = Z_MAX tanh(z / Z_MAX)  (u ~ z near the start): every
gain stays within a factor e^3 ~ 20 of its start value, and c within sigmoid(3 + logit(c0 a))
of 1/a (0.954 / a from the default c0 = 0.51 / a), a stability margin against model error.

Why a box: on the nominal plant the controller's own model is exact, so the loss keeps falling
as c -> 1/a (the forward-force gain 1/beta blows up) or as every feedback gain -> 0 (pure
feed-forward tracks an exact model perfectly): the nominal objective's infimum lies on the edge
of the stable set or at zero feedback, and an unconstrained optimiser (CMA-ES in particular)
walks there. Gains that ride the stability boundary lose a large fraction of robots to a +-20 %
parameter error (measured: benchmarks/tuning_vs_cmaes.py), so the margin is part of the design.

In underactuated mode the tuned entries of kp/ki/kr are [0] (yaw) and [1] (sigma); entry 2 is
unused by the controller and stays at g0. In fully-actuated mode all three entries are tuned
and c (unused) stays at g0.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

import twsbr_jax as tw

Z_MAX = 3.0


def _logit(p):
    return math.log(p / (1 - p))


class GainMap:
    """z <-> Gains around start gains g0 for one nominal robot and controller mode."""

    def __init__(self, g0: tw.Gains, nominal: tw.Params, mode: str = "underactuated"):
        self.g0 = g0
        self.mode = mode
        self.cmax = float(tw.critical_c(nominal))
        self.idx = (0, 1) if mode == "underactuated" else (0, 1, 2)
        lam = [float(v) for v in g0.lam]
        self.lam0 = lam
        self.gap0 = lam[2] - lam[1]
        self.c0 = float(g0.c)
        if mode == "underactuated" and not (0 < self.c0 < self.cmax):
            raise ValueError(f"start gains: c = {self.c0} must lie in (0, 1/a) = (0, {self.cmax:.4g})")
        names = ["lam_theta", "lam_s", "lam_alpha_minus_lam_s"]
        if mode == "underactuated":
            names.append("c")
        for k in ("kp", "ki", "kr"):
            names += [f"{k}[{i}]" for i in self.idx]
        names.append("phi")
        self.names = tuple(names)

    @property
    def size(self) -> int:
        return len(self.names)

    def decode(self, z) -> tw.Gains:
        """Gains (traced leaves) from z (shape (size,)); works under jit/vmap/jacfwd."""
        return self.decode_box(Z_MAX * jnp.tanh(jnp.asarray(z) / Z_MAX))

    def decode_box(self, u) -> tw.Gains:
        """Gains from u = Z_MAX tanh(z / Z_MAX) itself, i.e. a point of the box [-Z_MAX, Z_MAX]^size
        (for methods that keep the box as bounds)."""
        u = jnp.asarray(u)
        dt = u.dtype
        it = iter(range(self.size))
        lam_t = self.lam0[0] * jnp.exp(u[next(it)])
        lam_s = self.lam0[1] * jnp.exp(u[next(it)])
        lam_a = lam_s + self.gap0 * jnp.exp(u[next(it)])
        if self.mode == "underactuated":
            c = self.cmax * jax.nn.sigmoid(u[next(it)] + _logit(self.c0 / self.cmax))
        else:
            c = jnp.asarray(self.c0, dt)
        vecs = {}
        for k in ("kp", "ki", "kr"):
            base = [float(v) for v in getattr(self.g0, k)]
            vals = [jnp.asarray(b, dt) for b in base]
            for i in self.idx:
                vals[i] = base[i] * jnp.exp(u[next(it)])
            vecs[k] = tuple(vals)
        phi = float(self.g0.phi) * jnp.exp(u[next(it)])
        return tw.Gains(lam=(lam_t, lam_s, lam_a), c=c, kp=vecs["kp"], ki=vecs["ki"], kr=vecs["kr"], phi=phi)

    def encode(self, g: tw.Gains) -> np.ndarray:
        """z of concrete gains g (the inverse of decode, up to the clip)."""
        lam = [float(v) for v in g.lam]
        z = [math.log(lam[0] / self.lam0[0]), math.log(lam[1] / self.lam0[1]), math.log((lam[2] - lam[1]) / self.gap0)]
        if self.mode == "underactuated":
            z.append(_logit(float(g.c) / self.cmax) - _logit(self.c0 / self.cmax))
        for k in ("kp", "ki", "kr"):
            for i in self.idx:
                z.append(math.log(float(getattr(g, k)[i]) / float(getattr(self.g0, k)[i])))
        z.append(math.log(float(g.phi) / float(self.g0.phi)))
        return self.from_box(z)  # gains outside the box map to its edge

    @staticmethod
    def box_point(z) -> np.ndarray:
        """u = Z_MAX tanh(z / Z_MAX), the point of the box that z stands for."""
        return Z_MAX * np.tanh(np.asarray(z, float) / Z_MAX)

    @staticmethod
    def from_box(u) -> np.ndarray:
        """A finite z with box_point(z) = u; a point on the box's edge maps to 1e-9 inside it
        (the same gains to float64 rounding: tanh(z / Z_MAX) = 1 - 1e-9)."""
        v = np.clip(np.asarray(u, float) / Z_MAX, -(1 - 1e-9), 1 - 1e-9)
        return Z_MAX * np.arctanh(v)

    def gains(self, z) -> tw.Gains:
        """Concrete, validated Gains (python floats) of a concrete z."""
        g = jax.tree.map(lambda v: float(np.asarray(v)), self.decode(jnp.asarray(np.asarray(z, dtype=float))))
        return tw.Gains.from_dict(g.to_dict())

    def named(self, z) -> dict:
        """The tuned gain values by name (for history.json and plots)."""
        g = self.decode(jnp.asarray(np.asarray(z, dtype=float)))
        out = {"lam_theta": g.lam[0], "lam_s": g.lam[1], "lam_alpha": g.lam[2]}
        if self.mode == "underactuated":
            out["c"] = g.c
        for k in ("kp", "ki", "kr"):
            for i in self.idx:
                out[f"{k}[{i}]"] = getattr(g, k)[i]
        out["phi"] = g.phi
        return {k: float(np.asarray(v)) for k, v in out.items()}

    def from_named(self, named: dict) -> tw.Gains:
        """The Gains of a `named` dict (a history.json record): tuned entries from it, the rest
        from g0."""
        lam = (named["lam_theta"], named["lam_s"], named["lam_alpha"])
        c = named["c"] if self.mode == "underactuated" else float(self.g0.c)
        vecs = {}
        for k in ("kp", "ki", "kr"):
            vals = [float(v) for v in getattr(self.g0, k)]
            for i in self.idx:
                vals[i] = named[f"{k}[{i}]"]
            vecs[k] = tuple(vals)
        return tw.Gains.from_dict(tw.Gains(lam=lam, c=c, kp=vecs["kp"], ki=vecs["ki"], kr=vecs["kr"],
                                           phi=named["phi"]).to_dict())


class PytreeMap:
    """z <-> the params pytree of any controller: every positive scalar floating leaf (but those
    of a `nominal` field, the controller's model) is tuned on a log scale inside the same smooth
    box as GainMap (leaf = leaf0 exp(Z_MAX tanh(z / Z_MAX)), so
    within a factor e^3 of its start value and never of the other sign); other leaves (zero,
    negative, integer) stay at their start values. Names are the leaves' pytree paths."""

    def __init__(self, params0):
        leaves, self.treedef = jax.tree_util.tree_flatten_with_path(params0)
        self.paths = [jax.tree_util.keystr(p) for p, _ in leaves]
        self.values0 = [np.asarray(v) for _, v in leaves]
        # A `nominal` field is the controller's model of the robot, not a gain: never tuned.
        self.tuned = [i for i, (path, v) in enumerate(zip(self.paths, self.values0))
                      if np.issubdtype(v.dtype, np.floating) and v.ndim == 0 and float(v) > 0
                      and not path.startswith(".nominal")]
        if not self.tuned:
            raise ValueError("the controller params have no positive scalar float leaf to tune")
        self.names = tuple(self.paths[i].lstrip(".") for i in self.tuned)
        self.start = jax.tree_util.tree_unflatten(self.treedef, [float(v) if v.ndim == 0 else v for v in self.values0])

    @property
    def size(self) -> int:
        return len(self.tuned)

    def decode(self, z):
        return self.decode_box(Z_MAX * jnp.tanh(jnp.asarray(z) / Z_MAX))

    def decode_box(self, u):
        u = jnp.asarray(u)
        vals = [jnp.asarray(v, u.dtype) if np.issubdtype(v.dtype, np.floating) else v for v in self.values0]
        for k, i in enumerate(self.tuned):
            vals[i] = float(self.values0[i]) * jnp.exp(u[k])
        return jax.tree_util.tree_unflatten(self.treedef, vals)

    box_point = staticmethod(GainMap.box_point)
    from_box = staticmethod(GainMap.from_box)

    def encode(self, params) -> np.ndarray:
        leaves = jax.tree_util.tree_leaves(params)
        return self.from_box([math.log(float(leaves[i]) / float(self.values0[i])) for i in self.tuned])

    def gains(self, z):
        """Concrete params (Python floats for the scalars) of a concrete z."""
        return jax.tree.map(lambda v: float(np.asarray(v)) if np.ndim(v) == 0 else np.asarray(v),
                            self.decode(jnp.asarray(np.asarray(z, dtype=float))))

    def named(self, z) -> dict:
        leaves = jax.tree_util.tree_leaves(self.decode(jnp.asarray(np.asarray(z, dtype=float))))
        return {n: float(np.asarray(leaves[i])) for n, i in zip(self.names, self.tuned)}
