"""--speed-factor: the same flight, scripted in simulated time, at 1x and 10x.

The 10x run must take a fraction of the wall time and give the same ground truth (same seed,
same setpoint sequence) within a tolerance set by the client's reaction time, which is 10x
longer in simulated time at 10x. And exactly: fed the arrival times a 30 s simulated flight at
10x logged (about 3 s of wall time), the pure session reproduces that run's ground truth to the
log's precision.
"""

from __future__ import annotations

import io
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from server_harness import (MavClient, PlantProcess, SessionDriver, free_udp_port,
                            free_udp_socket, make_session, quat_from_euler)
from sitl_plant.groundtruth_log import COLUMNS, GroundTruthLog
from test_server_raw import read_truth

START_S = 1.5  # the script starts at this sim time in both runs (the 10x plant is up by then)
# OFFBOARD is requested while the script still idles on the ground (when it lands does not
# matter); the flight then has two changes whose timing does: the climb and the tilt.
OFFBOARD_S, CLIMB_S, TILT_S = START_S + 1.2, START_S + 1.7, START_S + 2.7
FLIGHT_S = START_S + 3.7
LONG_FLIGHT_S = START_S + 30.0  # the 30 s simulated flight (replayed exactly below)
SWAY_PERIOD_S = 2.0  # after TILT_S the tilt and thrust alternate: a long flight sways in place
SETPOINT_PERIOD_S = 0.05
LEVEL = (1.0, 0.0, 0.0, 0.0)
QUIET = (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
         mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
         mavlink.MAVLINK_MSG_ID_ODOMETRY, mavlink.MAVLINK_MSG_ID_ALTITUDE,
         mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_VFR_HUD,
         mavlink.MAVLINK_MSG_ID_TIMESYNC, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT)


def scripted_setpoint(t_s: float) -> tuple[tuple[float, float, float, float], float]:
    """(q_ned_frd, thrust) the script flies at sim time ``t_s``."""
    if t_s < CLIMB_S:
        return LEVEL, 0.3
    if t_s < TILT_S:
        return LEVEL, 0.56
    sign = 1.0 if int((t_s - TILT_S) // SWAY_PERIOD_S) % 2 == 0 else -1.0
    roll, pitch = math.radians(3.0 * sign), math.radians(-2.0 * sign)
    return quat_from_euler(roll, pitch, math.radians(10.0)), 0.5 if sign > 0 else 0.48


def fly_scripted(speed: float, log_path, flight_s: float = FLIGHT_S) -> float | None:
    """Fly the script until sim time ``flight_s`` against a fresh plant at ``speed``; return the
    wall time of the flight, or None if the plant's clock was past the script's start before
    the client was ready."""
    sock = free_udp_socket()
    with PlantProcess("--speed-factor", str(speed), "--scenario", "paper-gaussian", "--seed", "3",
                      offboard_remote_port=sock.getsockname()[1], gcs_remote_port=free_udp_port(),
                      log_path=log_path) as proc:
        client = MavClient(sock, proc.ready.offboard_local)
        try:
            client.heartbeat()
            # Only ATTITUDE (the client's view of sim time) stays, at 50 Hz: a Python client
            # parsing ~4000 messages per wall second at 10x would lag on a busy machine. Both
            # runs see the same telemetry timestamps, so the coarser clock costs no agreement.
            for msg_id in QUIET:
                client.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)
            client.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000)
            client.poll(0.005)
            if client.sim_time_s() > START_S - 0.2:
                return None
            while client.sim_time_s() < START_S:
                client.poll_once(0.005)
            wall_start = time.monotonic()
            next_sp = START_S
            armed = offboard = False
            while client.sim_time_s() < flight_s:
                client.poll_once(0.005)
                now = client.sim_time_s()
                if not armed and now >= START_S + 0.1:
                    client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                    armed = True
                if not offboard and now >= OFFBOARD_S:
                    client.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
                    offboard = True
                if now >= next_sp:
                    q, thrust = scripted_setpoint(next_sp)
                    client.set_attitude(q, thrust, time_boot_ms=int(next_sp * 1000))
                    next_sp += SETPOINT_PERIOD_S
            wall = time.monotonic() - wall_start
        finally:
            client.close()
        assert proc.stop() == 0
    return wall


def change_times(truth: dict) -> np.ndarray:
    """Sim times at which the plant started tracking each scripted change (from its log)."""
    t = truth["t_s"]
    def first(mask):
        hits = np.flatnonzero(mask)
        return t[hits[0]] if hits.size else np.inf
    offboard = first(truth["mode"] == "OFFBOARD")
    climb = first(truth["sp_thrust_norm"] > 0.55)
    tilt = first(truth["sp_roll_rad"] > 0.04)
    return np.array([climb, tilt]) if offboard < CLIMB_S else np.array([np.inf, np.inf])


def test_speed_factor_10_is_faster_and_matches_real_time(tmp_path):
    wall_1x = fly_scripted(1.0, tmp_path / "x1.csv")
    assert wall_1x is not None
    a = read_truth(tmp_path / "x1.csv")
    # Our Python client can be descheduled on a busy machine, and at 10x each of its wall
    # milliseconds is 10 ms of flight: a run where it reacted late to a scripted change (seen in
    # the plant's log) or started late says nothing about the server, so it is flown again (at
    # most 6 times).
    lag = np.array([np.inf])
    for attempt in range(6):
        wall_10x = fly_scripted(10.0, tmp_path / f"x10_{attempt}.csv")
        if wall_10x is None:
            continue
        b = read_truth(tmp_path / f"x10_{attempt}.csv")
        lag = np.abs(change_times(a) - change_times(b))
        if lag.max() <= 0.05:
            break
    print(f"\n{FLIGHT_S - START_S:.1f} s simulated: wall {wall_1x:.2f} s at 1x, {wall_10x:.2f} s "
          f"at 10x; change-time differences {np.round(lag, 4)} s after {attempt + 1} 10x run(s)")
    assert lag.max() <= 0.05
    assert wall_10x < 0.4 * wall_1x  # figures: see the wire benchmark in docs/plant-server.md

    n = min(len(a["t_s"]), len(b["t_s"]))
    assert np.array_equal(a["t_s"][:n], b["t_s"][:n])  # the same physics steps
    upto = a["t_s"][:n] <= FLIGHT_S
    # The same seed gives the same wind draws, step for step.
    for name in ("wind_force_n_n", "wind_force_e_n", "wind_force_d_n"):
        assert np.array_equal(a[name][:n][upto], b[name][:n][upto])
        assert np.abs(a[name][:n][upto]).max() > 0.0
    assert set(a["mode"][:n][upto]) == set(b["mode"][:n][upto]) == {"AUTO.LOITER", "OFFBOARD"}
    height = -a["pos_d_m"][:n][upto]
    assert height.max() > 0.8  # it flew
    for axis in ("pos_n_m", "pos_e_m", "pos_d_m"):
        diff = np.abs(a[axis][:n][upto] - b[axis][:n][upto])
        assert diff.max() < 0.15, (axis, diff.max())
    for axis in ("roll_rad", "pitch_rad", "yaw_rad"):
        diff = np.abs(a[axis][:n][upto] - b[axis][:n][upto])
        assert diff.max() < 0.05, (axis, diff.max())
    expected = (FLIGHT_S - START_S) / SETPOINT_PERIOD_S
    for run in (a, b):  # (nearly) every scripted setpoint arrived within the flight
        assert run["sp_rx_count"][:n][upto][-1] >= 0.9 * expected


def replay(truth: dict, flight_s: float = FLIGHT_S) -> dict:
    """Fly a logged run again through the pure session: the commands and setpoints arrive at
    the simulated times the server's log says they did. Returns the replay's columns."""
    d = SessionDriver(make_session(scenario="paper-gaussian", seed=3))
    t = truth["t_s"]
    counts = truth["sp_rx_count"]
    rows = np.flatnonzero(np.diff(counts, prepend=0) > 0)
    # A row's status is the session's as its batch began, and the plant steps up to the first
    # step at or after the arrival, so a setpoint first counted at row k arrived in
    # (t[k-2], t[k-1]]. The log rounds arrival times to 1 us, which can cross a step boundary:
    # they are put back into the interval the rows prove.
    arrived = np.clip(truth["sp_rx_t_s"][rows], t[rows - 2] + 1e-7, t[rows - 1])
    # Setpoints that arrived within one physics step share the last one's arrival time.
    arrivals = np.repeat(arrived, np.diff(counts, prepend=0)[rows].astype(int))
    sent_at = [START_S]  # the script's own clock, accumulated as fly_scripted does
    while len(sent_at) < len(arrivals):
        sent_at.append(sent_at[-1] + SETPOINT_PERIOD_S)
    events = [(a, k) for k, a in enumerate(arrivals)]
    # A command shows in the log as the first step after it (a refused one not at all).
    for what, mask in (("arm", truth["armed"] == 1), ("offboard", truth["mode"] == "OFFBOARD")):
        hits = np.flatnonzero(mask)
        if hits.size:
            events.append((t[hits[0] - 1], what))
    for at, what in sorted(events, key=lambda e: (e[0], isinstance(e[1], int), e[1])):
        if at > flight_s:
            break
        d.run_until(at)
        if what == "arm":
            d.arm()
        elif what == "offboard":
            d.set_mode(6)
        else:
            q, thrust = scripted_setpoint(sent_at[what])
            d.setpoint(q, thrust)
    d.run_until(flight_s)
    out = io.StringIO()
    log = GroundTruthLog(out, physics_dt_s=0.002)
    for records, status in d.session.pop_log_batches():
        log.write_batch(records, status)
    lines = [line for line in out.getvalue().splitlines() if not line.startswith("#")][1:]
    rows = [line.split(",") for line in lines]
    return {name: np.array([r[i] for r in rows], dtype=None if name == "mode" else float)
            for i, name in enumerate(COLUMNS)}


def flew_the_script(truth: dict) -> bool:
    """The run reached OFFBOARD, never tripped the offboard-loss failsafe and ended aloft."""
    return bool(np.any(truth["mode"] == "OFFBOARD") and not np.any(truth["failsafe"] == 1)
                and -truth["pos_d_m"][-1] > 0.5)


def test_a_30_s_flight_at_10x_is_exactly_the_pure_session_fed_the_same_arrivals(tmp_path):
    # A late start, a stream that began too late for the scripted OFFBOARD request, or one that
    # stalled past COM_OF_LOSS_T mid-flight or arrived so late that the open-loop thrust script
    # sank to the ground (a busy machine descheduled the client: each of its wall ms is 10 ms of
    # flight) says nothing about the server, so it is flown again. The replay below is exact
    # whatever the arrivals were; the run only has to be one that flew.
    for attempt in range(6):
        wall = fly_scripted(10.0, tmp_path / f"x10_{attempt}.csv", LONG_FLIGHT_S)
        if wall is not None:
            logged = read_truth(tmp_path / f"x10_{attempt}.csv")
            if flew_the_script(logged):
                break
    assert wall is not None and flew_the_script(logged), "6 runs starved by a busy machine"
    again = replay(logged, LONG_FLIGHT_S)
    n = len(again["t_s"])
    print(f"\n{LONG_FLIGHT_S - START_S:.0f} s simulated at 10x: {wall:.2f} s wall")
    assert n > 15000 and np.array_equal(again["t_s"], logged["t_s"][:n])
    height = -logged["pos_d_m"][:n]
    assert height[-1] > 0.5 and len(set(np.sign(logged["roll_rad"][:n][height > 0.5]))) > 1  # it swayed aloft
    for name in ("pos_n_m", "pos_e_m", "pos_d_m", "roll_rad", "pitch_rad", "yaw_rad",
                 "wind_force_e_n", "sp_thrust_norm", "rotor1_n", "sp_rx_count"):
        assert np.abs(again[name] - logged[name][:n]).max() <= 2e-6, name
    assert np.array_equal(again["mode"], logged["mode"][:n])
