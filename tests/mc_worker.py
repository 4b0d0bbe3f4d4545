"""Subprocess helper of test_montecarlo.py: one small sweep with a chosen device count, or one
process of a multi-process (jax.distributed) sweep; process 0 writes the samples to --out.

    python tests/mc_worker.py --devices 2 --samples 64 --chunk 64 --out r.npz
    python tests/mc_worker.py --devices 1 --coordinator 127.0.0.1:PORT --num-processes 2 --process-id I ...
"""

import argparse
import os
import sys

ap = argparse.ArgumentParser()
ap.add_argument("--devices", type=int, required=True)
ap.add_argument("--samples", type=int, default=64)
ap.add_argument("--chunk", type=int, default=64)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--duration", type=float, default=1.0)
ap.add_argument("--out", required=True)
ap.add_argument("--coordinator", default=None)
ap.add_argument("--num-processes", type=int, default=1)
ap.add_argument("--process-id", type=int, default=0)
ap.add_argument("--hardware", action="store_true", help="the realistic-hardware experiment of test_hardware.py")
ap.add_argument("--xla-flags", default="", help="XLA flags of this process, before the project's (which they override)")
ap.add_argument("--robot-block", type=int, default=None, help="override programs.ROBOT_BLOCK (a negative control)")
ap.add_argument("--min-local", type=int, default=None, help="override programs.MIN_LOCAL_BATCH (a negative control)")
args = ap.parse_args()

# Before jax is imported: the device count of this process (the parent's flags are inherited
# through XLA_FLAGS, so they are replaced, not added to).
os.environ.pop("XLA_FLAGS", None)
if args.xla_flags:
    os.environ["XLA_FLAGS"] = args.xla_flags
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from twsbr_jax.host import configure  # noqa: E402

configure(devices=args.devices)

import numpy as np  # noqa: E402

from twsbr_jax import montecarlo as mc  # noqa: E402
from twsbr_jax.montecarlo import programs  # noqa: E402

if args.robot_block is not None:
    programs.ROBOT_BLOCK = args.robot_block
if args.min_local is not None:
    programs.MIN_LOCAL_BATCH = args.min_local

if args.coordinator:
    mc.init_distributed(args.coordinator, args.num_processes, args.process_id)

import jax  # noqa: E402

from tests_mc_setup import experiment  # noqa: E402

exp = experiment(args.duration)
if args.hardware:
    from tests_mc_setup import hardware_experiment  # noqa: E402

    exp = hardware_experiment(args.duration)
res = mc.run_sweep(exp, args.samples, args.seed, chunk=args.chunk, progress=False)
if jax.process_index() == 0:
    np.savez(args.out, n_devices=res.n_devices, n_processes=jax.process_count(), **res.samples)
print(f"process {jax.process_index()}/{jax.process_count()}: {res.n_devices} devices, chunk {res.chunk}", flush=True)
