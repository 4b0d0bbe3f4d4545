"""Optimisers on a `Problem`, with one driver: history, best-so-far on validation, early
stopping, checkpoints and resume.

Methods (one `iteration` each):
- "lm": Levenberg-Marquardt (optimistix) on the residual vector, Jacobian by forward mode
  (`materialized_jacfwd`); one iteration = one optimistix step (one Jacobian), accepted or
  rejected by the trust region.
- "trf": bounded trust-region least squares (scipy.optimize.least_squares, method "trf") on the
  same residuals as functions of the box point, the box as bounds; one iteration = one Jacobian.
- "lbfgs": optax L-BFGS on log(objective) with a zoom line search; reverse-mode gradients.
  One iteration = one accepted step (1 + line-search gradients).
- "adam": optax Adam on log(objective) (scale-free), with global-norm clipping, a cosine
  learning-rate schedule and `apply_if_finite` (a non-finite gradient skips the update).
  Reverse-mode gradient with per-step checkpointing. One iteration = one gradient.
- "cmaes": the derivative-free baseline, CMA-ES from pycma; the population is simulated at
  once with vmap. One iteration = one generation.

Non-finite values never reach the parameters: Adam skips the update, L-BFGS zeroes non-finite
gradient entries and, like LM, keeps its last point when the new one is non-finite, TRF stays
inside the box and sees non-finite residuals as 1 and Jacobian entries as 0, CMA-ES ranks
non-finite candidates last.
"""

from __future__ import annotations

import math
import pickle
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.io import write_atomic

from .problem import Problem

METHODS = ("lm", "trf", "lbfgs", "adam", "cmaes")
# The default, per objective, is the method measured fastest to CMA-ES's best held-out cost
# (benchmarks/tuning_vs_cmaes.py, 2-core CPU; numbers in the README): on the nominal figure eight
# the bounded trust region (its optimum has most gains on the box's edge, which TRF steps onto
# while LM crawls along tanh's slope); on cvar over 64 robots with 12 box corners Adam with a
# learning rate of 0.3 (L-BFGS and LM stop in local minima above CMA-ES's best).
DEFAULTS = {"nominal": "trf", "mean": "adam", "cvar": "adam"}


def default_method(objective: str) -> str:
    return DEFAULTS[objective]


CHECKPOINT = "checkpoint.pkl"
_BAD = 1e10  # loss given to a non-finite candidate / point


def _finite(x) -> bool:
    return bool(np.all(np.isfinite(np.asarray(x))))


# ------------------------------------------------------------------ methods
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
        dyn = jax.tree.unflatten(treedef, [jnp.asarray(v) for v in d["leaves"]])
        return {"y": jnp.asarray(d["y"], self.pr.dtype), "state": eqx.combine(dyn, static), "k": d["k"]}


class _SolverThread:
    """Runs a blocking solver that reports through a per-iteration callback (scipy) in a worker
    thread, one iteration per `next()`: the driver keeps its own loop (history, validation,
    checkpoints, early stopping) around a solver that owns its loop."""

    def __init__(self, run: Callable[[Callable], Any]):
        import queue
        import threading

        self._go, self._out = queue.Queue(), queue.Queue()
        self._stop = False

        def callback(intermediate_result):  # scipy passes the OptimizeResult to this name only
            self._out.put(("iteration", intermediate_result))
            self._go.get()
            if self._stop:
                raise StopIteration  # scipy ends the solve, status -2

        def main():
            try:
                self._out.put(("done", run(callback)))
            except BaseException as e:  # surfaced in the driver's thread by next()
                self._out.put(("error", e))

        self._thread = threading.Thread(target=main, daemon=True)
        self._started = False
        self._final = None  # ("done", result) or ("error", exception) once the solver has ended

    def next(self):
        """("iteration", intermediate result) or ("done", final result); after the end, the
        same end again (the solver thread is gone: nothing would answer)."""
        if self._final is None:
            if self._started:
                self._go.put(None)
            else:
                self._thread.start()
                self._started = True
            item = self._out.get()
            if item[0] != "iteration":
                self._final = item
        else:
            item = self._final
        if item[0] == "error":
            raise item[1]
        return item

    def close(self):
        if self._started and self._thread.is_alive():
            self._stop = True
            self._go.put(None)
            self._thread.join()


def compress_least_squares(r, jac):
    """(r, J) of m residuals in n unknowns -> (f, K) of n + 1 residuals with the same sum of
    squares, the same gradient K^T f = J^T r and the same Gauss-Newton model,
    |K p + f|^2 = |J p + r|^2 for every step p: the triangle T of the QR factorization
    [J r] = Q T, K = T[:, :n] and f = T[:, n] (Q orthonormal, never formed).

    Why: scipy's TRF does its linear algebra (SVD or lsmr, norms, 1-d quadratics) on whatever
    it is given, a dozen passes per iteration; on the cvar problem J is 1.15 M x 11 and those
    passes cost more than the Jacobian itself. Its trust-region problem depends on J and r only
    through these quantities, so it is the same problem on (f, K), after one Householder QR
    here: backward stable, unlike the normal equations J^T J, whose eigenvalues on these
    Jacobians span more decades (6e-4 down to 1e-20) than float64 holds.
    """
    m, n = np.shape(jac)
    # Blocks of rows that fit in cache, factorized at once (numpy's stacked QR), then their
    # triangles (tall-skinny QR): one pass over memory instead of one per column, 1.15 M x 12 in
    # 0.1 s instead of 0.5 s (measured). Zero rows pad the last block and change nothing.
    block = min(m, 4096)
    a = np.zeros((-(-m // block) * block, n + 1))
    a[:m, :n], a[:m, n] = jac, r
    tri = np.linalg.qr(a.reshape(-1, block, n + 1), mode="r").reshape(-1, n + 1)
    if tri.shape[0] > n + 1:
        tri = np.linalg.qr(tri, mode="r")
    t = np.zeros((n + 1, n + 1))
    t[: tri.shape[0]] = tri  # (fewer residuals than n + 1: zero rows below)
    return t[:, n].copy(), t[:, :n].copy()


class TRF:
    """Bounded least squares: scipy's trust-region-reflective solver on the residual vector, as a
    function of the box point u = Z_MAX tanh(z / Z_MAX) with the box [-Z_MAX, Z_MAX] as bounds;
    Jacobian by forward mode. One iteration = one accepted step of scipy's, i.e. one residual
    and Jacobian evaluation per trial point (nearly always one); `evals` counts them.

    Why besides LM: when the optimum has gains on the box's edge (the nominal figure eight: 8 of
    11), LM in z follows a slope that vanishes as sech^2; TRF steps onto the bounds. Measured
    (benchmarks/tuning_vs_cmaes.py): to CMA-ES's best on the nominal figure eight (seed 0) in 6
    iterations where LM needs 20, and to a final cost below LM's and four CMA-ES seeds' of five
    (0.01 % above the fifth). Resume restarts the solver from the checkpointed point (scipy
    keeps its trust radius to itself).

    scipy is given the compressed problem (`compress_least_squares`: n + 1 residuals instead of
    36 001 or 1.15 M) and solves its trust-region steps exactly (SVD, cheap at that size). The
    Jacobian has directions of almost no curvature (eigenvalues of J^T J from 6e-4 down to 1e-20
    on the nominal figure eight), in which lsmr's inexact steps depend on rounding: on that
    problem lsmr ended at 2.5089e-7 or 2.5094e-7 from run to run (BLAS threads, compression),
    and at 3.2e-7 with a normal-equations compression; the exact solver takes the same path on
    J and on the compressed problem, to 2.5155e-7 (measured).
    """

    name = "trf"

    def __init__(self, problem: Problem, xtol: float = 1e-10, ftol: float = 1e-10, gtol: float = 1e-12,
                 tr_solver: str = "exact"):
        self.pr = problem
        self.opts = dict(xtol=xtol, ftol=ftol, gtol=gtol, tr_solver=tr_solver)
        _ = problem.residual_scale  # concrete, before anything is traced
        self._solver = None
        self._last = (None, None)
        self._nfev = 0

    def _eval(self, u):
        """(f, K) at u: r and J from one forward-mode pass, compressed, kept for the jac call
        that follows an accepted step: scipy asks for r at every trial point and for J at the accepted ones,
        which here are nearly all (a Jacobian costs 3.5 residual evaluations; a separate
        residual pass per iteration made TRF a third slower, measured)."""
        key = np.asarray(u, float).tobytes()
        if self._last[0] != key:
            r, jac = self.pr.box_residuals_and_jacobian(jnp.asarray(u, self.pr.dtype))
            self._last = (key, compress_least_squares(np.asarray(r, float), np.asarray(jac, float)))
        return self._last[1]

    def warmup(self, st):
        jax.block_until_ready(self.pr.box_residuals_and_jacobian(jnp.asarray(st["u"], self.pr.dtype)))

    def init(self, z0):
        import scipy.optimize  # noqa: F401  (0.25 s on first import: not inside a timed step)
        import threadpoolctl  # noqa: F401

        return {"u": self.pr.gmap.box_point(z0), "k": 0}

    def step(self, st):
        from scipy.optimize import least_squares  # imported by warmup/init, outside the clock
        from threadpoolctl import threadpool_limits

        from .params import Z_MAX

        if self._solver is None:
            u0 = np.clip(st["u"], -Z_MAX, Z_MAX)

            def solve(cb):
                # One BLAS thread: OpenBLAS's workers spin on the cores after each BLAS call on
                # the (residuals x gains) Jacobian (its QR; scipy's products before it was
                # compressed) and slow the next Jacobian on XLA's devices (nominal figure eight,
                # uncompressed, 14 iterations: 1.13 s -> 0.77 s, measured).
                with threadpool_limits(limits=1, user_api="blas"):
                    return least_squares(
                        lambda u: self._eval(u)[0], u0, jac=lambda u: self._eval(u)[1], bounds=(-Z_MAX, Z_MAX),
                        method="trf", x_scale=1.0, max_nfev=10**6, callback=cb, **self.opts)

            self._solver = _SolverThread(solve)
        kind, res = self._solver.next()
        if kind == "done":
            # scipy reports its last step through the callback and then returns at the same
            # point: no step of its own, so the driver records nothing more.
            return st, dict(done=True, empty=True)
        u = np.asarray(res.x, float)
        scale2 = self.pr.residual_scale**2
        st = {"u": u, "k": st["k"] + 1}
        evals, self._nfev = (res.nfev - self._nfev) * self.pr.n_train, res.nfev
        # As LM reports them: sum(r^2) (scipy's cost is half of it) and |d sum(r^2) / dz|,
        # with dz = du / (1 - (u / Z_MAX)^2), from the last evaluation at u (compressed:
        # K^T f = J^T r).
        f, k = self._eval(u)
        grad_z = 2.0 * (k.T @ f) * (1.0 - (u / Z_MAX) ** 2)
        return st, dict(z=self.pr.gmap.from_box(u), loss=2.0 * float(res.cost) / scale2,
                        grad_norm=float(np.linalg.norm(grad_z)) / scale2, done=False, evals=evals)

    def close(self):
        if self._solver is not None:
            self._solver.close()
            self._solver = None

    def dump(self, st):
        return {"u": np.asarray(st["u"]), "k": st["k"]}

    def load(self, d, z0):
        return {"u": np.asarray(d["u"], float), "k": d["k"]}


class _Optax:
    """A jitted optax update on z (Adam, L-BFGS): shared init, warm-up and checkpoint format."""

    name = ""

    def __init__(self, problem: Problem, opt, key):
        self.pr, self.opt = problem, opt
        self._step = problem.cache.setdefault(key, jax.jit(self.update))

    def init(self, z0):
        z = jnp.asarray(z0, self.pr.dtype)
        return {"z": z, "state": _strong(self.opt.init(z))}

    def warmup(self, st):
        jax.block_until_ready(self._step(st["z"], st["state"]))

    def step(self, st):
        z0 = st["z"]
        z, state, v, gn, evals = self._step(z0, st["state"])
        jax.block_until_ready(z)
        if not _finite(z):  # never let a non-finite point through; restart the optimiser's memory
            z, state = z0, _strong(self.opt.init(z0))
        # the loss and gradient are those at the point before the update
        return {"z": z, "state": _strong(state)}, dict(
            z=np.asarray(z0), loss=float(v), grad_norm=float(gn), done=False,
            evals=self.pr.n_train * int(evals), z_next=np.asarray(z))

    def dump(self, st):
        return {"z": np.asarray(st["z"]), "leaves": [np.asarray(v) for v in jax.tree.leaves(st["state"])]}

    def load(self, d, z0):
        st = self.init(d["z"])
        treedef = jax.tree.structure(st["state"])
        return {"z": jnp.asarray(d["z"], self.pr.dtype),
                "state": _strong(jax.tree.unflatten(treedef, [jnp.asarray(v) for v in d["leaves"]]))}


def _strong(tree):
    """Every leaf a committed, strongly typed array: optax states start with Python scalars
    (weakly typed), and a jitted step fed its own output would otherwise compile twice."""
    return jax.tree.map(lambda v: jnp.asarray(v, jnp.result_type(v)), tree)


class Adam(_Optax):
    name = "adam"

    def __init__(self, problem: Problem, iterations: int, lr: float = 0.3, clip: float = 1.0):
        import optax

        sched = optax.cosine_decay_schedule(lr, max(iterations, 1), alpha=0.05)
        opt = optax.apply_if_finite(
            optax.chain(optax.clip_by_global_norm(clip), optax.adam(sched)), max_consecutive_errors=1_000_000
        )
        self._vg = problem.loss_value_and_grad
        super().__init__(problem, opt, ("adam", iterations, lr, clip))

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


def make_method(name: str, problem: Problem, iterations: int, seed: int = 0, **kw):
    if name == "lm":
        return LM(problem, **{k: v for k, v in kw.items() if k in ("rtol", "atol", "high_cutoff", "high_constant")})
    if name == "adam":
        return Adam(problem, iterations, **{k: v for k, v in kw.items() if k in ("lr", "clip")})
    if name == "lbfgs":
        return LBFGS(problem, **{k: v for k, v in kw.items() if k in ("memory", "linesearch_steps")})
    if name == "trf":
        return TRF(problem, **{k: v for k, v in kw.items() if k in ("xtol", "ftol", "gtol", "tr_solver")})
    if name == "cmaes":
        return CMAES(problem, seed=seed, **{k: v for k, v in kw.items() if k in ("popsize", "sigma0")})
    raise ValueError(f"unknown method {name!r}; choose one of {list(METHODS)}")


# ------------------------------------------------------------------ driver
def _atomic_pickle(path: Path, obj) -> None:
    write_atomic(path, lambda f: pickle.dump(obj, f))


class Result(dict):
    """best_z, best_val, history (list of per-iteration dicts), stopped ("iterations",
    "early-stop", "converged", "time-budget"), iterations."""


def tune(
    problem: Problem,
    method: str | None = None,
    iterations: int = 50,
    *,
    seed: int = 0,
    z0=None,
    out_dir=None,
    checkpoint_every: int = 5,
    patience: int = 15,
    min_rel_improvement: float = 1e-4,
    resume: bool = False,
    progress: bool = True,
    time_budget: float | None = None,
    meta: dict | None = None,
    method_kwargs: dict | None = None,
    callback: Callable[[dict], Any] | None = None,
    warmup: bool = False,
) -> Result:
    """Run `iterations` iterations of `method` (or fewer: early stopping, convergence, budget).

    Every iteration records loss (training objective), validation cost, gradient norm, gains and
    the optimiser's cumulative wall time (validation and checkpoint time excluded, so that the
    methods' clocks compare; with `warmup=True` compilation is done before the clock starts and
    its time is returned as `compile_s`). The best point on validation is kept. With `out_dir`, a checkpoint
    is written every `checkpoint_every` iterations and at the end; `resume=True` continues from it
    (the same problem and method must be given) up to `iterations` in total.
    """
    from tqdm.auto import tqdm

    method = default_method(problem.spec.objective) if method is None else method
    m = make_method(method, problem, iterations, seed=seed, **(method_kwargs or {}))
    z0 = problem.z0() if z0 is None else np.asarray(z0, float)
    ckpt = Path(out_dir) / CHECKPOINT if out_dir is not None else None
    key = {"spec": problem.spec.to_dict(), "method": method, "g0": problem.g0.to_dict(), "seed": seed}

    if resume:
        if ckpt is None or not ckpt.exists():
            raise ValueError(f"--resume: no checkpoint at {ckpt}")
        with open(ckpt, "rb") as f:
            ck = pickle.load(f)
        if ck["key"] != key:
            diff = sorted(k for k in key if ck["key"].get(k) != key[k])
            raise ValueError(f"--resume: the checkpoint in {out_dir} is for a different run (differs in {diff})")
        state = m.load(ck["method_state"], z0)
        history, best = ck["history"], ck["best"]
        start, wall, evals, since = ck["iteration"], ck["wall_s"], ck["evals"], ck["since_best"]
        np.random.set_state(ck["np_random"])
    else:
        state = m.init(z0)
        v0 = float(problem.validate(jnp.asarray(z0, problem.dtype)))
        best = {"z": z0.copy(), "val": v0 if math.isfinite(v0) else math.inf, "iteration": 0}
        history = [dict(iteration=0, loss=float(problem.loss_value(jnp.asarray(z0, problem.dtype))), val=v0,
                        grad_norm=None, wall_s=0.0, evals=0, gains=problem.gmap.named(z0), accepted=True)]
        start, wall, evals, since = 0, 0.0, 0, 0

    def save(it):
        if ckpt is None:
            return
        _atomic_pickle(ckpt, dict(key=key, iteration=it, method_state=m.dump(state), history=history, best=best,
                                  wall_s=wall, evals=evals, since_best=since, np_random=np.random.get_state(),
                                  meta=meta or {}))

    compile_s = 0.0
    if warmup:
        t0 = time.perf_counter()
        m.warmup(state)
        compile_s = time.perf_counter() - t0
    stopped = "iterations"
    last_z, last_val = None, None
    bar = tqdm(total=iterations, initial=start, disable=not progress, desc=f"tune {method}", dynamic_ncols=True)
    it = start
    try:
        while it < iterations:
            t0 = time.perf_counter()
            state, info = m.step(state)
            wall += time.perf_counter() - t0
            if info.get("empty"):  # the method ended without a further step
                stopped = "converged"
                break
            evals += info["evals"]
            it += 1
            z = info["z"]
            changed = last_z is None or not np.array_equal(z, last_z)
            if not changed:
                val = last_val  # rejected LM step / no CMA improvement: same point, same cost
            else:
                val = float(problem.validate(jnp.asarray(z, problem.dtype)))
                val = val if math.isfinite(val) else math.inf
            last_z, last_val = z, val
            improved = val < best["val"] * (1 - min_rel_improvement)
            if val < best["val"]:
                best = {"z": np.asarray(z).copy(), "val": val, "iteration": it}
            since = 0 if improved else since + 1
            rec = dict(iteration=it, loss=info["loss"], val=val, grad_norm=info["grad_norm"], wall_s=wall,
                       evals=evals, gains=problem.gmap.named(z), accepted=bool(changed))
            history.append(rec)
            bar.set_postfix(loss=f"{info['loss']:.3e}", val=f"{val:.3e}", best=f"{best['val']:.3e}")
            bar.update(1)
            if callback is not None:
                callback(rec)
            if ckpt is not None and it % checkpoint_every == 0:
                save(it)
            if info["done"]:
                stopped = "converged"
                break
            if since >= patience:
                stopped = "early-stop"
                break
            if time_budget is not None and wall >= time_budget:
                stopped = "time-budget"
                break
    finally:
        bar.close()
        if hasattr(m, "close"):
            m.close()
    save(it)
    return Result(best_z=best["z"], best_val=best["val"], best_iteration=best["iteration"], history=history,
                  stopped=stopped, iterations=it, wall_s=wall, compile_s=compile_s)
