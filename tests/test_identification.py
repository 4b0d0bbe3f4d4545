"""System identification (issue 19): the log format and its refusals, the fittable fields, the
covariance report, and fits of simulated logs whose truth is known (docs/identification.md)."""

import json
import math

import numpy as np
import pytest

from tests.test_cli_reliability import _run
from twsbr_jax.identification import fields as fm
from twsbr_jax.identification.log import REQUIRED, LogError, csv_bytes, from_arrays, read_log


def _columns(n=6, period=0.005):
    t = np.arange(n) * period
    return {"time": t, "torque_right": 0.1 * np.sin(t), "torque_left": 0.1 * np.cos(t),
            "encoder_right": np.arange(n, dtype=float), "encoder_left": -np.arange(n, dtype=float),
            "gyro_pitch": 0.01 * t, "gyro_yaw": 0 * t, "accel_x": 0 * t, "accel_z": 9.81 + 0 * t}


def test_log_round_trips_and_refuses_bad_columns(tmp_path):
    cols = _columns()
    good = from_arrays(cols)  # negative control: the log the refusals start from is accepted
    path = tmp_path / "log.csv"
    path.write_bytes(csv_bytes(good))
    back = read_log(path)
    # The CSV holds 10 significant digits: 1e-9 relative is its rounding (5e-10) with margin.
    assert all(np.allclose(back.columns[c], good.columns[c], rtol=1e-9, atol=1e-12) for c in REQUIRED)
    np.savez(tmp_path / "log.npz", **cols)
    assert read_log(tmp_path / "log.npz").rows == good.rows
    bad_cases = {
        "encoder_left": {k: v for k, v in cols.items() if k != "encoder_left"},  # missing
        "time": {**cols, "time": cols["time"][[0, 2, 1, 3, 4, 5]]},  # not increasing
        "gyro_pitch": {**cols, "gyro_pitch": np.where(np.arange(6) == 3, np.nan, cols["gyro_pitch"])},
        "encoder_right": {**cols, "encoder_right": cols["encoder_right"] + 0.5},  # not whole counts
    }
    for column, bad in bad_cases.items():
        with pytest.raises(LogError, match=f"'{column}'"):
            from_arrays(bad)


def test_encoder_counts_are_taken_from_the_logs_first_row():
    # The replay's encoders count from its start; a logged counter that did not read zero at
    # the first row (a robot powered on earlier) gives the same angles.
    from twsbr_jax.identification.fit import measured_readings

    cols = _columns()
    base = measured_readings(from_arrays(cols), 1320.0)
    shifted = measured_readings(from_arrays({**cols, "encoder_right": cols["encoder_right"] + 1000,
                                             "encoder_left": cols["encoder_left"] - 7}), 1320.0)
    np.testing.assert_array_equal(shifted, base)
    # Half a count above each count's edge, counted from the first row.
    np.testing.assert_allclose(base[0], (np.arange(6) + 0.5) * 2 * math.pi / 1320, rtol=1e-15)
    # Negative control: the other channels are not shifted.
    other = measured_readings(from_arrays({**cols, "gyro_pitch": cols["gyro_pitch"] + 1.0}), 1320.0)
    np.testing.assert_allclose(other[2] - base[2], 1.0, rtol=1e-12)


@pytest.mark.parametrize("bad", ["missing", "nan", "time"])
def test_identify_refuses_a_bad_log_before_any_work(bad, tmp_path, capsys):
    cols = _columns()
    if bad == "missing":
        del cols["accel_z"]
        column = "accel_z"
    elif bad == "nan":
        cols["gyro_yaw"] = np.where(np.arange(6) == 2, np.nan, 0.0)
        column = "gyro_yaw"
    else:
        cols["time"] = cols["time"][::-1].copy()
        column = "time"
    lines = [",".join(cols)] + [",".join(repr(float(cols[c][i])) for c in cols) for i in range(6)]
    (tmp_path / "log.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    status, err, compiles = _run(["identify", "--data", str(tmp_path / "log.csv"), "--scenario", "figure8",
                                  "--hardware", "realistic", "--fit", "body_mass", "--out", str(out)], capsys)
    assert status == 2 and len(err) == 1 and f"'{column}'" in err[0], err
    assert compiles == 0 and not out.exists()


def test_identify_refuses_a_log_of_another_control_rate(tmp_path, capsys):
    # The paper's realistic robot runs at 200 Hz (5 ms); a 1 ms log is another robot's.
    (tmp_path / "log.csv").write_bytes(csv_bytes(from_arrays(_columns(period=0.001))))
    status, err, compiles = _run(["identify", "--data", str(tmp_path / "log.csv"), "--scenario", "figure8",
                                  "--hardware", "realistic", "--fit", "body_mass", "--out", str(tmp_path / "o")],
                                 capsys)
    assert status == 2 and "'time'" in err[0] and "control period" in err[0] and compiles == 0, err


def test_fit_fields_are_checked():
    assert [f.name for f in fm.parse_fit("body_mass,gyro_bias_pitch", motors=False)] == ["body_mass", "gyro_bias_pitch"]
    for text, needle in (("delay", "not differentiable"), ("mass", "unknown field"), ("body_mass,body_mass", "twice"),
                         ("torque_constant", "no DC motors"), ("body_mass,", "comma-separated")):
        with pytest.raises(ValueError, match=needle):
            fm.parse_fit(text, motors=False)
    assert fm.parse_fit("torque_constant", motors=True)[0].log  # negative control of the motors refusal
    with pytest.raises(ValueError, match="must be > 0"):
        fm.to_coordinate(fm.FITTABLE["body_mass"], 0.0)


def test_simulate_log_needs_sensors_and_every_step(tmp_path, capsys):
    base = ["simulate", "--scenario", "setpoint", "--duration", "0.1", "--log", "--no-plots"]
    status, err, compiles = _run([*base, "--out", str(tmp_path / "a")], capsys)  # ideal hardware: no sensors
    assert status == 2 and "sensors" in err[0] and compiles == 0, err
    status, err, compiles = _run([*base, "--hardware", "realistic", "--save-every", "10", "--out", str(tmp_path / "b")],
                                 capsys)
    assert status == 2 and "--save-every" in err[0] and compiles == 0, err


def test_covariance_sandwich_against_gauss_newton():
    from twsbr_jax.identification.fit import CHANNELS, _covariance

    rng = np.random.default_rng(0)
    k, rows = len(CHANNELS), 2000
    t = np.linspace(0, 10, rows)
    # Two smooth sensitivities and one the data do not depend on (a zero column).
    J = np.zeros((k * rows, 3))
    J[:, 0] = np.tile(np.sin(t), k)
    J[:, 1] = np.tile(np.cos(0.7 * t) + 0.3, k)
    white = rng.standard_normal(k * rows)
    se, corr, se_gn, lag = _covariance(J, white, rows, 3)
    assert math.isinf(se[2]) and math.isinf(se_gn[2]) and corr[0][2] is None
    # White residuals: the sandwich is Gauss-Newton's covariance; 25 % covers the sandwich's own
    # sampling spread at a lag window of a few steps over 2000 rows (measured 3 % here).
    assert np.allclose(se[:2], se_gn[:2], rtol=0.25) and lag <= 10
    # Negative control: AR(1) residuals (phi 0.98, a 50-step memory like the replay's) carry far
    # less information than their count; Gauss-Newton then understates the errors (by
    # sqrt((1 + phi) / (1 - phi)) = 7 for smooth sensitivities) and the sandwich does not.
    e = np.zeros((k, rows))
    z = rng.standard_normal((k, rows))
    for i in range(1, rows):
        e[:, i] = 0.98 * e[:, i - 1] + math.sqrt(1 - 0.98**2) * z[:, i]
    se, _, se_gn, lag = _covariance(J, e.reshape(-1), rows, 3)
    assert np.all(se[:2] > 3 * se_gn[:2]) and lag > 50


# ------------------------------------------------------------------ slow: fits of simulated logs
def _simulate_log(out, scenario, *extra):
    from twsbr_jax.cli.main import main

    assert main(["simulate", "--scenario", scenario, "--duration", "5", "--hardware", "realistic", "--log",
                 "--no-plots", *extra, "--out", str(out)]) == 0
    return out / "log.csv"


@pytest.mark.slow
def test_identify_figure8_log_of_another_robot(tmp_path):
    """A 5 s figure-eight log of a robot 15 % heavier, its centre of mass 10 % lower and its gyro
    biased 0.008 rad/s (the preset: 0.005), with noise, quantization and delay on."""
    from twsbr_jax.cli.main import main

    truth = {"body_mass": 2.5 * 1.15, "com_height": 0.35 * 0.9, "gyro_bias_pitch": 0.008}
    log = _simulate_log(tmp_path / "sim", "figure8", "--param", f"body_mass={truth['body_mass']}",
                        "--param", f"com_height={truth['com_height']}", "--hw-param", "gyro_bias_pitch=0.008")
    assert main(["identify", "--data", str(log), "--scenario", "figure8", "--hardware", "realistic",
                 "--fit", "body_mass,com_height,gyro_bias_pitch", "--out", str(tmp_path / "id")]) == 0
    rec = json.loads((tmp_path / "id" / "identified.json").read_text())
    est, se = rec["estimates"], rec["std_errors"]
    assert (tmp_path / "id" / "measured_vs_predicted.png").stat().st_size > 0
    # The pendulum's mass and height are told apart only through a combination: flagged, never
    # a silent number.
    assert not rec["identifiable"]["body_mass"] and not rec["identifiable"]["com_height"]
    assert any("body_mass and com_height" in w and "correlation" in w for w in rec["warnings"])
    assert rec["identifiable"]["gyro_bias_pitch"]
    # The bias within 10 % of the truth. Over the 20 sensor seeds of `python -m
    # benchmarks.identify_coverage` (benchmarks/results/identify_coverage.json) the 5 s
    # figure-eight estimates scatter by 3.0 % (std; 6.1 % at most), so 10 % is 3.3 of that
    # spread. The sandwich errors are not the bound here: on these short logs they understate the
    # seed-to-seed scatter 2.3-fold (standardized errors of std 2.2-2.5; the 20 s excite logs: 1.1-1.3),
    # so "within 3 of them" holds on 14 to 17 of the 20 seeds (docs/identification.md).
    b, b_true = est["gyro_bias_pitch"], truth["gyro_bias_pitch"]
    assert abs(b - b_true) < 0.1 * b_true, (b, se["gyro_bias_pitch"])
    # Negative control: the log of the same robot with the preset's bias (0.005 rad/s) is fitted
    # far from 0.008, so the 10 % check can fail (the bound is a statement about this log, not a
    # window every fit lands in).
    log2 = _simulate_log(tmp_path / "sim2", "figure8", "--param", f"body_mass={truth['body_mass']}",
                         "--param", f"com_height={truth['com_height']}", "--hw-param", "gyro_bias_pitch=0.005")
    assert main(["identify", "--data", str(log2), "--scenario", "figure8", "--hardware", "realistic", "--no-plots",
                 "--fit", "body_mass,com_height,gyro_bias_pitch", "--out", str(tmp_path / "id2")]) == 0
    b2 = json.loads((tmp_path / "id2" / "identified.json").read_text())["estimates"]["gyro_bias_pitch"]
    assert not abs(b2 - b_true) < 0.1 * b_true, b2
    assert abs(b2 - 0.005) < 0.1 * 0.005, b2  # ... and lands at its own truth
    # The truth lies far outside 3 white-residual Gauss-Newton errors (they understate the errors
    # of this coloured residual: the sandwich is needed).
    gn = rec["std_errors_gauss_newton"]["gyro_bias_pitch"]
    assert abs(b - b_true) > 3 * gn
    assert se["gyro_bias_pitch"] > 5 * gn
    assert 0.8 < rec["residuals"]["residual_std"] < 1.2  # the second pass's weights: unit residual by design


@pytest.mark.slow
def test_straight_line_log_cannot_identify_the_yaw_inertia(tmp_path):
    from twsbr_jax.identification.fields import parse_fit
    from twsbr_jax.identification.fit import identify
    from twsbr_jax.identification.log import read_log
    from twsbr_jax.model import hardware as hwm
    from twsbr_jax.model.params import Params
    from twsbr_jax.scenarios.named import scenario
    from twsbr_jax.sim.setup import make_setup

    log = read_log(_simulate_log(tmp_path / "sim", "line", "--param", "body_mass=2.875"))
    sc = scenario("line", None, 5.0)
    setup = make_setup(Params.paper(), sc.reference, hardware=hwm.realistic("paper"), duration=5.0, alpha0=sc.alpha0)
    res = identify(setup, log, parse_fit("body_mass,body_inertia_yaw", motors=True))
    assert not res.identifiable["body_inertia_yaw"]
    assert any(w.startswith("body_inertia_yaw") and "not identifiable" in w for w in res.warnings)
    # The structured reason --identified reads (the straight line leaves the yaw inertia at the
    # edge of its range or with a standard error too large, depending on the noise).
    assert res.reasons["body_inertia_yaw"] in ("at_edge", "standard_error_too_large", "uninformed")
    assert res.to_json()["reasons"] == res.reasons
    # Negative control: the same fit's body_mass is informed by the same log.
    assert res.identifiable["body_mass"] and res.std_errors["body_mass"] is not None
    assert "body_mass" not in res.reasons


def test_a_log_in_other_units_is_refused(tmp_path, capsys):
    from twsbr_jax.identification.log import check_units

    cols = _columns()
    check_units(from_arrays(cols), 9.81)  # negative control: m/s^2 passes
    cols["accel_z"] = cols["accel_z"] / 9.81  # the accelerometer in g
    with pytest.raises(LogError, match="'accel_z' averages 1"):
        check_units(from_arrays(cols), 9.81)
    path = tmp_path / "log.csv"
    path.write_bytes(csv_bytes(from_arrays({**cols, "time": np.arange(6) * 0.005})))
    status, err, compiles = _run(["identify", "--data", str(path), "--scenario", "figure8", "--hardware", "realistic",
                                  "--fit", "body_mass", "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and len(err) == 1 and "'accel_z'" in err[0] and compiles == 0, err


def test_units_that_do_not_fit_are_named():
    from twsbr_jax.identification.fit import CHANNELS, Identification

    f = fm.FITTABLE["body_mass"]
    rng = np.random.default_rng(0)
    pred = rng.standard_normal((8, 200))
    noise = np.full(8, 0.1)
    base = Identification(*([None] * 19))._replace(
        fields=(f,), estimates={"body_mass": 25.0}, start={"body_mass": 2.5}, std_errors={"body_mass": 0.5},
        relative_std_errors={"body_mass": 0.02}, at_edge=(), measured=pred + 0.1 * rng.standard_normal((8, 200)),
        predicted=pred[:6], predicted_torque=pred[6:], noise_std=noise)
    assert base.units_misfit() is None  # negative control: logged = predicted + noise
    for i, factor in ((CHANNELS.index("torque_left"), 1e3), (CHANNELS.index("gyro_pitch"), 180 / np.pi),
                      (CHANNELS.index("accel_x"), 1 / 9.81)):
        m = base.measured.copy()
        m[i] *= factor
        msg = base._replace(measured=m).units_misfit()
        assert msg is not None and msg.startswith(f"column {CHANNELS[i]!r}") and "units" in msg, msg
    # A field pinned at the edge of its range by the log is a units error; one the log does not
    # pin down there (a straight line and the yaw inertia) is a warning only.
    edge = base._replace(at_edge=("body_mass",))
    msg = edge.units_misfit()
    assert msg is not None and msg.startswith("body_mass: the fit ran to 25 kg") and "units" in msg
    assert edge._replace(relative_std_errors={"body_mass": 3.0}).units_misfit() is None


def test_every_fittable_field_has_an_excitation_hint():
    assert set(fm.EXCITATION) == set(fm.FITTABLE)
    assert "--scenario excite" in fm.excitation_hint("body_inertia_yaw") and "turning" in fm.excitation_hint("track")
    assert "longer" in fm.excitation_hint("track", "excite")  # an excite log is told to be longer or stronger


@pytest.mark.slow
def test_torques_in_millinewton_metres_are_a_units_error_and_an_excite_log_is_identified(tmp_path, capsys):
    """A 20 s excite log of the robot of the figure-eight test: identified (the negative control
    of the units error, and a log the hint's scenario gives); the same log with its torques in
    mN m reads 1000x the replay's torques: exit 2 naming the column, no result.

    20 s, not 5: the 5 s sandwich errors understate the scatter (docs/identification.md), and a
    5 s excite log's body mass moved from 2.5 to 3.8 of its errors (2.940 -> 2.966 kg, error
    0.024 kg) with nothing but rounding-level changes of the simulation (2026-12-22). The 20 s
    errors cover: 19 of 20 seeds at 95 % (benchmarks/results/identify_coverage_excite_20s.json)."""
    from twsbr_jax.cli.main import main

    log = _simulate_log(tmp_path / "sim", "excite", "--param", "body_mass=2.875", "--param", "com_height=0.315",
                        "--duration", "20")
    base = ["identify", "--scenario", "excite", "--hardware", "realistic", "--fit", "body_mass,com_height", "--no-plots"]
    assert main([*base, "--data", str(log), "--out", str(tmp_path / "id")]) == 0
    rec = json.loads((tmp_path / "id" / "identified.json").read_text())
    for name, truth in (("body_mass", 2.875), ("com_height", 0.315)):
        assert abs(rec["estimates"][name] - truth) < 3 * rec["std_errors"][name], rec
    assert set(rec["excitation_hints"]) == {n for n, ok in rec["identifiable"].items() if not ok}
    cols = {**read_log(log).columns}
    cols["torque_right"], cols["torque_left"] = 1e3 * cols["torque_right"], 1e3 * cols["torque_left"]
    (tmp_path / "mNm.csv").write_bytes(csv_bytes(from_arrays(cols)))
    capsys.readouterr()
    status, err, _ = _run([*base, "--data", str(tmp_path / "mNm.csv"), "--out", str(tmp_path / "bad")], capsys)
    assert status == 2 and len(err) == 1 and "'torque_right'" in err[0] and "units" in err[0], err
    assert not (tmp_path / "bad" / "identified.json").exists()
