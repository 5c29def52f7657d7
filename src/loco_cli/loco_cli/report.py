"""metrics.json and plots from a bag: the analysis every run (offline, graph, replay) goes through."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from loco_cli.analysis import compute_metrics, load_run, write_metrics


def report_run(bag: Path, out: Path, *, plots: bool = True) -> dict[str, Any]:
    run = load_run(bag)
    metrics = compute_metrics(run)
    out.mkdir(parents=True, exist_ok=True)
    write_metrics(metrics, out / "metrics.json")
    if plots:
        from loco_cli.plots import plot_run

        plot_run(run, out)
    return metrics
