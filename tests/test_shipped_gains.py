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
from twsbr_jax.model.hardware import realistic

RUNS = Path(__file__).parent.parent / "benchmarks/results/tuned_realistic_runs"
# A gain set tuned by the shipped recipe that does not beat the default gains (the negative control).
WORSE = RUNS / "lr01_from_default_gains.json"
# The shipped set before its last run, which was tuned against the full 12 V (the negative control
# of the supply check).
NO_MARGIN = RUNS / "run2_gains.json"


def _study(gains, tmp_path, samples=64):
    out = tmp_path / Path(gains).stem
    args = ["montecarlo", "--scenario", "figure8", "--uncertainty", "0.2", "--samples", str(samples), "--seed",
            str(SEED), "--gains", gains, *PROFILES["realistic"], "--bands", "0", "--grad-samples", "0", "--no-plots",
            "--no-progress", "--out", str(out)]
    assert main(args) == 0
    return np.load(out / "samples.npz")


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """The shipped set's study of the 64 robots, run once for both tests."""
    return _study("tuned", tmp_path_factory.mktemp("tuned"))


@pytest.mark.slow
def test_shipped_tuned_gains_keep_fresh_realistic_robots_up(tuned, tmp_path):
    assert np.all(tuned["status"] == 0), np.bincount(tuned["status"])
    # Negative control: the same 64 robots are hard enough that the gains tuned for the ideal
    # nominal robot lose most of them (none of 1 024 stay up in the benchmark; the default gains
    # keep 99.3 %), so the check above can fail.
    nominal = _study("tuned-nominal", tmp_path)
    assert np.mean(nominal["status"] == 0) < 0.5
    # The shipped set tracks these robots better than the default gains (p95 of the error after
    # 5 s: 0.50 of the default gains' over the benchmark's 1 024 robots; a bound of 0.75 leaves
    # room for 64 robots' sampling spread). Negative control: a set tuned by the same recipe at
    # learning rate 0.1 from the default gains (held-out p95 62.1 against 53.2 mm when it was tuned,
    # before the estimator started settled) fails it.
    default = _study("default", tmp_path)
    worse = _study(str(WORSE), tmp_path)
    p95 = {name: np.percentile(s["max_position_error_after_settle_m"][s["status"] == 0], 95)
           for name, s in (("tuned", tuned), ("default", default), ("worse", worse))}
    assert p95["tuned"] < 0.75 * p95["default"], p95
    assert not p95["worse"] < 0.75 * p95["default"], p95


@pytest.mark.slow
def test_shipped_tuned_gains_ask_no_more_than_the_supply(tuned, tmp_path):
    # The paper's realistic profile has a 12 V supply and a 5 A driver. What the controller asks
    # before they limit it stays within both on these 64 fresh robots (on the benchmark's 1 024:
    # 11.87 V and 1.04 A at most). The demand is mostly back-EMF: the figure eight's fastest
    # wheel turns at 9.4 rad/s on the nominal robot, 8.5 V through Kb N = 0.9 V s/rad, and up to
    # 10.6 V on a robot whose wheels are 20 % small, so the gains have about 1.4 V for torque there.
    profile = realistic("paper")
    supply, driver = profile.voltage_limit, profile.current_limit
    assert (supply, driver) == (12.0, 5.0)  # the numbers this comment and the benchmark quote
    assert np.max(tuned["max_abs_voltage_demand_V"]) <= supply, np.max(tuned["max_abs_voltage_demand_V"])
    assert np.max(tuned["max_abs_current_demand_A"]) <= driver
    # Negative control: the set tuned against the full 12 V (run 2 of the chain) asks more than
    # the supply of two of these robots (12.06 V at most).
    no_margin = _study(str(NO_MARGIN), tmp_path)
    assert np.max(no_margin["max_abs_voltage_demand_V"]) > supply
