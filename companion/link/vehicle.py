"""The MAVSDK link to a PX4 vehicle: connection, latest-value telemetry, commands, setpoints.

MAVSDK 4.x (`mavsdk.asyncio`) facts this module is built around:

- Telemetry subscriptions have unbounded queues and do not yield the current value: one task
  per topic keeps only the latest value (`VehicleLink.state`, `.attitude`, `.flight_mode`, ...).
- Every asyncio call runs in the loop's default thread pool. Setpoints therefore go through a
  dedicated single-thread executor (`SetpointGate`) so a slow command cannot delay them.
- After `set_attitude` MAVSDK re-sends the last setpoint at 20 Hz on its own threads, forever.
  `SetpointGate` is the one door to `set_attitude`; once closed (by the flight, or by the
  watchdog thread) nothing more is sent, and `close(stop_offboard=True)` also ends MAVSDK's
  own re-sending (offboard.stop(), which requests HOLD).
- MAVSDK logs to stderr, DEBUG included: `route_mavsdk_log` sends warnings and errors to a file
  and a counter, and drops the rest.
- With ``lockstep=True`` (a simulator that waits for our steps, `lockstep.py`) position,
  attitude, armed, mode and landed state come from one raw subscription (mavlink_direct, every
  message, in wire order) instead of the telemetry plugin, whose topics are not ordered with
  each other: at the vehicle's tick marker the observation is that tick's.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, TextIO

import numpy as np

import mavsdk
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import (MavlinkDirectAsync, MavlinkDirectError,
                                                   MavlinkMessage)
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync, OffboardError, PositionNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from companion.link.clock import Clock, VehicleClock, WallClock
from companion.link.lockstep import (STAMP_NAME, LockstepClock, heartbeat_armed, landed_state,
                                     px4_flight_mode)

MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY = 5, 6
HEARTBEAT_TOPICS = frozenset({"armed", "flight_mode"})
"""Telemetry topics read from the raw HEARTBEAT instead, with its system status."""
LOCKSTEP_RAW_TOPICS = frozenset({"position_velocity_ned", "attitude_euler",
                                 "attitude_quaternion", "armed", "flight_mode", "landed_state"})
"""Telemetry topics a lockstep link reads from its raw, ordered feed instead."""


class LinkError(RuntimeError):
    """The vehicle link failed (no autopilot, command refused, ...): a clear message."""


# PX4 names of MAVSDK's flight modes, for logs and the dashboard.
PX4_MODE_NAMES = {
    FlightMode.UNKNOWN: "UNKNOWN", FlightMode.READY: "READY", FlightMode.TAKEOFF: "AUTO.TAKEOFF",
    FlightMode.HOLD: "AUTO.LOITER", FlightMode.MISSION: "AUTO.MISSION",
    FlightMode.RETURN_TO_LAUNCH: "AUTO.RTL", FlightMode.LAND: "AUTO.LAND",
    FlightMode.OFFBOARD: "OFFBOARD", FlightMode.FOLLOW_ME: "AUTO.FOLLOW_TARGET",
    FlightMode.MANUAL: "MANUAL", FlightMode.ALTCTL: "ALTCTL", FlightMode.POSCTL: "POSCTL",
    FlightMode.ACRO: "ACRO", FlightMode.STABILIZED: "STABILIZED",
    FlightMode.RATTITUDE: "RATTITUDE",
}


def mode_name(mode: FlightMode | None) -> str:
    return "NONE" if mode is None else PX4_MODE_NAMES.get(mode, mode.name)


# --- MAVSDK's own log -----------------------------------------------------------------------

class _MavsdkLogRouter:
    """Receives MAVSDK's log lines (on its threads): warnings/errors to a file, others dropped."""

    def __init__(self) -> None:
        self.file: TextIO | None = None
        self.warnings = 0
        self.last_warning = ""
        self._lock = threading.Lock()

    def __call__(self, level: Any, message: str, file: str | None, line: int) -> bool:
        if level >= mavsdk.LogLevel.WARN:
            with self._lock:
                self.warnings += 1
                self.last_warning = message
                if self.file is not None:
                    self.file.write(f"[{level.name}] {message}\n")
                    self.file.flush()
        return True   # never let MAVSDK print to stderr itself


MAVSDK_LOG = _MavsdkLogRouter()
_log_routed = False


def route_mavsdk_log(path: str | Path | None) -> None:
    """Send MAVSDK's warnings and errors to `path` (None: count them only); silence the rest."""
    global _log_routed
    with MAVSDK_LOG._lock:
        if MAVSDK_LOG.file is not None:
            MAVSDK_LOG.file.close()
        MAVSDK_LOG.file = Path(path).open("a") if path is not None else None
    if not _log_routed:
        mavsdk.log_subscribe(MAVSDK_LOG)
        _log_routed = True


# --- telemetry values -----------------------------------------------------------------------

@dataclass(frozen=True)
class StateSample:
    """A LOCAL_POSITION_NED sample."""
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    vehicle_time_s: float
    """Vehicle time when it arrived (estimated from the vehicle's attitude timestamps), s."""
    received_wall_s: float
    """Host monotonic time when it arrived, s."""

    @property
    def x(self) -> np.ndarray:
        """(6,) controller state (pos_ned_m, vel_ned_mps)."""
        return np.concatenate([self.pos_ned_m, self.vel_ned_mps])


@dataclass(frozen=True)
class AttitudeSample:
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    vehicle_time_s: float
    """The vehicle's own timestamp (ATTITUDE.time_boot_ms), s."""


# --- setpoints ------------------------------------------------------------------------------

class SetpointGate:
    """The single door through which setpoints reach MAVSDK; thread-safe. Attitude setpoints
    (our controllers), or position setpoints for PX4's own position controller.

    `send` and `close` exclude each other, so once `close` returns no setpoint can slip out
    afterwards, whichever thread (control loop, watchdog) closes it.
    """

    def __init__(self, offboard: OffboardAsync) -> None:
        # The blocking plugin under the asyncio wrapper: called from our own threads only.
        self._plugin = offboard._plugin
        self._lock = threading.Lock()
        self._open = False
        self._stream_stopped = True
        self.closed_reason = ""
        self.sent_count = 0
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="setpoints")

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> None:
        with self._lock:
            self._open = True
            self._stream_stopped = False
            self.closed_reason = ""

    def send_blocking(self, setpoint: Attitude | PositionNedYaw) -> bool:
        """Send one setpoint if the gate is open; True if it went out."""
        with self._lock:
            if not self._open:
                return False
            if isinstance(setpoint, PositionNedYaw):
                self._plugin.set_position_ned(setpoint)
            else:
                self._plugin.set_attitude(setpoint)
            self.sent_count += 1
            return True

    async def send(self, setpoint: Attitude | PositionNedYaw) -> bool:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, self.send_blocking, setpoint)

    def close(self, reason: str, *, stop_offboard: bool) -> bool:
        """Stop sending. With `stop_offboard`, also end MAVSDK's 20 Hz re-sending now
        (MAVSDK then requests HOLD; blocks up to ~2 s if the vehicle does not answer).
        Returns True if this call closed an open gate. The gate is closed at once; the blocking
        stop runs outside the lock, so a concurrent `send` returns False at once instead of
        waiting ~2 s on a vehicle that has vanished (which held up the control loop)."""
        with self._lock:
            was_open = self._open
            self._open = False
            if was_open:
                self.closed_reason = reason
            stop_now = stop_offboard and not self._stream_stopped
            if stop_now:
                self._stream_stopped = True
        if stop_now:
            try:
                self._plugin.stop()
            except Exception:   # OffboardError, or the plugin already destroyed
                pass   # the stream is stopped locally even when the HOLD request fails
        return was_open

    async def after_setpoints(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` on the setpoint thread, after every setpoint handed over before it."""
        return await asyncio.get_running_loop().run_in_executor(self._executor, fn)

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False)


# --- the link -------------------------------------------------------------------------------

class VehicleLink:
    """One MAVSDK connection to one autopilot; use `async with VehicleLink(...)`."""

    def __init__(self, connect_url: str, *, autopilot_timeout_s: float = 10.0,
                 wall: Clock | None = None, position_rate_hz: float = 50.0,
                 lockstep: bool = False) -> None:
        """``lockstep``: the vehicle waits for our steps (`sitl-plant --lockstep`); the flight
        then runs on :attr:`lockstep_clock`."""
        self.connect_url = connect_url
        self.lockstep = lockstep
        self.lockstep_clock: LockstepClock | None = None
        self._direct: MavlinkDirectAsync | None = None
        self._sysid = 0
        self.stamp_errors = 0
        """Lockstep stamps MAVSDK could not send."""
        self.autopilot_timeout_s = autopilot_timeout_s
        self.position_rate_hz = position_rate_hz
        self.wall = wall if wall is not None else WallClock()
        self.vehicle_clock = VehicleClock(self.wall)
        self.state: StateSample | None = None
        self.attitude: AttitudeSample | None = None
        self.quaternion: tuple[float, float, float, float] | None = None   # (w, x, y, z) NED->FRD
        self.armed: bool | None = None
        self.flight_mode: FlightMode | None = None
        self.landed_state: LandedState | None = None
        self.health: Any = None
        self.telemetry_errors: dict[str, int] = {}
        """Telemetry values a handler could not take, per handler and error kind."""
        self.system_status: int | None = None
        """HEARTBEAT system_status (MAV_STATE) of the autopilot; None until one arrives."""
        self.global_position: tuple[float, float, float] | None = None
        """GLOBAL_POSITION_INT: latitude deg, longitude deg, altitude m AMSL (None: not yet)."""
        self.connected = False
        self.last_rx_wall_s = -math.inf     # host time of the last telemetry message of any kind
        self.mode_changes: list[tuple[float, str]] = []   # (wall_s, PX4 mode name)
        self._listeners: list[Callable[[str], None]] = []
        self._mavsdk: Mavsdk | None = None
        self._tasks: list[asyncio.Task] = []
        self.system: Any = None
        self.telemetry: TelemetryAsync | None = None
        self.action: ActionAsync | None = None
        self.offboard: OffboardAsync | None = None
        self.param: ParamAsync | None = None
        self.gate: SetpointGate | None = None

    # lifecycle ------------------------------------------------------------------------------
    async def open(self) -> "VehicleLink":
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(self.connect_url)
        except Exception as e:
            raise LinkError(f"cannot open {self.connect_url}: {e}") from None
        system = await self._mavsdk.first_autopilot(self.autopilot_timeout_s)
        if system is None:
            raise LinkError(
                f"no autopilot heard on {self.connect_url} within {self.autopilot_timeout_s:g} s "
                "(is the vehicle or simulator running and sending to this port? PX4 SITL sends "
                "its offboard link to udpin://127.0.0.1:14540; a GCS port such as 14550 is "
                "not the offboard link)")
        self.system = system
        self.connected = True
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.param = ParamAsync(system)
        self.gate = SetpointGate(self.offboard)
        self._sysid = await system.get_system_id()
        self._direct = MavlinkDirectAsync(system)
        if self.lockstep:
            self.lockstep_clock = LockstepClock(self._send_stamp, self.wall)
        self._start_telemetry_tasks()
        # LOCAL_POSITION_NED up (PX4 default 30 Hz); ATTITUDE (100 Hz) and ATTITUDE_QUATERNION
        # (50 Hz) down: every message we subscribe to crosses into Python, holding the GIL.
        t = self.telemetry
        for set_rate, hz in ((t.set_rate_position_velocity_ned, self.position_rate_hz),
                             (t.set_rate_attitude_euler, 50.0),
                             (t.set_rate_attitude_quaternion, 10.0)):
            try:
                await set_rate(hz)
            except Exception:
                pass   # a vehicle that ignores SET_MESSAGE_INTERVAL keeps its default rate
        return self

    async def close(self) -> None:
        if self.gate is not None:
            await asyncio.get_running_loop().run_in_executor(
                None, lambda: self.gate.close("link closed", stop_offboard=True))
            self.gate.shutdown()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()
        for plugin in (self.offboard, self.action, self.telemetry, self.param, self._direct):
            if plugin is not None:
                plugin.destroy()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    async def __aenter__(self) -> "VehicleLink":
        try:
            return await self.open()
        except BaseException:
            await self.close()
            raise

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def on_event(self, listener: Callable[[str], None]) -> None:
        """Call `listener(text)` (on the event loop) on link events: mode change, (dis)connect."""
        self._listeners.append(listener)

    def _event(self, text: str) -> None:
        for listener in self._listeners:
            listener(text)

    # telemetry ------------------------------------------------------------------------------
    def _start_telemetry_tasks(self) -> None:
        t = self.telemetry
        assert t is not None
        topics: list[tuple[str, Any, Callable[[Any], None]]] = [
            ("position_velocity_ned", t.subscribe_position_velocity_ned(), self._on_position),
            ("attitude_euler", t.subscribe_attitude_euler(), self._on_euler),
            ("attitude_quaternion", t.subscribe_attitude_quaternion(), self._on_quaternion),
            ("armed", t.subscribe_armed(), self._on_armed),
            ("flight_mode", t.subscribe_flight_mode(), self._on_mode),
            ("landed_state", t.subscribe_landed_state(), self._on_landed),
            ("health", t.subscribe_health(), self._on_health),
            ("position", t.subscribe_position(), self._on_global_position),
            ("connection", self.system.is_connected_state(), self._on_connected),
        ]
        assert self._direct is not None
        if self.lockstep:   # these come from the raw feed, in wire order
            topics = [topic for topic in topics if topic[0] not in LOCKSTEP_RAW_TOPICS]
            topics.append(("lockstep", self._direct.subscribe_message(""), self._on_raw))
        else:   # armed, mode and system status from one message, so they change together
            topics = [topic for topic in topics if topic[0] not in HEARTBEAT_TOPICS]
            topics.append(("heartbeat", self._direct.subscribe_message("HEARTBEAT"),
                           self._on_heartbeat_message))
        for name, stream, handler in topics:
            self._tasks.append(asyncio.create_task(self._latest(stream, handler),
                                                   name=f"telemetry-{name}"))

    async def _latest(self, stream: Any, handler: Callable[[Any], None]) -> None:
        """Feed every value of ``stream`` to ``handler``. A value it cannot take (a malformed
        raw message: missing field, bad JSON) is counted and reported once per kind, and the
        feed goes on: a dead feed would stop the mode and armed state the safety rules need."""
        async for value in stream:
            try:
                handler(value)
            except (KeyError, ValueError, TypeError, AttributeError) as e:
                kind = f"{getattr(handler, '__name__', 'telemetry')}: {type(e).__name__}"
                self.telemetry_errors[kind] = self.telemetry_errors.get(kind, 0) + 1
                if self.telemetry_errors[kind] == 1:
                    self._event(f"link: a telemetry message could not be read ({kind}: {e}); "
                                "skipped, counted")

    def _rx(self) -> float:
        now = self.wall.now_s()
        self.last_rx_wall_s = now
        return now

    def _on_position(self, pv: Any) -> None:
        wall_s = self._rx()
        vt = self.vehicle_clock.now_s() if self.vehicle_clock.started else math.nan
        self.state = StateSample(
            np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m]),
            np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s]),
            vt, wall_s)

    def _on_euler(self, e: Any) -> None:
        wall_s = self._rx()
        vt = e.timestamp_us * 1e-6
        if e.timestamp_us > 0:
            self.vehicle_clock.observe(vt, wall_s)
        self.attitude = AttitudeSample(e.roll_deg, e.pitch_deg, e.yaw_deg, vt)

    def _on_quaternion(self, q: Any) -> None:
        wall_s = self._rx()
        if q.timestamp_us > 0:
            self.vehicle_clock.observe(q.timestamp_us * 1e-6, wall_s)
        self.quaternion = (q.w, q.x, q.y, q.z)

    # Only the streamed topics above (30-100 Hz from the vehicle) count as hearing it: MAVSDK
    # also publishes armed, mode, landed state and health from its own state, e.g. when its
    # connection times out ~3 s later, which refreshed "last heard" and delayed the loss.

    def _on_armed(self, armed: bool) -> None:
        if armed != self.armed and self.armed is not None:
            self._event(f"vehicle {'armed' if armed else 'disarmed'}")
        self.armed = armed

    def _on_mode(self, mode: FlightMode) -> None:
        if mode != self.flight_mode:
            self.mode_changes.append((self.wall.now_s(), mode_name(mode)))
            previous = self.flight_mode
            self.flight_mode = mode
            if previous is not None:
                self._event(f"mode {mode_name(previous)} -> {mode_name(mode)}")

    def _on_landed(self, state: LandedState) -> None:
        self.landed_state = state

    def _on_health(self, health: Any) -> None:
        self.health = health

    def _on_global_position(self, p: Any) -> None:
        values = (p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)
        if all(math.isfinite(v) for v in values):
            self.global_position = values

    def _on_connected(self, connected: bool) -> None:
        if connected != self.connected:
            self._event("link: vehicle " + ("connected" if connected else "disconnected"))
        self.connected = connected

    # the lockstep link: every message, in wire order ----------------------------------------
    def _on_raw(self, msg: Any) -> None:
        if msg.system_id != self._sysid or msg.component_id != 1:
            return
        handler = self._RAW_HANDLERS.get(msg.message_name)
        clock = self.lockstep_clock
        assert clock is not None
        if handler is None:
            clock.on_telemetry(None, self.wall.now_s())
            return
        handler(self, json.loads(msg.fields_json))

    def _raw_position(self, f: dict) -> None:
        wall_s = self._rx()
        self.state = StateSample(np.array([f["x"], f["y"], f["z"]], dtype=float),
                                 np.array([f["vx"], f["vy"], f["vz"]], dtype=float),
                                 f["time_boot_ms"] / 1000.0, wall_s)
        self.lockstep_clock.on_telemetry(f["time_boot_ms"], wall_s)

    def _raw_attitude(self, f: dict) -> None:
        wall_s = self._rx()
        self.attitude = AttitudeSample(math.degrees(f["roll"]), math.degrees(f["pitch"]),
                                       math.degrees(f["yaw"]), f["time_boot_ms"] / 1000.0)
        self.lockstep_clock.on_telemetry(f["time_boot_ms"], wall_s)

    def _raw_heartbeat(self, f: dict) -> None:
        self.lockstep_clock.on_telemetry(None, self.wall.now_s())
        self._heartbeat(f)

    def _on_heartbeat_message(self, msg: Any) -> None:
        if msg.system_id == self._sysid and msg.component_id == 1:
            self._heartbeat(json.loads(msg.fields_json))

    def _heartbeat(self, f: dict) -> None:
        """The autopilot's HEARTBEAT: system status, armed and mode, in that order (a failsafe's
        mode change is seen with the status that names it)."""
        self.system_status = int(f["system_status"])
        self._on_armed(heartbeat_armed(f["base_mode"]))
        self._on_mode(px4_flight_mode(f["base_mode"], f["custom_mode"]))

    @property
    def failsafe(self) -> bool:
        """PX4 reports a failsafe: armed with system status CRITICAL or EMERGENCY (PX4's
        HEARTBEAT sets CRITICAL while ``vehicle_status.failsafe``)."""
        return bool(self.armed) and self.system_status in (MAV_STATE_CRITICAL,
                                                           MAV_STATE_EMERGENCY)

    def _raw_extended_sys_state(self, f: dict) -> None:
        self.lockstep_clock.on_telemetry(None, self.wall.now_s())
        self._on_landed(landed_state(f["landed_state"]))

    def _raw_named_value_int(self, f: dict) -> None:
        clock = self.lockstep_clock
        clock.on_telemetry(None, self.wall.now_s())
        if f.get("name") == STAMP_NAME:
            clock.on_marker(int(f["time_boot_ms"]), int(f["value"]))

    _RAW_HANDLERS: dict[str, Callable[["VehicleLink", dict], None]] = {
        "LOCAL_POSITION_NED": _raw_position, "ATTITUDE": _raw_attitude,
        "HEARTBEAT": _raw_heartbeat, "EXTENDED_SYS_STATE": _raw_extended_sys_state,
        "NAMED_VALUE_INT": _raw_named_value_int,
    }

    async def _send_stamp(self, tick_ms: int, next_ms: int) -> None:
        """One lockstep stamp, on the setpoint thread (so after the step's setpoint)."""
        assert self._direct is not None and self.gate is not None
        message = MavlinkMessage(
            message_name="NAMED_VALUE_INT", target_system_id=self._sysid, target_component_id=1,
            fields_json=json.dumps({"time_boot_ms": tick_ms & 0xFFFFFFFF, "name": STAMP_NAME,
                                    "value": next_ms}))
        plugin = self._direct._plugin

        def send() -> None:
            try:
                plugin.send_message(message)
            except MavlinkDirectError:
                self.stamp_errors += 1   # the vehicle then does not step: the clock stalls
        await self.gate.after_setpoints(send)

    async def wait_for_lockstep(self, timeout_s: float) -> None:
        """Until the vehicle's first lockstep marker (wall ``timeout_s``); LinkError if none."""
        clock = self.lockstep_clock
        assert clock is not None
        deadline = self.wall.now_s() + timeout_s
        while not clock.started:
            if self.wall.now_s() > deadline:
                raise LinkError(
                    f"no lockstep marker from the vehicle within {timeout_s:g} s: is it "
                    "sitl-plant --lockstep? (PX4, or a plant without --lockstep: fly without "
                    "--lockstep)")
            await asyncio.sleep(0.02)

    async def release_lockstep(self) -> None:
        """Stop stepping: end the setpoint stream first (so that no re-sent setpoint arrives
        after the release), then the release stamp; the vehicle's time then stands still."""
        if self.lockstep_clock is None or self.gate is None:
            return
        gate = self.gate
        await asyncio.get_running_loop().run_in_executor(
            None, lambda: gate.close("lockstep released", stop_offboard=True))
        try:
            await self.lockstep_clock.release()
        except Exception:   # MavlinkDirectError, or the plugin already destroyed
            pass

    def telemetry_age_s(self) -> float:
        """Host seconds since the last streamed telemetry (position, attitude) arrived; in
        lockstep, the seconds the vehicle has been silent while we wait for it."""
        if self.lockstep_clock is not None:
            return self.lockstep_clock.silence_wall_s()
        return self.wall.now_s() - self.last_rx_wall_s

    @property
    def in_air(self) -> bool:
        return self.landed_state in (LandedState.IN_AIR, LandedState.TAKING_OFF,
                                     LandedState.LANDING)

    @property
    def on_ground(self) -> bool:
        return self.landed_state == LandedState.ON_GROUND

    def health_problems(self) -> list[str]:
        """Failed health checks, each as "what (MAVSDK flag)"; one entry before the first report.

        Checked: the IMU (the attitude estimate depends on it), the local position (the MPC's
        feedback) and PX4's own pre-arm verdict. Not the global position: PX4 does not need it
        for attitude offboard. MAVSDK 4.1 derives these from SYS_STATUS: gyro and accel from
        their health bits, local *and* global position both from the GPS bit, armable from the
        pre-arm bit (measured on the bundled plant with injected failures; docs/companion.md).
        """
        if self.health is None:
            return ["no health report received"]
        checks = (("gyro", "is_gyrometer_calibration_ok"),
                  ("accelerometer", "is_accelerometer_calibration_ok"),
                  ("local position", "is_local_position_ok"),
                  ("PX4 pre-arm checks", "is_armable"))
        return [f"{what} ({flag} false)" for what, flag in checks
                if not getattr(self.health, flag)]

    async def wait_for_telemetry(self, timeout_s: float) -> None:
        """Until position, attitude, armed, mode and landed state have all arrived."""
        deadline = self.wall.now_s() + timeout_s
        while True:
            missing = [name for name, value in (
                ("position (LOCAL_POSITION_NED)", self.state),
                ("attitude (ATTITUDE)", self.attitude), ("armed/mode (HEARTBEAT)", self.armed),
                ("flight mode (HEARTBEAT)", self.flight_mode),
                ("landed state (EXTENDED_SYS_STATE)", self.landed_state)) if value is None]
            if not missing:
                return
            if self.wall.now_s() > deadline:
                raise LinkError(f"telemetry incomplete after {timeout_s:g} s: no "
                                + ", ".join(missing))
            await asyncio.sleep(0.02)

    # parameters and commands ----------------------------------------------------------------
    async def get_param_float(self, name: str) -> float:
        assert self.param is not None
        try:
            return float(await self.param.get_param_float(name))
        except ParamError as e:
            raise LinkError(f"cannot read parameter {name}: {e.result.name}") from None

    async def _command(self, what: str, call: Callable[[], Any]) -> None:
        try:
            await call()
        except (ActionError, OffboardError) as e:
            raise LinkError(f"{what} failed: {e.result.name}") from None

    async def arm(self, *, force: bool = False) -> None:
        """Arm; `force` skips PX4's pre-arm checks (ARM_DISARM param1 1, param2 21196)."""
        assert self.action is not None
        if not force:
            await self._command("arm", self.action.arm)
            return
        # Not Action.arm_force: MAVSDK 4.1 sends it with param1 = 0, a forced *disarm*.
        sysid = await self.system.get_system_id()
        fields = {"target_system": sysid, "target_component": 1, "confirmation": 0,
                  "command": 400, "param1": 1.0, "param2": 21196.0, "param3": 0.0,
                  "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        try:
            ack = await MavlinkDirectAsync(self.system).send_command(MavlinkMessage(
                message_name="COMMAND_LONG", target_system_id=sysid, target_component_id=1,
                fields_json=json.dumps(fields)))
        except MavlinkDirectError as e:
            raise LinkError(f"forced arm failed: {e.result.name}") from None
        result = json.loads(ack.fields_json).get("result")
        if result != 0:   # MAV_RESULT_ACCEPTED
            raise LinkError(f"forced arm failed: MAV_RESULT {result}")

    async def disarm(self) -> None:
        assert self.action is not None
        await self._command("disarm", self.action.disarm)

    async def hold(self) -> None:
        assert self.action is not None
        await self._command("hold", self.action.hold)

    async def land(self) -> None:
        assert self.action is not None
        await self._command("land", self.action.land)

    async def start_offboard(self) -> None:
        assert self.offboard is not None
        await self._command("offboard start", self.offboard.start)

    def stop_resending_without_mode_change(self) -> None:
        """End MAVSDK's own 20 Hz re-sending without asking for any mode: used when someone else
        took the vehicle out of OFFBOARD and we must not fight. Destroys the offboard plugin
        (offboard control is over for this link)."""
        if self.offboard is not None:
            self.offboard.destroy()


def position_message(north_m: float, east_m: float, down_m: float,
                     yaw_deg: float) -> PositionNedYaw:
    """MAVSDK's offboard PositionNedYaw (PX4's local NED, m; yaw deg): PX4's position
    controller flies it."""
    return PositionNedYaw(north_m, east_m, down_m, yaw_deg)


def attitude_message(roll_deg: float, pitch_deg: float, yaw_deg: float,
                     thrust_norm: float) -> Attitude:
    """MAVSDK's offboard Attitude (roll/pitch/yaw deg, thrust 0..1)."""
    return Attitude(roll_deg, pitch_deg, yaw_deg, thrust_norm)
