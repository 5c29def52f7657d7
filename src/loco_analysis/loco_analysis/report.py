"""metrics.json and plots from a bag: the analysis every run (offline, graph, replay, HIL) goes through.

The bag is read a chunk of periods at a time (loco_analysis.analysis.analyse): the metrics and the figures'
samples (a long run's envelope) are built as it is read, so memory does not grow with the run.

The PCC emulator's ground truth beside the bag (DIR/truth) is merged by loco_analysis.analysis.
Without a truth (a real PCC) the figures that need it are skipped and listed in
metrics.json under "skipped"; the design figures and a figure of the measured signals remain.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from loco_analysis.analysis import RunData, analyse, write_metrics
from loco_analysis.summary import Summary, summarise

TRUTH_FIGURES = "figures of the seed's Figs 3.8-3.12, 4.6-4.11 and 5.5-5.8 (truth against estimates)"
REPORT = "report.md"


@dataclass
class RunReport:
    metrics: dict[str, Any]
    summary: Summary
    path: Path
    """DIR/report.md: the summary table with the plots linked inline."""


def report_run(bag: Path, out: Path, *, plots: bool = True) -> dict[str, Any]:
    return report(bag, out, plots=plots).metrics


def report(
    bag: Path, out: Path, *, plots: bool = True, timing: dict[str, Any] | None = None, source: str = ""
) -> RunReport:
    """metrics.json, the plots and report.md of a bag; `timing`: the graph's figures for the summary
    (periods/s, deadline misses, fallback periods, latency), `source`: how the run was made, for its title."""
    samples = None
    if plots:
        from loco_analysis.plots import figure_samples

        samples = figure_samples()
    analysis = analyse(bag, figures=samples)
    metrics, run = analysis.metrics, analysis.run
    if not analysis.has_truth:
        metrics["skipped"]["plots"] = f"no ground truth ({TRUTH_FIGURES})"
    out.mkdir(parents=True, exist_ok=True)
    write_metrics(metrics, out / "metrics.json")
    figures: list[Path] = []
    if plots:
        from loco_analysis.plots import plot_figures, plot_models

        lines = cast(RunData, analysis.lines)  # not None: analysed with figure samples
        if analysis.has_truth:
            figures = list(plot_figures(lines, out, points=analysis.points) or [])
        else:
            figures = list(plot_models(lines, out) or []) + [plot_measured(lines, out)]
    drops = run.scenario.adhesion_drops(run.params.adhesion_levels)
    summary = summarise(metrics, drops=drops, timing=timing)
    path = out / REPORT
    path.write_text(report_markdown(summary, bag, out, figures, plots=plots, source=source))
    return RunReport(metrics, summary, path)


def report_markdown(
    summary: Summary, bag: Path, out: Path, figures: list[Path], *, plots: bool, source: str = ""
) -> str:
    lines = [f"# {summary.title}", ""]
    if source:
        lines += [f"Run: {source}.", ""]
    lines += [f"Bag: `{bag}`; metrics: [metrics.json](metrics.json).", "", summary.markdown(), "", "## Plots", ""]
    if not plots:
        lines.append(f"Not drawn (drawn on request): `loco report {bag} --out DIR --plots` draws them.")
    for figure in figures:
        name = _relative(Path(figure), out)
        lines += [f"![{Path(figure).stem}]({name})", ""]
    return "\n".join(lines).rstrip() + "\n"


def _relative(path: Path, out: Path) -> str:
    try:
        return path.resolve().relative_to(out.resolve()).as_posix()
    except ValueError:
        return path.resolve().as_posix()


def plot_measured(run: RunData, out: Path) -> Path:
    """What the graph saw and commanded, without a truth: measured wheel speeds, estimate, torque setpoints
    (`run`: the run or its envelope)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from loco_core import AXLES

    t = run.time_s
    gear, r = run.params.traction.R, run.params.geometry.r
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6.6), sharex=True)
    fig.suptitle(f"{run.scenario.name}: measured signals (no ground truth)")
    if run.feedback:
        for a, axle in enumerate(AXLES):
            ax1.plot(t, run.feedback["velocity"][:, a] / gear * r, lw=0.8, label=f"motor {axle} (wheel surface)")
    for name, est in run.estimates.items():
        ax1.plot(t, est["velocity"], "k--", lw=1.2, label=f"{name} estimate v_V")
    ax1.set_ylabel("m/s")
    ax1.legend(ncol=3, fontsize=8)
    if run.command:
        for a, axle in enumerate(AXLES):
            ax2.plot(t, run.command["torque_setpoint"][:, a], lw=0.8, label=f"setpoint {axle}")
    ax2.set_ylabel("N m")
    ax2.legend(ncol=4, fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    ax2.set_xlabel("time (s)")
    fig.tight_layout()
    path = out / "measured_signals.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
