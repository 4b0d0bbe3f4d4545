"""The derivative-free baseline: CMA-ES from pycma, the population simulated at once with vmap;
one iteration = one generation."""

from __future__ import annotations

import math
import pickle

import jax
import jax.numpy as jnp
import numpy as np

from ..problem import Problem
from .protocol import _BAD


class CMAES:
    name = "cmaes"

    def __init__(self, problem: Problem, seed: int = 0, popsize: int = 12, sigma0: float = 0.3):
        self.pr, self.seed, self.popsize, self.sigma0 = problem, seed, popsize, sigma0

    def warmup(self, st):
        z = np.tile(np.asarray(st["best_z"], float), (self.popsize, 1))
        jax.block_until_ready(self.pr.loss_population(jnp.asarray(z, self.pr.dtype)))

    def init(self, z0):
        import cma

        es = cma.CMAEvolutionStrategy(np.asarray(z0, float), self.sigma0,
                                      {"popsize": self.popsize, "seed": self.seed + 1, "verbose": -9})
        return {"es": es, "best_z": np.asarray(z0, float), "best": math.inf}

    def step(self, st):
        es = st["es"]
        cands = np.asarray(es.ask())
        vals = np.asarray(self.pr.loss_population(jnp.asarray(cands, self.pr.dtype)), float)
        vals = np.where(np.isfinite(vals), vals, _BAD)
        es.tell(list(cands), list(vals))
        i = int(np.argmin(vals))
        if vals[i] < st["best"]:
            st["best"], st["best_z"] = float(vals[i]), cands[i].copy()
        # report the best-so-far training point (what CMA-ES would return if stopped now)
        return st, dict(z=st["best_z"].copy(), loss=st["best"], grad_norm=None, done=bool(es.stop()),
                        evals=self.pr.n_train * len(cands))

    def dump(self, st):
        return {"pickle": pickle.dumps(st)}

    def load(self, d, z0):
        return pickle.loads(d["pickle"])
