"""The safety watchdog: a thread outside the event loop that stops stale setpoints.

MAVSDK re-sends the last attitude setpoint at 20 Hz on its own threads forever, even when our
control loop hangs or the vehicle has vanished. This thread watches two things and, when either
goes quiet, closes the `SetpointGate` and ends MAVSDK's re-sending (which also requests HOLD),
so that PX4's own offboard-loss failsafe can act:

- fresh controller output (`feed`), stale after `setpoint_timeout_s`;
- telemetry from the vehicle (`telemetry_age_wall_s()`), lost after `telemetry_timeout_s`.

Timeouts are in the flight's clock (vehicle seconds on the vehicle clock, so a sped-up simulation
trips at the same simulated time; the vehicle clock keeps running from the wall clock when the
loop or the telemetry stops) and must also have lasted `min_timeout_wall_s` of wall time (host
scheduling noise is in wall time). Telemetry silence is measured in wall time and converted with
the clock's rate. Because the thread does not need the event loop, a frozen loop cannot stop it.
"""

from __future__ import annotations

import threading
from typing import Callable

from companion.link.clock import Clock, WallClock


class Watchdog:
    """Call `start()` once; `watch()` while streaming, `feed()` after each controller output,
    `pause()` when streaming ends normally, `stop()` at the end."""

    def __init__(self, clock: Clock, close_stream: Callable[[str], None],
                 telemetry_age_wall_s: Callable[[], float], *, setpoint_timeout_s: float = 0.5,
                 telemetry_timeout_s: float = 1.0, period_wall_s: float = 0.01,
                 min_timeout_wall_s: float = 0.1,
                 on_trip: Callable[[str], None] | None = None, wall: Clock | None = None) -> None:
        """`close_stream(reason)`: blocking; stops setpoints and MAVSDK's re-sending.
        `on_trip(reason)`: called from the watchdog thread after the stream was closed.
        `wall`: the host clock the telemetry age is measured on (default: monotonic)."""
        self._clock = clock
        self._close_stream = close_stream
        self._telemetry_age_wall_s = telemetry_age_wall_s
        self.setpoint_timeout_s = setpoint_timeout_s
        self.telemetry_timeout_s = telemetry_timeout_s
        self._period_wall_s = period_wall_s
        self._min_timeout_wall_s = min_timeout_wall_s
        self._on_trip = on_trip
        self._wall_now_s = (wall if wall is not None else WallClock()).now_s
        self._lock = threading.Lock()
        self._watching = False
        self._last_feed_wall_s = 0.0
        self._last_feed_clock_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="watchdog", daemon=True)
        self.trips: list[str] = []

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def watch(self) -> None:
        """Start watching (streaming has begun); counts as a feed."""
        with self._lock:
            self._watching = True
            self._last_feed_wall_s = self._wall_now_s()
            self._last_feed_clock_s = self._clock.now_s()

    def pause(self) -> None:
        """Stop watching (streaming ended on purpose)."""
        with self._lock:
            self._watching = False

    def feed(self) -> None:
        """A fresh controller output has just been sent."""
        with self._lock:
            self._last_feed_wall_s = self._wall_now_s()
            self._last_feed_clock_s = self._clock.now_s()

    @property
    def watching(self) -> bool:
        return self._watching

    def _wall_timeout(self, clock_timeout_s: float) -> float:
        return max(clock_timeout_s * self._clock.wall_per_clock_s(), self._min_timeout_wall_s)

    def check(self, now_wall_s: float) -> str | None:
        """The trip reason at host time `now_wall_s`, or None (pure apart from the clock rate)."""
        with self._lock:
            if not self._watching:
                return None
            setpoint_age_wall = now_wall_s - self._last_feed_wall_s
            last_feed_clock_s = self._last_feed_clock_s
        setpoint_age = self._clock.now_s() - last_feed_clock_s
        if setpoint_age > self.setpoint_timeout_s and setpoint_age_wall > self._min_timeout_wall_s:
            return (f"watchdog: no fresh controller output for {setpoint_age:.2f} s "
                    f"(limit {self.setpoint_timeout_s:g} s)")
        telemetry_age = self._telemetry_age_wall_s()
        if telemetry_age > self._wall_timeout(self.telemetry_timeout_s):
            return (f"telemetry lost: nothing from the vehicle for "
                    f"{telemetry_age / self._clock.wall_per_clock_s():.2f} s "
                    f"(limit {self.telemetry_timeout_s:g} s)")
        return None

    def _run(self) -> None:
        while not self._stop.wait(self._period_wall_s):
            reason = self.check(self._wall_now_s())
            if reason is None:
                continue
            with self._lock:
                if not self._watching:
                    continue
                self._watching = False
            self.trips.append(reason)
            if self._on_trip is not None:
                self._on_trip(reason)  # first: it only schedules; closing may block ~2 s
            self._close_stream(reason)
