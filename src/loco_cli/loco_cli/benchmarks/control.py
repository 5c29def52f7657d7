"""Controller step cost, and the whole offline closed loop (sec5_6) as simulated time over wall time."""

from __future__ import annotations

import time

from loco_cli.closed_loop import OfflineLoop
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario, scenario_from_mapping
from loco_slip_control.bench import bench_controller


def run(args) -> dict:
    path = CONFIG_DIR / "scenarios" / "sec5_6.yaml"
    scenario = load_scenario(path)
    if args.duration or args.quick:
        import yaml

        data = yaml.safe_load(path.read_text())
        data["duration_s"] = args.duration or 1.0
        scenario = scenario_from_mapping(data, str(path))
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
    return result
