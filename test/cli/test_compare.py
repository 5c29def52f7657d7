"""`loco compare`: every controller kind on the same scenario and seed, one table.

sec5_6's first 1.5 s (wet rail, notch 8): without slip control the front wheelset runs away
(slip velocity 2.6 m/s, the seed's unstable slip is above ~1 m/s (5.10a)); every controller with
the speed-differential PD holds it at ~0.06 m/s, just past the wet peak. The rear wheelset does
not slip in wet, so the PI never reacts and the three PI kinds run identically.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from loco_core.params import CONFIG_DIR
from loco_core.scenario import CONTROLLER_KINDS

pytestmark = pytest.mark.slow

PI_KINDS = ("pi_constant", "pi_single_curve", "seed")


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compare")
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data.update(duration_s=1.5, name="sec5_6_wet")
    scenario = tmp / "wet.yaml"
    scenario.write_text(yaml.safe_dump(data))
    out = tmp / "cmp"
    result = subprocess.run(
        [sys.executable, "-m", "loco_cli.main", "compare", str(scenario), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    table = json.loads((out / "comparison.json").read_text())["runs"]
    metrics = {kind: json.loads((out / kind / "metrics.json").read_text()) for kind in table}
    return out, table, metrics


def test_every_controller_ran_on_the_same_scenario(comparison):
    out, table, metrics = comparison
    assert set(table) == set(CONTROLLER_KINDS)
    for kind, m in metrics.items():
        assert (m["scenario"], m["controller"], m["periods"]) == ("sec5_6_wet", kind, 1500)
        assert (out / kind / "bag").is_dir()


def test_table_rows_are_the_runs_metrics(comparison):
    _, table, metrics = comparison
    for kind, row in table.items():
        c = metrics[kind]["control"]
        assert row["tractive_impulse_Ns"] == c["tractive_impulse_Ns"]
        assert row["adhesion_utilisation"] == c["adhesion_utilisation"]
        assert row["max_slip_velocity_mps"] == max(c["max_slip_velocity_mps"].values())
        assert row["slip_suppression_time_s"] == c["slip_suppression_time_s"]
        assert row["final_velocity_mps"] == metrics[kind]["sim"]["final_velocity_mps"]
        sim_max = max(metrics[kind]["sim"]["max_slip_velocity_mps"].values())
        assert row["max_slip_velocity_mps"] == pytest.approx(sim_max)
        assert set(row["adhesion_utilisation"]) == {"wet"}


def test_slip_control_suppresses_the_front_wheelsets_runaway(comparison):
    """none: 2.6 m/s on wheelset 11; the PD-based kinds: below 0.1 m/s; rule_based (0.5 m/s detection
    threshold, immediate cut) below 0.5 m/s."""
    _, table, metrics = comparison
    assert metrics["none"]["sim"]["max_slip_velocity_mps"]["11"] > 1.0
    for kind in PI_KINDS:
        assert table[kind]["max_slip_velocity_mps"] < 0.1, kind
    assert table["rule_based"]["max_slip_velocity_mps"] < 0.5


def test_slip_control_delivers_more_tractive_effort_than_none(comparison):
    """The runaway wheel sits on the falling side of the wet curve: the PD-controlled train gets ~4 %
    more impulse (333.5 against 320.6 kN s) and more speed; the rule-based cut gives up some."""
    _, table, _ = comparison
    none = table["none"]
    for kind in PI_KINDS:
        assert table[kind]["tractive_impulse_Ns"] > 1.02 * none["tractive_impulse_Ns"], kind
        assert table[kind]["final_velocity_mps"] > none["final_velocity_mps"], kind
        assert table[kind]["adhesion_utilisation"]["wet"] > none["adhesion_utilisation"]["wet"], kind


def test_the_pi_kinds_agree_while_the_rear_wheelset_does_not_slip(comparison):
    _, table, metrics = comparison
    seed = table["seed"]
    for kind in ("pi_constant", "pi_single_curve"):
        assert table[kind]["tractive_impulse_Ns"] == pytest.approx(seed["tractive_impulse_Ns"], rel=1e-9)
        assert table[kind]["final_velocity_mps"] == pytest.approx(seed["final_velocity_mps"], rel=1e-9)


def test_markdown_table_shows_the_json_values(comparison):
    out, table, _ = comparison
    markdown = (out / "comparison.md").read_text()
    for kind, row in table.items():
        (line,) = [ln for ln in markdown.splitlines() if ln.startswith(f"| {kind} |")]
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert float(cells[1]) == pytest.approx(row["tractive_impulse_Ns"] / 1e3, rel=1e-3)
        assert float(cells[2]) == pytest.approx(row["adhesion_utilisation"]["wet"], rel=1e-2)
        assert float(cells[3]) == pytest.approx(row["max_slip_velocity_mps"], rel=1e-2)
