"""`loco sweep` safety without a cluster: a malformed --scheduler, one driver per directory, the numeric
environment of a case, honest KilledWorker wording, lines of never-run cases, and what the report says of
mixed environments and of the cases a re-convergence plot covers."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from loco_sweep import numerics
from loco_sweep.engine import (
    SweepError,
    SweepOutcome,
    killed_worker_message,
    lost_record,
    rerun_details,
    scheduler_address,
    _never_ran,
)
from loco_sweep.lock import DirectoryLock, DirectoryLocked
from loco_sweep.report import METRICS, coverage_title, rerun_verdict, write_report
from loco_core.params import CONFIG_DIR

LOCO = [sys.executable, "-m", "loco_cli.main"]
SMOKE = CONFIG_DIR / "sweeps" / "smoke.yaml"
SEC5_6 = CONFIG_DIR / "scenarios" / "sec5_6.yaml"


# ------------------------------------------------------------------ --scheduler
@pytest.mark.parametrize(
    "text, message",
    [
        ("nonsense", "--scheduler 'nonsense': not a Dask scheduler address (expected [tcp://]HOST:PORT"),
        (
            "tcp://127.0.0.1:notaport",
            "--scheduler tcp://127.0.0.1:notaport: the port must be a number in 1..65535, got 'notaport'",
        ),
        ("http://127.0.0.1:8787", "--scheduler http://127.0.0.1:8787: http:// is the dashboard's address"),
        ("udp://127.0.0.1:8786", "unknown scheme udp://"),
        ("tcp://127.0.0.1:0", "the port must be a number in 1..65535, got '0'"),
        ("", "not a Dask scheduler address"),
    ],
)
def test_a_malformed_scheduler_address_is_refused(text, message):
    with pytest.raises(SweepError) as error:
        scheduler_address(text)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_scheduler_addresses_that_dask_takes():
    assert scheduler_address("127.0.0.1:8786") == "tcp://127.0.0.1:8786"
    assert scheduler_address("tcp://node-3.cluster:8786") == "tcp://node-3.cluster:8786"
    assert scheduler_address("tls://[::1]:8786") == "tls://[::1]:8786"


@pytest.mark.parametrize("address", ["nonsense", "tcp://127.0.0.1:notaport", "http://127.0.0.1:8787"])
def test_a_malformed_scheduler_is_one_line_and_leaves_nothing_behind(tmp_path, address):
    out = tmp_path / "out"
    result = subprocess.run(
        LOCO + ["sweep", str(SMOKE), "--out", str(out), "--scheduler", address],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith("loco: error: --scheduler ") and "Traceback" not in result.stderr
    assert not out.exists()  # no DIR, no DIR/dask-tmp


# ------------------------------------------------------------------ one driver per directory
_HOLD = (
    "import sys, time; from loco_sweep.lock import DirectoryLock; lock = DirectoryLock(sys.argv[1]); "
    "lock.acquire(); print('locked', flush=True); time.sleep(float(sys.argv[2])); "
    "sys.exit(0) if sys.argv[3] == 'exit' else (_ for _ in ()).throw(RuntimeError('boom'))"
)


def _holder(directory: Path, seconds: float, how: str = "exit") -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(directory), str(seconds), how],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_lock_on_the_directory_names_the_holder(tmp_path):
    proc = _holder(tmp_path, 60)
    try:
        with pytest.raises(DirectoryLocked) as error:
            DirectoryLock(tmp_path).acquire()
        message = str(error.value)
        assert message.startswith(f"{tmp_path}: another loco sweep is running in this directory (pid {proc.pid} on ")
        assert "choose another --out" in message and "\n" not in message
    finally:
        proc.kill()
        proc.wait()
    with DirectoryLock(tmp_path) as lock:  # a SIGKILLed holder left it free
        assert lock.holder.startswith(f"pid {os.getpid()} on ")
    assert DirectoryLock(tmp_path).holder == ""  # released: no holder named


@pytest.mark.parametrize("how", ["exit", "raise"])
def test_the_lock_is_released_on_any_exit(tmp_path, how):
    proc = _holder(tmp_path, 0.2, how)
    proc.wait(timeout=30)
    assert proc.returncode == (0 if how == "exit" else 1)
    lock = DirectoryLock(tmp_path)
    lock.acquire()
    lock.release()


def _tiny_spec(tmp: Path, name: str = "tiny", draws: int = 2, duration: float = 0.05) -> Path:
    spec = {
        "name": name,
        "base": str(SEC5_6),
        "set": {"duration_s": duration, "initial_velocity_mps": 4.0},
        "draws": draws,
        "seed": 3,
        "worst": 1,
        "factors": {"controller": ["none", "seed"], "seed": {"integers": [0, 10**6]}},
    }
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_a_second_driver_on_a_directory_is_refused_in_one_line(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    proc = _holder(out, 60)  # a driver's lock, as run_sweep holds it
    try:
        result = subprocess.run(
            LOCO + ["sweep", str(_tiny_spec(tmp_path)), "--out", str(out), "--resume"],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        proc.kill()
        proc.wait()
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert f"loco: error: {out}: another loco sweep is running in this directory (pid {proc.pid} on " in result.stderr
    assert not (out / "results.jsonl").exists() and not (out / "sweep.json").exists()


# ------------------------------------------------------------------ numeric environment
def test_the_numeric_environment_names_numpy_blas_threads_and_cpu():
    import numpy as np

    env = numerics.numeric_environment()
    assert env["numpy"] == np.__version__ and env["cpu"] and env["machine"]
    assert set(env["thread_variables"]) == {"OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"}
    assert env["numpy_blas"]["name"]
    openblas = [b for b in env["blas"] if b.get("name") == "OpenBLAS"]
    assert openblas and all(b["version"] and isinstance(b["threads"], int) and b["threads"] >= 1 for b in openblas)
    assert any(b["library"].startswith("numpy.libs/") for b in openblas)
    assert numerics.fingerprint(env) == numerics.fingerprint(numerics.numeric_environment())


def _env_in_subprocess(**variables: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in numerics.THREAD_VARIABLES}
    env.update(variables)
    code = "import json; from loco_sweep.numerics import numeric_environment as e; print(json.dumps(e()))"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60, check=True
    )
    return json.loads(result.stdout)


def test_blas_threads_are_asked_of_the_library():
    one, two = _env_in_subprocess(OPENBLAS_NUM_THREADS="1"), _env_in_subprocess(OPENBLAS_NUM_THREADS="2")
    assert {b["threads"] for b in one["blas"] if b.get("name") == "OpenBLAS"} == {1}
    assert {b["threads"] for b in two["blas"] if b.get("name") == "OpenBLAS"} == {
        min(2, os.cpu_count() or 2)
    } or os.cpu_count() == 1
    assert numerics.fingerprint(one) != numerics.fingerprint(two)
    difference = numerics.difference(one, two)
    assert "OPENBLAS_NUM_THREADS 1 vs 2" in difference and "threads 1 vs" in difference
    assert numerics.difference(one, one) == ""


# ------------------------------------------------------------------ KilledWorker wording
def test_killed_worker_wording_says_what_happened():
    from distributed.scheduler import KilledWorker

    queued = killed_worker_message(0, 0)
    assert "1 worker died with the case queued on it, before it started (the case never ran" in queued
    assert "times while running it" not in queued
    assert killed_worker_message(0, 1).startswith("worker lost: the worker running the case died (KilledWorker;")
    assert "4 workers died while running the case" in killed_worker_message(3, 4)
    assert "4 workers died holding the case: 1 while running it, 3 with it only queued" in killed_worker_message(3, 1)
    assert "running it or with it queued (which is unknown" in killed_worker_message(0, None)
    record = lost_record("abc", KilledWorker("case-abc", None, 0), running=0)
    assert record["status"] == "failed" and record["error"] == queued


def test_a_line_of_a_case_whose_future_was_cancelled_is_not_a_result():
    """Older drivers wrote cases lost with their scheduler as failed: those run again on resume."""
    lost = {
        "status": "failed",
        "error": "task: FutureCancelledError: case-x cancelled for reason: "
        "scheduler-connection-lost. Client lost the connection to the scheduler.",
    }
    assert _never_ran(lost)
    assert not _never_ran({"status": "failed", "error": "closed loop: ValueError: bad"})
    assert not _never_ran({"status": "ok", "error": None})


# ------------------------------------------------------------------ the report
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """Four tiny cases run in this process, as a sweep's records."""
    from loco_sweep.case import run_case
    from loco_sweep.engine import full_record, payload
    from loco_sweep.spec import load_spec

    tmp = tmp_path_factory.mktemp("report")
    spec = load_spec(_tiny_spec(tmp))
    records = {}
    for case in spec.cases:
        record = run_case(payload(case, tmp / "out", False))
        assert record["status"] == "ok", record["error"]
        records[case.id] = json.loads(json.dumps(full_record(case, record)))
    return spec, records


def _report(spec, records, out: Path, plots: bool = False) -> str:
    out.mkdir(parents=True, exist_ok=True)
    outcome = SweepOutcome(spec=spec, out=out, records=copy.deepcopy(records), skipped=0, ran=len(records), wall_s=1.0)
    return write_report(outcome, plots=plots).read_text()


def test_one_environment_is_named_and_a_mixed_sweep_is_warned_of(finished, tmp_path):
    spec, records = finished
    report = _report(spec, records, tmp_path / "one")
    assert "Numeric environment of every case: numpy " in report and "Mixed numeric" not in report
    first = next(iter(records))
    records = copy.deepcopy(records)
    records[first]["numeric_env"]["thread_variables"]["OPENBLAS_NUM_THREADS"] = None
    records[first]["numeric_env"]["blas"][0]["threads"] = 2
    report = _report(spec, records, tmp_path / "mixed")
    assert "**Mixed numeric environments**: the cases ran in 2 numeric environments" in report
    assert f"- {len(records) - 1} case(s): numpy" in report and "- 1 case(s): numpy" in report
    assert "differences from the first: " in report and "OPENBLAS_NUM_THREADS 1 vs unset" in report
    summary = json.loads((tmp_path / "mixed" / "summary.json").read_text())
    assert summary["mixed_numeric_environments"] is True and len(summary["numeric_environments"]) == 2


def test_the_rerun_check_says_why_it_may_differ(tmp_path):
    env = numerics.numeric_environment()
    other = copy.deepcopy(env)
    other["thread_variables"]["OPENBLAS_NUM_THREADS"] = "4"
    assert rerun_verdict({}, mixed=False) == ""
    assert (
        rerun_verdict({"reproduced": True, "environments_differ": False}, False)
        == " (rerun: metrics reproduced exactly)"
    )
    case = tmp_path / "cases" / "c1"
    case.mkdir(parents=True)
    (case / "rerun.json").write_text(
        json.dumps(
            {"reproduced": False, "status": "ok", "error": None, "numeric_env": other, "recorded_numeric_env": env}
        )
    )
    details = rerun_details(tmp_path, "c1")
    assert details["reproduced"] is False and details["environments_differ"] is True
    verdict = rerun_verdict(details, mixed=True)
    assert "metrics DIFFER; the rerun ran in another numeric environment than the recorded case" in verdict
    assert "OPENBLAS_NUM_THREADS 1 vs 4" in verdict
    assert "the sweep mixed numeric environments" in rerun_verdict({"reproduced": False}, mixed=True)
    assert (
        rerun_verdict({"reproduced": False, "environments_differ": False}, mixed=False)
        == " (rerun: metrics DIFFER, in the same numeric environment)"
    )
    assert (
        rerun_verdict({"reproduced": None, "status": "failed", "error": "worker lost: x"}, False)
        == " (rerun failed: worker lost: x)"
    )


def test_the_reconvergence_plot_says_how_many_cases_it_covers(finished, tmp_path):
    spec, records = finished
    records = copy.deepcopy(records)
    estimators = [r["metrics"]["estimators"]["simplified"] for r in records.values()]
    for n, e in enumerate(estimators):  # one input step each (the tiny cases have none of their own)
        e.update(
            reconvergence=[{"t_s": 0.01, "reconvergence_s": 0.02 * (n + 1)}],
            max_reconvergence_s=0.02 * (n + 1),
            unconverged_steps=0,
        )
    estimators[0]["reconvergence"].append({"t_s": 0.03, "reconvergence_s": None})  # and one it never got over
    estimators[0]["unconverged_steps"] = 1
    estimators[-1].update(reconvergence=[], max_reconvergence_s=None)  # no step at all: not counted
    converged = len(records) - 2
    report = _report(spec, records, tmp_path / "r", plots=True)
    line = f"{converged} of {len(records) - 1} cases re-converged after every input step: the plot covers those"
    assert line in report
    assert (tmp_path / "r" / "plots" / "estimator_reconvergence_s.png").stat().st_size > 5000
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["coverage"]["estimator_reconvergence_s"] == {"cases": converged, "of": len(records) - 1}
    metric = next(m for m in METRICS if m.key == "estimator_reconvergence_s")
    assert coverage_title(metric, 3, 4) == "3 of 4 cases re-converged after every input step"


def test_the_report_breaks_the_suppression_down_per_axle_and_by_wear(finished, tmp_path):
    """The tiny cases' events rewritten with known suppression times and wear: the report's per-axle and
    wear tables, summary.json and the worst-case ranking follow suppression_s, not the time above."""
    spec, records = finished
    records = copy.deepcopy(records)
    for n, r in enumerate(records.values()):
        m = r["metrics"]
        m["excursion_events"] = [
            {
                "t_s": 0.0,
                "kind": "notch_increase",
                "suppression_s": {"11": 0.5 * n, "12": 0.0, "21": 0.0, "22": 1.5},
                "time_above_s": {"11": 0.0, "12": 0.0, "21": 0.0, "22": 0.25 * (n + 1)},
                "recovered": {"11": True, "12": True, "21": True, "22": n != 0},
            }
        ]
        m["max_suppression_s"], m["max_excursion_time_s"] = max(0.5 * n, 1.5), 0.25 * (n + 1)
        r["scenario"]["wheel_radius_error"] = [0.01, 0.01, 0.01, 0.0]  # the front wheels 1 % larger
    report = _report(spec, records, tmp_path / "axles")
    section = report.split("## Suppression per axle")[1].split("\n## ")[0]
    seed = [r for r in records.values() if r["controller"] == "seed"]
    values_11 = sorted(r["metrics"]["excursion_events"][0]["suppression_s"]["11"] for r in seed)
    assert f"| seed | 22 | {len(seed)} | {len(seed)} | " in section and "| seed | 21 | " in section
    assert (
        f"| {np.median(values_11):.2f} / {np.percentile(values_11, 90):.2f} / {max(values_11):.2f} | "
        in section.split("| seed | 11 |")[1].splitlines()[0]
    )
    summary = json.loads((tmp_path / "axles" / "summary.json").read_text())
    worst_22 = summary["suppression_per_axle"]["seed"]["22"]
    assert worst_22["max"] == 1.5 and worst_22["share_within_1.4_s"] == 0.0 and worst_22["share_within_1_s"] == 0.0
    assert summary["wear_effect"]["seed"]["front"]["larger"]["n"] == 3 * len(seed)  # 11, 12, 21 of each case
    assert summary["wear_effect"]["seed"]["front"]["smaller"]["n"] == 0
    assert summary["wear_effect"]["seed"]["rear"]["smaller"]["n"] == len(seed)  # 22: 1 % below them
    assert "## Wear effect" in report and "front, e_j - e_22 > +0.5 %" in report
    for kind, (w,) in summary["worst"].items():  # worst = 1: the longest suppression of its kind
        ranked = max(
            (r for r in records.values() if r["controller"] == kind), key=lambda r: r["metrics"]["max_suppression_s"]
        )
        assert w["id"] == ranked["id"] and w["max_suppression_s"] == ranked["metrics"]["max_suppression_s"]
    old = copy.deepcopy(records)
    first = next(iter(old.values()))
    del first["metrics"]["max_suppression_s"]
    assert "**1 ok case(s) recorded before suppression_s**" in _report(spec, old, tmp_path / "old")
