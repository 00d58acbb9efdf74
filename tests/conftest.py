"""Test configuration: float64 everywhere, strict dtype promotion (as equinox does)."""

import gc
import pathlib

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture
def repo_root():
    return pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """After each test module, drop jax's compiled executables. The whole suite compiles
    thousands of XLA CPU programs in one process; keeping them all alive crashed XLA's compiler
    (a segfault inside `backend_compile_and_load`, near the kernel's limit of 65,530 memory
    maps per process) in the last modules, while each module passes alone."""
    yield
    jax.clear_caches()
    gc.collect()
