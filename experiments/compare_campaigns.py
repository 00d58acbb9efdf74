"""Two Monte Carlo campaigns on the same draws, compared controller by controller.

    python experiments/compare_campaigns.py <folder A> <folder B> [--controllers nmpc ...]

A and B are output folders of experiments/monte_carlo.py (e.g. one with the paper's BFGS,
one with `controller.solver=gauss_newton solver=rti`). Runs are matched by their index; the
campaigns must share their draws there (common random numbers: the same seed gives run i the
same current, coefficients, lag, offset and noise key whatever the number of runs), which is
checked, so a difference is the controllers' and not the sea's. On the n common runs, per
controller found in both:

- the per-run mean position error after 30 s, e_A and e_B [m]: the medians; the two-sample
  Kolmogorov–Smirnov statistic D = sup_e |F_A(e) − F_B(e)| and its p-value (are the two
  distributions equal?), in which a lost run counts as an infinite error (as in the
  campaign's own quantiles); the paired Wilcoxon signed-rank p-value and the median of
  e_B − e_A over the runs lost in neither (does B do better or worse on the same sea?);
- the lost, diverged and non-finite counts with Wilson 95 % intervals, and McNemar's exact
  test on the discordant pairs (runs lost by one campaign only): p = P(Bin(m, ½) as extreme),
  m the discordant count.

A KS test at level α resolves D ≳ 1.36 √(2/n) (0.03 at n = 4,000). It prints a markdown table
and writes comparison.json and comparison.md into ``--out`` (default: folder B).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import re
import sys

import numpy as np

from experiments import common

METRIC = "error_mean_after_30s"
SPEED_BIN = 0.1  # m/s, the current-speed bins of the lost counts
DRAWS = ("current", "factors", "motor_time_constant", "offset", "noise_key")
_CHUNK = re.compile(r"^(?P<name>.+)_(?P<a>\d{6})-(?P<b>\d{6})\.npz$")


def load_runs(folder: pathlib.Path) -> dict[str, dict[str, np.ndarray]]:
    """{controller: {field: array over runs, sorted by run index}} from a campaign's chunks."""
    chunks = folder / "chunks"
    if not chunks.is_dir():
        raise ValueError(f"folder: {folder} has no chunks/ (not a Monte Carlo output folder)")
    parts: dict[str, list[dict]] = {}
    for path in sorted(chunks.glob("*.npz")):
        match = _CHUNK.match(path.name)
        if match is None:
            continue
        with np.load(path) as data:
            parts.setdefault(match["name"], []).append(
                {k: data[k] for k in data.files if k != "fingerprint"}
            )
    runs = {}
    for name, ps in parts.items():
        joined = {k: np.concatenate([p[k] for p in ps]) for k in ps[0]}
        order = np.argsort(joined["index"], kind="stable")
        runs[name] = {k: v[order] for k, v in joined.items()}
    return runs


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n (95 % at z = 1.96)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided exact McNemar p-value of paired booleans a, b (discordant pairs ~ Bin(m, ½))."""
    from scipy import stats

    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    m = only_a + only_b
    return 1.0 if m == 0 else float(stats.binomtest(only_a, m, 0.5).pvalue)


def _quantile(x: np.ndarray, q: float) -> float:
    """The q-quantile as one of the values (inverted CDF: defined where some are infinite)."""
    return float(np.quantile(x, q, method="inverted_cdf"))


def compare(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict:
    """The comparison of one controller's runs in two campaigns (module docstring)."""
    from scipy import stats

    common, ia, ib = np.intersect1d(a["index"], b["index"], return_indices=True)
    if common.size == 0:
        raise ValueError("folders: the two campaigns have no run index in common")
    a = {k: v[ia] for k, v in a.items()}
    b = {k: v[ib] for k, v in b.items()}
    for field in DRAWS:
        if field in a and field in b and not np.array_equal(a[field], b[field]):
            raise ValueError(
                f"folders: run draws differ in '{field}' (other seed or draw ranges): "
                "the campaigns are not on the same sea"
            )
    n = int(common.size)
    lost_a, lost_b = a["lost"].astype(bool), b["lost"].astype(bool)
    ea = np.where(lost_a | a["nonfinite"].astype(bool), np.inf, a[METRIC])
    eb = np.where(lost_b | b["nonfinite"].astype(bool), np.inf, b[METRIC])
    ks = stats.ks_2samp(ea, eb)
    both = np.isfinite(ea) & np.isfinite(eb)
    diff = eb[both] - ea[both]
    wil = stats.wilcoxon(ea[both], eb[both]).pvalue if np.any(diff != 0) else 1.0
    out = {
        "runs": n,
        "index_range": [int(common[0]), int(common[-1])],
        METRIC: {
            "median_a": _quantile(ea, 0.5),
            "median_b": _quantile(eb, 0.5),
            "q95_a": _quantile(ea, 0.95),
            "q95_b": _quantile(eb, 0.95),
            "ks_D": float(ks.statistic),
            "ks_p": float(ks.pvalue),
            "paired_runs": int(both.sum()),
            "paired_median_difference": float(np.median(diff)) if diff.size else 0.0,
            "wilcoxon_p": float(wil),
        },
    }
    for field in ("lost", "diverged", "nonfinite"):
        fa, fb = a[field].astype(bool), b[field].astype(bool)
        out[field] = {
            "a": int(fa.sum()),
            "b": int(fb.sum()),
            "a_interval": wilson(int(fa.sum()), n),
            "b_interval": wilson(int(fb.sum()), n),
            "both": int(np.sum(fa & fb)),
            "mcnemar_p": mcnemar_exact(fa, fb),
        }
    speed = np.hypot(a["current"][:, 0], a["current"][:, 1]) if "current" in a else None
    if speed is not None:
        bin_of = np.floor(speed / SPEED_BIN + 1e-9).astype(int)
        out["lost_by_current_speed"] = [
            {"speed": [j * SPEED_BIN, (j + 1) * SPEED_BIN], "runs": int(m.sum()),
             "a": int(lost_a[m].sum()), "b": int(lost_b[m].sum())}
            for j in range(int(bin_of.max()) + 1)
            for m in [bin_of == j]
        ]  # fmt: skip
    for field in ("iterations_mean", "seconds"):
        out[field] = [float(a[field].mean()), float(b[field].mean())]
    return out


def table(result: dict, label_a: str, label_b: str) -> str:
    """The comparison as a markdown table, a row per controller."""
    rows = [
        f"A = {label_a}, B = {label_b}; error = mean position error after 30 s [m], lost = ∞",
        "",
        "| controller | runs | median A → B | q95 A → B | KS D (p) | paired median B − A "
        "(Wilcoxon p) | lost A → B (McNemar p) | diverged A → B (McNemar p) | non-finite |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in result.items():
        e, lo, dv, nf = r[METRIC], r["lost"], r["diverged"], r["nonfinite"]
        rows.append(
            f"| {name} | {r['runs']} | {e['median_a']:.3f} → {e['median_b']:.3f} | "
            f"{e['q95_a']:.2f} → {e['q95_b']:.2f} | {e['ks_D']:.3f} ({e['ks_p']:.2g}) | "
            f"{e['paired_median_difference']:+.4f} ({e['wilcoxon_p']:.2g}) | "
            f"{lo['a']} → {lo['b']} ({lo['mcnemar_p']:.2g}) | "
            f"{dv['a']} → {dv['b']} ({dv['mcnemar_p']:.2g}) | {nf['a']} → {nf['b']} |"
        )
    bins = [r.get("lost_by_current_speed") for r in result.values()]
    if bins and all(bins):
        heads = [f"{b['speed'][0]:.1f}–{b['speed'][1]:.1f}" for b in bins[0]]
        rows += ["", "Lost A → B by current speed [m/s] (runs per bin in the header):", "",
                 "| controller | " + " | ".join(f"{h} ({b['runs']})" for h, b in
                                               zip(heads, bins[0])) + " |",
                 "|---|" + "---|" * len(heads)]  # fmt: skip
        for name, r in result.items():
            cells = [f"{b['a']} → {b['b']}" for b in r["lost_by_current_speed"]]
            rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=pathlib.Path, help="campaign folder A")
    parser.add_argument("b", type=pathlib.Path, help="campaign folder B")
    parser.add_argument("--controllers", nargs="*", help="default: every one in both")
    parser.add_argument("--out", type=pathlib.Path, help="where to write (default: folder B)")
    args = parser.parse_args(argv)
    try:
        import scipy  # noqa: F401
    except ImportError:
        raise SystemExit("compare_campaigns needs scipy: pip install -e '.[bench]'") from None
    runs_a, runs_b = load_runs(args.a), load_runs(args.b)
    names = args.controllers or [n for n in runs_a if n in runs_b]
    for name in names:
        for folder, runs in ((args.a, runs_a), (args.b, runs_b)):
            if name not in runs:
                raise SystemExit(f"--controllers: '{name}' has no chunks in {folder} "
                                 f"(it has {sorted(runs)})")  # fmt: skip
    if not names:
        raise SystemExit("--controllers: the two folders have no controller in common")
    result = {name: compare(runs_a[name], runs_b[name]) for name in names}
    text = table(result, str(args.a), str(args.b))
    print(text)
    out = args.out or args.b
    out.mkdir(parents=True, exist_ok=True)
    common.write_text(out / "comparison.md", text)
    common.write_json(out / "comparison.json", {"a": args.a, "b": args.b, "controllers": result})
    return result


if __name__ == "__main__":
    sys.exit(main() and 0)
