"""The PCC emulator (loco_sim.pcc_emulator) over loopback against a scripted bridge; no ROS.

The emulator runs in real time, so these runs are short (sec5_6 at 250 Hz for 0.4 s: 100
periods) and their assertions read what the emulator recorded (truth bag, summary) rather
than assume that every command made its deadline.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

from loco_core.signals import MODE_FALLBACK
import loco_trdp as c
from loco_trdp.udp import Endpoint
from loco_bag.bag import read_bag
from loco_core.scenario import load_scenario
from loco_pcc.clock import LINK_UP_PERIODS
from loco_sim.pcc_emulator import SUMMARY_FILE, EmulatorConfig, PccEmulator

ROOT = Path(__file__).resolve().parents[2]
RATE_HZ = 250.0
DURATION_S = 0.4
TORQUE = 2000.0
WATCHDOG = 10
RAMP_S = 0.1


def scenario_file(directory: Path, **changes) -> Path:
    data = yaml.safe_load((ROOT / "config" / "scenarios" / "sec5_6.yaml").read_text())
    data.update(duration_s=DURATION_S, pcc_rate_hz=RATE_HZ, **changes)
    path = directory / "emu.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class ScriptedBridge(threading.Thread):
    """Answers each sensor frame as `answer(frame) -> list of datagrams` says, until the emulator stops."""

    def __init__(self, answer):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.answer, self.frames = answer, []
        self.receiver = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
        self.sender = c.TelegramSender(c.TORQUE_COMMAND_COM_ID)
        self.stop = False

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def command(self, frame, torque=TORQUE, *, index=None, stamp=None, mode=0) -> bytes:
        return self.sender.encode(
            c.encode_torque_command(
                c.TorqueCommandFrame(
                    frame.sample_time_ns if stamp is None else stamp,
                    frame.sample_index if index is None else index,
                    (torque,) * 4,
                    mode=mode,
                )
            )
        )

    def run(self) -> None:
        while True:
            try:
                data, source = self.sock.recvfrom(4096)
            except socket.timeout:
                if self.stop:  # quiet after the emulator stopped: everything it sent is in
                    return
                continue
            frame = self.receiver.receive(data)
            self.emulator = source
            if frame is not None:
                self.frames.append(frame)
                for datagram in self.answer(self, frame):
                    self.sock.sendto(datagram, source)


def run_emulator(tmp_path: Path, answer, **config) -> tuple[dict, list, ScriptedBridge]:
    path = scenario_file(tmp_path)
    bridge = ScriptedBridge(answer)
    bridge.start()
    emulator = PccEmulator(
        load_scenario(path),
        path.read_text(),
        EmulatorConfig(bridge=Endpoint("127.0.0.1", bridge.port), listen=Endpoint("127.0.0.1", 0), **config),
    )
    try:
        summary = emulator.run(tmp_path / "run")
    finally:
        bridge.stop = True
        bridge.join()
        bridge.sock.close()
    truth = read_bag(tmp_path / "run" / "truth").topic("sim/ground_truth")
    return summary, truth, bridge


def applied(truth) -> np.ndarray:
    """The torque applied over each period: sample k+1's truth carries the command held over period k."""
    return np.array([t.torque_command for t in truth[1:]])


def test_applies_valid_commands_and_writes_truth_and_summary(tmp_path):
    # a watchdog longer than the run: a machine stall cannot turn on the fallback here
    summary, truth, bridge = run_emulator(tmp_path, lambda b, f: [b.command(f)], watchdog_periods=1000)
    periods = int(DURATION_S * RATE_HZ)
    assert summary["periods"] == periods and summary["finished"]
    assert len(truth) == periods and len(bridge.frames) == periods
    assert [f.sample_index for f in bridge.frames] == list(range(periods))
    assert [t.header.stamp.nanosec for t in truth] == [f.sample_time_ns for f in bridge.frames]
    # lock-step until the link is up, so period 0 has its command; a late one later is held
    assert np.all(applied(truth) == TORQUE)
    link = summary["link_start"]
    assert link["link_up"] and LINK_UP_PERIODS <= link["lockstep_samples"] < periods
    assert summary["deadline_misses"] < periods - link["lockstep_samples"]
    assert summary["receiver"]["accepted"] == periods and summary["mismatched_commands"] == 0
    # the lock-step samples have no deadline, and no latency in the real-time figures
    timed = periods - link["lockstep_samples"]
    assert timed - 1 <= summary["latency_s"]["count"] <= timed  # the last command may come after the end
    on_disk = json.loads((tmp_path / "run" / SUMMARY_FILE).read_text())
    assert on_disk["periods"] == periods and on_disk["node"] == "loco_pcc_emulator"
    assert bridge.frames[0].validity == c.VALID_ALL and bridge.frames[0].notch == 8


def test_the_clock_starts_once_the_link_answers_in_time(tmp_path):
    answer_delay_s = 0.05  # a graph's first sample is slow (every code path runs once)

    def answer(b, f):
        if f.sample_index == 0:
            threading.Event().wait(answer_delay_s)
        return [b.command(f)]

    summary, truth, bridge = run_emulator(tmp_path, answer, watchdog_periods=1000)
    link = summary["link_start"]
    assert link["link_up"] and link["duration_s"] >= answer_delay_s
    assert link["lockstep_samples"] >= 1 + LINK_UP_PERIODS  # the slow answer did not count
    assert applied(truth)[0].tolist() == [TORQUE] * 4  # period 0 was not missed
    assert summary["fallback_entries"] == 0
    assert len(bridge.frames) == int(DURATION_S * RATE_HZ)


def test_an_unanswered_first_frame_starts_the_clock_after_the_timeout(tmp_path):
    summary, truth, bridge = run_emulator(
        tmp_path, lambda b, f: [] if f.sample_index == 0 else [b.command(f)], watchdog_periods=1000, start_timeout_s=0.1
    )
    periods = int(DURATION_S * RATE_HZ)
    assert summary["link_start"] == {"lockstep_samples": 1, "link_up": False, "duration_s": None}
    assert summary["periods"] == periods
    assert summary["deadline_misses"] >= 1 and bridge.frames[1].pcc_flags & c.PCC_COMMAND_MISSED
    torque = applied(truth)
    assert torque[0].tolist() == [0.0] * 4 and np.all(torque[-10:] == TORQUE)


def test_frames_report_a_missed_period_in_their_flags(tmp_path):
    def answer(b, f):  # leave sample 10 unanswered
        return [] if f.sample_index == 10 else [b.command(f)]

    _, _, bridge = run_emulator(tmp_path, answer, watchdog_periods=1000)  # no fallback, whatever the machine
    assert bridge.frames[11].pcc_flags & c.PCC_COMMAND_MISSED
    assert not bridge.frames[11].pcc_flags & c.PCC_FALLBACK_ACTIVE


def test_bridge_silent_falls_back_after_the_watchdog_and_ramps_to_zero(tmp_path):
    last = 30

    def answer(b, f):  # the bridge dies after answering sample `last`
        return [b.command(f)] if f.sample_index <= last else []

    summary, truth, bridge = run_emulator(tmp_path, answer, watchdog_periods=WATCHDOG, fallback_ramp_s=RAMP_S)
    event = summary["fallback_events"][-1]  # (a machine stall may have caused an earlier, resumed one)
    assert event["resumed_period"] is None
    assert event["entered_period"] - event["last_valid_period"] == WATCHDOG
    assert event["last_valid_period"] <= last
    ramp_periods = int(round(RAMP_S * RATE_HZ))
    assert event["zero_period"] - event["entered_period"] == ramp_periods - 1
    torque = applied(truth)[:, 0]
    ramp = torque[event["entered_period"] : event["zero_period"] + 1]
    assert ramp[0] < TORQUE and np.all(np.diff(ramp) < 0) and ramp[-1] == 0.0
    assert np.all(torque[event["zero_period"] :] == 0.0)
    assert bridge.frames[event["entered_period"] + 1].pcc_flags & c.PCC_FALLBACK_ACTIVE


def test_stale_and_mismatched_commands_are_not_applied(tmp_path):
    def answer(b, f):
        if f.sample_index == 0:
            return [b.command(f)]
        previous = b.frames[-2]
        return [
            b.command(previous),  # answers the previous sample: too late
            b.command(f, index=f.sample_index + 7),
        ]  # right stamp, wrong sample index

    summary, truth, _ = run_emulator(tmp_path, answer, watchdog_periods=WATCHDOG, fallback_ramp_s=RAMP_S)
    periods = int(DURATION_S * RATE_HZ)
    # every frame after the first answered with a wrong index; the answer to the last may come after the end
    assert periods - 2 <= summary["mismatched_commands"] <= periods - 1
    assert summary["deadline_misses"] >= periods - 1
    assert summary["fallback_entries"] == 1


def test_degraded_commands_are_counted(tmp_path):
    summary, _, _ = run_emulator(tmp_path, lambda b, f: [b.command(f, 0.0, mode=MODE_FALLBACK)])
    assert summary["degraded_commands"] == summary["receiver"]["accepted"] > 0


def _emulator(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "loco_sim.pcc_emulator", *args], capture_output=True, text=True, timeout=60, cwd=ROOT
    )


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--out", "X"], "the following arguments are required: --bridge"),
        (["--bridge", "host:1", "--out", "X"], "--bridge: 'host' is not an IPv4 address"),
        (["--bridge", "127.0.0.1:1", "--listen", "127.0.0.1:70000", "--out", "X"], "--listen: port 70000"),
        (["--bridge", "127.0.0.1:1", "--out", "X", "--fallback-periods", "0"], "watchdog_periods must be at least 1"),
        (["--bridge", "127.0.0.1:1", "--out", "X", "--fault", "smoke"], "invalid choice: 'smoke'"),
        (["--bridge", "127.0.0.1:1", "--out", "X", "--start-timeout-s", "0"], "--start-timeout-s: must be > 0"),
    ],
)
def test_bad_arguments_are_one_line(tmp_path, args, words):
    args = [a.replace("X", str(tmp_path / "out")) for a in args]
    result = _emulator(str(scenario_file(tmp_path)), *args)
    lines = result.stderr.strip().splitlines()
    assert result.returncode != 0 and len(lines) == 1 and words in lines[0], result.stderr
    assert lines[0].startswith("loco_pcc_emulator: error: ")


def test_missing_scenario_and_existing_truth_are_one_line(tmp_path):
    result = _emulator(str(tmp_path / "nope.yaml"), "--bridge", "127.0.0.1:1", "--out", str(tmp_path))
    assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1 and "nope.yaml" in result.stderr
    (tmp_path / "truth").mkdir()
    result = _emulator(str(scenario_file(tmp_path)), "--bridge", "127.0.0.1:1", "--out", str(tmp_path))
    assert result.returncode == 1 and "truth: already exists" in result.stderr


def test_commands_from_another_source_than_the_bridge_are_dropped(tmp_path):
    """A valid-looking command for the right sample, sent from another port, is never applied."""
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    forged = c.TelegramSender(c.TORQUE_COMMAND_COM_ID)

    def answer(b, f):  # the intruder answers first, with more torque; the bridge answers too
        intruder.sendto(
            forged.encode(
                c.encode_torque_command(c.TorqueCommandFrame(f.sample_time_ns, f.sample_index, (2 * TORQUE,) * 4))
            ),
            b.emulator,
        )
        return [b.command(f)]

    try:
        summary, truth, _ = run_emulator(tmp_path, answer)
    finally:
        intruder.close()
    accepted = summary["receiver"]["accepted"]  # the intruder's telegram of a sample comes just before
    assert accepted > 0 and summary["foreign_commands"] in (accepted, accepted + 1)  # the bridge's (or alone, last)
    assert np.all(applied(truth) <= TORQUE)
