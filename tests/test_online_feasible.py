"""The online current-aware trims' `feasible` flags (nmpc_jax/estimation/online_reference.py),
against an independent criterion: a stage is feasible exactly where its trim input holds the
trim (the craft's acceleration at (ν_i, n_i) vanishes), and projected where it does not (a
steady turn the craft cannot hold). And the window at sample k carries those flags in its
rows k … k + N, the rest of the ground reference's rows unchanged. The catamaran's projection
rule itself, by hand on thrusts at and around its limits."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import nmpc_jax as nj
from nmpc_jax.model.craft import acceleration, project_trim
from nmpc_jax.model.trim import TrimDiagnostics

TS = 0.2
N = 5
CURRENT = jnp.asarray([-0.1, 0.2, 0.0])


def test_feasible_flags_mark_the_trims_that_hold():
    v = nj.delfimx_v1()  # its weaker turn projects part of the paper's reference
    ground = nj.piecewise_reference(v, nj.paper_sections(), TS, N)
    stages = jax.jit(nj.current_aware_stages)(v, ground.eta, ground.nu, CURRENT)
    accel = jax.jit(jax.vmap(lambda nu, n: acceleration(v, nu, n)))(stages.nu, stages.n)
    residual = np.abs(np.asarray(accel)).max(axis=1)
    holds = residual < 1e-9
    feasible = np.asarray(stages.feasible)
    assert 0 < (~holds).sum() < holds.sum()  # both kinds of stage are there
    assert residual[~holds].min() > 1e-4  # and far apart
    np.testing.assert_array_equal(feasible, holds)

    # the window of a controller at k, where the flags change inside it
    k = int(np.flatnonzero(np.diff(feasible.astype(int)))[0]) - 2
    window = jax.jit(nj.current_aware_reference, static_argnums=3)
    aware, rows = window(v, ground, jnp.asarray(k), N, CURRENT)
    got = np.asarray(aware.feasible)
    assert not got[k : k + N + 1].all() and got[k : k + N + 1].any()
    np.testing.assert_array_equal(got[k : k + N + 1], feasible[k : k + N + 1])
    np.testing.assert_array_equal(np.asarray(rows.feasible), feasible[k : k + N + 1])
    outside = np.ones(got.size, bool)
    outside[k : k + N + 1] = False
    np.testing.assert_array_equal(got[outside], np.asarray(ground.feasible)[outside])


def test_the_catamaran_projection_by_hand():
    """`project_trim` of the catamaran from the trim thrusts: feasible iff no thrust is
    negative and |n_d| ≤ max(min(n_c, n_max − n_c) − ε, 0), the projected n_d clipped there."""
    v = nj.delfimx()
    e, k_T = float(v.eps), float(v.k_T)
    n_c = 40.0
    modes = [(n_c, 5.0), (n_c, n_c - 2 * e), (n_c, n_c - 0.5 * e), (n_c, -(n_c - 0.5 * e))]
    thrusts = [[k_T * (c + d) ** 2, k_T * (c - d) ** 2] for c, d in modes]
    thrusts += [[-1e-3, -1e-3], [-1e-3, k_T * 30.0**2]]  # reversed: n_c = 0 and n_d = 0; 15, −15
    diag = TrimDiagnostics(jnp.asarray(thrusts), jnp.zeros(len(thrusts)))
    n, feasible = project_trim(v, None, diag)
    np.testing.assert_array_equal(np.asarray(feasible), [True, True, False, False, False, False])
    want_c = [n_c] * 4 + [0.0, 15.0]
    limit = np.maximum(np.minimum(want_c, float(v.n_max) - np.asarray(want_c)) - e, 0.0)
    want_d = np.clip([d for _, d in modes] + [0.0, -15.0], -limit, limit)
    np.testing.assert_allclose(np.asarray(n), np.stack([want_c, want_d], axis=1), atol=1e-12)
