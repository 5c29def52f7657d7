"""Robustness metrics of one closed-loop run, from ground truth (the robust controller's yardstick).

ROS-free: plain numpy arrays, n samples (one per PCC period), per-axle columns in the
order [11, 12, 21, 22], SI units. `run_metrics()` gives a case's whole JSON-ready dict;
the functions it is made of take arrays and are tested on synthetic signals.

Input events. Every change of the notch or of the true adhesion (a named level, a condition
between them or explicit Polach parameters: loco_core.scenario) is an input step; an *adhesion
drop* is a change to Polach parameters with a lower mu_0, a *notch increase* a change to a
higher notch. The start counts as a notch increase when the first notch is above 0
(the train starts with zero motor torque).

Definitions
 * suppression_s: after each adhesion drop or notch increase ("excursion event"),
   per axle, the time from the event to the end of the *last* sample whose true slip ratio is
   above EXCURSION_FACTOR (1.25) times its true Polach peak lambda_peak(level, Q, v) at the
   actual wheel load Q = F_N / 2 and speed v, within the event's window (until the next
   input change of any kind, or the end of the run); 0 if the axle never goes above. An
   adhesion rise or a notch decrease opens no window but closes one: the curve in force is
   another one from there (a slip ratio beyond dry's peak just after a rise from low to dry
   is a wheel far below that curve's mu settling onto it, not the earlier event's slip). This is the seed's
   suppression time (Section 5.6: after the adhesion drop "the unstable slip is suppressed
   within 1.4 s. After that, the slip controller effectively prevents unstable slip"; reading
   notes: "suppressed within 1.4 s of an adhesion drop, and does not recur"): the slip counts
   as suppressed only once it stays below, so a slip that hovers about the line or crosses it
   again and again counts until its last crossing, not only its time above. An axle still
   above at the window's end gets the whole window, and `recovered` False. (The seed measures
   the rear wheelset against its reference, loco_slip_control.metrics.suppression_times; this
   is every axle against 1.25 x the true peak.) A sample stands for its sample period, so a
   single excursion that starts at the event has suppression_s equal to time_above_s.
 * time_above_s: beside it, per event and axle, the sum of the sample periods of the samples
   above the same line in the same window (the sweep's excursion time before suppression_s). The
   peak comes from the pseudo-static tables of loco_slip_control.reference (PolachCurve
   maxima on a (Q, v) grid, bilinear; within 0.03 % of PolachCurve.peak) of the Polach
   parameters in force (loco_sweep.case: from the scenario's schedule, since the truth's
   level code names only the nearest of the four levels for a condition). Per run:
   max_suppression_s and max_excursion_time_s, the largest over events and axles;
   unrecovered_excursions, the events with an axle still above at the window's end.
 * max_slip_velocity_mps: per axle, the maximum true slip velocity.
 * adhesion_utilisation: the time average of sum_j F_a,j / sum_j mu_peak,j F_N,j over the
   samples where the notch's demand F_t(notch, v) of (2.1) exceeds that available adhesion
   sum_j mu_peak,j F_N,j (None if it never does); demand_exceeds_share is the share of the
   run's time where it does.
 * tractive_impulse_Ns: trapezoidal integral of sum_j F_a,j; impulse_share_of_possible is
   it over the integral of min(demand, available): 1 delivers all the notch asks for or the
   rail allows.
 * torsional_amplitude_mps: per axle, r (omega_L - omega_R) (the left and right wheel surface
   speeds' difference): maximum absolute value and RMS about its mean.
 * estimator errors (per estimator, against the truth): from loco_estimator.metrics (one
   definition of the estimator's convergence band): the re-convergence time of the adhesion
   force after every input step (max over axles; None where an axle never re-converged
   before the next step), the initial convergence, and the max and RMS slip-ratio errors,
   velocity, mu and adhesion-force errors outside the transients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Hashable, Iterable, Mapping, Sequence

import numpy as np

AXLE_NAMES = ("11", "12", "21", "22")
SUPPRESSION_LIMITS_S = (1.0, 1.4)
"""The robust controller's suppression targets (docs/controller.md); 1.4 s is the seed's Section 5.6 result."""
EXCURSION_FACTOR = 1.25
"""Slip ratio over its true Polach peak beyond which an axle counts as slipping away."""
SLIP_ERROR_AFTER_S = 0.35
"""The slip-ratio error counts from 0.35 s, the seed's convergence statement (Section 4.8)."""


def velocity_error_after_s() -> float:
    """The velocity error counts from the end of the estimator's start-up (EstimatorConfig.settle_time_s): until
    then its estimates carry STATUS_NOT_CONVERGED and the controller does not use them. The seed's velocity
    starts from the truth; a PCC's starts from the slowest wheel, which an unknown wear puts off by up to 1 %
    of the speed, the one error no estimator can remove at t = 0 (docs/estimator.md, wheel radius)."""
    from loco_estimator.core import EstimatorConfig

    return EstimatorConfig(dt=1e-3).settle_time_s


@dataclass(frozen=True)
class InputEvent:
    t_s: float
    kind: str  # "notch_increase", "notch_decrease", "adhesion_drop", "adhesion_rise"

    @property
    def excursion(self) -> bool:
        """An event after which slip excursions are counted."""
        return self.kind in ("notch_increase", "adhesion_drop")


def input_events(
    notch_schedule: Sequence[tuple[float, int]],
    adhesion_schedule: Sequence[tuple[float, Hashable]],
    level_mu_0: Mapping[Hashable, float],
) -> list[InputEvent]:
    """Every change of the notch or adhesion, in time order (see module docstring); `level_mu_0` maps each
    adhesion schedule value (a level name, a condition, explicit parameters) to its mu_0."""
    events = []
    if notch_schedule and notch_schedule[0][1] > 0:
        events.append(InputEvent(float(notch_schedule[0][0]), "notch_increase"))
    for (_, a), (t, b) in zip(notch_schedule, notch_schedule[1:]):
        if b != a:
            events.append(InputEvent(float(t), "notch_increase" if b > a else "notch_decrease"))
    for (_, before), (t, after) in zip(adhesion_schedule, adhesion_schedule[1:]):
        if after != before and level_mu_0[after] != level_mu_0[before]:
            events.append(
                InputEvent(float(t), "adhesion_drop" if level_mu_0[after] < level_mu_0[before] else "adhesion_rise")
            )
    return sorted(events, key=lambda e: (e.t_s, e.kind))


def sample_periods(time_s: np.ndarray) -> np.ndarray:
    """The duration each sample stands for: the step to the next sample (the last repeats the one before)."""
    t = np.asarray(time_s, dtype=float)
    if t.size < 2:
        return np.ones_like(t)
    return np.diff(t, append=2.0 * t[-1] - t[-2])


def suppression_time(time_s: np.ndarray, periods: np.ndarray, above: np.ndarray, t0: float) -> float:
    """Seconds from t0 to the end of the last sample above (0.0 if none): one axle's samples of one window."""
    last = np.flatnonzero(above)
    if last.size == 0:
        return 0.0
    k = int(last[-1])
    return float(time_s[k] + periods[k] - t0)


def excursion_times(
    time_s: np.ndarray,
    slip_ratio: np.ndarray,
    threshold: np.ndarray,
    starts: Sequence[float],
    ends: Sequence[float] = (),
) -> list[dict[str, Any]]:
    """Per start time, per axle until the next start or end: suppression_s (to the end of the last sample
    above `threshold`, the whole window if the last sample is above), time_above_s, and whether it ended below.

    slip_ratio, threshold: (n, 4). A NaN threshold never counts as exceeded. `ends`: other times that close
    a window without opening one (run_metrics: every input change that is no excursion event).
    """
    t = np.asarray(time_s, dtype=float)
    lam, limit = np.asarray(slip_ratio, dtype=float), np.asarray(threshold, dtype=float)
    dt = sample_periods(t)
    above = lam > limit
    starts = sorted(float(s) for s in starts)
    boundaries = sorted(set(starts) | {float(e) for e in ends})
    out = []
    for t0 in starts:
        t1 = next((b for b in boundaries if b > t0 + 1e-12), math.inf)
        window = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
        if not window.any():
            continue
        inside, t_w, dt_w = above[window], t[window], dt[window]
        time_above = (dt_w[:, None] * inside).sum(axis=0)
        out.append(
            {
                "t_s": t0,
                "suppression_s": {a: suppression_time(t_w, dt_w, inside[:, j], t0) for j, a in enumerate(AXLE_NAMES)},
                "time_above_s": {a: float(v) for a, v in zip(AXLE_NAMES, time_above)},
                "recovered": {a: bool(not inside[-1, j]) for j, a in enumerate(AXLE_NAMES)},
            }
        )
    return out


def utilisation_where_limited(
    time_s: np.ndarray, delivered: np.ndarray, available: np.ndarray, demand: np.ndarray
) -> tuple[float | None, float]:
    """(time average of delivered / available where demand > available or None, share of time so limited)."""
    dt = sample_periods(time_s)
    delivered, available, demand = (np.asarray(x, dtype=float) for x in (delivered, available, demand))
    limited = (demand > available) & (available > 0.0) & np.isfinite(delivered)
    share = float(dt[limited].sum() / dt.sum()) if dt.size else 0.0
    if not limited.any():
        return None, share
    return float(np.sum(dt[limited] * delivered[limited] / available[limited]) / dt[limited].sum()), share


def tractive_impulse(time_s: np.ndarray, force: np.ndarray) -> float:
    """Trapezoidal integral (N s) of a force (n,) or of the row sums of (n, k)."""
    f = np.asarray(force, dtype=float)
    if f.ndim == 2:
        f = f.sum(axis=1)
    t = np.asarray(time_s, dtype=float)
    return float(np.trapezoid(f, t)) if t.size > 1 else 0.0


def torsional_amplitude(wheel_left: np.ndarray, wheel_right: np.ndarray, wheel_radius: float) -> dict[str, Any]:
    """Per axle: max |r (omega_L - omega_R)| and its RMS about the mean, m/s."""
    diff = wheel_radius * (np.asarray(wheel_left, dtype=float) - np.asarray(wheel_right, dtype=float))
    rms = np.sqrt(np.mean((diff - diff.mean(axis=0)) ** 2, axis=0))
    return {"max_mps": _axles(np.max(np.abs(diff), axis=0)), "rms_mps": _axles(rms)}


def estimator_errors(
    time_s: np.ndarray, truth: Mapping[str, np.ndarray], estimate: Mapping[str, np.ndarray], steps: Sequence[float]
) -> dict[str, Any]:
    """The estimator summary of the module docstring (loco_estimator.metrics does the band and windows)."""
    from loco_estimator.metrics import estimator_metrics

    t = np.asarray(time_s, dtype=float)
    m = estimator_metrics(
        t,
        truth,
        estimate,
        input_steps_s=tuple(steps),
        slip_after_s=SLIP_ERROR_AFTER_S,
        velocity_after_s=velocity_error_after_s(),
    )
    reconvergence = []
    for step in m["input_steps"]:
        values = list(step["reconvergence_s"].values())
        reconvergence.append(
            {"t_s": step["t_s"], "reconvergence_s": None if any(v is None for v in values) else float(max(values))}
        )
    converged = [r["reconvergence_s"] for r in reconvergence if r["reconvergence_s"] is not None]
    initial = list(m["adhesion_force_convergence_s"].values())
    after = t - t[0] >= SLIP_ERROR_AFTER_S
    slip_error = np.asarray(estimate["slip_ratio"], dtype=float)[after] - np.asarray(truth["slip_ratio"])[after]
    slip_error = np.where(np.isfinite(slip_error), slip_error, np.inf)
    outside = m["outside_transients"]
    return {
        "initial_convergence_s": None if any(v is None for v in initial) else float(max(initial)),
        "reconvergence": reconvergence,
        "max_reconvergence_s": max(converged) if converged else None,
        "unconverged_steps": sum(r["reconvergence_s"] is None for r in reconvergence),
        "slip_ratio_max_abs_error": _max_of(m["slip_ratio_max_abs_error"].values()),
        "slip_ratio_rms_error": float(np.sqrt(np.mean(slip_error**2))) if slip_error.size else None,
        "velocity_max_abs_error_mps": m["velocity_max_abs_error_mps"],
        "mu_max_abs_error": _max_of(m["mu_max_abs_error"].values()),
        "adhesion_force_max_abs_error_outside_transients_N": _max_of(
            outside["adhesion_force_max_abs_error_N"].values()
        ),
    }


PeakFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""(adhesion keys (n,), wheel load Q (n,), velocity (n,)) -> (lambda_peak, mu_peak), NaN for an unknown key; the
keys are the truth's level codes, or run_metrics' `adhesion_index`."""
DemandFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(notch (n,), velocity (n,)) -> the locomotive's demanded tractive effort (n,), N."""


def run_metrics(
    time_s: np.ndarray,
    truth: Mapping[str, np.ndarray],
    notch: np.ndarray,
    estimates: Mapping[str, Mapping[str, np.ndarray]],
    events: Sequence[InputEvent],
    peaks: PeakFunction,
    demand: DemandFunction,
    wheel_radius: float,
    *,
    adhesion_index: np.ndarray | None = None,
) -> dict[str, Any]:
    """All the metrics of the module docstring for one run (JSON-ready: floats, None, dicts, lists).

    truth: velocity (n,); slip_ratio, slip_velocity, adhesion_force, normal_force,
    wheel_left_velocity, wheel_right_velocity (n, 4); adhesion_level (n,) codes.
    adhesion_index (n,): the keys `peaks` gets per sample instead of those codes (loco_sweep.case: the
    index of each period's true Polach parameters).
    """
    t = np.asarray(time_s, dtype=float)
    t = t - t[0]
    v = np.asarray(truth["velocity"], dtype=float)
    f_a = np.asarray(truth["adhesion_force"], dtype=float)
    f_n = np.asarray(truth["normal_force"], dtype=float)
    codes = np.asarray(truth["adhesion_level"] if adhesion_index is None else adhesion_index).astype(int)
    lam_peak, mu_peak = np.empty_like(f_n), np.empty_like(f_n)
    for j in range(4):
        lam_peak[:, j], mu_peak[:, j] = peaks(codes, 0.5 * f_n[:, j], v)

    kinds_at: dict[float, list[str]] = {}
    for e in events:
        if e.excursion:
            kinds_at.setdefault(e.t_s, []).append(e.kind)
    windows = excursion_times(
        t, truth["slip_ratio"], EXCURSION_FACTOR * lam_peak, list(kinds_at), ends=[e.t_s for e in events]
    )
    for w in windows:
        w["kind"] = "+".join(sorted(kinds_at[w["t_s"]]))
    per_event_max = [max(w["time_above_s"].values()) for w in windows]
    per_event_suppression = [max(w["suppression_s"].values()) for w in windows]

    available = np.sum(mu_peak * f_n, axis=1)
    delivered = f_a.sum(axis=1)
    wanted = np.asarray(demand(np.asarray(notch, dtype=float), v), dtype=float)
    utilisation, limited_share = utilisation_where_limited(t, delivered, available, wanted)
    impulse = tractive_impulse(t, delivered)
    possible = tractive_impulse(t, np.minimum(wanted, available))
    slip_velocity = np.asarray(truth["slip_velocity"], dtype=float)

    result = {
        "excursion_events": windows,
        "max_suppression_s": max(per_event_suppression) if per_event_suppression else 0.0,
        "max_excursion_time_s": max(per_event_max) if per_event_max else 0.0,
        "total_excursion_time_s": float(sum(per_event_max)),
        "unrecovered_excursions": sum(not all(w["recovered"].values()) for w in windows),
        "max_slip_velocity_mps": _axles(np.max(slip_velocity, axis=0)),
        "max_slip_velocity_all_mps": float(np.max(slip_velocity)),
        "adhesion_utilisation": utilisation,
        "demand_exceeds_share": limited_share,
        "tractive_impulse_Ns": impulse,
        "impulse_share_of_possible": impulse / possible if possible > 0.0 else None,
        "torsional_amplitude_mps": torsional_amplitude(
            truth["wheel_left_velocity"], truth["wheel_right_velocity"], wheel_radius
        ),
        "final_velocity_mps": float(v[-1]),
    }
    steps = sorted({e.t_s for e in events if e.t_s > 0.0})
    result["estimators"] = {name: estimator_errors(t, truth, est, steps) for name, est in estimates.items()}
    return result


def _axles(values: Iterable[float]) -> dict[str, float]:
    return {a: float(v) for a, v in zip(AXLE_NAMES, values)}


def _max_of(values: Iterable[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return float(max(present)) if present else None
