"""Helpers of the node-graph tests: short scenarios written to tmp dirs."""

from __future__ import annotations

from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
SEC5_6 = ROOT / "config" / "scenarios" / "sec5_6.yaml"


def short_scenario(directory: Path, duration_s: float, **changes) -> Path:
    """sec5_6 cut to `duration_s` (same seed, noise, model error, controller)."""
    data = yaml.safe_load(SEC5_6.read_text())
    data["duration_s"] = duration_s
    data.update(changes)
    path = directory / f"sec5_6_{duration_s:g}s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
