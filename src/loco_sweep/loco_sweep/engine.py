"""Running a sweep's cases on Dask (dask.distributed) and streaming their records to DIR/results.jsonl.

Engine: a LocalCluster of one single-threaded worker process per core (the closed loop is
pure Python and numpy: threads would share one interpreter lock), its temporary directory
in DIR/dask-tmp; or `--scheduler tcp://HOST:8786`, a running cluster whose workers have
this project installed (for bags and in-flight markers they must also see DIR, e.g. on a
shared file system). Each case is one task with an explicit key, "case-<id>" (no pure
caching). A worker that dies (killed, out of memory) takes its case with it; the scheduler
runs it again on another worker, up to distributed.scheduler.allowed-failures times, after
which the case is recorded as failed (KilledWorker; the in-flight markers tell whether the
dead workers were running it or only had it queued). A case whose code raises is recorded
as failed by the worker itself, with its error; the sweep goes on.

A lost scheduler (killed, stopped, unreachable) fails no case: the driver stops with one
line naming it, and the cases not on disk stay resumable (`--resume` after a restart). A
case cancelled on the cluster by someone else is not run either, never failed.

Nothing lost: each finished case is one fsync'ed line of results.jsonl as it completes;
`resume=True` skips the cases already there (by id: a hash of the case's scenario), so an
interrupted sweep (Ctrl-C, a killed driver, a lost scheduler) resumes where it stopped,
running no case twice. One driver per directory: DIR/.lock (loco_sweep.lock).
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import socket
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import CancelledError
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, cast

from loco_sweep.case import case_dir, run_case
from loco_sweep.lock import DirectoryLock
from loco_sweep.numerics import fingerprint
from loco_sweep.spec import Case, SweepSpec
from loco_analysis.jsonsafe import json_safe
from loco_sweep.store import ResultsStore
from loco_core.errors import LocoError

if TYPE_CHECKING:
    from dask.distributed import Client, LocalCluster

RESULTS = "results.jsonl"
MANIFEST = "sweep.json"
RERUN = "rerun.json"
WORKER_WAIT_S = 60.0
CONNECT_TIMEOUT_S = 10
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss")
_ADDRESS = re.compile(
    r"^(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+)"
    r":(?P<port>[^/]*)$"
)


class SweepError(LocoError):
    """A sweep cannot start or go on (output directory, scheduler)."""


class SchedulerLost(SweepError):
    """The driver lost its Dask scheduler mid-sweep: the cases not yet on disk were not run."""

    def __init__(self, scheduler: str):
        super().__init__(f"lost the Dask scheduler {scheduler}")
        self.scheduler = scheduler


class CasesCancelled(SweepError):
    """Cases cancelled on the cluster (not by this driver): not run, resumable."""

    def __init__(self, ids: list[str]):
        super().__init__(
            f"{len(ids)} case(s) cancelled on the cluster, not by this sweep (not run: "
            f"--resume runs them): {', '.join(ids[:5])}{' ...' if len(ids) > 5 else ''}"
        )
        self.ids = ids


def scheduler_address(text: str) -> str:
    """`--scheduler`: a Dask scheduler address ([tcp|tls|ws|wss]://HOST:PORT), checked before anything starts."""
    hint = "expected [tcp://]HOST:PORT, e.g. tcp://127.0.0.1:8786"
    match = _ADDRESS.match(text.strip())
    if match is None:
        raise SweepError(f"--scheduler {text!r}: not a Dask scheduler address ({hint})")
    scheme = (match["scheme"] or "tcp").lower()
    if scheme in ("http", "https"):
        raise SweepError(
            f"--scheduler {text}: {scheme}:// is the dashboard's address, not the scheduler's "
            f"({hint}; the scheduler's port is 8786 by default)"
        )
    if scheme not in SCHEDULER_SCHEMES:
        raise SweepError(
            f"--scheduler {text}: unknown scheme {scheme}:// ({hint}; the schemes: "
            f"{', '.join(s + '://' for s in SCHEDULER_SCHEMES)})"
        )
    port = match["port"]
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise SweepError(f"--scheduler {text}: the port must be a number in 1..65535, got {port!r} ({hint})")
    return f"{scheme}://{match['host']}:{int(port)}"


_LOGGERS = ("distributed", "dask", "tornado")


def _engine_loggers() -> list[logging.Logger]:
    """The loggers of distributed, dask and tornado, with those dask's logging config gave handlers of their own
    (distributed.client, say, which does not propagate)."""
    names = set(_LOGGERS) | {
        n for n in logging.root.manager.loggerDict if n.startswith(tuple(f"{p}." for p in _LOGGERS))
    }
    return [logging.getLogger(n) for n in sorted(names)]


def _quiet_dask_logs(log_path: Path) -> logging.Handler:
    """The driver's distributed logs (worker restarts, lost workers, a lost scheduler's reconnect attempts) go
    to DIR/engine.log, never the terminal: the terminal handlers dask's config set up are taken off for good."""
    handler = logging.FileHandler(log_path)
    handler.setLevel(logging.INFO)
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    for logger in _engine_loggers():
        terminal = [h for h in logger.handlers if type(h) is logging.StreamHandler]
        for h in terminal:
            logger.removeHandler(h)
        if logger.name in _LOGGERS or terminal or not logger.propagate:
            logger.addHandler(handler)
            logger.propagate = False
    return handler


def worker_check(lock_path: str | None = None, token: str | None = None) -> dict[str, Any]:
    """Run on every worker of a remote cluster before the cases: the project must import there; and
    whether the worker sees DIR (its lock file holds the driver's token), where in-flight markers go."""
    import loco_sweep.case as case

    sees = False
    if lock_path is not None and token:
        try:
            sees = Path(lock_path).read_text().strip() == token
        except OSError:
            pass
    return {"module": case.__file__, "sees_out": sees}


def _one_line(error: BaseException) -> str:
    return f"{type(error).__name__}: {' '.join(str(error).split())}"


class Engine:
    """A Dask client on a LocalCluster (default) or a running scheduler; use as a context manager.

    `markers_visible`: whether the workers write their in-flight markers where the driver reads
    them (DIR): always on the local cluster, on a remote one when every worker saw DIR at start.
    """

    def __init__(self, out: Path, *, scheduler: str | None = None, workers: int | None = None):
        self.out = out
        self.cluster: LocalCluster | None = None
        self.client: Client | None = None
        self.tmp = out / "dask-tmp"
        self._log: logging.Handler | None = None
        self.scheduler = "of the local cluster" if scheduler is None else scheduler
        self.markers_visible = True
        started = time.perf_counter()
        try:
            self.tmp.mkdir(parents=True, exist_ok=True)
            if scheduler is None:
                self._start_local(workers)
            else:
                self._connect(scheduler)
        except BaseException:
            self.close()
            raise
        self.startup_s = time.perf_counter() - started

    def _start_local(self, workers: int | None) -> None:
        import dask
        from dask.distributed import Client, LocalCluster

        dask.config.set({"temporary-directory": str(self.tmp)})
        n = workers or os.cpu_count() or 1
        # The scheduler serves HTTP even without a dashboard: on a free port (":0"), so that a
        # second sweep (or test) at once neither clashes on 8787 nor warns about it.
        self.cluster = LocalCluster(  # type: ignore[no-untyped-call]  # distributed: LocalCluster() is not annotated
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            local_directory=str(self.tmp),
            silence_logs=logging.ERROR,
            preload=["loco_sweep.worker"],
        )
        self.client = Client(self.cluster)  # type: ignore[no-untyped-call]  # distributed: Client() is not annotated
        self.description = f"dask LocalCluster, {n} worker process(es) x 1 thread"
        self._log = _quiet_dask_logs(self.out / "engine.log")  # after LocalCluster's silence_logs

    def _connect(self, scheduler: str) -> None:
        import dask
        from dask.distributed import Client

        dask.config.set({"temporary-directory": str(self.tmp)})
        self._log = _quiet_dask_logs(self.out / "engine.log")
        try:
            # distributed: Client() is not annotated
            self.client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError, ValueError) as error:
            raise SweepError(
                f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({' '.join(str(error).split())})"
            ) from None
        try:
            self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise SweepError(
                f"--scheduler {scheduler}: no worker joined within {WORKER_WAIT_S:g} s "
                f"(start some: dask worker {scheduler})"
            ) from None
        lock = self.out / ".lock"  # the driver's (run_sweep): its text is the token a worker that sees DIR reads
        token = lock.read_text().strip() if lock.is_file() else None
        try:
            checks = self.client.run(worker_check, str(lock.resolve()), token)
        except Exception as error:
            if self.client.status != "running":
                raise SchedulerLost(scheduler) from None
            raise SweepError(
                f"--scheduler {scheduler}: a worker cannot run sweep cases ({_one_line(error)}); "
                f"install this project in the workers' environment"
            ) from None
        self.markers_visible = all(c["sees_out"] for c in checks.values())
        self.description = f"dask scheduler {scheduler}, {len(checks)} worker(s) at start"

    @property
    def workers(self) -> int:
        return len(cast("Client", self.client).scheduler_info().get("workers", {}))  # a started engine's

    def _lost(self) -> bool:
        return self.client is None or self.client.status != "running"

    def map(self, payloads: Iterable[Mapping[str, Any]], key_prefix: str = "case") -> Iterator[dict[str, Any]]:
        """Submit one task per payload (key "<prefix>-<id>"); yield the records as they finish.

        Raises SchedulerLost when the scheduler goes (the cases not yielded were not run) and, at
        the end, CasesCancelled for cases cancelled on the cluster by someone else.
        """
        from dask.distributed import as_completed
        from distributed.scheduler import KilledWorker

        futures = {}
        cancelled: list[str] = []
        for payload in payloads:
            future = cast("Client", self.client).submit(
                run_case, dict(payload), key=f"{key_prefix}-{payload['id']}", pure=False
            )
            futures[future] = payload
        try:
            for future in as_completed(futures):  # type: ignore[no-untyped-call]  # distributed: not annotated
                payload = futures.pop(future)
                try:
                    record = future.result()
                except KilledWorker as error:
                    record = lost_record(payload["id"], error, self._dead_markers(payload["id"]))
                except (CancelledError, Exception) as error:
                    if self._lost() or getattr(error, "reason", None) == "scheduler-connection-lost":
                        raise SchedulerLost(self.scheduler) from None
                    if isinstance(error, CancelledError):
                        cancelled.append(payload["id"])
                        future.release()
                        continue
                    record = lost_record(payload["id"], error)  # the task could not be sent or returned
                future.release()
                yield record
        finally:
            if futures and not self._lost():
                try:
                    client = cast("Client", self.client)  # not lost: not None
                    client.cancel(list(futures), force=True)  # type: ignore[no-untyped-call]  # distributed
                except Exception:
                    pass
        if cancelled:
            raise CasesCancelled(cancelled)

    def _dead_markers(self, case_id: str) -> int | None:
        """How many in-flight markers of a case dead workers left (None: the workers do not write them here)."""
        if not self.markers_visible:
            return None
        return len(list((self.out / "inflight").glob(f"{case_id}.*")))

    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.close(timeout=10)  # type: ignore[no-untyped-call]  # distributed: not annotated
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
            for logger in _engine_loggers():
                if self._log in logger.handlers:
                    logger.removeHandler(self._log)
                    if not logger.handlers:  # late messages of a closing client: not the terminal's (lastResort)
                        logger.addHandler(logging.NullHandler())
            self._log.close()
            self._log = None

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def lost_record(case_id: str, error: BaseException, running: int | None = None) -> dict[str, Any]:
    """The record of a case whose task never returned (its workers kept dying, or it could not be sent).

    running: how many of the dead workers were running the case (its in-flight markers left
    behind); the others had it only queued. None: unknown (the markers are not visible).
    """
    from distributed.scheduler import KilledWorker

    if isinstance(error, KilledWorker):
        message = killed_worker_message(error.allowed_failures, running)
    else:
        message = f"task: {_one_line(error)}"
    return {
        "id": case_id,
        "status": "failed",
        "metrics": None,
        "error": message,
        "bag": None,
        "worker": None,
        "timing": {},
    }


def killed_worker_message(allowed_failures: int, running: int | None) -> str:
    """What a KilledWorker means for the case: the scheduler counts every worker that died holding it,
    running it or only queued there (distributed.scheduler.allowed-failures + 1 of them)."""
    deaths = allowed_failures + 1
    setting = f"(KilledWorker; distributed.scheduler.allowed-failures = {allowed_failures})"
    workers = "1 worker" if deaths == 1 else f"{deaths} workers"
    if running is None:
        return (
            f"worker lost: {workers} died holding the case, running it or with it queued (which is unknown: "
            f"the workers do not see DIR for their in-flight markers) {setting}"
        )
    running = min(running, deaths)
    if running == deaths:
        return (
            f"worker lost: the worker running the case died {setting}"
            if deaths == 1
            else f"worker lost: {deaths} workers died while running the case {setting}"
        )
    if running == 0:
        it = "it" if deaths == 1 else "them"
        return (
            f"worker lost: {workers} died with the case queued on {it}, before it started (the case never "
            f"ran; the scheduler gives up on every task a dead worker held) {setting}"
        )
    return (
        f"worker lost: {workers} died holding the case: {running} while running it, {deaths - running} with it "
        f"only queued {setting}"
    )


def payload(case: Case, out: Path, keep_bag: bool) -> dict[str, Any]:
    return {"id": case.id, "scenario_text": case.text, "out": str(out.resolve()), "keep_bag": keep_bag}


def full_record(case: Case, record: Mapping[str, Any]) -> dict[str, Any]:
    """A worker's record with what the driver knows of the case (index, kinds, factors, scenario)."""
    return {
        "id": case.id,
        "index": case.index,
        "controller": case.controller,
        "estimator": case.estimator,
        **{k: v for k, v in record.items() if k != "id"},
        "factors": dict(case.factors),
        "scenario": dict(case.scenario),
        "finished_unix": time.time(),
    }


def stream_cases(
    engine: Engine,
    cases: Iterable[Case],
    out: Path,
    store: ResultsStore,
    keep_bags: bool = False,
    key_prefix: str = "case",
) -> Iterator[dict[str, Any]]:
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
    manifest: dict[str, Any] = {"spec": spec.source, "name": spec.name, "cases": len(spec.cases), "runs": []}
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


def run_sweep(
    spec: SweepSpec,
    out: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    keep_bags: bool | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SweepOutcome:
    """Run the spec's cases not yet in DIR/results.jsonl, then the worst cases' bags; returns the outcome.

    One driver per DIR (DIR/.lock, held until this returns or raises). A lost scheduler raises
    SweepError naming it, with every case not on disk left to `--resume`.
    """
    out = Path(out)
    if scheduler is not None:
        scheduler = scheduler_address(scheduler)
    prepare(out, resume)
    with DirectoryLock(out):
        prepare(out, resume)  # again, under the lock: a driver that finished meanwhile wrote results
        try:
            return _run_locked(spec, out, scheduler, workers, keep_bags, progress)
        except SchedulerLost as lost:
            raise SweepError(_lost_scheduler_message(lost, spec, out)) from None


def _lost_scheduler_message(lost: SchedulerLost, spec: SweepSpec, out: Path) -> str:
    ids = {c.id for c in spec.cases}
    done = sum(cid in ids and not _never_ran(r) for cid, r in ResultsStore(out / RESULTS).load().items())
    return (
        f"lost the Dask scheduler {lost.scheduler} mid-sweep: {done} of {len(spec.cases)} cases on disk, "
        f"the other {len(spec.cases) - done} not run (none failed by it): restart the cluster and go on with "
        f"--resume"
    )


def _run_locked(
    spec: SweepSpec,
    out: Path,
    scheduler: str | None,
    workers: int | None,
    keep_bags: bool | None,
    progress: Callable[[int, int], None] | None,
) -> SweepOutcome:
    keep = spec.keep_bags if keep_bags is None else keep_bags
    by_id = {c.id: c for c in spec.cases}
    store = ResultsStore(out / RESULTS)
    records = {cid: r for cid, r in store.load().items() if cid in by_id and not _never_ran(r)}
    todo = [c for c in spec.cases if c.id not in records]
    shutil.rmtree(out / "inflight", ignore_errors=True)  # markers of an earlier, interrupted run
    started_unix, started = time.time(), time.perf_counter()
    run_info = {
        "started_unix": started_unix,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "todo": len(todo),
        "skipped": len(records),
        "finished": False,
    }
    _write_manifest(out, spec, run_info)
    outcome = SweepOutcome(spec=spec, out=out, records=records, skipped=len(records), ran=0, wall_s=0.0)
    engine = None
    try:
        if todo or _worst_without_bags(spec, records, out):
            engine = Engine(out, scheduler=scheduler, workers=workers)
            outcome.engine, outcome.engine_startup_s = engine.description, engine.startup_s
            run_info["engine"] = engine.description
        if todo:
            # the engine: started above, as there are cases to run
            for done, full in enumerate(stream_cases(cast(Engine, engine), todo, out, store, keep), start=1):
                records[full["id"]] = full
                outcome.ran = done
                if progress is not None:
                    progress(done, len(todo))
            lost = _lost_markers(out)
            outcome.rerun_after_lost_worker = sorted(
                cid for cid in lost if cid in records and records[cid]["status"] == "ok"
            )
        outcome.worst_reruns = _ensure_worst_bags(spec, records, out, engine)
    except SchedulerLost as error:
        run_info["error"] = str(error)
        raise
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


def _never_ran(record: Mapping[str, Any]) -> bool:
    """A failed line of an older driver for a case that never ran: its future was cancelled (a lost
    scheduler: `FutureCancelledError ... scheduler-connection-lost`). Not a result: it runs on resume."""
    error = str(record.get("error") or "")
    return record.get("status") != "ok" and error.startswith(("task: FutureCancelledError", "task: CancelledError"))


def _rank_key(record: Mapping[str, Any]) -> tuple[float, float]:
    m = record["metrics"]
    # a record without suppression_s ranks by its time above, a lower bound of its suppression time
    return (m.get("max_suppression_s", m["max_excursion_time_s"]), m["max_slip_velocity_all_mps"])


def worst_cases(spec: SweepSpec, records: Mapping[str, Mapping[str, Any]]) -> dict[str, list[str]]:
    """Per controller kind, the ids of its `spec.worst` ok cases of longest suppression time (then highest
    slip velocity)."""
    ids = {c.id for c in spec.cases}
    by_kind: dict[str, list[Mapping[str, Any]]] = {}
    for cid, record in records.items():
        if cid in ids and record["status"] == "ok":
            by_kind.setdefault(record["controller"], []).append(record)
    return {
        kind: [r["id"] for r in sorted(ok, key=_rank_key, reverse=True)[: spec.worst]] for kind, ok in by_kind.items()
    }


def _worst_without_bags(spec: SweepSpec, records: Mapping[str, Mapping[str, Any]], out: Path) -> list[str]:
    return [
        cid for ids in worst_cases(spec, records).values() for cid in ids if not (case_dir(out, cid) / "bag").exists()
    ]


def _ensure_worst_bags(
    spec: SweepSpec, records: dict[str, dict[str, Any]], out: Path, engine: Engine | None
) -> dict[str, bool]:
    """Rerun each worst case that has no bag yet, keeping its bag; {id: rerun's metrics equal the record's}.

    The answer is also kept in DIR/cases/<id>/rerun.json for the reports of later runs, with the
    numeric environments of the record and of the rerun. A rerun that failed (its worker died,
    say) is no answer: reproduced is then None, with the error.
    """
    missing = _worst_without_bags(spec, records, out)
    checked: dict[str, bool] = {}
    if not missing or engine is None:
        return checked
    by_id = {c.id: c for c in spec.cases}
    for record in engine.map((payload(by_id[cid], out, True) for cid in missing), key_prefix="bag"):
        stored = records[record["id"]]
        ok = record["status"] == "ok"
        same = ok and json_safe(record["metrics"]) == stored["metrics"]
        if ok:
            checked[record["id"]] = same
        path = case_dir(out, record["id"]) / RERUN
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps(
                json_safe(
                    {
                        "reproduced": same if ok else None,
                        "status": record["status"],
                        "error": record["error"],
                        "numeric_env": record.get("numeric_env"),
                        "recorded_numeric_env": stored.get("numeric_env"),
                    }
                )
            )
            + "\n"
        )
        if record.get("bag"):
            stored["bag"] = record["bag"]
    return checked


def rerun_check(out: Path, case_id: str) -> bool | None:
    """Whether the bag's rerun of a worst case reproduced its recorded metrics exactly (None: not rerun)."""
    return rerun_details(out, case_id).get("reproduced")


def rerun_details(out: Path, case_id: str) -> dict[str, Any]:
    """DIR/cases/<id>/rerun.json: reproduced (True, False or None), status, error, both numeric environments."""
    try:
        data = json.loads((case_dir(out, case_id) / RERUN).read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict):
        return {}
    reproduced = data.get("reproduced")
    data["reproduced"] = None if reproduced is None else bool(reproduced)
    data["environments_differ"] = (
        fingerprint(data.get("numeric_env")) != fingerprint(data.get("recorded_numeric_env"))
        if data.get("numeric_env") and data.get("recorded_numeric_env")
        else None
    )
    return data


def write_case_file(out: Path, case: Case) -> Path:
    """DIR/cases/<id>/scenario.yaml: the case as a scenario file (`loco offline` reruns it)."""
    path = case_dir(out, case.id) / "scenario.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# {case.scenario.get('description', '')}\n" + case.text)
    return path
