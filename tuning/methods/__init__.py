"""Tuning methods, one module each, all implementing `protocol.Method`:
"lm" (`lm`), "trf" (`trf`), "adam" and "lbfgs" (`first_order`), "cmaes" (`cmaes`)."""

from __future__ import annotations

from ..problem import Problem

METHODS = ("lm", "trf", "lbfgs", "adam", "cmaes")
# The default, per objective, is the method measured fastest to CMA-ES's best held-out cost
# (benchmarks/tuning_vs_cmaes.py, 2-core CPU; docs/tuning.md): on the nominal figure eight the
# bounded trust region (its optimum has most gains on the box's edge, which TRF steps onto while
# LM crawls along tanh's slope); on cvar over 64 robots with 12 box corners Adam with a learning
# rate of 0.3 (on the Intel host; LM stops above CMA-ES's best). On the AMD host Adam fails that
# benchmark problem and L-BFGS reaches it, but L-BFGS stalls on the realistic problem that the
# shipped gains come from, where Adam works: Adam stays (docs/tuning.md, "Adam stays the robust
# default").
DEFAULTS = {"nominal": "trf", "mean": "adam", "cvar": "adam"}


def default_method(objective: str) -> str:
    return DEFAULTS[objective]


def make_method(name: str, problem: Problem, iterations: int, seed: int = 0, **kw):
    """The method `name` on `problem` (keyword options it does not take are ignored)."""
    from .cmaes import CMAES
    from .first_order import LBFGS, Adam
    from .lm import LM
    from .trf import TRF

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
