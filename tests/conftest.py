"""Test configuration: float64 everywhere, strict dtype promotion (as equinox does)."""

import gc
import os
import pathlib

import jax
import pytest

from experiments import common

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
# JAX's persistent compilation cache, shared by the test sessions and by every entry point a
# test starts as a subprocess: <user cache>/nmpc_jax/jax_cache ($XDG_CACHE_HOME, else
# ~/.cache), unless NMPC_JAX_COMPILE_CACHE names another folder or is `off` (docs/campaigns.md)
_USER_CACHE = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache")
os.environ.setdefault(common.COMPILE_CACHE_ENV, str(_USER_CACHE / "nmpc_jax" / "jax_cache"))
common.compile_cache(common.default_compile_cache())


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
