"""The options shared by the subcommands, and the one place they become a `Setup`.

Bad input raises `UserError` (one line, exit status 2; see `main`).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

_DATA = Path(__file__).parent.parent / "data"
# The shipped gain sets of the paper preset (docs/tuning.md, "Shipped gains"): `tuned` is tuned
# for the robot one would build (robust objective over +-20 % robots on the realistic hardware
# profile), `tuned-nominal` for the paper's idealization (one nominal robot, ideal hardware).
SHIPPED_GAINS = {
    "tuned": _DATA / "tuned_paper_realistic.json",
    "tuned-nominal": _DATA / "tuned_paper.json",
}
GAINS_HELP = ("default | tuned (robust, for the realistic robot) | tuned-nominal (the nominal ideal robot) "
              "| FILE.json")


class UserError(ValueError):
    """Bad user input: reported in one line, exit status 2."""


def parse_assignment(text: str, what: str) -> tuple[str, float]:
    if "=" not in text:
        raise UserError(f"{what} {text!r} must look like NAME=VALUE")
    k, v = text.split("=", 1)
    try:
        return k.strip(), float(v)
    except ValueError:
        raise UserError(f"{what} {text!r}: {v!r} is not a number") from None


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite and > 0")
    return v


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return v


# The longest run a command accepts without --max-steps: 10^7 control steps (a robot-hour at
# 1 kHz is 3.6e6; 10^7 steps of one robot take about 10 s to 1 min here). Past it a typo such as
# --duration 1e6 would run for hours, and --dt 1e-300 would overflow.
MAX_STEPS = 10_000_000


def fraction(text: str) -> float:
    """A relative spread in [0, 1): 1 (100 %) or more makes masses zero or negative."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (0.0 <= v < 1.0):
        raise argparse.ArgumentTypeError(f"{text!r} must lie in [0, 1) (a spread of 100 % or more makes masses <= 0)")
    return v


def prepare_out(path) -> Path:
    """--out as a directory that exists and takes files, checked before any work (a probe file
    is written and removed); UserError naming it otherwise."""
    import os
    import tempfile

    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {str(out)!r} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise UserError(f"--out {str(out)!r} is not a writable directory: {e.strerror or e}") from None
    return out


def add_common(p: argparse.ArgumentParser, *, scenario_default: str | None = None) -> None:
    """Options shared by simulate, montecarlo and tune (docs/architecture.md)."""
    from twsbr_jax.scenarios.named import SCENARIOS

    p.add_argument("--scenario", choices=sorted(SCENARIOS), default=scenario_default, required=scenario_default is None)
    p.add_argument("--preset", default="paper", choices=["paper", "twipr", "nxtway"])
    p.add_argument("--gains", default="default", help=GAINS_HELP)
    p.add_argument("--mode", default="underactuated", choices=["underactuated", "fully-actuated"])
    p.add_argument("--controller", default="paper", choices=["paper", "lqr"])
    p.add_argument("--switching", default="sat", choices=["sat", "tanh", "sign"])
    p.add_argument("--no-lean-feedforward", action="store_true", help="track alpha_d = 0 instead")
    p.add_argument("--param", action="append", default=[], metavar="FIELD=VALUE",
                   help="change the plant (the controller keeps the nominal preset)")
    p.add_argument("--ref-param", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--disturbance", default="none", help="none | sine | push | noise")
    p.add_argument("--dist-param", action="append", default=[], metavar="NAME=VALUE",
                   help="change one field of the --disturbance, e.g. push_torque=3 or sine_amplitude=0.1,0.5,0.2 "
                        "(docs/montecarlo.md)")
    p.add_argument("--duration", type=positive_float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--dt", type=positive_float, default=1e-3, help="integration and control step [s]")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument("--friction-coefficient", type=positive_float, default=None, metavar="MU",
                   help="wheel-floor friction coefficient; a wheel needing more is a slip (default 0.8)")
    p.add_argument("--max-steps", type=positive_int, default=MAX_STEPS,
                   help=f"refuse runs longer than this many control steps per robot (default {MAX_STEPS:.0e})")
    add_hardware(p)


def add_hardware(p: argparse.ArgumentParser) -> None:
    """--hardware and --hw-param (simulate, montecarlo, tune, reproduce; docs/hardware.md)."""
    p.add_argument("--hardware", default="ideal",
                   help="ideal (default: the paper's idealization) | realistic (the preset's real robot) | FILE.toml")
    p.add_argument("--hw-param", action="append", default=[], metavar="NAME=VALUE",
                   help="change one hardware field, e.g. delay=0.004, control_rate=200, motors=true")


def add_uncertainty(p: argparse.ArgumentParser, file_help: str) -> None:
    """--uncertainty and --uncertainty-file (montecarlo, worstcase, tune; docs/montecarlo.md)."""
    p.add_argument("--uncertainty", type=fraction, default=0.2,
                   help="relative half-width of the uniform spread on masses, inertias, lengths and friction "
                        "(0.2 = +-20 %%)")
    p.add_argument("--uncertainty-file", default=None, metavar="F.toml", help=file_help)


def uncertainty_spec(args):
    """The box of --uncertainty-file or --identified (read before any work), or None for the
    default +-`--uncertainty` box; UserError naming a bad file or both given."""
    from twsbr_jax.montecarlo.uncertainty import load_spec

    ident = identified(args)
    path = getattr(args, "uncertainty_file", None)
    if path:
        if ident is not None:
            raise UserError("--identified and --uncertainty-file both set the uncertainty box: give one of them")
        try:
            return load_spec(path, args.uncertainty)
        except ValueError as e:
            raise UserError(str(e)) from None
    return None if ident is None else ident.uncertainty(args.uncertainty)


def add_identified(p: argparse.ArgumentParser) -> None:
    """--identified (tune, montecarlo; docs/identification.md, "From identification to tuning")."""
    p.add_argument("--identified", default=None, metavar="identified.json",
                   help="the robot `twsbr identify` found: its estimates as the nominal model (the robot's and the "
                        "controller's), its standard errors as the uncertainty box of the fitted fields")


def identified(args):
    """The `Identified` of --identified (read once per run), or None; UserError naming a bad file."""
    path = getattr(args, "identified", None)
    if path is None:
        return None
    cached = getattr(args, "_identified", None)
    if cached is None:
        from twsbr_jax.identification.identified import load_identified

        try:
            cached = load_identified(path, args.preset)
        except ValueError as e:
            raise UserError(str(e)) from None
        args._identified = cached
    return cached


def resolve_hardware(args, preset: str):
    """The `Hardware` of --hardware, --identified's hardware fields and --hw-param (which wins);
    UserError naming a bad value."""
    from twsbr_jax.model import hardware as hwm

    ident = identified(args)
    try:
        hw = hwm.profile(args.hardware, preset)
        if ident is not None:
            hw = ident.apply_hardware(hw)
        changes = {}
        for a in args.hw_param:
            if "=" not in a:
                raise UserError(f"--hw-param {a!r} must look like NAME=VALUE")
            k, v = a.split("=", 1)
            changes[k.strip()] = hwm.parse_value(k.strip(), v)
        return hw.replace(**changes) if changes else hw
    except UserError:
        raise
    except ValueError as e:
        raise UserError(str(e)) from None


def add_animate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--animate", nargs="?", const="gif", default=None, choices=["gif", "mp4"],
                   help="also write the robot moving, from above and from the side (gif: Pillow; mp4: needs ffmpeg)")
    p.add_argument("--animate-speed", type=positive_float, default=1.0,
                   help="playback speed (1: real time; 4: four times faster, a quarter of the frames)")


def check_animate(args) -> None:
    """Before any work: the animation format can be written here."""
    if getattr(args, "animate", None):
        from twsbr_jax.plots.animation import check_format

        try:
            check_format(args.animate)
        except ValueError as e:
            raise UserError(str(e)) from None


def write_animation(args, trajectory, path, size: dict, title: str):
    """The animation of `trajectory` (size: the robot's wheel_radius and com_height [m])."""
    from twsbr_jax.plots.animation import animate

    return animate(trajectory, path, wheel_radius=size["wheel_radius"], com_height=size["com_height"],
                   title=title, speed=args.animate_speed)


# --dist-param: the scalar fields of a Disturbance, and the vector ones with their lengths.
DIST_SCALARS = ("sine_frequency", "sine_phase", "push_torque", "push_time", "push_duration")
DIST_VECTORS = {"sine_amplitude": 3, "noise_std": 8}
DIST_NON_NEGATIVE = ("sine_frequency", "push_duration", "noise_std")


def resolve_disturbance(args):
    """The `Disturbance` of --disturbance with every --dist-param NAME=VALUE applied (a vector
    field as comma-separated numbers); UserError naming a bad one."""
    from twsbr_jax.scenarios.disturbances import named

    try:
        base = named(args.disturbance)
    except ValueError as e:
        raise UserError(str(e)) from None
    changes = {}
    for a in getattr(args, "dist_param", ()):
        if "=" not in a:
            raise UserError(f"--dist-param {a!r} must look like NAME=VALUE")
        k, text = (x.strip() for x in a.split("=", 1))
        n = 1 if k in DIST_SCALARS else DIST_VECTORS.get(k)
        if n is None:
            raise UserError(f"--dist-param {a!r}: unknown disturbance field {k!r}; fields are "
                            f"{list(DIST_SCALARS + tuple(DIST_VECTORS))}")
        try:
            values = [float(x) for x in text.split(",")]
        except ValueError:
            raise UserError(f"--dist-param {a!r}: {text!r} is not {'a number' if n == 1 else f'{n} numbers'}") from None
        if len(values) != n or not all(math.isfinite(v) for v in values):
            raise UserError(f"--dist-param {a!r}: {k} takes {'one finite number' if n == 1 else f'{n} finite numbers, comma-separated'}")
        if k in DIST_NON_NEGATIVE and min(values) < 0:
            raise UserError(f"--dist-param {a!r}: {k} must be >= 0")
        changes[k] = values[0] if n == 1 else tuple(values)
    return base._replace(**changes) if changes else base


def resolve_gains(spec: str, nominal, mode: str):
    from twsbr_jax.control.gains import Gains, load_gains

    if spec == "default":
        return Gains.default(nominal)
    return load_gains(gains_path(spec), nominal, mode)


def gains_path(spec: str):
    """The file of a `--gains` value other than `default`: a shipped set's, or the path given."""
    return SHIPPED_GAINS.get(spec, spec)


def setup_options(args) -> dict:
    """The shared options as `make_setup` arguments (plus `scenario`, the named scenario);
    every bad value raises UserError. float64 switches jax_enable_x64 on: the user asked for it."""
    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from twsbr_jax.model.params import Params, field_names
    from twsbr_jax.scenarios.named import scenario

    ident = identified(args)
    try:
        # --identified: the identified robot is the nominal model (the controller's and the
        # centre of the sampled robots); --param still changes the simulated plant only.
        nominal = Params.preset(args.preset)
        if ident is not None:
            nominal = ident.apply_plant(nominal)
        changes = dict(parse_assignment(a, "--param") for a in args.param)
        unknown = set(changes) - set(field_names())
        if unknown:
            raise UserError(f"--param: unknown Params field {sorted(unknown)[0]!r}; fields are {list(field_names())}")
        plant = nominal.replace(**changes) if changes else nominal
        refp = dict(parse_assignment(a, "--ref-param") for a in args.ref_param)
        scen = scenario(args.scenario, refp, args.duration)
        steps = scen.duration / args.dt
        if not steps <= args.max_steps:
            raise UserError(f"--duration {scen.duration:g} s at --dt {args.dt:g} s is {steps:.3g} steps per robot, "
                            f"more than --max-steps {args.max_steps} (pass a larger --max-steps to run it)")
        if steps < 1 - 1e-9:
            raise UserError(f"--duration {scen.duration:g} s is shorter than one control period (--dt {args.dt:g} s)")
        # A duration that is not a whole number of steps would be rounded without a word. 1e-6
        # of a step is far above the rounding of duration / dt (1e-16 relative, times <= 1e7 steps).
        if abs(steps - round(steps)) > 1e-6:
            lo, hi = math.floor(steps) * args.dt, math.ceil(steps) * args.dt
            raise UserError(f"--duration {scen.duration:g} s is {steps:.6g} steps of --dt {args.dt:g} s, not a whole "
                            f"number: use a multiple of --dt (e.g. {lo:.6g} or {hi:.6g} s)")
        gains = resolve_gains(args.gains, nominal, args.mode) if args.controller == "paper" else None
        hardware = resolve_hardware(args, args.preset)
        from twsbr_jax.model.hardware import check_run

        check_run(hardware, scen.duration, args.dt)
        return dict(hardware=hardware,
            plant=plant, reference=scen.reference, nominal=nominal, controller=args.controller, gains=gains,
            mode=args.mode, switching=args.switching, lean_feedforward=not args.no_lean_feedforward,
            disturbance=resolve_disturbance(args), duration=scen.duration, dt=args.dt, alpha0=scen.alpha0,
            dtype=jnp.float64 if args.dtype == "float64" else jnp.float32, name=scen.name, scenario=scen,
            **({} if args.friction_coefficient is None else {"friction_coefficient": args.friction_coefficient}),
        )
    except UserError:
        raise
    except ValueError as e:
        raise UserError(str(e)) from None


def run_steps(opts: dict) -> int:
    """Control steps of the run `setup_options` describes (a whole number: checked there)."""
    return int(round(opts["duration"] / opts["dt"]))


def check_save_every(opts: dict, save_every: int) -> None:
    """--save-every must divide the run's steps (a remainder would be dropped without a word)."""
    steps = run_steps(opts)
    if steps % save_every:
        raise UserError(f"--save-every {save_every} must divide the run's {steps} control steps "
                        f"(--duration {opts['duration']:g} s at --dt {opts['dt']:g} s)")


def build_setup(args, opts: dict | None = None, **changes):
    """The `Setup` of the shared options (`opts`: their `setup_options`, when already made), with
    `changes` to make_setup's arguments."""
    from twsbr_jax.sim.setup import make_setup

    opts = dict(setup_options(args) if opts is None else opts)
    opts.pop("scenario")
    try:
        return make_setup(**{**opts, **changes})
    except ValueError as e:
        raise UserError(str(e)) from None
