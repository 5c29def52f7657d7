"""The streamed offline bag and the column-wise analysis against the per-message paths they replace.

A short closed loop (both estimators, a 100 Hz radar, a notch change, a sensor fault) is written
twice: streamed by BagSink in small chunks while the loop runs, and from the in-memory Recording
by one serialisation per message (rosbags). Every topic's messages are the same bytes. The bag
is then analysed column-wise (loco_analysis.analysis.load_run) and message by message (the path
load_run had before: rosbags deserialises each message, fields stacked from the objects): the
arrays are equal to the bit, so metrics.json is the same text.
"""

from __future__ import annotations

import dataclasses
import json
from collections import defaultdict

import numpy as np
import pytest

from loco_analysis.analysis import COMMAND_FIELDS, RunData, compute_metrics, load_run
from loco_analysis.jsonsafe import json_safe
from loco_offline.bag_sink import BagSink, write_recording
from loco_offline.closed_loop import OfflineLoop
from loco_core import messages as m
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario, scenario_from_text
from loco_bag.bag import BagError, BagWriter, read_bag, read_columns, read_raw
from loco_bag.typestore import shared_typestore
from loco_sim.faults import SensorFault

SCENARIO = CONFIG_DIR / "scenarios" / "sec5_6.yaml"


def _scenario_text(duration_s: float = 0.6) -> str:
    text = SCENARIO.read_text()
    text = text.replace("duration_s: 20.0", f"duration_s: {duration_s}")
    text = text.replace("estimator: {kind: simplified,", "estimator: {kind: both,")
    text = text.replace("  - {t: 0.0, notch: 8}", "  - {t: 0.0, notch: 8}\n  - {t: 0.35, notch: 5}")
    text = text.replace("  - {t: 3.0, level: dry}", "  - {t: 0.3, level: dry}")
    return text + "radar_rate_hz: 100.0\n"


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    text = _scenario_text()
    scenario = scenario_from_text(text, "test")
    assert scenario.estimator["kind"] == "both" and scenario.radar_rate_hz == 100.0
    fault = SensorFault("motor_nan", 0.2, 0.25)
    out = tmp_path_factory.mktemp("bags")
    with BagSink(out / "streamed", text, chunk_periods=37) as sink:  # chunks that end mid-radar-interval
        returned = OfflineLoop(scenario, fault=fault).run(sink=sink)
    assert returned is sink
    recording = OfflineLoop(scenario, fault=fault).run()
    _write_per_message(recording, out / "per_message", text)
    return out / "streamed", out / "per_message", recording


def _write_per_message(recording, path, text: str) -> None:
    """The offline bag as it was written before BagSink: every message built and serialised by rosbags."""
    scenario, g = recording.scenario, recording.params.environment.g
    noise = scenario.noise
    with BagWriter(path) as bag:
        t = bag.types
        bag.write("scenario", recording.measurements[0].stamp_ns, t("std_msgs/msg/String")(data=text))
        for stamp, notch in recording.notches:
            bag.write("notch", stamp, m.notch_msg(t, stamp, notch))
        names = list(recording.estimates)
        for k, meas in enumerate(recording.measurements):
            stamp = meas.stamp_ns
            bag.write("motor_feedback", stamp, m.motor_feedback_msg(t, meas))
            if meas.radar_stamp_ns == stamp:
                bag.write(
                    "radar/ground_speed", stamp, m.radar_msg(t, meas.radar_speed, stamp, noise.radar_speed_mps**2)
                )
            bag.write(
                "imu",
                stamp,
                m.imu_msg(t, meas, g, noise.pitch_rad**2, noise.pitch_rate_radps**2, noise.acceleration_mps2**2),
            )
            for name in names:
                topic = "estimate" if name == names[0] else f"estimate/{name}"
                bag.write(topic, stamp, m.estimate_msg(t, recording.estimates[name][k], name))
            bag.write("torque_command", stamp, m.torque_command_msg(t, recording.commands[k]))
            bag.write("sim/ground_truth", stamp, m.ground_truth_msg(t, recording.truths[k]))


def _by_topic(path) -> dict[str, list[tuple[int, bytes]]]:
    topics = defaultdict(list)
    for topic, log_ns, raw in read_raw(path):
        topics[topic].append((log_ns, raw))
    return dict(topics)


def test_streamed_bag_holds_the_same_messages_as_one_serialisation_each(bags):
    streamed, per_message, recording = bags
    a, b = _by_topic(streamed), _by_topic(per_message)
    assert (
        set(a)
        == set(b)
        == {
            "scenario",
            "notch",
            "motor_feedback",
            "radar/ground_speed",
            "imu",
            "estimate",
            "estimate/full",
            "torque_command",
            "sim/ground_truth",
        }
    )
    for topic in b:
        assert a[topic] == b[topic], topic
    assert len(a["radar/ground_speed"]) == 60 and len(a["notch"]) == 2
    assert len(a["motor_feedback"]) == len(recording.measurements) == 600


def test_write_recording_is_the_streamed_bag(bags, tmp_path):
    streamed, _, recording = bags
    count = write_recording(recording, tmp_path / "bag", _scenario_text())
    assert _by_topic(tmp_path / "bag") == _by_topic(streamed)
    assert count == sum(len(v) for v in _by_topic(streamed).values())


# ------------------------------------------------------------ the per-message analysis path, as it was
def _stack(msgs, names):
    return {name: np.array([getattr(x, name) for x in msgs], dtype=float) for name in names}


def _times(msgs):
    return np.array([m.stamp_of(x) for x in msgs], dtype=np.int64)


def _aligned(stamps, msgs, names):
    index = {int(s): i for i, s in enumerate(_times(msgs))}
    rows = np.array([index.get(int(s), -1) for s in stamps])
    out = {}
    for name, values in _stack(msgs, names).items():
        aligned = np.full((len(stamps),) + values.shape[1:], np.nan)
        aligned[rows >= 0] = values[rows[rows >= 0]]
        out[name] = aligned
    out["present"] = rows >= 0
    return out


def load_run_per_message(bag_path) -> RunData:
    contents = read_bag(bag_path)
    scenario = scenario_from_text(contents.scenario_text, f"{bag_path} (scenario)")
    truth = contents.topic("sim/ground_truth")
    stamps = _times(truth)
    run = RunData(
        scenario=scenario,
        params=scenario.parameters(),
        stamps_ns=stamps,
        truth_source="bag",
        truth=_stack(truth, m.TRUTH_SCALARS + m.TRUTH_AXLES + ("adhesion_level",)),
    )
    run.feedback = _aligned(stamps, contents.topic("motor_feedback"), ("velocity", "effort"))
    for topic, name in (("estimate", None), ("estimate/full", "full")):
        msgs = contents.topic(topic, required=False)
        if msgs:
            kind = name or ("full" if msgs[0].estimator == m.ESTIMATOR_CODES["full"] else "simplified")
            run.estimates[kind] = _aligned(stamps, msgs, m.ESTIMATE_SCALARS + m.ESTIMATE_AXLES + ("status",))
    run.command = _aligned(stamps, contents.topic("torque_command"), COMMAND_FIELDS)
    return run


def _assert_same_arrays(a: dict, b: dict, where: str) -> None:
    assert a.keys() == b.keys(), where
    for key in a:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, f"{where}.{key}"
        np.testing.assert_array_equal(a[key], b[key], err_msg=f"{where}.{key}")


def _assert_same_run(new: RunData, old: RunData) -> None:
    np.testing.assert_array_equal(new.stamps_ns, old.stamps_ns)
    _assert_same_arrays(new.truth, old.truth, "truth")
    _assert_same_arrays(new.feedback, old.feedback, "feedback")
    _assert_same_arrays(new.command, old.command, "command")
    assert new.estimates.keys() == old.estimates.keys()
    for kind in old.estimates:
        _assert_same_arrays(new.estimates[kind], old.estimates[kind], kind)


def test_column_wise_analysis_equals_the_per_message_path(bags):
    streamed, _, _ = bags
    new, old = load_run(streamed), load_run_per_message(streamed)
    assert set(new.estimates) == {"simplified", "full"}
    assert np.isnan(new.feedback["velocity"]).any()  # the fault's NaN encoders went through as NaN
    _assert_same_run(new, old)
    metrics = json.dumps(json_safe(compute_metrics(new)), indent=2)
    assert metrics == json.dumps(json_safe(compute_metrics(old)), indent=2)


def test_a_message_of_another_layout_is_decoded_on_its_own(bags, tmp_path):
    """Graph bags may hold messages of another length (rclpy's serialiser pads after empty float64 sequences)
    or frame; periods missing a message, and a stamp recorded twice (the later counts), align as before."""
    streamed, _, _ = bags
    store = shared_typestore()
    path = tmp_path / "mixed"
    with BagWriter(path) as bag:
        for k, (topic, log_ns, raw) in enumerate(read_raw(streamed)):
            if topic == "estimate" and k % 50 == 3:
                continue  # a period without an estimate
            if topic == "motor_feedback" and k % 40 == 7:
                msg = store.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
                msg.header.frame_id = "another_frame"
                raw = bytes(store.serialize_cdr(msg, "sensor_msgs/msg/JointState")) + bytes(4)  # trailing bytes
            bag.write_raw(topic, log_ns, raw)
            if topic == "torque_command" and k % 60 == 11:
                msg = store.deserialize_cdr(raw, "loco_msgs/msg/TorqueCommand")
                msg.torque_setpoint = msg.torque_setpoint + 1.0
                bag.write_raw(topic, log_ns, bytes(store.serialize_cdr(msg, "loco_msgs/msg/TorqueCommand")))
    new = load_run(path)
    assert not new.estimates["simplified"]["present"].all() and new.command["present"].all()
    assert sum(len(raw) != 180 for _, _, raw in read_raw(path, ("motor_feedback",))) == 15
    # rosbags rejects the padded messages: the per-message oracle reads them without their padding
    clean = tmp_path / "clean"
    with BagWriter(clean) as bag:
        for topic, log_ns, raw in read_raw(path):
            if topic == "motor_feedback" and len(raw) != 180:
                raw = raw[:-4]
            bag.write_raw(topic, log_ns, raw)
    _assert_same_run(new, load_run_per_message(clean))


def test_read_columns_names_a_missing_field_and_a_missing_bag(bags, tmp_path):
    streamed, _, _ = bags
    with pytest.raises(BagError, match="topic imu .* has no field velocity"):
        read_columns(streamed, {"imu": ("velocity",)})
    with pytest.raises(BagError, match="no such bag"):
        read_columns(tmp_path / "none", {"imu": ()})
    columns = read_columns(streamed, {"imu": ("orientation.w",), "estimate": None})
    assert len(columns["imu"]) == 600 and columns["imu"].columns["orientation.w"].dtype == np.float64
    assert len(columns["estimate"].messages) == 600 and columns["estimate"].messages[5].estimator == 0
    np.testing.assert_array_equal(columns["imu"].stamp_ns, columns["imu"].log_ns)


def test_the_recording_sink_is_what_run_returns_by_default():
    scenario = dataclasses.replace(load_scenario(SCENARIO), duration_s=0.05)
    recording = OfflineLoop(scenario).run()
    assert len(recording.truths) == len(recording.commands) == len(recording.estimates["simplified"]) == 50
    assert recording.notches == [(recording.measurements[0].stamp_ns, 8)] and recording.pcc["periods"] == 50


def test_a_dead_writer_process_is_one_error(tmp_path):
    scenario = dataclasses.replace(load_scenario(SCENARIO), duration_s=0.05)

    def kill_the_writer(period: int, total: int) -> None:
        if period == 1:
            sink._writer.kill()
            sink._writer.join()

    sink = BagSink(tmp_path / "mid-run", "scenario text", chunk_periods=5)
    with pytest.raises(BagError, match="bag writer process died"):
        with sink:
            OfflineLoop(scenario).run(kill_the_writer, sink=sink)  # the next chunk's hand-over finds it dead
    sink = BagSink(tmp_path / "at-the-end", "scenario text")
    with pytest.raises(BagError, match="bag writer process died"):
        with sink:
            OfflineLoop(scenario).run(kill_the_writer, sink=sink)  # one chunk: its hand-over at the end
    (tmp_path / "taken").mkdir()
    with pytest.raises(BagError, match="already exists"):
        BagSink(tmp_path / "taken", "scenario text")
