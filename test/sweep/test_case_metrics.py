"""A case's metrics: the true Polach peak and the notch demand it measures against, and a failing case's record."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from loco_sweep.case import demand_function, peak_function, run_case
from loco_core.params import CONFIG_DIR
from loco_core.polach import curves
from loco_core.scenario import load_scenario
from loco_core.signals import LEVEL_CODES
from loco_core.traction import tractive_effort
from loco_slip_control.reference import static_wheel_load

PARAMS = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml").parameters()


def test_the_peak_is_polachs_at_the_actual_load_and_speed():
    """The tabulated peak against PolachCurve.peak at random loads and speeds. 0.1 % of the peak moves a
    1.25 x peak crossing by far less than a 1 ms sample at the slip rates of an excursion (>= 0.01 / s)."""
    peaks = peak_function(PARAMS)
    by_level = curves(PARAMS)
    rng = np.random.default_rng(7)
    q0 = static_wheel_load(PARAMS)
    for name in PARAMS.level_names:
        loads = q0 * rng.uniform(0.5, 1.5, 12)
        speeds = rng.uniform(1.0, 30.0, 12)
        lam, mu = peaks(np.full(12, LEVEL_CODES[name]), loads, speeds)
        for i in range(12):
            lam_exact, mu_exact = by_level[name].peak(loads[i], speeds[i])
            assert lam[i] == pytest.approx(lam_exact, rel=1e-3), (name, loads[i], speeds[i])
            assert mu[i] == pytest.approx(mu_exact, rel=1e-3)
    lam, mu = peaks(np.array([LEVEL_CODES["unknown"]]), np.array([q0]), np.array([5.0]))
    assert np.isnan(lam[0]) and np.isnan(mu[0])


def test_the_demand_is_the_traction_curve_of_each_sample_notch():
    demand = demand_function(PARAMS)
    notch = np.array([0, 4, 8, 8, 2], dtype=float)
    v = np.array([3.0, 3.0, 3.0, 20.0, 10.0])
    expected = [float(tractive_effort(n, x, PARAMS.traction)) for n, x in zip(notch, v)]
    assert demand(notch, v) == pytest.approx(expected, rel=1e-15)
    assert expected[0] == 0.0 and expected[3] < expected[2]


def _text(**changes) -> str:
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data.update(duration_s=0.05, **changes)
    return yaml.safe_dump(data)


def test_a_case_that_raises_is_a_failed_record_not_an_exception(tmp_path):
    record = run_case(
        {
            "id": "bad",
            "scenario_text": _text(controller={"kind": "seed", "bogus_gain": 1.0}),
            "out": str(tmp_path),
            "keep_bag": False,
        }
    )
    assert record["status"] == "failed" and record["metrics"] is None
    assert record["error"].startswith("setup: ConfigError") and "bogus_gain" in record["error"]
    assert "\n" not in record["error"] and "Traceback" in record["traceback"]
    assert not list((tmp_path / "inflight").iterdir())  # its marker is gone


@pytest.mark.slow
def test_an_ok_case_keeps_its_bag_on_request(tmp_path):
    record = run_case({"id": "good", "scenario_text": _text(), "out": str(tmp_path), "keep_bag": True})
    assert record["status"] == "ok", record["error"]
    assert record["bag"] == str(tmp_path / "cases" / "good" / "bag")
    assert (tmp_path / "cases" / "good" / "bag" / "metadata.yaml").exists()
    assert set(record["timing"]) == {"setup_s", "loop_s", "metrics_s", "total_s"}


def test_a_window_ends_at_an_adhesion_rise_which_opens_none():
    """An excursion event's window closes at the next input change of any kind: the crossing just after a rise
    (a slip ratio beyond the new, higher curve's peak) is not the earlier event's suppression."""
    from loco_analysis.robustness import excursion_times

    t = np.arange(0, 6.0, 0.01)
    lam = np.zeros((t.size, 4))
    lam[(t >= 0.0) & (t < 0.5)] = 2.0  # the start's excursion: 0.5 s
    lam[(t >= 5.0) & (t < 5.03)] = 2.0  # a few periods just after the rise at 5.0 s
    limit = np.ones_like(lam)
    (window,) = excursion_times(t, lam, limit, [0.0], ends=[5.0])
    assert window["suppression_s"]["22"] == pytest.approx(0.5) and window["recovered"]["22"]
    (whole,) = excursion_times(t, lam, limit, [0.0])  # without the end: the late crossing counts
    assert whole["suppression_s"]["22"] == pytest.approx(5.03)
