"""The simulated train as a PCC sees it: torque commands held over a period in, sensor samples out.

Period k covers [t_k, t_k+1) with t_k = k / pcc_rate. `measure()` samples the
sensors at t_k; `step(torque)` holds the command over the period (zero-order
hold) and advances the state to t_k+1. The sensor samples and the truth are
gathered from the state by compiled kernels (loco_core.jit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from loco_core import AXLES
from loco_core.jit import kernel
from loco_core.params import LocoParameters
from loco_core.polach import reference_velocity_kernel
from loco_core.signals import LEVEL_CODES, SIM_FALLBACK_TORQUE, SIM_OK, Measurements, per_axle_zeros
from loco_sim.integrator import ExponentialIntegrator
from loco_sim.pcc import command_problem
from loco_sim.model import (
    COUPLER,
    REFERENCE,
    SLIP,
    TORQUE,
    V_WAG,
    Environment,
    TrainModel,
    normal_force_kernel,
    q_index,
    v_index,
)
from loco_core.scenario import AdhesionValue, Scenario, nearest_level_name


@dataclass(slots=True)
class SimTruth:
    """Ground truth at t_k, for analysis only (the estimator and controller never see it)."""

    stamp_ns: int
    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0
    rail_angle: float = 0.0
    body_pitch: float = 0.0
    coupler_force: float = 0.0
    wagon_velocity: float = 0.0
    adhesion_force: np.ndarray = field(default_factory=per_axle_zeros)
    normal_force: np.ndarray = field(default_factory=per_axle_zeros)
    adhesion_coefficient: np.ndarray = field(default_factory=per_axle_zeros)
    slip_ratio: np.ndarray = field(default_factory=per_axle_zeros)
    slip_velocity: np.ndarray = field(default_factory=per_axle_zeros)
    wheel_surface_velocity: np.ndarray = field(default_factory=per_axle_zeros)
    wheel_left_velocity: np.ndarray = field(default_factory=per_axle_zeros)
    wheel_right_velocity: np.ndarray = field(default_factory=per_axle_zeros)
    motor_velocity: np.ndarray = field(default_factory=per_axle_zeros)
    motor_torque: np.ndarray = field(default_factory=per_axle_zeros)
    torque_command: np.ndarray = field(default_factory=per_axle_zeros)
    adhesion_level: int = 0
    """LEVEL_CODES of the named level in force, or of the nearest one for a condition or explicit parameters
    (loco_core.scenario.nearest_level_name); the exact parameters: Scenario.adhesion_at(t)."""
    sim_flags: int = SIM_OK


def _velocity_rows(prefix: str) -> list[int]:
    return [v_index(f"{prefix}{axle}") for axle in AXLES]


# Layout of Simulator._rows, the state indices the kernels below take (arguments, not globals: see loco_sim.model).
POSITION, VELOCITY, PITCH, PITCH_RATE, WAGON_VELOCITY = range(5)
LEFT, RIGHT, MOTOR, MOTOR_TORQUE = 5, 9, 13, 17
# Layout of the sensor sample: Measurements' arrays and scalars.
SENSED_MOTOR_VELOCITY, SENSED_MOTOR_TORQUE, SENSED_RADAR, SENSED_ACCELERATION, SENSED_PITCH, SENSED_PITCH_RATE = (
    0,
    4,
    8,
    9,
    10,
    11,
)


@kernel
def _sense(
    x: NDArray[np.float64],
    derivative: NDArray[np.float64],
    rows: NDArray[np.int64],
    draws: NDArray[np.float64],
    sigma: NDArray[np.float64],
    pitch_offset: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """The noisy sensor sample (layout SENSED_*) from the state and one standard normal draw per noise
    sample, in the order radar (when len(draws) is 12), motor velocities, motor torques, accelerometer,
    pitch, pitch rate; sigma holds the Noise deviations in that order."""
    k = 0
    if draws.size == 12:
        out[SENSED_RADAR] = x[rows[VELOCITY]] + sigma[0] * draws[0]
        k = 1
    for a in range(4):
        out[SENSED_MOTOR_VELOCITY + a] = x[rows[MOTOR + a]] + sigma[1] * draws[k + a]
        out[SENSED_MOTOR_TORQUE + a] = x[rows[MOTOR_TORQUE + a]] + sigma[2] * draws[k + 4 + a]
    out[SENSED_ACCELERATION] = derivative[rows[VELOCITY]] + sigma[3] * draws[k + 8]
    out[SENSED_PITCH] = pitch_offset[0] + x[rows[PITCH]] - pitch_offset[1] + sigma[4] * draws[k + 9]
    out[SENSED_PITCH_RATE] = x[rows[PITCH_RATE]] + sigma[5] * draws[k + 10]


@kernel
def _gather_truth(
    x: NDArray[np.float64],
    observed: NDArray[np.float64],
    forces: NDArray[np.float64],
    cos_b: float,
    constants: NDArray[np.float64],
    rows: NDArray[np.int64],
    r: float,
    out: NDArray[np.float64],
) -> None:
    """SimTruth's per-axle arrays into out[0:10] (its field order, adhesion_force to motor_torque) and
    position, velocity, body_pitch, wagon_velocity into out[10]."""
    for a in range(4):
        adhesion = forces[2 * a] + forces[2 * a + 1]
        normal = normal_force_kernel(observed, a, cos_b, constants)
        slip = observed[SLIP + 2 * a]  # the left wheel's r phi' - v_W
        out[0, a] = adhesion
        out[1, a] = normal
        out[2, a] = adhesion / (1.0 if normal < 1.0 else normal)
        out[3, a] = slip / reference_velocity_kernel(observed[REFERENCE + 2 * a])  # (3.46b)
        out[4, a] = slip
        out[5, a] = r * x[rows[LEFT + a]]
        out[6, a] = x[rows[LEFT + a]]
        out[7, a] = x[rows[RIGHT + a]]
        out[8, a] = x[rows[MOTOR + a]]
        out[9, a] = x[rows[MOTOR_TORQUE + a]]
    for i, row in enumerate((POSITION, VELOCITY, PITCH, WAGON_VELOCITY)):
        out[10, i] = x[rows[row]]


class Simulator:
    """Scenario + train model + integrator + sensor models; deterministic for a given seed."""

    def __init__(self, scenario: Scenario, params: LocoParameters | None = None):
        self.scenario = scenario
        self.params = params if params is not None else scenario.parameters()
        self.model = TrainModel(self.params)
        self.integrator = ExponentialIntegrator(self.model, scenario.dt / scenario.substeps)
        self.rng = np.random.default_rng(scenario.seed)
        self.period = 0
        self._environment = Environment(rail_angle=scenario.rail_angle_rad, level=scenario.level_at(0.0))
        self._environment_period = 0
        initial = self.model.initial_state(scenario.initial_velocity_mps, self.environment())
        self._evaluation = self.integrator.evaluate(initial, self.environment())
        self._spare = self.integrator.evaluate(initial.copy(), self.environment())  # step() writes the next one here
        self.last_command = np.zeros(4)
        self.fallback = False
        self._radar_every = max(1, int(round(scenario.pcc_rate_hz / scenario.radar_rate_hz)))
        self._radar = (float("nan"), 0)
        self._rows = np.array(
            [q_index("x_V"), v_index("x_V"), q_index("theta_V"), v_index("theta_V"), V_WAG]
            + _velocity_rows("theta_L")
            + _velocity_rows("theta_R")
            + _velocity_rows("theta_M")
            + list(range(TORQUE.start, TORQUE.stop))
        )
        noise = scenario.noise
        self._sigma = np.array(
            [
                noise.radar_speed_mps,
                noise.motor_velocity_radps,
                noise.motor_torque_Nm,
                noise.acceleration_mps2,
                noise.pitch_rad,
                noise.pitch_rate_radps,
            ]
        )
        # The IMU is aligned at installation to read zero at rest on level track: it reports
        # beta + (theta_V - level_body_pitch). With Table B.5's soft primary springs the body
        # sits 7 mrad nose-up at rest (the rear bogie carries more), which an unaligned IMU
        # would add to every rail-angle estimate.
        level = self.model.initial_state(0.0, Environment(rail_angle=0.0, level=self.environment().level))
        self.level_body_pitch = float(level[q_index("theta_V")])
        self._pitch_offset = np.array([scenario.rail_angle_rad, self.level_body_pitch])
        self._cos_rail_angle = math.cos(scenario.rail_angle_rad)
        # Every kernel of the PCC loop runs once here (results discarded), so the first period does not pay
        # for compiling it or loading it from the cache.
        self.integrator.advance(self.state, self.last_command, self.environment(), 1, self._evaluation)
        self._sense(np.zeros(12))
        self.truth()

    # ------------------------------------------------------------------ timing
    @property
    def time_s(self) -> float:
        return self.period * self.scenario.dt

    @property
    def stamp_ns(self) -> int:
        return int(round(self.period * 1e9 / self.scenario.pcc_rate_hz))

    @property
    def finished(self) -> bool:
        return self.period >= self.scenario.periods

    def environment(self) -> Environment:
        if self._environment_period != self.period:  # the schedule is looked up once a period
            self._environment_period = self.period
            level = self.scenario.level_at(self.time_s)
            if level != self._environment.level:
                self._environment = Environment(rail_angle=self.scenario.rail_angle_rad, level=level)
        return self._environment

    def notch(self) -> int:
        return self.scenario.notch_at(self.time_s)

    def _level_code(self, level: AdhesionValue) -> int:
        """SimTruth.adhesion_level of an adhesion value (its nearest named level's code)."""
        return LEVEL_CODES[nearest_level_name(level, self.params.adhesion_levels)]

    # --------------------------------------------------------------- advancing
    def step(self, torque_command: np.ndarray, *, fallback: bool = False) -> None:
        """Hold `torque_command` (N m per motor) over period k and advance to t_k+1.

        The torque is what the PCC applies (loco_sim.pcc has checked it); `fallback` marks it
        as the PCC's fallback torque in the next truth sample (SIM_FALLBACK_TORQUE).
        """
        command = np.asarray(torque_command, dtype=float)
        problem = command_problem(command, math.inf)
        if problem is not None:
            raise ValueError(f"torque command: {problem}: {torque_command!r}")
        self.last_command = command.copy()
        self.fallback = fallback
        env = self.environment()
        end = self.integrator.advance(
            self.state, command, env, self.scenario.substeps, self._evaluation, into=self._spare
        )
        self.period += 1
        if self.environment() is not env:  # the adhesion level changes at this period boundary
            end = self.integrator.evaluate(end.x, self.environment())
        self._evaluation, self._spare = end, self._evaluation

    @property
    def state(self) -> np.ndarray:
        """The 65-state vector at t_k (see loco_sim.model); the simulator reuses the array two steps
        later, so copy it to keep it."""
        return self._evaluation.x

    # ---------------------------------------------------------------- sampling
    def _acceleration(self) -> float:
        return float(self._evaluation.derivative[self._rows[VELOCITY]])

    def _sense(self, draws: np.ndarray) -> np.ndarray:
        sample = np.empty(SENSED_PITCH_RATE + 1)
        _sense(self.state, self._evaluation.derivative, self._rows, draws, self._sigma, self._pitch_offset, sample)
        return sample

    def measure(self) -> Measurements:
        """The PCC sample at t_k: encoders, applied torques, radar, accelerometer, IMU (4.19), with noise."""
        radar = self.period % self._radar_every == 0
        # One call draws the same numbers as one draw per noise sample in the order of _sense.
        sample = self._sense(self.rng.standard_normal(12 if radar else 11))
        stamp_ns = self.stamp_ns
        if radar:
            self._radar = (float(sample[SENSED_RADAR]), stamp_ns)
        acceleration, pitch, pitch_rate = sample[SENSED_ACCELERATION:].tolist()
        return Measurements(
            stamp_ns=stamp_ns,
            motor_velocity=sample[SENSED_MOTOR_VELOCITY : SENSED_MOTOR_VELOCITY + 4],
            motor_torque=sample[SENSED_MOTOR_TORQUE : SENSED_MOTOR_TORQUE + 4],
            radar_speed=self._radar[0],
            radar_stamp_ns=self._radar[1],
            acceleration=acceleration,
            pitch=pitch,
            pitch_rate=pitch_rate,
        )

    def truth(self) -> SimTruth:
        """Ground truth at t_k (no noise)."""
        x, env, evaluation = self.state, self.environment(), self._evaluation
        gathered = np.empty((11, 4))
        _gather_truth(
            x,
            evaluation.observed,
            evaluation.forces,
            self._cos_rail_angle,
            self.model.constants,
            self._rows,
            self.params.geometry.r,
            gathered,
        )
        adhesion, normal, coefficient, slip_ratio, slip_velocity, surface, left, right, motor, torque, rest = gathered
        position, velocity, body_pitch, wagon_velocity = rest.tolist()
        return SimTruth(
            stamp_ns=self.stamp_ns,
            position=position,
            velocity=velocity,
            acceleration=self._acceleration(),
            rail_angle=env.rail_angle,
            body_pitch=body_pitch,
            coupler_force=float(evaluation.observed[COUPLER]),  # (3.32)
            wagon_velocity=wagon_velocity,
            adhesion_force=adhesion,
            normal_force=normal,
            adhesion_coefficient=coefficient,
            slip_ratio=slip_ratio,
            slip_velocity=slip_velocity,
            wheel_surface_velocity=surface,
            wheel_left_velocity=left,
            wheel_right_velocity=right,
            motor_velocity=motor,
            motor_torque=torque,
            torque_command=self.last_command.copy(),
            adhesion_level=self._level_code(env.level),
            sim_flags=SIM_FALLBACK_TORQUE if self.fallback else SIM_OK,
        )
