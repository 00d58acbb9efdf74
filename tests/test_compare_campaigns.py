"""experiments/compare_campaigns.py on synthetic chunk folders (no simulation)."""

import json

import numpy as np
import pytest

from experiments import compare_campaigns as cc


def write_campaign(folder, name, errors, lost, start=0, chunk=4, seed=0):
    """Chunk files of `name` as experiments/monte_carlo.py writes them (the fields read)."""
    (folder / "chunks").mkdir(parents=True, exist_ok=True)
    n = len(errors)
    rng = np.random.default_rng(seed)
    current = np.random.default_rng(1).normal(size=(start + n, 3))[start:]
    for a in range(0, n, chunk):
        b = min(a + chunk, n)
        idx = np.arange(start + a, start + b)
        np.savez(
            folder / "chunks" / f"{name}_{idx[0]:06d}-{idx[-1]:06d}.npz",
            fingerprint=np.asarray("x"),
            index=idx,
            current=current[a:b],
            error_mean_after_30s=np.asarray(errors[a:b], float),
            lost=np.asarray(lost[a:b], bool),
            diverged=np.asarray(lost[a:b], bool),
            nonfinite=np.zeros(b - a, bool),
            iterations_mean=rng.uniform(1, 2, b - a),
            seconds=rng.uniform(0.1, 0.2, b - a),
        )


def test_equal_campaigns_are_equal_and_a_shift_is_found(tmp_path):
    e = np.linspace(0.1, 2.0, 40)
    lost = np.zeros(40, bool)
    lost[[3, 7]] = True
    write_campaign(tmp_path / "a", "nmpc", e, lost)
    write_campaign(tmp_path / "b", "nmpc", e, lost)
    shifted = e + 5.0  # every run worse: the distributions no longer overlap
    lost_b = lost.copy()
    lost_b[[10, 11, 12, 13, 14, 15, 16, 17]] = True
    write_campaign(tmp_path / "c", "nmpc", shifted, lost_b)

    same = cc.main([str(tmp_path / "a"), str(tmp_path / "b")])["nmpc"]
    assert same["runs"] == 40
    assert same[cc.METRIC]["ks_D"] == 0.0 and same[cc.METRIC]["ks_p"] == 1.0
    assert same[cc.METRIC]["median_a"] == same[cc.METRIC]["median_b"]
    assert same["lost"]["a"] == same["lost"]["b"] == same["lost"]["both"] == 2
    assert same["lost"]["mcnemar_p"] == 1.0

    worse = cc.main([str(tmp_path / "a"), str(tmp_path / "c")])["nmpc"]
    # the two runs lost in both are ∞ in both: D = 38 / 40
    assert worse[cc.METRIC]["ks_D"] == pytest.approx(0.95) and worse[cc.METRIC]["ks_p"] < 1e-10
    assert worse[cc.METRIC]["paired_median_difference"] == pytest.approx(5.0)
    assert worse[cc.METRIC]["paired_runs"] == 30  # lost in neither
    assert worse["lost"]["b"] == 10
    bins = worse["lost_by_current_speed"]
    assert sum(b["runs"] for b in bins) == 40 and sum(b["b"] for b in bins) == 10
    # 8 discordant pairs, all one way: p = 2 · 0.5⁸
    assert worse["lost"]["mcnemar_p"] == pytest.approx(2 * 0.5**8)
    record = json.loads((tmp_path / "c" / "comparison.json").read_text())
    assert record["controllers"]["nmpc"]["lost"]["b"] == 10
    assert "| nmpc | 40 |" in (tmp_path / "c" / "comparison.md").read_text()


def test_only_common_runs_are_compared(tmp_path):
    write_campaign(tmp_path / "a", "lqr", np.arange(12.0), np.zeros(12, bool))
    write_campaign(tmp_path / "b", "lqr", np.arange(4.0, 12.0), np.zeros(8, bool), start=4)
    r = cc.main([str(tmp_path / "a"), str(tmp_path / "b")])["lqr"]
    assert r["runs"] == 8 and r["index_range"] == [4, 11]
    assert r[cc.METRIC]["ks_D"] == 0.0


def test_other_draws_and_missing_controllers_are_refused(tmp_path):
    write_campaign(tmp_path / "a", "nmpc", np.ones(8), np.zeros(8, bool))
    write_campaign(tmp_path / "b", "nmpc", np.ones(8), np.zeros(8, bool))
    for path in (tmp_path / "b" / "chunks").glob("*.npz"):
        with np.load(path) as z:
            fields = dict(z)
        fields["current"] = fields["current"] + 0.1  # another sea
        np.savez(path, **fields)
    with pytest.raises(ValueError, match="^folders: run draws differ in 'current'"):
        cc.main([str(tmp_path / "a"), str(tmp_path / "b")])
    with pytest.raises(SystemExit, match="^--controllers: 'lqr' has no chunks"):
        cc.main([str(tmp_path / "a"), str(tmp_path / "b"), "--controllers", "lqr"])
    with pytest.raises(ValueError, match="^folder: .* has no chunks/"):
        cc.main([str(tmp_path / "a"), str(tmp_path / "nowhere")])


def test_wilson_interval():
    lo, hi = cc.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = cc.wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
