"""HIL runs over loopback: PCC emulator -> TRDP-format link -> bridge -> estimator -> controller, and back.

The runs use sec5_6 at a PCC rate of 250 Hz: at 1 kHz a busy small machine misses deadlines
whatever the link does (docs/benchmarks.md), and these tests are about the link, not the speed.

Tolerance of "the same control outcome" (emulator + bridge against the sim node in lock-step,
which equals `loco offline`): with every command on time and every sample seen, the two runs
are the same computation and agree to rounding. Each period that went wrong in real time (a
missed deadline, or a sample the graph never saw) held another torque than the lock-step run
applied for one period: per axle at most the tractive-effort ceiling T_c apart, which moves
the train by at most 4 T_c (R / r) dt / m of speed, m the mass of locomotive and wagons (a
lower bound of the effective mass: the wheelsets' inertia adds to it). The bound on the
final velocity is that times the number of such periods; on the tractive impulse, the same
in newton-seconds.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from loco_core.traction import max_motor_torque

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
RATE_HZ = 250.0
WATCHDOG = 10
RAMP_S = 0.2


def scenario(directory: Path, duration_s: float, name: str = "hil.yaml") -> Path:
    data = yaml.safe_load((ROOT / "config" / "scenarios" / "sec5_6.yaml").read_text())
    data.update(duration_s=duration_s, pcc_rate_hz=RATE_HZ)
    path = directory / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def bag_topics(bag: Path) -> dict[str, int]:
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def stamps(msgs) -> np.ndarray:
    return np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs], dtype=np.int64)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The lock-step sim-node graph and `loco run --pcc emulator` on the same 1.5 s scenario."""
    from loco_cli.main import main

    base = tmp_path_factory.mktemp("hil")
    path = scenario(base, 1.5)
    assert main(["run", str(path), "--out", str(base / "sil"), "--plots"]) == 0
    assert main(["run", str(path), "--out", str(base / "hil"), "--pcc", "emulator", "--plots"]) == 0
    return path, base / "sil", base / "hil"


def test_emulator_run_writes_bag_truth_metrics_and_plots_as_the_sim_graph(runs):
    _, sil, hil = runs
    topics = bag_topics(hil / "bag")
    for topic in (
        "/scenario",
        "/notch",
        "/radar/ground_speed",
        "/imu",
        "/motor_feedback",
        "/estimate",
        "/torque_command",
        "/diagnostics",
    ):
        assert topics.get(topic, 0) > 0, topic
    assert "/sim/ground_truth" not in topics and "/sim/status" not in topics  # the bridge is not a simulator
    assert bag_topics(hil / "truth")["/sim/ground_truth"] == int(1.5 * RATE_HZ)
    sil_metrics, hil_metrics = (json.loads((d / "metrics.json").read_text()) for d in (sil, hil))
    assert {"sim", "estimator", "control"} <= set(hil_metrics) and "skipped" not in hil_metrics
    assert hil_metrics["truth"].endswith("truth") and hil_metrics["pcc"]["periods"] == int(1.5 * RATE_HZ)
    emulator = json.loads((hil / "pcc_emulator.json").read_text())
    assert 0.0 < emulator["cpu_s"] <= 1.2 * emulator["wall_s"]  # while it ticked: one thread, one core
    assert set(hil_metrics["control"]) == set(sil_metrics["control"])
    assert sorted(p.name for p in sil.glob("*.png")) == sorted(p.name for p in hil.glob("*.png")) != []
    link = hil_metrics["measured"]["link"]  # at 1 Hz: the last one recorded may precede the end
    assert link["diagnostics"] >= 1 and 0 < int(link["last"]["received"]) <= int(1.5 * RATE_HZ)
    lines = [
        json.loads(line.split("loco-graph: ", 1)[1])
        for line in (hil / "logs" / "loco_container.out").read_text().splitlines()
        if line.startswith("loco-graph: ")
    ]
    (bridge,) = [x for x in lines if x["node"] == "loco_pcc_bridge" and x["event"] == "stopped"]
    assert bridge["receiver"]["received"] == int(1.5 * RATE_HZ) and bridge["receiver"]["lost"] == 0


def test_same_control_outcome_as_the_sim_graph_within_the_timing_bound(runs):
    from loco_analysis.analysis import load_run

    path, sil, hil = runs
    reference, run = load_run(sil / "bag"), load_run(hil / "bag")
    assert np.array_equal(reference.stamps_ns, run.stamps_ns)  # merged on the emulator's truth stamps
    pcc = json.loads((hil / "pcc_emulator.json").read_text())
    unseen = int(np.sum(~run.feedback["present"]))
    faulty = pcc["deadline_misses"] + unseen
    p = run.params
    dt = 1.0 / RATE_HZ
    mass = (
        p.masses.m_V
        + p.masses.m_B1
        + p.masses.m_B2
        + 4 * p.masses.m_W
        + run.scenario.wagon_count * run.scenario.wagon_mass_each_kg
    )
    impulse_per_period = 4 * max_motor_torque(p.traction, p.geometry) * p.traction.R / p.geometry.r * dt
    v_ref, v = reference.truth["velocity"][-1], run.truth["velocity"][-1]
    assert abs(v - v_ref) <= faulty * impulse_per_period / mass + 1e-9 * abs(v_ref), (faulty, v, v_ref)
    ref_metrics, metrics = (json.loads((d / "metrics.json").read_text()) for d in (sil, hil))
    impulse_ref, impulse = (x["control"]["tractive_impulse_Ns"] for x in (ref_metrics, metrics))
    assert abs(impulse - impulse_ref) <= faulty * impulse_per_period + 1e-9 * impulse_ref
    if faulty == 0:  # the same computation
        np.testing.assert_allclose(run.command["torque_setpoint"], reference.command["torque_setpoint"], rtol=1e-9)
    # one command per sample the graph saw, each answering its sample
    commands = run.command["present"]
    assert np.all(commands <= run.feedback["present"])


def _hil_graph(tmp_path: Path, duration_s: float, compose: str):
    from loco_launch.graph import Graph, GraphConfig

    return Graph(
        GraphConfig(
            scenario=scenario(tmp_path, duration_s),
            out=tmp_path / "run",
            mode="realtime",
            compose=compose,
            pcc="emulator",
            sim_params={"fallback_periods": WATCHDOG, "fallback_ramp_s": RAMP_S},
        )
    )


def _ticking(out_path: Path, process: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Wait until an emulator process has started its clock (its first stdout line, in `out_path`)."""
    end = time.monotonic() + timeout_s
    while "periods at" not in out_path.read_text():
        assert process.poll() is None and time.monotonic() < end, "the PCC emulator did not start"
        time.sleep(0.02)


def test_bridge_killed_emulator_falls_back_within_the_watchdog_and_ramps_to_zero(tmp_path):
    with _hil_graph(tmp_path, 3.0, "none") as graph:
        graph.wait_connected(60)
        emulator = graph.start_emulator()
        _ticking(emulator.out_path, emulator.process)
        time.sleep(0.8)  # ~200 periods under control
        graph.nodes["loco_pcc_bridge"].process.kill()
        summary = graph._wait(graph.emulator_finished, 60, "the emulator did not finish", ("loco_pcc_bridge",))
        graph.stop()
    from loco_bag.bag import read_bag

    event = summary["fallback_events"][-1]
    assert event["resumed_period"] is None  # no command came back
    assert event["entered_period"] - event["last_valid_period"] == WATCHDOG
    ramp_periods = int(round(RAMP_S * RATE_HZ))
    assert event["zero_period"] - event["entered_period"] == ramp_periods - 1
    truth = read_bag(tmp_path / "run" / "truth").topic("sim/ground_truth")
    applied = np.array([t.torque_command for t in truth])[1:]  # sample k+1 carries period k's torque
    ramp = applied[event["entered_period"] : event["zero_period"] + 1]
    assert np.all(np.diff(ramp, axis=0) <= 0) and np.all(ramp[-1] == 0) and np.all(ramp[0] > 0)
    assert np.all(applied[event["zero_period"] :] == 0)


def test_emulator_killed_diagnostics_go_stale_and_no_command_is_computed(tmp_path):
    from diagnostic_msgs.msg import DiagnosticStatus

    from loco_analysis.analysis import diagnostics_messages
    from loco_bag.bag import read_bag

    with _hil_graph(tmp_path, 10.0, "all") as graph:
        graph.wait_connected(60)
        emulator = graph.start_emulator()
        _ticking(emulator.out_path, emulator.process)
        time.sleep(1.6)  # at least one diagnostics period while it runs
        emulator.process.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        time.sleep(2.5)  # two diagnostics periods after the timeout
        codes = graph.stop()
    assert codes["loco_container"] == 0 and codes["loco_recorder"] == 0
    bag = read_bag(tmp_path / "run" / "bag")
    feedback = stamps(bag.topic("motor_feedback"))
    commands = stamps(bag.topic("torque_command"))
    estimates = stamps(bag.topic("estimate"))
    assert commands.max() <= feedback.max() and np.all(np.isin(commands, feedback))
    assert np.all(np.isin(estimates, feedback))  # nothing estimated without a sample
    diagnostics = diagnostics_messages(tmp_path / "run" / "bag")
    levels = [d.status[0].level for d in diagnostics]
    assert levels[-1] == int.from_bytes(DiagnosticStatus.STALE, "little")
    stale = int.from_bytes(DiagnosticStatus.STALE, "little")
    running = [i for i, level in enumerate(levels) if level != stale]
    assert running and running[-1] < len(levels) - 1  # not stale while it ran, stale after
    last = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    assert int(last["published"]) == feedback.size
    assert time.monotonic() - killed_at > 2.0


def test_real_pcc_address_runs_without_truth_and_lists_what_it_skipped(tmp_path):
    """`--pcc udp://HOST:PORT`: a PCC of its own (here an emulator started apart), no truth, no emulator."""
    from loco_launch.graph import GraphConfig, free_udp_ports, run_graph
    from loco_analysis.report import report_run

    bridge_port, pcc_port = free_udp_ports(2)
    with (tmp_path / "pcc.out").open("w") as pcc_out:  # the child keeps its own descriptor
        pcc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "loco_sim.pcc_emulator",
                str(scenario(tmp_path, 30.0, "pcc.yaml")),
                "--bridge",
                f"127.0.0.1:{bridge_port}",
                "--listen",
                f"127.0.0.1:{pcc_port}",
                "--out",
                str(tmp_path / "pcc"),
            ],
            cwd=ROOT,
            stdout=pcc_out,
        )
    try:
        # a real PCC is up before the graph starts: the run's duration counts from the graph's connection
        # (docs/pcc-link.md), and a loaded machine can take longer than that to start the emulator
        _ticking(tmp_path / "pcc.out", pcc)
        out = tmp_path / "run"
        result = run_graph(
            GraphConfig(
                scenario=scenario(tmp_path, 1.0),
                out=out,
                mode="realtime",
                compose="all",
                pcc=f"udp://127.0.0.1:{pcc_port}",
                bridge_params={"local_address": "127.0.0.1", "local_port": bridge_port},
            )
        )
    finally:
        pcc.send_signal(signal.SIGINT)
        pcc.wait(30)
    assert result["sim"] == {"pcc": f"udp://127.0.0.1:{pcc_port}", "duration_s": 1.0}
    assert not (out / "truth").exists() and "loco_pcc_emulator" not in result["nodes"]
    metrics = report_run(out / "bag", out)
    assert set(metrics["skipped"]) == {"sim", "estimator", "control", "plots"}
    assert "sim" not in metrics and metrics["truth"] is None
    assert metrics["measured"]["sample_coverage"] == 1.0 and metrics["measured"]["command_coverage"] > 0.5
    assert (out / "measured_signals.png").is_file() and (out / "fig5_4_slip_ratio_references.png").is_file()
    assert not (out / "fig3_8_velocities.png").exists()


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--pcc", "serial"], "--pcc serial: expected none, emulator or udp://HOST:PORT"),
        (["--pcc", "udp://pcc.local:17224"], "'pcc.local' is not an IPv4 address"),
        (["--pcc", "emulator", "--mode", "lockstep"], "--pcc runs in real time"),
    ],
)
def test_bad_pcc_options_are_one_line(tmp_path, args, words):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "loco_cli.main",
            "run",
            str(scenario(tmp_path, 1.0)),
            "--out",
            str(tmp_path / "o"),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and words in lines[0], result.stderr


class WirePcc:
    """A PCC on loopback for a stop test: sends a sensor frame every PCC period from its own port and keeps
    every torque command telegram that comes back (what went over the wire)."""

    def __init__(self):
        import threading

        from link_helpers import FakePcc

        self.fake = FakePcc()
        self.sent: list[int] = []  # sample times of the frames sent
        self.commands: list = []
        self.bridge_port = 0
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._send, daemon=True),
            threading.Thread(target=self._receive, daemon=True),
        ]

    @property
    def port(self) -> int:
        return self.fake.port

    def start(self, bridge_port: int) -> None:
        self.bridge_port = bridge_port
        for thread in self._threads:
            thread.start()

    @staticmethod
    def telegram(k: int, stamp_ns: int) -> bytes:
        """Sample k: a train running steadily (sample 0 of link_helpers' stream, stamped anew)."""
        from dataclasses import replace

        from link_helpers import measurements
        import loco_trdp as c

        meas = replace(measurements(0), stamp_ns=stamp_ns, radar_stamp_ns=stamp_ns)
        dataset = c.encode_sensor_frame(c.sensor_frame_from_measurements(meas, sample_index=k, notch=8))
        return c.encode_telegram(dataset, sequence_counter=k, com_id=c.SENSOR_FRAME_COM_ID)

    def _send(self) -> None:

        period = int(1e9 / RATE_HZ)
        start = time.perf_counter_ns()
        k = 0
        while not self._stop.is_set():
            due = start + k * period
            while time.perf_counter_ns() < due:
                time.sleep(0.0002)
            stamp = due - start + period
            self.fake.send(self.telegram(k, stamp), self.bridge_port)
            self.sent.append(stamp)
            k += 1

    def _receive(self) -> None:
        self.fake.sock.settimeout(0.05)
        while not self._stop.is_set():
            try:
                frame = self.fake.receiver.receive(self.fake.sock.recv(4096))
            except (socket.timeout, OSError):
                continue
            if frame is not None:
                self.commands.append(frame)

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join()
        self.fake.close()


@pytest.mark.parametrize("compose", ["all+recorder", "all"])
def test_a_stop_mid_run_leaves_in_the_bag_everything_that_went_over_the_wire(tmp_path, compose):
    """SIGINT to the graph while the PCC keeps sending: one zero-torque command at once for the newest frame,
    none after; every frame answered, every command sent and the final /diagnostics are in the bag."""
    from loco_analysis.analysis import diagnostics_messages
    from loco_launch.graph import Graph, GraphConfig, free_udp_ports
    from loco_core.signals import MODE_FALLBACK
    from loco_bag.bag import read_bag

    pcc = WirePcc()
    (bridge_port,) = free_udp_ports(1)
    config = GraphConfig(
        scenario=scenario(tmp_path, 30.0),
        out=tmp_path / "run",
        mode="realtime",
        compose=compose,
        pcc=f"udp://127.0.0.1:{pcc.port}",
        bridge_params={"local_port": bridge_port, "pcc_source_port": pcc.port},
    )
    try:
        with Graph(config) as graph:
            graph.wait_connected(60)
            pcc.start(bridge_port)
            time.sleep(1.5)
            codes = graph.stop()  # as Ctrl-C: the bridge first, the recorder after it
            time.sleep(0.2)  # the PCC goes on sending: nothing answers now
    finally:
        pcc.stop()
    assert set(codes.values()) == {0}
    bag = read_bag(tmp_path / "run" / "bag")
    feedback = stamps(bag.topic("motor_feedback"))
    recorded = {
        m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: tuple(m.torque_setpoint)
        for m in bag.topic("torque_command")
    }
    wire = pcc.commands
    *answers, zero = wire
    assert zero.mode == MODE_FALLBACK and zero.torque_setpoint == (0.0,) * 4  # the last one, and only one
    assert not any(cmd.torque_setpoint == zero.torque_setpoint for cmd in answers) and len(answers) > 100
    assert zero.sample_time_ns == feedback.max()  # the newest frame, published before its answer
    assert np.all(np.isin([cmd.sample_time_ns for cmd in wire], feedback))  # every frame answered is in the bag
    for cmd in answers:  # every command sent is in the bag, as sent
        assert recorded[cmd.sample_time_ns] == cmd.torque_setpoint
    final = {kv.key: kv.value for kv in diagnostics_messages(tmp_path / "run" / "bag")[-1].status[0].values}
    assert int(final["commands_sent"]) == len(answers) and int(final["zero_commands"]) == 1
    assert int(final["published"]) == feedback.size
    assert len(pcc.sent) > len(wire)  # frames after the stop got no answer
