"""The sensor log: what a robot's firmware records every control period, as CSV or NPZ.

One row per control step k, at time t_k = k * control period: the readings the sensors gave at
the start of the step (before the controller ran) and the wheel torques the controller commanded
in that step. Ground truth (the simulator's state at t_k) is optional, in columns whose names
start with `true_`; `identify` never reads them. Column by column, with units:
docs/identification.md. No jax here: the command line reads and checks a log before any work.
"""

from __future__ import annotations

import csv
import io as _io
from pathlib import Path
from typing import NamedTuple

import numpy as np

from twsbr_jax.sim.columns import STATE_COLUMNS

# (column, unit): the columns every log must have, in file order.
REQUIRED_COLUMNS = (
    ("time", "s"),
    ("torque_right", "N m"),
    ("torque_left", "N m"),
    ("encoder_right", "counts"),
    ("encoder_left", "counts"),
    ("gyro_pitch", "rad/s"),
    ("gyro_yaw", "rad/s"),
    ("accel_x", "m/s^2"),
    ("accel_z", "m/s^2"),
)
REQUIRED = tuple(name for name, _ in REQUIRED_COLUMNS)
# The readings `identify` fits (in this order), and the optional ground truth.
READINGS = ("encoder_right", "encoder_left", "gyro_pitch", "gyro_yaw", "accel_x", "accel_z")
TRUTH_COLUMNS = tuple(f"true_{name}" for name in STATE_COLUMNS)


class LogError(ValueError):
    """A log that cannot be used: one line naming the column (exit status 2 on the command line)."""


class SensorLog(NamedTuple):
    """A log's columns as float64 arrays of one length n (rows); `truth` maps the `true_*`
    columns present (maybe none) to their arrays; `source` is the file it came from."""

    columns: dict
    truth: dict
    source: str

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    @property
    def rows(self) -> int:
        return len(self.columns["time"])

    @property
    def period(self) -> float:
        """The control period [s]: the (checked constant) spacing of `time`."""
        return float(np.mean(np.diff(self.time)))


def from_arrays(columns: dict, source: str = "<arrays>") -> SensorLog:
    """A checked `SensorLog` from named 1-D arrays (LogError naming the first bad column)."""
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise LogError(f"log {source}: missing column {missing[0]!r} (a log needs {list(REQUIRED)})")
    unknown = sorted(set(columns) - set(REQUIRED) - set(TRUTH_COLUMNS))
    if unknown:
        raise LogError(f"log {source}: unknown column {unknown[0]!r} (allowed: {list(REQUIRED) + list(TRUTH_COLUMNS)})")
    out = {}
    n = None
    for name in [*REQUIRED, *[c for c in TRUTH_COLUMNS if c in columns]]:
        try:
            v = np.asarray(columns[name], dtype=np.float64)
        except (TypeError, ValueError):
            raise LogError(f"log {source}: column {name!r} holds a value that is not a number") from None
        if v.ndim != 1:
            raise LogError(f"log {source}: column {name!r} must be one value per row, got shape {v.shape}")
        if n is None:
            n = len(v)
        elif len(v) != n:
            raise LogError(f"log {source}: column {name!r} has {len(v)} rows, 'time' has {n}")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise LogError(f"log {source}: column {name!r} is not finite ({v[bad[0]]!r}) at row {bad[0]}")
        out[name] = v
    if n < 3:
        raise LogError(f"log {source}: column 'time' has {n} rows; a log needs at least 3")
    t = out["time"]
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise LogError(f"log {source}: column 'time' is not increasing at row {i + 1} ({t[i]!r} then {t[i + 1]!r})")
    # One control period between rows: the replay steps the controller once per row. 1e-6 of a
    # period covers the rounding of times written with 10 significant digits (CSV) over 1e4 s.
    if np.max(np.abs(dt - dt.mean())) > 1e-6 * max(dt.mean(), 1e-12) + 1e-9 * np.max(np.abs(t)):
        i = int(np.argmax(np.abs(dt - dt.mean())))
        raise LogError(f"log {source}: column 'time' is not evenly spaced (step {dt[i]!r} s at row {i + 1}, mean "
                       f"{dt.mean()!r} s): a log has one row per control period")
    if abs(t[0]) > 1e-6 * dt.mean():
        raise LogError(f"log {source}: column 'time' must start at 0 (the replay's first step), got {t[0]!r}")
    for name in ("encoder_right", "encoder_left"):
        v = out[name]
        if np.any(v != np.round(v)):
            i = int(np.flatnonzero(v != np.round(v))[0])
            raise LogError(f"log {source}: column {name!r} must hold whole counts, got {v[i]!r} at row {i}")
    truth = {c: out.pop(c) for c in TRUTH_COLUMNS if c in out}
    return SensorLog(out, truth, source)


def check_units(log: SensorLog, gravity: float) -> None:
    """Readings in the SI units the log format states, as far as a log of a balancing robot shows
    them: the accelerometer's axis reading averages about g (the robot stays near upright; an
    accelerometer in g would average 1). LogError naming the column otherwise."""
    mean = float(np.mean(log.columns["accel_z"]))
    if not 0.5 * gravity <= mean <= 1.5 * gravity:
        raise LogError(f"log {log.source}: column 'accel_z' averages {mean:.4g}, not about g = {gravity:g} m/s^2 "
                       "for a robot that balances: is it in other units (g) or the wrong axis?")


def read_log(path) -> SensorLog:
    """A log file: CSV (a header row of column names, then one row per control step; lines
    starting with '#' are comments) or NPZ (one array per column). LogError naming the file or
    the column when it cannot be used."""
    p = Path(path)
    if not p.exists():
        raise LogError(f"log {str(p)!r} does not exist")
    if p.is_dir():
        raise LogError(f"log {str(p)!r} is a directory, not a file")
    if p.suffix == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                cols = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            raise LogError(f"log {str(p)!r} is not a readable NPZ file: {e}") from None
        return from_arrays(cols, repr(str(p)))
    if p.suffix != ".csv":
        raise LogError(f"log {str(p)!r} must be a .csv or .npz file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise LogError(f"log {str(p)!r} cannot be read as UTF-8 text: {e}") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise LogError(f"log {str(p)!r} is empty (no header row)")
    rows = list(csv.reader(lines))
    header = [h.strip() for h in rows[0]]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise LogError(f"log {str(p)!r}: column {dup[0]!r} appears twice in the header")
    cols = {h: [] for h in header}
    for i, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise LogError(f"log {str(p)!r}: data row {i} has {len(row)} values, the header {len(header)} columns")
        for h, v in zip(header, row):
            try:
                cols[h].append(float(v))
            except ValueError:
                raise LogError(f"log {str(p)!r}: column {h!r} holds {v.strip()!r} at row {i}, not a number") from None
    return from_arrays(cols, repr(str(p)))


def csv_bytes(log: SensorLog) -> bytes:
    """The log as CSV: a comment line of units, the header, one row per step (times and
    readings with 10 significant digits: float32 readings are exact at 9)."""
    buf = _io.StringIO()
    names = [*REQUIRED, *log.truth]
    units = dict(REQUIRED_COLUMNS)
    buf.write("# units: " + ", ".join(f"{n} [{units[n] if n in units else _truth_unit(n)}]" for n in names) + "\n")
    buf.write(",".join(names) + "\n")
    data = np.column_stack([log.columns[n] if n in log.columns else log.truth[n] for n in names])
    for row in data:
        buf.write(",".join(f"{v:.10g}" for v in row) + "\n")
    return buf.getvalue().encode()


def _truth_unit(name: str) -> str:
    state = name[len("true_"):]
    return {"X": "m", "Y": "m", "s": "m", "theta": "rad", "alpha": "rad", "omega": "rad/s", "v": "m/s",
            "alpha_dot": "rad/s"}[state]


def from_simulation(trajectory: dict, readings: dict, truth: bool = True) -> SensorLog:
    """The log of a simulated run recorded at every control step: `trajectory` from
    `sim.simulate.trajectory_arrays` (save_every = 1), `readings` the raw readings of steps
    0 .. n-1 (`model.sensors.RawReadings` fields as arrays). Row k: time t_k, the readings of
    step k, the torques commanded in step k (`trajectory['torque'][k + 1]`: the command that
    step k's record holds), and with `truth` the true state at t_k."""
    n = len(readings["gyro_pitch"])
    cols = {
        "time": trajectory["t"][:n],
        "torque_right": trajectory["torque"][1:n + 1, 0],
        "torque_left": trajectory["torque"][1:n + 1, 1],
        "encoder_right": readings["counts_right"],
        "encoder_left": readings["counts_left"],
        **{k: readings[k] for k in ("gyro_pitch", "gyro_yaw", "accel_x", "accel_z")},
    }
    if truth:
        cols.update({f"true_{c}": trajectory["state"][:n, i] for i, c in enumerate(STATE_COLUMNS)})
    return from_arrays(cols, "<simulation>")
