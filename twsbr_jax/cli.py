"""The `twsbr` command line.

Every subcommand writes machine-readable results into --out (atomically) and prints a short
summary. Bad input exits with status 2 and a one-line message naming the bad value.

Subcommands live in their own modules, each exposing `add_arguments(parser)` and
`run(args) -> int`; this module owns the shared options and the error handling.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import NamedTuple

SUBCOMMANDS = {
    "simulate": ("twsbr_jax.simulate_command", "simulate one scenario, write metrics, trajectory and plots"),
    "reproduce": ("twsbr_jax.reproduce", "run the paper's scenarios and write a claim-vs-result report"),
    "montecarlo": ("twsbr_jax.montecarlo_command", "Monte Carlo robustness study over uncertain robots"),
    "tune": ("tuning.command", "gradient-based gain tuning"),
    "bench": ("benchmarks.command", "throughput and scaling benchmarks"),
}

TUNED_GAINS = Path(__file__).parent / "data" / "tuned_paper.json"


class UserError(ValueError):
    """Bad user input: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2, no usage dump
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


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


def add_common(p: argparse.ArgumentParser, *, scenario_default: str | None = None) -> None:
    """Options shared by simulate, montecarlo and tune (ARCHITECTURE.md)."""
    from .scenarios import SCENARIOS

    p.add_argument("--scenario", choices=sorted(SCENARIOS), default=scenario_default, required=scenario_default is None)
    p.add_argument("--preset", default="paper", choices=["paper", "twipr", "nxtway"])
    p.add_argument("--gains", default="default", help="default | tuned | FILE.json")
    p.add_argument("--mode", default="underactuated", choices=["underactuated", "fully-actuated"])
    p.add_argument("--controller", default="paper", choices=["paper", "lqr"])
    p.add_argument("--switching", default="sat", choices=["sat", "tanh", "sign"])
    p.add_argument("--no-lean-feedforward", action="store_true", help="track alpha_d = 0 instead")
    p.add_argument("--param", action="append", default=[], metavar="FIELD=VALUE",
                   help="change the plant (the controller keeps the nominal preset)")
    p.add_argument("--ref-param", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--disturbance", default="none", help="none | sine | push | noise")
    p.add_argument("--duration", type=positive_float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--dt", type=positive_float, default=1e-3, help="integration and control step [s]")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])


class Setup(NamedTuple):
    plant: object
    nominal: object
    gains: object
    scenario: object
    mode: str
    kind: str
    switching: str
    lean_feedforward: bool
    disturbance: object
    dt: float
    dtype: object


def resolve_gains(spec: str, nominal, mode: str):
    from .controller import Gains, load_gains

    if spec == "default":
        return Gains.default(nominal)
    if spec == "tuned":
        if not TUNED_GAINS.exists():
            raise UserError("no tuned gains are shipped yet; run `twsbr tune` and pass --gains FILE.json")
        return load_gains(TUNED_GAINS, nominal, mode)
    return load_gains(spec, nominal, mode)


def build_setup(args) -> Setup:
    """Turn the shared options into simulator objects; every bad value raises UserError."""
    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from .disturbances import named
    from .params import Params, field_names
    from .rollout import check_reference
    from .controller import ControllerConfig
    from .scenarios import scenario

    try:
        nominal = Params.preset(args.preset)
        changes = dict(parse_assignment(a, "--param") for a in args.param)
        unknown = set(changes) - set(field_names())
        if unknown:
            raise UserError(f"--param: unknown Params field {sorted(unknown)[0]!r}; fields are {list(field_names())}")
        plant = nominal.replace(**changes) if changes else nominal
        refp = dict(parse_assignment(a, "--ref-param") for a in args.ref_param)
        scen = scenario(args.scenario, refp, args.duration)
        gains = resolve_gains(args.gains, nominal, args.mode)
        disturbance = named(args.disturbance)
        ccfg = ControllerConfig(kind=args.controller, mode=args.mode, switching=args.switching,
                                lean_feedforward=not args.no_lean_feedforward)
        check_reference(scen.reference, ccfg)
    except UserError:
        raise
    except ValueError as e:
        raise UserError(str(e)) from None
    return Setup(plant, nominal, gains, scen, args.mode, args.controller, args.switching,
                 not args.no_lean_feedforward, disturbance, args.dt,
                 jnp.float64 if args.dtype == "float64" else jnp.float32)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="twsbr", description="Two-wheeled self-balancing robot simulator and tuner (JAX)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, help_text) in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:  # a subcommand whose module is not built yet
            if not module.startswith(str(e.name)):  # a missing dependency is a real error
                raise
            continue
        sp = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(sp)
        sp.set_defaults(_module=mod)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except UserError as e:
        sys.stderr.write(f"twsbr {args.command}: error: {e}\n")
        return 2
    except ValueError as e:  # validation errors from the library are user errors too
        sys.stderr.write(f"twsbr {args.command}: error: {e}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
