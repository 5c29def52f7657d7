"""Scenario files: the shipped ones load; bad ones give one line naming the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from loco_core.errors import ConfigError
from loco_core.params import CONFIG_DIR, AdhesionLevel, interpolated_level
from loco_core.polach import PolachCurve
from loco_core.scenario import (
    MAX_PERIODS,
    MAX_TRAILING_MASS_KG,
    PCC_RATE_RANGE_HZ,
    load_scenario,
    nearest_level_name,
    scenario_from_text,
)
from loco_core.signals import LEVEL_CODES
from loco_core.traction import torque_setpoint
from loco_sim.simulator import Simulator

SCENARIOS = sorted((CONFIG_DIR / "scenarios").glob("*.yaml"))


def test_the_seeds_three_scenarios_ship():
    assert {p.stem for p in SCENARIOS} >= {"sec3_8", "sec4_8", "sec5_6"}


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    s = load_scenario(path)
    assert s.periods == round(s.duration_s * s.pcc_rate_hz)
    s.parameters()


def test_sec5_6_schedule_is_the_seeds():
    s = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")
    assert [s.level_at(t) for t in (0.0, 2.99, 3.0, 6.0, 13.99, 14.0, 19.9)] == [
        "wet",
        "wet",
        "dry",
        "low",
        "low",
        "very_low",
        "very_low",
    ]
    assert s.notch_at(10.0) == 8
    assert s.controller["reference_scale"] == {"very_low": 1.15}


def _bad(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.pop("duration_s"), r": missing key 'duration_s' \(required: "),
        (lambda d: d.update(durration_s=1.0), r"durration_s: unknown key"),
        (lambda d: d.update(duration_s=-1.0), r"duration_s: must be > 0 s"),
        (lambda d: d.update(pcc_rate_hz="fast"), r"pcc_rate_hz: expected a number"),
        (
            lambda d: d["adhesion"].append({"t": 15.0, "level": "icy"}),
            r"adhesion\[4\]\.level: unknown adhesion level 'icy'",
        ),
        (lambda d: d["notch"].append({"t": 1.0, "notch": 9}), r"notch\[1\]\.notch: must be <= 8"),
        (
            lambda d: d["adhesion"].insert(0, {"t": 5.0, "level": "dry"}),
            r"adhesion: times must start at 0 and increase",
        ),
        (lambda d: d["noise"].update(radar_speed_mps=-0.1), r"noise\.radar_speed_mps: must be >= 0"),
        (lambda d: d["noise"].update(lidar=0.1), r"noise\.lidar: unknown key"),
        (lambda d: d.update(controller={"kind": "fuzzy"}), r"controller\.kind: unknown kind 'fuzzy'"),
        (lambda d: d.update(radar_rate_hz=2000.0), r"radar_rate_hz: must be within \[10, 1000\] Hz"),
        # bad input: values beyond the documented physical and computational bounds (docs/simulator.md)
        (lambda d: d.update(pcc_rate_hz=1e9), r"pcc_rate_hz: must be within \[200, 10000\] Hz .*, got 1e\+09$"),
        (lambda d: d.update(pcc_rate_hz="1e9"), r"pcc_rate_hz: must be within \[200, 10000\] Hz"),
        (lambda d: d.update(pcc_rate_hz=150.0), r"pcc_rate_hz: must be within \[200, 10000\] Hz .*, got 150$"),
        (lambda d: d.update(pcc_rate_hz=float("nan")), r"pcc_rate_hz: must be finite"),
        (
            lambda d: d.update(duration_s=1e9),
            r"duration_s: must be within \[0\.001, 86400\] s at pcc_rate_hz 1000 "
            r"\(at most 86400000 PCC periods, a day at 1 kHz: a bag of 160 GB\), got 1e\+09$",
        ),
        (
            lambda d: d.update(duration_s=9000.0, pcc_rate_hz=10_000.0, radar_rate_hz=100.0),
            r"duration_s: must be within \[0\.0001, 8640\] s at pcc_rate_hz 10000",
        ),
        (
            lambda d: d.update(duration_s=1e-5),
            r"duration_s: must be within \[0\.001, 86400\] s .*at least one PCC period",
        ),
        (lambda d: d.update(duration_s=float("inf")), r"duration_s: must be finite"),
        (lambda d: d.update(duration_s=10**400), r"duration_s: must be finite, got a 401-digit number"),
        (
            lambda d: d.update(wagons={"count": 1000000, "mass_each_kg": 1e9}),
            r"wagons\.count: must be within \[1, 400\]",
        ),
        (
            lambda d: d.update(wagons={"count": 10, "mass_each_kg": 1e9}),
            r"wagons\.mass_each_kg: must be within \[10000, 160000\] kg",
        ),
        (lambda d: d.update(wagons={"count": 1, "mass_each_kg": 500.0}), r"wagons\.mass_each_kg: must be within"),
        (lambda d: d.update(wagons={"count": 0, "mass_each_kg": 15e3}), r"wagons\.count: must be within \[1, 400\]"),
        (lambda d: d.update(wagons={"count": 2.5, "mass_each_kg": 15e3}), r"wagons\.count: expected a whole number"),
        (
            lambda d: d.update(wagons={"count": 400, "mass_each_kg": 150e3}),
            r"wagons: count x mass_each_kg must be within \[10000, 4\.5e\+07\] kg .*got 400 x 150000 = 6e\+07 kg",
        ),
        (lambda d: d.update(substeps=1000), r"substeps: must be within \[1, 100\]"),
        (lambda d: d.update(substeps=0), r"substeps: must be within \[1, 100\]"),
        (lambda d: d.update(initial_velocity_mps=1e9), r"initial_velocity_mps: must be within \[0, 40\] m/s"),
        (lambda d: d.update(initial_velocity_mps=-1.0), r"initial_velocity_mps: must be within \[0, 40\] m/s"),
        (lambda d: d.update(radar_rate_hz=1e-320), r"radar_rate_hz: must be within \[10, 1000\] Hz"),
        (lambda d: d.update(seed=-1), r"seed: must be within \[0, 4294967295\]"),
        (lambda d: d.update(seed=2**64), r"seed: must be within \[0, 4294967295\]"),
        (lambda d: d["noise"].update(pitch_rad=float("nan")), r"noise\.pitch_rad: must be finite"),
        (lambda d: d["noise"].update(pitch_rad=float("-inf")), r"noise\.pitch_rad: must be finite"),
        (lambda d: d.update(rail_angle_rad=float("inf")), r"rail_angle_rad: must be finite"),
        (lambda d: d["notch"][0].update(t=float("nan")), r"notch\[0\]\.t: must be finite"),
        (lambda d: d.update({3: "x"}), r"bad\.yaml\.3: unknown key"),
    ],
)
def test_bad_scenarios_give_one_line_naming_the_key(tmp_path, edit, match):
    path = _bad(tmp_path, edit)
    with pytest.raises(ConfigError, match=match) as info:
        load_scenario(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(
    "changes",
    [
        {
            "pcc_rate_hz": 500.0,
            "duration_s": 172_800.0,
            "wagons": {"count": 300, "mass_each_kg": 150e3},
            "seed": 2**32 - 1,
        },
        {
            "pcc_rate_hz": 10_000.0,
            "duration_s": 8640.0,
            "substeps": 100,
            "radar_rate_hz": 10.0,
            "initial_velocity_mps": 40.0,
            "wagons": {"count": 1, "mass_each_kg": 10e3},
            "seed": 0,
        },
        {"pcc_rate_hz": 1000.0, "duration_s": 0.001, "wagons": {"count": 400, "mass_each_kg": 112.5e3}},
    ],
)
def test_the_bounds_themselves_are_accepted(tmp_path, changes):
    scenario = load_scenario(_bad(tmp_path, lambda d: d.update(changes)))
    assert 1 <= scenario.periods <= MAX_PERIODS
    assert scenario.wagon_count * scenario.wagon_mass_each_kg <= MAX_TRAILING_MASS_KG


@pytest.mark.parametrize("rate", [*PCC_RATE_RANGE_HZ, 500.0, 1000.0])
def test_the_estimators_discretise_at_both_pcc_rate_bounds(rate):
    """The discrete Kalman gains exist at 200 Hz and 10 kHz; from 500 Hz on they stay within 10 % of the
    Kalman-Bucy gain times dt (6.9 % at 500 Hz, 0.4 % at 10 kHz; 16 % at 200 Hz, where the loop is degraded)."""
    from loco_core.params import load_parameters
    from loco_estimator.full import FullEstimator
    from loco_estimator.kalman import continuous_gain
    from loco_estimator.simplified import SimplifiedEstimator

    params, dt = load_parameters(), 1.0 / rate
    for kind in (SimplifiedEstimator, FullEstimator):
        estimator = kind(params, dt)
        model = estimator.model
        continuous, _ = continuous_gain(model.A, model.C, model.Q, model.R)
        K = estimator.kalman.K
        assert np.isfinite(K).all()
        if rate >= 500.0:
            assert np.linalg.norm(K / dt - continuous) <= 0.1 * np.linalg.norm(continuous), kind.__name__


def test_a_rate_where_the_full_estimator_has_no_gain_is_one_line():
    import dataclasses

    from loco_core.errors import ConfigError
    from loco_estimator.factory import build_estimators

    scenario = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")
    scenario = dataclasses.replace(scenario, pcc_rate_hz=250.0, estimator={**scenario.estimator, "kind": "full"})
    with pytest.raises(
        ConfigError,
        match=r"estimator.kind full: its discrete Kalman gain does not exist at "
        r"pcc_rate_hz 250",
    ) as error:
        build_estimators(scenario, scenario.parameters())
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    "estimator, words",
    [
        (
            {"kind": "simplified", "model_error": 0.02, "model_error_signs": "negative"},
            "must be one of positive, random",
        ),
        ({"kind": "simplified", "model_error_sign": "positive"}, "estimator.model_error_sign: unknown key"),
        ({"kind": "simplified", "model_error": 1.5}, "estimator.model_error: must be in [0, 1)"),
    ],
)
def test_a_bad_model_error_is_one_line(estimator, words):
    import dataclasses

    from loco_estimator.factory import build_estimators

    scenario = dataclasses.replace(load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml"), estimator=estimator)
    with pytest.raises(ConfigError) as error:
        build_estimators(scenario, scenario.parameters())
    assert words in str(error.value) and "\n" not in str(error.value)


@pytest.mark.parametrize(
    "changes",
    [
        {"pcc_rate_hz": 500.0, "wagon_count": 400, "wagon_mass_each_kg": 112.5e3},  # the heaviest train
        {
            "pcc_rate_hz": 10_000.0,
            "substeps": 100,
            "wagon_count": 1,
            "wagon_mass_each_kg": 10e3,
            "initial_velocity_mps": 40.0,
            "radar_rate_hz": 10.0,
        },  # the fastest, lightest
    ],
)
def test_the_simulator_runs_at_the_corners_of_the_bounds(changes):
    """Full notch on dry rail for 50 periods: the state stays finite and the speed physical (the heaviest
    train on the 1 degree grade cannot speed up; the light one at 40 m/s keeps its speed within 1 %)."""
    import dataclasses

    from loco_sim.simulator import Simulator

    base = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")
    scenario = dataclasses.replace(base, duration_s=50 / changes["pcc_rate_hz"], **changes)
    sim = Simulator(scenario)
    start = sim.truth().velocity
    while not sim.finished:
        sim.measure()
        sim.step(np.full(4, 1e4))
    end = sim.truth().velocity
    assert np.isfinite(sim.state).all()
    assert end <= start if scenario.wagon_count > 1 else end == pytest.approx(start, rel=0.01)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_scenario(tmp_path / "nope.yaml")


@pytest.mark.parametrize(
    "content, match",
    [
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", r"not a UTF-8 text file \(byte 0x89 at offset 0\)"),
        (b"\x7fELF\x02\x01\x01\x00", r"not valid YAML: character U\+007F at offset 0"),
        (bytes(range(256)), r"not a UTF-8 text file \(byte 0x80 at offset 128\)"),
        (b"", r"expected a mapping at the top level"),
    ],
)
def test_binary_scenario_files_give_one_line_naming_the_file(tmp_path, content, match):
    path = tmp_path / "scenario.yaml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=match) as info:
        load_scenario(path)
    assert "\n" not in str(info.value) and str(info.value).startswith(f"{path}: ")


def test_scenario_text_from_a_topic_is_checked_as_a_file():
    with pytest.raises(ConfigError, match=r"^bag x: not valid YAML: character U\+0000"):
        scenario_from_text("name: \x00", "bag x")
    text = (CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text().replace("pcc_rate_hz: 1000.0", "pcc_rate_hz: 1e9")
    with pytest.raises(ConfigError, match=r"^bag x: pcc_rate_hz: must be within \[200, 10000\] Hz"):
        scenario_from_text(text, "bag x")


# ------------------------------------------------------------------ adhesion beyond the four levels
POLACH = {"k_A": 1.0, "k_S": 1.0, "mu_0": 0.65, "B": 0.6}


def _adhesion(*entries):
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data["adhesion"] = list(entries)
    return scenario_from_text(yaml.safe_dump(data), "a.yaml")


def test_adhesion_entries_are_a_level_a_condition_or_polach_parameters():
    s = _adhesion(
        {"t": 0.0, "level": "wet"},
        {"t": 1.0, "condition": 1.5},
        {"t": 2.0, "condition": 3},
        {"t": 3.0, "polach": POLACH},
    )
    levels = s.named_levels()
    assert [s.level_at(t) for t in (0.0, 1.0, 2.0)] == ["wet", 1.5, 3.0]
    assert s.adhesion_at(0.5) is levels[2] and s.adhesion_at(2.5) is levels[3]  # condition 3 is dry itself
    assert s.adhesion_at(1.0) == interpolated_level(levels, 1.5) and s.adhesion_at(1.0).name == "condition 1.5"
    explicit = s.adhesion_at(3.0)
    assert (explicit.k_A, explicit.k_S, explicit.mu_0, explicit.B) == (1.0, 1.0, 0.65, 0.6)
    assert explicit.name == "polach(k_A=1.0, k_S=1.0, mu_0=0.65, B=0.6)"
    assert s.adhesion_at(3.0, levels) == explicit and s.adhesion_at(0.0, levels) is levels[2]


def test_adhesion_drops_are_changes_to_a_lower_mu_0_of_any_kind():
    s = _adhesion(
        {"t": 0.0, "level": "dry"},
        {"t": 1.0, "condition": 2.5},
        {"t": 2.0, "level": "wet"},
        {"t": 3.0, "condition": 2.0},
        {"t": 4.0, "polach": POLACH},
        {"t": 5.0, "condition": -0.5},
        {"t": 6.0, "level": "low"},
    )
    assert s.adhesion_drops() == (1.0, 2.0, 5.0)  # wet -> condition 2 is no change; polach 0.65 a rise
    sec5_6 = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")
    assert sec5_6.adhesion_drops() == (6.0, 14.0)  # wet, dry at 3 s, low at 6 s, very_low at 14 s


def test_each_adhesion_value_is_reported_as_its_nearest_named_level():
    levels = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml").named_levels()
    nearest = [nearest_level_name(c, levels) for c in (-0.5, 0.0, 0.49, 0.5, 1.5, 2.49, 3.0, 4.0)]
    assert nearest == ["very_low", "very_low", "very_low", "low", "wet", "wet", "dry", "dry"]
    assert nearest_level_name("low", levels) == "low"
    by_mu_0 = [AdhesionLevel("x", k_A=1.0, k_S=1.0, mu_0=mu_0, B=0.6) for mu_0 in (0.01, 0.17, 0.19, 0.41, 0.9)]
    assert [nearest_level_name(level, levels) for level in by_mu_0] == ["very_low", "low", "wet", "wet", "dry"]


@pytest.mark.parametrize(
    "entry, match",
    [
        (
            {"t": 1.0, "condition": 4.5},
            r"a\.yaml: adhesion\[1\]\.condition: must be within \[-0\.5, 4\] \(0, 1, 2, 3 are "
            r"very_low, low, wet, dry; below: leaves, above: sand\), got 4\.5$",
        ),
        ({"t": 1.0, "condition": "wet"}, r"adhesion\[1\]\.condition: expected a number, got 'wet'"),
        ({"t": 1.0, "condition": float("nan")}, r"adhesion\[1\]\.condition: must be finite"),
        (
            {"t": 1.0, "level": "wet", "condition": 2.0},
            r"adhesion\[1\]: expected one of level, condition, polach besides t, got 'level' and 'condition'$",
        ),
        ({"t": 1.0}, r"adhesion\[1\]: expected one of level, condition, polach besides t, got neither$"),
        (
            {"t": 1.0, "friction": 0.3},
            r"adhesion\[1\]\.friction: unknown key \(expected one of: condition, level, polach, t\)",
        ),
        ({"condition": 1.0}, r"adhesion\[1\]: missing key 't'"),
        ({"t": 1.0, "polach": 0.3}, r"adhesion\[1\]\.polach: expected a mapping \{k_A, k_S, mu_0, B\}, got 0\.3"),
        ({"t": 1.0, "polach": {"k_A": 1.0, "k_S": 1.0, "mu_0": 0.3}}, r"adhesion\[1\]\.polach: missing key 'B'"),
        ({"t": 1.0, "polach": {**POLACH, "mu": 0.3}}, r"adhesion\[1\]\.polach\.mu: unknown key"),
        (
            {"t": 1.0, "polach": {**POLACH, "mu_0": 0.0}},
            r"adhesion\[1\]\.polach\.mu_0: must be within \[0\.005, 1\] \(a wheel-rail friction coefficient\), got 0$",
        ),
        (
            {"t": 1.0, "polach": {**POLACH, "k_A": 1.5}},
            r"adhesion\[1\]\.polach\.k_A: must be within \[0\.01, 1\] \(a reduction of Kalker's creep stiffness\), "
            r"got 1\.5$",
        ),
        ({"t": 1.0, "polach": {**POLACH, "B": -0.1}}, r"adhesion\[1\]\.polach\.B: must be within \[0, 10\] s/m"),
        ({"t": 1.0, "polach": {**POLACH, "k_S": None}}, r"adhesion\[1\]\.polach\.k_S: expected a number, got None"),
    ],
)
def test_bad_adhesion_entries_give_one_line_naming_the_key(entry, match):
    with pytest.raises(ConfigError, match=match) as info:
        _adhesion({"t": 0.0, "level": "dry"}, entry)
    assert "\n" not in str(info.value)


def _max_adhesion(sim: Simulator) -> tuple[float, float, float, int]:
    """Open loop at notch 8 (the wheels slip through the peak): the largest true mu over the run, the Polach peak
    of the scenario's adhesion at that sample's load and speed, its largest slip ratio, and the truth's level code."""
    p = sim.params
    best, codes, slip = (0.0, 1.0, 0.0), set(), 0.0
    while not sim.finished:
        m, truth = sim.measure(), sim.truth()
        a = int(np.argmax(truth.adhesion_coefficient))
        if truth.adhesion_coefficient[a] > best[0]:
            best = (float(truth.adhesion_coefficient[a]), 0.5 * float(truth.normal_force[a]), float(truth.velocity))
        slip, codes = max(slip, float(truth.slip_ratio.max())), codes | {truth.adhesion_level}
        sim.step(torque_setpoint(sim.notch(), m.motor_velocity, p.traction, p.geometry))
    (code,) = codes
    peak = PolachCurve(p.polach, sim.scenario.adhesion_at(0.0)).peak(best[1], best[2])[1]
    return best[0], peak, slip, code


def test_a_condition_between_two_levels_gives_a_peak_between_theirs(scenario_factory):
    """Low, condition 1.5 and wet, 1 s from 1.39 m/s at notch 8: each slips through its peak, and the largest mu
    of condition 1.5 is its own Polach peak (pseudo-static: within 0.1 %), between the levels' on either side."""
    results = {}
    for name, entry in (("low", {"level": "low"}), ("1.5", {"condition": 1.5}), ("wet", {"level": "wet"})):
        scenario = scenario_factory(
            duration_s=1.0, initial_velocity_mps=1.39, notch=[{"t": 0.0, "notch": 8}], adhesion=[{"t": 0.0, **entry}]
        )
        results[name] = _max_adhesion(Simulator(scenario))
    for mu, peak, slip, _ in results.values():
        assert mu == pytest.approx(peak, rel=1e-3) and slip > 0.5
    assert results["low"][0] < 0.7 * results["1.5"][0] and results["1.5"][0] < 0.7 * results["wet"][0]
    assert [r[3] for r in results.values()] == [LEVEL_CODES["low"], LEVEL_CODES["wet"], LEVEL_CODES["wet"]]


def test_the_simulator_switches_to_explicit_parameters_at_their_period(scenario_factory):
    scenario = scenario_factory(
        duration_s=0.01, adhesion=[{"t": 0.0, "condition": 0.25}, {"t": 0.005, "polach": POLACH}]
    )
    sim = Simulator(scenario)
    seen = []
    while not sim.finished:
        seen.append((sim.truth().adhesion_level, sim.environment().level))
        sim.step(np.zeros(4))
    assert seen[4] == (LEVEL_CODES["very_low"], 0.25) and seen[5][0] == LEVEL_CODES["dry"]
    assert sim.model.curve(seen[5][1]).mu_0 == 0.65 and sim.model.curve(0.25).mu_0 == pytest.approx(0.0375)
