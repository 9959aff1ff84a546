"""The rest of the PX4 session's rules: heartbeat, streams and intervals, commands, targets,
arming/disarming and auto-disarm, internal modes, STATUSTEXT routing, garbage input."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from server_harness import SessionDriver, make_session
from sitl_plant.modes import FlightMode

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def _rate(d: SessionDriver, name: str, link: str, t0: float, t1: float) -> float:
    n = sum(1 for t, lk, m in d.sent if m.get_type() == name and lk == link and t0 <= t < t1)
    return n / (t1 - t0)


def test_default_stream_rates_follow_px4_sitl_per_link():
    d = SessionDriver(make_session())
    d.run_until(4.0)
    expected = {  # (offboard Hz, gcs Hz)
        "HEARTBEAT": (1, 1), "ATTITUDE": (100, 50), "ATTITUDE_QUATERNION": (50, 50),
        "GLOBAL_POSITION_INT": (50, 50), "LOCAL_POSITION_NED": (30, 50), "ALTITUDE": (10, 1),
        "ATTITUDE_TARGET": (10, 50), "GPS_RAW_INT": (8, 1), "SYS_STATUS": (5, 1),
        "EXTENDED_SYS_STATE": (5, 1), "BATTERY_STATUS": (0.5, 0.5), "HOME_POSITION": (0.5, 0.5),
    }
    for name, (offboard_hz, gcs_hz) in expected.items():
        assert _rate(d, name, "offboard", 0.0, 4.0) == pytest.approx(offboard_hz, rel=0.1), name
        assert _rate(d, name, "gcs", 0.0, 4.0) == pytest.approx(gcs_hz, rel=0.15), name
    times = [m.time_boot_ms for t, lk, m in d.sent if m.get_type() == "ATTITUDE" and lk == "offboard"]
    assert np.all(np.diff(times) == 10)  # sim-time stamps, 100 Hz exactly


def test_set_message_interval_is_per_message_and_per_link():
    d = SessionDriver(make_session())
    lpn = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert d.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 100000) == [ACCEPTED]  # 10 Hz
    d.run_until(2.0)
    assert _rate(d, "LOCAL_POSITION_NED", "offboard", 0.0, 2.0) == pytest.approx(10, rel=0.1)
    assert _rate(d, "LOCAL_POSITION_NED", "gcs", 0.0, 2.0) == pytest.approx(50, rel=0.05)
    assert _rate(d, "ATTITUDE", "offboard", 0.0, 2.0) == pytest.approx(100, rel=0.05)
    assert d.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, -1) == [ACCEPTED]
    d.run_until(3.0)
    assert _rate(d, "LOCAL_POSITION_NED", "offboard", 2.01, 3.0) == 0
    assert d.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 0) == [ACCEPTED]  # default again
    d.run_until(5.0)
    assert _rate(d, "LOCAL_POSITION_NED", "offboard", 3.01, 5.0) == pytest.approx(30, rel=0.1)
    assert d.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == [mavlink.MAV_RESULT_FAILED]
    d.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, lpn)
    assert d.messages("MESSAGE_INTERVAL")[-1].interval_us == 33333


def test_heartbeat_encodes_px4_modes_and_states():
    d = SessionDriver(make_session())
    d.run_until(0.01)
    hb = d.messages("HEARTBEAT")[-1]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (29, 0x03040000, 3)
    d.arm()
    d.run_until(1.01)
    hb = d.messages("HEARTBEAT")[-1]
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (157, 0x03040000, 4)
    assert d.command(mavlink.MAV_CMD_NAV_LAND) == [ACCEPTED]
    d.run_until(2.01)
    assert d.messages("HEARTBEAT")[-1].custom_mode == 0x06040000


def test_commands_for_other_targets_are_ignored_and_broadcast_accepted():
    d = SessionDriver(make_session())
    assert d.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=2) == []
    assert d.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_component=50) == []
    assert not d.session.armed and d.session.counters.wrong_target == 2
    assert d.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=0) == [ACCEPTED]
    assert d.session.armed


def test_instance_sets_system_id_and_filters_on_it():
    d = SessionDriver(make_session(instance=2))
    d.run_until(0.01)
    hb = d.messages("HEARTBEAT")[-1]
    assert hb.get_srcSystem() == 3 and hb.get_srcComponent() == 1
    assert d.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=1) == []
    assert d.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=3) == [ACCEPTED]


def test_garbage_is_counted_and_does_not_stop_telemetry_or_later_messages():
    d = SessionDriver(make_session())
    rng = np.random.default_rng(1)
    good = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(d.codec)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    junk = [bytes(rng.integers(0, 256, n, dtype=np.uint8)) for n in (1, 7, 40, 300)]
    junk += [good[:9], good[:-3], bytes(bad_crc), b"\xfd" * 20, b""]
    for datagram in junk:
        d.deliver(datagram)
    s = d.session
    assert s.counters.malformed >= len(junk) - 2  # random bytes may hold no frame start
    assert not s.armed  # no garbage passed for a command
    assert s.counters.handler_errors == 0
    d.run_until(1.0)
    assert len(d.messages("ATTITUDE", link="offboard", since=0.0)) >= 99
    d.deliver(good)
    assert s.armed


def test_statustext_only_to_links_that_heard_a_ground_station():
    d = SessionDriver(make_session())
    d.arm()
    assert d.messages("STATUSTEXT") == []
    d.gcs_heartbeat(link="gcs")
    d.disarm()
    d.arm()
    texts = [(lk, m.text) for _, lk, m in d.sent if m.get_type() == "STATUSTEXT"]
    assert ("gcs", "Armed by external command") in texts
    assert all(lk == "gcs" for lk, _ in texts)


def test_disarm_in_air_is_denied_unless_forced():
    d = SessionDriver(make_session())
    d.gcs_heartbeat()
    d.arm()
    assert d.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, float("nan")) == [ACCEPTED]
    d.run_until(3.0)
    assert not d.session.plant.landed
    assert d.disarm() == [DENIED] and d.session.armed
    assert "Disarming denied: not landed" in [m.text for m in d.messages("STATUSTEXT")]
    assert d.disarm(force=True) == [ACCEPTED] and not d.session.armed


def test_takeoff_climbs_to_mis_takeoff_alt_then_holds_and_land_disarms():
    d = SessionDriver(make_session("MIS_TAKEOFF_ALT=3.0"))
    d.arm()
    d.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, float("nan"))
    assert d.session.mode is FlightMode.AUTO_TAKEOFF
    d.run_until(1.0)
    assert d.messages("EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    d.run_until(8.0)
    s = d.session
    assert s.mode is FlightMode.AUTO_LOITER
    assert -s.plant.state.pos_ned_m[2] == pytest.approx(3.0, abs=0.2)
    d.run_until(11.0)
    assert -s.plant.state.pos_ned_m[2] == pytest.approx(3.0, abs=0.1)
    assert d.command(mavlink.MAV_CMD_NAV_LAND) == [ACCEPTED]
    d.run_until(12.0)
    assert d.messages("EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_LANDING
    d.run_until(20.0)
    assert s.plant.landed and not s.armed and s.mode is FlightMode.AUTO_LOITER


def test_armed_on_the_ground_disarms_after_spool_up_and_com_disarm_prflt():
    # PX4 SITL: 11.1 s after arming with COM_SPOOLUP_TIME 1 s and COM_DISARM_PRFLT 10 s
    d = SessionDriver(make_session("COM_DISARM_PRFLT=3"))
    d.run_until(1.0)
    d.arm()
    d.run_until(4.9)
    assert d.session.armed
    d.run_until(5.1)
    assert not d.session.armed


def test_request_message_and_unsupported_commands():
    d = SessionDriver(make_session())
    assert d.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                     mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == [ACCEPTED]
    version = d.messages("AUTOPILOT_VERSION")[-1]
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
        assert version.capabilities & cap
    assert d.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == [ACCEPTED]
    home = d.messages("HOME_POSITION")[-1]
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)
    assert d.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 12345) == [DENIED]
    assert d.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == [UNSUPPORTED]
    assert d.set_mode(1) == [ACCEPTED, TEMP_REJECTED]  # MANUAL needs RC
    assert d.set_mode(4, 4) == [ACCEPTED, DENIED]  # AUTO.MISSION: no missions here


def test_command_int_takeoff_uses_relative_altitude_frame():
    d = SessionDriver(make_session())
    d.arm()
    d.deliver(mavlink.MAVLink_command_int_message(
        1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0,
        0, 0, 0, float("nan"), 0, 0, 1.5))
    assert d.messages("COMMAND_ACK")[-1].result == ACCEPTED
    d.run_until(6.0)
    assert -d.session.plant.state.pos_ned_m[2] == pytest.approx(1.5, abs=0.15)


def test_reposition_flies_to_a_global_point_and_termination_stops_the_motors():
    from sitl_plant.telemetry import Home, lat_lon_to_ned, ned_to_lat_lon
    home = Home(47.397742, 8.545594, 488.0)
    lat, lon = ned_to_lat_lon(home, 3.0, -2.0)
    assert lat_lon_to_ned(home, lat, lon) == pytest.approx((3.0, -2.0), abs=1e-6)
    d = SessionDriver(make_session())
    assert d.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, float("nan"), lat, lon, 490.0) == [TEMP_REJECTED]
    d.arm()
    d.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, float("nan"))
    d.run_until(5.0)
    assert d.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, float("nan"), lat, lon, 490.0) == [ACCEPTED]
    assert d.session.mode is FlightMode.AUTO_LOITER
    d.run_until(18.0)
    n, e, down = d.session.plant.state.pos_ned_m
    assert (n, e, -down) == pytest.approx((3.0, -2.0, 2.0), abs=0.15)
    assert d.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1) == [ACCEPTED]
    assert not d.session.armed and d.session.failsafe
    d.run_until(20.0)
    assert d.session.plant.landed  # fell: termination means motors off


def test_sys_status_prearm_bit_follows_the_arming_checks():
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    d = SessionDriver(make_session())
    d.run_until(0.5)
    assert d.messages("SYS_STATUS")[-1].onboard_control_sensors_health & prearm
    d.stream_setpoints(until=1.8, rate_hz=20, thrust=0.2)
    d.set_mode(6)  # OFFBOARD while disarmed, then the stream stops
    d.run_until(3.0)
    status = d.messages("SYS_STATUS")[-1]
    assert status.onboard_control_sensors_present & prearm
    assert not status.onboard_control_sensors_health & prearm


def test_mission_list_is_empty_so_ground_stations_move_on():
    d = SessionDriver(make_session())
    d.deliver(mavlink.MAVLink_mission_request_list_message(1, 1, 0), "gcs")
    (count,) = d.messages("MISSION_COUNT", link="gcs")
    assert count.count == 0 and count.target_system == 255


def test_long_statustext_is_sent_in_mavlink2_chunks():
    from sitl_plant.mavlink_codec import statustext_messages
    text = "Failsafe activated: offboard signal lost, switching to AUTO.LOITER (test)"
    chunks = statustext_messages(mavlink.MAV_SEVERITY_CRITICAL, text, chunk_id=7)
    assert [c.chunk_seq for c in chunks] == [0, 1] and {c.id for c in chunks} == {7}
    assert _text(chunks[0]) + _text(chunks[1]) == text
    exact = statustext_messages(mavlink.MAV_SEVERITY_INFO, "x" * 100, chunk_id=8)
    assert [len(_text(c)) for c in exact] == [50, 50, 0]  # an empty chunk ends it
    (single,) = statustext_messages(mavlink.MAV_SEVERITY_INFO, "Takeoff complete", chunk_id=9)
    assert single.id == 0


def _text(message) -> str:
    text = message.text
    return text.decode() if isinstance(text, bytes) else text
