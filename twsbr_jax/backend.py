"""Backend-specific program tricks, in one place, each switched off where it does not pay.

XLA:CPU materialization (`materialize`). XLA's CPU fusion pass copies every cheap producer into
each consumer's loop (there is no multi-output loop fusion on the CPU), so a value read by ten
consumers, e.g. an RK4 stage or sin(alpha), is computed ten times per robot, and
`optimization_barrier` is removed before fusion. A division is "expensive" for the fusion pass,
so its result is computed once and stored: `v / one`, with `one = 1 + 0 * v` a runtime array
that XLA cannot fold away (0 * v is not 0 for floats: NaN, inf). It is exact for every input
(v / 1 = v; a non-finite v stays non-finite) and costs one vector division. Measured with it on
the CPU: the figure-eight forward pass 1.3-1.7x faster at 64-4096 robots. On GPU and TPU the
fusion pass has multi-output fusion and the division would be pure cost, so it is the identity
there. The gradient does not see it (`one` is under stop_gradient, d(v / 1)/dv = 1).

The other CPU setting, XLA's small-while-loop threshold, is a process flag: see `host`.
"""

from __future__ import annotations

import jax


def cpu_tricks_enabled() -> bool:
    """Whether the program being traced targets XLA:CPU (the default backend)."""
    return jax.default_backend() == "cpu"


def materialize(v):
    """v, computed once per robot and stored, on XLA:CPU; v itself on other backends."""
    if not cpu_tricks_enabled():
        return v
    one = jax.lax.stop_gradient(1 + 0 * v)
    return v / one
