"""From identification to tuning (issue 19, point 3): `--identified identified.json` on tune and
montecarlo makes the identified robot the nominal model and its standard errors the box."""

import json

import numpy as np
import pytest

from tests.test_cli_reliability import _run
from twsbr_jax.identification.identified import MAX_RELATIVE, STD_MULTIPLE, load_identified

# A robot 40 % heavier than the paper preset (2.5 kg body): outside its +-20 % box.
MASS, MASS_SE = 3.5, 0.05
HEIGHT, HEIGHT_SE = 0.30, 0.1  # a loosely identified centre-of-mass height (33 %): the 50 % cap binds


def _identified(path, **changes):
    rec = {"fields": ["body_mass", "com_height", "body_inertia_yaw", "wheel_mass"], "preset": "paper",
           "estimates": {"body_mass": MASS, "com_height": HEIGHT, "body_inertia_yaw": 0.5, "wheel_mass": 0.4},
           "std_errors": {"body_mass": MASS_SE, "com_height": HEIGHT_SE, "body_inertia_yaw": 0.01, "wheel_mass": 0.3},
           "identifiable": {"body_mass": False, "com_height": False, "body_inertia_yaw": False, "wheel_mass": False},
           "warnings": ["body_inertia_yaw: not identifiable: the fit ran to 0.5 kg m^2, 10x from its start",
                        "wheel_mass: not identifiable: standard error 0.3 kg (above 50% relative)",
                        "body_mass and com_height: not identifiable separately: correlation -0.9990"],
           "reasons": {"body_inertia_yaw": "at_edge", "wheel_mass": "standard_error_too_large",
                       "body_mass": "correlated", "com_height": "correlated"}}
    rec.update(changes)
    path.write_text(json.dumps(rec))
    return path


def test_identified_file_becomes_nominal_model_and_box(tmp_path):
    ident = load_identified(_identified(tmp_path / "identified.json"), "paper")
    assert ident.plant == {"body_mass": MASS, "com_height": HEIGHT}
    assert ident.half_widths["body_mass"] == pytest.approx(STD_MULTIPLE * MASS_SE)
    assert ident.half_widths["com_height"] == pytest.approx(MAX_RELATIVE * HEIGHT)  # 3 x 0.1 m capped
    # Fields flagged only for their correlation keep their estimates (the box holds the
    # combination); the field the fit ran to the edge with, and the one whose standard error is
    # too large, keep the preset's value and spread, and say so.
    assert ident.kept.keys() == {"body_inertia_yaw", "wheel_mass"} and not set(ident.kept) & set(ident.plant)
    spec = dict(ident.uncertainty(0.2).params)
    assert spec["body_mass"].abs == pytest.approx(0.15) and spec["body_mass"].rel == 0.0
    assert spec["body_inertia_yaw"].rel == 0.2 and spec["wheel_mass"].rel == 0.2  # the preset's spread


@pytest.mark.parametrize("bad,needle", [
    ({"preset": "twipr"}, "'twipr' preset"),
    ({"estimates": {"body_mass": None, "com_height": 0.3, "body_inertia_yaw": 0.5, "wheel_mass": 0.4}},
     "estimate of body_mass"),
    ({"fields": ["body_mas"]}, "'body_mas'"),
    ({"reasons": {"body_mass": "too_wet"}}, "'too_wet'"),
    ("not json", "not JSON"),
    ({"std_errors": None, "fields": None}, None),
])
def test_bad_identified_file_is_refused_before_any_work(bad, needle, tmp_path, capsys):
    path = tmp_path / "identified.json"
    if isinstance(bad, str):
        path.write_text(bad)
    elif bad.get("fields", 1) is None:
        path.write_text(json.dumps({"estimates": {}}))  # no 'fields': not an identify output
        needle = "'fields'"
    else:
        _identified(path, **bad)
    for cmd in (["montecarlo", "--samples", "4"], ["tune", "--objective", "cvar", "--samples", "4"]):
        out = tmp_path / cmd[0]
        status, err, compiles = _run([*cmd, "--scenario", "setpoint", "--duration", "0.5", "--identified", str(path),
                                      "--no-plots", "--no-progress", "--out", str(out)], capsys)
        assert status == 2 and len(err) == 1 and needle in err[0] and "--identified" in err[0], err
        assert compiles == 0 and not (out / "summary.json").exists() and not (out / "gains.json").exists()


def test_identified_reasons_decide_not_the_warning_text(tmp_path):
    # The structured reasons decide which fields --identified uses; the warnings are for people.
    path = _identified(tmp_path / "a.json", warnings=["body_mass: not identifiable: the fit ran to 3 kg"],
                       reasons={"com_height": "at_edge"})
    ident = load_identified(path, "paper")
    assert "body_mass" in ident.plant and "com_height" in ident.kept  # the text says otherwise, the reasons win
    # Negative control: with the reason, body_mass is kept too.
    ident2 = load_identified(_identified(tmp_path / "b.json", reasons={"body_mass": "at_edge"}), "paper")
    assert "body_mass" in ident2.kept and "body_mass" not in ident2.plant
    # A file from before the reasons existed: one line saying what to do.
    rec = json.loads((tmp_path / "a.json").read_text())
    del rec["reasons"]
    (tmp_path / "old.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="earlier twsbr identify; run identify again"):
        load_identified(tmp_path / "old.json", "paper")


def test_identified_hardware_needs_that_hardware(tmp_path, capsys):
    path = _identified(tmp_path / "identified.json", fields=["gyro_bias_pitch"], estimates={"gyro_bias_pitch": 0.008},
                       std_errors={"gyro_bias_pitch": 5e-4}, warnings=[], reasons={})
    status, err, compiles = _run(["montecarlo", "--scenario", "setpoint", "--duration", "0.5", "--samples", "4",
                                  "--identified", str(path), "--no-plots", "--out", str(tmp_path / "mc")], capsys)
    assert status == 2 and "no sensors" in err[0] and compiles == 0, err


@pytest.mark.slow  # two studies, 30 s
def test_montecarlo_identified_draws_the_identified_box(tmp_path, capsys):
    from twsbr_jax.cli.main import main

    path = _identified(tmp_path / "identified.json")
    base = ["montecarlo", "--scenario", "setpoint", "--duration", "0.5", "--samples", "64", "--no-plots",
            "--no-progress", "--grad-samples", "0"]
    assert main([*base, "--identified", str(path), "--out", str(tmp_path / "id")]) == 0
    assert main([*base, "--out", str(tmp_path / "preset")]) == 0  # negative control: the preset's box
    s_id = np.load(tmp_path / "id" / "samples.npz")
    s_pre = np.load(tmp_path / "preset" / "samples.npz")
    m = s_id["body_mass"]
    w = STD_MULTIPLE * MASS_SE
    assert np.all(np.abs(m - MASS) <= w * (1 + 1e-6)) and np.ptp(m) > w  # the box, filled
    assert np.all(np.abs(s_pre["body_mass"] - 2.5) <= 0.5 * (1 + 1e-6))
    assert not np.any(np.abs(s_pre["body_mass"] - MASS) <= w)  # the preset's box misses the identified robot
    # Fields not identified keep the preset's spread, on the same draws.
    assert np.allclose(s_id["wheel_mass"], s_pre["wheel_mass"])
    rec = json.loads((tmp_path / "id" / "summary.json").read_text())["study"]["identified"]
    assert rec["plant"]["body_mass"] == MASS and "body_inertia_yaw" in rec["kept"]
    assert "keeps the preset's value" in capsys.readouterr().out


@pytest.mark.slow  # the fast tier's 3-minute budget: 13.5 s on a 2 GHz host
def test_tuning_problem_on_the_identified_robot(tmp_path):
    from types import SimpleNamespace

    import twsbr_jax as tw
    from tuning.problem import Problem, ProblemSpec
    from twsbr_jax.cli.options import build_setup, setup_options

    ident = load_identified(_identified(tmp_path / "identified.json"), "paper")
    args = SimpleNamespace(dtype="float32", preset="paper", param=[], ref_param=[], scenario="setpoint",
                           duration=0.5, dt=1e-3, max_steps=10**7, gains="default", mode="underactuated",
                           controller="paper", switching="tanh", no_lean_feedforward=False, disturbance="none",
                           dist_param=[], hardware="ideal", hw_param=[], friction_coefficient=None,
                           identified=str(tmp_path / "identified.json"))
    setup = build_setup(args, setup_options(args))
    # The controller's model and the simulated robot are the identified robot.
    assert float(setup.data.nominal.body_mass) == pytest.approx(MASS)
    assert float(setup.data.plant.com_height) == pytest.approx(HEIGHT)
    assert float(setup.data.nominal.body_inertia_yaw) == pytest.approx(tw.Params.paper().body_inertia_yaw)
    spec = ProblemSpec(scenario="setpoint", objective="cvar", samples=16, val_samples=8, corners=12, duration=0.5,
                       dtype="float32", spread=ident.uncertainty(0.2))
    pb = Problem(spec, setup)
    m = np.asarray(pb.train_robots.plant.body_mass)
    w = STD_MULTIPLE * MASS_SE
    # The 12 corners sit on the box's faces, the random robots inside it.
    assert np.allclose(np.abs(m[:12] - MASS), w, rtol=1e-5) and np.all(np.abs(m[12:] - MASS) < w)
    assert np.all(np.abs(np.asarray(pb.val_robots.plant.body_mass) - MASS) < w)
    assert "spread" in spec.to_dict() and "spread" not in ProblemSpec().to_dict()


def test_tuning_robots_draw_the_identified_hardware(tmp_path):
    """A fitted gyro bias (a hardware field) is the centre of the tuner's robots' drawn biases;
    the controller's model keeps the estimate; a spec the tuner cannot draw is refused."""
    from tuning.problem import Problem, ProblemSpec
    from twsbr_jax.model import hardware as hwm
    from twsbr_jax.montecarlo.uncertainty import Spread, UncertaintySpec
    from twsbr_jax.sim.setup import make_setup

    bias, se = 0.008, 3e-4
    ident = load_identified(_identified(tmp_path / "id.json", fields=["gyro_bias_pitch"],
                                        estimates={"gyro_bias_pitch": bias}, std_errors={"gyro_bias_pitch": se},
                                        warnings=[], reasons={}), "paper")
    hw = ident.apply_hardware(hwm.realistic("paper"))
    setup = make_setup(duration=0.1, hardware=hw, switching="tanh")
    spec = ProblemSpec(scenario="setpoint", objective="cvar", samples=8, val_samples=4, duration=0.1,
                       dtype="float32", spread=ident.uncertainty(0.2))
    pb = Problem(spec, setup)
    drawn = np.asarray(pb.train_robots.hardware.gyro_bias_pitch)
    assert np.all(np.abs(drawn - bias) <= 3 * se * (1 + 1e-5)) and np.ptp(drawn) > se
    assert float(pb.setup.data.hardware_nominal.gyro_bias_pitch) == pytest.approx(bias)
    # Each robot keeps its own sensor stream, inside its drawn hardware.
    np.testing.assert_array_equal(np.asarray(pb.train_robots.hardware.sensor_seed), np.asarray(pb.train_robots.sensor_seed))
    # Negative control: the default box draws no hardware.
    assert Problem(ProblemSpec(scenario="setpoint", objective="cvar", samples=8, val_samples=4, duration=0.1,
                               dtype="float32"), setup).train_robots.hardware is None
    with pytest.raises(ValueError, match=r"\[disturbance\] or \[initial\]"):
        ProblemSpec(objective="cvar", spread=UncertaintySpec(initial=(("alpha", Spread(abs=0.1)),)))
    with pytest.raises(ValueError, match="no motors"):
        Problem(ProblemSpec(scenario="setpoint", objective="cvar", samples=8, val_samples=4, duration=0.1,
                            dtype="float32", spread=UncertaintySpec(hardware=(("resistance", Spread(rel=0.1)),))),
                make_setup(duration=0.1, hardware=hwm.ideal().replace(delay=0.002), switching="tanh"))
