"""The Otter's validity rule (`Otter.invalid_commands`, read through the `craft` dispatcher):
both of its propellers reverse, so a command with either or both propellers astern, down to
n_min, is valid, and only a propeller outside [n_min, n_max] makes it invalid (the
catamaran's rule |n_d| > n_c would call the reverse commands invalid)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import nmpc_jax as nj
from nmpc_jax.model.craft import invalid_commands


def test_a_legal_reverse_command_is_valid():
    p = nj.otter()
    lo, hi = float(p.n_min), float(p.n_max)
    assert lo < 0 < hi
    valid = [[lo, lo], [0.5 * lo, 0.25 * lo], [lo, hi], [hi, lo], [-1.0, 2.0], [hi, hi]]
    invalid = [[lo - 1e-6, 0.0], [0.0, lo - 1e-6], [hi + 1e-6, 0.0], [0.0, hi + 1e-6]]
    got = np.asarray(invalid_commands(p, jnp.asarray(valid + invalid)))
    np.testing.assert_array_equal(got, [False] * len(valid) + [True] * len(invalid))
    # the catamaran's rule, for contrast: every reverse command above breaks it
    modes = np.asarray(valid[:2])
    assert np.all(np.abs(modes[:, 1]) > modes[:, 0])
