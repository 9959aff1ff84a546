"""What the experiments read from a vehicle's messages: ACK results, modes, HEARTBEATs,
STATUSTEXTs, parameters, message rates (per s) and height (m); and the common moves (a command
and its ACKs, client heartbeats, a measuring window)."""

from __future__ import annotations

import statistics
from typing import Any, Iterable

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.link_probe.vehicles import Session
from sitl_plant.link_probe.wire import Endpoint, Message, Task, now
from sitl_plant.modes import requested_mode_name

Figures = dict[str, Any]
"""Named figures of one experiment: numbers (units in the name), strings, lists, None."""
NAN = float("nan")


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
                     mav_type: int = mavlink.MAV_TYPE_GCS) -> list[Task]:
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
