"""Per-axle effective wheel radius from the radar during adhesion (the seed's future work, Sections 2.7.2, 6.2).

The estimators' wheelset model uses the nominal radius r. A wheelset worn to r (1 + e) turns its
motor at R v / (r (1 + e)) when it rolls, so the wheel surface velocity (4.17) read as r omega reads
1 / (1 + e) of the true one, the slip ratio (4.59) is off by about -e (1 + lambda) and the adhesion
force by +e (the model balances the shaft torque with F_a r instead of F_a r (1 + e)).

The factor eta = r_eff / r of each axle is learned as the seed suggests, "by logging data during
steady-state operation and comparing the velocity measurement with the angular velocities":
rho = v_hat / v_dL_hat (the filtered velocity, which the radar anchors and no wheel radius enters,
over the filtered wheel surface velocity at the nominal radius) equals eta (1 - lambda) / (1 + ...),
i.e. eta up to the creep. A sample counts only where the creep is known to be small without knowing
the rail condition:

* the estimate is clean (status 0: converged, every sensor valid and accepted);
* v_hat >= min_speed_mps (default 5 km/h, where the seed's adhesion/creep strategy takes over from
  the starting strategy, Section 2.5.1: below it the velocity's own error is a larger fraction of v);
* |mu_hat| <= mu_calibration: the adhesion coefficient the lowest adhesion level's Polach curve
  (2.11)-(2.14) reaches at the creep max_creep (default 0.1 %), for the heaviest static wheel load,
  at 40 m/s. On any rail a wheelset that uses less adhesion than that creeps less than max_creep
  (the curves rise monotonically to their peak, and the peak lies above), so the calibration's bias
  from creep is below max_creep. Under traction this means coasting or light load; the seed's
  Sections 4.8 and 5.6 (traction at mu 0.03-0.3 throughout) never calibrate.

eta <- eta + alpha_k (rho - eta) over the qualifying samples, alpha_k = max(1 - exp(-dt / tau), 1 / k) for
the k-th: a plain average over the first tau of qualifying running, an exponential one over tau after
it (the velocity estimate's error, correlated over ~1 s, averages out). The initial factors (a previous
calibration, or 1) hold until the first qualifying sample and are then replaced: a recalibration. The estimator
then reports the wheel surface velocity eta v_dL, the slip ratio from it, the adhesion force F_a / eta,
mu = F_a / F_N and the coupler force that keeps (4.18) with the corrected forces.
"""

from __future__ import annotations

import math

import numpy as np

from loco_core.polach import curves

CALIBRATION_SPEED_MPS = 40.0
"""m/s: speed at which mu_calibration is evaluated: the friction (2.11) falls with slip velocity, so the
fastest running (the controller's reference tables end at 40 m/s) gives the smallest, safe value."""


def calibration_adhesion_limit(params, static_normal_forces: np.ndarray, max_creep: float) -> float:
    """mu_calibration: the lowest level's adhesion coefficient at slip ratio max_creep (heaviest wheel, 40 m/s)."""
    wheel_load = 0.5 * float(np.max(static_normal_forces))           # (3.46a): Q = F_N / 2 per wheel
    return min(float(curve.adhesion_coefficient_at(wheel_load, max_creep, CALIBRATION_SPEED_MPS))
               for curve in curves(params).values())


class WheelRadiusEstimator:
    """The per-axle factors eta = r_eff / r, learned from qualifying samples (module docstring)."""

    def __init__(self, initial: tuple[float, ...], dt: float, time_constant_s: float, min_speed_mps: float,
                 mu_calibration: float):
        if len(initial) != 4 or not all(math.isfinite(x) and x > 0.0 for x in initial):
            raise ValueError(f"wheel radius factors: expected 4 finite numbers > 0, got {initial!r}")
        if not time_constant_s > 0.0:
            raise ValueError(f"radius time constant must be > 0, got {time_constant_s!r}")
        self.initial = np.asarray(initial, dtype=float)
        self.alpha = 1.0 - math.exp(-dt / time_constant_s)
        self.min_speed_mps = float(min_speed_mps)
        self.mu_calibration = float(mu_calibration)
        self.factors = self.initial.copy()
        self.samples = np.zeros(4, dtype=int)

    def reset(self) -> None:
        self.factors[:] = self.initial
        self.samples[:] = 0

    def update(self, velocity: float, wheel_velocity: np.ndarray, mu: np.ndarray, status: int) -> None:
        """One sample: nominal-radius wheel surface velocities and the (corrected) adhesion coefficients."""
        if status or velocity < self.min_speed_mps:
            return
        for a in range(4):
            if abs(mu[a]) <= self.mu_calibration and wheel_velocity[a] > 0.0:
                self.samples[a] += 1
                alpha = max(self.alpha, 1.0 / self.samples[a])
                self.factors[a] += alpha * (velocity / wheel_velocity[a] - self.factors[a])
