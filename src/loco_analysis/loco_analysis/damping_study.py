"""Kind robust's torsional damping, with and without (ROS-free): the table and figure in docs/controller.md.

    python -m loco_analysis.damping_study --out DIR      # ~30 s: two adhesion drops, damping on and off

Each case is sec5_6 (notch 8, robust) with the adhesion falling from dry to `low` or `very_low` at
2 s, run for 6 s. After the reaction the drive's torsional modes (61 and 75 Hz) show in the slip
ratio and the torque; the study measures their amplitude (the largest spectral line in
40-100 Hz, Hann window, over the last 2.5 s), the slip loop's suppression time (from the drop to
the last sample of any axle above 1.25 x its true peak) and the mean applied torque, with
`torsional_damping` as configured and at 0.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario

if TYPE_CHECKING:
    from loco_offline.closed_loop import Recording
    from loco_slip_control.reference import ReferenceTables

DROP_S = 2.0
DURATION_S = 6.0
STEADY_FROM_S = 3.5
BAND_HZ = (40.0, 100.0)
CASES = ("low", "very_low")


def case_recording(level: str, controller: dict[str, Any]) -> Recording:
    """The offline recording of one case: sec5_6 at notch 8, dry until DROP_S, then `level`, under `controller`."""
    from loco_offline.closed_loop import OfflineLoop

    scenario = dataclasses.replace(
        load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml"),
        duration_s=DURATION_S,
        controller=controller,
        adhesion_schedule=((0.0, "dry"), (DROP_S, level)),
        notch_schedule=((0.0, 8),),
    )
    return OfflineLoop(scenario).run()


def run_case(level: str, damping: float | None) -> Recording:
    """The case under kind robust with torsional damping `damping` (None: the default)."""
    robust = {} if damping is None else {"torsional_damping": damping}
    return case_recording(level, {"kind": "robust", "robust": robust})


def spectrum(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum of x less its mean, Hann window (amplitude-corrected)."""
    window = np.hanning(x.size)
    amplitude = np.abs(np.fft.rfft((x - x.mean()) * window)) * 2.0 / window.sum()
    return np.fft.rfftfreq(x.size, dt), amplitude


def band_peak(x: np.ndarray, dt: float, band_hz: tuple[float, float] = BAND_HZ) -> tuple[float, float]:
    """(frequency, amplitude) of the largest spectral line in band_hz."""
    f, a = spectrum(x, dt)
    band = (f >= band_hz[0]) & (f <= band_hz[1])
    k = int(np.argmax(np.where(band, a, 0.0)))
    return float(f[k]), float(a[k])


def suppression_s(recording: Recording, level: str, tables: ReferenceTables, *, event_s: float = DROP_S) -> float:
    """From the event (the drop) to the end of the last sample with any axle above 1.25 x its true peak under
    `level`: the sweep's suppression_s (loco_analysis.robustness), worst axle."""
    from loco_analysis.robustness import EXCURSION_FACTOR, excursion_times

    truths = recording.truths
    t = np.array([truth.stamp_ns for truth in truths]) * 1e-9
    lam = np.array([truth.slip_ratio for truth in truths])
    load = np.array([truth.normal_force for truth in truths]) / 2.0  # a wheel's share of its wheelset's
    v = np.array([truth.velocity for truth in truths])
    index = np.full(t.size, tables.level_index(level))
    peak = np.column_stack([tables.peak_arrays(index, load[:, j], v)[0] for j in range(4)])
    (window,) = excursion_times(t, lam, EXCURSION_FACTOR * peak, [event_s])
    worst: float = max(window["suppression_s"].values())
    return worst


def measure(recording: Recording, level: str, tables: ReferenceTables) -> dict[str, Any]:
    dt = recording.scenario.dt
    steady = np.array([truth.stamp_ns for truth in recording.truths]) * 1e-9 >= STEADY_FROM_S
    lam = np.array([truth.slip_ratio for truth in recording.truths])[steady]
    command = np.array([c.torque_setpoint for c in recording.commands])[steady]
    applied = np.array([truth.motor_torque for truth in recording.truths])[steady]
    out: dict[str, Any] = {
        "suppression_s": suppression_s(recording, level, tables),
        "applied_torque_mean_Nm": float(applied.mean()),
    }
    for name, x in (
        ("lambda_22", lam[:, 3]),
        ("lambda_11", lam[:, 0]),
        ("command_11", command[:, 0]),
        ("command_22", command[:, 3]),
        ("applied_22", applied[:, 3]),
    ):
        out[name] = band_peak(x, dt)
        out[f"{name}_p2p"] = float(np.ptp(x))
    return out


def plot(recordings: Mapping[str, Mapping[str, Recording]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(CASES), 3, figsize=(15, 4 * len(CASES)), layout="constrained")
    for row, level in zip(axes, CASES):
        for label, rec in recordings[level].items():
            t = np.array([truth.stamp_ns for truth in rec.truths]) * 1e-9
            lam = np.array([truth.slip_ratio for truth in rec.truths])[:, 3]
            command = np.array([c.torque_setpoint for c in rec.commands])[:, 0]
            window = (t >= 4.0) & (t < 4.1)
            row[0].plot(t[window], lam[window], label=label)
            steady = t >= STEADY_FROM_S
            for ax, x in ((row[1], lam[steady]), (row[2], command[steady])):
                f, a = spectrum(x, rec.scenario.dt)
                ax.semilogy(f, a, label=label)
        row[0].set(title=f"{level}: slip ratio 22, 4.0-4.1 s", xlabel="t, s", ylabel="lambda_22")
        row[1].set(title=f"{level}: spectrum of lambda_22 (from {STEADY_FROM_S} s)", xlabel="f, Hz", xlim=(0, 150))
        row[2].set(title=f"{level}: spectrum of the torque command 11", xlabel="f, Hz", ylabel="N m", xlim=(0, 150))
        for ax in row:
            ax.legend()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    from loco_slip_control.controller import RobustSettings
    from loco_slip_control.reference import cached_reference_tables

    parser = argparse.ArgumentParser(prog="python -m loco_analysis.damping_study", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="directory for damping_study.png")
    args = parser.parse_args(argv)
    default = RobustSettings().torsional_damping
    recordings: dict[str, dict[str, Recording]] = {level: {} for level in CASES}
    print(
        "| adhesion after the drop | torsional_damping, N m s/rad | lambda_22 in 40-100 Hz | lambda_11 | "
        "command 11 | applied torque 22 | lambda_22 peak to peak | suppression, s | mean applied torque, N m |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for level in CASES:
        for damping in (0.0, default):
            rec = run_case(level, damping)
            recordings[level][f"damping {damping:g}"] = rec
            tables = cached_reference_tables(rec.params)
            m = measure(rec, level, tables)
            line = " | ".join(
                f"{m[k][1]:.3g} at {m[k][0]:.0f} Hz" for k in ("lambda_22", "lambda_11", "command_11", "applied_22")
            )
            print(
                f"| {level} | {damping:g} | {line} | {m['lambda_22_p2p']:.4f} | {m['suppression_s']:.2f} | "
                f"{m['applied_torque_mean_Nm']:.0f} |"
            )
    write_plot(recordings, args.out, "damping_study.png")
    return 0


def write_plot(recordings: Mapping[str, Mapping[str, Recording]], out: Path | None, name: str) -> None:
    """plot(recordings) as out/name, when an --out directory was given."""
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        plot(recordings, out / name)
        print(f"wrote {out / name}")


if __name__ == "__main__":
    raise SystemExit(main())
