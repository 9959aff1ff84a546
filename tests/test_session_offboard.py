"""Offboard rules of the PX4 session, scripted on simulated time (no sockets)."""

from __future__ import annotations

import math

import pytest

from pymavlink.dialects.v20 import common as mavlink

from server_harness import LEVEL, SessionDriver, make_session, quat_from_euler
from sitl_plant.modes import FlightMode

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
OFFBOARD_MAIN = 6


def heartbeats(d: SessionDriver, since: float, link: str = "offboard") -> list:
    return d.messages("HEARTBEAT", link=link, since=since)


def test_offboard_refused_without_setpoints_with_px4_two_acks():
    d = SessionDriver(make_session())
    d.run_until(0.5)
    assert d.arm() == [ACCEPTED]
    assert d.set_mode(OFFBOARD_MAIN) == [ACCEPTED, TEMP_REJECTED]
    d.run_until(2.5)
    assert d.session.mode is FlightMode.AUTO_LOITER
    assert all(hb.custom_mode == 0x03040000 for hb in heartbeats(d, 0.6))
    assert d.session.counters.handler_errors == 0


def test_offboard_needs_one_second_of_setpoints_at_2hz_or_more():
    d = SessionDriver(make_session())
    d.run_until(0.2)
    d.arm()
    d.stream_setpoints(until=0.2 + 0.8, rate_hz=20, thrust=0.2)
    assert d.set_mode(OFFBOARD_MAIN) == [ACCEPTED, TEMP_REJECTED]  # only 0.8 s of signal
    d.stream_setpoints(until=1.3, rate_hz=20, thrust=0.2)
    assert d.set_mode(OFFBOARD_MAIN) == [ACCEPTED, ACCEPTED]
    d.run_until(2.2)  # before the loss timeout (last setpoint 1.3 s + 1.0 s)
    assert d.session.mode is FlightMode.OFFBOARD
    assert heartbeats(d, 1.31)[-1].custom_mode == 0x00060000
    assert heartbeats(d, 1.31)[-1].base_mode == 145  # armed | stabilize | custom, as PX4


def test_setpoints_slower_than_2hz_are_not_a_stream():
    d = SessionDriver(make_session())
    d.arm()
    d.stream_setpoints(until=3.0, rate_hz=1.6, thrust=0.2)
    assert d.set_mode(OFFBOARD_MAIN)[-1] == TEMP_REJECTED


def test_setpoints_without_thrust_are_no_sign_of_life():
    d = SessionDriver(make_session())
    d.arm()
    throttle_ignore = 7 | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    d.stream_setpoints(until=2.0, rate_hz=20, thrust=0.5, type_mask=throttle_ignore)
    assert d.session.counters.setpoints_accepted > 30
    assert d.set_mode(OFFBOARD_MAIN)[-1] == TEMP_REJECTED


def _fly_offboard(d: SessionDriver, thrust: float = 0.62, climb_until: float = 3.0) -> None:
    d.gcs_heartbeat()
    d.arm()
    d.stream_setpoints(until=1.2, rate_hz=20, thrust=0.3)
    assert d.set_mode(OFFBOARD_MAIN)[-1] == ACCEPTED
    d.stream_setpoints(until=climb_until, rate_hz=20, thrust=thrust)


def test_thrust_above_hover_climbs_in_offboard_and_attitude_is_tracked():
    d = SessionDriver(make_session())
    _fly_offboard(d)
    height_m = -d.session.plant.state.pos_ned_m[2]
    assert height_m > 0.5
    q = quat_from_euler(math.radians(5.0), 0.0, 0.0)
    d.stream_setpoints(until=3.6, rate_hz=20, thrust=0.52, q=q)
    roll = d.messages("ATTITUDE", link="offboard")[-1].roll
    assert math.degrees(roll) > 4.0  # right side down, tracked by the inner loop
    target = d.messages("ATTITUDE_TARGET", link="offboard")[-1]
    assert abs(target.thrust - 0.52) < 1e-6


def test_offboard_loss_descends_in_position_mode_without_rc_as_px4_sitl():
    d = SessionDriver(make_session())
    _fly_offboard(d)
    last_sp = d.now
    d.run_until(last_sp + 3.0)
    s = d.session
    assert s.failsafe and s.mode is FlightMode.POSCTL
    hb = heartbeats(d, last_sp + 1.1)[-1]
    assert (hb.custom_mode, hb.base_mode, hb.system_status) == (0x00030000, 209, 5)
    texts = [m.text for m in d.messages("STATUSTEXT", link="gcs", since=last_sp)]
    assert any("Failsafe activated" in t for t in texts)
    # failsafe entered within COM_OF_LOSS_T + 0.1 s: the first heartbeat/state after it shows it
    entered = [t for t, link, m in d.sent if m.get_type() == "STATUSTEXT"
               and "Failsafe" in m.text]
    assert last_sp + 1.0 <= entered[0] <= last_sp + 1.1 + 1e-6  # the 10 Hz check grid
    # PX4 SITL (docs/plant-server.md): POSCTL cannot be flown without RC, so it descends at
    # MPC_LAND_SPEED, still showing POSCTL + CRITICAL, lands, disarms COM_DISARM_LAND later and
    # then shows the mode the user had chosen (OFFBOARD) again.
    height = -s.plant.state.pos_ned_m[2]
    d.run_until(last_sp + 4.0)
    speed = (height - (-s.plant.state.pos_ned_m[2])) / 1.0
    assert speed == pytest.approx(s.vehicle.position_control.land_speed_mps, rel=0.25)
    assert s.mode is FlightMode.POSCTL and s.failsafe and s.armed
    d.run_until(last_sp + 20.0)
    assert s.plant.landed and not s.armed and s.mode is FlightMode.OFFBOARD
    texts = [m.text for m in d.messages("STATUSTEXT", link="gcs", since=last_sp)]
    assert "Disarmed by landing" in texts


def test_offboard_loss_lands_when_com_obl_rc_act_is_4():
    d = SessionDriver(make_session("COM_OBL_RC_ACT=4"))
    _fly_offboard(d)
    last_sp = d.now
    d.run_until(last_sp + 1.15)
    assert d.session.mode is FlightMode.AUTO_LAND and d.session.failsafe
    d.run_until(last_sp + 12.0)
    assert d.session.plant.landed and not d.session.armed  # landed and auto-disarmed


def test_invalid_setpoints_are_dropped_counted_and_never_applied():
    d = SessionDriver(make_session())
    _fly_offboard(d, thrust=0.5, climb_until=1.5)
    s = d.session
    _, thrust_before = s.plant.attitude_target
    accepted = s.counters.setpoints_accepted
    bad = [
        dict(q=(math.nan, 0.0, 0.0, 0.0), thrust=0.5),
        dict(q=(math.inf, 0.0, 0.0, 0.0), thrust=0.5),
        dict(q=(2.0, 0.0, 0.0, 0.0), thrust=0.5),
        dict(q=(0.0, 0.0, 0.0, 0.0), thrust=0.5),
        dict(q=LEVEL, thrust=math.nan),
        dict(q=LEVEL, thrust=1.5),
        dict(q=LEVEL, thrust=-0.1),
        dict(q=LEVEL, thrust=0.5, type_mask=0b10000000),  # attitude ignored: rates only
    ]
    for kwargs in bad:
        d.setpoint(**kwargs)
    assert s.counters.setpoints_rejected == len(bad)
    assert s.counters.setpoints_accepted == accepted
    q_after, thrust_after = s.plant.attitude_target
    assert thrust_after == thrust_before and all(math.isfinite(v) for v in q_after)
    d.run_until(d.now + 1.2)  # the bad ones were no sign of life either
    assert s.failsafe


def test_thrust_body_field_is_used_when_type_mask_says_so():
    d = SessionDriver(make_session())
    _fly_offboard(d, thrust=0.5, climb_until=1.5)
    session = d.session
    codec = d.codec
    message = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7 | 32, list(LEVEL),
                                                          0.0, 0.0, 0.0, 0.9)
    frame = bytearray(message.pack(codec))
    # pymavlink 2.4.50 cannot encode the thrust_body extension: append it and fix the frame.
    import struct
    payload = bytes(frame[10:-2]).ljust(39, b"\0") + struct.pack("<3f", 0.0, 0.0, -0.61)
    header = bytearray(frame[:10])
    header[1] = len(payload)
    body = bytes(header) + payload
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(bytes([mavlink.MAVLink_set_attitude_target_message.crc_extra]))
    d.deliver(body + struct.pack("<H", crc.crc))
    assert abs(session.plant.attitude_target[1] - 0.61) < 1e-6 and session.counters.malformed == 0


def test_arming_in_offboard_without_stream_is_temporarily_rejected():
    d = SessionDriver(make_session())
    d.stream_setpoints(until=1.2, rate_hz=20, thrust=0.2)
    assert d.set_mode(OFFBOARD_MAIN)[-1] == ACCEPTED  # disarmed: allowed with a stream
    d.run_until(4.0)  # stream stopped
    assert d.arm() == [TEMP_REJECTED] and not d.session.armed


def test_a_late_setpoint_does_not_undo_a_loss_that_fell_due_before_it():
    d = SessionDriver(make_session())
    _fly_offboard(d, thrust=0.5, climb_until=1.5)
    s = d.session
    late = d.now + 1.3  # past COM_OF_LOSS_T, and no timer has run in between
    data = mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, 7, list(LEVEL), 0.0, 0.0, 0.0, 0.5).pack(d.codec)
    s.receive_datagram(data, "offboard", SessionDriver.CLIENT, late)
    assert s.failsafe and s.mode is FlightMode.POSCTL


def test_position_setpoints_are_not_flown_and_not_a_sign_of_life():
    d = SessionDriver(make_session())
    d.gcs_heartbeat(link="offboard")
    d.arm()
    for k in range(30):
        d.deliver(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0),
            at=0.05 * k)
    assert d.session.counters.unsupported_setpoints == 30
    assert d.set_mode(OFFBOARD_MAIN)[-1] == TEMP_REJECTED
    assert any("not supported" in m.text for m in d.messages("STATUSTEXT", link="offboard"))


def test_landing_in_offboard_disarms_only_at_low_thrust():
    d = SessionDriver(make_session())
    _fly_offboard(d, thrust=0.6, climb_until=2.2)
    d.stream_setpoints(until=7.0, rate_hz=20, thrust=0.40)  # sink back to the ground, still pushing
    s = d.session
    assert s.plant.landed and s.armed  # touched down, thrust near hover: not "landed" for PX4
    d.stream_setpoints(until=10.0, rate_hz=20, thrust=0.05)
    assert not s.armed  # low thrust on the ground for COM_DISARM_LAND: disarmed by landing


def test_a_late_timer_still_starts_the_loss_failsafe_on_the_10_hz_check_grid():
    """An overloaded host stalls the session's timer (past max_catch_up_s: the missed deadlines
    are skipped and the 50 Hz supervision restarts off its grid): the failsafe must still start
    at the commander's 10 Hz check, as the truth rows record it, not at the next supervision."""
    d = SessionDriver(make_session())
    _fly_offboard(d)
    s = d.session
    last_sp = s.log_status().sp_rx_t_s
    check = math.ceil((last_sp + 1.0 + 1e-6) / 0.1) * 0.1
    d.run_until(last_sp + 0.3)
    stalled = last_sp + 0.3 + s.config.max_catch_up_s + 0.013
    late_timers = s.counters.late_timers
    s.handle_timer(stalled)
    assert s.counters.late_timers == late_timers + 1         # the stall was taken as one
    d.run_until(check - 0.05)
    s.pop_log_batches()
    s.handle_timer(check + 0.015)                          # and wakes 15 ms late for the check
    d.run_until(check + 0.2)
    batches = s.pop_log_batches()
    last_before = [b for b in batches if not b[1].failsafe][-1]
    first_failsafe = next(b for b in batches if b[1].failsafe)
    assert last_before[0][-1].t_s == pytest.approx(check, abs=1e-9)
    assert first_failsafe[0][0].t_s - check == pytest.approx(s.plant.dt_s, abs=1e-9)


def test_a_stall_across_the_loss_check_still_starts_the_failsafe_on_it():
    d = SessionDriver(make_session())
    _fly_offboard(d)
    s = d.session
    last_sp = s.log_status().sp_rx_t_s
    check = math.ceil((last_sp + 1.0 + 1e-6) / 0.1) * 0.1
    d.run_until(check - 0.1)
    s.pop_log_batches()
    s.handle_timer(check + s.config.max_catch_up_s)         # a stall over the check
    batches = s.pop_log_batches()
    assert not batches[0][1].failsafe and batches[0][0][-1].t_s == pytest.approx(check, abs=1e-9)
    assert batches[1][1].failsafe
