"""Innovation gate: implausible measurements (radar spikes, encoder glitches, IMU spikes) are skipped and flagged.

Per scalar measurement row i of the Kalman filter, with the innovation nu_i = y_i - C_i x_k|k-1 - D_i u_k:

    reject  if  NIS_i = max(|nu_i| - d_i, 0)^2 / (s_i^2 + c_i g_i)  >  chi2.ppf(1 - p_fa, 1) = k^2.

* s_i^2 = sigma_i^2 + (C P_s C^T)_ii: the innovation variance the sensors' white noise gives,
  sigma_i the row's sensor noise (EstimatorConfig.sensor_noise) and P_s the prior-error covariance
  that noise leaves in this fixed-gain filter (discrete Lyapunov equation, below).
* d_i, the model allowance: the largest innovation a physically possible change of the unknown
  inputs can cause, d_i = dF_max max_k |C_i (Phi (I - K C))^k e_a| (the innovation's response to a
  step dF_max of one axle's adhesion force, worst axle), plus the estimator's own accuracy in that
  output where the seed states it (velocity, acceleration, rail angle; loco_estimator.metrics).
  dF_max = (1 + 1/pi) mu_0,max F_N,max: (2.14) is at most (2 mu / pi)(1/2 + pi/2) and mu <= mu_0
  (2.11), so no adhesion force exceeds it and no step of one is larger.
* c_i g_i, the re-admission: c_i counts the consecutive samples the row was not used (invalid,
  stale or rejected) and g_i = (C Q_d C^T)_ii is that row's share of one period's process noise
  (4.41)/(4.50): the growth of its prior variance per skipped update, as the covariance of a
  time-varying filter would grow. A real change the allowance does not cover (a velocity estimate
  that drifted while the radar was silent) is re-admitted after a time that grows with the square of
  the discrepancy; a reading off by orders of magnitude (a 1e6 m/s radar) never is. Once admitted,
  the gate stays that wide (c is kept) until the row's innovation is back inside the normal gate
  (c = 0): the discrepancy is worked off at the filter's own pace, not rejected again after one
  sample.

Scalar rows, not the chi^2 of the joint innovation: the sensors fail independently (a radar spike
must not throw the encoders out with it), and a joint test would need a search for the bad row.
With d_i >= 0 the false-alarm probability of each row is at most p_fa per sample for any
innovation the model allowance explains, whatever its size.

The rail-angle filter (4.20) gets the same test on its input, nu = beta_IMU - beta_hat, with
s^2 = sigma_pitch^2, d = the largest body pitch the traction can cause (4.19) plus the seed's
rail-angle accuracy, and no re-admission (g = 0): beta is not a random walk of the filter, and
the allowance covers every physical IMU reading; a pitch rejected for good holds the rail angle as
a NaN pitch does.

A row rejected for `persistence` consecutive samples makes its sensor invalid (the estimator sets
the sensor's INVALID bit), as a row the filter can no longer use.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from statistics import NormalDist

import numpy as np
from numpy.typing import NDArray
import scipy.linalg as sl

from loco_core.jit import kernel
from loco_core.params import LocoParameters

STEP_RESPONSE_HORIZON_S = 2.0
"""s: horizon of the innovation step responses: the filter's slowest placed mode (F_C, ~0.1 s) has long decayed."""


def chi2_threshold(false_alarm_probability: float) -> float:
    """k^2 with P(chi^2_1 > k^2) = p: the gate's threshold on one row's NIS."""
    if not 0.0 < false_alarm_probability < 1.0:
        raise ValueError(f"false-alarm probability must be in (0, 1), got {false_alarm_probability!r}")
    # chi^2 with one degree of freedom is a squared standard normal: k = the normal's p/2 quantile
    # (the lower tail, without the cancellation of 1 - p); stdlib, so scipy.stats is not imported
    k = NormalDist().inv_cdf(0.5 * false_alarm_probability)
    return k * k


def max_adhesion_force(params: LocoParameters, static_normal_forces: np.ndarray) -> float:
    """dF_max = (1 + 1/pi) mu_0,max F_N,max (N): no adhesion force of any level exceeds it, (2.11), (2.14)."""
    mu_0 = max(level.mu_0 for level in params.adhesion_levels)
    limit: float = (1.0 + 1.0 / math.pi) * mu_0 * float(np.max(static_normal_forces))
    return limit


def noise_innovation_variance(Phi: np.ndarray, K: np.ndarray, C: np.ndarray, sensor_variance: np.ndarray) -> np.ndarray:
    """diag(C P_s C^T) + sigma^2: innovation variance of each row under white sensor noise alone.

    P_s = A P_s A^T + Phi K R_s K^T Phi^T with A = Phi (I - K C): the prior error of the
    fixed-gain filter driven by measurement noise of covariance R_s = diag(sigma^2).
    """
    A = Phi @ (np.eye(Phi.shape[0]) - K @ C)
    B = Phi @ K
    P = sl.solve_discrete_lyapunov(A, B @ np.diag(sensor_variance) @ B.T)
    variance: np.ndarray = np.diag(C @ P @ C.T) + sensor_variance
    return variance


def step_response_peaks(
    Phi: np.ndarray, K: np.ndarray, C: np.ndarray, columns: Sequence[int], samples: int
) -> np.ndarray:
    """max over k < samples and over `columns` j of |C (Phi (I - K C))^k e_j|, per row.

    The innovation's response to a unit step of state j of the truth (the model itself, noise-free):
    the prior error starts at e_j and decays with the filter's error dynamics.
    """
    A = Phi @ (np.eye(Phi.shape[0]) - K @ C)
    E = np.zeros((Phi.shape[0], len(columns)))
    E[list(columns), np.arange(len(columns))] = 1.0
    peak = np.zeros(C.shape[0])
    for _ in range(samples):
        peak = np.maximum(peak, np.max(np.abs(C @ E), axis=1))
        E = A @ E
    return peak


# Rows of InnovationGate.table, the constants the compiled screen takes, and of InnovationGate.counts.
ALLOWANCE, BASE, VARIANCE, INFLATION = range(4)
UNUSED, REJECTED = range(2)


@kernel
def threshold_kernel(table: NDArray[np.float64], k: float, counts: NDArray[np.int64], row: int) -> float:
    """|nu| above this is rejected now: d + k sqrt(s^2 + c g)."""
    c = counts[UNUSED, row]
    if c == 0 or table[INFLATION, row] == 0.0:
        base: float = table[BASE, row]
        return base
    threshold: float = table[ALLOWANCE, row] + k * math.sqrt(table[VARIANCE, row] + c * table[INFLATION, row])
    return threshold


@kernel
def screen_kernel(
    table: NDArray[np.float64],
    k: float,
    persistence: int,
    counts: NDArray[np.int64],
    row: int,
    valid: bool,
    innovation: float,
) -> tuple[bool, bool]:
    """(use the row, its rejection has persisted) for one sample of one row; updates the counts."""
    if not valid:
        counts[UNUSED, row] += 1
        counts[REJECTED, row] = 0
        return False, False
    size = abs(innovation)
    if size > threshold_kernel(table, k, counts, row):
        counts[UNUSED, row] += 1
        counts[REJECTED, row] += 1
        return False, counts[REJECTED, row] >= persistence
    if size <= table[BASE, row]:
        counts[UNUSED, row] = 0  # back inside the normal gate
    counts[REJECTED, row] = 0
    return True, False


class InnovationGate:
    """Per-row state of the gate: consecutive unused and rejected counts; `screen` decides one sample.

    The estimator's compiled step calls screen_kernel on `table` and `counts` directly.
    """

    def __init__(
        self, allowance: np.ndarray, noise_variance: np.ndarray, inflation: np.ndarray, k2: float, persistence: int
    ):
        self.allowance = np.asarray(allowance, dtype=float)
        self.noise_variance = np.asarray(noise_variance, dtype=float)
        self.inflation = np.asarray(inflation, dtype=float)
        self.k = math.sqrt(k2)
        self.persistence = int(persistence)
        self.rows = self.allowance.size
        self.base = self.allowance + self.k * np.sqrt(self.noise_variance)
        """|nu| thresholds with no skipped samples (c = 0)."""
        self.table = np.ascontiguousarray(np.vstack([self.allowance, self.base, self.noise_variance, self.inflation]))
        self.counts = np.zeros((2, self.rows), dtype=np.int64)
        self.unused, self.rejected = self.counts[UNUSED], self.counts[REJECTED]  # views
        self.screen(0, True, 0.0)  # compile (or load) the kernels now, not in the first PCC period
        self.threshold(0)
        self.reset()

    def reset(self) -> None:
        self.counts[:] = 0

    def threshold(self, row: int) -> float:
        """|nu| above this is rejected now: d + k sqrt(s^2 + c g)."""
        return threshold_kernel(self.table, self.k, self.counts, row)

    def screen(self, row: int, valid: bool, innovation: float) -> tuple[bool, bool]:
        """(use the row, its rejection has persisted) for one sample of one row."""
        return screen_kernel(self.table, self.k, self.persistence, self.counts, row, valid, float(innovation))
