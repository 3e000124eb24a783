"""Frozen dataclasses registered as JAX pytrees.

Every container in jaxdem (state, materials, contact laws, walls) is a frozen
dataclass whose array fields are pytree *leaves* -- so ``jax.grad``, ``vmap``
and ``jit`` see them -- and whose shape- or branch-fixing fields are *static*
(part of the tree structure, hashed into the compiled function).

    @pytree_dataclass
    class Hertz:
        clip_tensile: bool = static_field(default=False)   # fixes a branch
        ...
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax

T = TypeVar("T")


def static_field(**kwargs: Any) -> Any:
    """A dataclass field that is part of the pytree structure, not a leaf."""
    metadata = dict(kwargs.pop("metadata", {}))
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Make ``cls`` a frozen dataclass and register it as a pytree node."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    cls.replace = replace  # type: ignore[attr-defined]
    return cls
