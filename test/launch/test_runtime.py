"""The run-time environment (loco_launch.runtime): ROS and loco_msgs load from it as the process starts."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from loco_launch.runtime import ROS_WHEELS_BOOTSTRAP_DONE, runtime_environment

pytestmark = pytest.mark.ros


def test_a_process_started_with_it_loads_rclpy_without_the_wheels_bootstrap_re_executing_it():
    """The ROS wheels' bootstrap rebuilds LD_LIBRARY_PATH (from a set, in another order) and re-executes the
    interpreter unless its libraries are already there: the child's path comes through unchanged."""
    shell = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", ROS_WHEELS_BOOTSTRAP_DONE)}
    env = runtime_environment(shell)
    code = (
        "import os\n"
        "from rclpy.impl.implementation_singleton import rclpy_implementation\n"
        "import loco_msgs.msg\n"
        "print(os.environ['LD_LIBRARY_PATH'])\n"
    )
    child = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert child.returncode == 0, child.stderr
    assert child.stdout.strip() == env["LD_LIBRARY_PATH"]
