"""The plant server as a subprocess, driven by a raw pymavlink client over UDP on 127.0.0.1."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from server_harness import LEVEL, MavClient, PlantProcess, free_udp_port, free_udp_socket
from sitl_plant.vehicle import load_vehicle

PHYSICS_DT_S = 1 / 500  # the plant's default physics rate

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def read_truth(path) -> dict[str, np.ndarray]:
    """The ground-truth CSV as columns (complete rows only: the file may be mid-write)."""
    lines = [line for line in path.read_text().splitlines() if line and not line.startswith("#")]
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:] if line.count(",") == len(header) - 1]
    cols = {}
    for i, name in enumerate(header):
        values = [row[i] for row in rows]
        cols[name] = np.array(values) if name == "mode" else np.array(values, dtype=float)
    return cols


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    """One plant at speed 2 and a GCS-type raw client on its offboard link."""
    sock = free_udp_socket()
    log = tmp_path_factory.mktemp("raw") / "truth.csv"
    with PlantProcess("--speed-factor", "2", offboard_remote_port=sock.getsockname()[1],
                      gcs_remote_port=free_udp_port(), log_path=log) as proc:
        client = MavClient(sock, proc.ready.offboard_local)
        client.heartbeat()
        assert client.wait_type("HEARTBEAT", 5.0) is not None
        yield proc, client, log
        client.close()
        assert proc.stop() == 0


def test_ready_line_and_heartbeat_as_px4_sitl(plant):
    proc, client, _ = plant
    assert proc.ready.instance == 0 and proc.ready.sysid == 1 and proc.ready.speed == 2.0
    hb = client.wait_type("HEARTBEAT", 3.0)
    assert (hb.type, hb.autopilot, hb.get_srcSystem(), hb.get_srcComponent()) == (2, 12, 1, 1)


def test_garbage_datagrams_do_not_stop_telemetry(plant):
    _, client, _ = plant
    rng = np.random.default_rng(7)
    for n in (1, 3, 17, 64, 280, 1000):
        client.send_raw(bytes(rng.integers(0, 256, n, dtype=np.uint8)))
    client.send_raw(b"\xfd\x09\x00\x00")  # a truncated MAVLink 2 header
    client.poll(0.3)
    t0 = client.sim_time_s()
    assert client.wait_type("ATTITUDE", 2.0, lambda m: m.time_boot_ms / 1000 > t0) is not None
    client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1))
    reply = client.wait_type("PARAM_VALUE", 2.0, lambda m: m.param_id == "MPC_THR_HOVER")
    assert reply is not None and reply.param_value == pytest.approx(0.4903325, abs=1e-6)


def test_command_to_another_system_is_ignored(plant):
    _, client, _ = plant
    client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=2)
    assert client.wait_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) is None
    hb = client.wait_type("HEARTBEAT", 2.0)
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_offboard_refused_without_setpoint_stream(plant):
    _, client, _ = plant
    client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert client.wait_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == ACCEPTED
    client.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    first = client.wait_ack(mavlink.MAV_CMD_DO_SET_MODE)
    second = client.wait_ack(mavlink.MAV_CMD_DO_SET_MODE)
    assert (first.result, second.result) == (ACCEPTED, TEMP_REJECTED)
    text = client.wait_type("STATUSTEXT", 2.0, lambda m: "Offboard" in m.text)
    assert text is not None
    hb = client.wait_type("HEARTBEAT", 3.0)
    assert hb.custom_mode == 0x03040000 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert client.wait_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == ACCEPTED


def test_param_set_sim_wind_spd_changes_the_logged_wind(plant):
    _, client, log = plant
    client.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_WIND_SPD", 5.0,
                                                  mavlink.MAV_PARAM_TYPE_REAL32))
    echo = client.wait_type("PARAM_VALUE", 2.0, lambda m: m.param_id == "SIM_WIND_SPD")
    assert echo is not None and echo.param_value == 5.0
    t_set = client.sim_time_s()
    client.poll(1.2)  # the log is flushed at least every second
    truth = read_truth(log)
    speed = np.hypot(truth["wind_vel_n_mps"], truth["wind_vel_e_mps"])
    after = truth["t_s"] > t_set + 0.1
    assert after.any() and np.allclose(speed[after], 5.0, atol=1e-6)
    assert np.all(speed[truth["t_s"] < 0.5] == 0.0)  # calm before
    client.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_WIND_SPD", 0.0,
                                                  mavlink.MAV_PARAM_TYPE_REAL32))
    assert client.wait_type("PARAM_VALUE", 2.0, lambda m: m.param_id == "SIM_WIND_SPD") is not None


def _stream_until(client: MavClient, thrust: float, sim_until_s: float, wall_period_s: float = 0.025):
    while client.sim_time_s() < sim_until_s:
        client.set_attitude(LEVEL, thrust)
        client.poll(wall_period_s)


def _mode_ack(client: MavClient, main: int, sub: int = 0) -> int:
    client.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)
    client.wait_ack(mavlink.MAV_CMD_DO_SET_MODE)
    return client.wait_ack(mavlink.MAV_CMD_DO_SET_MODE).result


def test_offboard_loss_failsafe_holds_then_lands_per_com_obl_rc_act(tmp_path):
    sock = free_udp_socket()
    log = tmp_path / "truth.csv"
    with PlantProcess("--speed-factor", "4", offboard_remote_port=sock.getsockname()[1],
                      gcs_remote_port=free_udp_port(), log_path=log) as proc:
        client = MavClient(sock, proc.ready.offboard_local)
        try:
            client.heartbeat()
            client.poll(0.2)
            client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert client.wait_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == ACCEPTED
            t = client.sim_time_s()
            _stream_until(client, 0.3, t + 1.3)
            assert _mode_ack(client, 6) == ACCEPTED
            _stream_until(client, 0.62, client.sim_time_s() + 2.0)  # climb
            _stream_until(client, 0.49, client.sim_time_s() + 0.5)
            stop_1 = client.sim_time_s()
            hb = client.wait_type("HEARTBEAT", 3.0, lambda m: m.system_status == 5)
            assert hb is not None and (hb.custom_mode, hb.base_mode) == (0x00030000, 209)
            client.poll(1.0)  # 4 s sim of holding

            client.send(mavlink.MAVLink_param_set_message(
                1, 1, b"COM_OBL_RC_ACT", struct_int(4), mavlink.MAV_PARAM_TYPE_INT32))
            assert client.wait_type("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
            _stream_until(client, 0.49, client.sim_time_s() + 1.3)
            assert _mode_ack(client, 6) == ACCEPTED
            _stream_until(client, 0.49, client.sim_time_s() + 1.0)
            stop_2 = client.sim_time_s()
            hb = client.wait_type("HEARTBEAT", 3.0, lambda m: m.custom_mode == 0x06040000)
            assert hb is not None and hb.system_status == 5
            landed = client.wait_type("EXTENDED_SYS_STATE", 12.0,
                                      lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
            assert landed is not None
            disarmed = client.wait_type(
                "HEARTBEAT", 4.0, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            assert disarmed is not None
        finally:
            client.close()
            assert proc.stop(signal.SIGINT) == 0
    truth = read_truth(log)
    t, failsafe, mode = truth["t_s"], truth["failsafe"], truth["mode"]
    for stop in (stop_1, stop_2):
        window = (t > stop - 0.5) & (t < stop + 3.0)
        onset = np.flatnonzero(window & (failsafe == 1))[0]
        first_on = np.flatnonzero(window)[0]
        assert failsafe[first_on] == 0
        last_rx = truth["sp_rx_t_s"][onset]
        # PX4's commander checks at 10 Hz: the first check after COM_OF_LOSS_T (1 s) of silence.
        # A truth row carries the status at the start of its physics step, so the onset row
        # is one step after the check (two with float rounding of the step times).
        check = np.ceil((last_rx + 1.0 + 1e-6) / 0.1) * 0.1
        assert check - 1e-9 <= t[onset] <= check + 2 * PHYSICS_DT_S + 1e-9
    # POSCTL without RC: PX4's emergency descent at MPC_LAND_SPEED (as measured on PX4 SITL)
    hold = (mode == "POSCTL") & (t > t[mode == "POSCTL"][0] + 1.0)  # past the first second
    height = -truth["pos_d_m"][hold]
    sink_mps = -np.polyfit(t[hold], height, 1)[0]
    land_speed = load_vehicle(None).position_control.land_speed_mps
    assert sink_mps == pytest.approx(land_speed, rel=0.1) and height.min() > 0.5
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0
    assert "AUTO.LAND" in set(mode)


def struct_int(value: int) -> float:
    import struct
    return struct.unpack("<f", struct.pack("<i", value))[0]


def test_sigterm_closes_the_log_with_whole_rows(tmp_path):
    log = tmp_path / "truth.csv"
    with PlantProcess(offboard_remote_port=free_udp_port(), gcs_remote_port=free_udp_port(),
                      log_path=log) as proc:
        time.sleep(0.4)
        assert proc.stop(signal.SIGTERM) == 0
    text = log.read_text()
    assert text.endswith("\n")
    truth = read_truth(log)
    assert len(truth["t_s"]) >= 150 and np.all(np.diff(truth["t_s"]) > 0)
    assert "sitl-plant stopped" in proc.stderr


def test_cli_help_lists_every_documented_option_and_bad_options_fail_clearly():
    out = subprocess.run([sys.executable, "-m", "sitl_plant", "--help"], capture_output=True,
                         text=True, timeout=30)
    assert out.returncode == 0
    for option in ("--instance", "--speed-factor", "--scenario", "--vehicle", "--home", "--seed",
                   "--log", "--bind", "--offboard-local-port", "--offboard-remote-port",
                   "--gcs-local-port", "--gcs-remote-port", "--param", "--loss-pct",
                   "--latency-ms", "--jitter-ms", "--duplicate-pct", "--log-rate-hz",
                   "--wind-scale"):
        assert option in out.stdout, option
    bad = subprocess.run([sys.executable, "-m", "sitl_plant", "--scenario", "no-such-wind",
                          "--offboard-local-port", "0", "--gcs-local-port", "0"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "no-such-wind" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "sitl_plant", "--param", "COM_OBL_RC_ACT=12",
                          "--offboard-local-port", "0", "--gcs-local-port", "0"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "COM_OBL_RC_ACT" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "sitl_plant", "--log", "no-such-dir/truth.csv",
                          "--offboard-local-port", "0", "--gcs-local-port", "0"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "no-such-dir/truth.csv" in bad.stderr and not bad.stdout
