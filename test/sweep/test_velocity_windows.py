"""The velocity target's window: from the estimator's declared convergence (its STATUS_NOT_CONVERGED cleared), with the
whole run's figure and the convergence time beside it (loco_sweep.case.velocity_windows, targets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loco_sweep import targets
from loco_sweep.case import velocity_windows
from loco_core.signals import STATUS_NOT_CONVERGED, STATUS_RADAR_STALE

DT = 1e-3


def _run(errors: np.ndarray, flagged: np.ndarray) -> dict:
    t = np.arange(errors.size) * DT + 3.0  # stamps need not start at 0
    truth = np.full(errors.size, 10.0)
    status = np.where(flagged, STATUS_NOT_CONVERGED | STATUS_RADAR_STALE, STATUS_RADAR_STALE)
    return velocity_windows(t, truth, {"velocity": truth + errors, "status": status.astype(float)})


def test_the_window_starts_after_the_last_not_converged_sample():
    errors = np.full(1000, 0.004)
    errors[0], errors[150], errors[260], errors[700] = -0.05, 0.03, -0.011, 0.009
    flagged = np.arange(1000) < 250
    w = _run(errors, flagged)
    assert w["declared_convergence_s"] == pytest.approx(0.25, abs=1e-12)
    assert w["velocity_max_abs_error_from_convergence_mps"] == pytest.approx(0.011, rel=1e-9)
    assert w["velocity_max_abs_error_whole_run_mps"] == pytest.approx(0.05, rel=1e-9)


def test_a_flag_raised_again_restarts_the_window_and_one_never_cleared_gives_none():
    errors = np.full(500, 0.001)
    errors[300] = 0.02
    flagged = (np.arange(500) < 200) | ((np.arange(500) >= 290) & (np.arange(500) < 310))  # a re-initialisation
    w = _run(errors, flagged)
    assert w["declared_convergence_s"] == pytest.approx(0.31, abs=1e-12)
    assert w["velocity_max_abs_error_from_convergence_mps"] == pytest.approx(0.001, rel=1e-9)
    w = _run(errors, np.ones(500, bool))
    assert w["declared_convergence_s"] is None and w["velocity_max_abs_error_from_convergence_mps"] is None
    assert w["velocity_max_abs_error_whole_run_mps"] == pytest.approx(0.02, rel=1e-9)


def test_a_non_finite_estimate_is_an_infinite_error():
    errors = np.full(100, 0.001)
    errors[50] = math.nan
    w = _run(errors, np.arange(100) < 10)
    assert w["velocity_max_abs_error_from_convergence_mps"] == math.inf
    assert w["velocity_max_abs_error_whole_run_mps"] == math.inf


def _metrics(from_convergence, whole, fixed):
    e = {"velocity_max_abs_error_mps": fixed}
    if from_convergence is not None:
        e.update(
            velocity_max_abs_error_from_convergence_mps=from_convergence,
            velocity_max_abs_error_whole_run_mps=whole,
            declared_convergence_s=0.2,
        )
    return {"estimators": {"simplified": e}}


def test_the_target_judges_the_window_from_convergence_and_older_records_by_their_own_figure():
    """The share counts the from-convergence figure when a record has it (not the whole run's, nor robustness's
    fixed window), and robustness's velocity_max_abs_error_mps for records written before it."""
    metrics = [
        _metrics(0.01, 0.05, 0.03),
        _metrics(0.02, 0.02, 0.01),
        _metrics(None, None, 0.015),
        _metrics(None, None, 0.017),
    ]
    assert targets._velocity_share(metrics) == 0.5  # 0.01 yes, 0.02 no, 0.015 yes, 0.017 no
    assert targets._velocity_error(metrics[0]["estimators"]["simplified"]) == 0.01


def test_the_targets_table_shows_both_velocity_figures_and_the_convergence_time():
    def record(from_convergence, whole, converged):
        e = {
            "slip_ratio_max_abs_error": 0.01,
            "adhesion_force_max_abs_error_outside_transients_N": 100.0,
            "velocity_max_abs_error_mps": from_convergence,
            "velocity_max_abs_error_from_convergence_mps": from_convergence,
            "velocity_max_abs_error_whole_run_mps": whole,
            "declared_convergence_s": converged,
        }
        metrics = {
            "excursion_events": [],
            "max_suppression_s": 0.0,
            "max_slip_velocity_all_mps": 0.5,
            "adhesion_utilisation": 0.98,
            "impulse_share_of_possible": 0.9,
            "torsional_amplitude_mps": {"max_mps": {"11": 0.01}},
            "estimators": {"simplified": e},
        }
        return {"status": "ok", "metrics": metrics, "factors": {"controller": "robust"}, "scenario": {}}

    cells = targets.row("robust", [record(0.01, 0.03, 0.2), record(0.02, 0.02, 0.2), record(0.005, 0.01, 0.4)])
    columns = dict(zip(targets.COLUMNS, cells))
    assert columns["velocity error <= 0.016 m/s: from declared convergence / whole run"] == "2/3 / 1/3"
    assert columns["declared convergence: median / max, s"] == "0.20 / 0.40"
