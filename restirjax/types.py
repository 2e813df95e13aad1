"""Pytree dataclasses: the one base every restirjax data type is built on.

Rule (MJX's): a field annotated ``jax.Array`` (or marked ``leaf()``) is a pytree leaf and flows through
jit as traced data; a field marked ``static()`` is hashable metadata that shapes the program (counts,
flags, names) and changing it recompiles.
"""
from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax

T = TypeVar("T")


def static(default: Any = dataclasses.MISSING, **kw):
    """A field that is static pytree metadata (hashable; part of the compiled program)."""
    md = {"static": True}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=md, **kw)
    return dataclasses.field(default=default, metadata=md, **kw)


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Freeze ``cls`` as a dataclass and register it as a JAX pytree (static fields as aux data)."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    cls.replace = replace
    return cls
