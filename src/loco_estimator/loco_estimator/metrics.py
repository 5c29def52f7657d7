"""Estimation accuracy metrics of Section 4.8 on plain numpy arrays, whole or a chunk of samples at a time.

`truth` and `estimate` are dicts of arrays named like the Estimate fields:
scalars shape (n,) (velocity, acceleration, rail_angle), per-axle shape (n, 4)
(adhesion_force, adhesion_coefficient, slip_ratio, normal_force), axles in
the order 11, 12, 21, 22. Times are seconds from the start of the run.

Definitions (windows as the seed's Section 4.8.2-4.8.3 statements):

* adhesion_force_convergence_s (per axle): the earliest time t_c such that
  for every t >= t_c up to the first input step (see input_steps_s), |F_hat(t) - F(t)| <= 1.5 % of max(|F(t)|, 0.1
  max|F|).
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
its accuracy figure up to the next step), and "outside_transients" leaves out the samples
from the step to the end of the window each estimate has from the start: mu 0.5 s, slip
ratio 0.35 s, acceleration 0.8 s, and the adhesion forces' own (slowest axle's)
re-convergence for them, the velocity and the rail angle.

`EstimatorMetrics` takes the samples a chunk at a time (in time order) and keeps a bounded state:
running maxima, and per window the samples at which the band may last have been left (`LastExit`);
`estimator_metrics` is it fed the whole arrays at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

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


def _abs_error(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    error = np.abs(np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float))
    return np.where(np.isfinite(error), error, np.inf)


def _max(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """Column maxima; -inf for no rows (the `None` of an empty selection)."""
    if values.shape[0] == 0:
        return np.full(values.shape[1:], -np.inf)
    maxima: np.ndarray = np.max(values, axis=axis)
    return maxima


def _value(maximum: float) -> float | None:
    return None if maximum == -np.inf else float(maximum)


@dataclass
class _Exit:
    """A sample outside the band that no later sample outside it yet outranks (LastExit's stack)."""

    error: float
    own: np.ndarray
    """The tracked values at the sample itself."""
    after: np.ndarray
    """Maxima of the tracked values over the samples after it, up to the next exit on the stack."""
    next_t: float | None = None
    """Time of the window's sample after it (None until that sample arrives)."""


@dataclass
class LastExit:
    """When a series in a window last left its band, and the maxima of tracked values from then on.

    A sample is outside when its error exceeds its own limit (the `candidate` mask given with it) and,
    for a band with a floor, also `floor_of(M)`, M the window's peak of a series (known only at the
    window's end). Of the samples outside their own limit only those that no later one outranks
    (a larger or equal error is outside whenever they are) and that are above the floor so far are
    kept: a stack of decreasing errors, usually a handful. `tracked` are other series whose maxima after the exit
    the caller wants (n, m)."""

    width: int
    first_t: float | None = None
    total: np.ndarray = field(init=False)
    stack: list[_Exit] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.total = np.full(self.width, -np.inf)

    def update(
        self, t: np.ndarray, candidate: np.ndarray, error: np.ndarray, tracked: np.ndarray, floor: float = -np.inf
    ) -> None:
        """Samples of the window in time order: times, outside their own limit, error (+inf: outside
        whatever the floor), tracked values (n, width); `floor`: the floor so far (it only grows)."""
        n = t.size
        if n == 0:
            return
        if self.first_t is None:
            self.first_t = float(t[0])
        self.total = np.maximum(self.total, _max(tracked))
        if self.stack and self.stack[-1].next_t is None:
            self.stack[-1].next_t = float(t[0])
        at = np.flatnonzero(candidate)
        e = error[at]
        later = np.append(np.maximum.accumulate(e[::-1])[::-1][1:], -np.inf) if at.size else e
        keep = at[(e > later) & (e > floor)]
        top = float(e.max()) if at.size else -np.inf
        while self.stack and (self.stack[-1].error <= top or not self.stack[-1].error > floor):
            self._pop()
        bounds = np.append(keep, n)
        if self.stack:
            self.stack[-1].after = np.maximum(self.stack[-1].after, _max(tracked[: bounds[0]]))
        for k, end in zip(keep, bounds[1:]):
            self.stack.append(
                _Exit(
                    float(error[k]),
                    tracked[k].copy(),
                    _max(tracked[k + 1 : end]),
                    float(t[k + 1]) if k + 1 < n else None,
                )
            )

    def _pop(self) -> None:
        gone = self.stack.pop()
        if self.stack:
            below = self.stack[-1]
            below.after = np.maximum(below.after, np.maximum(gone.own, gone.after))

    def exit(self, floor: float = -np.inf) -> tuple[bool, float | None, np.ndarray]:
        """(whether any sample is outside, t_c: the time of the sample after the last one outside (the
        window's first time if none is; None if the last sample is), the tracked maxima from t_c on)."""
        if self.first_t is None:
            return False, None, self.total
        for j in range(len(self.stack) - 1, -1, -1):
            if self.stack[j].error > floor:
                exit = self.stack[j]
                if exit.next_t is None:
                    return True, None, np.full(self.width, -np.inf)
                after = exit.after
                for later in self.stack[j + 1 :]:
                    after = np.maximum(after, np.maximum(later.own, later.after))
                return True, exit.next_t, after
        return False, self.first_t, self.total


@dataclass
class Convergence:
    """The adhesion force's convergence in one window (convergence_time), with tracked maxima after it."""

    width: int = 0
    fraction: float = CONVERGENCE_FRACTION
    floor: float = CONVERGENCE_FLOOR
    peak: float = -np.inf
    """max |truth| in the window (NaN if a truth is NaN)."""

    def __post_init__(self) -> None:
        self.exits = LastExit(self.width)

    def update(
        self,
        t: np.ndarray,
        truth: np.ndarray,
        estimate: np.ndarray | None = None,
        error: np.ndarray | None = None,
        tracked: np.ndarray | None = None,
    ) -> None:
        """Samples of the window in time order; `error` |estimate - truth| if already at hand."""
        if t.size == 0:
            return
        if error is None:
            error = _abs_error(truth, np.asarray(estimate))
        magnitude = np.abs(np.asarray(truth, dtype=float))
        self.peak = float(np.maximum(self.peak, np.max(magnitude)))
        own = self.fraction * magnitude
        candidate = ~(error <= own)
        strength = np.where(np.isnan(own), np.inf, error)
        tracked = np.empty((t.size, 0)) if tracked is None else tracked
        self.exits.update(t, candidate, strength, tracked, self._band_floor())

    def _band_floor(self) -> float:
        return self.fraction * (self.floor * self.peak)

    def result(self) -> tuple[float | None, np.ndarray]:
        """(t_c or None, the tracked maxima from t_c on)."""
        if np.isnan(self.peak):  # a NaN truth: the band is NaN, every sample outside
            return None, np.full(self.width, -np.inf)
        _, t_c, after = self.exits.exit(self._band_floor())
        return t_c, after


def convergence_time(
    time_s: np.ndarray,
    truth: np.ndarray,
    estimate: np.ndarray,
    fraction: float = CONVERGENCE_FRACTION,
    floor: float = CONVERGENCE_FLOOR,
) -> float | None:
    """Earliest t_c after which |estimate - truth| <= fraction * max(|truth|, floor * max|truth|) throughout."""
    convergence = Convergence(fraction=fraction, floor=floor)
    convergence.update(np.asarray(time_s, dtype=float), truth, estimate)
    return convergence.result()[0]


@dataclass
class Settling:
    """settling_time, a chunk at a time."""

    limit: float
    exits: LastExit = field(default_factory=lambda: LastExit(0))

    def update(self, t: np.ndarray, error: np.ndarray) -> None:
        outside = ~(error <= self.limit)
        self.exits.update(t, outside, np.where(outside, np.inf, 0.0), np.empty((t.size, 0)))

    def result(self) -> float | None:
        outside, t_c, _ = self.exits.exit()
        if not outside:
            return 0.0
        return None if t_c is None or self.exits.first_t is None else t_c - self.exits.first_t


def settling_time(time_s: np.ndarray, error: np.ndarray, limit: float) -> float | None:
    """Time from time_s[0] after which error <= limit throughout (0 if always; None if not by the end)."""
    settling = Settling(limit)
    settling.update(np.asarray(time_s, dtype=float), np.asarray(error, dtype=float))
    return settling.result()


@dataclass
class _RunningMax:
    """Column maxima over the samples a mask selects, over all chunks (-inf: none selected)."""

    width: int
    value: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.value = np.full(self.width, -np.inf)

    def update(self, values: np.ndarray, selected: np.ndarray) -> None:
        self.value = np.maximum(self.value, _max(values.reshape(values.shape[0], -1)[selected]))


TRACKED = 6
"""What a step window tracks after each axle's re-convergence: the four force errors, velocity, rail angle."""


class _StepWindow:
    """One input step's window: re-convergence per axle, peak force errors, settling of mu, slip, acceleration."""

    def __init__(self, t_step: float, accuracy: Mapping[str, float]):
        self.t_step = t_step
        self.convergence = [Convergence(TRACKED) for _ in AXLE_KEYS]
        self.settling = {name: Settling(limit) for name, limit in accuracy.items()}

    def update(self, t: np.ndarray, errors: "_Errors", tracked: np.ndarray) -> None:
        for a, convergence in enumerate(self.convergence):
            convergence.update(t, errors.force_truth[:, a], error=errors.force[:, a], tracked=tracked)
        for name, settling in self.settling.items():
            settling.update(t, errors.settling[name])

    def report(self) -> tuple[dict[str, Any], np.ndarray | None]:
        """(the step's entry of "input_steps", the tracked maxima after its slowest axle re-converged or None)."""
        results = [c.result() for c in self.convergence]
        report = {
            "t_s": self.t_step,
            "reconvergence_s": {
                key: None if t_c is None else t_c - self.t_step for key, (t_c, _) in zip(AXLE_KEYS, results)
            },
            "peak_adhesion_force_error_N": {
                key: float(c.exits.total[a]) for a, (key, c) in enumerate(zip(AXLE_KEYS, self.convergence))
            },
            "settling_s": {name: settling.result() for name, settling in self.settling.items()},
        }
        times = [t_c for t_c, _ in results if t_c is not None]
        if len(times) < len(results):
            return report, None  # not re-converged by the window's end: all of it left out
        slowest = times.index(max(times))
        return report, results[slowest][1]


@dataclass
class _Errors:
    """One chunk's absolute errors."""

    force_truth: np.ndarray
    force: np.ndarray
    mu: np.ndarray
    slip: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    rail_angle: np.ndarray
    normal: np.ndarray | None
    settling: dict[str, np.ndarray]

    def rows(self, rows: np.ndarray) -> "_Errors":
        normal = None if self.normal is None else self.normal[rows]
        return _Errors(
            self.force_truth[rows],
            self.force[rows],
            self.mu[rows],
            self.slip[rows],
            self.velocity[rows],
            self.acceleration[rows],
            self.rail_angle[rows],
            normal,
            {name: values[rows] for name, values in self.settling.items()},
        )


USED = ("adhesion_force", "adhesion_coefficient", "slip_ratio", "velocity", "acceleration", "rail_angle")
"""The fields of truth and estimate the metrics read (and normal_force where both have it)."""


_Chunk = tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]
"""(times, truth, estimate) of some samples."""


class EstimatorMetrics:
    """estimator_metrics, fed a chunk of samples at a time in time order (`update`), then `result()`.

    Keeps the last sample of each chunk back until the next (or result()): whether a step at
    exactly the last sample's time counts ("after t = 0 and before the end") is known only then."""

    def __init__(
        self,
        *,
        mu_after_s: float = SEED.mu_convergence_s,
        slip_after_s: float = SEED.slip_convergence_s,
        acceleration_after_s: float = SEED.acceleration_convergence_s,
        velocity_after_s: float = 0.0,
        rail_angle_after_s: float = 0.8,
        input_steps_s: tuple[float, ...] = (),
        mu_accuracy: float = SEED.mu_error_simplified,
        slip_accuracy: float = SEED.slip_error,
        acceleration_accuracy: float = SEED.acceleration_error_mps2,
    ):
        self.after = {
            "mu": mu_after_s,
            "slip": slip_after_s,
            "acceleration": acceleration_after_s,
            "velocity": velocity_after_s,
            "rail_angle": rail_angle_after_s,
        }
        self.accuracy = {
            "adhesion_coefficient": mu_accuracy,
            "slip_ratio": slip_accuracy,
            "acceleration": acceleration_accuracy,
        }
        self.step_values = sorted(s for s in input_steps_s if s > 0.0)
        self.steps = np.array(self.step_values, dtype=float)
        self.t0: float | None = None
        self.last_t: float | None = None
        self.pending: _Chunk | None = None
        self.initial = [Convergence(1) for _ in AXLE_KEYS]
        self.windows: dict[float, _StepWindow] = {}
        self.later_force = _RunningMax(4)
        """Force errors after the first step (all of them count after the first convergence)."""
        self.maxima = {
            name: _RunningMax(width)
            for name, width in (
                ("mu", 4),
                ("slip", 4),
                ("velocity", 1),
                ("acceleration", 1),
                ("rail_angle", 1),
                ("normal", 4),
            )
        }
        self.outside = {
            name: _RunningMax(width)
            for name, width in (("mu", 4), ("slip", 4), ("acceleration", 1), ("velocity", 1), ("rail_angle", 1))
        }
        """Outside each estimate's own windows after the steps (mu, slip, acceleration) or before the first step."""
        self.has_normal: bool | None = None

    def update(self, time_s: np.ndarray, truth: Mapping[str, np.ndarray], estimate: Mapping[str, np.ndarray]) -> None:
        t = np.asarray(time_s, dtype=float)
        n = t.size
        for name, arrays in (("truth", truth), ("estimate", estimate)):
            for key, value in arrays.items():
                if np.shape(value)[0] != n:
                    raise ValueError(f"{name}[{key!r}]: expected {n} samples instead of {np.shape(value)[0]}")
        if n == 0:
            return
        if self.t0 is None:
            self.t0 = float(t[0])
            self.has_normal = "normal_force" in truth and "normal_force" in estimate
        names = USED + (("normal_force",) if self.has_normal else ())
        chunk = (t - self.t0, _float_arrays(truth, names), _float_arrays(estimate, names))
        if self.pending is not None:
            self._process(self.pending, self.steps)
        self.pending = _rows(chunk, slice(n - 1, None))
        self._process(_rows(chunk, slice(None, n - 1)), self.steps)

    def result(self) -> dict[str, Any]:
        valid = self.steps.size
        if self.pending is not None:
            self.last_t = float(self.pending[0][-1])
            valid = int(np.sum(self.steps < self.last_t))
            self._process(self.pending, self.steps[:valid])
            self.pending = None
        return self._result(self.step_values[:valid])

    def _process(self, chunk: _Chunk, steps: np.ndarray) -> None:
        t, truth, estimate = chunk
        if t.size == 0:
            return
        errors = self._errors(truth, estimate)
        window = np.searchsorted(steps, t, side="right")  # 0: before the first step, i: after steps[i - 1]
        self._maxima(t, errors, steps, window)
        initial = window == 0
        if initial.any():
            for a, convergence in enumerate(self.initial):
                convergence.update(
                    t[initial],
                    errors.force_truth[initial, a],
                    error=errors.force[initial, a],
                    tracked=errors.force[initial, a : a + 1],
                )
        self.later_force.update(errors.force, ~initial)
        tracked = np.column_stack(
            [
                errors.force,
                np.where(t >= self.after["velocity"], errors.velocity, -np.inf),
                np.where(t >= self.after["rail_angle"], errors.rail_angle, -np.inf),
            ]
        )
        for w in np.unique(window[~initial]):
            rows = window == w
            t_step = float(steps[w - 1])
            if t_step not in self.windows:
                self.windows[t_step] = _StepWindow(self.step_values[w - 1], self.accuracy)
            if rows.all():
                self.windows[t_step].update(t, errors, tracked)
            else:
                self.windows[t_step].update(t[rows], errors.rows(rows), tracked[rows])

    def _errors(self, truth: dict[str, np.ndarray], estimate: dict[str, np.ndarray]) -> _Errors:
        mu = _abs_error(truth["adhesion_coefficient"], estimate["adhesion_coefficient"])
        slip = _abs_error(truth["slip_ratio"], estimate["slip_ratio"])
        acceleration = _abs_error(truth["acceleration"], estimate["acceleration"])
        return _Errors(
            force_truth=truth["adhesion_force"],
            force=_abs_error(truth["adhesion_force"], estimate["adhesion_force"]),
            mu=mu,
            slip=slip,
            velocity=_abs_error(truth["velocity"], estimate["velocity"]),
            acceleration=acceleration,
            rail_angle=_abs_error(truth["rail_angle"], estimate["rail_angle"]),
            normal=(_abs_error(truth["normal_force"], estimate["normal_force"]) if self.has_normal else None),
            settling={
                "adhesion_coefficient": mu.max(axis=1),
                "slip_ratio": slip.max(axis=1),
                "acceleration": acceleration,
            },
        )

    def _maxima(self, t: np.ndarray, errors: _Errors, steps: np.ndarray, window: np.ndarray) -> None:
        lengths = {"mu": self.after["mu"], "slip": self.after["slip"], "acceleration": self.after["acceleration"]}
        series = {
            "mu": errors.mu,
            "slip": errors.slip,
            "velocity": errors.velocity,
            "acceleration": errors.acceleration,
            "rail_angle": errors.rail_angle,
            "normal": errors.normal,
        }
        for name, values in series.items():
            if values is None:
                continue
            after = t >= self.after["mu" if name == "normal" else name]
            self.maxima[name].update(values, after)
            if name in lengths:
                own = after.copy()
                for s in steps:
                    own &= ~((t >= s) & (t < s + lengths[name]))
                self.outside[name].update(values, own)
            elif name in self.outside:
                self.outside[name].update(values, after & (window == 0))

    def _result(self, steps: list[float]) -> dict[str, Any]:
        reports, kept = [], np.full(TRACKED, -np.inf)
        for t_step in steps:
            window = self.windows.get(float(t_step))
            if window is None:
                continue
            report, after = window.report()
            reports.append(report)
            if after is not None:
                kept = np.maximum(kept, after)
        result: dict[str, Any] = {
            "adhesion_force_convergence_s": {},
            "adhesion_force_max_abs_error_N": {},
            "mu_max_abs_error": {},
            "slip_ratio_max_abs_error": {},
        }
        outside: dict[str, Any] = {
            "adhesion_force_max_abs_error_N": {},
            "mu_max_abs_error": {},
            "slip_ratio_max_abs_error": {},
        }
        for a, key in enumerate(AXLE_KEYS):
            t_c, after = self.initial[a].result()
            result["adhesion_force_convergence_s"][key] = t_c
            converged = t_c is not None
            result["adhesion_force_max_abs_error_N"][key] = (
                _value(max(after[0], self.later_force.value[a])) if converged else None
            )
            outside["adhesion_force_max_abs_error_N"][key] = _value(max(after[0], kept[a])) if converged else None
            for name, metric in (("mu", "mu_max_abs_error"), ("slip", "slip_ratio_max_abs_error")):
                result[metric][key] = _value(self.maxima[name].value[a])
                outside[metric][key] = _value(self.outside[name].value[a])
        for name, metric, column in (
            ("velocity", "velocity_max_abs_error_mps", 4),
            ("acceleration", "acceleration_max_abs_error_mps2", None),
            ("rail_angle", "rail_angle_max_abs_error_rad", 5),
        ):
            result[metric] = _value(self.maxima[name].value[0])
            value = self.outside[name].value[0]
            outside[metric] = _value(value if column is None else max(value, kept[column]))
        if self.has_normal:
            result["normal_force_max_abs_error_N"] = {
                key: _value(self.maxima["normal"].value[a]) for a, key in enumerate(AXLE_KEYS)
            }
        result["input_steps"] = reports
        result["outside_transients"] = outside
        return result


def _float_arrays(arrays: Mapping[str, np.ndarray], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {key: np.asarray(arrays[key], dtype=float) for key in names}


def _rows(chunk: _Chunk, rows: slice) -> _Chunk:
    t, truth, estimate = chunk
    return t[rows], {k: v[rows] for k, v in truth.items()}, {k: v[rows] for k, v in estimate.items()}


def estimator_metrics(
    time_s: np.ndarray, truth: Mapping[str, np.ndarray], estimate: Mapping[str, np.ndarray], **windows: Any
) -> dict[str, Any]:
    """The metrics dict of the module docstring (JSON-ready: floats, None, per-axle dicts).

    Keyword arguments as EstimatorMetrics: the windows (mu_after_s, slip_after_s,
    acceleration_after_s, velocity_after_s, rail_angle_after_s), input_steps_s and the accuracy
    figures (mu_accuracy, slip_accuracy, acceleration_accuracy). input_steps_s: times of step
    changes of the inputs (notch, adhesion level). Each restarts the convergence: the adhesion
    force's re-convergence time and peak error after each step, and the settling times of mu, slip
    ratio and acceleration into their accuracy figures, are reported under "input_steps"; every
    max-error metric is also given under "outside_transients", without the samples from each step
    to the end of that estimate's window (module docstring).
    """
    metrics = EstimatorMetrics(**windows)
    metrics.update(time_s, truth, estimate)
    return metrics.result()
