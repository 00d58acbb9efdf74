"""`tracking_metrics` against values worked out by hand on a three-step record."""

import math

import numpy as np
import pytest

import nmpc_jax as nj


def record(**changes):
    """K = 3 steps of T_s = 0.2 s. Position errors e = [3, 0, 4, 1] m (a 3-4-5 triangle and
    axis offsets), heading errors [0.1, −0.2 (wrapped from 2π − 0.2), 0, 0.3] rad."""
    state = np.zeros((4, 8))
    state[:, :2] = [[3.0, 0.0], [10.0, 5.0], [20.0, 4.0], [30.0, 1.0]]
    state[:, 2] = [0.1, 2 * math.pi - 0.2, 0.0, 0.3]
    eta_ref = np.zeros((4, 3))
    eta_ref[:, :2] = [[0.0, 0.0], [10.0, 5.0], [20.0, 0.0], [30.0, 0.0]]
    fields = dict(
        time=np.arange(4) * 0.2,
        state=state,
        eta_ref=eta_ref,
        trim_n=np.full((4, 2), [50.0, 0.0]),
        measured=np.zeros((3, 6)),
        # commands [n_c, n_d]: the second asks for a reversed propeller (|n_d| > n_c)
        command=np.array([[53.0, 4.0], [10.0, 12.0], [50.0, 0.0]]),
        decided=np.zeros((3, 2)),
        applied=np.zeros((3, 2)),
        iterations=np.array([4, 10, 1]),
        result=np.array([0, 1, 0]),
        evaluations=np.zeros(3, int),
        cost=np.zeros(3),
        solve_time=np.array([0.001, 0.003, 0.002]),
        fallback=np.array([0, 0, 2]),
        abort=np.array([0, 1, 2]),
        stopped=np.zeros(3, bool),
    )
    fields.update(changes)
    return nj.Trajectory(**fields)


def test_every_metric_by_hand():
    m = nj.tracking_metrics(record(), 0.2, settle_time=0.4)
    assert m["position_error_mean_m"] == pytest.approx((3 + 0 + 4 + 1) / 4)
    assert m["position_error_max_m"] == 4.0
    assert m["position_error_rms_m"] == pytest.approx(math.sqrt((9 + 0 + 16 + 1) / 4))
    # from t = 0.4 s: samples 2 and 3
    assert m["position_error_mean_after_30s_m"] == pytest.approx(2.5)
    assert m["position_error_max_after_30s_m"] == 4.0
    assert m["heading_error_mean_rad"] == pytest.approx((0.1 + 0.2 + 0.0 + 0.3) / 4)
    assert m["validity_violations"] == 1
    # distance of each command from the trim of the sample it acts on, [50, 0]: 5, √1744, 0
    assert m["control_effort"] == pytest.approx(math.sqrt((25 + 1744 + 0) / 3))
    steps = [math.hypot(-43, 8), math.hypot(40, -12)]
    assert m["control_variation"] == pytest.approx(sum(steps) / 2)
    assert m["finite"] is True and m["fallbacks"] == 1 and m["stopped_at_s"] is None
    assert (m["iterations_mean"], m["iterations_max"], m["budget_hits"]) == (5.0, 10, 1)
    assert m["solve_time_median_s"] == 0.002 and m["solve_time_max_s"] == 0.003
    assert (m["aborts"], m["aborts_kept"]) == (2, 1)


def test_a_run_shorter_than_the_settle_time_measures_its_last_sample():
    m = nj.tracking_metrics(record(), 0.2)  # 30 s > the 0.6 s run
    assert m["position_error_mean_after_30s_m"] == m["position_error_max_after_30s_m"] == 1.0


def test_a_stopped_run_is_measured_over_its_record():
    # stopped from step 1: errors over samples 0 … 1, per-step figures over step 0
    m = nj.tracking_metrics(record(stopped=np.array([False, True, True])), 0.2, settle_time=0.2)
    assert m["position_error_mean_m"] == pytest.approx(1.5) and m["position_error_max_m"] == 3.0
    assert m["stopped_at_s"] == pytest.approx(0.2)
    assert m["validity_violations"] == 0 and m["control_effort"] == pytest.approx(5.0)
    assert m["control_variation"] == 0.0 and m["iterations_max"] == 4


def test_untimed_runs_have_no_solve_times():
    m = nj.tracking_metrics(record(solve_time=np.full(3, np.nan)), 0.2)
    assert "solve_time_median_s" not in m and "aborts" not in m
    assert "iterations_mean" not in nj.tracking_metrics(record(), 0.2, solver=False)


def test_a_fixed_iteration_solver_ends_at_max_iterations_without_a_budget_hit():
    """The real-time iteration ends every solve at MAX_ITERATIONS: with fixed_iterations only
    the other budget results (here MAX_EVALUATIONS) count."""
    R = nj.Result
    traj = record(result=np.array([R.MAX_ITERATIONS, R.MAX_EVALUATIONS, R.MAX_ITERATIONS]))
    assert nj.tracking_metrics(traj, 0.2)["budget_hits"] == 3
    assert nj.tracking_metrics(traj, 0.2, fixed_iterations=True)["budget_hits"] == 1


def test_a_failed_solve_is_no_budget_hit():
    """A budget hit ran out of its budget; LINE_SEARCH_FAILED and NONFINITE are failures,
    counted apart; CONVERGED and SKIPPED are neither (`budget_hit_codes`)."""
    R = nj.Result
    traj = record(result=np.array([R.LINE_SEARCH_FAILED, R.NONFINITE, R.MAX_EVALUATIONS]))
    m = nj.tracking_metrics(traj, 0.2)
    assert (m["budget_hits"], m["solve_failures"]) == (1, 2)
    traj = record(result=np.array([R.CONVERGED, R.SKIPPED, R.MAX_ITERATIONS]))
    m = nj.tracking_metrics(traj, 0.2)
    assert (m["budget_hits"], m["solve_failures"]) == (1, 0)


def test_fallbacks_count_the_shifted_and_the_trim_codes_not_the_recovery():
    """`fallbacks` counts codes 1 (the shifted solution) and 2 (the trims); 3 (the LQR law of
    the recovery supervisor) is `recovery_steps`."""
    m = nj.tracking_metrics(record(fallback=np.array([1, 2, 3])), 0.2, settle_time=0.4)
    assert (m["fallbacks"], m["recovery_steps"]) == (2, 1)
    m = nj.tracking_metrics(record(fallback=np.array([1, 0, 0])), 0.2, settle_time=0.4)
    assert (m["fallbacks"], m["recovery_steps"]) == (1, 0)
