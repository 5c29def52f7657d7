"""Typed, immutable model parameters (seed Appendix B) and their loader.

`load_parameters()` reads `config/locomotive.yaml` into a `LocoParameters`.
Every field declares its unit and its admissible range; a missing key, an
unknown key, a wrong type or an out-of-range value raises `ConfigError` with
one line naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from importlib import resources
from types import MappingProxyType
from typing import TYPE_CHECKING, AbstractSet, Any, Callable, Mapping, Sequence, TypeVar

import yaml

from loco_core.errors import ConfigError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

CONFIG_DIR_ENV = "LOCO_CONFIG_DIR"
"""Environment variable naming the configuration directory explicitly (another set of parameters and scenarios)."""


def config_directory() -> Path:
    """`$LOCO_CONFIG_DIR` when set, else the configuration shipped as loco_core's package data (`loco_core/config`,
    in the source tree a link to the checkout's `config/`, the one copy)."""
    explicit = os.environ.get(CONFIG_DIR_ENV)
    if explicit:
        return Path(explicit)
    return Path(str(resources.files("loco_core") / "config")).resolve()


CONFIG_DIR = config_directory()
DEFAULT_PARAMETERS_FILE = CONFIG_DIR / "locomotive.yaml"


def _p(unit: str, *, minimum: float | None = 0.0, strict: bool = True, integer: bool = False) -> Any:
    """A parameter field: `unit` for messages, value must be > minimum (>= if not strict)."""
    # Any, as dataclasses.field's own return: the Field object stands in for a value of the field's type.
    return field(metadata={"unit": unit, "minimum": minimum, "strict": strict, "integer": integer})


@dataclass(frozen=True)
class PolachConstants:
    """Table B.1."""

    a: float = _p("m")
    b: float = _p("m")
    G: float = _p("Pa")
    C1: float = _p("-")
    mu_inf_over_mu_0: float = _p("-")


@dataclass(frozen=True)
class AdhesionLevel:
    """One column of Table B.2."""

    name: str
    k_A: float = _p("-")
    k_S: float = _p("-")
    mu_0: float = _p("-")
    B: float = _p("s/m", strict=False)


CONDITION_RANGE = (-0.5, 4.0)
"""The adhesion conditions `interpolated_level` takes. 0, 1, 2, 3 are Table B.2's very_low, low, wet, dry. Below
0 the very_low-low segment goes on ("leaves": Table B.2's low is twice very_low in every parameter, so -0.5
halves them, mu_0 = 0.015, and the line reaches zero at -1); above 3 the wet-dry segment ("sand": only mu_0
differs, 4 gives 0.80, the upper end of clean dry steel on steel)."""
POLACH_BOUNDS: Mapping[str, tuple[float, float]] = MappingProxyType(
    {"k_A": (0.01, 1.0), "k_S": (0.01, 1.0), "mu_0": (0.005, 1.0), "B": (0.0, 10.0)}
)
"""Physical range of each Polach parameter of an adhesion level: explicit scenario parameters outside are refused,
extrapolated conditions are clamped into it. k_A, k_S reduce Kalker's creep stiffness (1: no reduction; some
stiffness is left above 0), mu_0 is a friction coefficient (0.005: a third of the leaves' 0.015; above 1 is no
wheel-rail contact), B (s/m) is the decay of mu with slip velocity (10 s/m: mu at mu_inf within 0.5 m/s)."""


def interpolated_level(levels: Sequence[AdhesionLevel], condition: float) -> AdhesionLevel:
    """The adhesion level of a continuous `condition` (docs/simulator.md, "Adhesion").

    `levels`: at least two, ordered by adhesion as LocoParameters.adhesion_levels (very_low = 0 ... dry = 3).
    At an integer condition: that level itself (bit for bit). Between two levels: each Polach parameter
    (k_A, k_S, mu_0, B) linear in the condition; below the first and above the last: the end segment's line,
    within CONDITION_RANGE, each parameter clamped into POLACH_BOUNDS. Named `condition <c>`.

    Linear keeps every parameter between its neighbours' values; on Table B.2 the peak mu then rises strictly
    with the condition over all of CONDITION_RANGE, at every wheel load and speed (test_polach, on a grid).
    """
    if len(levels) < 2:
        raise ValueError(f"interpolated_level needs at least two levels, got {len(levels)}")
    low, high = CONDITION_RANGE
    if not (math.isfinite(condition) and low <= condition <= high):
        raise ValueError(f"adhesion condition must be within [{low:g}, {high:g}], got {condition!r}")
    top = len(levels) - 1
    if float(condition).is_integer() and 0 <= condition <= top:
        return levels[int(condition)]
    i = min(max(int(math.floor(condition)), 0), top - 1)
    a, b, f = levels[i], levels[i + 1], condition - i
    values = {name: getattr(a, name) + f * (getattr(b, name) - getattr(a, name)) for name in POLACH_BOUNDS}
    if not 0 <= condition <= top:
        values = {name: min(max(v, POLACH_BOUNDS[name][0]), POLACH_BOUNDS[name][1]) for name, v in values.items()}
    return AdhesionLevel(name=f"condition {float(condition)!r}", **values)


@dataclass(frozen=True)
class Masses:
    """Table B.3 (m_MH, m_WW assumed: see config)."""

    m_V: float = _p("kg")
    m_B1: float = _p("kg")
    m_B2: float = _p("kg")
    m_W: float = _p("kg")
    m_MH: float = _p("kg")
    m_WW: float = _p("kg")

    @property
    def locomotive(self) -> float:
        """m_L of (4.18): body, bogies and four wheelsets."""
        return self.m_V + self.m_B1 + self.m_B2 + 4.0 * self.m_W


@dataclass(frozen=True)
class Inertias:
    """Table B.4."""

    I_V: float = _p("kg m^2")
    I_B1: float = _p("kg m^2")
    I_B2: float = _p("kg m^2")
    I_L: float = _p("kg m^2")
    I_R: float = _p("kg m^2")
    I_G: float = _p("kg m^2")
    I_P: float = _p("kg m^2")
    I_M: float = _p("kg m^2")


@dataclass(frozen=True)
class Stiffness:
    """Table B.5 (one value for each of the identical suspension elements)."""

    k_1: float = _p("N m/rad")
    k_2: float = _p("N m/rad")
    k_3: float = _p("N m/rad")
    k_P: float = _p("N/m")
    k_PX: float = _p("N/m")
    k_S: float = _p("N/m")
    k_T: float = _p("N/m")


@dataclass(frozen=True)
class Damping:
    """Table B.6."""

    c_1: float = _p("N m s/rad", strict=False)
    c_2: float = _p("N m s/rad", strict=False)
    c_3: float = _p("N m s/rad", strict=False)
    c_P: float = _p("N s/m", strict=False)
    c_S: float = _p("N s/m", strict=False)
    c_T: float = _p("N s/m", strict=False)


@dataclass(frozen=True)
class Geometry:
    """Table B.7."""

    r: float = _p("m")
    H_VT: float = _p("m", strict=False)
    H_C: float = _p("m", strict=False)
    H_BT: float = _p("m", strict=False)
    H_P: float = _p("m", strict=False)
    L_B1: float = _p("m")
    L_B2: float = _p("m")
    L_C: float = _p("m", strict=False)
    L_P: float = _p("m")
    L_S: float = _p("m", strict=False)
    L_MB: float = _p("m", strict=False)
    L_V11: float = _p("m")
    L_V12: float = _p("m")
    L_V21: float = _p("m")
    L_V22: float = _p("m")
    L_MP: float = _p("m")
    L_MW: float = _p("m")


@dataclass(frozen=True)
class Traction:
    """Table B.8."""

    R: float = _p("-")
    P_max: float = _p("W")
    F_max: float = _p("N")
    k_f: float = _p("N s/m", strict=False)
    n_axles: int = _p("-", integer=True)
    tau_M: float = _p("s")


@dataclass(frozen=True)
class Wagons:
    """Table B.9 (r_W, axles_per_wagon assumed)."""

    n_wagons: int = _p("-", integer=True)
    m_W: float = _p("kg")
    I_W: float = _p("kg m^2")
    k_C: float = _p("N/m")
    c_C: float = _p("N s/m", strict=False)
    r_W: float = _p("m")
    axles_per_wagon: int = _p("-", integer=True)

    @property
    def n_axles(self) -> int:
        return self.n_wagons * self.axles_per_wagon

    @property
    def n_wheels(self) -> int:
        """n_W of (3.48a)-(3.49): wheels of all the wagons."""
        return 2 * self.n_axles


@dataclass(frozen=True)
class RollingResistance:
    """Table B.10."""

    K_a: float = _p("-", strict=False)
    k_ad: float = _p("-", strict=False)


@dataclass(frozen=True)
class EstimationGeometry:
    """Table B.11."""

    H_CT: float = _p("m", minimum=None)
    H_BR: float = _p("m")
    H_TR: float = _p("m")
    L_VT1: float = _p("m")
    L_VT2: float = _p("m")
    L_BN: float = _p("m")


@dataclass(frozen=True)
class ControllerGains:
    """Table B.12."""

    tau_LPF: float = _p("s")
    K_P: float = _p("N s/rad", strict=False)
    K_D: float = _p("N s^2/rad", strict=False)
    tau_D: float = _p("s")
    K_p: float = _p("N s/m", strict=False)
    K_i: float = _p("N/m", strict=False)
    K_a: float = _p("m/(s N)", strict=False)
    K_pfast: float = _p("N s/m", strict=False)
    K_ifast: float = _p("N/m", strict=False)
    K_afast: float = _p("m/(s N)", strict=False)


@dataclass(frozen=True)
class Environment:
    g: float = _p("m/s^2")


@dataclass(frozen=True)
class LocoParameters:
    """All of Appendix B, grouped as the seed's tables."""

    polach: PolachConstants
    adhesion_levels: tuple[AdhesionLevel, ...]
    masses: Masses
    inertias: Inertias
    stiffness: Stiffness
    damping: Damping
    geometry: Geometry
    traction: Traction
    wagons: Wagons
    rolling_resistance: RollingResistance
    estimation_geometry: EstimationGeometry
    controller: ControllerGains
    environment: Environment
    source: str = "<memory>"
    wheel_radius_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """The train's true rolling radius of each wheelset over geometry.r, minus 1 (wear), axles [11, 12, 21, 22].
    Set by a scenario (Scenario.parameters); only the simulator's model uses it: the PCC's estimator
    and controller know the nominal geometry.r alone."""
    motor_housing_reaction: str = "seed"
    """What the motor housing of each axle-hung motor reacts on the bogie, (3.40) and hence (3.44):
    "seed": T_M, as the seed's (3.40)/(3.44) write it; "geared": R T_M, the torque the gear
    puts on the axle (the housing carries the pinion's reaction and the motor's stator torque,
    T_M + (R - 1) T_M = R T_M; the simplified estimator's static balance (4.55)-(4.58b) implies it).
    Key `motor_housing_reaction` of the parameter file; evidence and the default: docs/controller.md."""

    @property
    def housing_reaction_factor(self) -> float:
        """Torque reacted by the housing per N m of motor torque: 1 ("seed") or R ("geared"), dimensionless."""
        return 1.0 if self.motor_housing_reaction == "seed" else self.traction.R

    @property
    def level_names(self) -> tuple[str, ...]:
        return tuple(level.name for level in self.adhesion_levels)

    def level(self, name: str) -> AdhesionLevel:
        for level in self.adhesion_levels:
            if level.name == name:
                return level
        raise ConfigError(f"unknown adhesion level {name!r}; known: {', '.join(self.level_names)}")


_SECTIONS: dict[str, type] = {
    "polach": PolachConstants,
    "masses": Masses,
    "inertias": Inertias,
    "stiffness": Stiffness,
    "damping": Damping,
    "geometry": Geometry,
    "traction": Traction,
    "wagons": Wagons,
    "rolling_resistance": RollingResistance,
    "estimation_geometry": EstimationGeometry,
    "controller": ControllerGains,
    "environment": Environment,
}
ADHESION_LEVEL_NAMES = ("very_low", "low", "wet", "dry")
HOUSING_REACTIONS = ("seed", "geared")


MAX_FILE_BYTES = 1 << 20
"""A parameter, scenario or sweep file is a few kB of text (locomotive.yaml: ~6 kB); 1 MiB is none of them."""


def read_text_file(path: Path | str) -> str:
    """The UTF-8 text of a small user file; any failure (missing, unreadable, too large, binary) is a one-line
    ConfigError naming the file."""
    path = Path(path)
    try:
        with path.open("rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a file") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read: {error.strerror or error}") from None
    except ValueError:  # e.g. a NUL byte in the path
        raise ConfigError(f"{_shown(str(path))}: not a usable file name") from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_FILE_BYTES >> 20} MiB, not a YAML file of this project")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise ConfigError(
            f"{path}: not a UTF-8 text file (byte 0x{data[error.start]:02x} at offset {error.start}); a binary file?"
        ) from None


_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
"""PyYAML's safe loader on libyaml where PyYAML was built with it: the same documents, parsed 8x faster."""


def parse_yaml(text: str, source: str) -> Mapping[str, Any]:
    """A YAML mapping from text; any failure becomes a one-line ConfigError naming `source`."""
    try:
        data = yaml.load(text, Loader=_SAFE_LOADER)
    except yaml.reader.ReaderError as error:
        raise ConfigError(
            f"{source}: not valid YAML: character U+{error.character:04X} at offset {error.position} "
            f"is not allowed in YAML text (a binary file?)"
        ) from None
    except yaml.YAMLError as error:
        if "nesting depth" in str(getattr(error, "problem", "")):  # libyaml's limit, where Python's would recurse
            raise ConfigError(f"{source}: not valid YAML (nested too deeply)") from None
        mark = getattr(error, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{source}: not valid YAML{where}") from None
    except RecursionError:
        raise ConfigError(f"{source}: not valid YAML (nested too deeply)") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: expected a mapping at the top level")
    return data


def read_yaml(path: Path | str) -> Mapping[str, Any]:
    """Read a YAML mapping; any failure becomes a one-line ConfigError naming the file."""
    return parse_yaml(read_text_file(path), str(path))


def check_keys(
    data: Mapping[str, Any], expected: set[str], where: str, *, optional: AbstractSet[str] = frozenset()
) -> None:
    """Reject unknown and missing keys, naming the first of each."""
    unknown = sorted(set(data) - expected - optional, key=str)  # YAML keys need not be strings
    if unknown:
        raise ConfigError(
            f"{where}.{_shown(unknown[0], quote=False)}: unknown key "
            f"(expected one of: {', '.join(sorted(expected | optional))})"
        )
    missing = sorted(expected - set(data))
    if missing:
        raise ConfigError(f"{where}: missing key {missing[0]!r} (required: {', '.join(sorted(expected))})")


_EXPONENT_FLOAT = re.compile(r"^[-+]?(\d+(\.\d*)?|\.\d+)[eE][-+]?\d+$")


def _yaml11_float(text: str) -> float | str:
    """PyYAML (YAML 1.1) reads `82.677e9` as a string; accept that spelling as a number."""
    return float(text) if _EXPONENT_FLOAT.match(text.strip()) else text


def _shown(value: Any, *, quote: bool = True, limit: int = 40) -> str:
    """`value` for a one-line message: its repr (or str), cut to `limit` characters."""
    text = repr(value) if quote else str(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def number(
    value: Any,
    where: str,
    *,
    unit: str = "",
    minimum: float | None = None,
    strict: bool = False,
    integer: bool = False,
    maximum: float | None = None,
) -> float | int:
    """Validate one scalar: type, finiteness and range."""
    if isinstance(value, str):
        value = _yaml11_float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {_shown(value)}")
    if isinstance(value, int) and not -_LARGEST_INT <= value <= _LARGEST_INT:
        raise ConfigError(f"{where}: must be finite, got a {len(str(abs(value)))}-digit number")
    if integer and not (isinstance(value, int) or float(value).is_integer()):
        raise ConfigError(f"{where}: expected a whole number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    suffix = f" {unit}" if unit and unit != "-" else ""
    if minimum is not None:
        if strict and not value > minimum:
            raise ConfigError(f"{where}: must be > {minimum:g}{suffix}, got {value!r}")
        if not strict and not value >= minimum:
            raise ConfigError(f"{where}: must be >= {minimum:g}{suffix}, got {value!r}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{where}: must be <= {maximum:g}{suffix}, got {value!r}")
    return int(value) if integer else float(value)


_LARGEST_INT = int(sys.float_info.max)
"""An integer beyond the largest float is not finite for the checks (math.isfinite overflows on it)."""


def within(
    value: Any, where: str, low: float, high: float, *, unit: str = "", integer: bool = False, why: str = ""
) -> float | int:
    """One scalar in the closed range [low, high] (a documented physical or computational bound, `why`).

    Out of range: `<where>: must be within [low, high] <unit> (<why>), got <value>`.
    """
    checked = number(value, where, unit=unit, integer=integer)
    if not low <= checked <= high:
        suffix = f" {unit}" if unit and unit != "-" else ""
        reason = f" ({why})" if why else ""
        shown: Callable[[float], str] = (lambda x: str(int(x))) if integer else (lambda x: f"{x:g}")  # noqa: E731
        raise ConfigError(
            f"{where}: must be within [{shown(low)}, {shown(high)}]{suffix}{reason}, got {shown(checked)}"
        )
    return checked


_Section = TypeVar("_Section", bound="DataclassInstance")


def _build(cls: type[_Section], data: Any, where: str, **fixed: Any) -> _Section:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {data!r}")
    fields = [f for f in dataclasses.fields(cls) if f.name not in fixed]
    check_keys(data, {f.name for f in fields}, where)
    values = {
        f.name: number(
            data[f.name],
            f"{where}.{f.name}",
            unit=f.metadata["unit"],
            minimum=f.metadata["minimum"],
            strict=f.metadata["strict"],
            integer=f.metadata["integer"],
        )
        for f in fields
    }
    return cls(**fixed, **values)


def parameters_from_mapping(data: Mapping[str, Any], source: str) -> LocoParameters:
    check_keys(data, set(_SECTIONS) | {"adhesion_levels"}, source, optional={"motor_housing_reaction"})
    reaction = data.get("motor_housing_reaction", "seed")
    if reaction not in HOUSING_REACTIONS:
        raise ConfigError(
            f"{source}: motor_housing_reaction: expected one of {', '.join(HOUSING_REACTIONS)}, got {reaction!r}"
        )
    sections: dict[str, Any] = {name: _build(cls, data[name], f"{source}: {name}") for name, cls in _SECTIONS.items()}
    levels_data = data["adhesion_levels"]
    where = f"{source}: adhesion_levels"
    if not isinstance(levels_data, Mapping):
        raise ConfigError(f"{where}: expected a mapping of level names")
    check_keys(levels_data, set(ADHESION_LEVEL_NAMES), where)
    levels = tuple(
        _build(AdhesionLevel, levels_data[name], f"{where}.{name}", name=name) for name in ADHESION_LEVEL_NAMES
    )
    masses = sections["masses"]
    if not math.isclose(masses.m_MH + masses.m_WW, masses.m_W, rel_tol=1e-9):
        raise ConfigError(
            f"{source}: masses.m_MH: m_MH + m_WW must equal m_W ({masses.m_W:g} kg), "
            f"got {masses.m_MH + masses.m_WW:g} kg"
        )
    if not sections["polach"].mu_inf_over_mu_0 <= 1.0:
        raise ConfigError(f"{source}: polach.mu_inf_over_mu_0: must be <= 1, got {sections['polach'].mu_inf_over_mu_0}")
    traction = sections["traction"]
    if traction.F_max**2 < 4.0 * traction.k_f * traction.P_max:
        raise ConfigError(
            f"{source}: traction.k_f: (2.2) has no crossover velocity unless "
            f"F_max^2 >= 4 k_f P_max; got k_f = {traction.k_f:g} N s/m"
        )
    return LocoParameters(adhesion_levels=levels, source=source, motor_housing_reaction=reaction, **sections)


def load_parameters(path: Path | str = DEFAULT_PARAMETERS_FILE) -> LocoParameters:
    """Load and validate the Appendix B parameter file."""
    return parameters_from_mapping(read_yaml(path), str(path))
