"""The link's UDP endpoint: IPv4 addresses, the route to a peer, a bound socket; one-line errors."""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import dataclass

from loco_core.errors import LocoError
from loco_trdp.telegram import PD_UDP_PORT

MAX_DATAGRAM = 2048
"""Receive buffer per datagram: more than the largest PD datagram (1472 bytes), so an oversized
datagram arrives whole and is rejected by its length instead of silently truncated."""


class LinkError(LocoError):
    """A bad address or a socket that cannot be opened: one line naming what is wrong."""


# ------------------------------------------------------------------ addresses
@dataclass(frozen=True)
class Endpoint:
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def url(self) -> str:
        return f"udp://{self}"

    @classmethod
    def make(cls, host: str, port: int, what: str, *, any_port: bool = False) -> "Endpoint":
        """An IPv4 endpoint; LinkError naming `what` if the address or port is not one."""
        try:
            address = ipaddress.IPv4Address(host)
        except ValueError:
            raise LinkError(f"{what}: {host!r} is not an IPv4 address (e.g. 127.0.0.1)") from None
        low = 0 if any_port else 1
        if not isinstance(port, int) or isinstance(port, bool) or not low <= port <= 65535:
            raise LinkError(f"{what}: port {port!r} is not in {low}..65535")
        return cls(str(address), port)

    @classmethod
    def parse(cls, text: str, what: str) -> "Endpoint":
        """`udp://HOST:PORT` or `HOST:PORT` (port defaults to TRDP's PD port 17224 when left out)."""
        rest = text[len("udp://") :] if text.startswith("udp://") else text
        if "://" in rest or not rest:
            raise LinkError(f"{what}: {text!r} is not udp://HOST:PORT")
        host, _, port = rest.partition(":")
        if not port:
            return cls.make(host, PD_UDP_PORT, what)
        if not port.isdigit():
            raise LinkError(f"{what}: {text!r}: port {port!r} is not a number")
        return cls.make(host, int(port), what)


def route_address(remote: Endpoint) -> str:
    """The local IPv4 address the kernel routes to `remote` from (no datagram is sent)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((remote.host, remote.port))
        host: str = probe.getsockname()[0]  # AF_INET: (host, port)
        return host
    except OSError as error:
        raise LinkError(f"no route to the PCC udp://{remote}: {error.strerror or error}") from None
    finally:
        probe.close()


def open_udp(local: Endpoint, what: str) -> socket.socket:
    """A UDP socket bound to `local` (port 0: any free port); LinkError naming `what` on failure."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((local.host, local.port))
    except OSError as error:
        sock.close()
        raise LinkError(f"{what}: cannot bind udp://{local}: {error.strerror or error}") from None
    return sock
