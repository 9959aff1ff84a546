"""The fuzzer's random draws: hostile values, targets, messages and commands, and their framing.

Every choice comes from one ``numpy.random.Generator``, so a seed fixes every datagram. The
per-kind builders (``broken.py``, ``param_abuse.py``, ``stream_abuse.py``,
``signing_attack.py``) take a :class:`Draws`.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.fuzz.obeyed import HANDLED_COMMANDS, PLANT_SYSID, obeyed_by_design
from sitl_plant.params import ParamSpec

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-2**7, 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-2**15, 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-2**63, 2**63 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}
_SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -0.0)


class Draws:
    """Random draws from ``rng``; with ``filter_obeyed``, no message the plant obeys by design
    (``obeyed.py``) is ever built."""

    def __init__(self, rng: np.random.Generator, specs: Sequence[ParamSpec], *,
                 filter_obeyed: bool) -> None:
        self.rng = rng
        self.specs = {spec.name: spec for spec in specs}
        self.names = [spec.name for spec in specs]
        self.filter_obeyed = filter_obeyed
        self.enc = mavlink.MAVLink(None)
        self.classes = sorted(mavlink.mavlink_map.values(), key=lambda cls: cls.id)
        self._fields: dict[type, list[tuple[str, str, int]]] = {}

    # --- primitives -----------------------------------------------------------------------

    def chance(self, p: float) -> bool:
        """True with probability ``p``."""
        return bool(self.rng.random() < p)

    def pick(self, seq):
        """One element of ``seq``, uniformly."""
        return seq[int(self.rng.integers(len(seq)))]

    def hostile_float(self) -> float:
        """A special float (NaN, ±inf, ±1e38, ±0) or a normal one of magnitude 1e-3..1e6."""
        if self.chance(0.6):
            return self.pick(_SPECIAL_FLOATS)
        return float(self.rng.standard_normal() * 10.0 ** self.rng.uniform(-3, 6))

    def hostile_int(self, ctype: str) -> int:
        """An int of MAVLink C type ``ctype``: often a bound, 0 or ±1, else uniform."""
        low, high = _INT_RANGES[ctype]
        if self.chance(0.25):
            return self.pick([v for v in (low, high, 0, 1, -1) if low <= v <= high])
        return int(self.rng.integers(low, high, endpoint=True, dtype=np.uint64 if low == 0
                                     else np.int64))

    def hostile_text(self, length: int) -> bytes:
        """Random bytes for a ``length``-byte char field, full or shorter."""
        size = length if self.chance(0.5) else int(self.rng.integers(0, length + 1))
        return self.rng.bytes(size)

    def target(self) -> tuple[int, int]:
        """(target system, target component): mostly the plant, sometimes anything."""
        system = PLANT_SYSID if self.chance(0.85) else int(self.rng.integers(256))
        component = self.pick((1, 1, 0, 0, int(self.rng.integers(256))))
        return system, component

    def fields_of(self, cls) -> list[tuple[str, str, int]]:
        """(name, C type, array length or 0) of every field of message class ``cls``."""
        fields = self._fields.get(cls)
        if fields is None:
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            fields = [(name, ctype, lengths[name])
                      for name, ctype in zip(cls.fieldnames, cls.fieldtypes)]
            self._fields[cls] = fields
        return fields

    def hostile_value(self, ctype: str, length: int):
        """A hostile but well-typed value of one field (a list for an array field)."""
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

    def obeyed_by_design(self, message) -> bool:
        """True for what an unsigned plant (like PX4) obeys or answers with telemetry."""
        return obeyed_by_design(message, self.specs)

    def hostile_message(self, cls=None):
        """A message of a random class, every field hostile but well typed; never one the
        plant obeys by design when filtering."""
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
            if not self.filter_obeyed or not self.obeyed_by_design(message):
                return message
        raise RuntimeError(f"no hostile {chosen.msgname} that the plant would not obey")

    def hostile_message_frame(self) -> bytes:
        """One frame of :meth:`hostile_message` (MAVLink 1 one time in five)."""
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

    def filtered(self, build: Callable[[], object]):
        """``build()`` until it gives a message the plant would not obey by design (when
        filtering)."""
        for _ in range(100):
            message = build()
            if not self.filter_obeyed or not self.obeyed_by_design(message):
                return message
        raise RuntimeError("no message the plant would not obey")

    def hostile_command(self) -> bytes:
        """A frame of a handled (or random) command with hostile parameters."""
        def build():
            command = (self.pick(HANDLED_COMMANDS) if self.chance(0.7)
                       else self.hostile_int("uint16_t"))
            return self.command(command, [self.hostile_float() for _ in range(7)])
        return self.pack(self.filtered(build))
