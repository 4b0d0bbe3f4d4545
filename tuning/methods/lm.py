"""Levenberg-Marquardt (optimistix) on the residual vector, Jacobian by forward mode
(`materialized_jacfwd`); one iteration = one optimistix step (one Jacobian), accepted or
rejected by the trust region."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..problem import Problem
from .protocol import _finite


class LM:
    name = "lm"

    def __init__(self, problem: Problem, rtol: float = 1e-5, atol: float = 1e-12, high_cutoff: float = 0.75,
                 high_constant: float = 3.0):
        import equinox as eqx
        import optimistix as optx

        self.pr = problem
        _ = problem.residual_scale  # concrete, before anything is traced
        # optimistix's default trust region only widens (less damping) when the actual reduction
        # is >= 0.99 of the predicted one, which on this problem almost never happens: the damping
        # then stays near its start and LM crawls like damped gradient descent along the valley
        # towards the stability boundary. The textbook update (widen by 3 when the ratio is > 0.75,
        # Nocedal & Wright, Alg. 4.1) converges several times faster here.
        solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
        self.solver = eqx.tree_at(lambda s: s.search, solver,
                                  optx.ClassicalTrustRegion(high_cutoff=high_cutoff, high_constant=high_constant))
        self.fn = lambda y, args: (problem.residuals(y), None)
        self._eqx = eqx
        solver, fn = self.solver, self.fn

        def step(y, state):
            y, state, _ = solver.step(fn, y, None, {}, state, frozenset())
            done, _ = solver.terminate(fn, y, None, {}, state, frozenset())
            r = state.f_info.residual
            grad = 2.0 * state.f_info.jac.transpose().mv(r)
            return y, state, jnp.sum(r**2), jnp.linalg.norm(grad), done

        self._key = (rtol, atol, high_cutoff, high_constant)
        self._step = problem.cache.setdefault(("lm", self._key), eqx.filter_jit(step))

    def warmup(self, st):
        """Compile the step (run once on a copy, result discarded)."""
        jax.block_until_ready(self._step(st["y"], st["state"]))

    def init(self, z0):
        y = jnp.asarray(z0, self.pr.dtype)
        fs = jax.eval_shape(lambda: self.pr.residuals(y))
        state = self.solver.init(self.fn, y, None, {}, fs, None, frozenset())
        # The state's static part holds jaxprs compared by identity: reuse the first one made on
        # this problem so that a second run (resume, benchmark) hits the compiled step.
        eqx = self._eqx
        dyn, static = eqx.partition(state, eqx.is_array)
        # With x64 enabled, optimistix makes the trust region's step size float64 whatever y's
        # dtype, and a float32 problem then fails on mixed dtypes in the damped solve.
        dyn = jax.tree.map(lambda a: a.astype(y.dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, dyn)
        static = self.pr.cache.setdefault(("lm-static", self._key), static)
        return {"y": y, "state": eqx.combine(dyn, static), "k": 0}

    def step(self, st):
        y, state, ss, gnorm, done = self._step(st["y"], st["state"])
        jax.block_until_ready(y)
        if not _finite(y):  # never let a non-finite point through
            y = st["y"]
        st = {"y": y, "state": state, "k": st["k"] + 1}
        # sum(rho^2) is in units of the starting objective (see Problem.residual_scale).
        loss = float(ss) / self.pr.residual_scale**2
        gn = float(gnorm) / self.pr.residual_scale**2
        return st, dict(z=np.asarray(y), loss=loss, grad_norm=gn, done=bool(done), evals=self.pr.n_train)

    def dump(self, st):
        eqx = self._eqx
        leaves = [np.asarray(v) for v in jax.tree.leaves(eqx.filter(st["state"], eqx.is_array))]
        return {"y": np.asarray(st["y"]), "leaves": leaves, "k": st["k"]}

    def load(self, d, z0):
        eqx = self._eqx
        st = self.init(d["y"])
        dyn, static = eqx.partition(st["state"], eqx.is_array)
        treedef = jax.tree.structure(dyn)
        want = [np.shape(v) for v in jax.tree.leaves(dyn)]
        got = [np.shape(v) for v in d["leaves"]]
        if want != got:  # e.g. a checkpoint of another residual vector (written by another version)
            raise ValueError(f"the checkpoint's Levenberg-Marquardt state has shapes {got}, this problem's {want}: "
                             "it was written for another problem or version; start without --resume")
        dyn = jax.tree.unflatten(treedef, [jnp.asarray(v) for v in d["leaves"]])
        return {"y": jnp.asarray(d["y"], self.pr.dtype), "state": eqx.combine(dyn, static), "k": d["k"]}
