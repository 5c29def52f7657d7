"""The per-process type store built from cached definitions against the full ROS 2 store it stands for."""

from __future__ import annotations

import numpy as np
from rosbags.typesys import Stores, get_typestore

from loco_bag import typestore as ts
from loco_bag.cdr import from_cdr, to_cdr, wire_types
from loco_core import messages as m
from loco_core.signals import Estimate, Measurements


def _store_from_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    definitions = ts._cached_definitions()
    store = get_typestore(Stores.EMPTY)
    store.register(definitions)
    return store, definitions


def test_the_cached_definitions_are_the_full_stores_and_close_over_every_field_type(tmp_path, monkeypatch):
    full = ts.full_typestore()
    store, written = _store_from_cache(tmp_path, monkeypatch)
    assert ts._cache_file().is_file()
    _, read_back = _store_from_cache(tmp_path, monkeypatch)  # the second process: from the file
    assert read_back == written
    assert set(ts.project_type_names()) <= set(store.fielddefs)
    for name, definition in store.fielddefs.items():
        assert definition == full.fielddefs[name], name
        for _, descriptor in definition[1]:
            assert set(ts._referenced(descriptor)) <= set(store.fielddefs), name
        assert store.generate_msgdef(name) == full.generate_msgdef(name), name  # what a bag's schema records say
        assert store.hash_rihs01(name) == full.hash_rihs01(name), name  # what metadata.yaml records


def test_a_corrupt_cache_file_is_rebuilt(tmp_path, monkeypatch):
    _store_from_cache(tmp_path, monkeypatch)
    ts._cache_file().write_bytes(b"not a pickle")
    store, _ = _store_from_cache(tmp_path, monkeypatch)
    assert "loco_msgs/msg/TorqueCommand" in store.fielddefs
    assert ts._cache_file().read_bytes() != b"not a pickle"


def test_project_messages_serialise_as_with_the_full_store_and_other_types_come_from_it():
    full = ts.full_typestore()
    sample = Measurements(stamp_ns=1_500_000_000, motor_velocity=np.arange(4.0), motor_torque=np.ones(4))
    for msg in (
        m.motor_feedback_msg(wire_types, sample),
        m.imu_msg(wire_types, sample, 9.81, 1e-4, 1e-4, 1e-4),
        m.estimate_msg(wire_types, Estimate(stamp_ns=7, velocity=3.0), "simplified"),
    ):
        data = to_cdr(msg)
        assert data == bytes(full.serialize_cdr(msg, msg.__msgtype__))
        assert to_cdr(from_cdr(data, msg.__msgtype__)) == data
    assert "rcl_interfaces/msg/Log" not in ts.shared_typestore().fielddefs
    log = wire_types("rcl_interfaces/msg/Log")  # outside the project's types: the full store's class
    assert log is full.types["rcl_interfaces/msg/Log"]
