"""Test configuration: float64 everywhere, strict dtype promotion (as equinox does)."""

import pathlib

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture
def repo_root():
    return pathlib.Path(__file__).resolve().parents[1]
