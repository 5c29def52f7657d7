"""The end-of-run summary: a run's key figures from metrics.json, beside the seed's for its three scenarios.

For sec3_8, sec4_8 and sec5_6 each figure is judged against the seed's statement (or, where the
seed states none, the project's target), with the figures the tests hold them to: the
estimators' from loco_estimator.metrics.SEED (test/estimator/test_sec4_8.py), the suppression
time from loco_analysis.robustness.SUPPRESSION_LIMITS_S, the closed loop's targets below
(test/slip_control/test_sec5_6.py). Another scenario gets its figures without a seed column. Without
a ground truth (a real PCC) only what is measurable is listed, and a note says what is not.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

from loco_analysis.robustness import SUPPRESSION_LIMITS_S
from loco_estimator.metrics import SEED

SUPPRESSION_LIMIT_S = SUPPRESSION_LIMITS_S[-1]
"""The seed's Section 5.6: the rear wheelset's unstable slip suppressed within 1.4 s of an adhesion drop."""
MAX_SLIP_VELOCITY_MPS = 3.0
"""The project's target on sec5_6 (no runaway slip): no wheel's slip velocity above it in the whole run."""
MIN_UTILISATION = 0.90
"""The project's target on sec5_6: adhesion utilisation averaged over the low and the very-low phase."""
UTILISATION_LEVELS = ("low", "very_low")

SEED_SECTIONS = {
    "sec3_8": "Section 3.8 (open loop)",
    "sec4_8": "Section 4.8 (estimators)",
    "sec5_6": "Section 5.6 (closed loop)",
}
MU_ERROR = {"simplified": SEED.mu_error_simplified, "full": SEED.mu_error_full}


@dataclass(frozen=True)
class Row:
    figure: str
    value: str
    seed: str = ""
    """The seed's figure (or the project's target, so named) the value is judged against."""
    passed: bool | None = None

    @property
    def verdict(self) -> str:
        return "" if self.passed is None else ("pass" if self.passed else "FAIL")


@dataclass
class Summary:
    title: str
    rows: list[Row]
    seed: bool
    """Whether the scenario is one of the seed's (the table then has the seed and verdict columns)."""
    notes: list[str]

    @property
    def failed(self) -> list[Row]:
        return [row for row in self.rows if row.passed is False]

    def table(self) -> str:
        """For the terminal: aligned plain text."""
        header, body = self._columns()
        widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]
        lines = [
            self.title,
            "  ".join(h.ljust(w) for h, w in zip(header, widths)).rstrip(),
            "  ".join("-" * w for w in widths),
        ]
        lines += ["  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in body]
        if self.seed:
            judged = [r for r in self.rows if r.passed is not None]
            lines.append(
                f"{len(judged) - len(self.failed)} of {len(judged)} pass"
                + (f", {len(self.failed)} FAIL" if self.failed else "")
            )
        return "\n".join(lines + self.notes)

    def markdown(self) -> str:
        header, body = self._columns()
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(c.replace("|", "/") for c in line) + " |" for line in body]
        return "\n".join(lines + ([""] + [f"- {note.strip()}" for note in self.notes] if self.notes else []))

    def _columns(self) -> tuple[list[str], list[list[str]]]:
        if self.seed:
            return (["figure", "ours", "seed", "check"], [[r.figure, r.value, r.seed, r.verdict] for r in self.rows])
        return ["figure", "ours"], [[r.figure, r.value] for r in self.rows]


def _worst(values: dict[str, Any] | None) -> tuple[str, float] | None:
    """(axle, value) of the largest per-axle figure; None when any axle has none."""
    if not values or any(v is None for v in values.values()):
        return None
    axle = max(values, key=lambda a: values[a])
    return axle, float(values[axle])


def _limit_row(
    figure: str,
    values: dict[str, Any] | float | None,
    limit: float,
    unit: str,
    fmt: str,
    seed: bool,
    *,
    label: str = "seed",
) -> Row:
    """A figure (per axle: the worst axle) judged by value <= limit; a missing value fails."""
    prefix = "<= " if label == "seed" else f"{label} <= "
    if isinstance(values, dict):
        worst = _worst(values)
        value, where = (None, "") if worst is None else (worst[1], f" ({worst[0]})")
    else:
        value, where = values, ""
    text = "none" if value is None else " ".join(x for x in (f"{value:{fmt}}", unit, where.strip()) if x)
    return Row(
        figure,
        text,
        f"{prefix}{limit:{fmt}} {unit}".strip() if seed else "",
        (value is not None and value <= limit) if seed else None,
    )


def _estimator_rows(section: dict[str, Any], seed: bool) -> list[Row]:
    rows = []
    for name, e in section.items():
        outside = e.get("outside_transients") or {}
        figures: list[tuple[str, Any, float, str, str]] = [
            (
                "adhesion force convergence",
                e.get("adhesion_force_convergence_s"),
                SEED.adhesion_force_convergence_s,
                "s",
                ".3f",
            ),
            (
                "adhesion force error after convergence",
                outside.get("adhesion_force_max_abs_error_N"),
                SEED.adhesion_force_error_N,
                "N",
                ".0f",
            ),
            (
                "adhesion coefficient error after 0.5 s",
                outside.get("mu_max_abs_error"),
                MU_ERROR.get(name, SEED.mu_error_simplified),
                "",
                ".4f",
            ),
            ("velocity error", e.get("velocity_max_abs_error_mps"), SEED.velocity_error_mps, "m/s", ".4f"),
            (
                "acceleration error after 0.8 s",
                outside.get("acceleration_max_abs_error_mps2"),
                SEED.acceleration_error_mps2,
                "m/s^2",
                ".4f",
            ),
            ("rail angle error", e.get("rail_angle_max_abs_error_rad"), SEED.rail_angle_error_rad, "rad", ".4f"),
            ("slip ratio error after 0.35 s", e.get("slip_ratio_max_abs_error"), SEED.slip_error, "", ".4f"),
        ]
        rows += [
            _limit_row(f"{name}: {figure}", value, limit, unit, fmt, seed)
            for figure, value, limit, unit, fmt in figures
        ]
    return rows


def _control_rows(control: dict[str, Any], drops: Sequence[float], duration_s: float, seed: bool) -> list[Row]:
    rows = []
    times = control.get("slip_suppression_time_s") or []
    for i, value in enumerate(times):
        if i < len(drops) and drops[i] >= duration_s:  # a scenario cut short of its schedule
            continue
        at = f" at {drops[i]:g} s" if i < len(drops) else f" {i + 1}"
        rows.append(
            _limit_row(
                f"rear-wheelset slip suppression, adhesion drop{at}", value, SUPPRESSION_LIMIT_S, "s", ".2f", seed
            )
        )
    rows.append(
        _limit_row(
            "max slip velocity",
            control.get("max_slip_velocity_mps"),
            MAX_SLIP_VELOCITY_MPS,
            "m/s",
            ".2f",
            seed,
            label="target",
        )
    )
    utilisation = control.get("adhesion_utilisation") or {}
    for level, value in utilisation.items():
        judged = seed and level in UTILISATION_LEVELS
        rows.append(
            Row(
                f"adhesion utilisation, {level}",
                f"{value:.3f}",
                f"target >= {MIN_UTILISATION:.2f}" if judged else "",
                value >= MIN_UTILISATION if judged else None,
            )
        )
    return rows


def _open_loop_rows(sim: dict[str, Any]) -> list[Row]:
    """sec3_8 (test/sim/test_sec3_8.py): the slip falls from the front wheelset to the rear one, which slips least."""
    slip = sim["max_slip_velocity_mps"]
    axles = list(slip)
    values = [slip[a] for a in axles]
    text = " / ".join(f"{a} {v:.2f}" for a, v in zip(axles, values)) + " m/s"
    falling = all(b < a for a, b in zip(values, values[1:]))
    return [
        Row("max slip velocity per axle", text, "falls from front to rear", falling),
        Row(
            "the rear wheelset slips least",
            axles[values.index(min(values))],
            axles[-1],
            values.index(min(values)) == len(values) - 1,
        ),
    ]


def _timing_rows(timing: dict[str, Any]) -> list[Row]:
    rows = [Row("periods per second", f"{timing['periods_per_s']:.0f}")] if timing.get("periods_per_s") else []
    for key, label in (("deadline_misses", "deadline misses"), ("fallback_periods", "fallback periods")):
        if timing.get(key) is not None:
            rows.append(Row(label, str(timing[key])))
    latency = timing.get("latency_s") or {}
    if latency.get("p99") is not None:
        rows.append(Row("command latency p50 / p99", f"{1e3 * latency['p50']:.2f} / {1e3 * latency['p99']:.2f} ms"))
    return rows


def _share(value: float | None) -> str:
    return "-" if value is None else f"{100.0 * value:.1f} %"


def _measured_rows(measured: dict[str, Any]) -> list[Row]:
    rows = [
        Row("periods with a sample", _share(measured.get("sample_coverage"))),
        Row("periods with a command", _share(measured.get("command_coverage"))),
    ]
    for name, value in (measured.get("estimate_coverage") or {}).items():
        rows.append(Row(f"periods with an estimate ({name})", _share(value)))
    modes = measured.get("command_modes") or {}
    if modes:
        rows.append(
            Row("commands in slip control / fallback", f"{modes.get('slip_control', 0)} / {modes.get('fallback', 0)}")
        )
    if measured.get("final_estimated_velocity_mps") is not None:
        rows.append(Row("final estimated speed", f"{measured['final_estimated_velocity_mps']:.2f} m/s"))
    link = measured.get("link")
    if link:
        rows.append(Row("link states (/diagnostics)", ", ".join(f"{k} {v}" for k, v in link["states"].items())))
    return rows


def summarise(metrics: dict[str, Any], *, drops: Sequence[float] = (), timing: dict[str, Any] | None = None) -> Summary:
    """The summary of a run's metrics (compute_metrics); `drops`: the adhesion drop times (s) the
    suppression times belong to; `timing`: the graph's figures (periods/s, misses, fallback, latency)."""
    name = metrics["scenario"]
    seed = name in SEED_SECTIONS
    title = f"{name}: {metrics['duration_s']:g} s, {metrics['periods']} periods, controller {metrics['controller']}" + (
        f"; against the seed's {SEED_SECTIONS[name]}" if seed else ""
    )
    rows: list[Row] = []
    notes: list[str] = []
    sim = metrics.get("sim")
    if sim:
        rows.append(Row("final speed", f"{sim['final_velocity_mps']:.2f} m/s"))
    sections: dict[str, Callable[[], list[Row]]] = {
        "sec3_8": lambda: _open_loop_rows(sim) if sim else [],
        "sec4_8": lambda: _estimator_rows(metrics.get("estimator") or {}, True),
        "sec5_6": lambda: _control_rows(metrics.get("control") or {}, drops, metrics["duration_s"], True),
    }
    if seed:
        if metrics.get("truth"):
            rows += sections[name]()
    else:
        if metrics.get("control"):
            rows += _control_rows(metrics["control"], drops, metrics["duration_s"], False)
        elif sim:
            worst = _worst(sim["max_slip_velocity_mps"])
            if worst is not None:
                rows.append(Row("max slip velocity", f"{worst[1]:.2f} m/s ({worst[0]})"))
        if metrics.get("estimator"):
            rows += _estimator_rows(metrics["estimator"], False)
    timing_rows = _timing_rows(timing or {})
    if metrics.get("pcc"):  # the PCC emulator's own count, in the bag's analysis
        timing_rows += _timing_rows(
            {key: metrics["pcc"].get(key) for key in ("deadline_misses", "fallback_periods", "latency_s")}
        )
    figures = set()
    for row in timing_rows:  # the graph's and the emulator's figures name the same periods
        if row.figure not in figures:
            figures.add(row.figure)
            rows.append(row)
    if not metrics.get("truth"):
        rows += _measured_rows(metrics.get("measured") or {})
        skipped = ", ".join(metrics.get("skipped", {}))
        notes.append(
            f"without a ground truth (a real PCC) not measurable: {skipped or 'the truth figures'}"
            + ("; the seed's figures need it" if seed else "")
        )
    return Summary(title, rows, seed and bool(metrics.get("truth")), notes)
