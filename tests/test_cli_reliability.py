"""Commands fail before the work, with one line and exit status 2, and a run that failed is not
reported as a success (issue: fail before the work, never report a failed run as perfect)."""

import pytest

from twsbr_jax.benchmarks.compile_count import COMPILE_EVENT, is_single_operation
from twsbr_jax.cli.main import main


def _is_eager_op(fun_name) -> bool:
    """A one-operation program that eager jax.numpy compiles (`jit(multiply)`), the project's
    own elementwise sin and cos (`backend.sin_cos` on numbers), or the robot's start on its
    reference (`sim.setup.initial_state`, one program in place of the sixty single operations it
    was): arithmetic on the options' numbers, not the work of the run (the rollouts, the sweep,
    the tuner)."""
    from twsbr_jax.backend import sin_cos_polynomial
    from twsbr_jax.sim import setup

    own = {f"jit({f.__name__})" for f in (sin_cos_polynomial, setup._initial_state)}
    return is_single_operation(fun_name) or fun_name in own


def _run(argv, capsys):
    """(exit status, stderr lines, programs compiled for the work): "before any work" is checked
    as no such compilation, not as a wall time (which a loaded host stretches)."""
    from jax import monitoring
    from jax._src.monitoring import unregister_event_duration_listener

    compiles = []

    def listen(event, duration, **kw):
        if event == COMPILE_EVENT and not _is_eager_op(kw.get("fun_name")):
            compiles.append(kw.get("fun_name"))

    monitoring.register_event_duration_secs_listener(listen)
    try:
        status = main(argv)
    except SystemExit as e:  # argparse's own errors
        status = e.code
    finally:
        unregister_event_duration_listener(listen)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return status, err, len(compiles)


@pytest.mark.parametrize("command", [["simulate", "--no-plots"], ["montecarlo", "--samples", "8", "--no-plots"],
                                     ["tune", "--iterations", "1", "--no-plots"]])
def test_unusable_out_is_refused_before_any_work(command, tmp_path, capsys):
    afile = tmp_path / "a_file"
    afile.write_text("not a directory")
    for out, needle in ((afile, "is not a directory"), (afile / "sub", "not a writable directory")):
        status, err, compiles = _run([command[0], "--scenario", "setpoint", *command[1:], "--out", str(out)], capsys)
        assert status == 2 and len(err) == 1 and "--out" in err[0] and needle in err[0], err
        assert compiles == 0  # refused before any work
    assert afile.read_text() == "not a directory"


def test_horizon_has_an_upper_bound_that_a_flag_lifts(tmp_path, capsys):
    for args, needle in ((["--duration", "1e6"], "1e+09 steps"), (["--dt", "1e-300"], "steps per robot"),
                         (["--duration", "1e9"], "--max-steps")):
        status, err, _ = _run(["simulate", "--scenario", "setpoint", *args, "--out", str(tmp_path / "o")], capsys)
        assert status == 2 and len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "o").exists()
    # negative control: a lifted limit passes the check (the run itself is not made: at --dt 1e7
    # the horizon is shorter than one step, which make_setup refuses next)
    status, err, _ = _run(["simulate", "--scenario", "setpoint", "--duration", "1e6", "--max-steps", "2000000000",
                           "--dt", "1e7", "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and "--max-steps" not in err[0] and "shorter than one control period" in err[0], err


@pytest.mark.slow  # moved out of the fast tier (3-minute budget): compiles its own runs
def test_non_finite_run_exits_1_with_the_reason(tmp_path, capsys):
    # gravity 3e38 overflows float32 in the first step. (1e30, used before the wheel-contact check,
    # now stops one step earlier with status slip: the floor cannot hold a 1e30 g robot.)
    status, err, _ = _run(["simulate", "--scenario", "setpoint", "--duration", "0.5", "--no-plots",
                           "--param", "gravity=3e38", "--out", str(tmp_path / "bad")], capsys)
    assert status == 1 and any("status nonfinite" in ln for ln in err), err
    # negative control: the same command on the real gravity succeeds (and it compiles: the
    # compile count of the checks above can be non-zero)
    status, err, compiles = _run(["simulate", "--scenario", "setpoint", "--duration", "0.52", "--no-plots",
                                  "--out", str(tmp_path / "good")], capsys)  # a horizon no other test compiles
    assert status == 0 and not err and compiles > 0, err


def test_one_rule_for_the_uncertainty_spread(tmp_path, capsys):
    from twsbr_jax.cli.options import fraction
    from twsbr_jax.montecarlo.uncertainty import UncertaintySpec

    for command in ("montecarlo", "tune"):
        for bad in ("5", "1", "-0.1"):
            status, err, _ = _run([command, "--scenario", "setpoint", "--uncertainty", bad, "--out", str(tmp_path)], capsys)
            assert status == 2 and len(err) == 1 and bad in err[0], (command, bad, err)
    with pytest.raises(ValueError, match="must be < 1"):
        UncertaintySpec.default(1.0)
    f = tmp_path / "u.toml"
    f.write_text('[params.body_mass]\ndist = "normal"\nrel = 1.5\n')
    for command in ("montecarlo", "worstcase", "tune"):  # one front door for the box
        status, err, compiles = _run([command, "--scenario", "setpoint", "--uncertainty-file", str(f),
                                      "--out", str(tmp_path / "o")], capsys)
        assert status == 2 and len(err) == 1 and "rel=1.5" in err[0] and compiles == 0, (command, err)
    g = tmp_path / "start.toml"
    g.write_text("[initial]\nalpha = 0.05\n")  # the tuner draws robots, not starts
    status, err, compiles = _run(["tune", "--scenario", "setpoint", "--objective", "cvar", "--uncertainty-file", str(g),
                                  "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and len(err) == 1 and "[initial]" in err[0] and compiles == 0, err
    assert fraction("0.99") == 0.99 and UncertaintySpec.default(0.99).param_fields  # just below the rule


@pytest.mark.slow  # the fast tier's 3-minute budget: 25 s on a 2 GHz host, three tuning problems
def test_tune_draws_its_robots_from_the_uncertainty_file(tmp_path):
    """tune --uncertainty-file: the training and held-out robots come from the file's box (here
    the wheel radius at +-2 %, the rest at the default +-20 %)."""
    import argparse

    import numpy as np

    from tuning.problem import Problem, ProblemSpec
    from twsbr_jax.cli.options import uncertainty_spec
    from twsbr_jax.sim.setup import make_setup

    f = tmp_path / "measured.toml"
    f.write_text("uncertainty = 0.2\n[params]\nwheel_radius = 0.02\n")
    args = argparse.Namespace(uncertainty=0.2, uncertainty_file=str(f), identified=None, preset="paper")
    setup = make_setup(duration=0.1, switching="tanh")

    def drawn(spread):
        pb = Problem(ProblemSpec(scenario="setpoint", objective="cvar", samples=32, val_samples=32, corners=12,
                                 duration=0.1, dtype="float32", spread=spread), setup)
        return [np.concatenate([np.asarray(getattr(rb.plant, name)) / float(getattr(setup.data.plant, name)) - 1
                                for rb in (pb.train_robots, pb.val_robots)]) for name in ("wheel_radius", "body_mass")]

    radius, mass = drawn(uncertainty_spec(args))
    assert np.max(np.abs(radius)) <= 0.02 * (1 + 1e-5) and np.max(np.abs(mass)) > 0.15
    # Negative control: the default box draws the wheel radius at +-20 %.
    radius0, _ = drawn(None)
    assert np.max(np.abs(radius0)) > 0.15


# --- malformed files: one line naming the file, never a traceback (case 8) ---------------------

def test_malformed_gains_and_uncertainty_files_are_one_line_errors(tmp_path, capsys):
    import json

    from twsbr_jax.control.gains import Gains, load_gains

    good = Gains.default().to_dict()
    files = {"a_directory": None, "binary.json": bytes(range(200, 256)) * 4}
    for name, change in (("kp_2d.json", {"kp": [[20.0, 50.0, 50.0]] * 2}), ("c_vector.json", {"c": [1.0, 2.0]}),
                         ("c_true.json", {"c": True}), ("kp_text.json", {"kp": ["a", 1, 2]})):
        files[name] = json.dumps({**good, **change}).encode()
    for name, data in files.items():
        p = tmp_path / name
        p.mkdir() if data is None else p.write_bytes(data)
        status, err, compiles = _run(["simulate", "--scenario", "setpoint", "--gains", str(p),
                                      "--out", str(tmp_path / "o")], capsys)
        assert status == 2 and len(err) == 1 and str(p) in err[0], (name, err)
        assert compiles == 0  # refused before any work
    # negative control: the same file with the default values loads (so the checks are on the changes)
    (tmp_path / "good.json").write_text(json.dumps(good))
    assert load_gains(tmp_path / "good.json") == Gains.default()
    for bad in ("a_directory", "binary.json"):
        status, err, _ = _run(["montecarlo", "--scenario", "setpoint", "--uncertainty-file", str(tmp_path / bad),
                               "--out", str(tmp_path / "o")], capsys)
        assert status == 2 and len(err) == 1 and "uncertainty file" in err[0] and bad in err[0], err
    assert not (tmp_path / "o" / "summary.json").exists()


# --- checkpoints are data (case 9) ------------------------------------------------------------

def test_checkpoint_round_trips_as_data_and_never_unpickles(tmp_path):
    import pickle

    import numpy as np

    from twsbr_jax.tuning.checkpoint import read_checkpoint, write_checkpoint

    rec = {"iteration": 7, "best": {"z": np.arange(3.0), "val": float("inf")}, "history": [{"loss": 0.1 + 0.2}],
           "np_random": list(np.random.RandomState(1).get_state()), "name": "lm", "flag": None}
    write_checkpoint(tmp_path / "c.npz", rec)
    back = read_checkpoint(tmp_path / "c.npz")
    assert back["iteration"] == 7 and back["best"]["val"] == float("inf") and back["history"][0]["loss"] == 0.1 + 0.2
    np.testing.assert_array_equal(back["best"]["z"], np.arange(3.0))
    state = np.random.RandomState()
    state.set_state(tuple(back["np_random"]))
    assert state.randint(1 << 30) == np.random.RandomState(1).randint(1 << 30)

    class Payload:  # what a hostile pickle does on load: here, create a file
        def __reduce__(self):
            return (open, (str(tmp_path / "pwned"), "w"))

    blob = pickle.dumps({"iteration": 1, "x": Payload()})
    pickle.loads(blob)  # negative control: unpickling it does run the code
    assert (tmp_path / "pwned").exists()
    (tmp_path / "pwned").unlink()
    (tmp_path / "evil.npz").write_bytes(blob)
    with pytest.raises(ValueError, match="not a readable tuning checkpoint"):
        read_checkpoint(tmp_path / "evil.npz")
    np.savez(tmp_path / "obj.npz", x=np.array([Payload()], dtype=object))  # an object array needs pickle
    with pytest.raises(ValueError, match="not a readable tuning checkpoint"):
        read_checkpoint(tmp_path / "obj.npz")
    assert not (tmp_path / "pwned").exists()


def test_resume_from_a_bad_checkpoint_is_one_line_before_any_work(tmp_path, capsys):
    import numpy as np

    from twsbr_jax.tuning.checkpoint import write_checkpoint

    cases = {}
    d = tmp_path / "truncated"
    d.mkdir()
    write_checkpoint(d / "checkpoint.npz", {"iteration": 3, "history": [1.0] * 1000})
    data = (d / "checkpoint.npz").read_bytes()
    (d / "checkpoint.npz").write_bytes(data[: len(data) // 2])
    cases[d] = "not a readable tuning checkpoint"
    d = tmp_path / "foreign"
    d.mkdir()
    np.savez(d / "checkpoint.npz", weights=np.ones(3))
    cases[d] = "not a readable tuning checkpoint"
    d = tmp_path / "old_pickle"
    d.mkdir()
    (d / "checkpoint.pkl").write_bytes(b"\x80\x04K\x01.")
    cases[d] = "never loaded"
    d = tmp_path / "other_version"
    d.mkdir()
    write_checkpoint(d / "checkpoint.npz", {"iteration": 3})
    cases[d] = "lacks 'key'"
    for d, needle in cases.items():
        status, err, compiles = _run(["tune", "--scenario", "setpoint", "--duration", "2", "--resume", "--out", str(d)],
                                     capsys)
        assert status == 2 and len(err) == 1 and needle in err[0] and str(d) in err[0], (d.name, err)
        assert compiles == 0


# --- smaller cases (10) ------------------------------------------------------------------------

def test_horizon_options_are_named_and_never_rounded_silently(tmp_path, capsys):
    for args, needle in ((["--dt", "5"], "shorter than one control period (--dt 5 s)"),
                         (["--dt", "0.003"], "666.667 steps of --dt 0.003 s, not a whole number"),
                         (["--save-every", "5000"], "--save-every 5000 must divide the run's 2000 control steps")):
        status, err, compiles = _run(["simulate", "--scenario", "setpoint", "--duration", "2", *args,
                                      "--out", str(tmp_path / "o")], capsys)
        assert status == 2 and len(err) == 1 and needle in err[0] and compiles == 0, err
    status, err, _ = _run(["tune", "--scenario", "setpoint", "--lr", "nan", "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and "--lr" in err[0] and "nan" in err[0], err
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_result_files_get_the_umask_mode_like_the_figures(tmp_path):
    import os

    from twsbr_jax.io import write_json_atomic

    old = os.umask(0o022)
    try:
        write_json_atomic(tmp_path / "a.json", {"x": 1})
        os.umask(0o077)  # negative control: the mode follows the umask, it is not a fixed 0644
        write_json_atomic(tmp_path / "b.json", {"x": 1})
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "b.json").stat().st_mode & 0o777 == 0o600


def test_a_metric_that_does_not_exist_is_none_in_the_summary():
    import numpy as np

    from twsbr_jax.montecarlo.statistics import summarize_samples

    n = 16
    s = {"sample_id": np.arange(n), "status": np.zeros(n, np.int32), "max_position_error_m": np.linspace(0.01, 0.02, n),
         "max_position_error_after_settle_m": np.full(n, np.nan), "rms_position_error_m": np.linspace(0, 1, n)}
    summary = summarize_samples(s)
    assert summary["metrics"]["max_position_error_after_settle_m"] is None
    assert summary["metrics_not_available"] == ["max_position_error_after_settle_m"]
    assert summary["metrics"]["max_position_error_m"]["max"] == 0.02  # negative control: a column that exists


@pytest.mark.slow
def test_after_settle_metrics_are_null_when_the_run_ends_before_the_settle_time(tmp_path, capsys):
    import json

    import numpy as np

    status, _, _ = _run(["simulate", "--scenario", "setpoint", "--duration", "2", "--no-plots",
                         "--out", str(tmp_path / "s")], capsys)
    m = json.loads((tmp_path / "s" / "metrics.json").read_text())
    assert status == 0 and m["max_position_error_after_settle_m"] is None and m["rms_position_error_after_settle_m"] is None
    status, _, _ = _run(["montecarlo", "--scenario", "setpoint", "--duration", "2", "--samples", "16", "--no-plots",
                         "--no-progress", "--grad-samples", "0", "--out", str(tmp_path / "mc")], capsys)
    summary = json.loads((tmp_path / "mc" / "summary.json").read_text())
    assert status == 0 and summary["metrics"]["max_position_error_after_settle_m"] is None
    assert "max_position_error_after_settle_m" in summary["metrics_not_available"]
    with np.load(tmp_path / "mc" / "samples.npz") as z:
        assert np.isnan(z["max_position_error_after_settle_m"]).all()
    # negative control: a run past the settle time has the numbers
    status, _, _ = _run(["simulate", "--scenario", "setpoint", "--duration", "5.5", "--no-plots",
                         "--out", str(tmp_path / "s6")], capsys)
    m = json.loads((tmp_path / "s6" / "metrics.json").read_text())
    assert status == 0 and m["max_position_error_after_settle_m"] > 0


@pytest.mark.slow
def test_a_rounded_chunk_is_said(tmp_path, capsys):
    # 0.23 s: a horizon no other test compiles (test_sweep_compiles_once counts the compiles of
    # its own 0.2 s study, which this one would otherwise have compiled first in the same process)
    from twsbr_jax.cli.main import main

    assert main(["montecarlo", "--scenario", "setpoint", "--duration", "0.23", "--samples", "16", "--no-plots",
                 "--no-progress", "--grad-samples", "0", "--chunk", "3", "--out", str(tmp_path / "mc")]) == 0
    assert "note: --chunk 3 runs as" in capsys.readouterr().out
    import jax

    n = str(16 * len(jax.devices()))  # a chunk that is a multiple of 8 per device and fits --samples
    assert main(["montecarlo", "--scenario", "setpoint", "--duration", "0.23", "--samples", n, "--no-plots",
                 "--no-progress", "--grad-samples", "0", "--chunk", n, "--out", str(tmp_path / "mc")]) == 0
    assert "note: --chunk" not in capsys.readouterr().out  # negative control: a chunk used as given
