"""Bags of older runs carry relative topic names; reading accepts them as well as rosbag2's absolute ones."""

from __future__ import annotations

from rosbags.rosbag2 import StoragePlugin, Writer

from loco_core import messages as m
from loco_core.signals import TorqueCommand
from loco_bag.bag import read_bag
from loco_bag.typestore import typestore


def test_relative_and_absolute_names_read_alike(tmp_path):
    store = typestore()
    for name in ("torque_command", "/torque_command"):
        path = tmp_path / name.strip("/").replace("/", "_") / ("abs" if name.startswith("/") else "rel")
        path.parent.mkdir(parents=True, exist_ok=True)
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            connection = writer.add_connection(name, "loco_msgs/msg/TorqueCommand", typestore=store)
            msg = m.torque_command_msg(store.types.__getitem__, TorqueCommand(stamp_ns=7, torque_setpoint=[1, 2, 3, 4]))
            writer.write(connection, 7, store.serialize_cdr(msg, "loco_msgs/msg/TorqueCommand"))
        (got,) = read_bag(path).topic("torque_command")
        assert m.stamp_of(got) == 7 and list(got.torque_setpoint) == [1, 2, 3, 4]
