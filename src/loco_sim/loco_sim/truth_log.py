"""The run's ground truth kept off the PCC-rate path: rows in memory, one rosbag2 at the end.

A real PCC has no ground truth, so nothing on the control path needs it while the run goes;
publishing it at the PCC rate (and recording it) cost the sim node and the recorder a large
message per period. The sim node (parameter `truth_bag`) and the PCC emulator instead append
each period's SimTruth here (a row copy) and write DIR/truth when the run ends or the process
is stopped: a rosbag2 with `scenario` and `sim/ground_truth` (one message per period, logged
at its sample stamp), which `loco report` merges with the run's bag by stamp.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from loco_core import messages as m
from loco_bag.bag import BagWriter

if TYPE_CHECKING:
    from loco_sim.simulator import SimTruth

TRUTH_BAG = "truth"
"""Directory name of the truth bag inside a run directory."""


class TruthLog:
    """SimTruth rows at the PCC rate; `write(path, scenario_text)` makes the truth bag."""

    def __init__(self, capacity: int):
        capacity = max(1, int(capacity))
        self.stamps = np.zeros(capacity, dtype=np.int64)
        self.codes = np.zeros((capacity, 2), dtype=np.int64)  # adhesion_level, sim_flags
        self.scalars = np.zeros((capacity, len(m.TRUTH_SCALARS)))
        self.axles = np.zeros((capacity, len(m.TRUTH_AXLES), 4))
        self.count = 0

    def __len__(self) -> int:
        return self.count

    def append(self, truth: SimTruth) -> None:
        """Copy one SimTruth (loco_sim.simulator) in; the log grows when full."""
        i = self.count
        if i == self.stamps.size:
            self._grow()
        self.stamps[i] = truth.stamp_ns
        self.codes[i, 0], self.codes[i, 1] = truth.adhesion_level, truth.sim_flags
        row = self.scalars[i]
        for j, name in enumerate(m.TRUTH_SCALARS):
            row[j] = getattr(truth, name)
        axles = self.axles[i]
        for j, name in enumerate(m.TRUTH_AXLES):
            axles[j] = getattr(truth, name)
        self.count = i + 1

    def _grow(self) -> None:
        for name in ("stamps", "codes", "scalars", "axles"):
            old = getattr(self, name)
            new = np.zeros((2 * old.shape[0],) + old.shape[1:], dtype=old.dtype)
            new[: old.shape[0]] = old
            setattr(self, name, new)

    def row(self, i: int) -> dict[str, Any]:
        """Row i as a SimGroundTruth-shaped mapping (field names of the message)."""
        row = {name: self.scalars[i, j] for j, name in enumerate(m.TRUTH_SCALARS)}
        row.update({name: self.axles[i, j] for j, name in enumerate(m.TRUTH_AXLES)})
        row.update(stamp_ns=int(self.stamps[i]), adhesion_level=int(self.codes[i, 0]), sim_flags=int(self.codes[i, 1]))
        return row

    def write(self, path: Path | str, scenario_text: str) -> int:
        """The truth bag at `path` (a new directory); returns the number of truth messages written."""
        with BagWriter(path) as bag:
            bag.write("scenario", 0, bag.types("std_msgs/msg/String")(data=scenario_text))
            msg = None
            for i in range(self.count):
                msg = m.ground_truth_msg(bag.types, SimpleNamespace(**self.row(i)), reuse=msg)
                bag.write("sim/ground_truth", int(self.stamps[i]), msg)
        return self.count
