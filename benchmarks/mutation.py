"""Mutation testing of nmpc_jax: plant one small bug at a time, run the tests of the module it
is in, and count the bugs that no test catches (docs/testing.md gives the last run's score,
its survivors and their triage).

    python benchmarks/mutation.py --sample 200 --seed 0        # the release check (hours)
    python benchmarks/mutation.py --module nmpc_jax/sim/host.py --all   # every mutant of one
    python benchmarks/mutation.py --sample 200 --seed 0 --list  # the draw, nothing run
    python benchmarks/mutation.py --sample 200 --seed 0 --only 17 42    # rerun two of a draw

A mutant is one edit of the syntax tree of one module, by one of the OPERATORS:

    compare   a comparison's boundary or sense: < ↔ <=, > ↔ >=, == ↔ !=, is ↔ is not,
              in ↔ not in
    arith     + ↔ −, * ↔ /, ** → *, // → / (also in augmented assignments)
    negate    a unary −, `not` or `~` dropped (the sign or the boolean flipped)
    logic     and ↔ or, & ↔ | (JAX's boolean arrays combine with & and |)
    constant  a number n → n + 1 (away from 0 for a negative one), True ↔ False
    index     an integer index or slice bound off by one (k → k + 1, −k → −(k + 1)), a slice
              bound that is an expression e → e + 1
    default   a number or bool default of an argument or of a dataclass/NamedTuple field,
              changed as `constant` changes it
    return    `return value` → `return None`

Not drawn: strings (docstrings, error messages, names), comments, anything inside a `raise`
statement, an f-string or an annotation, `__repr__` / `__str__`, `__all__`, and the modules
of EXCLUDED (with the reason). The draw is uniform over every (site, edit) of nmpc_jax/:
`random.Random(seed).sample` of the sorted candidates, so one seed on one tree is one draw.

Each mutant runs in a scratch copy of the tree (the files git tracks or would track), never
in the working tree: the mutated module is written there (by `ast.unparse` of the edited
tree; every module's unparse is checked to parse back to the same tree), the tests run from
there (`python -m pytest -x -q -m "not slow"` on the test files that reach the mutant: by
default, `--select coverage`, the files whose tests ran its line in one coverage run of the
unmutated default set, made once per tree and kept (`coverage_map`; a line run only at
import time takes the files that ran its function, class or module), the TESTS table's files
first; with `--select table`, or for a line no test ran, the TESTS table, else a test file
named after the module, else the files that import it), with PYTHONPATH and
the working directory on the copy, so that `import nmpc_jax` and every subprocess of a test
read the mutant (checked at the start), and the module is restored after the run. Outcomes:
killed (a test failed or errored), timeout (over `--timeout-factor` times the tests' own
time: counted as killed), survived (every test passed), or equivalent (a survivor listed in
EQUIVALENT with the reason no test can tell it from the original; left out of the score).

The time goes to JAX: every mutant starts a fresh pytest process that traces and compiles
its test files' programs again. XLA's persistent compilation cache (`--cache`, shared by the
runs) serves the programs the mutant leaves unchanged, so a mutant costs roughly its test
files' tracing time. The test files of each module are first run unmutated (the baseline:
they must pass, and their time sets the timeout); the baselines are kept per tree in the
output folder, so a rerun on the same tree skips them. Results are written after every
mutant (`--out`, JSON), and `--resume` continues an interrupted run; `--report` prints the
summary of a results JSON with the current EQUIVALENT table applied (a triage made after the
run); `--skip-baselines` trusts the unmutated tests to pass (a small run on a busy machine).

Score: killed / (drawn − equivalent − baseline failures), timeouts counted as killed.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import hashlib
import json
import os
import pathlib
import random
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

OPERATORS = ("compare", "arith", "negate", "logic", "constant", "index", "default", "return")

#: modules whose mutants are not drawn, and why
EXCLUDED = {
    "nmpc_jax/analysis/plotting.py": "figures: its numbers are sizes, line widths and colours, "
    "which no test pins (it has no numerical result to check)",
}

#: module → the test files that cover it, the most specific first (`-x` stops at the first
#: failure, so the first file kills most mutants). A module that is not listed gets
#: tests/test_<name>.py if there is one, else the test files that import it by name.
# fmt: off
TESTS = {
    "nmpc_jax/_util/checks.py": ["test_solvers.py", "test_plant.py", "test_problem.py"],
    "nmpc_jax/_util/pytree.py": ["test_pytree.py", "test_problem.py"],
    "nmpc_jax/model/catamaran/dynamics.py": ["test_vehicle.py", "test_saturation.py"],
    "nmpc_jax/model/catamaran/parameters.py": ["test_vehicle.py", "test_craft.py",
                                               "test_plant.py"],
    "nmpc_jax/model/catamaran/saturation.py": ["test_saturation.py", "test_vehicle.py"],
    "nmpc_jax/model/catamaran/trim.py": ["test_trim.py", "test_reference.py",
                                         "test_online_feasible.py"],
    "nmpc_jax/model/otter/forces.py": ["test_otter.py", "test_craft.py"],
    "nmpc_jax/model/otter/parameters.py": ["test_otter_commands.py", "test_otter.py",
                                           "test_craft.py"],
    "nmpc_jax/model/otter/trim.py": ["test_craft.py", "test_otter.py"],
    "nmpc_jax/model/craft.py": ["test_craft.py", "test_vehicle.py"],
    "nmpc_jax/model/integrators.py": ["test_vehicle.py", "test_plant.py"],
    "nmpc_jax/model/mismatch.py": ["test_craft.py", "test_plant.py"],
    "nmpc_jax/model/saturation.py": ["test_saturation.py", "test_vehicle.py"],
    "nmpc_jax/model/trim.py": ["test_trim.py", "test_craft.py"],
    "nmpc_jax/model/vector_field.py": ["test_plant.py", "test_estimator.py"],
    "nmpc_jax/model/waves.py": ["test_waves.py"],
    "nmpc_jax/ocp/adjoint.py": ["test_gradients.py", "test_masked_horizon.py"],
    "nmpc_jax/ocp/cost.py": ["test_gradients.py", "test_problem.py", "test_gauss_newton.py"],
    "nmpc_jax/ocp/error_model.py": ["test_error_model.py", "test_gradients.py"],
    "nmpc_jax/ocp/horizon.py": ["test_masked_horizon.py", "test_reference.py"],
    "nmpc_jax/ocp/linearisation.py": ["test_gauss_newton.py"],
    "nmpc_jax/ocp/lqr.py": ["test_lqr.py", "test_baseline.py"],
    "nmpc_jax/ocp/objective.py": ["test_gauss_newton.py", "test_host.py", "test_path_problem.py"],
    "nmpc_jax/ocp/path.py": ["test_path.py"],
    "nmpc_jax/ocp/path_model.py": ["test_path_problem.py"],
    "nmpc_jax/ocp/path_problem.py": ["test_path_problem.py"],
    "nmpc_jax/ocp/path_task.py": ["test_path_control.py", "test_path_metrics.py"],
    "nmpc_jax/ocp/path_window.py": ["test_online_feasible.py", "test_path_problem.py",
                                    "test_estimator.py"],
    "nmpc_jax/ocp/problem.py": ["test_problem.py", "test_nmpc.py"],
    "nmpc_jax/ocp/reference.py": ["test_reference.py"],
    "nmpc_jax/ocp/rollout.py": ["test_gradients.py", "test_error_model.py"],
    "nmpc_jax/ocp/stage_model.py": ["test_gauss_newton.py"],
    "nmpc_jax/solvers/bfgs.py": ["test_bfgs.py", "test_nmpc.py"],
    "nmpc_jax/solvers/checks.py": ["test_solvers.py", "test_bfgs.py"],
    "nmpc_jax/solvers/gauss_newton.py": ["test_gauss_newton_rules.py", "test_gauss_newton.py",
                                         "test_solvers.py"],
    "nmpc_jax/solvers/linesearch.py": ["test_linesearch.py", "test_bfgs.py"],
    "nmpc_jax/solvers/loop.py": ["test_solvers.py", "test_gauss_newton_rules.py",
                                 "test_gauss_newton.py", "test_bfgs.py"],
    "nmpc_jax/solvers/protocol.py": ["test_solvers.py", "test_host.py"],
    "nmpc_jax/solvers/registry.py": ["test_solvers.py"],
    "nmpc_jax/solvers/riccati.py": ["test_gauss_newton.py"],
    "nmpc_jax/solvers/rti.py": ["test_gauss_newton_rules.py", "test_gauss_newton.py",
                                "test_solvers.py"],
    "nmpc_jax/solvers/solution.py": ["test_result_codes.py", "test_solvers.py", "test_bfgs.py"],
    "nmpc_jax/estimation/estimator.py": ["test_estimator_models.py", "test_estimator.py",
                                         "test_seaway.py"],
    "nmpc_jax/estimation/innovation_gate.py": ["test_seaway.py"],
    "nmpc_jax/estimation/wave_model.py": ["test_seaway.py"],
    "nmpc_jax/estimation/online_reference.py": ["test_online_feasible.py", "test_estimator.py"],
    "nmpc_jax/estimation/sensors.py": ["test_estimator.py"],
    "nmpc_jax/control/baseline.py": ["test_baseline.py"],
    "nmpc_jax/control/controller.py": ["test_fallback.py", "test_nmpc.py"],
    "nmpc_jax/control/los.py": ["test_los.py", "test_path_control.py"],
    "nmpc_jax/control/path_nmpc.py": ["test_path_control.py", "test_path_problem.py"],
    "nmpc_jax/control/nmpc.py": ["test_nmpc.py", "test_fallback.py", "test_masked_horizon.py"],
    "nmpc_jax/control/supervisor.py": ["test_supervisor_integral.py", "test_supervisor.py"],
    "nmpc_jax/sim/batch.py": ["test_batch.py"],
    "nmpc_jax/sim/closed_loop.py": ["test_closed_loop.py", "test_fallback.py"],
    "nmpc_jax/sim/host.py": ["test_host_outputs.py", "test_host.py"],
    "nmpc_jax/sim/plant.py": ["test_plant.py"],
    "nmpc_jax/sim/realtime.py": ["test_realtime.py",
                                 "test_closed_loop.py"],
    "nmpc_jax/sim/sample.py": ["test_closed_loop.py", "test_estimator.py"],
    "nmpc_jax/learning/differentiable.py": ["test_differentiable.py"],
    "nmpc_jax/learning/identification.py": ["test_identification.py"],
    "nmpc_jax/learning/tuning.py": ["test_tuning.py"],
    "nmpc_jax/analysis/metrics.py": ["test_metrics.py"],
    "nmpc_jax/analysis/path_metrics.py": ["test_path_metrics.py"],
    "nmpc_jax/extend.py": ["test_layers.py", "test_extending.py"],
    "nmpc_jax/__init__.py": ["test_layers.py", "test_extending.py"],
}
# fmt: on

#: survivors that no test can tell from the original, by mutant key (`Mutant.key`), with the
#: reason; they are still run (an entry whose mutant is killed is reported as stale) but left
#: out of the score
EQUIVALENT: dict[str, str] = {
    "nmpc_jax/learning/differentiable.py::_unrolled_iteration::compare::gnorm > 0 -> gnorm >= 0": (
        "the comparison is there for NaN (NaN > 0 and NaN >= 0 are both false); at gnorm == 0, "
        "the only point where > and >= differ, gradient_converged (its g = 0 clause) already "
        "freezes the iterate"
    ),
    "nmpc_jax/model/catamaran/saturation.py::_clip_common::compare::nc < low -> nc <= low": (
        "differs only at nc == low exactly, where both select low; the flag (or the branch "
        "AD follows) then zeroes a slope that is already zero to rounding: the smooth "
        "saturation reaches low only on its flat piece, or within rounding of it, where its "
        "slope is of the order of sqrt(ulp(low) / eps) at most (3e-8 for the catamaran)"
    ),
    "nmpc_jax/estimation/estimator.py::CurrentEKF.init::index::y[5] -> y[6]": (
        "y has 6 entries and JAX clamps a static out-of-range index to the last one, so y[6] "
        "is y[5] (as eta_e[3] below)"
    ),
    "nmpc_jax/control/controller.py::Controller.step::default::self, state, y, ref: Reference, "
    "k, active=True -> self, state, y, ref: Reference, k, active=False": (
        "a default of a Protocol method's signature (its body is `...`): no call reaches it, "
        "every controller states its own default, and runtime_checkable checks names only"
    ),
    "nmpc_jax/ocp/error_model.py::error_step::index::eta_e[2] -> eta_e[3]": (
        "eta_e has 3 entries and JAX clamps a static out-of-range index to the last one, "
        "so eta_e[3] is eta_e[2] (checked: jnp.arange(3.)[3] == 2.0, eager and jitted)"
    ),
    "nmpc_jax/sim/batch.py::_same_leaf::logic::isinstance(a, jax.Array) and isinstance(b, "
    "jax.Array) -> isinstance(a, jax.Array) or isinstance(b, jax.Array)": (
        "decides only whether a leaf of equal shape, dtype and values, given as a jax array in "
        "one tree and as another type in another, is shared or stacked: the runs compute the "
        "same numbers either way, and the documented rule (leaves equal in all trees stay "
        "shared) holds for both"
    ),
    "nmpc_jax/sim/host.py::HostSolver._pack::constant::-1 -> -2": (
        "NumPy (2.4) takes any negative size in reshape as the one unknown dimension, so "
        "a.reshape(-2) is a.reshape(-1)"
    ),
    "nmpc_jax/sim/host.py::HostController.__init__.step::index::packed[6] -> packed[7]": (
        "packed has 7 entries and JAX clamps a static out-of-range index to the last one, "
        "so packed[7] is packed[6]"
    ),
}


# ------------------------------------------------------------------------------ the mutants


@dataclasses.dataclass(frozen=True)
class Mutant:
    """One edit: `node` is the index of the edited node in the module's pre-order walk
    (`_walk`), `variant` which of its edits; the rest describes it."""

    path: str  # relative to the root, e.g. "nmpc_jax/sim/host.py"
    scope: str  # the enclosing class/function ("Class.method"), "<module>" at the top
    line: int
    operator: str
    before: str  # the edited expression, as written (unparsed)
    after: str  # the same expression mutated
    node: int
    variant: int

    @property
    def key(self) -> str:
        """Stable across edits elsewhere in the file (no line number): module, scope, edit."""
        return f"{self.path}::{self.scope}::{self.operator}::{self.before} -> {self.after}"

    @property
    def where(self) -> str:
        return f"{self.path}:{self.line}"


_COMPARE = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
            ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is,
            ast.In: ast.NotIn, ast.NotIn: ast.In}  # fmt: skip
_ARITH = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
          ast.Pow: ast.Mult, ast.FloorDiv: ast.Div}  # fmt: skip
_LOGIC_BIN = {ast.BitAnd: ast.BitOr, ast.BitOr: ast.BitAnd}
_NEGATIONS = (ast.USub, ast.Not, ast.Invert)


def _is_number(node) -> bool:
    return (
        isinstance(node, ast.Constant)
        and isinstance(node.value, (int, float))
        and not isinstance(node.value, bool)
    )


def _signed_number(node):
    """The value of a number literal, −k included (UnaryOp(USub, k)); None otherwise."""
    if _is_number(node):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and _is_number(node.operand):
        return -node.operand.value
    return None


def _bumped(value):
    """n → n + 1, and −k → −(k + 1): one step away from 0 (0 → 1)."""
    return value - 1 if value < 0 else value + 1


def _literal(value) -> ast.expr:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value < 0:
        return ast.UnaryOp(ast.USub(), ast.Constant(-value))
    return ast.Constant(value)


def _walk(tree):
    """Pre-order walk: (node, parent, scope, excluded) for every node."""
    out = []

    def visit(node, parent, scope, excluded):
        out.append((node, parent, scope, excluded))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            inner = node.name if scope == "<module>" else f"{scope}.{node.name}"
            skip = excluded or node.name in ("__repr__", "__str__")
            for field, value in ast.iter_fields(node):
                if field in ("returns", "decorator_list"):
                    for child in value if isinstance(value, list) else [value]:
                        if isinstance(child, ast.AST):
                            visit(child, node, scope, True)
                    continue
                for child in value if isinstance(value, list) else [value]:
                    if isinstance(child, ast.AST):
                        visit(child, node, inner, skip)
            return
        if isinstance(node, (ast.Raise, ast.JoinedStr, ast.Assert)):
            excluded = True
        if isinstance(node, ast.arg) and node.annotation is not None:
            visit(node.annotation, node, scope, True)
            return
        if isinstance(node, ast.AnnAssign):
            visit(node.target, node, scope, excluded)
            visit(node.annotation, node, scope, True)
            if node.value is not None:
                visit(node.value, node, scope, excluded)
            return
        if isinstance(node, (ast.Assign, ast.AugAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
                excluded = True
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            excluded = True
        for child in ast.iter_child_nodes(node):
            visit(child, node, scope, excluded)

    visit(tree, None, "<module>", False)
    return out


def _subscript_positions(node: ast.Subscript):
    """The (container, field, index) of each integer constant (or −k) in an index or slice
    bound of `node`, and of each slice bound that is an expression (marked `expr`)."""
    places = []

    def bound(holder, field, value, index=None):
        if value is None:
            return
        if _signed_number(value) is not None and isinstance(_signed_number(value), int):
            places.append((holder, field, index, "int"))
        elif not isinstance(value, ast.Constant):
            places.append((holder, field, index, "expr"))

    def one(holder, field, value, index=None):
        if isinstance(value, ast.Slice):
            for f in ("lower", "upper"):
                bound(value, f, getattr(value, f))
        elif isinstance(_signed_number(value), int):
            places.append((holder, field, index, "int"))

    if isinstance(node.slice, ast.Tuple):
        for i, element in enumerate(node.slice.elts):
            one(node.slice, "elts", element, i)
    else:
        one(node, "slice", node.slice)
    return places


def _get(holder, field, index):
    value = getattr(holder, field)
    return value if index is None else value[index]


def _set(holder, field, index, new):
    if index is None:
        setattr(holder, field, new)
    else:
        getattr(holder, field)[index] = new


def _default_nodes(tree) -> set[int]:
    """ids of the number/bool literals that are defaults: of arguments, and of the annotated
    fields of a class body (dataclasses, NamedTuples)."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.arguments):
            values = list(node.defaults) + [d for d in node.kw_defaults if d is not None]
        elif isinstance(node, ast.ClassDef):
            values = [s.value for s in node.body if isinstance(s, ast.AnnAssign) and s.value]
        else:
            continue
        for value in values:
            if _signed_number(value) is not None or (
                isinstance(value, ast.Constant) and isinstance(value.value, bool)
            ):
                ids.add(id(value))
                if isinstance(value, ast.UnaryOp):
                    ids.add(id(value.operand))
    return ids


def _edits(node, parent, defaults, in_subscript):
    """[(operator, apply)] for one node; apply(node, parent) edits the tree in place and
    returns the edited expression (for the description)."""
    edits = []
    if isinstance(node, ast.Compare):
        for i, op in enumerate(node.ops):
            if type(op) in _COMPARE:

                def apply(n, p, i=i):
                    n.ops[i] = _COMPARE[type(n.ops[i])]()
                    return n

                edits.append(("compare", apply))
    elif isinstance(node, (ast.BinOp, ast.AugAssign)):
        operands = (node.left, node.right) if isinstance(node, ast.BinOp) else (node.value,)
        strings = [
            v
            for v in operands
            if isinstance(v, ast.JoinedStr)
            or (isinstance(v, ast.Constant) and isinstance(v.value, str))
        ]
        table = {**_ARITH, **_LOGIC_BIN}
        if type(node.op) in table and not strings:

            def apply(n, p):
                n.op = table[type(n.op)]()
                return n

            edits.append(("logic" if type(node.op) in _LOGIC_BIN else "arith", apply))
    elif isinstance(node, ast.BoolOp):

        def apply(n, p):
            n.op = ast.Or() if isinstance(n.op, ast.And) else ast.And()
            return n

        edits.append(("logic", apply))
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, _NEGATIONS):
        number = isinstance(node.op, ast.USub) and _is_number(node.operand)
        if not (number and (id(node) in in_subscript or id(node) in defaults)):

            def apply(n, p):
                _replace(p, n, n.operand)
                return n.operand

            edits.append(("negate", apply))
    elif isinstance(node, ast.Constant) and id(node) not in in_subscript:
        if isinstance(node.value, bool) or _is_number(node):
            operator = "default" if id(node) in defaults else "constant"

            def apply(n, p):
                n.value = (not n.value) if isinstance(n.value, bool) else n.value + 1
                return n

            edits.append((operator, apply))
    elif isinstance(node, ast.Subscript):
        for j, (holder, field, index, kind) in enumerate(_subscript_positions(node)):

            def apply(n, p, j=j):
                holder, field, index, kind = _subscript_positions(n)[j]
                value = _get(holder, field, index)
                if kind == "int":
                    new = _literal(_bumped(_signed_number(value)))
                else:
                    new = ast.BinOp(value, ast.Add(), ast.Constant(1))
                _set(holder, field, index, new)
                return n

            edits.append(("index", apply))
    elif isinstance(node, ast.Return) and node.value is not None:
        if not (isinstance(node.value, ast.Constant) and node.value.value is None):

            def apply(n, p):
                n.value = ast.Constant(None)
                return n

            edits.append(("return", apply))
    return edits


def _replace(parent, old, new):
    for field, value in ast.iter_fields(parent):
        if value is old:
            setattr(parent, field, new)
            return
        if isinstance(value, list):
            for i, item in enumerate(value):
                if item is old:
                    value[i] = new
                    return
    raise RuntimeError("node not found in its parent")


def _subscript_literals(tree) -> set[int]:
    """ids of the integer literals that `index` edits (so that `constant` does not)."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Subscript):
            for holder, field, index, kind in _subscript_positions(node):
                if kind == "int":
                    value = _get(holder, field, index)
                    ids.add(id(value))
                    if isinstance(value, ast.UnaryOp):
                        ids.add(id(value.operand))
    return ids


def _describe(expr) -> str:
    text = ast.unparse(expr)
    return text if len(text) <= 120 else text[:117] + "..."


def mutants_of(path: pathlib.Path) -> list[Mutant]:
    """Every mutant of one module (the sort order of `candidates`)."""
    rel = path.relative_to(ROOT).as_posix()
    source = path.read_text()
    tree = ast.parse(source)
    walk = _walk(tree)
    defaults, subscripts = _default_nodes(tree), _subscript_literals(tree)
    out = []
    for index, (node, parent, scope, excluded) in enumerate(walk):
        if excluded:
            continue
        for variant, (operator, _) in enumerate(_edits(node, parent, defaults, subscripts)):
            before, after = _mutate(source, index, variant, describe=True)
            line = getattr(node, "lineno", getattr(parent, "lineno", 0))
            out.append(Mutant(rel, scope, line, operator, before, after, index, variant))
    return out


def _mutate(source: str, index: int, variant: int, describe=False):
    """The mutated module's source (or, with describe, (before, after) of the edited
    expression)."""
    tree = ast.parse(source)
    walk = _walk(tree)
    node, parent, _, _ = walk[index]
    defaults, subscripts = _default_nodes(tree), _subscript_literals(tree)
    _, apply = _edits(node, parent, defaults, subscripts)[variant]
    context = (ast.expr, ast.keyword, ast.arguments, ast.AnnAssign)
    shown = parent if isinstance(node, ast.Constant) and isinstance(parent, context) else node
    before = _describe(shown) if describe else None
    edited = apply(node, parent)
    if describe:  # a dropped negation replaces the node: show what replaced it
        return before, _describe(edited if shown is node else shown)
    return ast.unparse(ast.fix_missing_locations(tree))


def check_unparse(path: pathlib.Path) -> None:
    """The unmutated module, unparsed and parsed again, is the same tree (so a mutant differs
    from the original by its edit alone)."""
    tree = ast.parse(path.read_text())
    if ast.dump(ast.parse(ast.unparse(tree))) != ast.dump(tree):
        raise SystemExit(f"{path}: ast.unparse does not round-trip; cannot mutate it")


def modules(only=None) -> list[pathlib.Path]:
    paths = sorted((ROOT / "nmpc_jax").rglob("*.py"))
    rel = lambda p: p.relative_to(ROOT).as_posix()  # noqa: E731
    if only:
        wanted = {pathlib.Path(m).as_posix() for m in only}
        unknown = wanted - {rel(p) for p in paths}
        if unknown:
            raise SystemExit(f"--module: no such module {sorted(unknown)}")
        return [p for p in paths if rel(p) in wanted]
    return [p for p in paths if rel(p) not in EXCLUDED]


def candidates(only=None) -> list[Mutant]:
    out = []
    for path in modules(only):
        check_unparse(path)
        out.extend(mutants_of(path))
    return sorted(out, key=lambda m: (m.path, m.node, m.variant))


def draw(pool: list[Mutant], sample: int | None, seed: int) -> list[Mutant]:
    """`sample` mutants drawn uniformly from `pool` (all of them for None), in pool order."""
    if sample is None or sample >= len(pool):
        return list(pool)
    chosen = set(random.Random(seed).sample(range(len(pool)), sample))
    return [m for i, m in enumerate(pool) if i in chosen]


# ------------------------------------------------------------------------- the test map


def test_files(module: str) -> list[str]:
    """The test files that cover `module` (TESTS, else by name, else by import)."""
    if module in TESTS:
        return list(TESTS[module])
    stem = pathlib.Path(module).stem
    if (ROOT / "tests" / f"test_{stem}.py").exists():
        return [f"test_{stem}.py"]
    dotted = module[:-3].replace("/", ".")
    hits = []
    for path in sorted((ROOT / "tests").glob("test_*.py")):
        text = path.read_text()
        if re.search(rf"\b{re.escape(dotted)}\b", text):
            hits.append(path.name)
    return hits


IMPORT_TIME = ""  # the coverage context of lines run while importing (no test)


def coverage_map(scratch: Scratch, path: pathlib.Path, timeout: float) -> dict:
    """{module: {line: [test node ids]}} of the unmutated tree, from one coverage run of the
    default test set (`pytest -m "not slow" --cov=nmpc_jax --cov-context=test`). A trace jax
    has cached runs no Python, so a line is credited to the first test of a test file that
    traces it (tests/conftest.py drops jax's caches after each file, and each file runs in
    one process); `selected_tests` therefore selects whole files. A line run only while
    importing (module level, a default, a decorator) has the context IMPORT_TIME. Kept in
    `path` (per tree) and read back when it exists."""
    if path.exists():
        return json.loads(path.read_text())
    data_file = scratch.dir / ".coverage"
    env = dict(scratch.env, COVERAGE_FILE=str(data_file))
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not slow",
           "--cov=nmpc_jax", "--cov-context=test", "--cov-report="]  # fmt: skip
    start = time.monotonic()
    proc = subprocess.run(cmd, cwd=scratch.dir, env=env, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip
    tail = (proc.stdout + proc.stderr).strip().splitlines()[-3:]
    print(f"coverage map: pytest {proc.returncode} in {time.monotonic() - start:.0f} s: "
          f"{' / '.join(tail)}", flush=True)  # fmt: skip
    if proc.returncode != 0:
        raise SystemExit("the coverage run failed: the unmutated tests must pass")
    import coverage  # the `mutation` extra

    data = coverage.CoverageData(basename=str(data_file))
    data.read()
    out = {}
    for measured in data.measured_files():
        module = pathlib.Path(measured).resolve().relative_to(scratch.dir.resolve()).as_posix()
        by_line = data.contexts_by_lineno(measured)
        out[module] = {
            str(line): sorted({c.split("|")[0] for c in ctx}) for line, ctx in by_line.items()
        }
    from experiments import common

    common.write_json(path, out)
    return out


def scope_lines(module: str) -> dict[str, tuple[int, int]]:
    """{scope: (first line, last line)} of each function and class of `module`, by the names
    `Mutant.scope` uses ("Class.method")."""
    out = {}

    def visit(node, scope):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                inner = child.name if scope == "<module>" else f"{scope}.{child.name}"
                out[inner] = (child.lineno, child.end_lineno)
                visit(child, inner)
            else:
                visit(child, scope)

    visit(ast.parse((ROOT / module).read_text()), "<module>")
    return out


def selected_tests(m: Mutant, cmap: dict | None) -> list[str]:
    """The test files that run mutant `m`, the most specific first.

    With a coverage map: the files whose tests ran m's line; for a line run only at import
    time (a module-level constant, a default of an argument or a field, which act wherever
    the scope is used) the files whose tests ran any line of its scope (its function or
    class; the whole module at module level); the files of the TESTS table first, then by
    how many of their tests cover it. No map, or nothing covered: the files of `test_files`."""
    fallback = [f"tests/{f}" for f in test_files(m.path)]
    lines = (cmap or {}).get(m.path)
    if not lines:
        return fallback
    ids = set(lines.get(str(m.line), [])) - {IMPORT_TIME}
    if not ids:
        first, last = scope_lines(m.path).get(m.scope, (1, 10**9))
        for line, ctx in lines.items():
            if first <= int(line) <= last:
                ids |= set(ctx) - {IMPORT_TIME}
    if not ids:
        return fallback
    count: dict[str, int] = {}
    for node in ids:
        count[node.split("::")[0]] = count.get(node.split("::")[0], 0) + 1
    table = [f"tests/{f}" for f in TESTS.get(m.path, [])]
    return sorted(count, key=lambda f: (table.index(f) if f in table else len(table),
                                        -count[f], f))  # fmt: skip


def check_table() -> list[str]:
    """Problems of the TESTS table: listed files that do not exist, modules it names that do
    not exist, modules of the tree it does not name (these fall back on names and imports)."""
    problems = []
    present = {p.relative_to(ROOT).as_posix() for p in (ROOT / "nmpc_jax").rglob("*.py")}
    for module, files in TESTS.items():
        if module not in present:
            problems.append(f"TESTS names {module}, which does not exist")
        for f in files:
            if not (ROOT / "tests" / f).exists():
                problems.append(f"TESTS[{module}]: no tests/{f}")
    for module in sorted(present - set(TESTS) - set(EXCLUDED)):
        if not module.endswith("__init__.py"):
            problems.append(f"{module}: not in TESTS, falls back on {test_files(module)}")
    return problems


# ----------------------------------------------------------------------------- the runner


def tracked_files() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, check=True,
        capture_output=True, text=True,
    ).stdout.split("\n")  # fmt: skip
    return [f for f in out if f and (ROOT / f).is_file() and not f.startswith("outputs/")]


def tree_hash(files: list[str]) -> str:
    """A hash of the library and the tests (the baselines' key)."""
    h = hashlib.sha256()
    for f in sorted(files):
        if f.startswith(("nmpc_jax/", "tests/", "experiments/", "conf/")) or f == "pyproject.toml":
            h.update(f.encode())
            h.update((ROOT / f).read_bytes())
    return h.hexdigest()[:16]


class Scratch:
    """A copy of the tree in a temporary folder, where one module at a time is mutated."""

    def __init__(self, files, cache):
        self.dir = pathlib.Path(tempfile.mkdtemp(prefix="nmpc-mutation-"))
        for f in files:
            target = self.dir / f
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, target)
        self.env = dict(os.environ)
        self.env.update(
            PYTHONPATH=str(self.dir),
            PYTHONDONTWRITEBYTECODE="1",
            JAX_COMPILATION_CACHE_DIR=str(cache),
            JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
            JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1",
        )
        probe = subprocess.run(
            [sys.executable, "-c", "import nmpc_jax, experiments; "
             "print(nmpc_jax.__file__); print(experiments.__file__)"],
            cwd=self.dir, env=self.env, capture_output=True, text=True, check=True,
        ).stdout.split()  # fmt: skip
        if not all(pathlib.Path(p).resolve().is_relative_to(self.dir.resolve()) for p in probe):
            raise SystemExit(f"the scratch copy is not the one imported: {probe}")

    def run(self, tests, timeout):
        """(outcome, seconds, the first failure line) of pytest on `tests` (files or node ids,
        relative to the root)."""
        cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
               "-m", "not slow", *tests]  # fmt: skip
        start = time.monotonic()
        proc = subprocess.Popen(
            cmd, cwd=self.dir, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, start_new_session=True,
        )  # fmt: skip
        try:
            output, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            return "timeout", time.monotonic() - start, f"over {timeout:.0f} s"
        seconds = time.monotonic() - start
        if proc.returncode == 0:
            return "survived", seconds, ""
        lines = [ln for ln in output.splitlines() if ln.startswith(("FAILED ", "ERROR "))]
        first = lines[0] if lines else (output.strip().splitlines() or ["no output"])[-1]
        return ("killed" if proc.returncode in (1, 2) else "error"), seconds, first[:300]

    def mutated(self, mutant: Mutant):
        return _Mutated(self.dir / mutant.path, mutant)

    def close(self):
        shutil.rmtree(self.dir, ignore_errors=True)


class _Mutated:
    """Context: the scratch copy of the mutant's module holds the mutant, then the original."""

    def __init__(self, target: pathlib.Path, mutant: Mutant):
        self.target, self.mutant = target, mutant

    def __enter__(self):
        self.original = self.target.read_text()
        self.target.write_text(_mutate(self.original, self.mutant.node, self.mutant.variant))

    def __exit__(self, *exc):
        self.target.write_text(self.original)


def _timeout(baseline_s: float, factor: float, floor: float) -> float:
    return max(floor, factor * baseline_s + 60.0)


def _load() -> float:
    return os.getloadavg()[0]


def main(argv=None) -> int:
    from benchmarks.machine import machine_info
    from experiments import common

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sample", type=int, default=None, help="mutants drawn (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--all", action="store_true", help="every mutant (no --sample)")
    ap.add_argument("--module", action="append", help="draw from this module only (repeat)")
    ap.add_argument("--operator", action="append", choices=OPERATORS, help="only these edits")
    ap.add_argument("--list", action="store_true", help="print the draw and stop")
    ap.add_argument(
        "--report",
        type=pathlib.Path,
        default=None,
        help="print the summary of a results JSON (EQUIVALENT applied) and stop",
    )
    ap.add_argument("--only", type=int, nargs="+", help="run these numbers of the draw")
    ap.add_argument("--resume", action="store_true", help="skip mutants done in --out")
    ap.add_argument(
        "--select",
        choices=("coverage", "table"),
        default="coverage",
        help="the tests run for a mutant: those that cover its line (a coverage map "
        "of the unmutated tree, made once per tree) or the module's files of TESTS",
    )
    ap.add_argument("--skip-baselines", action="store_true",
                    help="trust that the tests pass on the tree (no unmutated run); the "
                    "timeout is then --timeout-floor")  # fmt: skip
    ap.add_argument("--timeout-factor", type=float, default=3.0)
    ap.add_argument("--timeout-floor", type=float, default=180.0)
    ap.add_argument(
        "--out",
        type=pathlib.Path,
        default=None,
        help="results JSON (default outputs/mutation/seed<seed>-<n>.json)",
    )
    ap.add_argument("--cache", type=pathlib.Path,
                    default=pathlib.Path(tempfile.gettempdir()) / "nmpc-mutation-jax-cache",
                    help="XLA's persistent compilation cache, shared by the runs")  # fmt: skip
    a = ap.parse_args(argv)
    if a.report is None and a.all == (a.sample is not None):
        ap.error("give --sample N or --all")

    if a.report is not None:
        print(summary(reclassified(json.loads(a.report.read_text()))))
        return 0
    pool = candidates(a.module)
    if a.operator:
        pool = [m for m in pool if m.operator in a.operator]
    chosen = draw(pool, a.sample, a.seed)
    numbered = list(enumerate(chosen))
    if a.only:
        numbered = [(i, m) for i, m in numbered if i in set(a.only)]
    for problem in check_table():
        print(f"note: {problem}", file=sys.stderr)
    if a.list:
        counts = {}
        for m in pool:
            counts[m.operator] = counts.get(m.operator, 0) + 1
        print(f"{len(pool)} candidates: {counts}; drawn {len(chosen)} (seed {a.seed})")
        for i, m in numbered:
            print(f"{i:4d} {m.where:45s} {m.operator:8s} {m.before}  ->  {m.after}")
        return 0

    tag = f"seed{a.seed}-{'all' if a.all else a.sample}"
    if a.module:
        tag += "-" + "-".join(pathlib.Path(m).stem for m in a.module)
    out = a.out or ROOT / "outputs" / "mutation" / f"{tag}.json"
    files = tracked_files()
    digest = tree_hash(files)
    baselines_path = out.parent / f"baselines-{digest}.json"
    results = {}
    if a.resume and out.exists():
        results = {r["number"]: r for r in json.loads(out.read_text())["mutants"]}
    baselines = json.loads(baselines_path.read_text()) if baselines_path.exists() else {}

    a.cache.mkdir(parents=True, exist_ok=True)
    scratch = Scratch(files, a.cache)
    cmap = None
    if a.select == "coverage":
        cmap = coverage_map(scratch, out.parent / f"coverage-{digest}.json", timeout=4 * 3600)
    started, loads = time.time(), [_load()]
    record = {
        "argv": sys.argv if argv is None else ["benchmarks/mutation.py", *argv],
        "machine": machine_info(), "tree": digest, "seed": a.seed, "sample": a.sample,
        "candidates": len(pool), "drawn": len(chosen), "skip_baselines": a.skip_baselines,
        "select": a.select,
    }  # fmt: skip

    def save():
        record.update(wall_s=time.time() - started, load_1min=loads,
                      mutants=[results[i] for i in sorted(results)])  # fmt: skip
        common.write_json(out, record)

    try:
        for i, m in numbered:
            if i in results:
                continue
            tests = selected_tests(m, cmap)
            key = " ".join(tests)
            row = dict(number=i, key=m.key, where=m.where, operator=m.operator,
                       before=m.before, after=m.after, tests=tests)  # fmt: skip
            if not tests:
                results[i] = dict(row, outcome="survived", seconds=0.0, detail="no test file")
                continue
            if key not in baselines and not a.skip_baselines:
                outcome, seconds, detail = scratch.run(tests, timeout=3600)
                baselines[key] = dict(outcome=outcome, seconds=seconds, detail=detail)
                common.write_json(baselines_path, baselines)
                print(f"baseline {key}: {outcome} in {seconds:.0f} s {detail}", flush=True)
            base = baselines.get(key, dict(outcome="survived", seconds=0.0, detail="not run"))
            if base["outcome"] != "survived":
                results[i] = dict(row, outcome="baseline-failed", seconds=0.0,
                                  detail=base["detail"])  # fmt: skip
                continue
            with scratch.mutated(m):
                outcome, seconds, detail = scratch.run(
                    tests, _timeout(base["seconds"], a.timeout_factor, a.timeout_floor)
                )
            if outcome == "survived" and m.key in EQUIVALENT:
                outcome, detail = "equivalent", EQUIVALENT[m.key]
            elif m.key in EQUIVALENT:
                detail = f"STALE EQUIVALENT entry: {detail}"
            loads.append(_load())
            results[i] = dict(row, outcome=outcome, seconds=seconds, detail=detail,
                              load_1min=loads[-1])  # fmt: skip
            print(f"{i:4d} {outcome:10s} {seconds:6.0f} s  {m.where} {m.operator}: "
                  f"{m.before} -> {m.after}  {detail[:120]}", flush=True)  # fmt: skip
            save()
    finally:
        save()
        scratch.close()
    print(summary(record))
    return 0


def reclassified(record):
    """The record with the survivors that EQUIVALENT now lists marked equivalent (a triage
    made after the run)."""
    rows = []
    for r in record["mutants"]:
        if r["outcome"] == "survived" and r["key"] in EQUIVALENT:
            r = dict(r, outcome="equivalent", detail=EQUIVALENT[r["key"]])
        rows.append(r)
    return dict(record, mutants=rows)


def summary(record) -> str:
    """The score and the survivors, as Markdown."""
    from experiments import common

    rows = record["mutants"]
    kinds = ("killed", "timeout", "error", "survived", "equivalent", "baseline-failed")
    count = {k: sum(r["outcome"] == k for r in rows) for k in kinds}
    scored = len(rows) - count["equivalent"] - count["baseline-failed"]
    secs = [r["seconds"] for r in rows if r["outcome"] != "baseline-failed"] or [0.0]
    caught = count["killed"] + count["timeout"] + count["error"]
    score = 100.0 * caught / scored if scored else float("nan")
    lines = [
        f"{len(rows)} mutants of {record['candidates']} candidates (seed {record['seed']}): "
        f"{caught} killed ({count['timeout']} by timeout, {count['error']} by error), "
        f"{count['survived']} survived, {count['equivalent']} equivalent, "
        f"{count['baseline-failed']} with failing baselines; score {score:.1f} % "
        f"({caught}/{scored}); wall {record['wall_s'] / 3600:.2f} h "
        f"({record['wall_s'] / max(len(rows), 1):.0f} s a mutant; "
        f"tests {min(secs):.0f}–{max(secs):.0f} s, median {statistics.median(secs):.0f} s), "
        f"1-min load {min(record['load_1min']):.1f}–{max(record['load_1min']):.1f}",
        "",
    ]
    left = [r for r in rows if r["outcome"] in ("survived", "equivalent")]
    if left:
        lines.append(common.markdown_table(
            [dict(n=r["number"], where=r["where"], op=r["operator"],
                  mutant=f"`{r['before']}` → `{r['after']}`", outcome=r["outcome"])
             for r in left]))  # fmt: skip
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
