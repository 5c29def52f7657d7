"""`loco offline`: a short closed-loop run writes a bag that rosbags and an independent MCAP reader open,
metrics.json with the required keys, and plots; bad input is one line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from loco_core.params import CONFIG_DIR

LOCO = [sys.executable, "-m", "loco_cli.main"]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """sec5_6 cut to 0.4 s (estimator, controller, noise, model errors all on)."""
    tmp = tmp_path_factory.mktemp("offline")
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data.update(duration_s=0.4, name="sec5_6_short")
    scenario = tmp / "short.yaml"
    scenario.write_text(yaml.safe_dump(data))
    out = tmp / "out"
    result = subprocess.run(LOCO + ["offline", str(scenario), "--out", str(out)], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    return out


def test_metrics_have_the_required_keys(short_run):
    m = json.loads((short_run / "metrics.json").read_text())
    assert m["scenario"] == "sec5_6_short" and m["pcc_rate_hz"] == 1000.0
    assert m["duration_s"] == pytest.approx(0.4)
    for key in ("max_slip_velocity_mps", "mean_normal_force_N"):
        assert set(m["sim"][key]) == {"11", "12", "21", "22"}
    assert isinstance(m["sim"]["final_velocity_mps"], float)
    assert set(m["estimator"]) == {"simplified"}
    for key in ("slip_suppression_time_s", "max_slip_ratio", "max_slip_velocity_mps", "adhesion_utilisation",
                "tractive_impulse_Ns", "level_detection_accuracy"):
        assert key in m["control"]


def test_bag_opens_with_rosbags(short_run):
    from loco_ros.bag import read_bag

    bag = read_bag(short_run / "bag")
    for topic in ("motor_feedback", "imu", "radar/ground_speed", "estimate", "torque_command", "sim/ground_truth"):
        assert len(bag.topic(topic)) == 400, topic
    assert "sec5_6_short" in bag.scenario_text


def test_bag_opens_with_an_independent_mcap_reader(short_run):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = (short_run / "bag").glob("*.mcap")
    counts: dict[str, int] = {}
    with path.open("rb") as handle:
        for schema, channel, _, decoded in make_reader(handle, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/torque_command":
                assert len(decoded.torque_setpoint) == 4
    assert counts["/estimate"] == 400 and counts["/sim/ground_truth"] == 400     # absolute names, as rosbag2


def test_bag_metadata_is_as_rosbag2_writes_it(short_run):
    """Absolute topic names, each with its offered QoS (latched topics transient local), ros_distro jazzy."""
    import yaml

    info = yaml.safe_load((short_run / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == "jazzy"
    topics = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
    assert "/torque_command" in topics and "torque_command" not in topics
    for name, meta in topics.items():
        assert name.startswith("/")
        (qos,) = meta["offered_qos_profiles"]
        assert qos["reliability"] == 1                                    # RELIABLE
        assert qos["durability"] == (1 if name in ("/scenario", "/notch") else 2)   # TRANSIENT_LOCAL : VOLATILE


def test_plots_are_written(short_run):
    names = {p.name for p in short_run.glob("*.png")}
    assert {"fig3_8_velocities.png", "fig4_7_normal_forces.png", "fig5_5_7_closed_loop.png"} <= names


def test_existing_bag_is_not_overwritten(short_run):
    result = subprocess.run(LOCO + ["offline", str(CONFIG_DIR / "scenarios" / "sec3_8.yaml"), "--out", str(short_run)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "already exists" in result.stderr


@pytest.mark.parametrize("args, message", [
    (["offline", "no/such/scenario.yaml", "--out", "{tmp}/x"], "file not found"),
    (["report", "{tmp}/no_bag", "--out", "{tmp}/r"], "no such bag"),
])
def test_user_errors_are_one_line(tmp_path, args, message):
    result = subprocess.run(LOCO + [a.format(tmp=tmp_path) for a in args], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.startswith("loco: error:") and message in result.stderr
    assert "Traceback" not in result.stderr
