"""Link-rule probe: the same MAVLink experiments against PX4 SITL or the plant, side by side.

    python -m sitl_plant.link_probe --vehicle plant [--experiments peer,interval] [--json FILE]
    python -m sitl_plant.link_probe --vehicle px4 --px4-start 'FRESH=1 <px4-dir>/start-px4-sih.sh LOG' \\
        --px4-stop 'kill -TERM "$(cat <px4-dir>/px4.pid)"' [--json FILE]
    python -m sitl_plant.link_probe --compare px4.json plant.json      # markdown: figure | px4 | plant

Whatever claims to behave like PX4 is held against PX4: this tool runs one set of experiments on
either vehicle, each on a FRESH vehicle (a link's peer is fixed by the first datagram it hears),
and prints the figures (``--json`` writes them; ``--compare`` puts two runs in one table).

* ``--vehicle plant`` starts ``python -m sitl_plant`` per experiment on 127.0.0.1 with ephemeral
  local ports, the probe's own client sockets as its remote ports, and stops it with SIGTERM.
* ``--vehicle px4`` runs ``--px4-start`` (a shell command that returns once PX4 is ready) and
  ``--px4-stop`` around each experiment and talks to PX4 SITL's default ports: offboard link
  PX4 14580 -> 14540, GCS link 18570 -> 14550, SIH ground truth (HIL_STATE_QUATERNION) -> 19410.

Experiments (wall time on the host's monotonic clock: this measures a real link):

* ``peer``: who gets the telemetry after a junk datagram / a valid frame / a later sender.
* ``interval``: SET/GET_MESSAGE_INTERVAL results and the stream rates they give.
* ``params``: PARAM_REQUEST_LIST pace, a repeated request, 50 requests in one datagram.
* ``commands``: unknown command, NAV_TAKEOFF disarmed and below home, DO_SET_MODE ACKs,
  auto-disarm.
* ``offboard``: offboard climb on SET_ATTITUDE_TARGET, then loss of setpoints: failsafe, mode,
  descent, touchdown, disarm.

Only for simulated vehicles: it arms and flies the vehicle. Binds only 127.0.0.1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import select
import shlex
import signal
import socket
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator, Sequence

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.modes import requested_mode_name

Figures = dict[str, Any]
"""Named figures of one experiment: numbers (units in the name), strings, lists, None."""
Message = Any
"""A decoded pymavlink message."""

EXPERIMENTS = ("peer", "interval", "params", "commands", "offboard")
HOST = "127.0.0.1"
NAN = float("nan")

PX4_OFFBOARD_PORT, PX4_OFFBOARD_CLIENT_PORT = 14580, 14540
PX4_GCS_PORT, PX4_GCS_CLIENT_PORT = 18570, 14550
PX4_TRUTH_PORT = 19410
"""PX4 SIH sends its ground truth (HIL_STATE_QUATERNION, 25 Hz) to this UDP port."""

PROBE_SYSTEM_ID, PROBE_COMPONENT_ID = 255, 190
JUNK = b"\x00garbage"
LEVEL_Q = [1.0, 0.0, 0.0, 0.0]
SETPOINT_PERIOD_S = 0.05
"""SET_ATTITUDE_TARGET period in the offboard experiment, s (20 Hz)."""
TOUCHDOWN_M = 0.05
"""Height below which the vehicle counts as touched down, m."""


def now() -> float:
    """The probe's clock: host monotonic time, s."""
    return time.monotonic()


# --------------------------------------------------------------------------- MAVLink endpoints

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
class _Task:
    period_s: float
    next_s: float
    fn: Callable[[], None]


class Wire:
    """The endpoints of one experiment and the periodic things it sends, run on one thread."""

    def __init__(self) -> None:
        self.endpoints: list[Endpoint] = []
        self._tasks: list[_Task] = []

    def add(self, endpoint: Endpoint) -> Endpoint:
        """Poll ``endpoint`` in :meth:`run`; returns it."""
        self.endpoints.append(endpoint)
        return endpoint

    def every(self, period_s: float, fn: Callable[[], None]) -> _Task:
        """Call ``fn`` now and then every ``period_s`` s while :meth:`run` runs."""
        task = _Task(period_s, now(), fn)
        self._tasks.append(task)
        return task

    def cancel(self, task: _Task) -> None:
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


# --------------------------------------------------------------------------- vehicles

@dataclass
class Session:
    """One fresh vehicle as an experiment sees it.

    ``off`` and ``gcs`` are bound on the ports the vehicle's offboard and GCS links send to by
    default; ``truth`` (PX4 SIH only) receives the simulator's ground truth.
    """

    vehicle: str
    wire: Wire
    off: Endpoint
    gcs: Endpoint
    off_addr: tuple[str, int]
    gcs_addr: tuple[str, int]
    system_id: int = 1
    truth: Endpoint | None = None
    notes: list[str] = field(default_factory=list)

    def endpoint(self, name: str, link: str) -> Endpoint:
        """A new endpoint on an ephemeral port talking to the vehicle's ``offboard``/``gcs`` link."""
        dest = self.off_addr if link == "offboard" else self.gcs_addr
        return self.wire.add(Endpoint(name, dest, 0, self.system_id))


READY = re.compile(r"sitl-plant ready instance=\d+ sysid=(\d+) offboard=([\d.]+):(\d+)->\S+ "
                   r"gcs=([\d.]+):(\d+)->")


def parse_ready_line(line: str) -> tuple[int, tuple[str, int], tuple[str, int]]:
    """(system id, offboard link address, GCS link address) from the plant's ready line."""
    m = READY.search(line)
    if not m:
        raise RuntimeError(f"not a sitl-plant ready line: {line!r}")
    return int(m.group(1)), (m.group(2), int(m.group(3))), (m.group(4), int(m.group(5)))


class PlantVehicle:
    """``python -m sitl_plant`` on 127.0.0.1, started fresh for each experiment."""

    name = "plant"

    def __init__(self, extra_args: Sequence[str] = (), start_timeout_s: float = 20.0) -> None:
        self.extra_args = list(extra_args)
        self.start_timeout_s = start_timeout_s

    @contextlib.contextmanager
    def fresh(self) -> Iterator[Session]:
        """Start a plant whose links send to two new probe sockets; SIGTERM it afterwards."""
        wire = Wire()
        proc = None
        try:
            off = wire.add(Endpoint("default offboard", None))
            gcs = wire.add(Endpoint("default gcs", None))
            cmd = [sys.executable, "-m", "sitl_plant", "--bind", HOST,
                   "--offboard-local-port", "0", "--gcs-local-port", "0",
                   "--offboard-remote-port", str(off.port), "--gcs-remote-port", str(gcs.port),
                   *self.extra_args]
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            sysid, off.dest, gcs.dest = parse_ready_line(self._ready_line(proc))
            off.target_system = gcs.target_system = sysid
            yield Session(self.name, wire, off, gcs, off.dest, gcs.dest, sysid)
        finally:
            if proc is not None:
                _terminate(proc)
            wire.close()

    def _ready_line(self, proc: subprocess.Popen) -> str:
        ready, _, _ = select.select([proc.stdout], [], [], self.start_timeout_s)
        line = proc.stdout.readline() if ready else ""
        if "sitl-plant ready" not in line:
            _terminate(proc)
            raise RuntimeError(f"sitl_plant did not start: {line!r} {proc.stderr.read()[-2000:]}")
        return line


def _terminate(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM ``proc``, wait for it (kill if it hangs) and collect its pipes."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


class Px4Vehicle:
    """PX4 SITL started and stopped by the user's shell commands, on its default ports."""

    name = "px4"

    def __init__(self, start_cmd: str, stop_cmd: str, start_timeout_s: float = 120.0,
                 truth_port: int = PX4_TRUTH_PORT) -> None:
        self.start_cmd = start_cmd
        self.stop_cmd = stop_cmd
        self.start_timeout_s = start_timeout_s
        self.truth_port = truth_port

    @contextlib.contextmanager
    def fresh(self) -> Iterator[Session]:
        """Bind PX4's client ports, run the start command, yield; run the stop command after."""
        wire = Wire()
        started = False
        try:
            off = wire.add(Endpoint("default offboard", (HOST, PX4_OFFBOARD_PORT),
                                    PX4_OFFBOARD_CLIENT_PORT))
            gcs = wire.add(Endpoint("default gcs", (HOST, PX4_GCS_PORT), PX4_GCS_CLIENT_PORT))
            truth = self._truth_endpoint(wire)
            started = True
            self._start()
            for e in wire.endpoints:
                e.drop_received()
            yield Session(self.name, wire, off, gcs, off.dest, gcs.dest, 1, truth)
        finally:
            if started:
                self._stop(wire)
            wire.close()

    def _truth_endpoint(self, wire: Wire) -> Endpoint | None:
        if not self.truth_port:
            return None
        try:
            return wire.add(Endpoint("truth", None, self.truth_port))
        except OSError:
            return None

    def _start(self) -> None:
        for attempt in range(2):
            r = subprocess.run(self.start_cmd, shell=True, capture_output=True, text=True,
                               timeout=self.start_timeout_s)
            if r.returncode == 0:
                return
            if attempt == 0:
                time.sleep(3.0)  # a previous PX4 may still be shutting down
        raise RuntimeError(f"--px4-start failed ({r.returncode}): {r.stdout.strip()} "
                           f"{r.stderr.strip()}")

    def _stop(self, wire: Wire, quiet_s: float = 1.0, timeout_s: float = 30.0) -> None:
        """Run the stop command, then wait until the vehicle has been silent for ``quiet_s``."""
        subprocess.run(self.stop_cmd, shell=True, capture_output=True, timeout=60)
        end = now() + timeout_s
        while now() < end:
            wire.run(0.2)
            last = max((e.last_rx_s or 0.0) for e in wire.endpoints)
            if now() - last >= quiet_s:
                break
        time.sleep(0.5)


Vehicle = PlantVehicle | Px4Vehicle


# --------------------------------------------------------------------------- helpers

def result_name(code: int) -> str:
    """MAV_RESULT code -> name without prefix (``ACCEPTED``)."""
    entry = mavlink.enums["MAV_RESULT"].get(code)
    return entry.name.removeprefix("MAV_RESULT_") if entry else str(code)


def severity_name(code: int) -> str:
    """MAV_SEVERITY code -> name without prefix (``CRITICAL``)."""
    entry = mavlink.enums["MAV_SEVERITY"].get(code)
    return entry.name.removeprefix("MAV_SEVERITY_") if entry else str(code)


def mode_name(custom_mode: int) -> str:
    """PX4 custom_mode (sub << 24 | main << 16) -> PX4's name (``AUTO.LOITER``)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if (main, sub) == (4, 1):
        return "AUTO.READY"
    return requested_mode_name(main, sub)


def acks(e: Endpoint, command: int, since: float) -> list[str]:
    """Results of the COMMAND_ACKs for ``command`` received on ``e`` since ``since``."""
    return [result_name(m.result) for _, m in e.messages("COMMAND_ACK", since)
            if m.command == command]


def command_acks(s: Session, e: Endpoint, command: int, *params: float,
                 timeout_s: float = 2.0, linger_s: float = 0.3) -> tuple[float, list[str]]:
    """Send COMMAND_LONG on ``e``, wait for its first ACK (``timeout_s``), then ``linger_s`` more
    for duplicates; (send time s, ACK results)."""
    t0 = e.command(command, *params)
    s.wire.run(timeout_s, until=lambda: bool(acks(e, command, t0)))
    s.wire.run(linger_s)
    return t0, acks(e, command, t0)


def rate(e: Endpoint, t0: float, t1: float, kind: str | None = None) -> float:
    """Messages (of ``kind`` or all) per second received on ``e`` in [t0, t1), 1 decimal."""
    return round(e.count(t0, t1, kind) / (t1 - t0), 1)


def measure(s: Session, seconds: float) -> tuple[float, float]:
    """Run for ``seconds``; the (start, end) of the window."""
    t0 = now()
    s.wire.run(seconds)
    return t0, now()


def is_vehicle_heartbeat(m: Message) -> bool:
    """A HEARTBEAT of a PX4 autopilot (not a client's heartbeat PX4 forwards)."""
    return m.get_type() == "HEARTBEAT" and m.autopilot == mavlink.MAV_AUTOPILOT_PX4


def heartbeats(endpoints: Iterable[Endpoint], since: float = 0.0) -> list[tuple[float, Message]]:
    """The vehicle's HEARTBEATs on ``endpoints`` since ``since``, in time order."""
    out = [(t, m) for e in endpoints for t, m in e.messages("HEARTBEAT", since)
           if is_vehicle_heartbeat(m)]
    return sorted(out, key=lambda tm: tm[0])


def armed(m: Message) -> bool:
    """Whether a vehicle HEARTBEAT says armed."""
    return bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def statustexts(e: Endpoint, since: float = 0.0) -> list[tuple[float, str, str]]:
    """(t, text, severity name) of the STATUSTEXTs received on ``e`` since ``since``; MAVLink 2
    chunks (same non-zero ``id``) are joined, timed at their first chunk."""
    out: list[tuple[float, str, str]] = []
    open_id = None
    for t, m in e.messages("STATUSTEXT", since):
        chunk_id = getattr(m, "id", 0)
        if chunk_id and chunk_id == open_id and out:
            out[-1] = (out[-1][0], out[-1][1] + m.text, out[-1][2])
        else:
            out.append((t, m.text, severity_name(m.severity)))
        open_id = chunk_id
    return [(t, text.strip(), sev) for t, text, sev in out]


def first_text(e: Endpoint, since: float, needle: str) -> tuple[float, str, str] | None:
    """The first STATUSTEXT since ``since`` containing ``needle`` (case-insensitive)."""
    return next((x for x in statustexts(e, since) if needle.lower() in x[1].lower()), None)


def read_param(s: Session, e: Endpoint, name: str, timeout_s: float = 1.5) -> float | None:
    """A REAL32 parameter's value by PARAM_REQUEST_READ, or None if not answered."""
    t0 = now()
    e.send(mavlink.MAVLink_param_request_read_message(s.system_id, 1, name.encode(), -1))

    def found() -> list:
        return [m for _, m in e.messages("PARAM_VALUE", t0) if m.param_id == name]
    s.wire.run(timeout_s, until=lambda: bool(found()))
    values = found()
    return float(values[0].param_value) if values else None


def start_heartbeats(s: Session, endpoints: Iterable[Endpoint],
                     mav_type: int = mavlink.MAV_TYPE_GCS) -> list[_Task]:
    """Client HEARTBEATs at 1 Hz from each endpoint (first one now)."""
    return [s.wire.every(1.0, lambda e=e: e.heartbeat(mav_type)) for e in endpoints]


def rounded(x: float | None, digits: int = 2) -> float | None:
    """``x`` rounded, None stays None."""
    return None if x is None else round(x, digits)


class Height:
    """Height above the ground the vehicle stood on, m.

    From the simulator's truth (PX4 SIH HIL_STATE_QUATERNION) when the vehicle sends it, else
    from LOCAL_POSITION_NED (-z; on the plant that is the true state, no estimator).
    """

    def __init__(self, s: Session) -> None:
        self.s = s
        self.ground_mm: float | None = None

    def _truth(self, since: float = 0.0) -> list[tuple[float, Message]]:
        return self.s.truth.messages("HIL_STATE_QUATERNION", since) if self.s.truth else []

    def calibrate(self) -> None:
        """Take the current truth altitude (median of the last second) as the ground."""
        samples = [m.alt for _, m in self._truth(now() - 1.0)]
        self.ground_mm = statistics.median(samples) if samples else None

    @property
    def source(self) -> str:
        """Where the heights come from."""
        if self.ground_mm is not None:
            return "SIH ground truth (HIL_STATE_QUATERNION)"
        return "LOCAL_POSITION_NED -z"

    def series(self, since: float = 0.0) -> list[tuple[float, float]]:
        """(t s, height m) since ``since``."""
        if self.ground_mm is not None:
            return [(t, (m.alt - self.ground_mm) / 1000.0) for t, m in self._truth(since)]
        return [(t, -m.z) for t, m in self.s.off.messages("LOCAL_POSITION_NED", since)]


# --------------------------------------------------------------------------- peer

def _rates(endpoints: Sequence[Endpoint], window: tuple[float, float]) -> list[float]:
    return [rate(e, *window) for e in endpoints]


def peer_junk_first(vehicle: Vehicle) -> Figures:
    """A junk datagram from A first, then HEARTBEATs from B: who gets the telemetry (both links)."""
    with vehicle.fresh() as s:
        default = [s.off, s.gcs]
        a = [s.endpoint("A offboard", "offboard"), s.endpoint("A gcs", "gcs")]
        b = [s.endpoint("B offboard", "offboard"), s.endpoint("B gcs", "gcs")]
        s.wire.run(0.5)
        before = _rates(default, measure(s, 1.5))
        for e in a:
            e.raw(JUNK)
        s.wire.run(1.0)
        start_heartbeats(s, b, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        s.wire.run(0.5)
        window = measure(s, 2.0)
        return {
            "before anything is sent: msgs/s to the default port (offboard, gcs)": before,
            "junk from A, then B's heartbeats: msgs/s to A (offboard, gcs)": _rates(a, window),
            "junk from A, then B's heartbeats: msgs/s to B (offboard, gcs)": _rates(b, window),
            "junk from A, then B's heartbeats: msgs/s to the default port (offboard, gcs)":
                _rates(default, window),
        }


def peer_first_valid(vehicle: Vehicle) -> Figures:
    """HEARTBEATs from B first, then from C as well, then from C alone (both links)."""
    with vehicle.fresh() as s:
        b = [s.endpoint("B offboard", "offboard"), s.endpoint("B gcs", "gcs")]
        c = [s.endpoint("C offboard", "offboard"), s.endpoint("C gcs", "gcs")]
        s.wire.run(0.5)
        b_tasks = start_heartbeats(s, b, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        s.wire.run(1.0)
        start_heartbeats(s, c, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        s.wire.run(0.5)
        both = measure(s, 2.0)
        for task in b_tasks:
            s.wire.cancel(task)
        s.wire.run(0.5)
        c_only = measure(s, 1.5)
        return {
            "B first, C later, both sending: msgs/s to B (offboard, gcs)": _rates(b, both),
            "B first, C later, both sending: msgs/s to C (offboard, gcs)": _rates(c, both),
            "after B stops, C still sending: msgs/s to B (offboard, gcs)": _rates(b, c_only),
            "after B stops, C still sending: msgs/s to C (offboard, gcs)": _rates(c, c_only),
        }


def exp_peer(vehicle: Vehicle) -> Figures:
    """Peer capture: (a) junk first, (b) valid sender first then another (two fresh vehicles)."""
    return {**peer_junk_first(vehicle), **peer_first_valid(vehicle)}


# --------------------------------------------------------------------------- interval

SET_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
GET_INTERVAL = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def get_interval(s: Session, msg_id: float) -> list[int] | None:
    """GET_MESSAGE_INTERVAL on the offboard link: the reply's [message_id, interval_us]."""
    t0 = s.off.command(GET_INTERVAL, msg_id)
    s.wire.run(1.0, until=lambda: bool(s.off.messages("MESSAGE_INTERVAL", t0)))
    replies = s.off.messages("MESSAGE_INTERVAL", t0)
    return [replies[0][1].message_id, replies[0][1].interval_us] if replies else None


def set_interval(s: Session, msg_id: float, interval_us: float) -> list[str]:
    """SET_MESSAGE_INTERVAL on the offboard link: its ACK results."""
    return command_acks(s, s.off, SET_INTERVAL, msg_id, interval_us, linger_s=0.1)[1]


def vehicle_heartbeat_rate(e: Endpoint, window: tuple[float, float]) -> float:
    """The vehicle's HEARTBEATs per second on ``e`` in ``window``, 2 decimals."""
    n = sum(1 for t, _ in heartbeats([e], window[0]) if t < window[1])
    return round(n / (window[1] - window[0]), 2)


def exp_interval(vehicle: Vehicle) -> Figures:
    """SET/GET_MESSAGE_INTERVAL on the offboard link and the rates they give."""
    with vehicle.fresh() as s:
        start_heartbeats(s, [s.off])
        s.wire.run(0.5)
        f: Figures = {"LOCAL_POSITION_NED/s by default": rate(s.off, *measure(s, 1.5),
                                                               "LOCAL_POSITION_NED")}
        for msg_id in (0, 32, 70000, 99999, NAN):
            f[f"GET_MESSAGE_INTERVAL({msg_id:g}) -> [message_id, interval_us]"] = get_interval(s, msg_id)
        f["SET_MESSAGE_INTERVAL(HEARTBEAT, -1 µs) ACK"] = set_interval(s, 0, -1)
        f["SET_MESSAGE_INTERVAL(HEARTBEAT, 1000 µs) ACK"] = set_interval(s, 0, 1000)
        f["SET_MESSAGE_INTERVAL(70000, 100000 µs) ACK"] = set_interval(s, 70000, 100000)
        f["SET_MESSAGE_INTERVAL(NaN, 100000 µs) ACK"] = set_interval(s, NAN, 100000)
        f["SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, 1000 µs) ACK"] = set_interval(s, LPN, 1000)
        window = measure(s, 2.0)
        f["LOCAL_POSITION_NED/s at 1000 µs"] = rate(s.off, *window, "LOCAL_POSITION_NED")
        f["vehicle HEARTBEAT/s after the NaN request"] = vehicle_heartbeat_rate(s.off, window)
        f["SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, 100 µs) ACK"] = set_interval(s, LPN, 100)
        f["LOCAL_POSITION_NED/s at 100 µs"] = rate(s.off, *measure(s, 2.0), "LOCAL_POSITION_NED")
        return f


# --------------------------------------------------------------------------- params

def collect_params(s: Session, t0: float, quiet_s: float, max_s: float) -> list[tuple[float, Message]]:
    """PARAM_VALUEs since ``t0`` until none came for ``quiet_s`` (at most ``max_s`` after t0)."""
    def quiet() -> bool:
        pv = s.off.messages("PARAM_VALUE", t0)
        last = pv[-1][0] if pv else t0
        return now() - last >= quiet_s
    s.wire.run(max(0.0, t0 + max_s - now()), until=quiet)
    return s.off.messages("PARAM_VALUE", t0)


def list_request(s: Session) -> Message:
    """A PARAM_REQUEST_LIST to the vehicle."""
    return mavlink.MAVLink_param_request_list_message(s.system_id, 1)


def index_drops(values: Sequence[tuple[float, Message]], since: float) -> list[str]:
    """``"i -> j"`` for each fall of param_index whose lower value arrived at or after ``since``
    (the index-65535 hash value aside)."""
    seq = [(t, m.param_index) for t, m in values if m.param_index != 65535]
    return [f"{a} -> {b}" for (_, a), (t, b) in zip(seq, seq[1:]) if b < a and t >= since]


def single_list(s: Session) -> Figures:
    """One PARAM_REQUEST_LIST: count, pace, hash value."""
    t0 = now()
    s.off.send(list_request(s))
    pv = collect_params(s, t0, 1.0, 8.0)
    if not pv:
        return {"single list: PARAM_VALUE count": 0}
    span = pv[-1][0] - pv[0][0]
    return {
        "single list: PARAM_VALUE count": len(pv),
        "single list: param_count field": pv[-1][1].param_count,
        "single list: _HASH_CHECK (index 65535) sent": any(m.param_index == 65535 for _, m in pv),
        "single list: time to the last value, s": round(pv[-1][0] - t0, 3),
        "single list: values/s": round(len(pv) / span, 0) if span > 0 else None,
    }


def repeated_list(s: Session, list_size: int, repeat_after_s: float = 0.3,
                  repeat_fraction: float = 0.4) -> Figures:
    """A second PARAM_REQUEST_LIST while the first is under way (``repeat_after_s`` s in, or
    earlier once ``repeat_fraction`` of a ``list_size`` list has arrived): does it restart?"""
    t0 = now()
    s.off.send(list_request(s))
    s.wire.run(repeat_after_s, until=lambda: len(s.off.messages("PARAM_VALUE", t0))
               >= repeat_fraction * list_size)
    t_repeat = now()
    s.off.send(list_request(s))
    pv = collect_params(s, t0, 1.0, 8.0)
    drops = index_drops(pv, t_repeat)
    return {
        "repeat mid-list: sent after, s": round(t_repeat - t0, 3),
        "repeat mid-list: values before the repeat": sum(1 for t, _ in pv if t < t_repeat),
        "repeat mid-list: index restarts (index before -> after)": drops or "none",
        "repeat mid-list: PARAM_VALUE count in total": len(pv),
        "repeat mid-list: time to the last value, s": round(pv[-1][0] - t0, 3) if pv else None,
    }


def fifty_requests(s: Session, window_s: float = 5.0) -> Figures:
    """50 PARAM_REQUEST_LIST frames in one datagram: how many values in ``window_s`` s."""
    blob = b"".join(s.off.frame(list_request(s)) for _ in range(50))
    t0 = now()
    s.off.raw(blob)
    s.wire.run(window_s)
    pv = s.off.messages("PARAM_VALUE", t0)
    return {
        "50 requests in one datagram: PARAM_VALUE count in 5 s": len(pv),
        "50 requests in one datagram: time to the last value, s":
            round(pv[-1][0] - t0, 3) if pv else None,
    }


def exp_params(vehicle: Vehicle) -> Figures:
    """PARAM_REQUEST_LIST: one list, a repeat 0.3 s in, 50 requests in one datagram."""
    with vehicle.fresh() as s:
        start_heartbeats(s, [s.off])
        s.wire.run(1.0)
        f = single_list(s)
        s.wire.run(0.5)
        f.update(repeated_list(s, f["single list: PARAM_VALUE count"]))
        s.wire.run(0.5)
        f.update(fifty_requests(s))
        return f


# --------------------------------------------------------------------------- commands

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF


def mode_after(s: Session, since: float, wait_s: float = 1.2) -> str | None:
    """The mode the last vehicle HEARTBEAT shows ``wait_s`` s after ``since``."""
    s.wire.run(max(0.0, since + wait_s - now()))
    hb = heartbeats([s.off], since)
    return mode_name(hb[-1][1].custom_mode) if hb else None


def wait_disarmed(s: Session, since: float, timeout_s: float) -> float | None:
    """Run until a vehicle HEARTBEAT or STATUSTEXT says disarmed (at most ``timeout_s``); the
    time it was first seen, s."""
    def seen() -> float | None:
        text = first_text(s.off, since, "disarm")
        hb = next((t for t, m in heartbeats([s.off], since) if not armed(m)), None)
        times = [t for t in (text[0] if text else None, hb) if t is not None]
        return min(times) if times else None
    s.wire.run(timeout_s, until=lambda: seen() is not None)
    return seen()


def takeoff_below_home(s: Session, height: Height, t_arm: float) -> Figures:
    """Armed NAV_TAKEOFF to 3.0 m AMSL (below home): ACK, STATUSTEXTs, mode, height, auto-disarm."""
    t0, result = command_acks(s, s.off, TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, 3.0, linger_s=0.1)
    mode = mode_after(s, t0)
    texts = [f"{text} ({severity})" for t, text, severity in statustexts(s.off, t0) if t < t0 + 1.0]
    t_disarm = wait_disarmed(s, t0, 14.0)
    s.wire.run(1.2)
    heights = [h for _, h in height.series(t0)]
    return {
        "armed NAV_TAKEOFF p7=3.0 m AMSL: ACKs": result,
        "armed NAV_TAKEOFF p7=3.0 m AMSL: STATUSTEXTs within 1 s (severity)": texts,
        "armed NAV_TAKEOFF p7=3.0 m AMSL: mode after": mode,
        "armed NAV_TAKEOFF p7=3.0 m AMSL: max height until disarm, m":
            rounded(max(heights)) if heights else None,
        "height source": height.source,
        "auto-disarm after ARM, s": rounded(t_disarm - t_arm if t_disarm else None, 1),
        "auto-disarm: STATUSTEXT": (first_text(s.off, t0, "disarm") or (0, None))[1],
        "mode shown after auto-disarm": mode_after(s, t0, 0.0) if t_disarm else None,
    }


def exp_commands(vehicle: Vehicle) -> Figures:
    """Command rules on the offboard link (GCS heartbeats on both links, so STATUSTEXT flows)."""
    with vehicle.fresh() as s:
        start_heartbeats(s, [s.off, s.gcs])
        s.wire.run(1.5)
        height = Height(s)
        height.calibrate()
        f: Figures = {"unknown command 31999: ACKs": command_acks(s, s.off, 31999, linger_s=0.5)[1]}
        t0, result = command_acks(s, s.off, TAKEOFF, *([NAN] * 7), linger_s=0.1)
        f["NAV_TAKEOFF all NaN, disarmed: ACKs"] = result
        f["NAV_TAKEOFF all NaN, disarmed: mode after"] = mode_after(s, t0)
        f["DO_SET_MODE AUTO.LOITER, disarmed: ACKs"] = command_acks(
            s, s.off, SET_MODE, 1, 4, 3, linger_s=0.5)[1]
        t_arm, result = command_acks(s, s.off, ARM, 1, linger_s=0.2)
        f["ARM: ACKs"] = result
        f.update(takeoff_below_home(s, height, t_arm))
        return f


# --------------------------------------------------------------------------- offboard

OFFBOARD_NOTE = ("SET_ATTITUDE_TARGET (type_mask 7, level) at 20 Hz, thrust = hover + 0.1·(3 m − "
                 "h) − 0.15·v_up within 0.2..0.8, h and v_up from LOCAL_POSITION_NED (the earlier "
                 "PX4 measurement held with SET_POSITION_TARGET_LOCAL_NED, which the plant does "
                 "not fly); times from the last setpoint")


class AltitudeHold:
    """SET_ATTITUDE_TARGET stream with a P-D altitude law on thrust; remembers the last send."""

    def __init__(self, s: Session, hover: float, target_m: float = 3.0) -> None:
        self.s = s
        self.hover = hover
        self.target_m = target_m
        self.sent = 0
        self.last_s: float | None = None

    def thrust(self) -> float:
        """hover + 0.1/m · height error − 0.15 s/m · climb rate, within 0.2..0.8."""
        lpn = self.s.off.messages("LOCAL_POSITION_NED", now() - 0.5)
        h, v_up = (-lpn[-1][1].z, -lpn[-1][1].vz) if lpn else (0.0, 0.0)
        return min(0.8, max(0.2, self.hover + 0.1 * (self.target_m - h) - 0.15 * v_up))

    def send(self) -> None:
        """One setpoint."""
        self.s.off.send(mavlink.MAVLink_set_attitude_target_message(
            0, self.s.system_id, 1, 7, LEVEL_Q, 0.0, 0.0, 0.0, self.thrust()))
        self.sent += 1
        self.last_s = now()


def fast_heartbeats(s: Session) -> tuple[str, Callable[[], None] | None]:
    """Ask for HEARTBEAT at 10 Hz on the offboard link (message id 65536 wraps to 0 on PX4).

    If refused, the fallback is to poll HEARTBEAT at 10 Hz with REQUEST_MESSAGE on the GCS link;
    returns (how, the poll function or None)."""
    result = set_interval(s, 65536, 100000)
    if result and result[0] == "ACCEPTED":
        return "SET_MESSAGE_INTERVAL(65536, 100000 µs) ACCEPTED", None
    how = (f"SET_MESSAGE_INTERVAL(65536, 100000 µs) {', '.join(result) or 'no ACK'}; "
           "REQUEST_MESSAGE(HEARTBEAT) polled at 10 Hz on the GCS link")
    return how, lambda: s.gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 0)


def sink_rate(series: Sequence[tuple[float, float]], top_m: float) -> float | None:
    """Least-squares descent rate, m/s (positive down), over samples between 0.2 m and
    ``top_m`` − 0.2 m."""
    pts = [(t, h) for t, h in series if 0.2 < h < top_m - 0.2]
    if len(pts) < 5:
        return None
    mt = statistics.fmean(t for t, _ in pts)
    mh = statistics.fmean(h for _, h in pts)
    den = sum((t - mt) ** 2 for t, _ in pts)
    return round(-sum((t - mt) * (h - mh) for t, h in pts) / den, 2) if den > 0 else None


def loss_figures(s: Session, height: Height, t_last: float, t_end: float) -> Figures:
    """What happened after the last setpoint (times relative to it, s)."""
    hb = heartbeats([s.off, s.gcs], t_last - 2.0)
    mode_at_loss = next((m.custom_mode for t, m in reversed(hb) if t <= t_last), None)
    after = [(t, m) for t, m in hb if t > t_last]
    change = next(((t, m) for t, m in after if m.custom_mode != mode_at_loss), None)
    disarm_hb = next(((t, m) for t, m in after if not armed(m)), None)
    descent = [mode_name(m.custom_mode) for t, m in after
               if change and t >= change[0] and (disarm_hb is None or t < disarm_hb[0])]
    failsafe = first_text(s.off, t_last, "failsafe")
    disarm_text = first_text(s.off, t_last, "disarm")
    series = height.series(t_last)
    h_loss = series[0][1] if series else None
    lpn = s.off.messages("LOCAL_POSITION_NED", t_last - 0.2)
    lpn_loss = -lpn[0][1].z if lpn else None
    touchdown = next((t for t, h in series if h < TOUCHDOWN_M), None)
    landed = next((t for t, m in s.off.messages("EXTENDED_SYS_STATE", t_last)
                   if m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND), None)
    hb_rate = len([1 for t, _ in after if t < (disarm_hb[0] if disarm_hb else t_end)])
    span = (disarm_hb[0] if disarm_hb else t_end) - t_last

    def rel(t: float | None) -> float | None:
        return None if t is None else round(t - t_last, 2)
    return {
        "height at the last setpoint, m": rounded(h_loss),
        "LOCAL_POSITION_NED -z at the last setpoint, m": rounded(lpn_loss),
        "mode at the last setpoint": mode_name(mode_at_loss) if mode_at_loss is not None else None,
        "vehicle HEARTBEAT/s after the loss (mode-time resolution = 1/rate)":
            round(hb_rate / span, 1) if span > 0 else None,
        "STATUSTEXT 'Failsafe' at, s": rel(failsafe[0]) if failsafe else None,
        "STATUSTEXT 'Failsafe' text": failsafe[1] if failsafe else None,
        "first HEARTBEAT with a new mode at, s": rel(change[0]) if change else None,
        "new mode, base_mode, system_status": ([mode_name(change[1].custom_mode),
                                                change[1].base_mode, change[1].system_status]
                                               if change else None),
        "modes shown during the descent": sorted(set(descent)) or None,
        "sink rate, m/s": sink_rate(series, h_loss or 0.0),
        "touchdown (height < 0.05 m) at, s": rel(touchdown),
        "EXTENDED_SYS_STATE ON_GROUND at, s": rel(landed),
        "STATUSTEXT 'Disarmed' at, s": rel(disarm_text[0]) if disarm_text else None,
        "STATUSTEXT 'Disarmed' text": disarm_text[1] if disarm_text else None,
        "first disarmed HEARTBEAT at, s": rel(disarm_hb[0]) if disarm_hb else None,
        "mode shown after disarm": mode_name(disarm_hb[1].custom_mode) if disarm_hb else None,
    }


def exp_offboard(vehicle: Vehicle, climb_hold_s: float = 5.0, max_wait_s: float = 40.0) -> Figures:
    """Arm, attitude setpoints 2 s, OFFBOARD, climb/hold to ~3 m, stop the setpoints; watch."""
    with vehicle.fresh() as s:
        start_heartbeats(s, [s.off, s.gcs])
        s.wire.run(1.5)
        height = Height(s)
        height.calibrate()
        hover = read_param(s, s.off, "MPC_THR_HOVER")
        how, poll = fast_heartbeats(s)
        f: Figures = {"method": OFFBOARD_NOTE, "MPC_THR_HOVER": rounded(hover, 3),
                      "HEARTBEAT at 10 Hz by": how, "height source": height.source}
        hold = AltitudeHold(s, hover if hover is not None else 0.5)
        f["ARM: ACKs"] = command_acks(s, s.off, ARM, 1, linger_s=0.1)[1]
        stream = s.wire.every(SETPOINT_PERIOD_S, hold.send)
        s.wire.run(2.0)
        f["DO_SET_MODE OFFBOARD: ACKs"] = command_acks(s, s.off, SET_MODE, 1, 6, 0, linger_s=0.3)[1]
        poll_task = s.wire.every(0.1, poll) if poll else None
        s.wire.run(climb_hold_s)
        s.wire.cancel(stream)
        t_last = hold.last_s
        t_disarm = wait_disarmed(s, t_last, max_wait_s)
        s.wire.run(1.5 if t_disarm else 0.0)
        if poll_task:
            s.wire.cancel(poll_task)
        f["setpoints sent"] = hold.sent
        f.update(loss_figures(s, height, t_last, now()))
        return f


# --------------------------------------------------------------------------- running, output

RUNNERS: dict[str, Callable[[Vehicle], Figures]] = {
    "peer": exp_peer, "interval": exp_interval, "params": exp_params,
    "commands": exp_commands, "offboard": exp_offboard,
}


def run_experiment(vehicle: Vehicle, name: str) -> Figures:
    """One experiment (``peer``, ``interval``, ``params``, ``commands``, ``offboard``) on fresh
    vehicle(s); its figures, plus its wall time in s."""
    t0 = now()
    figures = RUNNERS[name](vehicle)
    figures["wall time of the experiment, s"] = round(now() - t0, 1)
    return figures


def run_probe(vehicle: Vehicle, experiments: Iterable[str] = EXPERIMENTS,
              report: Callable[[str, Figures], None] | None = None) -> dict[str, Any]:
    """Run ``experiments`` in order; ``{"vehicle": name, "experiments": {name: figures}}``."""
    out: dict[str, Any] = {"vehicle": vehicle.name, "experiments": {}}
    for name in experiments:
        out["experiments"][name] = run_experiment(vehicle, name)
        if report:
            report(name, out["experiments"][name])
    return out


def format_value(v: Any) -> str:
    """A figure as text: lists comma-joined, None as ``–``, booleans as yes/no."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and math.isnan(v):
        return "NaN"
    if isinstance(v, (list, tuple)):
        return ", ".join(format_value(x) for x in v) if v else "none"
    return str(v)


def format_table(vehicle: str, name: str, figures: Figures) -> str:
    """A readable two-column table of one experiment's figures."""
    width = max(len(k) for k in figures)
    lines = [f"== {name} ({vehicle})"]
    lines += [f"  {k:<{width}}  {format_value(v)}" for k, v in figures.items()]
    return "\n".join(lines)


def compare_markdown(a: dict[str, Any], b: dict[str, Any]) -> str:
    """Markdown tables, one per experiment: figure | a's vehicle | b's vehicle."""
    out = []
    names = list(a["experiments"]) + [n for n in b["experiments"] if n not in a["experiments"]]
    for name in names:
        fa, fb = a["experiments"].get(name, {}), b["experiments"].get(name, {})
        keys = list(fa) + [k for k in fb if k not in fa]
        out += [f"### {name}", "", f"| figure | {a['vehicle']} | {b['vehicle']} |", "|---|---|---|"]
        out += [f"| {_cell(k)} | {_cell(fa.get(k))} | {_cell(fb.get(k))} |" for k in keys]
        out.append("")
    return "\n".join(out)


def _cell(v: Any) -> str:
    return format_value(v).replace("|", "\\|")


def _experiments(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"experiments are {','.join(EXPERIMENTS)}; got {text!r}")
    return names


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="python -m sitl_plant.link_probe",
                                description=__doc__.split("\n\n")[0],
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle", choices=("plant", "px4"))
    p.add_argument("--experiments", type=_experiments, default=list(EXPERIMENTS),
                   metavar="LIST", help=f"comma-separated, default {','.join(EXPERIMENTS)}")
    p.add_argument("--json", metavar="FILE", help="write all figures here")
    p.add_argument("--px4-start", metavar="CMD",
                   help="shell command that starts a fresh PX4 SITL and returns once it is ready")
    p.add_argument("--px4-stop", metavar="CMD", help="shell command that stops it")
    p.add_argument("--plant-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for python -m sitl_plant (repeatable)")
    p.add_argument("--compare", nargs=2, metavar=("A.json", "B.json"),
                   help="print a markdown table figure | A | B of two --json files and exit")
    return p


def _vehicle(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Vehicle:
    if args.vehicle == "plant":
        return PlantVehicle(args.plant_arg)
    if args.vehicle == "px4":
        if not (args.px4_start and args.px4_stop):
            parser.error("--vehicle px4 needs --px4-start CMD and --px4-stop CMD")
        return Px4Vehicle(args.px4_start, args.px4_stop)
    parser.error("give --vehicle plant|px4 or --compare A.json B.json")
    raise AssertionError


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: run the probe, or compare two runs."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.compare:
        docs = []
        for path in args.compare:
            with open(path, encoding="utf-8") as fh:
                docs.append(json.load(fh))
        print(compare_markdown(*docs))
        return 0
    vehicle = _vehicle(args, parser)
    print(f"link probe against {vehicle.name}: {', '.join(args.experiments)}"
          + (f" (start: {shlex.quote(args.px4_start)})" if args.vehicle == "px4" else ""),
          flush=True)

    def report(name: str, figures: Figures) -> None:
        print(format_table(vehicle.name, name, figures), flush=True)
    try:
        result = run_probe(vehicle, args.experiments, report)
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        print(f"link_probe: {exc}", file=sys.stderr)
        return 1
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2, allow_nan=False, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
