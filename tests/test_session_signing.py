"""MAVLink 2 signing as PX4 does it (MAV_SIGN_CFG), checked with pymavlink's own signing."""

from __future__ import annotations

import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from server_harness import MavClient, PlantProcess, SessionDriver, free_udp_port, free_udp_socket
from sitl_plant.params import parse_param_assignment
from sitl_plant.server import ServerOptions, build_session
from sitl_plant.session.signing import EPOCH_2015_S, load_signing_key

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _now_stamp() -> int:
    return int((time.time() - EPOCH_2015_S) * 100_000)


def _key_file(tmp_path, key: bytes = KEY, timestamp: int = 0):
    path = tmp_path / "mavlink-signing-key.bin"
    path.write_bytes(key + struct.pack("<Q", timestamp))
    return path


def _session(tmp_path, sign_cfg: int = 2, **key_file):
    options = ServerOptions(signing_key_file=str(_key_file(tmp_path, **key_file)),
                            params=(parse_param_assignment(f"MAV_SIGN_CFG={sign_cfg}"),))
    return build_session(options, unix_time_at_boot_s=time.time())


def _sign_with(d: SessionDriver, key: bytes | None, timestamp: int | None = None,
               link_id: int = 3) -> None:
    d.codec.signing.secret_key = key
    d.codec.signing.sign_outgoing = key is not None
    d.codec.signing.link_id = link_id
    d.codec.signing.timestamp = _now_stamp() if timestamp is None else timestamp


def test_unsigned_and_wrongly_signed_commands_are_dropped_and_counted(tmp_path):
    d = SessionDriver(_session(tmp_path))
    assert d.arm(force=True) == []  # unsigned
    _sign_with(d, OTHER_KEY)
    assert d.arm(force=True) == []  # signed with another key
    assert not d.session.armed
    counters = d.session.signing.counters
    assert (counters.unsigned_dropped, counters.bad_signature) == (1, 1)
    _sign_with(d, KEY)
    assert d.arm(force=True) == [ACCEPTED]
    assert d.session.armed


def test_a_replayed_frame_is_refused_and_a_forged_timestamp_blocks_nobody(tmp_path):
    d = SessionDriver(_session(tmp_path))
    _sign_with(d, KEY)
    frame = bytes(mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 21196, 0, 0, 0, 0, 0)
                  .pack(d.codec))
    d.deliver(frame)
    assert d.session.armed
    d.session.commander.disarm(d.now, forced=True)
    d.deliver(frame)  # the same bytes again
    assert not d.session.armed and d.session.signing.counters.replayed == 1
    # A frame of the same stream with a far-future timestamp but a wrong signature must not
    # move the stream's timestamp (pymavlink's own check would let it).
    forged = bytearray(frame)
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")
    d.deliver(bytes(forged))
    assert d.session.signing.counters.bad_signature == 1
    assert d.arm(force=True) == [ACCEPTED]


def test_a_new_stream_more_than_a_minute_old_is_refused(tmp_path):
    d = SessionDriver(_session(tmp_path))
    _sign_with(d, KEY, timestamp=_now_stamp() - 61 * 100_000)
    assert d.arm(force=True) == []
    assert d.session.signing.counters.replayed == 1
    _sign_with(d, KEY, link_id=4)
    assert d.arm(force=True) == [ACCEPTED]


def test_what_px4_lets_through_unsigned_and_what_it_ignores(tmp_path):
    d = SessionDriver(_session(tmp_path))
    d.deliver(mavlink.MAVLink_radio_status_message(200, 180, 90, 10, 5, 0, 0))
    assert d.session.signing.counters.unsigned_allowed == 1
    _sign_with(d, KEY)
    d.deliver(mavlink.MAVLink_setup_signing_message(1, 1, list(OTHER_KEY), 0))
    assert d.session.signing.counters.setup_signing_ignored == 1  # USB only in PX4
    assert d.session.signing.key.secret == KEY


def test_with_signing_required_unsigned_frames_take_no_link_and_set_nothing(tmp_path):
    d = SessionDriver(_session(tmp_path))
    default_peer = d.session.link_peer("offboard")
    d.deliver(mavlink.MAVLink_param_set_message(1, 1, b"MAV_SIGN_CFG", 0.0,
                                                mavlink.MAV_PARAM_TYPE_INT32))
    d.deliver(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert d.session.link_peer("offboard") == default_peer
    assert d.session.params.get("MAV_SIGN_CFG") == 2


def test_outgoing_frames_are_signed_with_the_key(tmp_path):
    d = SessionDriver(_session(tmp_path))
    d.parser.signing.secret_key = KEY  # no allow_unsigned_callback: unsigned frames are dropped
    d.run_until(1.0)
    assert len(d.sent) > 300
    assert d.parser.signing.goodsig_count == len(d.sent)
    assert d.parser.signing.badsig_count == d.parser.signing.reject_count == 0


def test_optional_signing_accepts_unsigned_frames(tmp_path):
    d = SessionDriver(_session(tmp_path, sign_cfg=0))
    assert d.arm(force=True) == [ACCEPTED]


def test_a_bad_key_file_is_refused_naming_it(tmp_path):
    path = tmp_path / "short.bin"
    path.write_bytes(b"\x01" * 20)
    with pytest.raises(ValueError, match="short.bin.*32 bytes"):
        load_signing_key(str(path))
    bare = tmp_path / "bare.bin"
    bare.write_bytes(KEY)
    assert load_signing_key(str(bare)).secret == KEY


def test_over_the_wire_only_the_signed_client_commands_the_plant(tmp_path):
    key_file = _key_file(tmp_path)
    signed_sock, unsigned_sock = free_udp_socket(), free_udp_socket()
    with PlantProcess("--signing-key-file", str(key_file), "--param", "MAV_SIGN_CFG=1",
                      offboard_remote_port=signed_sock.getsockname()[1],
                      gcs_remote_port=free_udp_port()) as proc:
        signed = MavClient(signed_sock, proc.ready.offboard_local)
        intruder = MavClient(unsigned_sock, proc.ready.offboard_local)
        signed.mav.signing.secret_key = KEY
        signed.mav.signing.sign_outgoing = True
        signed.mav.signing.timestamp = _now_stamp()
        signed.parser.signing.secret_key = KEY  # what the plant sends must verify
        try:
            intruder.command_long(ARM, 1, 21196)
            assert intruder.wait_ack(ARM, 1.0) is None
            signed.poll(0.1)  # drain the second of telemetry queued meanwhile
            signed.heartbeat()
            signed.command_long(ARM, 1, 21196)
            ack = signed.wait_ack(ARM, 3.0)
            assert ack is not None and ack.result == ACCEPTED
            assert signed.parser.signing.goodsig_count > 10
            assert signed.parser.signing.badsig_count == 0
        finally:
            signed.close()
            intruder.close()
    assert "1 unsigned and 0 wrongly signed frames dropped" in proc.stderr, proc.stderr
