"""Lockstep (`sitl-plant --lockstep`, `fly(FlightOptions(lockstep=True))`): simulated time
advances only when the companion's step for the tick has arrived, so a flight is the same
flight, bit for bit, at any speed and machine load (docs/plant-server.md#lockstep).

The pure parts are scripted (the session's stamps and setpoints, the companion's clock); the
rest runs the real plant server on 127.0.0.1 with a raw pymavlink client, and full flights with
real MAVSDK in seeded Dryden turbulence.
"""

from __future__ import annotations

import asyncio
import io
import math
import time
from contextlib import redirect_stderr
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import fast_config
from server_harness import (LEVEL, MavClient, PlantProcess, SessionDriver, free_udp_port,
                            free_udp_socket, read_truth, truth_meta)

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
STAMP = b"LOCKSTEP"


# --- the plant's session, scripted ----------------------------------------------------------

def lockstep_driver() -> SessionDriver:
    from sitl_plant.server import ServerOptions, build_session
    d = SessionDriver(build_session(ServerOptions(lockstep=True)))
    d.run_until(0.0)
    return d


def stamp(d: SessionDriver, tick_ms: int, next_ms: int) -> None:
    d.deliver(mavlink.MAVLink_named_value_int_message(tick_ms, STAMP, next_ms))


def run_to_limit(d: SessionDriver) -> None:
    """What the server does after a stamp: every deadline up to the limit at its own time; at
    the limit the session sends the tick (its telemetry and marker) and waits."""
    d.run_until(d.session.lockstep.limit_s)
    d.now = d.session.now


def step(d: SessionDriver, thrust: float | None, dt_ms: int = 50) -> None:
    """One companion step at the tick the plant stands at: a setpoint, the stamp, the run."""
    if thrust is not None:
        d.setpoint(LEVEL, thrust)
    now_ms = round(d.session.now * 1000)
    stamp(d, now_ms, now_ms + dt_ms)
    run_to_limit(d)


def test_time_stands_still_until_a_stamp_and_then_runs_to_its_value():
    d = lockstep_driver()
    d.run_until(5.0)     # the timers alone do not move a lockstep plant
    assert d.session.now == 0.0 and d.session.plant.time_s == 0.0
    stamp(d, 0, 120)
    run_to_limit(d)
    assert d.session.now == pytest.approx(0.12)
    marker = d.messages("NAMED_VALUE_INT")[-1]
    assert (marker.name, marker.time_boot_ms, marker.value) == ("LOCKSTEP", 120, 0)
    # the tick's own position and attitude come right before the marker
    last = [m.get_type() for _, _, m in d.sent[-3:]]
    assert last == ["ATTITUDE", "LOCAL_POSITION_NED", "NAMED_VALUE_INT"]
    assert d.sent[-2][2].time_boot_ms == 120
    stamp(d, 100, 200)   # a stamp for another tick than the one waited for
    assert d.session.lockstep.counters.stale_stamps == 1
    assert d.session.lockstep.state.value == "blocked"


def test_a_stamp_flies_the_step_setpoint_not_a_resend_that_raced_it():
    d = lockstep_driver()
    assert d.arm() == [ACCEPTED]
    for _ in range(25):
        step(d, 0.25)
    assert d.set_mode(6) == [ACCEPTED, ACCEPTED]   # 1.25 s of stamped setpoints: a stream
    step(d, 0.25)
    accepted = d.session.counters.setpoints_accepted
    # MAVSDK's timer copied the old setpoint, the step's new one overtook it on the wire:
    d.setpoint(LEVEL, 0.25)
    d.setpoint(LEVEL, 0.5)
    d.setpoint(LEVEL, 0.25)
    step(d, None)
    assert d.session.offboard.setpoint.thrust_norm == 0.5
    assert d.session.plant.attitude_target[1] == pytest.approx(0.5)
    assert d.session.counters.setpoints_accepted == accepted + 1   # one per stamp
    # a re-send that arrives while the plant runs between ticks is dropped, not flown
    now_ms = round(d.session.now * 1000)
    stamp(d, now_ms, now_ms + 50)
    d.setpoint(LEVEL, 0.25)
    run_to_limit(d)
    assert d.session.lockstep.counters.resends_dropped == 1
    assert d.session.plant.attitude_target[1] == pytest.approx(0.5)
    # re-sends while it waits re-confirm the setpoint in force (and are a sign of life)
    d.setpoint(LEVEL, 0.5)
    step(d, None)
    assert d.session.offboard.sp_rx_t_s == pytest.approx(d.session.now - 0.05)


def test_release_holds_time_and_a_timeout_runs_free_with_the_latest_setpoint():
    d = lockstep_driver()
    step(d, None)
    stamp(d, 50, -1)
    assert d.session.lockstep.state.value == "waiting"
    assert d.session.lockstep.counters.releases == 1
    step(d, 0.2)
    d.setpoint(LEVEL, 0.375)
    d.session.lockstep_timeout(d.session.now)
    assert d.session.lockstep.state.value == "free" and d.session.log_status().lockstep_timeouts == 1
    assert d.session.offboard.setpoint.thrust_norm == 0.375
    d.setpoint(LEVEL, 0.625)     # running free: flown on arrival, as without lockstep
    assert d.session.offboard.setpoint.thrust_norm == 0.625


# --- the companion's clock, scripted --------------------------------------------------------

class ManualWall:
    def __init__(self) -> None:
        self.t = 100.0

    def now_s(self) -> float:
        return self.t

    def wall_per_clock_s(self) -> float:
        return 1.0

    async def sleep_until(self, t_s: float) -> None:
        self.t = max(self.t, t_s)


def test_lockstep_clock_waits_for_the_marker_then_stalls_when_the_vehicle_is_gone():
    from companion.link.lockstep import STEP_GRACE_WALL_S, LockstepClock, to_ms

    assert to_ms(0.15000000000000002) == 150 and to_ms(1 / 30) == 34 and to_ms(0.0499999999) == 50

    async def scenario() -> None:
        wall, sent = ManualWall(), []

        async def send(tick_ms: int, next_ms: int) -> None:
            sent.append((tick_ms, next_ms))

        clock = LockstepClock(send, wall, stall_wall_s=0.5)
        clock.on_marker(0, 0)
        waiting = asyncio.create_task(clock.sleep_until(0.05))
        await asyncio.sleep(0.03)
        assert sent == [(0, 50)] and not waiting.done() and clock.waiting
        clock.on_telemetry(50, wall.t)          # the tick's telemetry: not yet the marker
        await asyncio.sleep(0.03)
        assert not waiting.done() and clock.silence_wall_s() == 0.0
        clock.on_marker(50, 0)
        await asyncio.wait_for(waiting, 1.0)
        assert clock.now_s() == 0.05 and clock.silence_wall_s() == 0.0   # our turn now
        watchdog = clock.watchdog_view()        # our own step's wall time counts for it ...
        wall.t += 0.3
        assert clock.now_s() == 0.05 and watchdog.now_s() == 0.05   # ... past the plant's wait
        wall.t += STEP_GRACE_WALL_S
        assert clock.now_s() == 0.05 and watchdog.now_s() == pytest.approx(0.35)
        wall.t -= 0.3 + STEP_GRACE_WALL_S
        await clock.sleep_until(0.05)           # already there: no stamp
        assert len(sent) == 1
        waiting = asyncio.create_task(clock.sleep_until(0.1))
        await asyncio.sleep(0.03)
        wall.t += 0.6                           # the vehicle stays silent
        await asyncio.sleep(0.03)
        assert clock.stalls == 1 and clock.now_s() == pytest.approx(0.05, abs=1e-9)
        assert clock.silence_wall_s() == pytest.approx(0.6)
        wall.t += 0.06                          # stalled: the clock runs on at wall speed
        await asyncio.wait_for(waiting, 1.0)
        assert clock.now_s() == pytest.approx(0.11)
        clock.on_marker(120, 0)                 # it is back
        assert clock.now_s() == pytest.approx(0.12) and clock.silence_wall_s() == 0.0
        waiting = asyncio.create_task(clock.sleep_until(0.17))
        await asyncio.sleep(0.02)
        clock.on_telemetry(400, wall.t)         # it runs past our stamp: it stopped waiting
        await asyncio.wait_for(waiting, 1.0)
        assert clock.free_runs == 1 and clock.now_s() == pytest.approx(0.4)

    asyncio.run(scenario())


# --- the plant server with a raw client -----------------------------------------------------

def next_marker(client: MavClient, after_ms: int, timeout_s: float = 3.0):
    return client.wait_type("NAMED_VALUE_INT", timeout_s,
                            lambda m: m.name == "LOCKSTEP" and m.time_boot_ms > after_ms)


def raw_steps(client: MavClient, start_ms: int, count: int, thrust: float = 0.2) -> int:
    """``count`` companion steps of 50 ms (setpoint, stamp, wait for the marker)."""
    t = start_ms
    for _ in range(count):
        client.set_attitude(LEVEL, thrust)
        client.send(mavlink.MAVLink_named_value_int_message(t, STAMP, t + 50))
        marker = next_marker(client, t)
        assert marker is not None and marker.time_boot_ms == t + 50
        t += 50
    return t


@pytest.fixture
def raw_plant(tmp_path):
    """A lockstep plant at full speed with a short timeout, and a GCS-type raw client."""
    sock = free_udp_socket()
    log = tmp_path / "truth.csv"
    proc = PlantProcess("--lockstep", "--speed-factor", "0", "--lockstep-timeout-s", "0.4",
                        offboard_remote_port=sock.getsockname()[1],
                        gcs_remote_port=free_udp_port(), log_path=log)
    with proc:
        client = MavClient(sock, proc.ready.offboard_local)
        try:
            client.heartbeat()
            first = client.wait_type("NAMED_VALUE_INT", 3.0)
            assert first is not None and (first.name, first.time_boot_ms) == ("LOCKSTEP", 0)
            yield proc, client, log
        finally:
            client.close()
    assert proc.returncode == 0


def test_resent_setpoints_without_a_stamp_do_not_advance_time(raw_plant):
    proc, client, log = raw_plant
    assert "lockstep=on" in proc.ready_line
    client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert client.wait_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == ACCEPTED
    t = raw_steps(client, 0, 3)
    client.poll(0.0)
    end = time.monotonic() + 0.3            # below the 0.4 s timeout: MAVSDK-like re-sends only
    while time.monotonic() < end:
        client.set_attitude(LEVEL, 0.2)
        client.poll(0.05)
    client.poll(0.0)
    stamped = [m.time_boot_ms for m in client._pending if hasattr(m, "time_boot_ms")]
    assert not stamped or max(stamped) <= t, "time moved without a stamp"
    client.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    now = client.wait_type("ATTITUDE", 2.0)   # alive, and still at the tick
    assert now is not None and now.time_boot_ms == t
    t = raw_steps(client, t, 1)             # the next stamp moves it again
    assert proc.stop() == 0
    truth = read_truth(log)
    assert truth["t_s"][-1] == pytest.approx(t / 1000.0, abs=0.0021)
    assert truth["sp_rx_count"][-1] == 4 and truth["lockstep_timeouts"].max() == 0
    assert "0 timeouts" in proc.stderr
    assert truth_meta(log)["lockstep_result"].startswith("held")


def test_a_client_that_stops_stepping_is_marked_and_the_plant_runs_free(raw_plant):
    proc, client, log = raw_plant
    t = raw_steps(client, 0, 3)
    text = client.wait_type("STATUSTEXT", 2.0, lambda m: "Lockstep" in m.text)
    assert text is not None                 # after the 0.4 s wall timeout
    client.poll(0.5)
    assert client.sim_time_s() > t / 1000.0 + 0.2   # running free at real time
    assert proc.stop() == 0
    truth = read_truth(log)
    marked = truth["lockstep_timeouts"]
    assert marked[truth["t_s"] <= t / 1000.0].max() == 0 and marked[-1] == 1
    assert "1 timeouts" in proc.stderr and "lockstep: no step within 0.4 s" in proc.stderr
    assert truth_meta(log)["lockstep_result"].startswith("timed out")


@pytest.mark.parametrize("argv, message", [
    (["--speed-factor", "0"], "needs --lockstep"),
    (["--lockstep", "--speed-factor", "-1"], "--speed-factor: must be 0 (with --lockstep) or within"),
    (["--lockstep", "--loss-pct", "5"], "cannot be combined with link impairment"),
    (["--lockstep-timeout-s", "1"], "only with --lockstep"),
    (["--lockstep", "--lockstep-timeout-s", "0"], "--lockstep-timeout-s: must be within"),
])
def test_nonsense_lockstep_options_are_refused(argv, message):
    from sitl_plant.cli import main
    err = io.StringIO()
    with redirect_stderr(err):
        assert main(argv) == 2
    assert message in err.getvalue()


# --- whole flights: real MAVSDK, the real plant ----------------------------------------------

HOVER = """\
[mission]
name = "hover-1m"
[[waypoints]]
pos_ned_m = [0.0, 0.0, -1.0]
hold_s = 1.0
"""

FLIGHT_WALL_COLUMNS = ("solve_ms", "state_age_ms")
"""Flight-log columns in wall time: excluded from the comparison."""


async def lockstep_flight(out: Path, speed: float, *, plant_lockstep: bool = True,
                          config=None):
    from companion.flight.mission import load_mission
    from companion.flight.runner import FlightOptions, fly
    from companion.link.plant_process import PlantProcess as Plant

    out.mkdir(parents=True, exist_ok=True)
    (out / "hover.toml").write_text(HOVER)
    config = config or fast_config()
    async with Plant(scenario="dryden-light", seed=7, speed_factor=speed,
                     lockstep=plant_lockstep, log_path=out / "plant.csv") as plant:
        t0 = time.monotonic()
        summary = await fly(FlightOptions(
            connect_url=plant.connect_url, mission=load_mission(out / "hover.toml"),
            controller="mpc-offset-free", tuning=config.tuning, config=config,
            log_path=out / "flight.csv", lockstep=True))
        wall_s = time.monotonic() - t0
    return summary, wall_s


def test_lockstep_flights_in_dryden_wind_are_identical_at_any_speed(tmp_path):
    from companion.evaluation.logs import read_flight_log, read_ground_truth

    runs = {}
    # twice at full speed, once paced at 2x real time (a paced plant sleeps between ticks)
    for name, speed in (("full-a", 0.0), ("full-b", 0.0), ("paced", 2.0)):
        summary, wall_s = asyncio.run(lockstep_flight(tmp_path / name, speed))
        assert summary.outcome == "landed", summary.events
        assert summary.lockstep_timeouts == 0, summary.events
        truth = read_ground_truth(tmp_path / name / "plant.csv")
        runs[name] = (truth, read_flight_log(tmp_path / name / "flight.csv"))
        print(f"\n{name}: {truth['t_s'][-1]:.2f} s simulated in {wall_s:.2f} s wall "
              f"(connect, preflight and flight)")
    truth_a, flight_a = runs["full-a"]
    assert np.ptp(truth_a["wind_vel_e_mps"]) > 0.05       # the turbulence was felt
    assert truth_a["pos_d_m"].min() < -0.9 and truth_a["armed"][-1] == 0
    for other in ("full-b", "paced"):
        truth, flight = runs[other]
        assert truth.columns == truth_a.columns and len(truth) == len(truth_a)
        for column in truth_a.columns:   # every column, bit for bit
            assert np.array_equal(truth[column], truth_a[column],
                                  equal_nan=truth[column].dtype.kind == "f"), (other, column)
        assert len(flight) == len(flight_a)
        for column in flight_a.columns:
            if column not in FLIGHT_WALL_COLUMNS:
                assert np.array_equal(flight[column], flight_a[column],
                                      equal_nan=flight[column].dtype.kind == "f"), (other, column)
    # the controller saw the tick's own state: the flight log's vehicle time is the tick's
    rows = flight_a["phase"] == "mission"
    assert np.allclose(flight_a["vehicle_time_s"][rows], flight_a["t_s"][rows]
                       + flight_a["vehicle_time_s"][0] - flight_a["t_s"][0], atol=0.0021)


def test_a_lockstep_companion_refuses_a_plant_that_does_not_step(tmp_path):
    config = fast_config(link={"autopilot_timeout_s": 1.0})
    summary, _ = asyncio.run(lockstep_flight(tmp_path, 2.0, plant_lockstep=False, config=config))
    assert summary.outcome.startswith("failed: no lockstep marker"), summary.outcome
    assert summary.lockstep_timeouts is None and math.isnan(summary.hover_thrust_norm)
