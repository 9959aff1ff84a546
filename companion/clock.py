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

    Each telemetry timestamp is paired with the wall time it arrived (`observe`). Over a sliding
    window of recent pairs the clock estimates the rate (vehicle s per wall s, the simulator's
    speed factor) from the oldest and newest pair, and the offset from the pair that arrived with
    the least delay (the largest `vehicle - rate * wall`), since transport only ever delays a
    sample. `now_s()` extrapolates from that line and never runs backwards. When telemetry stops
    the clock keeps running at the last rate, so timeouts measured on it still expire.

    Before the first sample `now_s()` raises: a vehicle clock without a vehicle has no time.
    """

    def __init__(self, wall: Clock | None = None, *, window_s: float = 2.0,
                 min_rate: float = 0.05, max_rate: float = 100.0) -> None:
        """`window_s`: wall span of samples used for the fit, s; `min_rate`/`max_rate`: bounds on
        the estimated speed factor (guards against a wild first estimate)."""
        self._wall = wall if wall is not None else WallClock()
        self._window_s = window_s
        self._min_rate = min_rate
        self._max_rate = max_rate
        self._samples: deque[tuple[float, float]] = deque()   # (wall_s, vehicle_s)
        self._rate = 1.0
        self._offset_s = 0.0           # vehicle_s = offset_s + rate * wall_s
        self._last_now_s = float("-inf")
        self._lock = threading.Lock()

    @property
    def started(self) -> bool:
        """True once a telemetry timestamp has been observed."""
        with self._lock:
            return bool(self._samples)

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
            if self._samples and vehicle_time_s < self._samples[-1][1] - 1.0:
                self._samples.clear()
                self._last_now_s = float("-inf")
            self._samples.append((wall_s, vehicle_time_s))
            while self._samples and wall_s - self._samples[0][0] > self._window_s:
                self._samples.popleft()
            (w0, v0), (w1, v1) = self._samples[0], self._samples[-1]
            if w1 - w0 > 0.05 and v1 > v0:
                self._rate = min(max((v1 - v0) / (w1 - w0), self._min_rate), self._max_rate)
            self._offset_s = max(v - self._rate * w for w, v in self._samples)

    def now_s(self) -> float:
        wall_s = self._wall.now_s()
        with self._lock:
            if not self._samples:
                raise RuntimeError("vehicle clock: no telemetry timestamp received yet")
            t_s = max(self._offset_s + self._rate * wall_s, self._last_now_s)
            self._last_now_s = t_s
            return t_s

    def wall_per_clock_s(self) -> float:
        return 1.0 / self.rate

    async def sleep_until(self, t_s: float) -> None:
        # Re-check after each wall sleep: the rate estimate may change while we sleep.
        while True:
            remaining_s = t_s - self.now_s()
            if remaining_s <= 0.0:
                return
            await asyncio.sleep(remaining_s * self.wall_per_clock_s())


def make_clock(kind: str, wall: Clock | None = None) -> WallClock | VehicleClock:
    """`"wall"` or `"vehicle"` → a new clock."""
    if kind == "wall":
        return WallClock() if wall is None else wall  # type: ignore[return-value]
    if kind == "vehicle":
        return VehicleClock(wall)
    raise ValueError(f"clock: expected 'vehicle' or 'wall', got {kind!r}")
