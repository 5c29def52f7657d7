"""Closed-loop slip-control metrics on recorded arrays (seed Section 5.6).

`control_metrics(time_s, truth, command, drops, reference)` takes plain numpy
arrays, n samples, per-axle columns in the order [11, 12, 21, 22]:

truth:   velocity (n,) m/s; slip_ratio, slip_velocity (n,4) [-], m/s;
         adhesion_force, normal_force (n,4) N, per wheelset (both wheels);
         wheel_left_velocity, wheel_right_velocity (n,4) rad/s (angular);
         adhesion_level (n,) codes of LEVEL_CODES.
command: torque_setpoint (n,4) N m, reaction_torque (n,), slip_ratio_reference (n,),
         detected_level (n,) codes.
drops:   times (s) of the adhesion drops; None: every change of the true level
         to one with a lower mu_0.
reference: the ReferenceTables of reference.py (pseudo-static peaks per level on (Q, v)).

Definitions
 * slip_suppression_time_s: per drop, in time order, the time from the drop to the
   first sample after which the rear wheelset's (22) true slip ratio stays at or
   below its reference (within the settling band SUPPRESSION_BAND, 10 %) until the
   next drop (or the end); 0.0 if it never exceeded
   it; None if it is still above at the window's end. "Its reference" is the
   command's slip_ratio_reference where that is > 0, else (controllers without a
   reference: 'none', 'rule_based', or a fallback sample) the pseudo-static peak
   of the true level at the true wheel load F_N/2 and speed.
 * max_slip_ratio, max_slip_velocity_mps: per axle {"11","12","21","22"}.
 * adhesion_utilisation: per true level name, the time average over that level's
   samples of sum_j F_a,j / sum_j mu_peak(level, F_N,j/2, v) F_N,j: delivered over
   the largest adhesion force the Polach curve allows at the actual normal force
   and speed (transients included).
 * tractive_impulse_Ns: trapezoidal integral of sum_j F_a,j.
 * level_detection_accuracy: share of the samples with the rear wheelset beyond its
   true peak (lambda_22 > lambda_peak) where detected_level equals the true level;
   None if it never is.
 * torsional_oscillation_amplitude: per axle, r (omega_L - omega_R) in m/s, its
   maximum absolute value and its RMS about the mean.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from loco_core.signals import LEVEL_CODES, LEVEL_NAMES
from loco_slip_control.reference import ReferenceTables

AXLE_NAMES = ("11", "12", "21", "22")
REAR = 3
def _axles(values: np.ndarray) -> dict[str, float]:
    return {name: float(v) for name, v in zip(AXLE_NAMES, values)}


def _require(data: Mapping[str, np.ndarray], keys: Sequence[str], where: str, n: int) -> dict[str, np.ndarray]:
    out = {}
    for key in keys:
        if key not in data:
            raise KeyError(f"{where}: missing array {key!r}")
        arr = np.asarray(data[key], dtype=float)
        if arr.shape[0] != n:
            raise ValueError(f"{where}.{key}: expected {n} rows instead of {arr.shape[0]}")
        out[key] = arr
    return out


def _true_peaks(reference: ReferenceTables, level_codes: np.ndarray, wheel_load: np.ndarray,
                velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lambda_peak, mu_peak) of the true level per sample (NaN where the level is unknown)."""
    index = np.full(level_codes.shape, -1, dtype=int)
    for n, name in enumerate(reference.level_names):
        index[level_codes == LEVEL_CODES[name]] = n
    known = index >= 0
    lam, mu = reference.peak_arrays(np.where(known, index, 0), wheel_load, velocity)
    return np.where(known, lam, np.nan), np.where(known, mu, np.nan)


def _drops_from_levels(reference: ReferenceTables, time_s: np.ndarray, codes: np.ndarray, mu_0: Mapping[str, float]):
    drops = []
    for k in range(1, codes.size):
        if codes[k] != codes[k - 1]:
            a, b = LEVEL_NAMES.get(int(codes[k - 1])), LEVEL_NAMES.get(int(codes[k]))
            if a in mu_0 and b in mu_0 and mu_0[b] < mu_0[a]:
                drops.append(float(time_s[k]))
    return drops


SUPPRESSION_BAND = 0.10
"""A regulator that holds lambda at lambda_R crosses it both ways with the sensor noise, so
"back under its reference" means under (1 + SUPPRESSION_BAND) lambda_R, a settling band."""


def suppression_times(time_s: np.ndarray, slip_ratio: np.ndarray, reference: np.ndarray,
                      drops: Sequence[float], band: float = SUPPRESSION_BAND) -> list[float | None]:
    """Per drop: time until slip_ratio <= (1 + band) reference for good within the drop's window."""
    out: list[float | None] = []
    drops = sorted(float(d) for d in drops)
    for i, t_drop in enumerate(drops):
        t_end = drops[i + 1] if i + 1 < len(drops) else np.inf
        window = (time_s >= t_drop) & (time_s < t_end)
        idx = np.nonzero(window)[0]
        if idx.size == 0:
            out.append(None)
            continue
        above = slip_ratio[idx] > (1.0 + band) * reference[idx]
        if not above.any():
            out.append(0.0)
        elif above[-1]:
            out.append(None)
        else:
            last = idx[np.nonzero(above)[0][-1]]
            out.append(float(time_s[last + 1] - t_drop))
    return out


def control_metrics(time_s, truth: Mapping[str, np.ndarray], command: Mapping[str, np.ndarray],
                    drops: Sequence[float] | None, reference: ReferenceTables, *,
                    wheel_radius: float = 0.61, level_mu_0: Mapping[str, float] | None = None) -> dict:
    """The "control" section of metrics.json (see module docstring).

    level_mu_0 (name -> mu_0) is only needed to find the drops when drops is None.
    """
    t = np.asarray(time_s, dtype=float)
    n = t.size
    tr = _require(truth, ("velocity", "slip_ratio", "slip_velocity", "adhesion_force", "normal_force",
                          "adhesion_level"), "truth", n)
    cm = _require(command, ("slip_ratio_reference", "detected_level"), "command", n)
    codes = tr["adhesion_level"].astype(int)
    v = tr["velocity"]
    f_a, f_n = tr["adhesion_force"], tr["normal_force"]

    # pseudo-static limits of the true level at the true loads and speed, all axles
    lam_peak = np.empty_like(f_n)
    mu_peak = np.empty_like(f_n)
    for j in range(4):
        lam_peak[:, j], mu_peak[:, j] = _true_peaks(reference, codes, 0.5 * f_n[:, j], v)

    # slip suppression of the rear wheelset
    ref = cm["slip_ratio_reference"]
    ref = np.where(ref > 0.0, ref, lam_peak[:, REAR])
    if drops is None:
        if level_mu_0 is None:
            raise ValueError("drops is None: pass level_mu_0 (level name -> mu_0) to find the drops")
        drops = _drops_from_levels(reference, t, codes, level_mu_0)
    lam22 = tr["slip_ratio"][:, REAR]
    suppression = suppression_times(t, lam22, np.where(np.isfinite(ref), ref, np.inf), drops)

    # adhesion utilisation per level
    available = np.nansum(mu_peak * f_n, axis=1)
    delivered = np.sum(f_a, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(available > 0.0, delivered / available, np.nan)
    weights = np.gradient(t) if n > 1 else np.ones(1)
    utilisation = {}
    for name in reference.level_names:
        mask = (codes == LEVEL_CODES[name]) & np.isfinite(share)
        if mask.any():
            utilisation[name] = float(np.sum(share[mask] * weights[mask]) / np.sum(weights[mask]))

    # periods without a command (real-time misses leave NaN in the aligned commands) are not scored
    beyond = (lam22 > lam_peak[:, REAR]) & np.isfinite(cm["detected_level"])
    accuracy = float(np.mean(cm["detected_level"][beyond].astype(int) == codes[beyond])) if beyond.any() else None

    result = {
        "slip_suppression_time_s": suppression,
        "max_slip_ratio": _axles(np.nanmax(tr["slip_ratio"], axis=0)),
        "max_slip_velocity_mps": _axles(np.nanmax(tr["slip_velocity"], axis=0)),
        "adhesion_utilisation": utilisation,
        "tractive_impulse_Ns": float(np.trapezoid(delivered, t)) if n > 1 else 0.0,
        "level_detection_accuracy": accuracy,
    }
    if "wheel_left_velocity" in truth and "wheel_right_velocity" in truth:
        w = _require(truth, ("wheel_left_velocity", "wheel_right_velocity"), "truth", n)
        diff = wheel_radius * (w["wheel_left_velocity"] - w["wheel_right_velocity"])
        result["torsional_oscillation_amplitude"] = {
            "max_mps": _axles(np.nanmax(np.abs(diff), axis=0)),
            "rms_mps": _axles(np.sqrt(np.nanmean((diff - np.nanmean(diff, axis=0)) ** 2, axis=0))),
        }
    return result
