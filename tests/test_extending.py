"""docs/extending.md's worked examples run as written: every ```python block of the page, in
order, in one namespace (so a drifted example fails here, not in a reader's hands)."""

import re

import pytest


@pytest.mark.slow
def test_the_worked_examples_run(repo_root):
    text = (repo_root / "docs" / "extending.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 4  # a vehicle, a craft, a controller, a solver
    namespace: dict = {"__name__": "extending_examples"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/extending.md[block {i}]", "exec"), namespace)
    assert namespace["metrics"]["validity_violations"] == 0


def test_the_examples_import_only_public_names(repo_root):
    """An extension needs no module path: `nmpc_jax` and `nmpc_jax.extend` hold what it uses."""
    text = (repo_root / "docs" / "extending.md").read_text(encoding="utf-8")
    code = "\n".join(re.findall(r"```python\n(.*?)```", text, flags=re.S))
    modules = re.findall(r"^\s*(?:from|import) (nmpc_jax[\w.]*)", code, flags=re.M)
    assert modules, "the examples import nothing from nmpc_jax"
    assert set(modules) <= {"nmpc_jax", "nmpc_jax.extend"}, sorted(set(modules))
