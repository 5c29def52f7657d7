"""The speed-differential PD's derivative term damps the wheelsets' torsional modes in closed loop.

Scenario: sec5_6's first 1.5 s (wet, notch 8, noise and 2 % model errors on), in which the front
wheelset 11 slips beyond the adhesion peak from ~0.3 s to ~1.2 s. Beyond the peak the creep
slope is negative: the contact feeds energy into the wheelset's torsional modes instead of
damping them (the unstable-slip vibration of Fig 3.12), and with the P part alone (K_D = 0)
|L_P| > 1 at the 61 and 75 Hz modes (Fig 5.2, test_speed_differential.py): the 75 Hz mode grows
while the wheel slips. The derivative term, K_D D(s) on the motor speed, lowers |L| there by
more than ten times and damps it.

Amplitude measured on the ground truth: motor 11's angular velocity band-passed 45-95 Hz (both
modes; zero-phase Butterworth), RMS over [0.3, 1.5) s, after the start-up transient of the
notch-8 step at t = 0, which both runs share. Measured: RMS 0.00016 rad/s (peak 0.0008) with the
Table B.12 K_D = 20 N s^2/rad, 0.033 rad/s (peak 0.19) with K_D = 0, at 74.4 Hz: a ratio of ~210.
The bound, a ratio above 10, is the attenuation of |L| at the resonances that the Fig 5.2 analysis
guarantees (peak_PD < peak_P / 10 there); the torque command's oscillation in the band falls by 17
(1.96 against 33.6 N m RMS), also bounded at 10. Without K_D the slip of wheelset 11 also doubles
(0.133 against 0.058 m/s).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml
from scipy import signal

from loco_offline.closed_loop import OfflineLoop
from loco_core.params import CONFIG_DIR, DEFAULT_PARAMETERS_FILE, load_parameters
from loco_core.scenario import scenario_from_mapping
from loco_core.wheelset import torsional_frequencies_hz

DURATION_S = 1.5
WINDOW_S = (0.3, 1.5)
BAND_HZ = (45.0, 95.0)
FRONT = 0  # wheelset 11


def _parameters_with_zero_K_D(tmp_path):
    text = DEFAULT_PARAMETERS_FILE.read_text()
    text, count = re.subn(r"^(\s*K_D:\s*)[^\s#]+", r"\g<1>0.0", text, flags=re.MULTILINE)
    assert count == 1
    path = tmp_path / "locomotive_K_D_0.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{'K_D': truth arrays, 'no K_D': ...}: the same scenario and seed, K_D = 0 from a parameters file."""
    zero = _parameters_with_zero_K_D(tmp_path_factory.mktemp("params"))
    nominal, without = load_parameters(), load_parameters(zero)
    assert nominal.controller.K_D > 0.0 and without.controller.K_D == 0.0
    assert without.controller == nominal.controller.__class__(**{**vars(nominal.controller), "K_D": 0.0})
    out = {}
    for label, parameters in (("K_D", "locomotive.yaml"), ("no K_D", str(zero))):
        data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
        data.update(duration_s=DURATION_S, parameters=parameters)
        loop = OfflineLoop(scenario_from_mapping(data, f"<sec5_6 {label}>"))
        recording = loop.run()
        assert loop.controller.pd.K_D == (nominal.controller.K_D if label == "K_D" else 0.0)
        out[label] = {
            name: np.array([getattr(x, name) for x in recording.truths])
            for name in ("motor_velocity", "slip_velocity", "torque_command")
        }
        out[label]["t"] = np.arange(len(recording.truths)) * recording.scenario.dt
    return out


def _band(x, fs=1000.0):
    b, a = signal.butter(2, [f / (fs / 2) for f in BAND_HZ], btype="bandpass")
    return signal.filtfilt(b, a, x, axis=0)


def _window(run):
    return (run["t"] >= WINDOW_S[0]) & (run["t"] < WINDOW_S[1])


def _torsional_rms(run, name="motor_velocity"):
    return float(np.sqrt(np.mean(_band(run[name][:, FRONT])[_window(run)] ** 2)))


def test_the_front_wheelset_slips_in_both_runs(runs):
    """The premise: wheelset 11 runs beyond the wet peak (slip velocity well above the ~5 mm/s of
    stable creep) in the window, with and without K_D."""
    for run in runs.values():
        assert run["slip_velocity"][_window(run), FRONT].max() > 0.04


def test_without_K_D_the_75_Hz_mode_oscillates(runs):
    run = runs["no K_D"]
    rms = _torsional_rms(run)
    assert rms > 0.01  # rad/s; measured 0.033
    x = _band(run["motor_velocity"][:, FRONT])[_window(run)]
    spectrum = np.abs(np.fft.rfft(x * np.hanning(x.size), n=8 * x.size))
    frequency = np.fft.rfftfreq(8 * x.size, d=1e-3)[int(np.argmax(spectrum))]
    mode = torsional_frequencies_hz(load_parameters())[1]
    assert abs(frequency - mode) < 0.05 * mode, (frequency, mode)


def test_the_derivative_term_damps_the_torsional_modes(runs):
    """RMS of motor 11's 45-95 Hz speed with K_D at least ten times lower than without (measured ~210),
    and so is the torque command's oscillation in the same band."""
    with_kd, without = _torsional_rms(runs["K_D"]), _torsional_rms(runs["no K_D"])
    assert with_kd < without / 10.0, (with_kd, without)
    torque_with = _torsional_rms(runs["K_D"], "torque_command")
    torque_without = _torsional_rms(runs["no K_D"], "torque_command")
    assert torque_with < torque_without / 10.0, (torque_with, torque_without)
