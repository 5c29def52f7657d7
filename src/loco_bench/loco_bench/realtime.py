"""`loco bench realtime`: every real-time target of the PCC loop in one run, each repeated.

Each figure is measured `REPEATS` times and reported as min / median / max beside its target:
- real time at the scenario's PCC rate (sec5_6 stretched to 60 s at 1 kHz) in both
  deployments, in the layout `loco run --mode realtime` uses: SIL (the sim node's graph) and
  HIL (`loco run --pcc emulator`: the emulator; the bridge, estimator and controller composed;
  the recorder); and SIL in the other layouts (the recorder composed too; one process per node):
  deadline-miss rate, fallback periods, sensor-to-command latency p99;
- lock-step throughput over sec5_6 (20 s), composed and one process per node, periods/s;
- the offline closed loop (sim + sensors + truth + estimator + seed controller + PCC check)
  over sec5_6, in multiples of real time;
- the seed controller's step, median µs (loco_bench.controller_step on synthetic estimates).
- the machine's own floor: a bare spin loop reading the clock for 20 s, counting the gaps
  longer than 0.5 ms and 1 ms (the process was descheduled): what any 1 kHz loop here loses;
  and the same loop in two processes at once, as HIL runs two busy processes (the emulator and
  the graph): what each of them loses;
- a second floor for a design that does not spin: two processes exchanging a UDP frame each period, one
  sleeping to its deadlines and blocking on the answer, the other blocking on receive (misses and CPU per
  period of each);
- CPU time per period of each process of every real-time run (loco_ros.process reports it), which a
  busy machine does not inflate the way it inflates wall time;
- the machine's speed: a fixed reference workload (small numpy arrays, slotted records,
  Python calls: the kind of work a period does) timed at the start, beside each offline run
  and at the end. A VM's speed can change within the hour without any gap in the floor
  (docs/benchmarks.md); a figure is comparable with another run's only at a similar
  reference time.
The sim step against scipy RK45 at matched accuracy is `loco bench sim` (one RK45 run costs
about as much as everything here).
"""

from __future__ import annotations

import json
import math
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from loco_bench.graph import SEC5_6, _scenario, graph_run
from loco_bench.hil import hil_run

REPEATS = 3
REFERENCE_ITERATIONS = 20_000
REFERENCE_CHUNKS = 5
REALTIME_S = 60.0
LOCKSTEP_S = 20.0
TARGETS = {
    "realtime_deadline_miss_rate": ("<=", 0.001),
    "realtime_fallback_periods": ("<=", 0),
    "realtime_latency_p99_s": ("<=", 0.001),
    "lockstep_composed_periods_per_s": (">=", 3000.0),
    "lockstep_process_per_node_periods_per_s": (">=", 1500.0),
    "offline_realtime_factor": (">=", 20.0),
    "seed_controller_step_median_us": ("<=", 10.0),
    "realtime_cpu_of_period": ("<=", 0.25),
}


def spread(values: list[float]) -> dict[str, float]:
    return {"min": min(values), "median": statistics.median(values), "max": max(values), "runs": values}


def _meets(target: str, value: float) -> bool:
    op, bound = TARGETS[target]
    return value <= bound if op == "<=" else value >= bound


def _judge(name: str, target: str, values: list[float]) -> dict[str, Any]:
    """Spread of one figure and whether its worst run meets the target."""
    worst = max(values) if TARGETS[target][0] == "<=" else min(values)
    return {
        "what": name,
        **spread(values),
        "target": f"{TARGETS[target][0]} {TARGETS[target][1]}",
        "met_by_every_run": _meets(target, worst),
    }


def realtime_runs(label: str, run: Callable[[Path], dict[str, Any]], tmp: Path, repeats: int) -> dict[str, Any]:
    runs = [run(tmp / f"{label}_{i}") for i in range(repeats)]
    latency = [r["latency"]["p99_s"] if "latency" in r else r["latency_s"]["p99"] for r in runs]
    return {
        "runs": runs,
        "deadline_miss_rate": _judge(label, "realtime_deadline_miss_rate", [r["deadline_miss_rate"] for r in runs]),
        "fallback_periods": _judge(label, "realtime_fallback_periods", [r["fallback_periods"] for r in runs]),
        "latency_p99_s": _judge(label, "realtime_latency_p99_s", latency),
        "cpu_of_period_busiest_process": _judge(
            label,
            "realtime_cpu_of_period",
            [max((p["of_period"] for p in r["cpu_per_period"].values()), default=math.nan) for r in runs],
        ),
    }


def scheduling_gaps(duration_s: float) -> dict[str, Any]:
    """Gaps in a bare clock-reading spin loop: how often and how long this process lost its core."""
    gaps = []
    now = last = time.perf_counter_ns()
    end = now + int(duration_s * 1e9)
    while now < end:
        now = time.perf_counter_ns()
        if now - last > 500_000:
            gaps.append(now - last)
        last = now
    return {
        "duration_s": duration_s,
        "gaps_over_0.5ms": len(gaps),
        "gaps_over_1ms": sum(g > 1_000_000 for g in gaps),
        "max_gap_s": max(gaps, default=0) * 1e-9,
    }


@dataclass(slots=True)
class _Record:
    stamp_ns: int
    values: np.ndarray
    scale: float


def _reference_work(n: int) -> float:
    total = 0.0
    for i in range(n):
        values = np.empty(4)
        values[:] = i
        record = _Record(i, values[1:], math.sqrt(i))
        total += float(record.values[0]) * record.scale
    return total


def reference_workload_us(iterations: int = REFERENCE_ITERATIONS, chunks: int = REFERENCE_CHUNKS) -> float:
    """The median cost of one iteration of the reference workload over `chunks` chunks, µs (the machine's speed)."""
    _reference_work(1000)
    costs = []
    for _ in range(chunks):
        started = time.perf_counter_ns()
        _reference_work(iterations)
        costs.append((time.perf_counter_ns() - started) / iterations * 1e-3)
    return statistics.median(costs)


def scheduling_gaps_in_pairs(duration_s: float) -> list[dict[str, Any]]:
    """scheduling_gaps in this process and in a second one at the same time (two busy processes)."""
    code = (
        "import json, sys; from loco_bench.realtime import scheduling_gaps; print(flush=True); "
        "print(json.dumps(scheduling_gaps(float(sys.argv[1]))))"
    )
    with subprocess.Popen([sys.executable, "-c", code, repr(duration_s)], stdout=subprocess.PIPE, text=True) as other:
        other.stdout.readline()  # the second process is up: both loops start now
        here = scheduling_gaps(duration_s)
        out, _ = other.communicate()
    if other.returncode != 0:
        raise RuntimeError(f"the second process of the two-process floor exited with {other.returncode}")
    return [here, json.loads(out)]


def _blocking_echo(port: int) -> int:
    """The far side of sleeping_udp_floor: blocks on receive, answers each datagram; an empty one ends it, and
    its CPU time while it answered goes to stdout."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
        print(flush=True)
        started = None
        while True:
            data, source = sock.recvfrom(2048)
            if not data:
                break
            started = started if started is not None else time.process_time()
            sock.sendto(data[:92], source)
    print(json.dumps({"cpu_s": time.process_time() - (started or time.process_time())}), flush=True)
    return 0


def sleeping_udp_floor(duration_s: float, period_s: float = 1e-3) -> dict[str, Any]:
    """The floor of a design that does not spin: two processes exchanging a UDP frame each period, this one
    sleeping to each deadline (absolute, 1 ns timer slack) and blocking on the answer, the other blocking on
    receive. A period misses when its answer is not in by the next deadline, or its wake-up came a whole
    period late (the deadline is then skipped, as TickSchedule does)."""
    from loco_launch.graph import free_udp_ports
    from loco_core.realtime import precise_timeouts

    precise_timeouts()
    (port,) = free_udp_ports(1)
    code = f"import sys; from loco_bench.realtime import _blocking_echo; sys.exit(_blocking_echo({port}))"
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child.stdout.readline()  # bound: the exchange starts now
    frame = bytes(168)
    periods = int(round(duration_s / period_s))
    misses, late_answers, lost_wakeups = 0, 0, 0
    period_ns = int(period_s * 1e9)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        cpu_started = time.process_time()
        deadline = time.monotonic_ns() + period_ns
        for _ in range(periods):
            now = time.monotonic_ns()
            if now < deadline:
                time.sleep((deadline - now) * 1e-9)
            elif now - deadline >= period_ns:  # woke a whole period late: that tick is lost
                lost_wakeups += 1
                misses += 1
                deadline += (now - deadline) // period_ns * period_ns
            deadline += period_ns
            sock.sendto(frame, ("127.0.0.1", port))
            sock.settimeout(max(deadline - time.monotonic_ns(), 1) * 1e-9)
            try:
                sock.recv(2048)
            except socket.timeout:
                late_answers += 1
                misses += 1
                sock.settimeout(1.0)
                sock.recv(2048)  # the answer still comes: keep the exchange in step
        cpu_s = time.process_time() - cpu_started
        sock.sendto(b"", ("127.0.0.1", port))
    out, _ = child.communicate(timeout=10)
    echo_cpu = json.loads(out.strip().splitlines()[-1])["cpu_s"]
    return {
        "duration_s": duration_s,
        "period_s": period_s,
        "periods": periods,
        "misses": misses,
        "miss_rate": misses / periods,
        "late_answers": late_answers,
        "lost_wakeups": lost_wakeups,
        "cpu_per_period_of_period": {"sleeper": cpu_s / periods / period_s, "echo": echo_cpu / periods / period_s},
    }


def offline_factor(scenario_path: Path) -> float:
    from loco_offline.closed_loop import OfflineLoop
    from loco_core.scenario import load_scenario

    scenario = load_scenario(scenario_path)
    loop = OfflineLoop(scenario)
    started = time.perf_counter()
    loop.run()
    return scenario.duration_s / (time.perf_counter() - started)


def controller_step_us(steps: int) -> float:
    from loco_core.scenario import load_scenario
    from loco_bench.controller_step import bench_controller

    params = load_scenario(SEC5_6).parameters()
    return bench_controller(params, steps, kinds=("seed",))["seed"]["step_median_us"]


def run(args) -> dict[str, Any]:
    from loco_launch.graph import REALTIME_COMPOSE
    from loco_pcc_bridge.node_parameters import RECEIVE_MODES  # the first is the bridge's default

    quick = bool(getattr(args, "quick", False))
    repeats = 1 if quick else REPEATS
    realtime_s = 3.0 if quick else (getattr(args, "duration", None) or REALTIME_S)
    lockstep_s = 2.0 if quick else LOCKSTEP_S
    others = [layout for layout in ("all", "all+recorder", "none") if layout != REALTIME_COMPOSE]
    results: dict[str, Any] = {
        "repeats": repeats,
        "realtime_duration_s": realtime_s,
        "pcc_rate_hz": 1000.0,
        "lockstep_duration_s": lockstep_s,
        "realtime_default_compose": REALTIME_COMPOSE,
    }
    results["machine_floor"] = scheduling_gaps(2.0 if quick else 20.0)
    results["machine_floor_two_processes"] = scheduling_gaps_in_pairs(2.0 if quick else 20.0)
    results["machine_floor_sleeping_udp"] = sleeping_udp_floor(2.0 if quick else 20.0)
    speed = results["machine_speed"] = {"reference_workload_us": {"start": reference_workload_us()}}
    with tempfile.TemporaryDirectory(prefix="loco-bench-realtime-") as tmp:
        tmp_path = Path(tmp)
        lock_scenario = _scenario(tmp_path / "lockstep", lockstep_s)
        offline_scenario = _scenario(tmp_path / "offline", lockstep_s)
        factors, references = [], []
        for _ in range(repeats):
            references.append(reference_workload_us())
            factors.append(offline_factor(offline_scenario))
        results["offline_realtime_factor"] = _judge("offline closed loop", "offline_realtime_factor", factors)
        speed["reference_workload_us"]["beside_offline_runs"] = references
        results["seed_controller_step_median_us"] = _judge(
            "seed controller step",
            "seed_controller_step_median_us",
            [controller_step_us(2000 if quick else 20000) for _ in range(repeats)],
        )
        results["lockstep_periods_per_s"] = {}
        for compose, target in (
            ("all+recorder", "lockstep_composed_periods_per_s"),
            ("all", "lockstep_composed_periods_per_s"),
            ("none", "lockstep_process_per_node_periods_per_s"),
        ):
            rates = [
                graph_run(lock_scenario, tmp_path / f"lockstep_{compose}_{i}", "lockstep", compose)["periods_per_s"]
                for i in range(repeats)
            ]
            results["lockstep_periods_per_s"][compose] = _judge(f"lock-step, compose {compose}", target, rates)
        rt_scenario = _scenario(tmp_path / "realtime", realtime_s)

        def sil(layout: str):
            return lambda out: graph_run(rt_scenario, out, "realtime", layout)

        results["realtime"] = {
            f"sil/{REALTIME_COMPOSE} (default)": realtime_runs("sil_default", sil(REALTIME_COMPOSE), tmp_path, repeats),
            f"hil/emulator/{REALTIME_COMPOSE} (default)": realtime_runs(
                "hil", lambda out: hil_run(rt_scenario, out, RECEIVE_MODES[0]), tmp_path, repeats
            ),
            **{f"sil/{layout}": realtime_runs(f"sil_{layout}", sil(layout), tmp_path, repeats) for layout in others},
        }
    speed["reference_workload_us"]["end"] = reference_workload_us()
    results["notes"] = (
        "real time: 1 kHz PCC, deadline misses and fallback periods as the PCC side counts them, "
        "latency = sample sent -> its command received; every run records a bag; compose all = sim "
        "(or bridge), estimator, controller in one loco_ros.container, all+recorder = with the "
        "recorder, none = one process per node"
    )
    return results
