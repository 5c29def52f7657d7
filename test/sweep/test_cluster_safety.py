"""`loco sweep` against real Dask processes: a scheduler killed mid-sweep (SIGKILL, SIGTERM) leaves the unfinished
cases resumable, and a restarted cluster completes each case once; a second driver on a running sweep's
directory is refused; with allowed-failures = 0 a killed worker's queued case is not said to have run."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import yaml

from loco_sweep.spec import load_spec
from loco_core.params import CONFIG_DIR

LOCO = [sys.executable, "-m", "loco_cli.main"]
DASK = Path(sys.executable).with_name("dask")
SEC5_6 = CONFIG_DIR / "scenarios" / "sec5_6.yaml"

pytestmark = pytest.mark.slow


def _spec(tmp: Path, name: str, draws: int, duration: float = 0.4) -> Path:
    spec = {
        "name": name,
        "base": str(SEC5_6),
        "set": {"duration_s": duration, "initial_velocity_mps": 4.0},
        "draws": draws,
        "seed": 7,
        "worst": 0,
        "factors": {"controller": ["none", "rule_based"], "seed": {"integers": [0, 10**6]}},
    }
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def _lines(out: Path) -> list[dict]:
    path = out / "results.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def _wait(predicate, timeout: float, what: str, proc: subprocess.Popen | None = None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"ended (rc {proc.returncode}) before {what}: {proc.stderr.read()}")
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """`dask scheduler` and one `dask worker` (one thread, the sweep's preload, no nanny: one process to stop)
    on localhost:port."""

    def __init__(self, port: int, workdir: Path):
        self.address = f"tcp://127.0.0.1:{port}"
        self.port, self.workdir = port, workdir
        self.scheduler: subprocess.Popen | None = None
        self.worker: subprocess.Popen | None = None

    def start(self) -> "Cluster":
        self.scheduler = subprocess.Popen(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        _wait(self._listening, 60, "the scheduler to listen", self.scheduler)
        self.worker = subprocess.Popen(
            [
                str(DASK),
                "worker",
                self.address,
                "--no-nanny",
                "--nthreads",
                "1",
                "--no-dashboard",
                "--local-directory",
                str(self.workdir),
                "--preload",
                "loco_sweep.worker",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        return self

    def _listening(self) -> bool:
        try:
            socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
            return True
        except OSError:
            return False

    def stop(self) -> None:
        for proc in (self.worker, self.scheduler):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=5)  # a worker whose scheduler is gone may wait to reconnect
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


@pytest.fixture
def clusters(tmp_path):
    started: list[Cluster] = []

    def start(port: int) -> Cluster:
        started.append(Cluster(port, tmp_path / "worker").start())
        return started[-1]

    yield start
    for cluster in started:
        cluster.stop()


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_lost_scheduler_leaves_the_cases_resumable_and_a_restart_completes_each_once(tmp_path, clusters, how):
    port = _free_port()
    cluster = clusters(port)
    spec = _spec(tmp_path, "lost", 8)
    total = len(load_spec(spec).cases)
    out = tmp_path / "out"
    driver = subprocess.Popen(
        LOCO + ["sweep", str(spec), "--out", str(out), "--scheduler", cluster.address, "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait(lambda: len(_lines(out)) >= 1, 120, "the first result", driver)
        t0 = time.monotonic()
        cluster.scheduler.send_signal(how)
        stdout, stderr = driver.communicate(timeout=60)
        assert time.monotonic() - t0 < 30  # it stops, it does not wait for a reconnect
    finally:
        if driver.poll() is None:
            driver.kill()
    done = _lines(out)
    assert 1 <= len(done) < total
    assert driver.returncode == 2 and stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    assert stderr.startswith(
        f"loco: error: lost the Dask scheduler {cluster.address} mid-sweep: {len(done)} of "
        f"{total} cases on disk, the other {total - len(done)} not run"
    ), stderr
    assert "--resume" in stderr
    assert all(r["status"] == "ok" for r in done)  # no case failed by the lost scheduler
    assert not (out / "dask-tmp").exists()
    run = json.loads((out / "sweep.json").read_text())["runs"][-1]
    assert run["finished"] is False and "lost the Dask scheduler" in run["error"]
    cluster.stop()

    again = clusters(port)  # the cluster restarted, same address
    resumed = subprocess.run(
        LOCO + ["sweep", str(spec), "--out", str(out), "--scheduler", again.address, "--resume", "--no-plots"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"{total - len(done)} run, {len(done)} already done, 0 failed" in resumed.stdout
    ids = [r["id"] for r in _lines(out)]
    assert sorted(ids) == sorted(c.id for c in load_spec(spec).cases)  # every case exactly once
    assert all(r["status"] == "ok" for r in _lines(out))


def test_a_second_driver_while_the_first_runs_is_refused(tmp_path):
    spec = _spec(tmp_path, "two", 5)
    total = len(load_spec(spec).cases)
    out = tmp_path / "out"
    first = subprocess.Popen(
        LOCO + ["sweep", str(spec), "--out", str(out), "--workers", "1", "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait(lambda: len(_lines(out)) >= 1, 120, "the first result", first)
        second = subprocess.run(
            LOCO + ["sweep", str(spec), "--out", str(out), "--resume", "--no-plots"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        stdout, stderr = first.communicate(timeout=180)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 2 and second.stderr.count("\n") == 1, second.stderr
    assert f"{out}: another loco sweep is running in this directory (pid {first.pid} on " in second.stderr
    assert first.returncode == 0, stderr
    assert f"{total} run, 0 already done, 0 failed" in stdout and "lost worker" not in stdout
    ids = [r["id"] for r in _lines(out)]
    assert len(ids) == total and len(set(ids)) == total


def test_with_no_allowed_failures_a_case_only_queued_on_a_killed_worker_is_not_said_to_have_run(tmp_path):
    spec = _spec(tmp_path, "queued", 4, duration=1.0)
    out = tmp_path / "out"
    # worker-saturation 1.5: a one-thread worker holds two tasks, one running and one queued on it
    env = {
        **os.environ,
        "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0",
        "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.5",
    }
    driver = subprocess.Popen(
        LOCO + ["sweep", str(spec), "--out", str(out), "--workers", "1", "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        markers = out / "inflight"
        _wait(lambda: markers.exists() and any(markers.glob("*.*")), 120, "a case to start", driver)
        running, pid = next(markers.glob("*.*")).name.split(".")
        assert psutil.Process(int(pid)).ppid() == driver.pid  # a worker of this sweep's local cluster
        os.kill(int(pid), signal.SIGKILL)
        stdout, stderr = driver.communicate(timeout=180)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert driver.returncode == 0, stderr
    records = {r["id"]: r for r in _lines(out)}
    assert len(records) == len(load_spec(spec).cases)
    failed = {cid: r["error"] for cid, r in records.items() if r["status"] != "ok"}
    assert failed[running].startswith(
        "worker lost: the worker running the case died (KilledWorker; distributed.scheduler.allowed-failures = 0)"
    )
    queued = [error for cid, error in failed.items() if cid != running]
    assert len(queued) == 1 and all(
        e.startswith("worker lost: 1 worker died with the case queued on it, before it started") for e in queued
    )
    assert not any("times while running it" in e for e in failed.values())
