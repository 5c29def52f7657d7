"""``loco env``: report the versions the project runs on and whether loco_msgs is usable."""

from __future__ import annotations

import argparse
import importlib
import os
from importlib import metadata

NAME = "env"
HELP = "print versions of rclpy, numpy, scipy, control, rosbags and whether loco_msgs imports"

#: (label, distribution name, import name). The ros-* wheels carry the Jazzy release
#: version in the distribution metadata (e.g. ros-rclpy), not in the module.
_PACKAGES = (
    ("rclpy", "ros-rclpy", "rclpy"),
    ("numpy", "numpy", "numpy"),
    ("scipy", "scipy", "scipy"),
    ("control", "control", "control"),
    ("slycot", "slycot", "slycot"),
    ("rosbags", "rosbags", "rosbags"),
)

_ENV_VARS = ("RMW_IMPLEMENTATION", "ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "AMENT_PREFIX_PATH")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--no-import", action="store_true", help="only read installed versions, do not import the packages"
    )


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _import_status(module: str) -> str:
    try:
        importlib.import_module(module)
    except Exception as exc:  # report any import failure, this is a diagnostic command
        return f"import failed: {type(exc).__name__}: {exc}"
    return "ok"


def run(args: argparse.Namespace) -> int:
    width = max(len(label) for label, _, _ in _PACKAGES + (("loco_msgs", "", ""),))
    for label, dist, module in _PACKAGES:
        line = f"{label:<{width}}  {_version(dist)}"
        if not args.no_import:
            status = _import_status(module)
            if status != "ok":
                line += f"  ({status})"
        print(line)
    msgs_status = _import_status("loco_msgs.msg")
    if msgs_status == "ok":
        import loco_msgs

        location = os.path.dirname(loco_msgs.__file__)
        print(f"{'loco_msgs':<{width}}  ok ({location})")
    else:
        print(f"{'loco_msgs':<{width}}  {msgs_status}")
    for var in _ENV_VARS:
        print(f"{var}={os.environ.get(var, '')}")
    return 0
