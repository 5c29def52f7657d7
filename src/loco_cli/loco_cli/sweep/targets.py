"""The robust-controller targets (docs/controller.md) per controller variant, from a sweep's results.jsonl.

    python -m loco_cli.sweep.targets DIR/results.jsonl     # a markdown table on stdout

Per excursion event the worst axle's time above 1.25 x the true Polach peak; the estimator
columns count the cases whose errors stay within twice the seed's sec4_8 figures.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

TWICE_SEED = {"slip_ratio_max_abs_error": 2 * 0.026, "velocity_max_abs_error_mps": 2 * 0.008,
              "adhesion_force_max_abs_error_outside_transients_N": 2 * 250.0}
COLUMNS = ("controller", "cases", "events", "excursion per event: median / p90 / max, s", "events <= 1.0 s",
           "events <= 1.4 s", "max slip velocity: median / max, m/s", "cases >= 3 m/s",
           "utilisation where demand > adhesion: median / median with low or very low / min",
           "impulse / possible: median", "torsional max: median / max, m/s", "slip-ratio error <= 0.052",
           "velocity error <= 0.016 m/s", "force error outside transients <= 500 N", "failed")


def variant(record: dict[str, Any]) -> str:
    """The controller as the sweep's grid named it: its kind, and any settings beside the kind."""
    controller = record["factors"]["controller"]
    if isinstance(controller, str):
        return controller
    rest = {key: value for key, value in controller.items() if key != "kind"}
    return controller["kind"] + (" " + json.dumps(rest, separators=(",", ":")) if rest else "")


def row(name: str, records: list[dict[str, Any]]) -> list[str]:
    ok = [r for r in records if r["status"] == "ok"]
    metrics = [r["metrics"] for r in ok]
    events = np.array([max(e["time_above_s"].values()) for m in metrics for e in m["excursion_events"]])
    slip = np.array([m["max_slip_velocity_all_mps"] for m in metrics])
    used = [m["adhesion_utilisation"] for m in metrics if m["adhesion_utilisation"] is not None]
    low = [r["metrics"]["adhesion_utilisation"] for r in ok if r["metrics"]["adhesion_utilisation"] is not None
           and any(a["level"] in ("low", "very_low") for a in r["factors"]["adhesion"])]
    impulse = [m["impulse_share_of_possible"] for m in metrics if m["impulse_share_of_possible"] is not None]
    torsion = np.array([max(m["torsional_amplitude_mps"]["max_mps"].values()) for m in metrics])
    estimates = [e for m in metrics for e in m["estimators"].values()]

    def within(key: str) -> str:
        return f"{sum(e[key] is not None and e[key] <= TWICE_SEED[key] for e in estimates)}/{len(estimates)}"

    return [name, str(len(records)), str(events.size),
            f"{np.median(events):.2f} / {np.percentile(events, 90):.2f} / {events.max():.2f}",
            f"{np.mean(events <= 1.0) * 100:.1f} %", f"{np.mean(events <= 1.4) * 100:.1f} %",
            f"{np.median(slip):.2f} / {slip.max():.2f}", str(int((slip >= 3.0).sum())),
            f"{np.median(used):.3f} / {np.median(low):.3f} / {min(used):.3f}", f"{np.median(impulse):.3f}",
            f"{np.median(torsion):.2f} / {torsion.max():.2f}", *(within(key) for key in TWICE_SEED),
            str(len(records) - len(ok))]


def table(results: Path) -> str:
    groups: dict[str, list[dict[str, Any]]] = {}
    for line in results.read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            groups.setdefault(variant(record), []).append(record)
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row(name, records)) + " |" for name, records in groups.items()]
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_file():
        print("usage: python -m loco_cli.sweep.targets DIR/results.jsonl", file=sys.stderr)
        sys.exit(2)
    print(table(Path(sys.argv[1])))
