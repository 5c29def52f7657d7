"""One sweep case: the offline closed loop of its scenario, reduced to the robustness metrics.

`run_case(payload)` is what a Dask worker runs (and the benchmark's sequential loop): it
never raises for a failing case, it returns a record with status "failed" and the error.
`metrics_from_bag()` computes the same metrics from a bag (`loco offline` of the case's
scenario file), through the same arrays: the two are equal to the last bit.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Any, Hashable, Mapping, Sequence, cast

import numpy as np

from loco_analysis import robustness
from loco_sweep.numerics import numeric_environment
from loco_core import messages as m
from loco_core.params import AdhesionLevel, LocoParameters
from loco_core.scenario import Scenario, adhesion_level, scenario_from_text
from loco_core.signals import LEVEL_CODES

if TYPE_CHECKING:
    from loco_offline.closed_loop import Recording
    from loco_slip_control.reference import ReferenceTables

PEAK_LOAD_RANGE = (0.3, 1.7)
"""Wheel loads of the peak tables, as fractions of the static wheel load (clamped beyond)."""
PEAK_LOADS = 29  # 5 % steps


_TABLES: dict[tuple[object, ...], ReferenceTables] = {}


def _peak_tables(params: LocoParameters, cache: bool = True) -> ReferenceTables:
    """The peak tables of params.adhesion_levels on the metrics' grid (cached per process unless `cache` is False)."""
    from loco_slip_control.reference import build_reference_tables

    key = (params.polach, params.adhesion_levels, params.masses, params.environment, params.traction)  # all they use
    if key in _TABLES:
        return _TABLES[key]
    tables = build_reference_tables(params, load_range=PEAK_LOAD_RANGE, n_loads=PEAK_LOADS)
    if cache:
        _TABLES[key] = tables
    return tables


def peak_function(params: LocoParameters) -> robustness.PeakFunction:
    """(level codes, Q, v) -> (lambda_peak, mu_peak) of the true level: Polach peaks, tabulated once per process."""
    tables = _peak_tables(params)
    index_of_code = {LEVEL_CODES[name]: n for n, name in enumerate(tables.level_names)}

    def peaks(codes: np.ndarray, wheel_load: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        index = np.array([index_of_code.get(int(c), -1) for c in codes])
        known = index >= 0
        lam, mu = tables.peak_arrays(np.where(known, index, 0), wheel_load, velocity)
        return np.where(known, lam, np.nan), np.where(known, mu, np.nan)

    return peaks


def adhesion_peak_function(params: LocoParameters, levels: Sequence[AdhesionLevel]) -> robustness.PeakFunction:
    """(index into `levels`, Q, v) -> (lambda_peak, mu_peak) of any Polach parameters, NaN for an index outside:
    the named levels' from the per-process tables, the others' (conditions, explicit parameters) tabulated on the
    same grid here (not cached: a sweep's drawn conditions rarely repeat)."""
    extra = tuple(dict.fromkeys(level for level in levels if level not in params.adhesion_levels))
    named = _peak_tables(params)
    others = _peak_tables(dataclasses.replace(params, adhesion_levels=extra), cache=False) if extra else None
    rows = [
        (named, params.adhesion_levels.index(level))
        if level in params.adhesion_levels
        else (cast("ReferenceTables", others), extra.index(level))  # not None: the level is among `extra`
        for level in levels
    ]

    def peaks(index: np.ndarray, wheel_load: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        index, wheel_load, velocity = (np.asarray(a) for a in (index, wheel_load, velocity))
        lam, mu = np.full(wheel_load.shape, np.nan), np.full(wheel_load.shape, np.nan)
        for i, (tables, row) in enumerate(rows):
            mask = index == i
            if mask.any():
                lam[mask], mu[mask] = tables.peak_arrays(
                    np.full(int(mask.sum()), row), wheel_load[mask], velocity[mask]
                )
        return lam, mu

    return peaks


def true_adhesion(
    scenario: Scenario, params: LocoParameters, periods: int
) -> tuple[np.ndarray, tuple[AdhesionLevel, ...]]:
    """(index (periods,), levels): the true Polach parameters of PCC period k are levels[index[k]], from the
    scenario's adhesion schedule at t_k (the truth's level code names only the nearest named level)."""
    values = [scenario.level_at(k * scenario.dt) for k in range(periods)]
    distinct = {value: i for i, value in enumerate(dict.fromkeys(values))}
    levels = tuple(adhesion_level(value, params.adhesion_levels) for value in distinct)
    return np.array([distinct[value] for value in values], dtype=int), levels


def demand_function(params: LocoParameters) -> robustness.DemandFunction:
    """(notch, v) -> F_t of (2.1) for the whole locomotive, N."""
    from loco_core.traction import tractive_effort

    def demand(notch: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        out = np.zeros_like(velocity, dtype=float)
        for value in np.unique(notch):
            mask = notch == value
            out[mask] = tractive_effort(float(value), velocity[mask], params.traction)
        return out

    return demand


def velocity_windows(
    time_s: np.ndarray, truth_velocity: np.ndarray, estimate: Mapping[str, np.ndarray]
) -> dict[str, float | None]:
    """The estimated velocity's largest error over two windows, and the time that separates them.

    declared_convergence_s: from the run's start to the first sample after the last one the estimator flagged
        STATUS_NOT_CONVERGED (None if its last sample is still flagged): from there it declares its estimate valid,
        and the controller uses it (its default invalid-status mask; docs/estimator.md).
    velocity_max_abs_error_from_convergence_mps: the largest |v_hat - v| from that sample on (None if never).
    velocity_max_abs_error_whole_run_mps: over every sample the estimator published (its start included, where a
        wheel-based velocity is off by the wheels' unknown wear).
    A non-finite estimate counts as an infinite error.
    """
    from loco_core.signals import STATUS_NOT_CONVERGED

    t = np.asarray(time_s, dtype=float)
    error = np.abs(np.asarray(estimate["velocity"], dtype=float) - np.asarray(truth_velocity, dtype=float))
    error = np.where(np.isfinite(error), error, np.inf)
    flagged = np.flatnonzero(np.asarray(estimate["status"]).astype(np.int64) & STATUS_NOT_CONVERGED)
    first = int(flagged[-1]) + 1 if flagged.size else 0
    converged = first < t.size
    return {
        "declared_convergence_s": float(t[first] - t[0]) if converged else None,
        "velocity_max_abs_error_from_convergence_mps": float(error[first:].max()) if converged else None,
        "velocity_max_abs_error_whole_run_mps": float(error.max()) if error.size else None,
    }


def case_metrics(
    scenario: Scenario,
    params: LocoParameters,
    stamps_ns: np.ndarray,
    truth: Mapping[str, np.ndarray],
    estimates: Mapping[str, Mapping[str, np.ndarray]],
) -> dict[str, Any]:
    """The robustness metrics of one run, given as arrays (one row per PCC period): loco_analysis.robustness's, and per
    estimator the velocity error from its declared convergence and over the whole run (velocity_windows)."""
    time_s = (np.asarray(stamps_ns, dtype=np.int64) - int(stamps_ns[0])) * 1e-9
    notch = np.array([scenario.notch_at(k * scenario.dt) for k in range(time_s.size)], dtype=float)
    mu_0: dict[Hashable, float] = {
        value: adhesion_level(value, params.adhesion_levels).mu_0 for _, value in scenario.adhesion_schedule
    }
    events = robustness.input_events(scenario.notch_schedule, scenario.adhesion_schedule, mu_0)
    index, levels = true_adhesion(scenario, params, time_s.size)
    metrics = robustness.run_metrics(
        time_s,
        truth,
        notch,
        estimates,
        events,
        adhesion_peak_function(params, levels),
        demand_function(params),
        params.geometry.r,
        adhesion_index=index,
    )
    for name, estimate in estimates.items():
        metrics["estimators"][name].update(velocity_windows(time_s, truth["velocity"], estimate))
    return metrics


_TRUTH_FIELDS = m.TRUTH_SCALARS + m.TRUTH_AXLES + ("adhesion_level",)
_ESTIMATE_FIELDS = m.ESTIMATE_SCALARS + m.ESTIMATE_AXLES + ("status",)


def recording_arrays(
    recording: Recording,
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, dict[str, np.ndarray]]]:
    """(stamps_ns, truth, estimates) of an offline Recording, named as the bag's fields."""
    stamps = np.array([t.stamp_ns for t in recording.truths], dtype=np.int64)
    truth = {name: np.array([getattr(t, name) for t in recording.truths], dtype=float) for name in _TRUTH_FIELDS}
    estimates = {
        kind: {name: np.array([getattr(e, name) for e in values], dtype=float) for name in _ESTIMATE_FIELDS}
        for kind, values in recording.estimates.items()
    }
    return stamps, truth, estimates


def metrics_from_bag(bag: Path | str) -> dict[str, Any]:
    """The robustness metrics of a bag's run (e.g. `loco offline` of a case's scenario file)."""
    from loco_analysis.analysis import load_run

    run = load_run(bag)
    estimates = {kind: {name: est[name] for name in _ESTIMATE_FIELDS} for kind, est in run.estimates.items()}
    return case_metrics(run.scenario, run.params, run.stamps_ns, run.truth, estimates)


def _marker(out: str | None, case_id: str) -> Path | None:
    """DIR/inflight/<id>.<pid> while the case runs: one left behind names a case whose worker died."""
    if out is None:
        return None
    path = Path(out) / "inflight" / f"{case_id}.{os.getpid()}"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.touch()
    except OSError:  # a remote worker that does not see DIR: no markers
        return None
    return path


def run_case(payload: Mapping[str, Any]) -> dict[str, Any]:
    """Run one case; returns its record (status ok or failed). Never raises for the case's own errors.

    payload: id, scenario_text (YAML), out (DIR or None: where markers and bags go), keep_bag.
    The record carries the worker's numeric environment (loco_sweep.numerics).
    """
    from loco_offline.closed_loop import OfflineLoop

    started = time.perf_counter()
    record: dict[str, Any] = {
        "id": payload["id"],
        "status": "failed",
        "metrics": None,
        "error": None,
        "bag": None,
        "worker": {"host": socket.gethostname(), "pid": os.getpid()},
    }
    timing: dict[str, float] = {}
    marker = _marker(payload.get("out"), payload["id"])
    recording = None
    stage = "scenario"
    try:
        scenario = scenario_from_text(payload["scenario_text"], f"case {payload['id']}")
        stage = "setup"
        loop = OfflineLoop(scenario)
        timing["setup_s"] = time.perf_counter() - started
        stage = "closed loop"
        t0 = time.perf_counter()
        recording = loop.run()
        timing["loop_s"] = time.perf_counter() - t0
        stage = "metrics"
        t0 = time.perf_counter()
        record["metrics"] = case_metrics(scenario, loop.params, *recording_arrays(recording))
        timing["metrics_s"] = time.perf_counter() - t0
        record["status"] = "ok"
    except Exception as error:  # the case failed: record it, the sweep goes on
        record["error"] = f"{stage}: {type(error).__name__}: {' '.join(str(error).split())}"
        record["traceback"] = traceback.format_exc(limit=20)
    if recording is not None and payload.get("out") and (payload.get("keep_bag") or record["status"] != "ok"):
        record["bag"] = _write_bag(recording, payload, record)
    timing["total_s"] = time.perf_counter() - started
    record["timing"] = timing
    record["numeric_env"] = numeric_environment()  # after the run: with every BLAS library it loaded
    if marker is not None:
        try:
            marker.unlink()
        except OSError:
            pass
    return record


def case_dir(out: Path | str, case_id: str) -> Path:
    return Path(out) / "cases" / case_id


def _write_bag(recording: Recording, payload: Mapping[str, Any], record: dict[str, Any]) -> str | None:
    from loco_offline.bag_sink import write_recording

    bag = case_dir(payload["out"], payload["id"]) / "bag"
    try:
        if not bag.exists():
            bag.parent.mkdir(parents=True, exist_ok=True)
            write_recording(recording, bag, payload["scenario_text"])
    except Exception as error:  # a bag that cannot be written must not lose the case's metrics
        record["bag_error"] = f"{type(error).__name__}: {' '.join(str(error).split())}"
        return None
    return str(bag)
