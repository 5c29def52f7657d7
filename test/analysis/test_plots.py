"""loco_analysis.plots: the design figures (functions of the parameters alone) are drawn once per key and
copied after that; plot_run in worker processes writes the same files as drawn in one process."""

from __future__ import annotations

import numpy as np
import pytest

from loco_analysis import plots
from loco_analysis.plots import _design_figure, envelope, plot_run, strided


def test_a_design_figure_is_drawn_once_per_key(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    drawn = []

    def draw(path):
        drawn.append(path)
        path.write_bytes(b"figure %d" % len(drawn))

    for run in ("a", "b"):
        (tmp_path / run).mkdir()
        _design_figure(tmp_path / run / "fig.png", ("params", 1.0), draw)
    assert drawn == [tmp_path / "a" / "fig.png"]
    assert (tmp_path / "b" / "fig.png").read_bytes() == b"figure 1"
    _design_figure(tmp_path / "b" / "fig.png", ("params", 2.0), draw)  # another key: drawn
    assert len(drawn) == 2 and (tmp_path / "b" / "fig.png").read_bytes() == b"figure 2"


@pytest.mark.slow  # two sets of figures (~10 s)
def test_workers_write_every_figure_one_process_writes(short_run, tmp_path, monkeypatch):
    serial = plot_run(short_run, tmp_path / "serial", workers=1)
    monkeypatch.setattr(plots, "MAX_POINTS", 50)  # and from the envelope
    pooled = plot_run(short_run, tmp_path / "pooled", workers=2)
    assert [p.name for p in serial] == [p.name for p in pooled] and len(serial) == 12
    assert all(p.stat().st_size > 10_000 for p in pooled)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    from loco_analysis.analysis import load_run
    from loco_offline.bag_sink import BagSink
    from loco_offline.closed_loop import OfflineLoop
    from loco_core.params import CONFIG_DIR
    from loco_core.scenario import scenario_from_text

    text = (CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text().replace("duration_s: 20.0", "duration_s: 0.2")
    bag = tmp_path_factory.mktemp("plots") / "bag"
    with BagSink(bag, text) as sink:
        OfflineLoop(scenario_from_text(text, "test")).run(sink=sink)
    return load_run(bag)


def test_a_long_run_is_drawn_from_its_envelope(short_run):
    assert envelope(short_run) is short_run and strided(short_run) is short_run  # short: as it is
    lines, points = envelope(short_run, 40), strided(short_run, 40)
    assert lines.stamps_ns.size == 40 and points.stamps_ns.size == 40
    assert np.all(np.diff(lines.stamps_ns) >= 0)
    assert lines.stamps_ns[0] == short_run.stamps_ns[0] and lines.stamps_ns[-1] == short_run.stamps_ns[-1]
    for name, values in short_run.truth.items():
        np.testing.assert_array_equal(np.nanmin(lines.truth[name], axis=0), np.nanmin(values, axis=0), err_msg=name)
        np.testing.assert_array_equal(np.nanmax(lines.truth[name], axis=0), np.nanmax(values, axis=0), err_msg=name)
        bins = values[:10]  # the first bin: samples 0-9
        np.testing.assert_array_equal(lines.truth[name][0], np.nanmin(bins, axis=0))
        np.testing.assert_array_equal(lines.truth[name][1], np.nanmax(bins, axis=0))
    np.testing.assert_array_equal(points.truth["slip_ratio"], short_run.truth["slip_ratio"][::5])
    assert lines.estimates.keys() == short_run.estimates.keys() and lines.command["present"].dtype == bool
