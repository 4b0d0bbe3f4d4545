"""Per-robot status codes of a rollout (no jax: NumPy summaries read them too).

ok: ran to the end upright; fell: |alpha| passed the fall angle (the state froze there);
nonfinite: the state went non-finite (frozen at the last finite state); invalid: the robot's
parameters are invalid (simulated with the nominal model, its numbers discarded).
"""

OK, FELL, NONFINITE, INVALID = 0, 1, 2, 3
STATUS_NAMES = {OK: "ok", FELL: "fell", NONFINITE: "nonfinite", INVALID: "invalid"}
