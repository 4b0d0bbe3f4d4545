"""Registering frozen dataclasses as pytrees whose unflatten skips `__init__`.

Params and Gains validate their values on construction. JAX rebuilds pytrees inside `jit`,
`vmap` and `tree.map` with tracers, batched arrays or placeholder objects as leaves, so the
rebuild must not run that validation: unflatten sets the fields directly.
"""

from __future__ import annotations

import dataclasses

import jax


def register_validated_dataclass(cls, static: tuple[str, ...] = ()):
    """Register `cls` (a frozen dataclass) with every field but `static` as a leaf."""
    leaves = tuple(f.name for f in dataclasses.fields(cls) if f.name not in static)

    def flatten_with_keys(obj):
        children = tuple((jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in leaves)
        return children, tuple(getattr(obj, n) for n in static)

    def flatten(obj):
        return tuple(getattr(obj, n) for n in leaves), tuple(getattr(obj, n) for n in static)

    def unflatten(meta, children):
        obj = object.__new__(cls)
        for n, c in zip(leaves, children):
            object.__setattr__(obj, n, c)
        for n, m in zip(static, meta):
            object.__setattr__(obj, n, m)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    return cls


def build_unchecked(cls, **fields):
    """An instance of dataclass `cls` built without running `__init__` (no validation)."""
    obj = object.__new__(cls)
    for f in dataclasses.fields(cls):
        val = fields.get(f.name, f.default)
        if val is dataclasses.MISSING:
            raise ValueError(f"missing {cls.__name__} field {f.name!r}")
        object.__setattr__(obj, f.name, val)
    return obj


def is_concrete(x) -> bool:
    """False for tracers: values only known inside a transformation are not validated."""
    return not isinstance(x, jax.core.Tracer)
