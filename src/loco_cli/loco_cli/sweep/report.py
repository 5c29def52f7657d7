"""DIR/report.md, DIR/summary.json and DIR/plots/*.png of a sweep, per controller kind.

Distributions (ECDF plots, and median / 90th percentile / worst in the table) of the
robustness metrics (loco_cli.robustness): excursion time, max slip velocity, adhesion
utilisation where the notch demands more than the rail gives, tractive impulse (and its
share of what was possible), torsional amplitude, and the estimator's slip-ratio error and
re-convergence time. Then the worst cases per controller kind (longest excursion, then
highest slip velocity), each with the `loco offline` command that reruns it from its
scenario file, the failed cases with their errors, and the rank correlation of the
excursion time with each numeric factor.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from loco_cli.sweep import numerics
from loco_cli.sweep.case import case_dir
from loco_cli.sweep.spec import label
from loco_cli.sweep.store import json_safe

CONTROLLER_ORDER = ("none", "rule_based", "pi_constant", "pi_single_curve", "seed")


def _estimator(metrics: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The errors of the estimator that fed the controller (the first one)."""
    estimators = metrics.get("estimators") or {}
    return next(iter(estimators.values()), None)


def _est(key: str) -> Callable[[Mapping[str, Any]], float | None]:
    def get(metrics):
        e = _estimator(metrics)
        return None if e is None else e.get(key)
    return get


def _has_input_steps(metrics: Mapping[str, Any]) -> bool:
    e = _estimator(metrics)
    return bool(e and e.get("reconvergence"))


def _reconvergence(metrics: Mapping[str, Any]) -> float | None:
    """The max re-convergence time of a case whose estimator re-converged after every input step (else None)."""
    e = _estimator(metrics)
    if not _has_input_steps(metrics) or e.get("unconverged_steps", 0) > 0:
        return None
    return e.get("max_reconvergence_s")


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
    Metric("max_excursion_time_s", "max excursion time (slip ratio > 1.25 x Polach peak)", "s",
           lambda m: m["max_excursion_time_s"]),
    Metric("max_slip_velocity_mps", "max slip velocity", "m/s", lambda m: m["max_slip_velocity_all_mps"]),
    Metric("adhesion_utilisation", "adhesion utilisation where demand exceeds adhesion", "-",
           lambda m: m["adhesion_utilisation"], higher_is_better=True),
    Metric("impulse_share_of_possible", "tractive impulse / possible (min of demand, adhesion)", "-",
           lambda m: m["impulse_share_of_possible"], higher_is_better=True),
    Metric("tractive_impulse_kNs", "tractive impulse", "kN s", lambda m: m["tractive_impulse_Ns"],
           higher_is_better=True, scale=1e-3),
    Metric("torsional_amplitude_mps", "torsional amplitude r (omega_L - omega_R), max over axles", "m/s",
           lambda m: max(m["torsional_amplitude_mps"]["max_mps"].values())),
    Metric("estimator_slip_ratio_error", "estimator slip-ratio error, max (after 0.35 s)", "-",
           _est("slip_ratio_max_abs_error")),
    Metric("estimator_slip_ratio_rms_error", "estimator slip-ratio error, RMS", "-", _est("slip_ratio_rms_error")),
    Metric("estimator_reconvergence_s", "estimator re-convergence after an input step, max", "s", _reconvergence,
           covers="re-converged after every input step", eligible=_has_input_steps),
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


def _rank_key(record: Mapping[str, Any]) -> tuple[float, float]:
    m = record["metrics"]
    return (m["max_excursion_time_s"], m["max_slip_velocity_all_mps"])


def worst_by_controller(spec, records: Mapping[str, Mapping[str, Any]], n: int) -> dict[str, list[str]]:
    """Per controller kind: the ids of its n ok cases of longest excursion time (then highest slip velocity)."""
    ids = {c.id for c in spec.cases}
    ok = [r for cid, r in records.items() if cid in ids and r["status"] == "ok"]
    out = {}
    for kind in _controllers(ok):
        ranked = sorted((r for r in ok if r["controller"] == kind), key=_rank_key, reverse=True)
        out[kind] = [r["id"] for r in ranked[:n]]
    return out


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
            out["time in low or very_low adhesion (s)"] = _time_at_levels(s, ("low", "very_low"))
        elif name == "notch":
            schedule = s["notch"]
            ends = [e["t"] for e in schedule[1:]] + [s["duration_s"]]
            out["time-averaged notch"] = sum((end - e["t"]) * e["notch"] for e, end in zip(schedule, ends)) / s["duration_s"]
        elif name == "seed":      # a random-number seed: no order to correlate with
            continue
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[name] = float(value)
    return out


def _time_at_levels(scenario: Mapping[str, Any], levels: Sequence[str]) -> float:
    schedule = scenario["adhesion"]
    ends = [e["t"] for e in schedule[1:]] + [scenario["duration_s"]]
    return float(sum(end - e["t"] for e, end in zip(schedule, ends) if e["level"] in levels))


def _axle_time_above(record: Mapping[str, Any], axle: str) -> float:
    return float(sum(w["time_above_s"][axle] for w in record["metrics"]["excursion_events"]))


def _radius_correlations(records: Sequence[Mapping[str, Any]]) -> dict[str, float | None]:
    """Per-axle: a front axle's radius error relative to the rear's (the speed-differential PD equalises motor
    speeds, so that difference becomes a slip difference) against its own time above; the rear's own error."""
    front_x, front_y, rear_x, rear_y = [], [], [], []
    for r in records:
        if r["status"] != "ok" or "wheel_radius_error" not in r["factors"]:
            continue
        e = r["scenario"]["wheel_radius_error"]
        for j, axle in enumerate(("11", "12", "21")):
            front_x.append(e[j] - e[3])
            front_y.append(_axle_time_above(r, axle))
        rear_x.append(e[3])
        rear_y.append(_axle_time_above(r, "22"))
    return {"front": _spearman(np.array(front_x), np.array(front_y)),
            "rear": _spearman(np.array(rear_x), np.array(rear_y))}


def _spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    from scipy.stats import spearmanr

    if x.size < 5 or np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
        return None
    rho = spearmanr(x, y).statistic
    return float(rho) if math.isfinite(rho) else None


def _ecdf_plot(path: Path, metric: Metric, groups: Mapping[str, np.ndarray],
               possible: Mapping[str, int] | None = None) -> bool:
    """The ECDF of each group; with `possible` (cases per group that could have the metric), each curve is a
    share of those, so it tops out at the share that has it, and the title says "N of M cases ..."."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = False
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for kind, values in groups.items():
        if values.size == 0:
            if possible is not None and possible[kind]:        # in the legend: none of its cases has the metric
                ax.plot([], [], label=f"{kind} (0 of {possible[kind]} cases)")
            continue
        v = np.sort(values)
        total = v.size if possible is None else possible[kind]
        # from 0 at the smallest value, so that a single case is a visible step
        ax.step(np.concatenate([v[:1], v]), np.arange(0, v.size + 1) / total, where="post",
                label=f"{kind} (n={v.size})" if possible is None else f"{kind} ({v.size} of {total} cases)")
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    if possible is not None:
        covered = sum(int(v.size) for v in groups.values())
        ax.set_title(coverage_title(metric, covered, sum(possible.values())), fontsize=10)
    ax.set_xlabel(f"{metric.title} ({metric.unit})" if metric.unit != "-" else metric.title)
    ax.set_ylabel("share of cases <= x" if possible is None else "share of all the kind's cases <= x")
    ax.set_ylim(0.0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _environments(records: Sequence[Mapping[str, Any]]) -> dict[str, tuple[dict, list[str]]]:
    """The numeric environments the records ran in: {fingerprint: (environment, [case ids])}, most cases first."""
    found: dict[str, tuple[dict, list[str]]] = {}
    for r in records:
        env = r.get("numeric_env")
        if env:
            found.setdefault(numerics.fingerprint(env), (env, []))[1].append(r["id"])
    return dict(sorted(found.items(), key=lambda item: -len(item[1][1])))


def _environment_lines(environments: Mapping[str, tuple[dict, list[str]]],
                       records: Sequence[Mapping[str, Any]]) -> list[str]:
    unrecorded = sum(not r.get("numeric_env") for r in records)
    tail = f" ({unrecorded} case(s) ran before environments were recorded.)" if unrecorded else ""
    if not environments:
        return [f"Numeric environment: not recorded.{tail}"] if records else []
    if len(environments) == 1:
        (env, _), = environments.values()
        return [f"Numeric environment of every case: {numerics.describe(env)}.{tail}"]
    (first, _), *others = environments.values()
    lines = [f"**Mixed numeric environments**: the cases ran in {len(environments)} numeric environments; BLAS "
             "threads, BLAS library and CPU kernel move a case's metrics in the last bits, so equal cases on "
             f"different workers need not give equal metrics (start every worker from `. .venv/bin/activate-loco`).{tail}"]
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
        return (f" (rerun: metrics DIFFER; the rerun ran in another numeric environment than the recorded case "
                f"({other}), which moves results in the last bits)")
    if differ is None and mixed:
        return " (rerun: metrics DIFFER; the sweep mixed numeric environments, which moves results in the last bits)"
    return " (rerun: metrics DIFFER, in the same numeric environment)" if differ is False else " (rerun: metrics DIFFER)"


def _manifest_wall(out: Path) -> tuple[float | None, int]:
    try:
        runs = json.loads((out / "sweep.json").read_text())["runs"]
    except (OSError, ValueError, KeyError, TypeError):
        return None, 0
    walls = [r.get("wall_s") for r in runs if r.get("wall_s") is not None]
    return (sum(walls) if walls else None), len(runs)


def write_report(outcome, *, plots: bool = True) -> Path:
    """Write report.md, summary.json and the plots for an engine.SweepOutcome; returns report.md's path."""
    from loco_cli.sweep.engine import rerun_details, worst_cases

    spec, out = outcome.spec, outcome.out
    records = [outcome.records[c.id] for c in spec.cases if c.id in outcome.records]
    ok = [r for r in records if r["status"] == "ok"]
    kinds = _controllers(records)
    plot_dir = out / "plots"
    summary: dict[str, Any] = {"spec": spec.source, "name": spec.name, "cases": len(spec.cases),
                               "finished": len(records), "ok": len(ok), "failed": len(records) - len(ok),
                               "controllers": {}}
    lines = [f"# Sweep {spec.name}", ""]
    if spec.description:
        lines += [spec.description.strip(), ""]
    total_wall, n_runs = _manifest_wall(out)
    lines += [f"Spec `{spec.source}`: {len(spec.cases)} cases ({spec.draws} random draw(s) per grid point, seed "
              f"{spec.seed}); {len(records)} finished, {len(ok)} ok, {len(records) - len(ok)} failed."]
    if len(records) < len(spec.cases):
        lines += [f"**Incomplete**: {len(spec.cases) - len(records)} cases not run yet (`loco sweep ... --resume`)."]
    engine_line = (f"This run: {outcome.ran} case(s) run, {outcome.skipped} already on disk, "
                   f"{outcome.wall_s:.0f} s wall")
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
        lines += [f"{len(outcome.rerun_after_lost_worker)} case(s) lost with a dead worker and run again: "
                  + ", ".join(f"`{c}`" for c in outcome.rerun_after_lost_worker) + "."]
    timing = [r.get("timing") or {} for r in ok]
    if timing:
        med = {k: float(np.median([t[k] for t in timing if k in t])) for k in ("setup_s", "loop_s", "metrics_s",
                                                                            "total_s") if any(k in t for t in timing)}
        lines += ["Per case (median on its worker): " + ", ".join(f"{k[:-2]} {v:.2f} s" for k, v in med.items())
                  + " (setup builds the controller, including its pseudo-static peak tables)."]
        summary["median_case_timing_s"] = med
    lines += ["", "Metrics are computed from the simulator's ground truth (`loco_cli/robustness.py`): an "
              "*excursion* is the time an axle's slip ratio spends above 1.25 x its true Polach peak (at the "
              "actual wheel load and speed) after an adhesion drop or a notch increase (the start counts as one); "
              "*utilisation* is the delivered over the available adhesion force, averaged only where the notch "
              "demands more than the rail gives; the estimator columns are those of the estimator feeding the "
              "controller, against the truth.", ""]

    # ---- summary table
    head = ["controller", "cases", "failed"] + [f"{m.title}{f' (cases that {m.covers})' if m.covers else ''} [{m.unit}]: "
                                                f"median / {'p10 / min' if m.higher_is_better else 'p90 / max'}"
                                                for m in METRICS]
    lines += ["## Distributions per controller kind", "",
              "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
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
            entry[metric.key] = {"n": int(v.size), "median": float(np.median(v)), "p10": float(np.percentile(v, 10)),
                                 "p90": float(np.percentile(v, 90)), "min": float(v.min()), "max": float(v.max())}
        okr = [r for r in rs if r["status"] == "ok"]
        entry["cases_with_unrecovered_excursion"] = sum(r["metrics"]["unrecovered_excursions"] > 0 for r in okr)
        entry["cases_with_unconverged_estimator_step"] = sum(
            (_estimator(r["metrics"]) or {}).get("unconverged_steps", 0) > 0 for r in okr)
        summary["controllers"][kind] = entry
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| controller | cases still above 1.25 x peak at a window's end | cases with an estimator step "
              "that never re-converged |", "|---|---|---|"]
    for kind in kinds:
        e = summary["controllers"][kind]
        lines.append(f"| {kind} | {e['cases_with_unrecovered_excursion']} | {e['cases_with_unconverged_estimator_step']} |")

    # ---- plots
    if plots and ok:
        plot_dir.mkdir(parents=True, exist_ok=True)
        lines += ["", "## Plots", "", "Empirical distribution functions per controller kind (left and up is a "
                  "smaller value for more cases):", ""]
        for metric in METRICS:
            groups = {k: _values(by_kind[k], metric) for k in kinds}
            possible = {k: _coverage(by_kind[k], metric)[1] for k in kinds} if metric.covers else None
            if _ecdf_plot(plot_dir / f"{metric.key}.png", metric, groups, possible):
                lines.append(f"![{metric.title}](plots/{metric.key}.png)")
                if possible is not None:
                    covered, total = _coverage(records, metric)
                    lines += ["", f"{coverage_title(metric, covered, total)}: the plot covers those (each curve a "
                              "share of all its kind's cases, so it tops out at the share that re-converged).", ""]
                    summary.setdefault("coverage", {})[metric.key] = {"cases": covered, "of": total}
        lines.append("")

    # ---- sensitivity
    factor_names = sorted({n for r in ok for n in _numeric_factors(r)})
    if factor_names:
        lines += ["## What the excursion time depends on", "",
                  "Spearman rank correlation of each case's max excursion time with each numeric factor, per "
                  "controller kind (|rho| near 1: the factor orders the cases; near 0: no monotonic effect).", "",
                  "| factor | " + " | ".join(kinds) + " |", "|" + "---|" * (len(kinds) + 1)]
        summary["excursion_rank_correlation"] = {}
        for name in factor_names:
            cells = []
            for kind in kinds:
                rs = [r for r in by_kind[kind] if r["status"] == "ok" and name in _numeric_factors(r)]
                x = np.array([_numeric_factors(r)[name] for r in rs])
                y = np.array([r["metrics"]["max_excursion_time_s"] for r in rs])
                rho = _spearman(x, y)
                summary["excursion_rank_correlation"].setdefault(name, {})[kind] = rho
                cells.append(_fmt(rho, 2))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        radius = {kind: _radius_correlations(by_kind[kind]) for kind in kinds}
        if any(v is not None for r in radius.values() for v in r.values()):
            summary["radius_rank_correlation"] = radius
            lines += ["| per axle: e_j - e_22 vs axle j's time above (11, 12, 21 pooled) | "
                      + " | ".join(_fmt(radius[k]["front"], 2) for k in kinds) + " |",
                      "| per axle: e_22 vs axle 22's time above | "
                      + " | ".join(_fmt(radius[k]["rear"], 2) for k in kinds) + " |"]
        lines.append("")

    # ---- worst cases
    worst = worst_cases(spec, outcome.records)
    by_id = {c.id: c for c in spec.cases}
    lines += ["## Worst cases", "", "Per controller kind, the cases with the longest excursion (then the highest slip "
              "velocity). Each is written out as a scenario file with its bag; the command reruns it.", ""]
    summary["worst"] = {}
    for kind, ids in worst.items():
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
            lines += [f"- `{cid}` (case {case.index}): excursion {_fmt(m['max_excursion_time_s'])} s, "
                      f"max slip velocity {_fmt(m['max_slip_velocity_all_mps'])} m/s, utilisation "
                      f"{_fmt(m['adhesion_utilisation'])}; {factors}",
                      f"  - bag: `{bag}`" + ("" if bag.exists() else " (not written)")
                      + rerun_verdict(rerun, mixed=len(environments) > 1),
                      f"  - rerun: `loco offline {scenario_file} --out {case_dir(out, cid) / 'offline'}`"]
            summary["worst"][kind].append({"id": cid, "max_excursion_time_s": m["max_excursion_time_s"],
                                           "max_slip_velocity_mps": m["max_slip_velocity_all_mps"],
                                           "scenario": str(scenario_file), "reproduced": reproduced})
        lines.append("")

    # ---- failures
    failed = [r for r in records if r["status"] != "ok"]
    lines += ["## Failed cases", ""]
    if not failed:
        lines += ["None.", ""]
    for r in failed:
        scenario_file = case_dir(out, r["id"]) / "scenario.yaml"
        lines += [f"- `{r['id']}` (case {r.get('index')}, {r['controller']}): {r['error']}",
                  f"  - rerun: `loco offline {scenario_file} --out {case_dir(out, r['id']) / 'offline'}`"
                  + (f"; bag: `{r['bag']}`" if r.get("bag") else "")]
    summary["failed_cases"] = [{"id": r["id"], "error": r["error"]} for r in failed]
    lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=1) + "\n")
    return path
