"""docs/extending.md's worked examples run as written: every ```python block of the page, in
order, in one namespace (so a drifted example fails here, not in a reader's hands)."""

import re


def test_the_worked_examples_run(repo_root):
    text = (repo_root / "docs" / "extending.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 4  # a vehicle, a craft, a controller, a solver
    namespace: dict = {"__name__": "extending_examples"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/extending.md[block {i}]", "exec"), namespace)
    assert namespace["metrics"]["validity_violations"] == 0
