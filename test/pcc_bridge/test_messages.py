"""A sample through the link comes out as the same messages, bytes for bytes, as the sim node publishes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from link_helpers import FakeClock
from loco_core.scenario import load_scenario
import loco_trdp as c
from loco_pcc_bridge.link import LinkConfig, TrdpPort
from loco_pcc_bridge.messages import SampleMessages
from loco_trdp.udp import Endpoint
from loco_bag.cdr import from_cdr
from loco_sim.faults import SensorFault
from loco_sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[2]
SEC5_6 = ROOT / "config" / "scenarios" / "sec5_6.yaml"


def through_the_link(scenario, periods: int, fault: SensorFault = SensorFault()):
    """(stamp, [(topic, CDR)]) per period: Simulator -> sensor frame telegram -> TrdpPort -> SampleMessages."""
    from loco_sim.faults import FaultInjector

    sim, clock = Simulator(scenario), FakeClock()
    link = TrdpPort(
        LinkConfig(local=Endpoint("127.0.0.1", 0), pcc=Endpoint("127.0.0.1", 9), period_ns=scenario_period(scenario)),
        clock=clock,
    )
    sender, builder = c.TelegramSender(c.SENSOR_FRAME_COM_ID), SampleMessages(scenario)
    faults = FaultInjector(fault) if fault.kind != "none" else None
    out = []
    for k in range(periods):
        meas = sim.measure()
        if faults is not None:
            meas = faults.apply(meas, sim.time_s)
        frame = c.sensor_frame_from_measurements(meas, sample_index=k, notch=sim.notch())
        clock.advance(scenario_period(scenario))
        sample = link.accept([(sender.encode(c.encode_sensor_frame(frame)), PCC_SOURCE, clock())])
        out.append((meas.stamp_ns, builder.build(sample)))
        sim.step(np.full(4, 1500.0))
    return out


PCC_SOURCE = ("127.0.0.1", 9)


def scenario_period(scenario) -> int:
    return int(round(1e9 / scenario.pcc_rate_hz))


@pytest.mark.ros  # SimFrames builds its notch message with the rclpy class
@pytest.mark.parametrize(
    "fault",
    [
        SensorFault(),
        SensorFault("radar_silent", 0.005, 0.03),
        SensorFault("motor_nan", 0.002, 0.004),
        SensorFault("imu_nan", 0.0, 0.003),
    ],
    ids=["no_fault", "radar_silent", "motor_nan", "imu_nan"],
)
def test_same_topics_order_and_cdr_as_the_sim_node(fault):
    from loco_bag.cdr import to_cdr
    from loco_sim.port import SimPlant
    from loco_sim.sources import SimFrames

    scenario = load_scenario(SEC5_6)
    plant = SimPlant(scenario, fault)
    frames = SimFrames(scenario, plant.sim.params.environment.g)
    bridged = through_the_link(scenario, 40, fault)
    for k, (stamp, messages) in enumerate(bridged):
        frame = frames.frame(plant.sample())
        expected = [(topic, data) for topic, data in frame.messages if topic != "sim/ground_truth"]
        if frame.notch is not None:  # the CDR rclpy gives the same NotchCommand
            from loco_core import messages as m
            from loco_ros.node_helpers import rclpy_types

            by_rclpy = _rclpy_to_cdr(m.notch_msg(rclpy_types, stamp, from_cdr(frame.notch, NOTCH).notch))
            assert to_cdr(from_cdr(by_rclpy, NOTCH)) == frame.notch
            expected.insert(0, ("notch", frame.notch))
        assert frame.stamp_ns == stamp
        assert [t for t, _ in messages] == [t for t, _ in expected], k
        assert messages == expected, k
        plant.advance(np.full(4, 1500.0), False)


NOTCH = "loco_msgs/msg/NotchCommand"


def _rclpy_to_cdr(msg) -> bytes:
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def test_radar_published_on_its_own_stamp_once_per_radar_sample(tmp_path):
    import yaml

    data = yaml.safe_load(SEC5_6.read_text())
    data["radar_rate_hz"] = 100.0  # the radar slower than the PCC: frames repeat its sample
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(data))
    scenario = load_scenario(tmp_path / "s.yaml")
    every = int(round(scenario.pcc_rate_hz / scenario.radar_rate_hz))
    assert every == 10
    bridged = through_the_link(scenario, 3 * every + 1)
    radar = [
        (stamp, from_cdr(data, "geometry_msgs/msg/TwistWithCovarianceStamped"))
        for stamp, messages in bridged
        for topic, data in messages
        if topic == "radar/ground_speed"
    ]
    assert [stamp for stamp, _ in radar] == [k * every * scenario_period(scenario) for k in range(4)]
    for stamp, msg in radar:
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp and msg.header.frame_id == "radar_link"
        assert msg.twist.covariance[0] == pytest.approx(scenario.noise.radar_speed_mps**2)
    topics = [[t for t, _ in messages] for _, messages in bridged]
    assert topics[0] == ["notch", "radar/ground_speed", "imu", "motor_feedback"]
    assert topics[1] == ["imu", "motor_feedback"]
