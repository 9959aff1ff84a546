"""The fuzzer's own sockets (one per plant link, listening for what the plant sends them) and the
paced sending of a list of datagrams through them."""

from __future__ import annotations

import socket
import time
from typing import Iterable

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.fuzz.client import udp_socket


class FuzzSockets:
    """One UDP socket per plant link; counts the datagrams and messages they receive.

    Only the plant knows their ports, and it must send only to the legitimate clients, so any
    datagram here means a link followed the fuzzer."""

    def __init__(self, links: Iterable[str]) -> None:
        self.socks = {link: udp_socket() for link in links}
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.datagrams = 0
        self.messages = 0

    def all(self) -> list[socket.socket]:
        """The sockets, for select()."""
        return list(self.socks.values())

    def drain(self) -> None:
        """Read and count every pending datagram."""
        for sock in self.socks.values():
            while True:
                try:
                    data = sock.recv(65536)
                except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                    break
                self.datagrams += 1
                try:
                    frames = self.parser.parse_buffer(data) or []
                except mavlink.MAVError:
                    continue
                self.messages += sum(1 for f in frames
                                     if not isinstance(f, mavlink.MAVLink_bad_data))

    def close(self) -> None:
        """Close the sockets."""
        for sock in self.socks.values():
            sock.close()


class FuzzSender:
    """Sends (kind, link, bytes) datagrams paced at ``rate_hz`` (per wall second, from now) from
    one socket per plant link."""

    MAX_PER_CALL = 64

    def __init__(self, datagrams: list[tuple[str, str, bytes]], rate_hz: float,
                 socks: dict[str, socket.socket], remotes: dict[str, tuple[str, int]]) -> None:
        self.datagrams = datagrams
        self.period = 1.0 / rate_hz
        self.socks, self.remotes = socks, remotes
        self.start = time.monotonic()
        self.sent = 0
        self.errors = 0
        self.bytes = 0
        self.by_kind: dict[str, int] = {}

    @property
    def done(self) -> bool:
        """Every datagram sent."""
        return self.sent >= len(self.datagrams)

    @property
    def next_time(self) -> float:
        """When the next datagram is due (host monotonic clock, s)."""
        return self.start + self.sent * self.period

    def send_due(self, now: float) -> None:
        """Send the datagrams due by ``now`` (at most MAX_PER_CALL)."""
        for _ in range(self.MAX_PER_CALL):
            if self.done or self.next_time > now:
                return
            kind, link, data = self.datagrams[self.sent]
            try:
                self.socks[link].sendto(data, self.remotes[link])
            except OSError:  # a full send buffer (ENOBUFS / EAGAIN): the datagram is lost
                self.errors += 1
            self.sent += 1
            self.bytes += len(data)
            self.by_kind[kind] = self.by_kind.get(kind, 0) + 1
