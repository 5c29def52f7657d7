"""`loco compare`: every controller kind on the same (short) scenario, one table."""

from __future__ import annotations

import json
import subprocess
import sys

import yaml

from loco_core.params import CONFIG_DIR
from loco_core.scenario import CONTROLLER_KINDS


def test_compare_runs_every_controller_and_writes_the_table(tmp_path):
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data.update(duration_s=0.3, name="sec5_6_short")
    scenario = tmp_path / "short.yaml"
    scenario.write_text(yaml.safe_dump(data))
    out = tmp_path / "cmp"
    result = subprocess.run([sys.executable, "-m", "loco_cli.main", "compare", str(scenario), "--out", str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    table = json.loads((out / "comparison.json").read_text())["runs"]
    assert set(table) == set(CONTROLLER_KINDS)
    for row in table.values():
        assert row["tractive_impulse_Ns"] > 0.0
        assert set(row["adhesion_utilisation"]) == {"wet"}
    markdown = (out / "comparison.md").read_text()
    assert all(f"| {kind} |" in markdown for kind in CONTROLLER_KINDS)
    for kind in CONTROLLER_KINDS:
        assert (out / kind / "bag").is_dir() and (out / kind / "metrics.json").is_file()
