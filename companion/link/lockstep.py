"""Lockstep with a simulator that waits for our steps (`sitl-plant --lockstep`).

The simulated vehicle advances its time only when our step for the tick has arrived, so a flight
is the same flight at any machine load and runs as fast as the CPU allows. Protocol (both
directions NAMED_VALUE_INT named ``LOCKSTEP``, docs/plant-server.md#lockstep):

- our **stamp**, sent after everything we had to say at a tick (the setpoint, the commands we
  awaited): ``time_boot_ms`` = the tick just stepped, ``value`` = the vehicle time (ms) at which
  our next step is due, or -1 when we stop stepping;
- the vehicle's **marker**, sent once it has run to that time, after all its telemetry up to it
  (with a LOCAL_POSITION_NED and an ATTITUDE of that instant): ``time_boot_ms`` = the tick
  reached, ``value`` = the wall timeouts it has counted (waits for us that ran out).

`LockstepClock` is the flight's clock then: its time is the tick the vehicle has reached, and
`sleep_until` is "stamp, then wait for the marker". The messages reach us in wire order through
one MAVSDK subscription (`VehicleLink` in lockstep mode; separate MAVSDK subscriptions are not
ordered with each other), so at a marker everything the vehicle sent before it has been seen:
the observation is that tick's, whatever the host's timing.

If no marker comes while the vehicle is silent for `stall_wall_s`, the clock runs on at wall
speed from the last tick (a vanished vehicle: timeouts measured on it still expire); if the
vehicle's telemetry runs past the time we asked for (it stopped waiting for us), the clock
follows that telemetry. Both are counted and reported. The watchdog runs on
`LockstepClock.watchdog_view()`, which adds the wall time our own step has taken beyond the
vehicle's lockstep timeout: a slow step on a loaded machine (the vehicle waits for it) trips
nothing, so the flight stays the same at any load, while a frozen control loop stops no clock
the watchdog reads, so MAVSDK's re-sent setpoints are still cut off (the vehicle flies them once
it stops waiting for us).
"""

from __future__ import annotations

import asyncio
import math
import threading
from typing import Awaitable, Callable

from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from companion.link.clock import Clock, WallClock

STAMP_NAME = "LOCKSTEP"
RELEASE = -1
"""Stamp value: we stop stepping (the vehicle's time stands still until the next stamp)."""
STEP_GRACE_WALL_S = 2.0
"""Wall seconds our own step may take before the watchdog counts them: the plant's default
lockstep timeout (`sitl-plant --lockstep-timeout-s`), after which it stops waiting for us."""
STALL_WALL_S = 0.5
"""Waiting for a marker with the vehicle silent this long (wall s) = the vehicle is gone."""
FREE_RUN_MARGIN_MS = 10
"""Telemetry this far past the time we asked for = the vehicle does not wait for us (the tick's
own telemetry may be a physics step past it)."""

SendStamp = Callable[[int, int], Awaitable[None]]
"""``send(tick_ms, next_ms)``: sends one stamp; returns once it is on the wire."""


def to_ms(t_s: float) -> int:
    """Vehicle seconds as whole ms, rounding up unless within 1 µs of a whole ms (a tick grid
    built by adding floats lands a hair off it)."""
    x = t_s * 1000.0
    nearest = round(x)
    return int(nearest) if abs(x - nearest) < 1e-3 else int(math.ceil(x))


class LockstepClock:
    """Vehicle time in lockstep: the tick the vehicle has reached; thread-safe reads."""

    def __init__(self, send_stamp: SendStamp, wall: Clock | None = None, *,
                 stall_wall_s: float = STALL_WALL_S) -> None:
        self._send_stamp = send_stamp
        self._wall = wall if wall is not None else WallClock()
        self._stall_wall_s = stall_wall_s
        self._lock = threading.Lock()
        self._reached_ms: int | None = None
        self._asked_ms = -1
        self._seen_ms = -1
        self._last_rx_wall_s = -math.inf
        self._stall: tuple[float, float] | None = None   # (clock s, wall s) when it began
        self._wait_began_wall_s = -math.inf
        self._marker = asyncio.Event()
        self.waiting = False
        """True while `sleep_until` waits for the vehicle."""
        self.ticks = 0
        """Markers received for ticks we asked for."""
        self.stalls = 0
        """Waits given up because the vehicle went silent."""
        self.free_runs = 0
        """Waits that ended because the vehicle's time ran past our stamp (it did not wait)."""
        self.vehicle_timeouts = 0
        """The vehicle's own count of waits for us that ran out (from its markers)."""
        self._first_wall_s: float | None = None
        self._first_clock_s = 0.0
        self._ours_since_wall_s: float | None = None   # our step began (wall s); None: waiting

    # fed by the link, in wire order ---------------------------------------------------------
    @property
    def started(self) -> bool:
        """A marker has arrived: the vehicle runs in lockstep and we know its time."""
        with self._lock:
            return self._reached_ms is not None

    def on_marker(self, t_ms: int, vehicle_timeouts: int) -> None:
        """The vehicle has reached ``t_ms`` (and sent everything up to it)."""
        with self._lock:
            if self._reached_ms is None or t_ms > self._reached_ms:
                self._reached_ms = t_ms
            self._seen_ms = max(self._seen_ms, t_ms)
            self.vehicle_timeouts = vehicle_timeouts
            self._stall = None
        self._marker.set()

    def on_telemetry(self, t_ms: int | None, wall_s: float) -> None:
        """Any message from the vehicle at host time ``wall_s``; ``t_ms``: its time_boot_ms."""
        with self._lock:
            self._last_rx_wall_s = wall_s
            if t_ms is not None:
                self._seen_ms = max(self._seen_ms, t_ms)
        if t_ms is not None and t_ms > self._asked_ms + FREE_RUN_MARGIN_MS >= FREE_RUN_MARGIN_MS:
            self._marker.set()

    # the Clock protocol ---------------------------------------------------------------------
    def now_s(self) -> float:
        with self._lock:
            if self._reached_ms is None:
                raise RuntimeError("lockstep clock: no marker from the vehicle yet")
            t = self._reached_ms / 1000.0
            if self._stall is not None:
                clock0, wall0 = self._stall
                t = max(t, clock0 + (self._wall.now_s() - wall0))
            return t

    def wall_per_clock_s(self) -> float:
        """1: in lockstep the vehicle has no rate of its own, and the limits the flight takes
        in wall time (telemetry silence, a solve that never returns) are taken at real time."""
        return 1.0

    def measured_wall_per_clock_s(self) -> float:
        """Wall seconds per vehicle second so far (the flight's real-time factor, inverted)."""
        with self._lock:
            if self._first_wall_s is None or self._reached_ms is None:
                return 1.0
            span = self._reached_ms / 1000.0 - self._first_clock_s
            return (self._wall.now_s() - self._first_wall_s) / span if span > 0 else 1.0

    def watchdog_view(self) -> "LockstepWatchdogClock":
        """The clock the watchdog reads (see the module docstring)."""
        return LockstepWatchdogClock(self)

    def watchdog_now_s(self) -> float:
        """:meth:`now_s` plus the wall seconds our current step (since `sleep_until` last
        returned) has taken beyond STEP_GRACE_WALL_S; drops back while we wait for the vehicle.
        A slow step on a loaded machine is not a stale output (the vehicle waits for it): only
        a step longer than the vehicle waits is."""
        t = self.now_s()
        with self._lock:
            if self._ours_since_wall_s is not None and not self.waiting:
                t += max(0.0, self._wall.now_s() - self._ours_since_wall_s - STEP_GRACE_WALL_S)
            return t

    def silence_wall_s(self) -> float:
        """Wall seconds the vehicle has been silent while we wait for it (0 while the step is
        ours: a vehicle in lockstep says nothing until we stamp)."""
        with self._lock:
            if self._stall is not None:
                return self._wall.now_s() - self._last_rx_wall_s
            if not self.waiting:
                return 0.0
            return self._wall.now_s() - max(self._last_rx_wall_s, self._wait_began_wall_s)

    async def sleep_until(self, t_s: float) -> None:
        """Stamp the tick reached with ``t_s`` as our next, wait until the vehicle is there."""
        target = to_ms(t_s)
        with self._lock:
            reached = self._reached_ms
            if reached is None:
                raise RuntimeError("lockstep clock: no marker from the vehicle yet")
            if self._first_wall_s is None:
                self._first_wall_s, self._first_clock_s = self._wall.now_s(), reached / 1000.0
        if target <= reached or self.now_s() >= target / 1000.0:
            with self._lock:
                self._ours_since_wall_s = self._wall.now_s()
            return
        self._marker.clear()
        self._asked_ms = target
        await self._send_stamp(reached, target)
        with self._lock:
            self._wait_began_wall_s = self._wall.now_s()
            self.waiting = True
            self._ours_since_wall_s = None
        try:
            await self._wait_for(target)
        finally:
            with self._lock:
                self.waiting = False
                self._ours_since_wall_s = self._wall.now_s()

    async def release(self) -> None:
        """Stop stepping: the vehicle's time stands still from the tick reached."""
        with self._lock:
            reached = self._reached_ms
        if reached is not None:
            await self._send_stamp(reached, RELEASE)

    # waiting -------------------------------------------------------------------------------
    async def _wait_for(self, target: int) -> None:
        while True:
            with self._lock:
                if self._reached_ms >= target:
                    self.ticks += 1
                    return
                if self._seen_ms > target + FREE_RUN_MARGIN_MS:   # it did not wait: follow it
                    self._reached_ms = self._seen_ms
                    self.free_runs += 1
                    return
                stall = self._stall
                silent = self._wall.now_s() - max(self._last_rx_wall_s, self._wait_began_wall_s)
                if stall is None and silent > self._stall_wall_s:
                    self._stall = stall = (self._reached_ms / 1000.0, self._wall.now_s())
                    self.stalls += 1
            if stall is not None and self.now_s() >= target / 1000.0:
                return
            self._marker.clear()
            try:
                await asyncio.wait_for(self._marker.wait(), 0.01)
            except asyncio.TimeoutError:
                pass


class LockstepWatchdogClock:
    """A `Clock` view of a `LockstepClock` for the watchdog: its time plus our step's wall time."""

    def __init__(self, clock: LockstepClock) -> None:
        self._clock = clock

    def now_s(self) -> float:
        return self._clock.watchdog_now_s()

    def wall_per_clock_s(self) -> float:
        return self._clock.wall_per_clock_s()

    async def sleep_until(self, t_s: float) -> None:
        await self._clock.sleep_until(t_s)


# --- decoding the raw messages the lockstep link reads in wire order --------------------------

_PX4_MAIN_MODES = {1: FlightMode.MANUAL, 2: FlightMode.ALTCTL, 3: FlightMode.POSCTL,
                   5: FlightMode.ACRO, 6: FlightMode.OFFBOARD, 7: FlightMode.STABILIZED,
                   8: FlightMode.RATTITUDE}
_PX4_AUTO_MODES = {1: FlightMode.READY, 2: FlightMode.TAKEOFF, 3: FlightMode.HOLD,
                   4: FlightMode.MISSION, 5: FlightMode.RETURN_TO_LAUNCH, 6: FlightMode.LAND,
                   8: FlightMode.FOLLOW_ME, 9: FlightMode.LAND}
PX4_MAIN_AUTO = 4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128


def px4_flight_mode(base_mode: int, custom_mode: int) -> FlightMode:
    """MAVSDK's flight mode of a PX4 HEARTBEAT (custom_mode = sub << 24 | main << 16), as
    MAVSDK's telemetry derives it."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return FlightMode.UNKNOWN
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == PX4_MAIN_AUTO:
        return _PX4_AUTO_MODES.get(sub, FlightMode.UNKNOWN)
    return _PX4_MAIN_MODES.get(main, FlightMode.UNKNOWN)


def heartbeat_armed(base_mode: int) -> bool:
    """HEARTBEAT base_mode: MAV_MODE_FLAG_SAFETY_ARMED."""
    return bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


def landed_state(value: int) -> LandedState:
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE: the same numbers as MAVSDK's)."""
    try:
        return LandedState(value)
    except ValueError:
        return LandedState.UNKNOWN
