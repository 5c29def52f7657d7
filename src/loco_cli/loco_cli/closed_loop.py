"""The offline run: simulator, estimator(s) and controller in one process, one call each per PCC period.

This is the reference the node graph must reproduce in lock-step: period k
samples the sensors at t_k, the estimator turns them into an estimate, the
controller into a torque command, and the simulator holds that command over
[t_k, t_k+1). The estimator and controller see only `Measurements`, exactly
what the nodes receive over topics.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from loco_core.errors import ConfigError
from loco_core.params import LocoParameters
from loco_core.signals import Estimate, Measurements, TorqueCommand
from loco_core.scenario import Scenario
from loco_sim.simulator import SimTruth, Simulator

MODEL_ERROR_SEED_OFFSET = 1_000_003
"""The model-error draw uses seed + this, so it is independent of the sensor-noise stream."""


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


def estimator_parameters(scenario: Scenario, params: LocoParameters) -> LocoParameters:
    """The estimator's own (perturbed) copy of the parameters, Section 4.8.1."""
    from loco_estimator.perturb import perturb_parameters

    fraction = scenario.estimator.get("model_error", 0.0)
    if not isinstance(fraction, (int, float)) or not 0.0 <= fraction < 1.0:
        raise ConfigError(f"{scenario.source}: estimator.model_error: must be in [0, 1), got {fraction!r}")
    if fraction == 0.0:
        return params
    return perturb_parameters(params, np.random.default_rng(scenario.seed + MODEL_ERROR_SEED_OFFSET), fraction)


def build_estimators(scenario: Scenario, params: LocoParameters, *, kind: str | None = None,
                     radar_timeout_s: float | None = None) -> dict[str, Any]:
    """{'simplified': ..., 'full': ...} as `kind` (default: the scenario's estimator.kind) asks.

    The first one feeds the controller. The offline loop and the estimator node both build
    their cores here, so they get the same perturbed parameters from the same scenario.
    """
    kind = scenario.estimator["kind"] if kind is None else kind
    unknown = set(scenario.estimator) - {"kind", "model_error"}
    if unknown:
        raise ConfigError(f"{scenario.source}: estimator.{sorted(unknown)[0]}: unknown key (expected kind, model_error)")
    if kind == "none":
        return {}
    from loco_estimator.core import EstimatorConfig
    from loco_estimator.full import FullEstimator
    from loco_estimator.simplified import SimplifiedEstimator

    config = EstimatorConfig(dt=scenario.dt)
    if radar_timeout_s is not None:
        config = dataclasses.replace(config, radar_timeout_s=radar_timeout_s)
    est_params = estimator_parameters(scenario, params)
    estimators: dict[str, Any] = {}
    if kind in ("simplified", "both"):
        estimators["simplified"] = SimplifiedEstimator(est_params, scenario.dt, config=config)
    if kind in ("full", "both"):
        estimators["full"] = FullEstimator(est_params, scenario.dt, config=config)
    return estimators


def controller_config(section: Mapping[str, Any], source: str):
    """loco_slip_control.controller.ControllerConfig from a scenario's controller mapping."""
    from loco_slip_control.controller import ControllerConfig

    names = {f.name for f in dataclasses.fields(ControllerConfig)}
    for key in section:
        if key not in names:
            raise ConfigError(f"{source}: controller.{key}: unknown key (expected one of: {', '.join(sorted(names))})")
    values = dict(section)
    if "reference_scale" in values:
        scale = {"very_low": 1.0, "low": 1.0, "wet": 1.0, "dry": 1.0}
        scale.update(values["reference_scale"])
        values["reference_scale"] = scale
    try:
        return ControllerConfig(**values)
    except (ValueError, TypeError) as error:
        raise ConfigError(f"{source}: controller.{error}") from None


def build_controller(scenario: Scenario, params: LocoParameters):
    from loco_slip_control.controller import make_controller

    return make_controller(params, scenario.dt, controller_config(scenario.controller, scenario.source))


class OfflineLoop:
    """Runs a scenario to its end in-process; `run()` returns the Recording."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.sim = Simulator(scenario)
        self.params = self.sim.params
        self.estimators = build_estimators(scenario, self.params)
        self.controller = build_controller(scenario, self.params)

    def run(self, progress: Callable[[int, int], None] | None = None) -> Recording:
        sim, recording = self.sim, Recording(self.scenario, self.params)
        recording.estimates = {name: [] for name in self.estimators}
        total = self.scenario.periods
        last_notch = None
        while not sim.finished:
            notch = sim.notch()
            if notch != last_notch:
                recording.notches.append((sim.stamp_ns, notch))
                last_notch = notch
            measurement = sim.measure()
            recording.measurements.append(measurement)
            recording.truths.append(sim.truth())
            estimate = Estimate(stamp_ns=measurement.stamp_ns)
            for i, (name, estimator) in enumerate(self.estimators.items()):
                e = estimator.step(measurement)
                recording.estimates[name].append(e)
                if i == 0:
                    estimate = e
            command = self.controller.step(estimate, measurement.motor_velocity, measurement.motor_torque, notch)
            recording.commands.append(command)
            sim.step(command.torque_setpoint)
            if progress is not None:
                progress(sim.period, total)
        return recording
