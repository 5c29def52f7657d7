"""Shared test fixtures: an isolated ROS 2 domain per test run, a fresh rclpy context per test.

Markers (registered in pytest.ini, --strict-markers):

* ``ros``: the test needs the ROS 2 runtime. Set here, automatically, on every test in
  test/graph, test/msgs and test/ros and on every test that uses the ``rclpy_context`` or
  ``ros_domain_id`` fixture (directly or through another fixture); elsewhere by hand.
* ``slow``: set in the test files on the tests that run whole scenarios.

``-m "not ros and not slow"`` is the fast ROS-free subset. When the -m expression
deselects every ``ros`` test, test/graph, test/msgs and test/ros are not even imported (their
modules import rclpy and the graph at collection), so the subset runs without ROS.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

TEST_ROOT = Path(__file__).resolve().parent
ROS_FOLDERS = ("graph", "msgs", "ros")
ROS_FIXTURES = frozenset({"rclpy_context", "ros_domain_id"})


def _in_ros_folder(path: Path) -> bool:
    try:
        relative = Path(path).resolve().relative_to(TEST_ROOT)
    except ValueError:
        return False
    return bool(relative.parts) and relative.parts[0] in ROS_FOLDERS


def _expression_deselects_ros(config: pytest.Config) -> bool:
    """True if the -m expression is false for every test carrying `ros` (with or without `slow`)."""
    text = config.getoption("markexpr", default="") or ""
    if not text:
        return False
    try:
        from _pytest.mark.expression import Expression

        expression = Expression.compile(text)
        return not any(
            expression.evaluate(lambda name, /, **kwargs: name in marks) for marks in ({"ros"}, {"ros", "slow"})
        )
    except Exception:  # a pytest without this (internal) API: collect everything, -m still filters
        return False


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    if _in_ros_folder(collection_path) and _expression_deselects_ros(config):
        return True
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if _in_ros_folder(item.path) or ROS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.ros)


# Discovery stays on localhost whatever the caller's shell says; ROS_LOCALHOST_ONLY is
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
