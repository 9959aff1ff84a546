"""WallClock and VehicleClock, driven by a scripted wall time."""

import asyncio

import pytest

from companion.link.clock import TickGrid, VehicleClock, WallClock, make_clock


class ScriptedWall:
    def __init__(self):
        self.t = 100.0

    def now_s(self):
        return self.t

    def wall_per_clock_s(self):
        return 1.0


def test_vehicle_clock_requires_a_timestamp():
    with pytest.raises(RuntimeError, match="no telemetry"):
        VehicleClock(ScriptedWall()).now_s()


@pytest.mark.parametrize("speed", [1.0, 3.0, 5.0])
def test_vehicle_clock_follows_a_sped_up_vehicle(speed):
    wall = ScriptedWall()
    clock = VehicleClock(wall)
    for k in range(50):                    # samples every 10 ms of wall, 1-4 ms transport delay
        wall.t = 100.0 + 0.01 * k + 0.001 * (1 + k % 4)
        clock.observe(7.0 + speed * 0.01 * k)
    assert clock.rate == pytest.approx(speed, rel=0.05)
    wall.t = 100.0 + 0.01 * 49 + 0.02      # 20 ms of wall after the last true sample
    assert clock.now_s() == pytest.approx(7.0 + speed * (0.49 + 0.02), abs=0.002 * speed)
    assert clock.wall_per_clock_s() == pytest.approx(1.0 / speed, rel=0.05)


def test_rate_is_not_guessed_from_a_short_span():
    wall = ScriptedWall()
    clock = VehicleClock(wall, min_span_s=0.3)
    clock.observe(0.0)
    wall.t += 0.05
    clock.observe(1.0)          # a burst: 1 s of vehicle time in 50 ms of wall
    assert clock.rate == 1.0


def test_vehicle_clock_never_runs_backwards_and_restarts_on_reboot():
    wall = ScriptedWall()
    clock = VehicleClock(wall)
    clock.observe(10.0)
    wall.t += 0.1
    clock.observe(10.1)
    t1 = clock.now_s()
    clock.observe(10.05)                   # a late, older sample
    assert clock.now_s() >= t1
    wall.t += 0.1
    clock.observe(0.2)                     # vehicle rebooted: time starts again
    assert clock.now_s() == pytest.approx(0.2)


def test_vehicle_clock_keeps_running_when_telemetry_stops():
    wall = ScriptedWall()
    clock = VehicleClock(wall)
    for k in range(50):
        wall.t = 100.0 + 0.01 * k
        clock.observe(2.0 * 0.01 * k)
    wall.t += 1.0
    assert clock.now_s() == pytest.approx(2.0 * 0.49 + 2.0, rel=0.01)


def test_sleep_until_on_a_fast_vehicle_takes_less_wall_time():
    clock = VehicleClock()
    clock.observe(0.0)

    async def run():
        loop = asyncio.get_running_loop()
        start = loop.time()
        # feed a 4x vehicle for a while so the rate is learnt
        for k in range(1, 41):
            await asyncio.sleep(0.01)
            clock.observe((loop.time() - start) * 4.0)
        t0 = clock.now_s()
        w0 = loop.time()
        await clock.sleep_until(t0 + 0.4)
        return loop.time() - w0, clock.now_s() - t0

    wall_s, vehicle_s = asyncio.run(run())
    assert vehicle_s >= 0.4
    assert wall_s < 0.25                   # ~0.1 s of wall for 0.4 s of a 4x vehicle


def test_wall_clock_and_factory():
    assert isinstance(make_clock("wall"), WallClock)
    assert isinstance(make_clock("vehicle"), VehicleClock)
    with pytest.raises(ValueError, match="clock"):
        make_clock("sundial")
    t = iter([1.0, 2.5])
    c = WallClock(lambda: next(t))
    assert (c.now_s(), c.now_s()) == (1.0, 2.5)


def test_a_burst_of_late_samples_does_not_push_the_clock_ahead():
    """A stalled event loop hands over 0.5 s of samples at once; the clock must stay on time."""
    wall = ScriptedWall()
    clock = VehicleClock(wall)
    speed = 3.0
    k = 0
    for _ in range(100):                   # 1 s of normal telemetry every 10 ms
        wall.t = 100.0 + 0.01 * k
        clock.observe(speed * 0.01 * k)
        k += 1
    stalled_at = wall.t
    wall.t = stalled_at + 0.5              # the loop was blocked for 0.5 s ...
    for j in range(1, 51):                 # ... and now processes everything queued
        clock.observe(speed * (stalled_at - 100.0 + 0.01 * j))
        wall.t += 0.0001
    for _ in range(30):                    # then normal again
        wall.t += 0.01
        true_now = speed * (wall.t - 100.0)
        clock.observe(true_now)
    assert clock.now_s() == pytest.approx(speed * (wall.t - 100.0), abs=0.05)
    assert clock.rate == pytest.approx(speed, rel=0.2)


def test_tick_grid_runs_the_latest_tick_due_and_restarts_where_the_clock_jumped_back():
    grid = TickGrid(10.0, 0.05)
    assert grid.take(10.0) == 10.0 and grid.next_s == pytest.approx(10.05)
    assert grid.take(10.051) == pytest.approx(10.05)                   # a little late: its own tick
    assert grid.take(10.23) == pytest.approx(10.2)                     # 10.1, 10.15 skipped
    assert grid.next_s == pytest.approx(10.25)                         # the deadline of 10.2
    assert grid.take(10.24) == pytest.approx(10.25)                    # early: the next tick anyway
    assert grid.take(3.0) == 3.0 and grid.next_s == pytest.approx(3.05)  # clock back: anew
