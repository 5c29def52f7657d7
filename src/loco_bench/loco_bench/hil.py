"""`loco bench hil`: the closed loop through the PCC emulator and the bridge, beside a UDP ping-pong floor.

- floor: this process sends a sensor-frame-sized datagram (168 bytes) to a child process on
  127.0.0.1 once per PCC period, and the child answers with a command-sized one (92 bytes):
  round trip p50/p99/max, the least any telegram exchange between two processes costs here;
- HIL: `loco run SCENARIO --pcc emulator` as run by the command (emulator; bridge, estimator,
  controller and recorder in the command's real-time layout) over sec5_6 stretched to 60 s at 1 kHz, once per bridge
  receive mode (spin, thread): deadline misses, fallback periods and the latency the
  emulator measures (sensor frame sent -> command telegram received: p50/p99/max), the
  bridge's own share (frame received -> command sent) and what it skipped;
- the same at 500 Hz with the default receive mode: where the loop has twice the time;
- beside them, the sim node's real-time graph at 1 kHz over the same scenario, in the same
  layout: the same estimator, controller and recorder without the link.

Run the pong side alone: python -m loco_bench.hil pong PORT
"""

from __future__ import annotations

import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from loco_bench.graph import _scenario, cpu_per_period, graph_run

PING_ROUND_TRIPS = 5000
PING_WARMUP = 200
SENSOR_DATAGRAM, COMMAND_DATAGRAM = 168, 92


def _pong(port: int) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
        reply = bytes(COMMAND_DATAGRAM)
        while True:
            data, source = sock.recvfrom(2048)
            if not data:
                return 0
            sock.sendto(reply, source)


def udp_floor(round_trips: int, period_s: float) -> dict[str, Any]:
    """Round trips paced at the PCC period (as the emulator sends), this process blocking on the answer."""
    from loco_launch.graph import free_udp_ports

    (port,) = free_udp_ports(1)
    child = subprocess.Popen([sys.executable, "-m", "loco_bench.hil", "pong", str(port)])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(1.0)
    try:
        ping = bytes(SENSOR_DATAGRAM)
        for _ in range(100):  # until the child listens
            sock.sendto(ping, ("127.0.0.1", port))
            try:
                sock.recv(2048)
                break
            except socket.timeout:
                continue
        rtt, lost, period_ns = [], 0, int(period_s * 1e9)
        next_tick = time.perf_counter_ns()
        for i in range(round_trips + PING_WARMUP):
            next_tick += period_ns
            t0 = time.perf_counter_ns()
            sock.sendto(ping, ("127.0.0.1", port))
            try:
                sock.recv(2048)
            except socket.timeout:
                lost += 1
                continue
            if i >= PING_WARMUP:
                rtt.append(time.perf_counter_ns() - t0)
            while time.perf_counter_ns() < next_tick:  # the emulator's pacing: the rest of the period
                pass
        return {
            "round_trips": len(rtt),
            "lost": lost,
            "period_s": period_s,
            **_percentiles(rtt),
            "datagrams_bytes": [SENSOR_DATAGRAM, COMMAND_DATAGRAM],
        }
    finally:
        sock.sendto(b"", ("127.0.0.1", port))
        sock.close()
        child.wait(10)


def _percentiles(ns) -> dict[str, float]:
    lat = np.asarray(ns, dtype=float) * 1e-9
    return {"p50_s": float(np.percentile(lat, 50)), "p99_s": float(np.percentile(lat, 99)), "max_s": float(lat.max())}


def hil_run(scenario: Path, out: Path, receive_mode: str, compose: str | None = None) -> dict[str, Any]:
    """One `loco run --pcc emulator` in real time (default layout: the command's): the emulator's and the
    bridge's figures."""
    from loco_launch.graph import BRIDGE, EMULATOR, REALTIME_COMPOSE, GraphConfig, run_graph

    result = run_graph(
        GraphConfig(
            scenario=scenario,
            out=out,
            mode="realtime",
            compose=compose or REALTIME_COMPOSE,
            pcc="emulator",
            bridge_params={"receive_mode": receive_mode},
        )
    )
    emulator = result["sim"]
    (bridge,) = [line for line in result["nodes"][BRIDGE] if line.get("event") == "stopped"]
    periods = max(1, emulator["periods"])
    period_s = 1.0 / emulator["pcc_rate_hz"]
    cpu = cpu_per_period(result, periods, period_s)
    cpu[EMULATOR] = {
        "cpu_s": emulator["cpu_s"],
        "per_period_s": emulator["cpu_s"] / periods,
        "of_period": emulator["cpu_s"] / periods / period_s,
        "of_wall": emulator["cpu_s"] / emulator["wall_s"],
    }
    latency, bridge_latency = emulator["latency_s"], bridge["latency_s"]
    return {
        "periods": emulator["periods"],
        "wall_s": emulator["wall_s"],
        "deadline_misses": emulator["deadline_misses"],
        "deadline_miss_rate": emulator["deadline_misses"] / periods,
        "fallback_periods": emulator["fallback_periods"],
        "fallback_entries": emulator["fallback_entries"],
        "tick_overruns": emulator["tick_overruns"],
        "skipped_ticks": emulator["skipped_ticks"],
        "latency": {
            "p50_s": latency["p50"],
            "p99_s": latency["p99"],
            "max_s": latency["max"],
            "count": latency["count"],
        },
        "bridge_latency": {
            "p50_s": bridge_latency["p50"],
            "p99_s": bridge_latency["p99"],
            "max_s": bridge_latency["max"],
        },
        "cpu_per_period": cpu,
        "bridge": {
            name: bridge[name]
            for name in ("published", "superseded", "stale_samples", "stale_commands", "commands_sent")
        },
    }


def run(args) -> dict[str, Any]:
    quick = bool(getattr(args, "quick", False))
    duration = getattr(args, "duration", None) or (3.0 if quick else 60.0)
    round_trips = 500 if quick else PING_ROUND_TRIPS
    results: dict[str, Any] = {
        "duration_s": duration,
        "pcc_rate_hz": 1000.0,
        "targets": {
            "deadline_miss_rate": 0.01,
            "deadline_miss_rate_goal": 0.001,
            "latency_p99_s": 0.002,
            "latency_p99_s_goal": 0.001,
        },
    }
    from loco_pcc_bridge.node_parameters import RECEIVE_MODES

    results["udp_floor"] = udp_floor(round_trips, 1e-3)
    results["hil"] = {}
    with tempfile.TemporaryDirectory(prefix="loco-bench-hil-") as tmp:
        scenario = _scenario(Path(tmp), duration)
        for mode in RECEIVE_MODES:
            results["hil"][mode] = hil_run(scenario, Path(tmp) / f"run_{mode}", mode)
        half_rate = _scenario(Path(tmp) / "500hz", duration, pcc_rate_hz=500.0)
        results["hil_500hz"] = {RECEIVE_MODES[0]: hil_run(half_rate, Path(tmp) / "run_500hz", RECEIVE_MODES[0])}
        from loco_launch.graph import REALTIME_COMPOSE

        sil = graph_run(scenario, Path(tmp) / "sil_realtime", "realtime", REALTIME_COMPOSE)
        results["sil_realtime_composed"] = {
            **sil,
            "deadline_miss_rate": sil["deadline_misses"] / max(1, sil["periods"]),
        }
    floor = results["udp_floor"]
    results["ratio_to_floor"] = {
        mode: {
            "latency_p50": r["latency"]["p50_s"] / floor["p50_s"],
            "latency_p99": r["latency"]["p99_s"] / floor["p99_s"],
        }
        for mode, r in results["hil"].items()
        if r["latency"]["p50_s"] is not None
    }
    results["notes"] = (
        "latency: the emulator's, sensor frame sent -> command telegram received (kernel receive "
        "time); bridge_latency: frame read -> command sent, inside the graph process; the graph "
        "is loco run --pcc emulator (bridge, estimator, controller composed; recorder apart)"
    )
    return results


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "pong":
        sys.exit(_pong(int(sys.argv[2])))
    print("usage: python -m loco_bench.hil pong PORT", file=sys.stderr)
    sys.exit(2)
