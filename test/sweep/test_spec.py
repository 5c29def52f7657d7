"""Sweep specs: expansion into cases (grid x paired draws, ids), and bad specs as one-line errors naming the key."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from loco_sweep.spec import case_id, label, load_spec, spec_from_mapping
from loco_core.errors import ConfigError
from loco_core.params import CONFIG_DIR
from loco_core.scenario import CONTROLLER_KINDS, load_scenario, scenario_from_text

SWEEPS = CONFIG_DIR / "sweeps"
BASE = {
    "name": "t",
    "base": "../scenarios/sec5_6.yaml",
    "set": {"duration_s": 4.0, "estimator": {"kind": "simplified", "model_error": 0.02}},  # as robustness.yaml
    "draws": 3,
    "seed": 5,
    "factors": {
        "controller": ["none", "seed"],
        "noise_scale": {"uniform": [0.5, 2.0]},
        "wheel_radius_error": {"uniform": [-0.01, 0.01]},
    },
}


def spec(**changes):
    data = copy.deepcopy(BASE)
    for key, value in changes.items():
        if value is None:
            data.pop(key, None)
        else:
            data[key] = value
    return spec_from_mapping(data, "t.yaml", SWEEPS)


def factors(**changes):
    f = copy.deepcopy(BASE["factors"])
    for key, value in changes.items():
        if value is None:
            f.pop(key)
        else:
            f[key] = value
    return spec(factors=f)


def test_grid_times_draws_and_every_controller_meets_the_same_draw():
    s = spec()
    assert len(s.cases) == 6
    assert [c.controller for c in s.cases] == ["none", "seed"] * 3
    for draw in range(3):
        a, b = s.cases[2 * draw], s.cases[2 * draw + 1]
        assert a.factors["noise_scale"] == b.factors["noise_scale"]
        assert a.factors["wheel_radius_error"] == b.factors["wheel_radius_error"]
    assert len({c.factors["noise_scale"] for c in s.cases}) == 3
    for c in s.cases:
        assert 0.5 <= c.factors["noise_scale"] <= 2.0
        assert len(c.factors["wheel_radius_error"]) == 4
        assert all(-0.01 <= e <= 0.01 for e in c.factors["wheel_radius_error"])


def test_a_factor_draws_from_its_own_stream():
    """Adding a factor leaves the other factors' draws as they were."""
    before = [c.factors["noise_scale"] for c in spec().cases]
    after = [c.factors["noise_scale"] for c in factors(seed={"integers": [0, 99]}).cases]
    assert before == after


def test_the_id_is_a_hash_of_the_scenario_without_its_name():
    s = spec()
    c = s.cases[0]
    assert c.id == case_id(c.scenario) and len({x.id for x in s.cases}) == len(s.cases)
    renamed = dict(c.scenario, name="other", description="other")
    assert case_id(renamed) == c.id
    assert case_id(dict(c.scenario, seed=c.scenario["seed"] + 1)) != c.id
    assert [x.id for x in spec().cases] == [x.id for x in s.cases]  # reproducible


def test_factors_land_in_the_scenario():
    s = factors(
        model_error=[0.0, 0.02],
        estimator=["full"],
        wagon_count=[3],
        wagon_mass_each_kg=[20000.0],
        notch=[5],
        adhesion=["low"],
        rail_angle_rad=[0.01],
        initial_velocity_mps=[3.0],
        wheel_radius_error=[0.004],
    )
    base = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")
    c = s.cases[3]  # draw 0, controller seed, model_error 0.02
    sc = scenario_from_text(c.text, "case")
    assert sc.controller == {"kind": "seed"} and sc.estimator == {"kind": "full", "model_error": 0.02}
    assert sc.wagon_count == 3 and sc.wagon_mass_each_kg == 20000.0
    assert sc.notch_schedule == ((0.0, 5),) and sc.adhesion_schedule == ((0.0, "low"),)
    assert sc.rail_angle_rad == 0.01 and sc.initial_velocity_mps == 3.0
    assert sc.wheel_radius_error == (0.004,) * 4
    scale = c.factors["noise_scale"]
    assert sc.noise.radar_speed_mps == pytest.approx(base.noise.radar_speed_mps * scale, rel=1e-5)
    assert sc.duration_s == 4.0 and sc.seed == base.seed


def test_random_sequences_respect_their_switches_and_dwell():
    seq = {
        "random_sequence": {
            "values": ["dry", "wet", "low", "very_low"],
            "first": ["dry"],
            "switches": [1, 3],
            "min_dwell_s": 0.9,
        }
    }
    s = spec(
        draws=40,
        factors={
            "adhesion": seq,
            "notch": {"random_sequence": {"values": [3, 8], "switches": [0, 2], "min_dwell_s": 1.0}},
        },
    )
    counts = set()
    for c in s.cases:
        schedule = c.scenario["adhesion"]
        times = [e["t"] for e in schedule]
        counts.add(len(schedule) - 1)
        assert schedule[0]["level"] == "dry" and 1 <= len(schedule) - 1 <= 3
        assert all(b - a >= 0.9 - 1e-3 for a, b in zip(times, times[1:]))
        assert times[-1] <= 4.0 - 0.9 + 1e-3
        assert all(a["level"] != b["level"] for a, b in zip(schedule, schedule[1:]))
        assert 1 <= len(c.scenario["notch"]) <= 3
    assert counts == {1, 2, 3}


def test_random_conditions_are_drawn_in_their_range_and_mix_with_named_levels():
    """`conditions: [low, high]`: each switch to a condition drawn in the range (4 digits) or, with `values`, to one
    of the values, each option as likely; never to the value before; `first` may be a range too."""
    seq = {
        "random_sequence": {
            "conditions": [-0.5, 3.5],
            "values": ["dry", "low"],
            "switches": [2, 3],
            "min_dwell_s": 0.9,
            "first": [{"uniform": [2.5, 3.0]}],
        }
    }
    s = spec(draws=60, factors={"adhesion": seq})
    kinds = {"level": 0, "condition": 0}
    for c in s.cases:
        schedule = c.scenario["adhesion"]
        assert 2.5 <= schedule[0]["condition"] <= 3.0
        for entry in schedule[1:]:
            (kind,) = set(entry) - {"t"}
            kinds[kind] += 1
            if kind == "condition":
                value = entry["condition"]
                assert -0.5 <= value <= 3.5 and value == float(f"{value:.4g}") and isinstance(value, float)
            else:
                assert entry["level"] in ("dry", "low")
        values = [entry.get("level", entry.get("condition")) for entry in schedule]
        assert all(a != b for a, b in zip(values, values[1:]))
        scenario = scenario_from_text(c.text, c.id)
        assert scenario.adhesion_at(0.0).name.startswith("condition ")
    assert min(kinds.values()) > 0.3 * sum(kinds.values())  # 2 of 3 options named, or 1 of 2 after one
    only = spec(
        draws=5,
        factors={"adhesion": {"random_sequence": {"conditions": [0.5, 1.5], "switches": [1, 1], "min_dwell_s": 1.0}}},
    )
    for c in only.cases:
        assert all(0.5 <= e["condition"] <= 1.5 for e in c.scenario["adhesion"]) and len(c.scenario["adhesion"]) == 2


def test_named_only_random_sequences_draw_as_before():
    """The same draws (and case ids) as before conditions existed: the shipped sweeps' cases keep their ids."""
    seq = {
        "random_sequence": {
            "values": ["dry", "wet", "low"],
            "first": ["dry", "wet"],
            "switches": [1, 2],
            "min_dwell_s": 1.0,
        }
    }
    s = spec(draws=2, seed=13, factors={"adhesion": seq})
    assert [label(c.factors["adhesion"]) for c in s.cases] == ["dry@0 wet@1.29 dry@2.619", "dry@0 wet@2.424"]
    assert [c.id for c in s.cases] == ["88ea93ebfe0e4b6e", "3ac17f5d71519bf2"]


def test_adhesion_grid_values_are_levels_conditions_or_polach_parameters():
    polach = {"k_A": 1.0, "k_S": 1.0, "mu_0": 0.65, "B": 0.6}
    s = spec(
        draws=1,
        factors={
            "adhesion": [
                "wet",
                1.5,
                2,
                {"polach": polach},
                {"condition": -0.25},
                [{"t": 0.0, "level": "dry"}, {"t": 1.0, "condition": 0.5}, {"t": 2.0, "polach": polach}],
            ]
        },
    )
    schedules = [c.scenario["adhesion"] for c in s.cases]
    assert schedules[:5] == [
        [{"t": 0.0, "level": "wet"}],
        [{"t": 0.0, "condition": 1.5}],
        [{"t": 0.0, "condition": 2.0}],
        [{"t": 0.0, "polach": polach}],
        [{"t": 0.0, "condition": -0.25}],
    ]
    assert [label(c.factors["adhesion"]) for c in s.cases][-1] == "dry@0 0.5@1 polach(k_A=1,k_S=1,mu_0=0.65,B=0.6)@2"
    scenarios = [scenario_from_text(c.text, c.id) for c in s.cases]
    assert scenarios[2].adhesion_at(0.0) is scenarios[2].named_levels()[2]  # condition 2 is wet itself
    assert scenarios[5].adhesion_at(2.5).mu_0 == 0.65 and scenarios[5].adhesion_at(1.0).name == "condition 0.5"


def test_a_conditions_case_measures_against_its_true_peaks():
    """case.true_adhesion: per period the Polach parameters of the schedule; adhesion_peak_function: their peaks,
    against PolachCurve.peak of the interpolated level (the truth's code would give the nearest level's)."""
    from loco_sweep.case import adhesion_peak_function, true_adhesion
    from loco_core.polach import PolachCurve

    s = spec(
        draws=1,
        factors={
            "adhesion": [[{"t": 0.0, "level": "wet"}, {"t": 1.0, "condition": 1.5}, {"t": 2.5, "condition": 0.7}]]
        },
    )
    scenario = scenario_from_text(s.cases[0].text, "case")
    params = scenario.parameters()
    index, levels = true_adhesion(scenario, params, scenario.periods)
    assert [lv.name for lv in levels] == ["wet", "condition 1.5", "condition 0.7"]
    assert index[999] == 0 and index[1000] == 1 and index[2499] == 1 and index[2500] == 2 and index[-1] == 2
    peaks = adhesion_peak_function(params, levels)
    q0 = params.masses.locomotive * params.environment.g / 8.0
    loads, speeds = q0 * np.array([0.8, 1.0, 1.2]), np.array([2.0, 5.0, 11.0])
    for i, level in enumerate(levels):
        lam, mu = peaks(np.full(3, i), loads, speeds)
        for k in range(3):
            lam_exact, mu_exact = PolachCurve(params.polach, level).peak(loads[k], speeds[k])
            assert mu[k] == pytest.approx(mu_exact, rel=1e-3) and lam[k] == pytest.approx(lam_exact, rel=1e-3)
    lam, mu = peaks(np.array([3]), loads[:1], speeds[:1])
    assert np.isnan(lam[0]) and np.isnan(mu[0])


def test_the_shipped_sweeps_expand():
    smoke = load_spec(SWEEPS / "smoke.yaml")
    robustness = load_spec(SWEEPS / "robustness.yaml")
    assert len(smoke.cases) <= len(CONTROLLER_KINDS)  # one short case per kind
    assert len(robustness.cases) >= 300
    kinds = set(CONTROLLER_KINDS)  # every kind, in both
    assert {c.controller for c in smoke.cases} == kinds and {c.controller for c in robustness.cases} == kinds
    for c in robustness.cases[:10]:
        scenario_from_text(c.text, c.id)


@pytest.mark.parametrize(
    "change, key",
    [
        ({"factor": {}}, "t.yaml: unknown key 'factor' (expected one of: base, description"),
        ({"factors": None}, "t.yaml: missing key 'factors' (required: base, factors, name)"),
        ({"base": None}, "t.yaml: missing key 'base'"),
        ({"name": None}, "t.yaml: missing key 'name'"),
        ({"base": 3}, "t.yaml: base: expected a scenario file name"),
        ({"name": "a b"}, "name: expected letters"),
        ({"base": "../scenarios/nope.yaml"}, "base: scenario file not found"),
        ({"set": {"duration_s": -1}}, "duration_s: must be > 0"),
        ({"set": {"colour": 1}}, "t.yaml: set: unknown scenario key 'colour' (expected one of: adhesion,"),
        ({"draws": 0}, "draws: must be >= 1"),
        ({"keep_bags": "yes"}, "keep_bags: expected true or false"),
        ({"factors": {"controller": ["seed"]}}, "draws: 3 draws but no random factor"),
        ({"factors": {"noise": [1.0]}}, "factors.noise: unknown factor"),
        ({"factors": {"controller": ["seed", "pid"]}}, "factors.controller[1]: expected a controller kind"),
        ({"factors": {"controller": ["pid"]}}, "or a controller mapping with one, got 'pid'"),
        ({"factors": {"controller": []}}, "factors.controller: expected a non-empty list"),
        ({"factors": {"controller": "seed"}}, "factors.controller: expected a list (grid) or a one-key mapping"),
        (
            {"factors": {"controller": {"uniform": [0, 1]}}},
            "factors.controller.uniform: not a distribution for controller",
        ),
        ({"factors": {"noise_scale": {"uniform": [2.0, 1.0]}}}, "factors.noise_scale.uniform: low must be <= high"),
        ({"factors": {"noise_scale": {"uniform": [-1.0, 1.0]}}}, "factors.noise_scale.uniform[0]: must be >= 0"),
        ({"factors": {"noise_scale": {"normal": [0, 1]}}}, "factors.noise_scale.normal: not a distribution"),
        (
            {"factors": {"noise_scale": {"uniform": [0, 1], "choice": [1]}}},
            "factors.noise_scale: a random factor is one of",
        ),
        (
            {"factors": {"wheel_radius_error": {"uniform": [-0.2, 0.01]}}},
            "factors.wheel_radius_error.uniform[0][0]: must be >= -0.1",
        ),
        (
            {"factors": {"wheel_radius_error": [[0.01, 0.0]]}},
            "factors.wheel_radius_error[0]: expected one fraction or 4",
        ),
        (
            {"factors": {"adhesion": [[{"t": 0, "level": "dry"}, {"t": 1, "level": "ice"}]]}},
            "factors.adhesion[0][1].level: unknown adhesion level 'ice'",
        ),
        ({"factors": {"notch": [9]}}, "factors.notch[0]: must be <= 8"),
        (
            {
                "factors": {
                    "adhesion": {"random_sequence": {"values": ["dry", "low"], "switches": [1, 5], "min_dwell_s": 1.0}}
                }
            },
            "factors.adhesion.random_sequence.min_dwell_s: 5 switches at least 1 s apart do not fit",
        ),
        (
            {"factors": {"adhesion": {"random_sequence": {"values": ["dry"], "switches": [1, 1], "min_dwell_s": 1.0}}}},
            "factors.adhesion.random_sequence.values: expected at least two different values",
        ),
        (
            {"factors": {"adhesion": {"random_sequence": {"values": ["dry", "low"], "min_dwell_s": 1.0}}}},
            "t.yaml: factors.adhesion.random_sequence: missing key 'switches' (required: min_dwell_s, switches)",
        ),
        (
            {
                "factors": {
                    "adhesion": {
                        "random_sequence": {
                            "values": ["dry", "low"],
                            "switches": [1, 1],
                            "min_dwell_s": 1.0,
                            "last": ["dry"],
                        }
                    }
                }
            },
            "t.yaml: factors.adhesion.random_sequence: unknown key 'last' (expected one of: conditions, first, "
            "min_dwell_s,",
        ),
        (
            {"factors": {"adhesion": [[{"t": 0}]]}},
            "t.yaml: factors.adhesion[0][0]: expected one of level, condition, polach, got neither",
        ),
        (
            {"factors": {"notch": {"choice": [[{"t": 0, "notch": 3, "ramp": 1}]]}}},
            "t.yaml: factors.notch.choice[0][0]: unknown key 'ramp' (expected one of: notch, t)",
        ),
        (
            {"factors": {"adhesion": [4.5]}},
            "t.yaml: factors.adhesion[0]: must be within [-0.5, 4] (0, 1, 2, 3 are very_low,",
        ),
        (
            {"factors": {"adhesion": [{"polach": {"k_A": 1.0, "k_S": 1.0, "mu_0": 2.0, "B": 0.6}}]}},
            "t.yaml: factors.adhesion[0].polach.mu_0: must be within [0.005, 1] (a wheel-rail friction coefficient), "
            "got 2",
        ),
        (
            {"factors": {"adhesion": [{"level": "dry", "condition": 3.0}]}},
            "t.yaml: factors.adhesion[0]: expected one of level, condition, polach, got 'level' and 'condition'",
        ),
        (
            {"factors": {"adhesion": [{"friction": 0.3}]}},
            "t.yaml: factors.adhesion[0]: unknown key 'friction' (expected",
        ),
        (
            {"factors": {"adhesion": [[{"t": 0, "condition": -1.0}]]}},
            "t.yaml: factors.adhesion[0][0].condition: must be within [-0.5, 4]",
        ),
        (
            {
                "factors": {
                    "adhesion": {"random_sequence": {"conditions": [0.0, 5.0], "switches": [1, 1], "min_dwell_s": 1.0}}
                }
            },
            "t.yaml: factors.adhesion.random_sequence.conditions[1]: must be within [-0.5, 4] (0, 1, 2, 3 are "
            "very_low,",
        ),
        (
            {
                "factors": {
                    "adhesion": {"random_sequence": {"conditions": [2.0, 1.0], "switches": [1, 1], "min_dwell_s": 1.0}}
                }
            },
            "t.yaml: factors.adhesion.random_sequence.conditions: low must be <= high, got [2.0, 1.0]",
        ),
        (
            {
                "factors": {
                    "adhesion": {"random_sequence": {"conditions": [1.0, 1.0], "switches": [1, 1], "min_dwell_s": 1.0}}
                }
            },
            "t.yaml: factors.adhesion.random_sequence.conditions: expected at least two different values or a range",
        ),
        (
            {"factors": {"adhesion": {"random_sequence": {"conditions": 1.5, "switches": [1, 1], "min_dwell_s": 1.0}}}},
            "t.yaml: factors.adhesion.random_sequence.conditions: expected [low, high], got 1.5",
        ),
        (
            {"factors": {"adhesion": {"random_sequence": {"switches": [1, 1], "min_dwell_s": 1.0}}}},
            "t.yaml: factors.adhesion.random_sequence: missing key 'values' or 'conditions' (at least one)",
        ),
        (
            {
                "factors": {
                    "adhesion": {
                        "random_sequence": {
                            "values": ["dry", {"uniform": [0, 1], "x": 1}],
                            "switches": [1, 1],
                            "min_dwell_s": 1.0,
                        }
                    }
                }
            },
            "t.yaml: factors.adhesion.random_sequence.values[1]: unknown key 'x' (expected one of: uniform)",
        ),
        (
            {
                "factors": {
                    "adhesion": {
                        "random_sequence": {
                            "conditions": [0, 1],
                            "first": ["ice"],
                            "switches": [1, 1],
                            "min_dwell_s": 1.0,
                        }
                    }
                }
            },
            "t.yaml: factors.adhesion.random_sequence.first[0]: unknown adhesion level 'ice'",
        ),
        (
            {
                "factors": {
                    "notch": {
                        "random_sequence": {
                            "conditions": [0, 1],
                            "values": [3, 8],
                            "switches": [1, 1],
                            "min_dwell_s": 1.0,
                        }
                    }
                }
            },
            "t.yaml: factors.notch.random_sequence: unknown key 'conditions' (expected one of: first, min_dwell_s",
        ),
        ({"draws": 1, "factors": {"controller": ["seed", "seed"]}}, "factors: cases 0 and 1 are the same scenario"),
        (
            {"draws": 1, "factors": {"adhesion": [[{"t": 1.0, "level": "dry"}]]}},
            "case 0 (adhesion=dry@1): adhesion: times must start at 0",
        ),
    ],
)
def test_bad_specs_are_one_line_errors_naming_the_key(change, key):
    with pytest.raises(ConfigError) as error:
        spec(**change)
    message = str(error.value)
    assert key in message, message
    assert "\n" not in message


def test_a_base_without_a_scenario_key_names_the_key_and_the_base(tmp_path):
    base = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    del base["pcc_rate_hz"]
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(base))
    data = {**copy.deepcopy(BASE), "base": "base.yaml"}
    with pytest.raises(ConfigError) as error:
        spec_from_mapping(data, "t.yaml", tmp_path)
    assert str(error.value).startswith("t.yaml: base base.yaml: missing scenario key 'pcc_rate_hz' (required: ")
    data["set"] = {"pcc_rate_hz": 1000.0, "duration_s": 1.0}  # `set` may supply it
    assert len(spec_from_mapping(data, "t.yaml", tmp_path).cases) == 6


def test_no_message_names_a_missing_key_as_if_it_were_there():
    """`x.yaml.base: missing key` reads as if base existed: every missing or unknown key is named after the
    mapping it is missing from (or not expected in)."""
    for change in ({"base": None}, {"factors": None}, {"bogus": 1}, {"set": {"bogus": 1}}):
        with pytest.raises(ConfigError) as error:
            spec(**change)
        assert ".base:" not in str(error.value) and ".factors:" not in str(error.value)
        assert ".bogus:" not in str(error.value) and "'" in str(error.value)


def test_a_spec_that_is_not_yaml(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML"):
        load_spec(path)


def test_case_files_are_scenario_files(tmp_path):
    for c in spec().cases:
        path = tmp_path / f"{c.id}.yaml"
        path.write_text(c.text)
        assert yaml.safe_load(path.read_text()) == dict(c.scenario)
        load_scenario(path)
