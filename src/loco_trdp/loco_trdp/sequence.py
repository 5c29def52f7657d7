"""PD publisher and subscriber rules: the sender's sequence counter, the receiver's checks and counters."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Generic, Iterable, TypeVar

from loco_trdp.datasets import DATASET_DECODERS
from loco_trdp.telegram import (
    DEFAULT_TIMEOUT_NS,
    MSG_PD,
    SEQUENCE_MODULUS,
    CodecError,
    ComIdError,
    FcsError,
    PdHeader,
    decode_telegram,
    encode_telegram,
)


class TelegramSender:
    """Telegrams of one comId with the publisher's sequence counter: start, +1 each, wraps at 2**32."""

    def __init__(self, com_id: int, *, start: int = 0) -> None:
        self.com_id = com_id
        self._next = start % SEQUENCE_MODULUS

    @property
    def next_sequence_counter(self) -> int:
        return self._next

    def encode(self, dataset: bytes) -> bytes:
        telegram = encode_telegram(dataset, sequence_counter=self._next, com_id=self.com_id)
        self._next = (self._next + 1) % SEQUENCE_MODULUS
        return telegram


@dataclass(frozen=True, slots=True)
class ReceiverCounters:
    """Totals since the receiver was made. received = accepted + every rejection counter;
    lost counts skipped sequence counters (a late telegram that arrives after its gap was
    counted stays counted in lost and adds to out_of_order)."""

    received: int = 0  # datagrams handed to receive()
    accepted: int = 0  # datasets returned
    bad_fcs: int = 0  # header FCS mismatch
    format_errors: int = 0  # too short, protocolVersion, msgType, lengths, dataset size
    wrong_com_id: int = 0  # well-formed, another comId
    duplicates: int = 0  # same sequence counter as the last accepted one
    out_of_order: int = 0  # sequence counter older than the last accepted one
    lost: int = 0  # sequence counters skipped between accepted telegrams
    resyncs: int = 0  # accepted out of sequence: publisher restart (counter 0) or after a timeout


T = TypeVar("T")
_HALF = SEQUENCE_MODULUS // 2


class TelegramReceiver(Generic[T]):
    """Checks datagrams of one comId, returns their decoded datasets (or None) and counts.

    Sequence rule (serial-number arithmetic, RFC 1982, modulo 2**32): with d = seq - last,
    d == 1 is the next telegram, 0 < d < 2**31 a gap (d - 1 lost), d == 0 a duplicate and
    d >= 2**31 an old telegram; duplicates and old ones are dropped. The first telegram is
    accepted whatever its counter. A publisher restart is accepted at once when it starts
    from 0 (as TCNopen; 0 directly after 0xFFFFFFFF is the normal wrap); from any other
    counter it is accepted once no telegram was accepted for timeout_ns (this needs now_ns).
    """

    def __init__(
        self,
        com_id: int,
        *,
        decode: Callable[[bytes], T] | None = None,
        timeout_ns: int = DEFAULT_TIMEOUT_NS,
        msg_types: Iterable[int] = (MSG_PD,),
    ) -> None:
        if decode is None:
            if com_id not in DATASET_DECODERS:
                raise ValueError(f"no dataset layout for comId 0x{com_id:08x}: pass decode=")
            decode = DATASET_DECODERS[com_id]
        self.com_id, self.timeout_ns = com_id, timeout_ns
        self._decode, self._msg_types = decode, tuple(msg_types)
        self._counts = {name: 0 for name in ReceiverCounters.__dataclass_fields__}
        self.last_header: PdHeader | None = None
        self.last_error: str | None = None
        self._last_accepted_ns: int | None = None

    @property
    def counters(self) -> ReceiverCounters:
        return ReceiverCounters(**self._counts)

    def reset(self) -> None:
        """Forget the sequence state (the next telegram is accepted as a first one); counters stay."""
        self.last_header = None
        self._last_accepted_ns = None

    def age_ns(self, now_ns: int) -> int | None:
        """Time since the last accepted telegram, None before the first (or without now_ns so far)."""
        return None if self._last_accepted_ns is None else now_ns - self._last_accepted_ns

    def timed_out(self, now_ns: int) -> bool:
        """True when no telegram was accepted within timeout_ns (or none yet)."""
        age = self.age_ns(now_ns)
        return age is None or age > self.timeout_ns

    def receive(self, datagram: bytes, now_ns: int | None = None) -> T | None:
        """The decoded dataset, or None when the datagram is rejected or dropped (see counters)."""
        self._counts["received"] += 1
        try:
            header, dataset = decode_telegram(datagram, com_id=self.com_id, msg_types=self._msg_types)
            value = self._decode(dataset)
        except CodecError as error:
            key = (
                "bad_fcs"
                if isinstance(error, FcsError)
                else "wrong_com_id"
                if isinstance(error, ComIdError)
                else "format_errors"
            )
            self._reject(key, str(error))
            return None
        verdict = self._sequence(header.sequence_counter, now_ns)
        if verdict is not None:
            assert self.last_header is not None  # _sequence drops only after an accepted telegram
            what = "duplicate of" if verdict == "duplicates" else "older than"
            self._reject(
                verdict,
                f"sequence counter {header.sequence_counter}: {what} the last accepted "
                f"{self.last_header.sequence_counter}",
            )
            return None
        self._counts["accepted"] += 1
        self.last_header = header
        if now_ns is not None:
            self._last_accepted_ns = now_ns
        return value

    def _reject(self, key: str, message: str) -> None:
        self._counts[key] += 1
        self.last_error = message
        return None

    def _sequence(self, seq: int, now_ns: int | None) -> str | None:
        """None to accept (counting gaps and resyncs), else the counter of the drop."""
        if self.last_header is None:
            return None
        d = (seq - self.last_header.sequence_counter) % SEQUENCE_MODULUS
        if d == 1:
            return None
        if d != 0 and seq == 0:
            self._counts["resyncs"] += 1
            return None
        if 0 < d < _HALF:
            self._counts["lost"] += d - 1
            return None
        if (
            now_ns is not None
            and self._last_accepted_ns is not None
            and now_ns - self._last_accepted_ns > self.timeout_ns
        ):
            self._counts["resyncs"] += 1
            return None
        return "duplicates" if d == 0 else "out_of_order"
