"""`loco bag reindex|info` and `loco report` on a bag whose writer died (no metadata.yaml, no MCAP footer).

The bag is a short offline run recorded in 16 KiB chunks (as the graph's recorder writes) and
cut inside its MCAP, which is what a recorder killed at that moment leaves behind.
"""

from __future__ import annotations

import json
import shutil

import pytest
import yaml

from loco_offline.bag_sink import write_recording
from loco_offline.closed_loop import OfflineLoop
from loco_cli.main import main
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario
from loco_bag.bag import BagWriter, read_bag, read_raw, scan_mcap


@pytest.fixture(scope="module")
def killed_bag(tmp_path_factory):
    """(directory holding a complete bag `whole` and a torn copy `torn/bag`, truth messages in `torn`)."""
    base = tmp_path_factory.mktemp("bag_command")
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data.update(duration_s=0.3, name="sec5_6_bag_command")
    (base / "short.yaml").write_text(yaml.safe_dump(data))
    scenario = load_scenario(base / "short.yaml")
    write_recording(OfflineLoop(scenario).run(), base / "offline", (base / "short.yaml").read_text())
    with BagWriter(base / "whole", chunk_bytes=16 * 1024) as bag:  # as the recorder chunks it
        for topic, stamp, raw in read_raw(base / "offline"):
            bag.write_raw(topic, stamp, raw)
    mcap = (base / "whole" / "whole.mcap").read_bytes()
    (base / "torn" / "bag").mkdir(parents=True)
    (base / "torn" / "bag" / "bag.mcap").write_bytes(mcap[: int(len(mcap) * 0.6)])  # mid-run
    assert (
        0 < scan_mcap(base / "torn" / "bag" / "bag.mcap").messages < scan_mcap(base / "whole" / "whole.mcap").messages
    )
    return base


@pytest.fixture
def torn(killed_bag, tmp_path):
    bag = tmp_path / "run" / "bag"
    shutil.copytree(killed_bag / "torn" / "bag", bag)
    return bag


def test_reindex_rebuilds_once_then_has_nothing_to_do(torn, capsys):
    expected = scan_mcap(torn / "bag.mcap")
    assert main(["bag", "reindex", str(torn)]) == 0
    (line,) = capsys.readouterr().out.splitlines()
    assert f"reindexed: {expected.messages} messages" in line and "bag.mcap.orig" in line
    assert f"{expected.torn_bytes} bytes of a torn tail dropped" in line
    assert sorted(p.name for p in torn.iterdir()) == ["bag.mcap", "bag.mcap.orig", "metadata.yaml"]
    assert main(["bag", "reindex", str(torn)]) == 0
    assert "nothing to reindex" in capsys.readouterr().out


def test_info_says_what_reindex_would_recover_then_what_the_bag_holds(torn, capsys):
    expected = scan_mcap(torn / "bag.mcap")
    assert main(["bag", "info", str(torn)]) == 0
    before = capsys.readouterr().out
    assert f"recovers {expected.messages} messages from {expected.chunks} chunks" in before
    assert "/motor_feedback | sensor_msgs/msg/JointState |" in before
    assert sorted(p.name for p in torn.iterdir()) == ["bag.mcap"]  # info changes nothing
    main(["bag", "reindex", str(torn)])
    capsys.readouterr()
    assert main(["bag", "info", str(torn)]) == 0
    after = capsys.readouterr().out
    assert f"Messages:    {expected.messages}" in after and "ROS distro:  jazzy" in after
    assert "/scenario | std_msgs/msg/String | 1 messages | cdr | QoS: reliable, transient_local, keep_last 1" in after


def test_report_reindexes_on_its_own_with_one_line(torn, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", str(torn), "--out", str(out), "--no-plots"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and "reindexed" in lines[0] and "writer died" in lines[0]
    truth = read_bag(torn).topic("sim/ground_truth")
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["periods"] == len(truth) and 0 < len(truth) < 300  # the run up to the cut (0.3 s at 1 kHz)
    assert (torn / "bag.mcap.orig").is_file()


def test_report_of_a_complete_bag_says_nothing_about_reindexing(killed_bag, tmp_path, capsys):
    assert main(["report", str(killed_bag / "whole"), "--out", str(tmp_path / "r"), "--no-plots"]) == 0
    assert "reindex" not in capsys.readouterr().out
    assert not (killed_bag / "whole" / "whole.mcap.orig").exists()


def _bad(tmp_path, case: str):
    bag = tmp_path / "bag"
    if case == "missing":
        return bag
    bag.mkdir()
    if case == "two_mcaps":
        (bag / "a.mcap").write_bytes(b"")
        (bag / "b.mcap").write_bytes(b"")
    elif case == "not_mcap":
        (bag / "bag.mcap").write_bytes(b"not an mcap at all")
    elif case == "not_metadata":
        (bag / "metadata.yaml").write_text("foo: 1\n")
    return bag


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "no such bag directory"),
        ("empty", "not a bag directory (no metadata.yaml and no .mcap file)"),
        ("two_mcaps", "expected one .mcap file"),
        ("not_mcap", "not an MCAP file"),
    ],
)
@pytest.mark.parametrize("action", ["reindex", "info"])
def test_user_errors_are_one_line(tmp_path, capsys, action, case, message):
    assert main(["bag", action, str(_bad(tmp_path, case))]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("loco: error: ") and message in err


@pytest.mark.parametrize(
    ("command", "case", "message"),
    [
        ("info", "not_metadata", "not a readable rosbag2: A metadata key is missing"),
        ("report", "empty", "not a bag directory (no metadata.yaml and no .mcap file)"),
        ("report", "not_metadata", "not a readable rosbag2: A metadata key is missing"),
    ],
)
def test_a_directory_that_is_no_bag_is_one_line(tmp_path, capsys, command, case, message):
    bag = str(_bad(tmp_path, case))
    argv = ["bag", "info", bag] if command == "info" else ["report", bag, "--out", str(tmp_path / "report")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("loco: error: ") and message in err
