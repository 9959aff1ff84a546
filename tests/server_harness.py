"""Test helpers for the plant server: spawn it on free 127.0.0.1 ports, talk raw MAVLink to it.

``PlantProcess`` starts ``python -m sitl_plant`` as a subprocess, waits for its ``sitl-plant ready``
line and always terminates it. ``MavClient`` is a tiny pymavlink client over a plain UDP
socket (the generated codec, not mavutil) with sim-time aware waits. ``read_truth`` reads the
plant's ground-truth CSV (a plain CSV; its metadata is in the ``.meta.txt`` sidecar).
"""

from __future__ import annotations

import collections
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

READY = re.compile(
    r"sitl-plant ready instance=(\d+) sysid=(\d+) "
    r"offboard=([\d.]+):(\d+)->([\d.]+):(\d+) gcs=([\d.]+):(\d+)->([\d.]+):(\d+) speed=(\S+)")


@dataclass(frozen=True)
class Ready:
    """What the ready line says."""

    instance: int
    sysid: int
    offboard_local: tuple[str, int]
    offboard_remote: tuple[str, int]
    gcs_local: tuple[str, int]
    gcs_remote: tuple[str, int]
    speed: float


def parse_ready(line: str) -> Ready:
    m = READY.search(line)
    if not m:
        raise ValueError(f"not a ready line: {line!r}")
    g = m.groups()
    return Ready(int(g[0]), int(g[1]), (g[2], int(g[3])), (g[4], int(g[5])),
                 (g[6], int(g[7])), (g[8], int(g[9])), float(g[10]))


def read_truth(path: Path) -> dict[str, np.ndarray]:
    """The ground-truth CSV as columns (complete rows only: the file may be mid-write); ``mode``
    as text, the rest as floats."""
    lines = [line for line in Path(path).read_text().splitlines() if line]
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:] if line.count(",") == len(header) - 1]
    return {name: np.array([row[i] for row in rows], dtype=str if name == "mode" else float)
            for i, name in enumerate(header)}


def truth_meta(path: Path) -> dict[str, str]:
    """The ground-truth log's sidecar (``truth.csv`` -> ``truth.meta.txt``) as ``key: value``."""
    p = Path(path)
    side = p.with_name(p.stem + ".meta.txt")
    out = {}
    for line in side.read_text().splitlines():
        key, sep, value = line.partition(": ")
        if sep:
            out[key] = value
    return out


def free_udp_socket() -> socket.socket:
    """A UDP socket bound to a free 127.0.0.1 port."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with free_udp_socket() as sock:
        return sock.getsockname()[1]


class PlantProcess:
    """``python -m sitl_plant`` on ephemeral local ports; use as a context manager."""

    def __init__(self, *args: str, offboard_remote_port: int, gcs_remote_port: int,
                 log_path: Path | None = None, start_timeout_s: float = 20.0) -> None:
        self.cmd = [sys.executable, "-m", "sitl_plant", "--bind", "127.0.0.1",
                    "--offboard-local-port", "0", "--gcs-local-port", "0",
                    "--offboard-remote-port", str(offboard_remote_port),
                    "--gcs-remote-port", str(gcs_remote_port), *args]
        if log_path is not None:
            self.cmd += ["--log", str(log_path)]
        self.log_path = log_path
        self.start_timeout_s = start_timeout_s
        self.proc: subprocess.Popen | None = None
        self.ready: Ready | None = None
        self.ready_line = ""
        self.stderr = ""
        self.returncode: int | None = None

    def __enter__(self) -> "PlantProcess":
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env)
        try:
            ready, _, _ = select.select([self.proc.stdout], [], [], self.start_timeout_s)
            line = self.proc.stdout.readline() if ready else ""
            self.ready_line = line.strip()
            self.ready = parse_ready(self.ready_line)
        except Exception:
            self.stop()
            raise RuntimeError(f"plant did not start: {self.ready_line!r}\n{self.stderr}")
        return self

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        """Signal the server, wait for it to exit (kill if it hangs); return its exit code."""
        proc = self.proc
        if proc is None:
            return -1
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        _, self.stderr = proc.communicate()
        self.returncode = proc.returncode
        return proc.returncode

    def __exit__(self, *exc) -> None:
        self.stop()


class MavClient:
    """A raw MAVLink endpoint on a UDP socket (system 255 or as given)."""

    def __init__(self, sock: socket.socket, remote: tuple[str, int] | None = None, *,
                 system_id: int = 255, component_id: int = mavlink.MAV_COMP_ID_MISSIONPLANNER,
                 mav_type: int = mavlink.MAV_TYPE_GCS) -> None:
        self.sock = sock
        self.sock.setblocking(False)
        self.remote = remote
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav_type = mav_type
        self.last_time_boot_s = 0.0
        self._pending: collections.deque = collections.deque(maxlen=20000)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def close(self) -> None:
        self.sock.close()

    def send(self, message) -> None:
        self.sock.sendto(message.pack(self.mav), self.remote)
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.remote)

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(self.mav_type, mavlink.MAV_AUTOPILOT_INVALID,
                                                    0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    def command_long(self, command: int, *params: float, target_system: int = 1,
                     target_component: int = 1) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(target_system, target_component, command,
                                                       0, *p))

    def set_attitude(self, q, thrust: float, *, type_mask: int = 7, target_system: int = 1,
                     time_boot_ms: int = 0) -> None:
        self.send(mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms, target_system, 1, type_mask, list(q), 0.0, 0.0, 0.0, thrust))

    def poll(self, timeout_s: float = 0.0) -> list:
        """Receive for ``timeout_s`` (wall); returns the new messages and queues them for
        :meth:`wait_for`. Updates the vehicle clock seen in telemetry."""
        out = []
        deadline = time.monotonic() + timeout_s
        while True:
            wait = max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self.sock], [], [], wait)
            if ready:
                while True:
                    try:
                        data, addr = self.sock.recvfrom(65536)
                    except BlockingIOError:
                        break
                    if self.remote is None:
                        self.remote = addr
                    for msg in self.parser.parse_buffer(data) or []:
                        if isinstance(msg, mavlink.MAVLink_bad_data):
                            continue
                        t = getattr(msg, "time_boot_ms", None)
                        if t is not None:
                            self.last_time_boot_s = max(self.last_time_boot_s, t / 1000.0)
                        out.append(msg)
            if time.monotonic() >= deadline:
                self._pending.extend(out)
                return out

    def poll_once(self, timeout_s: float) -> list:
        """Block until something arrives (at most ``timeout_s`` wall), drain it, return it.

        Sleeping in select rather than spinning keeps a reactive client responsive on a
        loaded machine (the scheduler favours a process that blocks)."""
        ready, _, _ = select.select([self.sock], [], [], timeout_s)
        return self.poll(0.0) if ready else []

    def wait_for(self, predicate, timeout_s: float = 5.0):
        """The next message (after the one the previous wait returned) with ``predicate(msg)``
        true, within ``timeout_s`` wall; None on timeout. Skipped messages are dropped."""
        deadline = time.monotonic() + timeout_s
        while True:
            while self._pending:
                msg = self._pending.popleft()
                if predicate(msg):
                    return msg
            if time.monotonic() >= deadline:
                return None
            self.poll(min(0.02, max(0.0, deadline - time.monotonic())))

    def wait_type(self, type_name: str, timeout_s: float = 5.0, where=lambda m: True):
        return self.wait_for(lambda m: m.get_type() == type_name and where(m), timeout_s)

    def wait_ack(self, command: int, timeout_s: float = 3.0):
        return self.wait_type("COMMAND_ACK", timeout_s, lambda m: m.command == command)

    def sim_time_s(self) -> float:
        """Latest vehicle time seen in telemetry (time_boot_ms), s."""
        return self.last_time_boot_s


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """q_ned_frd (w, x, y, z) from Z-Y-X Euler angles, rad (test side's own helper)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


LEVEL = (1.0, 0.0, 0.0, 0.0)


class SessionDriver:
    """Drives a PlantSession by hand on scripted sim time; decodes what it sends (no sockets)."""

    CLIENT = ("127.0.0.1", 40000)

    def __init__(self, session, *, system_id: int = 255,
                 component_id: int = mavlink.MAV_COMP_ID_MISSIONPLANNER) -> None:
        self.session = session
        self.now = session.now
        self.codec = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.parser = mavlink.MAVLink(None)
        self.sent: list[tuple[float, str, object]] = []  # (sim time, link, message)
        self.sent_to: list[tuple[str, tuple[str, int]]] = []  # (link, address), as self.sent

    def _collect(self) -> None:
        for link, addr, data in self.session.datagrams_to_send(self.now):
            for msg in self.parser.parse_buffer(data) or []:
                self.sent.append((self.now, link, msg))
                self.sent_to.append((link, addr))

    def run_until(self, t_s: float) -> None:
        """Fire every timer up to sim time ``t_s``."""
        while True:
            timer = self.session.get_timer()
            if timer > t_s:
                break
            self.now = max(self.now, timer)
            self.session.handle_timer(self.now)
            self._collect()
        self.now = max(self.now, t_s)

    def deliver(self, message, link: str = "offboard", *, at: float | None = None,
                addr: tuple[str, int] = CLIENT) -> None:
        """Run timers up to ``at`` (default now), then hand ``message`` (or raw bytes) in, as
        sent from ``addr``."""
        if at is not None:
            self.run_until(at)
        data = message if isinstance(message, (bytes, bytearray)) else message.pack(self.codec)
        if not isinstance(message, (bytes, bytearray)):
            self.codec.seq = (self.codec.seq + 1) % 256
        self.session.receive_datagram(bytes(data), link, addr, self.now)
        self._collect()

    def messages(self, type_name: str, *, link: str | None = None, since: float = -1.0) -> list:
        return [m for t, lk, m in self.sent
                if m.get_type() == type_name and t >= since and (link is None or lk == link)]

    def clear(self) -> None:
        self.sent.clear()
        self.sent_to.clear()

    # message shorthands -------------------------------------------------------------------------

    def gcs_heartbeat(self, link: str = "gcs") -> None:
        self.deliver(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3),
            link)

    def command(self, command: int, *params: float, link: str = "offboard",
                target_system: int = 1, target_component: int = 1) -> list:
        """Send COMMAND_LONG; return the COMMAND_ACK results for it, in order."""
        p = list(params) + [0.0] * (7 - len(params))
        mark = len(self.sent)
        self.deliver(mavlink.MAVLink_command_long_message(
            target_system, target_component, command, 0, *p), link)
        return [m.result for _, _, m in self.sent[mark:]
                if m.get_type() == "COMMAND_ACK" and m.command == command]

    def arm(self, force: bool = False) -> list:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0)

    def disarm(self, force: bool = False) -> list:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0)

    def set_mode(self, main: int, sub: int = 0) -> list:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def setpoint(self, q=LEVEL, thrust: float = 0.5, *, type_mask: int = 7,
                 target_system: int = 1, link: str = "offboard") -> None:
        self.deliver(mavlink.MAVLink_set_attitude_target_message(
            0, target_system, 1, type_mask, list(q), 0.0, 0.0, 0.0, thrust), link)

    def stream_setpoints(self, until: float, rate_hz: float, thrust: float = 0.5, q=LEVEL,
                         type_mask: int = 7) -> None:
        """Setpoints every 1/rate_hz from now until ``until`` (sim s), timers in between."""
        period = 1.0 / rate_hz
        t = self.now
        while t <= until + 1e-9:
            self.run_until(t)
            self.setpoint(q, thrust, type_mask=type_mask)
            t += period
        self.run_until(until)


def make_session(*params: str, scenario: str = "calm", instance: int = 0, seed: int = 0):
    """A PlantSession as the server builds it (real plant), with ``NAME=VALUE`` overrides."""
    from sitl_plant.params import parse_param_assignment
    from sitl_plant.server import ServerOptions, build_session
    options = ServerOptions(instance=instance, scenario=scenario, seed=seed,
                            params=tuple(parse_param_assignment(p) for p in params))
    return build_session(options)
