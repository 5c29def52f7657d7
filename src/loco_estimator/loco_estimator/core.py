"""The per-PCC-period step shared by the simplified and full estimators.

An estimator is built once from a continuous LinearModel (Sections 4.4, 4.5)
and a matrix H of derived outputs (acceleration (4.45), wheel surface
velocities (4.17), normal forces (4.52)-(4.58)) that are linear in the
filtered state and the input u = [sin(beta), cos(beta), T_M11..T_M22]. For
every subset of valid measurement rows one matrix

    [x_k|k (reported rows) ; x_k+1|k ; H [x_k|k; u_k]] = M_ext[mask] [x_k|k-1 ; u_k ; y_k]

is precomputed (the reported rows of x_k|k: v_V, F_a11..F_a22, F_C), so a
step is: read and validate the sample, one matrix-vector product, slip ratios
(4.59) and adhesion coefficients (4.60). These are compiled kernels
(loco_core.jit) on the estimator's arrays; Python initialises the filter and
packs the Estimate.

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
from numpy.typing import NDArray

from loco_core.jit import kernel
from loco_core.params import LocoParameters
from loco_core.polach import slip_ratio
from loco_core.scenario import Noise
from loco_core.traction import max_motor_torque
from loco_core.signals import (
    STATUS_IMU_INVALID,
    STATUS_MEASUREMENT_REJECTED,
    STATUS_MOTOR_INVALID,
    STATUS_NOT_CONVERGED,
    STATUS_RADAR_INVALID,
    STATUS_RADAR_STALE,
    Estimate,
    Measurements,
    read_only_arrays,
)

from loco_estimator.gate import (
    STEP_RESPONSE_HORIZON_S,
    InnovationGate,
    chi2_threshold,
    noise_innovation_variance,
    screen_kernel,
    step_response_peaks,
)
from loco_estimator.kalman import DiscreteKalman, LinearModel, step_product
from loco_estimator.metrics import SEED
from loco_estimator.radius import CreepModel, WheelRadiusEstimator
from loco_estimator.reduction import ReducedWheelset

N_AXLES = 4
RADIUS_VELOCITY_MARGIN_MPS = 5 * SEED.velocity_error_mps
"""m/s: the calibration's macro-slip test allows the velocity estimate this error (radius.py)."""
MIN_NORMAL_FORCE = 1.0
"""N: normal-force floor of the division (4.60) (a lifting wheelset gives mu -> 0, not inf)."""


# The step's integer constants (SteadyStateEstimator._spec): sizes, row layout (-1: no such row), options.
(
    S_N,
    S_M,
    S_ACCEL,
    S_RADAR,
    S_THETA,
    S_RATE,
    S_MOTOR,
    S_RADAR_TIMEOUT_NS,
    S_WARM_SAMPLES,
    S_GATED,
    S_PERSISTENCE,
    S_CORRECT_RADIUS,
    S_WORK,
    S_SENSOR_BIT,
) = (0, 1, 2, 3, 4, 5, 6, 10, 11, 12, 13, 14, 15, 20)
"""S_MOTOR: the four motor rows from here; S_WORK: where the workspace's parts after the first start (5 entries,
SteadyStateEstimator._workspace); S_SENSOR_BIT: each Kalman row's sensor INVALID bit from here."""
# Its float constants (SteadyStateEstimator._settings).
F_LPF_ALPHA, F_LEVEL_BODY_PITCH, F_GATE_K = range(3)
# The step's product [v_V, F_a11..F_a22, F_C of x_k|k; x_k+1|k; dv_V/dt, v_dL (4), F_N (4)]: offsets.
P_VELOCITY, P_FORCE, P_COUPLER, P_PRIOR = 0, 1, 5, 6

_slip_ratio = kernel(slip_ratio)
"""loco_core.polach's (4.59) with its standstill regularisation, compiled for the step's scalars."""


@kernel
def _update_rail_angle(rail: NDArray[np.float64], pitch: float, alpha: float, warm_samples: int) -> None:
    """(4.20) discretised exactly: beta <- beta + alpha (beta_IMU - beta), alpha = 1 - exp(-dt / tau).

    rail = [beta, samples taken]; over the first warm_samples the plain average (warm start).
    """
    samples = rail[1] + 1.0
    rail[1] = samples
    if samples == 1.0:
        rail[0] = pitch
        return
    gain = max(alpha, 1.0 / samples) if samples <= warm_samples else alpha
    rail[0] += gain * (pitch - rail[0])


@kernel
def _read_sample(
    spec: NDArray[np.int64],
    settings: NDArray[np.float64],
    z: NDArray[np.float64],
    rail: NDArray[np.float64],
    table: NDArray[np.float64],
    counts: NDArray[np.int64],
    gated: bool,
    omega: NDArray[np.float64],
    torque: NDArray[np.float64],
    radar: float,
    radar_age_ns: int,
    accel: float,
    pitch: float,
    pitch_rate: float,
) -> tuple[int, int, float, float]:
    """Validate one sample (module docstring) into u and y of z = [x_k|k-1; u; y], with the rail-angle filter.

    The held torques are u's torque entries. Returns (mask of usable rows, status, the rail state before).
    """
    n, m = spec[S_N], spec[S_M]
    u, y = z[n : n + m], z[n + m :]
    p = y.size
    accel_row, radar_row, theta_row, rate_row = spec[S_ACCEL], spec[S_RADAR], spec[S_THETA], spec[S_RATE]
    k, persistence = settings[F_GATE_K], spec[S_PERSISTENCE]
    status = 0
    mask = (1 << p) - 1
    beta_before, samples_before = rail[0], rail[1]
    imu_ok = math.isfinite(pitch) and (rate_row < 0 or math.isfinite(pitch_rate))
    if not imu_ok:
        status |= STATUS_IMU_INVALID
        if theta_row >= 0:
            mask &= ~((1 << theta_row) | (1 << rate_row))
        if gated:
            screen_kernel(table, k, persistence, counts, p, False, 0.0)
    else:
        use = True
        if gated:  # row p of the gate: the rail-angle filter's input
            use, persisted = screen_kernel(table, k, persistence, counts, p, True, pitch - rail[0])
            if not use:
                status |= STATUS_MEASUREMENT_REJECTED | (STATUS_IMU_INVALID if persisted else 0)
                if theta_row >= 0:
                    mask &= ~(1 << theta_row)  # the same angle: theta_V = beta_IMU - beta_hat
        if use:
            _update_rail_angle(rail, pitch, settings[F_LPF_ALPHA], spec[S_WARM_SAMPLES])
    if not math.isfinite(accel):
        status |= STATUS_IMU_INVALID
        mask &= ~(1 << accel_row)
        accel = 0.0
    if not math.isfinite(radar):
        status |= STATUS_RADAR_INVALID
        mask &= ~(1 << radar_row)
        radar = 0.0
    elif radar_age_ns > spec[S_RADAR_TIMEOUT_NS]:
        status |= STATUS_RADAR_STALE
        mask &= ~(1 << radar_row)
    for a in range(N_AXLES):
        row = spec[S_MOTOR + a]
        if math.isfinite(torque[a]):
            u[2 + a] = torque[a]
        if math.isfinite(omega[a]) and math.isfinite(torque[a]):
            y[row] = omega[a]
        else:
            status |= STATUS_MOTOR_INVALID
            mask &= ~(1 << row)
            y[row] = 0.0
    beta = rail[0]
    u[0] = math.sin(beta)
    u[1] = math.cos(beta)
    y[accel_row] = accel
    y[radar_row] = radar
    if theta_row >= 0:
        y[theta_row] = pitch - beta + settings[F_LEVEL_BODY_PITCH] if imu_ok else 0.0  # (4.19)
        y[rate_row] = pitch_rate if imu_ok else 0.0
    return mask, status, beta_before, samples_before


@kernel
def _screen(
    spec: NDArray[np.int64],
    settings: NDArray[np.float64],
    CD_T: NDArray[np.float64],
    z: NDArray[np.float64],
    rail: NDArray[np.float64],
    table: NDArray[np.float64],
    counts: NDArray[np.int64],
    mask: int,
    status: int,
    beta_before: float,
    samples_before: float,
) -> tuple[int, int]:
    """Gate the valid rows on their innovations y - C x_k|k-1 - D u_k; returns the new (mask, status)."""
    n, m = spec[S_N], spec[S_M]
    y = z[n + m :]
    k, persistence = settings[F_GATE_K], spec[S_PERSISTENCE]
    predicted = np.empty(y.size)
    step_product(CD_T, z[: n + m], predicted)
    for row in range(y.size):
        valid = (mask >> row) & 1 == 1
        use, persisted = screen_kernel(table, k, persistence, counts, row, valid, y[row] - predicted[row])
        if valid and not use:
            mask &= ~(1 << row)
            status |= STATUS_MEASUREMENT_REJECTED | (spec[S_SENSOR_BIT + row] if persisted else 0)
    theta_row = spec[S_THETA]
    if theta_row >= 0 and not (mask >> theta_row) & 1 and rail[1] != samples_before:
        # theta_V rejected: its angle must not enter the rail-angle filter either
        rail[0], rail[1] = beta_before, samples_before
        z[n] = math.sin(beta_before)
        z[n + 1] = math.cos(beta_before)
    return mask, status


@kernel
def _update(
    spec: NDArray[np.int64],
    M: NDArray[np.float64],
    z: NDArray[np.float64],
    product: NDArray[np.float64],
    eta: NDArray[np.float64],
    out: NDArray[np.float64],
    mask: int,
) -> tuple[float, float, float]:
    """The filter step with mask's matrix, then the outputs (4.59), (4.60) into out's rows
    [F_a, F_N, mu, lambda, v_dL]; returns (v, dv/dt, F_C)."""
    n = spec[S_N]
    step_product(M[mask], z, product)
    z[:n] = product[P_PRIOR : P_PRIOR + n]
    d = P_PRIOR + n
    v = product[P_VELOCITY]
    coupler = product[P_COUPLER]
    correct = spec[S_CORRECT_RADIUS] == 1
    correction = 0.0
    for a in range(N_AXLES):
        force = product[P_FORCE + a]
        wheel = product[d + 1 + a]
        normal = product[d + 5 + a]
        if correct:
            # radius.py: surface velocity eta v_dL, F_a / eta, and (4.18) kept with the corrected forces
            wheel = eta[a] * wheel
            corrected = force / eta[a]
            correction += force - corrected
            force = corrected
        out[0, a] = force
        out[1, a] = normal
        out[2, a] = force / (MIN_NORMAL_FORCE if normal < MIN_NORMAL_FORCE else normal)  # (4.60)
        out[3, a] = _slip_ratio(wheel - v, v)  # (4.59)
        out[4, a] = wheel
    return v, product[d], coupler - correction


@kernel
def _workspace_parts(
    spec: NDArray[np.int64], work: NDArray[np.float64]
) -> tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
]:
    """(settings, gate table, [C D]^T, z, rail, product): views of the workspace (SteadyStateEstimator._workspace)."""
    n, m = spec[S_N], spec[S_M]
    table, CD_T, z, rail, product = spec[S_WORK : S_WORK + 5]
    p = rail - z - n - m
    return (
        work[:table],
        work[table:CD_T].reshape((4, p + 1)),
        work[CD_T:z].reshape((n + m, p)),
        work[z:rail],
        work[rail:product],
        work[product:],
    )


@kernel
def _step_kernel(
    spec: NDArray[np.int64],
    work: NDArray[np.float64],
    M: NDArray[np.float64],
    counts: NDArray[np.int64],
    eta: NDArray[np.float64],
    out: NDArray[np.float64],
    omega: NDArray[np.float64],
    torque: NDArray[np.float64],
    radar: float,
    radar_age_ns: int,
    accel: float,
    pitch: float,
    pitch_rate: float,
) -> tuple[int, float, float, float, float]:
    """One period of an initialised estimator: read, gate, update. Returns (status, v, dv/dt, F_C, beta)."""
    settings, table, CD_T, z, rail, product = _workspace_parts(spec, work)
    gated = spec[S_GATED] == 1
    mask, status, beta_before, samples_before = _read_sample(
        spec, settings, z, rail, table, counts, gated, omega, torque, radar, radar_age_ns, accel, pitch, pitch_rate
    )
    if gated:
        mask, status = _screen(spec, settings, CD_T, z, rail, table, counts, mask, status, beta_before, samples_before)
    v, a, coupler = _update(spec, M, z, product, eta, out, mask)
    return status, v, a, coupler, rail[0]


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
    """Initial velocity under traction: the slowest wheel's r omega_M / R if within this of the radar, else the radar
    (a wheel slipping at the start); rolling (no torque), the wheels' mean whatever the radar (initial_wheel_speed)."""
    coupler_noise_all_axles: bool = True
    """Coupler-force process noise n_axles^2 x the seed's 1e12 (simplified.coupler_noise_intensity); False: the
    seed's."""
    innovation_gate: bool = True
    """Skip and flag implausible measurements (loco_estimator.gate); False: every finite, fresh sample is used."""
    sensor_noise: Noise = SEED_SENSOR_NOISE
    """Standard deviations of the sensors' white noise, the gate's s (radar, accelerometer, IMU angle and rate,
    encoders)."""
    gate_false_alarm_probability: float = 1e-6
    """Per row and sample, under the sensor noise alone: 1e-6 is ~0.14 false rejections in the seed's
    Sections 4.8 and 5.6 runs together (~1.4e5 noise-dominated row samples)."""
    gate_persistence_s: float = 0.1
    """A row rejected this long without a break sets its sensor's INVALID bit (as long as radar_timeout_s)."""
    wheel_radius_factors: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    """r_eff / r per axle [11, 12, 21, 22] the outputs are corrected with (loco_estimator.radius), e.g. a
    previous calibration's; all 1: the nominal radius."""
    wheel_radius_estimation: bool = True
    """Learn wheel_radius_factors from the radar whenever an axle's creep is known to within radius_max_creep
    and no axle slips (loco_estimator.radius). On by default: with nominal wheels the factors stay within
    ~0.1 % of 1 (docs/estimator.md)."""
    radius_time_constant_s: float = 10.0
    """Averaging time of the radius factors, in qualifying running (the velocity error is correlated over ~1 s)."""
    radius_min_speed_mps: float = 5.0 / 3.6
    """No calibration below 5 km/h, the seed's starting-strategy range (Section 2.5.1)."""
    radius_max_creep: float = 1e-3
    """Widest creep interval (over the levels that can carry the sample's mu) a calibration sample may have;
    the sample uses its midpoint (radius.py)."""
    radius_factor_bound: float = 0.03
    """Learned factors stay within 1 +- this; a sample implying more is rejected (beyond it: re-profiling)."""
    radius_rate_limit_per_s: float = 0.005
    """Largest change of a learned factor per second of qualifying running."""
    radius_sample_period_s: float = 0.01
    """Calibration samples are taken this often (the velocity error is correlated over ~1 s)."""
    radius_slip_acceleration_mps2: float = 0.5
    """A wheel's surface acceleration differing from the body's by more than this is a slip: no calibration."""
    radius_slip_hold_s: float = 1.0
    """No calibration for this long after a slip was seen (re-adhesion)."""
    velocity_init_radius_uncertainty: float = 0.003
    """Relative 1-sigma error assumed for a wheel-based initial velocity (unknown wear): the velocity warm
    start's initial variance (velocity_warm_start_gain); 0: no warm start. 0.3 % (less than the +-1 % wear's
    own spread) keeps the radar noise the first samples take below the seed's 2 x 0.008 m/s (docs/estimator.md)."""

    def __post_init__(self) -> None:
        chi2_threshold(self.gate_false_alarm_probability)  # raises on a probability outside (0, 1)
        if not self.gate_persistence_s > 0.0:
            raise ValueError(f"gate_persistence_s must be > 0, got {self.gate_persistence_s!r}")
        if not 0.0 < self.radius_max_creep < 1.0:
            raise ValueError(f"radius_max_creep must be in (0, 1), got {self.radius_max_creep!r}")
        if not 0.0 < self.radius_factor_bound < 0.5:
            raise ValueError(f"radius_factor_bound must be in (0, 0.5), got {self.radius_factor_bound!r}")
        for name in ("radius_rate_limit_per_s", "radius_sample_period_s", "radius_slip_acceleration_mps2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not self.radius_slip_hold_s >= 0.0:
            raise ValueError(f"radius_slip_hold_s must be >= 0, got {self.radius_slip_hold_s!r}")


class SteadyStateEstimator:
    """Discrete steady-state Kalman estimator with the seed's derived outputs (base class).

    Subclasses provide the model, the derived-output matrix H, the row layout
    and the initial state.
    """

    ROW_ACCEL = 0
    ROW_RADAR = 1
    PITCH_ROWS: tuple[int, ...] = ()
    MOTOR_ROWS: tuple[int, ...] = ()
    level_body_pitch = 0.0
    """theta_V at rest on level track, where the IMU reads zero (the full estimator's pitch row, (4.19))."""

    def __init__(
        self,
        params: LocoParameters,
        model: LinearModel,
        reduced: ReducedWheelset,
        H: np.ndarray,
        gain_subsets: list[np.ndarray],
        config: EstimatorConfig,
        *,
        max_force_step: float,
        max_body_pitch: float,
        static_normal_forces: np.ndarray,
    ):
        self.params = params
        self.model = model
        self.reduced = reduced
        self.config = config
        self.dt = config.dt
        self.kalman = DiscreteKalman(model, config.dt, gain_subsets)
        n, m, p = self.kalman.n, self.kalman.m, self.kalman.p
        self.n, self.m, self.p = n, m, p
        self.H = H
        self._M = self._step_matrices(H)
        self._settle_ns = int(round(config.settle_time_s * 1e9))
        self._r_over_R = params.geometry.r / params.traction.R
        self._rolling_torque = ROLLING_TORQUE_FRACTION * max_motor_torque(params.traction, params.geometry)
        self.gate = self._build_gate(max_force_step, max_body_pitch) if config.innovation_gate else None
        self.radius = radius_estimator(params, config, static_normal_forces)
        self._learn_radius = config.wheel_radius_estimation
        self._radar_gain = float(self.kalman.K[0, self.ROW_RADAR])
        self._warm = np.zeros(3)  # velocity warm start: [variance, last radar stamp used, active]
        gate = self.gate if self.gate is not None else _unused_gate(p + 1)
        self._build_workspace(gate)
        self._spec = self._kernel_constants(gate)
        self._gate_counts = gate.counts
        self._kernel_arrays = (self._spec, self._work, self._M, gate.counts, self.radius.factors)  # updated in place
        self._compile()

    def _build_workspace(self, gate: InnovationGate) -> None:
        """The step kernel's float arrays as one (_workspace): constants, then z, the rail state, the product."""
        n, m, p = self.n, self.m, self.p
        settings = np.array(
            [
                1.0 - math.exp(-self.dt / self.params.controller.tau_LPF),  # (4.20) exactly (ZOH)
                self.level_body_pitch,
                gate.k,
            ]
        )
        C_D = np.hstack([self.model.C, self.model.D])
        self._work, parts, self._work_starts = _workspace(
            settings, gate.table, C_D.T, np.zeros(n + m + p), np.zeros(2), np.zeros(self._M.shape[2])
        )
        self._settings, self._gate_table, _, self._z, self._rail, self._product = parts
        self._x_prior = self._z[:n]  # view: the prior lives in the input vector

    def _step_matrices(self, H: np.ndarray) -> np.ndarray:
        """M_ext per row mask (module docstring), transposed for step_product; rows as P_VELOCITY..."""
        n, m = self.n, self.m
        Hx, Hu = H[:, :n], H[:, n:]
        reported = [0, *range(self.FORCE_SLICE.start, self.FORCE_SLICE.stop), self.COUPLER_INDEX]
        matrices = []
        for M in self.kalman.step_matrices:
            derived = Hx @ M[:n]
            derived[:, n : n + m] += Hu
            matrices.append(np.vstack([M[reported], M[n:], derived]).T)
        return np.ascontiguousarray(np.stack(matrices))

    def _kernel_constants(self, gate: InnovationGate) -> np.ndarray:
        """spec: the step kernels' integer constants (S_* above)."""
        config, p = self.config, self.p
        tau = self.params.controller.tau_LPF
        pitch_rows = tuple(self.PITCH_ROWS) + (-1,) * (2 - len(self.PITCH_ROWS))
        warm_samples = int(math.ceil(tau / config.dt)) if config.rail_angle_warm_start else 1
        correct_radius = config.wheel_radius_estimation or any(f != 1.0 for f in config.wheel_radius_factors)
        spec = np.array(
            [
                self.n,
                self.m,
                self.ROW_ACCEL,
                self.ROW_RADAR,
                *pitch_rows,
                *self.MOTOR_ROWS,
                int(round(config.radar_timeout_s * 1e9)),
                warm_samples,
                self.gate is not None,
                gate.persistence,
                correct_radius,
                *self._work_starts,
                *self._row_status_bits()[:p],
            ],
            dtype=np.int64,
        )
        return spec

    def _compile(self) -> None:
        """Run the step's kernels once (compiled, or loaded from numba's cache) before the PCC loop starts,
        for writable (offline) and read-only (a node's) input arrays."""
        for sample in (Measurements(stamp_ns=0), read_only_arrays(Measurements(stamp_ns=0))):
            self.reset()
            self.step(sample)  # initialising: _read_sample, _update
            self.step(sample)  # initialised: _step_kernel
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the state: the next valid sample initialises the filter again (a new run).

        The wheel-radius factors go back to config.wheel_radius_factors; nothing else resets them (radius.py).
        """
        self._initialised = False
        self._z[:] = 0.0  # the prior and the held torques (u's torque entries)
        self._rail[:] = 0.0
        self._t_init_ns = 0
        self._warm[:] = 0.0
        if self.gate is not None:
            self.gate.reset()
        self.radius.reset()

    @property
    def wheel_radius_factors(self) -> np.ndarray:
        """r_eff / r per axle the outputs use (loco_estimator.radius)."""
        return self.radius.factors.copy()

    @property
    def velocity_warm_start_active(self) -> bool:
        """True while the velocity warm start adds its gain to the steady filter's (after a wheel-based start)."""
        return bool(self._warm[2])

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def rail_angle(self) -> float:
        return float(self._rail[0])

    def _initial_state(self, velocity: float, omega: np.ndarray, torque: np.ndarray, accel: float) -> np.ndarray:
        raise NotImplementedError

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
            accuracy[self.PITCH_ROWS[0]] = SEED.rail_angle_error_rad  # theta_V = beta_IMU - beta_hat (4.19)
        accuracy[self.p] = SEED.rail_angle_error_rad  # the rail-angle filter's input
        return accuracy

    def _build_gate(self, max_force_step: float, max_body_pitch: float) -> InnovationGate:
        """The gate's allowance d, noise variance s^2 and re-admission rate g per row (loco_estimator.gate)."""
        kf = self.kalman
        C = self.model.C
        sigma = self._row_noise()
        s2 = np.append(noise_innovation_variance(kf.Phi, kf.K, C, np.square(sigma[: self.p])), sigma[-1] ** 2)
        forces = range(*self.FORCE_SLICE.indices(self.n))
        samples = int(math.ceil(STEP_RESPONSE_HORIZON_S / self.dt))
        peaks = step_response_peaks(kf.Phi, kf.K, C, forces, samples)
        allowance = np.append(max_force_step * peaks, max_body_pitch) + self._row_accuracy()
        inflation = np.append(np.diag(C @ kf.Qd @ C.T), 0.0)
        persistence = int(math.ceil(self.config.gate_persistence_s / self.dt - 1e-9))
        return InnovationGate(
            allowance, s2, inflation, chi2_threshold(self.config.gate_false_alarm_probability), persistence
        )

    # ------------------------------------------------------------------- step
    def step(self, meas: Measurements) -> Estimate:
        """Advance one PCC period with sample `meas`; never returns NaN."""
        t = meas.stamp_ns
        out = np.empty((5, N_AXLES))  # the Estimate's arrays: fresh each period
        sample = (
            meas.motor_velocity,
            meas.motor_torque,
            meas.radar_speed,
            t - meas.radar_stamp_ns,
            meas.acceleration,
            meas.pitch,
            meas.pitch_rate,
        )
        if self._initialised:
            # numba's Dispatcher.__call__ takes the kernel's ParamSpec, which mypy cannot match to two unpacked tuples
            status, velocity, accel, coupler, beta = _step_kernel(*self._kernel_arrays, out, *sample)  # type: ignore[arg-type]
        else:
            mask, status, _, _ = _read_sample(
                self._spec, self._settings, self._z, self._rail, self._gate_table, self._gate_counts, False, *sample
            )
            if not self._try_initialise(meas, mask):
                return Estimate(stamp_ns=t, rail_angle=self.rail_angle, status=status | STATUS_NOT_CONVERGED)
            velocity, accel, coupler = _update(
                self._spec, self._M, self._z, self._product, self.radius.factors, out, mask
            )
            beta = self.rail_angle
        if self._warm[2]:
            velocity = self._warm_start(meas, status, velocity, out)
        if t - self._t_init_ns < self._settle_ns:
            status |= STATUS_NOT_CONVERGED
        if self._learn_radius:
            derived = P_PRIOR + self.n  # the product's [dv_V/dt, v_dL (4), F_N (4)]: nominal-radius v_dL
            self.radius.update(velocity, accel, self._product[derived + 1 : derived + 5], out[1], out[2], status)
        return Estimate(
            stamp_ns=t,
            velocity=velocity,
            acceleration=accel,
            rail_angle=beta,
            coupler_force=coupler,
            adhesion_force=out[0],
            normal_force=out[1],
            adhesion_coefficient=out[2],
            slip_ratio=out[3],
            wheel_surface_velocity=out[4],
            status=status,
        )

    FORCE_SLICE = slice(1, 5)
    COUPLER_INDEX = 5

    def _try_initialise(self, meas: Measurements, mask: int) -> bool:
        """Initialise on the first sample with all motor rows valid and a velocity source."""
        if any(not (mask >> row) & 1 for row in self.MOTOR_ROWS):
            return False
        n, m = self.n, self.m
        y = self._z[n + m :]  # as read: a row that is not valid reads 0 or is unused
        omega = np.asarray(meas.motor_velocity, dtype=float)
        wheel_speed, rolling = initial_wheel_speed(
            self.radius.factors * omega * self._r_over_R,
            np.asarray(meas.motor_torque, dtype=float),
            self._rolling_torque,
        )
        radar = float(y[self.ROW_RADAR])
        if (
            not rolling
            and (mask >> self.ROW_RADAR) & 1
            and abs(radar - wheel_speed) > self.config.wheel_speed_init_tolerance_mps
        ):
            velocity = radar
        else:
            velocity = wheel_speed
        accel = float(y[self.ROW_ACCEL]) if (mask >> self.ROW_ACCEL) & 1 else 0.0
        torque = self._z[n + 2 : n + m].copy()  # the held torques
        self._x_prior[:] = self._initial_state(velocity, omega, torque, accel)
        self._t_init_ns = meas.stamp_ns
        self._initialised = True
        if self.config.velocity_init_radius_uncertainty > 0.0:  # the warm start, from either source's variance
            variance = (
                (self.config.velocity_init_radius_uncertainty * velocity) ** 2
                if velocity == wheel_speed
                else self.config.sensor_noise.radar_speed_mps**2
            )  # one radar sample's
            self._warm[:] = (variance, meas.radar_stamp_ns, 1.0)
        return True

    def _warm_start(self, meas: Measurements, status: int, velocity: float, out: np.ndarray) -> float:
        """After a wheel-based initialisation: the radar's fresh samples correct v_V with the gain a time-varying
        filter would give an initial error of variance P (velocity_warm_start_gain) beyond the steady gain;
        ends when that gain falls to the steady one. Returns the corrected velocity."""
        variance, last_stamp, _ = self._warm
        sigma2 = self.config.sensor_noise.radar_speed_mps**2
        if (
            status & (STATUS_RADAR_INVALID | STATUS_RADAR_STALE | STATUS_MEASUREMENT_REJECTED)
            or meas.radar_stamp_ns == last_stamp
        ):
            return velocity
        gain, self._warm[0] = velocity_warm_start_gain(variance, sigma2)
        self._warm[1] = meas.radar_stamp_ns
        extra = gain - self._radar_gain
        if extra <= 0.0:
            self._warm[2] = 0.0
            return velocity
        correction = extra * (float(meas.radar_speed) - velocity)
        self._x_prior[0] += correction
        velocity += correction
        out[3] = slip_ratio(out[4] - velocity, velocity)  # (4.59) with the corrected velocity
        return velocity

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


ROLLING_TORQUE_FRACTION = 0.01
"""Motor torques within this of T_Mmax (65 N m) are rolling without creep: the most compliant of Table B.2's curves
(very low) carries that at a creep of 8e-5, under a thirtieth of the spread of four wheels' mean wear (0.29 % for
wears uniform in +-1 %; initial_wheel_speed)."""


def initial_wheel_speed(surface: np.ndarray, torque: np.ndarray, rolling_torque: float) -> tuple[float, bool]:
    """(the wheels' estimate of the velocity at initialisation, whether they roll), from their surface speeds
    eta r omega_M / R and the motor torques.

    Rolling (every motor torque within rolling_torque: no creep, and no wheel can slip without torque): the mean
    of the four, each off by its own unknown wear only; the mean of four independent wears has half the spread
    of one, where the slowest wheel is the most worn, biased by the wear's lowest order statistic (-0.6 % for
    wears uniform in +-1 %). Under traction the slowest (the one creeping or slipping least), as before.
    """
    if np.all(np.isfinite(torque)) and np.all(np.abs(torque) <= rolling_torque):
        return float(np.mean(surface)), True
    return float(np.min(surface)), False


def velocity_warm_start_gain(variance: float, sensor_variance: float) -> tuple[float, float]:
    """(gain, variance after) of one measurement of a constant with prior variance `variance` (the initial
    velocity's error from the wheel radius, corrected by the radar samples one by one)."""
    gain = variance / (variance + sensor_variance)
    return gain, variance * (1.0 - gain)


def radius_estimator(
    params: LocoParameters, config: EstimatorConfig, static_normal_forces: np.ndarray
) -> WheelRadiusEstimator:
    """The wheel-radius calibration of config (loco_estimator.radius); its mu margin is the seed's mu accuracy."""
    return WheelRadiusEstimator(
        config.wheel_radius_factors,
        config.dt,
        CreepModel(params, static_normal_forces, config.radius_min_speed_mps),
        time_constant_s=config.radius_time_constant_s,
        min_speed_mps=config.radius_min_speed_mps,
        max_creep=config.radius_max_creep,
        bound=config.radius_factor_bound,
        rate_limit_per_s=config.radius_rate_limit_per_s,
        sample_period_s=config.radius_sample_period_s,
        slip_acceleration_mps2=config.radius_slip_acceleration_mps2,
        slip_hold_s=config.radius_slip_hold_s,
        mu_margin=SEED.mu_error_simplified,
        velocity_margin_mps=RADIUS_VELOCITY_MARGIN_MPS,
    )


def _workspace(*parts: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], list[int]]:
    """One float array holding copies of `parts`, its views of them, and where the parts after the first start.

    Fewer kernel arguments: each costs a call ~0.1-0.3 us. _workspace_parts takes the array apart again.
    """
    ends = np.cumsum([part.size for part in parts])
    work = np.concatenate([part.ravel() for part in parts])
    views = [work[end - part.size : end].reshape(part.shape) for part, end in zip(parts, ends)]
    return work, views, [int(end) for end in ends[:-1]]


def _unused_gate(rows: int) -> InnovationGate:
    """The kernels' gate arguments of an estimator without the gate (never screened)."""
    zeros = np.zeros(rows)
    return InnovationGate(zeros, zeros, zeros, 1.0, 1)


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
