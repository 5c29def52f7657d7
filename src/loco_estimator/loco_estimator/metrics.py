"""Estimation accuracy metrics of Section 4.8 on plain numpy arrays.

`truth` and `estimate` are dicts of arrays named like the Estimate fields:
scalars shape (n,) (velocity, acceleration, rail_angle), per-axle shape (n, 4)
(adhesion_force, adhesion_coefficient, slip_ratio, normal_force), axles in
the order 11, 12, 21, 22. Times are seconds from the start of the run.

Definitions (windows as the seed's Section 4.8.2-4.8.3 statements):

* adhesion_force_convergence_s (per axle): the earliest time t_c such that
  for every t >= t_c, |F_hat(t) - F(t)| <= 1.5 % of max(|F(t)|, 0.1 max|F|).
  The band follows the then-current adhesion force (the seed's "250 N (1.5 %)"
  phrasing); the floor at 10 % of the run's peak force keeps it meaningful
  when the force passes near zero. None if never converged.
* adhesion_force_max_abs_error_N (per axle): max |error| for t >= t_c.
* mu_max_abs_error (per axle): for t >= 0.5 s.
* slip_ratio_max_abs_error (per axle): for t >= 0.35 s.
* velocity_max_abs_error_mps: whole run.
* acceleration_max_abs_error_mps2: for t >= 0.8 s.
* rail_angle_max_abs_error_rad: whole run.

Windows are keyword arguments; samples with non-finite estimates count as
infinite error (an estimator must never output NaN).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

AXLE_KEYS = ("11", "12", "21", "22")
CONVERGENCE_FRACTION = 0.015
CONVERGENCE_FLOOR = 0.1


def convergence_time(time_s: np.ndarray, truth: np.ndarray, estimate: np.ndarray,
                     fraction: float = CONVERGENCE_FRACTION, floor: float = CONVERGENCE_FLOOR) -> float | None:
    """Earliest t_c after which |estimate - truth| <= fraction * max(|truth|, floor * max|truth|) throughout."""
    error = _abs_error(truth, estimate)
    band = fraction * np.maximum(np.abs(truth), floor * float(np.max(np.abs(truth))))
    outside = np.flatnonzero(~(error <= band))
    if outside.size == 0:
        return float(time_s[0])
    last = int(outside[-1])
    if last + 1 >= time_s.size:
        return None
    return float(time_s[last + 1])


def _abs_error(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    error = np.abs(np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float))
    return np.where(np.isfinite(error), error, np.inf)


def _max_after(time_s: np.ndarray, error: np.ndarray, t_start: float | None) -> float | None:
    if t_start is None:
        return None
    selected = error[time_s >= t_start]
    return float(np.max(selected)) if selected.size else None


def estimator_metrics(time_s: np.ndarray, truth: Mapping[str, np.ndarray], estimate: Mapping[str, np.ndarray], *,
                      mu_after_s: float = 0.5, slip_after_s: float = 0.35, acceleration_after_s: float = 0.8,
                      velocity_after_s: float = 0.0, rail_angle_after_s: float = 0.0) -> dict:
    """The metrics dict of the module docstring (JSON-ready: floats, None, per-axle dicts)."""
    t = np.asarray(time_s, dtype=float)
    t = t - t[0]
    n = t.size
    for name, arrays in (("truth", truth), ("estimate", estimate)):
        for key, value in arrays.items():
            if np.shape(value)[0] != n:
                raise ValueError(f"{name}[{key!r}]: expected {n} samples instead of {np.shape(value)[0]}")
    result: dict = {"adhesion_force_convergence_s": {}, "adhesion_force_max_abs_error_N": {},
                    "mu_max_abs_error": {}, "slip_ratio_max_abs_error": {}}
    for a, key in enumerate(AXLE_KEYS):
        f_true = np.asarray(truth["adhesion_force"])[:, a]
        f_hat = np.asarray(estimate["adhesion_force"])[:, a]
        t_c = convergence_time(t, f_true, f_hat)
        result["adhesion_force_convergence_s"][key] = t_c
        result["adhesion_force_max_abs_error_N"][key] = _max_after(t, _abs_error(f_true, f_hat), t_c)
        result["mu_max_abs_error"][key] = _max_after(
            t, _abs_error(np.asarray(truth["adhesion_coefficient"])[:, a],
                          np.asarray(estimate["adhesion_coefficient"])[:, a]), mu_after_s)
        result["slip_ratio_max_abs_error"][key] = _max_after(
            t, _abs_error(np.asarray(truth["slip_ratio"])[:, a], np.asarray(estimate["slip_ratio"])[:, a]),
            slip_after_s)
    result["velocity_max_abs_error_mps"] = _max_after(
        t, _abs_error(truth["velocity"], estimate["velocity"]), velocity_after_s)
    result["acceleration_max_abs_error_mps2"] = _max_after(
        t, _abs_error(truth["acceleration"], estimate["acceleration"]), acceleration_after_s)
    result["rail_angle_max_abs_error_rad"] = _max_after(
        t, _abs_error(truth["rail_angle"], estimate["rail_angle"]), rail_angle_after_s)
    if "normal_force" in truth and "normal_force" in estimate:
        result["normal_force_max_abs_error_N"] = {
            key: _max_after(t, _abs_error(np.asarray(truth["normal_force"])[:, a],
                                          np.asarray(estimate["normal_force"])[:, a]), mu_after_s)
            for a, key in enumerate(AXLE_KEYS)}
    return result
