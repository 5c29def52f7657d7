"""Appendix B parameters load with their units; each kind of bad input is one line naming file and key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from loco_core.errors import ConfigError
from loco_core.params import DEFAULT_PARAMETERS_FILE, load_parameters


@pytest.fixture(scope="module")
def params():
    return load_parameters()


def test_appendix_b_values_in_si_units(params):
    assert params.masses.m_V == 62120.0                      # Table B.3, kg
    assert params.masses.locomotive == pytest.approx(97720.0)  # m of Table B.3
    assert params.masses.locomotive / 4 == pytest.approx(24430.0)  # m_A
    assert params.inertias.I_V == 3793457.0                  # kg m^2
    assert params.stiffness.k_1 == pytest.approx(30.152e6)   # N m/rad
    assert params.stiffness.k_PX == pytest.approx(101.5e6)   # N/m
    assert params.damping.c_S == pytest.approx(50e6)         # N s/m
    assert params.geometry.L_V22 == pytest.approx(3.725)     # m
    assert params.traction.R == pytest.approx(115 / 17)
    assert params.traction.P_max == pytest.approx(800e3)     # W
    assert params.wagons.c_C == pytest.approx(300e6)
    assert params.polach.G == pytest.approx(82.677e9)        # Pa
    assert params.controller.K_a == pytest.approx(442.1e-6)
    assert params.estimation_geometry.H_BR == pytest.approx(0.7954)


def test_four_adhesion_levels_of_table_b2(params):
    assert params.level_names == ("very_low", "low", "wet", "dry")
    dry = params.level("dry")
    assert (dry.k_A, dry.k_S, dry.mu_0, dry.B) == (1.0, 1.0, 0.55, 0.6)
    very_low = params.level("very_low")
    assert (very_low.k_A, very_low.k_S, very_low.mu_0, very_low.B) == (0.3, 0.1, 0.03, 0.1)
    with pytest.raises(ConfigError, match="unknown adhesion level 'icy'"):
        params.level("icy")


def _write_modified(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(DEFAULT_PARAMETERS_FILE.read_text())
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _one_line_error(path: Path, match: str) -> str:
    with pytest.raises(ConfigError, match=match) as info:
        load_parameters(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    return message


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d["masses"].pop("m_V"), r"masses\.m_V: missing key"),
        (lambda d: d["masses"].update(m_X=1.0), r"masses\.m_X: unknown key"),
        (lambda d: d.update(extra_table={}), r"extra_table: unknown key"),
        (lambda d: d["stiffness"].update(k_P="stiff"), r"stiffness\.k_P: expected a number, got 'stiff'"),
        (lambda d: d["masses"].update(m_B1=0.0), r"masses\.m_B1: must be > 0 kg, got 0"),
        (lambda d: d["masses"].update(m_V=-5.0), r"masses\.m_V: must be > 0 kg"),
        (lambda d: d["stiffness"].update(k_S=-1.0), r"stiffness\.k_S: must be > 0 N/m"),
        (lambda d: d["damping"].update(c_T=-1.0), r"damping\.c_T: must be >= 0 N s/m"),
        (lambda d: d["traction"].update(n_axles=2.5), r"traction\.n_axles: expected a whole number"),
        (lambda d: d["geometry"].update(r=float("nan")), r"geometry\.r: must be finite"),
        (lambda d: d["adhesion_levels"].pop("wet"), r"adhesion_levels\.wet: missing key"),
        (lambda d: d["adhesion_levels"]["dry"].update(mu_0=-0.1), r"adhesion_levels\.dry\.mu_0: must be > 0"),
        (lambda d: d["masses"].update(m_MH=2000.0), r"masses\.m_MH: m_MH \+ m_WW must equal m_W"),
        (lambda d: d["masses"].update(m_V=True), r"masses\.m_V: expected a number, got True"),
    ],
)
def test_bad_values_give_one_line_naming_file_and_key(tmp_path, edit, match):
    _one_line_error(_write_modified(tmp_path, edit), match)


def test_missing_file(tmp_path):
    _one_line_error(tmp_path / "nowhere.yaml", "file not found")


def test_invalid_yaml(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("masses: [unclosed\n")
    _one_line_error(path, r"not valid YAML \(line")


def test_top_level_must_be_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    _one_line_error(path, "expected a mapping at the top level")


def test_parameters_are_immutable(params):
    with pytest.raises(AttributeError):
        params.masses.m_V = 1.0  # type: ignore[misc]
    assert math.isfinite(params.masses.m_V)
