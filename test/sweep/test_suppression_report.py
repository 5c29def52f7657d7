"""The suppression time in the report and the targets: per-axle breakdown, wear-effect bins, targets.

Synthetic records whose answers are known by construction; values on a binary grid where a sum or a
share is exact.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from loco_sweep import report, targets


def _event(suppression: dict[str, float], unrecovered: tuple[str, ...] = ()) -> dict:
    return {
        "t_s": 0.0,
        "kind": "notch_increase",
        "suppression_s": dict(suppression),
        "time_above_s": {a: v / 2 for a, v in suppression.items()},
        "recovered": {a: a not in unrecovered for a in suppression},
    }


def _record(
    events: list[dict],
    *,
    controller="seed",
    wear=(0.0, 0.0, 0.0, 0.0),
    slip=1.0,
    utilisation=0.98,
    velocity_error=0.01,
    status="ok",
) -> dict:
    worst = [max(e["suppression_s"].values()) for e in events]
    metrics = {
        "excursion_events": events,
        "max_suppression_s": max(worst, default=0.0),
        "max_excursion_time_s": max((max(e["time_above_s"].values()) for e in events), default=0.0),
        "unrecovered_excursions": sum(not all(e["recovered"].values()) for e in events),
        "max_slip_velocity_all_mps": slip,
        "adhesion_utilisation": utilisation,
        "impulse_share_of_possible": 0.9,
        "torsional_amplitude_mps": {"max_mps": dict.fromkeys("ab", 0.1)},
        "estimators": {
            "simplified": {
                "slip_ratio_max_abs_error": 0.01,
                "velocity_max_abs_error_mps": velocity_error,
                "adhesion_force_max_abs_error_outside_transients_N": 100.0,
            }
        },
    }
    return {
        "id": f"c{id(events)}",
        "status": status,
        "controller": controller if isinstance(controller, str) else controller["kind"],
        "factors": {"controller": controller, "adhesion": [{"t": 0.0, "level": "low"}]},
        "scenario": {"wheel_radius_error": list(wear), "adhesion": [{"t": 0.0, "level": "low"}]},
        "metrics": metrics if status == "ok" else None,
    }


def _axles(a11: float, a12: float = 0.0, a21: float = 0.0, a22: float = 0.0) -> dict[str, float]:
    return {"11": a11, "12": a12, "21": a21, "22": a22}


def test_per_axle_breakdown_counts_every_axle_and_the_worst_per_event():
    records = [
        _record([_event(_axles(0.0, 0.25, 0.0, 2.0), unrecovered=("22",)), _event(_axles(0.5, 0.0, 0.0, 0.0))]),
        _record([_event(_axles(1.0, 1.5)), _event(_axles(1.5)), _event(_axles(2.0, 0.0, 0.0, 0.125))]),
        _record([], status="failed"),
    ]
    b = report.per_axle_breakdown(records)
    assert set(b) == {"11", "12", "21", "22", "worst"}
    assert all(b[a]["events"] == 5 for a in b)
    a11 = b["11"]  # 0, 0.5, 1, 1.5, 2
    assert (a11["excursions"], a11["unrecovered"], a11["median"], a11["max"]) == (4, 0, 1.0, 2.0)
    assert a11["p90"] == pytest.approx(1.8, rel=1e-12)  # numpy's linear percentile: 1.5 + 0.6 x 0.5
    assert a11["share_within_1_s"] == 0.6 and a11["share_within_1.4_s"] == 0.6
    assert (b["12"]["excursions"], b["12"]["max"], b["12"]["share_within_1_s"]) == (2, 1.5, 0.8)
    assert b["21"]["excursions"] == 0 and b["21"]["max"] == 0.0 and b["21"]["share_within_1_s"] == 1.0
    assert (b["22"]["excursions"], b["22"]["unrecovered"], b["22"]["max"]) == (2, 1, 2.0)
    worst = b["worst"]  # per event: 2.0, 0.5, 1.5, 1.5, 2.0
    assert (worst["excursions"], worst["unrecovered"], worst["median"]) == (5, 1, 1.5)
    assert worst["share_within_1_s"] == 0.2 and worst["share_within_1.4_s"] == 0.2


def test_a_record_from_before_suppression_s_is_left_out_not_miscounted():
    old = _record([_event(_axles(9.0))])
    del old["metrics"]["max_suppression_s"]
    for e in old["metrics"]["excursion_events"]:
        del e["suppression_s"]
    b = report.per_axle_breakdown([old, _record([_event(_axles(0.5))])])
    assert b["11"]["events"] == 1 and b["11"]["max"] == 0.5
    assert report.per_axle_breakdown([old])["worst"] == {
        "events": 0,
        "excursions": 0,
        "unrecovered": 0,
        **report.suppression_summary([]),
    }


@pytest.mark.parametrize(
    "relative, expected",
    [(-0.0051, "smaller"), (-0.005, "within"), (0.0, "within"), (0.005, "within"), (0.0051, "larger")],
)
def test_the_wear_bins_are_half_a_percent_either_side(relative, expected):
    assert report.wear_bin(relative) == expected


def test_relative_wear_is_against_the_rear_and_the_rears_against_the_front_mean():
    rel = report.relative_wear([0.006, -0.006, 0.005, 0.0])
    assert rel == {"11": 0.006, "12": -0.006, "21": 0.005, "22": pytest.approx(-0.005 / 3, rel=1e-12)}
    assert report.relative_wear([0.0, 0.0, 0.0, 0.01]) == {"11": -0.01, "12": -0.01, "21": -0.01, "22": 0.01}
    assert report.radius_errors({}) == [0.0] * 4 and report.radius_errors({"wheel_radius_error": 0.01}) == [0.01] * 4


def test_the_wear_effect_bins_every_event_of_every_axle():
    records = [
        # 11 larger, 12 smaller, 21 on the bound (within), rear within
        _record(
            [_event(_axles(2.0, 0.25, 0.5, 0.0)), _event(_axles(1.0, 0.75, 0.0, 0.5))], wear=(0.006, -0.006, 0.005, 0.0)
        ),
        # the rear 1 % larger than the front ones, which are all smaller than it
        _record([_event(_axles(0.125, 0.125, 0.125, 1.5))], wear=(0.0, 0.0, 0.0, 0.01)),
    ]
    w = report.wear_effect(records)
    front, rear = w["front"], w["rear"]
    assert (front["larger"]["n"], front["larger"]["mean"], front["larger"]["share_within_1_s"]) == (2, 1.5, 0.5)
    assert front["smaller"]["n"] == 5 and front["smaller"]["mean"] == (0.25 + 0.75 + 3 * 0.125) / 5
    assert front["smaller"]["max"] == 0.75 and front["smaller"]["share_within_1_s"] == 1.0
    assert (front["within"]["n"], front["within"]["mean"]) == (2, 0.25)
    assert (rear["within"]["n"], rear["within"]["mean"], rear["within"]["max"]) == (2, 0.25, 0.5)
    assert (rear["larger"]["n"], rear["larger"]["mean"], rear["larger"]["share_within_1_s"]) == (1, 1.5, 0.0)
    assert rear["smaller"] == {**report.suppression_summary([]), "mean": None}


# ------------------------------------------------------------------ targets
def _results(tmp_path, records) -> str:
    path = tmp_path / "results.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return str(path)


def test_the_targets_judge_each_variant(tmp_path):
    good = [
        _record(
            [_event(_axles(0.5, 0.25)) for _ in range(4)],
            controller="robust",
            slip=1.5,
            utilisation=u,
            velocity_error=0.01,
        )
        for u in (0.97, 0.98, 0.99)
    ]
    # worst axle per event: 0.5, 1.25, 1.5, 0.0 -> 2 of 4 within 1.0 s, 3 of 4 within 1.4 s
    bad = [
        _record(
            [
                _event(_axles(0.5)),
                _event(_axles(0.0, 1.25)),
                _event(_axles(0.0, 0.0, 0.0, 1.5), ("22",)),
                _event(_axles(0.0)),
            ],
            controller={"kind": "seed", "reference_scale": {"very_low": 1.15}},
            slip=3.0,
            utilisation=0.96,
            velocity_error=0.02,
        ),
        _record(
            [_event(_axles(0.0))], controller={"kind": "seed", "reference_scale": {"very_low": 1.15}}, status="failed"
        ),
    ]
    result = subprocess.run(
        [sys.executable, "-m", "loco_sweep.targets", _results(tmp_path, good + bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    judged = lines[lines.index("") + 1 :]
    assert judged[0].startswith("| controller | every axle's suppression <= 1.0 s, share of events (>= 99 %) |")
    assert judged[2] == ("| robust | 100.0 % (met) | 100.0 % (met) | 1.50 m/s (met) | 0.980 (met) | 100.0 % (met) |")
    assert judged[3] == (
        '| seed {"reference_scale":{"very_low":1.15}} | 50.0 % (**missed**) | 75.0 % (**missed**) '
        "| 3.00 m/s (**missed**) | 0.960 (**missed**) | 0.0 % (**missed**) |"
    )
    robust_row = next(line for line in lines if line.startswith("| robust |"))
    assert "| 3 | 12 | 0.50 / 0.50 / 0.50 | 100.0 % | 100.0 % | 0 |" in robust_row
    seed_row = next(line for line in lines if line.startswith("| seed {"))
    p90 = f"{np.percentile([0.5, 1.25, 1.5, 0.0], 90):.2f}"
    assert f"| 2 | 4 | 0.88 / {p90} / 1.50 | 50.0 % | 75.0 % | 1 |" in seed_row and seed_row.endswith("| 1 |")


def test_targets_refuse_records_without_suppression_s(tmp_path):
    old = _record([_event(_axles(0.5))])
    del old["metrics"]["max_suppression_s"]
    result = subprocess.run(
        [sys.executable, "-m", "loco_sweep.targets", _results(tmp_path, [old])],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and result.stdout == ""
    assert "1 ok case(s) have no suppression_s (recorded by an older version)" in result.stderr
    assert result.stderr.count("\n") == 1


def test_worst_axle_events_pool_every_case():
    events = targets.worst_axle_events(
        [
            _record([_event(_axles(0.5, 1.0))])["metrics"],
            _record([_event(_axles(0.0, 0.0, 0.25)), _event(_axles(0.0))])["metrics"],
        ]
    )
    assert np.array_equal(events, [1.0, 0.25, 0.0])


@pytest.mark.parametrize(
    "entry, level",
    [
        ({"t": 0.0, "level": "wet"}, "wet"),
        ({"t": 0.0, "condition": 0.49}, "very_low"),
        ({"t": 0.0, "condition": 0.5}, "low"),
        ({"t": 0.0, "condition": 1.49}, "low"),
        ({"t": 0.0, "condition": 3.7}, "dry"),
        ({"t": 0.0, "condition": -0.5}, "very_low"),
        ({"t": 0.0, "polach": {"mu_0": 0.1}}, None),
    ],
)
def test_a_schedule_entry_counts_as_its_nearest_level(entry, level):
    assert report.schedule_level(entry) == level


def test_time_in_low_adhesion_counts_conditions_by_their_nearest_level():
    scenario = {
        "duration_s": 8.0,
        "adhesion": [
            {"t": 0.0, "level": "dry"},
            {"t": 1.0, "condition": 1.25},
            {"t": 3.0, "condition": 2.5},
            {"t": 4.0, "level": "very_low"},
            {"t": 6.5, "polach": {"mu_0": 0.05}},
        ],
    }
    record = {"factors": {"adhesion": scenario["adhesion"]}, "scenario": scenario}
    assert report._numeric_factors(record) == {"time in low or very_low adhesion (s)": 2.0 + 2.5}
