"""The offline run: simulator, estimator(s) and controller in one process, one call each per PCC period.

This is the reference the node graph must reproduce in lock-step, on the same port and loop
as the sim node (loco_sim.port.SimPort, loco_pcc.PccLoop in lock-step): period k samples the
sensors at t_k, the estimator turns them into an estimate, the controller into a torque
command, the PCC supervisor (loco_sim.pcc) decides what to apply, and the simulator holds
that over [t_k, t_k+1). The estimator and controller see only `Measurements`, exactly what
the nodes receive over topics. A sensor fault (loco_sim.faults) acts on the samples as the
sim node's does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence, TypeVar

from loco_core import messages as m
from loco_core.params import LocoParameters
from loco_core.realtime import collector_paused
from loco_core.scenario import Scenario
from loco_core.signals import Estimate, Measurements, TorqueCommand
from loco_estimator.factory import build_estimators
from loco_pcc.loop import PccLoop
from loco_sim.faults import SensorFault
from loco_sim.pcc import PccConfig, PccSupervisor
from loco_sim.port import SimPlant, SimPort, SimSample
from loco_sim.simulator import SimTruth
from loco_slip_control.controller import build_controller


@dataclass
class Recording:
    """Everything one run produced, period by period, in memory (the default sink of OfflineLoop.run).

    Fine for the short runs of a sweep or a study; it grows with every period (objects per
    period), so `loco offline` streams to the bag instead (loco_offline.bag_sink.BagSink).
    """

    scenario: Scenario
    params: LocoParameters
    measurements: list[Measurements] = field(default_factory=list)
    truths: list[SimTruth] = field(default_factory=list)
    estimates: dict[str, list[Estimate]] = field(default_factory=dict)
    commands: list[TorqueCommand] = field(default_factory=list)
    notches: list[tuple[int, int]] = field(default_factory=list)
    pcc: dict[str, Any] = field(default_factory=dict)
    """The PCC supervisor's summary (misses, invalid commands, fallback periods)."""

    # the sink protocol (OfflineLoop.run)
    def on_start(self, scenario: Scenario, params: LocoParameters, estimator_names: Sequence[str]) -> None:
        self.estimates = {name: [] for name in estimator_names}
        self._estimate_lists = list(self.estimates.values())

    def on_notch(self, stamp_ns: int, notch: int) -> None:
        self.notches.append((stamp_ns, notch))

    def on_period(
        self, measurement: Measurements, truth: SimTruth, estimates: Sequence[Estimate], command: TorqueCommand
    ) -> None:
        self.measurements.append(measurement)
        self.truths.append(truth)
        for values, estimate in zip(self._estimate_lists, estimates):
            values.append(estimate)
        self.commands.append(command)

    def on_finish(self, pcc: dict[str, Any]) -> None:
        self.pcc = pcc


class Sink(Protocol):
    """Where OfflineLoop.run puts each period: a Recording, or a stream (loco_offline.bag_sink.BagSink)."""

    def on_start(self, scenario: Scenario, params: LocoParameters, estimator_names: Sequence[str]) -> None: ...
    def on_notch(self, stamp_ns: int, notch: int) -> None: ...
    def on_period(
        self, measurement: Measurements, truth: SimTruth, estimates: Sequence[Estimate], command: TorqueCommand
    ) -> None: ...
    def on_finish(self, pcc: dict[str, Any]) -> None: ...


S = TypeVar("S", bound=Sink)


class OfflineLoop:
    """Runs a scenario to its end in-process; `run()` returns the Recording (or the sink it was given)."""

    def __init__(self, scenario: Scenario, *, fault: SensorFault = SensorFault(), **pcc_policy: Any):
        self.scenario = scenario
        plant = SimPlant(scenario, fault)
        self.sim = plant.sim
        self.params = self.sim.params
        self.estimators = build_estimators(scenario, self.params)
        self.controller = build_controller(scenario, self.params)
        self.pcc = PccSupervisor(PccConfig.for_train(self.params, scenario.pcc_rate_hz, **pcc_policy))
        self.port = SimPort(plant, self.pcc)

    def run(self, progress: Callable[[int, int], None] | None = None, *, sink: S | None = None) -> Recording | S:
        """Run to the end; each period goes to `sink` (default: a new in-memory Recording), which is returned.

        The sink sees each period's measurement as sampled (faults applied, before the IMU's
        message encoding), the truth, the estimates (in estimator order) and the command.
        """
        with collector_paused():  # the loop makes no reference cycles (test_closed_loop)
            return self._run(progress, sink if sink is not None else Recording(self.scenario, self.params))

    def _run(self, progress: Callable[[int, int], None] | None, sink: S) -> S:
        estimators = list(self.estimators.values())
        controller_step = self.controller.step
        sink.on_start(self.scenario, self.params, list(self.estimators))
        total = self.scenario.periods
        g = self.params.environment.g
        last_notch = None

        def answer(sample: SimSample) -> TorqueCommand:
            nonlocal last_notch
            notch = sample.notch
            if notch != last_notch:
                sink.on_notch(sample.stamp_ns, notch)
                last_notch = notch
            sampled = sample.measurements
            measurement = m.as_received(sampled, g)
            estimates = [estimator.step(measurement) for estimator in estimators]
            # the first estimator feeds the controller
            estimate = estimates[0] if estimates else Estimate(stamp_ns=measurement.stamp_ns)
            command = controller_step(estimate, measurement.motor_velocity, measurement.motor_torque, notch)
            sink.on_period(sampled, sample.truth, estimates, command)
            if progress is not None:
                progress(self.sim.period + 1, total)  # the period is done once its command is in
            return command

        PccLoop(self.port).run(answer)
        sink.on_finish(self.pcc.summary())
        return sink
