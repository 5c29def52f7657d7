"""Estimation accuracy metrics of Section 4.8 on plain numpy arrays.

`truth` and `estimate` are dicts of arrays named like the Estimate fields:
scalars shape (n,) (velocity, acceleration, rail_angle), per-axle shape (n, 4)
(adhesion_force, adhesion_coefficient, slip_ratio, normal_force), axles in
the order 11, 12, 21, 22. Times are seconds from the start of the run.

Definitions (windows as the seed's Section 4.8.2-4.8.3 statements):

* adhesion_force_convergence_s (per axle): the earliest time t_c such that
  for every t >= t_c up to the first input step (see input_steps_s), |F_hat(t) - F(t)| <= 1.5 % of max(|F(t)|, 0.1 max|F|).
  The band follows the then-current adhesion force (the seed's "250 N (1.5 %)"
  phrasing); the floor at 10 % of the run's peak force keeps it meaningful
  when the force passes near zero. None if never converged.
* adhesion_force_max_abs_error_N (per axle): max |error| for t >= t_c.
* mu_max_abs_error (per axle): for t >= 0.5 s.
* slip_ratio_max_abs_error (per axle): for t >= 0.35 s.
* velocity_max_abs_error_mps: whole run.
* acceleration_max_abs_error_mps2: for t >= 0.8 s.
* rail_angle_max_abs_error_rad: for t >= 0.8 s = tau_LPF, the rail-angle filter's time constant
  (4.20): before it the filter is still averaging its first noisy samples.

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
                      velocity_after_s: float = 0.0, rail_angle_after_s: float = 0.8,
                      input_steps_s: tuple[float, ...] = ()) -> dict:
    """The metrics dict of the module docstring (JSON-ready: floats, None, per-axle dicts).

    input_steps_s: times of step changes of the inputs (notch, adhesion level). Each
    restarts the convergence: the adhesion force's re-convergence time and peak error
    after each step are reported under "input_steps", and every max-error metric is also
    given "_outside_transients", i.e. without the samples from a step to its (slowest
    axle's) re-convergence.
    """
    t = np.asarray(time_s, dtype=float)
    t = t - t[0]
    n = t.size
    for name, arrays in (("truth", truth), ("estimate", estimate)):
        for key, value in arrays.items():
            if np.shape(value)[0] != n:
                raise ValueError(f"{name}[{key!r}]: expected {n} samples instead of {np.shape(value)[0]}")
    steps = sorted(s for s in input_steps_s if 0.0 < s < t[-1])
    first_end = steps[0] if steps else np.inf
    f_true_all = np.asarray(truth["adhesion_force"], dtype=float)
    f_hat_all = np.asarray(estimate["adhesion_force"], dtype=float)
    force_error = _abs_error(f_true_all, f_hat_all)
    keep = np.ones(n, dtype=bool)
    step_reports = []
    for i, t_step in enumerate(steps):
        end = steps[i + 1] if i + 1 < len(steps) else np.inf
        window = (t >= t_step) & (t < end)
        report = {"t_s": t_step, "reconvergence_s": {}, "peak_adhesion_force_error_N": {}}
        slowest = 0.0
        for a, key in enumerate(AXLE_KEYS):
            t_c = convergence_time(t[window], f_true_all[window, a], f_hat_all[window, a])
            report["reconvergence_s"][key] = None if t_c is None else t_c - t_step
            report["peak_adhesion_force_error_N"][key] = float(force_error[window, a].max())
            slowest = max(slowest, (end - t_step) if t_c is None else t_c - t_step)
        keep &= ~((t >= t_step) & (t < t_step + slowest))
        step_reports.append(report)

    result: dict = {"adhesion_force_convergence_s": {}, "adhesion_force_max_abs_error_N": {},
                    "mu_max_abs_error": {}, "slip_ratio_max_abs_error": {}}
    outside: dict = {"adhesion_force_max_abs_error_N": {}, "mu_max_abs_error": {}, "slip_ratio_max_abs_error": {}}
    initial = t < first_end
    for a, key in enumerate(AXLE_KEYS):
        t_c = convergence_time(t[initial], f_true_all[initial, a], f_hat_all[initial, a])
        result["adhesion_force_convergence_s"][key] = t_c
        errors = {
            "adhesion_force_max_abs_error_N": (force_error[:, a], t_c),
            "mu_max_abs_error": (_abs_error(np.asarray(truth["adhesion_coefficient"])[:, a],
                                            np.asarray(estimate["adhesion_coefficient"])[:, a]), mu_after_s),
            "slip_ratio_max_abs_error": (_abs_error(np.asarray(truth["slip_ratio"])[:, a],
                                                    np.asarray(estimate["slip_ratio"])[:, a]), slip_after_s),
        }
        for name, (error, after) in errors.items():
            result[name][key] = _max_after(t, error, after)
            outside[name][key] = _max_after(t[keep], error[keep], after)
    scalars = {
        "velocity_max_abs_error_mps": (_abs_error(truth["velocity"], estimate["velocity"]), velocity_after_s),
        "acceleration_max_abs_error_mps2": (_abs_error(truth["acceleration"], estimate["acceleration"]),
                                            acceleration_after_s),
        "rail_angle_max_abs_error_rad": (_abs_error(truth["rail_angle"], estimate["rail_angle"]), rail_angle_after_s),
    }
    for name, (error, after) in scalars.items():
        result[name] = _max_after(t, error, after)
        outside[name] = _max_after(t[keep], error[keep], after)
    if "normal_force" in truth and "normal_force" in estimate:
        result["normal_force_max_abs_error_N"] = {
            key: _max_after(t, _abs_error(np.asarray(truth["normal_force"])[:, a],
                                          np.asarray(estimate["normal_force"])[:, a]), mu_after_s)
            for a, key in enumerate(AXLE_KEYS)}
    result["input_steps"] = step_reports
    result["outside_transients"] = outside
    return result
