"""Controller step cost, the whole offline closed loop (sec5_6) as simulated time over wall time, and, side by
side with that loop, `loco offline` and `loco report` end to end (each a process of its own, as a user runs it).

The end-to-end figures are also given as ratios to the loop measured in the same run; the loop and `loco
offline` run REPEATS times each, one after the other in turn (a machine whose speed drifts within the run
slows both alike), and the fastest of each is compared. On a loaded machine
they overstate: the bag writer and the figures run beside the loop and each other on the other core, which a
load takes away. Each child's peak resident memory comes from wait4 (through a small process, `_MEASURE`).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from loco_offline.closed_loop import OfflineLoop
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario, scenario_from_mapping
from loco_bench.controller_step import bench_controller

LOCO = [sys.executable, "-m", "loco_cli.main"]
REPEATS = 5
"""The closed loop and `loco offline` each run this often, in turn, and their fastest run counts (a busy
machine's stalls only ever add time); the other commands run once."""
IMPORTS = [
    sys.executable,
    "-c",
    "import loco_offline.closed_loop, loco_offline.bag_sink, loco_analysis.report, loco_analysis.plots",
]


def run(args) -> dict:
    path = CONFIG_DIR / "scenarios" / "sec5_6.yaml"
    scenario = load_scenario(path)
    text = path.read_text()
    if args.duration or args.quick:
        import yaml

        data = yaml.safe_load(text)
        data["duration_s"] = args.duration or 1.0
        scenario = scenario_from_mapping(data, str(path))
        text = yaml.safe_dump(data, sort_keys=False)
    steps = 2000 if args.quick else 20000
    result = {"controller_step": bench_controller(scenario.parameters(), steps, dt=scenario.dt)}
    with tempfile.TemporaryDirectory(prefix="loco-bench-control-") as tmp:
        scratch = Path(tmp)
        scenario_file = scratch / "scenario.yaml"
        scenario_file.write_text(text)
        walls, builds, offline = [], [], []
        for i in range(REPEATS):  # in turn: the loop in this process, then `loco offline` as a user runs it
            t0 = time.perf_counter()
            loop = OfflineLoop(scenario)
            builds.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            loop.run()
            walls.append(time.perf_counter() - t0)
            del loop
            offline.append(_timed(LOCO + ["offline", str(scenario_file), "--out", str(scratch / f"np{i}")], scratch))
        wall, build = min(walls), builds[0]
        result["closed_loop"] = {
            "walls_s": walls,
            "scenario": scenario.name,
            "simulated_s": scenario.duration_s,
            "wall_s": wall,
            "construction_s": build,
            "realtime_factor": scenario.duration_s / wall,
            "us_per_period": wall / scenario.periods * 1e6,
            "includes": "sim + sensors + truth + simplified estimator + seed controller, per period",
        }
        result["end_to_end"] = end_to_end(scratch, scenario_file, _fastest(offline), wall)
    return result


_MEASURE = """
import os, sys
pid = os.fork()
if pid == 0:
    os.execv(sys.argv[2], sys.argv[2:])
_, status, usage = os.wait4(pid, 0)
with open(sys.argv[1], "w") as f:
    f.write(f"{os.waitstatus_to_exitcode(status)} {usage.ru_maxrss}")
"""
"""Runs a command and writes its exit code and peak RSS (KiB). A small process of its own starts it: a child
inherits the RSS high-water mark of the process it was forked and exec'd from (Linux), here the benchmark's."""


def _fastest(runs: list[dict]) -> dict:
    """The fastest run's figures (_timed), with every run's wall time."""
    return {**min(runs, key=lambda run: run["wall_s"]), "walls_s": [run["wall_s"] for run in runs]}


def _timed(command: list[str], scratch: Path) -> dict:
    """Wall time and peak resident memory of a child process (which must succeed)."""
    figures = scratch / "rusage.txt"
    started = time.perf_counter()
    child = subprocess.run(
        [sys.executable, "-S", "-c", _MEASURE, str(figures), *command],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    wall = time.perf_counter() - started
    code, maxrss = (int(x) for x in figures.read_text().split()) if figures.is_file() else (child.returncode, 0)
    if code != 0:
        raise RuntimeError(f"{' '.join(command)}: exit {code}: {child.stderr.strip().splitlines()[-1:]}")
    return {"wall_s": wall, "peak_rss_MB": maxrss / 1024}


def end_to_end(scratch: Path, scenario_file: Path, offline: dict, loop_wall_s: float) -> dict:
    """`loco offline` (`offline`: its runs beside the loop's) and `loco report` as a user runs them (no plots,
    their default) and with `--plots`, on its bag, against the loop."""
    bag = str(scratch / "plots" / "bag")
    runs = {
        "imports": _timed(IMPORTS, scratch),
        "offline": offline,
        "offline_plots": _timed(
            LOCO + ["offline", str(scenario_file), "--out", str(scratch / "plots"), "--plots"], scratch
        ),
        "report": _timed(LOCO + ["report", bag, "--out", str(scratch / "report")], scratch),
        "report_plots": _timed(LOCO + ["report", bag, "--out", str(scratch / "report_plots"), "--plots"], scratch),
    }
    bag_bytes = sum(f.stat().st_size for f in (scratch / "plots" / "bag").iterdir())
    for figures in runs.values():
        figures["over_loop"] = figures["wall_s"] / loop_wall_s
    runs["report"]["minus_loop_s"] = runs["report"]["wall_s"] - loop_wall_s
    return {
        "loop_wall_s": loop_wall_s,
        "bag_MB": bag_bytes / 1e6,
        **runs,
        "includes": "each a process of its own: interpreter start, imports (the 'imports' row alone), "
        "construction, loop, bag, metrics.json, plots",
    }
