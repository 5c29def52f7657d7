"""Per-axle effective wheel radius from the radar in adhesion (the seed's future work, Sections 2.7.2, 6.2).

The estimators' wheelset model uses the nominal radius r. A wheelset worn to r (1 + e) turns its
motor at R v / (r (1 + e)) when it rolls, so the wheel surface velocity (4.17) read as r omega reads
1 / (1 + e) of the true one, the slip ratio (4.59) is off by about -e (1 + lambda) and the adhesion
force by +e (the model balances the shaft torque with F_a r instead of F_a r (1 + e)).

The factor eta = r_eff / r of each axle is learned as the seed suggests, "by logging data during
steady-state operation and comparing the velocity measurement with the angular velocities": with v_hat
the filtered velocity (the radar anchors it, no wheel radius enters it) and v_dL the filtered wheel
surface velocity at the nominal radius, eta v_dL = v (1 + lambda) (4.59), so

    rho = v_hat (1 + lambda) / v_dL = eta,

once the creep lambda is known. The rail is not known, but it is one of the seed's four levels
(Table B.2) and the same under every axle, and an axle's estimated adhesion coefficient mu_hat and
wheel load Q = F_N / 2 (3.46a) pin its creep on each level's Polach curve (2.11)-(2.14): the creep
interval [lambda_lo, lambda_hi] of a sample is spanned by the creeps at which the levels that can carry
|mu_hat| reach it on their rising branch (creep_interval). The sample counts (the gate) only if

* the estimate is clean (status 0: converged, every sensor valid and accepted) and v_hat >= min_speed_mps
  (default 5 km/h, the seed's starting-strategy limit, Section 2.5.1);
* no axle slips: no wheel's surface velocity (at its current factor) accelerates away from the body by
  more than slip_acceleration_mps2 over a sample period, and none differs from v_hat by more than the
  factor bound plus lambda_cap (a macro-slip); after either, nothing counts for slip_hold_s;
* its creep is known: every level that can carry |mu_hat| (peak above it, with the bound's and the
  seed's mu accuracy as margin) reaches it below lambda_cap (below every level's peak creep: the rising
  branch), and lambda_hi - lambda_lo <= max_creep (default 0.1 %). The sample then uses the midpoint,
  so its creep bias is at most max_creep / 2.

This holds in coasting and light load (every level creeps < 0.1 % below mu ~0.017) and, under
traction, where only the wet and dry curves can carry the load (mu above the low level's peak, ~0.06),
which share their initial slope (k_A + k_S): mu up to ~0.2 (both creep < 0.15 %), and above the wet
peak (dry only). It never holds on low or very low rail under load (the creep there is 0.2-9 % and the
level unknown), nor near any feasible level's peak, nor in slip.

Each qualifying sample updates the axle's average m <- m + alpha_k (rho - m), alpha_k = max(1 - exp(-T_s /
tau), 1 / k) for the k-th (a plain average over the first tau of qualifying running, an exponential one
over tau after it: the velocity estimate's error, correlated over ~1 s, averages out). The factor the
outputs use follows m, clipped to 1 +- bound (default 3 %: a wheelset worn beyond that needs re-profiling,
not calibration; a sample implying a factor outside it is rejected), at no more than rate_limit_per_s
(default 0.5 %/s). Samples are taken every sample_period_s (10 ms; the velocity error is correlated over
far longer, so nothing is lost). Factors given at the start (a previous calibration, not all 1) count as
tau of qualifying running already averaged. Nothing in a run forgets the learned factors (not a notch or
adhesion change, a slip, a fallback, a radar dropout: those only stop the learning); reset() (the estimator's,
a new run) goes back to the initial ones, so a next run starts from a previous one's through
EstimatorConfig.wheel_radius_factors.

The estimator reports the wheel surface velocity eta v_dL, the slip ratio from it, the adhesion force
F_a / eta, mu = F_a / F_N and the coupler force that keeps (4.18) with the corrected forces.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from loco_core.jit import kernel
from loco_core.params import LocoParameters
from loco_core.polach import coefficient_and_slope_kernel, coefficient_kernel, curves

CALIBRATION_SPEED_MPS = 40.0
"""m/s: the fastest running the calibration's tables consider (the controller's reference tables end at
40 m/s); the friction (2.11) falls with slip velocity, so the peaks' creeps are smallest there."""
LOAD_RANGE = (0.3, 1.3)
"""Wheel loads, as fractions of the heaviest static one, over which the levels' peaks are tabulated (the
estimated normal forces of the seed's runs stay within 0.6-1.2 of the static ones)."""
CAP_FRACTION = 0.8
"""lambda_cap = this x the smallest peak creep of any level (CreepModel): the search stays on the rising branch."""
NEWTON_ITERATIONS = 8


def calibration_adhesion_limit(params: LocoParameters, static_normal_forces: np.ndarray, max_creep: float) -> float:
    """The lowest level's adhesion coefficient at slip ratio max_creep (heaviest wheel, 40 m/s): below it every
    level creeps less than max_creep (light load)."""
    wheel_load = 0.5 * float(np.max(static_normal_forces))  # (3.46a): Q = F_N / 2 per wheel
    return min(
        float(curve.adhesion_coefficient_at(wheel_load, max_creep, CALIBRATION_SPEED_MPS))
        for curve in curves(params).values()
    )


class CreepModel:
    """The levels' Polach curves as the calibration's kernel takes them: constants (L, 6); the largest peak
    adhesion coefficient of each over the wheel loads of LOAD_RANGE and the speeds [min_speed, 40 m/s]; and
    lambda_cap against speed, CAP_FRACTION x the smallest peak creep of any level and load between a grid
    speed and the one below it (the peaks' creeps fall with speed: the wet curve's from ~1 % at 2 m/s)."""

    def __init__(self, params: LocoParameters, static_normal_forces: np.ndarray, min_speed_mps: float):
        levels = list(curves(params).values())
        heaviest = 0.5 * float(np.max(static_normal_forces))
        loads = heaviest * np.linspace(*LOAD_RANGE, 5)
        self.speeds = np.geomspace(max(min_speed_mps, 0.5), CALIBRATION_SPEED_MPS, 12)
        peaks = np.array([[[curve.peak(q, v) for q in loads] for v in self.speeds] for curve in levels])  # (L, v, q, 2)
        self.constants = np.ascontiguousarray(np.stack([curve.constants for curve in levels]))
        self.peak_mu = peaks[..., 1].max(axis=(1, 2))
        smallest = peaks[..., 0].min(axis=(0, 2))
        self.creep_cap = CAP_FRACTION * np.minimum(smallest, np.concatenate([smallest[:1], smallest[:-1]]))


@kernel
def creep_cap_at(speeds: NDArray[np.float64], caps: NDArray[np.float64], velocity: float) -> float:
    """lambda_cap at this speed: the entry of the first grid speed at or above it (the last one beyond)."""
    for i in range(speeds.size):
        if velocity <= speeds[i]:
            cap: float = caps[i]
            return cap
    last: float = caps[-1]
    return last


@kernel
def _creep_on_level(c: NDArray[np.float64], wheel_load: float, mu: float, velocity: float, cap: float) -> float:
    """The creep at which level c's rising branch reaches mu (> 0) at this wheel load and speed; inf above cap.

    Newton from lambda = 0 on the concave rising branch approaches the root from below.
    """
    if coefficient_kernel(c, wheel_load, cap, cap * velocity) < mu:
        return math.inf
    lam = 0.0
    for _ in range(NEWTON_ITERATIONS):
        value, slope_vs, _ = coefficient_and_slope_kernel(c, wheel_load, lam * velocity, velocity)
        slope = slope_vs * velocity
        if slope <= 0.0:
            return math.inf
        step = (mu - value) / slope
        lam = min(max(lam + step, 0.0), cap)
        if abs(step) < 1e-8:
            break
    return lam


@kernel
def creep_interval(
    constants: NDArray[np.float64],
    peak_mu: NDArray[np.float64],
    cap: float,
    wheel_load: float,
    mu: float,
    velocity: float,
) -> tuple[float, float]:
    """(lambda_lo, lambda_hi) over the levels that can carry |mu| (peak_mu >= |mu|: peaks with their margins),
    signed as mu; (nan, nan) if none can, (., inf) if one of them would need more than cap."""
    target = abs(mu)
    if target == 0.0:
        return 0.0, 0.0
    lo, hi = math.inf, -math.inf
    for level in range(constants.shape[0]):
        if peak_mu[level] < target:
            continue
        lam = _creep_on_level(constants[level], wheel_load, target, velocity, cap)
        lo, hi = min(lo, lam), max(hi, lam)
    if lo == math.inf and hi == -math.inf:
        return math.nan, math.nan
    if mu < 0.0:
        return -hi, -lo
    return lo, hi


# The calibration kernel's settings (WheelRadiusEstimator.settings) and state (.state).
(C_MIN_SPEED, C_MAX_CREEP, C_BOUND, C_RATE_STEP, C_ALPHA, C_SLIP_ACCEL, C_HOLD, C_PERIOD, C_VELOCITY_MARGIN) = range(9)
ST_HOLD, ST_PREVIOUS = 0, 1
"""state: [samples left in the slip hold-off, 1 if `previous` holds the last sample's surface velocities]."""


@kernel
def _slipping(
    settings: NDArray[np.float64],
    state: NDArray[np.float64],
    factors: NDArray[np.float64],
    previous: NDArray[np.float64],
    velocity: float,
    acceleration: float,
    wheel: NDArray[np.float64],
    cap: float,
) -> bool:
    """The slip test of the module docstring on this sample; stores the surface velocities for the next one."""
    slip = False
    limit = (settings[C_BOUND] + cap) * velocity + settings[C_VELOCITY_MARGIN]
    for a in range(4):
        surface = factors[a] * wheel[a]
        if abs(surface - velocity) > limit:
            slip = True
        if (
            state[ST_PREVIOUS] == 1.0
            and abs((surface - previous[a]) / settings[C_PERIOD] - acceleration) > settings[C_SLIP_ACCEL]
        ):
            slip = True
        previous[a] = surface
    state[ST_PREVIOUS] = 1.0
    return slip


@kernel
def calibrate_kernel(
    constants: NDArray[np.float64],
    feasible_peak: NDArray[np.float64],
    speeds: NDArray[np.float64],
    caps: NDArray[np.float64],
    settings: NDArray[np.float64],
    state: NDArray[np.float64],
    factors: NDArray[np.float64],
    means: NDArray[np.float64],
    counts: NDArray[np.float64],
    previous: NDArray[np.float64],
    velocity: float,
    acceleration: float,
    wheel: NDArray[np.float64],
    normal: NDArray[np.float64],
    mu: NDArray[np.float64],
    status: int,
) -> int:
    """One calibration sample (module docstring). Returns a bit per axle that learned from it."""
    if status != 0 or velocity < settings[C_MIN_SPEED]:
        state[ST_PREVIOUS] = 0.0
        state[ST_HOLD] = max(state[ST_HOLD] - 1.0, 0.0)
        return 0
    cap = creep_cap_at(speeds, caps, velocity)
    if _slipping(settings, state, factors, previous, velocity, acceleration, wheel, cap):
        state[ST_HOLD] = settings[C_HOLD]
        return 0
    if state[ST_HOLD] > 0.0:
        state[ST_HOLD] -= 1.0
        return 0
    bound, step = settings[C_BOUND], settings[C_RATE_STEP]
    learned = 0
    for a in range(4):
        if not wheel[a] > 0.0:
            continue
        lo, hi = creep_interval(constants, feasible_peak, cap, 0.5 * normal[a], mu[a], velocity)
        if not hi - lo <= settings[C_MAX_CREEP]:  # also nan and inf
            continue
        rho = velocity * (1.0 + 0.5 * (lo + hi)) / wheel[a]  # (4.59) with the interval's midpoint
        if abs(rho - 1.0) > bound:
            continue
        counts[a] += 1.0
        means[a] += max(settings[C_ALPHA], 1.0 / counts[a]) * (rho - means[a])
        target = min(max(means[a], 1.0 - bound), 1.0 + bound)
        factors[a] += min(max(target - factors[a], -step), step)
        learned |= 1 << a
    return learned


class WheelRadiusEstimator:
    """The per-axle factors eta = r_eff / r, learned from qualifying samples (module docstring).

    `factors` is updated in place (the estimator's step kernel reads it).
    """

    def __init__(
        self,
        initial: tuple[float, ...],
        dt: float,
        creep: CreepModel,
        *,
        time_constant_s: float,
        min_speed_mps: float,
        max_creep: float,
        bound: float,
        rate_limit_per_s: float,
        sample_period_s: float,
        slip_acceleration_mps2: float,
        slip_hold_s: float,
        mu_margin: float,
        velocity_margin_mps: float,
    ):
        if len(initial) != 4 or not all(math.isfinite(x) and x > 0.0 for x in initial):
            raise ValueError(f"wheel radius factors: expected 4 finite numbers > 0, got {initial!r}")
        if not time_constant_s > 0.0:
            raise ValueError(f"radius time constant must be > 0, got {time_constant_s!r}")
        self.every = max(1, int(round(sample_period_s / dt)))
        period = self.every * dt
        self.creep = creep
        self.feasible_peak = creep.peak_mu * (1.0 + bound) + mu_margin
        """A level can carry |mu_hat| if its peak is above it, allowing the factor bound's and mu_margin's errors."""
        self.settings = np.array(
            [
                min_speed_mps,
                max_creep,
                bound,
                rate_limit_per_s * period,
                1.0 - math.exp(-period / time_constant_s),
                slip_acceleration_mps2,
                math.ceil(slip_hold_s / period - 1e-9),
                period,
                velocity_margin_mps,
            ]
        )
        self.initial = np.asarray(initial, dtype=float)
        self.prior_samples = 0.0 if np.all(self.initial == 1.0) else time_constant_s / period
        self.factors = self.initial.copy()
        self.means = self.initial.copy()
        self.samples = np.full(4, self.prior_samples)
        self.state = np.zeros(2)
        self.previous = np.zeros(4)
        self._countdown = self.every
        self.update(0.0, 0.0, np.ones(4), np.ones(4), np.zeros(4), 1)  # compile (or load) the kernel
        self.reset()

    @property
    def period_s(self) -> float:
        return float(self.settings[C_PERIOD])

    def reset(self) -> None:
        """Forget the learned factors: back to the initial ones."""
        self.factors[:] = self.initial
        self.means[:] = self.initial
        self.samples[:] = self.prior_samples
        self.state[:] = 0.0
        self._countdown = self.every

    def update(
        self,
        velocity: float,
        acceleration: float,
        wheel_velocity: np.ndarray,
        normal_force: np.ndarray,
        mu: np.ndarray,
        status: int,
    ) -> int:
        """One PCC period: nominal-radius wheel surface velocities, normal forces and the (corrected) adhesion
        coefficients. Every `every`-th call is a calibration sample; returns its bit per axle that learned."""
        self._countdown -= 1
        if self._countdown > 0:
            return 0
        self._countdown = self.every
        return calibrate_kernel(
            self.creep.constants,
            self.feasible_peak,
            self.creep.speeds,
            self.creep.creep_cap,
            self.settings,
            self.state,
            self.factors,
            self.means,
            self.samples,
            self.previous,
            velocity,
            acceleration,
            wheel_velocity,
            normal_force,
            mu,
            status,
        )
