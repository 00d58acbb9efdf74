"""Gather the runs of a Hydra multirun into one table and comparison plots.

    python experiments/track.py -m controller.horizon=10,20,30 current=none,paper plots=false
    python experiments/collect.py outputs/multirun/track/<date>
    python experiments/collect.py <multirun folder> --metric position_error_mean_m control_effort
    python experiments/collect.py <multirun folder> --x controller.horizon --out <folder>

A run folder is any folder below the given one (at any depth, hidden folders such as
`.submitit/` skipped) with a `.hydra/overrides.yaml`; its `metrics.json` is read in one of the
layouts the experiments write:

    track.py              {case: {controller: {metric: value}}}  -> columns case, controller
    sea_trial.py          {run: {metric: value}}  (run: integral / no_integral) -> controller
    compare_gradients.py  {"rows": [{horizon, dtype, integral, metric: value, ...}], ...}:
                          the str/bool/int entries of a row identify it (horizon, dtype,
                          integral, n_samples), the rest are metrics

The result is one long table, one row per (run, case, controller) (per (run, row) for
compare_gradients), with the run folder (relative to the multirun folder), the run's overrides
as columns (`controller.horizon`, `current`, ... with typed values, as Hydra parses them) and
every metric; written as collected.csv (full precision) and collected.md, and printed. For each
plotted metric, collected_<metric>.png shows it against each swept numeric override (x axis;
`--x` to choose), one line per controller and per value of the other swept keys; by default the
metrics of DEFAULT_METRICS that the runs have. Without a swept numeric key the swept
categorical keys are the x axis.

A run folder without a metrics.json, with one that does not parse (a half-written or broken
file) or has an unknown layout, or whose run did not finish (no summary.md or gradients.md, the
files each experiment writes last; a run that stopped after its first case) is reported on
stderr and skipped (`--partial` keeps unfinished runs); the exit status is 1 only when no run is
left. Outputs go to the multirun folder unless `--out` says otherwise.

Why a plain argparse script and not a Hydra app: it reads finished runs instead of composing a
config, takes a folder as a positional argument, and should write next to the runs it reads, not
into a new Hydra output folder of its own (which a Hydra app would create, with its own
`.hydra/`, inside outputs/ where a later collect could take it for a run).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import sys
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import matplotlib

from experiments import common

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser

from nmpc_jax.extend import is_number

DEFAULT_METRICS = (
    "position_error_mean_m",
    "position_error_max_m",
    "control_effort",
    "solve_time_median_s",
    # compare_gradients.py
    "run_adjoint_median_ms",
    "adjoint_over_ad",
)
# metrics.json files whose last write means the run has finished: each experiment writes
# metrics.json (track.py and sea_trial.py after every case) and then one of these.
FINISHED_MARKERS = ("summary.md", "gradients.md")
# Names of the nesting levels of a {name: {name: {metric: value}}} metrics.json, by depth.
LEVELS = {0: (), 1: ("controller",), 2: ("case", "controller")}
RUN = "run"

Row = dict[str, Any]


def _natural_key(text: str) -> list:
    """Sort "2" before "10" (Hydra numbers the job folders 0, 1, ..., 10, ...)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def find_runs(root: pathlib.Path) -> list[pathlib.Path]:
    """The run folders below `root` (and `root` itself): those with .hydra/overrides.yaml."""
    found = []
    for folder, subfolders, _ in os.walk(root):
        subfolders[:] = [d for d in subfolders if not d.startswith(".")]
        if (pathlib.Path(folder) / ".hydra" / "overrides.yaml").is_file():
            found.append(pathlib.Path(folder))
    return sorted(found, key=lambda p: _natural_key(p.relative_to(root).as_posix()))


def _cell_value(value: Any) -> Any:
    """A table cell: numbers, bools, strings and None as they are, anything else as text."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value, separators=(", ", ": "))
    return str(value)


def read_overrides(run_dir: pathlib.Path) -> dict[str, Any]:
    """The task overrides of a run, {key: value}, typed as Hydra parses them ("5" -> 5,
    "False" -> False, "none" -> "none"); a group override `current=none` gives key `current`,
    `+key=v` gives `key`, `key@pkg=v` gives `key@pkg`; deletions `~key` are left out."""
    lines = yaml.safe_load((run_dir / ".hydra" / "overrides.yaml").read_text(encoding="utf-8"))
    if not isinstance(lines, list):
        lines = []
    parser = OverridesParser.create()
    out = {}
    for line in map(str, lines):
        try:
            ov = parser.parse_override(line)
            if ov.is_delete():
                continue
            key = ov.key_or_group + (f"@{ov.package}" if ov.package else "")
            value = ov.value()
        except Exception:  # not parseable by Hydra's grammar: keep the text
            key, _, value = line.lstrip("+").partition("=")
        out[key] = _cell_value(value)
    return out


def _is_scalar(value: Any) -> bool:
    return value is None or isinstance(value, (bool, int, float, str))


def records(metrics: Any) -> list[tuple[Row, Row]]:
    """(labels, metrics) pairs of one metrics.json; ValueError for an unknown layout."""
    if isinstance(metrics, Mapping) and isinstance(metrics.get("rows"), list):
        out = []  # compare_gradients.py
        for row in metrics["rows"]:
            if not isinstance(row, Mapping) or not all(map(_is_scalar, row.values())):
                raise ValueError("'rows' must be a list of {key: number or text}")
            labels = {k: v for k, v in row.items() if isinstance(v, (str, bool, int))}
            out.append((labels, {k: v for k, v in row.items() if k not in labels}))
        return out

    def walk(node: Any, path: tuple[str, ...]) -> Iterable[tuple[tuple[str, ...], Row]]:
        if not isinstance(node, Mapping) or not node:
            raise ValueError(f"expected a non-empty mapping at {'/'.join(path) or 'the top'}")
        if all(_is_scalar(v) for v in node.values()):
            yield path, dict(node)
        elif all(isinstance(v, Mapping) for v in node.values()):
            for name, child in node.items():
                yield from walk(child, (*path, str(name)))
        else:
            where = "/".join(path) or "the top"
            raise ValueError(f"mixed metrics and sub-tables at {where}")

    leaves = list(walk(metrics, ()))
    depths = {len(path) for path, _ in leaves}
    if len(depths) != 1:
        raise ValueError(f"metric tables at different depths {sorted(depths)}")
    (depth,) = depths
    names = LEVELS.get(depth) or tuple(f"level_{i}" for i in range(depth))
    return [(dict(zip(names, path)), m) for path, m in leaves]


def load_run(run_dir: pathlib.Path, partial: bool = False) -> tuple[list[tuple[Row, Row]], str]:
    """(records, "") of a finished run, or ([], the reason to skip it)."""
    path = run_dir / "metrics.json"
    if not path.is_file():
        return [], "no metrics.json (the run failed, or has not written it yet)"
    try:
        metrics = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        return [], f"metrics.json does not parse ({err}): half-written or broken"
    try:
        recs = records(metrics)
    except ValueError as err:
        return [], f"metrics.json has an unknown layout: {err}"
    if not partial and not any((run_dir / m).is_file() for m in FINISHED_MARKERS):
        return [], (
            f"unfinished: metrics.json but no {' or '.join(FINISHED_MARKERS)} (the run stopped"
            " or is still running; --partial keeps it)"
        )
    return recs, ""


def _ordered_union(keys: Iterable[Iterable[str]]) -> list[str]:
    seen: dict[str, None] = {}
    for ks in keys:
        seen.update(dict.fromkeys(ks))
    return list(seen)


class Collection:
    """The long table of a multirun (or several) and what its columns are."""

    def __init__(self) -> None:
        self.rows: list[Row] = []
        self.override_keys: list[str] = []
        self.label_keys: list[str] = []
        self.metric_keys: list[str] = []
        self.runs: list[str] = []
        self.skipped: list[tuple[str, str]] = []  # (run folder, reason)

    @property
    def columns(self) -> list[str]:
        return [RUN, *self.override_keys, *self.label_keys, *self.metric_keys]

    def swept(self, keys: Sequence[str]) -> list[str]:
        """Those of `keys` that take more than one value over the rows."""
        return [k for k in keys if len({repr(r.get(k)) for r in self.rows}) > 1]

    def numeric(self, key: str) -> bool:
        values = [r[key] for r in self.rows if r.get(key) is not None]
        return bool(values) and all(is_number(v) for v in values)


def collect(roots: Sequence[pathlib.Path], partial: bool = False) -> Collection:
    """Read every run folder below `roots` (see the module docstring).

    A field of metrics.json named like an override (or `run`) gets the prefix "metrics.": e.g.
    compare_gradients' row field `integral` next to the override `integral=[true,false]`, or
    the controller of a track run next to the override `controller=lqr`.
    """
    col = Collection()
    runs = []  # (name, overrides, records)
    for root in roots:
        prefix = f"{root.name}/" if len(roots) > 1 else ""
        for run_dir in find_runs(root):
            name = prefix + (run_dir.relative_to(root).as_posix())
            try:
                ovr = read_overrides(run_dir)
            except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
                col.skipped.append((name, f".hydra/overrides.yaml does not parse: {err}"))
                continue
            recs, reason = load_run(run_dir, partial)
            if reason:
                col.skipped.append((name, reason))
                continue
            runs.append((name, ovr, recs))
    col.runs = [name for name, _, _ in runs]
    col.override_keys = _ordered_union(ovr for _, ovr, _ in runs)
    taken = {RUN, *col.override_keys}

    def rename(fields: Row) -> Row:
        return {(f"metrics.{k}" if k in taken else k): v for k, v in fields.items()}

    labels, metrics = [], []
    for name, ovr, recs in runs:
        for lab, met in recs:
            lab, met = rename(lab), rename(met)
            labels.append(lab)
            metrics.append(met)
            col.rows.append({RUN: name, **ovr, **lab, **met})
    col.label_keys = _ordered_union(labels)
    col.metric_keys = [k for k in _ordered_union(metrics) if k not in col.label_keys]
    return col


# ------------------------------------------------------------------------------------ plots

LINESTYLES = ("-", "--", ":", "-.")
MARKERS = ("o", "s", "^", "D", "v", "P", "X")


def _drop_redundant(rows: Sequence[Row], keys: list[str]) -> list[str]:
    """`keys` less those that are in one-to-one correspondence with an earlier one (e.g. the
    case `no_current` and the override `current=none`), which would only repeat it."""
    kept: list[str] = []
    for k in keys:
        values = {repr(r.get(k)) for r in rows}
        for j in kept:
            pairs = {(repr(r.get(j)), repr(r.get(k))) for r in rows}
            if len(pairs) == len(values) == len({repr(r.get(j)) for r in rows}):
                break
        else:
            kept.append(k)
    return kept


def _label(group: Row, label_keys: Sequence[str]) -> str:
    parts = [v if k in label_keys and isinstance(v, str) else f"{k}={v}" for k, v in group.items()]
    return " · ".join(parts) or "all runs"


def metric_figure(col: Collection, metric: str, x_keys: Sequence[str], title: str):
    """`metric` against each of `x_keys` (one panel each), one line per combination of the
    other swept keys (controller as line style, the rest as colour)."""
    with_metric = [r for r in col.rows if is_number(r.get(metric))]
    fig, axes = plt.subplots(
        1, len(x_keys), figsize=(5.6 * len(x_keys) + 1.8, 4.2), squeeze=False, sharey=True
    )
    for ax, x in zip(axes[0], x_keys):
        numeric_x = col.numeric(x)
        rows = [r for r in with_metric if is_number(r.get(x)) or not numeric_x]
        keys = col.swept([*col.label_keys, *col.override_keys])
        keys = _drop_redundant(rows, [k for k in keys if k != x])
        style_key = next((k for k in ("controller", "metrics.controller") if k in keys), None)
        groups: dict[tuple, dict[Any, list[float]]] = {}
        for r in rows:
            g = tuple((k, r.get(k)) for k in keys)
            groups.setdefault(g, {}).setdefault(r.get(x), []).append(float(r[metric]))
        # line style per controller, colour per the rest, in order of first appearance
        styles = _ordered_union([repr(dict(g).get(style_key))] for g in groups)
        colours = _ordered_union(
            [repr(tuple(kv for kv in g if kv[0] != style_key))] for g in groups
        )
        categories = sorted(
            {repr(r.get(x)): r.get(x) for r in rows}.values(),
            key=(lambda v: v) if numeric_x else (lambda v: _natural_key(str(v))),
        )
        for g, points in groups.items():
            xs = sorted(points, key=lambda v: v if numeric_x else _natural_key(str(v)))
            pos = xs if numeric_x else [categories.index(v) for v in xs]
            means = [sum(points[v]) / len(points[v]) for v in xs]
            i_style = styles.index(repr(dict(g).get(style_key)))
            i_col = colours.index(repr(tuple(kv for kv in g if kv[0] != style_key)))
            colour = f"C{i_col % 10}"
            ax.plot(
                pos, means, linestyle=LINESTYLES[i_style % len(LINESTYLES)],
                marker=MARKERS[i_style % len(MARKERS)], color=colour,
                label=_label(dict(g), col.label_keys),
            )  # fmt: skip
            repeats = [(p, y) for p, v in zip(pos, xs) if len(points[v]) > 1 for y in points[v]]
            if repeats:  # several runs at one point: the line is their mean, show each
                ax.scatter(*zip(*repeats), s=12, color=colour, alpha=0.5)
        if not numeric_x:
            ax.set_xticks(range(len(categories)), [str(c) for c in categories])
        elif len(categories) <= 12:  # a few swept values: ticks at them
            ax.set_xticks(categories, [str(c) for c in categories])
        ax.set_xlabel(x)
        ax.grid(True, alpha=0.3)
        if len(x_keys) > 1:  # the lines differ from panel to panel
            ax.legend(fontsize=7)
    axes[0][0].set_ylabel(metric)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if handles and len(x_keys) == 1:
        fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_keys(col: Collection, requested: Sequence[str] | None) -> tuple[list[str], str]:
    """The x keys (and a note): the requested ones, else the swept numeric overrides and
    numeric labels (e.g. compare_gradients' horizon), else the swept categorical overrides."""
    if requested:
        known = set(col.columns)
        return [k for k in requested if k in known], ""
    swept = col.swept([*col.override_keys, *col.label_keys])
    numeric = [k for k in swept if col.numeric(k) and k in col.override_keys]
    numeric += [k for k in swept if col.numeric(k) and k in col.label_keys]
    if numeric:
        return numeric, ""
    categorical = col.swept(col.override_keys)
    note = (
        "no swept numeric key: plotting against the swept categorical keys" if categorical else ""
    )
    return categorical, note


def _file_part(name: str) -> str:
    return re.sub(r"[^\w.-]+", "_", name)


# ------------------------------------------------------------------------------------ main


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        description="Gather the runs of a Hydra multirun into collected.csv/.md and plots.",
    )
    ap.add_argument("folders", nargs="+", type=pathlib.Path, help="multirun folder(s)")
    ap.add_argument(
        "--metric", nargs="+", default=None,
        help=f"metrics to plot (default: those of {', '.join(DEFAULT_METRICS)} present)",
    )  # fmt: skip
    ap.add_argument(
        "--x", nargs="+", default=None,
        help="x-axis columns of the plots (default: every swept numeric override)",
    )  # fmt: skip
    ap.add_argument("--out", type=pathlib.Path, default=None, help="default: the first folder")
    ap.add_argument("--partial", action="store_true", help="keep unfinished runs")
    ap.add_argument("--no-plots", action="store_true", help="only the table")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    for folder in args.folders:
        if not folder.is_dir():
            print(f"error: {folder} is not a folder", file=sys.stderr)
            return 2
    col = collect(args.folders, partial=args.partial)
    for name, reason in col.skipped:
        print(f"skipped run {name}: {reason}", file=sys.stderr)
    if not col.rows:
        where = ", ".join(map(str, args.folders))
        print(f"error: no finished run with a readable metrics.json below {where}", file=sys.stderr)
        return 1
    out = args.out or args.folders[0]
    md = common.write_table(col.rows, out / "collected.csv", out / "collected.md", col.columns)
    print(md, end="")
    print(
        f"{len(col.runs)} runs, {len(col.rows)} rows, {len(col.skipped)} skipped;"
        f" swept: {', '.join(col.swept(col.override_keys)) or 'nothing'}",
        file=sys.stderr,
    )
    written = [out / "collected.csv", out / "collected.md"]
    if not args.no_plots:
        x_keys, note = plot_keys(col, args.x)
        if note:
            print(note, file=sys.stderr)
        if args.x and len(x_keys) < len(args.x):
            missing = sorted(set(args.x) - set(x_keys))
            print(f"--x: no column {', '.join(missing)}", file=sys.stderr)
        present = {k for k in col.metric_keys if any(is_number(r.get(k)) for r in col.rows)}
        if args.metric:
            metrics = [m for m in args.metric if m in present]
            for m in sorted(set(args.metric) - present):
                print(f"--metric: {m} is not a numeric metric of these runs", file=sys.stderr)
        else:
            metrics = [m for m in DEFAULT_METRICS if m in present]
        if not x_keys:
            print("no plots: nothing was swept", file=sys.stderr)
        elif not metrics:
            print("no plots: none of the metrics is present (see --metric)", file=sys.stderr)
        else:
            title_root = " + ".join(f.resolve().name for f in args.folders)
            for metric in metrics:
                fig = metric_figure(col, metric, x_keys, f"{metric} — {title_root}")
                path = out / f"collected_{_file_part(metric)}.png"
                common.write_figure(path, fig, dpi=120, bbox_inches="tight")
                plt.close(fig)
                written.append(path)
    print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
