"""`loco offline`: a short closed-loop run writes a bag that rosbags and an independent MCAP reader open,
metrics.json equal to the metrics computed directly from the same run in-process, and plots;
bad input is one line."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from loco_offline.closed_loop import OfflineLoop
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario
from loco_estimator.metrics import estimator_metrics
from loco_slip_control.metrics import control_metrics
from loco_slip_control.reference import build_reference_tables

LOCO = [sys.executable, "-m", "loco_cli.main"]
AXLE_KEYS = ("11", "12", "21", "22")
TRUTH_NAMES = (
    "velocity",
    "acceleration",
    "rail_angle",
    "adhesion_force",
    "normal_force",
    "adhesion_coefficient",
    "slip_ratio",
    "slip_velocity",
    "wheel_left_velocity",
    "wheel_right_velocity",
    "adhesion_level",
)
ESTIMATE_NAMES = (
    "velocity",
    "acceleration",
    "rail_angle",
    "adhesion_force",
    "normal_force",
    "adhesion_coefficient",
    "slip_ratio",
)


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory):
    """sec5_6 cut to 0.4 s (estimator, controller, noise, model errors all on)."""
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data.update(duration_s=0.4, name="sec5_6_short")
    scenario = tmp_path_factory.mktemp("scenario") / "short.yaml"
    scenario.write_text(yaml.safe_dump(data))
    return scenario


@pytest.fixture(scope="module")
def short_run(tmp_path_factory, short_scenario):
    out = tmp_path_factory.mktemp("offline") / "out"
    result = subprocess.run(
        LOCO + ["offline", str(short_scenario), "--out", str(out), "--plots"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture(scope="module")
def direct(short_scenario):
    """The same scenario run in-process, and its metrics computed straight from the Recording with the
    cores' metric functions (no bag, no loco_analysis.analysis)."""
    scenario = load_scenario(short_scenario)
    recording = OfflineLoop(scenario).run()
    t = np.arange(scenario.periods) * scenario.dt
    truth = {name: np.array([getattr(x, name) for x in recording.truths], dtype=float) for name in TRUTH_NAMES}
    (estimates,) = recording.estimates.values()
    estimate = {name: np.array([getattr(e, name) for e in estimates], dtype=float) for name in ESTIMATE_NAMES}
    command = {
        name: np.array([getattr(c, name) for c in recording.commands], dtype=float)
        for name in ("torque_setpoint", "reaction_torque", "slip_ratio_reference", "detected_level")
    }
    r = recording.params.geometry.r
    per_axle = lambda values: dict(zip(AXLE_KEYS, map(float, values)))  # noqa: E731
    steps = (3.0, 6.0, 14.0)  # sec5_6's adhesion changes; none inside 0.4 s
    metrics = {
        "sim": {
            "max_slip_velocity_mps": per_axle(truth["slip_velocity"].max(axis=0)),
            "mean_normal_force_N": per_axle(truth["normal_force"].mean(axis=0)),
            "final_velocity_mps": float(truth["velocity"][-1]),
            "max_velocity_mps": float(truth["velocity"].max()),
            "max_left_right_wheel_speed_difference_mps": per_axle(
                np.abs(truth["wheel_left_velocity"] - truth["wheel_right_velocity"]).max(axis=0) * r
            ),
        },
        "estimator": {"simplified": estimator_metrics(t, truth, estimate, input_steps_s=steps)},
        "control": control_metrics(
            t, truth, command, [6.0, 14.0], build_reference_tables(recording.params), wheel_radius=r
        ),
    }
    return SimpleNamespace(recording=recording, truth=truth, estimate=estimate, command=command, metrics=metrics)


def _assert_same(recorded, computed, where="metrics"):
    """Every computed entry is in recorded (from metrics.json) and equal (floats to 1e-9; NaN/inf are null in
    JSON). The analysis may add entries of its own (e.g. estimate_coverage)."""
    if isinstance(computed, dict):
        assert set(map(str, computed)) <= set(recorded), (where, set(map(str, computed)) - set(recorded))
        for key, value in computed.items():
            _assert_same(recorded[str(key)], value, f"{where}.{key}")
    elif isinstance(computed, (list, tuple)):
        assert len(recorded) == len(computed), where
        for i, (a, b) in enumerate(zip(recorded, computed)):
            _assert_same(a, b, f"{where}[{i}]")
    elif computed is None or (isinstance(computed, float) and not math.isfinite(computed)):
        assert recorded is None, where
    else:
        assert recorded == pytest.approx(computed, rel=1e-9, abs=1e-12), where


@pytest.mark.slow  # a `loco offline` run with bag and plots (~5 s)
def test_metrics_equal_those_computed_from_the_run(short_run, direct):
    """metrics.json went sim -> bag -> loco_analysis.analysis; every entry equals the direct computation."""
    m = json.loads((short_run / "metrics.json").read_text())
    assert (m["scenario"], m["pcc_rate_hz"], m["periods"], m["controller"]) == ("sec5_6_short", 1000.0, 400, "seed")
    assert m["duration_s"] == pytest.approx(0.4)
    for section in ("sim", "estimator", "control"):
        _assert_same(m[section], direct.metrics[section], section)
    assert set(m["estimator"]) == {"simplified"}
    assert m["estimator"]["simplified"]["estimate_coverage"] == 1.0  # offline: an estimate every period


@pytest.mark.slow  # a `loco offline` run with bag and plots (~5 s)
def test_metrics_are_physical(short_run, direct):
    """Checks that do not depend on the implementation: the tractive impulse is the integral of the
    true adhesion forces and below the tractive-effort ceiling F_max t; the velocity gain matches it
    (impulse over the train's mass, less the 1 deg grade, within 10 % for the coupler's and wheels' share)."""
    m = json.loads((short_run / "metrics.json").read_text())
    p = direct.recording.params
    impulse = m["control"]["tractive_impulse_Ns"]
    assert 0.0 < impulse < p.traction.F_max * 0.4
    mass = p.masses.locomotive + p.wagons.m_W
    expected_gain = (impulse - mass * p.environment.g * math.sin(direct.recording.scenario.rail_angle_rad) * 0.4) / mass
    gain = m["sim"]["final_velocity_mps"] - direct.truth["velocity"][0]
    assert gain == pytest.approx(expected_gain, rel=0.1)
    assert set(m["control"]["adhesion_utilisation"]) == {"wet"}


@pytest.mark.slow  # a `loco offline` run with bag and plots (~5 s)
def test_bag_opens_with_rosbags_and_holds_the_run(short_run, direct):
    """Every period on every topic, and the recorded estimate and command are the in-process ones exactly."""
    from loco_bag.bag import read_bag

    bag = read_bag(short_run / "bag")
    for topic in ("motor_feedback", "imu", "radar/ground_speed", "estimate", "torque_command", "sim/ground_truth"):
        assert len(bag.topic(topic)) == 400, topic
    assert "sec5_6_short" in bag.scenario_text
    recorded = np.array([list(msg.adhesion_force) for msg in bag.topic("estimate")])
    np.testing.assert_array_equal(recorded, direct.estimate["adhesion_force"])
    recorded = np.array([list(msg.torque_setpoint) for msg in bag.topic("torque_command")])
    np.testing.assert_array_equal(recorded, direct.command["torque_setpoint"])


@pytest.mark.slow  # a `loco offline` run with bag and plots (~5 s)
def test_bag_opens_with_an_independent_mcap_reader(short_run, direct):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = (short_run / "bag").glob("*.mcap")
    counts: dict[str, int] = {}
    with path.open("rb") as handle:
        for _schema, channel, _, decoded in make_reader(
            handle, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/torque_command":
                last_command = list(decoded.torque_setpoint)
    assert counts["/estimate"] == 400 and counts["/sim/ground_truth"] == 400  # absolute names, as rosbag2
    assert last_command == list(direct.command["torque_setpoint"][-1])


@pytest.mark.slow  # a `loco offline` run with bag and plots (~5 s)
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
        assert qos["reliability"] == "reliable"
        assert qos["durability"] == ("transient_local" if name in ("/scenario", "/notch") else "volatile")


@pytest.mark.slow  # a `loco offline` run with bag and plots (~5 s)
def test_plots_are_written(short_run):
    names = {p.name for p in short_run.glob("*.png")}
    assert {"fig3_8_velocities.png", "fig4_7_normal_forces.png", "fig5_5_7_closed_loop.png"} <= names


@pytest.mark.slow  # a `loco offline` run with bag and plots (~5 s)
def test_existing_bag_is_not_overwritten(short_run):
    result = subprocess.run(
        LOCO + ["offline", str(CONFIG_DIR / "scenarios" / "sec3_8.yaml"), "--out", str(short_run)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "already exists" in result.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["offline", "no/such/scenario.yaml", "--out", "{tmp}/x"], "file not found"),
        (["report", "{tmp}/no_bag", "--out", "{tmp}/r"], "no such bag"),
    ],
)
def test_user_errors_are_one_line(tmp_path, args, message):
    result = subprocess.run(LOCO + [a.format(tmp=tmp_path) for a in args], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.startswith("loco: error:") and message in result.stderr
    assert "Traceback" not in result.stderr


# ---------------------------------- bad input: fuzzed scenario and spec files, one line each
def _sec5_6_with(**changes) -> str:
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data.update(changes)
    return yaml.safe_dump(data)


PNG = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x01\x00"


@pytest.mark.parametrize(
    "command, content, message",
    [
        ("offline", _sec5_6_with(pcc_rate_hz=1e9), "pcc_rate_hz: must be within [200, 10000] Hz"),
        ("offline", _sec5_6_with(duration_s=1e9), "duration_s: must be within [0.001, 86400] s at pcc_rate_hz 1000"),
        (
            "offline",
            _sec5_6_with(wagons={"count": 1000000, "mass_each_kg": 1e9}),
            "wagons.count: must be within [1, 400]",
        ),
        (
            "offline",
            _sec5_6_with(wagons={"count": 400, "mass_each_kg": 150e3}),
            "wagons: count x mass_each_kg must be within [10000, 4.5e+07] kg",
        ),
        ("offline", PNG, "not a UTF-8 text file (byte 0x89 at offset 0)"),
        ("offline", b"name: sec5_6\x00\x00", "not valid YAML: character U+0000"),
        ("sweep", PNG, "not a UTF-8 text file (byte 0x89 at offset 0)"),
        ("sweep", b"name: x\nbase: \x00\n", "not valid YAML: character U+0000"),
    ],
    ids=["pcc_rate", "duration", "wagons", "trailing_mass", "binary", "nul", "sweep_binary", "sweep_nul"],
)
def test_bad_files_are_one_line_naming_file_and_key(tmp_path, capsys, command, content, message):
    """In-process through the CLI's main(): exit code 2, one line naming the file, nothing written."""
    from loco_cli.main import main

    path = tmp_path / "bad.yaml"
    (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
    out = tmp_path / "out"
    assert main([command, str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"loco: error: {path}: ") and err.count("\n") == 1, err
    assert message in err and "Traceback" not in err
    assert not (out / "bag").exists() and not (out / "results.jsonl").exists()


def test_a_binary_scenario_is_one_line_from_the_command(tmp_path):
    """The same through a `loco` process: no UnicodeDecodeError traceback."""
    path = tmp_path / "scenario.yaml"
    path.write_bytes(PNG)
    result = subprocess.run(
        LOCO + ["offline", str(path), "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert result.stderr == f"loco: error: {path}: not a UTF-8 text file (byte 0x89 at offset 0); a binary file?\n"
