"""Fixtures for the node-graph tests: graph runs shared per module."""

from __future__ import annotations

import pytest

from graph_helpers import short_scenario


@pytest.fixture(
    scope="module",
    params=["none", "all", "all+recorder"],
    ids=["process_per_node", "composed", "composed_with_recorder"],
)
def lockstep_run(request, tmp_path_factory):
    """One lock-step graph run of sec5_6 cut to 0.5 s per composition (one process per node; sim,
    estimator and controller in one container; and the recorder with them): (scenario path, out
    dir, run summary)."""
    from loco_launch.graph import GraphConfig, run_graph

    base = tmp_path_factory.mktemp(f"lockstep_{request.param.replace('+', '_')}")
    scenario = short_scenario(base, 0.5)
    out = base / "run"
    summary = run_graph(GraphConfig(scenario=scenario, out=out, mode="lockstep", compose=request.param), timeout_s=120)
    return scenario, out, summary
