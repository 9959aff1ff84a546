"""Offboard proof-of-life: SET_ATTITUDE_TARGET parsing, the signal check, setpoints to the plant.

* Each valid SET_ATTITUDE_TARGET that carries thrust is a sign of life. OFFBOARD is refused
  (TEMPORARILY_REJECTED) unless signs of life arrived at >= 2 Hz for the last second (the
  commander asks :meth:`OffboardTracker.signal_ok`; it also runs the COM_OF_LOSS_T failsafe).
* NaN, inf and out-of-range setpoints are dropped, counted, and never reach the plant; so are
  rate-only setpoints. A setpoint with THROTTLE_IGNORE flies zero thrust and is no sign of life.
* Position / velocity / acceleration setpoints are not flown (PX4 would): counted, and said at
  most once a second, like rejected setpoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.mavlink_codec import thrust_body_of
from sitl_plant.session.common import Message, SessionConfig, SessionCounters, StatusText

if TYPE_CHECKING:
    from sitl_plant.plant import Plant
    from sitl_plant.session.links import Link

TYPEMASK_ROLL_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
TYPEMASK_PITCH_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
TYPEMASK_YAW_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
TYPEMASK_THRUST_BODY_SET = 32  # ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET (missing in pymavlink 2.4.50)
TYPEMASK_THROTTLE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
TYPEMASK_ATTITUDE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

SETPOINT_WARNING_PERIOD_S = 1.0
QUATERNION_NORM_TOLERANCE = 0.1


@dataclass(frozen=True)
class AttitudeSetpoint:
    """A checked SET_ATTITUDE_TARGET: unit quaternion, thrust in [0, 1], optional yaw rate."""

    q_ned_frd: tuple[float, float, float, float]
    thrust_norm: float
    yaw_rate_radps: float | None


def parse_setpoint(message: Message) -> tuple[AttitudeSetpoint | None, bool, str]:
    """(setpoint or None, counts as a sign of life, why it was rejected)."""
    mask = message.type_mask
    if mask & TYPEMASK_ATTITUDE_IGNORE:
        return None, False, "rate-only setpoints are not supported"
    q = tuple(float(v) for v in message.q)
    if not all(math.isfinite(v) for v in q):
        return None, False, "quaternion not finite"
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return None, False, f"quaternion norm {norm:.3f} is not 1"
    q = tuple(v / norm for v in q)
    if mask & TYPEMASK_THRUST_BODY_SET:
        tx, ty, tz = thrust_body_of(message)
        if not all(math.isfinite(v) for v in (tx, ty, tz)):
            return None, False, "thrust_body not finite"
        thrust, alive = -tz, True
    elif mask & TYPEMASK_THROTTLE_IGNORE:
        thrust, alive = 0.0, False  # PX4: zero thrust; no thrust is no sign of life
    else:
        thrust, alive = float(message.thrust), True
    if not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
        return None, False, f"thrust {thrust} outside [0, 1]"
    yaw_rate = None
    if not mask & (TYPEMASK_ROLL_RATE_IGNORE | TYPEMASK_PITCH_RATE_IGNORE):
        rates = (message.body_roll_rate, message.body_pitch_rate, message.body_yaw_rate)
        if not all(math.isfinite(v) for v in rates):
            return None, False, "body rates not finite"
        if not mask & TYPEMASK_YAW_RATE_IGNORE:
            yaw_rate = float(message.body_yaw_rate)
    return AttitudeSetpoint(q, thrust, yaw_rate), alive, ""


class OffboardTracker:
    """The latest accepted setpoint and the offboard signal's signs of life."""

    def __init__(self, plant: Plant, config: SessionConfig, counters: SessionCounters,
                 statustext: StatusText) -> None:
        self._plant = plant
        self._config = config
        self._counters = counters
        self._statustext = statustext
        self.setpoint: AttitudeSetpoint | None = None
        """The latest accepted setpoint (flown in OFFBOARD), None before the first."""
        self.sp_rx_t_s = math.nan
        """Sim time of the latest accepted setpoint (NaN before the first)."""
        self.last_sign_of_life_s: float | None = None
        self._signal_start_s: float | None = None
        self._last_warning_s = -math.inf

    def signal_ok(self, now: float) -> bool:
        """True if setpoints with thrust have been arriving at >= 2 Hz for the last second."""
        if self.last_sign_of_life_s is None or self._signal_start_s is None:
            return False
        return (now - self.last_sign_of_life_s <= self._config.signal_max_gap_s
                and now - self._signal_start_s >= self._config.signal_window_s - 1e-9)

    def on_set_attitude_target(self, message: Message, now: float) -> AttitudeSetpoint | None:
        """Check and record a SET_ATTITUDE_TARGET (already addressed to us); the accepted
        setpoint, or None if it was rejected."""
        setpoint, alive, reason = parse_setpoint(message)
        if setpoint is None:
            self.reject(reason, now)
            return None
        self.accept(setpoint, alive, now)
        return setpoint

    def reject(self, reason: str, now: float) -> None:
        """Count a setpoint that failed its checks (and say so, at most once a second)."""
        self._counters.setpoints_rejected += 1
        self._warn(now, f"Offboard setpoint rejected: {reason}")

    def accept(self, setpoint: AttitudeSetpoint, alive: bool, now: float) -> None:
        """Record a checked setpoint as received at sim time ``now`` (s); ``alive``: it is a
        sign of life (it carries thrust)."""
        self._counters.setpoints_accepted += 1
        self.sp_rx_t_s = now
        self.setpoint = setpoint
        if alive:
            last = self.last_sign_of_life_s
            if last is None or now - last > self._config.signal_max_gap_s:
                self._signal_start_s = now
            self.last_sign_of_life_s = now

    def on_unsupported_setpoint(self, message: Message, link: Link, now: float) -> None:
        """Position/velocity/acceleration setpoints: not flown here (PX4 would); said once a second."""
        self._counters.unsupported_setpoints += 1
        self._warn(now, f"{message.get_type()} is not supported: use SET_ATTITUDE_TARGET")

    def command(self, setpoint: AttitudeSetpoint) -> None:
        """Fly ``setpoint``; the plant's own checks are the last line of defence."""
        try:
            self._plant.command_attitude(setpoint.q_ned_frd, setpoint.thrust_norm,
                                         setpoint.yaw_rate_radps)
        except ValueError as exc:
            self._counters.setpoints_rejected += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Offboard setpoint rejected: {exc}")

    def _warn(self, now: float, text: str) -> None:
        if now - self._last_warning_s >= SETPOINT_WARNING_PERIOD_S:
            self._last_warning_s = now
            self._statustext(mavlink.MAV_SEVERITY_WARNING, text)
