"""The link-grab datagrams, sent before the legitimate client's first frame: none is a MAVLink
message, so none may take a link (the plant follows the first sender of a valid frame).

Random bytes, broken frames (truncated, bit-flipped, wrong length or CRC) and frames of message
ids the dialect does not know, such as the 12 bytes ``fd 00 00 00 00 01 01 ee ee ee 00 00`` that
once took a link: MAVLink 1 and 2, empty or with a payload, signed flag, CRC zero, random or
valid with CRC extra 0 (as the C library checks an unknown id). Pure and seeded; every datagram
is checked with pymavlink's own parser to hold no frame of a known message.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.fuzz.broken import broken_frame, random_bytes
from sitl_plant.fuzz.draws import Draws
from sitl_plant.fuzz.generate import LINKS, MAX_DATAGRAM

GRAB_KINDS = ("random-bytes", "broken-frame", "unknown-message")
UNKNOWN_12 = bytes.fromhex("fd 00 00 00 00 01 01 ee ee ee 00 00")
"""An empty MAVLink 2 frame of message id 0xEEEEEE with CRC 0: the first datagram on each link."""
BROKEN_WAYS = ("truncated", "bit-flip", "length", "crc")
"""Broken-frame variants that hold no whole frame (no "glued")."""
_UNKNOWN_V1_IDS = tuple(sorted(set(range(256)) - set(mavlink.mavlink_map)))


def link_grab_datagrams(rng: np.random.Generator, n: int) -> Iterator[tuple[str, str, bytes]]:
    """``n`` datagrams as (kind, link, bytes), deterministic for ``rng``'s seed; the first two
    are UNKNOWN_12 to the offboard and the GCS link."""
    d = Draws(rng, (), filter_obeyed=False)
    for link in LINKS[:n]:
        yield "unknown-message", link, UNKNOWN_12
    sent = min(n, len(LINKS))
    while sent < n:
        kind = d.pick(GRAB_KINDS)
        link = d.pick(LINKS)
        data = _build(d, kind)[:MAX_DATAGRAM]
        if holds_no_message(data):
            sent += 1
            yield kind, link, data


def _build(d: Draws, kind: str) -> bytes:
    if kind == "random-bytes":
        return random_bytes(d)
    if kind == "broken-frame":
        return broken_frame(d, BROKEN_WAYS)
    count = 1 if d.chance(0.8) else int(d.rng.integers(2, 6))
    return b"".join(unknown_frame(d) for _ in range(count))


def unknown_frame(d: Draws) -> bytes:
    """One frame of an unknown message id: MAVLink 1 one time in five, empty payload 40 %,
    CRC zero, random or valid with CRC extra 0 (a third each)."""
    size = 0 if d.chance(0.4) else int(d.rng.integers(1, 256))
    seq, system, component = (int(v) for v in d.rng.integers(256, size=3))
    if d.chance(0.2):
        header = bytes([mavlink.PROTOCOL_MARKER_V1, size, seq, system, component,
                        d.pick(_UNKNOWN_V1_IDS)])
        signature = b""
    else:
        signed = d.chance(0.2)
        incompat = mavlink.MAVLINK_IFLAG_SIGNED if signed else 0
        compat = 0 if d.chance(0.7) else int(d.rng.integers(256))
        header = bytes([mavlink.PROTOCOL_MARKER_V2, size, incompat, compat, seq, system,
                        component]) + _unknown_v2_id(d).to_bytes(3, "little")
        signature = d.rng.bytes(mavlink.MAVLINK_SIGNATURE_BLOCK_LEN) if signed else b""
    body = header + d.rng.bytes(size)
    how = d.pick(("zero", "random", "extra-0"))
    if how == "zero":
        crc = 0
    elif how == "random":
        crc = int(d.rng.integers(1 << 16))
    else:
        x25 = mavlink.x25crc(body[1:])
        x25.accumulate(b"\0")
        crc = x25.crc
    return body + crc.to_bytes(2, "little") + signature


def _unknown_v2_id(d: Draws) -> int:
    """A 24-bit message id the dialect does not know (0xEEEEEE one time in three)."""
    if d.chance(1 / 3):
        return 0xEEEEEE
    while True:
        msg_id = int(d.rng.integers(1 << 24))
        if msg_id not in mavlink.mavlink_map:
            return msg_id


def holds_no_message(data: bytes) -> bool:
    """True if pymavlink's parser finds no frame of a known message in ``data`` (frames of
    unknown ids, which pymavlink hands over unchecked, and bad data are no message)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        frames = parser.parse_buffer(data) or []
    except Exception:  # pymavlink raises assorted errors on hostile bytes: regenerate
        return False
    return all(isinstance(f, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown)) for f in frames)
