"""A telemetry log (``.tlog``) of every MAVLink frame the plant receives and sends.

The format QGroundControl, MAVProxy/MAVExplorer and pymavlink's ``mavutil.mavlink_connection``
read: for each frame, its time as a big-endian uint64 of microseconds since the UNIX epoch,
then the frame's bytes as they crossed the wire (signature included). Incoming datagrams are
split into their frames; bytes that are no valid frame (junk, a bad CRC, a frame cut short) are
not written, since no reader could parse them (the session counts them as malformed).

The time stamp is the vehicle's: the UNIX time of boot plus simulated seconds, so a log made at
``--speed-factor 10`` plays back at the vehicle's pace and lines up with ``time_boot_ms``.
Every :meth:`TlogWriter.write_frames` call flushes, so a plant that is killed leaves a readable
file; past ``max_bytes`` the log stops (said once on the error stream) instead of filling a disk.
"""

from __future__ import annotations

import struct
from typing import BinaryIO, Iterable

from pymavlink.dialects.v20 import common as mavlink

_STAMP = struct.Struct(">Q")


def frames_of(data: bytes) -> list[bytes]:
    """The whole, CRC-valid MAVLink 1/2 frames in one datagram, as raw bytes (never raises)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        messages = parser.parse_buffer(data) or []
    except Exception:  # pymavlink raises assorted errors on hostile bytes
        return []
    return [bytes(m.get_msgbuf()) for m in messages if not isinstance(m, mavlink.MAVLink_bad_data)]


class TlogWriter:
    """Appends time-stamped frames to an open binary file, up to ``max_bytes``."""

    def __init__(self, file: BinaryIO, max_bytes: int) -> None:
        self._file = file
        self.max_bytes = max_bytes
        self.bytes_written = 0
        self.frames_written = 0
        self.full = False
        """True once the size limit stopped the log."""

    def write_frames(self, unix_time_s: float, frames: Iterable[bytes]) -> None:
        """Write each frame stamped with ``unix_time_s``, then flush."""
        stamp = _STAMP.pack(max(0, int(round(unix_time_s * 1e6))))
        wrote = False
        for frame in frames:
            if self.full:
                break
            if self.bytes_written + len(stamp) + len(frame) > self.max_bytes:
                self.full = True
                break
            self._file.write(stamp)
            self._file.write(frame)
            self.bytes_written += len(stamp) + len(frame)
            self.frames_written += 1
            wrote = True
        if wrote:
            self._file.flush()

    def close(self) -> None:
        self._file.close()
