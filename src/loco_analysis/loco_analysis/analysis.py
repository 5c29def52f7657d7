"""One analysis path for every run: a bag (offline, graph, replay or HIL) -> arrays -> metrics.json and plots.

Runs are aligned on the ground-truth samples, one per PCC period. The truth is in the bag
(offline, sim node) or, for a run through the PCC emulator, in the emulator's own bag
beside it (DIR/truth next to DIR/bag), merged by sample stamp: a period whose sensor frame
the graph never saw has no estimate or command there (NaN, not scored). Against a real PCC
there is no truth: the samples are aligned on `motor_feedback`, the metrics that need the
truth are skipped and listed under "skipped", and "measured" (what needs no truth) remains.

`analyse` reads the bag a chunk of CHUNK_PERIODS periods at a time (`RunStream`) into metric
accumulators (`RunMetrics`, on loco_estimator.metrics.EstimatorMetrics and
loco_slip_control.metrics.ControlMetrics) and the figures' envelope (`Envelope`), so its
memory does not grow with the run. `load_run` reads a run whole (`RunData`); `compute_metrics`
of it is the same metrics in one chunk.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Iterator, cast

import numpy as np
from loco_bag.bag import BagError, ColumnReader, TopicColumns, read_columns
from loco_core import AXLES
from loco_core import messages as m
from loco_core.params import LocoParameters
from loco_core.scenario import Scenario, scenario_from_text
from loco_core.signals import ESTIMATOR_CODES, MODE_FALLBACK, MODE_SLIP_CONTROL, MODE_TRACTIVE_EFFORT
from loco_analysis.jsonsafe import json_safe
from loco_sim.truth_log import TRUTH_BAG

if TYPE_CHECKING:
    from loco_slip_control.metrics import ControlMetrics
    from loco_slip_control.reference import ReferenceTables

COMMAND_FIELDS = (
    "torque_setpoint",
    "reaction_torque",
    "slip_ratio_reference",
    "detected_adhesion_level",
    "mode",
    "fault_flags",
)
EMULATOR_SUMMARY = "pcc_emulator.json"
NEEDS_TRUTH = {
    "sim": "the simulated train's state",
    "estimator": "estimates scored against the truth",
    "control": "slip and adhesion scored against the truth",
}
"""Metric sections that need the ground truth: skipped (and listed) without it."""
CHUNK_PERIODS = 4096
"""Periods analysed at a time (about 3 MB of arrays at sec5_6's topics)."""
ALIGN_SLACK_S = 2.0
"""How far out of stamp order a topic's messages may be logged and still be aligned while streaming: a
period is analysed once every other topic has a message stamped this much later (or has ended). A
bag further out of order is read whole instead (load_run)."""


def per_axle(values: Iterable[Any]) -> dict[str, Any]:
    return {axle: (None if v is None else float(v)) for axle, v in zip(AXLES, values)}


TRUTH_FIELDS = m.TRUTH_SCALARS + m.TRUTH_AXLES + ("adhesion_level",)
ESTIMATE_FIELDS = m.ESTIMATE_SCALARS + m.ESTIMATE_AXLES + ("status",)
FEEDBACK_FIELDS = ("velocity", "effort")
ALIGNED = {
    "motor_feedback": FEEDBACK_FIELDS,
    "estimate": ESTIMATE_FIELDS + ("estimator",),
    "estimate/full": ESTIMATE_FIELDS + ("estimator",),
    "torque_command": COMMAND_FIELDS,
}
"""The topics aligned on the truth's (or the samples') stamps, with the fields read of each."""
ALIGN_FIELDS = {
    "motor_feedback": FEEDBACK_FIELDS,
    "estimate": ESTIMATE_FIELDS,
    "estimate/full": ESTIMATE_FIELDS,
    "torque_command": COMMAND_FIELDS,
}
"""The fields each aligned topic gives the run."""
WANTED = {"scenario": None, "sim/ground_truth": TRUTH_FIELDS, **ALIGNED}
"""What the analysis reads of a bag: per topic, the fields (loco_bag.bag.read_columns), or None for whole messages."""


@dataclass
class RunData:
    """A run as arrays, aligned on the ground-truth samples (one per PCC period); or a chunk of its periods."""

    scenario: Scenario
    params: LocoParameters
    stamps_ns: np.ndarray
    truth: dict[str, np.ndarray]
    estimates: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    command: dict[str, np.ndarray] = field(default_factory=dict)
    truth_source: str | None = None
    """Where the truth came from: "bag", the emulator's truth bag, or None (a real PCC: stamps of motor_feedback)."""
    feedback: dict[str, np.ndarray] = field(default_factory=dict)
    diagnostics: list[Any] = field(default_factory=list)
    pcc: dict[str, Any] | None = None
    """The PCC emulator's summary (deadline misses, fallback, latency) when it ran."""
    start_ns: int | None = None
    """The run's first stamp, for a chunk of it (None: stamps_ns[0])."""

    @property
    def time_s(self) -> np.ndarray:
        start = self.stamps_ns[0] if self.start_ns is None else self.start_ns
        seconds: np.ndarray = (self.stamps_ns - start) * 1e-9
        return seconds


def _floats(topic: TopicColumns, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {name: topic.columns[name].astype(float, copy=False) for name in names}


def _aligned(stamps: np.ndarray, topic: TopicColumns, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Fields of a topic at `stamps` (matched by header stamp; NaN where a period has no message).

    Of several messages with one stamp, the last in log order counts."""
    own = topic.stamp_ns
    order = np.argsort(own, kind="stable")
    ordered = own[order]
    last = np.searchsorted(ordered, stamps, side="right") - 1
    found = last >= 0
    found[found] = ordered[last[found]] == stamps[found]
    rows = order[last[found]]
    out = {}
    for name, values in _floats(topic, names).items():
        aligned = np.full((len(stamps),) + values.shape[1:], np.nan)
        aligned[found] = values[rows]
        out[name] = aligned
    out["present"] = found
    return out


def _estimate_kind(topic: str, estimator_code: Any) -> str:
    if topic == "estimate/full":
        return "full"
    return "full" if estimator_code == ESTIMATOR_CODES["full"] else "simplified"


def _scenario(bag_path: Path, message: Any) -> tuple[Scenario, LocoParameters]:
    scenario = scenario_from_text(message.data, f"{bag_path} (scenario)")
    return scenario, scenario.parameters()


def _pcc_summary(bag_path: Path, source: str | None) -> dict[str, Any] | None:
    summary = bag_path.parent / EMULATOR_SUMMARY
    return json.loads(summary.read_text()) if source not in (None, "bag") and summary.is_file() else None


def load_run(bag_path: Path | str, truth_path: Path | str | None = None) -> RunData:
    """The run of a bag, whole; the ground truth from the bag, else from `truth_path` (default: DIR/truth beside
    it, which the sim node with `truth_bag` and the PCC emulator write, loco_sim.truth_log).

    The bag is read column-wise (loco_bag.bag.read_columns): only the fields below, as arrays."""
    bag_path = Path(bag_path)
    topics = read_columns(bag_path, WANTED)
    if "scenario" not in topics or not topics["scenario"].messages:
        raise BagError(f"{bag_path}: no messages on topic 'scenario'")
    scenario, params = _scenario(bag_path, topics["scenario"].messages[0])
    truth_topic = topics.get("sim/ground_truth")
    source: str | None = "bag"
    if truth_topic is None or not len(truth_topic):
        truth_path = Path(truth_path) if truth_path is not None else bag_path.parent / TRUTH_BAG
        truth_topic, source = None, None
        if truth_path.is_dir():
            truth_topic = read_columns(truth_path, {"sim/ground_truth": TRUTH_FIELDS}).get("sim/ground_truth")
            if truth_topic is None or not len(truth_topic):
                raise BagError(f"{truth_path}: no messages on topic 'sim/ground_truth'")
            source = str(truth_path)
    feedback = topics.pop("motor_feedback", None)  # each topic's columns go once aligned: one copy at a time
    if feedback is not None and not len(feedback):
        feedback = None
    if truth_topic is None and feedback is None:
        raise BagError(f"{bag_path}: no messages on topic 'motor_feedback'")
    if truth_topic is not None:
        stamps, truth = truth_topic.stamp_ns, _floats(truth_topic, TRUTH_FIELDS)
    else:
        stamps, truth = cast(TopicColumns, feedback).stamp_ns, {}  # not None: checked above
    run = RunData(
        scenario=scenario,
        params=params,
        stamps_ns=stamps,
        truth=truth,
        truth_source=source,
        diagnostics=diagnostics_messages(bag_path),
        pcc=_pcc_summary(bag_path, source),
    )
    if feedback is not None:
        run.feedback = _aligned(stamps, feedback, FEEDBACK_FIELDS)
        del feedback
    for topic in ("estimate", "estimate/full"):
        estimates = topics.pop(topic, None)
        if estimates is not None and len(estimates):
            run.estimates[_estimate_kind(topic, estimates.columns["estimator"][0])] = _aligned(
                stamps, estimates, ESTIMATE_FIELDS
            )
    commands = topics.pop("torque_command", None)
    if commands is not None and len(commands):
        run.command = _aligned(stamps, commands, COMMAND_FIELDS)
    del commands
    return run


def diagnostics(bag_path: Path) -> Iterator[Any]:
    """The bag's `/diagnostics` (the bridge's link health), read by their absolute name, one at a time.

    loco_core.topics.relative_name maps a bag's `/diagnostics` to `diagnostics`, which is not a
    table name, so read_bag leaves them out; until it keeps absolute table names as they are,
    they are read here.
    """
    from rosbags.rosbag2 import Reader

    from loco_bag.typestore import shared_typestore

    store = shared_typestore()
    with Reader(bag_path) as reader:
        connections = [c for c in reader.connections if c.topic.endswith("/diagnostics")]
        if connections:
            for _, _, raw in reader.messages(connections=connections):
                yield store.deserialize_cdr(raw, "diagnostic_msgs/msg/DiagnosticArray")


def diagnostics_messages(bag_path: Path) -> list[Any]:
    return list(diagnostics(bag_path))


# ---------------------------------------------------------------- streaming
class _OutOfOrder(Exception):
    """A bag that RunStream cannot align a chunk at a time: read it whole instead."""


class _Pending:
    """One topic's messages read but not yet analysed, in log order."""

    def __init__(self) -> None:
        self.parts: list[TopicColumns] = []
        self.stamps: list[np.ndarray] = []
        self.empty: TopicColumns | None = None
        self.size = 0
        self._counted = (0, 0, -np.inf)
        """(whole parts, their rows, the limit) of the last `upto`: its parts need not be searched again."""

    def add(self, part: TopicColumns, stamps: np.ndarray) -> None:
        self.parts.append(part)
        self.stamps.append(stamps)
        self.size += len(part)
        if self.empty is None:
            self.empty = part.rows(slice(0, 0))

    def whole(self) -> TopicColumns:
        """The rows as one TopicColumns (at least one part was added)."""
        if len(self.parts) > 1:
            self.parts = [TopicColumns.concatenate(self.parts)]
            self.stamps = [np.concatenate(self.stamps)]
            self._counted = (0, 0, -np.inf)
        if self.parts:
            return self.parts[0]
        assert self.empty is not None
        return self.empty

    def upto(self, limit: float) -> int:
        """How many rows from the first are stamped at most `limit` (the stamps not going back)."""
        parts, rows, _ = self._counted if limit >= self._counted[2] else (0, 0, -np.inf)
        while parts < len(self.stamps) and (not self.stamps[parts].size or self.stamps[parts][-1] <= limit):
            rows += self.stamps[parts].size
            parts += 1
        self._counted = (parts, rows, limit)
        if parts < len(self.stamps):
            rows += int(np.searchsorted(self.stamps[parts], limit, side="right"))
        return rows

    def keep(self, rows: slice | np.ndarray) -> None:
        if self.parts:
            whole = self.whole()
            self.parts, self.stamps = [whole.rows(rows)], [self.stamps[0][rows]]
            self.size = len(self.parts[0])
            self._counted = (0, 0, -np.inf)


class _Topic:
    """What RunStream knows of one topic: its count in the bag's index, what was read, its newest stamp."""

    def __init__(self, name: str, count: int):
        self.name, self.count = name, count
        self.read = 0
        self.newest = -np.inf
        self.pending = _Pending()

    @property
    def ended(self) -> bool:
        return self.read >= self.count


class _Source:
    """One bag's batches (the run's bag, or the truth bag beside it)."""

    def __init__(self, reader: ColumnReader):
        self.reader = reader
        self.batches = reader.batches()
        self.done = False

    def next(self) -> dict[str, TopicColumns]:
        batch = next(self.batches, None)
        if batch is None:
            self.done = True
            return {}
        return batch


class RunStream:
    """A bag's run a chunk of periods at a time (`chunks()`), aligned as load_run aligns it whole.

    Base stamps (the truth's, or without a truth the samples') must not go back in log order, nor a
    topic's stamps by more than ALIGN_SLACK_S; a bag that does raises _OutOfOrder (analyse then reads it whole).
    """

    def __init__(
        self,
        bag_path: Path | str,
        truth_path: Path | str | None = None,
        *,
        chunk_periods: int = CHUNK_PERIODS,
        slack_s: float | None = None,
    ):
        self.bag_path = Path(bag_path)
        self.chunk_periods = chunk_periods
        self.slack_ns = int((ALIGN_SLACK_S if slack_s is None else slack_s) * 1e9)
        main = ColumnReader(self.bag_path, WANTED)
        if not main.counts.get("scenario"):
            raise BagError(f"{self.bag_path}: no messages on topic 'scenario'")
        self.sources = [_Source(main)]
        self.has_diagnostics = any(topic.endswith("/diagnostics") for topic in main.topics)
        self.truth_source: str | None = "bag"
        if main.counts.get("sim/ground_truth"):
            self.base = "sim/ground_truth"
        else:
            truth_path = Path(truth_path) if truth_path is not None else self.bag_path.parent / TRUTH_BAG
            self.truth_source, self.base = None, "motor_feedback"
            if truth_path.is_dir():
                reader = ColumnReader(truth_path, {"sim/ground_truth": TRUTH_FIELDS})
                if not reader.counts.get("sim/ground_truth"):
                    raise BagError(f"{truth_path}: no messages on topic 'sim/ground_truth'")
                self.sources.append(_Source(reader))
                self.truth_source, self.base = str(truth_path), "sim/ground_truth"
            elif not main.counts.get("motor_feedback"):
                raise BagError(f"{self.bag_path}: no messages on topic 'motor_feedback'")
        counts = {name: count for source in self.sources for name, count in source.reader.counts.items()}
        self.periods = counts[self.base]
        """The periods the bag's index counts (its base topic's messages)."""
        self.aligned = {name: _Topic(name, counts[name]) for name in ALIGNED if counts.get(name)}
        self.base_topic = self.aligned.get(self.base) or _Topic(self.base, self.periods)
        self.scenario_message = None
        self.kinds: dict[str, str] = {}
        self.emitted = 0
        self.emitted_upto: int | None = None
        self.start_ns: int | None = None
        self.pcc = _pcc_summary(self.bag_path, self.truth_source)
        while self.scenario_message is None and not all(s.done for s in self.sources):
            self._read()
        if self.scenario_message is None:
            raise BagError(f"{self.bag_path}: no messages on topic 'scenario'")
        self.scenario: Scenario
        self.params: LocoParameters
        self.scenario, self.params = _scenario(self.bag_path, self.scenario_message)

    def header(self) -> RunData:
        """The run without its periods (scenario, parameters, where the truth is from)."""
        return RunData(
            scenario=self.scenario,
            params=self.params,
            stamps_ns=np.empty(0, dtype=np.int64),
            truth={},
            truth_source=self.truth_source,
            pcc=self.pcc,
        )

    def chunks(self) -> Iterator[RunData]:
        """The run's periods, chunk_periods at a time (the last chunk may be shorter)."""
        while True:
            done = all(s.done for s in self.sources)
            ready = self._ready(np.inf if done else self._limit())
            while ready >= self.chunk_periods or (done and ready):
                take = min(ready, self.chunk_periods)
                yield self._chunk(take)
                ready -= take
            if done:
                break
            self._read()
        if self.emitted != self.periods:
            raise _OutOfOrder(f"{self.emitted} periods instead of the {self.periods} the index counts")

    def _read(self) -> None:
        """One batch from the source that lags (whose unended topics have the oldest newest stamp)."""

        def lag(source: _Source) -> float:
            topics = [self._topic(name) for name in source.reader.counts]
            return min([t.newest for t in topics if t is not None and not t.ended] + [np.inf])

        source = min((s for s in self.sources if not s.done), key=lag)
        for name, batch in source.next().items():
            if name == "scenario":
                if self.scenario_message is None and batch.messages:
                    self.scenario_message = batch.messages[0]
                continue
            self._add(name, batch)

    def _topic(self, name: str) -> _Topic | None:
        return self.base_topic if name == self.base else self.aligned.get(name)

    def _add(self, name: str, batch: TopicColumns) -> None:
        topic = self._topic(name)
        if topic is None or not len(batch):
            return
        stamps = batch.stamp_ns
        if self.emitted_upto is not None and stamps.min() <= self.emitted_upto:
            raise _OutOfOrder(f"topic {name}: a message stamped before periods already analysed")
        if name == self.base and (np.any(np.diff(stamps) < 0) or stamps[0] < topic.newest):
            raise _OutOfOrder(f"topic {name}: stamps go back")
        if name in ("estimate", "estimate/full") and name not in self.kinds:
            self.kinds[name] = _estimate_kind(name, batch.columns["estimator"][0])
        topic.read += len(batch)
        topic.newest = max(topic.newest, float(stamps.max()))
        topic.pending.add(batch, stamps)

    def _limit(self) -> float:
        """The newest base stamp no later message of an aligned topic can still match (within the slack)."""
        waiting = [t.newest - self.slack_ns for t in self.aligned.values() if not t.ended]
        return min(waiting + [np.inf])

    def _ready(self, limit: float) -> int:
        base = self.base_topic.pending
        return base.size if limit == np.inf else base.upto(limit)

    def _chunk(self, rows: int) -> RunData:
        """The next `rows` base rows, every aligned topic's fields at their stamps.

        An aligned topic keeps its messages stamped like the chunk's last period for the next chunk
        (a base stamp recorded twice may straddle the two); as the base (no truth), the samples
        keep the rows not yet analysed."""
        base = self.base_topic.pending.whole().rows(slice(0, rows))
        stamps = base.stamp_ns
        upto = int(stamps[-1])
        if self.emitted_upto is None:
            self.start_ns = int(stamps[0])
        chunk = RunData(
            scenario=self.scenario,
            params=self.params,
            stamps_ns=stamps,
            truth=_floats(base, TRUTH_FIELDS) if self.base == "sim/ground_truth" else {},
            truth_source=self.truth_source,
            pcc=self.pcc,
            start_ns=self.start_ns,
        )
        for name, topic in self.aligned.items():
            if topic.pending.empty is None:  # the index counts messages the file lacks
                continue
            whole = topic.pending.whole()
            own = topic.pending.stamps[0] if topic.pending.stamps else whole.stamp_ns
            aligned = _aligned(stamps, whole.rows(own <= upto), ALIGN_FIELDS[name])
            if topic is not self.base_topic:
                topic.pending.keep(own >= upto)
            if name == "motor_feedback":
                chunk.feedback = aligned
            elif name == "torque_command":
                chunk.command = aligned
            else:
                chunk.estimates[self.kinds[name]] = aligned
        self.base_topic.pending.keep(slice(rows, None))
        self.emitted += rows
        self.emitted_upto = upto
        return chunk


# ---------------------------------------------------------------- metrics, a chunk at a time
def input_steps(scenario: Scenario) -> tuple[float, ...]:
    """Times (s) at which the notch or the adhesion level changes (after t = 0)."""
    times = {t for t, _ in scenario.notch_schedule[1:]} | {t for t, _ in scenario.adhesion_schedule[1:]}
    return tuple(sorted(times))


@functools.lru_cache(maxsize=4)
def reference_tables(params: LocoParameters) -> ReferenceTables:
    """The pseudo-static peak tables (Fig 5.4) of a parameter set: built once, then read from the controller's
    disk cache (loco_slip_control.reference.cached_reference_tables, the same arrays)."""
    from loco_slip_control.reference import cached_reference_tables

    return cached_reference_tables(params)


def _fmax(current: np.ndarray | None, values: np.ndarray) -> np.ndarray:
    """np.nanmax over all chunks (NaN where a column has no number), without its warning."""
    chunk: np.ndarray = np.fmax.reduce(values, axis=0)
    return chunk if current is None else np.fmax(current, chunk)


def _max(current: np.ndarray | None, values: np.ndarray) -> np.ndarray:
    """np.max over all chunks (NaN propagates)."""
    chunk: np.ndarray = np.max(values, axis=0)
    return chunk if current is None else np.maximum(current, chunk)


class _SimMetrics:
    """The "sim" section: the simulated train's state."""

    def __init__(self, wheel_radius: float):
        self.r = wheel_radius
        self.max_slip_velocity: np.ndarray | None = None
        self.normal_sum: np.ndarray | None = None
        self.max_velocity: np.ndarray | None = None
        self.max_wheel_difference: np.ndarray | None = None
        self.samples = 0
        self.final_velocity = np.nan

    def update(self, truth: dict[str, np.ndarray]) -> None:
        self.max_slip_velocity = _max(self.max_slip_velocity, truth["slip_velocity"])
        normal = np.sum(truth["normal_force"], axis=0)
        self.normal_sum = normal if self.normal_sum is None else self.normal_sum + normal
        self.samples += truth["velocity"].size
        self.final_velocity = float(truth["velocity"][-1])
        self.max_velocity = _max(self.max_velocity, truth["velocity"])
        self.max_wheel_difference = _max(
            self.max_wheel_difference, np.abs(truth["wheel_left_velocity"] - truth["wheel_right_velocity"])
        )

    def result(self) -> dict[str, Any]:
        assert self.max_slip_velocity is not None and self.normal_sum is not None
        assert self.max_velocity is not None and self.max_wheel_difference is not None
        return {
            "max_slip_velocity_mps": per_axle(self.max_slip_velocity),
            "mean_normal_force_N": per_axle(self.normal_sum / self.samples),
            "final_velocity_mps": self.final_velocity,
            "max_velocity_mps": float(self.max_velocity),
            "max_left_right_wheel_speed_difference_mps": per_axle(self.max_wheel_difference * self.r),
        }


ESTIMATOR_TRUTH = (
    "adhesion_force",
    "adhesion_coefficient",
    "slip_ratio",
    "velocity",
    "acceleration",
    "rail_angle",
    "normal_force",
)
"""What the estimator metrics read of the truth and an estimate (loco_estimator.metrics)."""


class _EstimatorSection:
    """One estimator's metrics, scored on the periods that have an estimate (a period without one is a timing
    matter, counted in estimate_coverage, not an estimation error)."""

    def __init__(self, steps: tuple[float, ...]):
        from loco_estimator.metrics import EstimatorMetrics

        self.metrics = EstimatorMetrics(input_steps_s=steps)
        self.present = self.periods = 0

    def update(self, time_s: np.ndarray, truth: dict[str, np.ndarray], estimate: dict[str, np.ndarray]) -> None:
        rows = estimate["present"]
        every = bool(rows.all())  # (offline, lock-step): the arrays as they are, not a copy of each

        def scored(values: np.ndarray) -> np.ndarray:
            return values if every else values[rows]

        names = [name for name in ESTIMATOR_TRUTH if name in truth]
        self.metrics.update(
            scored(time_s),
            {k: scored(truth[k]) for k in names},
            {k: scored(estimate[k]) for k in names if k in estimate},
        )
        self.present += int(np.sum(rows))
        self.periods += rows.size

    def result(self) -> dict[str, Any]:
        return {**self.metrics.result(), "estimate_coverage": self.present / self.periods}


def _control_metrics(run: RunData) -> ControlMetrics:
    from loco_slip_control.metrics import ControlMetrics

    drops = list(run.scenario.adhesion_drops(run.params.adhesion_levels))
    return ControlMetrics(drops, reference_tables(run.params), wheel_radius=run.params.geometry.r)


def _control_update(metrics: ControlMetrics, chunk: RunData, last: bool) -> None:
    command = dict(chunk.command, detected_level=chunk.command["detected_adhesion_level"])
    metrics.update(chunk.time_s, chunk.truth, command, last=last)


def control_section(run: RunData) -> dict[str, Any]:
    """The "control" section of a whole run (whatever its controller)."""
    metrics = _control_metrics(run)
    _control_update(metrics, run, True)
    return metrics.result()


class _Coverage:
    """The share of the periods with a message of one topic."""

    def __init__(self) -> None:
        self.present = self.periods = 0

    def update(self, present: np.ndarray) -> None:
        self.present += int(np.sum(present))
        self.periods += present.size

    def result(self) -> float | None:
        return self.present / self.periods if self.periods else None


class _MeasuredSection:
    """What a run shows without the truth: how many periods had a sample, an estimate, a command."""

    def __init__(self) -> None:
        self.samples: _Coverage | None = None
        self.estimates: dict[str, _Coverage] = {}
        self.commands: _Coverage | None = None
        self.modes = {name: 0 for name in ("tractive_effort", "slip_control", "fallback")}
        self.flagged_commands = 0
        self.max_torque: np.ndarray | None = None
        self.first_estimate: str | None = None
        self.flagged_estimates = self.scored_estimates = 0
        self.final_velocity: float | None = None
        self.link = _LinkHealth()

    def update(self, chunk: RunData) -> None:
        if chunk.feedback:
            self.samples = self.samples or _Coverage()
            self.samples.update(chunk.feedback["present"])
        for name, estimate in chunk.estimates.items():
            self.estimates.setdefault(name, _Coverage()).update(estimate["present"])
        if chunk.command:
            self._commands(chunk.command)
        if chunk.estimates:
            self.first_estimate = self.first_estimate or next(iter(chunk.estimates))
            first = chunk.estimates[self.first_estimate]
            rows = first["present"]
            if rows.any():
                self.flagged_estimates += int(np.sum(first["status"][rows] != 0))
                self.scored_estimates += int(np.sum(rows))
                self.final_velocity = float(first["velocity"][rows][-1])

    def _commands(self, command: dict[str, np.ndarray]) -> None:
        self.commands = self.commands or _Coverage()
        present = command["present"]
        self.commands.update(present)
        modes = command["mode"][present].astype(int)
        for name, code in (
            ("tractive_effort", MODE_TRACTIVE_EFFORT),
            ("slip_control", MODE_SLIP_CONTROL),
            ("fallback", MODE_FALLBACK),
        ):
            self.modes[name] += int(np.sum(modes == code))
        self.flagged_commands += int(np.sum(command["fault_flags"][present] != 0))
        if present.any():
            self.max_torque = _fmax(self.max_torque, command["torque_setpoint"])

    def result(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "sample_coverage": self.samples and self.samples.result(),
            "estimate_coverage": {name: c.result() for name, c in self.estimates.items()},
            "command_coverage": self.commands and self.commands.result(),
        }
        if self.commands is not None:
            out["command_modes"] = dict(self.modes)
            out["commands_with_fault_flags"] = self.flagged_commands
            out["max_torque_setpoint_Nm"] = None if self.max_torque is None else per_axle(self.max_torque)
        if self.estimates:
            scored = self.scored_estimates
            out["estimate_flagged_share"] = self.flagged_estimates / scored if scored else None
            out["final_estimated_velocity_mps"] = self.final_velocity
        if self.link.count:
            out["link"] = self.link.result()
        return out


class _LinkHealth:
    """The bridge's `/diagnostics`: how many, in which link state, the last one's values."""

    def __init__(self) -> None:
        self.count = 0
        self.levels: dict[int, int] = {}
        self.last: Any = None

    def add(self, messages: Iterable[Any]) -> None:
        for message in messages:
            self.count += 1
            self.last = message
            if message.status:
                level = int(message.status[0].level)
                self.levels[level] = self.levels.get(level, 0) + 1

    def result(self) -> dict[str, Any]:
        from loco_bag.cdr import wire_types
        from loco_core.messages import diagnostic_level_names

        names = diagnostic_level_names(wire_types)
        return {
            "diagnostics": self.count,
            "states": {names.get(lv, str(lv)): self.levels[lv] for lv in sorted(self.levels)},
            "last": {kv.key: kv.value for kv in self.last.status[0].values} if self.last.status else {},
        }


class RunMetrics:
    """metrics.json of a run, fed its chunks in order (`update`), then `result()`."""

    def __init__(self, header: RunData):
        self.header = header
        self.steps = input_steps(header.scenario)
        self.periods = 0
        self.duration_s = 0.0
        self.truth: bool | None = None
        self.sim = _SimMetrics(header.params.geometry.r)
        self.estimators: dict[str, _EstimatorSection] = {}
        self.control: ControlMetrics | None = None
        self.measured = _MeasuredSection()

    def update(self, chunk: RunData, *, last: bool = False) -> None:
        """One chunk of the run; `last`: no chunk follows."""
        n = chunk.stamps_ns.size
        if n == 0:
            return
        time_s = chunk.time_s
        self.periods += n
        self.duration_s = float(time_s[-1] + self.header.scenario.dt)
        self.truth = bool(chunk.truth)
        if self.truth:
            self.sim.update(chunk.truth)
            for name, estimate in chunk.estimates.items():
                if name not in self.estimators:
                    self.estimators[name] = _EstimatorSection(self.steps)
                self.estimators[name].update(time_s, chunk.truth, estimate)
            if self.header.scenario.controller["kind"] != "none" and chunk.command:
                self.control = self.control or _control_metrics(chunk)
                _control_update(self.control, chunk, last)
        self.measured.update(chunk)

    def add_diagnostics(self, messages: Iterable[Any]) -> None:
        self.measured.link.add(messages)

    def result(self) -> dict[str, Any]:
        scenario = self.header.scenario
        metrics: dict[str, Any] = {
            "scenario": scenario.name,
            "duration_s": self.duration_s,
            "pcc_rate_hz": scenario.pcc_rate_hz,
            "periods": self.periods,
            "controller": scenario.controller["kind"],
            "truth": self.header.truth_source,
        }
        if self.truth:
            metrics["sim"] = self.sim.result()
            if self.estimators:
                metrics["estimator"] = {name: section.result() for name, section in self.estimators.items()}
            if self.control is not None:
                metrics["control"] = self.control.result()
        else:
            metrics["skipped"] = {name: f"no ground truth ({what})" for name, what in NEEDS_TRUTH.items()}
        metrics["measured"] = self.measured.result()
        if self.header.pcc is not None:
            metrics["pcc"] = {
                key: self.header.pcc.get(key)
                for key in (
                    "periods",
                    "deadline_misses",
                    "invalid_commands",
                    "stale_commands",
                    "fallback_periods",
                    "fallback_entries",
                    "latency_s",
                    "tick_overruns",
                    "skipped_ticks",
                    "mismatched_commands",
                )
            }
        return metrics


def compute_metrics(run: RunData) -> dict[str, Any]:
    """metrics.json of a whole run."""
    metrics = RunMetrics(run)
    metrics.update(run, last=True)
    metrics.add_diagnostics(run.diagnostics)
    return metrics.result()


def write_metrics(metrics: dict[str, Any], path: Path | str) -> None:
    Path(path).write_text(json.dumps(json_safe(metrics), indent=2) + "\n")


# ---------------------------------------------------------------- the figures' samples, a chunk at a time
_Group = str | tuple[str, str]
"""A RunData's group of arrays: "truth", "feedback", "command" or ("estimates", kind)."""
_Groups = dict[_Group, dict[str, np.ndarray]]


def _each(run: RunData, apply: Callable[[_Group, str, np.ndarray], Any]) -> dict[_Group, dict[str, Any]]:
    """apply(group, field name, array) over the run's truth, feedback, command and estimates."""
    groups: _Groups = {
        "truth": run.truth,
        "feedback": run.feedback,
        "command": run.command,
        **{("estimates", kind): e for kind, e in run.estimates.items()},
    }
    return {
        group: {name: apply(group, name, values) for name, values in arrays.items()} for group, arrays in groups.items()
    }


def _with_groups(header: RunData, stamps: np.ndarray, groups: _Groups) -> RunData:
    estimates = {key[1]: arrays for key, arrays in groups.items() if isinstance(key, tuple)}
    return RunData(
        scenario=header.scenario,
        params=header.params,
        stamps_ns=stamps,
        truth=groups.get("truth", {}),
        estimates=estimates,
        command=groups.get("command", {}),
        truth_source=header.truth_source,
        feedback=groups.get("feedback", {}),
        pcc=header.pcc,
    )


@dataclass(frozen=True)
class FigureSamples:
    """How much of a run its figures draw: a run of at most `whole` periods as it is, a longer one from an
    envelope of `envelope` points per line (Envelope) and a cloud of at most `whole` points (Strided)."""

    whole: int
    envelope: int


class Envelope:
    """The samples a run's figures are drawn from, built a chunk at a time: the run itself if it has at most
    `samples.whole` periods, else per field the minimum and the maximum of each of samples.envelope / 2 bins of
    periods (NaN ignored; a boolean field: all of the bin), the minimum at the bin's first stamp and the maximum
    at its last, which at a figure's width draws what the whole line draws."""

    def __init__(self, header: RunData, periods: int, samples: FigureSamples):
        self.header, self.periods = header, periods
        self.whole = periods <= samples.whole
        self.starts = np.linspace(0, periods, samples.envelope // 2, endpoint=False).astype(np.int64)
        self.ends = np.append(self.starts[1:], periods) - 1
        self.rows = 0
        self.stamps = np.zeros(periods if self.whole else 2 * self.starts.size, dtype=np.int64)
        self.groups: _Groups = {}

    def update(self, chunk: RunData) -> None:
        n = chunk.stamps_ns.size
        first, self.rows = self.rows, self.rows + n
        if self.rows > self.periods:
            raise _OutOfOrder(f"more than the {self.periods} periods the index counts")
        if self.whole:
            self.stamps[first : self.rows] = chunk.stamps_ns
            _each(chunk, lambda group, name, values: self._copy(group, name, values, first))
            return
        bins = np.arange(
            np.searchsorted(self.starts, first, side="right") - 1,
            np.searchsorted(self.starts, self.rows - 1, side="right"),
        )
        local = np.maximum(self.starts[bins] - first, 0)
        for which, rows in ((0, self.starts), (1, self.ends)):
            hit = (rows >= first) & (rows < self.rows)
            self.stamps[2 * np.flatnonzero(hit) + which] = chunk.stamps_ns[rows[hit] - first]
        _each(chunk, lambda group, name, values: self._reduce(group, name, values, bins, local))

    def _out(self, group: _Group, name: str, values: np.ndarray, rows: int) -> np.ndarray:
        arrays = self.groups.setdefault(group, {})
        if name not in arrays:
            dtype = bool if values.dtype == bool else (values.dtype if self.whole else float)
            fill = (False if self.whole else True) if values.dtype == bool else np.nan
            arrays[name] = np.full((rows,) + values.shape[1:], fill, dtype=dtype)
        return arrays[name]

    def _copy(self, group: _Group, name: str, values: np.ndarray, first: int) -> None:
        self._out(group, name, values, self.periods)[first : first + values.shape[0]] = values

    def _reduce(self, group: _Group, name: str, values: np.ndarray, bins: np.ndarray, local: np.ndarray) -> None:
        out = self._out(group, name, values, 2 * self.starts.size)
        if values.dtype == bool:
            part = np.logical_and.reduceat(values, local, axis=0)
            out[2 * bins] &= part
            out[2 * bins + 1] &= part
            return
        out[2 * bins] = np.fmin(out[2 * bins], np.fmin.reduceat(values, local, axis=0))
        out[2 * bins + 1] = np.fmax(out[2 * bins + 1], np.fmax.reduceat(values, local, axis=0))

    def result(self) -> RunData:
        return _with_groups(self.header, self.stamps, self.groups)


POINT_FIELDS = ("slip_ratio", "adhesion_coefficient")
"""What a cloud of operating points (Fig 5.8) draws of the truth and the estimates."""


class Strided:
    """Every k-th period of a run (k the smallest that leaves at most `max_points`), of POINT_FIELDS only,
    built a chunk at a time (for a run of more than max_points periods: a shorter one is drawn whole)."""

    def __init__(self, header: RunData, periods: int, max_points: int):
        self.header = header
        self.step = -(-periods // max_points)
        self.rows = 0
        self.stamps: list[np.ndarray] = []
        self.parts: list[_Groups] = []

    def update(self, chunk: RunData) -> None:
        n = chunk.stamps_ns.size
        take = slice((-self.rows) % self.step, n, self.step)
        self.rows += n
        self.stamps.append(chunk.stamps_ns[take].copy())  # a view would keep the chunk's stamps
        self.parts.append(
            {
                group: {name: values[take].copy() for name, values in arrays.items() if name in POINT_FIELDS}
                for group, arrays in _each(chunk, lambda g, n, v: v).items()
                if group == "truth" or isinstance(group, tuple)
            }
        )

    def result(self) -> RunData:
        groups = (
            {
                group: {name: np.concatenate([part[group][name] for part in self.parts]) for name in arrays}
                for group, arrays in self.parts[0].items()
            }
            if self.parts
            else {}
        )
        return _with_groups(self.header, np.concatenate(self.stamps) if self.stamps else np.empty(0, np.int64), groups)


@dataclass
class Analysis:
    """A bag's metrics.json and what its figures are drawn from."""

    metrics: dict[str, Any]
    run: RunData
    """The run's scenario, parameters and truth source (no periods)."""
    lines: RunData | None = None
    """Lines to draw: the run, or its envelope (Envelope); None without figures."""
    points: RunData | None = None
    """Operating points to draw (Strided), or None: those of `lines`."""

    @property
    def has_truth(self) -> bool:
        return self.run.truth_source is not None


def analyse(
    bag_path: Path | str,
    truth_path: Path | str | None = None,
    *,
    figures: FigureSamples | None = None,
    chunk_periods: int = CHUNK_PERIODS,
) -> Analysis:
    """metrics.json of a bag's run, read a chunk at a time; with `figures`, also the figures' samples."""
    try:
        return _analyse(RunStream(bag_path, truth_path, chunk_periods=chunk_periods), figures)
    except _OutOfOrder:
        run = load_run(bag_path, truth_path)
        lines, points = _figure_samples(run, run.stamps_ns.size, figures)
        for builder in (lines, points):
            if builder is not None:
                builder.update(run)
        return Analysis(compute_metrics(run), _header_of(run), _result(lines), _result(points))


def _figure_samples(
    header: RunData, periods: int, figures: FigureSamples | None
) -> tuple[Envelope | None, Strided | None]:
    if figures is None:
        return None, None
    return Envelope(header, periods, figures), (
        Strided(header, periods, figures.whole) if periods > figures.whole else None
    )


def _header_of(run: RunData) -> RunData:
    return RunData(
        scenario=run.scenario,
        params=run.params,
        stamps_ns=np.empty(0, dtype=np.int64),
        truth={},
        truth_source=run.truth_source,
        pcc=run.pcc,
    )


def _analyse(stream: RunStream, figures: FigureSamples | None) -> Analysis:
    header = stream.header()
    metrics = RunMetrics(header)
    lines, points = _figure_samples(header, stream.periods, figures)
    for chunk, last in _with_last(stream.chunks()):
        metrics.update(chunk, last=last)
        for builder in (lines, points):
            if builder is not None:
                builder.update(chunk)
    if stream.has_diagnostics:  # a bridge's link health (rosbags reads them; most bags have none)
        metrics.add_diagnostics(diagnostics(stream.bag_path))
    return Analysis(metrics.result(), header, _result(lines), _result(points))


def _result(builder: Envelope | Strided | None) -> RunData | None:
    return None if builder is None else builder.result()


def _with_last(items: Iterator[RunData]) -> Iterator[tuple[RunData, bool]]:
    """Each item, and whether it is the last."""
    previous = next(items, None)
    if previous is None:
        return
    for item in items:
        yield previous, False
        previous = item
    yield previous, True
