"""Running scenarios into output directories (shared by `loco offline`, `loco compare`, benchmarks)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from loco_offline.bag_sink import BagSink
from loco_bag.bag import BagError
from loco_offline.closed_loop import OfflineLoop, Recording, S
from loco_offline.progress import OfflineStatus
from loco_core.errors import ConfigError
from loco_core.scenario import Scenario, load_scenario


def prepare_out_dir(out: Path) -> Path:
    """Create `out`; refuse to overwrite a previous run's bag (nothing is lost)."""
    bag = out / "bag"
    if bag.exists():
        raise BagError(f"{bag}: already exists (choose a new --out directory or remove it)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"{out}: cannot create output directory: {error.strerror}") from None
    return bag


def simulate(scenario: Scenario, *, label: str | None = None, sink: S | None = None) -> Recording | S:
    """The offline loop with its status line; each period into `sink` (returned) if given, else a Recording."""
    loop = OfflineLoop(scenario)
    status = OfflineStatus(loop, label or scenario.name)
    try:
        return loop.run(status, sink=sink)
    finally:
        status.close()


def run_offline(scenario_path: Path, out: Path, overrides: dict[str, Any] | None = None) -> Path:
    """Run a scenario file offline and write out/bag; returns the bag path."""
    scenario = load_scenario(scenario_path)
    text = Path(scenario_path).read_text()
    if overrides:
        import yaml

        data = yaml.safe_load(text)
        data.update(overrides)
        text = yaml.safe_dump(data, sort_keys=False)
        from loco_core.scenario import scenario_from_mapping

        scenario = scenario_from_mapping(data, str(scenario_path))
    bag = prepare_out_dir(out)
    with BagSink(bag, text) as sink:  # streamed: memory does not grow with the run's length
        simulate(scenario, sink=sink)
    return bag
