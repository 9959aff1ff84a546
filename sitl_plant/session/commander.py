"""Modes, arming, failsafe and supervision: the part of PX4's commander the plant keeps.

* Outside OFFBOARD the plant flies its own modes (hold, take-off, land, return) with its
  internal position controller; a hold that reaches the ground idles there.
* In OFFBOARD, no sign of life for COM_OF_LOSS_T starts the COM_OBL_RC_ACT failsafe
  (system_status CRITICAL until a new mode is chosen). Its default, position mode, cannot be
  flown without RC (the sticks are missing): PX4 then descends level at MPC_LAND_SPEED without
  holding position, still reporting POSCTL (ALTCTL), lands and disarms (measured on PX4 SITL:
  docs/plant-server.md), and so does the plant.
* Arming is refused without a setpoint stream in OFFBOARD, with a failed sensor, or in the air;
  ARM_DISARM with param2 = 21196 forces it. Disarming in the air is refused unless forced.
* Landed for COM_DISARM_LAND after a flight (at low thrust) disarms, and armed on the ground
  without taking off for COM_SPOOLUP_TIME + COM_DISARM_PRFLT disarms (<= 0: never; PX4 SITL
  measured: 11.1 s after arming), staying in its mode (AUTO.TAKEOFF stays AUTO.TAKEOFF).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import telemetry
from sitl_plant.modes import FlightMode
from sitl_plant.params import ParamStore
from sitl_plant.rotation import euler_from_quat, quat_from_yaw
from sitl_plant.session.common import (ACK_ACCEPTED, ACK_DENIED, ACK_TEMPORARILY_REJECTED,
                                           Result, SessionConfig, SessionCounters, StatusText, vec)
from sitl_plant.session.failures import SensorFailures
from sitl_plant.session.offboard import AttitudeSetpoint, OffboardTracker

if TYPE_CHECKING:
    from sitl_plant.plant import Plant

#: COM_OBL_RC_ACT values (PX4) -> the mode the failsafe flies. 6 (terminate) and 7 (disarm)
#: stop the motors; both are honoured because a user chose them.
OFFBOARD_LOSS_ACTIONS = {
    0: FlightMode.POSCTL,       # position mode: without RC PX4 descends (see _apply_mode)
    1: FlightMode.ALTCTL,       # altitude mode: the same
    2: FlightMode.POSCTL,       # manual: impossible without RC, flown as position mode
    3: FlightMode.AUTO_RTL,
    4: FlightMode.AUTO_LAND,
    5: FlightMode.AUTO_LOITER,
}
ACTION_TERMINATE = 6
ACTION_DISARM = 7

SUPERVISION_PERIOD_S = 0.02   # commander-style checks (take-off done, landed, disarm) at 50 Hz
FAILSAFE_CHECK_PERIOD_S = 0.1  # PX4's commander evaluates its failsafe checks at 10 Hz
TAKEOFF_DONE_MARGIN_M = 0.2   # take-off is complete within this of the target height
LANDED_THRUST_FRACTION = 0.3  # auto-disarm on landing needs thrust below this x hover
RTL_ARRIVAL_RADIUS_M = 0.5    # RTL starts to land within this of home (horizontally)


class Commander:
    """The vehicle's state machine: flight mode, armed, failsafe; tells the plant what to fly."""

    def __init__(self, plant: Plant, params: ParamStore, config: SessionConfig, counters: SessionCounters,
                 offboard: OffboardTracker, failures: SensorFailures,
                 statustext: StatusText) -> None:
        self._plant = plant
        self._params = params
        self._config = config
        self._counters = counters
        self._offboard = offboard
        self._failures = failures
        self._statustext = statustext
        start = plant.time_s
        self.mode = FlightMode.AUTO_LOITER
        self.armed = False
        self.failsafe = False
        self._taken_off_since_arming = False
        self._armed_at_s = start
        self._landed_since_s: float | None = start if plant.landed else None
        self._takeoff_height_m: float | None = 0.0  # None: a take-off that stays on the ground
        self._rtl_landing = False
        self._hold_on_ground = False
        self._hold_point: tuple[float, float, float] | None = None  # next hold, else current position
        self._mode_before_failsafe: FlightMode | None = None  # PX4 shows it again once disarmed

    # ------------------------------------------------------------------ what the wire shows

    @property
    def base_mode(self) -> int:
        """HEARTBEAT base_mode flags, as PX4 sets them for the current mode."""
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode in (FlightMode.POSCTL, FlightMode.ALTCTL):
            flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif self.mode is FlightMode.OFFBOARD:
            flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            flags |= (mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                      | mavlink.MAV_MODE_FLAG_AUTO_ENABLED)
        return flags

    @property
    def system_status(self) -> int:
        """MAV_STATE: CRITICAL in failsafe, else ACTIVE armed / STANDBY disarmed."""
        if self.failsafe:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE landed_state."""
        if self._plant.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode is FlightMode.AUTO_TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode is FlightMode.AUTO_LAND or (self.mode is FlightMode.AUTO_RTL and self._rtl_landing):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def offboard_loss_deadline_s(self) -> float | None:
        """Sim time at which the offboard-loss failsafe would start, if it is armed now: the
        first of PX4's 10 Hz failsafe checks after COM_OF_LOSS_T without a sign of life
        (PX4 SITL: "Failsafe activated" 1.056-1.06 s after the last setpoint at 1 s)."""
        last = self._offboard.last_sign_of_life_s
        if self.armed and self.mode is FlightMode.OFFBOARD and last is not None:
            lost_at = last + self._loss_timeout_s + 1e-6
            return math.ceil(lost_at / FAILSAFE_CHECK_PERIOD_S) * FAILSAFE_CHECK_PERIOD_S
        return None

    @property
    def _loss_timeout_s(self) -> float:
        return float(self._params.get("COM_OF_LOSS_T"))

    # ------------------------------------------------------------------ supervision

    def supervise(self, now: float) -> None:
        """Commander-style checks at ``now``: landed, offboard loss, take-off done, RTL arrival,
        auto-disarm."""
        plant = self._plant
        if plant.landed:
            if self._landed_since_s is None:
                self._landed_since_s = now
        else:
            self._landed_since_s = None
            if self.armed and not self._taken_off_since_arming:
                self._taken_off_since_arming = True

        loss_at = self.offboard_loss_deadline_s()
        if loss_at is not None and now >= loss_at:
            self._offboard_lost(now)

        if not self.armed:
            return
        if self.mode is FlightMode.AUTO_TAKEOFF and self._takeoff_height_m is not None:
            height = -plant.state.pos_ned_m[2]
            if height >= self._takeoff_height_m - TAKEOFF_DONE_MARGIN_M:
                n, e, _ = vec(plant.state.pos_ned_m, 3)
                self._hold_point = (n, e, -self._takeoff_height_m)
                self._statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff complete, holding")
                self._set_mode(FlightMode.AUTO_LOITER, now, announce=False)
        elif self.mode is FlightMode.AUTO_RTL and not self._rtl_landing:
            n, e, _ = plant.state.pos_ned_m
            if math.hypot(n, e) <= RTL_ARRIVAL_RADIUS_M:
                self._rtl_landing = True
                plant.command_land()
                self._statustext(mavlink.MAV_SEVERITY_INFO, "RTL: landing at home")
        if self._landed_since_s is not None:
            self._supervise_landed(now)

    def _supervise_landed(self, now: float) -> None:
        landed_for = now - self._landed_since_s
        disarm_land = float(self._params.get("COM_DISARM_LAND"))
        disarm_preflight = float(self._params.get("COM_DISARM_PRFLT"))
        if (self._taken_off_since_arming and disarm_land > 0 and landed_for >= disarm_land
                and self._low_thrust()):
            self._disarm(now, "Disarmed by landing")
        elif (not self._taken_off_since_arming and disarm_preflight > 0
              and now - max(self._armed_at_s + float(self._params.get("COM_SPOOLUP_TIME")),
                            self._landed_since_s) >= disarm_preflight):
            self._disarm(now, "Disarmed by auto preflight disarming")
        elif self._taken_off_since_arming and self.mode.holds_position and not self._hold_on_ground:
            self._apply_mode(now)  # a hold that reached the ground idles there

    def _low_thrust(self) -> bool:
        """PX4's land detector only calls it landed at low collective thrust (a vehicle pressed
        onto the ground at hover thrust is not landed): below 30 % of MPC_THR_HOVER here."""
        _, thrust = self._plant.attitude_target
        return float(thrust) <= LANDED_THRUST_FRACTION * float(self._params.get("MPC_THR_HOVER"))

    def _offboard_lost(self, now: float) -> None:
        action = int(self._params.get("COM_OBL_RC_ACT"))
        self.failsafe = True
        self._counters.failsafes += 1
        if action in (ACTION_TERMINATE, ACTION_DISARM):
            what = "terminate" if action == ACTION_TERMINATE else "disarm"
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                             f"Failsafe activated: offboard signal lost, {what}")
            self._set_mode(FlightMode.AUTO_LOITER, now, announce=False)
            self._disarm(now, "Disarmed by failsafe", keep_failsafe=True)
            return
        self._mode_before_failsafe = self.mode
        target = OFFBOARD_LOSS_ACTIONS.get(action, FlightMode.POSCTL)
        self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                         f"Failsafe activated: offboard signal lost, switching to {target.px4_name}")
        self._set_mode(target, now, announce=False)

    # ------------------------------------------------------------------ requests (commands)

    def on_setpoint(self, setpoint: AttitudeSetpoint) -> None:
        """A setpoint was accepted: fly it at once if armed in OFFBOARD."""
        if self.mode is FlightMode.OFFBOARD and self.armed:
            self._offboard.command(setpoint)

    def request_mode(self, mode: FlightMode, now: float) -> Result:
        """Switch to ``mode`` if PX4 would (OFFBOARD needs a setpoint stream)."""
        if mode is FlightMode.OFFBOARD and not self._offboard.signal_ok(now):
            return ACK_TEMPORARILY_REJECTED, "Switching to Offboard is currently not possible: no setpoints"
        if mode is FlightMode.AUTO_TAKEOFF:
            return self.takeoff(math.nan, False, now)
        self.failsafe = False
        self._set_mode(mode, now)
        return ACK_ACCEPTED, None

    def takeoff(self, altitude_m: float, relative: bool, now: float) -> Result:
        """AUTO.TAKEOFF to ``altitude_m`` (AMSL, or above home if ``relative``), as PX4's
        navigator: NaN (or ±inf) means MIS_TAKEOFF_ALT above the current height; a target below
        the current height becomes the current height ("Already higher than takeoff altitude":
        in the air the vehicle holds; on the ground it stays there, armed, until auto-disarm)."""
        current = -float(self._plant.state.pos_ned_m[2])
        if math.isfinite(altitude_m):
            height = altitude_m if relative else altitude_m - self._config.home.alt_m
        else:
            height = current + float(self._params.get("MIS_TAKEOFF_ALT"))
        self.failsafe = False
        if height < current + TAKEOFF_DONE_MARGIN_M:
            if self._plant.landed:
                self._takeoff_height_m = None
                self._set_mode(FlightMode.AUTO_TAKEOFF, now)  # sits on the ground (PX4 does)
            else:
                self._set_mode(FlightMode.AUTO_LOITER, now)
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Already higher than takeoff altitude")
            return ACK_ACCEPTED, None
        self._takeoff_height_m = height
        self._set_mode(FlightMode.AUTO_TAKEOFF, now)
        return ACK_ACCEPTED, None

    def reposition(self, lat: float, lon: float, alt: float, relative_alt: bool,
                   now: float) -> Result:
        """DO_REPOSITION: hold at (lat, lon, alt) in AUTO.LOITER; NaN keeps the current value.
        Only armed and in the air, as PX4."""
        if not self.armed or self._plant.landed:
            return ACK_TEMPORARILY_REJECTED, "Reposition command rejected: not flying"
        home = self._config.home
        n, e, d = vec(self._plant.state.pos_ned_m, 3)
        if (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0
                and (lat, lon) != (0.0, 0.0)):
            n, e = telemetry.lat_lon_to_ned(home, lat, lon)
        if math.isfinite(alt):
            d = -(alt if relative_alt else alt - home.alt_m)
        self._hold_point = (n, e, min(d, 0.0))
        self.failsafe = False
        self._set_mode(FlightMode.AUTO_LOITER, now)
        return ACK_ACCEPTED, None

    def terminate(self, now: float) -> Result:
        """DO_FLIGHTTERMINATION: motors off at once, wherever the vehicle is (PX4 terminates)."""
        self.failsafe = True
        self._disarm(now, "Flight termination active", keep_failsafe=True)
        return ACK_ACCEPTED, None

    def prearm_failure(self, now: float) -> Result | None:
        """Why arming would be refused now (result, text), or None if it would pass."""
        if self.mode is FlightMode.OFFBOARD and not self._offboard.signal_ok(now):
            return ACK_TEMPORARILY_REJECTED, "Arming denied: no offboard setpoint stream"
        failed = self._failures.prearm_text()
        if failed is not None:
            return ACK_DENIED, failed
        if not self._plant.landed:
            return ACK_DENIED, "Arming denied: vehicle not landed"
        return None

    def arm(self, now: float, forced: bool) -> Result:
        """Arm unless a pre-arm check fails (``forced`` skips them)."""
        if self.armed:
            return ACK_ACCEPTED, None
        failure = None if forced else self.prearm_failure(now)
        if failure is not None:
            return failure
        self.armed = True
        self.failsafe = False
        self._armed_at_s = now
        self._taken_off_since_arming = False
        self._statustext(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
        self._apply_mode(now)
        return ACK_ACCEPTED, None

    def disarm(self, now: float, forced: bool) -> Result:
        """Disarm on command: only landed unless ``forced``."""
        if not self.armed:
            return ACK_ACCEPTED, None
        if not forced and not self._plant.landed:
            return ACK_DENIED, "Disarming denied: not landed"
        self._disarm(now, "Disarmed by external command")
        return ACK_ACCEPTED, None

    # ------------------------------------------------------------------ mode plumbing

    def _set_mode(self, mode: FlightMode, now: float, *, announce: bool = True) -> None:
        previous = self.mode
        self.mode = mode
        if mode is FlightMode.AUTO_RTL:
            self._rtl_landing = False
        if self.armed:
            self._apply_mode(now)
        if announce and mode is not previous:
            self._statustext(mavlink.MAV_SEVERITY_INFO, f"Mode: {mode.px4_name}")

    def _apply_mode(self, now: float) -> None:
        """Tell the plant what to fly in the current mode (armed only)."""
        plant = self._plant
        state = plant.state
        yaw = euler_from_quat(vec(state.q_ned_frd, 4))[2]
        self._hold_on_ground = False
        if self.mode is FlightMode.OFFBOARD:
            if self._offboard.setpoint is not None:
                self._offboard.command(self._offboard.setpoint)
            else:
                self._idle(yaw)
        elif self.mode is FlightMode.AUTO_TAKEOFF and self._takeoff_height_m is not None:
            plant.command_takeoff(self._takeoff_height_m)
        elif self.mode is FlightMode.AUTO_TAKEOFF:
            self._idle(yaw)
        elif self.mode is FlightMode.AUTO_LAND:
            plant.command_land()
        elif self.mode is FlightMode.AUTO_RTL:
            if self._rtl_landing:
                plant.command_land()
            else:
                plant.command_position((0.0, 0.0, float(state.pos_ned_m[2])), yaw)
        elif plant.landed:
            self._idle(yaw)
            self._hold_on_ground = True
        elif self.mode in (FlightMode.POSCTL, FlightMode.ALTCTL):
            plant.command_descend()  # a manual-input mode without RC: PX4's emergency descent
        else:
            pos = self._hold_point or vec(state.pos_ned_m, 3)
            plant.command_position(pos, yaw)
        self._hold_point = None

    def _idle(self, yaw_rad: float) -> None:
        """Armed on the ground: level, motors at zero collective (PX4 spins at idle)."""
        self._plant.command_attitude(quat_from_yaw(yaw_rad), 0.0)

    def _disarm(self, now: float, reason: str, *, keep_failsafe: bool = False) -> None:
        self.armed = False
        if self.failsafe and not keep_failsafe and self._mode_before_failsafe is not None:
            self.mode = self._mode_before_failsafe  # as PX4: the user's mode once disarmed
        self._mode_before_failsafe = None
        if not keep_failsafe:
            self.failsafe = False
        self._plant.command_motors_off()
        if self.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL):
            self.mode = FlightMode.AUTO_LOITER  # PX4 falls back to hold after a landing
        self._statustext(mavlink.MAV_SEVERITY_INFO, reason)
