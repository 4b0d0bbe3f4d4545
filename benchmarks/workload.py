"""The benchmark's work, built once for every implementation.

The full simulator on the figure-eight scenario: the `paper` preset with motor friction
(1e-3 N m s/rad) and a torque limit (20 N m per motor, so the saturation is evaluated), a
sinusoidal generalized disturbance, the underactuated paper controller (sat switching, lean
feed-forward) on the nominal model, RK4 at dt = 1 ms, streaming metrics. Each robot's plant is
the preset with every field scaled by an independent factor in [0.9, 1.1] (a Monte Carlo batch).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec as P

import twsbr_jax as tw
from twsbr_jax.model import hardware as hwm
from twsbr_jax.montecarlo.programs import ROBOT_BLOCK, map_robots
from twsbr_jax.scenarios.disturbances import NAMED
from twsbr_jax.sim.scan import rollout
from twsbr_jax.sim.setup import RolloutConfig, SetupData, cast_floats, initial_state

DT = 1e-3
FRICTION = 1e-3
TORQUE_LIMIT = 20.0


class Work(NamedTuple):
    cfg: RolloutConfig
    plants: object  # batched Params (numpy leaves, float64)
    cp: object  # ControllerParams (python floats)
    reference: object
    disturbance: object
    hardware: object = None  # HardwareData (robot and controller alike), or None: ideal

    def data(self, dtype) -> SetupData:
        """The centre robot's SetupData in `dtype` (its plant is replaced by each robot's)."""
        cp, ref, dist = cast_floats((self.cp, self.reference, self.disturbance), dtype)
        x0 = initial_state(self.cfg, cp.nominal, ref, 0.0, dtype)
        hw = None if self.hardware is None else cast_floats(self.hardware, dtype)
        return SetupData(cp.nominal, cp.nominal, cp, ref, dist, x0, hardware=hw, hardware_nominal=hw)


def make_work(batch: int, steps: int, seed: int = 0, checkpoint: int = 1, hardware=None) -> Work:
    """`steps` integration steps of `batch` robots; hardware: a `model.hardware.Hardware` (e.g.
    the paper robot's realistic profile: its controller then runs once per control period, so
    `steps` must be a multiple of its integration steps per period), or None: the ideal robot."""
    p = tw.Params.paper(motor_friction=FRICTION, torque_limit=TORQUE_LIMIT)
    ccfg, cp = tw.make_controller(p)
    rng = np.random.default_rng(seed)
    leaves = {n: float(getattr(p, n)) * (1 + 0.1 * rng.uniform(-1, 1, batch)) for n in tw.field_names()}
    leaves["torque_limit"] = np.full(batch, TORQUE_LIMIT)
    plants = tw.unchecked(**leaves, body_reaction=True)
    ref = tw.Figure8(amplitude=1.0, period=20.0)
    if hardware is None:
        cfg = RolloutConfig(steps=steps, dt=DT, controller=ccfg, checkpoint=checkpoint)
        return Work(cfg, plants, cp, ref, NAMED["sine"])
    sub = hwm.substeps_for(hardware.control_rate, DT, 1)
    if steps % sub:
        raise ValueError(f"steps={steps} is not a whole number of control periods ({sub} integration steps)")
    hwc = hardware.config(hwm.delay_slots(hardware.delay, DT * sub, DT))
    cfg = RolloutConfig(steps=steps // sub, dt=DT, substeps=sub, controller=ccfg, checkpoint=checkpoint, hardware=hwc)
    return Work(cfg, plants, cp, ref, NAMED["sine"], hardware.data())


def device_count() -> int:
    return len(jax.devices())


def chunk_for(batch: int, n_dev: int, chunk: int = ROBOT_BLOCK) -> tuple[int, int]:
    """(per-device block, padded batch): the batch padded to n_dev * block multiples."""
    per_dev = -(-batch // n_dev)
    c = min(chunk, per_dev)
    per_dev = -(-per_dev // c) * c
    return c, per_dev * n_dev


def jax_forward(work: Work, dtype, n_dev: int | None = None, chunk: int = ROBOT_BLOCK):
    """(fn, args): fn(plants) -> (max position error, status) per robot, jitted; the batch
    split over `n_dev` host devices (shard_map) and, on each, into blocks of `chunk` robots
    (`montecarlo.programs.map_robots`, as the Monte Carlo sweep runs them)."""
    n_dev = device_count() if n_dev is None else n_dev
    cfg, data = work.cfg, work.data(dtype)
    batch = work.plants.body_mass.shape[0]
    c, padded = chunk_for(batch, n_dev, chunk)

    def one(pl):
        final, _ = rollout(cfg, data._replace(plant=pl))
        return final.metrics.max_position_error, final.status

    def local(pls):
        return map_robots(one, pls, block=c)

    if n_dev > 1:
        mesh = Mesh(np.array(jax.devices()[:n_dev]), ("d",))
        fn = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=P("d"), out_specs=P("d"), check_vma=False))
    else:
        fn = jax.jit(local)
    pad = padded - batch
    plants = jax.tree.map(lambda a: jnp.asarray(np.concatenate([a, a[:pad]]) if pad else a, dtype), work.plants)
    return fn, (plants,)


def tuning_loss(work: Work, dtype):
    """(loss(gains), gains): the mean over robots of the mean squared position error plus a
    small effort term, a function of the controller gains (what the tuner differentiates)."""
    cfg, data = work.cfg, work.data(dtype)
    plants = cast_floats(work.plants, dtype)

    def loss(gains):
        cpg = data.controller._replace(gains=gains)

        def one(pl):
            final, _ = rollout(cfg, data._replace(plant=pl, controller=cpg))
            m = final.metrics
            return m.sum_sq_position_error / cfg.steps + 1e-6 * m.sum_sq_effort / cfg.steps

        return jnp.mean(jax.vmap(one)(plants))

    return loss, data.controller.gains


def memory_bytes(compiled) -> float:
    """Peak temporary memory of a compiled program (XLA's own accounting), in bytes."""
    ma = compiled.memory_analysis()
    if ma is None:
        return math.nan
    return float(ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)
