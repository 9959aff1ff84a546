"""What the parts of the session share: its configuration, counters, log status and MAVLink ids."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.session.signing import SigningKey
from sitl_plant.telemetry import Home

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
ACK_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
ACK_TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
ACK_DENIED = mavlink.MAV_RESULT_DENIED
ACK_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
ACK_FAILED = mavlink.MAV_RESULT_FAILED

Message = mavlink.MAVLink_message
"""A decoded MAVLink message (pymavlink)."""
Address = tuple[str, int]
Datagram = tuple[str, Address, bytes]
Result = tuple[int, "str | None"]
"""A command's outcome: (MAV_RESULT, STATUSTEXT to announce or None)."""
StatusText = Callable[[int, str], None]
"""Queues a STATUSTEXT (severity, text) to the ground stations."""


@dataclass(frozen=True)
class SessionConfig:
    """How the simulated vehicle presents itself on the wire."""

    instance: int = 0
    """PX4 SITL instance: system id = instance + 1 (unless MAV_SYS_ID is set)."""
    home: Home = Home(47.397742, 8.545594, 488.0)
    """Home position (PX4 SITL's default: PX4_HOME_LAT/LON/ALT)."""
    offboard_peer: Address = ("127.0.0.1", 14540)
    """Where the offboard-API link sends until someone talks to it (14540 + instance)."""
    gcs_peer: Address = ("127.0.0.1", 14550)
    """Where the ground-station link sends until someone talks to it."""
    signal_window_s: float = 1.0
    """Setpoints must have been arriving for this long before OFFBOARD is accepted, s."""
    signal_max_gap_s: float = 0.5
    """Largest gap between setpoints that still counts as a stream (>= 2 Hz), s."""
    battery_capacity_mah: float = 5000.0
    """Capacity of the simulated 4S battery, mAh."""
    unix_time_at_boot_s: float = 0.0
    """Wall-clock epoch of sim time 0, for SYSTEM_TIME only (0 = unknown)."""
    max_catch_up_s: float = 0.25
    """A timer later than this (sim s) skips missed stream slots instead of sending them."""
    param_overrides: tuple[tuple[str, float | int], ...] = ()
    """(name, value) pairs applied at boot, read-only parameters included (``--param``)."""
    signing_key: SigningKey | None = None
    """MAVLink 2 signing key (``--signing-key-file``); MAV_SIGN_CFG says whether it is required."""
    lockstep: bool = False
    """Simulated time advances only with the client's stamps (``--lockstep``, lockstep.py)."""


@dataclass(frozen=True)
class LogStatus:
    """Session state that accompanies a batch of ground-truth records (constant within it)."""

    mode: str
    armed: bool
    failsafe: bool
    sp_rx_t_s: float
    sp_rx_count: int
    sp_rejected_count: int
    lockstep_timeouts: int = 0
    """Lockstep waits that ran out of wall time so far (0 without lockstep)."""


@dataclass
class SessionCounters:
    """Cumulative counts, for logs, tests and the shutdown summary."""

    datagrams_received: int = 0
    malformed: int = 0
    unknown_messages: int = 0
    """Valid frames of message ids the plant's dialect does not know (never handled)."""
    messages_received: int = 0
    wrong_target: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    datagrams_sent: int = 0
    failsafes: int = 0
    handler_errors: int = 0
    late_timers: int = 0
    unsupported_setpoints: int = 0


def vec(values: Sequence[float], n: int) -> tuple[float, ...]:
    """The first ``n`` entries of ``values`` as plain floats."""
    return tuple(float(values[i]) for i in range(n))


def round_param(value: float) -> int:
    """A command parameter as an integer (-1 for NaN / inf, which match no enum value)."""
    return int(round(value)) if math.isfinite(value) else -1
