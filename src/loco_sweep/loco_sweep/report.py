"""DIR/report.md, DIR/summary.json and DIR/plots/*.png of a sweep, per controller kind.

Distributions (ECDF plots, and median / 90th percentile / worst in the table) of the
robustness metrics (loco_analysis.robustness): suppression time (from an excursion
event to the last sample above 1.25 x the true peak), max slip velocity, adhesion
utilisation where the notch demands more than the rail gives, tractive impulse (and its
share of what was possible), torsional amplitude, and the estimator's slip-ratio error,
re-convergence time, velocity error (from its declared convergence and over the whole run) and
declared convergence time. The suppression time per axle (events, excursions, distribution and
the shares within 1.0 s and 1.4 s) and the wear effect (suppression against an axle's
rolling-radius error relative to the reference axle 22, binned at +-0.5 %). Then the worst
cases per controller kind (longest suppression, then highest slip velocity), each with the
`loco offline` command that reruns it from its scenario file, the failed cases with their
errors, and the rank correlation of the suppression time with each numeric factor.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence, cast

import numpy as np

from loco_sweep import numerics
from loco_sweep.case import case_dir
from loco_sweep.engine import rerun_details, worst_cases
from loco_sweep.spec import label
from loco_analysis.jsonsafe import json_safe
from loco_analysis.robustness import SUPPRESSION_LIMITS_S
from loco_core.params import ADHESION_LEVEL_NAMES

if TYPE_CHECKING:
    from loco_sweep.engine import SweepOutcome

CONTROLLER_ORDER = ("none", "rule_based", "pi_constant", "pi_single_curve", "seed")
AXLES = ("11", "12", "21", "22")
REAR = "22"
"""The reference axle: the seed's PI acts on it, the speed-differential PD makes the others follow its speed."""
WEAR_BIN = 0.005
"""Rolling-radius error relative to the reference beyond which a wheel counts as larger or smaller (0.5 %)."""
WEAR_BINS = ("smaller", "within", "larger")


def has_suppression(metrics: Mapping[str, Any]) -> bool:
    """A record with suppression_s per event and axle; older ones have time_above_s only."""
    return "max_suppression_s" in metrics


def event_suppressions(metrics: Mapping[str, Any], axle: str | None = None) -> list[float]:
    """Per excursion event: one axle's suppression_s, or with axle None the worst axle's."""
    events = metrics["excursion_events"]
    if axle is None:
        return [max(e["suppression_s"].values()) for e in events]
    return [e["suppression_s"][axle] for e in events]


def suppression_summary(values: Sequence[float]) -> dict[str, Any]:
    """n, median, p90, max and the shares within SUPPRESSION_LIMITS_S of some suppression times (None if none)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0, "median": None, "p90": None, "max": None, **{_share_key(x): None for x in SUPPRESSION_LIMITS_S}}
    return {
        "n": int(v.size),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "max": float(v.max()),
        **{_share_key(x): float(np.mean(v <= x)) for x in SUPPRESSION_LIMITS_S},
    }


def _share_key(limit: float) -> str:
    return f"share_within_{limit:g}_s"


def per_axle_breakdown(records: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per axle (and "worst", the worst axle per event) over the ok records' excursion events: the events, the
    excursions (suppression_s > 0), the unrecovered ones, and suppression_summary of its suppression_s."""
    metrics = [r["metrics"] for r in records if r["status"] == "ok" and has_suppression(r["metrics"])]
    out = {}
    for axle in (*AXLES, None):
        values = [v for m in metrics for v in event_suppressions(m, axle)]
        unrecovered = sum(
            (not all(e["recovered"].values())) if axle is None else (not e["recovered"][axle])
            for m in metrics
            for e in m["excursion_events"]
        )
        out[axle or "worst"] = {
            "events": len(values),
            "excursions": sum(v > 0.0 for v in values),
            "unrecovered": unrecovered,
            **suppression_summary(values),
        }
    return out


def radius_errors(scenario: Mapping[str, Any]) -> list[float]:
    """A case's wheelset rolling-radius errors [e11, e12, e21, e22] (none: zeros; one number: all four)."""
    e = scenario.get("wheel_radius_error", 0.0)
    return [float(e)] * 4 if isinstance(e, (int, float)) else [float(x) for x in e]


def relative_wear(e: Sequence[float]) -> dict[str, float]:
    """Per axle, its radius error relative to the reference: e_j - e_22 for the front axles, and
    e_22 - mean(e_11, e_12, e_21) for the rear (the front ones follow its speed)."""
    front = [a for a in AXLES if a != REAR]
    by_axle = dict(zip(AXLES, e))
    out = {a: by_axle[a] - by_axle[REAR] for a in front}
    out[REAR] = by_axle[REAR] - sum(by_axle[a] for a in front) / len(front)
    return out


def wear_bin(relative: float) -> str:
    """'smaller' below -WEAR_BIN, 'larger' above +WEAR_BIN, else 'within' (the bounds included)."""
    return "smaller" if relative < -WEAR_BIN else "larger" if relative > WEAR_BIN else "within"


def wear_effect(records: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """{"front"|"rear": {bin: suppression_summary + mean}} of every (event, axle) of the ok records, binned by
    the axle's relative_wear (front: axles 11, 12, 21 pooled)."""
    values: dict[str, dict[str, list[float]]] = {g: {b: [] for b in WEAR_BINS} for g in ("front", "rear")}
    for r in records:
        if r["status"] != "ok" or not has_suppression(r["metrics"]):
            continue
        relative = relative_wear(radius_errors(r["scenario"]))
        for axle in AXLES:
            group = "rear" if axle == REAR else "front"
            values[group][wear_bin(relative[axle])] += event_suppressions(r["metrics"], axle)
    return {
        g: {b: {**suppression_summary(v), "mean": float(np.mean(v)) if v else None} for b, v in bins.items()}
        for g, bins in values.items()
    }


def _has_wear(records: Sequence[Mapping[str, Any]]) -> bool:
    return any(r["status"] == "ok" and any(radius_errors(r["scenario"])) for r in records)


def _estimator(metrics: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The errors of the estimator that fed the controller (the first one)."""
    estimators = metrics.get("estimators") or {}
    return next(iter(estimators.values()), None)


def _est(key: str) -> Callable[[Mapping[str, Any]], float | None]:
    def get(metrics: Mapping[str, Any]) -> float | None:
        e = _estimator(metrics)
        value: float | None = None if e is None else e.get(key)
        return value

    return get


def _has_input_steps(metrics: Mapping[str, Any]) -> bool:
    e = _estimator(metrics)
    return bool(e and e.get("reconvergence"))


def _reconvergence(metrics: Mapping[str, Any]) -> float | None:
    """The max re-convergence time of a case whose estimator re-converged after every input step (else None)."""
    e = _estimator(metrics)
    if e is None or not _has_input_steps(metrics) or e.get("unconverged_steps", 0) > 0:
        return None
    worst: float | None = e.get("max_reconvergence_s")
    return worst


@dataclass(frozen=True)
class Metric:
    key: str
    title: str
    unit: str
    get: Callable[[Mapping[str, Any]], float | None]
    higher_is_better: bool = False
    scale: float = 1.0
    covers: str = ""
    """For a metric only some cases have: what those cases did ("re-converged ..."); `eligible` the others."""
    eligible: Callable[[Mapping[str, Any]], bool] | None = None


METRICS = (
    Metric(
        "max_suppression_s",
        "max suppression time (event to the last slip ratio > 1.25 x Polach peak)",
        "s",
        lambda m: m.get("max_suppression_s"),
    ),
    Metric("max_slip_velocity_mps", "max slip velocity", "m/s", lambda m: m["max_slip_velocity_all_mps"]),
    Metric(
        "adhesion_utilisation",
        "adhesion utilisation where demand exceeds adhesion",
        "-",
        lambda m: m["adhesion_utilisation"],
        higher_is_better=True,
    ),
    Metric(
        "impulse_share_of_possible",
        "tractive impulse / possible (min of demand, adhesion)",
        "-",
        lambda m: m["impulse_share_of_possible"],
        higher_is_better=True,
    ),
    Metric(
        "tractive_impulse_kNs",
        "tractive impulse",
        "kN s",
        lambda m: m["tractive_impulse_Ns"],
        higher_is_better=True,
        scale=1e-3,
    ),
    Metric(
        "torsional_amplitude_mps",
        "torsional amplitude r (omega_L - omega_R), max over axles",
        "m/s",
        lambda m: max(m["torsional_amplitude_mps"]["max_mps"].values()),
    ),
    Metric(
        "estimator_slip_ratio_error",
        "estimator slip-ratio error, max (after 0.35 s)",
        "-",
        _est("slip_ratio_max_abs_error"),
    ),
    Metric("estimator_slip_ratio_rms_error", "estimator slip-ratio error, RMS", "-", _est("slip_ratio_rms_error")),
    Metric(
        "estimator_velocity_error_mps",
        "estimator velocity error, max from its declared convergence",
        "m/s",
        _est("velocity_max_abs_error_from_convergence_mps"),
    ),
    Metric(
        "estimator_velocity_error_whole_run_mps",
        "estimator velocity error, max over the whole run",
        "m/s",
        _est("velocity_max_abs_error_whole_run_mps"),
    ),
    Metric(
        "estimator_declared_convergence_s",
        "estimator's declared convergence (STATUS_NOT_CONVERGED cleared)",
        "s",
        _est("declared_convergence_s"),
    ),
    Metric(
        "estimator_reconvergence_s",
        "estimator re-convergence after an input step, max",
        "s",
        _reconvergence,
        covers="re-converged after every input step",
        eligible=_has_input_steps,
    ),
)


def _values(records: Sequence[Mapping[str, Any]], metric: Metric) -> np.ndarray:
    out = []
    for r in records:
        if r["status"] == "ok":
            v = metric.get(r["metrics"])
            if v is not None and math.isfinite(v):
                out.append(v * metric.scale)
    return np.array(out, dtype=float)


def _coverage(records: Sequence[Mapping[str, Any]], metric: Metric) -> tuple[int, int]:
    """(cases with the metric, cases that could have it) among the ok records: e.g. how many of the cases
    with an input step re-converged after every one."""
    ok = [r["metrics"] for r in records if r["status"] == "ok"]
    possible = [m for m in ok if metric.eligible is None or metric.eligible(m)]
    return int(_values(records, metric).size), len(possible)


def coverage_title(metric: Metric, covered: int, possible: int) -> str:
    """The plot title of a metric only some cases have: "N of M cases re-converged ..."."""
    return f"{covered} of {possible} cases {metric.covers}"


def _controllers(records: Sequence[Mapping[str, Any]]) -> list[str]:
    kinds = {r["controller"] for r in records}
    return [k for k in CONTROLLER_ORDER if k in kinds] + sorted(kinds - set(CONTROLLER_ORDER))


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}g}"


def _numeric_factors(record: Mapping[str, Any]) -> dict[str, float]:
    """Factor values as numbers for rank correlations (derived for per-axle and wagon factors)."""
    f = record["factors"]
    s = record["scenario"]
    out: dict[str, float] = {}
    for name, value in f.items():
        if name == "wheel_radius_error":
            e = s["wheel_radius_error"]
            out["wheel_radius_error spread (max - min)"] = max(e) - min(e)
            out["wheel_radius_error 22 - mean(11, 12, 21)"] = e[3] - sum(e[:3]) / 3.0
        elif name in ("wagon_count", "wagon_mass_each_kg"):
            w = s["wagons"]
            out["trailing mass (kg)"] = w["count"] * w["mass_each_kg"]
        elif name == "adhesion":
            # conditions count by their nearest level; explicit Polach parameters not at all
            out["time in low or very_low adhesion (s)"] = _time_at_levels(s, ("low", "very_low"))
        elif name == "notch":
            schedule = s["notch"]
            ends = [e["t"] for e in schedule[1:]] + [s["duration_s"]]
            out["time-averaged notch"] = (
                sum((end - e["t"]) * e["notch"] for e, end in zip(schedule, ends)) / s["duration_s"]
            )
        elif name == "seed":  # a random-number seed: no order to correlate with
            continue
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[name] = float(value)
    return out


def schedule_level(entry: Mapping[str, Any]) -> str | None:
    """The named level an adhesion schedule entry is nearest to: a `level` itself, a `condition` (0..3 =
    very_low..dry) its nearest integer's (a half rounds up; the end levels beyond the ends), as the simulator's
    truth reports it (loco_core.scenario.nearest_level_name); None for explicit `polach` parameters."""
    if "level" in entry:
        level: str = entry["level"]
        return level
    if "condition" in entry:
        names = ADHESION_LEVEL_NAMES
        return names[min(max(math.floor(float(entry["condition"]) + 0.5), 0), len(names) - 1)]
    return None


def _time_at_levels(scenario: Mapping[str, Any], levels: Sequence[str]) -> float:
    schedule = scenario["adhesion"]
    ends = [e["t"] for e in schedule[1:]] + [scenario["duration_s"]]
    return float(sum(end - e["t"] for e, end in zip(schedule, ends) if schedule_level(e) in levels))


def _axle_suppression(record: Mapping[str, Any], axle: str) -> float:
    return float(sum(event_suppressions(record["metrics"], axle)))


def _radius_correlations(records: Sequence[Mapping[str, Any]]) -> dict[str, float | None]:
    """Per-axle: a front axle's radius error relative to the rear's (the speed-differential PD equalises motor
    speeds, so that difference becomes a slip difference) against its own suppression time summed over the
    case's events; the rear's own error."""
    front_x, front_y, rear_x, rear_y = [], [], [], []
    for r in records:
        if r["status"] != "ok" or "wheel_radius_error" not in r["factors"] or not has_suppression(r["metrics"]):
            continue
        e = radius_errors(r["scenario"])
        for j, axle in enumerate(AXLES[:3]):
            front_x.append(e[j] - e[3])
            front_y.append(_axle_suppression(r, axle))
        rear_x.append(e[3])
        rear_y.append(_axle_suppression(r, REAR))
    return {
        "front": _spearman(np.array(front_x), np.array(front_y)),
        "rear": _spearman(np.array(rear_x), np.array(rear_y)),
    }


def _spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    from scipy.stats import spearmanr

    if x.size < 5 or np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
        return None
    rho = spearmanr(x, y).statistic
    return float(rho) if math.isfinite(rho) else None


def _ecdf_plot(
    path: Path,
    metric: Metric,
    groups: Mapping[str, np.ndarray],
    possible: Mapping[str, int] | None = None,
    *,
    of: str = "cases",
    marks: Sequence[float] = (),
) -> bool:
    """The ECDF of each group; with `possible` (cases per group that could have the metric), each curve is a
    share of those, so it tops out at the share that has it, and the title says "N of M cases ...".
    `of` names what the values are of (cases, events); `marks` are x values drawn as vertical lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = False
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for kind, values in groups.items():
        if values.size == 0:
            if possible is not None and possible[kind]:  # in the legend: none of its cases has the metric
                ax.plot([], [], label=f"{kind} (0 of {possible[kind]} cases)")
            continue
        v = np.sort(values)
        total = v.size if possible is None else possible[kind]
        # from 0 at the smallest value, so that a single case is a visible step
        ax.step(
            np.concatenate([v[:1], v]),
            np.arange(0, v.size + 1) / total,
            where="post",
            label=f"{kind} (n={v.size})" if possible is None else f"{kind} ({v.size} of {total} cases)",
        )
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    if possible is not None:
        covered = sum(int(v.size) for v in groups.values())
        ax.set_title(coverage_title(metric, covered, sum(possible.values())), fontsize=10)
    ax.set_xlabel(f"{metric.title} ({metric.unit})" if metric.unit != "-" else metric.title)
    for x in marks:
        ax.axvline(x, color="0.4", linestyle=":", linewidth=1.0)
    ax.set_ylabel(f"share of {of} <= x" if possible is None else "share of all the kind's cases <= x")
    ax.set_ylim(0.0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


EVENT_METRIC = Metric(
    "suppression_per_event_s", "suppression time per excursion event, worst axle", "s", lambda m: None
)
"""The ECDF over events (not cases) that the targets judge; the dotted lines are SUPPRESSION_LIMITS_S."""


def _share_cell(value: float | None) -> str:
    return "-" if value is None else f"{100.0 * value:.1f} %"


def _per_axle_section(
    kinds: Sequence[str], by_kind: Mapping[str, Sequence[Mapping[str, Any]]]
) -> tuple[list[str], dict[str, Any]]:
    """The per-axle suppression table (markdown lines) and its numbers by kind and axle."""
    limits = " | ".join(f"events <= {x:.1f} s" for x in SUPPRESSION_LIMITS_S)
    lines = [
        "",
        "## Suppression per axle",
        "",
        "Per excursion event and axle, the time from the event to the axle's last sample above 1.25 x its "
        "true peak before the next event (`suppression_s`); *excursions* are the events in which the axle "
        "went above at all, *unrecovered* those it was still above at the window's end (counted as the whole "
        "window); *worst* is the worst axle per event, as the targets count it.",
        "",
        f"| controller | axle | events | excursions | unrecovered | suppression: median / p90 / max, s | {limits} |",
        "|" + "---|" * (6 + len(SUPPRESSION_LIMITS_S)),
    ]
    data = {}
    for kind in kinds:
        data[kind] = per_axle_breakdown(by_kind[kind])
        for axle, e in data[kind].items():
            if not e["events"]:
                continue
            shares = " | ".join(_share_cell(e[_share_key(x)]) for x in SUPPRESSION_LIMITS_S)
            lines.append(
                f"| {kind} | {axle} | {e['events']} | {e['excursions']} | {e['unrecovered']} | "
                f"{e['median']:.2f} / {e['p90']:.2f} / {e['max']:.2f} | {shares} |"
            )
    return lines, data


def _wear_section(
    kinds: Sequence[str], by_kind: Mapping[str, Sequence[Mapping[str, Any]]]
) -> tuple[list[str], dict[str, Any]]:
    """The wear-effect table (markdown lines) and its numbers by kind, group and bin."""
    pct = f"{100.0 * WEAR_BIN:g} %"
    heads = {"smaller": f"< -{pct}", "within": f"within +-{pct}", "larger": f"> +{pct}"}
    columns = [f"front, e_j - e_22 {heads[b]}" for b in WEAR_BINS] + [
        f"rear, e_22 - mean(front) {heads[b]}" for b in WEAR_BINS
    ]
    lines = [
        "",
        "## Wear effect",
        "",
        "Suppression time per excursion event and axle, binned by the axle's rolling-radius error relative to "
        "the reference: a front axle's (11, 12, 21 pooled) against the rear's, the rear's against the mean of "
        "the front ones (the speed-differential PD makes the front axles follow the rear's speed, so a larger "
        "front wheel runs more slip). Each cell: mean suppression / share of events <= "
        f"{SUPPRESSION_LIMITS_S[0]:.1f} s (axle-events).",
        "",
        "| controller | " + " | ".join(columns) + " |",
        "|" + "---|" * (len(columns) + 1),
    ]
    data = {}
    for kind in kinds:
        data[kind] = wear_effect(by_kind[kind])
        cells = [_wear_cell(data[kind][g][b]) for g in ("front", "rear") for b in WEAR_BINS]
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    return lines, data


def _wear_cell(entry: Mapping[str, Any]) -> str:
    if not entry["n"]:
        return "- (0)"
    return f"{entry['mean']:.2f} s / {_share_cell(entry[_share_key(SUPPRESSION_LIMITS_S[0])])} ({entry['n']})"


def _environments(records: Sequence[Mapping[str, Any]]) -> dict[str, tuple[dict[str, Any], list[str]]]:
    """The numeric environments the records ran in: {fingerprint: (environment, [case ids])}, most cases first."""
    found: dict[str, tuple[dict[str, Any], list[str]]] = {}
    for r in records:
        env = r.get("numeric_env")
        if env:
            found.setdefault(cast(str, numerics.fingerprint(env)), (env, []))[1].append(r["id"])  # env: not empty
    return dict(sorted(found.items(), key=lambda item: -len(item[1][1])))


def _environment_lines(
    environments: Mapping[str, tuple[dict[str, Any], list[str]]], records: Sequence[Mapping[str, Any]]
) -> list[str]:
    unrecorded = sum(not r.get("numeric_env") for r in records)
    tail = f" ({unrecorded} case(s) ran before environments were recorded.)" if unrecorded else ""
    if not environments:
        return [f"Numeric environment: not recorded.{tail}"] if records else []
    if len(environments) == 1:
        ((env, _),) = environments.values()
        return [f"Numeric environment of every case: {numerics.describe(env)}.{tail}"]
    (first, _), *others = environments.values()
    lines = [
        f"**Mixed numeric environments**: the cases ran in {len(environments)} numeric environments; BLAS "
        "threads, BLAS library and CPU kernel move a case's metrics in the last bits, so equal cases on "
        f"different workers need not give equal metrics (start every worker from `. .venv/bin/activate-loco`).{tail}"
    ]
    lines += [f"- {len(ids)} case(s): {numerics.describe(env)}" for env, ids in environments.values()]
    lines += [f"- differences from the first: {numerics.difference(first, env)}" for env, _ in others]
    return lines


def rerun_verdict(rerun: Mapping[str, Any], mixed: bool) -> str:
    """How a worst case's bag rerun compared with its record (" (rerun: ...)"), and why it may differ."""
    if not rerun:
        return ""
    reproduced = rerun.get("reproduced")
    if reproduced is None:
        return f" (rerun failed: {rerun.get('error') or rerun.get('status')})"
    differ = rerun.get("environments_differ")
    other = numerics.difference(rerun.get("recorded_numeric_env"), rerun.get("numeric_env")) if differ else ""
    if reproduced:
        return " (rerun: metrics reproduced exactly" + (f", in another numeric environment: {other})" if other else ")")
    if other:
        return (
            f" (rerun: metrics DIFFER; the rerun ran in another numeric environment than the recorded case "
            f"({other}), which moves results in the last bits)"
        )
    if differ is None and mixed:
        return " (rerun: metrics DIFFER; the sweep mixed numeric environments, which moves results in the last bits)"
    return (
        " (rerun: metrics DIFFER, in the same numeric environment)" if differ is False else " (rerun: metrics DIFFER)"
    )


def _manifest_wall(out: Path) -> tuple[float | None, int]:
    try:
        runs = json.loads((out / "sweep.json").read_text())["runs"]
    except (OSError, ValueError, KeyError, TypeError):
        return None, 0
    walls = [r.get("wall_s") for r in runs if r.get("wall_s") is not None]
    return (sum(walls) if walls else None), len(runs)


def write_report(outcome: SweepOutcome, *, plots: bool = True) -> Path:
    """Write report.md, summary.json and the plots for an engine.SweepOutcome; returns report.md's path."""
    spec, out = outcome.spec, outcome.out
    records = [outcome.records[c.id] for c in spec.cases if c.id in outcome.records]
    ok = [r for r in records if r["status"] == "ok"]
    kinds = _controllers(records)
    plot_dir = out / "plots"
    summary: dict[str, Any] = {
        "spec": spec.source,
        "name": spec.name,
        "cases": len(spec.cases),
        "finished": len(records),
        "ok": len(ok),
        "failed": len(records) - len(ok),
        "controllers": {},
    }
    lines = [f"# Sweep {spec.name}", ""]
    if spec.description:
        lines += [spec.description.strip(), ""]
    total_wall, n_runs = _manifest_wall(out)
    lines += [
        f"Spec `{spec.source}`: {len(spec.cases)} cases ({spec.draws} random draw(s) per grid point, seed "
        f"{spec.seed}); {len(records)} finished, {len(ok)} ok, {len(records) - len(ok)} failed."
    ]
    if len(records) < len(spec.cases):
        lines += [f"**Incomplete**: {len(spec.cases) - len(records)} cases not run yet (`loco sweep ... --resume`)."]
    engine_line = f"This run: {outcome.ran} case(s) run, {outcome.skipped} already on disk, {outcome.wall_s:.0f} s wall"
    if outcome.engine:
        engine_line += f" on {outcome.engine} (start-up {outcome.engine_startup_s:.1f} s)"
    if total_wall is not None and n_runs > 1:
        engine_line += f"; {n_runs} runs of this sweep in DIR, {total_wall:.0f} s wall in all"
    lines += [engine_line + "."]
    environments = _environments(records)
    lines += _environment_lines(environments, records)
    summary["numeric_environments"] = [{"cases": len(ids), "env": env} for env, ids in environments.values()]
    summary["mixed_numeric_environments"] = len(environments) > 1
    if outcome.rerun_after_lost_worker:
        lines += [
            f"{len(outcome.rerun_after_lost_worker)} case(s) lost with a dead worker and run again: "
            + ", ".join(f"`{c}`" for c in outcome.rerun_after_lost_worker)
            + "."
        ]
    timing = [r.get("timing") or {} for r in ok]
    if timing:
        med = {
            k: float(np.median([t[k] for t in timing if k in t]))
            for k in ("setup_s", "loop_s", "metrics_s", "total_s")
            if any(k in t for t in timing)
        }
        lines += [
            "Per case (median on its worker): "
            + ", ".join(f"{k[:-2]} {v:.2f} s" for k, v in med.items())
            + " (setup builds the controller, including its pseudo-static peak tables)."
        ]
        summary["median_case_timing_s"] = med
    stale = sum(r["status"] == "ok" and not has_suppression(r["metrics"]) for r in records)
    if stale:
        lines += [
            f"**{stale} ok case(s) recorded before suppression_s** (time above the line only): "
            "their suppression figures are missing from this report. Rerun the sweep into a new --out "
            "(--resume keeps such lines: a case's id does not change with the code)."
        ]
    lines += [
        "",
        "Metrics are computed from the simulator's ground truth (`loco_analysis/robustness.py`): an axle's "
        "*suppression time* after an adhesion drop or a notch increase (the start counts as one) runs from "
        "the event to its last sample with the slip ratio above 1.25 x its true Polach peak (at the actual "
        "wheel load and speed) before the next such event, the whole window if it is still above at the "
        "window's end (the seed's Section 5.6: slip suppressed, and not recurring); the records keep the "
        "time above the line beside it (`time_above_s`); "
        "*utilisation* is the delivered over the available adhesion force, averaged only where the notch "
        "demands more than the rail gives; the estimator columns are those of the estimator feeding the "
        "controller, against the truth.",
        "",
    ]

    # ---- summary table
    head = ["controller", "cases", "failed"] + [
        f"{m.title}{f' (cases that {m.covers})' if m.covers else ''} [{m.unit}]: "
        f"median / {'p10 / min' if m.higher_is_better else 'p90 / max'}"
        for m in METRICS
    ]
    lines += ["## Distributions per controller kind", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by_kind = {k: [r for r in records if r["controller"] == k] for k in kinds}
    for kind in kinds:
        rs = by_kind[kind]
        cells = [kind, str(len(rs)), str(sum(r["status"] != "ok" for r in rs))]
        entry: dict[str, Any] = {"cases": len(rs), "failed": sum(r["status"] != "ok" for r in rs)}
        for metric in METRICS:
            v = _values(rs, metric)
            if v.size == 0:
                cells.append("-")
                entry[metric.key] = None
                continue
            q = (np.percentile(v, 10), v.min()) if metric.higher_is_better else (np.percentile(v, 90), v.max())
            cells.append(f"{_fmt(float(np.median(v)))} / {_fmt(float(q[0]))} / {_fmt(float(q[1]))}")
            entry[metric.key] = {
                "n": int(v.size),
                "median": float(np.median(v)),
                "p10": float(np.percentile(v, 10)),
                "p90": float(np.percentile(v, 90)),
                "min": float(v.min()),
                "max": float(v.max()),
            }
        okr = [r for r in rs if r["status"] == "ok"]
        entry["cases_with_unrecovered_excursion"] = sum(r["metrics"]["unrecovered_excursions"] > 0 for r in okr)
        entry["cases_with_unconverged_estimator_step"] = sum(
            (_estimator(r["metrics"]) or {}).get("unconverged_steps", 0) > 0 for r in okr
        )
        summary["controllers"][kind] = entry
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "| controller | cases still above 1.25 x peak at a window's end | cases with an estimator step "
        "that never re-converged |",
        "|---|---|---|",
    ]
    for kind in kinds:
        e = summary["controllers"][kind]
        lines.append(
            f"| {kind} | {e['cases_with_unrecovered_excursion']} | {e['cases_with_unconverged_estimator_step']} |"
        )
    axle_lines, summary["suppression_per_axle"] = _per_axle_section(kinds, by_kind)
    lines += axle_lines
    if _has_wear(ok):
        wear_lines, summary["wear_effect"] = _wear_section(kinds, by_kind)
        lines += wear_lines

    # ---- plots
    if plots and ok:
        plot_dir.mkdir(parents=True, exist_ok=True)
        lines += [
            "",
            "## Plots",
            "",
            "Empirical distribution functions per controller kind (left and up is a smaller value for more cases):",
            "",
        ]
        for metric in METRICS:
            groups = {k: _values(by_kind[k], metric) for k in kinds}
            possible = {k: _coverage(by_kind[k], metric)[1] for k in kinds} if metric.covers else None
            if _ecdf_plot(plot_dir / f"{metric.key}.png", metric, groups, possible):
                lines.append(f"![{metric.title}](plots/{metric.key}.png)")
                if possible is not None:
                    covered, total = _coverage(records, metric)
                    lines += [
                        "",
                        f"{coverage_title(metric, covered, total)}: the plot covers those (each curve a "
                        "share of all its kind's cases, so it tops out at the share that re-converged).",
                        "",
                    ]
                    summary.setdefault("coverage", {})[metric.key] = {"cases": covered, "of": total}
        events = {
            k: np.array(
                [
                    v
                    for r in by_kind[k]
                    if r["status"] == "ok" and has_suppression(r["metrics"])
                    for v in event_suppressions(r["metrics"])
                ]
            )
            for k in kinds
        }
        if _ecdf_plot(
            plot_dir / f"{EVENT_METRIC.key}.png", EVENT_METRIC, events, of="events", marks=SUPPRESSION_LIMITS_S
        ):
            lines.append(f"![{EVENT_METRIC.title}](plots/{EVENT_METRIC.key}.png)")
        lines.append("")

    # ---- sensitivity
    factor_names = sorted({n for r in ok for n in _numeric_factors(r)})
    if factor_names:
        lines += [
            "## What the suppression time depends on",
            "",
            "Spearman rank correlation of each case's max suppression time with each numeric factor, per "
            "controller kind (|rho| near 1: the factor orders the cases; near 0: no monotonic effect).",
            "",
            "| factor | " + " | ".join(kinds) + " |",
            "|" + "---|" * (len(kinds) + 1),
        ]
        summary["suppression_rank_correlation"] = {}
        for name in factor_names:
            cells = []
            for kind in kinds:
                rs = [
                    r
                    for r in by_kind[kind]
                    if r["status"] == "ok" and has_suppression(r["metrics"]) and name in _numeric_factors(r)
                ]
                x = np.array([_numeric_factors(r)[name] for r in rs])
                y = np.array([r["metrics"]["max_suppression_s"] for r in rs])
                rho = _spearman(x, y)
                summary["suppression_rank_correlation"].setdefault(name, {})[kind] = rho
                cells.append(_fmt(rho, 2))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        radius = {kind: _radius_correlations(by_kind[kind]) for kind in kinds}
        if any(v is not None for r in radius.values() for v in r.values()):
            summary["radius_rank_correlation"] = radius
            lines += [
                "| per axle: e_j - e_22 vs axle j's suppression time (11, 12, 21 pooled) | "
                + " | ".join(_fmt(radius[k]["front"], 2) for k in kinds)
                + " |",
                "| per axle: e_22 vs axle 22's suppression time | "
                + " | ".join(_fmt(radius[k]["rear"], 2) for k in kinds)
                + " |",
            ]
        lines.append("")

    # ---- worst cases
    worst = worst_cases(spec, outcome.records)
    by_id = {c.id: c for c in spec.cases}
    lines += [
        "## Worst cases",
        "",
        "Per controller kind, the cases with the longest suppression (then the highest slip "
        "velocity). Each is written out as a scenario file with its bag; the command reruns it.",
        "",
    ]
    summary["worst"] = {}
    for kind in kinds:
        ids = worst.get(kind)
        if not ids:
            continue
        lines += [f"### {kind}", ""]
        summary["worst"][kind] = []
        for cid in ids:
            r, case = outcome.records[cid], by_id[cid]
            m = r["metrics"]
            scenario_file = case_dir(out, cid) / "scenario.yaml"
            bag = case_dir(out, cid) / "bag"
            rerun = rerun_details(out, cid)
            reproduced = rerun.get("reproduced")
            factors = "; ".join(f"{k} = {label(v)}" for k, v in case.factors.items())
            lines += [
                f"- `{cid}` (case {case.index}): suppression {_fmt(m.get('max_suppression_s'))} s "
                f"(time above {_fmt(m['max_excursion_time_s'])} s), "
                f"max slip velocity {_fmt(m['max_slip_velocity_all_mps'])} m/s, utilisation "
                f"{_fmt(m['adhesion_utilisation'])}; {factors}",
                f"  - bag: `{bag}`"
                + ("" if bag.exists() else " (not written)")
                + rerun_verdict(rerun, mixed=len(environments) > 1),
                f"  - rerun: `loco offline {scenario_file} --out {case_dir(out, cid) / 'offline'}`",
            ]
            summary["worst"][kind].append(
                {
                    "id": cid,
                    "max_suppression_s": m.get("max_suppression_s"),
                    "max_excursion_time_s": m["max_excursion_time_s"],
                    "max_slip_velocity_mps": m["max_slip_velocity_all_mps"],
                    "scenario": str(scenario_file),
                    "reproduced": reproduced,
                }
            )
        lines.append("")

    # ---- failures
    failed = [r for r in records if r["status"] != "ok"]
    lines += ["## Failed cases", ""]
    if not failed:
        lines += ["None.", ""]
    for r in failed:
        scenario_file = case_dir(out, r["id"]) / "scenario.yaml"
        lines += [
            f"- `{r['id']}` (case {r.get('index')}, {r['controller']}): {r['error']}",
            f"  - rerun: `loco offline {scenario_file} --out {case_dir(out, r['id']) / 'offline'}`"
            + (f"; bag: `{r['bag']}`" if r.get("bag") else ""),
        ]
    summary["failed_cases"] = [{"id": r["id"], "error": r["error"]} for r in failed]
    lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=1) + "\n")
    return path
