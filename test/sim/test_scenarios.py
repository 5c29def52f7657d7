"""Scenario files: the shipped ones load; bad ones give one line naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from loco_core.errors import ConfigError
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario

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
    assert [s.level_at(t) for t in (0.0, 2.99, 3.0, 6.0, 13.99, 14.0, 19.9)] == \
        ["wet", "wet", "dry", "low", "low", "very_low", "very_low"]
    assert s.notch_at(10.0) == 8
    assert s.controller["reference_scale"] == {"very_low": 1.15}


def _bad(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.pop("duration_s"), r"duration_s: missing key"),
    (lambda d: d.update(durration_s=1.0), r"durration_s: unknown key"),
    (lambda d: d.update(duration_s=-1.0), r"duration_s: must be > 0 s"),
    (lambda d: d.update(pcc_rate_hz="fast"), r"pcc_rate_hz: expected a number"),
    (lambda d: d["adhesion"].append({"t": 15.0, "level": "icy"}), r"adhesion\[4\]\.level: unknown adhesion level 'icy'"),
    (lambda d: d["notch"].append({"t": 1.0, "notch": 9}), r"notch\[1\]\.notch: must be <= 8"),
    (lambda d: d["adhesion"].insert(0, {"t": 5.0, "level": "dry"}), r"adhesion: times must start at 0 and increase"),
    (lambda d: d["noise"].update(radar_speed_mps=-0.1), r"noise\.radar_speed_mps: must be >= 0"),
    (lambda d: d["noise"].update(lidar=0.1), r"noise\.lidar: unknown key"),
    (lambda d: d.update(controller={"kind": "fuzzy"}), r"controller\.kind: unknown kind 'fuzzy'"),
    (lambda d: d.update(radar_rate_hz=2000.0), r"radar_rate_hz: must be <= 1000"),
])
def test_bad_scenarios_give_one_line_naming_the_key(tmp_path, edit, match):
    path = _bad(tmp_path, edit)
    with pytest.raises(ConfigError, match=match) as info:
        load_scenario(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_scenario(tmp_path / "nope.yaml")
