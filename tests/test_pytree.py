"""`frozen_pytree`: the pytree schema is the dataclass itself (leaves in field order, `static`
fields in the treedef), rebuilt without running `__init__`."""

import dataclasses

import jax
import jax.numpy as jnp
import pytest

from nmpc_jax.extend import frozen_pytree, pytree_fields, static


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class Toy:
    a: jax.Array
    b: float = 2.0
    mode: str = static("x")
    c: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(2))

    def __post_init__(self):
        if jnp.ndim(self.a) != 0:  # a check a batch of leaves would fail
            raise ValueError("a: must be a scalar")


def test_leaves_are_the_fields_in_order_and_static_fields_the_treedef():
    toy = Toy(jnp.asarray(1.0), 3.0, "y", jnp.ones(2))
    leaves, treedef = jax.tree_util.tree_flatten(toy)
    assert [float(jnp.sum(x)) for x in leaves] == [1.0, 3.0, 2.0]  # a, b, c (not mode)
    assert pytree_fields(Toy) == (("a", "b", "c"), ("mode",))
    other = jax.tree_util.tree_flatten(dataclasses.replace(toy, mode="z"))[1]
    assert treedef != other  # a static field is part of the structure


def test_rebuilt_without_init_so_a_batch_passes():
    batch = jax.vmap(lambda a: Toy(a))(jnp.arange(3.0))  # stacked leaves: a has shape (3,)
    assert batch.a.shape == (3,) and batch.mode == "x"
    doubled = jax.tree_util.tree_map(lambda x: 2 * x, Toy(jnp.asarray(1.5)))
    assert float(doubled.a) == 3.0 and float(doubled.b) == 4.0


def test_only_frozen_dataclasses_are_accepted():
    class Plain:
        pass

    with pytest.raises(TypeError, match="Plain must be a frozen dataclass"):
        frozen_pytree(Plain)
    with pytest.raises(TypeError, match="Mutable must be a frozen dataclass"):
        frozen_pytree(dataclasses.make_dataclass("Mutable", [("a", float)]))
