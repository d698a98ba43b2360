"""Frozen dataclass pytrees: array fields are leaves, ``static_field`` fields are structure;
:func:`host_leaf` makes a leaf of a host value without compiling anything."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

T = TypeVar("T")


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Make ``cls`` a frozen dataclass registered as a JAX pytree.

    Fields declared with :func:`static_field` are metadata (hashed, part of the tree
    structure, never traced); all other fields are leaves (arrays that vmap/differentiate).
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def static_field(**kwargs: Any) -> Any:
    """A dataclass field that is static (not a pytree leaf)."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


def replace(obj: T, **changes: Any) -> T:
    """``dataclasses.replace`` for pytree dataclasses."""
    return dataclasses.replace(obj, **changes)


def host_leaf(x: Any, dtype: Any = None) -> jax.Array:
    """``jnp.asarray(x, dtype)`` for a host value (a NumPy array, a list, a Python or NumPy
    number): the same array (dtype, weak type, device) placed with ``jax.device_put``,
    without the one-operation program per shape and dtype that ``jnp.asarray`` of a host
    value compiles outside a trace (JAX 0.10's ``lax.stage``: 5-30 ms to compile, 3-10 ms to
    load from the compilation cache, a dozen per scenario build). Inside a trace it gives the
    same program. A JAX array or tracer goes to ``jnp.asarray``."""
    if isinstance(x, (jax.Array, jax.core.Tracer)):
        return jnp.asarray(x, dtype)
    if dtype is not None or isinstance(x, (list, tuple)):
        x = np.asarray(x, dtype=dtype)
    return jax.device_put(x)
