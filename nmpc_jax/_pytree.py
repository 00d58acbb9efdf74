"""Registering frozen dataclasses as pytrees without re-running their validation.

JAX rebuilds pytrees with tracers, batched leaves or placeholders as leaves (inside `jit`,
`vmap`, `tree_map`). A dataclass registered with `jax.tree_util.register_dataclass` is rebuilt
through its constructor, so a `__post_init__` that checks shapes would reject a stacked batch.
`register_frozen` rebuilds instances without calling `__init__`.
"""

from __future__ import annotations

import jax


def register_frozen(cls, data_fields: tuple[str, ...], meta_fields: tuple[str, ...] = ()):
    """Register `cls` with `data_fields` as leaves and `meta_fields` as static (hashable)."""

    def flatten(obj):
        return tuple(getattr(obj, f) for f in data_fields), tuple(
            getattr(obj, f) for f in meta_fields
        )

    def unflatten(meta, data):
        obj = object.__new__(cls)
        for name, value in zip(data_fields, data):
            object.__setattr__(obj, name, value)
        for name, value in zip(meta_fields, meta):
            object.__setattr__(obj, name, value)
        return obj

    jax.tree_util.register_pytree_node(cls, flatten, unflatten)
    return cls
