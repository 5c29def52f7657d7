"""The robust-controller targets (docs/controller.md) per controller variant, from a sweep's results.jsonl.

    python -m loco_sweep.targets DIR/results.jsonl     # two markdown tables on stdout

Per excursion event the worst axle's suppression time (`suppression_s`: from the event
to the axle's last sample above 1.25 x the true Polach peak before the next event, the whole
window if still above at its end): an event is within a limit when every axle is. The first
table gives the distributions; its estimator columns count the cases whose errors stay within
twice the seed's sec4_8 figures (the velocity's from the estimator's declared convergence, the one
the target judges, and over the whole run, beside the time it declared convergence). The second
judges each variant against the targets (TARGETS).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence, cast

import numpy as np

from loco_sweep.report import event_suppressions, has_suppression, schedule_level

TWICE_SEED = {
    "slip_ratio_max_abs_error": 2 * 0.026,
    "velocity_max_abs_error_mps": 2 * 0.008,
    "adhesion_force_max_abs_error_outside_transients_N": 2 * 250.0,
}
COLUMNS = (
    "controller",
    "cases",
    "events",
    "suppression per event (worst axle): median / p90 / max, s",
    "events <= 1.0 s",
    "events <= 1.4 s",
    "events still above at the window's end (counted as the window)",
    "max slip velocity: median / max, m/s",
    "cases >= 3 m/s",
    "utilisation where demand > adhesion: median / median with low or very low / min",
    "impulse / possible: median",
    "torsional max: median / max, m/s",
    "slip-ratio error <= 0.052",
    "velocity error <= 0.016 m/s: from declared convergence / whole run",
    "declared convergence: median / max, s",
    "force error outside transients <= 500 N",
    "failed",
)
VELOCITY_FROM_CONVERGENCE = "velocity_max_abs_error_from_convergence_mps"
"""The velocity target's figure (loco_sweep.case.velocity_windows): from the first sample the estimator no
longer flags STATUS_NOT_CONVERGED, the first the controller uses. Records without it (written before it) give
robustness's velocity_max_abs_error_mps, counted from EstimatorConfig.settle_time_s after the run's start: the
same sample when the estimator initialises on the first one, as every sweep case does."""


class TargetsError(Exception):
    """results.jsonl cannot be judged (no ok case, or records written before suppression_s)."""


@dataclass(frozen=True)
class Target:
    name: str
    value: Callable[[list[dict[str, Any]]], float | None]
    """The variant's figure, from its ok records' metrics."""
    met: Callable[[float], bool]
    text: Callable[[float], str]


def variant(record: dict[str, Any]) -> str:
    """The controller as the sweep's grid named it: its kind, and any settings beside the kind."""
    controller = record["factors"]["controller"]
    if isinstance(controller, str):
        return controller
    rest = {key: value for key, value in controller.items() if key != "kind"}
    kind: str = controller["kind"]
    return kind + (" " + json.dumps(rest, separators=(",", ":")) if rest else "")


def worst_axle_events(metrics: Sequence[dict[str, Any]]) -> np.ndarray:
    """Every excursion event's worst-axle suppression_s over the cases."""
    return np.array([v for m in metrics for v in event_suppressions(m)], dtype=float)


def _feeding_estimator(m: dict[str, Any]) -> dict[str, Any] | None:
    """The errors of the estimator that fed the controller (the first one)."""
    return next(iter((m.get("estimators") or {}).values()), None)


def _share_within(metrics: list[dict[str, Any]], limit: float) -> float | None:
    events = worst_axle_events(metrics)
    return float(np.mean(events <= limit)) if events.size else None


def _median_utilisation(metrics: list[dict[str, Any]]) -> float | None:
    used = [m["adhesion_utilisation"] for m in metrics if m["adhesion_utilisation"] is not None]
    return float(np.median(used)) if used else None


def _velocity_error(estimator: dict[str, Any]) -> float | None:
    """The velocity target's figure of one estimator's errors (VELOCITY_FROM_CONVERGENCE)."""
    if VELOCITY_FROM_CONVERGENCE in estimator:
        error: float | None = estimator[VELOCITY_FROM_CONVERGENCE]
        return error
    return estimator.get("velocity_max_abs_error_mps")


def _velocity_share(metrics: list[dict[str, Any]]) -> float | None:
    errors = [_velocity_error(_feeding_estimator(m) or {}) for m in metrics]
    limit = TWICE_SEED["velocity_max_abs_error_mps"]
    return float(np.mean([e is not None and e <= limit for e in errors])) if errors else None


def _levels(record: dict[str, Any]) -> set[str]:
    """The named adhesion levels of a case's schedule (a condition's nearest; explicit Polach parameters none)."""
    schedule = (record.get("scenario") or {}).get("adhesion") or ()
    return cast(set[str], {schedule_level(e) for e in schedule if isinstance(e, dict)} - {None})


def _percent(x: float | np.floating[Any]) -> str:
    return f"{100.0 * x:.1f} %"


TARGETS = (
    Target(
        "every axle's suppression <= 1.0 s, share of events (>= 99 %)",
        lambda ms: _share_within(ms, 1.0),
        lambda x: x >= 0.99,
        _percent,
    ),
    Target(
        "every axle's suppression <= 1.4 s, share of events (100 %)",
        lambda ms: _share_within(ms, 1.4),
        lambda x: x >= 1.0,
        _percent,
    ),
    Target(
        "max slip velocity (< 3 m/s in every case)",
        lambda ms: max(m["max_slip_velocity_all_mps"] for m in ms),
        lambda x: x < 3.0,
        lambda x: f"{x:.2f} m/s",
    ),
    Target(
        "median utilisation where demand > adhesion (>= 0.97)",
        _median_utilisation,
        lambda x: x >= 0.97,
        lambda x: f"{x:.3f}",
    ),
    Target(
        "velocity error <= 0.016 m/s from the estimator's declared convergence, share of cases (>= 90 %)",
        _velocity_share,
        lambda x: x >= 0.90,
        _percent,
    ),
)


def verdict(target: Target, metrics: list[dict[str, Any]]) -> str:
    """'value (met)' or 'value (**missed**)'; '-' when the variant has no figure for it."""
    value = target.value(metrics) if metrics else None
    if value is None:
        return "-"
    return f"{target.text(value)} ({'met' if target.met(value) else '**missed**'})"


def row(name: str, records: list[dict[str, Any]]) -> list[str]:
    ok = [r for r in records if r["status"] == "ok"]
    metrics = [r["metrics"] for r in ok]
    events = worst_axle_events(metrics)
    slip = np.array([m["max_slip_velocity_all_mps"] for m in metrics])
    used = [m["adhesion_utilisation"] for m in metrics if m["adhesion_utilisation"] is not None]
    low = [
        r["metrics"]["adhesion_utilisation"]
        for r in ok
        if r["metrics"]["adhesion_utilisation"] is not None and _levels(r) & {"low", "very_low"}
    ]
    impulse = [m["impulse_share_of_possible"] for m in metrics if m["impulse_share_of_possible"] is not None]
    torsion = np.array([max(m["torsional_amplitude_mps"]["max_mps"].values()) for m in metrics])
    estimates = [e for m in metrics for e in m["estimators"].values()]

    def within(key: str, value: Callable[[dict[str, Any]], float | None] | None = None) -> str:
        values = [(value or (lambda e: e.get(key)))(e) for e in estimates]
        return f"{sum(v is not None and v <= TWICE_SEED[key] for v in values)}/{len(estimates)}"

    velocity_limit = "velocity_max_abs_error_mps"
    whole = [e.get("velocity_max_abs_error_whole_run_mps") for e in estimates]
    converged = [e.get("declared_convergence_s") for e in estimates]
    velocity = (
        within(velocity_limit, _velocity_error)
        + " / "
        + (
            f"{sum(v is not None and v <= TWICE_SEED[velocity_limit] for v in whole)}/{len(estimates)}"
            if all(v is not None for v in whole) and whole
            else "-"
        )
    )

    def q(values: Sequence[float] | np.ndarray, fmt: str, *quantiles: Callable[[Any], object]) -> str:
        return " / ".join(format(f(values), fmt) for f in quantiles) if len(values) else "-"

    convergence = (
        q([c if c is not None else np.inf for c in converged], ".2f", np.median, np.max)
        if converged and all("declared_convergence_s" in e for e in estimates)
        else "-"
    )

    return [
        name,
        str(len(records)),
        str(events.size),
        q(events, ".2f", np.median, lambda v: np.percentile(v, 90), np.max),
        _percent(np.mean(events <= 1.0)) if events.size else "-",
        _percent(np.mean(events <= 1.4)) if events.size else "-",
        str(sum(not all(e["recovered"].values()) for m in metrics for e in m["excursion_events"])),
        q(slip, ".2f", np.median, np.max),
        str(int((slip >= 3.0).sum())),
        " / ".join(format(float(np.median(v)), ".3f") if v else "-" for v in (used, low))
        + (f" / {min(used):.3f}" if used else " / -"),
        q(impulse, ".3f", np.median),
        q(torsion, ".2f", np.median, np.max),
        within("slip_ratio_max_abs_error"),
        velocity,
        convergence,
        within("adhesion_force_max_abs_error_outside_transients_N"),
        str(len(records) - len(ok)),
    ]


def load_groups(results: Path) -> dict[str, list[dict[str, Any]]]:
    """The records per variant, in the order they first appear; TargetsError for records without suppression_s."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for line in results.read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            groups.setdefault(variant(record), []).append(record)
    stale = sum(r["status"] == "ok" and not has_suppression(r["metrics"]) for rs in groups.values() for r in rs)
    if stale:
        raise TargetsError(
            f"{results}: {stale} ok case(s) have no suppression_s (recorded by an older version): "
            "rerun the sweep into a new --out"
        )
    return groups


def table(results: Path) -> str:
    groups = load_groups(results)
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row(name, records)) + " |" for name, records in groups.items()]
    lines += ["", "| controller | " + " | ".join(t.name for t in TARGETS) + " |", "|" + "---|" * (len(TARGETS) + 1)]
    for name, records in groups.items():
        metrics = [r["metrics"] for r in records if r["status"] == "ok"]
        lines.append(f"| {name} | " + " | ".join(verdict(t, metrics) for t in TARGETS) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_file():
        print("usage: python -m loco_sweep.targets DIR/results.jsonl", file=sys.stderr)
        sys.exit(2)
    try:
        print(table(Path(sys.argv[1])))
    except TargetsError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
