"""The offline loop's periods as a rosbag2, with the topics a graph run records, streamed as the loop runs.

`BagSink` is an OfflineLoop sink (loco_offline.closed_loop): it keeps the last CHUNK_PERIODS
periods' objects, then serialises each topic's messages of those periods at once
(loco_bag.cdr_columns: one structured array per topic, the same bytes as one serialisation
per message). A forked writer process puts them into the bag, in the order a graph's recorder
gets them, with one BagWriter.write_records per chunk, while the loop runs the next chunk: the
writing then does not add to the loop's time on a machine with a second core. So a run of any
length holds at most a chunk or two of periods in memory.
`write_recording` writes an in-memory Recording (the sweep's failed cases) through the same sink.
"""

from __future__ import annotations

import math
import multiprocessing
import signal
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from loco_core import messages as m
from loco_core.realtime import collector_paused
from loco_core.signals import Estimate, Measurements, TorqueCommand
from loco_bag.bag import BagError, BagWriter
from loco_bag.cdr import wire_types
from loco_bag.cdr_columns import RecordLayout, stamp_columns

CHUNK_PERIODS = 1000
"""Periods serialised together: large enough that the per-topic work is vectorised, small enough to be nothing in
memory."""

_TRUTH_INTS = ("adhesion_level", "sim_flags")
_COMMAND_INTS = (("detected_adhesion_level", "detected_level"), ("mode", "mode"), ("fault_flags", "fault_flags"))


def _floats(objects: Sequence[Any], name: str) -> np.ndarray:
    return np.array([getattr(o, name) for o in objects], dtype=float)


def _ints(objects: Sequence[Any], name: str) -> list[int]:
    return [int(getattr(o, name)) for o in objects]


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
        self._pending: list[tuple[Measurements, Any, Sequence[Estimate], TorqueCommand]] = []
        self._notches: list[tuple[int, int]] = []
        self._started = False
        self._bag: BagWriter | None = None
        self._writer = None
        self.count = 0

    def __enter__(self) -> "BagSink":
        if self.background:
            here, there = multiprocessing.Pipe()
            self._writer = multiprocessing.get_context("fork").Process(
                target=_writer_process, args=(self.path, there), name="loco-bag-writer", daemon=True
            )
            self._writer.start()
            there.close()
            self._pipe = here
        else:
            self._bag = BagWriter(self.path).__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            self._write_pending()
        if self._writer is None:
            self._bag.__exit__(*exc)
            self.count = self._bag.count
            return
        try:
            self._pipe.send(None)
            self.count = self._pipe.recv()
        except (EOFError, OSError):
            self.count = None
        finally:
            self._pipe.close()
            self._writer.join()
        if (self._writer.exitcode != 0 or self.count is None) and exc[0] is None:
            raise BagError(f"{self.path}: the bag writer process failed (exit {self._writer.exitcode})")

    def _put(self, payload: dict) -> None:
        if self._writer is None:
            _write_payload(self._bag, payload)
            return
        try:
            self._pipe.send(payload)
        except OSError:
            raise BagError(f"{self.path}: the bag writer process died (exit {self._writer.exitcode})") from None

    # ------------------------------------------------------------------ the loop's sink protocol
    def on_start(self, scenario, params, estimator_names: Sequence[str]) -> None:
        t = wire_types
        noise, g = scenario.noise, params.environment.g
        self.g = g
        self.radar_variance = noise.radar_speed_mps**2
        self.topics = [("estimate" if i == 0 else f"estimate/{name}", name) for i, name in enumerate(estimator_names)]
        sample = Measurements(stamp_ns=0, motor_velocity=np.zeros(4), motor_torque=np.zeros(4))
        self.layouts = {
            "motor_feedback": RecordLayout.of(m.motor_feedback_msg(t, sample)),
            "radar/ground_speed": RecordLayout.of(m.radar_msg(t, 0.0, 0, 0.0)),
            "imu": RecordLayout.of(
                m.imu_msg(t, sample, g, noise.pitch_rad**2, noise.pitch_rate_radps**2, noise.acceleration_mps2**2)
            ),
            "torque_command": RecordLayout.of(m.torque_command_msg(t, TorqueCommand(stamp_ns=0))),
            "sim/ground_truth": RecordLayout.of(m.ground_truth_msg(t, _Zero())),
        }
        for topic, name in self.topics:
            self.layouts[topic] = RecordLayout.of(m.estimate_msg(t, Estimate(stamp_ns=0), name))

    def on_notch(self, stamp_ns: int, notch: int) -> None:
        self._notches.append((stamp_ns, notch))

    def on_period(
        self, measurement: Measurements, truth: Any, estimates: Sequence[Estimate], command: TorqueCommand
    ) -> None:
        self._pending.append((measurement, truth, estimates, command))
        if len(self._pending) >= self.chunk_periods:
            self._write_pending()

    def on_finish(self, pcc: dict[str, Any]) -> None:
        self._write_pending()

    # ------------------------------------------------------------------ serialisation
    def _write_pending(self) -> None:
        pending, self._pending = self._pending, []
        notches, self._notches = self._notches, []
        if not pending and not notches:
            return
        payload: dict[str, Any] = {"notches": notches, "stamps": [], "blobs": {}, "radar": ()}
        if not self._started:
            payload["scenario"] = (pending[0][0].stamp_ns if pending else notches[0][0], self.scenario_text)
            self._started = True
        if pending:
            meas = [p[0] for p in pending]
            stamps = np.array([x.stamp_ns for x in meas], dtype=np.int64)
            payload["stamps"] = stamps.tolist()
            payload["radar"] = [k for k, x in enumerate(meas) if x.radar_stamp_ns == x.stamp_ns]
            payload["blobs"] = self._blobs(pending, meas, stamps)
            payload["order"] = [topic for topic, _ in self.topics] + ["torque_command", "sim/ground_truth"]
        self._put(payload)

    def _blobs(self, pending, meas: list[Measurements], stamps: np.ndarray) -> dict[str, tuple[bytes, int]]:
        """Per topic, (the CDR bytes of its messages in these periods back to back, one message's size), the
        bytes the message builders of loco_core.messages and one serialisation each would give."""
        n, L = len(pending), self.layouts
        columns: dict[str, tuple[int, dict[str, Any]]] = {}
        columns["motor_feedback"] = (
            n,
            {
                **stamp_columns(stamps),
                "velocity": _floats(meas, "motor_velocity"),
                "effort": _floats(meas, "motor_torque"),
            },
        )
        radar = [x for x in meas if x.radar_stamp_ns == x.stamp_ns]
        valid = [math.isfinite(x.radar_speed) for x in radar]
        covariance = np.zeros((len(radar), 36))
        covariance[:, 0] = [self.radar_variance if v else m.RADAR_INVALID_VARIANCE for v in valid]
        columns["radar/ground_speed"] = (
            len(radar),
            {
                **stamp_columns([x.stamp_ns for x in radar]),
                "twist.twist.linear.x": [float(x.radar_speed) if v else 0.0 for x, v in zip(radar, valid)],
                "twist.covariance": covariance,
            },
        )
        wire = np.array([m.imu_wire(x.pitch, x.pitch_rate, x.acceleration, self.g) for x in meas], dtype=float)
        columns["imu"] = (
            n,
            {
                **stamp_columns(stamps),
                "orientation.y": wire[:, 0],
                "orientation.w": wire[:, 1],
                "angular_velocity.y": wire[:, 2],
                "linear_acceleration.x": wire[:, 3],
                "linear_acceleration.z": wire[:, 4],
            },
        )
        for i, (topic, _) in enumerate(self.topics):
            est = [p[2][i] for p in pending]
            columns[topic] = (
                n,
                {
                    **stamp_columns([e.stamp_ns for e in est]),
                    "status": _ints(est, "status"),
                    **{name: _floats(est, name) for name in m.ESTIMATE_SCALARS + m.ESTIMATE_AXLES},
                },
            )
        cmd = [p[3] for p in pending]
        columns["torque_command"] = (
            n,
            {
                **stamp_columns([c.stamp_ns for c in cmd]),
                "torque_setpoint": _floats(cmd, "torque_setpoint"),
                "reaction_torque": _floats(cmd, "reaction_torque"),
                "slip_ratio_reference": _floats(cmd, "slip_ratio_reference"),
                **{field: _ints(cmd, attr) for field, attr in _COMMAND_INTS},
            },
        )
        truth = [p[1] for p in pending]
        columns["sim/ground_truth"] = (
            n,
            {
                **stamp_columns([x.stamp_ns for x in truth]),
                **{name: _ints(truth, name) for name in _TRUTH_INTS},
                **{name: _floats(truth, name) for name in m.TRUTH_SCALARS + m.TRUTH_AXLES},
            },
        )
        return {
            topic: (L[topic].encode(count, values).tobytes(), L[topic].size)
            for topic, (count, values) in columns.items()
        }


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


def _channel_ids(bag: BagWriter, names: list[str], topics: np.ndarray) -> np.ndarray:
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


def _writer_process(path: Path, pipe) -> None:
    """The forked writer: payloads from the pipe into the bag until None, then the message count back.

    It ignores SIGINT: on Ctrl-C the loop's process stops the run and closes the pipe, and the bag is closed.
    It makes no reference cycles, so the cyclic collector stays off (it would only rescan the fork's heap)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with collector_paused(), BagWriter(path) as bag:
        while (payload := pipe.recv()) is not None:
            _write_payload(bag, payload)
    pipe.send(bag.count)
    pipe.close()


class _Zero:
    """An all-zero SimTruth stand-in (only the layout of its message is used)."""

    stamp_ns = 0
    adhesion_level = 0
    sim_flags = 0

    def __getattr__(self, name: str):
        return np.zeros(4) if name in m.TRUTH_AXLES else 0.0


def write_recording(recording, path: Path | str, scenario_text: str) -> int:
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
    return sink.count
