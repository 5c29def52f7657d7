"""The offline loop runs with the cyclic garbage collector paused (loco_core.realtime.collector_paused):
that is only sound while the loop makes no reference cycles, which these runs check, and the collector
must come back as it was, also when the run stops with an error."""

from __future__ import annotations

import dataclasses
import gc

import pytest

from loco_cli.closed_loop import OfflineLoop
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario
from loco_sim.faults import SensorFault

SHORT_S = 0.3


@pytest.fixture(scope="module")
def scenario():
    """sec5_6 (estimator, seed controller, noise, radar) cut short."""
    return dataclasses.replace(load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml"), duration_s=SHORT_S)


@pytest.mark.parametrize("fault", [SensorFault(), SensorFault("motor_nan", 0.1, 0.2)], ids=["clean", "motor_nan"])
def test_the_loop_leaves_no_reference_cycles(scenario, fault):
    loop = OfflineLoop(scenario, fault=fault)
    gc.collect()
    recording = loop.run()
    assert len(recording.truths) == scenario.periods
    assert gc.collect() == 0, "the offline loop made reference cycles: collector_paused() would leak them"


@pytest.mark.parametrize("enabled", [True, False])
def test_the_collector_comes_back_as_it_was(scenario, enabled):
    loop = OfflineLoop(scenario)
    seen = []
    (gc.enable if enabled else gc.disable)()
    try:
        loop.run(progress=lambda period, total: seen.append(gc.isenabled()))
        assert gc.isenabled() is enabled
    finally:
        gc.enable()
    assert seen and not any(seen)


def test_the_collector_comes_back_after_an_error(scenario):
    def fail(period, total):
        raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        OfflineLoop(scenario).run(progress=fail)
    assert gc.isenabled()
