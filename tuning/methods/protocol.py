"""What the driver (`tuning.optimize.tune`) asks of a tuning method, and helpers they share.

Non-finite values never reach the parameters: Adam skips the update, L-BFGS zeroes non-finite
gradient entries and, like LM, keeps its last point when the new one is non-finite, TRF stays
inside the box and sees non-finite residuals as 1 and Jacobian entries as 0, CMA-ES ranks
non-finite candidates last.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

_BAD = 1e10  # loss given to a non-finite candidate / point


def _finite(x) -> bool:
    return bool(np.all(np.isfinite(np.asarray(x))))


class Method(Protocol):
    """One optimiser on a `Problem`; the driver calls init or load, then step until done.

    States are the method's own (a dict of arrays and Python values); `dump` turns one into
    something a checkpoint stores and `load` back (with the start point z0 for structure).
    """

    def init(self, z0: np.ndarray) -> Any:
        """The state at the start point z0 (no iteration done)."""
        ...

    def warmup(self, state: Any) -> None:
        """Compile what `step` runs, without changing `state` (so compile time is apart)."""
        ...

    def step(self, state: Any) -> tuple[Any, dict]:
        """One iteration: (new state, info) with info keys z (the current point), loss,
        grad_norm (or None), evals (objective evaluations), done (converged), and optionally
        empty (the method ended without a further step)."""
        ...

    def dump(self, state: Any) -> dict:
        ...

    def load(self, d: dict, z0: np.ndarray) -> Any:
        ...
