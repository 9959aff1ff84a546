"""The probe's MAVLink endpoints (one UDP socket on 127.0.0.1 each) and the wire that runs them
on one thread with the periodic things an experiment sends. Times are the host's monotonic
clock, s."""

from __future__ import annotations

import select
import socket
import time
from dataclasses import dataclass
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

Message = Any
"""A decoded pymavlink message."""

HOST = "127.0.0.1"
PROBE_SYSTEM_ID, PROBE_COMPONENT_ID = 255, 190


def now() -> float:
    """The probe's clock: host monotonic time, s."""
    return time.monotonic()


class Endpoint:
    """One UDP socket bound on 127.0.0.1 that speaks MAVLink 2 to one vehicle port.

    Every valid message received is kept as ``(t, message)`` in :attr:`rx` (t on :func:`now`).
    """

    def __init__(self, name: str, dest: tuple[str, int] | None, port: int = 0,
                 target_system: int = 1) -> None:
        self.name = name
        self.dest = dest
        self.target_system = target_system
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            self.sock.bind((HOST, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(self, srcSystem=PROBE_SYSTEM_ID, srcComponent=PROBE_COMPONENT_ID)
        self.mav.robust_parsing = True
        self.rx: list[tuple[float, Message]] = []
        self.datagrams = 0
        self.last_rx_s: float | None = None

    @property
    def port(self) -> int:
        """The local UDP port."""
        return self.sock.getsockname()[1]

    def write(self, buf: bytes) -> None:
        """pymavlink's file interface: one encoded frame, one datagram."""
        self.raw(buf)

    def raw(self, data: bytes) -> None:
        """Send ``data`` as one datagram to the vehicle port."""
        if self.dest is not None:
            self.sock.sendto(data, self.dest)

    def send(self, message: Message) -> None:
        """Encode and send one MAVLink message."""
        self.mav.send(message)

    def frame(self, message: Message) -> bytes:
        """One encoded frame (sequence number advanced) without sending it."""
        data = bytes(message.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self, mav_type: int = mavlink.MAV_TYPE_GCS) -> None:
        """A client HEARTBEAT (GCS by default, so STATUSTEXT flows to this link)."""
        self.mav.heartbeat_send(mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                mavlink.MAV_STATE_ACTIVE)

    def command(self, command: int, *params: float) -> float:
        """COMMAND_LONG to the vehicle's autopilot; returns the send time, s."""
        p = list(params) + [0.0] * (7 - len(params))
        t = now()
        self.send(mavlink.MAVLink_command_long_message(self.target_system, 1, command, 0, *p))
        return t

    def poll(self) -> None:
        """Read every pending datagram."""
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            t = now()
            self.datagrams += 1
            self.last_rx_s = t
            try:
                messages = self.mav.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            self.rx.extend((t, m) for m in messages if m.get_type() != "BAD_DATA")

    def drop_received(self) -> None:
        """Forget what was received so far (e.g. the backlog of a vehicle's boot)."""
        self.poll()
        self.rx.clear()

    def messages(self, kind: str, since: float = 0.0) -> list[tuple[float, Message]]:
        """``(t, message)`` of type ``kind`` received at or after ``since``."""
        return [(t, m) for t, m in self.rx if t >= since and m.get_type() == kind]

    def count(self, t0: float, t1: float, kind: str | None = None) -> int:
        """Messages (of ``kind``, or all) received in [t0, t1)."""
        return sum(1 for t, m in self.rx if t0 <= t < t1 and (kind is None or m.get_type() == kind))

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


@dataclass
class Task:
    """A periodic call: ``fn`` every ``period_s`` s, next at ``next_s``."""

    period_s: float
    next_s: float
    fn: Callable[[], None]


class Wire:
    """The endpoints of one experiment and the periodic things it sends, run on one thread."""

    def __init__(self) -> None:
        self.endpoints: list[Endpoint] = []
        self._tasks: list[Task] = []

    def add(self, endpoint: Endpoint) -> Endpoint:
        """Poll ``endpoint`` in :meth:`run`; returns it."""
        self.endpoints.append(endpoint)
        return endpoint

    def every(self, period_s: float, fn: Callable[[], None]) -> Task:
        """Call ``fn`` now and then every ``period_s`` s while :meth:`run` runs."""
        task = Task(period_s, now(), fn)
        self._tasks.append(task)
        return task

    def cancel(self, task: Task) -> None:
        """Stop a periodic task."""
        if task in self._tasks:
            self._tasks.remove(task)

    def run(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Receive and run tasks for ``seconds`` s or until ``until()``; True if it held."""
        end = now() + seconds
        while True:
            self._run_due_tasks()
            if until is not None and until():
                return True
            t = now()
            if t >= end:
                return False
            wake = min([task.next_s for task in self._tasks] + [end, t + 0.02])
            socks = [e.sock for e in self.endpoints]
            ready, _, _ = select.select(socks, [], [], max(0.0, wake - t))
            for e in self.endpoints:
                if e.sock in ready:
                    e.poll()

    def _run_due_tasks(self) -> None:
        t = now()
        for task in list(self._tasks):
            if t >= task.next_s:
                task.fn()
                task.next_s = max(task.next_s + task.period_s, t)

    def close(self) -> None:
        """Close every endpoint."""
        for e in self.endpoints:
            e.close()
