"""`loco bench cdr` measures the generated codecs beside rosbags' on the same messages (no timing asserted)."""

from __future__ import annotations

from loco_bench import cdr


def test_every_period_message_is_timed_both_ways_on_the_same_bytes(monkeypatch):
    monkeypatch.setattr(cdr, "ROUNDS", 1)
    monkeypatch.setattr(cdr, "MESSAGES_PER_ROUND", 3)
    result = cdr.run(None)
    assert result["bytes_equal"] and len(result["messages"]) == 5
    for row in result["messages"].values():
        assert {"rosbags_encode_us", "rosbags_decode_us", "generated_encode_us", "generated_decode_us"} <= set(row)
        assert row["encode_ratio"] > 0 and row["decode_ratio"] > 0
