"""Pairing of each estimate with the motor frame of the same stamp (either may arrive first).

ROS-free: the controller node hands in estimates and frames with their stamps (integer ns)
and gets back the pair once both are in. Unmatched entries are kept up to `keep` per side
(oldest dropped first); once a pair is made, frames older than it can no longer pair and are
dropped.
"""

from __future__ import annotations

from typing import Any


class StampPairing:
    def __init__(self, keep: int = 1000):
        if keep < 1:
            raise ValueError("keep must be positive")
        self.keep = keep
        self._frames: dict[int, Any] = {}
        self._estimates: dict[int, Any] = {}
        self.dropped = 0

    @property
    def pending(self) -> tuple[int, int]:
        """(frames, estimates) waiting for their partner."""
        return len(self._frames), len(self._estimates)

    def add_frame(self, stamp_ns: int, frame: Any) -> tuple[Any, Any] | None:
        """(estimate, frame) when the estimate of this stamp is already in, else None."""
        estimate = self._estimates.pop(stamp_ns, None)
        if estimate is None:
            self._keep(self._frames, stamp_ns, frame)
            return None
        return self._paired(stamp_ns, estimate, frame)

    def add_estimate(self, stamp_ns: int, estimate: Any) -> tuple[Any, Any] | None:
        """(estimate, frame) when the frame of this stamp is already in, else None."""
        frame = self._frames.pop(stamp_ns, None)
        if frame is None:
            self._keep(self._estimates, stamp_ns, estimate)
            return None
        return self._paired(stamp_ns, estimate, frame)

    def _paired(self, stamp_ns: int, estimate: Any, frame: Any) -> tuple[Any, Any]:
        for side in (self._frames, self._estimates):
            for old in [s for s in side if s < stamp_ns]:
                del side[old]
                self.dropped += 1
        return estimate, frame

    def _keep(self, side: dict[int, Any], stamp_ns: int, item: Any) -> None:
        side[stamp_ns] = item
        while len(side) > self.keep:
            del side[min(side)]
            self.dropped += 1
