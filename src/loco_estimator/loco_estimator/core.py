"""The per-PCC-period step shared by the simplified and full estimators.

An estimator is built once from a continuous LinearModel (Sections 4.4, 4.5)
and a matrix H of derived outputs (acceleration (4.45), wheel surface
velocities (4.17), normal forces (4.52)-(4.58)) that are linear in the
filtered state and the input u = [sin(beta), cos(beta), T_M11..T_M22]. For
every subset of valid measurement rows one matrix

    [x_k|k ; x_k+1|k ; H [x_k|k; u_k]] = M_ext[mask] [x_k|k-1 ; u_k ; y_k]

is precomputed, so a step is: read and validate the sample, one
matrix-vector product, slip ratios (4.59) and adhesion coefficients (4.60).

Validity (Measurements -> rows):

* motor speed or torque NaN on an axle -> that axle's omega_M row is skipped
  and its last valid torque is held; STATUS_MOTOR_INVALID.
* radar NaN -> STATUS_RADAR_INVALID; radar older than radar_timeout_s ->
  STATUS_RADAR_STALE; either way the radar row is skipped.
* accelerometer NaN -> acceleration row skipped, STATUS_IMU_INVALID.
* pitch (or, for the full estimator, pitch rate) NaN -> STATUS_IMU_INVALID,
  the rail-angle filter (4.20) holds and the pitch rows are skipped.
* STATUS_NOT_CONVERGED until settle_time_s after initialisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from loco_core.params import LocoParameters
from loco_core.polach import slip_ratio
from loco_core.signals import (STATUS_IMU_INVALID, STATUS_MOTOR_INVALID, STATUS_NOT_CONVERGED, STATUS_RADAR_INVALID,
                               STATUS_RADAR_STALE, Estimate, Measurements)

from loco_estimator.kalman import DiscreteKalman, LinearModel
from loco_estimator.reduction import ReducedWheelset

N_AXLES = 4
MIN_NORMAL_FORCE = 1.0
"""N: normal-force floor of the division (4.60) (a lifting wheelset gives mu -> 0, not inf)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """Run-time options of an estimator (all have the defaults the brief and the seed imply)."""

    dt: float = 1e-3
    radar_timeout_s: float = 0.1
    settle_time_s: float = 0.2
    rail_angle_warm_start: bool = True
    """Average the pitch over the first tau_LPF seconds instead of starting (4.20) at one noisy sample."""
    wheel_speed_init_tolerance_mps: float = 0.5
    """Initial velocity: the slowest wheel's r omega_M / R if within this of the radar, else the radar."""


class SteadyStateEstimator:
    """Discrete steady-state Kalman estimator with the seed's derived outputs (base class).

    Subclasses provide the model, the derived-output matrix H, the row layout
    and the initial state.
    """

    ROW_ACCEL = 0
    ROW_RADAR = 1
    PITCH_ROWS: tuple[int, ...] = ()
    MOTOR_ROWS: tuple[int, ...] = ()

    def __init__(self, params: LocoParameters, model: LinearModel, reduced: ReducedWheelset, H: np.ndarray,
                 gain_subsets: list[np.ndarray], config: EstimatorConfig):
        self.params = params
        self.model = model
        self.reduced = reduced
        self.config = config
        self.dt = config.dt
        self.kalman = DiscreteKalman(model, config.dt, gain_subsets)
        n, m, p = self.kalman.n, self.kalman.m, self.kalman.p
        self.n, self.m, self.p = n, m, p
        self.H = H
        Hx, Hu = H[:, :n], H[:, n:]
        self._M = []
        for M in self.kalman.step_matrices:
            derived = Hx @ M[:n]
            derived[:, n:n + m] += Hu
            self._M.append(np.ascontiguousarray(np.vstack([M, derived])))
        self._z = np.zeros(n + m + p)
        self._x_prior = self._z[:n]          # view: the prior lives in the input vector
        self._u = self._z[n:n + m]
        self._y = self._z[n + m:]
        self._torque_held = np.zeros(N_AXLES)
        self._full_mask = 2 ** p - 1
        self._radar_timeout_ns = int(round(config.radar_timeout_s * 1e9))
        self._settle_ns = int(round(config.settle_time_s * 1e9))
        tau = params.controller.tau_LPF
        self._lpf_alpha = 1.0 - math.exp(-config.dt / tau)   # (4.20) discretised exactly (ZOH)
        self._warm_samples = int(math.ceil(tau / config.dt)) if config.rail_angle_warm_start else 1
        self._r_over_R = params.geometry.r / params.traction.R
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the state: the next valid sample initialises the filter again."""
        self._initialised = False
        self._x_prior[:] = 0.0
        self._beta = 0.0
        self._beta_samples = 0
        self._t_init_ns = 0
        self._torque_held[:] = 0.0

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def rail_angle(self) -> float:
        return self._beta

    def _initial_state(self, velocity: float, omega: np.ndarray, torque: np.ndarray, accel: float) -> np.ndarray:
        raise NotImplementedError

    def _pitch_measurements(self, meas: Measurements) -> tuple[float, ...]:
        return ()

    # ------------------------------------------------------------------- step
    def step(self, meas: Measurements) -> Estimate:
        """Advance one PCC period with sample `meas`; never returns NaN."""
        status = 0
        mask = self._full_mask
        t = meas.stamp_ns
        pitch = meas.pitch
        imu_ok = math.isfinite(pitch) and (not self.PITCH_ROWS or math.isfinite(meas.pitch_rate))
        if imu_ok:
            self._update_rail_angle(pitch)
        else:
            status |= STATUS_IMU_INVALID
            for row in self.PITCH_ROWS:
                mask &= ~(1 << row)
        accel = meas.acceleration
        if not math.isfinite(accel):
            status |= STATUS_IMU_INVALID
            mask &= ~(1 << self.ROW_ACCEL)
            accel = 0.0
        radar = meas.radar_speed
        if not math.isfinite(radar):
            status |= STATUS_RADAR_INVALID
            mask &= ~(1 << self.ROW_RADAR)
            radar = 0.0
        elif t - meas.radar_stamp_ns > self._radar_timeout_ns:
            status |= STATUS_RADAR_STALE
            mask &= ~(1 << self.ROW_RADAR)
        omega = meas.motor_velocity
        torque = meas.motor_torque
        y = self._y
        u = self._u
        held = self._torque_held
        for a in range(N_AXLES):
            w = float(omega[a])
            tq = float(torque[a])
            if math.isfinite(tq):
                held[a] = tq
            if math.isfinite(w) and math.isfinite(tq):
                y[self.MOTOR_ROWS[a]] = w
            else:
                status |= STATUS_MOTOR_INVALID
                mask &= ~(1 << self.MOTOR_ROWS[a])
                y[self.MOTOR_ROWS[a]] = 0.0
        if not self._initialised:
            if not self._try_initialise(meas, mask, status, radar, accel):
                return Estimate(stamp_ns=t, rail_angle=self._beta, status=status | STATUS_NOT_CONVERGED)
        beta = self._beta
        u[0] = math.sin(beta)
        u[1] = math.cos(beta)
        u[2:] = held
        y[self.ROW_ACCEL] = accel
        y[self.ROW_RADAR] = radar
        if self.PITCH_ROWS:
            pitch_rows = self._pitch_measurements(meas) if imu_ok else (0.0,) * len(self.PITCH_ROWS)
            for row, value in zip(self.PITCH_ROWS, pitch_rows):
                y[row] = value
        out = self._M[mask] @ self._z
        n = self.n
        self._x_prior[:] = out[n:2 * n]
        if t - self._t_init_ns < self._settle_ns:
            status |= STATUS_NOT_CONVERGED
        return self._estimate(t, out, beta, status)

    def _estimate(self, t: int, out: np.ndarray, beta: float, status: int) -> Estimate:
        """Pack the filtered state and derived rows into an Estimate (views into `out`)."""
        n = self.n
        d = 2 * n
        v = out[0]
        v_wheel = out[d + 1:d + 5]
        normal = out[d + 5:d + 9]
        force = out[self.FORCE_SLICE]
        # (4.59) with loco_core.polach's standstill regularisation of the denominator
        slip = slip_ratio(v_wheel - v, v)
        mu = force / np.maximum(normal, MIN_NORMAL_FORCE)                      # (4.60)
        return Estimate(stamp_ns=t, velocity=float(v), acceleration=float(out[d]), rail_angle=beta,
                        coupler_force=float(out[self.COUPLER_INDEX]), adhesion_force=force, normal_force=normal,
                        adhesion_coefficient=mu, slip_ratio=slip, wheel_surface_velocity=v_wheel, status=status)

    FORCE_SLICE = slice(1, 5)
    COUPLER_INDEX = 5

    def _update_rail_angle(self, pitch: float) -> None:
        """(4.20) discretised exactly: beta <- beta + alpha (beta_IMU - beta), alpha = 1 - exp(-dt / tau)."""
        self._beta_samples += 1
        if self._beta_samples == 1:
            self._beta = pitch
            return
        alpha = max(self._lpf_alpha, 1.0 / self._beta_samples) if self._beta_samples <= self._warm_samples \
            else self._lpf_alpha
        self._beta += alpha * (pitch - self._beta)

    def _try_initialise(self, meas: Measurements, mask: int, status: int, radar: float, accel: float) -> bool:
        """Initialise on the first sample with all motor rows valid and a velocity source."""
        if any(not (mask >> row) & 1 for row in self.MOTOR_ROWS):
            return False
        omega = np.asarray(meas.motor_velocity, dtype=float)
        wheel_speed = float(np.min(omega)) * self._r_over_R
        radar_ok = (mask >> self.ROW_RADAR) & 1
        if radar_ok and abs(radar - wheel_speed) > self.config.wheel_speed_init_tolerance_mps:
            velocity = radar
        else:
            velocity = wheel_speed
        accel_value = accel if (mask >> self.ROW_ACCEL) & 1 else 0.0
        self._x_prior[:] = self._initial_state(velocity, omega, self._torque_held.copy(), accel_value)
        self._t_init_ns = meas.stamp_ns
        self._initialised = True
        return True

    # ---------------------------------------------------------------- helpers
    def _wheelset_initial_states(self, omega: np.ndarray, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Adhesion forces F_a = T_M R / r (4.61) and the x_red giving omega_M with the static shaft twist.

        Returns (F_a (4,), x_red (4, 5)).
        """
        red = self.reduced
        k = red.A_int.shape[0]
        R, r = self.params.traction.R, self.params.geometry.r
        force = torque * R / r
        x_red = np.zeros((N_AXLES, k + 1))
        A_int_inv = np.linalg.inv(red.A_int)
        for a in range(N_AXLES):
            x_s = -A_int_inv @ (red.B_red[:k, 3] * torque[a] + red.A_estFa[:k] * force[a])
            c = (omega[a] - red.C_red[0, :k] @ x_s) / red.C_red[0, k]
            x_red[a, :k] = x_s
            x_red[a, k] = c
        return force, x_red


def wheelset_blocks(reduced: ReducedWheelset) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A_red, A_estFa, B_red[:, 4], C_red) of one wheelset (4.13), (4.15)."""
    return reduced.A_red, reduced.A_estFa, reduced.B_red[:, 3], reduced.C_red


def detectable_subsets(p: int, droppable: tuple[tuple[int, ...], ...]) -> list[np.ndarray]:
    """Row masks with every combination of the `droppable` row groups removed (all others kept)."""
    subsets = []
    for combo in range(2 ** len(droppable)):
        rows = np.ones(p, dtype=bool)
        for g, group in enumerate(droppable):
            if (combo >> g) & 1:
                rows[list(group)] = False
        subsets.append(rows)
    return subsets
