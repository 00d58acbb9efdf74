"""Path-following metrics (spec §11), from recorded positions, the sample time and the path alone,
so that every controller (trajectory tracking included) is measured the same way.

Per run of K samples, t_k = k T_s, LF positions p_k: (K + 1, 2):
- cross-track error e_k = min_s ‖p_k − p_path(s)‖ [m] (`nmpc_jax.ocp.path.cross_track_error`);
  `cross_track_error_mean_after_30s_m` / `_max_after_30s_m` over the samples from
  t = settle_time (30 s) on, or over the last sample of a shorter run (as the `_after_30s`
  figures of `nmpc_jax.analysis.metrics`);
- progress s*_k (`nmpc_jax.ocp.path.progress`: the nearest point within [s*_{k−1} − 5 m,
  s*_{k−1} + 20 m], from the nearest point of the first 20 m);
- `completion_time_s`: the first t_k with s*_k ≥ S − 0.5 m (None if never);
- `along_track_speed_mean_mps`: S / completion time (None if not completed, or completed at
  t = 0);
- `lost`: e_k > 50 m for some k.
A non-finite position counts as an infinite cross-track error (so the run is lost) and leaves
s* where it was.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_number, require
from nmpc_jax.analysis.metrics import settle_index
from nmpc_jax.ocp.path import Path, cross_track_error, progress

COMPLETION_TOLERANCE = 0.5  # [m]: completed at s* ≥ S − this
LOST_DISTANCE = 50.0  # [m]: lost once the cross-track error exceeds this


def _records(path: Path, positions):
    """(e, s*): (K + 1,) each, for positions: (K + 1, 2)."""
    positions = jnp.asarray(positions, path.points.dtype)
    e = jax.vmap(lambda p: cross_track_error(path, p))(positions)
    return jnp.where(jnp.isfinite(e), e, jnp.inf), progress(path, positions)


_batch_records = jax.jit(jax.vmap(_records, in_axes=(None, 0)))  # (B, K + 1) each


def path_records(positions, path: Path):
    """(e, s*): the cross-track error [m] and the progress [m] of each sample (module
    docstring), numpy arrays (K + 1,) for positions: (K + 1, 2) [m]."""
    pos = np.asarray(positions, float)
    require(pos.ndim == 2 and pos.shape[-1] == 2 and pos.shape[0] >= 1, "positions",
            "must be an array (K + 1, 2)", pos.shape)  # fmt: skip
    e, s = _batch_records(path, jnp.asarray(pos[None]))
    return np.asarray(e[0]), np.asarray(s[0])


def path_metrics(positions, sample_time: float, path: Path, settle_time: float = 30.0) -> dict:
    """The metrics of the module docstring, JSON-ready (floats, ints, bools, None).

    positions: (K + 1, 2) [m] for one run, a dict of numbers; or (B, K + 1, 2) for a batch of
    runs on the same path, a dict of lists of B values (run b's metrics at index b)."""
    pos = np.asarray(positions, float)
    require(pos.ndim in (2, 3) and pos.shape[-1] == 2 and pos.shape[-2] >= 1, "positions",
            "must be an array (K + 1, 2) or (B, K + 1, 2)", pos.shape)  # fmt: skip
    require(is_number(sample_time) and sample_time > 0, "sample_time",
            "must be a finite number > 0 s", sample_time)  # fmt: skip
    require(is_number(settle_time) and settle_time >= 0, "settle_time",
            "must be a finite number ≥ 0 s", settle_time)  # fmt: skip
    batch = pos if pos.ndim == 3 else pos[None]
    samples = batch.shape[1]
    e, s = (np.asarray(a) for a in _batch_records(path, jnp.asarray(batch)))
    settle = settle_index(settle_time, sample_time, samples)
    S = float(path.length)
    done = s >= S - COMPLETION_TOLERANCE
    completion = [float(np.argmax(d) * sample_time) if d.any() else None for d in done]
    out = {
        "cross_track_error_mean_after_30s_m": [float(x) for x in e[:, settle:].mean(axis=1)],
        "cross_track_error_max_after_30s_m": [float(x) for x in e[:, settle:].max(axis=1)],
        "completion_time_s": completion,
        "along_track_speed_mean_mps": [S / t if t else None for t in completion],
        "lost": [bool(x) for x in np.any(e > LOST_DISTANCE, axis=1)],
    }
    return out if pos.ndim == 3 else {key: value[0] for key, value in out.items()}
