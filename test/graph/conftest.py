"""Fixtures for the node-graph tests: short scenarios written to tmp dirs, graph runs shared per module."""

from __future__ import annotations

from pathlib import Path

import pytest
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


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """One lock-step graph run of sec5_6 cut to 0.5 s: (scenario path, out dir, run summary)."""
    from loco_cli.graph import GraphConfig, run_graph

    base = tmp_path_factory.mktemp("lockstep")
    scenario = short_scenario(base, 0.5)
    out = base / "run"
    summary = run_graph(GraphConfig(scenario=scenario, out=out, mode="lockstep"), timeout_s=120)
    return scenario, out, summary
