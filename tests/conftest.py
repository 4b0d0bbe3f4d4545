"""Test configuration.

`twsbr_jax.configure()` runs first, before jax is imported, as the command line does: one XLA
host device per usable core and the XLA:CPU settings. float64 is NOT switched on for the suite:
the float32 paths are tested as shipped, and a test that needs float64 asks for it with the
`x64` fixture (switched on for that test, off again after it).
"""

import twsbr_jax

twsbr_jax.configure()

import jax  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def x64():
    """float64 for one test (tight tolerances, validation against independent derivations)."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


@pytest.fixture(scope="module")
def x64_module():
    """float64 for a module-scoped fixture's lifetime (its objects are built and used in float64)."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)
