"""The simulated PX4 vehicle's MAVLink session: pure, sans-I/O, on simulated time.

In the shape of aioquic's connection: datagrams and ``now`` (simulated seconds) go in, datagrams
and a timer come out; only the asyncio adapter (``server.py``) touches sockets and clocks.

    session.receive_datagram(data, link, addr, now)
    session.handle_timer(now)            # when now >= session.get_timer()
    for link, addr, data in session.datagrams_to_send(now): ...

The session owns the :class:`~sitl_plant.plant.Plant` and advances it to ``now`` before every
event, so physics, stream timers, the offboard proof-of-life and loss timeouts, failsafe and
auto-disarm all run on the same simulated clock. The rules it keeps, as PX4 does:

* HEARTBEAT at 1 Hz per link: quadrotor, PX4, base_mode / custom_mode in PX4's encoding,
  system_status STANDBY / ACTIVE / CRITICAL (failsafe).
* Offboard: each valid SET_ATTITUDE_TARGET that carries thrust is a sign of life. OFFBOARD is
  refused (TEMPORARILY_REJECTED) unless signs of life arrived at >= 2 Hz for the last second.
  In OFFBOARD, no sign of life for COM_OF_LOSS_T starts the COM_OBL_RC_ACT failsafe.
  NaN, inf and out-of-range setpoints are dropped, counted, and never reach the plant.
* Outside OFFBOARD the plant flies its own modes (hold, take-off, land, return) with its
  internal position controller; landed for COM_DISARM_LAND after a flight disarms, and armed on
  the ground without taking off for COM_DISARM_PRFLT disarms.
* Commands are answered with COMMAND_ACK (DO_SET_MODE twice: ACCEPTED on receipt, then the
  result), filtered on target system/component; parameters with PX4 names and INT32 bytewise.
* STATUSTEXT goes only to links on which a ground-station (MAV_TYPE_GCS) heartbeat was heard.
* Malformed datagrams are counted and ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import streams, telemetry
from sitl_plant.mavlink_codec import LinkCodec, statustext_messages, thrust_body_of
from sitl_plant.modes import (
    MANUAL_INPUT_MAIN_MODES,
    FlightMode,
    mode_from_request,
    requested_mode_name,
)
from sitl_plant.params import (
    WIND_PARAMS,
    ParamError,
    ParamStore,
    decode_wire_value,
    parameter_specs,
)
from sitl_plant.rotation import euler_from_quat, quat_from_yaw
from sitl_plant.streams import LINK_GCS, LINK_OFFBOARD, StreamSchedule
from sitl_plant.telemetry import Home, Snapshot

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
FORCE_MAGIC = 21196  # ARM_DISARM param2 that forces arming/disarming, as PX4
ACK_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
ACK_TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
ACK_DENIED = mavlink.MAV_RESULT_DENIED
ACK_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
ACK_FAILED = mavlink.MAV_RESULT_FAILED

TYPEMASK_ROLL_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
TYPEMASK_PITCH_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
TYPEMASK_YAW_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
TYPEMASK_THRUST_BODY_SET = 32  # ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET (missing in pymavlink 2.4.50)
TYPEMASK_THROTTLE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
TYPEMASK_ATTITUDE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

#: COM_OBL_RC_ACT values (PX4) -> the mode the failsafe flies. 6 (terminate) and 7 (disarm)
#: stop the motors; both are honoured because a user chose them.
OFFBOARD_LOSS_ACTIONS = {
    0: FlightMode.POSCTL,       # position mode: hold (no RC here, sticks centred)
    1: FlightMode.ALTCTL,       # altitude mode: hold (no RC here)
    2: FlightMode.POSCTL,       # manual: impossible without RC, held as position mode
    3: FlightMode.AUTO_RTL,
    4: FlightMode.AUTO_LAND,
    5: FlightMode.AUTO_LOITER,
}
ACTION_TERMINATE = 6
ACTION_DISARM = 7

#: MAV_CMD_INJECT_FAILURE units the plant honours -> (SYS_STATUS sensor bit, PX4's pre-arm text).
#: A failed sensor stays present and enabled but loses its health bit; physics flies on truth.
SENSOR_FAILURES = {
    mavlink.FAILURE_UNIT_SENSOR_GYRO: (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, "Gyro Sensor 0 missing"),
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: (mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                                        "Accel Sensor 0 missing"),
    mavlink.FAILURE_UNIT_SENSOR_MAG: (mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, "Compass Sensor 0 missing"),
    mavlink.FAILURE_UNIT_SENSOR_BARO: (mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
                                       "Barometer 0 missing"),
    mavlink.FAILURE_UNIT_SENSOR_GPS: (mavlink.MAV_SYS_STATUS_SENSOR_GPS,
                                      "No valid global position estimate"),
}
FAILURE_UNIT_NAMES = {mavlink.FAILURE_UNIT_SENSOR_GYRO: "gyro", mavlink.FAILURE_UNIT_SENSOR_ACCEL: "accel",
                      mavlink.FAILURE_UNIT_SENSOR_MAG: "mag", mavlink.FAILURE_UNIT_SENSOR_BARO: "baro",
                      mavlink.FAILURE_UNIT_SENSOR_GPS: "gps"}

SUPERVISION_PERIOD_S = 0.02   # commander-style checks (take-off done, landed, disarm) at 50 Hz
TAKEOFF_DONE_MARGIN_M = 0.2   # take-off is complete within this of the target height
LANDED_THRUST_FRACTION = 0.3  # auto-disarm on landing needs thrust below this x hover
RTL_ARRIVAL_RADIUS_M = 0.5    # RTL starts to land within this of home (horizontally)
SETPOINT_WARNING_PERIOD_S = 1.0
QUATERNION_NORM_TOLERANCE = 0.1

Address = tuple[str, int]
Datagram = tuple[str, Address, bytes]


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


@dataclass(frozen=True)
class LogStatus:
    """Session state that accompanies a batch of ground-truth records (constant within it)."""

    mode: str
    armed: bool
    failsafe: bool
    sp_rx_t_s: float
    sp_rx_count: int
    sp_rejected_count: int


@dataclass
class SessionCounters:
    """Cumulative counts, for logs, tests and the shutdown summary."""

    datagrams_received: int = 0
    malformed: int = 0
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


@dataclass(frozen=True)
class _AttitudeSetpoint:
    q_ned_frd: tuple[float, float, float, float]
    thrust_norm: float
    yaw_rate_radps: float | None


@dataclass
class _Link:
    name: str
    peer: Address
    codec: LinkCodec
    schedule: StreamSchedule
    gcs_heard: bool = False


class PlantSession:
    """One simulated PX4 vehicle on two MAVLink links (offboard API and ground station)."""

    def __init__(self, plant, vehicle, config: SessionConfig = SessionConfig(), *,
                 scenario_names: Iterable[str] = (), scenario_loader=None,
                 wind_builder=None) -> None:
        """
        plant: a :class:`sitl_plant.plant.Plant` at rest on the ground.
        vehicle: its :class:`~sitl_plant.vehicle.VehicleParams` (parameter values).
        scenario_names: bundled scenario names, indexed by SIM_WIND_SCEN.
        scenario_loader: name -> Scenario (for SIM_WIND_SCEN).
        wind_builder: ``wind_from_params``-like callable (for SIM_WIND_*).
        """
        self.plant = plant
        self.vehicle = vehicle
        self.config = config
        self._scenario_names = list(scenario_names)
        self._scenario_loader = scenario_loader
        self._wind_builder = wind_builder
        self.params = ParamStore(parameter_specs(vehicle, config.instance, self._scenario_names))
        for name, value in config.param_overrides:
            self.params.set(name, value, force=True)
        self.system_id = int(self.params.get("MAV_SYS_ID"))
        self.counters = SessionCounters()
        self.last_handler_error = ""

        start = plant.time_s
        self._now = start
        self._links = {
            LINK_OFFBOARD: _Link(LINK_OFFBOARD, config.offboard_peer,
                                 LinkCodec(self.system_id, COMPONENT_ID),
                                 StreamSchedule(LINK_OFFBOARD, start)),
            LINK_GCS: _Link(LINK_GCS, config.gcs_peer, LinkCodec(self.system_id, COMPONENT_ID),
                            StreamSchedule(LINK_GCS, start)),
        }
        self._outbox: list[Datagram] = []
        self._log_batches: list[tuple[list, LogStatus]] = []
        self._statustext_id = 0

        # Vehicle state machine.
        self.mode = FlightMode.AUTO_LOITER
        self.armed = False
        self.failsafe = False
        self._taken_off_since_arming = False
        self._armed_at_s = start
        self._landed_since_s: float | None = start if plant.landed else None
        self._takeoff_height_m = 0.0
        self._rtl_landing = False
        self._hold_on_ground = False
        self._hold_point: tuple[float, float, float] | None = None  # next hold, else current position
        self._next_supervision_s = start

        # Offboard signal.
        self._setpoint: _AttitudeSetpoint | None = None
        self._signal_last_s: float | None = None
        self._signal_start_s: float | None = None
        self.sp_rx_t_s = math.nan
        self._last_setpoint_warning_s = -math.inf

        # Injected failures: FAILURE_UNIT_* currently off (MAV_CMD_INJECT_FAILURE).
        self.failed_units: set[int] = set()

        # Battery.
        self._battery_consumed_mah = 0.0
        self._battery_current_a = 0.0

        self.plant.command_motors_off()
        overridden = {name for name, _ in config.param_overrides}
        if overridden & WIND_PARAMS:
            self._apply_wind_params()
        elif self.params.get("SIM_WIND_SCEN") >= 0:
            self._apply_scenario_param()

    # ------------------------------------------------------------------ the sans-I/O interface

    def receive_datagram(self, data: bytes, link: str, addr: Address, now: float) -> None:
        """Handle one UDP datagram that arrived on ``link`` from ``addr`` at sim time ``now``.

        Whatever fell due before ``now`` (a loss timeout, a stream slot) runs first, so events
        keep their simulated order even when the timer has not fired yet.
        """
        self.handle_timer(now)
        state = self._links[link]
        state.peer = addr
        self.counters.datagrams_received += 1
        decoded = state.codec.decode(data)
        self.counters.malformed += decoded.malformed
        for message in decoded.messages:
            self.counters.messages_received += 1
            self._handle_message(message, state, now)
        self._supervise(now)

    def handle_timer(self, now: float) -> None:
        """Run what is due up to sim time ``now``: physics, checks, telemetry.

        Deadlines that passed since the last call are run in time order, each with the state at
        its own time, so a late call (an event loop wakes with millisecond granularity, which
        at 10x is 10 ms of flight) still streams at the configured rates. A call more than
        ``config.max_catch_up_s`` late skips the missed deadlines instead (counted in
        ``counters.late_timers``), as an overloaded PX4 would.
        """
        if now - self._earliest_deadline() > self.config.max_catch_up_s:
            self.counters.late_timers += 1
            self._run_deadline(now)
            return
        while True:
            t = self._earliest_deadline()
            if t > now:
                break
            self._run_deadline(t)
        self._advance(now)
        self._supervise(now)

    def _earliest_deadline(self) -> float:
        timer = self._next_supervision_s
        for state in self._links.values():
            timer = min(timer, state.schedule.next_due_s())
        return timer

    def _run_deadline(self, t: float) -> None:
        self._advance(t)
        if t >= self._next_supervision_s:
            self._next_supervision_s = t + SUPERVISION_PERIOD_S
        self._supervise(t)
        snapshot = None
        for state in self._links.values():
            due = state.schedule.due(t)
            if not due:
                continue
            if snapshot is None:
                snapshot = self.snapshot()
            for msg_id in due:
                self._send(state, telemetry.BUILDERS[msg_id](snapshot))

    def get_timer(self) -> float:
        """Sim time at which :meth:`handle_timer` must run next."""
        timer = self._earliest_deadline()
        if self.armed and self.mode is FlightMode.OFFBOARD and self._signal_last_s is not None:
            timer = min(timer, self._signal_last_s + self._loss_timeout_s + 1e-6)
        return timer

    def datagrams_to_send(self, now: float) -> list[Datagram]:
        """(link, address, bytes) to send now; empties the outbox."""
        out, self._outbox = self._outbox, []
        self.counters.datagrams_sent += len(out)
        return out

    def pop_log_batches(self) -> list[tuple[list, LogStatus]]:
        """Ground-truth records produced since the last call, each batch with its session state."""
        batches, self._log_batches = self._log_batches, []
        return batches

    # ------------------------------------------------------------------ state queries

    @property
    def now(self) -> float:
        """Latest sim time the session has seen."""
        return self._now

    def offboard_signal_ok(self, now: float) -> bool:
        """True if setpoints with thrust have been arriving at >= 2 Hz for the last second."""
        if self._signal_last_s is None or self._signal_start_s is None:
            return False
        return (now - self._signal_last_s <= self.config.signal_max_gap_s
                and now - self._signal_start_s >= self.config.signal_window_s - 1e-9)

    def link_peer(self, link: str) -> Address:
        """Where ``link`` currently sends."""
        return self._links[link].peer

    @property
    def base_mode(self) -> int:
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
        if self.failsafe:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        if self.plant.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode is FlightMode.AUTO_TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode is FlightMode.AUTO_LAND or (self.mode is FlightMode.AUTO_RTL and self._rtl_landing):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def log_status(self) -> LogStatus:
        return LogStatus(self.mode.px4_name, self.armed, self.failsafe, self.sp_rx_t_s,
                         self.counters.setpoints_accepted, self.counters.setpoints_rejected)

    def snapshot(self) -> Snapshot:
        """Telemetry view of the vehicle now."""
        state = self.plant.state
        q = _vec(state.q_ned_frd, 4)
        target_q, target_thrust = self.plant.attitude_target
        _, air_vel = self.plant.wind_now
        voltage, remaining = self._battery_voltage_and_remaining()
        return Snapshot(
            t_s=self.plant.time_s,
            pos_ned_m=_vec(state.pos_ned_m, 3),
            vel_ned_mps=_vec(state.vel_ned_mps, 3),
            acc_ned_mps2=_vec(state.acc_ned_mps2, 3),
            q_ned_frd=q,
            euler_rad=euler_from_quat(q),
            rates_frd_radps=_vec(state.rates_frd_radps, 3),
            air_vel_ned_mps=_vec(air_vel, 3),
            target_q_ned_frd=_vec(target_q, 4),
            target_thrust_norm=float(target_thrust),
            base_mode=self.base_mode,
            custom_mode=self.mode.custom_mode,
            system_status=self.system_status,
            landed_state=self.landed_state,
            battery_voltage_v=voltage,
            battery_current_a=self._battery_current_a,
            battery_consumed_mah=self._battery_consumed_mah,
            battery_remaining_pct=remaining,
            home=self.config.home,
            prearm_ok=self.armed or self._prearm_failure(self._now) is None,
            gravity_mps2=self.vehicle.gravity_mps2,
            unix_time_at_boot_s=self.config.unix_time_at_boot_s,
            unhealthy_sensors=self._unhealthy_sensor_bits(),
            gps_fix_type=(mavlink.GPS_FIX_TYPE_NO_GPS
                          if mavlink.FAILURE_UNIT_SENSOR_GPS in self.failed_units
                          else mavlink.GPS_FIX_TYPE_3D_FIX),
        )

    def _unhealthy_sensor_bits(self) -> int:
        bits = 0
        for unit in self.failed_units:
            bits |= SENSOR_FAILURES[unit][0]
        return bits

    # ------------------------------------------------------------------ time

    @property
    def _loss_timeout_s(self) -> float:
        return float(self.params.get("COM_OF_LOSS_T"))

    def _advance(self, now: float) -> None:
        if now <= self._now:
            return
        status = self.log_status()
        if now > self.plant.time_s:
            t0 = self.plant.time_s
            records = self.plant.advance(now)
            if records:
                self._log_batches.append((records, status))
            self._integrate_battery(self.plant.time_s - t0)
        self._now = now

    # ------------------------------------------------------------------ supervision (commander)

    def _supervise(self, now: float) -> None:
        landed = self.plant.landed
        if landed:
            if self._landed_since_s is None:
                self._landed_since_s = now
        else:
            self._landed_since_s = None
            if self.armed and not self._taken_off_since_arming:
                self._taken_off_since_arming = True

        if (self.armed and self.mode is FlightMode.OFFBOARD and self._signal_last_s is not None
                and now - self._signal_last_s > self._loss_timeout_s):
            self._offboard_lost(now)

        if not self.armed:
            return
        if self.mode is FlightMode.AUTO_TAKEOFF:
            height = -self.plant.state.pos_ned_m[2]
            if height >= self._takeoff_height_m - TAKEOFF_DONE_MARGIN_M:
                n, e, _ = _vec(self.plant.state.pos_ned_m, 3)
                self._hold_point = (n, e, -self._takeoff_height_m)
                self._statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff complete, holding")
                self._set_mode(FlightMode.AUTO_LOITER, now, announce=False)
        elif self.mode is FlightMode.AUTO_RTL and not self._rtl_landing:
            n, e, _ = self.plant.state.pos_ned_m
            if math.hypot(n, e) <= RTL_ARRIVAL_RADIUS_M:
                self._rtl_landing = True
                self.plant.command_land()
                self._statustext(mavlink.MAV_SEVERITY_INFO, "RTL: landing at home")
        if self._landed_since_s is not None:
            landed_for = now - self._landed_since_s
            disarm_land = float(self.params.get("COM_DISARM_LAND"))
            disarm_preflight = float(self.params.get("COM_DISARM_PRFLT"))
            if (self._taken_off_since_arming and disarm_land > 0 and landed_for >= disarm_land
                    and self._low_thrust()):
                self._disarm(now, "Disarmed by landing")
            elif (not self._taken_off_since_arming and disarm_preflight > 0
                  and now - max(self._armed_at_s, self._landed_since_s) >= disarm_preflight):
                self._disarm(now, "Disarmed by auto preflight disarming")
            elif self._taken_off_since_arming and self.mode.holds_position and not self._hold_on_ground:
                self._apply_mode(now)  # a hold that reached the ground idles there

    def _low_thrust(self) -> bool:
        """PX4's land detector only calls it landed at low collective thrust (a vehicle pressed
        onto the ground at hover thrust is not landed): below 30 % of MPC_THR_HOVER here."""
        _, thrust = self.plant.attitude_target
        return float(thrust) <= LANDED_THRUST_FRACTION * float(self.params.get("MPC_THR_HOVER"))

    def _offboard_lost(self, now: float) -> None:
        action = int(self.params.get("COM_OBL_RC_ACT"))
        self.failsafe = True
        self.counters.failsafes += 1
        if action in (ACTION_TERMINATE, ACTION_DISARM):
            what = "terminate" if action == ACTION_TERMINATE else "disarm"
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                             f"Failsafe activated: offboard signal lost, {what}")
            self._set_mode(FlightMode.AUTO_LOITER, now, announce=False)
            self._disarm(now, "Disarmed by failsafe", keep_failsafe=True)
            return
        target = OFFBOARD_LOSS_ACTIONS.get(action, FlightMode.POSCTL)
        self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                         f"Failsafe activated: offboard signal lost, switching to {target.px4_name}")
        self._set_mode(target, now, announce=False)

    # ------------------------------------------------------------------ modes and arming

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
        plant = self.plant
        state = plant.state
        yaw = euler_from_quat(_vec(state.q_ned_frd, 4))[2]
        self._hold_on_ground = False
        if self.mode is FlightMode.OFFBOARD:
            if self._setpoint is not None:
                self._command_setpoint(self._setpoint)
            else:
                self._idle(yaw)
        elif self.mode is FlightMode.AUTO_TAKEOFF:
            plant.command_takeoff(self._takeoff_height_m)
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
        else:
            pos = self._hold_point or _vec(state.pos_ned_m, 3)
            plant.command_position(pos, yaw)
        self._hold_point = None

    def _idle(self, yaw_rad: float) -> None:
        """Armed on the ground: level, motors at zero collective (PX4 spins at idle)."""
        self.plant.command_attitude(quat_from_yaw(yaw_rad), 0.0)

    def _prearm_failure(self, now: float) -> tuple[int, str] | None:
        """Why arming would be refused now (result, text), or None if it would pass."""
        if self.mode is FlightMode.OFFBOARD and not self.offboard_signal_ok(now):
            return ACK_TEMPORARILY_REJECTED, "Arming denied: no offboard setpoint stream"
        if self.failed_units:
            return ACK_DENIED, f"Preflight Fail: {SENSOR_FAILURES[min(self.failed_units)][1]}"
        if not self.plant.landed:
            return ACK_DENIED, "Arming denied: vehicle not landed"
        return None

    def _arm(self, now: float, forced: bool) -> tuple[int, str | None]:
        if self.armed:
            return ACK_ACCEPTED, None
        failure = None if forced else self._prearm_failure(now)
        if failure is not None:
            return failure
        self.armed = True
        self.failsafe = False
        self._armed_at_s = now
        self._taken_off_since_arming = False
        self._statustext(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
        self._apply_mode(now)
        return ACK_ACCEPTED, None

    def _disarm(self, now: float, reason: str, *, keep_failsafe: bool = False) -> None:
        self.armed = False
        if not keep_failsafe:
            self.failsafe = False
        self.plant.command_motors_off()
        if self.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_TAKEOFF, FlightMode.AUTO_RTL):
            self.mode = FlightMode.AUTO_LOITER  # PX4 falls back to hold after a landing
        self._statustext(mavlink.MAV_SEVERITY_INFO, reason)

    # ------------------------------------------------------------------ incoming messages

    def _handle_message(self, message, link: _Link, now: float) -> None:
        msg_id = message.get_msgId()
        handler = _HANDLERS.get(msg_id)
        if handler is None:
            return
        try:
            handler(self, message, link, now)
        except Exception as exc:  # a bug must not stop the vehicle; counted and kept for the log
            self.counters.handler_errors += 1
            self.last_handler_error = f"{message.get_type()}: {type(exc).__name__}: {exc}"

    def _targets_us(self, target_system: int, target_component: int) -> bool:
        ok = (target_system in (0, self.system_id)
              and target_component in (0, COMPONENT_ID))
        if not ok:
            self.counters.wrong_target += 1
        return ok

    def _on_heartbeat(self, message, link: _Link, now: float) -> None:
        if message.type == mavlink.MAV_TYPE_GCS:
            link.gcs_heard = True

    def _on_set_attitude_target(self, message, link: _Link, now: float) -> None:
        if not self._targets_us(message.target_system, message.target_component):
            return
        setpoint, alive, reason = self._parse_setpoint(message)
        if setpoint is None:
            self.counters.setpoints_rejected += 1
            if now - self._last_setpoint_warning_s >= SETPOINT_WARNING_PERIOD_S:
                self._last_setpoint_warning_s = now
                self._statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Offboard setpoint rejected: {reason}")
            return
        self.counters.setpoints_accepted += 1
        self.sp_rx_t_s = now
        self._setpoint = setpoint
        if alive:
            if self._signal_last_s is None or now - self._signal_last_s > self.config.signal_max_gap_s:
                self._signal_start_s = now
            self._signal_last_s = now
        if self.mode is FlightMode.OFFBOARD and self.armed:
            self._command_setpoint(setpoint)

    def _on_unsupported_setpoint(self, message, link: _Link, now: float) -> None:
        """Position/velocity/acceleration setpoints: not flown here (PX4 would); said once a second."""
        if not self._targets_us(message.target_system, message.target_component):
            return
        self.counters.unsupported_setpoints += 1
        if now - self._last_setpoint_warning_s >= SETPOINT_WARNING_PERIOD_S:
            self._last_setpoint_warning_s = now
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"{message.get_type()} is not supported: use SET_ATTITUDE_TARGET")

    def _parse_setpoint(self, message) -> tuple[_AttitudeSetpoint | None, bool, str]:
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
        return _AttitudeSetpoint(q, thrust, yaw_rate), alive, ""

    def _command_setpoint(self, setpoint: _AttitudeSetpoint) -> None:
        try:
            self.plant.command_attitude(setpoint.q_ned_frd, setpoint.thrust_norm,
                                        setpoint.yaw_rate_radps)
        except ValueError as exc:  # the plant's own checks are the last line of defence
            self.counters.setpoints_rejected += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Offboard setpoint rejected: {exc}")

    # commands ----------------------------------------------------------------------------------

    def _on_command_long(self, message, link: _Link, now: float) -> None:
        if not self._targets_us(message.target_system, message.target_component):
            return
        params = (message.param1, message.param2, message.param3, message.param4,
                  message.param5, message.param6, message.param7)
        self._command(message, message.command, params, link, now, relative_alt=False)

    def _on_command_int(self, message, link: _Link, now: float) -> None:
        if not self._targets_us(message.target_system, message.target_component):
            return
        relative = message.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                     mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        params = (message.param1, message.param2, message.param3, message.param4,
                  message.x * 1e-7, message.y * 1e-7, message.z)
        self._command(message, message.command, params, link, now, relative_alt=relative)

    def _command(self, message, command: int, p: tuple, link: _Link, now: float, *,
                 relative_alt: bool) -> None:
        self.counters.commands += 1
        sender = (message.get_srcSystem(), message.get_srcComponent())
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            # PX4's receiver acks on receipt; the commander then acks with the result.
            self._ack(link, sender, command, ACK_ACCEPTED)
            result, text = self._do_set_mode(p, now)
        elif command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            result, text = self._arm_disarm(p, now)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result, text = self._takeoff(p[6], relative_alt, now)
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result, text = self._request_mode(FlightMode.AUTO_LAND, now)
        elif command == mavlink.MAV_CMD_DO_REPOSITION:
            result, text = self._reposition(p, relative_alt, now)
        elif command == mavlink.MAV_CMD_DO_FLIGHTTERMINATION:
            result, text = self._terminate(p[0], now)
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, text = self._request_mode(FlightMode.AUTO_RTL, now)
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result, text = self._request_message(_round(p[0]), link, now), None
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, text = self._request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, link, now), None
        elif command == mavlink.MAV_CMD_GET_HOME_POSITION:
            result, text = self._request_message(streams.HOME_POSITION, link, now), None
        elif command == mavlink.MAV_CMD_INJECT_FAILURE:
            result, text = self._inject_failure(p)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = link.schedule.set_interval(_round(p[0]), p[1], now)
            result, text = (ACK_ACCEPTED if ok else ACK_FAILED), None
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = _round(p[0])
            interval = link.schedule.interval_s(msg_id)
            interval_us = -1 if interval is None else int(round(interval * 1e6))
            if msg_id not in streams.STREAMABLE:
                interval_us = 0
            self._send(link, mavlink.MAVLink_message_interval_message(msg_id, interval_us))
            result, text = ACK_ACCEPTED, None
        else:
            result, text = ACK_UNSUPPORTED, None
        self._ack(link, sender, command, result)
        if text:
            severity = (mavlink.MAV_SEVERITY_INFO if result == ACK_ACCEPTED
                        else mavlink.MAV_SEVERITY_CRITICAL)
            self._statustext(severity, text)

    def _ack(self, link: _Link, sender: tuple[int, int], command: int, result: int) -> None:
        self._send(link, mavlink.MAVLink_command_ack_message(command, result, 0, 0, *sender))

    def _arm_disarm(self, p: tuple, now: float) -> tuple[int, str | None]:
        forced = _round(p[1]) == FORCE_MAGIC
        if _round(p[0]) == 1:
            return self._arm(now, forced)
        if not self.armed:
            return ACK_ACCEPTED, None
        if not forced and not self.plant.landed:
            return ACK_DENIED, "Disarming denied: not landed"
        self._disarm(now, "Disarmed by external command")
        return ACK_ACCEPTED, None

    def _do_set_mode(self, p: tuple, now: float) -> tuple[int, str | None]:
        base_mode, main_mode, sub_mode = _round(p[0]), _round(p[1]), _round(p[2])
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return ACK_DENIED, "Mode change denied: only PX4 custom modes are supported"
        mode = mode_from_request(main_mode, sub_mode)
        name = requested_mode_name(main_mode, sub_mode)
        if main_mode in MANUAL_INPUT_MAIN_MODES:
            return ACK_TEMPORARILY_REJECTED, f"Switching to {name} is currently not possible: no RC"
        if mode is None:
            return ACK_DENIED, f"Switching to {name} is not supported by this plant"
        return self._request_mode(mode, now)

    def _request_mode(self, mode: FlightMode, now: float) -> tuple[int, str | None]:
        if mode is FlightMode.OFFBOARD and not self.offboard_signal_ok(now):
            return ACK_TEMPORARILY_REJECTED, "Switching to Offboard is currently not possible: no setpoints"
        if mode is FlightMode.AUTO_TAKEOFF:
            return self._takeoff(math.nan, False, now)
        self.failsafe = False
        self._set_mode(mode, now)
        return ACK_ACCEPTED, None

    def _takeoff(self, altitude_m: float, relative: bool, now: float) -> tuple[int, str | None]:
        if math.isfinite(altitude_m):
            height = altitude_m if relative else altitude_m - self.config.home.alt_m
        else:
            height = float(self.params.get("MIS_TAKEOFF_ALT"))
        current = -float(self.plant.state.pos_ned_m[2])
        self.failsafe = False
        if not self.plant.landed and current >= height - TAKEOFF_DONE_MARGIN_M:
            self._set_mode(FlightMode.AUTO_LOITER, now)
            return ACK_ACCEPTED, "Already higher than takeoff altitude"
        self._takeoff_height_m = height
        self._set_mode(FlightMode.AUTO_TAKEOFF, now)
        return ACK_ACCEPTED, None

    def _reposition(self, p: tuple, relative_alt: bool, now: float) -> tuple[int, str | None]:
        """DO_REPOSITION: hold at (lat p[4], lon p[5], alt p[6]) in AUTO.LOITER; NaN keeps the
        current value. Only armed and in the air, as PX4."""
        if not self.armed or self.plant.landed:
            return ACK_TEMPORARILY_REJECTED, "Reposition command rejected: not flying"
        n, e, d = _vec(self.plant.state.pos_ned_m, 3)
        lat, lon, alt = p[4], p[5], p[6]
        if (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0
                and (lat, lon) != (0.0, 0.0)):
            n, e = telemetry.lat_lon_to_ned(self.config.home, lat, lon)
        if math.isfinite(alt):
            d = -(alt if relative_alt else alt - self.config.home.alt_m)
        self._hold_point = (n, e, min(d, 0.0))
        self.failsafe = False
        self._set_mode(FlightMode.AUTO_LOITER, now)
        return ACK_ACCEPTED, None

    def _terminate(self, param1: float, now: float) -> tuple[int, str | None]:
        """DO_FLIGHTTERMINATION: motors off at once, wherever the vehicle is (PX4 terminates)."""
        if not param1 > 0.5:
            return ACK_ACCEPTED, None
        self.failsafe = True
        self._disarm(now, "Flight termination active", keep_failsafe=True)
        return ACK_ACCEPTED, None

    def _inject_failure(self, p: tuple) -> tuple[int, str | None]:
        """MAV_CMD_INJECT_FAILURE (param1 FAILURE_UNIT, param2 FAILURE_TYPE, param3 instance,
        0 = all): denied unless SYS_FAILURE_EN = 1, as PX4. Sensor units OFF or OK (restore);
        other units and failure types are UNSUPPORTED. The plant has one of each sensor."""
        if int(self.params.get("SYS_FAILURE_EN")) != 1:
            return ACK_DENIED, "Failure injection disabled (SYS_FAILURE_EN = 0)"
        unit, failure_type, instance = _round(p[0]), _round(p[1]), _round(p[2])
        if (unit not in SENSOR_FAILURES or instance not in (0, 1)
                or failure_type not in (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF)):
            return ACK_UNSUPPORTED, None
        name = FAILURE_UNIT_NAMES[unit]
        if failure_type == mavlink.FAILURE_TYPE_OFF:
            self.failed_units.add(unit)
            return ACK_ACCEPTED, f"Failure injected: {name} off"
        self.failed_units.discard(unit)
        return ACK_ACCEPTED, f"Failure cleared: {name} ok"

    def _request_message(self, msg_id: int, link: _Link, now: float) -> int:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(link, self._autopilot_version())
        elif msg_id in telemetry.BUILDERS:
            self._send(link, telemetry.BUILDERS[msg_id](self.snapshot()))
        else:
            return ACK_DENIED
        return ACK_ACCEPTED

    def _autopilot_version(self):
        capabilities = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                        | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        flight_sw = (1 << 24) | (15 << 16) | (0 << 8) | 0  # reported as PX4 1.15.0 (dev)
        uid = 0x53494D504C414E00 | (self.config.instance & 0xFF)  # "SIMPLAN" + instance
        return mavlink.MAVLink_autopilot_version_message(
            capabilities, flight_sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)

    # parameters --------------------------------------------------------------------------------

    def _on_param_request_read(self, message, link: _Link, now: float) -> None:
        if not self._targets_us(message.target_system, message.target_component):
            return
        if message.param_index >= 0:
            name = self.params.name_at(message.param_index)
        else:
            name = message.param_id if message.param_id in self.params else None
        if name is not None:  # PX4 does not answer unknown names
            self._send(link, self._param_value(name))

    def _on_param_request_list(self, message, link: _Link, now: float) -> None:
        if not self._targets_us(message.target_system, message.target_component):
            return
        for name in self.params.names:
            self._send(link, self._param_value(name))

    def _on_param_set(self, message, link: _Link, now: float) -> None:
        if not self._targets_us(message.target_system, message.target_component):
            return
        name = message.param_id
        if name not in self.params:
            return
        spec = self.params.spec(name)
        try:
            value = decode_wire_value(spec.param_type, message.param_value)
            previous = self.params.get(name)
            self.params.set(name, value)
            self._on_param_changed(name, previous, now)
        except ParamError as exc:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Parameter rejected: {exc}")
            self._send(link, self._param_value(name))
            return
        for state in self._links.values():  # PX4 announces a change on every link
            self._send(state, self._param_value(name))

    def _param_value(self, name: str):
        spec = self.params.spec(name)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), self.params.wire_value(name), spec.param_type, len(self.params),
            self.params.index_of(name))

    def _on_param_changed(self, name: str, previous, now: float) -> None:
        if name in WIND_PARAMS:
            try:
                self._apply_wind_params()
            except ValueError as exc:
                self.params.set(name, previous, force=True)
                raise ParamError(f"{name}: {exc}") from None
        elif name == "SIM_WIND_SCEN":
            self._apply_scenario_param()

    def _apply_wind_params(self) -> None:
        """Rebuild the wind from SIM_WIND_* / SIM_GUST_* and give it to the plant at once."""
        if self._wind_builder is None:
            return
        get = self.params.get
        scenario = self._wind_builder(
            get("SIM_WIND_SPD"), get("SIM_WIND_DIR"), get("SIM_WIND_TURB"),
            gust_mps=get("SIM_GUST_SPD"), gust_start_s=get("SIM_GUST_START"),
            gust_end_s=get("SIM_GUST_END"),
            acts_as="force" if get("SIM_WIND_ACTS") == 1 else "velocity")
        self.plant.set_scenario(scenario, time_origin_s=0.0)  # gust times are sim time
        self.params.set("SIM_WIND_SCEN", -1, force=True)
        self._statustext(mavlink.MAV_SEVERITY_INFO, f"Wind: {scenario.description}")

    def _apply_scenario_param(self) -> None:
        index = int(self.params.get("SIM_WIND_SCEN"))
        if index < 0 or self._scenario_loader is None or index >= len(self._scenario_names):
            return
        name = self._scenario_names[index]
        self.plant.set_scenario(self._scenario_loader(name))
        self._statustext(mavlink.MAV_SEVERITY_INFO, f"Wind scenario: {name}")

    # other -------------------------------------------------------------------------------------

    def _on_mission_request_list(self, message, link: _Link, now: float) -> None:
        """No missions, fences or rally points here: an empty list, so ground stations move on."""
        if not self._targets_us(message.target_system, message.target_component):
            return
        self._send(link, mavlink.MAVLink_mission_count_message(
            message.get_srcSystem(), message.get_srcComponent(), 0, message.mission_type))

    def _on_timesync(self, message, link: _Link, now: float) -> None:
        if message.tc1 == 0:  # a request: answer with our time, as PX4
            self._send(link, mavlink.MAVLink_timesync_message(int(round(self.plant.time_s * 1e9)),
                                                              message.ts1))

    # ------------------------------------------------------------------ outgoing

    def _send(self, link: _Link, message) -> None:
        self._outbox.append((link.name, link.peer, link.codec.encode(message)))

    def _statustext(self, severity: int, text: str) -> None:
        """Queue STATUSTEXT to every link where a ground station has said hello (as PX4)."""
        targets = [state for state in self._links.values() if state.gcs_heard]
        if not targets:
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        for message in statustext_messages(severity, text, self._statustext_id):
            for state in targets:
                self._send(state, message)

    # ------------------------------------------------------------------ battery

    def _integrate_battery(self, dt_s: float) -> None:
        rotor = self.plant.state.rotor_thrust_n
        thrust_share = float(sum(rotor)) / self.vehicle.thrust_max_n
        self._battery_current_a = (0.4 + 30.0 * thrust_share) if self.armed else 0.4
        self._battery_consumed_mah += self._battery_current_a * dt_s / 3.6

    def _battery_voltage_and_remaining(self) -> tuple[float, int]:
        remaining = max(0.0, 1.0 - self._battery_consumed_mah / self.config.battery_capacity_mah)
        voltage = 4.0 * (3.5 + 0.7 * remaining) - 0.01 * self._battery_current_a
        return voltage, int(round(100.0 * remaining))


_HANDLERS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: PlantSession._on_heartbeat,
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: PlantSession._on_set_attitude_target,
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG: PlantSession._on_command_long,
    mavlink.MAVLINK_MSG_ID_COMMAND_INT: PlantSession._on_command_int,
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: PlantSession._on_param_request_read,
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: PlantSession._on_param_request_list,
    mavlink.MAVLINK_MSG_ID_PARAM_SET: PlantSession._on_param_set,
    mavlink.MAVLINK_MSG_ID_TIMESYNC: PlantSession._on_timesync,
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: PlantSession._on_mission_request_list,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: PlantSession._on_unsupported_setpoint,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: PlantSession._on_unsupported_setpoint,
}


def _vec(values, n: int) -> tuple:
    return tuple(float(values[i]) for i in range(n))


def _round(value: float) -> int:
    return int(round(value)) if math.isfinite(value) else -1
