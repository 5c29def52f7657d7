"""Closed-loop slip-control metrics on recorded arrays (seed Section 5.6), whole or a chunk of samples at a time.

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

`ControlMetrics` takes the samples a chunk at a time (in time order) with a bounded state (sums,
maxima, counts, per drop the last excursion); `control_metrics` is it fed the whole arrays at once.
Fed in several chunks, the sums (utilisation, impulse, RMS) may differ in the last digits from one pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from loco_core.signals import LEVEL_CODES, LEVEL_NAMES
from loco_slip_control.reference import ReferenceTables

AXLE_NAMES = ("11", "12", "21", "22")
REAR = 3
TRUTH = ("velocity", "slip_ratio", "slip_velocity", "adhesion_force", "normal_force", "adhesion_level")
COMMAND = ("slip_ratio_reference", "detected_level")
WHEELS = ("wheel_left_velocity", "wheel_right_velocity")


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


def _true_peaks(
    reference: ReferenceTables, level_codes: np.ndarray, wheel_load: np.ndarray, velocity: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(lambda_peak, mu_peak) of the true level per sample (NaN where the level is unknown)."""
    index = np.full(level_codes.shape, -1, dtype=int)
    for n, name in enumerate(reference.level_names):
        index[level_codes == LEVEL_CODES[name]] = n
    known = index >= 0
    lam, mu = reference.peak_arrays(np.where(known, index, 0), wheel_load, velocity)
    return np.where(known, lam, np.nan), np.where(known, mu, np.nan)


def _is_drop(before: int, after: int, mu_0: Mapping[str, float]) -> bool:
    a, b = LEVEL_NAMES.get(int(before)), LEVEL_NAMES.get(int(after))
    return a is not None and b is not None and a in mu_0 and b in mu_0 and mu_0[b] < mu_0[a]


SUPPRESSION_BAND = 0.10
"""A regulator that holds lambda at lambda_R crosses it both ways with the sensor noise, so
"back under its reference" means under (1 + SUPPRESSION_BAND) lambda_R, a settling band."""


@dataclass
class _Excursions:
    """One drop's window: whether it has samples, whether the slip went above, and when it was last back."""

    samples: bool = False
    above: bool = False
    back_at: float | None = None
    """Time of the sample after the last one above (None while the last sample seen is above)."""

    def update(self, t: np.ndarray, above: np.ndarray) -> None:
        if t.size == 0:
            return
        self.samples = True
        if self.above and self.back_at is None:
            self.back_at = float(t[0])
        hits = np.flatnonzero(above)
        if hits.size:
            self.above = True
            last = int(hits[-1])
            self.back_at = float(t[last + 1]) if last + 1 < t.size else None

    def time(self, t_drop: float) -> float | None:
        if not self.samples:
            return None
        if not self.above:
            return 0.0
        return None if self.back_at is None else self.back_at - t_drop


@dataclass
class Suppression:
    """suppression_times, a chunk at a time; with `mu_0` (level name -> mu_0) instead of drops, the drops
    are found from the true level codes as they come."""

    drops: list[float] = field(default_factory=list)
    mu_0: Mapping[str, float] | None = None
    band: float = SUPPRESSION_BAND
    windows: list[_Excursions] = field(default_factory=list)
    last_code: int | None = None

    def __post_init__(self) -> None:
        self.drops = sorted(float(d) for d in self.drops)
        self.windows = [_Excursions() for _ in self.drops]

    def update(
        self, t: np.ndarray, slip_ratio: np.ndarray, reference: np.ndarray, codes: np.ndarray | None = None
    ) -> None:
        if t.size == 0:
            return
        if self.mu_0 is not None:
            if codes is None:
                raise ValueError("level_mu_0 given: pass the true level codes to find the drops")
            self._find_drops(t, codes, self.mu_0)
        above = slip_ratio > (1.0 + self.band) * reference
        window = np.searchsorted(np.asarray(self.drops), t, side="right") - 1
        for w in np.unique(window[window >= 0]):
            rows = window == w
            self.windows[w].update(t[rows], above[rows])

    def _find_drops(self, t: np.ndarray, codes: np.ndarray, mu_0: Mapping[str, float]) -> None:
        before = np.concatenate([[codes[0] if self.last_code is None else self.last_code], codes[:-1]])
        for k in np.flatnonzero(codes != before):
            if _is_drop(before[k], codes[k], mu_0):
                self.drops.append(float(t[k]))
                self.windows.append(_Excursions())
        self.last_code = int(codes[-1])

    def result(self) -> list[float | None]:
        return [window.time(t_drop) for t_drop, window in zip(self.drops, self.windows)]


def suppression_times(
    time_s: np.ndarray,
    slip_ratio: np.ndarray,
    reference: np.ndarray,
    drops: Sequence[float],
    band: float = SUPPRESSION_BAND,
) -> list[float | None]:
    """Per drop: time until slip_ratio <= (1 + band) reference for good within the drop's window."""
    suppression = Suppression(list(drops), band=band)
    suppression.update(
        np.asarray(time_s, dtype=float), np.asarray(slip_ratio, dtype=float), np.asarray(reference, dtype=float)
    )
    return suppression.result()


@dataclass
class _Utilisation:
    """Per level, the time average of the delivered over the available adhesion force.

    The weights are np.gradient(t)'s: a sample's weight needs the next sample's time, so the last sample
    of a chunk waits for the next chunk (or `last`)."""

    codes: dict[str, int]
    weighted: dict[str, float] = field(default_factory=dict)
    weights: dict[str, float] = field(default_factory=dict)
    before: float | None = None
    """The time of the sample before the waiting one."""
    waiting: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def update(self, t: np.ndarray, share: np.ndarray, codes: np.ndarray, last: bool) -> None:
        if self.waiting is not None:
            t, share, codes = (np.concatenate([w, x]) for w, x in zip(self.waiting, (t, share, codes)))
        if t.size == 0:
            return
        n = t.size if last else t.size - 1
        if n > 0 or last:
            self._add(_gradient(t, self.before, last)[:n], share[:n], codes[:n])
        if not last:
            self.before = float(t[-2]) if t.size > 1 else self.before
            self.waiting = (t[-1:], share[-1:], codes[-1:])
        else:
            self.waiting = None

    def _add(self, weights: np.ndarray, share: np.ndarray, codes: np.ndarray) -> None:
        for name, code in self.codes.items():
            mask = (codes == code) & np.isfinite(share)
            if mask.any():
                self.weighted[name] = self.weighted.get(name, 0.0) + float(np.sum(share[mask] * weights[mask]))
                self.weights[name] = self.weights.get(name, 0.0) + float(np.sum(weights[mask]))

    def result(self) -> dict[str, float]:
        if self.waiting is not None:
            self.update(np.empty(0), np.empty(0), np.empty(0, dtype=int), True)
        return {name: self.weighted[name] / self.weights[name] for name in self.codes if name in self.weights}


def _gradient(t: NDArray[np.float64], before: float | None, last: bool) -> NDArray[np.float64]:
    """np.gradient(whole t) at these samples: `before` the time of the sample before t[0] (None: t[0] is
    the first), `last`: t[-1] is the last (else its entry is not used)."""
    if before is None and last and t.size == 1:
        return np.ones(1)
    padded = np.concatenate([[t[0] if before is None else before], t, [t[-1]]])
    weights: NDArray[np.float64] = (padded[2:] - padded[:-2]) / 2.0
    if before is None:
        weights[0] = t[1] - t[0]
    if last:
        weights[-1] = t[-1] - (t[-2] if t.size > 1 else before)
    return weights


@dataclass
class _Moments:
    """Per column: count, mean and sum of squared deviations of the non-NaN values (Chan et al.'s merge)."""

    count: np.ndarray = field(default_factory=lambda: np.zeros(4))
    mean: np.ndarray = field(default_factory=lambda: np.zeros(4))
    squares: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def update(self, values: np.ndarray) -> None:
        count = np.sum(~np.isnan(values), axis=0)
        if not count.any():
            return
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.nansum(values, axis=0) / count
            squares = np.nansum((values - mean) ** 2, axis=0)
            total = self.count + count
            delta = mean - self.mean
            first = self.count == 0
            self.mean = np.where(first, mean, np.where(count > 0, self.mean + delta * count / total, self.mean))
            self.squares = np.where(
                first,
                squares,
                np.where(count > 0, self.squares + squares + delta**2 * self.count * count / total, self.squares),
            )
        self.count = total

    def rms(self) -> NDArray[np.float64]:
        with np.errstate(invalid="ignore", divide="ignore"):
            rms: NDArray[np.float64] = np.sqrt(np.where(self.count > 0, self.squares / self.count, np.nan))
            return rms


def _fmax(current: np.ndarray | None, values: np.ndarray) -> np.ndarray:
    """np.nanmax's answer over all chunks (NaN where a column has no number), without its warning."""
    chunk: np.ndarray = np.fmax.reduce(values, axis=0)
    return chunk if current is None else np.fmax(current, chunk)


class ControlMetrics:
    """control_metrics, fed a chunk of samples at a time in time order (`update`), then `result()`."""

    def __init__(
        self,
        drops: Sequence[float] | None,
        reference: ReferenceTables,
        *,
        wheel_radius: float = 0.61,
        level_mu_0: Mapping[str, float] | None = None,
    ):
        if drops is None and level_mu_0 is None:
            raise ValueError("drops is None: pass level_mu_0 (level name -> mu_0) to find the drops")
        self.reference, self.wheel_radius = reference, wheel_radius
        self.suppression = Suppression(list(drops or ())) if drops is not None else Suppression(mu_0=level_mu_0)
        self.utilisation = _Utilisation({name: LEVEL_CODES[name] for name in reference.level_names})
        self.samples = 0
        self.max_slip_ratio: np.ndarray | None = None
        self.max_slip_velocity: np.ndarray | None = None
        self.impulse = 0.0
        self.previous: tuple[float, float] | None = None
        """(t, delivered force) of the last sample so far, for the impulse's trapezoid across chunks."""
        self.beyond = 0
        self.detected = 0
        self.wheels: bool | None = None
        self.max_torsion: np.ndarray | None = None
        self.torsion = _Moments()

    def update(
        self,
        time_s: np.ndarray,
        truth: Mapping[str, np.ndarray],
        command: Mapping[str, np.ndarray],
        *,
        last: bool = False,
    ) -> None:
        """One chunk; `last`: no samples follow (else the chunk's last sample's weight waits for the next)."""
        t = np.asarray(time_s, dtype=float)
        n = t.size
        tr = _require(truth, TRUTH, "truth", n)
        cm = _require(command, COMMAND, "command", n)
        if self.wheels is None:
            self.wheels = all(name in truth for name in WHEELS)
        if n:
            self._update(t, tr, cm, truth, last)
        elif last:
            self.utilisation.update(np.empty(0), np.empty(0), np.empty(0, dtype=int), True)

    def _update(
        self,
        t: np.ndarray,
        tr: dict[str, np.ndarray],
        cm: dict[str, np.ndarray],
        truth: Mapping[str, np.ndarray],
        last: bool,
    ) -> None:
        codes = tr["adhesion_level"].astype(int)
        v, f_a, f_n = tr["velocity"], tr["adhesion_force"], tr["normal_force"]
        # pseudo-static limits of the true level at the true loads and speed, all axles
        lam_peak = np.empty_like(f_n)
        mu_peak = np.empty_like(f_n)
        for j in range(4):
            lam_peak[:, j], mu_peak[:, j] = _true_peaks(self.reference, codes, 0.5 * f_n[:, j], v)
        # slip suppression of the rear wheelset
        ref = cm["slip_ratio_reference"]
        ref = np.where(ref > 0.0, ref, lam_peak[:, REAR])
        lam22 = tr["slip_ratio"][:, REAR]
        self.suppression.update(t, lam22, np.where(np.isfinite(ref), ref, np.inf), codes)
        # adhesion utilisation per level
        available = np.nansum(mu_peak * f_n, axis=1)
        delivered = np.sum(f_a, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(available > 0.0, delivered / available, np.nan)
        self.utilisation.update(t, share, codes, last)
        self._impulse(t, delivered)
        # periods without a command (real-time misses leave NaN in the aligned commands) are not scored
        beyond = (lam22 > lam_peak[:, REAR]) & np.isfinite(cm["detected_level"])
        self.beyond += int(np.sum(beyond))
        self.detected += int(np.sum(cm["detected_level"][beyond].astype(int) == codes[beyond]))
        self.max_slip_ratio = _fmax(self.max_slip_ratio, tr["slip_ratio"])
        self.max_slip_velocity = _fmax(self.max_slip_velocity, tr["slip_velocity"])
        if self.wheels:
            w = _require(truth, WHEELS, "truth", t.size)
            diff = self.wheel_radius * (w["wheel_left_velocity"] - w["wheel_right_velocity"])
            self.max_torsion = _fmax(self.max_torsion, np.abs(diff))
            self.torsion.update(diff)
        self.samples += t.size

    def _impulse(self, t: np.ndarray, delivered: np.ndarray) -> None:
        if self.previous is not None:
            t = np.concatenate([[self.previous[0]], t])
            delivered = np.concatenate([[self.previous[1]], delivered])
        if t.size > 1:
            self.impulse += float(np.trapezoid(delivered, t))
        self.previous = (float(t[-1]), float(delivered[-1]))

    def result(self) -> dict[str, Any]:
        result: dict[str, Any] = {
            "slip_suppression_time_s": self.suppression.result(),
            "max_slip_ratio": _axles(self._or_nan(self.max_slip_ratio)),
            "max_slip_velocity_mps": _axles(self._or_nan(self.max_slip_velocity)),
            "adhesion_utilisation": self.utilisation.result(),
            "tractive_impulse_Ns": self.impulse if self.samples > 1 else 0.0,
            "level_detection_accuracy": self.detected / self.beyond if self.beyond else None,
        }
        if self.wheels:
            result["torsional_oscillation_amplitude"] = {
                "max_mps": _axles(self._or_nan(self.max_torsion)),
                "rms_mps": _axles(self.torsion.rms()),
            }
        return result

    @staticmethod
    def _or_nan(values: np.ndarray | None) -> np.ndarray:
        return np.full(4, np.nan) if values is None else values


def control_metrics(
    time_s: np.ndarray,
    truth: Mapping[str, np.ndarray],
    command: Mapping[str, np.ndarray],
    drops: Sequence[float] | None,
    reference: ReferenceTables,
    *,
    wheel_radius: float = 0.61,
    level_mu_0: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """The "control" section of metrics.json (see module docstring).

    level_mu_0 (name -> mu_0) is only needed to find the drops when drops is None.
    """
    metrics = ControlMetrics(drops, reference, wheel_radius=wheel_radius, level_mu_0=level_mu_0)
    metrics.update(time_s, truth, command, last=True)
    return metrics.result()
