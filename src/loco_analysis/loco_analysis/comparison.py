"""The controller comparison: the same scenario and seed under each controller kind."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


from loco_analysis.analysis import compute_metrics, load_run, write_metrics
from loco_analysis.jsonsafe import json_safe
from loco_offline.runs import run_offline
from loco_core.params import read_yaml

ORDER = (
    "none",
    "rule_based",
    "pi_constant",
    "pi_single_curve",
    "seed",
    "robust",
    "smc",
    "mpc",
)  # every CONTROLLER_KINDS
LEVELS = ("wet", "dry", "low", "very_low")


def compare_controllers(scenario_path: Path, out: Path, *, plots: bool = False) -> str:
    data = dict(read_yaml(scenario_path))
    base = data.get("controller", {"kind": "seed"})
    base = {"kind": base} if isinstance(base, str) else dict(base)
    rows: dict[str, Any] = {}
    for kind in ORDER:
        controller = {**base, "kind": kind}
        if kind not in ("seed", "robust", "smc", "mpc"):  # the kinds built on Algorithm 1's reference
            controller.pop("reference_scale", None)
        run_dir = out / kind
        bag = run_offline(scenario_path, run_dir, overrides={"controller": controller})
        run = load_run(bag)
        metrics = compute_metrics(run)
        if "control" not in metrics:
            from loco_analysis.analysis import control_section

            metrics["control"] = control_section(run)
        write_metrics(metrics, run_dir / "metrics.json")
        if plots:
            from loco_analysis.plots import plot_run

            plot_run(run, run_dir)
        rows[kind] = _row(metrics)
    (out / "comparison.json").write_text(
        json.dumps(json_safe({"scenario": str(scenario_path), "runs": rows}), indent=2) + "\n"
    )
    table = _markdown(rows, Path(scenario_path).stem)
    (out / "comparison.md").write_text(table + "\n")
    return table


def _row(metrics: dict[str, Any]) -> dict[str, Any]:
    c = metrics["control"]
    return {
        "tractive_impulse_Ns": c["tractive_impulse_Ns"],
        "adhesion_utilisation": c["adhesion_utilisation"],
        "max_slip_velocity_mps": max(c["max_slip_velocity_mps"].values()),
        "torsional_amplitude_max_mps": max(c["torsional_oscillation_amplitude"]["max_mps"].values()),
        "torsional_amplitude_rms_mps": max(c["torsional_oscillation_amplitude"]["rms_mps"].values()),
        "slip_suppression_time_s": c["slip_suppression_time_s"],
        "final_velocity_mps": metrics["sim"]["final_velocity_mps"],
    }


def _fmt(value: object, digits: int = 3) -> str:
    if value is None:
        return "never"
    if isinstance(value, list):
        return ", ".join(_fmt(v, 2) for v in value)
    return f"{value:.{digits}g}"


def _markdown(rows: dict[str, Any], name: str) -> str:
    levels = [level for level in LEVELS if any(level in r["adhesion_utilisation"] for r in rows.values())]
    head = (
        ["controller", "tractive impulse (kN s)"]
        + [f"utilisation {lv}" for lv in levels]
        + ["max slip velocity (m/s)", "torsional L-R max / rms (m/s)", "slip suppression (s)", "final v (m/s)"]
    )
    lines = [
        f"Controller comparison on {name} (same scenario, seed, noise and model errors)",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for kind, r in rows.items():
        cells = [kind, _fmt(r["tractive_impulse_Ns"] / 1e3, 4)]
        cells += [_fmt(r["adhesion_utilisation"].get(lv)) for lv in levels]
        cells += [
            _fmt(r["max_slip_velocity_mps"]),
            f"{_fmt(r['torsional_amplitude_max_mps'], 2)} / {_fmt(r['torsional_amplitude_rms_mps'], 2)}",
            _fmt(r["slip_suppression_time_s"]),
            _fmt(r["final_velocity_mps"], 4),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
