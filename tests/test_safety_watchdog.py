"""The watchdog thread on its own: stale controller output and silent telemetry."""

import threading
import time

from companion.link.clock import WallClock
from companion.link.watchdog import Watchdog


class FastClock:
    """A clock running 5x faster than the wall."""

    def now_s(self):
        return time.monotonic() * 5.0

    def wall_per_clock_s(self):
        return 0.2


def test_check_is_a_function_of_time():
    now = [0.0]
    rx = [0.0]
    wd = Watchdog(WallClock(lambda: now[0]), lambda reason: None, lambda: now[0] - rx[0],
                  setpoint_timeout_s=0.5, telemetry_timeout_s=1.0,
                  wall=WallClock(lambda: now[0]))
    assert wd.check(0.0) is None                      # not watching yet
    wd.watch()
    now[0] = 0.4
    assert wd.check(0.4) is None
    wd.feed()
    now[0] = 0.85
    assert wd.check(0.85) is None
    now[0] = 0.95
    assert "no fresh controller output" in wd.check(0.95)
    wd.feed()
    now[0] = 1.1                                       # telemetry silent since t=0
    assert "telemetry lost" in wd.check(1.1)
    wd.pause()
    assert wd.check(5.0) is None


def test_thread_closes_the_stream_when_the_loop_stops_feeding():
    closed = []
    tripped = threading.Event()
    wd = Watchdog(FastClock(), closed.append, lambda: 0.0, setpoint_timeout_s=0.5,
                  period_wall_s=0.005, min_timeout_wall_s=0.02, on_trip=lambda r: tripped.set())
    wd.start()
    try:
        wd.watch()
        for _ in range(20):               # a live loop: fed every 20 ms wall (< 0.1 s wall)
            time.sleep(0.02)
            wd.feed()
        assert closed == []
        t0 = time.monotonic()
        assert tripped.wait(2.0)          # the loop "froze": tripped after ~0.5/5 s of wall
        assert 0.08 < time.monotonic() - t0 < 0.5
        assert len(closed) == 1 and "no fresh controller output" in closed[0]
        time.sleep(0.1)
        assert len(closed) == 1           # trips once, then stops watching
    finally:
        wd.stop()
