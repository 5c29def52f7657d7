"""`loco sweep` end to end on a Dask local cluster: the smoke sweep, a killed worker, Ctrl-C then --resume,
a failing case, bad input; and every case's metrics equal those of `loco offline` of its scenario file."""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
import yaml

from loco_sweep.case import metrics_from_bag
from loco_sweep.spec import load_spec
from loco_analysis.jsonsafe import json_safe
from loco_core.params import CONFIG_DIR
from loco_core.scenario import CONTROLLER_KINDS

LOCO = [sys.executable, "-m", "loco_cli.main"]
SMOKE = CONFIG_DIR / "sweeps" / "smoke.yaml"
SEC5_6 = CONFIG_DIR / "scenarios" / "sec5_6.yaml"


def _records(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]


def _spec_file(tmp: Path, name: str, duration: float, controllers: list, draws: int) -> Path:
    spec = {
        "name": name,
        "base": str(SEC5_6),
        "set": {"duration_s": duration, "initial_velocity_mps": 4.0},
        "draws": draws,
        "seed": 3,
        "worst": 0,
        "factors": {"controller": controllers, "seed": {"integers": [0, 10**6]}},
    }
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "smoke"
    result = subprocess.run(
        LOCO + ["sweep", str(SMOKE), "--out", str(out)], capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stderr
    return out, result


@pytest.mark.slow
def test_the_smoke_sweep_writes_results_report_and_plots(smoke):
    out, result = smoke
    spec = load_spec(SMOKE)
    records = _records(out)
    assert sorted(r["id"] for r in records) == sorted(c.id for c in spec.cases)
    assert all(r["status"] == "ok" for r in records), [r["error"] for r in records]
    kinds = set(CONTROLLER_KINDS)  # one case per kind
    assert {r["controller"] for r in records} == kinds
    for r in records:
        m = r["metrics"]
        assert m["excursion_events"] and m["excursion_events"][0]["kind"] == "notch_increase"
        assert any(w["kind"] == "adhesion_drop" for w in m["excursion_events"])
        for w in m["excursion_events"]:  # the time to the last sample above spans every sample above
            # (a sum of sample periods against a difference of times: equal up to round-off)
            assert all(w["suppression_s"][a] >= w["time_above_s"][a] - 1e-9 for a in ("11", "12", "21", "22"))
        assert m["max_suppression_s"] == max(max(w["suppression_s"].values()) for w in m["excursion_events"])
        assert set(m["estimators"]) == {"simplified"}
        assert r["scenario"]["wheel_radius_error"] == r["factors"]["wheel_radius_error"]
    report = (out / "report.md").read_text()
    for kind in kinds:
        assert f"\n| {kind} | 1 | 0 |" in report
        assert f"### {kind}" in report  # its worst case
    assert report.count("loco offline ") == len(kinds)
    plots = sorted(p.name for p in (out / "plots").glob("*.png"))
    assert {
        "max_suppression_s.png",
        "suppression_per_event_s.png",
        "max_slip_velocity_mps.png",
        "adhesion_utilisation.png",
        "tractive_impulse_kNs.png",
        "estimator_reconvergence_s.png",
    } <= set(plots)
    assert "## Suppression per axle" in report and "## Wear effect" in report  # the smoke sweep wears its wheels
    assert all((out / "plots" / p).stat().st_size > 5000 for p in plots)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] == len(spec.cases) and set(summary["controllers"]) == kinds
    for worst in summary["worst"].values():
        (w,) = worst
        assert w["reproduced"] is True  # the bag's rerun gave the same metrics
        assert (out / "cases" / w["id"] / "bag" / "metadata.yaml").exists()
    assert not (out / "dask-tmp").exists() and not (out / "inflight").exists()
    assert "LocalCluster, " in result.stdout and f"{len(spec.cases)} run, 0 already done, 0 failed" in result.stdout


@pytest.mark.slow
def test_each_case_equals_loco_offline_of_its_scenario_file(smoke, tmp_path):
    """The case's scenario file run alone by `loco offline`: its bag gives the same metrics, to the last bit,
    and the offline run's own metrics.json agrees on the simulator's numbers."""
    out, _ = smoke
    cases = {c.id: c for c in load_spec(SMOKE).cases}
    for record in _records(out):
        case = cases[record["id"]]
        scenario = out / "cases" / case.id / "scenario.yaml"  # the worst and failed cases' files
        if scenario.exists():
            assert yaml.safe_load(scenario.read_text()) == dict(case.scenario)
        else:
            scenario = tmp_path / f"{case.id}.yaml"
            scenario.write_text(case.text)
        run_dir = tmp_path / record["id"]
        result = subprocess.run(
            LOCO + ["offline", str(scenario), "--out", str(run_dir), "--no-plots"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, result.stderr
        assert json_safe(metrics_from_bag(run_dir / "bag")) == record["metrics"]
        offline = json.loads((run_dir / "metrics.json").read_text())
        assert offline["sim"]["final_velocity_mps"] == record["metrics"]["final_velocity_mps"]
        assert offline["sim"]["max_slip_velocity_mps"] == record["metrics"]["max_slip_velocity_mps"]


@pytest.mark.slow
def test_a_finished_sweep_resumes_to_nothing_and_is_not_overwritten(smoke):
    out, _ = smoke
    before = (out / "results.jsonl").read_bytes()
    result = subprocess.run(
        LOCO + ["sweep", str(SMOKE), "--out", str(out), "--resume"], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr
    assert f"0 run, {len(load_spec(SMOKE).cases)} already done" in result.stdout
    assert (out / "results.jsonl").read_bytes() == before
    again = subprocess.run(LOCO + ["sweep", str(SMOKE), "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and again.stderr.count("\n") == 1
    assert "results.jsonl: already exists (--resume" in again.stderr


def _wait(predicate, timeout: float, what: str, proc: subprocess.Popen):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended (rc {proc.returncode}) before {what}: {proc.stderr.read()}")
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.slow
def test_a_worker_killed_mid_case_loses_nothing(tmp_path):
    spec = _spec_file(tmp_path, "kill", 3.0, ["none", "rule_based", "seed"], 2)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        LOCO + ["sweep", str(spec), "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:

        def running_case():
            for marker in (out / "inflight").glob("*.*") if (out / "inflight").exists() else ():
                if marker.exists():  # still running: kill its worker now
                    return marker
            return None

        marker = _wait(running_case, 240, "a case to start", proc)
        case_id, pid = marker.name.split(".")
        assert psutil.Process(int(pid)).ppid() == proc.pid  # a worker of this sweep's local cluster
        os.kill(int(pid), signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    records = _records(out)
    ids = [r["id"] for r in records]
    assert sorted(ids) == sorted(c.id for c in load_spec(spec).cases) and len(set(ids)) == len(ids)
    assert all(r["status"] == "ok" for r in records)
    (rerun,) = [r for r in records if r["id"] == case_id]
    assert rerun["worker"]["pid"] != int(pid)
    manifest = json.loads((out / "sweep.json").read_text())
    assert case_id in manifest["runs"][-1]["rerun_after_lost_worker"]
    assert "rerun after a lost worker" in stdout and case_id in (out / "report.md").read_text()


@pytest.mark.slow
def test_ctrl_c_then_resume_runs_every_case_once(tmp_path):
    # 16 cases on one worker: the other core stays with the driver, which then writes each case
    # as it finishes (with a worker per core a starved driver can take in every result at the end).
    spec = _spec_file(tmp_path, "interrupt", 3.0, ["none", "rule_based"], 8)
    out = tmp_path / "out"
    results = out / "results.jsonl"
    # SIGINT as a terminal's foreground job has it: a test run started in the background by a
    # non-interactive shell inherits SIGINT ignored, which the sweep would inherit too.
    proc = subprocess.Popen(
        LOCO + ["sweep", str(spec), "--out", str(out), "--workers", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        _wait(lambda: results.exists() and results.stat().st_size > 0, 240, "the first result", proc)
        children = psutil.Process(proc.pid).children(recursive=True)
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: the whole process group
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and stderr.strip() == "loco: interrupted", stderr
    gone, alive = psutil.wait_procs(children, timeout=20)
    assert not alive, f"left running: {alive}"
    first = results.read_bytes()
    done_before = first.count(b"\n")
    total = len(load_spec(spec).cases)
    assert 1 <= done_before < total

    master, slave = pty.openpty()  # stderr on a terminal: the progress bar shows
    seen = bytearray()

    def drain():
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                return
            if not chunk:
                return
            seen.extend(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        resumed = subprocess.run(
            LOCO + ["sweep", str(spec), "--out", str(out), "--resume"],
            stdout=subprocess.PIPE,
            stderr=slave,
            text=True,
            timeout=600,
        )
    finally:
        os.close(slave)
        reader.join(timeout=5)
        os.close(master)
    assert resumed.returncode == 0
    assert f"{total - done_before} run, {done_before} already done, 0 failed" in resumed.stdout
    assert results.read_bytes().startswith(first)  # what was on disk stays as it was
    ids = [r["id"] for r in _records(out)]
    assert len(ids) == total and sorted(set(ids)) == sorted(c.id for c in load_spec(spec).cases)
    assert b"sweep interrupt [" in seen and b"ETA" in seen


@pytest.mark.slow
def test_a_failing_case_is_recorded_and_the_sweep_goes_on(tmp_path):
    spec = _spec_file(tmp_path, "failing", 0.3, ["seed", {"kind": "seed", "bogus_gain": 1.0}], 1)
    out = tmp_path / "out"
    result = subprocess.run(
        LOCO + ["sweep", str(spec), "--out", str(out), "--workers", "1", "--no-plots"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "2 run, 0 already done, 1 failed" in result.stdout
    ok, failed = sorted(_records(out), key=lambda r: r["status"] != "ok")
    assert ok["status"] == "ok" and failed["status"] == "failed"
    assert "bogus_gain" in failed["error"] and failed["metrics"] is None
    assert (out / "cases" / failed["id"] / "scenario.yaml").exists()
    report = (out / "report.md").read_text()
    assert failed["id"] in report.split("## Failed cases")[1]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "--workers sizes the local cluster"),
        pytest.param(
            ["--scheduler", "tcp://127.0.0.1:9"],
            "--scheduler tcp://127.0.0.1:9: cannot reach a Dask scheduler",
            marks=pytest.mark.slow,
        ),  # the connect timeout, 10 s
    ],
)
def test_bad_engine_arguments_are_one_line(tmp_path, args, message):
    result = subprocess.run(
        LOCO + ["sweep", str(SMOKE), "--out", str(tmp_path / "out"), *args], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and message in result.stderr, result.stderr


def test_a_bad_spec_is_one_line_on_the_command_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"name": "bad", "base": str(SEC5_6), "factors": {"noise_scale": [-1.0]}}))
    result = subprocess.run(
        LOCO + ["sweep", str(bad), "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert "bad.yaml: factors.noise_scale[0]: must be >= 0" in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_running_cluster_given_by_scheduler_address(tmp_path):
    """`dask scheduler` and `dask worker` started by hand (on localhost), `--scheduler` points at them."""
    dask = Path(sys.executable).with_name("dask")
    scheduler_file = tmp_path / "scheduler.json"
    started = []
    try:
        started.append(
            subprocess.Popen(
                [
                    str(dask),
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(scheduler_file),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        started.append(
            subprocess.Popen(
                [
                    str(dask),
                    "worker",
                    address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--local-directory",
                    str(tmp_path / "worker"),
                    "--preload",
                    "loco_sweep.worker",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        spec = _spec_file(tmp_path, "remote", 0.3, ["none", "seed"], 1)
        out = tmp_path / "out"
        result = subprocess.run(
            LOCO + ["sweep", str(spec), "--out", str(out), "--scheduler", address, "--no-plots"],
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        for proc in reversed(started):
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    assert result.returncode == 0, result.stderr
    assert f"on dask scheduler {address}, 1 worker(s)" in result.stdout
    records = _records(out)
    assert len(records) == 2 and all(r["status"] == "ok" for r in records)
