"""The live status line (loco_offline.progress), the end-of-run summary (loco_analysis.summary), report.md and
`loco bag info`: a terminal gets the line, a pipe gets no control characters; each seed scenario's
figures are judged against the thresholds the tests hold them to, a non-seed scenario has no seed
column, a run without truth lists what is measurable."""

from __future__ import annotations

import copy
import io
import json
import re
import subprocess

import pytest

from cli_helpers import CONTROL_CHARACTERS, LOCO, Terminal, scenario_file
from loco_offline.closed_loop import OfflineLoop
from loco_offline.progress import ERASE_TO_END, OfflineStatus, StatusLine, SweepStatus
from loco_analysis.summary import MAX_SLIP_VELOCITY_MPS, MIN_UTILISATION, SUPPRESSION_LIMIT_S, summarise
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario
from loco_estimator.metrics import SEED


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def wide_terminal(monkeypatch):
    """Lines are clipped to the terminal's width (shutil.get_terminal_size reads COLUMNS first)."""
    monkeypatch.setenv("COLUMNS", "300")


# ------------------------------------------------------------------ the status line
def test_status_line_redraws_in_place_at_most_ten_times_a_second_and_ends_with_the_final_state():
    terminal = FakeTerminal()
    line = StatusLine(stream=terminal, delay_s=0.0)
    for k in range(1000):  # far faster than 10 a second
        if line.due():
            line.show(f"state {k}")
    line.close("final")
    text = terminal.getvalue()
    assert text.count("\r") <= 2  # the first draw, and the final state
    assert text.startswith("\rstate 0" + ERASE_TO_END) and text.endswith("\rfinal" + ERASE_TO_END + "\n")


def test_status_line_waits_for_its_delay_and_writes_nothing_off_a_terminal():
    terminal = FakeTerminal()
    line = StatusLine(stream=terminal, delay_s=60.0)
    assert not line.due()
    line.close("final")  # nothing drawn: nothing to close
    assert terminal.getvalue() == ""
    pipe = io.StringIO()
    quiet = StatusLine(stream=pipe, delay_s=0.0)
    assert not quiet.enabled and not quiet.due()
    quiet.show("x")
    quiet.close("y")
    assert pipe.getvalue() == ""


def test_offline_status_shows_time_rate_misses_fallback_speed_and_slip(tmp_path):
    scenario = load_scenario(scenario_file(tmp_path, 0.3))
    loop = OfflineLoop(scenario)
    terminal = FakeTerminal()
    status = OfflineStatus(loop, "short", line=StatusLine(stream=terminal, delay_s=0.0, interval_s=0.0))
    loop.run(status)
    status.close()
    draws = terminal.getvalue().split("\r")[1:]
    assert len(draws) >= 4  # every 64th period and the end
    final = draws[-1]
    assert final.startswith("short 0.3/0.3 s | ") and final.endswith(ERASE_TO_END + "\n")
    assert re.search(
        r"\| [\d ]+ periods/s \| misses 0 \| fallback 0 \| \d+\.\d\d m/s \| slip \d+\.\d % \(\d\d\)", final
    ), final


def test_sweep_status_counts_cases_failures_and_the_worst_figures_so_far(tmp_path):
    results = tmp_path / "results.jsonl"
    results.write_text(json.dumps({"status": "ok", "metrics": {"max_suppression_s": 9.0}}) + "\n")  # an earlier run
    terminal = FakeTerminal()
    status = SweepStatus("sweep x", results, line=StatusLine(stream=terminal, delay_s=0.0, interval_s=0.0))
    with results.open("a") as handle:
        handle.write(
            json.dumps({"status": "ok", "metrics": {"max_suppression_s": 0.7, "max_slip_velocity_all_mps": 1.5}}) + "\n"
        )
        handle.write(json.dumps({"status": "failed", "error": "boom"}) + "\n")
        handle.write('{"status": "ok", "metr')  # a line still being written
    status(2, 4)
    assert "2/4 cases" in terminal.getvalue() and "1 failed" in terminal.getvalue()
    assert "worst so far: suppression 0.70 s, slip velocity 1.50 m/s" in terminal.getvalue()
    with results.open("a") as handle:
        handle.write('ics": {"max_suppression_s": 1.2}}\n')
    status(3, 4)
    status.close()
    assert "3/4 cases" in terminal.getvalue() and "suppression 1.20 s" in terminal.getvalue()


@pytest.mark.slow
def test_loco_offline_shows_the_line_at_a_terminal_and_nothing_of_it_in_a_pipe(tmp_path):
    """The whole sec5_6 (the loop takes over a second, past the line's delay), without plots."""
    scenario = CONFIG_DIR / "scenarios" / "sec5_6.yaml"
    code, text = Terminal(LOCO + ["offline", str(scenario), "--out", str(tmp_path / "tty"), "--no-plots"]).wait(300)
    assert code == 0, text
    assert "\r" in text and ERASE_TO_END in text
    assert re.search(r"\rsec5_6 20\.0/20\.0 s \| [\d ]+ periods/s \| misses 0 \| fallback 0 \| ", text), text
    assert "against the seed's Section 5.6" in text  # the summary follows the line
    piped = subprocess.run(
        LOCO + ["offline", str(scenario), "--out", str(tmp_path / "pipe"), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert piped.returncode == 0, piped.stderr
    assert not CONTROL_CHARACTERS.search(piped.stdout + piped.stderr)
    assert "periods/s |" not in piped.stderr and "against the seed's Section 5.6" in piped.stderr


# ------------------------------------------------------------------ the summary
@pytest.fixture(scope="module")
def offline_metrics(tmp_path_factory):
    """metrics of sec4_8 cut to 1 s (both estimators, no controller), and of sec5_6 cut to 0.5 s, by report()."""
    from loco_analysis.report import report
    from loco_offline.runs import run_offline

    base = tmp_path_factory.mktemp("summary")
    runs = {}
    for name, duration in (("sec4_8", 1.0), ("sec5_6", 0.5)):
        out = base / name
        scenario = scenario_file(base, duration, name=name, base=name)
        bag = run_offline(scenario, out)
        runs[name] = (report(bag, out, plots=False, source="test"), out)
    return runs


def _rows(summary):
    return {row.figure: row for row in summary.rows}


def test_sec4_8_figures_are_judged_by_the_seeds_4_8_figures(offline_metrics):
    result, out = offline_metrics["sec4_8"]
    summary = result.summary
    assert summary.seed and "Section 4.8" in summary.title
    rows = _rows(summary)
    for kind in ("simplified", "full"):
        velocity = rows[f"{kind}: velocity error"]
        assert velocity.seed == f"<= {SEED.velocity_error_mps:.4f} m/s"
        error = result.metrics["estimator"][kind]["velocity_max_abs_error_mps"]
        assert velocity.passed == (error <= SEED.velocity_error_mps)
        assert rows[f"{kind}: adhesion force convergence"].seed == f"<= {SEED.adhesion_force_convergence_s:.3f} s"
    assert rows["full: adhesion coefficient error after 0.5 s"].seed == f"<= {SEED.mu_error_full:.4f}"
    assert rows["simplified: adhesion coefficient error after 0.5 s"].seed == f"<= {SEED.mu_error_simplified:.4f}"


def test_a_figure_beyond_the_seeds_fails_and_the_count_says_so(offline_metrics):
    result, _ = offline_metrics["sec4_8"]
    metrics = copy.deepcopy(result.metrics)
    metrics["estimator"]["simplified"]["velocity_max_abs_error_mps"] = 1.01 * SEED.velocity_error_mps
    metrics["estimator"]["full"]["velocity_max_abs_error_mps"] = 0.99 * SEED.velocity_error_mps
    summary = summarise(metrics)
    rows = _rows(summary)
    assert rows["simplified: velocity error"].verdict == "FAIL" and rows["full: velocity error"].verdict == "pass"
    judged = [r for r in summary.rows if r.passed is not None]
    assert summary.table().splitlines()[-1].startswith(f"{len(judged) - len(summary.failed)} of {len(judged)} pass")


def test_sec5_6_suppression_utilisation_and_slip_rows(offline_metrics):
    result, _ = offline_metrics["sec5_6"]
    metrics = copy.deepcopy(result.metrics)
    metrics["duration_s"] = 20.0  # as if whole: both drops inside the run
    metrics["control"]["slip_suppression_time_s"] = [0.5, SUPPRESSION_LIMIT_S + 0.01]
    metrics["control"]["adhesion_utilisation"] = {"wet": 0.5, "low": MIN_UTILISATION, "very_low": 0.89}
    metrics["control"]["max_slip_velocity_mps"] = {"11": 0.2, "12": MAX_SLIP_VELOCITY_MPS + 0.1, "21": 0.1, "22": 0.1}
    rows = _rows(summarise(metrics, drops=(6.0, 14.0)))
    assert rows["rear-wheelset slip suppression, adhesion drop at 6 s"].verdict == "pass"
    assert rows["rear-wheelset slip suppression, adhesion drop at 14 s"].verdict == "FAIL"
    assert rows["rear-wheelset slip suppression, adhesion drop at 6 s"].seed == f"<= {SUPPRESSION_LIMIT_S:.2f} s"
    assert rows["adhesion utilisation, low"].verdict == "pass"
    assert rows["adhesion utilisation, very_low"].verdict == "FAIL"
    assert rows["adhesion utilisation, wet"].verdict == ""  # no target in wet
    slip = rows["max slip velocity"]
    assert slip.verdict == "FAIL" and slip.value.endswith("(12)") and slip.seed.startswith("target <=")


def test_drops_after_the_end_of_a_cut_run_are_not_judged(offline_metrics):
    result, _ = offline_metrics["sec5_6"]
    figures = [row.figure for row in result.summary.rows]
    assert not any("suppression" in figure for figure in figures)  # 0.5 s: both drops (6 s, 14 s) after it


def test_sec3_8_judges_the_slip_falling_from_front_to_rear():
    metrics = {
        "scenario": "sec3_8",
        "duration_s": 12.0,
        "periods": 12000,
        "controller": "none",
        "truth": "bag",
        "sim": {"final_velocity_mps": 3.0, "max_slip_velocity_mps": {"11": 4.0, "12": 3.0, "21": 2.0, "22": 1.0}},
    }
    rows = _rows(summarise(metrics))
    assert rows["max slip velocity per axle"].verdict == "pass"
    assert rows["the rear wheelset slips least"].verdict == "pass"
    metrics["sim"]["max_slip_velocity_mps"]["22"] = 2.5
    rows = _rows(summarise(metrics))
    assert rows["max slip velocity per axle"].verdict == "FAIL" and rows["the rear wheelset slips least"].value == "21"


def test_a_scenario_of_our_own_has_no_seed_column(offline_metrics):
    result, _ = offline_metrics["sec4_8"]
    metrics = dict(result.metrics, scenario="my_gain_study")
    summary = summarise(metrics)
    assert not summary.seed and "seed" not in summary.title
    header = summary.table().splitlines()[1].split()
    assert header == ["figure", "ours"]
    assert all(row.passed is None for row in summary.rows)
    assert summary.markdown().splitlines()[0] == "| figure | ours |"


def test_without_truth_only_what_is_measurable(offline_metrics):
    """A real PCC: no sim, estimator or control section (compute_metrics skips them)."""
    result, _ = offline_metrics["sec5_6"]
    metrics = {key: value for key, value in result.metrics.items() if key not in ("sim", "estimator", "control")}
    metrics.update(
        truth=None,
        skipped={"sim": "...", "estimator": "...", "control": "..."},
        pcc={"deadline_misses": 3, "fallback_periods": 0, "latency_s": {"p50": 2e-4, "p99": 9e-4}},
    )
    summary = summarise(
        metrics,
        timing={
            "periods_per_s": 1000.0,
            "deadline_misses": 3,
            "fallback_periods": 0,
            "latency_s": {"p50": 2e-4, "p99": 9e-4},
        },
    )
    rows = _rows(summary)
    assert not summary.seed
    assert rows["periods with a command"].value == "100.0 %" and rows["deadline misses"].value == "3"
    assert rows["command latency p50 / p99"].value == "0.20 / 0.90 ms"
    assert "not measurable: sim, estimator, control" in summary.table()
    figures = [row.figure for row in summary.rows]
    assert len(figures) == len(set(figures))  # the graph's and the emulator's counts once


def test_report_md_without_plots_holds_the_table_and_says_how_to_draw_them(offline_metrics):
    result, out = offline_metrics["sec4_8"]
    text = (out / "report.md").read_text()
    assert text.startswith(f"# {result.summary.title}\n") and result.summary.markdown() in text
    assert f"Not drawn (drawn on request): `loco report {out / 'bag'} --out DIR --plots` draws them." in text
    assert not list(out.glob("*.png"))


@pytest.mark.slow
def test_report_md_links_every_plot_inline(offline_metrics, tmp_path):
    """`loco report` of the sec5_6 bag, with its plots."""
    from loco_cli.main import main

    out = tmp_path / "report"
    assert main(["report", str(offline_metrics["sec5_6"][1] / "bag"), "--out", str(out), "--plots"]) == 0
    text = (out / "report.md").read_text()
    assert text.startswith("# sec5_6: 0.5 s, 500 periods, controller seed; against the seed's Section 5.6")
    assert "| figure | ours | seed | check |" in text
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) >= 10
    for name in pngs:
        assert f"![{name[:-4]}]({name})" in text


# ------------------------------------------------------------------ loco bag info
def test_bag_info_gives_files_duration_dates_counts_types_qos_and_rates(offline_metrics, capsys):
    from loco_cli.main import main

    bag = offline_metrics["sec4_8"][1] / "bag"
    assert main(["bag", "info", str(bag)]) == 0
    text = capsys.readouterr().out
    assert "Duration:    0.999000000 s" in text
    assert "Start:       Jan 01 1970 00:00:00.000 UTC (0.000000000 s)" in text
    assert "End:         Jan 01 1970 00:00:00.999 UTC (0.999000000 s)" in text
    assert (
        "/motor_feedback | sensor_msgs/msg/JointState | 1000 messages | cdr | QoS: reliable, volatile, "
        "keep_last 1000 | 1000.0 Hz"
    ) in text
    (notch,) = [line for line in text.splitlines() if line.startswith("  /notch |")]
    assert notch.endswith("QoS: reliable, transient_local, keep_last 1")  # an event topic: no rate


def test_bag_info_of_a_missing_bag_is_one_line(tmp_path):
    result = subprocess.run(LOCO + ["bag", "info", str(tmp_path / "nope")], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "no such bag directory" in result.stderr
