"""Clocks for the companion: wall time, or the vehicle's own time from its telemetry.

Everything in the companion that needs "now" takes a `Clock`; nothing calls `time.time()`.

- `WallClock`: the host's monotonic clock. Right for a real vehicle, whose time runs at wall speed.
- `VehicleClock`: follows the timestamps the vehicle puts in its telemetry (MAVLink
  `time_boot_ms`), so the control loop runs every `control_dt_s` of *vehicle* time. Flown against
  a simulator running K times faster than real time, the loop then runs K times faster too and the
  flight is the same flight, only shorter.

Both are safe to read from any thread (the watchdog thread reads them).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from typing import Callable, Protocol


class Clock(Protocol):
    """A source of "now", in seconds, for the control loop, the watchdog and the log."""

    def now_s(self) -> float:
        """Current time, s (monotonic, arbitrary origin)."""
        ...

    def wall_per_clock_s(self) -> float:
        """Wall seconds that pass per second of this clock (1 / speed factor)."""
        ...

    async def sleep_until(self, t_s: float) -> None:
        """Return once `now_s() >= t_s` (at once if already past)."""
        ...


class WallClock:
    """The host's monotonic clock. `time_fn` is injectable for tests."""

    def __init__(self, time_fn: Callable[[], float] = time.monotonic) -> None:
        self._time_fn = time_fn

    def now_s(self) -> float:
        return self._time_fn()

    def wall_per_clock_s(self) -> float:
        return 1.0

    async def sleep_until(self, t_s: float) -> None:
        delay_s = t_s - self.now_s()
        if delay_s > 0.0:
            await asyncio.sleep(delay_s)


class VehicleClock:
    """Vehicle boot time, estimated between telemetry samples from the wall clock.

    Each telemetry timestamp is paired with the wall time it arrived (`observe`). Transport and
    scheduling only ever *delay* a sample, and a stalled event loop hands over a burst of old
    samples at once, so the fit uses the upper envelope: per `bucket_s` of wall time only the
    freshest sample is kept. The rate (vehicle s per wall s: the simulator's speed factor) is
    the least-squares slope of those points over `window_s`; the offset comes from the least
    delayed of the last `offset_window_s` of samples, so a rate error moves the clock by little.
    `now_s()` extrapolates from that line and never runs backwards. When telemetry stops the
    clock keeps running at the last rate, so timeouts measured on it still expire.

    Before the first sample `now_s()` raises: a vehicle clock without a vehicle has no time.
    """

    def __init__(self, wall: Clock | None = None, *, window_s: float = 2.0,
                 min_span_s: float = 0.3, bucket_s: float = 0.02, offset_window_s: float = 0.1,
                 min_rate: float = 0.05, max_rate: float = 100.0) -> None:
        """`window_s`: wall span of the rate fit, s; `min_span_s`: the rate is estimated only
        over at least this much wall time (1.0 until then), s; `bucket_s`: wall time per fit
        point, s; `offset_window_s`: wall span of the offset estimate, s; `min_rate`/`max_rate`:
        bounds on the estimated speed factor."""
        self._wall = wall if wall is not None else WallClock()
        self._window_s = window_s
        self._min_span_s = min_span_s
        self._bucket_s = bucket_s
        self._offset_window_s = offset_window_s
        self._min_rate = min_rate
        self._max_rate = max_rate
        self._points: deque[tuple[float, float]] = deque()   # (wall_s, vehicle_s), one per bucket
        self._recent: deque[tuple[float, float]] = deque()   # raw samples, last offset_window_s
        self._rate = 1.0
        self._offset_s = 0.0           # vehicle_s = offset_s + rate * wall_s
        self._last_now_s = float("-inf")
        self._lock = threading.Lock()

    @property
    def started(self) -> bool:
        """True once a telemetry timestamp has been observed."""
        with self._lock:
            return bool(self._recent)

    @property
    def rate(self) -> float:
        """Estimated vehicle seconds per wall second (the simulator's speed factor)."""
        with self._lock:
            return self._rate

    def observe(self, vehicle_time_s: float, wall_s: float | None = None) -> None:
        """Record that a telemetry sample stamped `vehicle_time_s` arrived at wall time `wall_s`
        (default: now). A timestamp that jumps backwards (vehicle rebooted) restarts the fit."""
        wall_s = self._wall.now_s() if wall_s is None else wall_s
        with self._lock:
            if self._recent and vehicle_time_s < max(v for _, v in self._recent) - 1.0:
                self._points.clear()
                self._recent.clear()
                self._last_now_s = float("-inf")
            self._recent.append((wall_s, vehicle_time_s))
            while wall_s - self._recent[0][0] > self._offset_window_s:
                self._recent.popleft()
            bucket = int(wall_s // self._bucket_s)
            if self._points and bucket == int(self._points[-1][0] // self._bucket_s):
                w_last, v_last = self._points[-1]
                if vehicle_time_s - self._rate * wall_s > v_last - self._rate * w_last:
                    self._points[-1] = (wall_s, vehicle_time_s)   # less delayed than the kept one
            else:
                self._points.append((wall_s, vehicle_time_s))
                while wall_s - self._points[0][0] > self._window_s:
                    self._points.popleft()
                self._fit_rate()
            self._offset_s = max(v - self._rate * w for w, v in self._recent)

    def _fit_rate(self) -> None:
        if len(self._points) < 3 or self._points[-1][0] - self._points[0][0] < self._min_span_s:
            return
        w = [p[0] for p in self._points]
        v = [p[1] for p in self._points]
        w_mean = sum(w) / len(w)
        v_mean = sum(v) / len(v)
        sww = sum((wi - w_mean) ** 2 for wi in w)
        swv = sum((wi - w_mean) * (vi - v_mean) for wi, vi in zip(w, v))
        if sww > 0.0 and swv > 0.0:
            self._rate = min(max(swv / sww, self._min_rate), self._max_rate)

    def now_s(self) -> float:
        wall_s = self._wall.now_s()
        with self._lock:
            if not self._recent:
                raise RuntimeError("vehicle clock: no telemetry timestamp received yet")
            t_s = max(self._offset_s + self._rate * wall_s, self._last_now_s)
            self._last_now_s = t_s
            return t_s

    def wall_per_clock_s(self) -> float:
        return 1.0 / self.rate

    async def sleep_until(self, t_s: float, max_chunk_wall_s: float = 0.01) -> None:
        # Sleep in short chunks and re-check: the rate estimate may change meanwhile, and a
        # simulator that stalls must not make us oversleep once it runs again.
        while True:
            remaining_s = t_s - self.now_s()
            if remaining_s <= 0.0:
                return
            await asyncio.sleep(min(remaining_s * self.wall_per_clock_s(), max_chunk_wall_s))


class TickGrid:
    """Control ticks at ``anchor + k dt`` on a clock's time (s), so that a loop samples the same
    times whatever its wake-up jitter: a late wake-up runs the latest tick due and skips the
    ones missed; the grid restarts where the clock jumped back."""

    def __init__(self, start_s: float, dt_s: float) -> None:
        self._anchor, self._dt, self._k = start_s, dt_s, 0

    @property
    def next_s(self) -> float:
        """The next tick (s): what to sleep until, and the deadline of the tick just taken."""
        return self._anchor + self._k * self._dt

    def take(self, now_s: float) -> float:
        """The tick to run on waking at ``now_s`` (s)."""
        if now_s < self._anchor + (self._k - 2) * self._dt:
            self._anchor, self._k = now_s, 0
        self._k = max(self._k, math.floor((now_s - self._anchor) / self._dt))
        tick = self._anchor + self._k * self._dt
        self._k += 1
        return tick


def make_clock(kind: str, wall: Clock | None = None) -> WallClock | VehicleClock:
    """`"wall"` or `"vehicle"` → a new clock."""
    if kind == "wall":
        return WallClock() if wall is None else wall  # type: ignore[return-value]
    if kind == "vehicle":
        return VehicleClock(wall)
    raise ValueError(f"clock: expected 'vehicle' or 'wall', got {kind!r}")
