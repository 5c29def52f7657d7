"""Shared test fixtures: an isolated ROS 2 domain per test run, a fresh rclpy context per test."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

# Discovery stays on this machine whatever the caller's shell says; ROS_LOCALHOST_ONLY is
# deprecated in Jazzy and would override the range. rmw reads both at rclpy.init().
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")


class _PidSelector:
    """domain_coordinator selector that starts at a pid-dependent id (1..100), so that
    concurrent test runs do not all probe from domain 1."""

    def __init__(self) -> None:
        self._value = os.getpid()

    def __call__(self) -> int:
        value = self._value % 100 + 1
        self._value += 1
        return value


@pytest.fixture(scope="session")
def ros_domain_id() -> Iterator[int]:
    """A ROS_DOMAIN_ID reserved for this test run (also exported for child processes)."""
    from domain_coordinator import domain_id

    with domain_id(selector=_PidSelector()) as reserved:
        previous = os.environ.get("ROS_DOMAIN_ID")
        os.environ["ROS_DOMAIN_ID"] = str(reserved)
        yield reserved
        if previous is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = previous


@pytest.fixture
def rclpy_context(ros_domain_id: int) -> Iterator["rclpy.context.Context"]:  # noqa: F821
    """A fresh, initialised rclpy context on the run's domain; shut down after the test."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        yield context
    finally:
        context.try_shutdown()
