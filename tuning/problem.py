"""A tuning problem: the robots, the horizon, the loss and the objective, as jitted functions
of the free gain vector z (see `tuning.params`).

Only the public twsbr_jax API is used: `rollout` is treated as a black box, `vmap`ped over the
plant batch (and over a population of gain vectors for the derivative-free baseline).

Derivatives: the residual Jacobian of Levenberg-Marquardt is forward mode (11 tangents pushed
through the scan, no stored trajectory); the gradient of the scalar objective (Adam) is reverse
mode over a rollout with per-step checkpointing (RolloutConfig's default checkpoint=1): one carry per step
is kept and each step is recomputed in the backward pass. Measured on the cvar problem of
benchmarks/tuning_vs_cmaes.py (64 robots, 10 000 steps, float32, 2-core CPU): forward 0.10 s,
forward-mode gradient 1.41 s, reverse mode 1.04 s without checkpointing and 0.62 s with it.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

import twsbr_jax as tw
from twsbr_jax.sim.scan import rollout
from twsbr_jax.sim.setup import Setup, cast_floats, make_setup

from .loss import LossWeights, cvar_exact, cvar_smooth, cvar_terms, robot_loss, robot_residuals
from .params import GainMap, PytreeMap
from .sampling import VALIDATION_OFFSET, Robots, corner_robots, sample_robots

OBJECTIVES = ("nominal", "mean", "cvar")


def materialized_jacfwd(f):
    """f with a custom JVP that materialises the Jacobian by forward mode (vmap of jvp over the
    basis of z) from the primal alone.

    Under `jax.linearize` (what optimistix's least-squares solvers do with jac="fwd") the
    Jacobian is then computed once, with no stored tape of the 40 000-step scan, and the
    linearised function is a matrix product. Non-finite Jacobian entries (a robot that went
    non-finite) are zeroed so that they never reach the parameters.
    """

    @jax.custom_jvp
    def g(z):
        return f(z)

    @g.defjvp
    def g_jvp(primals, tangents):
        (z,), (tz,) = primals, tangents
        out, jac = value_and_jacfwd(f)(z)
        return out, jac @ tz

    return g


def value_and_jacfwd(f, mesh: Mesh | None = None):
    """z -> (f(z), Jacobian of f at z): one forward-mode pass (vmap of jvp over the basis of z,
    the primal computed once); non-finite Jacobian entries are zeroed.

    With a `mesh` of several devices the basis vectors are split over them (each device computes
    the primal and its share of the tangents): for f that does not split its own work, e.g. one
    nominal robot, whose Jacobian would otherwise run on one core of the CPU.
    """

    def part(z, basis):
        return jax.vmap(lambda t: jax.jvp(f, (z,), (t,)), out_axes=(None, -1))(basis)

    def vj(z):
        n = z.shape[0]
        basis = jnp.eye(n, dtype=z.dtype)
        if mesh is None or mesh.size == 1:
            out, jac = part(z, basis)
        else:
            pad = -n % mesh.size  # zero tangents, dropped below
            basis = jnp.concatenate([basis, jnp.zeros((pad, n), z.dtype)])
            out, jac = jax.shard_map(part, mesh=mesh, in_specs=(P(), P(mesh.axis_names[0])),
                                     out_specs=(P(), P(None, mesh.axis_names[0])), check_vma=False)(z, basis)
            jac = jac[..., :n]
        return out, jnp.where(jnp.isfinite(jac), jac, 0.0)

    return vj


def _split_batch(fn, mesh: Mesh, batch, *shared):
    """fn(batch, *shared) with the leading axis of `batch` (a pytree) split over the devices of
    `mesh`; `shared` goes whole to every device. A batch that does not divide evenly is padded
    with copies of its last entry, whose results are dropped."""
    n = int(jax.tree.leaves(batch)[0].shape[0])
    pad = -n % mesh.size
    if pad:
        batch = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]), batch)
    ax = mesh.axis_names[0]
    out = jax.shard_map(fn, mesh=mesh, in_specs=(P(ax),) + (P(),) * len(shared), out_specs=P(ax),
                        check_vma=False)(batch, *shared)
    return jax.tree.map(lambda a: a[:n], out)


def resolve_dtype(objective: str, dtype: str | None) -> str:
    """The tuning dtype: as given, else float64 for `nominal` and float32 for `mean` / `cvar`.

    One robot has little to vectorize, so float64 costs it little (bench.json: 1.4x the float32
    time of a batch-1 rollout, equal at 16; TRF on the nominal figure eight takes 0.09 s an
    iteration in either), while float32 rounding in a 40 000-step rollout moves the cost by 2e-4
    to 1.4e-2 (relative std) between gains 1e-6 apart and by 2 % to 55 % against float64
    (benchmarks/tuning_vs_cmaes.py, near the optimum): more than the last improvements an
    optimiser is after, which it then chases in noise. The robust objectives keep
    float32, 2.1-2.3x faster over batches of 256 robots and more: pass float64 to validate them.
    A float64 problem needs jax_enable_x64 (the command line sets it; a library caller must).
    """
    if dtype is not None:
        return dtype
    return "float64" if objective == "nominal" else "float32"


@dataclasses.dataclass(frozen=True)
class ProblemSpec:
    """Everything that defines a tuning problem (and must match when a run is resumed)."""

    scenario: str = "figure8"
    preset: str = "paper"
    objective: str = "nominal"
    samples: int = 64
    val_samples: int = 128
    corners: int = 0  # of the `samples` training robots, this many are corners of the box (sampling.corner_robots)
    uncertainty: float = 0.2
    # The box of the sampled robots, when it is not the default +-uncertainty on masses, inertias,
    # lengths and friction: a `montecarlo.uncertainty.UncertaintySpec` (`tune --identified`).
    spread: object = None
    seed: int = 0
    cvar_level: float = 0.9
    cvar_kappa: float = 0.1
    duration: float | None = None
    dt: float = 1e-3
    save_every: int = 10
    mode: str = "underactuated"
    switching: str = "tanh"
    lean_feedforward: bool = True
    dtype: str | None = None  # None: resolve_dtype (float64 for nominal, float32 for mean / cvar)
    weights: LossWeights = LossWeights()

    def __post_init__(self):
        object.__setattr__(self, "dtype", resolve_dtype(self.objective, self.dtype))
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype {self.dtype!r} must be 'float32' or 'float64'")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {self.objective!r}; choose one of {list(OBJECTIVES)}")
        if not (0.0 < self.cvar_level < 1.0):
            raise ValueError(f"cvar level {self.cvar_level} must lie in (0, 1)")
        if not (0.0 <= self.uncertainty < 1.0):
            raise ValueError(f"uncertainty {self.uncertainty} must lie in [0, 1)")
        if not (0 <= self.corners <= min(self.samples, 24)):
            raise ValueError(f"corners {self.corners} must lie in [0, min(samples, 24)]")
        if self.spread is not None:
            from twsbr_jax.montecarlo.uncertainty import UncertaintySpec

            if not isinstance(self.spread, UncertaintySpec):
                raise ValueError(f"spread must be None or a montecarlo.uncertainty.UncertaintySpec, got {self.spread!r}")
            if self.spread.disturbance_ranges or self.spread.disturbance_base or self.spread.initial:
                # The tuner's robots are plants and hardware: a disturbance or start drawn per robot
                # would be dropped without a word.
                raise ValueError("the uncertainty box has [disturbance] or [initial] fields: the tuner draws "
                                 "plant ([params]) and [hardware] fields only")

    def robot_spread(self):
        """The `UncertaintySpec` the robust objectives' robots are drawn from."""
        from .sampling import as_spec

        return as_spec(self.uncertainty if self.spread is None else self.spread)

    def make_setup(self, **options) -> Setup:
        """The run this spec describes: the preset's robot on the named scenario (its horizon
        unless `duration` is set), the paper law with the spec's mode and switching; `options`
        go to `make_setup` (they win over the spec's choices)."""
        from twsbr_jax.scenarios.named import scenario

        require_x64_for(self.dtype)
        scen = scenario(self.scenario, None, self.duration)
        nominal = tw.Params.preset(self.preset)
        base = dict(plant=nominal, reference=scen.reference, nominal=nominal, mode=self.mode,
                    switching=self.switching, lean_feedforward=self.lean_feedforward, duration=scen.duration,
                    dt=self.dt, alpha0=scen.alpha0, dtype=jnp.float64 if self.dtype == "float64" else jnp.float32,
                    name=scen.name)
        return make_setup(**{**base, **options})

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["weights"] = self.weights.to_dict()
        if self.spread is None:
            del d["spread"]  # specs with the default box keep the keys of earlier checkpoints
        else:
            d["spread"] = self.spread.to_dict()
        if not d["corners"]:
            del d["corners"]  # specs without corners keep the keys of earlier checkpoints
        return d


def require_x64_for(dtype: str) -> None:
    """A float64 problem needs jax_enable_x64; twsbr_jax never switches it on for the caller."""
    if dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("a float64 tuning problem (the default for the nominal objective) needs "
                         "jax.config.update('jax_enable_x64', True) first, or ProblemSpec(dtype='float32')")


class Evaluation(NamedTuple):
    losses: np.ndarray  # (N,) per-robot loss L
    max_error_after_settle: np.ndarray  # (N,) [m]
    status: np.ndarray  # (N,)


class Problem:
    """Jitted objective, residuals and validation of one ProblemSpec around start gains."""

    def __init__(self, spec: ProblemSpec, setup: Setup | None = None, devices=None, **options):
        """Args:
            spec: the problem (objective, batch sizes, loss weights; and, when no `setup` is
                given, the scenario, horizon and controller choices the setup is built from).
            setup: the run whose controller is tuned (a `Setup`, e.g. from `make_setup`): its
                plant is the nominal training robot and the centre of the sampled batches, its
                controller params are the start point. The paper law's gains are tuned through
                `GainMap` (stability conditions kept by construction); any other controller's
                positive float params through `PytreeMap` (log scale). Default: built from the
                spec with `options` passed on to `make_setup` (e.g. `gains=`, `plant=`,
                `disturbance=`, `integrator=`, `fall_angle=`).
            devices: where batches of robots are simulated, split evenly (default: every local
                device; `twsbr_jax.configure` exposes one per CPU core).
        """
        self.spec = spec
        self.mesh = Mesh(np.array(jax.local_devices() if devices is None else list(devices)), ("robots",))
        self.dtype = jnp.float64 if spec.dtype == "float64" else jnp.float32
        if setup is None:
            setup = spec.make_setup(**options)
        elif options:
            raise TypeError("Problem(spec, setup) takes no further options: change the Setup instead")
        if jnp.dtype(setup.dtype) != jnp.dtype(self.dtype):
            raise ValueError(f"the setup's dtype {jnp.dtype(setup.dtype).name} differs from the spec's {spec.dtype}")
        box = spec.robot_spread()
        if spec.objective != "nominal":  # the hardware the drawn robots need (ValueError naming a missing one)
            from twsbr_jax.montecarlo.experiment import with_hardware_spreads

            setup = with_hardware_spreads(setup, box)
        se = spec.save_every
        steps = setup.config.steps - setup.config.steps % se
        if steps < 1:
            raise ValueError(f"the horizon ({setup.config.steps} control steps) is shorter than save_every = {se}")
        self.setup = setup.with_config(steps=steps, save_every=0)
        self.steps = steps
        self.duration = self.setup.config.duration
        self.cfg = self.setup.config
        self.cfg_rec = dataclasses.replace(self.cfg, save_every=se)
        data = self.setup.data
        self.nominal = data.nominal
        self.plant = data.plant
        if hasattr(data.controller, "gains"):  # the paper law: tune its Gains
            self.g0 = jax.tree.map(float, data.controller.gains)
            self.gmap = GainMap(self.g0, self.nominal, self.cfg.mode)
            self._with_tuned = lambda tuned: data.controller._replace(gains=cast_floats(tuned, self.dtype))
        else:  # any other controller: its own params pytree
            self.gmap = PytreeMap(data.controller)
            self.g0 = self.gmap.start
            self._with_tuned = lambda tuned: cast_floats(tuned, self.dtype)

        # The robots: with measurement noise each keeps its own noise stream across iterations
        # (common random numbers; see tuning.sampling), held-out robots have other streams.
        noise, sensors = self.cfg.sensor_noise, self.cfg.hardware.sensors
        if spec.objective == "nominal":
            self.train_robots = Robots(jax.tree.map(lambda v: jnp.asarray(v)[None], self.plant))
            self.val_robots = self.train_robots
        else:
            hw = data.hardware
            self.train_robots = sample_robots(self.plant, box, spec.seed, np.arange(spec.samples - spec.corners),
                                              self.dtype, noise, sensors, hw)
            if spec.corners:
                cor = corner_robots(self.plant, box, spec.corners, spec.seed, self.dtype, noise, sensors, hw)
                self.train_robots = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), cor, self.train_robots)
            self.val_robots = sample_robots(self.plant, box, spec.seed, VALIDATION_OFFSET + np.arange(spec.val_samples),
                                            self.dtype, noise, sensors, hw)
        self.n_train = int(jax.tree.leaves(self.train_robots)[0].shape[0])

        # Where the robots are too few to split over the devices (the nominal robot), the
        # Jacobian's tangents and CMA-ES's population are split instead.
        self.robots_split = self._splits(self.n_train)
        idle_mesh = None if self.robots_split or self.mesh.size == 1 else self.mesh
        self.loss_value = jax.jit(self.train_value)
        self.loss_population = jax.jit(self._population(idle_mesh))
        self.loss_value_and_grad = jax.jit(jax.value_and_grad(self.log_objective))
        # (LM's Jacobian stays on one device: optimistix linearizes it, and under that the split
        # Jacobian made an LM iteration on the nominal robot 6x slower, 0.11 -> 0.68 s, measured.)
        self.residuals = materialized_jacfwd(lambda z: self.residual_scale * self.train_residuals(z))
        # The same residuals as functions of the box point u, with their Jacobian in one pass,
        # for the bounded least-squares method.
        self.box_residuals_and_jacobian = jax.jit(value_and_jacfwd(
            lambda u: self.residual_scale * self.train_residuals(u, box=True), idle_mesh))
        self._residual_scale = None
        self.cache = {}  # compiled method steps, shared by runs on this problem (resume, benchmarks)
        self.validate = jax.jit(self.val_value)
        self._evaluate = jax.jit(self._eval_batch)

    @property
    def residual_scale(self) -> float:
        """1 / sqrt(objective at z0): LM works in units of the starting objective (sum(rho^2) = 1
        at z0), so the damping of its first step (lambda = 1 against J^T J = O(1)) is neither
        negligible nor dominant."""
        if self._residual_scale is None:
            with jax.ensure_compile_time_eval():  # concrete even when first asked inside a trace
                v = float(self.loss_value(jnp.zeros(self.gmap.size, self.dtype)))
            self._residual_scale = float(1.0 / np.sqrt(max(v, 1e-300))) if np.isfinite(v) else 1.0
        return self._residual_scale

    def _splits(self, n: int) -> bool:
        """Whether a batch of n robots is split over the devices (at least two per device)."""
        return self.mesh.size > 1 and n >= 2 * self.mesh.size

    def _population(self, mesh):
        """zs (P, n) -> training objective of each gain vector; with a `mesh`, the population is
        split over its devices (padded with copies of the last vector, whose values are dropped)."""
        pop = jax.vmap(self.train_value)
        if mesh is None:
            return pop
        return lambda zs: _split_batch(pop, mesh, zs)

    # ------------------------------------------------------------------ single robots
    def _final(self, z, robot: Robots, cfg, box=False):
        tuned = self.gmap.decode_box(z) if box else self.gmap.decode(z)
        data = self.setup.data._replace(plant=robot.plant, controller=self._with_tuned(tuned))
        if robot.noise_seed is not None:
            data = data._replace(disturbance=data.disturbance._replace(noise_seed=robot.noise_seed))
        if robot.hardware is not None:  # drawn hardware (its sensor seed included); the controller's model stays
            data = data._replace(hardware=robot.hardware)
        elif robot.sensor_seed is not None:
            data = data._replace(hardware=data.hardware._replace(sensor_seed=robot.sensor_seed))
        return rollout(cfg, data)

    def _per_robot(self, fn, z, robots: Robots):
        """vmap of fn(z, robot) over `robots`, split over the problem's devices.

        Why: a robust objective's 64 to 256 robots are independent; on a 2-core CPU (two XLA
        host devices) the split made value_and_grad of the cvar benchmark problem 1.9x faster
        and a CMA-ES generation 2.5x (0.46 -> 0.25 s, 0.72 -> 0.29 s, measured). Batches smaller
        than two robots per device (the nominal robot) stay on one device. A batch that does not
        divide evenly is padded with copies of its last robot, whose results are dropped.
        """
        local = lambda rb, z: jax.vmap(lambda r: fn(z, r))(rb)  # noqa: E731
        if not self._splits(int(jax.tree.leaves(robots)[0].shape[0])):
            return local(robots, z)
        return _split_batch(local, self.mesh, robots, z)

    def _robot_losses(self, z, robots: Robots):
        final, _ = self._per_robot(lambda z, r: self._final(z, r, self.cfg), z, robots)
        return robot_loss(final.metrics, self.steps, self.duration, self.spec.weights), final

    def _objective(self, losses, exact: bool):
        s = self.spec
        if s.objective == "nominal":
            return losses[0]
        if s.objective == "mean":
            return jnp.mean(losses)
        return cvar_exact(losses, s.cvar_level) if exact else cvar_smooth(losses, s.cvar_level, s.cvar_kappa)

    # ------------------------------------------------------------------ what the methods see
    def train_value(self, z):
        """The training objective (streaming loss, smooth CVaR for `cvar`)."""
        losses, _ = self._robot_losses(z, self.train_robots)
        return self._objective(losses, exact=False)

    def log_objective(self, z):
        """log(train_value): scale-free, what the first-order and quasi-Newton methods minimise
        (reverse mode through the rollout's default per-step checkpointing)."""
        return jnp.log(self.train_value(z))

    def train_residuals(self, z, box=False):
        """Residual vector rho of the training objective, sum(rho^2) ~= train_value(z); with
        `box`, of the box point u = Z_MAX tanh(z / Z_MAX) instead of z (GainMap.decode_box)."""
        s = self.spec

        def one(z, robot):
            final, recs = self._final(z, robot, self.cfg_rec, box)
            return robot_residuals(final.metrics, recs, self.steps, self.duration, self.cfg.fall_angle,
                                   robot.plant.torque_limit, s.weights, motors=self.cfg.hardware.motors)

        r = self._per_robot(one, z, self.train_robots)  # (N, R)
        r = jnp.where(jnp.isfinite(r), r, 1.0)
        n = r.shape[0]
        if s.objective == "nominal":
            return r[0]
        if s.objective == "mean":
            return jnp.ravel(r) / np.sqrt(n)
        lhat = jnp.sum(r**2, axis=1) + 1e-30
        t, excess = cvar_terms(lhat, s.cvar_level, s.cvar_kappa)
        w = excess / ((1.0 - s.cvar_level) * n * lhat)
        return jnp.concatenate([jnp.sqrt(jnp.maximum(t, 0.0))[None], jnp.ravel(jnp.sqrt(w)[:, None] * r)])

    def val_value(self, z):
        """Validation cost: the objective on the held-out batch (exact CVaR for `cvar`); for
        `nominal`, the nominal robot (the held-out batch is then the nominal robot itself)."""
        losses, _ = self._robot_losses(z, self.val_robots)
        return self._objective(losses, exact=True)

    def _eval_batch(self, z, robots: Robots):
        losses, final = self._robot_losses(z, robots)
        return losses, final.metrics.max_position_error_after_settle, final.status

    def evaluate(self, z, robots: Robots | None = None) -> Evaluation:
        """Per-robot losses, max position errors after settle and statuses on a batch of
        `Robots` (default: the validation batch)."""
        robots = self.val_robots if robots is None else robots
        out = self._evaluate(jnp.asarray(z, self.dtype), robots)
        return Evaluation(*(np.asarray(v) for v in out))

    def start_record(self) -> dict:
        """The start point by name (part of a checkpoint's identity)."""
        return self.g0.to_dict() if hasattr(self.g0, "to_dict") else self.gmap.named(self.z0())

    def z0(self) -> np.ndarray:
        return np.zeros(self.gmap.size)
