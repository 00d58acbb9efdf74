"""Checkpoints of experiments/tune.py's training loop: `TrainState` to and from an .npz file.

The file holds the leaves of the parameter, optimizer-state and best-parameter pytrees as
arrays ("params/0", …) and a JSON header ("meta": the step, the best loss, the history, the
loss-curve rows, the configuration's fingerprint, the wall time so far). It is written
atomically (`common.write_npz`), so a run killed at any moment leaves the last complete
checkpoint. `load` rebuilds the pytrees on the structure of a template (a fresh
`TrainState` of the same parameters and optimizer), with the template's dtypes.
"""

from __future__ import annotations

import json
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments import common


class TrainState(NamedTuple):
    """The training loop after `step` updates (what checkpoint.npz holds): the parameters
    and optimizer state to continue from, the best parameters so far and their loss, and
    the history, one (loss, gradient norm, wall time [s]) per step done."""

    step: int
    params: Any
    opt_state: Any
    best: Any
    best_loss: float
    history: tuple


def save(path, state: TrainState, rows: list, fprint: str, wall: float) -> None:
    """checkpoint.npz (atomic): the leaves of params, opt_state and best, and a JSON header."""
    arrays = {}
    for name in ("params", "opt_state", "best"):
        for i, leaf in enumerate(jax.tree_util.tree_leaves(getattr(state, name))):
            arrays[f"{name}/{i}"] = np.asarray(leaf)
    meta = dict(step=state.step, best_loss=state.best_loss, history=state.history, rows=rows,
                fingerprint=fprint, wall_s=wall)  # fmt: skip
    arrays["meta"] = np.asarray(json.dumps(common.jsonable(meta)))
    common.write_npz(path, **arrays)


def load(path, template: TrainState, fprint: str) -> tuple[TrainState, list, float]:
    """(state, rows, wall time so far) from checkpoint.npz, the pytrees rebuilt on the
    structure of `template`. Raises ValueError naming the file if it belongs to another
    configuration or does not fit the parameters."""
    with np.load(path, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    meta = json.loads(str(data["meta"]))
    if meta["fingerprint"] != fprint:
        raise ValueError(
            f"resume: {path} was written by another configuration (only steps, plots and "
            "track_runs may change when resuming); use a new hydra.run.dir, or resume=false"
        )
    trees = {}
    for name in ("params", "opt_state", "best"):
        leaves, treedef = jax.tree_util.tree_flatten(getattr(template, name))
        saved = [data.get(f"{name}/{i}") for i in range(len(leaves))]
        if any(a is None or a.shape != np.shape(b) for a, b in zip(saved, leaves)):
            raise ValueError(f"resume: {path}: {name} does not fit these parameters")
        trees[name] = treedef.unflatten(
            [jnp.asarray(a, dtype=jnp.result_type(b)) for a, b in zip(saved, leaves)]
        )
    best_loss = math.inf if meta["best_loss"] is None else float(meta["best_loss"])
    history = tuple(tuple(h) for h in meta["history"])
    state = TrainState(int(meta["step"]), trees["params"], trees["opt_state"], trees["best"],
                       best_loss, history)  # fmt: skip
    return state, meta["rows"], float(meta["wall_s"])
