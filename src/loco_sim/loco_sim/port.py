"""The simulated PCC as a port (loco_pcc.PccPort): a plant behind the PCC supervisor, ROS-free.

`SimPort` is what the offline loop, the sim node and the PCC emulator drive (loco_pcc.PccLoop):
`read_sample(deadline)` closes the open period with the supervisor (loco_sim.pcc), holds its
torque on the plant over the period and samples the next one; `write_command` hands a command
to the supervisor. The plant is the simulator (`SimPlant`, with the sensor fault switch) or,
for a replay, a recorded run (loco_sim.sources.ReplaySource): anything with `finished`,
`sample()` (something with a `stamp_ns`) and `advance(torque, fallback)`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import numpy as np

from loco_core.scenario import Scenario
from loco_core.signals import Measurements
from loco_sim.faults import FaultInjector, SensorFault
from loco_sim.pcc import PccSupervisor, PeriodOutcome
from loco_sim.simulator import SimTruth, Simulator


@dataclass(slots=True)
class SimSample:
    """One period's sample from the simulator."""

    stamp_ns: int
    measurements: Measurements  # as sampled: faults applied, before any message encoding
    truth: SimTruth
    notch: int


class SimPlant:
    """The simulator with the sensor fault switch (loco_sim.faults)."""

    def __init__(self, scenario: Scenario, fault: SensorFault | None = None):
        self.sim = Simulator(scenario)
        self.faults = FaultInjector(fault) if fault is not None and fault.kind != "none" else None

    @property
    def finished(self) -> bool:
        return self.sim.finished

    def sample(self) -> SimSample:
        sim = self.sim
        meas = sim.measure()
        if self.faults is not None:
            meas = self.faults.apply(meas, sim.time_s)
        return SimSample(meas.stamp_ns, meas, sim.truth(), sim.notch())

    def advance(self, torque: np.ndarray, fallback: bool) -> None:
        self.sim.step(torque, fallback=fallback)


class Plant(Protocol):
    @property
    def finished(self) -> bool: ...
    def sample(self) -> Any: ...
    def advance(self, torque: np.ndarray, fallback: bool) -> None: ...


class SimPort:
    paced = False

    def __init__(self, plant: Plant, supervisor: PccSupervisor):
        self.plant, self.supervisor = plant, supervisor
        self.open_stamp: int | None = None  # the sample out, whose period is open
        self.outcome: PeriodOutcome | None = None  # what the last closed period applied

    def read_sample(self, deadline_ns: int | None) -> Any:
        if self.open_stamp is not None:
            outcome = self.outcome = self.supervisor.close_period(self.open_stamp, deadline_ns)
            self.plant.advance(outcome.torque, outcome.fallback)
            self.open_stamp = None
        if self.plant.finished:
            return None
        sample = self.plant.sample()
        self.open_stamp = sample.stamp_ns
        return sample

    def write_command(self, stamp_ns: int, torque: Sequence[float], mode: int, fault_flags: int, now_ns: int) -> bool:
        self.supervisor.receive(stamp_ns, torque, now_ns)
        return stamp_ns == self.open_stamp
