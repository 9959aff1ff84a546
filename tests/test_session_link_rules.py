"""PX4's link rules on a hostile wire: who a link answers, which stream and command requests are
refused, how parameter lists are paced, that every command gets its ACK (pure session)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from server_harness import SessionDriver, make_session

CLIENT = ("127.0.0.1", 40000)
JUNK_SENDER = ("127.0.0.1", 40001)
LATE_SENDER = ("127.0.0.1", 40002)


def _heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def _addresses(d: SessionDriver, link: str = "offboard") -> set[tuple[str, int]]:
    return {addr for lk, addr in d.sent_to if lk == link}


def test_junk_does_not_take_the_link_the_first_valid_frame_does():
    d = SessionDriver(make_session())
    default_peer = d.session.link_peer("offboard")
    d.deliver(b"\x00garbage", addr=JUNK_SENDER)
    d.deliver(b"\xfd\x09\x00\x00\x00\x01\x01" + b"\x00" * 12, addr=JUNK_SENDER)  # bad CRC
    assert d.session.link_peer("offboard") == default_peer
    d.deliver(_heartbeat(), addr=CLIENT)
    assert d.session.link_peer("offboard") == CLIENT
    d.clear()
    d.run_until(d.now + 1.0)
    assert _addresses(d) == {CLIENT}


def _unknown_frame(crc_ok: bool) -> bytes:
    """A MAVLink 2 frame of message id 0xEEEEEE (no such message), CRC right or wrong."""
    header = bytes([0xFD, 0, 0, 0, 0, 1, 1]) + (0xEEEEEE).to_bytes(3, "little")
    crc = mavlink.x25crc(header[1:])
    crc.accumulate(b"\0")  # the C library's CRC extra for an unknown message
    return header + (crc.crc if crc_ok else crc.crc ^ 0xFFFF).to_bytes(2, "little")


def test_a_frame_of_an_unknown_message_takes_no_link():
    # pymavlink returns such frames without checking their CRC: 12 junk bytes looked valid
    d = SessionDriver(make_session())
    default_peer = d.session.link_peer("offboard")
    d.deliver(_unknown_frame(crc_ok=False), addr=JUNK_SENDER)
    assert d.session.counters.malformed == 1
    d.deliver(_unknown_frame(crc_ok=True), addr=JUNK_SENDER)
    assert d.session.counters.unknown_messages == 1
    assert d.session.link_peer("offboard") == default_peer
    d.deliver(_heartbeat(), addr=CLIENT)
    assert d.session.link_peer("offboard") == CLIENT


def test_a_later_sender_is_heard_but_not_followed():
    d = SessionDriver(make_session())
    d.deliver(_heartbeat(), addr=CLIENT)
    d.clear()
    d.deliver(mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1),
              addr=LATE_SENDER)
    d.run_until(d.now + 0.5)
    assert d.messages("PARAM_VALUE"), "the late sender's request is handled"
    assert _addresses(d) == {CLIENT}, "answers and streams stay with the first client"
    assert d.session.link_peer("offboard") == CLIENT
    assert d.session.links["offboard"].foreign_datagrams == 1
    assert d.session.link_peer("gcs") != CLIENT  # each link has its own client


# --- stream intervals ------------------------------------------------------------------------

SET_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
GET_INTERVAL = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
ACCEPTED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _count(d: SessionDriver, name: str, t0: float, t1: float, link: str = "offboard") -> int:
    return sum(1 for t, lk, m in d.sent if m.get_type() == name and lk == link and t0 <= t < t1)


def test_heartbeat_cannot_be_switched_off_or_sped_up():
    d = SessionDriver(make_session())
    assert d.command(SET_INTERVAL, 0, -1) == [FAILED]
    assert d.command(SET_INTERVAL, 0, 1000, link="gcs") == [FAILED]
    d.run_until(5.0)
    for link in ("offboard", "gcs"):
        assert _count(d, "HEARTBEAT", 0.0, 5.0, link) == 5


def test_interval_requests_are_judged_as_px4_judges_them():
    d = SessionDriver(make_session())
    assert d.command(SET_INTERVAL, LPN, 20000, 1) == [FAILED]          # param3 must be 0
    assert d.command(SET_INTERVAL, LPN, 20000, 0, 0, 0, 0, 2) == [FAILED]  # so must param7
    assert d.command(SET_INTERVAL, 70000, 1000) == [FAILED]           # no such message
    assert d.command(SET_INTERVAL, float("nan"), 1000) == [FAILED]
    assert d.command(SET_INTERVAL, LPN, float("nan")) == [ACCEPTED]  # NaN: the default
    d.command(GET_INTERVAL, LPN)
    assert d.messages("MESSAGE_INTERVAL")[-1].interval_us == 33333
    assert d.command(SET_INTERVAL, LPN, 1) == [ACCEPTED]  # 1 µs: streamed at PX4's loop floor
    start = d.now
    d.run_until(start + 1.0)
    assert 600 <= _count(d, "LOCAL_POSITION_NED", start, start + 1.0) <= 670


def test_get_message_interval_always_answers_with_a_16_bit_id():
    d = SessionDriver(make_session())
    for param, msg_id, interval_us in ((0, 0, 1_000_000), (99999, 99999 & 0xFFFF, 0),
                                       (70000, 70000 & 0xFFFF, 0), (float("nan"), 0, 0),  # as PX4 SITL
                                       (65536 + LPN, LPN, 33333)):
        d.clear()
        assert d.command(GET_INTERVAL, param) == [ACCEPTED], param
        reply = d.messages("MESSAGE_INTERVAL")[-1]
        assert (reply.message_id, reply.interval_us) == (msg_id, interval_us), param
    assert d.session.counters.handler_errors == 0


# --- parameter lists -------------------------------------------------------------------------

def _list_request() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_param_request_list_message(1, 1)


def test_a_datagram_of_list_requests_costs_one_paced_list():
    d = SessionDriver(make_session())
    n_params = len(d.session.params)
    frames = b"".join(bytes(_list_request().pack(d.codec)) for _ in range(1000))
    start = d.now
    d.deliver(frames)
    assert len(d.messages("PARAM_VALUE")) == 20  # the first batch at once
    d.run_until(start + 0.017)
    assert len(d.messages("PARAM_VALUE")) == 20
    d.run_until(start + 0.019)
    assert len(d.messages("PARAM_VALUE")) == 40  # the next one 18 ms later (~1100/s, PX4 SITL)
    d.run_until(start + 5.0)
    indices = [m.param_index for m in d.messages("PARAM_VALUE")]
    assert indices == list(range(n_params))


def test_a_repeated_list_request_does_not_restart_the_list():
    d = SessionDriver(make_session())
    d.deliver(_list_request())
    d.run_until(d.now + 0.02)
    assert 0 < len(d.messages("PARAM_VALUE")) < len(d.session.params)  # under way
    d.deliver(_list_request())
    d.run_until(d.now + 2.0)
    indices = [m.param_index for m in d.messages("PARAM_VALUE")]
    assert indices == list(range(len(d.session.params)))
    d.clear()
    d.deliver(_list_request())  # a request after the list ended starts a new one
    d.run_until(d.now + 2.0)
    assert len(d.messages("PARAM_VALUE")) == len(d.session.params)


# --- commands ---------------------------------------------------------------------------------

HOSTILE_PARAMS = (float("nan"), float("inf"), float("-inf"), 1e38, -1e38, 3e9, -0.0)
KNOWN_COMMANDS = (
    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_FLIGHTTERMINATION,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_GET_HOME_POSITION,
    mavlink.MAV_CMD_INJECT_FAILURE, SET_INTERVAL, GET_INTERVAL, 31999,
)


def test_every_command_gets_its_ack_whatever_its_params():
    d = SessionDriver(make_session())
    for command in KNOWN_COMMANDS:
        for value in HOSTILE_PARAMS:
            acks = d.command(command, *([value] * 7))
            expected = 2 if command == mavlink.MAV_CMD_DO_SET_MODE else 1
            assert len(acks) == expected, (command, value, acks)
    assert d.session.counters.handler_errors == 0, d.session.handler_errors


def test_every_command_int_gets_its_ack_whatever_its_params():
    d = SessionDriver(make_session())
    for command in KNOWN_COMMANDS:
        for value in HOSTILE_PARAMS:
            mark = len(d.sent)
            d.deliver(mavlink.MAVLink_command_int_message(
                1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, command, 0, 0,
                value, value, value, value, 2**31 - 1, -2**31, value))
            acks = [m for _, _, m in d.sent[mark:] if m.get_type() == "COMMAND_ACK"]
            expected = 2 if command == mavlink.MAV_CMD_DO_SET_MODE else 1
            assert len(acks) == expected, (command, value)
    assert d.session.counters.handler_errors == 0, d.session.handler_errors


def test_takeoff_below_home_is_taken_as_px4_takes_it():
    d = SessionDriver(make_session())
    d.gcs_heartbeat()
    assert d.arm() == [ACCEPTED]
    # MAVProxy's "takeoff 3": 3 m AMSL, far below home (488 m)
    assert d.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 3.0) == [ACCEPTED]
    texts = [m.text for m in d.messages("STATUSTEXT")]
    assert "Already higher than takeoff altitude" in texts
    d.run_until(d.now + 5.0)
    assert d.session.plant.landed and d.session.armed  # stays on the ground, armed
    assert d.session.mode.px4_name == "AUTO.TAKEOFF"
    d.run_until(d.now + 10.0)
    assert not d.session.armed  # auto preflight disarm (spool-up 1 s + COM_DISARM_PRFLT 10 s)
    assert d.session.counters.handler_errors == 0


def test_a_failing_handler_is_counted_per_kind_and_reported_once():
    d = SessionDriver(make_session())
    session = d.session

    def broken(message, link, now):
        raise RuntimeError("planted")
    session._handlers[mavlink.MAVLINK_MSG_ID_TIMESYNC] = (False, broken)  # a handler with a bug
    for _ in range(3):
        d.deliver(mavlink.MAVLink_timesync_message(0, 1))
    assert session.counters.handler_errors == 3
    assert session.handler_errors == {"TIMESYNC: RuntimeError": (3, "TIMESYNC: RuntimeError: planted")}
    assert session.pop_new_handler_errors() == ["TIMESYNC: RuntimeError: planted"]
    d.deliver(mavlink.MAVLink_timesync_message(0, 1))
    assert session.pop_new_handler_errors() == []  # the same kind is not reported again
    d.run_until(d.now + 0.5)
    assert d.messages("ATTITUDE")  # the vehicle goes on
