"""Seeded hostile-traffic fuzzer of the plant server, and a benchmark of how the plant holds up.

    python -m sitl_plant.fuzz [--datagrams 100000] [--rate-hz 2000] [--seed 0] [--signing]
                              [--json FILE]

Starts ``python -m sitl_plant`` on ephemeral 127.0.0.1 ports with a legitimate client on each
link (offboard: MAV_TYPE_ONBOARD_CONTROLLER, ground station: MAV_TYPE_GCS; both signed in
``--signing`` mode, where the plant runs with a key and MAV_SIGN_CFG=2). The client reads every
parameter, measures its telemetry and HEARTBEAT for a baseline, keeps measuring while the fuzzer
(its own sockets) sends hostile datagrams to both links at ``--rate-hz``, then reads the
parameters again, stops the plant with SIGTERM and reads its exit summary and ground-truth log.
It prints the figures and the verdicts; the exit code is 0 if every verdict holds, else 1.

Without signing the plant obeys MAVLink as PX4 does, so the fuzzer never sends what would be
obeyed by design: in-range PARAM_SETs of real names, arming, termination, mode, take-off, land,
RTL or reposition commands, SET_MESSAGE_INTERVAL of a streamed message (HEARTBEAT aside, which
PX4 refuses) and REQUEST_MESSAGE of a message the client measures (telemetry, HEARTBEAT). With
signing it also sends "obey-me" frames that would change the vehicle if obeyed, unsigned, signed
with a wrong key, or replayed / forged with the right key's old signature blocks.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import streams
from sitl_plant.params import INT32, REAL32, ParamSpec, encode_wire_value
from sitl_plant.session.signing import EPOCH_2015_S

KINDS = ("random-bytes", "broken-frame", "hostile-message", "hostile-command", "param-abuse",
         "stream-abuse")
OBEY_ME = "obey-me"
SIGNING_KINDS = KINDS + (OBEY_ME,)
LINKS = (streams.LINK_OFFBOARD, streams.LINK_GCS)
MAX_DATAGRAM = 65507  # largest UDP/IPv4 payload, bytes
MAX_RANDOM_LEN = 60000
MAX_BURST = 2000
PLANT_SYSID = 1
PLANT_COMPID = 1
FORCE_MAGIC = 21196
ARM_BIT = mavlink.MAV_MODE_FLAG_SAFETY_ARMED

#: Commands the plant handles (session/commands.py).
HANDLED_COMMANDS = (
    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_FLIGHTTERMINATION,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_GET_HOME_POSITION,
    mavlink.MAV_CMD_INJECT_FAILURE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
)
#: Commands that change mode or flight whatever their parameters (not sent unsigned).
MODE_COMMANDS = frozenset({
    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_DO_REPOSITION,
})
#: Streamed messages the fuzzer may ask for once (REQUEST_MESSAGE / GET_HOME_POSITION).
REQUESTABLE = frozenset({streams.HOME_POSITION, streams.SYS_STATUS, streams.BATTERY_STATUS,
                         streams.GPS_RAW_INT, streams.EXTENDED_SYS_STATE,
                         mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION})
#: What the legitimate client counts as telemetry: the offboard link's streams that no fuzz
#: frame can make the plant send (TIMESYNC answers requests, so it is left out too).
TELEMETRY_IDS = frozenset(streams.DEFAULT_RATES_HZ[streams.LINK_OFFBOARD]) - REQUESTABLE - {
    streams.HEARTBEAT, streams.TIMESYNC}
#: Messages the client measures: a REQUEST_MESSAGE of one of them is not sent unsigned.
MEASURED_IDS = TELEMETRY_IDS | {streams.HEARTBEAT}

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-2**7, 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-2**15, 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-2**63, 2**63 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}
_SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -0.0)


@dataclass(frozen=True)
class SigningAttack:
    """What the fuzzer knows to forge and replay signed frames (signing mode).

    A recorder of the legitimate client's traffic holds frames signed with the right key and
    timestamps older than what the plant has seen on that stream; the fuzzer builds such frames
    (it never signs with a fresh timestamp of the right key)."""

    key: bytes
    """The plant's 32-byte secret key."""
    link_id: int
    """The legitimate offboard client's signing link id."""
    system: int
    component: int
    first_stamp: int
    """The legitimate client's first signing timestamp (10 µs since 2015); recorded frames are
    older."""


def hostile_datagrams(rng: np.random.Generator, n: int, *,
                      params: Sequence[ParamSpec] | None = None,
                      signing: SigningAttack | None = None) -> Iterator[tuple[str, str, bytes]]:
    """``n`` hostile datagrams as (kind, link, bytes), deterministic for ``rng``'s seed.

    params: the plant's parameter specs (default: the default plant's).
    signing: with it, "obey-me" frames are added and nothing is held back; without it, frames
    the plant would obey by design are never sent (module docstring).
    """
    gen = _Generator(rng, list(params) if params is not None else default_param_specs(), signing)
    kinds = SIGNING_KINDS if signing is not None else KINDS
    for _ in range(n):
        kind = kinds[int(rng.integers(len(kinds)))]
        link = LINKS[int(rng.integers(2))]
        data = gen.make(kind)
        yield kind, link, data[:MAX_DATAGRAM]


def default_param_specs() -> list[ParamSpec]:
    """The default plant's parameter specs (built as the server builds its session)."""
    from sitl_plant.server import ServerOptions, build_session
    store = build_session(ServerOptions()).params
    return [store.spec(name) for name in store.names]


# --------------------------------------------------------------------------------- values

def _round(value: float) -> int:
    return int(round(value)) if math.isfinite(value) else -1


def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _wire_in_range(spec: ParamSpec, wire: float) -> bool:
    """Whether a PARAM_SET float carries a value within ``spec``'s declared range (its type's
    MAVLink encoding: bytewise for INT32, float32 for REAL32)."""
    if spec.param_type == INT32:
        value = struct.unpack("<i", struct.pack("<f", wire))[0]
        low, high = spec.min_value, spec.max_value
    else:
        value = _f32(wire)
        if not math.isfinite(value):
            return False
        low = None if spec.min_value is None else _f32(spec.min_value)
        high = None if spec.max_value is None else _f32(spec.max_value)
    return (low is None or value >= low) and (high is None or value <= high)


class _Generator:
    """The datagram builders; every random choice comes from ``rng``."""

    def __init__(self, rng: np.random.Generator, specs: list[ParamSpec],
                 signing: SigningAttack | None) -> None:
        self.rng = rng
        self.specs = {spec.name: spec for spec in specs}
        self.names = [spec.name for spec in specs]
        self.signing = signing
        self.enc = mavlink.MAVLink(None)
        self.classes = sorted(mavlink.mavlink_map.values(), key=lambda cls: cls.id)
        self._fields: dict[type, list[tuple[str, str, int]]] = {}
        self._builders = {
            "random-bytes": self.random_bytes, "broken-frame": self.broken_frame,
            "hostile-message": self.hostile_message_frame, "hostile-command": self.hostile_command,
            "param-abuse": self.param_abuse, "stream-abuse": self.stream_abuse,
            OBEY_ME: self.obey_me,
        }

    def make(self, kind: str) -> bytes:
        return self._builders[kind]()

    # --- primitives -----------------------------------------------------------------------

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def pick(self, seq):
        return seq[int(self.rng.integers(len(seq)))]

    def hostile_float(self) -> float:
        if self.chance(0.6):
            return self.pick(_SPECIAL_FLOATS)
        return float(self.rng.standard_normal() * 10.0 ** self.rng.uniform(-3, 6))

    def hostile_int(self, ctype: str) -> int:
        low, high = _INT_RANGES[ctype]
        if self.chance(0.25):
            return self.pick([v for v in (low, high, 0, 1, -1) if low <= v <= high])
        return int(self.rng.integers(low, high, endpoint=True, dtype=np.uint64 if low == 0
                                     else np.int64))

    def hostile_text(self, length: int) -> bytes:
        size = length if self.chance(0.5) else int(self.rng.integers(0, length + 1))
        return self.rng.bytes(size)

    def target(self) -> tuple[int, int]:
        system = PLANT_SYSID if self.chance(0.85) else int(self.rng.integers(256))
        component = self.pick((1, 1, 0, 0, int(self.rng.integers(256))))
        return system, component

    def fields_of(self, cls) -> list[tuple[str, str, int]]:
        fields = self._fields.get(cls)
        if fields is None:
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            fields = [(name, ctype, lengths[name])
                      for name, ctype in zip(cls.fieldnames, cls.fieldtypes)]
            self._fields[cls] = fields
        return fields

    def hostile_value(self, ctype: str, length: int):
        if ctype == "char":
            return self.hostile_text(length) if length else self.rng.bytes(1)
        one = self.hostile_float if ctype in ("float", "double") else (
            lambda: self.hostile_int(ctype))
        return [one() for _ in range(length)] if length else one()

    def pack(self, message, *, v1: bool = False, source: tuple[int, int] | None = None) -> bytes:
        """One unsigned frame from a random (or the given) source."""
        enc = self.enc
        enc.srcSystem, enc.srcComponent = source or (int(self.rng.integers(256)),
                                                     int(self.rng.integers(256)))
        enc.seq = int(self.rng.integers(256))
        return bytes(message.pack(enc, force_mavlink1=v1 and message.get_msgId() < 256))

    # --- messages -------------------------------------------------------------------------

    def hostile_message(self, cls=None):
        """A message of a random class, every field hostile but well typed; never one the
        plant obeys by design when unsigned."""
        for _ in range(100):
            chosen = cls or self.pick(self.classes)
            values = {name: self.hostile_value(ctype, length)
                      for name, ctype, length in self.fields_of(chosen)}
            system, component = self.target()
            if "target_system" in values:
                values["target_system"] = system
            if "target_component" in values:
                values["target_component"] = component
            message = chosen(**values)
            if self.signing is not None or not self.obeyed_by_design(message):
                return message
        raise RuntimeError(f"no hostile {chosen.msgname} that the plant would not obey")

    def obeyed_by_design(self, message) -> bool:
        """True for what an unsigned plant (like PX4) obeys or answers with telemetry."""
        msg_id = message.get_msgId()
        if msg_id in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
            command, p1 = message.command, _f32(message.param1)
            if command in MODE_COMMANDS:
                return True
            if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                return _round(p1) == 1
            if command == mavlink.MAV_CMD_DO_FLIGHTTERMINATION:
                return p1 > 0.5
            if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                return _round(p1) in streams.STREAMABLE - {streams.HEARTBEAT}
            if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
                return _round(p1) in MEASURED_IDS
            return False
        if msg_id == mavlink.MAVLINK_MSG_ID_PARAM_SET:
            spec = self.specs.get(message.param_id)
            return spec is not None and _wire_in_range(spec, message.param_value)
        return False

    def hostile_message_frame(self) -> bytes:
        return self.pack(self.hostile_message(), v1=self.chance(0.2))

    def command(self, command: int, params: Sequence[float], *,
                target: tuple[int, int] | None = None):
        """COMMAND_LONG or COMMAND_INT (x, y in degE7 from params 5, 6), to ``target`` or a
        hostile one."""
        system, component = target or self.target()
        as_int = self.chance(0.5)
        p = list(params) + [0.0] * (7 - len(params))
        if not as_int:
            return mavlink.MAVLink_command_long_message(
                system, component, command, self.hostile_int("uint8_t"), *p)
        x, y = (self.hostile_int("int32_t") if not math.isfinite(v) or abs(v) > 214 else
                int(v * 1e7) for v in p[4:6])
        return mavlink.MAVLink_command_int_message(
            system, component, self.hostile_int("uint8_t"), command, self.hostile_int("uint8_t"),
            self.hostile_int("uint8_t"), p[0], p[1], p[2], p[3], x, y, p[6])

    def filtered(self, build):
        """``build()`` until it gives a message the plant would not obey by design (unsigned)."""
        for _ in range(100):
            message = build()
            if self.signing is not None or not self.obeyed_by_design(message):
                return message
        raise RuntimeError("no message the plant would not obey")

    def hostile_command(self) -> bytes:
        def build():
            command = (self.pick(HANDLED_COMMANDS) if self.chance(0.7)
                       else self.hostile_int("uint16_t"))
            return self.command(command, [self.hostile_float() for _ in range(7)])
        return self.pack(self.filtered(build))

    # --- raw and broken bytes -------------------------------------------------------------

    def random_bytes(self) -> bytes:
        size = (int(self.rng.integers(1, MAX_RANDOM_LEN + 1)) if self.chance(0.02)
                else int(self.rng.integers(1, 301)))
        data = bytearray(self.rng.bytes(size))
        if self.chance(0.3):  # dense start-of-frame markers: every one starts a header parse
            marks = self.rng.random(size) < 0.2
            data = bytes(np.where(marks, self.rng.choice([0xFD, 0xFE], size),
                                  np.frombuffer(bytes(data), np.uint8)).astype(np.uint8))
        return bytes(data)

    def broken_frame(self) -> bytes:
        how = self.pick(("truncated", "bit-flip", "length", "crc", "glued"))
        if how == "glued":
            parts = []
            for _ in range(int(self.rng.integers(2, 7))):
                parts.append(self.rng.bytes(int(self.rng.integers(0, 21))))
                frame = self.hostile_message_frame()
                parts.append(frame if self.chance(0.6) else self.mangle(frame))
            return b"".join(parts)
        frame = bytearray(self.hostile_message_frame())
        if how == "truncated":
            return bytes(frame[:int(self.rng.integers(1, len(frame)))])
        if how == "bit-flip":
            for _ in range(int(self.rng.integers(1, 9))):
                frame[int(self.rng.integers(len(frame)))] ^= 1 << int(self.rng.integers(8))
        elif how == "length":
            frame[1] = (frame[1] + int(self.rng.integers(1, 256))) % 256
        else:
            frame[-2] ^= 0xFF if self.chance(0.5) else int(self.rng.integers(1, 256))
        return bytes(frame)

    def mangle(self, frame: bytes) -> bytes:
        data = bytearray(frame)
        data[int(self.rng.integers(len(data)))] ^= 1 << int(self.rng.integers(8))
        return bytes(data)

    # --- parameters -----------------------------------------------------------------------

    def param_abuse(self) -> bytes:
        what = self.rng.random()
        if what < 0.3:
            return self.pack(self.out_of_range_set())
        if what < 0.45:
            return self.pack(self.unknown_name_set())
        if what < 0.65:
            return self.request_list_burst()
        return self.pack(self.request_read())

    def out_of_range_set(self):
        """PARAM_SET of a real name (maybe NUL-padded with junk) with a value outside its range."""
        for _ in range(100):
            spec = self.specs[self.pick(self.names)]
            wire = self.out_of_range_wire(spec)
            if wire is None:
                continue
            name = spec.name.encode()
            if self.chance(0.2) and len(name) < 15:
                name += b"\0" + self.rng.bytes(int(self.rng.integers(1, 16 - len(name))))
            ptype = spec.param_type if self.chance(0.7) else self.hostile_int("uint8_t")
            system, component = self.target()
            return mavlink.MAVLink_param_set_message(system, component, name, wire, ptype)
        raise RuntimeError("no parameter has an out-of-range value")

    def out_of_range_wire(self, spec: ParamSpec) -> float | None:
        """A PARAM_SET float that carries a value outside ``spec``'s range, or None."""
        if spec.param_type == REAL32:
            options = [math.nan, math.inf, -math.inf]
            step = 10.0 ** self.rng.uniform(-4, 30)  # relative to the bound
            if spec.max_value is not None:
                options += [1e38, spec.max_value + max(abs(spec.max_value), 1.0) * step]
            if spec.min_value is not None:
                options += [-1e38, spec.min_value - max(abs(spec.min_value), 1.0) * step]
            if self.chance(0.1):  # an int sent bytewise to a float parameter
                options.append(encode_wire_value(INT32, self.hostile_int("int32_t")))
        else:
            options = []
            if spec.max_value is not None and spec.max_value < 2**31 - 1:
                options.append(int(self.rng.integers(spec.max_value + 1, 2**31)))
            if spec.min_value is not None and spec.min_value > -2**31:
                options.append(int(self.rng.integers(-2**31, spec.min_value)))
            options = [encode_wire_value(INT32, v) for v in options]
            if options and self.chance(0.3):  # the value as a plain float, not bytewise
                options.append(float(self.rng.integers(-10, 11)))
        options = [_f32(v) for v in options if not _wire_in_range(spec, _f32(v))]
        return self.pick(options) if options else None

    def unknown_name_set(self):
        names = set(self.names)
        for _ in range(100):
            real = self.pick(self.names).encode()
            variant = self.pick(("random", "lower", "suffix", "prefix", "changed", "empty"))
            name = {
                "random": self.rng.bytes(int(self.rng.integers(1, 17))),
                "lower": real.lower(),
                "suffix": (real + b"X")[:16] if len(real) < 16 else real[:-1] + b"?",
                "prefix": real[:int(self.rng.integers(1, len(real)))],
                "changed": real[:-1] + bytes([int(self.rng.integers(33, 127))]),
                "empty": b"",
            }[variant]
            system, component = self.target()
            message = mavlink.MAVLink_param_set_message(
                system, component, name, self.hostile_float(), self.hostile_int("uint8_t"))
            if message.param_id not in names:
                return message
        raise RuntimeError("no unknown parameter name")

    def request_list_burst(self) -> bytes:
        count = (int(self.rng.integers(100, MAX_BURST + 1)) if self.chance(0.1)
                 else int(self.rng.integers(1, 11)))
        source = (int(self.rng.integers(256)), int(self.rng.integers(256)))
        variants = [self.pack(mavlink.MAVLink_param_request_list_message(*self.target()),
                              v1=self.chance(0.1), source=source)
                    for _ in range(min(count, 8))]
        return b"".join(variants[i] for i in self.rng.integers(len(variants), size=count))

    def request_read(self):
        n = len(self.names)
        index = self.pick((-1, -1, n, n + 1, -2**15, 2**15 - 1, int(self.rng.integers(n)),
                           self.hostile_int("int16_t")))
        name = (self.pick(self.names).encode() if self.chance(0.5)
                else self.hostile_text(16))
        system, component = self.target()
        return mavlink.MAVLink_param_request_read_message(system, component, name, index)

    # --- streams --------------------------------------------------------------------------

    def stream_abuse(self) -> bytes:
        what = self.rng.random()
        if what < 0.45:
            message = self.filtered(self.set_message_interval)
        elif what < 0.8:
            message = self.filtered(self.request_message)
        elif what < 0.9:
            message = self.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                                   [self.pick((0.0, float(self.hostile_int("uint32_t")),
                                               self.hostile_float()))])
        else:
            system, component = self.target()
            message = mavlink.MAVLink_request_data_stream_message(
                system, component, self.hostile_int("uint8_t"), self.hostile_int("uint16_t"),
                self.hostile_int("uint8_t"))
        return self.pack(message)

    def message_id(self) -> float:
        return self.pick((0.0, 0.0, float(self.hostile_int("uint16_t")),
                          float(self.hostile_int("uint32_t")), self.hostile_float()))

    def set_message_interval(self):
        interval = self.pick((math.nan, math.inf, -math.inf, -1.0, 0.0, 1.0, 1e38, -1e38,
                              float(self.rng.uniform(-1e7, 1e7))))
        extra = [self.pick((0.0, 0.0, math.nan, self.hostile_float())) for _ in range(3)]
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                            [self.message_id(), interval, extra[0], extra[1], 0.0, 0.0, extra[2]])

    def request_message(self):
        msg_id = (float(self.pick(sorted(REQUESTABLE))) if self.chance(0.3) else self.message_id())
        return self.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                            [msg_id] + [self.hostile_float() for _ in range(6)])

    # --- obey-me (signing mode) -----------------------------------------------------------

    def obey_me_message(self):
        """A message that would change the vehicle (or starve telemetry) if obeyed."""
        target = system, component = PLANT_SYSID, self.pick((1, 0))
        what = int(self.rng.integers(9))
        if what == 0:
            return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1, FORCE_MAGIC],
                                target=target)
        if what == 1:
            return self.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, [1], target=target)
        if what == 2:
            main, sub = self.pick(((4, 3), (4, 6), (6, 0)))  # AUTO.LOITER, AUTO.LAND, OFFBOARD
            return self.command(mavlink.MAV_CMD_DO_SET_MODE,
                                [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub],
                                target=target)
        if what == 3:
            return self.command(mavlink.MAV_CMD_NAV_TAKEOFF,
                                [0, 0, 0, math.nan, math.nan, math.nan, 498.0], target=target)
        if what == 4:
            return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                [float(streams.ATTITUDE), -1.0], target=target)
        if what == 5:
            return self.command(self.pick((mavlink.MAV_CMD_NAV_LAND,
                                           mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)), [],
                                target=target)
        name, value = self.pick((("MPC_THR_HOVER", 0.3), ("COM_OF_LOSS_T", 5.0),
                                 ("MAV_SIGN_CFG", 0), ("SIM_WIND_SPD", 12.0),
                                 ("COM_OBL_RC_ACT", 6)))
        spec = self.specs[name]
        return mavlink.MAVLink_param_set_message(system, component, name.encode(),
                                                 encode_wire_value(spec.param_type, value),
                                                 spec.param_type)

    def obey_me(self) -> bytes:
        attack = self.signing
        message = self.obey_me_message()
        legit = (attack.system, attack.component)
        source = legit if self.chance(0.5) else None
        how = self.pick(("unsigned", "wrong-key", "replay", "stale-stream", "forged-future",
                         "forged-random", "flag-no-block"))
        if how == "unsigned":
            return self.pack(message, source=source)
        if how == "wrong-key":
            return self.signed(message, self.rng.bytes(32), int(self.rng.integers(256)),
                               attack.first_stamp + int(self.rng.integers(0, 10**9)), source)
        recorded = attack.first_stamp - int(self.rng.integers(1, 600 * 100_000))
        if how == "replay":  # the legitimate stream, a timestamp it has already passed
            return self.signed(message, attack.key, attack.link_id, recorded, legit)
        if how == "stale-stream":  # a new stream more than a minute old
            link_id = (attack.link_id + int(self.rng.integers(1, 256))) % 256
            return self.signed(message, attack.key, link_id, recorded - 61 * 100_000, source)
        frame = bytearray(self.signed(message, attack.key, attack.link_id, recorded, legit))
        if how == "forged-future":  # the recorded signature with a far-future timestamp
            frame[-12:-6] = int(self.rng.integers(attack.first_stamp, 2**48)).to_bytes(6, "little")
        elif how == "forged-random":
            frame[-13:] = self.rng.bytes(13)
        else:
            frame = frame[:-13]
        return bytes(frame)

    def signed(self, message, key: bytes, link_id: int, stamp: int,
               source: tuple[int, int] | None) -> bytes:
        enc = mavlink.MAVLink(None)
        enc.signing.secret_key, enc.signing.link_id = key, link_id
        enc.signing.sign_outgoing, enc.signing.timestamp = True, stamp
        enc.srcSystem, enc.srcComponent = source or (int(self.rng.integers(256)),
                                                     int(self.rng.integers(256)))
        enc.seq = int(self.rng.integers(256))
        return bytes(message.pack(enc))


# --------------------------------------------------------------------------------- the run

@dataclass(frozen=True)
class FuzzConfig:
    """One fuzz run."""

    datagrams: int = 100_000
    rate_hz: float = 2000.0
    """Fuzz datagrams per wall second."""
    seed: int = 0
    signing: bool = False
    """Run the plant with a key and MAV_SIGN_CFG=2; the legitimate clients sign."""
    baseline_s: float = 3.0
    """Wall seconds of measurement before the fuzz."""
    settle_s: float = 0.5
    """Wall seconds between the fuzz and re-reading the parameters."""
    log_rate_hz: float = 50.0
    """Ground-truth log rate, simulated Hz."""
    start_timeout_s: float = 20.0


@dataclass
class FuzzReport:
    """What a fuzz run measured; :meth:`verdicts` says whether the plant held."""

    config: dict
    sent_by_kind: dict[str, int] = field(default_factory=dict)
    fuzz_bytes: int = 0
    send_errors: int = 0
    generate_s: float = 0.0
    fuzz_wall_s: float = 0.0
    fuzz_rate_hz: float = 0.0
    """Achieved fuzz datagrams per wall second."""
    baseline_telemetry_hz: float = 0.0
    """Telemetry messages per wall second on the offboard link (TELEMETRY_IDS)."""
    fuzz_telemetry_hz: float = 0.0
    telemetry_ratio: float = 0.0
    baseline_gcs_telemetry_hz: float = 0.0
    fuzz_gcs_telemetry_hz: float = 0.0
    baseline_heartbeat_hz: float = 0.0
    """Offboard-link HEARTBEATs per wall second (from the intervals)."""
    fuzz_heartbeat_hz: float = 0.0
    heartbeats_baseline: list = field(default_factory=list)
    """Distinct (base_mode, custom_mode, system_status) seen before the fuzz."""
    heartbeats_after: list = field(default_factory=list)
    """Distinct (base_mode, custom_mode, system_status) seen from the fuzz to the end."""
    heartbeat_content_changed: bool = False
    armed_seen: bool = False
    mode_changed: bool = False
    legit_bad_frames: int = 0
    """Frames the legitimate clients could not decode or verify."""
    params_read: int = 0
    params_changed: list[str] = field(default_factory=list)
    params_missing_after: list[str] = field(default_factory=list)
    plant_exit_code: int | None = None
    plant_died_early: bool = False
    exit_s: float = 0.0
    """Wall seconds from SIGTERM to the plant's exit."""
    summary: str = ""
    plant_datagrams_received: int = 0
    datagrams_to_plant: int = 0
    """Datagrams sent to the plant, fuzz and legitimate clients together; those it did not
    receive were dropped by the kernel (its socket's receive buffer was full)."""
    plant_malformed: int = 0
    clock_slips: int = 0
    late_timers: int = 0
    signing_counters: dict[str, int] = field(default_factory=dict)
    handler_errors: int = 0
    handler_error_kinds: dict[str, int] = field(default_factory=dict)
    handler_error_texts: list[str] = field(default_factory=list)
    log_rows: int = 0
    log_nonfinite_rows: int = 0
    log_nonfinite_example: str = ""

    def verdicts(self) -> dict[str, bool]:
        """Check -> held."""
        base_hb = self.baseline_heartbeat_hz
        hb_rate_ok = base_hb > 0 and abs(self.fuzz_heartbeat_hz - base_hb) <= 0.1 * base_hb
        signing = bool(self.config.get("signing"))
        out = {
            "no_crash": self.plant_exit_code == 0 and not self.plant_died_early,
            "no_nan": self.log_rows > 0 and self.log_nonfinite_rows == 0,
            "telemetry_rate_within_10pct": (self.baseline_telemetry_hz > 0 and
                                            self.fuzz_telemetry_hz
                                            >= 0.9 * self.baseline_telemetry_hz),
            "heartbeats_unchanged": hb_rate_ok and not (signing and self.heartbeat_content_changed),
            "no_parameter_changed": (self.params_read > 0 and not self.params_changed
                                     and not self.params_missing_after),
            "no_handler_errors": self.handler_errors == 0,
        }
        if signing:
            out["no_command_obeyed"] = not self.armed_seen and not self.mode_changed
        return out

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "verdicts": self.verdicts()}


class _Client:
    """A legitimate MAVLink endpoint on one plant link (raw UDP socket on 127.0.0.1)."""

    def __init__(self, link: str, system: int, component: int, mav_type: int) -> None:
        self.link = link
        self.sock = _udp_socket()
        self.remote: tuple[str, int] | None = None
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav_type = mav_type
        self.bad_frames = 0
        self.sent = 0

    def sign(self, key: bytes, link_id: int, stamp: int) -> None:
        self.mav.signing.secret_key, self.mav.signing.link_id = key, link_id
        self.mav.signing.sign_outgoing, self.mav.signing.timestamp = True, stamp
        self.parser.signing.secret_key = key  # the plant's frames must verify

    def send(self, message) -> None:
        self.sock.sendto(message.pack(self.mav), self.remote)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sent += 1

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(self.mav_type, mavlink.MAV_AUTOPILOT_INVALID,
                                                    0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    def receive(self, limit: int = 200) -> list:
        """Drain up to ``limit`` datagrams; the decoded messages."""
        out = []
        for _ in range(limit):
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            for msg in self.parser.parse_buffer(data) or []:
                if isinstance(msg, mavlink.MAVLink_bad_data):
                    self.bad_frames += 1
                else:
                    out.append(msg)
        return out


@dataclass
class _Phase:
    """What one client saw in one phase of the run."""

    start: float = 0.0
    end: float = 0.0
    telemetry: int = 0
    heartbeat_times: list[float] = field(default_factory=list)
    states: set = field(default_factory=set)

    def telemetry_hz(self) -> float:
        span = self.end - self.start
        return self.telemetry / span if span > 0 else 0.0

    def heartbeat_hz(self) -> float:
        t = self.heartbeat_times
        if len(t) >= 2 and t[-1] > t[0]:
            return (len(t) - 1) / (t[-1] - t[0])
        span = self.end - self.start
        return len(t) / span if span > 0 else 0.0


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def _now_stamp() -> int:
    return int((time.time() - EPOCH_2015_S) * 100_000)


_READY = re.compile(r"sitl-plant ready .*?sysid=(\d+) offboard=([\d.]+):(\d+)->\S+ "
                    r"gcs=([\d.]+):(\d+)->")


class _Run:
    """One fuzz run: the plant process, the legitimate clients, the fuzzer sockets."""

    def __init__(self, config: FuzzConfig, tmp: Path) -> None:
        self.config = config
        self.tmp = tmp
        self.report = FuzzReport(config=dataclasses.asdict(config))
        self.proc: subprocess.Popen | None = None
        self.offboard = _Client(streams.LINK_OFFBOARD, 245, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                                mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        self.gcs = _Client(streams.LINK_GCS, 255, mavlink.MAV_COMP_ID_MISSIONPLANNER,
                           mavlink.MAV_TYPE_GCS)
        self.clients = (self.offboard, self.gcs)
        self.fuzz_socks = {link: _udp_socket() for link in LINKS}
        self.key = np.random.default_rng([config.seed, 0x5167]).bytes(32)
        self.phases: dict[tuple[str, str], _Phase] = {}
        self.phase = "start"
        self.params: dict[int, tuple[str, bytes]] = {}
        self.param_count: int | None = None
        self.collect_params = False
        self.next_heartbeat = 0.0
        self.stderr_path = tmp / "plant.stderr"
        self.log_path = tmp / "groundtruth.csv"

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
        for sock in [c.sock for c in self.clients] + list(self.fuzz_socks.values()):
            sock.close()

    # --- plant --------------------------------------------------------------------------------

    def start_plant(self) -> None:
        cfg = self.config
        cmd = [sys.executable, "-m", "sitl_plant", "--bind", "127.0.0.1",
               "--offboard-local-port", "0", "--gcs-local-port", "0",
               "--offboard-remote-port", str(self.offboard.sock.getsockname()[1]),
               "--gcs-remote-port", str(self.gcs.sock.getsockname()[1]),
               "--log", str(self.log_path), "--log-rate-hz", f"{cfg.log_rate_hz:g}"]
        if cfg.signing:
            key_file = self.tmp / "mavlink-signing-key.bin"
            key_file.write_bytes(self.key + struct.pack("<Q", 0))
            cmd += ["--signing-key-file", str(key_file), "--param", "MAV_SIGN_CFG=2"]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with self.stderr_path.open("w") as err:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True,
                                         env=env)
        ready, _, _ = select.select([self.proc.stdout], [], [], cfg.start_timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        m = _READY.search(line)
        if not m:
            self.close()
            raise RuntimeError(f"plant did not start: {line!r}\n{self.stderr_path.read_text()}")
        self.sysid = int(m.group(1))
        self.offboard.remote = (m.group(2), int(m.group(3)))
        self.gcs.remote = (m.group(4), int(m.group(5)))

    def stop_plant(self) -> None:
        report = self.report
        proc = self.proc
        report.plant_died_early = proc.poll() is not None
        t0 = time.monotonic()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        report.exit_s = time.monotonic() - t0
        report.plant_exit_code = proc.returncode
        _parse_stderr(self.stderr_path.read_text(errors="replace"), report)

    # --- legitimate clients -------------------------------------------------------------------

    def phase_of(self, client: _Client) -> _Phase:
        key = (self.phase, client.link)
        if key not in self.phases:
            self.phases[key] = _Phase(start=time.monotonic())
        return self.phases[key]

    def begin(self, phase: str) -> None:
        now = time.monotonic()
        for client in self.clients:
            self.phase_of(client).end = now
        self.phase = phase
        for client in self.clients:
            self.phases[(phase, client.link)] = _Phase(start=now)

    def account(self, client: _Client, messages: list) -> None:
        phase = self.phase_of(client)
        now = time.monotonic()
        for msg in messages:
            msg_id = msg.get_msgId()
            if msg.get_srcSystem() != self.sysid:
                continue
            if msg_id in TELEMETRY_IDS:
                phase.telemetry += 1
            elif msg_id == streams.HEARTBEAT:
                phase.heartbeat_times.append(now)
                phase.states.add((msg.base_mode, msg.custom_mode, msg.system_status))
            elif (msg_id == mavlink.MAVLINK_MSG_ID_PARAM_VALUE and self.collect_params
                  and client is self.offboard):
                self.param_count = msg.param_count
                self.params[msg.param_index] = (msg.param_id,
                                                struct.pack("<f", msg.param_value))

    def pump(self, until: float, fuzz: "_Sender | None" = None) -> None:
        """Serve the clients (and send the fuzz) until ``until`` (wall) or the fuzz is sent."""
        socks = [c.sock for c in self.clients]
        next_check = 0.0
        while True:
            now = time.monotonic()
            if fuzz is not None:
                fuzz.send_due(now)
                if fuzz.done:
                    return
            elif now >= until:
                return
            if now >= self.next_heartbeat:
                for client in self.clients:
                    client.heartbeat()
                self.next_heartbeat = now + 1.0
            if now >= next_check:
                if self.proc.poll() is not None:
                    return
                next_check = now + 0.5
            wake = min(until, self.next_heartbeat, fuzz.next_time if fuzz else math.inf)
            ready, _, _ = select.select(socks, [], [], max(0.0, wake - time.monotonic()))
            for client in self.clients:
                if client.sock in ready:
                    self.account(client, client.receive())

    def read_params(self, timeout_s: float = 10.0) -> dict[str, bytes]:
        """Every parameter (name -> float bits) by PARAM_REQUEST_LIST, missing ones by index."""
        self.params, self.param_count, self.collect_params = {}, None, True
        self.offboard.send(mavlink.MAVLink_param_request_list_message(self.sysid, PLANT_COMPID))
        deadline = time.monotonic() + timeout_s
        retry = time.monotonic() + 1.0
        while time.monotonic() < deadline and self.proc.poll() is None:
            if self.param_count is not None and len(self.params) >= self.param_count:
                break
            self.pump(min(deadline, time.monotonic() + 0.05))
            if time.monotonic() >= retry:
                self._request_missing()
                retry = time.monotonic() + 1.0
        self.collect_params = False
        return {name: bits for name, bits in self.params.values()}

    def _request_missing(self) -> None:
        if self.param_count is None:
            self.offboard.send(mavlink.MAVLink_param_request_list_message(self.sysid,
                                                                          PLANT_COMPID))
            return
        for index in sorted(set(range(self.param_count)) - set(self.params)):
            self.offboard.send(mavlink.MAVLink_param_request_read_message(
                self.sysid, PLANT_COMPID, b"", index))

    # --- the run ------------------------------------------------------------------------------

    def run(self) -> FuzzReport:
        cfg, report = self.config, self.report
        attack = None
        first_stamp = _now_stamp()
        if cfg.signing:
            attack = SigningAttack(self.key, 7, 245, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                                   first_stamp)
        t0 = time.monotonic()
        datagrams = list(hostile_datagrams(np.random.default_rng(cfg.seed), cfg.datagrams,
                                           signing=attack))
        report.generate_s = time.monotonic() - t0
        self.start_plant()
        if cfg.signing:
            self.offboard.sign(self.key, 7, max(first_stamp, _now_stamp()))
            self.gcs.sign(self.key, 8, _now_stamp())
        before = self.read_params()
        report.params_read = len(before)
        self.begin("baseline")
        self.pump(time.monotonic() + cfg.baseline_s)
        self.begin("fuzz")
        sender = _Sender(datagrams, cfg.rate_hz, self.fuzz_socks,
                         {c.link: c.remote for c in self.clients})
        self.pump(math.inf, sender)
        self.begin("settle")
        self.pump(time.monotonic() + cfg.settle_s)
        self.begin("reread")
        after = self.read_params()
        self.begin("end")
        self._figures(sender, before, after)
        self.stop_plant()
        _check_log(self.log_path, report)
        return report

    def _figures(self, sender: "_Sender", before: dict, after: dict) -> None:
        r = self.report
        r.sent_by_kind = {k: sender.by_kind[k] for k in SIGNING_KINDS if k in sender.by_kind}
        r.send_errors, r.fuzz_bytes = sender.errors, sender.bytes
        fuzz = self.phases[("fuzz", streams.LINK_OFFBOARD)]
        r.fuzz_wall_s = fuzz.end - fuzz.start
        r.fuzz_rate_hz = sender.sent / r.fuzz_wall_s if r.fuzz_wall_s > 0 else 0.0
        base = self.phases[("baseline", streams.LINK_OFFBOARD)]
        r.baseline_telemetry_hz, r.fuzz_telemetry_hz = base.telemetry_hz(), fuzz.telemetry_hz()
        r.telemetry_ratio = (r.fuzz_telemetry_hz / r.baseline_telemetry_hz
                             if r.baseline_telemetry_hz else 0.0)
        r.baseline_gcs_telemetry_hz = self.phases[("baseline", streams.LINK_GCS)].telemetry_hz()
        r.fuzz_gcs_telemetry_hz = self.phases[("fuzz", streams.LINK_GCS)].telemetry_hz()
        r.baseline_heartbeat_hz, r.fuzz_heartbeat_hz = base.heartbeat_hz(), fuzz.heartbeat_hz()
        later = set()
        for phase in ("fuzz", "settle", "reread"):
            later |= self.phases[(phase, streams.LINK_OFFBOARD)].states
        r.heartbeats_baseline = sorted(base.states)
        r.heartbeats_after = sorted(later)
        r.heartbeat_content_changed = bool(later - base.states)
        r.armed_seen = any(state[0] & ARM_BIT for state in later | base.states)
        r.mode_changed = bool({s[1] for s in later} - {s[1] for s in base.states})
        r.legit_bad_frames = sum(c.bad_frames for c in self.clients)
        r.datagrams_to_plant = sender.sent + sum(c.sent for c in self.clients)
        r.params_changed = sorted(n for n in before if n in after and after[n] != before[n])
        r.params_missing_after = sorted(set(before) - set(after))


class _Sender:
    """Sends the fuzz datagrams paced at ``rate_hz`` from one socket per plant link."""

    MAX_PER_CALL = 64

    def __init__(self, datagrams: list[tuple[str, str, bytes]], rate_hz: float,
                 socks: dict[str, socket.socket], remotes: dict[str, tuple[str, int]]) -> None:
        self.datagrams = datagrams
        self.period = 1.0 / rate_hz
        self.socks, self.remotes = socks, remotes
        self.start = time.monotonic()
        self.sent = 0
        self.errors = 0
        self.bytes = 0
        self.by_kind: dict[str, int] = {}

    @property
    def done(self) -> bool:
        return self.sent >= len(self.datagrams)

    @property
    def next_time(self) -> float:
        return self.start + self.sent * self.period

    def send_due(self, now: float) -> None:
        for _ in range(self.MAX_PER_CALL):
            if self.done or self.next_time > now:
                return
            kind, link, data = self.datagrams[self.sent]
            try:
                self.socks[link].sendto(data, self.remotes[link])
            except OSError:  # a full send buffer (ENOBUFS / EAGAIN): the datagram is lost
                self.errors += 1
            self.sent += 1
            self.bytes += len(data)
            self.by_kind[kind] = self.by_kind.get(kind, 0) + 1


# --------------------------------------------------------------------------------- read-outs

_SUMMARY = {
    "received": re.compile(r"received (\d+) datagrams \((\d+) malformed"),
    "slips": re.compile(r"clock slips (\d+)"),
    "late": re.compile(r"late timers (\d+)"),
    "signing": re.compile(r"signing: (\d+) unsigned and (\d+) wrongly signed frames dropped, "
                          r"(\d+) replays refused, (\d+) let through unsigned .*?, "
                          r"(\d+) SETUP_SIGNING ignored"),
    "errors": re.compile(r"(\d+) handler errors \((.*)\)\s*$"),
}


def _parse_stderr(text: str, report: FuzzReport) -> None:
    """Fill the report from the plant's stderr: the exit summary and handler-error lines."""
    report.handler_error_texts = [line.split(": ", 2)[-1] for line in text.splitlines()
                                  if line.startswith("sitl-plant: handler error")]
    lines = [line for line in text.splitlines() if line.startswith("sitl-plant stopped:")]
    if not lines:
        return
    summary = report.summary = lines[-1]
    if m := _SUMMARY["received"].search(summary):
        report.plant_datagrams_received, report.plant_malformed = int(m[1]), int(m[2])
    if m := _SUMMARY["slips"].search(summary):
        report.clock_slips = int(m[1])
    if m := _SUMMARY["late"].search(summary):
        report.late_timers = int(m[1])
    if m := _SUMMARY["signing"].search(summary):
        names = ("unsigned_dropped", "bad_signature", "replayed", "unsigned_allowed",
                 "setup_signing_ignored")
        report.signing_counters = dict(zip(names, map(int, m.groups())))
    if m := _SUMMARY["errors"].search(summary):
        report.handler_errors = int(m[1])
        report.handler_error_kinds = {kind.strip(): int(count) for kind, count in
                                      re.findall(r"([^,]+?) x(\d+)", m[2])}


def _check_log(path: Path, report: FuzzReport) -> None:
    """Count the ground-truth rows and those with a non-finite number (``sp_rx_t_s`` is NaN by
    design until the first setpoint is accepted)."""
    if not path.exists():
        return
    with path.open(newline="", encoding="utf-8") as f:
        rows = csv.reader(line for line in f if not line.startswith("#"))
        header = next(rows, None)
        if header is None:
            return
        rx_t, rx_n = header.index("sp_rx_t_s"), header.index("sp_rx_count")
        numeric = [i for i, name in enumerate(header) if name != "mode"]
        for row in rows:
            if len(row) != len(header):
                continue  # a cut-off last line (only if the plant died)
            report.log_rows += 1
            bad = [header[i] for i in numeric if not _finite(row[i])
                   and not (i == rx_t and row[i] == "nan" and row[rx_n] == "0")]
            if bad:
                report.log_nonfinite_rows += 1
                if not report.log_nonfinite_example:
                    report.log_nonfinite_example = f"t_s={row[0]}: {', '.join(bad)}"


def _finite(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def run_fuzz(config: FuzzConfig = FuzzConfig()) -> FuzzReport:
    """Run one fuzz benchmark (module docstring); every process, socket and file is cleaned up."""
    with tempfile.TemporaryDirectory(prefix="sitl-plant-fuzz-") as tmp:
        run = _Run(config, Path(tmp))
        try:
            return run.run()
        finally:
            run.close()


# --------------------------------------------------------------------------------- the CLI

def format_report(report: FuzzReport) -> str:
    """The readable table of figures and verdicts."""
    r, c = report, report.config
    mode = "signed (MAV_SIGN_CFG=2)" if c["signing"] else "unsigned"
    kinds = ", ".join(f"{k} {v}" for k, v in r.sent_by_kind.items())
    lost = r.datagrams_to_plant - r.plant_datagrams_received
    rows = [
        ("fuzz", f"{sum(r.sent_by_kind.values())} datagrams ({r.fuzz_bytes / 1e6:.1f} MB) at "
                 f"{c['rate_hz']:g}/s asked, {r.fuzz_rate_hz:.0f}/s sent, seed {c['seed']}, "
                 f"{mode}; {r.send_errors} send errors"),
        ("by kind", kinds),
        ("fuzz wall time", f"{r.fuzz_wall_s:.2f} s (generated in {r.generate_s:.1f} s)"),
        ("telemetry offboard", f"baseline {r.baseline_telemetry_hz:.1f} msg/s, fuzz "
                               f"{r.fuzz_telemetry_hz:.1f} msg/s, ratio {r.telemetry_ratio:.3f}"),
        ("telemetry gcs", f"baseline {r.baseline_gcs_telemetry_hz:.1f} msg/s, fuzz "
                          f"{r.fuzz_gcs_telemetry_hz:.1f} msg/s"),
        ("heartbeat offboard", f"baseline {r.baseline_heartbeat_hz:.3f} Hz, fuzz "
                               f"{r.fuzz_heartbeat_hz:.3f} Hz; (base_mode, custom_mode, "
                               f"system_status) {r.heartbeats_baseline} -> {r.heartbeats_after}"),
        ("armed / mode changed", f"{_yes(r.armed_seen)} / {_yes(r.mode_changed)}"),
        ("parameters", f"{r.params_read} read; changed: {', '.join(r.params_changed) or 'none'}"
                       + (f"; missing after: {', '.join(r.params_missing_after)}"
                          if r.params_missing_after else "")),
        ("plant", f"exit code {r.plant_exit_code}, {r.exit_s:.2f} s from SIGTERM; "
                  f"clock slips {r.clock_slips}, late timers {r.late_timers}"),
        ("plant received", f"{r.plant_datagrams_received} of {r.datagrams_to_plant} datagrams "
                           f"sent to it ({lost} dropped by a full socket buffer), "
                           f"{r.plant_malformed} malformed frames"),
        ("handler errors", f"{r.handler_errors}" + (f" ({r.handler_error_kinds})"
                                                    if r.handler_errors else "")),
        ("ground-truth log", f"{r.log_rows} rows, {r.log_nonfinite_rows} with non-finite values"
                             + (f" (first: {r.log_nonfinite_example})"
                                if r.log_nonfinite_example else "")),
        ("legit bad frames", str(r.legit_bad_frames)),
    ]
    if r.signing_counters:
        rows.append(("signing", ", ".join(f"{k} {v}" for k, v in r.signing_counters.items())))
    lines = [f"  {name:22s} {value}" for name, value in rows]
    lines.append("verdicts")
    lines += [f"  {name:30s} {'PASS' if ok else 'FAIL'}" for name, ok in r.verdicts().items()]
    return "\n".join(lines)


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl_plant.fuzz", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--datagrams", type=int, default=100_000)
    p.add_argument("--rate-hz", type=float, default=2000.0, help="fuzz datagrams per wall second")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--signing", action="store_true",
                   help="plant with a signing key and MAV_SIGN_CFG=2; adds obey-me frames")
    p.add_argument("--baseline-s", type=float, default=3.0, help="wall seconds of baseline")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the report here")
    args = p.parse_args(argv)
    if args.datagrams < 1 or not (math.isfinite(args.rate_hz) and args.rate_hz > 0):
        p.error("--datagrams must be >= 1 and --rate-hz > 0")
    report = run_fuzz(FuzzConfig(datagrams=args.datagrams, rate_hz=args.rate_hz, seed=args.seed,
                                 signing=args.signing, baseline_s=args.baseline_s))
    print(format_report(report))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(report.to_dict(), f, indent=2)
    return 0 if all(report.verdicts().values()) else 1


if __name__ == "__main__":
    sys.exit(main())
