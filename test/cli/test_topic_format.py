"""`loco topic echo`'s YAML and `loco topic hz`'s lines, on messages and periods made here (no graph)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from loco_cli.commands.topic import hz_text, yaml_text
from loco_bag.cdr import from_cdr, to_cdr, wire_types


def _diagnostics():
    t = wire_types
    status = t("diagnostic_msgs/msg/DiagnosticStatus")(
        level=2,
        name="pcc link",
        message="3 lost: see values",
        hardware_id="udp://127.0.0.1:5000",
        values=[
            t("diagnostic_msgs/msg/KeyValue")(key="lost", value="3"),
            t("diagnostic_msgs/msg/KeyValue")(key="last_error", value=""),
        ],
    )
    header = t("std_msgs/msg/Header")(stamp=t("builtin_interfaces/msg/Time")(sec=12, nanosec=5), frame_id="")
    return from_cdr(
        to_cdr(t("diagnostic_msgs/msg/DiagnosticArray")(header=header, status=[status])),
        "diagnostic_msgs/msg/DiagnosticArray",
    )


def test_echo_yaml_reads_back_as_the_message_fields():
    text = yaml_text(_diagnostics())
    assert yaml.safe_load(text) == {
        "header": {"stamp": {"sec": 12, "nanosec": 5}, "frame_id": ""},
        "status": [
            {
                "level": 2,
                "name": "pcc link",
                "message": "3 lost: see values",
                "hardware_id": "udp://127.0.0.1:5000",
                "values": [{"key": "lost", "value": "3"}, {"key": "last_error", "value": ""}],
            }
        ],
    }
    assert "ERROR" not in text and "__msgtype__" not in text  # the type's constants are not fields


def test_echo_yaml_prints_fixed_arrays_as_flow_lists():
    t = wire_types
    header = t("std_msgs/msg/Header")(
        stamp=t("builtin_interfaces/msg/Time")(sec=0, nanosec=1000000), frame_id="base_link"
    )
    command = t("loco_msgs/msg/TorqueCommand")(
        header=header,
        torque_setpoint=np.array([1.5, 2.0, 0.0, 1e4]),
        reaction_torque=-3.25,
        slip_ratio_reference=0.02,
        detected_adhesion_level=3,
        mode=1,
        fault_flags=0,
    )
    text = yaml_text(from_cdr(to_cdr(command), "loco_msgs/msg/TorqueCommand"))
    assert "torque_setpoint: [1.5, 2.0, 0.0, 10000.0]" in text.splitlines()
    loaded = yaml.safe_load(text)
    assert loaded["reaction_torque"] == -3.25 and loaded["mode"] == 1 and loaded["header"]["frame_id"] == "base_link"


def test_hz_lines_as_ros2_topic_hz():
    periods = np.array([0.001, 0.0011, 0.0009, 0.001])
    rate, stats = hz_text(periods).splitlines()
    assert rate == f"average rate: {1 / periods.mean():.3f} Hz"
    assert stats == f"\tmin: 0.000900 s max: 0.001100 s std dev: {periods.std():.6f} s window: 5"
    assert float(rate.split()[2]) == pytest.approx(1000.0)


class _DiscoveringGraph:
    """A LiveGraph stand-in whose estimator publisher is announced only after `late_spins` spins."""

    def __init__(self, late_spins: int):
        self.spins, self.late_spins = 0, late_spins
        self.node = self

    def spin_for(self, seconds: float) -> None:
        self.spins += 1

    def topic_types(self) -> dict[str, list[str]]:
        return {"/estimate": ["loco_msgs/msg/AdhesionEstimate"], "/rosout": ["rcl_interfaces/msg/Log"]}

    def count_publishers(self, name: str) -> int:
        return int(self.spins >= self.late_spins)

    def count_subscribers(self, name: str) -> int:
        return 1


def test_list_waits_for_a_late_announced_publisher(monkeypatch):
    from loco_cli.commands import topic

    monkeypatch.setattr(topic, "SETTLE_S", 0.05)
    graph = _DiscoveringGraph(late_spins=3)
    assert topic._settled_topics(graph) == {"/estimate": (["loco_msgs/msg/AdhesionEstimate"], 1, 1)}
    assert graph.spins >= 3
