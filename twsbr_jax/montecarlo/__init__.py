"""Monte Carlo robustness studies: many uncertain robots, reproducible, on every device.

Modules, in the order data flows: `uncertainty` (what is uncertain, how sample i is drawn),
`experiment` (a Setup plus the spec; one sample's run), `programs` (mesh, compile cache),
`sweep` (every sample, chunked and sharded), `replay` (trajectories of chosen samples),
`gradients` (d metric / d parameter per sample), `statistics` (NumPy summaries).
The names below are the package's public API.
"""

from twsbr_jax.montecarlo.experiment import MAX_OVERRIDES, Experiment, make_experiment, override_table
from twsbr_jax.montecarlo.gradients import Gradients, gradient_sensitivity
from twsbr_jax.montecarlo.programs import (
    AXIS, DEFAULT_CHUNK_PER_DEVICE, MIN_LOCAL_BATCH, device_mesh, init_distributed,
)
from twsbr_jax.montecarlo.replay import NOMINAL, Replay, replay, trajectories
from twsbr_jax.montecarlo.statistics import (
    cvar, gradient_summary, metric_names, rank_sensitivity, summarize_samples,
)
from twsbr_jax.montecarlo.sweep import SweepResult, chunk_size, run_sweep
from twsbr_jax.sim.status import FELL, INVALID, NONFINITE, OK, STATUS_NAMES
