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

Plausibility (loco_estimator.gate), once initialised: a valid row whose innovation the
sensor noise and the largest physical adhesion change cannot explain (a radar spike, an
encoder glitch, an accelerometer or IMU angle spike) is skipped like an invalid one and
sets STATUS_MEASUREMENT_REJECTED; a row rejected for gate_persistence_s without a break
also sets its sensor's INVALID bit (RADAR_INVALID, MOTOR_INVALID, IMU_INVALID). A
rejected IMU angle leaves the rail-angle filter (4.20) where it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from loco_core.params import LocoParameters
from loco_core.polach import slip_ratio
from loco_core.scenario import Noise
from loco_core.signals import (STATUS_IMU_INVALID, STATUS_MEASUREMENT_REJECTED, STATUS_MOTOR_INVALID,
                               STATUS_NOT_CONVERGED, STATUS_RADAR_INVALID, STATUS_RADAR_STALE, Estimate, Measurements)

from loco_estimator.gate import (STEP_RESPONSE_HORIZON_S, InnovationGate, chi2_threshold, noise_innovation_variance,
                                 step_response_peaks)
from loco_estimator.kalman import DiscreteKalman, LinearModel
from loco_estimator.metrics import SEED
from loco_estimator.radius import WheelRadiusEstimator, calibration_adhesion_limit
from loco_estimator.reduction import ReducedWheelset

N_AXLES = 4
MIN_NORMAL_FORCE = 1.0
"""N: normal-force floor of the division (4.60) (a lifting wheelset gives mu -> 0, not inf)."""


SEED_SENSOR_NOISE = Noise(radar_speed_mps=0.1, acceleration_mps2=0.01, pitch_rad=0.01, pitch_rate_radps=0.01)
"""The sensors of the seed's Section 4.8.1 (also in its scenarios); the encoders and torques carry none."""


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
    coupler_noise_all_axles: bool = True
    """Coupler-force process noise n_axles^2 x the seed's 1e12 (simplified.coupler_noise_intensity); False: the seed's."""
    innovation_gate: bool = True
    """Skip and flag implausible measurements (loco_estimator.gate); False: every finite, fresh sample is used."""
    sensor_noise: Noise = SEED_SENSOR_NOISE
    """Standard deviations of the sensors' white noise, the gate's s (radar, accelerometer, IMU angle and rate, encoders)."""
    gate_false_alarm_probability: float = 1e-6
    """Per row and sample, under the sensor noise alone: 1e-6 is ~0.14 false rejections in the seed's
    Sections 4.8 and 5.6 runs together (~1.4e5 noise-dominated row samples)."""
    gate_persistence_s: float = 0.1
    """A row rejected this long without a break sets its sensor's INVALID bit (as long as radar_timeout_s)."""
    wheel_radius_factors: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    """r_eff / r per axle [11, 12, 21, 22] the outputs are corrected with (loco_estimator.radius), e.g. a
    previous calibration's; all 1: the nominal radius."""
    wheel_radius_estimation: bool = False
    """Learn wheel_radius_factors from the radar in light-load running (loco_estimator.radius). Off by
    default: the seed's wheels have the nominal radius, and its scenarios never run light enough to calibrate."""
    radius_time_constant_s: float = 10.0
    """Averaging time of the radius factors, in qualifying running (the velocity error is correlated over ~1 s)."""
    radius_min_speed_mps: float = 5.0 / 3.6
    """No calibration below 5 km/h, the seed's starting-strategy range (Section 2.5.1)."""
    radius_max_creep: float = 1e-3
    """Largest creep a calibration sample may have on any rail: sets the adhesion-coefficient limit (radius.py)."""

    def __post_init__(self) -> None:
        chi2_threshold(self.gate_false_alarm_probability)          # raises on a probability outside (0, 1)
        if not self.gate_persistence_s > 0.0:
            raise ValueError(f"gate_persistence_s must be > 0, got {self.gate_persistence_s!r}")
        if not 0.0 < self.radius_max_creep < 1.0:
            raise ValueError(f"radius_max_creep must be in (0, 1), got {self.radius_max_creep!r}")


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
                 gain_subsets: list[np.ndarray], config: EstimatorConfig, *, max_force_step: float,
                 max_body_pitch: float, static_normal_forces: np.ndarray):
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
        self._CD = np.ascontiguousarray(np.hstack([model.C, model.D]))
        self._beta_row = p                   # the gate's index of the rail-angle filter's input, after the p rows
        self._sensor_bit = self._row_status_bits()
        self.gate = self._build_gate(max_force_step, max_body_pitch) if config.innovation_gate else None
        self._gate_base = None if self.gate is None else self.gate.base[:p]
        self.radius = WheelRadiusEstimator(
            config.wheel_radius_factors, config.dt, config.radius_time_constant_s, config.radius_min_speed_mps,
            calibration_adhesion_limit(params, static_normal_forces, config.radius_max_creep))
        self._learn_radius = config.wheel_radius_estimation
        self._correct_radius = config.wheel_radius_estimation or any(f != 1.0 for f in config.wheel_radius_factors)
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
        if self.gate is not None:
            self.gate.reset()
        self._gate_idle = True
        self.radius.reset()

    @property
    def wheel_radius_factors(self) -> np.ndarray:
        """r_eff / r per axle the outputs use (loco_estimator.radius)."""
        return self.radius.factors.copy()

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

    # ------------------------------------------------------------------- gate
    def _row_status_bits(self) -> list[int]:
        """The sensor's INVALID bit of each Kalman row, then of the rail-angle input."""
        bits = [STATUS_MOTOR_INVALID] * self.p
        bits[self.ROW_ACCEL] = STATUS_IMU_INVALID
        bits[self.ROW_RADAR] = STATUS_RADAR_INVALID
        for row in self.PITCH_ROWS:
            bits[row] = STATUS_IMU_INVALID
        return bits + [STATUS_IMU_INVALID]

    def _row_noise(self) -> np.ndarray:
        """sigma of each Kalman row's sensor (config.sensor_noise), then of the IMU angle."""
        noise = self.config.sensor_noise
        sigma = np.full(self.p, noise.motor_velocity_radps)
        sigma[self.ROW_ACCEL] = noise.acceleration_mps2
        sigma[self.ROW_RADAR] = noise.radar_speed_mps
        for row, value in zip(self.PITCH_ROWS, (noise.pitch_rad, noise.pitch_rate_radps)):
            sigma[row] = value
        return np.append(sigma, noise.pitch_rad)

    def _row_accuracy(self) -> np.ndarray:
        """The estimator's own accuracy in each row's output where the seed states it (Section 4.8.3)."""
        accuracy = np.zeros(self.p + 1)
        accuracy[self.ROW_ACCEL] = SEED.acceleration_error_mps2
        accuracy[self.ROW_RADAR] = SEED.velocity_error_mps
        if self.PITCH_ROWS:
            accuracy[self.PITCH_ROWS[0]] = SEED.rail_angle_error_rad      # theta_V = beta_IMU - beta_hat (4.19)
        accuracy[self._beta_row] = SEED.rail_angle_error_rad
        return accuracy

    def _build_gate(self, max_force_step: float, max_body_pitch: float) -> InnovationGate:
        """The gate's allowance d, noise variance s^2 and re-admission rate g per row (loco_estimator.gate)."""
        kf = self.kalman
        C = self.model.C
        sigma = self._row_noise()
        s2 = np.append(noise_innovation_variance(kf.Phi, kf.K, C, np.square(sigma[:self.p])), sigma[-1] ** 2)
        forces = range(*self.FORCE_SLICE.indices(self.n))
        samples = int(math.ceil(STEP_RESPONSE_HORIZON_S / self.dt))
        peaks = step_response_peaks(kf.Phi, kf.K, C, forces, samples)
        allowance = np.append(max_force_step * peaks, max_body_pitch) + self._row_accuracy()
        inflation = np.append(np.diag(C @ kf.Qd @ C.T), 0.0)
        persistence = int(math.ceil(self.config.gate_persistence_s / self.dt - 1e-9))
        return InnovationGate(allowance, s2, inflation, chi2_threshold(self.config.gate_false_alarm_probability),
                              persistence)

    # ------------------------------------------------------------------- step
    def step(self, meas: Measurements) -> Estimate:
        """Advance one PCC period with sample `meas`; never returns NaN."""
        status = 0
        mask = self._full_mask
        t = meas.stamp_ns
        pitch = meas.pitch
        imu_ok = math.isfinite(pitch) and (not self.PITCH_ROWS or math.isfinite(meas.pitch_rate))
        gate = self.gate if self._initialised else None
        beta_before = (self._beta, self._beta_samples)
        if not imu_ok:
            status |= STATUS_IMU_INVALID
            for row in self.PITCH_ROWS:
                mask &= ~(1 << row)
            if gate is not None:
                gate.screen(self._beta_row, False, 0.0)
        else:
            use = True
            if gate is not None:
                use, persisted = gate.screen(self._beta_row, True, pitch - self._beta)
                if not use:
                    status |= STATUS_MEASUREMENT_REJECTED | (STATUS_IMU_INVALID if persisted else 0)
                    if self.PITCH_ROWS:
                        mask &= ~(1 << self.PITCH_ROWS[0])     # the same angle: theta_V = beta_IMU - beta_hat
            if use:
                self._update_rail_angle(pitch)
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
        if gate is not None:
            mask, status = self._screen(gate, mask, status, beta_before)
            beta = self._beta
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
        coupler = float(out[self.COUPLER_INDEX])
        if self._correct_radius:
            # radius.py: surface velocity eta v_dL, F_a / eta, and (4.18) kept with the corrected forces
            eta = self.radius.factors
            nominal_wheel = v_wheel
            v_wheel = eta * nominal_wheel
            corrected = force / eta
            coupler -= float(np.sum(force - corrected))
            force = corrected
        # (4.59) with loco_core.polach's standstill regularisation of the denominator
        slip = slip_ratio(v_wheel - v, v)
        mu = force / np.maximum(normal, MIN_NORMAL_FORCE)                      # (4.60)
        if self._learn_radius:
            self.radius.update(float(v), nominal_wheel, mu, status)
        return Estimate(stamp_ns=t, velocity=float(v), acceleration=float(out[d]), rail_angle=beta,
                        coupler_force=coupler, adhesion_force=force, normal_force=normal,
                        adhesion_coefficient=mu, slip_ratio=slip, wheel_surface_velocity=v_wheel, status=status)

    FORCE_SLICE = slice(1, 5)
    COUPLER_INDEX = 5

    def _screen(self, gate: InnovationGate, mask: int, status: int, beta_before: tuple[float, int]) -> tuple[int, int]:
        """Gate the valid rows on their innovations y - C x_k|k-1 - D u_k; returns the new (mask, status)."""
        n, m = self.n, self.m
        nu = self._y - self._CD @ self._z[:n + m]
        if mask == self._full_mask and self._gate_idle and np.all(np.abs(nu) <= self._gate_base):
            return mask, status            # the usual sample: every row valid, inside the normal gate
        for row in range(self.p):
            valid = bool((mask >> row) & 1)
            use, persisted = gate.screen(row, valid, float(nu[row]))
            if valid and not use:
                mask &= ~(1 << row)
                status |= STATUS_MEASUREMENT_REJECTED | (self._sensor_bit[row] if persisted else 0)
        if self.PITCH_ROWS and not (mask >> self.PITCH_ROWS[0]) & 1 and (self._beta, self._beta_samples) != beta_before:
            # theta_V rejected: its angle must not enter the rail-angle filter either
            self._beta, self._beta_samples = beta_before
            self._u[0] = math.sin(self._beta)
            self._u[1] = math.cos(self._beta)
        self._gate_idle = not any(gate.unused[:self.p])
        return mask, status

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
        wheel_speed = float(np.min(self.radius.factors * omega)) * self._r_over_R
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
