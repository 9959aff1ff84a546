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
