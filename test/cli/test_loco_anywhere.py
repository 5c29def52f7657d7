"""`loco` sets up its own run-time environment: it runs the graph from a shell with nothing sourced."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
VENV_LOCO = Path(sys.prefix) / "bin" / "loco"

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_venv_loco_runs_the_graph_from_an_empty_environment(tmp_path):
    scenario = yaml.safe_load((ROOT / "config" / "scenarios" / "sec5_6.yaml").read_text())
    scenario["duration_s"] = 1.0
    path = tmp_path / "one_second.yaml"
    path.write_text(yaml.safe_dump(scenario))
    env = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", str(tmp_path))}
    result = subprocess.run(
        [str(VENV_LOCO), "run", str(path), "--out", str(tmp_path / "run")],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    info = yaml.safe_load((tmp_path / "run" / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts["/motor_feedback"] == counts["/torque_command"] == 1000
    assert all(name.startswith("/") for name in counts)
    assert info["ros_distro"] == "jazzy"
