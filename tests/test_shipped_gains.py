"""The shipped `--gains tuned` on the robot they were tuned for, on robots they never saw.

The full claim (1 024 fresh robots, both profiles, every gain set) is measured by
`python -m benchmarks.shipped_gains` (benchmarks/results/shipped_gains.md); this test checks
its core on 64 of those robots, so that a change of the simulator that breaks the shipped gains
is seen in CI.
"""

from __future__ import annotations

import numpy as np
import pytest

from twsbr_jax.benchmarks.shipped_gains import PROFILES, SEED
from twsbr_jax.cli.main import main


def _study(gains, tmp_path, samples=64):
    out = tmp_path / gains
    args = ["montecarlo", "--scenario", "figure8", "--uncertainty", "0.2", "--samples", str(samples), "--seed",
            str(SEED), "--gains", gains, *PROFILES["realistic"], "--bands", "0", "--grad-samples", "0", "--no-plots",
            "--no-progress", "--out", str(out)]
    assert main(args) == 0
    return np.load(out / "samples.npz")


@pytest.mark.slow
def test_shipped_tuned_gains_keep_fresh_realistic_robots_up(tmp_path):
    tuned = _study("tuned", tmp_path)
    assert np.all(tuned["status"] == 0), np.bincount(tuned["status"])
    # Negative control: the same 64 robots are hard enough that the gains tuned for the ideal
    # nominal robot lose most of them (none of 1 024 stay up in the benchmark; the default gains
    # keep 98 %), so the check above can fail.
    nominal = _study("tuned-nominal", tmp_path)
    assert np.mean(nominal["status"] == 0) < 0.5
