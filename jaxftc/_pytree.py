"""Frozen dataclass pytrees: array fields are leaves, ``static_field`` fields are structure."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax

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
