"""The simulated train as a PCC sees it: torque commands held over a period in, sensor samples out.

Period k covers [t_k, t_k+1) with t_k = k / pcc_rate. `measure()` samples the
sensors at t_k; `step(torque)` holds the command over the period (zero-order
hold) and advances the state to t_k+1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from loco_core import AXLES
from loco_core.params import LocoParameters
from loco_core.polach import slip_ratio
from loco_core.signals import LEVEL_CODES, SIM_FALLBACK_TORQUE, SIM_OK, Measurements, per_axle_zeros
from loco_sim.integrator import ExponentialIntegrator
from loco_sim.pcc import command_problem
from loco_sim.model import TORQUE, V_WAG, Environment, TrainModel, q_index, v_index
from loco_core.scenario import Scenario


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
    sim_flags: int = SIM_OK


def _rows(prefix: str) -> list[int]:
    return [v_index(f"{prefix}{axle}") for axle in AXLES]


class Simulator:
    """Scenario + train model + integrator + sensor models; deterministic for a given seed."""

    def __init__(self, scenario: Scenario, params: LocoParameters | None = None):
        self.scenario = scenario
        self.params = params if params is not None else scenario.parameters()
        self.model = TrainModel(self.params)
        self.integrator = ExponentialIntegrator(self.model, scenario.dt / scenario.substeps)
        self.rng = np.random.default_rng(scenario.seed)
        self.period = 0
        initial = self.model.initial_state(scenario.initial_velocity_mps, self.environment())
        self._evaluation = self.integrator.evaluate(initial, self.environment())
        self.last_command = np.zeros(4)
        self.fallback = False
        self._radar_every = max(1, int(round(scenario.pcc_rate_hz / scenario.radar_rate_hz)))
        self._radar = (float("nan"), 0)
        self._wheel_left = _rows("theta_L")
        self._wheel_right = _rows("theta_R")
        self._motor = _rows("theta_M")
        self._wheelset = _rows("x_W")
        self._body_velocity = v_index("x_V")
        # The IMU is aligned at installation to read zero at rest on level track: it reports
        # beta + (theta_V - level_body_pitch). With Table B.5's soft primary springs the body
        # sits 7 mrad nose-up at rest (the rear bogie carries more), which an unaligned IMU
        # would add to every rail-angle estimate.
        level = self.model.initial_state(0.0, Environment(rail_angle=0.0, level=self.environment().level))
        self.level_body_pitch = float(level[q_index("theta_V")])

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
        return Environment(rail_angle=self.scenario.rail_angle_rad, level=self.scenario.level_at(self.time_s))

    def notch(self) -> int:
        return self.scenario.notch_at(self.time_s)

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
        end = self.integrator.advance(self.state, command, env, self.scenario.substeps, self._evaluation)
        self.period += 1
        if self.environment() != env:   # adhesion level changes at this period boundary
            end = self.integrator.evaluate(end.x, self.environment())
        self._evaluation = end

    @property
    def state(self) -> np.ndarray:
        """The 65-state vector at t_k (see loco_sim.model)."""
        return self._evaluation.x

    # ---------------------------------------------------------------- sampling
    def _acceleration(self) -> float:
        return float(self._evaluation.derivative[self._body_velocity])

    def measure(self) -> Measurements:
        """The PCC sample at t_k: encoders, applied torques, radar, accelerometer, IMU (4.19), with noise."""
        x, noise, rng = self.state, self.scenario.noise, self.rng
        if self.period % self._radar_every == 0:
            self._radar = (float(x[v_index("x_V")] + noise.radar_speed_mps * rng.standard_normal()), self.stamp_ns)
        rail = self.scenario.rail_angle_rad
        return Measurements(
            stamp_ns=self.stamp_ns,
            motor_velocity=x[self._motor] + noise.motor_velocity_radps * rng.standard_normal(4),
            motor_torque=x[TORQUE] + noise.motor_torque_Nm * rng.standard_normal(4),
            radar_speed=self._radar[0],
            radar_stamp_ns=self._radar[1],
            acceleration=self._acceleration() + noise.acceleration_mps2 * rng.standard_normal(),
            pitch=rail + float(x[q_index("theta_V")]) - self.level_body_pitch + noise.pitch_rad * rng.standard_normal(),
            pitch_rate=float(x[v_index("theta_V")]) + noise.pitch_rate_radps * rng.standard_normal(),
        )

    def truth(self) -> SimTruth:
        """Ground truth at t_k (no noise)."""
        x, model, env = self.state, self.model, self.environment()
        observed, forces = self._evaluation.observed, self._evaluation.forces
        adhesion = forces[0:8:2] + forces[1:8:2]
        normal = model.normal_forces(x, env.rail_angle)
        r = self.params.geometry.r
        wheelset_velocity = x[self._wheelset]
        surface = r * x[self._wheel_left]
        slip_velocity = surface - wheelset_velocity
        return SimTruth(
            stamp_ns=self.stamp_ns,
            position=float(x[q_index("x_V")]),
            velocity=float(x[v_index("x_V")]),
            acceleration=self._acceleration(),
            rail_angle=env.rail_angle,
            body_pitch=float(x[q_index("theta_V")]),
            coupler_force=float(observed[22]),                       # (3.32)
            wagon_velocity=float(x[V_WAG]),
            adhesion_force=adhesion,
            normal_force=normal,
            adhesion_coefficient=adhesion / np.maximum(normal, 1.0),
            slip_ratio=slip_ratio(slip_velocity, wheelset_velocity),
            slip_velocity=slip_velocity,
            wheel_surface_velocity=surface,
            wheel_left_velocity=x[self._wheel_left].copy(),
            wheel_right_velocity=x[self._wheel_right].copy(),
            motor_velocity=x[self._motor].copy(),
            motor_torque=x[TORQUE].copy(),
            torque_command=self.last_command.copy(),
            adhesion_level=LEVEL_CODES[env.level],
            sim_flags=SIM_FALLBACK_TORQUE if self.fallback else SIM_OK,
        )
