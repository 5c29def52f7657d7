"""metrics.json and plots from a bag: the analysis every run (offline, graph, replay, HIL) goes through.

The PCC emulator's ground truth beside the bag (DIR/truth) is merged by loco_cli.analysis.
Without a truth (a real PCC) the figures that need it are skipped and listed in
metrics.json under "skipped"; the design figures and a figure of the measured signals remain.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from loco_cli.analysis import RunData, compute_metrics, load_run, write_metrics

TRUTH_FIGURES = "figures of the seed's Figs 3.8-3.12, 4.6-4.11 and 5.5-5.8 (truth against estimates)"


def report_run(bag: Path, out: Path, *, plots: bool = True) -> dict[str, Any]:
    run = load_run(bag)
    metrics = compute_metrics(run)
    if not run.truth:
        metrics["skipped"]["plots"] = f"no ground truth ({TRUTH_FIGURES})"
    out.mkdir(parents=True, exist_ok=True)
    write_metrics(metrics, out / "metrics.json")
    if plots:
        from loco_cli.plots import plot_models, plot_run

        if run.truth:
            plot_run(run, out)
        else:
            plot_models(run, out)
            plot_measured(run, out)
    return metrics


def plot_measured(run: RunData, out: Path) -> Path:
    """What the graph saw and commanded, without a truth: measured wheel speeds, estimate, torque setpoints."""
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
