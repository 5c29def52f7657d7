"""The topic table and the constants read from the .msg files (loco_core.topics, loco_core.msgdefs)."""

from __future__ import annotations

import pytest

from loco_core import msgdefs, signals, topics


def test_constants_come_from_the_msg_files():
    text = (msgdefs.msg_dir() / "TorqueCommand.msg").read_text()
    assert "uint8 MODE_FALLBACK=2" in text and signals.MODE_FALLBACK == 2
    assert signals.LEVEL_CODES == {"unknown": 0, "wet": 1, "dry": 2, "low": 3, "very_low": 4}
    assert signals.LEVEL_CODES == {
        name: msgdefs.constants("SimGroundTruth")[f"LEVEL_{name.upper()}"] for name in signals.LEVEL_CODES
    }  # both messages agree
    assert signals.TIMING_CODES == {"lockstep": 0, "realtime": 1, "replay": 2}
    assert (signals.NOTCH_MIN, signals.NOTCH_MAX) == (0, 8)


def test_a_constant_change_in_a_msg_file_reaches_the_cores(tmp_path, monkeypatch):
    for path in msgdefs.msg_dir().glob("*.msg"):
        (tmp_path / path.name).write_text(path.read_text().replace("NOTCH_MAX=8", "NOTCH_MAX=9"))
    monkeypatch.setenv(msgdefs.MSG_DIR_ENV, str(tmp_path))
    msgdefs.constants.cache_clear()
    try:
        assert msgdefs.constants("NotchCommand")["NOTCH_MAX"] == 9
    finally:
        msgdefs.constants.cache_clear()


def test_an_unknown_message_is_a_clear_error():
    with pytest.raises(msgdefs.MsgDirNotFoundError, match="NoSuchMessage"):
        msgdefs.constants("NoSuchMessage")


def test_the_topic_table():
    assert topics.BY_NAME["scenario"].qos == topics.BY_NAME["notch"].qos == "latched"
    assert topics.BY_NAME["/clock"].qos == "clock" and "/clock" not in topics.TOPIC_TYPES
    assert topics.TOPIC_TYPES["estimate/full"] == topics.TOPIC_TYPES["estimate"]
    assert topics.HEADERLESS == {"scenario"}
    for spec in topics.QOS_ROLES.values():
        assert spec.reliable  # every endpoint matches every other


@pytest.mark.parametrize(
    ("bag_name", "table_name"),
    [
        ("/torque_command", "torque_command"),
        ("torque_command", "torque_command"),
        ("/loco1/estimate/full", "estimate/full"),
        ("/loco1/sim/ground_truth", "sim/ground_truth"),
        ("/other", "other"),
        ("/diagnostics", "/diagnostics"),
    ],
)
def test_bag_names_map_to_table_names(bag_name, table_name):
    assert topics.relative_name(bag_name) == table_name
