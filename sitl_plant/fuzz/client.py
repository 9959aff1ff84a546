"""The legitimate MAVLink clients of a fuzz run, and what each saw in one phase of it."""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.session.signing import EPOCH_2015_S

HOST = "127.0.0.1"
RCVBUF_BYTES = 4 << 20


def udp_socket() -> socket.socket:
    """A non-blocking UDP socket on an ephemeral 127.0.0.1 port with a 4 MiB receive buffer."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    sock.bind((HOST, 0))
    sock.setblocking(False)
    return sock


def now_stamp() -> int:
    """A MAVLink signing timestamp for now: 10 µs units since 2015-01-01."""
    return int((time.time() - EPOCH_2015_S) * 100_000)


class LegitClient:
    """A legitimate MAVLink endpoint on one plant link (raw UDP socket on 127.0.0.1)."""

    def __init__(self, link: str, system: int, component: int, mav_type: int) -> None:
        self.link = link
        self.sock = udp_socket()
        self.remote: tuple[str, int] | None = None
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav_type = mav_type
        self.bad_frames = 0
        self.sent = 0

    def sign(self, key: bytes, link_id: int, stamp: int) -> None:
        """Sign from now on with ``key`` on ``link_id`` from ``stamp`` (10 µs since 2015)."""
        self.mav.signing.secret_key, self.mav.signing.link_id = key, link_id
        self.mav.signing.sign_outgoing, self.mav.signing.timestamp = True, stamp
        self.parser.signing.secret_key = key  # the plant's frames must verify

    def send(self, message) -> None:
        """Encode ``message`` and send it to the plant's link."""
        self.sock.sendto(message.pack(self.mav), self.remote)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sent += 1

    def heartbeat(self) -> None:
        """A client HEARTBEAT of this client's MAV_TYPE."""
        self.send(mavlink.MAVLink_heartbeat_message(self.mav_type, mavlink.MAV_AUTOPILOT_INVALID,
                                                    0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    def receive(self, limit: int = 200) -> list:
        """Drain up to ``limit`` datagrams; the decoded messages."""
        out = []
        for _ in range(limit):
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            for msg in self.parser.parse_buffer(data) or []:
                if isinstance(msg, mavlink.MAVLink_bad_data):
                    self.bad_frames += 1
                else:
                    out.append(msg)
        return out


@dataclass
class Phase:
    """What one client saw in one phase of the run (times on the host's monotonic clock, s)."""

    start: float = 0.0
    end: float = 0.0
    telemetry: int = 0
    heartbeat_times: list[float] = field(default_factory=list)
    states: set = field(default_factory=set)
    """Distinct (base_mode, custom_mode, system_status) of the plant's HEARTBEATs."""

    def telemetry_hz(self) -> float:
        """Telemetry messages per wall second."""
        span = self.end - self.start
        return self.telemetry / span if span > 0 else 0.0

    def heartbeat_hz(self) -> float:
        """HEARTBEATs per wall second, from their intervals when there are two or more."""
        t = self.heartbeat_times
        if len(t) >= 2 and t[-1] > t[0]:
            return (len(t) - 1) / (t[-1] - t[0])
        span = self.end - self.start
        return len(t) / span if span > 0 else 0.0
