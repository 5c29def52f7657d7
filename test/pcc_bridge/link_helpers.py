"""Helpers of the PCC-link tests: a fake PCC on loopback, sensor frames, a clock the test moves."""

from __future__ import annotations

import socket
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from loco_core.signals import Measurements
import loco_trdp as c

PERIOD_NS = 1_000_000
RADAR_EVERY = 10


class FakeClock:
    """perf_counter_ns stand-in: time moves only when the test says so."""

    def __init__(self, start_ns: int = 5_000_000_000):
        self.now = start_ns

    def __call__(self) -> int:
        return self.now

    def advance(self, ns: int) -> None:
        self.now += ns


def measurements(k: int, *, stamp_ns: int | None = None) -> Measurements:
    """Sample k of a plausible stream (radar every RADAR_EVERY samples), stamps k periods apart."""
    stamp = k * PERIOD_NS if stamp_ns is None else stamp_ns
    radar_k = k - k % RADAR_EVERY
    return Measurements(
        stamp_ns=stamp,
        motor_velocity=np.array([100.0, 100.5, 101.0, 101.5]) + k,
        motor_torque=np.array([3000.0, 3001.0, 3002.0, 3003.0]) - k,
        radar_speed=8.0 + 0.01 * radar_k,
        radar_stamp_ns=stamp - (k - radar_k) * PERIOD_NS,
        acceleration=0.2,
        pitch=0.0175,
        pitch_rate=1e-4,
    )


def sensor_dataset(k: int, *, notch: int | None = 8, flags: int = 0, stamp_ns: int | None = None) -> bytes:
    return c.encode_sensor_frame(
        c.sensor_frame_from_measurements(
            measurements(k, stamp_ns=stamp_ns), sample_index=k, notch=notch, pcc_flags=flags
        )
    )


def telegram(k: int, seq: int | None = None, **kwargs) -> bytes:
    """Sample k's telegram with sequence counter `seq` (default k)."""
    return c.encode_telegram(
        sensor_dataset(k, **kwargs), sequence_counter=k if seq is None else seq, com_id=c.SENSOR_FRAME_COM_ID
    )


def corrupt_fcs(data: bytes) -> bytes:
    out = bytearray(data)
    out[4] ^= 0x01  # protocolVersion byte: covered by the FCS
    return bytes(out)


def with_com_id(data: bytes, com_id: int) -> bytes:
    out = bytearray(data)
    struct.pack_into(">I", out, 8, com_id)
    struct.pack_into("<I", out, 36, zlib.crc32(bytes(out[:36])))
    return bytes(out)


@dataclass
class FakePcc:
    """The PCC side of a loopback link: sends raw datagrams, collects the bridge's command telegrams."""

    sock: socket.socket = field(default_factory=lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
    receiver: c.TelegramReceiver = field(default_factory=lambda: c.TelegramReceiver(c.TORQUE_COMMAND_COM_ID))

    def __post_init__(self) -> None:
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def send(self, data: bytes, port: int) -> None:
        self.sock.sendto(data, ("127.0.0.1", port))

    def commands(self, timeout_s: float = 0.2) -> list[c.TorqueCommandFrame]:
        """Every command telegram that arrives within timeout_s of the previous one."""
        out = []
        self.sock.settimeout(timeout_s)
        try:
            while True:
                frame = self.receiver.receive(self.sock.recv(4096))
                if frame is not None:
                    out.append(frame)
        except socket.timeout:
            pass
        return out

    def close(self) -> None:
        self.sock.close()
