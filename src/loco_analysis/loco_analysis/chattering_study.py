"""Chattering of the slip controllers (ROS-free): the table and figure in docs/controller.md.

    python -m loco_analysis.chattering_study --out DIR      # ~1 min: two adhesion drops, four controllers

The cases of loco_analysis.damping_study (sec5_6 at notch 8, dry until 2 s, then `low` or `very_low`, 6 s),
run with kinds robust, smc, smc with its integral variant and mpc. After the reaction, a sliding mode
that chatters shows as lines in the spectra of the torque command and of the slip ratio, and in the
drive's torsional modes (61/75 Hz): the study measures them with damping_study's own functions (the
largest line in 40-100 Hz over the last 2.5 s, the peak-to-peak slip, the suppression time and the
mean applied torque) and the lines below 40 Hz (where a boundary layer too narrow for the motor lag
would ring).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from loco_analysis.damping_study import CASES, STEADY_FROM_S, band_peak, case_recording, measure, write_plot

if TYPE_CHECKING:
    from loco_offline.closed_loop import Recording

CONTROLLERS: dict[str, dict[str, Any]] = {
    "robust": {"kind": "robust"},
    "smc": {"kind": "smc"},
    "smc integral": {"kind": "smc", "smc": {"integral": True}},
    "mpc": {"kind": "mpc"},
}
LOW_BAND_HZ = (2.0, 40.0)


def torsional_amplitude(recording: Recording) -> float:
    """The torsional oscillation amplitude of loco_slip_control.metrics (r (omega_L - omega_R), its RMS about
    the mean), worst axle, over the steady part (from STEADY_FROM_S), m/s."""
    from loco_slip_control.metrics import control_metrics

    t = np.array([truth.stamp_ns for truth in recording.truths]) * 1e-9
    steady = t >= STEADY_FROM_S
    truth = {
        name: np.array([getattr(x, name) for x in recording.truths])[steady]
        for name in (
            "velocity",
            "slip_ratio",
            "slip_velocity",
            "normal_force",
            "adhesion_force",
            "adhesion_level",
            "wheel_left_velocity",
            "wheel_right_velocity",
        )
    }
    command = {
        name: np.array([getattr(c, name) for c in recording.commands])[steady]
        for name in ("slip_ratio_reference", "detected_level")
    }
    from loco_slip_control.reference import cached_reference_tables

    metrics = control_metrics(
        t[steady],
        truth,
        command,
        [],
        cached_reference_tables(recording.params),
        wheel_radius=recording.params.geometry.r,
    )
    worst: float = max(metrics["torsional_oscillation_amplitude"]["rms_mps"].values())
    return worst


def main(argv: Sequence[str] | None = None) -> int:
    from loco_slip_control.reference import cached_reference_tables

    parser = argparse.ArgumentParser(
        prog="python -m loco_analysis.chattering_study", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=None, help="directory for chattering_study.png")
    args = parser.parse_args(argv)
    recordings: dict[str, dict[str, Recording]] = {level: {} for level in CASES}
    print(
        "| adhesion after the drop | controller | lambda_22 in 40-100 Hz | command 22 in 40-100 Hz | "
        "command 11 in 40-100 Hz | command 22 in 2-40 Hz | lambda_22 peak to peak | torsional RMS, m/s | "
        "suppression, s | mean applied torque, N m |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for level in CASES:
        for name, controller in CONTROLLERS.items():
            rec = case_recording(level, controller)
            recordings[level][name] = rec
            m = measure(rec, level, cached_reference_tables(rec.params))
            t = np.array([truth.stamp_ns for truth in rec.truths]) * 1e-9
            command_22 = np.array([c.torque_setpoint for c in rec.commands])[t >= STEADY_FROM_S, 3]
            low = band_peak(command_22, rec.scenario.dt, LOW_BAND_HZ)
            lines = " | ".join(f"{m[k][1]:.3g} at {m[k][0]:.0f} Hz" for k in ("lambda_22", "command_22", "command_11"))
            print(
                f"| {level} | {name} | {lines} | {low[1]:.3g} at {low[0]:.0f} Hz | {m['lambda_22_p2p']:.4f} | "
                f"{torsional_amplitude(rec):.4f} | {m['suppression_s']:.2f} | {m['applied_torque_mean_Nm']:.0f} |",
                flush=True,
            )
    write_plot(recordings, args.out, "chattering_study.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
