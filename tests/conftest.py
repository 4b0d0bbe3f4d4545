"""Test configuration.

twsbr_jax is imported first so that it can expose one XLA host device per core (it must set
XLA_FLAGS before jax is imported). float64 is enabled for the whole suite: tight tolerances need
it, and every float32 path in the library casts its inputs explicitly, so float32 runs stay
float32 (tests that check float32 pass dtype=jnp.float32).
"""

import twsbr_jax  # noqa: F401  (before jax)
import jax

jax.config.update("jax_enable_x64", True)
