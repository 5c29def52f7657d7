"""Appendix B parameters load with their units; each kind of bad input is one line naming file and key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from loco_core.errors import ConfigError
from loco_core.params import DEFAULT_PARAMETERS_FILE, MAX_FILE_BYTES, load_parameters, parse_yaml, within


@pytest.fixture(scope="module")
def params():
    return load_parameters()


def test_appendix_b_values_in_si_units(params):
    assert params.masses.m_V == 62120.0  # Table B.3, kg
    assert params.masses.locomotive == pytest.approx(97720.0)  # m of Table B.3
    assert params.masses.locomotive / 4 == pytest.approx(24430.0)  # m_A
    assert params.inertias.I_V == 3793457.0  # kg m^2
    assert params.stiffness.k_1 == pytest.approx(30.152e6)  # N m/rad
    assert params.stiffness.k_PX == pytest.approx(101.5e6)  # N/m
    assert params.damping.c_S == pytest.approx(50e6)  # N s/m
    assert params.geometry.L_V22 == pytest.approx(3.725)  # m
    assert params.traction.R == pytest.approx(115 / 17)
    assert params.traction.P_max == pytest.approx(800e3)  # W
    assert params.wagons.c_C == pytest.approx(300e6)
    assert params.polach.G == pytest.approx(82.677e9)  # Pa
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
        (lambda d: d["masses"].pop("m_V"), r"masses: missing key 'm_V' \(required: "),
        (lambda d: d["masses"].update(m_X=1.0), r"masses\.m_X: unknown key"),
        (lambda d: d.update(extra_table={}), r"extra_table: unknown key"),
        (lambda d: d["stiffness"].update(k_P="stiff"), r"stiffness\.k_P: expected a number, got 'stiff'"),
        (lambda d: d["masses"].update(m_B1=0.0), r"masses\.m_B1: must be > 0 kg, got 0"),
        (lambda d: d["masses"].update(m_V=-5.0), r"masses\.m_V: must be > 0 kg"),
        (lambda d: d["stiffness"].update(k_S=-1.0), r"stiffness\.k_S: must be > 0 N/m"),
        (lambda d: d["damping"].update(c_T=-1.0), r"damping\.c_T: must be >= 0 N s/m"),
        (lambda d: d["traction"].update(n_axles=2.5), r"traction\.n_axles: expected a whole number"),
        (lambda d: d["geometry"].update(r=float("nan")), r"geometry\.r: must be finite"),
        (lambda d: d["adhesion_levels"].pop("wet"), r"adhesion_levels: missing key 'wet' \(required: "),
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


# ------------------------------------------------------------------ files that are not YAML text
PNG_HEADER = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR"


@pytest.mark.parametrize(
    "content, match",
    [
        (PNG_HEADER, r"not a UTF-8 text file \(byte 0x89 at offset 0\); a binary file\?"),
        (b"masses:\n  m_V: 62120\x00\x01\x02\n", r"not valid YAML: character U\+0000 at offset 20 is not allowed"),
        (b"[" * 200_000, r"not valid YAML \(nested too deeply\)"),
        (b"# padding\n" * (MAX_FILE_BYTES // 10 + 1), r"larger than 1 MiB"),
    ],
)
def test_files_that_are_not_yaml_text_give_one_line_naming_the_file(tmp_path, content, match):
    path = tmp_path / "odd.yaml"
    path.write_bytes(content)
    _one_line_error(path, match)


def test_a_directory_is_not_a_file(tmp_path):
    _one_line_error(tmp_path, "is a directory, not a file")


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "bom.yaml"
    path.write_bytes(b"\xef\xbb\xbf" + DEFAULT_PARAMETERS_FILE.read_bytes())
    assert load_parameters(path).masses.m_V == 62120.0


def test_parse_yaml_names_the_source():
    with pytest.raises(ConfigError, match=r"^topic /scenario: expected a mapping at the top level$"):
        parse_yaml("- 1\n", "topic /scenario")
    with pytest.raises(ConfigError, match=r"^topic /scenario: not valid YAML: character U\+0007"):
        parse_yaml("name: \x07\n", "topic /scenario")


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d["masses"].update(m_V=10**400), r"masses\.m_V: must be finite, got a 401-digit number"),
        (lambda d: d["masses"].update({7: 1.0, "m_Z": 2.0}), r"masses\.7: unknown key"),
        (lambda d: d["masses"].update(m_V="x" * 10_000), r"masses\.m_V: expected a number, got 'x{36}\.\.\.$"),
    ],
)
def test_huge_numbers_odd_keys_and_long_values_stay_one_short_line(tmp_path, edit, match):
    message = _one_line_error(_write_modified(tmp_path, edit), match)
    assert len(message) < 300 + len(str(tmp_path))


@pytest.mark.parametrize(
    "value, kwargs, result",
    [(500, {}, 500.0), (10_000.0, {}, 10_000.0), ("1e3", {}, 1000.0), (3, {"integer": True}, 3)],
)
def test_within_accepts_its_closed_range(value, kwargs, result):
    checked = within(value, "f: k", 500 if not kwargs else 1, 10_000 if not kwargs else 400, **kwargs)
    assert checked == result and type(checked) is type(result)


@pytest.mark.parametrize(
    "value, match",
    [
        (499.9, r"^f: k: must be within \[500, 10000\] Hz \(a reason\), got 499\.9$"),
        (1e9, r"^f: k: must be within \[500, 10000\] Hz \(a reason\), got 1e\+09$"),
        (float("nan"), r"^f: k: must be finite"),
        (float("inf"), r"^f: k: must be finite"),
        ("fast", r"^f: k: expected a number, got 'fast'$"),
    ],
)
def test_within_names_the_range(value, match):
    with pytest.raises(ConfigError, match=match):
        within(value, "f: k", 500.0, 10_000.0, unit="Hz", why="a reason")


def test_within_shows_whole_number_ranges_as_integers():
    with pytest.raises(ConfigError, match=r"^f: seed: must be within \[0, 4294967295\], got -1$"):
        within(-1, "f: seed", 0, 2**32 - 1, integer=True)


def test_the_configuration_is_package_data_or_an_explicit_directory(tmp_path):
    """loco_core finds config/ as its package data (no path relative to the checkout); LOCO_CONFIG_DIR names
    another directory, whose files are then the ones read."""
    import os
    import shutil
    import subprocess
    import sys
    from importlib import resources

    from loco_core.params import CONFIG_DIR

    assert CONFIG_DIR == Path(str(resources.files("loco_core") / "config")).resolve()
    assert (CONFIG_DIR / "locomotive.yaml").is_file() and (CONFIG_DIR / "scenarios" / "sec5_6.yaml").is_file()
    other = tmp_path / "config"
    shutil.copytree(CONFIG_DIR, other)
    text = (other / "locomotive.yaml").read_text()
    (other / "locomotive.yaml").write_text(text.replace("g: 9.81", "g: 9.80665", 1))
    code = (
        "from loco_core.params import CONFIG_DIR, load_parameters; print(CONFIG_DIR, load_parameters().environment.g)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "LOCO_CONFIG_DIR": str(other)},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert out == [str(other), "9.80665"]
