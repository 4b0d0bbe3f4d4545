"""The shipped `--gains tuned` on the robot they were tuned for, on robots they never saw.

The full claim (1 024 fresh robots, both profiles, every gain set) is measured by
`python -m benchmarks.shipped_gains` (benchmarks/results/shipped_gains.md); this test checks
its core on 64 of those robots, so that a change of the simulator that breaks the shipped gains
is seen in CI.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twsbr_jax.benchmarks.shipped_gains import PROFILES, SEED
from twsbr_jax.cli.main import main

# A gain set tuned by the shipped recipe that does not beat the default gains (the negative control).
WORSE = Path(__file__).parent.parent / "benchmarks/results/tuned_realistic_runs/lr01_from_default_gains.json"


def _study(gains, tmp_path, samples=64):
    out = tmp_path / Path(gains).stem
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
    # keep 99.2 %), so the check above can fail.
    nominal = _study("tuned-nominal", tmp_path)
    assert np.mean(nominal["status"] == 0) < 0.5
    # The shipped set tracks these robots better than the default gains (p95 of the error after
    # 5 s: 0.51 of the default gains' over the benchmark's 1 024 robots; a bound of 0.75 leaves
    # room for 64 robots' sampling spread). Negative control: a set tuned by the same recipe at
    # learning rate 0.1 from the default gains (held-out p95 62.1 against 53.2 mm) fails it.
    default = _study("default", tmp_path)
    worse = _study(str(WORSE), tmp_path)
    p95 = {name: np.percentile(s["max_position_error_after_settle_m"][s["status"] == 0], 95)
           for name, s in (("tuned", tuned), ("default", default), ("worse", worse))}
    assert p95["tuned"] < 0.75 * p95["default"], p95
    assert not p95["worse"] < 0.75 * p95["default"], p95
