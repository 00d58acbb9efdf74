"""The library's house rules, read from the source: subpackages in layers that only look down,
no import cycle (imports inside functions included), no private name imported across modules,
and config, experiments and figures kept at the edge.

Layers, bottom up (a module may import its own layer and those below):

    _util < model < ocp < solvers < estimation < control < sim < learning < analysis

`nmpc_jax/__init__.py` and `nmpc_jax/extend.py` (the public API) may import any of them.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "nmpc_jax"
LAYERS = ("_util", "model", "ocp", "solvers", "estimation", "control", "sim", "learning",
          "analysis")  # fmt: skip
TOP = ("nmpc_jax", "nmpc_jax.extend")  # the public API: may import every layer
EDGE = ("hydra", "omegaconf", "experiments", "benchmarks", "tests")


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, pathlib.Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


MODULES = _modules()


def _imports(path: pathlib.Path):
    """(imported module, imported names or None, line) for every import statement in the file,
    at any depth (imports inside functions count)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None, node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [alias.name for alias in node.names], node.lineno


def _targets(module: str, names):
    """The nmpc_jax modules an import statement reaches: the module itself, and each imported
    name that is a submodule (`from nmpc_jax.model import craft`)."""
    out = []
    if module in MODULES and not _is_subpackage(module):
        out.append(module)
    for name in names or ():
        if f"{module}.{name}" in MODULES:
            out.append(f"{module}.{name}")
    return out


def _is_subpackage(module: str) -> bool:
    """A layer's own `__init__` (nmpc_jax.<layer>): a docstring, no imports."""
    return module.count(".") == 1 and module.split(".")[1] in LAYERS


def _layer(module: str) -> int | None:
    """The layer index of a module (None for the public API modules)."""
    if module in TOP:
        return None
    parts = module.split(".")
    if len(parts) < 2 or parts[1] not in LAYERS:
        raise AssertionError(f"{module}: not inside a layer subpackage {LAYERS}")
    return LAYERS.index(parts[1])


def _graph() -> dict[str, set[str]]:
    graph = {m: set() for m in MODULES}
    for module, path in MODULES.items():
        for target, names, _ in _imports(path):
            for t in _targets(target, names):
                if t != module:
                    graph[module].add(t)
    return graph


def test_every_module_lives_in_a_layer():
    for module in MODULES:
        if module not in TOP:
            _layer(module)  # raises for a module outside the layers


@pytest.mark.parametrize("layer", LAYERS)
def test_a_layer_init_imports_nothing(layer):
    imports = list(_imports(PACKAGE / layer / "__init__.py"))
    assert not imports, f"nmpc_jax/{layer}/__init__.py imports {imports}: keep it a docstring"


def test_imports_only_look_down():
    bad = []
    for module, path in MODULES.items():
        own = _layer(module)
        if own is None:
            continue
        for target, names, line in _imports(path):
            for t in _targets(target, names):
                other = _layer(t) if t not in TOP else len(LAYERS)
                if other > own:
                    bad.append(f"{path.relative_to(ROOT)}:{line}: {module} → {t}")
    assert not bad, "imports of a higher layer:\n" + "\n".join(bad)


def test_no_import_cycle():
    graph = _graph()
    cycles, state = [], {}

    def visit(node, stack):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(" → ".join([*stack[stack.index(nxt) :], nxt]))
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, "import cycles (imports inside functions count):\n" + "\n".join(cycles)


def _private_imports(paths):
    bad = []
    for path in paths:
        for module, names, line in _imports(path):
            if not module.startswith("nmpc_jax"):
                continue
            here = _module_name(path) if path.is_relative_to(PACKAGE) else None
            if module == here:
                continue
            private = [n for n in names or () if n.startswith("_") and n != "__version__"]
            if private:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {private} from {module}")
    return bad


def test_no_private_name_crosses_a_module():
    bad = _private_imports(MODULES.values())
    assert not bad, "private names imported from another module:\n" + "\n".join(bad)


def test_tests_benchmarks_and_experiments_use_public_names():
    paths = [p for d in ("tests", "benchmarks", "experiments") for p in (ROOT / d).rglob("*.py")]
    bad = _private_imports(paths)
    for path in paths:
        for module, _, line in _imports(path):
            if module.startswith("nmpc_jax._util"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {module} (use nmpc_jax.extend)")
    assert not bad, "private imports outside the library:\n" + "\n".join(bad)


@pytest.mark.parametrize("edge", EDGE)
def test_the_library_never_imports_the_edge(edge):
    bad = [
        f"{path.relative_to(ROOT)}:{line}: {module}"
        for path in MODULES.values()
        for module, _, line in _imports(path)
        if module == edge or module.startswith(edge + ".")
    ]
    assert not bad, f"nmpc_jax imports {edge}:\n" + "\n".join(bad)


def test_matplotlib_only_in_plotting():
    bad = [
        f"{path.relative_to(ROOT)}:{line}"
        for module_name, path in MODULES.items()
        if module_name != "nmpc_jax.analysis.plotting"
        for module, _, line in _imports(path)
        if module.split(".")[0] == "matplotlib"
    ]
    assert not bad, "matplotlib outside nmpc_jax.analysis.plotting:\n" + "\n".join(bad)


def test_the_project_never_reads_the_shared_folder():
    paths = [p for d in ("nmpc_jax", "tests", "experiments", "benchmarks", "conf")
             for p in (ROOT / d).rglob("*") if p.suffix in (".py", ".yaml")]  # fmt: skip
    shared = "../" + "shared"  # spelt in two pieces, so that this file does not match
    bad = [str(p.relative_to(ROOT)) for p in paths if shared in p.read_text()]
    assert not bad, f"files that read {shared}:\n" + "\n".join(bad)
