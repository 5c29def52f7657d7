"""Dask worker preload of the local cluster: Ctrl-C on the terminal is the driver's to handle.

A terminal sends SIGINT to the whole foreground process group, the local cluster's worker
processes included; they ignore it, and the driver, on KeyboardInterrupt, closes the cluster
(stopping them) after the last finished case is on disk. Used as `preload` of the
LocalCluster's workers (`dask worker --preload loco_sweep.worker` does the same for a
worker started by hand in a terminal).
"""

from __future__ import annotations

import signal


def dask_setup(worker: object) -> None:
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the process's main thread: leave it
        pass
