"""Random bytes and broken frames: the "random-bytes" and "broken-frame" datagrams."""

from __future__ import annotations

import numpy as np

from sitl_plant.fuzz.draws import Draws

MAX_RANDOM_LEN = 60000
"""Longest random-bytes datagram, bytes."""
BROKEN_WAYS = ("truncated", "bit-flip", "length", "crc", "glued")


def random_bytes(d: Draws) -> bytes:
    """1..300 random bytes (one time in fifty up to MAX_RANDOM_LEN), sometimes dense with
    start-of-frame markers."""
    size = (int(d.rng.integers(1, MAX_RANDOM_LEN + 1)) if d.chance(0.02)
            else int(d.rng.integers(1, 301)))
    data = bytearray(d.rng.bytes(size))
    if d.chance(0.3):  # dense start-of-frame markers: every one starts a header parse
        marks = d.rng.random(size) < 0.2
        data = bytes(np.where(marks, d.rng.choice([0xFD, 0xFE], size),
                              np.frombuffer(bytes(data), np.uint8)).astype(np.uint8))
    return bytes(data)


def broken_frame(d: Draws, ways: tuple[str, ...] = BROKEN_WAYS) -> bytes:
    """A hostile frame truncated, bit-flipped, with a wrong length or CRC, or several frames
    (some mangled) glued between random bytes; one of ``ways``."""
    how = d.pick(ways)
    if how == "glued":
        return glued(d)
    frame = bytearray(d.hostile_message_frame())
    if how == "truncated":
        return bytes(frame[:int(d.rng.integers(1, len(frame)))])
    if how == "bit-flip":
        for _ in range(int(d.rng.integers(1, 9))):
            frame[int(d.rng.integers(len(frame)))] ^= 1 << int(d.rng.integers(8))
    elif how == "length":
        frame[1] = (frame[1] + int(d.rng.integers(1, 256))) % 256
    else:
        frame[-2] ^= 0xFF if d.chance(0.5) else int(d.rng.integers(1, 256))
    return bytes(frame)


def glued(d: Draws) -> bytes:
    """2..6 hostile frames, some mangled, each after 0..20 random bytes."""
    parts = []
    for _ in range(int(d.rng.integers(2, 7))):
        parts.append(d.rng.bytes(int(d.rng.integers(0, 21))))
        frame = d.hostile_message_frame()
        parts.append(frame if d.chance(0.6) else mangle(d, frame))
    return b"".join(parts)


def mangle(d: Draws, frame: bytes) -> bytes:
    """``frame`` with one bit flipped."""
    data = bytearray(frame)
    data[int(d.rng.integers(len(data)))] ^= 1 << int(d.rng.integers(8))
    return bytes(data)
