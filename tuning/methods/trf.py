"""Bounded trust-region least squares (scipy.optimize.least_squares, method "trf") on the
residuals as functions of the box point, the box as bounds; one iteration = one Jacobian."""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..problem import Problem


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

        from ..params import Z_MAX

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
