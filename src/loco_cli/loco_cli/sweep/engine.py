"""Running a sweep's cases on Dask (dask.distributed) and streaming their records to DIR/results.jsonl.

Engine: a LocalCluster of one single-threaded worker process per core (the closed loop is
pure Python and numpy: threads would share one interpreter lock), its temporary directory
in DIR/dask-tmp; or `--scheduler tcp://HOST:8786`, a running cluster whose workers have
this project installed (for bags and in-flight markers they must also see DIR, e.g. on a
shared file system). Each case is one task with an explicit key, "case-<id>" (no pure
caching). A worker that dies (killed, out of memory) takes its case with it; the scheduler
runs it again on another worker, up to distributed.scheduler.allowed-failures times, after
which the case is recorded as failed (KilledWorker). A case whose code raises is recorded as
failed by the worker itself, with its error; the sweep goes on.

Nothing lost: each finished case is one fsync'ed line of results.jsonl as it completes;
`resume=True` skips the cases already there (by id: a hash of the case's scenario), so an
interrupted sweep (Ctrl-C, a killed driver) resumes where it stopped, running no case twice.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from loco_cli.sweep.case import case_dir, run_case
from loco_cli.sweep.spec import Case, SweepSpec
from loco_cli.sweep.store import ResultsStore, json_safe
from loco_core.errors import LocoError

RESULTS = "results.jsonl"
MANIFEST = "sweep.json"
RERUN = "rerun.json"
WORKER_WAIT_S = 60.0
CONNECT_TIMEOUT_S = 10


class SweepError(LocoError):
    """A sweep cannot start or go on (output directory, scheduler)."""


def _quiet_dask_logs(log_path: Path) -> logging.Handler:
    """The driver's distributed logs (worker restarts, lost workers) go to DIR/engine.log, not the terminal."""
    handler = logging.FileHandler(log_path)
    handler.setLevel(logging.INFO)
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    for name in ("distributed", "dask"):
        logger = logging.getLogger(name)
        logger.addHandler(handler)
        logger.propagate = False
    return handler


def worker_check() -> str:
    """Run on every worker of a remote cluster before the cases: the project must import there."""
    import loco_cli.sweep.case as case

    return case.__file__


class Engine:
    """A Dask client on a LocalCluster (default) or a running scheduler; use as a context manager."""

    def __init__(self, out: Path, *, scheduler: str | None = None, workers: int | None = None):
        import dask
        from dask.distributed import Client, LocalCluster

        self.out = out
        self.cluster = None
        self.tmp = out / "dask-tmp"
        self.tmp.mkdir(parents=True, exist_ok=True)
        dask.config.set({"temporary-directory": str(self.tmp)})
        self._log: logging.Handler | None = None
        started = time.perf_counter()
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            # The scheduler serves HTTP even without a dashboard: on a free port (":0"), so that a
            # second sweep (or test) at once neither clashes on 8787 nor warns about it.
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                                        local_directory=str(self.tmp), silence_logs=logging.ERROR,
                                        preload=["loco_cli.sweep.worker"])
            self.client = Client(self.cluster)
            self.description = f"dask LocalCluster, {n} worker process(es) x 1 thread"
            self._log = _quiet_dask_logs(out / "engine.log")   # after LocalCluster's silence_logs
        else:
            self._log = _quiet_dask_logs(out / "engine.log")
            try:
                self.client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError) as error:
                self._close_log()
                shutil.rmtree(self.tmp, ignore_errors=True)
                raise SweepError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there "
                                 f"({' '.join(str(error).split())})") from None
            try:
                self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                self.close()
                raise SweepError(f"--scheduler {scheduler}: no worker joined within {WORKER_WAIT_S:g} s "
                                 f"(start some: dask worker {scheduler})") from None
            try:
                self.client.run(worker_check)
            except Exception as error:
                self.close()
                raise SweepError(f"--scheduler {scheduler}: a worker cannot run sweep cases ({type(error).__name__}: "
                                 f"{' '.join(str(error).split())}); install this project in the workers' "
                                 f"environment") from None
            n = len(self.client.scheduler_info().get("workers", {}))
            self.description = f"dask scheduler {scheduler}, {n} worker(s) at start"
        self.startup_s = time.perf_counter() - started

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def map(self, payloads: Iterable[Mapping[str, Any]], key_prefix: str = "case") -> Iterator[dict[str, Any]]:
        """Submit one task per payload (key "<prefix>-<id>"); yield the records as they finish."""
        from dask.distributed import as_completed

        futures = {}
        for payload in payloads:
            future = self.client.submit(run_case, dict(payload), key=f"{key_prefix}-{payload['id']}", pure=False)
            futures[future] = payload
        try:
            for future in as_completed(futures):
                payload = futures.pop(future)
                try:
                    record = future.result()
                except Exception as error:   # lost workers (KilledWorker), task (de)serialisation
                    record = lost_record(payload["id"], error)
                future.release()
                yield record
        finally:
            if futures:
                self.client.cancel(list(futures), force=True)

    def close(self) -> None:
        try:
            self.client.close(timeout=10)
        except Exception:
            pass
        if self.cluster is not None:
            try:
                self.cluster.close(timeout=20)
            except Exception:
                pass
        self._close_log()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def _close_log(self) -> None:
        if self._log is not None:
            for name in ("distributed", "dask"):
                logging.getLogger(name).removeHandler(self._log)
            self._log.close()
            self._log = None

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def lost_record(case_id: str, error: BaseException) -> dict[str, Any]:
    """The record of a case whose task never returned (its worker kept dying, or it could not be sent)."""
    from distributed.scheduler import KilledWorker

    if isinstance(error, KilledWorker):
        message = (f"worker lost: the case's worker died {error.allowed_failures + 1} times while running it "
                   f"(KilledWorker; distributed.scheduler.allowed-failures = {error.allowed_failures})")
    else:
        message = f"task: {type(error).__name__}: {' '.join(str(error).split())}"
    return {"id": case_id, "status": "failed", "metrics": None, "error": message, "bag": None, "worker": None,
            "timing": {}}


def payload(case: Case, out: Path, keep_bag: bool) -> dict[str, Any]:
    return {"id": case.id, "scenario_text": case.text, "out": str(out.resolve()), "keep_bag": keep_bag}


def full_record(case: Case, record: Mapping[str, Any]) -> dict[str, Any]:
    """A worker's record with what the driver knows of the case (index, kinds, factors, scenario)."""
    return {"id": case.id, "index": case.index, "controller": case.controller, "estimator": case.estimator,
            **{k: v for k, v in record.items() if k != "id"}, "factors": dict(case.factors),
            "scenario": dict(case.scenario), "finished_unix": time.time()}


def stream_cases(engine: Engine, cases: Iterable[Case], out: Path, store: ResultsStore,
                 keep_bags: bool = False, key_prefix: str = "case") -> Iterator[dict[str, Any]]:
    """Run the cases on the engine; append each full record to the store as it finishes, and yield it."""
    by_id = {c.id: c for c in cases}
    for record in engine.map((payload(c, out, keep_bags) for c in by_id.values()), key_prefix=key_prefix):
        full = full_record(by_id[record["id"]], record)
        store.append(full)
        yield full


@dataclass
class SweepOutcome:
    spec: SweepSpec
    out: Path
    records: dict[str, dict[str, Any]]
    skipped: int
    ran: int
    wall_s: float
    engine: str = ""
    engine_startup_s: float = 0.0
    rerun_after_lost_worker: list[str] = field(default_factory=list)
    worst_reruns: dict[str, bool] = field(default_factory=dict)

    @property
    def failed(self) -> list[str]:
        return [cid for cid, r in self.records.items() if r["status"] != "ok"]


def _lost_markers(out: Path) -> dict[str, list[int]]:
    """In-flight markers left behind by dead workers: {case id: [pids]}."""
    found: dict[str, list[int]] = {}
    for path in (out / "inflight").glob("*.*"):
        cid, _, pid = path.name.partition(".")
        found.setdefault(cid, []).append(int(pid) if pid.isdigit() else -1)
    return found


def _write_manifest(out: Path, spec: SweepSpec, run: dict[str, Any]) -> None:
    path = out / MANIFEST
    manifest = {"spec": spec.source, "name": spec.name, "cases": len(spec.cases), "runs": []}
    if path.exists():
        try:
            old = json.loads(path.read_text())
            if isinstance(old, dict) and isinstance(old.get("runs"), list):
                manifest["runs"] = [r for r in old["runs"] if r.get("started_unix") != run["started_unix"]]
        except (OSError, json.JSONDecodeError):
            pass
    manifest["runs"].append(run)
    manifest["case_ids"] = [c.id for c in spec.cases]
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(json_safe(manifest), indent=1) + "\n")
    os.replace(tmp, path)


def prepare(out: Path, resume: bool) -> None:
    if (out / RESULTS).exists() and not resume:
        raise SweepError(f"{out / RESULTS}: already exists (--resume goes on with that sweep; or choose a new --out)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise SweepError(f"{out}: cannot create the output directory: {error.strerror}") from None


def run_sweep(spec: SweepSpec, out: Path, *, scheduler: str | None = None, workers: int | None = None,
              resume: bool = False, keep_bags: bool | None = None,
              progress: Callable[[int, int], None] | None = None) -> SweepOutcome:
    """Run the spec's cases not yet in DIR/results.jsonl, then the worst cases' bags; returns the outcome."""
    out = Path(out)
    prepare(out, resume)
    keep = spec.keep_bags if keep_bags is None else keep_bags
    by_id = {c.id: c for c in spec.cases}
    store = ResultsStore(out / RESULTS)
    records = {cid: r for cid, r in store.load().items() if cid in by_id}
    todo = [c for c in spec.cases if c.id not in records]
    shutil.rmtree(out / "inflight", ignore_errors=True)   # markers of an earlier, interrupted run
    started_unix, started = time.time(), time.perf_counter()
    run_info = {"started_unix": started_unix, "host": socket.gethostname(), "todo": len(todo),
                "skipped": len(records), "finished": False}
    _write_manifest(out, spec, run_info)
    outcome = SweepOutcome(spec=spec, out=out, records=records, skipped=len(records), ran=0, wall_s=0.0)
    engine = None
    try:
        if todo or _worst_without_bags(spec, records, out):
            engine = Engine(out, scheduler=scheduler, workers=workers)
            outcome.engine, outcome.engine_startup_s = engine.description, engine.startup_s
            run_info["engine"] = engine.description
        if todo:
            for done, full in enumerate(stream_cases(engine, todo, out, store, keep), start=1):
                records[full["id"]] = full
                outcome.ran = done
                if progress is not None:
                    progress(done, len(todo))
            lost = _lost_markers(out)
            outcome.rerun_after_lost_worker = sorted(cid for cid in lost if cid in records)
        outcome.worst_reruns = _ensure_worst_bags(spec, records, out, engine)
    finally:
        store.close()
        if engine is not None:
            engine.close()
        outcome.wall_s = time.perf_counter() - started
        run_info.update(wall_s=outcome.wall_s, ran=outcome.ran)
        _write_manifest(out, spec, run_info)
    shutil.rmtree(out / "inflight", ignore_errors=True)
    run_info.update(finished=True, rerun_after_lost_worker=outcome.rerun_after_lost_worker)
    _write_manifest(out, spec, run_info)
    worst = {cid for ids in worst_cases(spec, records).values() for cid in ids}
    for case in spec.cases:
        record = records.get(case.id)
        if record is not None and (record["status"] != "ok" or record.get("bag") or case.id in worst):
            write_case_file(out, case)
    return outcome


def worst_cases(spec: SweepSpec, records: Mapping[str, Mapping[str, Any]]) -> dict[str, list[str]]:
    """Per controller kind, the `spec.worst` ok cases with the longest excursion (then max slip velocity)."""
    from loco_cli.sweep.report import worst_by_controller

    return worst_by_controller(spec, records, spec.worst)


def _worst_without_bags(spec: SweepSpec, records, out: Path) -> list[str]:
    return [cid for ids in worst_cases(spec, records).values() for cid in ids
            if not (case_dir(out, cid) / "bag").exists()]


def _ensure_worst_bags(spec: SweepSpec, records: dict, out: Path, engine: Engine | None) -> dict[str, bool]:
    """Rerun each worst case that has no bag yet, keeping its bag; {id: rerun's metrics equal the record's}.

    The answer is also kept in DIR/cases/<id>/rerun.json for the reports of later runs.
    """
    missing = _worst_without_bags(spec, records, out)
    checked: dict[str, bool] = {}
    if not missing or engine is None:
        return checked
    by_id = {c.id: c for c in spec.cases}
    for record in engine.map((payload(by_id[cid], out, True) for cid in missing), key_prefix="bag"):
        stored = records[record["id"]]
        same = record["status"] == "ok" and json_safe(record["metrics"]) == stored["metrics"]
        checked[record["id"]] = same
        (case_dir(out, record["id"]) / RERUN).write_text(
            json.dumps({"reproduced": same, "status": record["status"], "error": record["error"]}) + "\n")
        if record.get("bag"):
            stored["bag"] = record["bag"]
    return checked


def rerun_check(out: Path, case_id: str) -> bool | None:
    """Whether the bag's rerun of a worst case reproduced its recorded metrics exactly (None: not rerun)."""
    try:
        return bool(json.loads((case_dir(out, case_id) / RERUN).read_text())["reproduced"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def write_case_file(out: Path, case: Case) -> Path:
    """DIR/cases/<id>/scenario.yaml: the case as a scenario file (`loco offline` reruns it)."""
    path = case_dir(out, case.id) / "scenario.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# {case.scenario.get('description', '')}\n" + case.text)
    return path
