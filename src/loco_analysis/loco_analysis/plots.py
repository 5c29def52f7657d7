"""PNG plots of a run, after the seed's figures (3.8-3.12, 4.5-4.11, 5.5-5.8).

Each figure is drawn once: fixed margins instead of tight_layout (which draws the whole figure a
second time to measure it) and light PNG compression. `plot_figures` renders the groups of figures
in forked worker processes, one per core, when there is more than one core, from a long
run's envelope (MAX_POINTS), so that a figure costs the same for any length.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence, TypedDict, cast

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from loco_analysis.analysis import Envelope, FigureSamples, RunData, Strided  # noqa: E402
from loco_core import AXLES  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

COLOURS = {"11": "tab:blue", "12": "tab:orange", "21": "tab:green", "22": "tab:red"}


class _SaveOptions(TypedDict):
    dpi: int
    pil_kwargs: dict[str, int]


PNG: _SaveOptions = {"dpi": 110, "pil_kwargs": {"compress_level": 1}}
"""savefig options: zlib level 1 writes these line plots faster than the default 6, for somewhat larger files."""


def _figure(rows: int, title: str) -> tuple[Figure, np.ndarray]:
    height = 2.6 * rows + 0.6
    fig, axes = plt.subplots(rows, 1, figsize=(9, height), sharex=True, squeeze=False)
    fig.subplots_adjust(left=0.09, right=0.985, top=1 - 0.42 / height, bottom=0.5 / height, hspace=0.12)
    fig.suptitle(title)
    return fig, axes[:, 0]


def _save(fig: Figure, path: Path) -> None:
    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
    fig.axes[-1].set_xlabel("time (s)")
    fig.savefig(path, **PNG)
    plt.close(fig)


def _per_axle(
    ax: Axes, t: np.ndarray, values: np.ndarray, label: str, axles: Sequence[str] = AXLES, style: str = "-"
) -> None:
    for a, axle in enumerate(AXLES):
        if axle in axles:
            ax.plot(t, values[:, a], style, color=COLOURS[axle], lw=1, label=f"{label}{axle}")


def plot_sim(run: RunData, out: Path) -> list[Path]:
    t, tr, r = run.time_s, run.truth, run.params.geometry.r
    paths = []
    fig, (ax,) = _figure(1, f"{run.scenario.name}: locomotive and left wheel surface velocities (Fig 3.8)")
    ax.plot(t, tr["velocity"], "k", lw=1.5, label="v_V")
    _per_axle(ax, t, tr["wheel_surface_velocity"], "v_dL")
    ax.set_ylabel("m/s")
    ax.legend(ncol=5, fontsize=8)
    paths.append(out / "fig3_8_velocities.png")
    _save(fig, paths[-1])

    fig, (ax1, ax2) = _figure(2, "Motor torques (Fig 3.9) and wheelset normal forces (Fig 3.10)")
    _per_axle(ax1, t, tr["motor_torque"], "T_")
    ax1.set_ylabel("N m")
    ax1.legend(ncol=4, fontsize=8)
    _per_axle(ax2, t, tr["normal_force"] / 1e3, "F_N")
    ax2.set_ylabel("kN")
    ax2.legend(ncol=4, fontsize=8)
    paths.append(out / "fig3_9_10_torques_normal_forces.png")
    _save(fig, paths[-1])

    fig, (ax,) = _figure(1, "Wheelset adhesion forces and coupler force (Fig 3.11)")
    _per_axle(ax, t, tr["adhesion_force"] / 1e3, "F_a")
    ax.plot(t, tr["coupler_force"] / 1e3, "k--", lw=1, label="F_C")
    ax.set_ylabel("kN")
    ax.legend(ncol=5, fontsize=8)
    paths.append(out / "fig3_11_adhesion_coupler.png")
    _save(fig, paths[-1])

    fig, (ax,) = _figure(1, "Wheelset 11: left and right wheel surface velocities (Fig 3.12, torsional vibration)")
    ax.plot(t, tr["velocity"], "k", lw=1.2, label="v_V")
    ax.plot(t, tr["wheel_left_velocity"][:, 0] * r, lw=0.8, label="v_dL11")
    ax.plot(t, tr["wheel_right_velocity"][:, 0] * r, lw=0.8, label="v_dR11")
    ax.set_ylabel("m/s")
    ax.legend(fontsize=8)
    paths.append(out / "fig3_12_wheelset11_left_right.png")
    _save(fig, paths[-1])
    return paths


def plot_estimator(run: RunData, out: Path) -> list[Path]:
    t, tr = run.time_s, run.truth
    paths = []
    names = list(run.estimates)
    main = run.estimates[names[0]]
    fig, (ax1, ax2) = _figure(2, f"Adhesion forces and estimates ({names[0]}; Fig 4.6) and coupler force (Fig 4.9)")
    _per_axle(ax1, t, tr["adhesion_force"] / 1e3, "F_a", axles=("11", "22"))
    _per_axle(ax1, t, main["adhesion_force"] / 1e3, "est F_a", axles=("11", "22"), style="--")
    ax1.set_ylabel("kN")
    ax1.legend(ncol=4, fontsize=8)
    ax2.plot(t, tr["coupler_force"] / 1e3, "k", label="F_C")
    ax2.plot(t, main["coupler_force"] / 1e3, "--", label="est F_C")
    ax2.set_ylabel("kN")
    ax2.legend(fontsize=8)
    paths.append(out / "fig4_6_9_adhesion_coupler_estimates.png")
    _save(fig, paths[-1])

    fig, axes = _figure(2, "Normal forces: truth, full and simplified estimates (Fig 4.7)")
    for ax, axle in zip(axes, ("11", "22")):
        a = AXLES.index(axle)
        ax.plot(t, tr["normal_force"][:, a] / 1e3, "k", lw=1.2, label=f"F_N{axle}")
        for name, est in run.estimates.items():
            ax.plot(t, est["normal_force"][:, a] / 1e3, lw=0.8, label=f"{name}")
        ax.set_ylabel("kN")
        ax.legend(fontsize=8)
    paths.append(out / "fig4_7_normal_forces.png")
    _save(fig, paths[-1])

    fig, (ax1, ax2) = _figure(2, "Adhesion coefficients (Fig 4.8) and slip ratios (Fig 4.11) with estimates")
    _per_axle(ax1, t, tr["adhesion_coefficient"], "mu", axles=("11", "22"))
    for name, est in run.estimates.items():
        _per_axle(ax1, t, est["adhesion_coefficient"], f"{name} mu", axles=("11", "22"), style="--")
    ax1.set_ylim(0, max(0.1, float(np.nanmax(tr["adhesion_coefficient"])) * 1.3))
    ax1.legend(ncol=3, fontsize=7)
    _per_axle(ax2, t, tr["slip_ratio"], "lambda", axles=("11", "22"))
    _per_axle(ax2, t, main["slip_ratio"], "est lambda", axles=("11", "22"), style="--")
    ax2.set_ylim(-0.1, min(2.0, float(np.nanmax(tr["slip_ratio"])) * 1.2 + 0.05))
    ax2.legend(ncol=4, fontsize=7)
    paths.append(out / "fig4_8_11_mu_slip_ratio.png")
    _save(fig, paths[-1])

    fig, (ax1, ax2, ax3) = _figure(3, "Velocity, acceleration and rail angle with estimates (Fig 4.10)")
    ax1.plot(t, tr["velocity"], "k", label="v_V")
    ax1.plot(t, main["velocity"], "--", label="est")
    ax1.set_ylabel("m/s")
    ax1.legend(fontsize=8)
    ax2.plot(t, tr["acceleration"], "k", label="a_V")
    ax2.plot(t, main["acceleration"], "--", label="est")
    ax2.set_ylabel("m/s^2")
    ax2.legend(fontsize=8)
    ax3.plot(t, tr["rail_angle"], "k", label="beta")
    ax3.plot(t, main["rail_angle"], "--", label="est")
    ax3.set_ylabel("rad")
    ax3.legend(fontsize=8)
    paths.append(out / "fig4_10_velocity_acceleration_rail_angle.png")
    _save(fig, paths[-1])
    return paths


def plot_control(run: RunData, out: Path, *, points: RunData | None = None) -> list[Path]:
    """Figs 5.5-5.7 of `run`, Fig 5.8 (a cloud of operating points) of `points` (default: `run`)."""
    t, tr, cmd = run.time_s, run.truth, run.command
    paths = []
    fig, (ax1, ax2, ax3) = _figure(3, f"{run.scenario.name}: closed loop (Figs 5.5-5.7)")
    ax1.plot(t, tr["velocity"], "k", label="v_V")
    _per_axle(ax1, t, tr["wheel_surface_velocity"], "v_dL", axles=("11", "22"))
    ax1.set_ylabel("m/s")
    ax1.legend(fontsize=8)
    _per_axle(ax2, t, tr["slip_ratio"], "lambda", axles=("11", "22"))
    ax2.plot(t, cmd["slip_ratio_reference"], "k--", lw=1, label="lambda_R")
    ax2.set_ylim(-0.02, max(0.1, float(np.nanmax(cmd["slip_ratio_reference"])) * 3))
    ax2.legend(fontsize=8)
    _per_axle(ax3, t, tr["motor_torque"], "T_", axles=("11", "22"))
    ax3.plot(t, cmd["reaction_torque"], "k:", lw=1, label="T_react")
    ax3.set_ylabel("N m")
    ax3.legend(fontsize=8)
    paths.append(out / "fig5_5_7_closed_loop.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(7, 5))
    fig.subplots_adjust(left=0.11, right=0.97, top=0.93, bottom=0.1)
    a = AXLES.index("22")
    points = points or run
    ax.plot(points.truth["slip_ratio"][:, a], points.truth["adhesion_coefficient"][:, a], "r.", ms=1, label="actual")
    if points.estimates:
        est = next(iter(points.estimates.values()))
        ax.plot(est["slip_ratio"][:, a], est["adhesion_coefficient"][:, a], "b.", ms=1, label="estimated")
    ax.set_xlim(0, 0.3)
    ax.set_ylim(0, 0.6)
    ax.set_xlabel("slip ratio")
    ax.set_ylabel("adhesion coefficient")
    ax.set_title("Wheelset 22 operating points (Fig 5.8)")
    ax.legend()
    ax.grid(True, alpha=0.3)
    paths.append(out / "fig5_8_operating_points.png")
    fig.savefig(paths[-1], **PNG)
    plt.close(fig)
    return paths


def plot_models(run: RunData, out: Path) -> list[Path]:
    """The design figures behind the run: Fig 4.2 (wheelset model reduction) and Fig 5.4 (references).

    They depend on the parameters alone (not on the run), so each is drawn once per parameter set and
    then copied from a cache beside the compiled kernels (`_design_figure`)."""
    paths = []
    if run.estimates:

        def bode(path: Path) -> None:
            from loco_estimator.reduction import plot_bode, reduce_wheelset

            plot_bode(reduce_wheelset(run.params), path)

        paths.append(_design_figure(out / "fig4_2_wheelset_bode.png", (run.params,), bode))
    if run.scenario.controller["kind"] in ("seed", "pi_single_curve"):
        scale = run.scenario.controller.get("reference_scale")

        def references(path: Path) -> None:
            from loco_analysis.analysis import reference_tables
            from loco_slip_control.reference import plot_reference_curves

            plot_reference_curves(reference_tables(run.params), path, scale=scale)

        paths.append(_design_figure(out / "fig5_4_slip_ratio_references.png", (run.params, scale), references))
    return paths


def _design_figure(path: Path, key: tuple[object, ...], draw: Callable[[Path], None]) -> Path:
    """`draw(path)`, or a copy of the file it drew for the same `key` before.

    The cache is under loco_core.jit's cache directory, which a change to the kernel packages' sources
    (where these figures are computed and drawn) replaces; the key adds the figure, its inputs and matplotlib."""
    import hashlib
    import shutil

    from loco_core.jit import cache_directory

    digest = hashlib.sha256(repr((path.name, key, matplotlib.__version__)).encode()).hexdigest()[:24]
    cached = cache_directory() / "figures" / f"{digest}.png"
    if cached.is_file():
        shutil.copyfile(cached, path)
        return path
    draw(path)
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        partial = cached.with_name(f"{cached.stem}.{os.getpid()}.tmp")
        shutil.copyfile(path, partial)
        partial.replace(cached)  # atomic: a concurrent run reads a whole file or none
    except OSError:  # a read-only cache: draw each time
        pass
    return path


MAX_POINTS = 40_000
"""Samples a figure draws per line as they are: a longer run is drawn from its envelope (`envelope`), a
cloud of points from every k-th sample (`strided`); sec5_6's 20 000 periods are drawn as they are."""
ENVELOPE_POINTS = 10_000
"""Points per line of a long run's envelope: 5000 bins, five or more per pixel column of a figure's axes
(9 in at 110 dpi), so the envelope draws what the whole line draws."""


def figure_samples() -> FigureSamples:
    return FigureSamples(whole=MAX_POINTS, envelope=min(MAX_POINTS, ENVELOPE_POINTS))


def plot_run(run: RunData, out: Path, *, workers: int | None = None) -> list[Path]:
    """Every figure of a whole run with a truth; `workers` as plot_figures."""
    return plot_figures(envelope(run), out, points=strided(run), workers=workers)


def plot_figures(lines: RunData, out: Path, *, points: RunData | None = None, workers: int | None = None) -> list[Path]:
    """Every figure of a run with a truth, drawn from `lines` (the run, or its envelope:
    loco_analysis.analysis.Envelope)
    and Fig 5.8's cloud from `points` (default: lines); `workers` processes (default: one per core, at most
    one per group)."""
    out.mkdir(parents=True, exist_ok=True)
    names = ["plot_sim"]
    if lines.estimates:
        names.insert(0, "plot_estimator")  # the costliest group first
    if lines.scenario.controller["kind"] != "none" and lines.command:
        names.append("plot_control")
    names.append("plot_models")
    global _RUNS  # forked workers inherit them: nothing is pickled
    _RUNS = (lines, points or lines)
    try:
        workers = min(len(names), workers or len(os.sched_getaffinity(0)))
        if workers < 2 or "fork" not in _start_methods():
            done = [_plot_group((name, out)) for name in names]
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
                done = list(pool.map(_plot_group, [(name, out) for name in names]))
    finally:
        _RUNS = None
    by_name = dict(zip(names, done))
    order = ("plot_sim", "plot_estimator", "plot_control", "plot_models")
    return [path for name in order if name in by_name for path in by_name[name]]


_RUNS: tuple[RunData, RunData] | None = None
"""(the lines, the operating points) while plot_figures draws."""


def _plot_group(task: tuple[str, Path]) -> list[Path]:
    name, out = task
    lines, points = cast(tuple[RunData, RunData], _RUNS)  # set while plot_figures draws
    if name == "plot_models":
        return plot_models(lines, out)
    if name == "plot_control":
        return plot_control(lines, out, points=points)
    paths: list[Path] = globals()[name](lines, out)
    return paths


def _start_methods() -> list[str]:
    import multiprocessing

    return multiprocessing.get_all_start_methods()


def envelope(run: RunData, max_points: int | None = None) -> RunData:
    """`run` itself if it has at most `max_points` samples (default MAX_POINTS), else its envelope
    (loco_analysis.analysis.Envelope) of max_points points per line (default ENVELOPE_POINTS)."""
    samples = figure_samples() if max_points is None else FigureSamples(max_points, max_points)
    n = run.stamps_ns.size
    if n <= samples.whole:
        return run
    lines = Envelope(run, n, samples)
    lines.update(run)
    return lines.result()


def strided(run: RunData, max_points: int | None = None) -> RunData:
    """`run` itself if it has at most `max_points` samples, else every k-th sample (at most max_points) of the
    fields Fig 5.8 draws (loco_analysis.analysis.Strided)."""
    max_points = max_points or MAX_POINTS
    n = run.stamps_ns.size
    if n <= max_points:
        return run
    points = Strided(run, n, max_points)
    points.update(run)
    return points.result()
