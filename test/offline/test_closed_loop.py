"""The offline loop runs with the cyclic garbage collector paused (loco_core.realtime.collector_paused):
that is only sound while the loop makes no reference cycles, which these runs check, and the collector
must come back as it was, also when the run stops with an error."""

from __future__ import annotations

import dataclasses
import gc

import pytest

from loco_offline.closed_loop import OfflineLoop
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


@pytest.mark.parametrize("bad_notch", [9, 255])
def test_an_out_of_range_notch_from_the_pcc_side_never_raises_the_torque(scenario, bad_notch):
    """The offline loop hands the PCC side's notch to the controller as it is: one outside 0..8 holds
    the last valid notch (8 here), so the commands are those of the clean run, flagged."""
    from loco_core.signals import FAULT_INPUT_OUT_OF_RANGE

    clean = OfflineLoop(scenario).run()
    loop = OfflineLoop(scenario)
    valid_notch, window = loop.sim.notch, (0.1, 0.2)
    loop.sim.notch = lambda: bad_notch if window[0] <= loop.sim.time_s < window[1] else valid_notch()
    bad = loop.run()
    assert [n for _, n in bad.notches] == [8, bad_notch, 8]
    for got, ref, truth in zip(bad.commands, clean.commands, bad.truths):
        assert (got.torque_setpoint == ref.torque_setpoint).all()
        assert bool(got.fault_flags & FAULT_INPUT_OUT_OF_RANGE) == (window[0] <= truth.stamp_ns * 1e-9 < window[1])
