"""One analysis path for every run: a bag (offline, graph, replay or HIL) -> arrays -> metrics.json and plots.

Runs are aligned on the ground-truth samples, one per PCC period. The truth is in the bag
(offline, sim node) or, for a run through the PCC emulator, in the emulator's own bag
beside it (DIR/truth next to DIR/bag), merged by sample stamp: a period whose sensor frame
the graph never saw has no estimate or command there (NaN, not scored). Against a real PCC
there is no truth: the samples are aligned on `motor_feedback`, the metrics that need the
truth are skipped and listed under "skipped", and "measured" (what needs no truth) remains.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from loco_ros.bag import BagError, TopicColumns, read_columns
from loco_core import AXLES
from loco_core import messages as m
from loco_core.params import LocoParameters
from loco_core.scenario import Scenario, scenario_from_text
from loco_core.signals import MODE_FALLBACK, MODE_SLIP_CONTROL, MODE_TRACTIVE_EFFORT
from loco_cli.jsonsafe import json_safe
from loco_sim.truth_log import TRUTH_BAG

COMMAND_FIELDS = ("torque_setpoint", "reaction_torque", "slip_ratio_reference", "detected_adhesion_level", "mode",
                  "fault_flags")
EMULATOR_SUMMARY = "pcc_emulator.json"
NEEDS_TRUTH = {"sim": "the simulated train's state", "estimator": "estimates scored against the truth",
               "control": "slip and adhesion scored against the truth"}
"""Metric sections that need the ground truth: skipped (and listed) without it."""


def per_axle(values) -> dict[str, Any]:
    return {axle: (None if v is None else float(v)) for axle, v in zip(AXLES, values)}


TRUTH_FIELDS = m.TRUTH_SCALARS + m.TRUTH_AXLES + ("adhesion_level",)
ESTIMATE_FIELDS = m.ESTIMATE_SCALARS + m.ESTIMATE_AXLES + ("status",)
FEEDBACK_FIELDS = ("velocity", "effort")
WANTED = {"scenario": None, "/diagnostics": None, "motor_feedback": FEEDBACK_FIELDS,
          "sim/ground_truth": TRUTH_FIELDS, "estimate": ESTIMATE_FIELDS + ("estimator",),
          "estimate/full": ESTIMATE_FIELDS + ("estimator",), "torque_command": COMMAND_FIELDS}
"""What the analysis reads of a bag: per topic, the fields (loco_ros.bag.read_columns), or None for whole messages."""


@dataclass
class RunData:
    """A run as arrays, aligned on the ground-truth samples (one per PCC period)."""

    scenario: Scenario
    params: LocoParameters
    stamps_ns: np.ndarray
    truth: dict[str, np.ndarray]
    estimates: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    command: dict[str, np.ndarray] = field(default_factory=dict)
    truth_source: str | None = None
    """Where the truth came from: "bag", the emulator's truth bag, or None (a real PCC: stamps of motor_feedback)."""
    feedback: dict[str, np.ndarray] = field(default_factory=dict)
    diagnostics: list[Any] = field(default_factory=list)
    pcc: dict[str, Any] | None = None
    """The PCC emulator's summary (deadline misses, fallback, latency) when it ran."""

    @property
    def time_s(self) -> np.ndarray:
        return (self.stamps_ns - self.stamps_ns[0]) * 1e-9


def _floats(topic: TopicColumns, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {name: topic.columns[name].astype(float, copy=False) for name in names}


def _aligned(stamps: np.ndarray, topic: TopicColumns, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Fields of a topic at `stamps` (matched by header stamp; NaN where a period has no message).

    Of several messages with one stamp, the last in log order counts."""
    own = topic.stamp_ns
    order = np.argsort(own, kind="stable")
    ordered = own[order]
    last = np.searchsorted(ordered, stamps, side="right") - 1
    found = last >= 0
    found[found] = ordered[last[found]] == stamps[found]
    rows = order[last[found]]
    out = {}
    for name, values in _floats(topic, names).items():
        aligned = np.full((len(stamps),) + values.shape[1:], np.nan)
        aligned[found] = values[rows]
        out[name] = aligned
    out["present"] = found
    return out


def load_run(bag_path: Path | str, truth_path: Path | str | None = None) -> RunData:
    """The run of a bag; the ground truth from the bag, else from `truth_path` (default: DIR/truth beside it,
    which the sim node with `truth_bag` and the PCC emulator write, loco_sim.truth_log).

    The bag is read column-wise (loco_ros.bag.read_columns): only the fields below, as arrays."""
    bag_path = Path(bag_path)
    topics = read_columns(bag_path, WANTED)
    if "scenario" not in topics or not topics["scenario"].messages:
        raise BagError(f"{bag_path}: no messages on topic 'scenario'")
    scenario = scenario_from_text(topics["scenario"].messages[0].data, f"{bag_path} (scenario)")
    params = scenario.parameters()
    truth_topic = topics.get("sim/ground_truth")
    source: str | None = "bag"
    if truth_topic is None or not len(truth_topic):
        truth_path = Path(truth_path) if truth_path is not None else bag_path.parent / TRUTH_BAG
        truth_topic, source = None, None
        if truth_path.is_dir():
            truth_topic = read_columns(truth_path, {"sim/ground_truth": TRUTH_FIELDS}).get("sim/ground_truth")
            if truth_topic is None or not len(truth_topic):
                raise BagError(f"{truth_path}: no messages on topic 'sim/ground_truth'")
            source = str(truth_path)
    feedback = topics.pop("motor_feedback", None)         # each topic's columns go once aligned: one copy at a time
    if feedback is not None and not len(feedback):
        feedback = None
    if truth_topic is None and feedback is None:
        raise BagError(f"{bag_path}: no messages on topic 'motor_feedback'")
    if truth_topic is not None:
        stamps, truth = truth_topic.stamp_ns, _floats(truth_topic, TRUTH_FIELDS)
    else:
        stamps, truth = feedback.stamp_ns, {}
    diagnostics = topics["/diagnostics"].messages if "/diagnostics" in topics else []
    run = RunData(scenario=scenario, params=params, stamps_ns=stamps, truth=truth, truth_source=source,
                  diagnostics=diagnostics or diagnostics_messages(bag_path))
    if feedback is not None:
        run.feedback = _aligned(stamps, feedback, FEEDBACK_FIELDS)
        del feedback
    summary = bag_path.parent / EMULATOR_SUMMARY
    if source not in (None, "bag") and summary.is_file():
        run.pcc = json.loads(summary.read_text())
    for topic, name in (("estimate", None), ("estimate/full", "full")):
        estimates = topics.pop(topic, None)
        if estimates is not None and len(estimates):
            kind = name or ("full" if estimates.columns["estimator"][0] == m.ESTIMATOR_CODES["full"] else "simplified")
            run.estimates[kind] = _aligned(stamps, estimates, ESTIMATE_FIELDS)
    commands = topics.pop("torque_command", None)
    if commands is not None and len(commands):
        run.command = _aligned(stamps, commands, COMMAND_FIELDS)
    del commands
    return run


def diagnostics_messages(bag_path: Path) -> list[Any]:
    """The bag's `/diagnostics` (the bridge's link health), read by their absolute name.

    loco_core.topics.relative_name maps a bag's `/diagnostics` to `diagnostics`, which is not a
    table name, so read_bag leaves them out; until it keeps absolute table names as they are,
    they are read here.
    """
    from rosbags.rosbag2 import Reader

    from loco_ros.typestore import shared_typestore

    store = shared_typestore()
    with Reader(bag_path) as reader:
        connections = [c for c in reader.connections if c.topic.endswith("/diagnostics")]
        return [store.deserialize_cdr(raw, "diagnostic_msgs/msg/DiagnosticArray")
                for _, _, raw in reader.messages(connections=connections)] if connections else []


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
    """Per estimator, scored on the periods that have an estimate (a period without one is a timing
    matter, counted in estimate_coverage, not an estimation error)."""
    from loco_estimator.metrics import estimator_metrics

    steps = input_steps(run.scenario)
    section = {}
    for name, est in run.estimates.items():
        rows = est["present"]
        every = bool(rows.all())                  # (offline, lock-step): the arrays as they are, not a copy of each

        def scored(values: np.ndarray) -> np.ndarray:
            return values if every else values[rows]

        section[name] = {**estimator_metrics(scored(run.time_s), {k: scored(v) for k, v in run.truth.items()},
                                             {k: scored(v) for k, v in est.items() if k != "present"},
                                             input_steps_s=steps),
                         "estimate_coverage": float(np.mean(rows))}
    return section


def input_steps(scenario: Scenario) -> tuple[float, ...]:
    """Times (s) at which the notch or the adhesion level changes (after t = 0)."""
    times = {t for t, _ in scenario.notch_schedule[1:]} | {t for t, _ in scenario.adhesion_schedule[1:]}
    return tuple(sorted(times))


@functools.lru_cache(maxsize=4)
def reference_tables(params: LocoParameters):
    """The pseudo-static peak tables (Fig 5.4) of a parameter set: built once, then read from the controller's
    disk cache (loco_slip_control.reference.cached_reference_tables, the same arrays)."""
    from loco_slip_control.reference import cached_reference_tables

    return cached_reference_tables(params)


def control_section(run: RunData) -> dict[str, Any]:
    from loco_slip_control.metrics import control_metrics

    command = dict(run.command, detected_level=run.command["detected_adhesion_level"])
    tables = reference_tables(run.params)
    drops = list(run.scenario.adhesion_drops(run.params.adhesion_levels))
    return control_metrics(run.time_s, run.truth, command, drops, tables, wheel_radius=run.params.geometry.r)


def measured_section(run: RunData) -> dict[str, Any]:
    """What a run shows without the truth: how many periods had a sample, an estimate, a command."""
    def coverage(data: dict[str, np.ndarray]) -> float | None:
        return float(np.mean(data["present"])) if data else None

    out: dict[str, Any] = {"sample_coverage": coverage(run.feedback),
                           "estimate_coverage": {name: coverage(e) for name, e in run.estimates.items()},
                           "command_coverage": coverage(run.command)}
    if run.command:
        present = run.command["present"]
        modes = run.command["mode"][present].astype(int)
        out["command_modes"] = {name: int(np.sum(modes == code)) for name, code in
                                (("tractive_effort", MODE_TRACTIVE_EFFORT), ("slip_control", MODE_SLIP_CONTROL),
                                 ("fallback", MODE_FALLBACK))}
        out["commands_with_fault_flags"] = int(np.sum(run.command["fault_flags"][present] != 0))
        out["max_torque_setpoint_Nm"] = per_axle(np.nanmax(run.command["torque_setpoint"], axis=0)) \
            if present.any() else None
    if run.estimates:
        first = next(iter(run.estimates.values()))
        rows = first["present"]
        out["estimate_flagged_share"] = float(np.mean(first["status"][rows] != 0)) if rows.any() else None
        out["final_estimated_velocity_mps"] = float(first["velocity"][rows][-1]) if rows.any() else None
    if run.diagnostics:
        from loco_pcc_bridge.link import LINK_STATES
        from loco_ros.cdr import wire_types

        status_type = wire_types("diagnostic_msgs/msg/DiagnosticStatus")
        names = {getattr(status_type, name): name for name in LINK_STATES}
        levels = [int(d.status[0].level) for d in run.diagnostics if d.status]
        out["link"] = {"diagnostics": len(run.diagnostics),
                       "states": {names.get(lv, str(lv)): levels.count(lv) for lv in sorted(set(levels))},
                       "last": {kv.key: kv.value for kv in run.diagnostics[-1].status[0].values}
                       if run.diagnostics[-1].status else {}}
    return out


def compute_metrics(run: RunData) -> dict[str, Any]:
    scenario = run.scenario
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "duration_s": float(run.time_s[-1] + scenario.dt),
        "pcc_rate_hz": scenario.pcc_rate_hz,
        "periods": int(run.stamps_ns.size),
        "controller": scenario.controller["kind"],
        "truth": run.truth_source,
    }
    if run.truth:
        metrics["sim"] = sim_metrics(run)
        if run.estimates:
            metrics["estimator"] = estimator_section(run)
        if scenario.controller["kind"] != "none" and run.command:
            metrics["control"] = control_section(run)
    else:
        metrics["skipped"] = {name: f"no ground truth ({what})" for name, what in NEEDS_TRUTH.items()}
    metrics["measured"] = measured_section(run)
    if run.pcc is not None:
        metrics["pcc"] = {key: run.pcc.get(key) for key in (
            "periods", "deadline_misses", "invalid_commands", "stale_commands", "fallback_periods",
            "fallback_entries", "latency_s", "tick_overruns", "skipped_ticks", "mismatched_commands")}
    return metrics


def write_metrics(metrics: dict[str, Any], path: Path | str) -> None:
    Path(path).write_text(json.dumps(json_safe(metrics), indent=2) + "\n")
