"""One setup object for every front door: `make_setup` builds it, `simulate`, the Monte Carlo,
the tuner and every command consume it.

A `Setup` is the static configuration (`RolloutConfig`: hashable, part of the compiled program)
plus the numbers (`SetupData`: a pytree, what `vmap` batches and `grad` differentiates), already
cast to the simulation dtype. `make_setup`'s keyword arguments are the one list of options;
nothing else re-spreads them.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.control.protocol import Controller, check_controller
from twsbr_jax.model import hardware as hwm
from twsbr_jax.model.hardware import Hardware, HardwareConfig
from twsbr_jax.model.contact import DEFAULT_FRICTION_COEFFICIENT
from twsbr_jax.model.integrators import State, get_integrator
from twsbr_jax.model.params import Params
from twsbr_jax.scenarios.disturbances import Disturbance
from twsbr_jax.sim.reference_table import reference_sample


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static description of a run (hashable: part of the compiled program).

    steps: number of control periods; dt: integration step [s]; substeps: integration steps
    per control period (zero-order hold, control period = substeps * dt); integrator: 'rk4' or
    'euler'; save_every: record the trajectory every this many control steps (0: metrics only);
    fall_angle [rad]: |alpha| beyond which the robot has fallen (1.0 rad, about 57 degrees: past
    it no TWSBR recovers with bounded torque, and the frozen state keeps every number finite);
    settle_time [s]: errors "after settle" start here; controller: the control law (a
    `Controller`; its numbers are `SetupData.controller`); lean_feedforward: the reference's
    tilt is the lean that the nominal model needs for the reference's acceleration (else 0);
    sensor_noise: generate measurement noise (skipped when False);
    checkpoint (what reverse mode keeps): 1 (default) rematerializes each step under
    `jax.checkpoint` (one carry per step is kept and the step recomputed: the fastest gradient,
    memory linear in steps but small); 0 differentiates the scan as is (every step's hundreds
    of intermediates are stored: 14x the memory and about twice the gradient time, measured);
    k > 1 also groups the steps in segments of k under a second `jax.checkpoint`, so only one
    carry per segment lives across the horizon (memory ~ steps / k + k carries plus the
    unbatched reference table, sublinear for k ~ sqrt(steps); one more forward pass). Pick k
    dividing steps (a remainder runs as one more segment, a second compiled copy). The forward
    pass and forward mode compile to the same program whatever the setting (checked on the HLO),
    so the default costs plain simulations nothing. Ignored when save_every > 0.
    hardware: the static part of the hardware description (`model.hardware.HardwareConfig`:
    delay line, DC motors, sensors and estimator); the default is the ideal hardware, the program as without it.
    friction_coefficient: mu of the wheel-floor contact (dimensionless, finite, > 0; default
    0.8, dry rubber on an indoor floor, see `model.contact`): a wheel that needs a tangential
    force above mu times its normal force gets the status slip.
    """

    steps: int
    controller: Controller
    dt: float = 1e-3
    substeps: int = 1
    integrator: str = "rk4"
    save_every: int = 0
    fall_angle: float = 1.0
    settle_time: float = 5.0
    lean_feedforward: bool = True
    sensor_noise: bool = False
    checkpoint: int = 1
    hardware: HardwareConfig = HardwareConfig()
    friction_coefficient: float = DEFAULT_FRICTION_COEFFICIENT

    def __post_init__(self):
        if not (isinstance(self.steps, int) and self.steps > 0):
            raise ValueError(f"steps must be a positive integer, got {self.steps!r}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {self.dt!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        if not (isinstance(self.checkpoint, int) and self.checkpoint >= 0):
            raise ValueError(f"checkpoint must be an integer >= 0, got {self.checkpoint!r}")
        if self.save_every and self.steps % self.save_every:
            raise ValueError(f"steps ({self.steps}) must be a multiple of save_every ({self.save_every})")
        if not (np.isfinite(self.fall_angle) and self.fall_angle > 0):
            raise ValueError(f"fall_angle must be finite and > 0, got {self.fall_angle!r}")
        mu = self.friction_coefficient
        if isinstance(mu, bool) or not (isinstance(mu, (int, float)) and np.isfinite(mu) and mu > 0):
            raise ValueError(f"friction_coefficient must be a finite number > 0, got {mu!r}")
        get_integrator(self.integrator)
        check_controller(self.controller)
        if not isinstance(self.hardware, HardwareConfig):
            raise ValueError(f"hardware must be a HardwareConfig, got {self.hardware!r}")
        if self.hardware.motors and self.controller.mode != "underactuated":
            raise ValueError("DC motors (hardware motors = true) drive wheel torques: use mode 'underactuated'")

    @property
    def mode(self) -> str:
        return self.controller.mode

    @property
    def remat_parts(self) -> bool:
        """Reverse mode rematerializes a control period's parts (the control law, and each
        integration step inside `_over_substeps`) instead of the period as a whole: with
        checkpointing on and several integration steps per period. The integration steps are then
        evaluated twice in reverse mode rather than three times (value_and_grad 4.32 -> 3.55 times
        the forward pass on the realistic profile); at one step per period the whole step's
        rematerialization is the faster (3.34 against 4.93; docs/performance.md, "A control
        period's integration steps")."""
        return bool(self.checkpoint) and self.substeps > 1

    @property
    def control_period(self) -> float:
        return self.dt * self.substeps

    @property
    def duration(self) -> float:
        return self.steps * self.control_period

    @property
    def first_settled_step(self) -> int:
        """The first control step k counted "after settle": the first whose end, (k + 1) T, lies
        past `settle_time`. The rollout compares step numbers with it, not float times, whose
        rounding (fused into an FMA or not) could move the boundary by a step."""
        return int(np.ceil(self.settle_time / self.control_period - 1e-9))

    @property
    def settled_steps(self) -> int:
        """Control steps after `settle_time` (0 when the run ends before it: the metrics "after
        settle" then do not exist and are NaN in arrays, null in JSON, never 0)."""
        return max(self.steps - self.first_settled_step, 0)


class SetupData(NamedTuple):
    """The numbers of a run (a pytree; every leaf may be batched by vmap).

    plant: the robot that is simulated; nominal: the controller's model of it (the reference's
    lean feed-forward, and the stand-in simulated for a plant with invalid parameters, which is
    then reported by status); controller: the controller's params pytree; reference: what to
    track (SetPoint, Figure8, Line, ...); disturbance: generalized forces and sensor noise;
    x0: the initial state; hardware: the robot's hardware numbers (`HardwareData`: delay, motor
    constants, sensor biases and noise, `sensor_seed`: the robot's sensor-noise stream; None:
    ideal hardware); hardware_nominal: the controller's model of them (its torque-to-voltage
    conversion, its estimator's parameters: encoder_cpr, speed_filter_hz, tilt_filter_tau).
    """

    plant: Params
    nominal: Params
    controller: Any
    reference: Any
    disturbance: Disturbance
    x0: State
    hardware: Any = None
    hardware_nominal: Any = None


class Setup(NamedTuple):
    """A run ready to simulate: static config, numbers (cast to `dtype`), and a label."""

    config: RolloutConfig
    data: SetupData
    dtype: Any = jnp.float32
    name: str = ""

    def with_config(self, **changes) -> "Setup":
        """The same run with some static fields changed (e.g. save_every, steps)."""
        return self._replace(config=dataclasses.replace(self.config, **changes))


def make_setup(
    plant: Params | None = None,
    reference=None,
    *,
    nominal: Params | None = None,
    controller: Controller | str = "paper",
    controller_params=None,
    gains=None,
    mode: str = "underactuated",
    switching: str = "sat",
    lean_feedforward: bool = True,
    validate_gains: bool = True,
    disturbance: Disturbance | None = None,
    duration: float = 10.0,
    dt: float = 1e-3,
    substeps: int = 1,
    integrator: str = "rk4",
    save_every: int = 0,
    fall_angle: float = 1.0,
    settle_time: float = 5.0,
    checkpoint: int = 1,
    friction_coefficient: float = DEFAULT_FRICTION_COEFFICIENT,
    x0: State | None = None,
    alpha0: float = 0.0,
    hardware: Hardware | None = None,
    max_delay: float | None = None,
    dtype=jnp.float32,
    name: str = "",
) -> Setup:
    """Build the Setup of one closed-loop run (every option of every front door).

    Args:
        plant: the robot simulated (default: the paper preset).
        reference: what to track (default: balance in place, `SetPoint()`).
        nominal: the controller's own model (default: the plant itself).
        controller: 'paper' or 'lqr' (built-in laws, built by `control.paper.make_controller`
            from `nominal`, `gains`, `mode`, `switching`), or any object implementing
            `control.protocol.Controller`, whose numbers are then `controller_params`.
        gains: the paper law's gains (default: `Gains.default(nominal)`).
        mode, switching: the paper law's static choices; validate_gains: check 0 < c < 1/a.
        lean_feedforward: the reference tilt is the lean the nominal model needs.
        disturbance: generalized forces and sensor noise (default: none).
        duration [s], dt [s], substeps, integrator: horizon (rounded to whole control periods,
            and down to a multiple of save_every when recording), integration step, integration
            steps per control period, integration scheme.
        save_every: record every this many control steps (0: metrics only).
        fall_angle [rad], settle_time [s], checkpoint, friction_coefficient (mu): see
            `RolloutConfig`.
        x0: initial state (default: on the reference, tilted by alpha0 [rad]).
        hardware: the robot's hardware (`model.hardware.Hardware`; default: ideal, the paper's
            idealization). Its control_rate sets substeps; its delay must be a whole number of
            integration steps, at most the run's duration. max_delay [s]: the longest delay the
            delay line must hold (default: hardware.delay; a Monte Carlo study that draws delays
            passes its largest).
        dtype: float32 (default) or float64 (which needs jax_enable_x64: see `require_dtype`).
        name: a label (the scenario's name).
    """
    from twsbr_jax.control.paper import make_controller
    from twsbr_jax.scenarios.references import SetPoint

    require_dtype(dtype)
    plant = Params.paper() if plant is None else plant
    reference = SetPoint() if reference is None else reference
    nominal = plant if nominal is None else nominal
    if isinstance(controller, str):
        if controller_params is not None:
            raise ValueError("controller_params go with a Controller object, not a built-in kind")
        controller, controller_params = make_controller(
            nominal, gains, kind=controller, mode=mode, switching=switching, validate=validate_gains)
    elif controller_params is None:
        raise ValueError(f"controller {controller!r} needs its controller_params")
    check_controller(controller)
    check_reference(reference, controller.mode)
    disturbance = Disturbance() if disturbance is None else disturbance
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration!r}")
    hardware = hwm.ideal() if hardware is None else hardware
    if not isinstance(hardware, Hardware):
        raise ValueError(f"hardware must be a model.hardware.Hardware, got {hardware!r}")
    substeps = hwm.check_run(hardware, duration, dt, substeps)
    max_delay = hardware.delay if max_delay is None else max(float(max_delay), hardware.delay)
    steps = int(round(duration / (dt * substeps)))
    if save_every:
        steps -= steps % save_every
    if steps < 1:
        raise ValueError(f"duration {duration} s is shorter than one control period "
                         f"({dt * substeps} s{' times save_every' if save_every else ''})")
    cfg = RolloutConfig(
        steps=steps, controller=controller, dt=dt, substeps=substeps, integrator=integrator,
        save_every=save_every, fall_angle=fall_angle, settle_time=settle_time,
        lean_feedforward=lean_feedforward, sensor_noise=disturbance.has_noise, checkpoint=checkpoint,
        hardware=hardware.config(hwm.delay_slots(max_delay, dt * substeps, dt)),
        friction_coefficient=friction_coefficient,
    )
    plant_c, nominal_c, cp_c, ref_c, dist_c = cast_floats((plant, nominal, controller_params, reference, disturbance), dtype)
    hw_c = cast_floats(hardware.data(), dtype)
    if x0 is None:
        x0 = initial_state(cfg, nominal_c, ref_c, alpha0, dtype)
    x0 = State(*(jnp.asarray(v, dtype) for v in x0))
    return Setup(cfg, SetupData(plant_c, nominal_c, cp_c, ref_c, dist_c, x0, hw_c, hw_c), dtype, name)


def require_dtype(dtype) -> None:
    """float64 needs jax_enable_x64, which twsbr_jax never switches on for the caller."""
    if jnp.dtype(dtype) == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True) first")
    if jnp.dtype(dtype) not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype {dtype!r} must be float32 or float64")


class _ReferenceOptions(NamedTuple):
    """What `reference_sample` reads of a RolloutConfig (a smaller static key than the config)."""

    mode: str
    lean_feedforward: bool


def initial_state(cfg: RolloutConfig, nominal: Params, reference, alpha0=0.0, dtype=jnp.float32) -> State:
    """The robot on its reference at t = 0 (pose, speeds, feed-forward lean), tilted by alpha0."""
    return _initial_state(_ReferenceOptions(cfg.mode, cfg.lean_feedforward), nominal, reference, alpha0, jnp.dtype(dtype))


# One compiled program: run op by op, the reference's nested derivatives and the lean's Newton
# solve were some sixty single-operation compiles per process (about 2.5 s of `twsbr simulate`'s
# 11 s; docs/performance.md, "Eager operations compile too"). The same values bit for bit, but for
# one: the excite scenario's float32 lean at t = 0 moves by one ulp (fused multiply-adds).
@functools.partial(jax.jit, static_argnums=(0, 4))
def _initial_state(options: _ReferenceOptions, nominal: Params, reference, alpha0, dtype) -> State:
    t0 = jnp.zeros((), dtype)
    px, py = reference.start()
    ref = reference_sample(options, nominal, reference, t0, (t0, t0 + px, t0 + py))
    return State(
        X=ref.X,
        Y=ref.Y,
        theta=ref.theta,
        s=ref.s,
        alpha=ref.alpha + alpha0,
        omega=ref.omega,
        v=ref.v,
        alpha_dot=ref.alpha_dot,
    )


def cast_floats(tree, dtype):
    """Every floating leaf of `tree` as a `dtype` array; integer leaves (seeds) untouched."""

    def conv(x):
        if isinstance(x, (bool, np.bool_)) or (hasattr(x, "dtype") and not jnp.issubdtype(x.dtype, jnp.floating)):
            return x
        if isinstance(x, int):
            return x
        return jnp.asarray(x, dtype)

    return jax.tree.map(conv, tree)


def check_reference(reference, mode: str) -> None:
    """Reject references an underactuated robot cannot follow (a constant non-zero tilt)."""
    tilt = getattr(reference, "tilt", 0.0)
    try:
        tilt = float(tilt)
    except TypeError:
        return
    if mode == "underactuated" and tilt != 0.0:
        raise ValueError(
            f"tilt set-point {tilt} rad is infeasible in underactuated mode: with two wheel torques "
            "the robot cannot hold a constant non-zero tilt (it would have to accelerate forever); "
            "use --mode fully-actuated for the paper's idealization"
        )
