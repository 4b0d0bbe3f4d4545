"""twsbr-jax: a differentiable JAX simulator of a two-wheeled self-balancing robot and of the
robust nominal-model controller of Cuong & Co (2024)."""

import os as _os
import sys as _sys

# XLA runs one host device on one core; expose one device per core so that sharded Monte Carlo
# uses the whole machine without the user knowing the flag. Only possible before jax is imported,
# and never overrides a user's own setting.
#
# XLA's CPU runtime launches every fused kernel of a loop body separately (some 0.3 us each, and
# a closed-loop step is 80 kernels forward, 300 in reverse mode), except for while loops whose
# bytes accessed fall under `xla_cpu_small_while_loop_byte_threshold` (1 kB by default), which it
# compiles into one function. At 20 MB every rollout loop of up to some 500 robots per device is
# compiled that way (same results up to rounding; measured 1.7x faster forward at 256 robots,
# 4 to 8x faster one-robot forward, Jacobian and gradient for tuning), while larger batches,
# where the launches are amortized, and the loops of checkpoint=0, which store every
# intermediate (at 1 GB their compile took 12 s instead of 5.5 s, for a slower gradient), keep
# the per-kernel runtime. Again only before jax is imported, and only when the user sets no
# backend options of their own.
SMALL_LOOP_BYTES = 20_000_000
if "jax" not in _sys.modules:
    _flags = _os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in _flags:
        _flags += f" --xla_force_host_platform_device_count={_os.cpu_count() or 1}"
    if "xla_backend_extra_options" not in _flags:
        _flags += f" --xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold={SMALL_LOOP_BYTES}"
    _os.environ["XLA_FLAGS"] = _flags.strip()

from .params import Params, PRESETS, field_names, validity_mask, unchecked  # noqa: E402
from .dynamics import (  # noqa: E402
    accelerations,
    mass_matrix,
    coriolis_matrix,
    gravity_vector,
    bias_forces,
    input_matrix,
    friction_forces,
    energy,
)
from .integrators import State, rk4, semi_implicit_euler, state_derivative  # noqa: E402
from .references import SetPoint, Figure8, Line, Turn, lean_angle  # noqa: E402
from .disturbances import Disturbance  # noqa: E402
from .controller import (  # noqa: E402
    Gains,
    ControllerConfig,
    ControllerParams,
    make_controller,
    critical_c,
    sigma_gain,
    load_gains,
    save_gains,
    lqr_gain,
    upright_linearization,
)
from .rollout import (  # noqa: E402
    RolloutConfig,
    rollout,
    simulate,
    summarize,
    initial_state,
    OK,
    FELL,
    NONFINITE,
    INVALID,
    STATUS_NAMES,
)

__version__ = "0.1.0"
