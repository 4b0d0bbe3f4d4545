"""The worst robot of an uncertainty box, found by projected gradient ascent through the simulator,
and the robust stability margin: the largest scale of the box at which the worst robot found
still stays up.

The box. Every uncertain Params field (`--param` replays it) and hardware field (`--hw-param`)
of the spec is one coordinate z_j of the search, with the
sampler's own formula: value = centre * (1 + rel * s z_j) + abs * s z_j, clipped to valid values
as the sampler clips (`uncertainty.clip_param`, `clip_hardware`); s is the box scale (1: the
study's box). z_j lies in [-1, 1] for a uniform spread and in [-NORMAL_SIGMAS, NORMAL_SIGMAS]
for a normal one. A robot whose inertias no rigid body has is moved onto the rigid-body bound
(`uncertainty.project_inertias`, the sampler's fallback), so every robot searched is one
`Params` accepts and `twsbr simulate` can replay.

The search (`search`). One compiled program evaluates a batch of z (`vmap`, sharded over the
local devices) and returns, per robot, every metric of `sim.scan.summarize`, the gradient of the
objective with respect to z (reverse mode through the rollout's scan) and the robot's numbers.
The objective is a weighted sum of metrics whose weights are an input of the program, so the
position-error search and the margin's fall searches share one compiled program. Starts: the
corner of the box given by the sign of the gradient at the centre, and the worst robots of a
pilot Monte Carlo (samples 0..P-1 of the study's seed, drawn by the study's own sampler and
mapped back to z). Each iteration takes an Adam step on every start and clips it to the box;
robots that failed (fell, liftoff, slip, non-finite) are not moved (their frozen runs have no
useful gradient). The true metric of every evaluated robot is recorded, and the worst robot is
the worst of all of them (failures rank first).

A disturbance field of the spec's [disturbance] section is a coordinate too: its uniform range
(lo, hi) scaled by s around its middle (clipped at 0 for a frequency, a duration or a scale),
replayed with `--dist-param`. The sensor noise keeps the base disturbance's seed (the Monte Carlo
draws one per sample): the search is over the box, not over noise realizations. Initial-state
spreads are refused (no `twsbr simulate` option sets them).

Pure JAX inside the rollout; the ascent itself is a short host loop (a few dozen steps).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from twsbr_jax.model.params import field_names
from twsbr_jax.montecarlo import uncertainty as unc
from twsbr_jax.montecarlo.experiment import Experiment
from twsbr_jax.montecarlo.programs import (
    AXIS, check_seed, compile_cached, device_mesh, map_robots, padded_batch, replicated,
)
from twsbr_jax.sim.scan import rollout, summarize
from twsbr_jax.sim.setup import cast_floats
from twsbr_jax.sim.status import OK

# A normal spread has no edge: its box is cut at this many standard deviations (99.7 % of the
# draws lie inside), the same order as the delay line's 4 (`UncertaintySpec.max_delay`).
NORMAL_SIGMAS = 3.0

# The metrics the program can ascend, in the order of the objective's weight vector. "falls"
# ascends max_abs_tilt_rad (a robot falls when its tilt passes the fall angle) and ranks any
# failure first.
TERMS = ("max_position_error_after_settle_m", "max_position_error_m", "rms_position_error_after_settle_m",
         "rms_position_error_m", "max_abs_tilt_rad")
FALLS = "falls"
METRICS = TERMS + (FALLS,)
AFTER_SETTLE = ("max_position_error_after_settle_m", "rms_position_error_after_settle_m")

# Early stop of an ascent: after PATIENCE iterations in which the worst robot found did not get
# worse by more than IMPROVEMENT (relative). On the figure eight the worst robot sits at a vertex
# of the box after four to six iterations and the later ones changed the metric by < 1e-6.
PATIENCE = 3
IMPROVEMENT = 1e-4

# Adam's moment decays (the usual values) and the floor of its denominator (z is O(1)).
ADAM_B1, ADAM_B2, ADAM_EPS = 0.9, 0.999, 1e-8


class Dimension(NamedTuple):
    """One coordinate of the box: an uncertain Params field ("param"), hardware field
    ("hardware") with its spread (rel: relative half-width or std; abs: in the field's unit), or
    a disturbance field ("disturbance") with its uniform range (lo, hi) in the field's unit (a
    *_scale field: the factor on the base disturbance's vector)."""

    kind: str
    field: str
    spread: unc.Spread | None = None
    range: tuple | None = None

    @property
    def label(self) -> str:
        return self.field if self.kind == "param" else f"{self.kind}_{self.field}"

    @property
    def limit(self) -> float:
        """The largest |z| of the coordinate: 1 for a uniform spread or a range, NORMAL_SIGMAS
        for a normal spread."""
        return NORMAL_SIGMAS if self.spread is not None and self.spread.dist == "normal" else 1.0


# Disturbance fields that cannot be negative (a scaled range may reach below 0: clipped there).
_DIST_NON_NEGATIVE = ("sine_frequency", "push_duration") + unc.DIST_SCALES


@dataclasses.dataclass(frozen=True)
class SearchBox:
    """The coordinates of the search (hashable: part of the compiled program)."""

    dims: tuple

    @classmethod
    def from_spec(cls, spec: unc.UncertaintySpec) -> "SearchBox":
        """The box of a spec; ValueError for what a `twsbr simulate` command cannot replay."""
        if spec.initial:
            raise ValueError("the uncertainty spec's [initial] section cannot be searched: worstcase searches Params, "
                             "[hardware] and [disturbance] fields, which `twsbr simulate` replays with --param, "
                             "--hw-param and --dist-param")
        dims = tuple(Dimension("param", n, s) for n, s in spec.params)
        dims += tuple(Dimension("hardware", n, s) for n, s in spec.hardware)
        dims += tuple(Dimension("disturbance", n, None, tuple(r)) for n, r in spec.disturbance_ranges)
        if not dims:
            raise ValueError("the uncertainty spec has no uncertain quantity: there is no box to search")
        return cls(dims)

    @property
    def labels(self) -> tuple:
        return tuple(d.label for d in self.dims)

    @property
    def limits(self) -> np.ndarray:
        return np.array([d.limit for d in self.dims], np.float32)

    @property
    def max_scale(self) -> float:
        """The largest box scale the spreads allow: a relative half-width times the scale must
        stay below MAX_RELATIVE (a mass that reaches zero is no robot); at most MAX_SCALE."""
        rels = [d.spread.rel * d.limit for d in self.dims if d.spread is not None and d.spread.rel > 0]
        return min([MAX_SCALE] + [MAX_RELATIVE / r for r in rels])


# The largest relative change a scaled box may give a field (a body of 5 % of its mass is still a
# robot the model describes; 100 % is none), and the largest scale searched for boxes without
# relative spreads.
MAX_RELATIVE = 0.95
MAX_SCALE = 4.0


def robot(box: SearchBox, data, z, scale):
    """(the run `SetupData`, the robot's numbers) of the robot at box coordinates z (n,) and box
    scale `scale` (pure). The numbers: every Params field, hardware_<field> and
    disturbance_<field> of the box, and `disturbance` (every Disturbance field but the noise seed)."""
    plant = data.plant
    fields = {n: getattr(plant, n) for n in field_names()}
    hw = dict(data.hardware._asdict()) if data.hardware is not None else {}
    dist = data.disturbance
    dchanges, drawn = {}, {}
    for j, d in enumerate(box.dims):
        zs = z[j] * scale
        if d.kind == "disturbance":
            lo, hi = d.range
            v = (lo + hi) / 2 + (hi - lo) / 2 * zs
            v = jnp.maximum(v, 0.0) if d.field in _DIST_NON_NEGATIVE else v
            if d.field == "sine_amplitude_scale":
                dchanges["sine_amplitude"] = tuple(a * v for a in dist.sine_amplitude)
            elif d.field == "noise_scale":
                dchanges["noise_std"] = tuple(a * v for a in dist.noise_std)
            else:
                dchanges[d.field] = v
            drawn[d.label] = v
            continue
        target = fields if d.kind == "param" else hw
        c = target[d.field]
        v = c * (1 + d.spread.rel * zs) + d.spread.abs * zs
        target[d.field] = unc.clip_param(d.field, v, c) if d.kind == "param" else unc.clip_hardware(d.field, v, c)
        drawn[d.label] = target[d.field]
    searched = {d.field for d in box.dims if d.kind == "param"}
    for group in unc.INERTIA_GROUPS:
        if searched.intersection(group):
            fields.update(unc.project_inertias(group, {n: fields[n] for n in group}))
    dist = dist._replace(**dchanges)
    out = data._replace(plant=unc.unchecked(**fields, body_reaction=plant.body_reaction), disturbance=dist)
    if hw:
        out = out._replace(hardware=type(data.hardware)(**hw))
    # Every number in the run's dtype: with jax_enable_x64 on (a float64 run earlier in the
    # process), a float64 host leaf would otherwise promote a float32 search's state to float64.
    out = cast_floats(out, jnp.result_type(data.x0[0]))
    values = {**fields, **drawn, "disturbance": {k: jnp.stack([jnp.asarray(x) for x in v]) if isinstance(v, tuple)
                                                 else jnp.asarray(v)
                                                 for k, v in dist._asdict().items() if k != "noise_seed"}}
    return out, values


def _search_program(exp: Experiment, box: SearchBox, mesh: Mesh):
    def local(data, z, scale, weights):
        def objective(zi):
            d, values = robot(box, data, zi, scale)
            final, _ = rollout(exp.cfg, d)
            m = summarize(exp.cfg, data.reference, final)
            # A zero weight on a metric that does not exist (NaN) must not make the objective NaN.
            obj = sum(jnp.where(weights[k] != 0, weights[k] * m[t], 0.0) for k, t in enumerate(TERMS))
            return obj, (m, values)

        (obj, (m, values)), g = map_robots(jax.value_and_grad(objective, has_aux=True), z)
        return obj, g, m, values

    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(P(), P(AXIS), P(), P()), out_specs=P(AXIS),
                                 check_vma=False))


class Batch(NamedTuple):
    """One program call: per robot (leading axis), z, objective, gradient d objective / d z,
    every metric (metrics.json names, plus status and fell) and the robot's numbers."""

    z: np.ndarray
    objective: np.ndarray
    grad: np.ndarray
    metrics: dict
    values: dict


class Evaluator:
    """The compiled search program of an experiment and box, called on batches of up to `size`
    robots; the program runs them padded to `padded_batch` (whole vectors per local device), so
    that no result depends on the batch."""

    def __init__(self, exp: Experiment, box: SearchBox, size: int):
        self.exp, self.box = exp, box
        self.mesh = device_mesh(jax.local_devices())
        self.size = max(int(size), 1)
        self.program_size = padded_batch(self.size, self.mesh.size)
        self.data = replicated(self.mesh, exp.data)
        self.calls = 0
        self.compile_seconds = 0.0

    def __call__(self, z: np.ndarray, scale: float, weights: np.ndarray) -> Batch:
        z = np.asarray(z, np.dtype(self.exp.dtype))
        k = len(z)
        if not 0 < k <= self.size:
            raise ValueError(f"a batch of {k} robots does not fit the program's {self.size}")
        padded = np.concatenate([z, np.repeat(z[-1:], self.program_size - k, axis=0)])
        dt = np.dtype(self.exp.dtype)
        args = (self.data, jax.device_put(padded, NamedSharding(self.mesh, P(AXIS))),
                replicated(self.mesh, dt.type(scale)), replicated(self.mesh, np.asarray(weights, dt)))
        program, seconds = compile_cached(("worstcase", self.exp.cfg, self.exp.spec, self.box, self.mesh),
                                          lambda: _search_program(self.exp, self.box, self.mesh), args)
        self.compile_seconds += seconds
        self.calls += 1
        obj, g, m, values = jax.tree.map(lambda a: np.asarray(a)[:k], program(*args))
        return Batch(z, obj, g, m, values)


def weights_for(metric: str) -> np.ndarray:
    """The objective's weights that ascend `metric` ("falls": max_abs_tilt_rad)."""
    if metric not in METRICS:
        raise ValueError(f"unknown worst-case metric {metric!r}; choose one of {list(METRICS)}")
    w = np.zeros(len(TERMS))
    w[TERMS.index("max_abs_tilt_rad" if metric == FALLS else metric)] = 1.0
    return w


def badness(metric: str, metrics: dict) -> np.ndarray:
    """A score per robot, larger = worse: any failure (status not ok) above every ok robot, then
    the metric (max_abs_tilt_rad for "falls"). A missing (NaN) metric of an ok robot ranks last."""
    v = np.asarray(metrics["max_abs_tilt_rad" if metric == FALLS else metric], np.float64)
    failed = np.asarray(metrics["status"]) != OK
    return np.where(failed, np.inf, np.where(np.isnan(v), -np.inf, v))


def pilot_z(exp: Experiment, box: SearchBox, seed: int, samples: int) -> np.ndarray:
    """Samples 0..samples-1 of the study (seed) drawn by its own sampler, as box coordinates
    (samples, n) within the box: z = (value - centre) / (rel |centre| + abs) for a spread,
    (value - middle) / half-width for a range."""
    if samples <= 0:
        return np.zeros((0, len(box.dims)), np.float32)
    data = exp.data
    spec = exp.spec

    def draw(data, seed, ids):
        def one(i):
            s = unc.sample_one(spec, unc.sample_key(seed, i), data.plant, data.disturbance, data.x0, data.hardware)
            out = {d.label: getattr(s.params, d.field) for d in box.dims if d.kind == "param"}
            out.update({d.label: s.drawn[d.label] for d in box.dims if d.kind != "param"})
            return out

        return jax.vmap(one)(ids)

    args = (data, np.uint32(seed), np.arange(samples, dtype=np.int32))
    program, _ = compile_cached(("worstcase-pilot", spec, box), lambda: jax.jit(draw), args)
    drawn = jax.tree.map(np.asarray, program(*args))
    z = np.zeros((samples, len(box.dims)), np.float64)
    for j, d in enumerate(box.dims):
        if d.kind == "disturbance":
            lo, hi = d.range
            c, width = (lo + hi) / 2, (hi - lo) / 2
        else:
            c = float(getattr(data.plant, d.field) if d.kind == "param" else getattr(data.hardware, d.field))
            width = d.spread.rel * abs(c) + d.spread.abs
        # A relative spread around a zero centre (no motor friction) moves nothing: z = 0 there.
        z[:, j] = (drawn[d.label].astype(np.float64) - c) / width if width > 0 else 0.0
    return np.clip(z, -box.limits, box.limits).astype(np.float32)


class Ascent(NamedTuple):
    """A search's record. z: (iterations, starts, n) the iterates; score: (iterations, starts)
    their `badness`; value: (iterations, starts) the metric (max_abs_tilt_rad for "falls");
    status: (iterations, starts); pilot: the pilot's Batch (None without one); worst: where the
    worst robot was found ("pilot", index) or ("ascent", (iteration, start)); worst_batch: that
    robot's Batch row (a dict); nonfinite_gradients: start-iterations whose gradient was not
    finite (not moved); start_kinds: how each start was chosen."""

    metric: str
    scale: float
    z: np.ndarray
    score: np.ndarray
    value: np.ndarray
    status: np.ndarray
    pilot: Batch | None
    worst: tuple
    worst_robot: dict
    nonfinite_gradients: int
    start_kinds: tuple
    wall_seconds: float


def _concat(batches) -> Batch:
    cat = lambda xs: np.concatenate(list(xs))  # noqa: E731
    return Batch(cat(b.z for b in batches), cat(b.objective for b in batches), cat(b.grad for b in batches),
                 {k: cat(b.metrics[k] for b in batches) for k in batches[0].metrics},
                 jax.tree.map(lambda *v: cat(v), *[b.values for b in batches]))


def _row(b: Batch, i: int) -> dict:
    return {"z": b.z[i], "objective": float(b.objective[i]), "metrics": {k: v[i] for k, v in b.metrics.items()},
            "values": jax.tree.map(lambda v: v[i], b.values)}


def pilot_starts(ev: Evaluator, metric: str, *, seed: int, pilot: int, scale: float = 1.0):
    """(starts (size, n), how each was chosen, the pilot's Batch): the centre robot and samples
    0..pilot-1 of `seed` evaluated; the corner of the box given by the sign of the objective's
    gradient at the centre (0 where the gradient is 0), then the worst of the pilot (failures first), then, with more starts
    than pilot robots, mirror images of the starts."""
    n, B, lim = len(ev.box.dims), ev.size, ev.box.limits
    pz = np.concatenate([np.zeros((1, n), np.float32), pilot_z(ev.exp, ev.box, seed, pilot)])
    w = weights_for(metric)
    pb = _concat([ev(pz[i:i + B], scale, w) for i in range(0, len(pz), B)])
    score = badness(metric, pb.metrics)
    # (A coordinate the objective does not depend on, e.g. a spread around a zero centre, stays 0.)
    starts = [(np.sign(pb.grad[0]) * lim).astype(np.float32)]
    kinds = ["corner (sign of the gradient at the centre)"]
    for i in np.argsort(-score, kind="stable")[:B - 1]:
        starts.append(pb.z[i])
        kinds.append("centre" if i == 0 else f"pilot sample {i - 1}")
    chosen = len(starts)
    while len(starts) < B:  # more starts than pilot robots: the chosen ones' mirror images
        starts.append(-starts[(len(starts) - chosen) % chosen])
        kinds.append("mirrored start")
    return np.stack(starts), tuple(kinds), pb


def search(ev: Evaluator, metric: str, *, seed: int = 0, budget: int = 20, pilot: int = 63, scale: float = 1.0,
           learning_rate: float = 0.25, starts=None, patience: int = PATIENCE,
           on_iteration: Callable | None = None) -> Ascent:
    """Projected gradient ascent on `metric` over the box scaled by `scale` (see the module
    docstring).

    Args:
        ev: the compiled program (its batch size is the number of starts).
        budget: ascent evaluations of the batch of starts (>= 1; the first evaluates the starts,
            each later one follows one Adam step: budget 1 takes no step).
        pilot: Monte Carlo samples (ids 0..pilot-1 of `seed`) evaluated with the centre robot
            before the ascent to choose the starts (`pilot_starts`).
        learning_rate: Adam's step in box coordinates (0: the starts never move).
        starts: (k <= ev.size, n) box coordinates to start from instead of a pilot.
        patience: stop before the budget when the worst robot found has not become worse by more
            than IMPROVEMENT (relative) for this many iterations, or as soon as a robot fails
            (nothing ranks above a failure); 0: always run the whole budget.
        on_iteration: called with (iteration, worst score so far) after each evaluation.
    """
    t0 = time.perf_counter()
    seed = check_seed(seed)
    w = weights_for(metric)
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
        raise ValueError(f"budget {budget!r} must be an integer >= 1 (ascent evaluations)")
    if not (isinstance(learning_rate, (int, float)) and math.isfinite(learning_rate) and learning_rate >= 0):
        raise ValueError(f"learning rate {learning_rate!r} must be a finite number >= 0")
    if not (math.isfinite(scale) and 0 <= scale <= ev.box.max_scale):
        raise ValueError(f"box scale {scale!r} must lie in [0, {ev.box.max_scale:g}]")
    lim = ev.box.limits
    if starts is None:
        Z, kinds, pb = pilot_starts(ev, metric, seed=seed, pilot=pilot, scale=scale)
    else:
        Z = np.clip(np.asarray(starts, np.float32)[:ev.size], -lim, lim)
        kinds, pb = ("given",) * len(Z), None

    m1, m2 = np.zeros(Z.shape), np.zeros(Z.shape)
    zs, scores, values, statuses, rows = [], [], [], [], []
    bad_grads, record, since = 0, -np.inf, 0
    for it in range(budget):
        b = ev(Z, scale, w)
        zs.append(Z.copy())
        scores.append(badness(metric, b.metrics))
        values.append(np.asarray(b.metrics["max_abs_tilt_rad" if metric == FALLS else metric], np.float64))
        statuses.append(np.asarray(b.metrics["status"]))
        rows.append(b)
        best = float(np.max(scores))
        if on_iteration is not None:
            on_iteration(it, best)
        if best > record * (1 + IMPROVEMENT) or it == 0:
            record, since = best, 0
        else:
            since += 1
        if it == budget - 1 or (patience and (best == np.inf or since >= patience)):
            break
        g = b.grad.astype(np.float64)
        finite = np.all(np.isfinite(g), axis=1)
        bad_grads += int(np.sum(~finite))  # reported; such a start is not moved
        move = (finite & (np.asarray(b.metrics["status"]) == OK))[:, None]
        g = np.where(move, g, 0.0)
        m1 = ADAM_B1 * m1 + (1 - ADAM_B1) * g
        m2 = ADAM_B2 * m2 + (1 - ADAM_B2) * g * g
        k = it + 1
        step = learning_rate * (m1 / (1 - ADAM_B1**k)) / (np.sqrt(m2 / (1 - ADAM_B2**k)) + ADAM_EPS)
        Z = np.clip(Z + np.where(move, step, 0.0), -lim, lim).astype(np.float32)

    score = np.stack(scores)
    it, st = (int(i) for i in np.unravel_index(int(np.argmax(score)), score.shape))
    worst, worst_robot = ("ascent", (it, st)), _row(rows[it], st)
    if pb is not None:
        pscore = badness(metric, pb.metrics)
        i = int(np.argmax(pscore))
        if pscore[i] > score[it, st]:  # the ascent never made a pilot robot better than it was
            worst, worst_robot = ("pilot", i), _row(pb, i)
    return Ascent(metric, float(scale), np.stack(zs), score, np.stack(values), np.stack(statuses), pb, worst,
                  worst_robot, bad_grads, kinds, time.perf_counter() - t0)


# ------------------------------------------------------------------ robust stability margin
class MarginTest(NamedTuple):
    """One bisection test: the box scale and whether the worst robot found there stays up."""

    scale: float
    stays_up: bool
    detail: dict


class Margin(NamedTuple):
    """The bisection's result. margin: the largest scale tested at which the worst robot found
    stays up (lo); fails_at: the smallest scale at which one was found that does not (None: none
    up to the largest scale tested); tests in the order run."""

    margin: float
    fails_at: float | None
    tests: tuple


def bisect_margin(stays_up: Callable[[float], tuple], hi: float, *, steps: int, first: float = 1.0) -> Margin:
    """Bisection of the largest box scale in [0, hi] at which `stays_up(scale)` holds.

    `stays_up(scale)` returns (bool, detail dict). Scale `first` (the study's box) is tested
    first, then `hi` when `first` stays up, then `steps` halvings of the bracket. Scale 0 (the
    centre robot) is taken to stay up. The function is taken to be monotone (stays up below the
    margin, not above); a search that misses a failure makes it look larger, never smaller.
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"bisection steps {steps!r} must be an integer >= 0")
    if not (math.isfinite(hi) and hi > 0):
        raise ValueError(f"largest scale {hi!r} must be finite and > 0")
    tests = []

    def test(s):
        ok, detail = stays_up(float(s))
        tests.append(MarginTest(float(s), bool(ok), detail))
        return bool(ok)

    first = min(first, hi)
    lo, up = 0.0, None
    if test(first):
        lo = first
        if hi > first:
            if test(hi):
                return Margin(hi, None, tuple(tests))
            up = hi
    else:
        up = first
    if up is None:
        return Margin(lo, None, tuple(tests))
    for _ in range(steps):
        mid = 0.5 * (lo + up)
        if test(mid):
            lo = mid
        else:
            up = mid
    return Margin(lo, up, tuple(tests))


def fall_search(ev: Evaluator, starts, *, budget: int, learning_rate: float):
    """`stays_up(scale)` for `bisect_margin`: a fall search ("falls": ascend max |tilt|) in the box
    scaled by `scale`, from `starts` (box coordinates, e.g. the main search's last iterates)."""

    def stays_up(scale):
        a = search(ev, FALLS, budget=budget, scale=scale, learning_rate=learning_rate, starts=starts)
        m = a.worst_robot["metrics"]
        return int(m["status"]) == OK, {
            "status": int(m["status"]), "max_abs_tilt_rad": float(m["max_abs_tilt_rad"]),
            "z": a.worst_robot["z"].tolist(), "robots_evaluated": int(a.score.size),
        }

    return stays_up
