"""`loco topic list|echo|hz` on a live lock-step `loco run` (its domain from DIR/logs), and `loco run`'s status
line at a terminal: the line shows while the graph runs, the run still ends with its summary; after the run,
with a bad or empty domain, or with an unknown topic, one line and exit code 2."""

from __future__ import annotations

import json
import os
import re
import subprocess
import time

import pytest

from cli.cli_helpers import CONTROL_CHARACTERS, LOCO, Terminal, scenario_file

pytestmark = pytest.mark.ros  # a node graph, rclpy readers


def _topic(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(LOCO + ["topic", *args], capture_output=True, text=True, timeout=timeout_s)


def _start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen(LOCO + ["topic", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(process: subprocess.Popen) -> subprocess.CompletedProcess:
    stdout, stderr = process.communicate(timeout=150)
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """A lock-step run of sec5_6 cut to 6 s on a terminal, and what the topic commands printed meanwhile:
    (out dir, exit code, terminal output, {command: CompletedProcess})."""
    base = tmp_path_factory.mktemp("live")
    out = base / "run"
    run = Terminal(LOCO + ["run", str(scenario_file(base, 6.0)), "--out", str(out), "--no-plots"])
    try:
        deadline = time.monotonic() + 120
        while not (out / "logs" / "graph.json").exists():
            assert run.process.poll() is None and time.monotonic() < deadline, "loco run wrote no logs/graph.json"
            time.sleep(0.1)
        commands = {
            "list": ["list", "--run", str(out), "--timeout", "90"],
            "echo": ["echo", "sim/status", "--run", str(out), "-n", "2", "--timeout", "90"],
            "echo_latched": ["echo", "notch", "--run", str(out), "--once", "--timeout", "90"],
            "echo_gated": ["echo", "/estimate", "--run", str(out), "--once", "--timeout", "90"],
            "hz": ["hz", "motor_feedback", "--run", str(out), "-n", "2", "--timeout", "90"],
            "unknown": ["echo", "nope", "--run", str(out), "--timeout", "90"],  # answered once the run begins
        }
        processes = {name: _start(argv) for name, argv in commands.items()}
        results = {name: _finish(process) for name, process in processes.items()}
    finally:
        code, text = run.wait(300)
    return out, code, text, results


def test_the_run_records_its_domain_in_its_logs(live_run):
    out, code, text, _ = live_run
    assert code == 0, text
    info = json.loads((out / "logs" / "graph.json").read_text())
    assert f"graph on ROS domain {info['domain_id']}" in text


def test_list_names_the_graphs_topics_and_types(live_run):
    result = live_run[3]["list"]
    assert result.returncode == 0, result.stderr
    assert re.search(r"^/estimate +loco_msgs/msg/AdhesionEstimate +\(1 publishers", result.stdout, re.M), result.stdout
    assert re.search(r"^/motor_feedback +sensor_msgs/msg/JointState ", result.stdout, re.M)


def test_echo_prints_n_messages_as_yaml(live_run):
    result = live_run[3]["echo"]
    assert result.returncode == 0, result.stderr
    messages = [m for m in result.stdout.split("---\n") if m.strip()]
    assert len(messages) == 2
    for message in messages:
        assert "header:\n  stamp:\n    sec: " in message and re.search(r"^period: \d+$", message, re.M)
        assert "timing_mode: 0" in message and "LOCKSTEP" not in message  # fields, not the constants


def test_echo_once_of_a_latched_topic_and_of_a_gated_one(live_run):
    latched, gated = live_run[3]["echo_latched"], live_run[3]["echo_gated"]
    assert latched.returncode == 0 and "notch: 8" in latched.stdout and latched.stdout.count("---") == 1
    assert gated.returncode == 0, gated.stderr
    assert re.search(r"^slip_ratio: \[.+\]$", gated.stdout, re.M) and gated.stdout.count("---") == 1


def test_hz_reports_the_rate_like_ros2_topic_hz(live_run):
    result = live_run[3]["hz"]
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == 4
    for rate, stats in zip(lines[::2], lines[1::2]):
        assert float(re.fullmatch(r"average rate: ([\d.]+) Hz", rate).group(1)) > 0.0
        assert re.fullmatch(r"\tmin: [\d.]+ s max: [\d.]+ s std dev: [\d.]+ s window: \d+", stats), stats


def test_an_unknown_topic_is_one_line_naming_the_graphs_topics(live_run):
    result = live_run[3]["unknown"]
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "unknown topic nope" in result.stderr and "/torque_command" in result.stderr
    assert "not begun" not in result.stderr


def test_the_status_line_shows_while_the_graph_runs_and_the_summary_follows(live_run):
    _, code, text, _ = live_run
    assert code == 0
    draws = re.findall(r"\r(sec5_6 [^\r\n]*?)\x1b\[K", text)
    assert any(
        re.fullmatch(
            r"sec5_6 \| \d+\.\d/6\.0 s \| \d+ periods/s \| misses 0 \| fallback 0 \| "
            r"\d+\.\d\d m/s \| slip \d+\.\d % \(\d\d\)",
            d,
        )
        for d in draws
    ), draws[-5:]
    assert re.match(r"sec5_6 \| (5\.9|6\.0)/6\.0 s \|", draws[-1]), draws[-1]  # the line keeps up to the end
    assert "\r\nsec5_6: 6 s, 6000 periods, controller seed; against the seed's Section 5.6" in text


def test_after_the_run_its_directory_is_one_line(live_run):
    out = live_run[0]
    result = _topic("echo", "estimate", "--run", str(out), "--once")
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "has finished" in result.stderr and "loco bag info" in result.stderr


def test_an_empty_domain_a_bad_one_and_none_given_are_one_line(ros_domain_id, tmp_path):
    empty = _topic("echo", "estimate", "--domain", str(ros_domain_id), "--timeout", "1")
    assert empty.returncode == 2 and empty.stderr.count("\n") == 1, empty.stderr
    assert f"no publisher of /estimate on ROS domain {ros_domain_id} within 1 s" in empty.stderr
    unknown = _topic("echo", "nope", "--domain", str(ros_domain_id), "--timeout", "1")
    assert unknown.returncode == 2 and unknown.stderr.count("\n") == 1, unknown.stderr
    assert "topics there: none; its graph has not begun its run" in unknown.stderr  # not the reader's own
    bad = _topic("hz", "estimate", "--domain", "999")
    assert bad.returncode == 2 and "a ROS domain id is 0..232" in bad.stderr and bad.stderr.count("\n") == 1
    env = {key: value for key, value in os.environ.items() if key != "ROS_DOMAIN_ID"}
    none = subprocess.run(LOCO + ["topic", "list"], capture_output=True, text=True, timeout=60, env=env)
    assert none.returncode == 2 and "give --run DIR" in none.stderr and none.stderr.count("\n") == 1
    not_a_run = _topic("list", "--run", str(tmp_path))
    assert not_a_run.returncode == 2 and "not the --out directory of a `loco run`" in not_a_run.stderr


def test_loco_run_in_a_pipe_writes_no_control_characters(tmp_path):
    result = subprocess.run(
        LOCO + ["run", str(scenario_file(tmp_path, 0.5)), "--out", str(tmp_path / "run"), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert not CONTROL_CHARACTERS.search(result.stdout + result.stderr)
    assert "periods/s |" not in result.stderr and "against the seed's Section 5.6" in result.stderr
