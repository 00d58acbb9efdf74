"""Batched closed loops: many runs of `nmpc_jax.sim.closed_loop` as one vmapped, jitted program,
in chunks of bounded size, optionally sharded over several devices.

Batching convention. Each of the inputs (controller, plant, ref, s0, keys, and the optional
sensors and estimator) is either *shared* by every run or *batched* (one value per run, B
runs):

- `stack_pytrees([tree_0, …, tree_{B−1}])` batches a list of pytrees of the same structure
  (e.g. B `Plant`s with different currents, B `NMPC`s with scaled weights or different
  `problem.active_horizon`). Leaves equal in every tree stay shared (one copy, as given);
  the others are stacked along a new leading axis B. The result is a `Batched`, not an
  object of the trees' type: a `Plant` with a (B, 3) current could not be built (its
  validation wants (3,)), so the trees are rebuilt only inside the vmapped function.
- `broadcast(tree)`, or simply the plain pytree, is shared by all runs (controller, plant and
  ref given as plain objects are shared).
- s0: a (B, 8) array (one initial state per run) or an (8,) array (shared).
- keys: a (B, 2) uint32 array (`jax.random.split(key, B)`), a (B,) array of typed keys, a
  single key (shared), or None (`PRNGKey(0)` for every run, as `closed_loop`).

Every batched input must have the same B. `batched_closed_loop` splits the B runs into chunks
of `chunk_size`, pads the last chunk by repeating its last run (the padding is dropped from
the result), and calls one jitted `vmap` of `closed_loop`'s core per chunk, so it compiles
once per (structure, chunk length, steps, vectorize, devices). Each run's solver stops when
its own solve converges (vmap of a `lax.while_loop`), so run k of the batch is the run
`closed_loop(controller_k, plant_k, ref_k, s0[k], keys[k], steps)` would give, to rounding:
vmap orders a few floating-point sums differently (~1e-13 at the first step). Where the
solver stops early (the paper's |ΔJ̄| < 1e-2), such a difference can flip a stop decision
and the closed loops then part (see tests/test_batch.py); with converged solves they agree.

With `devices`, each chunk is padded to a multiple of the device count, its batched leaves
are placed with `NamedSharding(Mesh(devices, ("batch",)), PartitionSpec("batch"))` and the
shared ones replicated (`jax.device_put`), and the vmapped loop runs under `jax.shard_map`:
every device simulates its own runs, without synchronising the solver loops across devices.

Example (B runs with different currents and initial states):

    plants = stack_pytrees([nj.Plant(vehicle, current=c) for c in currents])
    traj = batched_closed_loop(nmpc, plants, ref, s0s, steps=300, chunk_size=64)
    traj.state.shape  # (B, 301, 8), numpy
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_int, require
from nmpc_jax.sim.closed_loop import (
    Trajectory,
    check_sensors,
    check_stop_error,
    check_task,
    closed_loop_unchecked,
    controller_sample_time,
    resolve_steps,
)

BATCH_AXIS = "batch"


@dataclasses.dataclass(frozen=True)
class Batched:
    """A pytree split into shared and batched leaves (build it with `stack_pytrees` or
    `broadcast`). treedef: the structure of one run's tree; leaves: the flat leaves, a batched
    one with a leading axis `size`; batched: (bool, …) which leaves are batched; size: B, or
    None when nothing is batched; example: one run's tree (the first), for static facts such
    as `controller.problem.horizon`."""

    treedef: Any
    leaves: tuple
    batched: tuple
    size: int | None
    example: Any

    def run(self, k: int):
        """The tree of run k (batched leaves indexed at k)."""
        leaves = [a[k] if b else a for a, b in zip(self.leaves, self.batched)]
        return jax.tree_util.tree_unflatten(self.treedef, leaves)


def _same_leaf(a, b) -> bool:
    if a is b:
        return True
    if isinstance(a, jax.core.Tracer) or isinstance(b, jax.core.Tracer):
        return False
    if type(a) is not type(b) and not (isinstance(a, jax.Array) and isinstance(b, jax.Array)):
        return False
    a_arr, b_arr = np.asarray(a), np.asarray(b)
    return (
        a_arr.shape == b_arr.shape and a_arr.dtype == b_arr.dtype and np.array_equal(a_arr, b_arr)
    )


def stack_pytrees(trees: Sequence[Any]) -> Batched:
    """One pytree per run → a `Batched` of B = len(trees) runs.

    All trees must have the same structure (static fields included, e.g. the same `horizon`).
    Leaves equal in all trees stay shared (the first tree's leaf, as it is); the others are
    stacked with `jnp.stack` (varying Python scalars become arrays of jax's default dtype).
    """
    trees = list(trees)
    if not trees:
        raise ValueError("trees: need at least one pytree to stack, got an empty list")
    flat = [jax.tree_util.tree_flatten(t) for t in trees]
    treedef = flat[0][1]
    for i, (_, td) in enumerate(flat[1:], start=1):
        if td != treedef:
            raise ValueError(
                f"trees[{i}]: its structure differs from trees[0] (static fields or None "
                f"leaves differ):\n  {td}\nvs\n  {treedef}"
            )
    columns = list(zip(*(leaves for leaves, _ in flat)))
    leaves, batched = [], []
    for column in columns:
        if all(_same_leaf(column[0], c) for c in column[1:]):
            leaves.append(column[0])
            batched.append(False)
        else:
            leaves.append(jnp.stack([jnp.asarray(c) for c in column]))
            batched.append(True)
    size = len(trees) if any(batched) else None
    return Batched(treedef, tuple(leaves), tuple(batched), size, trees[0])


def broadcast(tree) -> Batched:
    """A pytree shared by every run of the batch (the same as passing it plainly)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return Batched(treedef, tuple(leaves), (False,) * len(leaves), None, tree)


def _array_arg(name: str, value, single_ndim: int) -> Batched:
    """s0 / raw keys: batched when ndim = single_ndim + 1, shared when ndim = single_ndim."""
    if isinstance(value, Batched):
        return value
    arr = jnp.asarray(value)
    if arr.ndim == single_ndim + 1:
        return Batched(jax.tree_util.tree_structure(0), (arr,), (True,), arr.shape[0], arr[0])
    if arr.ndim == single_ndim:
        return broadcast(arr)
    raise ValueError(
        f"{name}: expected an array with {single_ndim + 1} axes (a leading axis B, one entry "
        f"per run) or {single_ndim} (shared by all runs), got shape {arr.shape}"
    )


def _as_batched(name: str, value) -> Batched:
    return value if isinstance(value, Batched) else broadcast(value)


@dataclasses.dataclass(frozen=True)
class _Spec:
    """The static part of a batched call: per argument its treedef and batched mask."""

    args: tuple  # ((treedef, batched mask), …): controller, plant, ref, s0, key, sensors,
    # estimator
    key_impl: str | None  # typed keys: their impl, the key data travels as uint32


def _assemble(spec: _Spec, shared, batched):
    trees = []
    for (treedef, mask), sh, ba in zip(spec.args, shared, batched):
        it_s, it_b = iter(sh), iter(ba)
        leaves = [next(it_b) if m else next(it_s) for m in mask]
        trees.append(jax.tree_util.tree_unflatten(treedef, leaves))
    return trees


@functools.partial(jax.jit, static_argnames=("spec", "steps", "vectorize", "mesh"))
def _run_chunk(
    spec: _Spec,
    shared,
    batched,
    sample_time,
    steps: int,
    vectorize=None,
    mesh=None,
    stop_error=None,
) -> Trajectory:
    """`closed_loop_unchecked` over the batched leaves (leading axis: the chunk): a vmap, or a
    `lax.map` over groups of `vectorize` vmapped runs; with a mesh, each device runs its own
    slice of the chunk (`shard_map`), so its while loops never wait for another device's."""

    def local(replicated, batched):
        shared, sample_time, stop_error = replicated

        def one(batched_one):
            controller, plant, ref, s0, key, sensors, estimator = _assemble(
                spec, shared, batched_one
            )
            if spec.key_impl is not None:
                key = jax.random.wrap_key_data(key, impl=spec.key_impl)
            ts = controller_sample_time(controller) if sample_time is None else sample_time
            return closed_loop_unchecked(
                controller, plant, ref, s0, key, steps, ts, stop_error, sensors, estimator
            )

        size = jax.tree_util.tree_leaves(batched)[0].shape[0]
        if vectorize is None or vectorize >= size:
            return jax.vmap(one)(batched)
        if vectorize == 1:
            return jax.lax.map(one, batched)
        return jax.lax.map(one, batched, batch_size=vectorize)

    if mesh is None:
        return local((shared, sample_time, stop_error), batched)
    spec_b = jax.sharding.PartitionSpec(BATCH_AXIS)
    mapped = jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(jax.sharding.PartitionSpec(), spec_b),
        out_specs=spec_b,
        check_vma=False,
    )
    return mapped((shared, sample_time, stop_error), batched)


def check_batch_arguments(chunk_size=None, devices=None, vectorize=None, stop_error=None):
    """`batched_closed_loop`'s own options, ValueError naming the first bad one: chunk_size and
    vectorize None or an integer ≥ 1; devices None, "all" or a non-empty list of devices;
    stop_error None or a position error > 0 m. Returns stop_error as a float (or None)."""
    for key, value in (("chunk_size", chunk_size), ("vectorize", vectorize)):
        ok = value is None or (is_int(value) and value >= 1)
        require(ok, key, "must be an integer ≥ 1 or None", value)
    if isinstance(devices, str) or devices is None:
        ok = devices in (None, "all")
    else:
        ok = len(list(devices)) > 0
    require(ok, "devices", "expected None, 'all' or a non-empty list of devices", devices)
    return check_stop_error(stop_error)


def _resolve_devices(devices):
    if devices is None:
        return None
    return list(jax.devices()) if devices == "all" else list(devices)


def batched_closed_loop(
    controller,
    plant,
    ref,
    s0,
    keys=None,
    *,
    steps: int | None = None,
    sample_time=None,
    chunk_size: int | None = None,
    devices=None,
    progress: Callable[[int, int, float], None] | None = None,
    output: str = "numpy",
    vectorize: int | None = None,
    stop_error: float | None = None,
    sensors=None,
    estimator=None,
) -> Trajectory:
    """Run B closed loops (see the module docstring for which inputs are batched).

    controller, plant, ref: plain pytrees (shared) or `Batched` (`stack_pytrees`); s0: (B, 8)
    or (8,); keys: (B, 2) / (B,) typed / one key / None. steps: samples per run (default: all
    the reference allows, as `closed_loop`); sample_time: default the controller problem's.
    chunk_size: runs per jitted call (default: all B at once); the last chunk is padded.
    devices: None (the default device), "all" (`jax.devices()`) or a list of devices: each
    chunk's batch axis is sharded over a 1-D mesh ("batch") of them, the chunk padded to a
    multiple of their number; shared leaves are replicated. progress: called as
    progress(done, total, seconds) after each chunk (runs finished, B, wall time since the
    call started). output: "numpy" (default; each chunk is copied to host memory, so device
    memory holds one chunk) or "jax" (device arrays; with one unpadded chunk they keep their
    batch sharding). vectorize: None (default) vmaps all the runs of a chunk (of a device's
    share of it) together: the batched solver loops run until the slowest run of the batch
    has converged, the others idle (masked). An integer k runs groups of k vmapped runs one
    after another (`lax.map`; k = 1: one run at a time, each at its own pace), which is
    faster on a CPU, where vmap gains little. The numbers do not depend on it (to rounding).
    stop_error: None (default) or a position error [m] beyond which a run stops: its solves
    are skipped and its plant held from then on (`nmpc_jax.sim.closed_loop`'s stop rule), so a
    lost run no longer holds its vmapped group in the solver loops.
    sensors, estimator: as in `closed_loop` (None, None by default), plain (shared by every
    run) or `Batched` (e.g. a `stack_pytrees` of filters with different initial guesses); the
    Trajectory then has the estimator's records, each with the leading axis B.

    Returns a `Trajectory` whose every leaf has a leading axis B (run k at index k).
    """
    if output not in ("numpy", "jax"):
        raise ValueError(f"output: unknown option {output!r}; allowed: ['numpy', 'jax']")
    args = [
        _as_batched("controller", controller),
        _as_batched("plant", plant),
        _as_batched("ref", ref),
        _array_arg("s0", s0, 1),
    ]
    key_impl = None
    if keys is None:
        keys = jax.random.PRNGKey(0)
    if not isinstance(keys, Batched) and jnp.issubdtype(
        jnp.asarray(keys).dtype, jax.dtypes.prng_key
    ):
        # typed keys travel as their uint32 data (B, 2) and are wrapped again per run
        key_impl = str(jax.random.key_impl(keys))
        keys = jax.random.key_data(keys)
    key_arg = _array_arg("keys", keys, 1)
    args.append(key_arg)
    args += [_as_batched("sensors", sensors), _as_batched("estimator", estimator)]
    names = ("controller", "plant", "ref", "s0", "keys", "sensors", "estimator")
    sizes = {n: a.size for n, a in zip(names, args) if a.size is not None}
    if not sizes:
        raise ValueError(
            "batched_closed_loop: nothing is batched; pass s0 of shape (B, 8), keys of shape "
            "(B, 2) or a `stack_pytrees(...)` controller, plant or ref"
        )
    if len(set(sizes.values())) > 1:
        raise ValueError(f"batch sizes differ between the inputs: {sizes}")
    total = next(iter(sizes.values()))
    for name, a in zip(names, args):
        for leaf, b in zip(a.leaves, a.batched):
            if b and np.shape(leaf)[:1] != (total,):
                raise ValueError(
                    f"{name}: a batched leaf has shape {np.shape(leaf)}, expected leading axis "
                    f"{total}"
                )

    example_ctrl, example_ref = args[0].example, args[2].example
    check_task(example_ctrl, example_ref)
    check_sensors(example_ctrl, args[5].example, args[6].example, example_ref)
    steps = resolve_steps(example_ctrl, example_ref, steps)
    stop_error = check_batch_arguments(chunk_size, devices, vectorize, stop_error)
    vectorize = None if vectorize is None else int(vectorize)
    chunk_size = total if chunk_size is None else min(int(chunk_size), total)
    devices = _resolve_devices(devices)
    n_dev = 1 if devices is None else len(devices)
    length = n_dev * math.ceil(chunk_size / n_dev)  # padded chunk length, the same for all

    spec = _Spec(tuple((a.treedef, a.batched) for a in args), key_impl)
    shared = tuple([leaf for leaf, b in zip(a.leaves, a.batched) if not b] for a in args)
    # batched leaves live on the host; one chunk at a time goes to the device(s)
    host = tuple([np.asarray(leaf) for leaf, b in zip(a.leaves, a.batched) if b] for a in args)

    put_batch = put_shared = mesh = None
    if devices is not None:
        mesh = jax.sharding.Mesh(np.asarray(devices), (BATCH_AXIS,))
        batch_sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(BATCH_AXIS))
        replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
        put_batch = functools.partial(jax.device_put, device=batch_sharding)

        def put_shared(leaf):
            if isinstance(leaf, (jax.Array, np.ndarray)):
                return jax.device_put(leaf, replicated)
            return leaf  # Python scalars stay weakly typed

        shared = jax.tree_util.tree_map(put_shared, shared)
        if sample_time is not None and isinstance(sample_time, (jax.Array, np.ndarray)):
            sample_time = put_shared(sample_time)

    start_time = time.perf_counter()
    pieces = []
    for start in range(0, total, chunk_size):
        stop = min(start + chunk_size, total)
        pad = length - (stop - start)

        def take(a, start=start, stop=stop, pad=pad):
            part = a[start:stop]
            if pad:
                part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
            return part if put_batch is None else put_batch(part)

        chunk = jax.tree_util.tree_map(take, host)
        out = _run_chunk(spec, shared, chunk, sample_time, steps, vectorize, mesh, stop_error)
        n_real = stop - start
        if output == "numpy":
            out = jax.tree_util.tree_map(lambda a, n=n_real: np.asarray(a)[:n], out)
        else:
            out = jax.block_until_ready(out)
            if pad:
                out = jax.tree_util.tree_map(lambda a, n=n_real: a[:n], out)
        pieces.append(out)
        if progress is not None:
            progress(stop, total, time.perf_counter() - start_time)
    if len(pieces) == 1:
        return pieces[0]
    cat = np.concatenate if output == "numpy" else jnp.concatenate
    return jax.tree_util.tree_map(lambda *a: cat(a, axis=0), *pieces)
