"""The offline loop's periods as a rosbag2, with the topics a graph run records, streamed as the loop runs.

`BagSink` is an OfflineLoop sink (loco_offline.closed_loop). Each period's values go straight
into the columns of the current chunk (`_ChunkColumns`: a few numpy arrays per topic, rows of
CHUNK_PERIODS periods), so the loop keeps no objects and gathers nothing. A full chunk goes to
a writer process, forked when the loop starts: the two chunks' columns sit in memory the two
processes share, so handing one over is a short pipe message, and the loop fills the other
while the writer serialises the first (loco_bag.cdr_columns: one structured array per topic,
the same bytes as one serialisation per message) and puts it into the bag with one
BagWriter.write_records, in the order a graph's recorder gets the messages. On a machine with a
second core the bag then costs the loop almost nothing, and a run of any length holds two
chunks of periods in memory.
`write_recording` writes an in-memory Recording (the sweep's failed cases) through the same sink.
"""

from __future__ import annotations

import math
import mmap
import multiprocessing
import operator
import signal
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence, cast

import numpy as np

from loco_core import messages as m
from loco_core.realtime import collector_paused
from loco_core.signals import Estimate, Measurements, TorqueCommand
from loco_bag.bag import BagError, BagWriter
from loco_bag.cdr import wire_types
from loco_bag.cdr_columns import RecordLayout, stamp_columns

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

    from numpy.typing import NDArray

    from loco_core.params import LocoParameters
    from loco_core.scenario import Scenario
    from loco_offline.closed_loop import Recording

CHUNK_PERIODS = 1000
"""Periods per chunk: large enough that the per-topic work is vectorised, small enough to be nothing in memory."""

_MEASURED_AXLES = operator.attrgetter("motor_velocity", "motor_torque")
_MEASURED_SCALARS = operator.attrgetter("radar_speed", "acceleration", "pitch", "pitch_rate")
_MEASURED_INTS = operator.attrgetter("stamp_ns", "radar_stamp_ns")
_ESTIMATE_AXLES = operator.attrgetter(*m.ESTIMATE_AXLES)
_ESTIMATE_SCALARS = operator.attrgetter(*m.ESTIMATE_SCALARS)
_ESTIMATE_INTS = operator.attrgetter("stamp_ns", "status")
_COMMAND_SCALARS = operator.attrgetter("reaction_torque", "slip_ratio_reference")
_COMMAND_INT_FIELDS = ("detected_adhesion_level", "mode", "fault_flags")
_COMMAND_INTS = operator.attrgetter("stamp_ns", "detected_level", "mode", "fault_flags")
_TRUTH_AXLES = operator.attrgetter(*m.TRUTH_AXLES)
_TRUTH_SCALARS = operator.attrgetter(*m.TRUTH_SCALARS)
_TRUTH_INT_FIELDS = ("adhesion_level", "sim_flags")
_TRUTH_INTS = operator.attrgetter("stamp_ns", *_TRUTH_INT_FIELDS)
_IMU_WIRE_FIELDS = (
    "orientation.y",
    "orientation.w",
    "angular_velocity.y",
    "linear_acceleration.x",
    "linear_acceleration.z",
)
"""The Imu fields of loco_core.messages.imu_wire's values, in its order."""


class _ChunkColumns:
    """One chunk of periods, column-wise: per topic an array of per-axle values, one of scalars and one of
    integers (the stamp first), a row per period; estimates per estimator. `memory`: a buffer to lay them
    in (shared with the writer process), else their own."""

    measured_axles: np.ndarray
    measured_scalars: np.ndarray
    measured_ints: np.ndarray
    estimate_axles: np.ndarray
    estimate_scalars: np.ndarray
    estimate_ints: np.ndarray
    command_axles: np.ndarray
    command_scalars: np.ndarray
    command_ints: np.ndarray
    truth_axles: np.ndarray
    truth_scalars: np.ndarray
    truth_ints: np.ndarray
    SHAPES: dict[str, tuple[tuple[int, ...], Any]] = {
        "measured_axles": ((2, 4), np.float64),
        "measured_scalars": ((4,), np.float64),
        "measured_ints": ((2,), np.int64),
        "estimate_axles": ((len(m.ESTIMATE_AXLES), 4), np.float64),
        "estimate_scalars": ((len(m.ESTIMATE_SCALARS),), np.float64),
        "estimate_ints": ((2,), np.int64),
        "command_axles": ((4,), np.float64),
        "command_scalars": ((2,), np.float64),
        "command_ints": ((4,), np.int64),
        "truth_axles": ((len(m.TRUTH_AXLES), 4), np.float64),
        "truth_scalars": ((len(m.TRUTH_SCALARS),), np.float64),
        "truth_ints": ((3,), np.int64),
    }

    def __init__(self, periods: int, estimators: int, memory: Any = None):
        self.periods = periods
        offset = 0
        for name, shape, dtype in self._arrays(periods, estimators):
            count = math.prod(shape)
            if memory is None:
                array = np.zeros(shape, dtype=dtype)
            else:
                array = np.frombuffer(memory, dtype=dtype, count=count, offset=offset).reshape(shape)
            offset += count * 8
            setattr(self, name, array)

    @classmethod
    def _arrays(cls, periods: int, estimators: int) -> list[tuple[str, tuple[int, ...], Any]]:
        """(name, whole shape, dtype) of each array (8-byte items), in their order in the buffer."""
        return [
            (name, ((estimators, periods) if name.startswith("estimate") else (periods,)) + shape, dtype)
            for name, (shape, dtype) in cls.SHAPES.items()
        ]

    @classmethod
    def nbytes(cls, periods: int, estimators: int) -> int:
        return sum(math.prod(shape) * 8 for _, shape, _ in cls._arrays(periods, estimators))

    def put(
        self, k: int, measurement: Measurements, truth: Any, estimates: Sequence[Estimate], command: TorqueCommand
    ) -> None:
        """Period `k`'s values into row k."""
        self.measured_axles[k] = _MEASURED_AXLES(measurement)
        self.measured_scalars[k] = _MEASURED_SCALARS(measurement)
        self.measured_ints[k] = _MEASURED_INTS(measurement)
        for i, estimate in enumerate(estimates):
            self.estimate_axles[i, k] = _ESTIMATE_AXLES(estimate)
            self.estimate_scalars[i, k] = _ESTIMATE_SCALARS(estimate)
            self.estimate_ints[i, k] = _ESTIMATE_INTS(estimate)
        self.command_axles[k] = command.torque_setpoint
        self.command_scalars[k] = _COMMAND_SCALARS(command)
        self.command_ints[k] = _COMMAND_INTS(command)
        self.truth_axles[k] = _TRUTH_AXLES(truth)
        self.truth_scalars[k] = _TRUTH_SCALARS(truth)
        self.truth_ints[k] = _TRUTH_INTS(truth)


class _Topics:
    """What the writer needs besides the columns: the topics' constant fields (noise variances, g) and the
    estimate topics, and from them each topic's record layout."""

    def __init__(self, scenario: Any, params: Any, estimator_names: Sequence[str]):
        noise = scenario.noise
        self.g = params.environment.g
        self.radar_variance = noise.radar_speed_mps**2
        self.imu_variances = (noise.pitch_rad**2, noise.pitch_rate_radps**2, noise.acceleration_mps2**2)
        names = list(estimator_names)
        self.estimates = [("estimate" if i == 0 else f"estimate/{name}", name) for i, name in enumerate(names)]

    def layouts(self) -> dict[str, RecordLayout]:
        t = wire_types
        sample = Measurements(stamp_ns=0, motor_velocity=np.zeros(4), motor_torque=np.zeros(4))
        layouts = {
            "motor_feedback": RecordLayout.of(m.motor_feedback_msg(t, sample)),
            "radar/ground_speed": RecordLayout.of(m.radar_msg(t, 0.0, 0, 0.0)),
            "imu": RecordLayout.of(m.imu_msg(t, sample, self.g, *self.imu_variances)),
            "torque_command": RecordLayout.of(m.torque_command_msg(t, TorqueCommand(stamp_ns=0))),
            "sim/ground_truth": RecordLayout.of(m.ground_truth_msg(t, _Zero())),
        }
        for topic, name in self.estimates:
            layouts[topic] = RecordLayout.of(m.estimate_msg(t, Estimate(stamp_ns=0), name))
        return layouts

    def blobs(
        self, layouts: dict[str, RecordLayout], c: _ChunkColumns, n: int, radar: np.ndarray
    ) -> dict[str, tuple[bytes, int]]:
        """Per topic, (the CDR bytes of the chunk's first n periods' messages back to back, one message's size):
        the bytes the message builders of loco_core.messages and one serialisation each would give. `radar`:
        per period, whether it carries a new radar sample."""
        stamps = c.measured_ints[:n, 0]
        scalars = c.measured_scalars[:n]
        columns: dict[str, tuple[int, dict[str, Any]]] = {
            "motor_feedback": (
                n,
                {**stamp_columns(stamps), "velocity": c.measured_axles[:n, 0], "effort": c.measured_axles[:n, 1]},
            )
        }
        speed = scalars[radar, 0]
        valid = np.isfinite(speed)
        covariance = np.zeros((speed.size, 36))
        covariance[:, 0] = np.where(valid, self.radar_variance, m.RADAR_INVALID_VARIANCE)
        columns["radar/ground_speed"] = (
            speed.size,
            {
                **stamp_columns(stamps[radar]),
                "twist.twist.linear.x": np.where(valid, speed, 0.0),
                "twist.covariance": covariance,
            },
        )
        g = self.g
        wire = np.array([m.imu_wire(pitch, rate, acceleration, g) for _, acceleration, pitch, rate in scalars.tolist()])
        columns["imu"] = (n, {**stamp_columns(stamps), **{name: wire[:, i] for i, name in enumerate(_IMU_WIRE_FIELDS)}})
        for i, (topic, _) in enumerate(self.estimates):
            columns[topic] = (
                n,
                {
                    **stamp_columns(c.estimate_ints[i, :n, 0]),
                    "status": c.estimate_ints[i, :n, 1],
                    **{name: c.estimate_scalars[i, :n, j] for j, name in enumerate(m.ESTIMATE_SCALARS)},
                    **{name: c.estimate_axles[i, :n, j] for j, name in enumerate(m.ESTIMATE_AXLES)},
                },
            )
        columns["torque_command"] = (
            n,
            {
                **stamp_columns(c.command_ints[:n, 0]),
                "torque_setpoint": c.command_axles[:n],
                "reaction_torque": c.command_scalars[:n, 0],
                "slip_ratio_reference": c.command_scalars[:n, 1],
                **{name: c.command_ints[:n, 1 + j] for j, name in enumerate(_COMMAND_INT_FIELDS)},
            },
        )
        columns["sim/ground_truth"] = (
            n,
            {
                **stamp_columns(c.truth_ints[:n, 0]),
                **{name: c.truth_ints[:n, 1 + j] for j, name in enumerate(_TRUTH_INT_FIELDS)},
                **{name: c.truth_scalars[:n, j] for j, name in enumerate(m.TRUTH_SCALARS)},
                **{name: c.truth_axles[:n, j] for j, name in enumerate(m.TRUTH_AXLES)},
            },
        )
        return {
            topic: (layouts[topic].encode(count, values).tobytes(), layouts[topic].size)
            for topic, (count, values) in columns.items()
        }

    def payload(
        self,
        layouts: dict[str, RecordLayout],
        c: _ChunkColumns,
        n: int,
        notches: list[tuple[int, int]],
        head: tuple[int, str] | None,
    ) -> dict[str, Any]:
        """The chunk as _write_payload takes it."""
        payload: dict[str, Any] = {"notches": notches, "stamps": [], "blobs": {}, "radar": ()}
        if head is not None:
            payload["scenario"] = head
        if n:
            stamps = c.measured_ints[:n, 0]
            radar = c.measured_ints[:n, 1] == stamps
            payload["stamps"] = stamps
            payload["radar"] = np.flatnonzero(radar)
            payload["blobs"] = self.blobs(layouts, c, n, radar)
            payload["order"] = [topic for topic, _ in self.estimates] + ["torque_command", "sim/ground_truth"]
        return payload


class BagSink:
    """Streams an OfflineLoop's periods into the bag at `path`; use as a context manager around the run."""

    def __init__(
        self, path: Path | str, scenario_text: str, *, chunk_periods: int = CHUNK_PERIODS, background: bool = True
    ):
        """`background`: write in a forked process (where the platform forks); else in this one."""
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: already exists (choose a new --out directory)")
        self.scenario_text = scenario_text
        self.chunk_periods = chunk_periods
        self.background = (
            background
            and "fork" in multiprocessing.get_all_start_methods()
            and not multiprocessing.current_process().daemon
        )  # a daemon may not fork
        self._chunks: list[_ChunkColumns] = []
        self._filling = 0
        self._k = 0
        self._busy = [False, False]
        self._notches: list[tuple[int, int]] = []
        self._started = False
        self._bag: BagWriter | None = None
        self._writer: Any = None
        self.count: int | None = 0

    def __enter__(self) -> "BagSink":
        return self  # the writer starts with the loop (on_start), when the columns' sizes are known

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            if not self._chunks:  # the loop never started: an empty bag
                self._bag = BagWriter(self.path).__enter__()
            self._hand_over()
        if self._writer is None:
            if self._bag is not None:
                self._bag.__exit__(*exc)
                self.count = self._bag.count
            return
        try:
            self._pipe.send(None)
            while isinstance(reply := self._pipe.recv(), int):  # the chunks' acknowledgements, then the count
                pass
            self.count = reply[1]
        except (EOFError, OSError):
            self.count = None
        finally:
            self._pipe.close()
            self._writer.join()
        if (self._writer.exitcode != 0 or self.count is None) and exc[0] is None:
            raise BagError(f"{self.path}: the bag writer process failed (exit {self._writer.exitcode})")

    # ------------------------------------------------------------------ the loop's sink protocol
    def on_start(self, scenario: Scenario, params: LocoParameters, estimator_names: Sequence[str]) -> None:
        self.topics = _Topics(scenario, params, estimator_names)
        n, estimators = self.chunk_periods, len(estimator_names)
        if not self.background:
            self._chunks = [_ChunkColumns(n, estimators)]
            self._layouts = self.topics.layouts()
            self._bag = BagWriter(self.path).__enter__()
            return
        memory = [mmap.mmap(-1, _ChunkColumns.nbytes(n, estimators)) for _ in range(2)]  # shared across the fork
        self._chunks = [_ChunkColumns(n, estimators, buffer) for buffer in memory]
        here, there = multiprocessing.Pipe()
        self._writer = multiprocessing.get_context("fork").Process(
            target=_writer_process, args=(self.path, there, self._chunks, self.topics), name="loco-bag-writer"
        )
        self._writer.daemon = True
        self._writer.start()
        there.close()
        self._pipe = here

    def on_notch(self, stamp_ns: int, notch: int) -> None:
        self._notches.append((stamp_ns, notch))

    def on_period(
        self, measurement: Measurements, truth: Any, estimates: Sequence[Estimate], command: TorqueCommand
    ) -> None:
        self._chunks[self._filling].put(self._k, measurement, truth, estimates, command)
        self._k += 1
        if self._k >= self.chunk_periods:
            self._hand_over()

    def on_finish(self, pcc: dict[str, Any]) -> None:
        self._hand_over()

    def _hand_over(self) -> None:
        """The filled rows and the notches since the last chunk to the writer; then fill the other chunk."""
        n, notches, chunk = self._k, self._notches, self._chunks[self._filling]
        if not n and not notches:
            return
        self._k, self._notches = 0, []
        head = None
        if not self._started:
            head = (int(chunk.measured_ints[0, 0]) if n else notches[0][0], self.scenario_text)
            self._started = True
        if self._writer is None:
            _write_payload(cast(BagWriter, self._bag), self.topics.payload(self._layouts, chunk, n, notches, head))
            return
        try:
            self._pipe.send((self._filling, n, notches, head))
            self._busy[self._filling] = True
            self._filling ^= 1
            while self._busy[self._filling]:  # the writer is still on the other chunk
                self._busy[self._pipe.recv()] = False
        except (EOFError, OSError):
            raise BagError(f"{self.path}: the bag writer process died (exit {self._writer.exitcode})") from None


def _write_payload(bag: BagWriter, payload: dict[str, Any]) -> None:
    """One chunk of periods into the bag: per period motor_feedback, radar (when new), imu, the estimates,
    torque_command, sim/ground_truth, each notch before the first period at or after its stamp.

    All messages of the chunk go in with one write_records: their channels, log times and places in
    one payload buffer (the topics' blobs, then the notches' CDR) laid out with numpy."""
    if "scenario" in payload:
        stamp, text = payload["scenario"]
        bag.write("scenario", stamp, wire_types("std_msgs/msg/String")(data=text))
    stamps = np.asarray(payload["stamps"], dtype=np.int64)
    periods = _PeriodMessages(payload, stamps)
    notches = payload["notches"]
    notch_data = [bag.serialize("notch", m.notch_msg(wire_types, stamp, notch)) for stamp, notch in notches]
    notch_sizes = np.array([len(d) for d in notch_data], dtype=np.int64)
    notch_offsets = sum(periods.payload_bytes) + np.cumsum(notch_sizes) - notch_sizes
    due = np.searchsorted(stamps, [stamp for stamp, _ in notches], side="left")  # the first period at/after each
    at = np.append(periods.first_message, periods.topics.size)[due]
    topics = np.insert(periods.topics, at, len(periods.names))
    channels = _channel_ids(bag, [*periods.names, "notch"], topics)
    log_ns = np.insert(periods.log_ns, at, [stamp for stamp, _ in notches])
    offsets = np.insert(periods.offsets, at, notch_offsets)
    sizes = np.insert(periods.sizes, at, notch_sizes)
    bag.write_records(channels, log_ns, b"".join(periods.blobs + notch_data), offsets, sizes)


def _channel_ids(bag: BagWriter, names: list[str], topics: NDArray[np.intp]) -> np.ndarray:
    """The bag's channel of each message (`topics`: indices into `names`), a new topic declared at its first message."""
    present, first = np.unique(topics, return_index=True)
    ids = np.zeros(len(names), dtype=np.int64)
    for topic in present[np.argsort(first)]:
        ids[topic] = bag.channel_id(names[topic])
    return ids[topics]


class _PeriodMessages:
    """The periods' messages in bag order: topic (an index into `names`), log time, place in the joined
    `blobs`; and each period's first message."""

    def __init__(self, payload: dict[str, Any], stamps: np.ndarray):
        blobs: dict[str, tuple[bytes, int]] = payload["blobs"]
        n = stamps.size
        self.names = ["motor_feedback", "radar/ground_speed", "imu", *payload.get("order", ())] if n else []
        present = np.ones((n, len(self.names)), dtype=bool)
        row = np.repeat(np.arange(n)[:, None], len(self.names), axis=1)
        if n:
            radar = np.zeros(n, dtype=bool)
            radar[np.asarray(payload["radar"], dtype=np.int64)] = True
            present[:, 1] = radar
            row[:, 1] = np.cumsum(radar) - 1  # the radar blob holds only the new samples
        self.blobs = [blobs[name][0] for name in self.names]
        self.payload_bytes = [len(blob) for blob in self.blobs]
        size = np.array([blobs[name][1] for name in self.names], dtype=np.int64)
        base = np.cumsum(self.payload_bytes, dtype=np.int64) - self.payload_bytes
        self.topics = np.broadcast_to(np.arange(len(self.names)), present.shape)[present]
        self.log_ns = np.broadcast_to(stamps[:, None], present.shape)[present]
        self.offsets = (base + row * size)[present]
        self.sizes = np.broadcast_to(size, present.shape)[present]
        self.first_message = np.cumsum(present.sum(axis=1)) - present.sum(axis=1)


def _writer_process(path: Path, pipe: Connection, chunks: list[_ChunkColumns], topics: _Topics) -> None:
    """The forked writer: each chunk named on the pipe into the bag, acknowledged with its index, until None;
    then ("count", the message count).

    It ignores SIGINT: on Ctrl-C the loop's process stops the run and closes the pipe, and the bag is closed.
    It makes no reference cycles, so the cyclic collector stays off (it would only rescan the fork's heap)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with collector_paused(), BagWriter(path) as bag:
        layouts = topics.layouts()
        while (message := pipe.recv()) is not None:
            index, n, notches, head = message
            _write_payload(bag, topics.payload(layouts, chunks[index], n, notches, head))
            pipe.send(index)
    pipe.send(("count", bag.count))
    pipe.close()


class _Zero:
    """An all-zero SimTruth stand-in (only the layout of its message is used)."""

    stamp_ns = 0
    adhesion_level = 0
    sim_flags = 0

    def __getattr__(self, name: str) -> np.ndarray | float:
        return np.zeros(4) if name in m.TRUTH_AXLES else 0.0


def write_recording(recording: Recording, path: Path | str, scenario_text: str) -> int:
    """Write an in-memory Recording (loco_offline.closed_loop) as a bag; returns the message count."""
    with BagSink(path, scenario_text, background=False) as sink:  # nothing to overlap with
        sink.on_start(recording.scenario, recording.params, list(recording.estimates))
        notches = iter(recording.notches)
        pending = next(notches, None)
        names = list(recording.estimates)
        for k, meas in enumerate(recording.measurements):
            while pending is not None and pending[0] <= meas.stamp_ns:
                sink.on_notch(*pending)
                pending = next(notches, None)
            sink.on_period(
                meas, recording.truths[k], [recording.estimates[name][k] for name in names], recording.commands[k]
            )
        while pending is not None:
            sink.on_notch(*pending)
            pending = next(notches, None)
        sink.on_finish(recording.pcc)
    return cast(int, sink.count)  # set by __exit__ (never None when writing in this process)
