"""loco_cli.plots: the design figures (functions of the parameters alone) are drawn once per key and
copied after that; plot_run in worker processes writes the same files as drawn in one process."""

from __future__ import annotations

import pytest

from loco_cli.plots import _design_figure, plot_run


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
    _design_figure(tmp_path / "b" / "fig.png", ("params", 2.0), draw)          # another key: drawn
    assert len(drawn) == 2 and (tmp_path / "b" / "fig.png").read_bytes() == b"figure 2"


@pytest.mark.slow       # a short closed loop and two sets of figures (~10 s)
def test_workers_write_every_figure_one_process_writes(tmp_path):
    from loco_cli.analysis import load_run
    from loco_cli.bag import BagSink
    from loco_cli.closed_loop import OfflineLoop
    from loco_core.params import CONFIG_DIR
    from loco_core.scenario import scenario_from_text

    text = (CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text().replace("duration_s: 20.0", "duration_s: 0.2")
    with BagSink(tmp_path / "bag", text) as sink:
        OfflineLoop(scenario_from_text(text, "test")).run(sink=sink)
    run = load_run(tmp_path / "bag")
    serial = plot_run(run, tmp_path / "serial", workers=1)
    pooled = plot_run(run, tmp_path / "pooled", workers=2)
    assert [p.name for p in serial] == [p.name for p in pooled] and len(serial) == 12
    assert all(p.stat().st_size > 10_000 for p in pooled)
