"""``sitl-plant --tlog``: every frame in and out, readable by pymavlink, even after SIGKILL."""

from __future__ import annotations

import io
import signal
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from server_harness import MavClient, PlantProcess, free_udp_port, free_udp_socket
from sitl_plant.tlog import TlogWriter, frames_of


def _read_tlog(path) -> list:
    """(timestamp s, message) of every frame, read by pymavlink's own tlog reader."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        msg = log.recv_match(blocking=False)
        if msg is None:
            return out
        out.append((msg._timestamp, msg))


def test_a_killed_plant_leaves_a_tlog_with_both_directions(tmp_path):
    path = tmp_path / "flight.tlog"
    sock = free_udp_socket()
    with PlantProcess("--tlog", str(path), offboard_remote_port=sock.getsockname()[1],
                      gcs_remote_port=free_udp_port()) as proc:
        client = MavClient(sock, proc.ready.offboard_local, mav_type=mavlink.MAV_TYPE_GCS)
        try:
            client.poll(0.3)
            client.send_raw(b"junk before a frame")
            client.heartbeat()
            client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1))
            assert client.wait_type("PARAM_VALUE", 3.0) is not None
            client.poll(0.5)
            started = time.time()
            proc.stop(sig=signal.SIGKILL)
        finally:
            client.close()
    messages = _read_tlog(path)
    ours = [m for _, m in messages if m.get_srcSystem() == 255]
    theirs = [m for _, m in messages if m.get_srcSystem() == 1]
    assert [m.get_type() for m in ours] == ["HEARTBEAT", "PARAM_REQUEST_READ"]
    assert any(m.get_type() == "PARAM_VALUE" for m in theirs)
    assert sum(m.get_type() == "ATTITUDE" for m in theirs) > 50  # 100 Hz for ~1 s
    stamps = [t for t, _ in messages]
    assert abs(stamps[-1] - started) < 5.0  # UNIX time of boot plus sim time


def test_frames_of_keeps_whole_valid_frames_only():
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    a = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    b = mavlink.MAVLink_ping_message(1, 2, 0, 0).pack(mav)
    assert frames_of(bytes(a) + b"\x00\x01junk" + bytes(b)) == [bytes(a), bytes(b)]
    assert frames_of(bytes(a)[:-1]) == []
    assert frames_of(b"") == []


def test_the_writer_stops_at_its_size_limit():
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    frame = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))
    out = io.BytesIO()
    writer = TlogWriter(out, max_bytes=3 * (8 + len(frame)))
    writer.write_frames(1.0, [frame] * 5)
    assert writer.full and writer.frames_written == 3
    assert len(out.getvalue()) == 3 * (8 + len(frame))
    assert out.getvalue()[:8] == (1_000_000).to_bytes(8, "big")


def test_a_plant_killed_at_once_leaves_its_whole_ground_truth_sidecar(tmp_path):
    """The metadata is written and flushed when the log opens (it was left to the periodic
    flush: a plant killed within its first second left an empty sidecar)."""
    from server_harness import truth_meta
    log = tmp_path / "truth.csv"
    with PlantProcess("--log", str(log), offboard_remote_port=free_udp_port(),
                      gcs_remote_port=free_udp_port()) as proc:
        proc.stop(sig=signal.SIGKILL)
    meta = truth_meta(log)
    assert meta["lockstep"] == "off" and meta["speed_factor"] == "1" and "scenario" in meta
