"""The bridge node in-process against a fake PCC on loopback: lifecycle, topics, QoS, commands, diagnostics."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from link_helpers import FakePcc, corrupt_fcs, with_com_id
from loco_core import messages as m
from loco_core.scenario import load_scenario
from loco_core.signals import MODE_FALLBACK, MODE_SLIP_CONTROL, Measurements, TorqueCommand
from loco_core.topics import BY_NAME
import loco_trdp as c
from loco_pcc_bridge.messages import SampleMessages

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SEC5_6 = ROOT / "config" / "scenarios" / "sec5_6.yaml"
PARAMS = ROOT / "config" / "loco_pcc_bridge.yaml"


class Harness:
    """A BridgeNode and a probe node in one executor spun in a thread (with the process loop's bus), and a fake PCC."""

    def __init__(self, context, pcc: FakePcc | None = None, **params):
        from loco_pcc_bridge.node import BridgeNode
        from loco_ros import intra
        from loco_ros.process import make_executor

        import rclpy

        self.context, self.pcc = context, pcc or FakePcc()
        self.bus = intra.install(context)
        # receive_mode thread unless a test asks: in spin mode the harness's loop spins in this
        # process and holds the GIL, so the test's own sends would bunch up (switch interval)
        params = {
            "scenario_file": str(SEC5_6),
            "local_address": "127.0.0.1",
            "local_port": 0,
            "pcc_port": self.pcc.port,
            "diagnostics_period_s": 0.2,
            "receive_mode": "thread",
            **params,
        }
        args = ["--ros-args", "--params-file", str(PARAMS)]
        for key, value in params.items():
            text = str(value).lower() if isinstance(value, bool) else (value if value != "" else "''")
            args += ["-p", f"{key}:={text}"]
        self.node = BridgeNode(context=context, cli_args=args, use_global_arguments=False)
        self.probe = rclpy.create_node("probe", context=context)
        self.executor = make_executor(context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.received: dict[str, list] = {}
        self.sender = c.TelegramSender(c.SENSOR_FRAME_COM_ID)
        self.k = 0
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        """loco_ros.process.spin's loop, stopping when the test is done."""
        self.bus.bind(self.executor)
        while not self._stop and self.context.ok():
            self.executor.spin_once(timeout_sec=min(self.bus.run(), 0.01))

    def listen(self, topic: str, raw: bool = False) -> None:
        from loco_ros import node_helpers as rc

        self.received[topic] = []
        rc.subscription(self.probe, BY_NAME[topic].type, topic, self.received[topic].append, raw=raw)

    @staticmethod
    def wait(condition, timeout_s: float = 5.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if condition():
                return True
            time.sleep(0.005)
        return condition()

    def call(self, fn):
        """Run fn in the executor thread's absence (transitions touch the node's entities)."""
        return fn()

    @property
    def port(self) -> int:
        return self.node.port.bound.port

    def frame(self, k: int | None = None, *, notch: int | None = 8, flags: int = 0) -> tuple[bytes, Measurements]:
        """A telegram of sample k stamped now (a punctual PCC) and its measurements."""
        k = self.k if k is None else k
        now = time.perf_counter_ns()
        meas = Measurements(
            stamp_ns=now,
            motor_velocity=np.array([50.0, 50.1, 50.2, 50.3]) + k,
            motor_torque=np.full(4, 2500.0),
            radar_speed=4.5,
            radar_stamp_ns=now,
            acceleration=0.1,
            pitch=0.0175,
            pitch_rate=0.0,
        )
        dataset = c.encode_sensor_frame(
            c.sensor_frame_from_measurements(meas, sample_index=k, notch=notch, pcc_flags=flags)
        )
        self.k = k + 1
        return self.sender.encode(dataset), meas

    def send(self, data: bytes) -> None:
        self.pcc.send(data, self.port)

    def send_read(self, data: bytes) -> None:
        """Send one telegram and wait until the bridge has read it, so that the next is never read in the same
        batch (where the older of two fresh frames is superseded by design, as after a stall of this process)."""
        receiver = self.node.port.receiver
        before = receiver.counters.received
        self.send(data)
        assert self.wait(lambda: receiver.counters.received > before), "the bridge did not read a telegram"

    def close(self) -> None:
        self._stop = True  # first, as a process stops spinning before its nodes finish (loco_ros.process)
        self._thread.join()
        self.node.finish()
        self.executor.shutdown()
        self.probe.destroy_node()
        self.node.destroy_node()
        self.pcc.close()


@pytest.fixture
def harness_factory(rclpy_context):
    made = []

    def make(**params):
        harness = Harness(rclpy_context, **params)
        made.append(harness)
        return harness

    yield make
    for harness in made:
        harness.close()


def start(harness) -> None:
    from rclpy.lifecycle import TransitionCallbackReturn

    assert harness.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert harness.node.trigger_activate() == TransitionCallbackReturn.SUCCESS


def command_msg(stamp_ns: int, torque=(1.0, 2.0, 3.0, 4.0)):
    from loco_ros.node_helpers import rclpy_types

    return m.torque_command_msg(
        rclpy_types, TorqueCommand(stamp_ns=stamp_ns, torque_setpoint=np.array(torque), mode=MODE_SLIP_CONTROL)
    )


# ------------------------------------------------------------------ lifecycle and parameters
def test_configure_binds_and_reports_bad_parameters(harness_factory):
    from rclpy.lifecycle import TransitionCallbackReturn

    harness = harness_factory(pcc_address="localhost")
    assert harness.node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert harness.node.transition_error == (
        "parameter pcc_address/pcc_port: 'localhost' is not an IPv4 address (e.g. 127.0.0.1)"
    )
    harness = harness_factory(scenario_file="")
    assert harness.node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert "parameter scenario_file: not set" in harness.node.transition_error


def test_port_in_use_fails_configure(harness_factory):
    from rclpy.lifecycle import TransitionCallbackReturn

    first = harness_factory()
    start(first)
    second = harness_factory(local_port=first.port)
    assert second.node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert f"cannot bind udp://127.0.0.1:{first.port}" in second.node.transition_error


def test_a_destroyed_bridge_leaves_the_graph_while_its_object_lives(rclpy_context, ros_domain_id):
    """destroy_node releases the lifecycle state machine too (rclpy's LifecycleNode does not): the node, and
    with it its context's DDS participant, are gone though the object is still referenced."""
    import rclpy
    from rclpy.context import Context

    from loco_pcc_bridge.node import BridgeNode

    outside = Context()
    rclpy.init(context=outside, domain_id=ros_domain_id)
    observer = rclpy.create_node("observer", context=outside)
    try:
        args = ["--ros-args", "--params-file", str(PARAMS), "-p", f"scenario_file:={SEC5_6}"]
        bridge = BridgeNode(context=rclpy_context, cli_args=args, use_global_arguments=False)
        assert Harness.wait(lambda: "loco_pcc_bridge" in observer.get_node_names(), 10.0)
        bridge.destroy_node()
        gone = Harness.wait(lambda: "loco_pcc_bridge" not in observer.get_node_names(), 10.0)
        assert gone, "the destroyed bridge lingers"
    finally:
        observer.destroy_node()
        outside.try_shutdown()


def _bridge_process(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "loco_pcc_bridge.node", "--ros-args", "--params-file", str(PARAMS), *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["-p", "autostart:=true"], "loco_pcc_bridge: error: parameter scenario_file: not set"),
        (
            ["-p", "autostart:=true", "-p", f"scenario_file:={SEC5_6}", "-p", "pcc_address:=10.0.0"],
            "not an IPv4 address",
        ),
        (["-p", "pcc_port:=0"], "parameter pcc_port"),
        (["-p", "receive_mode:=fast"], "parameter receive_mode: 'fast' is not one of spin, thread"),
        (["-p", "use_sim_time:=true"], "use_sim_time: must be false"),
    ],
)
def test_bad_parameter_process_is_one_line_and_nonzero(args, words):
    result = _bridge_process(*args)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1 and words in lines[-1] and "Traceback" not in result.stderr, result.stderr
    assert len([line for line in lines if "error" in line.lower()]) == 1


def test_same_topics_types_and_qos_as_the_sim_node(harness_factory):
    from loco_ros.qos import topic_qos
    from loco_sim.node import OUTPUTS as SIM_OUTPUTS
    from loco_pcc_bridge.node import OUTPUTS

    harness = harness_factory()
    harness.listen("scenario")
    start(harness)
    assert harness.wait(lambda: harness.received["scenario"])
    assert harness.received["scenario"][0].data == SEC5_6.read_text()
    shared = [t for t in SIM_OUTPUTS if t in OUTPUTS]
    assert set(shared) == {"scenario", "notch", "radar/ground_speed", "imu", "motor_feedback"}
    for topic in OUTPUTS:
        (info,) = [
            i
            for i in harness.node.get_publishers_info_by_topic(topic if topic.startswith("/") else "/" + topic)
            if i.node_name == "loco_pcc_bridge"
        ]
        qos = topic_qos(topic)
        assert info.topic_type == BY_NAME[topic].type
        assert (info.qos_profile.reliability, info.qos_profile.durability) == (qos.reliability, qos.durability), topic
        assert harness.node.raw_pub[topic].qos_profile == qos, topic  # depth is not in the discovery data


# ------------------------------------------------------------------ the exchange
@pytest.mark.parametrize("mode", ["spin", "thread"])
def test_frames_become_the_sim_nodes_messages_and_commands_become_telegrams(harness_factory, mode):
    harness = harness_factory(receive_mode=mode)
    for topic in ("motor_feedback", "imu", "radar/ground_speed", "notch"):
        harness.listen(topic, raw=True)
    start(harness)
    builder = SampleMessages(load_scenario(SEC5_6))
    link_samples = []
    for _ in range(5):
        data, meas = harness.frame()
        harness.send(data)
        assert harness.wait(lambda: len(harness.received["motor_feedback"]) == harness.k)
        link_samples.append(meas)
    # the bytes published are what SampleMessages makes of the same measurements
    from link_helpers import FakeClock
    from loco_pcc_bridge.link import LinkConfig, TrdpPort
    from loco_trdp.udp import Endpoint

    replay = TrdpPort(
        LinkConfig(local=Endpoint("127.0.0.1", 0), pcc=Endpoint("127.0.0.1", 9), period_ns=10**6), clock=FakeClock()
    )
    sender = c.TelegramSender(c.SENSOR_FRAME_COM_ID)
    expected: dict[str, list[bytes]] = {}
    for k, meas in enumerate(link_samples):
        frame = c.sensor_frame_from_measurements(meas, sample_index=k, notch=8)
        replay.clock.now = meas.stamp_ns
        for topic, data in builder.build(
            replay.accept([(sender.encode(c.encode_sensor_frame(frame)), ("127.0.0.1", 9), meas.stamp_ns)])
        ):
            expected.setdefault(topic, []).append(data)
    for topic, datas in expected.items():
        assert [bytes(d) for d in harness.received[topic]] == datas, topic
    assert len(expected["notch"]) == 1 and len(expected["radar/ground_speed"]) == 5

    pub = harness.probe.create_publisher(type(command_msg(0)), "torque_command", 10)
    assert harness.wait(lambda: harness.node.command_sub.get_publisher_count() == 1)
    time.sleep(0.2)
    pub.publish(command_msg(link_samples[-2].stamp_ns))  # answers an older sample: stale, not sent
    assert harness.wait(lambda: harness.node.port.counters.stale_commands == 1)
    pub.publish(command_msg(link_samples[-1].stamp_ns))  # answers the newest sample: sent
    commands = harness.pcc.commands(0.5)
    assert [(f.sample_index, f.torque_setpoint, f.mode) for f in commands] == [
        (4, (1.0, 2.0, 3.0, 4.0), MODE_SLIP_CONTROL)
    ]


def test_faulty_telegrams_are_not_published_and_are_counted_in_diagnostics(harness_factory):
    harness = harness_factory()
    harness.listen("motor_feedback")
    harness.listen("/diagnostics")
    start(harness)
    good = [harness.frame() for _ in range(8)]
    telegrams = [
        good[0][0],
        good[1][0],
        good[1][0],  # a duplicate
        good[3][0],
        good[2][0],  # reordered: 2 after 3 is dropped
        corrupt_fcs(good[4][0]),  # FCS
        with_com_id(good[5][0], 0x4C4F0002),  # another comId
        good[6][0][:-8],  # wrong length
        good[7][0],
    ]
    for data in telegrams:
        harness.send_read(data)
    assert harness.wait(lambda: len(harness.received["motor_feedback"]) == 4)
    time.sleep(0.1)
    stamps = [m.stamp_of(msg) for msg in harness.received["motor_feedback"]]
    assert stamps == [good[k][1].stamp_ns for k in (0, 1, 3, 7)]
    assert harness.wait(
        lambda: any(d.status[0].values and _values(d)["received"] == "9" for d in harness.received["/diagnostics"])
    )
    status = [d for d in harness.received["/diagnostics"] if _values(d)["received"] == "9"][0].status[0]
    values = _values_of(status)
    assert {
        k: values[k]
        for k in (
            "accepted",
            "duplicates",
            "out_of_order",
            "bad_fcs",
            "wrong_com_id",
            "format_errors",
            "lost",
            "published",
        )
    } == {
        "accepted": "4",
        "duplicates": "1",
        "out_of_order": "1",
        "bad_fcs": "1",
        "wrong_com_id": "1",
        "format_errors": "1",
        "lost": "4",
        "published": "4",
    }  # lost: counter 2 (gap 1 -> 3), 4-6 (3 -> 7)
    assert status.name == "loco_pcc_bridge: PCC link" and status.hardware_id == f"udp://127.0.0.1:{harness.pcc.port}"


def _values(array) -> dict[str, str]:
    return _values_of(array.status[0])


def _values_of(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_an_out_of_range_notch_is_never_published_and_is_counted(harness_factory):
    harness = harness_factory()
    harness.listen("notch")
    harness.listen("motor_feedback")
    harness.listen("/diagnostics")
    start(harness)
    for notch in (5, 9, 255, 5, 6):
        harness.send_read(harness.frame(notch=notch)[0])
    assert harness.wait(lambda: len(harness.received["motor_feedback"]) == 5)
    assert harness.wait(lambda: len(harness.received["notch"]) == 2)
    time.sleep(0.05)
    assert [msg.notch for msg in harness.received["notch"]] == [5, 6]  # 9 and 255: no notch at all
    assert harness.wait(
        lambda: any(
            _values(d).get("out_of_range_notch") == "2" for d in harness.received["/diagnostics"] if d.status[0].values
        )
    )


def test_by_default_the_bridge_binds_the_address_towards_the_pcc_and_hears_only_its_port(harness_factory):
    import socket

    harness = harness_factory(local_address="")
    start(harness)
    assert harness.node.port.bound.host == "127.0.0.1"  # the PCC is at 127.0.0.1
    pcc = FakePcc()
    strict = harness_factory(pcc=pcc, pcc_source_port=pcc.port)
    strict.listen("motor_feedback")
    start(strict)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    try:
        intruder.sendto(strict.frame()[0], ("127.0.0.1", strict.port))
        strict.send(strict.frame()[0])  # from the PCC's port
        assert strict.wait(lambda: len(strict.received["motor_feedback"]) == 1)
        time.sleep(0.05)
        assert len(strict.received["motor_feedback"]) == 1 and strict.node.port.counters.foreign_port == 1
    finally:
        intruder.close()


def test_diagnostics_go_stale_when_the_pcc_stops_and_nothing_is_published(harness_factory):
    from diagnostic_msgs.msg import DiagnosticStatus

    harness = harness_factory()
    harness.listen("motor_feedback")
    harness.listen("/diagnostics")
    start(harness)
    assert harness.wait(lambda: harness.received["/diagnostics"])
    assert harness.received["/diagnostics"][0].status[0].level == DiagnosticStatus.STALE  # nothing yet
    for _ in range(200):  # 0.4 s: two diagnostics periods
        harness.send(harness.frame()[0])
        time.sleep(0.002)
    assert any(
        d.status[0].level in (DiagnosticStatus.OK, DiagnosticStatus.WARN) for d in harness.received["/diagnostics"]
    )
    counters = harness.node.port.counters
    # every frame published, or skipped behind a newer one, or (after a stall of this process) too late
    assert harness.wait(lambda: counters.published + counters.superseded + counters.stale_samples == 200)
    assert harness.wait(lambda: len(harness.received["motor_feedback"]) == counters.published)
    published = len(harness.received["motor_feedback"])
    harness.received["/diagnostics"].clear()
    assert harness.wait(
        lambda: any(d.status[0].level == DiagnosticStatus.STALE for d in harness.received["/diagnostics"]), 3.0
    )
    stale = [d for d in harness.received["/diagnostics"] if d.status[0].level == DiagnosticStatus.STALE][0]
    assert "no sensor telegram for" in stale.status[0].message
    assert len(harness.received["motor_feedback"]) == published == counters.published  # nothing after the stop


def test_deactivate_answers_with_zero_torque_at_once_and_stops_taking_frames(harness_factory):
    harness = harness_factory(zero_torque_s=0.2)
    harness.listen("motor_feedback")
    harness.listen("/diagnostics")
    start(harness)
    data, meas = harness.frame()
    harness.send(data)
    assert harness.wait(lambda: len(harness.received["motor_feedback"]) == 1)

    def keep_sending():
        for _ in range(5):
            time.sleep(0.02)
            harness.send(harness.frame()[0])

    sender = threading.Thread(target=keep_sending)
    sender.start()
    harness.node.trigger_deactivate()
    sender.join()
    commands = harness.pcc.commands(0.3)
    # one zero-torque command, for the newest frame at the stop (sample 0, or one waiting then, which is
    # published first), and none for the frames after it
    published = harness.node.port.counters.published
    assert [(f.sample_index, f.torque_setpoint, f.mode) for f in commands] == [
        (published - 1, (0.0,) * 4, MODE_FALLBACK)
    ]
    assert harness.wait(
        lambda: any(
            d.status[0].values and "zero_commands" in {kv.key for kv in d.status[0].values}
            for d in harness.received["/diagnostics"]
        )
    )
    final = {kv.key: kv.value for kv in harness.received["/diagnostics"][-1].status[0].values}
    assert final["zero_commands"] == "1" and final["published"] == str(published)  # the final one, at the stop
    harness.send(harness.frame()[0])
    time.sleep(0.2)
    assert len(harness.received["motor_feedback"]) == 1  # inactive: nothing published

    harness.node.trigger_activate()  # and back: the exchange starts afresh
    harness.send(harness.frame()[0])
    assert harness.wait(lambda: len(harness.received["motor_feedback"]) == 2)
