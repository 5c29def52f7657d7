"""The offline run: simulator, estimator(s) and controller in one process, one call each per PCC period.

This is the reference the node graph must reproduce in lock-step: period k
samples the sensors at t_k, the estimator turns them into an estimate, the
controller into a torque command, the PCC supervisor (loco_sim.pcc) decides what
to apply, and the simulator holds that over [t_k, t_k+1). The estimator and
controller see only `Measurements`, exactly what the nodes receive over topics.
A sensor fault (loco_sim.faults) acts on the samples as the sim node's does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from loco_core import messages as m
from loco_core.params import LocoParameters
from loco_core.realtime import collector_paused
from loco_core.scenario import Scenario
from loco_core.signals import Estimate, Measurements, TorqueCommand
from loco_estimator.factory import build_estimators
from loco_sim.faults import FaultInjector, SensorFault
from loco_sim.pcc import PccConfig, PccSupervisor
from loco_sim.simulator import SimTruth, Simulator
from loco_slip_control.controller import build_controller


@dataclass
class Recording:
    """Everything one run produced, period by period."""

    scenario: Scenario
    params: LocoParameters
    measurements: list[Measurements] = field(default_factory=list)
    truths: list[SimTruth] = field(default_factory=list)
    estimates: dict[str, list[Estimate]] = field(default_factory=dict)
    commands: list[TorqueCommand] = field(default_factory=list)
    notches: list[tuple[int, int]] = field(default_factory=list)
    pcc: dict[str, Any] = field(default_factory=dict)
    """The PCC supervisor's summary (misses, invalid commands, fallback periods)."""


class OfflineLoop:
    """Runs a scenario to its end in-process; `run()` returns the Recording."""

    def __init__(self, scenario: Scenario, *, fault: SensorFault = SensorFault(), **pcc_policy: Any):
        self.scenario = scenario
        self.sim = Simulator(scenario)
        self.params = self.sim.params
        self.estimators = build_estimators(scenario, self.params)
        self.controller = build_controller(scenario, self.params)
        self.pcc = PccSupervisor(PccConfig.for_train(self.params, scenario.pcc_rate_hz, **pcc_policy))
        self.faults = FaultInjector(fault) if fault.kind != "none" else None

    def run(self, progress: Callable[[int, int], None] | None = None) -> Recording:
        with collector_paused():           # the loop makes no reference cycles (test_closed_loop)
            return self._run(progress)

    def _run(self, progress: Callable[[int, int], None] | None) -> Recording:
        sim, recording = self.sim, Recording(self.scenario, self.params)
        recording.estimates = {name: [] for name in self.estimators}
        total = self.scenario.periods
        g = self.params.environment.g
        last_notch = None
        while not sim.finished:
            notch = sim.notch()
            if notch != last_notch:
                recording.notches.append((sim.stamp_ns, notch))
                last_notch = notch
            measurement = sim.measure()
            if self.faults is not None:
                measurement = self.faults.apply(measurement, sim.time_s)
            recording.measurements.append(measurement)
            measurement = m.as_received(measurement, g)
            recording.truths.append(sim.truth())
            estimate = None
            for name, estimator in self.estimators.items():
                e = estimator.step(measurement)
                recording.estimates[name].append(e)
                estimate = estimate or e                        # the first estimator feeds the controller
            if estimate is None:
                estimate = Estimate(stamp_ns=measurement.stamp_ns)
            command = self.controller.step(estimate, measurement.motor_velocity, measurement.motor_torque, notch)
            recording.commands.append(command)
            self.pcc.receive(command.stamp_ns, command.torque_setpoint, measurement.stamp_ns)
            applied = self.pcc.close_period(measurement.stamp_ns)
            sim.step(applied.torque, fallback=applied.fallback)
            if progress is not None:
                progress(sim.period, total)
        recording.pcc = self.pcc.summary()
        return recording
