"""What the sim node publishes each period: frames from the Simulator or from a recorded bag.

A frame is one period's outgoing messages as CDR bytes in publish order, plus the notch when
it changes. `advance(torque, fallback)` holds the PCC's applied torque over the period.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from loco_core import messages as m
from loco_core.scenario import Scenario, scenario_from_text
from loco_ros.bag import BagError, read_raw
from loco_ros.cdr import from_cdr, rclpy_types, to_cdr, wire_types
from loco_ros.node_helpers import NodeError
from loco_sim.faults import FaultInjector, SensorFault
from loco_sim.simulator import Simulator
from loco_sim.truth_log import TRUTH_BAG, TruthLog


@dataclass
class Frame:
    stamp_ns: int
    messages: list[tuple[str, bytes]]
    notch: Any = None          # the NotchCommand (rclpy message or CDR bytes) when the notch changes


class SimSource:
    """Frames from the Simulator, with the scenario's sensor noise variances and a fault switch.

    With a `truth_log` the ground truth goes there (loco_sim.truth_log) instead of into the frames.
    """

    def __init__(self, scenario: Scenario, text: str, fault: SensorFault, truth_log: TruthLog | None = None):
        self.scenario, self.text = scenario, text
        self.truth_log = truth_log
        self.sim = Simulator(scenario)
        self.params = self.sim.params
        self.g = self.params.environment.g
        self.faults = FaultInjector(fault) if fault.kind != "none" else None
        self._last_notch: int | None = None
        self._last_msgs: dict[str, Any] = {}

    @property
    def periods(self) -> int:
        return self.scenario.periods

    @property
    def finished(self) -> bool:
        return self.sim.finished

    def frame(self) -> Frame:
        sim, t, last = self.sim, wire_types, self._last_msgs
        meas, truth = sim.measure(), sim.truth()
        if self.faults is not None:
            meas = self.faults.apply(meas, sim.time_s)
        stamp = meas.stamp_ns
        out = m.sensor_msgs(t, meas, self.g, self.scenario.noise, meas.radar_stamp_ns == stamp, last)
        if self.truth_log is not None:
            self.truth_log.append(truth)
        else:
            out.append(("sim/ground_truth", m.ground_truth_msg(t, truth, reuse=last.get("sim/ground_truth"))))
            last["sim/ground_truth"] = out[-1][1]
        notch, change = sim.notch(), None
        if notch != self._last_notch:
            self._last_notch = notch
            change = m.notch_msg(rclpy_types, stamp, notch)
        return Frame(stamp, [(topic, to_cdr(msg)) for topic, msg in out], change)

    def advance(self, torque: np.ndarray, fallback: bool) -> None:
        self.sim.step(torque, fallback=fallback)


class ReplaySource:
    """Frames from a recorded bag (raw CDR), grouped by header stamp = log time (loco_ros.recorder).

    The ground truth comes from the bag or, when the run kept it apart (loco_sim.truth_log), from
    the truth bag beside it (DIR/truth next to DIR/bag), and is republished on sim/ground_truth.
    """

    TOPICS = ("radar/ground_speed", "imu", "motor_feedback", "sim/ground_truth")

    def __init__(self, bag_path: str):
        by_stamp: dict[int, dict[str, bytes]] = {}
        notches: list[tuple[int, bytes]] = []
        self.text = ""
        truth_bag = Path(bag_path).parent / TRUTH_BAG
        try:
            for topic, log_ns, raw in read_raw(bag_path, self.TOPICS + ("notch", "scenario")):
                if topic == "scenario":
                    self.text = self.text or from_cdr(raw, "std_msgs/msg/String").data
                elif topic == "notch":
                    notches.append((log_ns, raw))
                else:
                    by_stamp.setdefault(log_ns, {})[topic] = raw
            if truth_bag.is_dir() and not any("sim/ground_truth" in topics for topics in by_stamp.values()):
                for _, log_ns, raw in read_raw(truth_bag, ("sim/ground_truth",)):
                    if log_ns in by_stamp:
                        by_stamp[log_ns]["sim/ground_truth"] = raw
        except BagError as error:
            raise NodeError(f"parameter replay_bag: {error}") from None
        if not self.text:
            raise NodeError(f"parameter replay_bag: {bag_path}: no 'scenario' message")
        self.scenario = scenario_from_text(self.text, f"{bag_path} (scenario)")
        self._stamps = sorted(s for s, topics in by_stamp.items() if "motor_feedback" in topics)
        if not self._stamps:
            raise NodeError(f"parameter replay_bag: {bag_path}: no motor_feedback messages")
        self._by_stamp, self._notches = by_stamp, sorted(notches)
        self.k = 0

    @property
    def periods(self) -> int:
        return len(self._stamps)

    @property
    def finished(self) -> bool:
        return self.k >= len(self._stamps)

    def frame(self) -> Frame:
        stamp = self._stamps[self.k]
        topics = self._by_stamp[stamp]
        change = None
        while self._notches and self._notches[0][0] <= stamp:
            change = self._notches.pop(0)[1]
        return Frame(stamp, [(topic, topics[topic]) for topic in self.TOPICS if topic in topics], change)

    def advance(self, torque: np.ndarray, fallback: bool) -> None:
        self.k += 1                          # open loop: the recorded plant does not see the commands
