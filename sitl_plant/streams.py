"""Telemetry stream schedule per link, at PX4 SITL's default rates, on simulated time.

PX4 runs one MAVLink instance per link, each in a mode with its own default rates: the offboard
API link (UDP 14580 -> 14540) in *onboard* mode, the ground-station link (18570 -> 14550) in
*normal* mode (``Mavlink::configure_streams_to_default``), which PX4 SITL's startup script
(``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``) then raises to 50 Hz for ATTITUDE,
ATTITUDE_QUATERNION, ATTITUDE_TARGET, GLOBAL_POSITION_INT and LOCAL_POSITION_NED (and
POSITION_TARGET_LOCAL_NED, SERVO_OUTPUT_RAW, RC_CHANNELS, OPTICAL_FLOW_RAD, not streamed here):
~370 messages/s measured on PX4 SITL's GCS link. SET_MESSAGE_INTERVAL changes one
message's interval on the link it came in on; interval 0 restores the default, -1 stops it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

LINK_OFFBOARD = "offboard"
LINK_GCS = "gcs"
LINKS = (LINK_OFFBOARD, LINK_GCS)

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
ALTITUDE = mavlink.MAVLINK_MSG_ID_ALTITUDE
ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET
VFR_HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
HIGHRES_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
SYSTEM_TIME = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
TIMESYNC = mavlink.MAVLINK_MSG_ID_TIMESYNC
ESTIMATOR_STATUS = mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS

#: Default rates in Hz (simulated time) per link, as PX4 configures its onboard and normal modes.
#: GPS_RAW_INT is "unlimited" in PX4's onboard mode, i.e. each GPS update; SIH's GPS runs at ~8 Hz.
DEFAULT_RATES_HZ: dict[str, dict[int, float]] = {
    LINK_OFFBOARD: {
        HEARTBEAT: 1.0,
        ATTITUDE: 100.0,
        ATTITUDE_QUATERNION: 50.0,
        HIGHRES_IMU: 50.0,
        GLOBAL_POSITION_INT: 50.0,
        LOCAL_POSITION_NED: 30.0,
        ODOMETRY: 30.0,
        ALTITUDE: 10.0,
        ATTITUDE_TARGET: 10.0,
        VFR_HUD: 10.0,
        TIMESYNC: 10.0,
        GPS_RAW_INT: 8.0,
        SYS_STATUS: 5.0,
        EXTENDED_SYS_STATE: 5.0,
        ESTIMATOR_STATUS: 1.0,
        SYSTEM_TIME: 1.0,
        BATTERY_STATUS: 0.5,
        HOME_POSITION: 0.5,
    },
    LINK_GCS: {
        HEARTBEAT: 1.0,
        ATTITUDE: 50.0,
        ATTITUDE_QUATERNION: 50.0,
        GLOBAL_POSITION_INT: 50.0,
        LOCAL_POSITION_NED: 50.0,
        ATTITUDE_TARGET: 50.0,
        VFR_HUD: 4.0,
        ALTITUDE: 1.0,
        EXTENDED_SYS_STATE: 1.0,
        GPS_RAW_INT: 1.0,
        SYS_STATUS: 1.0,
        BATTERY_STATUS: 0.5,
        ESTIMATOR_STATUS: 0.5,
        HOME_POSITION: 0.5,
    },
}

#: Every message the plant can stream (and send once on REQUEST_MESSAGE).
STREAMABLE = frozenset(msg_id for rates in DEFAULT_RATES_HZ.values() for msg_id in rates)

#: Fastest a stream runs: PX4's MAVLink main loop sleeps 10e6 / datarate µs, at least 1500 µs
#: (SITL's links run at 4 MB/s, so they are at that floor); a shorter interval is accepted and
#: streamed at the loop's rate, as PX4 does.
MIN_INTERVAL_S = 0.0015


@dataclass
class _Stream:
    interval_s: float | None  # None = not streamed
    next_due_s: float


class StreamSchedule:
    """Which message is due when, on one link, in simulated seconds."""

    def __init__(self, link: str, start_s: float = 0.0) -> None:
        self.link = link
        self._defaults = DEFAULT_RATES_HZ[link]
        self._streams: dict[int, _Stream] = {}
        for msg_id, rate_hz in self._defaults.items():
            self._streams[msg_id] = _Stream(1.0 / rate_hz, start_s)

    def interval_s(self, msg_id: int) -> float | None:
        """Current interval of ``msg_id`` on this link, None if it is not streamed."""
        stream = self._streams.get(msg_id)
        return stream.interval_s if stream else None

    def set_interval(self, msg_id: int, interval_us: float, now: float) -> bool:
        """Apply SET_MESSAGE_INTERVAL; return False if the plant cannot stream ``msg_id``.

        ``interval_us``: > 0 interval in microseconds, 0 = the link's default, < 0 = stop.
        """
        if msg_id not in STREAMABLE or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            interval = None
        elif interval_us == 0:
            rate = self._defaults.get(msg_id)
            interval = 1.0 / rate if rate else None
        else:
            interval = max(interval_us * 1e-6, MIN_INTERVAL_S)
        stream = self._streams.setdefault(msg_id, _Stream(None, now))
        stream.interval_s = interval
        stream.next_due_s = now
        return True

    def due(self, now: float) -> list[int]:
        """Messages due at ``now``, in PX4's priority-free order; advances their deadlines.

        A stream that fell behind (the caller came late) sends once and resumes from ``now``,
        as PX4 does, instead of bursting to catch up.
        """
        due = []
        for msg_id, stream in self._streams.items():
            if stream.interval_s is not None and stream.next_due_s <= now:
                due.append(msg_id)
                stream.next_due_s += stream.interval_s
                if stream.next_due_s <= now:
                    stream.next_due_s = now + stream.interval_s
        return due

    def active(self) -> list[int]:
        """Messages streamed on this link now, in schedule order."""
        return [msg_id for msg_id, s in self._streams.items() if s.interval_s is not None]

    def next_due_s(self) -> float:
        """Earliest deadline of any active stream (inf if none)."""
        return min(
            (s.next_due_s for s in self._streams.values() if s.interval_s is not None),
            default=math.inf,
        )
