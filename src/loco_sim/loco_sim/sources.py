"""What the sim node publishes each period: frames of the simulator's samples, or of a recorded bag.

A frame is one period's outgoing messages as CDR bytes in publish order, plus the notch when
it changes. `ReplaySource` is a plant of loco_sim.port.SimPort: its samples are frames already.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from loco_core import messages as m
from loco_core.errors import LocoError
from loco_core.scenario import Scenario, load_scenario, scenario_from_text
from loco_bag.bag import BagError, read_raw
from loco_bag.cdr import from_cdr, to_cdr, wire_types
from loco_sim.faults import SensorFault
from loco_sim.pcc import PccConfig, PccSupervisor
from loco_sim.port import SimPlant, SimPort, SimSample
from loco_sim.truth_log import TRUTH_BAG, TruthLog


@dataclass
class Frame:
    stamp_ns: int
    messages: list[tuple[str, bytes]]
    notch: bytes | None = None  # the NotchCommand's CDR bytes when the notch changes


class StandIn:
    """The sim node's PCC: the simulator (or a recorded run, `replay_bag`) behind the PCC supervisor as a
    port (loco_sim.port.SimPort), what turns its samples into frames, and the truth log when the truth is
    kept off the graph (`truth_bag`)."""

    def __init__(self, scenario_path: Path | None, replay_bag: str, fault: SensorFault, truth_bag: str, **policy: Any):
        self.truth_bag: Path | None = None
        self.truth_log: TruthLog | None = None
        self.frames = None  # a replay's samples are frames already
        plant: Any
        if replay_bag:
            if truth_bag:
                raise LocoError("parameter truth_bag: a replay republishes the recorded truth; leave it empty")
            plant = ReplaySource(replay_bag)
            self.scenario, self.text, self.periods = plant.scenario, plant.text, plant.periods
        else:
            assert scenario_path is not None
            self.scenario, self.text = load_scenario(scenario_path), scenario_path.read_text()
            self.periods = self.scenario.periods
            if truth_bag:
                self.truth_bag = _new_bag_path(truth_bag)
                self.truth_log = TruthLog(self.periods)
            plant = SimPlant(self.scenario, fault)
            self.frames = SimFrames(self.scenario, plant.sim.params.environment.g, self.truth_log).frame
        self.pcc = PccSupervisor(PccConfig.for_train(self.scenario.parameters(), self.scenario.pcc_rate_hz, **policy))
        self.port = SimPort(plant, self.pcc)

    def write_truth(self) -> int | None:
        """The truth bag, once (at the end of the run, or when the node is stopped before it): periods written."""
        if self.truth_log is None or self.truth_bag is None or self.truth_bag.exists():
            return None
        return self.truth_log.write(self.truth_bag, self.text)


def _new_bag_path(value: str) -> Path:
    path = Path(value).expanduser().resolve()
    if path.exists():
        raise LocoError(f"parameter truth_bag: {path}: already exists (choose a new directory)")
    if not path.parent.is_dir():
        raise LocoError(f"parameter truth_bag: {path.parent}: no such directory")
    return path


class SimFrames:
    """Frames of the simulator's samples (loco_sim.port.SimSample), with the scenario's sensor noise variances.

    With a `truth_log` the ground truth goes there (loco_sim.truth_log) instead of into the frames.
    """

    def __init__(self, scenario: Scenario, g: float, truth_log: TruthLog | None = None):
        self.scenario, self.g, self.truth_log = scenario, g, truth_log
        self._last_notch: int | None = None
        self._last_msgs: dict[str, Any] = {}

    def frame(self, sample: SimSample) -> Frame:
        t, last, meas, stamp = wire_types, self._last_msgs, sample.measurements, sample.stamp_ns
        out = m.sensor_msgs(t, meas, self.g, self.scenario.noise, meas.radar_stamp_ns == stamp, last)
        if self.truth_log is not None:
            self.truth_log.append(sample.truth)
        else:
            out.append(("sim/ground_truth", m.ground_truth_msg(t, sample.truth, reuse=last.get("sim/ground_truth"))))
            last["sim/ground_truth"] = out[-1][1]
        change = None
        if sample.notch != self._last_notch:
            self._last_notch = sample.notch
            change = to_cdr(m.notch_msg(wire_types, stamp, sample.notch))
        return Frame(stamp, [(topic, to_cdr(msg)) for topic, msg in out], change)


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
            raise LocoError(f"parameter replay_bag: {error}") from None
        if not self.text:
            raise LocoError(f"parameter replay_bag: {bag_path}: no 'scenario' message")
        self.scenario = scenario_from_text(self.text, f"{bag_path} (scenario)")
        self._stamps = sorted(s for s, topics in by_stamp.items() if "motor_feedback" in topics)
        if not self._stamps:
            raise LocoError(f"parameter replay_bag: {bag_path}: no motor_feedback messages")
        self._by_stamp, self._notches = by_stamp, sorted(notches)
        self.k = 0

    @property
    def periods(self) -> int:
        return len(self._stamps)

    @property
    def finished(self) -> bool:
        return self.k >= len(self._stamps)

    def sample(self) -> Frame:
        stamp = self._stamps[self.k]
        topics = self._by_stamp[stamp]
        change = None
        while self._notches and self._notches[0][0] <= stamp:
            change = self._notches.pop(0)[1]
        return Frame(stamp, [(topic, topics[topic]) for topic in self.TOPICS if topic in topics], change)

    def advance(self, torque: np.ndarray, fallback: bool) -> None:
        self.k += 1  # open loop: the recorded plant does not see the commands
