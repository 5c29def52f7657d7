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

After each input step (input_steps_s) every estimate is given again the seed's time to
converge: "input_steps" reports, per step, the adhesion forces' re-convergence and the
settling time of mu, slip ratio and acceleration (the time after which each stays within
its accuracy figure up to the next step), and "outside_transients" leaves out
[step, step + window) with the window each estimate has from the start: mu 0.5 s, slip
ratio 0.35 s, acceleration 0.8 s, and the adhesion forces' own (slowest axle's)
re-convergence for them, the velocity and the rail angle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

AXLE_KEYS = ("11", "12", "21", "22")


@dataclass(frozen=True)
class SeedFigures:
    """The seed's statements of its estimators' accuracy, Sections 4.8.2 and 4.8.3."""

    adhesion_force_convergence_s: float = 0.18
    adhesion_force_band: float = 0.015
    """The convergence band: "below 250 N (1.5 %)", as a fraction of the force."""
    adhesion_force_error_N: float = 250.0
    estimator_difference_N: float = 19.0
    """Largest difference between the simplified and full adhesion force estimates."""
    mu_convergence_s: float = 0.5
    mu_error_simplified: float = 0.002
    mu_error_full: float = 0.001
    velocity_error_mps: float = 0.008
    acceleration_convergence_s: float = 0.8
    acceleration_error_mps2: float = 0.007
    rail_angle_error_rad: float = 0.002
    slip_convergence_s: float = 0.35
    slip_error: float = 0.026


SEED = SeedFigures()
CONVERGENCE_FRACTION = SEED.adhesion_force_band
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


def settling_time(time_s: np.ndarray, error: np.ndarray, limit: float) -> float | None:
    """Time from time_s[0] after which error <= limit throughout (0 if always; None if not by the end)."""
    outside = np.flatnonzero(~(error <= limit))
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last + 1 >= time_s.size:
        return None
    return float(time_s[last + 1] - time_s[0])


def _max_after(time_s: np.ndarray, error: np.ndarray, t_start: float | None) -> float | None:
    if t_start is None:
        return None
    selected = error[time_s >= t_start]
    return float(np.max(selected)) if selected.size else None


def estimator_metrics(time_s: np.ndarray, truth: Mapping[str, np.ndarray], estimate: Mapping[str, np.ndarray], *,
                      mu_after_s: float = SEED.mu_convergence_s, slip_after_s: float = SEED.slip_convergence_s,
                      acceleration_after_s: float = SEED.acceleration_convergence_s,
                      velocity_after_s: float = 0.0, rail_angle_after_s: float = 0.8,
                      input_steps_s: tuple[float, ...] = (), mu_accuracy: float = SEED.mu_error_simplified,
                      slip_accuracy: float = SEED.slip_error,
                      acceleration_accuracy: float = SEED.acceleration_error_mps2) -> dict:
    """The metrics dict of the module docstring (JSON-ready: floats, None, per-axle dicts).

    input_steps_s: times of step changes of the inputs (notch, adhesion level). Each
    restarts the convergence: the adhesion force's re-convergence time and peak error
    after each step, and the settling times of mu, slip ratio and acceleration into
    mu_accuracy, slip_accuracy and acceleration_accuracy, are reported under "input_steps";
    every max-error metric is also given under "outside_transients", without the samples
    from each step to the end of that estimate's window (module docstring).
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
    windows = {"mu_max_abs_error": mu_after_s, "slip_ratio_max_abs_error": slip_after_s,
               "acceleration_max_abs_error_mps2": acceleration_after_s}
    keep_own = {name: np.ones(n, dtype=bool) for name in windows}
    mu_error_all = _abs_error(truth["adhesion_coefficient"], estimate["adhesion_coefficient"])
    slip_error_all = _abs_error(truth["slip_ratio"], estimate["slip_ratio"])
    acceleration_error = _abs_error(truth["acceleration"], estimate["acceleration"])
    settling_errors = {"adhesion_coefficient": (mu_error_all.max(axis=1), mu_accuracy),
                       "slip_ratio": (slip_error_all.max(axis=1), slip_accuracy),
                       "acceleration": (acceleration_error, acceleration_accuracy)}
    step_reports = []
    for i, t_step in enumerate(steps):
        end = steps[i + 1] if i + 1 < len(steps) else np.inf
        window = (t >= t_step) & (t < end)
        report = {"t_s": t_step, "reconvergence_s": {}, "peak_adhesion_force_error_N": {}, "settling_s": {}}
        slowest = 0.0
        for a, key in enumerate(AXLE_KEYS):
            t_c = convergence_time(t[window], f_true_all[window, a], f_hat_all[window, a])
            report["reconvergence_s"][key] = None if t_c is None else t_c - t_step
            report["peak_adhesion_force_error_N"][key] = float(force_error[window, a].max())
            slowest = max(slowest, (end - t_step) if t_c is None else t_c - t_step)
        for name, (error, limit) in settling_errors.items():
            report["settling_s"][name] = settling_time(t[window], error[window], limit)
        keep &= ~((t >= t_step) & (t < t_step + slowest))
        for name, length in windows.items():
            keep_own[name] &= ~((t >= t_step) & (t < t_step + length))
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
            kept = keep_own.get(name, keep)
            result[name][key] = _max_after(t, error, after)
            outside[name][key] = _max_after(t[kept], error[kept], after)
    scalars = {
        "velocity_max_abs_error_mps": (_abs_error(truth["velocity"], estimate["velocity"]), velocity_after_s),
        "acceleration_max_abs_error_mps2": (acceleration_error, acceleration_after_s),
        "rail_angle_max_abs_error_rad": (_abs_error(truth["rail_angle"], estimate["rail_angle"]), rail_angle_after_s),
    }
    for name, (error, after) in scalars.items():
        kept = keep_own.get(name, keep)
        result[name] = _max_after(t, error, after)
        outside[name] = _max_after(t[kept], error[kept], after)
    if "normal_force" in truth and "normal_force" in estimate:
        result["normal_force_max_abs_error_N"] = {
            key: _max_after(t, _abs_error(np.asarray(truth["normal_force"])[:, a],
                                          np.asarray(estimate["normal_force"])[:, a]), mu_after_s)
            for a, key in enumerate(AXLE_KEYS)}
    result["input_steps"] = step_reports
    result["outside_transients"] = outside
    return result
