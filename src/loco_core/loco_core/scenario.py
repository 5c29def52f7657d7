"""Scenario files (config/scenarios/*.yaml): what to simulate, with one-line errors naming the key."""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence, TypeVar, Union

from loco_core.errors import ConfigError
from loco_core.params import (
    ADHESION_LEVEL_NAMES,
    CONDITION_RANGE,
    CONFIG_DIR,
    POLACH_BOUNDS,
    AdhesionLevel,
    LocoParameters,
    check_keys,
    interpolated_level,
    load_parameters,
    number,
    parse_yaml,
    read_yaml,
    within,
)
from loco_core.traction import NOTCH_MAX

CONTROLLER_KINDS = ("none", "seed", "rule_based", "pi_constant", "pi_single_curve", "robust", "smc", "mpc")
ESTIMATOR_KINDS = ("none", "simplified", "full", "both")

AdhesionValue = Union[str, float, AdhesionLevel]
"""One entry of an adhesion schedule: a level name of the parameter file (`level`), a continuous condition
(`condition`: 0..3 = very_low..dry, loco_core.params.interpolated_level) or explicit Polach parameters (`polach`)."""
ADHESION_KINDS = ("level", "condition", "polach")
"""The keys of an adhesion schedule entry, one of which it has besides `t`."""


def adhesion_level(value: AdhesionValue, levels: Sequence[AdhesionLevel]) -> AdhesionLevel:
    """The Polach parameters of a schedule value, given the parameter file's levels (in their order)."""
    if isinstance(value, AdhesionLevel):
        return value
    if isinstance(value, str):
        for level in levels:
            if level.name == value:
                return level
        raise ConfigError(f"unknown adhesion level {value!r}; known: {', '.join(level.name for level in levels)}")
    return interpolated_level(levels, value)


def nearest_level_name(value: AdhesionValue, levels: Sequence[AdhesionLevel]) -> str:
    """The named level a schedule value is reported as (SimGroundTruth.adhesion_level's code): a name itself; a
    condition the nearest integer's (a half rounds up), the end level's beyond the ends; explicit parameters the
    level of the nearest mu_0 (the lower one on a tie)."""
    if isinstance(value, str):
        return value
    if isinstance(value, AdhesionLevel):
        return min(levels, key=lambda level: abs(level.mu_0 - value.mu_0)).name
    return levels[min(max(math.floor(value + 0.5), 0), len(levels) - 1)].name


@functools.lru_cache(maxsize=8)
def _file_levels(path: str, mtime_ns: int) -> tuple[AdhesionLevel, ...]:
    return load_parameters(path).adhesion_levels


@dataclass(frozen=True)
class Noise:
    """Standard deviations of the zero-mean Gaussian sensor noise (Section 4.8.1)."""

    radar_speed_mps: float = 0.0
    acceleration_mps2: float = 0.0
    pitch_rad: float = 0.0
    pitch_rate_radps: float = 0.0
    motor_velocity_radps: float = 0.0
    motor_torque_Nm: float = 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    pcc_rate_hz: float
    substeps: int
    initial_velocity_mps: float
    rail_angle_rad: float
    notch_schedule: tuple[tuple[float, int], ...]
    adhesion_schedule: tuple[tuple[float, AdhesionValue], ...]
    noise: Noise
    radar_rate_hz: float
    seed: int
    controller: Mapping[str, Any] = field(default_factory=lambda: {"kind": "none"})
    estimator: Mapping[str, Any] = field(default_factory=lambda: {"kind": "none"})
    wagon_count: int = 1
    wagon_mass_each_kg: float = 15000.0
    parameters_file: str = "locomotive.yaml"
    source: str = "<memory>"
    wheel_radius_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """Per wheelset [11, 12, 21, 22]: true rolling radius / geometry.r - 1 (wear); the simulator's only."""

    @property
    def dt(self) -> float:
        return 1.0 / self.pcc_rate_hz

    @property
    def periods(self) -> int:
        return int(round(self.duration_s * self.pcc_rate_hz))

    def notch_at(self, t: float) -> int:
        return _schedule_value(self.notch_schedule, t)

    def level_at(self, t: float) -> AdhesionValue:
        """The adhesion schedule's value at t: a level name, a condition or explicit parameters (AdhesionValue)."""
        return _schedule_value(self.adhesion_schedule, t)

    def adhesion_at(self, t: float, levels: Sequence[AdhesionLevel] | None = None) -> AdhesionLevel:
        """The true Polach parameters at t: level_at(t) resolved against `levels` (default: the parameter file's)."""
        return adhesion_level(self.level_at(t), self.named_levels() if levels is None else levels)

    def adhesion_drops(self, levels: Sequence[AdhesionLevel] | None = None) -> tuple[float, ...]:
        """Times (s) at which the adhesion changes to Polach parameters of lower mu_0 (for the named levels: to
        a lower one of Table B.2), `levels` as for adhesion_at."""
        levels = self.named_levels() if levels is None else levels
        mu_0 = [(t, adhesion_level(value, levels).mu_0) for t, value in self.adhesion_schedule]
        return tuple(t for (_, a), (t, b) in zip(mu_0, mu_0[1:]) if b < a)

    def named_levels(self) -> tuple[AdhesionLevel, ...]:
        """The parameter file's adhesion levels (read once per file and modification time)."""
        path = self._parameters_path()
        return _file_levels(str(path), path.stat().st_mtime_ns)

    def _parameters_path(self) -> Path:
        path = Path(self.parameters_file)
        return path if path.is_absolute() else CONFIG_DIR / path

    def parameters(self) -> LocoParameters:
        """The Appendix B parameters with this scenario's wagons."""
        params = load_parameters(self._parameters_path())
        wagons = params.wagons
        per_wagon_inertia = wagons.I_W / wagons.n_wagons
        params = dataclasses.replace(
            params,
            wagons=dataclasses.replace(
                wagons,
                n_wagons=self.wagon_count,
                m_W=self.wagon_count * self.wagon_mass_each_kg,
                I_W=self.wagon_count * per_wagon_inertia,
            ),
        )
        if any(self.wheel_radius_error):
            params = dataclasses.replace(params, wheel_radius_error=self.wheel_radius_error)
        return params


_Value = TypeVar("_Value")  # of a schedule: int (notch), AdhesionValue (adhesion)


def _schedule_value(schedule: Sequence[tuple[float, _Value]], t: float) -> _Value:
    value = schedule[0][1]
    for start, v in schedule:
        if t + 1e-12 >= start:
            value = v
    return value


_TOP_KEYS = {"name", "duration_s", "pcc_rate_hz", "initial_velocity_mps", "rail_angle_rad", "notch", "adhesion", "seed"}
_OPTIONAL_KEYS = {
    "description",
    "substeps",
    "noise",
    "radar_rate_hz",
    "controller",
    "estimator",
    "wagons",
    "parameters",
    "wheel_radius_error",
}
MAX_WHEEL_RADIUS_ERROR = 0.1
"""A rolling radius more than 10 % off geometry.r is a different wheel, not wear."""

# Physical and computational bounds of the scenario keys; the measurements behind them: docs/simulator.md.
PCC_RATE_RANGE_HZ = (200.0, 10_000.0)
"""A traction converter's control rate. The PCC must sample the drive's torsional modes (61 and 75 Hz, seed
Section 5.4) below their Nyquist frequency: 150 Hz at least, 200 Hz with margin (HIL tests run at 250 Hz).
Between 200 and 500 Hz the loop runs but degraded: the Tustin derivative filter of the PD (tau_D = 1 ms)
alternates in sign (dt > 2 tau_D), and the full estimator's discrete Riccati equation may have no solution
(250 Hz: refused in one line by loco_estimator.factory). 10 kHz is a converter's fastest control interrupt
(twice a switching frequency of a few kHz), far below where the Kalman discretisation degrades (~5 MHz) and
fails (1 GHz)."""
MAX_SUBSTEPS = 100
"""Integrator steps per PCC period: h down to 10 us at 1 kHz, the explicit solver's step; the step's error is
first order in h (3e-4 m/s at 1 ms), so more buys nothing."""
BAG_BYTES_PER_PERIOD = 1.85e3
"""Bag size per PCC period (sec5_6: 1.85 MB per simulated second at 1 kHz)."""
MAX_PERIODS = 86_400_000
"""PCC periods a run may have (a day at 1 kHz), a sanity bound: `loco offline`'s memory does not grow with
the run, but its bag does (BAG_BYTES_PER_PERIOD: 160 GB for a day) and so does its time."""
INITIAL_VELOCITY_RANGE_MPS = (0.0, 40.0)
"""Up to 144 km/h, above any freight locomotive's service speed (the sweep's initial_velocity_mps factor too)."""
RADAR_MIN_RATE_HZ = 10.0
"""A ground-speed radar slower than 10 Hz goes stale between its samples (the estimator's radar_timeout_s 0.1 s)."""
WAGON_COUNT_RANGE = (1, 400)
"""Wagons behind the locomotive: the longest trains in regular service run ~340 (Sishen-Saldanha ore: 342)."""
WAGON_MASS_RANGE_KG = (10e3, 160e3)
"""Gross mass of one four-axle wagon: from a light empty wagon to 4 x 40 t, the heaviest axle load in service."""
MAX_TRAILING_MASS_KG = 45e6
"""All the wagons together: the heaviest trains in regular service (heavy-haul ore) weigh about 41 000 t."""
SEED_RANGE = (0, 2**32 - 1)
"""The noise seed (and the sweep's seed factor): a 32-bit unsigned integer."""


def _schedule(
    data: Any, where: str, key: str, entry: Callable[[Mapping[str, Any], str], _Value]
) -> tuple[tuple[float, _Value], ...]:
    """(t, entry(item, where)) of each item of a schedule list; `key` names the value in messages."""
    if not isinstance(data, list) or not data:
        raise ConfigError(f"{where}: expected a non-empty list of {{t: seconds, {key}: ...}}")
    entries: list[tuple[float, _Value]] = []
    for i, item in enumerate(data):
        w = f"{where}[{i}]"
        if not isinstance(item, Mapping):
            raise ConfigError(f"{w}: expected a mapping {{t: ..., {key}: ...}}")
        value = entry(item, w)
        entries.append((number(item["t"], f"{w}.t", unit="s", minimum=0.0), value))
    times = [t for t, _ in entries]
    if times[0] != 0.0 or times != sorted(times):
        raise ConfigError(f"{where}: times must start at 0 and increase, got {times}")
    return tuple(entries)


def _level(value: Any, where: str) -> str:
    if not isinstance(value, str) or value not in ADHESION_LEVEL_NAMES:
        raise ConfigError(
            f"{where}: unknown adhesion level {value!r} (expected one of {', '.join(ADHESION_LEVEL_NAMES)})"
        )
    return value


def _condition(value: Any, where: str) -> float:
    return within(
        value, where, *CONDITION_RANGE, why="0, 1, 2, 3 are very_low, low, wet, dry; below: leaves, above: sand"
    )


_POLACH_UNITS = {"k_A": "-", "k_S": "-", "mu_0": "-", "B": "s/m"}
_POLACH_WHY = {
    "k_A": "a reduction of Kalker's creep stiffness",
    "k_S": "a reduction of Kalker's creep stiffness",
    "mu_0": "a wheel-rail friction coefficient",
    "B": "the decay of mu with slip velocity",
}


def _polach(value: Any, where: str) -> AdhesionLevel:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a mapping {{k_A, k_S, mu_0, B}}, got {value!r}")
    check_keys(value, set(POLACH_BOUNDS), where)
    checked = {
        k: within(value[k], f"{where}.{k}", *POLACH_BOUNDS[k], unit=_POLACH_UNITS[k], why=_POLACH_WHY[k])
        for k in POLACH_BOUNDS
    }
    return AdhesionLevel(name="polach(" + ", ".join(f"{k}={v!r}" for k, v in checked.items()) + ")", **checked)


ADHESION_CHECKS: Mapping[str, Callable[[Any, str], AdhesionValue]] = MappingProxyType(
    {"level": _level, "condition": _condition, "polach": _polach}
)
"""Per ADHESION_KINDS key, check(value, where) -> AdhesionValue (one-line ConfigError naming `where`)."""


def adhesion_value(item: Mapping[str, Any], where: str) -> AdhesionValue:
    """The adhesion of a schedule entry: a mapping with `t` and one of level, condition, polach (checked)."""
    check_keys(item, {"t"}, where, optional=set(ADHESION_KINDS))
    kinds = [k for k in ADHESION_KINDS if k in item]
    if len(kinds) != 1:
        what = f"got {' and '.join(repr(k) for k in kinds)}" if kinds else "got neither"
        raise ConfigError(f"{where}: expected one of level, condition, polach besides t, {what}")
    return ADHESION_CHECKS[kinds[0]](item[kinds[0]], f"{where}.{kinds[0]}")


def _notch(value: Any, where: str) -> int:
    return int(number(value, where, minimum=0, integer=True, maximum=NOTCH_MAX))


def _notch_entry(item: Mapping[str, Any], where: str) -> int:
    check_keys(item, {"t", "notch"}, where)
    return _notch(item["notch"], f"{where}.notch")


def _radius_errors(data: Any, where: str) -> tuple[float, float, float, float]:
    if not isinstance(data, list) or len(data) != 4:
        raise ConfigError(f"{where}: expected 4 fractions, one per wheelset [11, 12, 21, 22], got {data!r}")
    errors = [
        number(v, f"{where}[{i}]", minimum=-MAX_WHEEL_RADIUS_ERROR, maximum=MAX_WHEEL_RADIUS_ERROR)
        for i, v in enumerate(data)
    ]
    return errors[0], errors[1], errors[2], errors[3]


def _kind_section(data: Any, where: str, kinds: tuple[str, ...]) -> Mapping[str, Any]:
    if isinstance(data, str):
        data = {"kind": data}
    if not isinstance(data, Mapping) or "kind" not in data:
        raise ConfigError(f"{where}: expected a mapping with a 'kind' ({', '.join(kinds)})")
    if data["kind"] not in kinds:
        raise ConfigError(f"{where}.kind: unknown kind {data['kind']!r} (expected one of {', '.join(kinds)})")
    return dict(data)


def _pcc_rate(data: Mapping[str, Any], where: str) -> float:
    return within(
        data["pcc_rate_hz"],
        f"{where} pcc_rate_hz",
        *PCC_RATE_RANGE_HZ,
        unit="Hz",
        why="a traction converter's control rate, where the discretisation is verified",
    )


def _duration(data: Mapping[str, Any], where: str, pcc_rate: float) -> float:
    """At least one PCC period, at most MAX_PERIODS (the bag grows with the periods)."""
    key = f"{where} duration_s"
    duration = number(data["duration_s"], key, unit="s", minimum=0.0, strict=True)
    longest = MAX_PERIODS / pcc_rate
    if duration * pcc_rate > MAX_PERIODS:
        raise ConfigError(
            f"{key}: must be within [{1.0 / pcc_rate:g}, {longest:g}] s at pcc_rate_hz {pcc_rate:g} (at most "
            f"{MAX_PERIODS} PCC periods, a day at 1 kHz: a bag of {BAG_BYTES_PER_PERIOD * MAX_PERIODS / 1e9:.0f} GB), "
            f"got {duration:g}"
        )
    if round(duration * pcc_rate) < 1:
        raise ConfigError(
            f"{key}: must be within [{1.0 / pcc_rate:g}, {longest:g}] s at pcc_rate_hz {pcc_rate:g} "
            f"(at least one PCC period), got {duration:g}"
        )
    return duration


def _radar_rate(data: Mapping[str, Any], where: str, pcc_rate: float) -> float:
    return within(
        data.get("radar_rate_hz", pcc_rate),
        f"{where} radar_rate_hz",
        RADAR_MIN_RATE_HZ,
        pcc_rate,
        unit="Hz",
        why="at most the PCC rate; a slower radar goes stale between samples",
    )


def _wagons(data: Mapping[str, Any], where: str) -> tuple[int, float]:
    """(count, mass of each): each within its range, and the trailing mass within a real train's."""
    wagons = data.get("wagons", {"count": 1, "mass_each_kg": 15000.0})
    if not isinstance(wagons, Mapping):
        raise ConfigError(f"{where} wagons: expected a mapping {{count, mass_each_kg}}")
    check_keys(wagons, {"count", "mass_each_kg"}, f"{where} wagons")
    count = int(
        within(
            wagons["count"],
            f"{where} wagons.count",
            *WAGON_COUNT_RANGE,
            integer=True,
            why="the longest trains in regular service run ~340 wagons",
        )
    )
    mass = within(
        wagons["mass_each_kg"],
        f"{where} wagons.mass_each_kg",
        *WAGON_MASS_RANGE_KG,
        unit="kg",
        why="a four-axle wagon, empty to 40 t axle loads",
    )
    if count * mass > MAX_TRAILING_MASS_KG:
        raise ConfigError(
            f"{where} wagons: count x mass_each_kg must be within [{WAGON_MASS_RANGE_KG[0]:g}, "
            f"{MAX_TRAILING_MASS_KG:g}] kg (the heaviest trains in regular service weigh ~41 000 t), "
            f"got {count} x {mass:g} = {count * mass:g} kg"
        )
    return count, mass


def _noise(data: Mapping[str, Any], where: str) -> Noise:
    noise_data = data.get("noise", {}) or {}
    if not isinstance(noise_data, Mapping):
        raise ConfigError(f"{where} noise: expected a mapping")
    check_keys(noise_data, set(), f"{where} noise", optional={f.name for f in dataclasses.fields(Noise)})
    return Noise(**{k: number(v, f"{where} noise.{k}", minimum=0.0) for k, v in noise_data.items()})


def scenario_from_mapping(data: Mapping[str, Any], source: str) -> Scenario:
    check_keys(data, _TOP_KEYS, source, optional=_OPTIONAL_KEYS)
    where = f"{source}:"
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where} name: expected a non-empty string")
    pcc_rate = _pcc_rate(data, where)
    wagon_count, wagon_mass = _wagons(data, where)
    parameters = data.get("parameters", "locomotive.yaml")
    if not isinstance(parameters, str):
        raise ConfigError(f"{where} parameters: expected a file name")
    return Scenario(
        name=name,
        description=str(data.get("description", "")),
        duration_s=_duration(data, where, pcc_rate),
        pcc_rate_hz=pcc_rate,
        substeps=int(
            within(
                data.get("substeps", 1),
                f"{where} substeps",
                1,
                MAX_SUBSTEPS,
                integer=True,
                why="integrator steps per PCC period; the step's error is first order in h",
            )
        ),
        initial_velocity_mps=within(
            data["initial_velocity_mps"],
            f"{where} initial_velocity_mps",
            *INITIAL_VELOCITY_RANGE_MPS,
            unit="m/s",
            why="above any freight service speed",
        ),
        rail_angle_rad=number(data["rail_angle_rad"], f"{where} rail_angle_rad", unit="rad", minimum=-0.1, maximum=0.1),
        notch_schedule=_schedule(data["notch"], f"{where} notch", "notch", _notch_entry),
        adhesion_schedule=_schedule(
            data["adhesion"], f"{where} adhesion", "level | condition | polach", adhesion_value
        ),
        noise=_noise(data, where),
        radar_rate_hz=_radar_rate(data, where, pcc_rate),
        seed=int(within(data["seed"], f"{where} seed", *SEED_RANGE, integer=True, why="a 32-bit unsigned integer")),
        controller=_kind_section(data.get("controller", "none"), f"{where} controller", CONTROLLER_KINDS),
        estimator=_kind_section(data.get("estimator", "none"), f"{where} estimator", ESTIMATOR_KINDS),
        wagon_count=wagon_count,
        wagon_mass_each_kg=wagon_mass,
        parameters_file=parameters,
        source=source,
        wheel_radius_error=_radius_errors(data.get("wheel_radius_error", [0.0] * 4), f"{where} wheel_radius_error"),
    )


def scenario_from_text(text: str, source: str) -> Scenario:
    """A scenario from its YAML text (as carried by a bag's or the graph's `scenario` topic)."""
    return scenario_from_mapping(parse_yaml(text, source), source)


def load_scenario(path: Path | str) -> Scenario:
    """Read and validate a scenario file."""
    return scenario_from_mapping(read_yaml(path), str(path))
