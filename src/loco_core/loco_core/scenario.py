"""Scenario files (config/scenarios/*.yaml): what to simulate, with one-line errors naming the key."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from loco_core.errors import ConfigError
from loco_core.params import (ADHESION_LEVEL_NAMES, CONFIG_DIR, LocoParameters, check_keys, load_parameters,
                              number, read_yaml)
from loco_core.traction import NOTCH_MAX

CONTROLLER_KINDS = ("none", "seed", "rule_based", "pi_constant", "pi_single_curve", "robust")
ESTIMATOR_KINDS = ("none", "simplified", "full", "both")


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
    adhesion_schedule: tuple[tuple[float, str], ...]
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

    def level_at(self, t: float) -> str:
        return _schedule_value(self.adhesion_schedule, t)

    def parameters(self) -> LocoParameters:
        """The Appendix B parameters with this scenario's wagons."""
        path = Path(self.parameters_file)
        if not path.is_absolute():
            path = CONFIG_DIR / path
        params = load_parameters(path)
        wagons = params.wagons
        per_wagon_inertia = wagons.I_W / wagons.n_wagons
        params = dataclasses.replace(params, wagons=dataclasses.replace(
            wagons, n_wagons=self.wagon_count, m_W=self.wagon_count * self.wagon_mass_each_kg,
            I_W=self.wagon_count * per_wagon_inertia))
        if any(self.wheel_radius_error):
            params = dataclasses.replace(params, wheel_radius_error=self.wheel_radius_error)
        return params


def _schedule_value(schedule, t: float):
    value = schedule[0][1]
    for start, v in schedule:
        if t + 1e-12 >= start:
            value = v
    return value


_TOP_KEYS = {"name", "duration_s", "pcc_rate_hz", "initial_velocity_mps", "rail_angle_rad", "notch", "adhesion",
             "seed"}
_OPTIONAL_KEYS = {"description", "substeps", "noise", "radar_rate_hz", "controller", "estimator", "wagons",
                  "parameters", "wheel_radius_error"}
MAX_WHEEL_RADIUS_ERROR = 0.1
"""A rolling radius more than 10 % off geometry.r is a different wheel, not wear."""


def _schedule(data: Any, where: str, key: str, check) -> tuple:
    if not isinstance(data, list) or not data:
        raise ConfigError(f"{where}: expected a non-empty list of {{t: seconds, {key}: ...}}")
    entries = []
    for i, item in enumerate(data):
        w = f"{where}[{i}]"
        if not isinstance(item, Mapping):
            raise ConfigError(f"{w}: expected a mapping {{t: ..., {key}: ...}}")
        check_keys(item, {"t", key}, w)
        t = number(item["t"], f"{w}.t", unit="s", minimum=0.0)
        entries.append((t, check(item[key], f"{w}.{key}")))
    times = [t for t, _ in entries]
    if times[0] != 0.0 or times != sorted(times):
        raise ConfigError(f"{where}: times must start at 0 and increase, got {times}")
    return tuple(entries)


def _level(value: Any, where: str) -> str:
    if value not in ADHESION_LEVEL_NAMES:
        raise ConfigError(f"{where}: unknown adhesion level {value!r} (expected one of {', '.join(ADHESION_LEVEL_NAMES)})")
    return value


def _notch(value: Any, where: str) -> int:
    return int(number(value, where, minimum=0, integer=True, maximum=NOTCH_MAX))


def _radius_errors(data: Any, where: str) -> tuple[float, float, float, float]:
    if not isinstance(data, list) or len(data) != 4:
        raise ConfigError(f"{where}: expected 4 fractions, one per wheelset [11, 12, 21, 22], got {data!r}")
    return tuple(number(v, f"{where}[{i}]", minimum=-MAX_WHEEL_RADIUS_ERROR, maximum=MAX_WHEEL_RADIUS_ERROR)
                 for i, v in enumerate(data))


def _kind_section(data: Any, where: str, kinds: tuple[str, ...]) -> Mapping[str, Any]:
    if isinstance(data, str):
        data = {"kind": data}
    if not isinstance(data, Mapping) or "kind" not in data:
        raise ConfigError(f"{where}: expected a mapping with a 'kind' ({', '.join(kinds)})")
    if data["kind"] not in kinds:
        raise ConfigError(f"{where}.kind: unknown kind {data['kind']!r} (expected one of {', '.join(kinds)})")
    return dict(data)


def scenario_from_mapping(data: Mapping[str, Any], source: str) -> Scenario:
    check_keys(data, _TOP_KEYS, source, optional=_OPTIONAL_KEYS)
    where = f"{source}:"
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where} name: expected a non-empty string")
    noise_data = data.get("noise", {}) or {}
    if not isinstance(noise_data, Mapping):
        raise ConfigError(f"{where} noise: expected a mapping")
    noise_fields = {f.name for f in dataclasses.fields(Noise)}
    check_keys(noise_data, set(), f"{where} noise", optional=noise_fields)
    noise = Noise(**{k: number(v, f"{where} noise.{k}", minimum=0.0) for k, v in noise_data.items()})
    wagons = data.get("wagons", {"count": 1, "mass_each_kg": 15000.0})
    if not isinstance(wagons, Mapping):
        raise ConfigError(f"{where} wagons: expected a mapping {{count, mass_each_kg}}")
    check_keys(wagons, {"count", "mass_each_kg"}, f"{where} wagons")
    pcc_rate = number(data["pcc_rate_hz"], f"{where} pcc_rate_hz", unit="Hz", minimum=0.0, strict=True)
    parameters = data.get("parameters", "locomotive.yaml")
    if not isinstance(parameters, str):
        raise ConfigError(f"{where} parameters: expected a file name")
    return Scenario(
        name=name,
        description=str(data.get("description", "")),
        duration_s=number(data["duration_s"], f"{where} duration_s", unit="s", minimum=0.0, strict=True),
        pcc_rate_hz=pcc_rate,
        substeps=int(number(data.get("substeps", 1), f"{where} substeps", minimum=1, integer=True)),
        initial_velocity_mps=number(data["initial_velocity_mps"], f"{where} initial_velocity_mps", unit="m/s",
                                    minimum=0.0),
        rail_angle_rad=number(data["rail_angle_rad"], f"{where} rail_angle_rad", unit="rad", minimum=-0.1,
                              maximum=0.1),
        notch_schedule=_schedule(data["notch"], f"{where} notch", "notch", _notch),
        adhesion_schedule=_schedule(data["adhesion"], f"{where} adhesion", "level", _level),
        noise=noise,
        radar_rate_hz=number(data.get("radar_rate_hz", pcc_rate), f"{where} radar_rate_hz", unit="Hz", minimum=0.0,
                             strict=True, maximum=pcc_rate),
        seed=int(number(data["seed"], f"{where} seed", minimum=0, integer=True)),
        controller=_kind_section(data.get("controller", "none"), f"{where} controller", CONTROLLER_KINDS),
        estimator=_kind_section(data.get("estimator", "none"), f"{where} estimator", ESTIMATOR_KINDS),
        wagon_count=int(number(wagons["count"], f"{where} wagons.count", minimum=1, integer=True)),
        wagon_mass_each_kg=number(wagons["mass_each_kg"], f"{where} wagons.mass_each_kg", unit="kg", minimum=0.0,
                                  strict=True),
        parameters_file=parameters,
        source=source,
        wheel_radius_error=_radius_errors(data.get("wheel_radius_error", [0.0] * 4), f"{where} wheel_radius_error"),
    )


def scenario_from_text(text: str, source: str) -> Scenario:
    """A scenario from its YAML text (as carried by a bag's or the graph's `scenario` topic)."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        raise ConfigError(f"{source}: the scenario is not valid YAML") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: the scenario is not a mapping")
    return scenario_from_mapping(data, source)


def load_scenario(path: Path | str) -> Scenario:
    """Read and validate a scenario file."""
    return scenario_from_mapping(read_yaml(path), str(path))
