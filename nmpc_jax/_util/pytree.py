"""Frozen dataclasses as pytrees, their schema read from the class itself.

JAX rebuilds pytrees with tracers, batched leaves or placeholders as leaves (inside `jit`,
`vmap`, `tree_map`). A dataclass registered with `jax.tree_util.register_dataclass` is rebuilt
through its constructor, so a `__post_init__` that checks shapes would reject a stacked batch.
`frozen_pytree` rebuilds instances without calling `__init__`.

The leaves are the dataclass's fields in declaration order; a field declared with `static(...)`
is static metadata instead (hashable, part of the treedef, so a new value recompiles). A field
added to the class is therefore always carried through `jit`/`vmap`: there is no second list of
names to forget it in.

    @frozen_pytree
    @dataclasses.dataclass(frozen=True)
    class Controller:
        problem: TrackingProblem          # a leaf (itself a pytree)
        gain: float = 1.0                 # a leaf
        mode: str = static("implicit")    # static
"""

from __future__ import annotations

import dataclasses

import jax

_STATIC = "nmpc_jax.static"


def static(default=dataclasses.MISSING, **kwargs):
    """A dataclass field that `frozen_pytree` keeps as static metadata, not as a leaf."""
    metadata = {**kwargs.pop("metadata", {}), _STATIC: True}
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


def pytree_fields(cls) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(leaf field names, static field names) of a `frozen_pytree` class, in class order."""
    fields = dataclasses.fields(cls)
    data = tuple(f.name for f in fields if not f.metadata.get(_STATIC, False))
    meta = tuple(f.name for f in fields if f.metadata.get(_STATIC, False))
    return data, meta


def frozen_pytree(cls):
    """Register the frozen dataclass `cls` as a pytree (module docstring); returns `cls`."""
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):
        raise TypeError(f"frozen_pytree: {cls.__name__} must be a frozen dataclass")
    data_fields, meta_fields = pytree_fields(cls)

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
