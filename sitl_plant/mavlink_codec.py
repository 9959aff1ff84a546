"""pymavlink's generated MAVLink 2 codec, framed for UDP datagrams (no mavutil).

One datagram carries whole MAVLink frames. Each datagram is decoded on its own, so a truncated
or corrupt datagram can never poison the next one; anything that is not a whole valid frame is
counted as malformed. A frame of a message id this dialect does not know is checked as the
MAVLink C library checks it (CRC with extra byte 0): valid ones are counted as unknown, the rest
as malformed; neither is a message (pymavlink hands such frames over unchecked).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

STATUSTEXT_CHUNK_LEN = 50
_THRUST_BODY = struct.Struct("<3f")
_SET_ATTITUDE_TARGET_BASE_LEN = 39  # payload bytes before the thrust_body extension
_MAVLINK2_HEADER_LEN = 10


@dataclass(frozen=True)
class Decoded:
    """The frames of one datagram: the valid messages, and how many bytes/frames were bad."""

    messages: list
    malformed: int
    """Count of bad frames or stray bytes runs (0 for a clean datagram)."""
    unknown: int = 0
    """Whole, CRC-valid frames of message ids this dialect does not know."""


class LinkCodec:
    """Encoder and datagram decoder for one link (its own sequence numbers and parser)."""

    def __init__(self, system_id: int, component_id: int, *, signer=None,
                 link_id: int = 0) -> None:
        """signer: an object with ``stamp_outgoing(encoder, link_id)`` (session.signing.Signing)
        that makes the frames signed, or None."""
        self._encoder = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._signer = signer
        self._link_id = link_id

    def encode(self, message) -> bytes:
        """One MAVLink 2 frame (signed if there is a signer); advances the sequence number."""
        if self._signer is not None:
            self._signer.stamp_outgoing(self._encoder, self._link_id)
        data = message.pack(self._encoder)
        self._encoder.seq = (self._encoder.seq + 1) % 256
        return bytes(data)

    def decode(self, data: bytes) -> Decoded:
        """All frames of one datagram; never raises on bad input."""
        parser = self._parser
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        messages = []
        malformed = unknown = 0
        try:
            frames = parser.parse_buffer(data) or []
            for frame in frames:
                if isinstance(frame, mavlink.MAVLink_bad_data):
                    malformed += 1
                elif isinstance(frame, mavlink.MAVLink_unknown):
                    if _crc_ok_without_extra(bytes(frame.get_msgbuf())):
                        unknown += 1
                    else:
                        malformed += 1
                else:
                    messages.append(frame)
        except Exception:  # pymavlink raises assorted errors on hostile bytes
            malformed += 1
        if parser.buf_len() > 0:  # a frame cut short
            malformed += 1
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        return Decoded(messages, malformed, unknown)


def _crc_ok_without_extra(frame: bytes) -> bool:
    """The X.25 CRC of a frame of an unknown message, with CRC extra 0 (the C library's rule)."""
    if len(frame) < 8:
        return False
    signed = frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
    end = len(frame) - 2 - (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
    if end < 1:
        return False
    crc = mavlink.x25crc(frame[1:end])
    crc.accumulate(b"\0")
    return crc.crc == int.from_bytes(frame[end:end + 2], "little")


def thrust_body_of(message) -> tuple[float, float, float]:
    """SET_ATTITUDE_TARGET's ``thrust_body`` extension (body FRD, normalised), zeros if absent.

    pymavlink 2.4.50's message definition lacks this field, so it is read from the raw payload
    (MAVLink 2 trims trailing zero bytes; missing bytes are zeros).
    """
    raw = getattr(message, "_msgbuf", None)
    if raw is None or raw[0] != mavlink.PROTOCOL_MARKER_V2:
        return (0.0, 0.0, 0.0)
    signed = raw[2] & mavlink.MAVLINK_IFLAG_SIGNED
    end = len(raw) - 2 - (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
    payload = bytes(raw[_MAVLINK2_HEADER_LEN:end])
    extension = payload[_SET_ATTITUDE_TARGET_BASE_LEN:_SET_ATTITUDE_TARGET_BASE_LEN + 12]
    return _THRUST_BODY.unpack(extension.ljust(12, b"\0"))


def statustext_messages(severity: int, text: str, chunk_id: int) -> list:
    """STATUSTEXT message(s) for ``text``: one if it fits in 50 characters, else MAVLink 2 chunks.

    ``chunk_id`` (1..65535) ties the chunks of one long text together; 0 marks a single frame.
    """
    data = text.encode("utf-8", errors="replace")
    if len(data) <= STATUSTEXT_CHUNK_LEN:
        return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
    chunks = [data[i:i + STATUSTEXT_CHUNK_LEN] for i in range(0, len(data), STATUSTEXT_CHUNK_LEN)]
    if len(chunks[-1]) == STATUSTEXT_CHUNK_LEN:
        chunks.append(b"")  # a short (empty) chunk ends the sequence
    return [
        mavlink.MAVLink_statustext_message(severity, chunk, chunk_id, seq)
        for seq, chunk in enumerate(chunks)
    ]
