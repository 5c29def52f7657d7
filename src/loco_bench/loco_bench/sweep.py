"""Sweep throughput: the same cases on the Dask local cluster and in a sequential loop, in one run.

Cases: the first cases of config/sweeps/robustness.yaml (all five controller kinds, the
robustness draws) cut to --duration simulated seconds (default 3 s; --quick: 1 s, fewer
cases). The sequential loop runs them one after another in this process with the same
`run_case` the workers run; the Dask side streams them to a results.jsonl as `loco sweep`
does. Both are warmed first (imports, the peak tables: one throw-away case per process), so
the ratio is the steady state; the cold start (cluster start-up, worker warm-up) is reported
apart. Per-case overhead: a batch of near-empty cases (5 PCC periods, no controller),
whose compute is negligible: the worker time each costs on the cluster, beyond its cost in
the sequential loop.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import yaml

from loco_core.params import CONFIG_DIR

SPEC = CONFIG_DIR / "sweeps" / "robustness.yaml"


def _cases(duration: float, count: int, *, tiny: bool = False):
    from loco_sweep.spec import spec_from_mapping

    data = yaml.safe_load(SPEC.read_text())
    data["set"] = dict(data.get("set") or {}, duration_s=duration)
    factors = dict(data["factors"])
    for name, value in list(factors.items()):  # sequences must fit the shorter duration
        if isinstance(value, dict) and "random_sequence" in value:
            factors[name] = {
                "choice": [
                    [{"t": 0.0, ("level" if name == "adhesion" else "notch"): v}]
                    for v in value["random_sequence"]["values"]
                ]
            }
    if tiny:
        factors["controller"] = ["none"]
    data["factors"] = factors
    spec = spec_from_mapping(data, f"{SPEC} (bench)", SPEC.parent)
    return list(spec.cases[:count])


def _sequential(cases) -> float:
    from loco_sweep.case import run_case
    from loco_sweep.engine import payload

    started = time.perf_counter()
    for case in cases:
        record = run_case({**payload(case, Path("."), False), "out": None})
        if record["status"] != "ok":
            raise RuntimeError(f"bench case {case.id} failed: {record['error']}")
    return time.perf_counter() - started


def _on_cluster(engine, cases, out: Path, key_prefix: str) -> tuple[float, float]:
    """(wall time, sum of the cases' own time on their workers); a new key prefix for each batch."""
    from loco_sweep.engine import stream_cases
    from loco_sweep.store import ResultsStore

    inside = 0.0
    with ResultsStore(out / "results.jsonl") as store:
        started = time.perf_counter()
        for record in stream_cases(engine, cases, out, store, key_prefix=key_prefix):
            if record["status"] != "ok":
                raise RuntimeError(f"bench case {record['id']} failed: {record['error']}")
            inside += record["timing"]["total_s"]
        return time.perf_counter() - started, inside


def warm_worker(case_payload: dict) -> str:
    """Run one throw-away case in this process (imports, peak tables)."""
    from loco_sweep.case import run_case

    return run_case(case_payload)["status"]


def run(args) -> dict:
    from loco_sweep.engine import Engine, payload

    duration = args.duration or (1.0 if args.quick else 3.0)
    count = 6 if args.quick else 12
    tiny_count = 10 if args.quick else 40
    cases = _cases(duration, count)
    warm = _cases(0.05, 1)
    tiny = _cases(0.005, tiny_count, tiny=True)
    workers = os.cpu_count() or 1
    rounds = 1 if args.quick else 2
    _sequential(warm)  # imports, peak tables: this process
    out = Path(tempfile.mkdtemp(prefix="loco-bench-sweep-"))
    sequential, on_dask = [], []
    try:
        started = time.perf_counter()
        engine = Engine(out, workers=workers)
        startup = time.perf_counter() - started
        try:
            t0 = time.perf_counter()
            engine.client.run(warm_worker, {**payload(warm[0], out, False), "out": None})  # every worker
            warmup = time.perf_counter() - t0
            for r in range(rounds):  # alternated: a change of the machine's load hits both
                sequential.append(_sequential(cases))
                on_dask.append(_on_cluster(engine, cases, out, f"bench{r}")[0])
            tiny_wall, tiny_inside = _on_cluster(engine, tiny, out, "tiny")
        finally:
            engine.close()
    finally:
        shutil.rmtree(out, ignore_errors=True)
    seq, dask = min(sequential), min(on_dask)
    return {
        "cases": len(cases),
        "simulated_s_per_case": duration,
        "workers": workers,
        "engine": f"dask LocalCluster, {workers} worker process(es) x 1 thread",
        "rounds": [{"sequential_wall_s": a, "dask_wall_s": b, "speedup": a / b} for a, b in zip(sequential, on_dask)],
        "sequential_wall_s": seq,
        "dask_wall_s": dask,
        "sequential_cases_per_min": 60.0 * len(cases) / seq,
        "dask_cases_per_min": 60.0 * len(cases) / dask,
        "speedup": seq / dask,
        "target_speedup": 1.8,
        "cold_start": {"cluster_startup_s": startup, "worker_warmup_s": warmup},
        "per_case_overhead": {
            "tiny_cases": len(tiny),
            "tiny_case_periods": 5,
            "worker_s_per_case_outside_run_case": (tiny_wall * workers - tiny_inside) / len(tiny),
            "run_case_s_per_tiny_case": tiny_inside / len(tiny),
            "dask_wall_s_per_tiny_case": tiny_wall / len(tiny),
        },
        "note": "best of the alternated rounds; both sides warmed (one case per process first); "
        "speed varies with the machine's other load",
    }
