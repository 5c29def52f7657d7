"""One analysis path for every run: a bag (offline, graph or replay) -> arrays -> metrics.json and plots."""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from loco_ros.bag import BagContents, read_bag
from loco_core import AXLES
from loco_core import messages as m
from loco_core.params import LocoParameters
from loco_core.scenario import Scenario, scenario_from_text

COMMAND_FIELDS = ("torque_setpoint", "reaction_torque", "slip_ratio_reference", "detected_adhesion_level", "mode",
                  "fault_flags")


def per_axle(values) -> dict[str, Any]:
    return {axle: (None if v is None else float(v)) for axle, v in zip(AXLES, values)}


def _stack(msgs: list[Any], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {name: np.array([getattr(x, name) for x in msgs], dtype=float) for name in names}


def _times(msgs: list[Any]) -> np.ndarray:
    return np.array([m.stamp_of(x) for x in msgs], dtype=np.int64)


@dataclass
class RunData:
    """A run as arrays, aligned on the ground-truth samples (one per PCC period)."""

    scenario: Scenario
    params: LocoParameters
    stamps_ns: np.ndarray
    truth: dict[str, np.ndarray]
    estimates: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    command: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def time_s(self) -> np.ndarray:
        return (self.stamps_ns - self.stamps_ns[0]) * 1e-9


def _aligned(stamps: np.ndarray, msgs: list[Any], names: tuple[str, ...], where: str) -> dict[str, np.ndarray]:
    """Fields of `msgs` at `stamps` (matched by header stamp; NaN where a period has no message)."""
    own = _times(msgs)
    index = {int(s): i for i, s in enumerate(own)}
    rows = np.array([index.get(int(s), -1) for s in stamps])
    data = _stack(msgs, names)
    out = {}
    for name, values in data.items():
        shape = (len(stamps),) + values.shape[1:]
        aligned = np.full(shape, np.nan)
        aligned[rows >= 0] = values[rows[rows >= 0]]
        out[name] = aligned
    out["present"] = rows >= 0
    return out


def load_run(bag_path: Path | str) -> RunData:
    contents: BagContents = read_bag(bag_path)
    scenario = scenario_from_text(contents.scenario_text, f"{bag_path} (scenario)")
    params = scenario.parameters()
    truth_msgs = contents.topic("sim/ground_truth")
    stamps = _times(truth_msgs)
    truth = _stack(truth_msgs, m.TRUTH_SCALARS + m.TRUTH_AXLES + ("adhesion_level",))
    run = RunData(scenario=scenario, params=params, stamps_ns=stamps, truth=truth)
    for topic, name in (("estimate", None), ("estimate/full", "full")):
        msgs = contents.topic(topic, required=False)
        if msgs:
            kind = name or ("full" if msgs[0].estimator == m.ESTIMATOR_CODES["full"] else "simplified")
            run.estimates[kind] = _aligned(stamps, msgs, m.ESTIMATE_SCALARS + m.ESTIMATE_AXLES + ("status",), topic)
    commands = contents.topic("torque_command", required=False)
    if commands:
        run.command = _aligned(stamps, commands, COMMAND_FIELDS, "torque_command")
    return run


def sim_metrics(run: RunData) -> dict[str, Any]:
    t = run.truth
    return {
        "max_slip_velocity_mps": per_axle(np.max(t["slip_velocity"], axis=0)),
        "mean_normal_force_N": per_axle(np.mean(t["normal_force"], axis=0)),
        "final_velocity_mps": float(t["velocity"][-1]),
        "max_velocity_mps": float(np.max(t["velocity"])),
        "max_left_right_wheel_speed_difference_mps": per_axle(
            np.max(np.abs(t["wheel_left_velocity"] - t["wheel_right_velocity"]), axis=0) * run.params.geometry.r),
    }


def estimator_section(run: RunData) -> dict[str, Any]:
    from loco_estimator.metrics import estimator_metrics

    steps = input_steps(run.scenario)
    return {name: estimator_metrics(run.time_s, run.truth, est, input_steps_s=steps)
            for name, est in run.estimates.items()}


def input_steps(scenario: Scenario) -> tuple[float, ...]:
    """Times (s) at which the notch or the adhesion level changes (after t = 0)."""
    times = {t for t, _ in scenario.notch_schedule[1:]} | {t for t, _ in scenario.adhesion_schedule[1:]}
    return tuple(sorted(times))


@functools.lru_cache(maxsize=4)
def reference_tables(params: LocoParameters):
    """The pseudo-static peak tables (Fig 5.4) of a parameter set, built once per process (~1 s)."""
    from loco_slip_control.reference import build_reference_tables

    return build_reference_tables(params)


def control_section(run: RunData) -> dict[str, Any]:
    from loco_slip_control.metrics import control_metrics

    command = dict(run.command, detected_level=run.command["detected_adhesion_level"])
    tables = reference_tables(run.params)
    return control_metrics(run.time_s, run.truth, command, adhesion_drops(run.scenario), tables,
                           wheel_radius=run.params.geometry.r)


def adhesion_drops(scenario: Scenario) -> list[float]:
    """Times (s) at which the adhesion level falls to a lower level (Algorithm 1 order)."""
    order = {name: i for i, name in enumerate(("very_low", "low", "wet", "dry"))}
    drops = []
    for (t0, a), (t1, b) in zip(scenario.adhesion_schedule, scenario.adhesion_schedule[1:]):
        if order[b] < order[a]:
            drops.append(t1)
    return drops


def compute_metrics(run: RunData) -> dict[str, Any]:
    scenario = run.scenario
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "duration_s": float(run.time_s[-1] + scenario.dt),
        "pcc_rate_hz": scenario.pcc_rate_hz,
        "periods": int(run.stamps_ns.size),
        "controller": scenario.controller["kind"],
        "sim": sim_metrics(run),
    }
    if run.estimates:
        metrics["estimator"] = estimator_section(run)
    if scenario.controller["kind"] != "none" and run.command:
        metrics["control"] = control_section(run)
    return metrics


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_metrics(metrics: dict[str, Any], path: Path | str) -> None:
    Path(path).write_text(json.dumps(_json_safe(metrics), indent=2) + "\n")
