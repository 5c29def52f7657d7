"""Sweep specs (config/sweeps/*.yaml): a base scenario and factors, expanded into cases.

    name: robustness                       # required: letters, digits, - and _
    description: ...                       # optional
    base: ../scenarios/sec5_6.yaml         # required: a scenario file, relative to this file
    set: {duration_s: 8.0}                 # optional: scenario keys replaced in the base for every case
    draws: 64                              # optional (1): random draws per grid point
    seed: 13                               # optional (0): seeds the random draws
    worst: 3                               # optional (3): worst cases per controller kind kept with a bag
    keep_bags: false                       # optional: keep every case's bag
    factors:                               # required
      controller: [none, rule_based, seed] # a list: a grid (every value, crossed with the other lists)
      noise_scale: {uniform: [0.5, 2.0]}   # a one-key mapping: a seeded random draw per case

The cases are the grid's points times `draws`. Draw i gives every random factor the same
value at every grid point (the controllers meet the same conditions: paired comparisons);
each factor has its own random stream (seed, i, factor name), so adding a factor or
reordering them leaves the other draws as they were.

Factors (see FACTORS) and the distributions they accept:
  uniform: [low, high]   floats, rounded to 4 significant digits (wheel_radius_error: one
                         independent draw per wheelset)
  integers: [low, high]  whole numbers, both ends included
  choice: [v1, v2, ...]  any of the factor's values
  random_sequence: {values: [...], switches: [min, max], min_dwell_s: d, first: [...]}
                         adhesion and notch schedules: a number of switches in [min, max] at
                         times at least d apart (and d from either end), each to a value other
                         than the one before; `first` (optional) limits the value at t = 0.
                         Adhesion values are level names, conditions (numbers) or
                         {uniform: [low, high]} (a condition drawn in the range, 4 digits);
                         `conditions: [low, high]` adds that range to `values` (which may then
                         be left out). Each switch picks one of the values, equally likely.
A case's scenario is validated as a scenario file is; every error is one line naming the
spec's key (or the case and the scenario key).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import AbstractSet, Any, Callable, Mapping, cast

import numpy as np
import yaml

from loco_core.errors import ConfigError
from loco_core.params import POLACH_BOUNDS, AdhesionLevel, number, read_yaml
from loco_core.scenario import (
    ADHESION_CHECKS,
    ADHESION_KINDS,
    CONTROLLER_KINDS,
    ESTIMATOR_KINDS,
    MAX_WHEEL_RADIUS_ERROR,
    scenario_from_mapping,
)
from loco_core.scenario import _OPTIONAL_KEYS as _SCENARIO_OPTIONAL, _TOP_KEYS as _SCENARIO_REQUIRED
from loco_core.traction import NOTCH_MAX

_TOP_REQUIRED = {"name", "base", "factors"}
_TOP_OPTIONAL = {"description", "set", "draws", "seed", "worst", "keep_bags"}
MAX_CASES = 100_000
SIGNIFICANT_DIGITS = 4
"""Random floats are rounded to this many significant digits (readable case files, stable ids)."""
SWITCH_TIME_DECIMALS = 3
"""Random switch times are rounded to this many decimals of a second (1 ms)."""


@dataclass(frozen=True)
class Case:
    """One closed loop of a sweep: its id (hash of the scenario), factor values and scenario."""

    id: str
    index: int
    factors: Mapping[str, Any]
    scenario: Mapping[str, Any]

    @property
    def text(self) -> str:
        """The scenario as a YAML file (what `loco offline` reads)."""
        text: str = yaml.safe_dump(dict(self.scenario), sort_keys=False)
        return text

    @property
    def controller(self) -> str:
        return _kind(self.scenario.get("controller", "none"))

    @property
    def estimator(self) -> str:
        return _kind(self.scenario.get("estimator", "none"))


@dataclass(frozen=True)
class SweepSpec:
    name: str
    description: str
    source: str
    base: Mapping[str, Any]
    grid: Mapping[str, list[Any]]
    random: Mapping[str, Mapping[str, Any]]
    factor_order: tuple[str, ...]
    draws: int = 1
    seed: int = 0
    worst: int = 3
    keep_bags: bool = False
    cases: tuple[Case, ...] = field(default=(), repr=False)


def _kind(section: Any) -> str:
    return section if isinstance(section, str) else str(section.get("kind", "none"))


def check_keys(
    data: Mapping[str, Any],
    required: AbstractSet[str],
    where: str,
    *,
    optional: AbstractSet[str] = frozenset(),
    what: str = "key",
) -> None:
    """Reject the first unknown and the first missing key, naming it after `where` (the mapping it is
    missing from): `x.yaml: missing key 'base'`, never `x.yaml.base: ...` as if it were there."""
    unknown = sorted(map(str, set(data) - required - optional))
    if unknown:
        raise ConfigError(
            f"{where}: unknown {what} {unknown[0]!r} (expected one of: {', '.join(sorted(required | optional))})"
        )
    missing = sorted(required - set(data))
    if missing:
        raise ConfigError(f"{where}: missing {what} {missing[0]!r} (required: {', '.join(sorted(required))})")


# --------------------------------------------------------------------- factor values
def _float(
    minimum: float | None = None, maximum: float | None = None, strict: bool = False, unit: str = ""
) -> Callable[[Any, str], float]:
    def check(value: Any, where: str) -> float:
        return number(value, where, unit=unit, minimum=minimum, maximum=maximum, strict=strict)

    return check


def _int(minimum: int | None = None, maximum: int | None = None) -> Callable[[Any, str], int]:
    def check(value: Any, where: str) -> int:
        return int(number(value, where, minimum=minimum, maximum=maximum, integer=True))

    return check


def _controller(value: Any, where: str) -> dict[str, Any]:
    section = {"kind": value} if isinstance(value, str) else value
    if not isinstance(section, Mapping) or section.get("kind") not in CONTROLLER_KINDS:
        raise ConfigError(
            f"{where}: expected a controller kind ({', '.join(CONTROLLER_KINDS)}) "
            f"or a controller mapping with one, got {value!r}"
        )
    return dict(section)


def _estimator(value: Any, where: str) -> str:
    if value not in ESTIMATOR_KINDS:
        raise ConfigError(f"{where}: expected an estimator kind ({', '.join(ESTIMATOR_KINDS)}), got {value!r}")
    kind: str = value
    return kind


def _schedule_value(key: str, check_item: Callable[[Any, str], Any]) -> Callable[[Any, str], Any]:
    def check(value: Any, where: str) -> Any:
        if isinstance(value, list):
            if not value:
                raise ConfigError(f"{where}: expected a non-empty schedule [{{t: seconds, {key}: ...}}, ...]")
            out: list[dict[str, Any]] = []
            for i, item in enumerate(value):
                if not isinstance(item, Mapping):
                    raise ConfigError(f"{where}[{i}]: expected a mapping {{t: seconds, {key}: ...}}")
                check_keys(item, {"t", key}, f"{where}[{i}]")
                out.append(
                    {
                        "t": number(item["t"], f"{where}[{i}].t", unit="s", minimum=0.0),
                        key: check_item(item[key], f"{where}[{i}].{key}"),
                    }
                )
            return out
        return check_item(value, where)

    return check


def _adhesion_kind(item: Mapping[str, Any], where: str) -> str:
    """The one ADHESION_KINDS key of an adhesion entry (a schedule item, or a value without t)."""
    kinds = [k for k in ADHESION_KINDS if k in item]
    if len(kinds) != 1:
        what = f"got {' and '.join(repr(k) for k in kinds)}" if kinds else "got neither"
        raise ConfigError(f"{where}: expected one of level, condition, polach, {what}")
    return kinds[0]


def _adhesion_plain(kind: str, value: Any, where: str) -> Any:
    """An adhesion entry's value, checked as the scenario checks it, as plain YAML data (a case file's)."""
    checked = ADHESION_CHECKS[kind](value, where)
    if isinstance(checked, AdhesionLevel):
        return {k: getattr(checked, k) for k in POLACH_BOUNDS}
    return checked


def _adhesion_item(item: Any, where: str) -> dict[str, Any]:
    """One adhesion schedule entry {t, level | condition | polach}."""
    if not isinstance(item, Mapping):
        raise ConfigError(f"{where}: expected a mapping {{t: seconds, level | condition | polach: ...}}")
    check_keys(item, {"t"}, where, optional=set(ADHESION_KINDS))
    kind = _adhesion_kind(item, where)
    return {
        "t": number(item["t"], f"{where}.t", unit="s", minimum=0.0),
        kind: _adhesion_plain(kind, item[kind], f"{where}.{kind}"),
    }


def _adhesion(value: Any, where: str) -> Any:
    """The adhesion factor's value: a schedule, or throughout one level name, condition (a number) or
    {level | condition | polach: ...}."""
    if isinstance(value, list):
        if not value:
            raise ConfigError(f"{where}: expected a non-empty schedule [{{t: seconds, level: ...}}, ...]")
        return [_adhesion_item(item, f"{where}[{i}]") for i, item in enumerate(value)]
    if isinstance(value, Mapping):
        check_keys(value, set(), where, optional=set(ADHESION_KINDS))
        kind = _adhesion_kind(value, where)
        return {kind: _adhesion_plain(kind, value[kind], f"{where}.{kind}")}
    kind = "level" if isinstance(value, str) else "condition"
    return _adhesion_plain(kind, value, where)


def _adhesion_entry(t: float, value: Any) -> dict[str, Any]:
    """The schedule entry that sets one adhesion value (as _adhesion returns it) from time t."""
    if isinstance(value, Mapping):
        return {"t": t, **copy.deepcopy(dict(value))}
    return {"t": t, "level" if isinstance(value, str) else "condition": value}


def _radius(value: Any, where: str) -> float | list[float]:
    if isinstance(value, list):
        if len(value) != 4:
            raise ConfigError(f"{where}: expected one fraction or 4, one per wheelset [11, 12, 21, 22], got {value!r}")
        return [
            number(v, f"{where}[{i}]", minimum=-MAX_WHEEL_RADIUS_ERROR, maximum=MAX_WHEEL_RADIUS_ERROR)
            for i, v in enumerate(value)
        ]
    return number(value, where, minimum=-MAX_WHEEL_RADIUS_ERROR, maximum=MAX_WHEEL_RADIUS_ERROR)


@dataclass(frozen=True)
class Factor:
    check: Callable[[Any, str], Any]
    distributions: frozenset[str]
    help: str


FACTORS: dict[str, Factor] = {
    "controller": Factor(_controller, frozenset({"choice"}), "controller kind (or mapping); replaces the base's"),
    "estimator": Factor(_estimator, frozenset({"choice"}), "estimator kind; keeps the base's model_error"),
    "model_error": Factor(
        _float(0.0, 0.5), frozenset({"choice", "uniform"}), "estimator parameter error fraction (the seed's 0.02)"
    ),
    "adhesion": Factor(
        _adhesion,
        frozenset({"choice", "random_sequence"}),
        "adhesion schedule, or one level, condition or Polach parameter set throughout",
    ),
    "notch": Factor(
        _schedule_value("notch", _int(0, NOTCH_MAX)),
        frozenset({"choice", "integers", "random_sequence"}),
        "notch schedule, or one notch throughout",
    ),
    "wagon_count": Factor(_int(1, 200), frozenset({"choice", "integers"}), "number of wagons"),
    "wagon_mass_each_kg": Factor(
        _float(0.0, 200e3, strict=True, unit="kg"), frozenset({"choice", "uniform"}), "mass of each wagon, kg"
    ),
    "rail_angle_rad": Factor(
        _float(-0.1, 0.1, unit="rad"), frozenset({"choice", "uniform"}), "grade, rad (uphill positive)"
    ),
    "initial_velocity_mps": Factor(
        _float(0.0, 40.0, unit="m/s"), frozenset({"choice", "uniform"}), "initial speed, m/s"
    ),
    "noise_scale": Factor(
        _float(0.0, 100.0), frozenset({"choice", "uniform"}), "factor on every sensor noise sigma of the base"
    ),
    "wheel_radius_error": Factor(
        _radius, frozenset({"choice", "uniform"}), "rolling radius error (wear): one fraction for all wheelsets or 4"
    ),
    "seed": Factor(_int(0, 2**32 - 1), frozenset({"choice", "integers"}), "noise and model-error seed"),
}
APPLY_ORDER = tuple(FACTORS)
"""Factors are applied in this order (estimator before model_error)."""


# ----------------------------------------------------------------------- distributions
def _pair(value: Any, where: str, integer: bool = False) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise ConfigError(f"{where}: expected [low, high], got {value!r}")
    low, high = (number(v, f"{where}[{i}]", integer=integer) for i, v in enumerate(value))
    if low > high:
        raise ConfigError(f"{where}: low must be <= high, got {value!r}")
    return (int(low), int(high)) if integer else (low, high)


def _check_distribution(name: str, data: Mapping[str, Any], where: str, duration_s: float) -> dict[str, Any]:
    factor = FACTORS[name]
    if len(data) != 1:
        raise ConfigError(
            f"{where}: a random factor is one of {{{', '.join(sorted(factor.distributions))}: ...}}, "
            f"got keys {sorted(data)}"
        )
    ((kind, arg),) = data.items()
    w = f"{where}.{kind}"
    if kind not in factor.distributions:
        raise ConfigError(
            f"{w}: not a distribution for {name} (expected one of {', '.join(sorted(factor.distributions))})"
        )
    if kind == "uniform":
        low, high = _pair(arg, w)
        probe = [low] * 4 if name == "wheel_radius_error" else low
        factor.check(probe, f"{w}[0]")
        factor.check([high] * 4 if name == "wheel_radius_error" else high, f"{w}[1]")
        return {"uniform": (low, high)}
    if kind == "integers":
        low, high = _pair(arg, w, integer=True)
        factor.check(low, f"{w}[0]")
        factor.check(high, f"{w}[1]")
        return {"integers": (low, high)}
    if kind == "choice":
        if not isinstance(arg, list) or not arg:
            raise ConfigError(f"{w}: expected a non-empty list of values")
        return {"choice": [factor.check(v, f"{w}[{i}]") for i, v in enumerate(arg)]}
    return {"random_sequence": _check_sequence(name, arg, w, duration_s)}


def _condition_range(value: Any, where: str) -> tuple[float, float]:
    low, high = _pair(value, where)
    for i, end in enumerate((low, high)):
        ADHESION_CHECKS["condition"](end, f"{where}[{i}]")
    return low, high


def _sequence_item(name: str, value: Any, where: str) -> Any:
    """A value of a random sequence: the factor's value, or for adhesion {uniform: [low, high]} (a condition range)."""
    if name != "adhesion":
        return _int(0, NOTCH_MAX)(value, where)
    if isinstance(value, Mapping) and "uniform" in value:
        check_keys(value, {"uniform"}, where)
        return {"uniform": _condition_range(value["uniform"], f"{where}.uniform")}
    return _adhesion(value, where)


def _sequence_items(name: str, values: Any, where: str) -> list[Any]:
    if not isinstance(values, list) or not values:
        raise ConfigError(f"{where}: expected a non-empty list of values")
    return [_sequence_item(name, v, f"{where}[{i}]") for i, v in enumerate(values)]


def _is_range(item: Any) -> bool:
    return isinstance(item, Mapping) and "uniform" in item


def _check_sequence(name: str, arg: Any, w: str, duration_s: float) -> dict[str, Any]:
    adhesion = name == "adhesion"
    if not isinstance(arg, Mapping):
        raise ConfigError(f"{w}: expected a mapping {{values, switches, min_dwell_s, first}}")
    if adhesion:
        check_keys(arg, {"switches", "min_dwell_s"}, w, optional={"values", "conditions", "first"})
        if "values" not in arg and "conditions" not in arg:
            raise ConfigError(f"{w}: missing key 'values' or 'conditions' (at least one)")
    else:
        check_keys(arg, {"values", "switches", "min_dwell_s"}, w, optional={"first"})
    values = _sequence_items(name, arg["values"], f"{w}.values") if "values" in arg else []
    if "conditions" in arg:
        values.append({"uniform": _condition_range(arg["conditions"], f"{w}.conditions")})
    distinct = {json.dumps(v, sort_keys=True) for v in values}
    if len(distinct) < 2 and not any(_is_range(v) and v["uniform"][0] < v["uniform"][1] for v in values):
        raise ConfigError(
            f"{w}.{'values' if 'values' in arg else 'conditions'}: expected at least two different "
            f"values{' or a range of conditions' if adhesion else ''}"
        )
    first = _sequence_items(name, arg["first"], f"{w}.first") if "first" in arg else values
    low, high = _pair(arg["switches"], f"{w}.switches", integer=True)
    if low < 0:
        raise ConfigError(f"{w}.switches: must be >= 0, got {arg['switches']!r}")
    dwell = number(arg["min_dwell_s"], f"{w}.min_dwell_s", unit="s", minimum=0.0)
    if (high + 1) * dwell > duration_s:
        raise ConfigError(
            f"{w}.min_dwell_s: {high} switches at least {dwell:g} s apart do not fit in duration_s = {duration_s:g} s"
        )
    return {"values": values, "first": first, "switches": (low, high), "min_dwell_s": dwell}


def _round(x: float) -> float:
    return float(f"{x:.{SIGNIFICANT_DIGITS}g}")


def _draw(name: str, dist: Mapping[str, Any], rng: np.random.Generator, duration_s: float) -> Any:
    ((kind, arg),) = dist.items()
    if kind == "uniform":
        low, high = arg
        if name == "wheel_radius_error":
            return [_round(x) for x in rng.uniform(low, high, 4)]
        return _round(rng.uniform(low, high))
    if kind == "integers":
        return int(rng.integers(arg[0], arg[1] + 1))
    if kind == "choice":
        return copy.deepcopy(arg[int(rng.integers(len(arg)))])
    k = int(rng.integers(arg["switches"][0], arg["switches"][1] + 1))
    dwell = arg["min_dwell_s"]
    free = duration_s - (k + 1) * dwell
    times = [0.0] + [
        round(float(u) + (i + 1) * dwell, SWITCH_TIME_DECIMALS)
        for i, u in enumerate(np.sort(rng.uniform(0.0, free, k)))
    ]
    entry = _adhesion_entry if name == "adhesion" else (lambda t, v: {"t": t, "notch": v})  # noqa: E731
    value = _sequence_value(arg["first"][int(rng.integers(len(arg["first"])))], None, rng)
    schedule = [entry(0.0, value)]
    for t in times[1:]:
        others = [v for v in arg["values"] if _is_range(v) or v != value]
        value = _sequence_value(others[int(rng.integers(len(others)))], value, rng)
        schedule.append(entry(t, value))
    return schedule


def _sequence_value(item: Any, previous: Any, rng: np.random.Generator) -> Any:
    """A random sequence's item as a value: itself, or for a range of conditions a draw in it other than `previous`
    (a range of one value gives that value)."""
    if not _is_range(item):
        return copy.deepcopy(item)
    low, high = item["uniform"]
    value = _round(rng.uniform(low, high))
    for _ in range(100):  # a 4-digit draw equal to the value before: draw again
        if value != previous or low == high:
            break
        value = _round(rng.uniform(low, high))
    return value


def draw_stream(seed: int, draw: int, name: str) -> np.random.Generator:
    """The random stream of one factor in one draw."""
    return np.random.default_rng([seed, draw, zlib.crc32(name.encode())])


# ----------------------------------------------------------------------- applying
def apply_factor(scenario: dict[str, Any], name: str, value: Any) -> None:
    """Set one factor's value in a scenario mapping (in place)."""
    if name == "controller":
        scenario["controller"] = dict(value)
    elif name == "estimator":
        base = scenario.get("estimator", "none")
        scenario["estimator"] = {**({"kind": base} if isinstance(base, str) else dict(base)), "kind": value}
    elif name == "model_error":
        base = scenario.get("estimator", "none")
        scenario["estimator"] = {**({"kind": base} if isinstance(base, str) else dict(base)), "model_error": value}
    elif name == "adhesion":
        scenario[name] = copy.deepcopy(value) if isinstance(value, list) else [_adhesion_entry(0.0, value)]
    elif name == "notch":
        scenario[name] = copy.deepcopy(value) if isinstance(value, list) else [{"t": 0.0, "notch": value}]
    elif name in ("wagon_count", "wagon_mass_each_kg"):
        wagons = dict(scenario.get("wagons", {"count": 1, "mass_each_kg": 15000.0}))
        wagons["count" if name == "wagon_count" else "mass_each_kg"] = value
        scenario["wagons"] = wagons
    elif name == "noise_scale":
        noise = scenario.get("noise") or {}
        scenario["noise"] = {k: float(f"{float(v) * value:.6g}") for k, v in noise.items()}
    elif name == "wheel_radius_error":
        scenario["wheel_radius_error"] = list(value) if isinstance(value, list) else [value] * 4
    else:  # rail_angle_rad, initial_velocity_mps, seed
        scenario[name] = value


def case_id(scenario: Mapping[str, Any]) -> str:
    """Hash of everything that decides the run (the scenario without its name and description)."""
    decisive = {k: v for k, v in scenario.items() if k not in ("name", "description")}
    text = json.dumps(decisive, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _entry_label(item: Mapping[str, Any]) -> str:
    """A schedule entry's value: a level name or notch as it is, a condition to 4 digits, Polach parameters as
    polach(k_A=...,...)."""
    kind = next(k for k in item if k != "t")
    value = item[kind]
    if kind == "polach":
        return f"polach({label(value)})"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def label(value: Any) -> str:
    """A factor value as a short string for tables."""
    if isinstance(value, list) and value and isinstance(value[0], Mapping):
        return " ".join(f"{_entry_label(item)}@{item['t']:g}" for item in value)
    if isinstance(value, Mapping) and "kind" in value:
        rest = {k: v for k, v in value.items() if k != "kind"}
        return str(value["kind"]) + (f"({label(rest)})" if rest else "")
    if isinstance(value, Mapping):
        return ",".join(f"{k}={label(v)}" for k, v in value.items())
    if isinstance(value, list):
        return "[" + ",".join(label(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


# ------------------------------------------------------------------------- loading
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


def spec_from_mapping(data: Mapping[str, Any], source: str, base_dir: Path) -> SweepSpec:
    """Validate a spec mapping and expand its cases (base paths relative to base_dir)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: expected a mapping at the top level")
    check_keys(data, _TOP_REQUIRED, source, optional=_TOP_OPTIONAL)
    where = f"{source}:"
    name = data["name"]
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(f"{where} name: expected letters, digits, - and _, got {name!r}")
    base_ref = data["base"]
    if not isinstance(base_ref, str):
        raise ConfigError(f"{where} base: expected a scenario file name")
    base_path = Path(base_ref) if Path(base_ref).is_absolute() else base_dir / base_ref
    if not base_path.is_file():
        raise ConfigError(f"{where} base: scenario file not found: {base_path}")
    base = dict(read_yaml(base_path))
    overrides = data.get("set", {}) or {}
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"{where} set: expected a mapping of scenario keys")
    check_keys(overrides, set(), f"{where} set", optional=_SCENARIO_REQUIRED | _SCENARIO_OPTIONAL, what="scenario key")
    check_keys(
        base,
        _SCENARIO_REQUIRED - set(overrides),
        f"{where} base {base_ref}",
        optional=_SCENARIO_OPTIONAL | set(overrides),
        what="scenario key",
    )
    base.update(copy.deepcopy(dict(overrides)))
    checked = scenario_from_mapping(base, f"{source}: base {base_ref} with set")
    duration = checked.duration_s

    draws = int(number(data.get("draws", 1), f"{where} draws", minimum=1, integer=True))
    seed = int(number(data.get("seed", 0), f"{where} seed", minimum=0, integer=True))
    worst = int(number(data.get("worst", 3), f"{where} worst", minimum=0, integer=True))
    keep_bags = data.get("keep_bags", False)
    if not isinstance(keep_bags, bool):
        raise ConfigError(f"{where} keep_bags: expected true or false, got {keep_bags!r}")
    factors = data["factors"]
    if not isinstance(factors, Mapping) or not factors:
        raise ConfigError(f"{where} factors: expected a non-empty mapping of factor: values")
    grid: dict[str, list[Any]] = {}
    random: dict[str, dict[str, Any]] = {}
    for fname, values in factors.items():
        w = f"{where} factors.{fname}"
        if fname not in FACTORS:
            raise ConfigError(f"{w}: unknown factor (expected one of: {', '.join(FACTORS)})")
        if isinstance(values, list):
            if not values:
                raise ConfigError(f"{w}: expected a non-empty list of values (a grid)")
            grid[fname] = [FACTORS[fname].check(v, f"{w}[{i}]") for i, v in enumerate(values)]
        elif isinstance(values, Mapping):
            random[fname] = _check_distribution(fname, values, w, duration)
        else:
            raise ConfigError(f"{w}: expected a list (grid) or a one-key mapping (random draw), got {values!r}")
    if draws > 1 and not random:
        raise ConfigError(f"{where} draws: {draws} draws but no random factor: the draws would be identical")
    count = draws * math.prod(len(v) for v in grid.values())
    if count > MAX_CASES:
        raise ConfigError(f"{where} factors: {count} cases, more than {MAX_CASES}")
    spec = SweepSpec(
        name=name,
        description=str(data.get("description", "")),
        source=source,
        base=base,
        grid=grid,
        random=random,
        factor_order=tuple(factors),
        draws=draws,
        seed=seed,
        worst=worst,
        keep_bags=keep_bags,
    )
    return _with_cases(spec, duration)


def _with_cases(spec: SweepSpec, duration_s: float) -> SweepSpec:
    names = list(spec.grid)
    points = list(itertools.product(*(spec.grid[n] for n in names)))
    cases: list[Case] = []
    seen: dict[str, int] = {}
    for draw in range(spec.draws):
        drawn = {n: _draw(n, dist, draw_stream(spec.seed, draw, n), duration_s) for n, dist in spec.random.items()}
        for point in points:
            values = {**dict(zip(names, point)), **drawn}
            factors = {n: values[n] for n in spec.factor_order}
            scenario = cast(dict[str, Any], copy.deepcopy(spec.base))  # a dict (spec_from_mapping)
            for n in APPLY_ORDER:
                if n in factors:
                    apply_factor(scenario, n, factors[n])
            index = len(cases)
            where = f"{spec.source}: case {index} ({', '.join(f'{k}={label(v)}' for k, v in factors.items())})"
            scenario_from_mapping(scenario, where)
            cid = case_id(scenario)
            if cid in seen:
                raise ConfigError(
                    f"{spec.source}: factors: cases {seen[cid]} and {index} are the same scenario "
                    f"(id {cid}): a grid value repeats or a draw came out the same"
                )
            seen[cid] = index
            scenario = {
                "name": f"{spec.name}-{cid}",
                "description": f"case {index} of sweep {spec.name}: "
                + "; ".join(f"{k}={label(v)}" for k, v in factors.items()),
                **{k: v for k, v in scenario.items() if k not in ("name", "description")},
            }
            cases.append(Case(id=cid, index=index, factors=factors, scenario=scenario))
    return SweepSpec(**{**spec.__dict__, "cases": tuple(cases)})


def load_spec(path: Path | str) -> SweepSpec:
    """Read, validate and expand a sweep spec file."""
    path = Path(path)
    return spec_from_mapping(read_yaml(path), str(path), path.parent)
