"""First-order methods from optax on log(objective), with reverse-mode gradients:
- Adam (scale-free on the log), global-norm clipping, a cosine learning-rate schedule and
  `apply_if_finite` (a non-finite gradient skips the update); one iteration = one gradient.
- L-BFGS with a zoom line search; one iteration = one accepted step (1 + line-search gradients).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..problem import Problem
from .protocol import _finite


class _Optax:
    """A jitted optax update on z (Adam, L-BFGS): shared init, warm-up and checkpoint format."""

    name = ""

    def __init__(self, problem: Problem, opt, key):
        self.pr, self.opt = problem, opt
        self._step = problem.cache.setdefault(key, jax.jit(self.update))

    def init(self, z0):
        z = jnp.asarray(z0, self.pr.dtype)
        return self._placed({"z": z, "state": _strong(self.opt.init(z))})

    def _placed(self, tree):
        """`tree` (z, the optimiser's state) replicated over the devices where the robots are
        split over them, as the step returns them: a jitted step fed its own outputs after arrays of
        another placement would compile a second time (shardings are part of its cache key):
        19 s of a 3-iteration realistic tune, 85 s before the substep loop (measured 2026-12-22)."""
        if not self.pr.robots_split:
            return tree
        from jax.sharding import NamedSharding, PartitionSpec

        return jax.device_put(tree, NamedSharding(self.pr.mesh, PartitionSpec()))

    def warmup(self, st):
        jax.block_until_ready(self._step(st["z"], st["state"]))

    def step(self, st):
        z0 = st["z"]
        z, state, v, gn, evals = self._step(z0, st["state"])
        jax.block_until_ready(z)
        if not _finite(z):  # never let a non-finite point through; restart the optimiser's memory
            z, state = z0, self._placed(_strong(self.opt.init(z0)))
        # the loss and gradient are those at the point before the update
        return {"z": z, "state": _strong(state)}, dict(
            z=np.asarray(z0), loss=float(v), grad_norm=float(gn), done=False,
            evals=self.pr.n_train * int(evals), z_next=np.asarray(z))

    def dump(self, st):
        return {"z": np.asarray(st["z"]), "leaves": [np.asarray(v) for v in jax.tree.leaves(st["state"])]}

    def load(self, d, z0):
        st = self.init(d["z"])
        treedef = jax.tree.structure(st["state"])
        return self._placed({"z": jnp.asarray(d["z"], self.pr.dtype),
                             "state": _strong(jax.tree.unflatten(treedef, [jnp.asarray(v) for v in d["leaves"]]))})


def _strong(tree):
    """Every leaf a committed, strongly typed array: optax states start with Python scalars
    (weakly typed), and a jitted step fed its own output would otherwise compile twice."""
    return jax.tree.map(lambda v: jnp.asarray(v, jnp.result_type(v)), tree)


class Adam(_Optax):
    name = "adam"

    def __init__(self, problem: Problem, iterations: int, lr: float = 0.3, clip: float = 1.0):
        import optax

        sched = optax.cosine_decay_schedule(lr, max(iterations, 1), alpha=0.05)
        self._vg = problem.loss_value_and_grad
        super().__init__(problem, self.optimizer(sched, clip), ("adam", iterations, lr, clip))

    @staticmethod
    def optimizer(schedule, clip: float):
        """Adam at `schedule` after global-norm clipping; a non-finite gradient skips the update."""
        import optax

        return optax.apply_if_finite(
            optax.chain(optax.clip_by_global_norm(clip), optax.adam(schedule)), max_consecutive_errors=1_000_000
        )

    def update(self, z, state):
        import optax

        logv, g = self._vg(z)
        upd, state = self.opt.update(g, state, z)
        return optax.apply_updates(z, upd), state, jnp.exp(logv), jnp.linalg.norm(g), 1


class LBFGS(_Optax):
    """optax L-BFGS on log(objective) with its zoom line search (strong Wolfe conditions);
    gradients by reverse mode. One iteration = one accepted step = 1 + line-search gradients."""

    name = "lbfgs"

    def __init__(self, problem: Problem, memory: int = 10, linesearch_steps: int = 10):
        import optax

        opt = optax.lbfgs(memory_size=memory,
                          linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=linesearch_steps))
        self._f = problem.log_objective
        self._vg = optax.value_and_grad_from_state(self._f)
        super().__init__(problem, opt, ("lbfgs", memory, linesearch_steps))

    def update(self, z, state):
        import optax

        logv, g = self._vg(z, state=state)  # reuses the line search's last evaluation
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        upd, state = self.opt.update(g, state, z, value=logv, grad=g, value_fn=self._f)
        evals = 1 + optax.tree_utils.tree_get(state, "num_linesearch_steps")
        return optax.apply_updates(z, upd), state, jnp.exp(logv), jnp.linalg.norm(g), evals
