"""loco_analysis.analysis.analyse reads a bag a chunk of periods at a time: its metrics.json and the figures'
samples are those of the run read whole (load_run, compute_metrics, Envelope and Strided of the whole
arrays), with chunks that end inside the events (input steps, adhesion drops, periods without an
estimate, a stamp recorded twice), for a truth in the bag, beside it (DIR/truth) or absent; a bag too
far out of stamp order is read whole; and the analysis' memory does not grow with the run."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from loco_analysis import analysis
from loco_analysis.analysis import (
    Envelope,
    FigureSamples,
    RunData,
    RunStream,
    Strided,
    analyse,
    compute_metrics,
    load_run,
)
from loco_offline.bag_sink import BagSink
from loco_offline.closed_loop import OfflineLoop
from loco_core.params import CONFIG_DIR
from loco_core.scenario import scenario_from_text
from loco_bag.bag import BagWriter, read_raw
from loco_bag.typestore import shared_typestore
from loco_sim.truth_log import TRUTH_BAG

SCENARIO = CONFIG_DIR / "scenarios" / "sec5_6.yaml"
FIGURES = FigureSamples(whole=300, envelope=100)
"""Small enough that a 1.2 s run is drawn from an envelope of 50 bins and a cloud of every 4th period."""


def _scenario_text(duration_s: float = 1.2) -> str:
    """sec5_6 with both estimators, its adhesion changes (two drops) and a notch change inside 1.2 s."""
    text = SCENARIO.read_text().replace("duration_s: 20.0", f"duration_s: {duration_s}")
    text = text.replace("estimator: {kind: simplified,", "estimator: {kind: both,")
    text = text.replace("  - {t: 0.0, notch: 8}", "  - {t: 0.0, notch: 8}\n  - {t: 0.6, notch: 5}")
    for old, new in (
        ("3.0, level: dry", "0.2, level: dry"),
        ("6.0, level: low", "0.4, level: low"),
        ("14.0, level: very_low", "0.8, level: very_low"),
    ):
        text = text.replace(old, new)
    return text


def _bag(path, duration_s: float = 1.2):
    text = _scenario_text(duration_s)
    with BagSink(path, text, chunk_periods=37) as sink:
        OfflineLoop(scenario_from_text(text, "test")).run(sink=sink)
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return _bag(tmp_path_factory.mktemp("streamed") / "bag")


def _rewritten(source, path, edit) -> None:
    """A copy of the bag `source` at `path`, each message through edit(topic, log_ns, raw) -> [(log_ns, raw)]."""
    with BagWriter(path) as out:
        for topic, log_ns, raw in read_raw(source):
            for stamp, data in edit(topic, log_ns, raw):
                out.write_raw(topic, stamp, data)


def _assert_same_metrics(streamed, whole, where: str = "metrics") -> None:
    """Equal, floats to 1e-12 (sums over chunks round differently)."""
    if isinstance(whole, dict):
        assert list(streamed) == list(whole), where
        for key in whole:
            _assert_same_metrics(streamed[key], whole[key], f"{where}.{key}")
    elif isinstance(whole, list):
        assert len(streamed) == len(whole), where
        for i, (a, b) in enumerate(zip(streamed, whole)):
            _assert_same_metrics(a, b, f"{where}[{i}]")
    elif isinstance(whole, float) and not math.isnan(whole):
        assert streamed == pytest.approx(whole, rel=1e-12, abs=0.0), where
    elif isinstance(whole, float):
        assert math.isnan(streamed), where
    else:
        assert streamed == whole, where


def _assert_same_arrays(a: RunData, b: RunData) -> None:
    np.testing.assert_array_equal(a.stamps_ns, b.stamps_ns)
    groups = [("truth", a.truth, b.truth), ("feedback", a.feedback, b.feedback), ("command", a.command, b.command)]
    assert list(a.estimates) == list(b.estimates)
    groups += [(kind, a.estimates[kind], b.estimates[kind]) for kind in b.estimates]
    for group, x, y in groups:
        assert list(x) == list(y), group
        for name in y:
            assert x[name].dtype == y[name].dtype, f"{group}.{name}"
            np.testing.assert_array_equal(x[name], y[name], err_msg=f"{group}.{name}")


def _whole_figures(run: RunData, samples: FigureSamples) -> tuple[RunData, RunData | None]:
    n = run.stamps_ns.size
    lines = Envelope(run, n, samples)
    lines.update(run)
    points = None
    if n > samples.whole:
        points = Strided(run, n, samples.whole)
        points.update(run)
    return lines.result(), points and points.result()


def _assert_streams_as_whole(path, chunks=(61,), samples: FigureSamples = FIGURES) -> dict:
    run = load_run(path)
    whole = compute_metrics(run)
    lines, points = _whole_figures(run, samples)
    for chunk in chunks:
        result = analyse(path, figures=samples, chunk_periods=chunk)
        _assert_same_metrics(result.metrics, whole, f"chunks of {chunk}")
        _assert_same_arrays(result.lines, lines)
        if points is None:
            assert result.points is None
        else:
            _assert_same_arrays(result.points, points)
    return whole


def test_chunked_analysis_equals_the_whole(bag):
    whole = _assert_streams_as_whole(bag, chunks=(7, 64, 333))
    assert set(whole["estimator"]) == {"simplified", "full"}
    assert [step["t_s"] for step in whole["estimator"]["simplified"]["input_steps"]] == [0.2, 0.4, 0.6, 0.8]
    assert len(whole["control"]["slip_suppression_time_s"]) == 2
    run = load_run(bag)  # a run of at most `whole` periods: drawn as it is
    result = analyse(bag, figures=FigureSamples(whole=run.stamps_ns.size, envelope=100), chunk_periods=64)
    _assert_same_arrays(result.lines, run)
    assert result.points is None


def test_periods_without_an_estimate_and_a_stamp_recorded_twice(bag, tmp_path):
    store = shared_typestore()
    counts = {"estimate": 0, "torque_command": 0}

    def edit(topic, log_ns, raw):
        if topic in counts:
            counts[topic] += 1
        if topic == "estimate" and counts[topic] % 50 in (3, 4, 5):
            return []  # periods without an estimate
        if topic == "torque_command" and counts[topic] % 60 == 11:
            msg = store.deserialize_cdr(raw, "loco_msgs/msg/TorqueCommand")
            msg.torque_setpoint = msg.torque_setpoint + 1.0
            return [(log_ns, raw), (log_ns, bytes(store.serialize_cdr(msg, "loco_msgs/msg/TorqueCommand")))]
        return [(log_ns, raw)]

    _rewritten(bag, tmp_path / "mixed", edit)
    whole = _assert_streams_as_whole(tmp_path / "mixed", chunks=(61,))  # ends drift across the pairs
    assert 0.9 < whole["estimator"]["simplified"]["estimate_coverage"] < 1.0


def test_a_truth_beside_the_bag_or_none(bag, tmp_path):
    """A graph run: the truth in DIR/truth; a real PCC: none (aligned on the samples, measured only)."""
    _rewritten(bag, tmp_path / "graph" / "bag", lambda t, log, raw: [] if t == "sim/ground_truth" else [(log, raw)])
    _rewritten(bag, tmp_path / "graph" / TRUTH_BAG, lambda t, log, raw: [(log, raw)] if t == "sim/ground_truth" else [])
    whole = _assert_streams_as_whole(tmp_path / "graph" / "bag")
    assert whole["truth"] == str(tmp_path / "graph" / TRUTH_BAG) and "control" in whole
    _rewritten(bag, tmp_path / "pcc" / "bag", lambda t, log, raw: [] if t == "sim/ground_truth" else [(log, raw)])
    whole = _assert_streams_as_whole(tmp_path / "pcc" / "bag")
    assert whole["truth"] is None and "skipped" in whole and whole["measured"]["sample_coverage"] == 1.0


def test_a_bag_out_of_stamp_order_is_read_whole(bag, tmp_path, monkeypatch):
    """An estimate logged again long after its period (the later counts) cannot be aligned a chunk at a time:
    analyse reads such a bag whole, with the same result."""
    store = shared_typestore()
    late = []

    def edit(topic, log_ns, raw):
        if topic == "estimate" and not late:
            msg = store.deserialize_cdr(raw, "loco_msgs/msg/AdhesionEstimate")
            msg.velocity += 1.0
            late.append(bytes(store.serialize_cdr(msg, "loco_msgs/msg/AdhesionEstimate")))
        return [(log_ns, raw)]

    _rewritten(bag, tmp_path / "late", edit)
    last_log = max(log for _, log, _ in read_raw(tmp_path / "late"))
    with BagWriter(tmp_path / "out_of_order") as out:
        for topic, log_ns, raw in read_raw(tmp_path / "late"):
            out.write_raw(topic, log_ns, raw)
        out.write_raw("estimate", last_log + 1, late[0])
    monkeypatch.setattr(analysis, "ALIGN_SLACK_S", 0.05)
    with pytest.raises(analysis._OutOfOrder):
        list(RunStream(tmp_path / "out_of_order", chunk_periods=50).chunks())
    whole = _assert_streams_as_whole(tmp_path / "out_of_order", chunks=(50,))
    assert whole["estimator"]["simplified"]["velocity_max_abs_error_mps"] > 0.9


def test_a_sqlite3_bag_is_read_through_rosbags(bag, tmp_path):
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    from loco_bag.typestore import typestore

    store = typestore()
    with Reader(bag) as reader, Writer(tmp_path / "db", version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        connections = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in reader.connections}
        for connection, log_ns, raw in reader.messages():
            writer.write(connections[connection.id], log_ns, raw)
    assert not list((tmp_path / "db").glob("*.mcap"))
    _assert_streams_as_whole(tmp_path / "db", chunks=(333,))


@pytest.mark.slow  # two closed loops of 3 s and 12 s with their bags (~20 s)
def test_the_analysis_memory_does_not_grow_with_the_run(tmp_path, monkeypatch):
    """Python-allocated peak (tracemalloc, numpy's arrays included) of analyse with its figures' samples:
    about the same for 3 s and 12 s, while the run read whole grows by its arrays (~1 kB a period). Both runs
    are past the first chunks, whose buffers fill up to their bound (a chunk, the slack, an MCAP chunk)."""
    bags = {duration: _bag(tmp_path / f"bag_{duration:g}", duration) for duration in (3.0, 12.0)}
    samples = FigureSamples(whole=1000, envelope=200)
    monkeypatch.setattr(analysis, "ALIGN_SLACK_S", 0.2)  # the runs are shorter than the default slack
    analyse(bags[3.0], figures=samples, chunk_periods=500)  # caches (reference tables, layouts) filled

    def peak(function, *args, **kwargs) -> int:
        tracemalloc.start()
        try:
            function(*args, **kwargs)
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    streamed = {d: peak(analyse, b, figures=samples, chunk_periods=500) for d, b in bags.items()}
    whole = {d: peak(load_run, b) for d, b in bags.items()}
    grows = whole[12.0] - whole[3.0]
    assert grows > 6e6, whole  # ~1 kB a period read whole
    assert streamed[12.0] - streamed[3.0] < 0.2 * grows, (streamed, whole)
