"""`path_metrics` (spec §11) on synthetic records with known answers, one run and a batch."""

import contextlib
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

TS = 0.5
LINE = nj.line_arc_path([100.0], [0.0])  # from (0, 0) north to (100, 0)


def along(s, offset):
    """Positions at arc lengths s: (n,) on LINE, `offset` m to starboard (east): (n, 2)."""
    return np.stack([s, np.full_like(s, offset)], axis=1)


def cruise(offset, stop_at=None, steps=260):
    """1 m/s along LINE at `offset` m (stopping at `stop_at` m, or at the end)."""
    s = np.minimum(np.arange(steps + 1) * TS, 100.0 if stop_at is None else stop_at)
    return along(s, offset)


def test_a_parallel_offset():
    """d = 2 m off the line: mean = max = 2 after 30 s; s* = t, so the first t with
    s* ≥ 99.5 m is 99.5 s and the mean speed S / 99.5 s."""
    m = nj.path_metrics(cruise(2.0), TS, LINE)
    assert m["cross_track_error_mean_after_30s_m"] == pytest.approx(2.0, abs=1e-12)
    assert m["cross_track_error_max_after_30s_m"] == pytest.approx(2.0, abs=1e-12)
    assert m["completion_time_s"] == 99.5
    assert m["along_track_speed_mean_mps"] == pytest.approx(100.0 / 99.5, rel=1e-15)
    assert m["lost"] is False
    json.dumps(m)


def test_records_of_a_parallel_offset_and_a_stop():
    """e = |d| at every sample, s* = t up to the stop (60 m), then 60 m."""
    e, s = nj.path_records(cruise(-1.5, stop_at=60.0, steps=160), LINE)
    t = np.arange(161) * TS
    np.testing.assert_allclose(e, 1.5, atol=1e-12)
    np.testing.assert_allclose(s, np.minimum(t, 60.0), atol=1e-12)
    with pytest.raises(ValueError, match="^positions"):
        nj.path_records(np.zeros((3, 3)), LINE)


def test_the_path_following_figure_draws_each_record_and_the_schedule():
    from nmpc_jax.analysis import plotting

    t = np.arange(161) * TS
    e, s = nj.path_records(cruise(1.0, steps=160), LINE)
    sched = (np.asarray(jax.vmap(nj.line_arc_path([100.0], [0.0], speeds=[0.8]).scheduled_time)(
        jnp.linspace(0.0, 100.0, 11))), np.linspace(0.0, 100.0, 11))  # fmt: skip
    fig = plotting.path_following_figure({"A": (t, e, s), "B": (t, 2 * e, s)}, sched)
    _, progress, speed = fig.axes
    assert [len(ax.lines) for ax in fig.axes] == [2, 3, 3]
    np.testing.assert_allclose(progress.lines[-1].get_xdata(), np.linspace(0, 125, 11))
    np.testing.assert_allclose(speed.lines[-1].get_ydata(), 0.8)  # the assigned speed
    # the craft's own speed along the path, 1 m/s, away from the ends of the smoothing
    np.testing.assert_allclose(speed.lines[0].get_ydata()[10:150], 1.0, atol=1e-9)
    plotting.plt.close(fig)


def test_a_craft_that_stops_never_completes():
    m = nj.path_metrics(cruise(-1.0, stop_at=60.0), TS, LINE)
    assert m["completion_time_s"] is None and m["along_track_speed_mean_mps"] is None
    assert m["cross_track_error_max_after_30s_m"] == pytest.approx(1.0, abs=1e-12)
    assert m["lost"] is False


def test_after_30s_and_lost():
    """The error is 60 m until 30 s, then 3 m: the figures after 30 s see only the 3 m, `lost`
    the 60 m. A run shorter than 30 s is measured at its last sample."""
    pos = cruise(3.0)
    pos[: int(30.0 / TS), 1] = 60.0
    m = nj.path_metrics(pos, TS, LINE)
    assert m["cross_track_error_max_after_30s_m"] == pytest.approx(3.0, abs=1e-12)
    assert m["lost"] is True
    short = along(np.array([0.0, 0.5, 1.0]), 0.0)
    short[-1, 1] = 4.0
    m = nj.path_metrics(short, TS, LINE)
    assert m["cross_track_error_mean_after_30s_m"] == pytest.approx(4.0, abs=1e-12)
    m = nj.path_metrics(short, TS, LINE, settle_time=0.0)
    assert m["cross_track_error_mean_after_30s_m"] == pytest.approx(4.0 / 3, abs=1e-12)


def test_lost_is_strictly_beyond_50_m():
    """spec §11: lost when e_k > 50 m; exactly 50 m is not lost."""
    assert nj.path_metrics(cruise(50.0), TS, LINE)["lost"] is False
    assert nj.path_metrics(cruise(50.0 + 1e-9), TS, LINE)["lost"] is True


def test_a_non_finite_position_is_lost():
    pos = cruise(0.5)
    pos[100:] = np.nan
    m = nj.path_metrics(pos, TS, LINE)
    assert m["lost"] is True and m["completion_time_s"] is None
    assert m["cross_track_error_max_after_30s_m"] == math.inf


def test_a_batch_equals_its_runs():
    runs = [cruise(2.0), cruise(-1.0, stop_at=60.0), cruise(0.0)]
    batch = nj.path_metrics(np.stack(runs), TS, LINE)
    for b, run in enumerate(runs):
        one = nj.path_metrics(run, TS, LINE)
        assert {key: value[b] for key, value in batch.items()} == one
    json.dumps(batch)


def test_the_timed_reference_on_the_paper_path():
    """The reference flown on schedule: no cross-track error; s* = 117 + (t − 102) on the
    circle reaches S − 0.5 = 341.5 m at t = 326.5 s, the first sample after it 326.6 s."""
    vehicle = nj.delfimx()
    path = nj.path_from_sections(nj.paper_sections(), vehicle)
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), 0.2, 0)
    m = nj.path_metrics(np.asarray(ref.eta)[:, :2], 0.2, path)
    assert m["cross_track_error_max_after_30s_m"] < 1e-9
    assert m["completion_time_s"] == pytest.approx(326.6, abs=1e-9)
    assert m["along_track_speed_mean_mps"] == pytest.approx(342.0 / 326.6, rel=1e-12)
    assert m["lost"] is False


@contextlib.contextmanager
def compiles():
    """Counts the XLA compilations inside the block: yields a list that gets one entry each."""
    seen = []

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            seen.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def test_no_recompile_for_new_records_and_paths():
    nj.path_metrics(cruise(2.0), TS, LINE)
    other = nj.line_arc_path([80.0], [0.01])  # (with speeds, a new structure would compile)
    with compiles() as seen:
        nj.path_metrics(cruise(1.0), TS, other)  # new values, same shapes
    assert seen == []


@pytest.mark.parametrize(
    "args, key",
    [
        ((np.zeros((3, 3)), TS), "positions"),
        ((np.zeros((3, 2)), 0.0), "sample_time"),
        ((np.zeros((3, 2)), TS, -1.0), "settle_time"),
    ],
)
def test_refusals(args, key):
    positions, sample_time, *rest = args
    with pytest.raises(ValueError, match=rf"^{key}: "):
        nj.path_metrics(jnp.asarray(positions), sample_time, LINE, *rest)
