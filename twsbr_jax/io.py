"""Atomic file output: a result file is either absent or complete, never half-written."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


def write_atomic(path, write) -> None:
    """Write a file through `write(binary_file)` so that it appears complete or not at all."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        # JSON has no NaN/inf: say so explicitly rather than write invalid JSON.
        return v if np.isfinite(v) else None
    return x


def write_json_atomic(path, obj) -> None:
    data = json.dumps(_jsonable(obj), indent=2, allow_nan=False).encode()
    write_atomic(path, lambda f: f.write(data))


def write_npz_atomic(path, **arrays) -> None:
    write_atomic(path, lambda f: np.savez(f, **arrays))
