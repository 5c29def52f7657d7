"""The controller's pairing of estimates with motor frames by stamp (loco_slip_control.pairing)."""

from __future__ import annotations

from loco_slip_control.pairing import StampPairing


def test_either_may_come_first():
    pairing = StampPairing()
    assert pairing.add_frame(1, "f1") is None
    assert pairing.add_estimate(1, "e1") == ("e1", "f1")
    assert pairing.add_estimate(2, "e2") is None
    assert pairing.add_frame(2, "f2") == ("e2", "f2")
    assert pairing.pending == (0, 0) and pairing.dropped == 0


def test_older_entries_are_dropped_once_a_newer_pair_is_made():
    pairing = StampPairing()
    pairing.add_frame(1, "f1")  # its estimate was lost
    pairing.add_estimate(2, "e2")  # its frame was lost
    pairing.add_frame(3, "f3")
    assert pairing.add_estimate(3, "e3") == ("e3", "f3")
    assert pairing.pending == (0, 0) and pairing.dropped == 2
    assert pairing.add_estimate(1, "e1-late") is None  # too late to pair: kept until a newer pair


def test_unmatched_entries_are_bounded():
    pairing = StampPairing(keep=4)
    for k in range(100):
        pairing.add_frame(k, k)
    assert pairing.pending == (4, 0) and pairing.dropped == 96
    assert pairing.add_estimate(99, "e") == ("e", 99)
    assert pairing.add_estimate(0, "e0") is None  # dropped long ago
