"""Input synchronisation of the estimator: which IMU and radar samples go with each motor frame.

ROS-free: the node hands in samples with their stamps (integer ns) and gets back the frames
that are ready, each with its radar and IMU sample (either may be None).

Modes:
- `stamp` (lock-step): frame k is ready once the IMU sample stamped k has arrived and, when
  a radar sample is due at k (the scenario's radar rate), the radar sample stamped k too. DDS
  gives no ordering across topics; this makes the graph's result equal the offline loop's.
  The radar used is the newest sample not after the frame.
- `latest` (real time, a real PCC): frame k is ready at once, with the latest radar and IMU
  samples received. Stale or invalid inputs are flagged by the estimator core.

Buffers are bounded by `keep` samples each; a frame whose IMU sample never comes is dropped
(and counted) once `keep` newer frames wait behind it, so one lost sample cannot stop the loop.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from typing import Any, Literal

SyncMode = Literal["stamp", "latest"]
SYNC_MODES: tuple[SyncMode, ...] = ("stamp", "latest")
Ready = list[tuple[Any, Any, Any]]
"""[(frame, radar, imu)] in stamp order."""


class InputSync:
    def __init__(self, mode: SyncMode, *, period_ns: int, radar_every: int, keep: int = 1000):
        if mode not in SYNC_MODES:
            raise ValueError(f"sync mode must be one of {', '.join(SYNC_MODES)}, got {mode!r}")
        if period_ns <= 0 or radar_every < 1 or keep < 1:
            raise ValueError("period_ns, radar_every and keep must be positive")
        self.mode, self.period_ns, self.radar_every, self.keep = mode, period_ns, radar_every, keep
        self._frames: deque[tuple[int, Any]] = deque()
        self._imu: OrderedDict[int, Any] = OrderedDict()
        self._radar: deque[tuple[int, Any]] = deque(maxlen=keep)
        self.latest_imu: Any = None
        self.dropped_frames = 0

    @property
    def waiting(self) -> int:
        """Frames received but not yet ready."""
        return len(self._frames)

    def add_radar(self, stamp_ns: int, sample: Any) -> Ready:
        self._radar.append((stamp_ns, sample))
        return self._drain()

    def add_imu(self, stamp_ns: int, sample: Any) -> Ready:
        self.latest_imu = sample
        if self.mode == "stamp":
            self._imu[stamp_ns] = sample
            while len(self._imu) > self.keep:
                self._imu.popitem(last=False)
        return self._drain()

    def add_frame(self, stamp_ns: int, frame: Any) -> Ready:
        self._frames.append((stamp_ns, frame))
        if len(self._frames) > self.keep:
            self._frames.popleft()
            self.dropped_frames += 1
        return self._drain()

    def _radar_due(self, stamp_ns: int) -> bool:
        return (stamp_ns // self.period_ns) % self.radar_every == 0

    def _radar_for(self, stamp_ns: int) -> Any:
        for stamp, sample in reversed(self._radar):  # newest sample not after the frame
            if stamp <= stamp_ns:
                return sample
        return None

    def _drain(self) -> Ready:
        ready: Ready = []
        while self._frames:
            stamp, frame = self._frames[0]
            if self.mode == "latest":
                radar, imu = (self._radar[-1][1] if self._radar else None), self.latest_imu
            else:
                imu = self._imu.get(stamp)
                if imu is None:
                    break
                if self._radar_due(stamp) and (not self._radar or self._radar[-1][0] < stamp):
                    break
                radar = self._radar_for(stamp)
                while self._imu and next(iter(self._imu)) <= stamp:
                    self._imu.popitem(last=False)
            self._frames.popleft()
            ready.append((frame, radar, imu))
        return ready
