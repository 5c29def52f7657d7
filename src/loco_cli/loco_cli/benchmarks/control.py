"""Controller step cost, the whole offline closed loop (sec5_6) as simulated time over wall time, and, side by
side with that loop, `loco offline` and `loco report` end to end (each a process of its own, as a user runs it).

The end-to-end figures are ratios to the loop measured in the same run, so they stay meaningful on a loaded
machine; each child's peak resident memory comes from wait4.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from loco_cli.closed_loop import OfflineLoop
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario, scenario_from_mapping
from loco_slip_control.bench import bench_controller

LOCO = [sys.executable, "-m", "loco_cli.main"]
IMPORTS = [sys.executable, "-c", "import loco_cli.closed_loop, loco_cli.bag, loco_cli.report, loco_cli.plots"]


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
    t0 = time.perf_counter()
    loop = OfflineLoop(scenario)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    loop.run()
    wall = time.perf_counter() - t0
    result["closed_loop"] = {"scenario": scenario.name, "simulated_s": scenario.duration_s, "wall_s": wall,
                             "construction_s": build, "realtime_factor": scenario.duration_s / wall,
                             "us_per_period": wall / scenario.periods * 1e6,
                             "includes": "sim + sensors + truth + simplified estimator + seed controller, per period"}
    del loop
    result["end_to_end"] = end_to_end(text, wall)
    return result


def _timed(command: list[str]) -> dict:
    """Wall time and peak resident memory of a child process (which must succeed)."""
    started = time.perf_counter()
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - started
    stderr = child.stderr.read().decode(errors="replace")
    child.stderr.close()
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise RuntimeError(f"{' '.join(command)}: exit {child.returncode}: {stderr.strip().splitlines()[-1:]}")
    return {"wall_s": wall, "peak_rss_MB": usage.ru_maxrss / 1024}


def end_to_end(scenario_text: str, loop_wall_s: float) -> dict:
    """`loco offline` with and without plots and `loco report` with and without plots on its bag, against the loop."""
    with tempfile.TemporaryDirectory(prefix="loco-bench-control-") as tmp:
        tmp = Path(tmp)
        scenario = tmp / "scenario.yaml"
        scenario.write_text(scenario_text)
        runs = {
            "imports": _timed(IMPORTS),
            "offline": _timed(LOCO + ["offline", str(scenario), "--out", str(tmp / "plots")]),
            "offline_no_plots": _timed(LOCO + ["offline", str(scenario), "--out", str(tmp / "no_plots"), "--no-plots"]),
            "report": _timed(LOCO + ["report", str(tmp / "plots" / "bag"), "--out", str(tmp / "report")]),
            "report_no_plots": _timed(LOCO + ["report", str(tmp / "plots" / "bag"), "--out", str(tmp / "report_np"),
                                              "--no-plots"]),
        }
        bag_bytes = sum(f.stat().st_size for f in (tmp / "plots" / "bag").iterdir())
    for name, figures in runs.items():
        figures["over_loop"] = figures["wall_s"] / loop_wall_s
    runs["report"]["minus_loop_s"] = runs["report"]["wall_s"] - loop_wall_s
    return {"loop_wall_s": loop_wall_s, "bag_MB": bag_bytes / 1e6, **runs,
            "includes": "each a process of its own: interpreter start, imports (the 'imports' row alone), "
                        "construction, loop, bag, metrics.json, plots"}
