"""The "param-abuse" datagrams: out-of-range and unknown PARAM_SETs, request bursts, bad reads."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.fuzz.draws import Draws
from sitl_plant.fuzz.obeyed import f32, wire_in_range
from sitl_plant.params import INT32, REAL32, ParamSpec, encode_wire_value

MAX_BURST = 2000
"""Most PARAM_REQUEST_LIST frames in one datagram."""


def param_abuse(d: Draws) -> bytes:
    """One parameter-protocol datagram: out-of-range set 30 %, unknown name 15 %, a burst of
    list requests 20 %, a hostile read 35 %."""
    what = d.rng.random()
    if what < 0.3:
        return d.pack(out_of_range_set(d))
    if what < 0.45:
        return d.pack(unknown_name_set(d))
    if what < 0.65:
        return request_list_burst(d)
    return d.pack(request_read(d))


def out_of_range_set(d: Draws):
    """PARAM_SET of a real name (maybe NUL-padded with junk) with a value outside its range."""
    for _ in range(100):
        spec = d.specs[d.pick(d.names)]
        wire = out_of_range_wire(d, spec)
        if wire is None:
            continue
        name = spec.name.encode()
        if d.chance(0.2) and len(name) < 15:
            name += b"\0" + d.rng.bytes(int(d.rng.integers(1, 16 - len(name))))
        ptype = spec.param_type if d.chance(0.7) else d.hostile_int("uint8_t")
        system, component = d.target()
        return mavlink.MAVLink_param_set_message(system, component, name, wire, ptype)
    raise RuntimeError("no parameter has an out-of-range value")


def out_of_range_wire(d: Draws, spec: ParamSpec) -> float | None:
    """A PARAM_SET float that carries a value outside ``spec``'s range, or None."""
    if spec.param_type == REAL32:
        options = [math.nan, math.inf, -math.inf]
        step = 10.0 ** d.rng.uniform(-4, 30)  # relative to the bound
        if spec.max_value is not None:
            options += [1e38, spec.max_value + max(abs(spec.max_value), 1.0) * step]
        if spec.min_value is not None:
            options += [-1e38, spec.min_value - max(abs(spec.min_value), 1.0) * step]
        if d.chance(0.1):  # an int sent bytewise to a float parameter
            options.append(encode_wire_value(INT32, d.hostile_int("int32_t")))
    else:
        options = []
        if spec.max_value is not None and spec.max_value < 2**31 - 1:
            options.append(int(d.rng.integers(spec.max_value + 1, 2**31)))
        if spec.min_value is not None and spec.min_value > -2**31:
            options.append(int(d.rng.integers(-2**31, spec.min_value)))
        options = [encode_wire_value(INT32, v) for v in options]
        if options and d.chance(0.3):  # the value as a plain float, not bytewise
            options.append(float(d.rng.integers(-10, 11)))
    options = [f32(v) for v in options if not wire_in_range(spec, f32(v))]
    return d.pick(options) if options else None


def unknown_name_set(d: Draws):
    """PARAM_SET of a name the plant does not have (random, case-changed, cut, altered)."""
    names = set(d.names)
    for _ in range(100):
        real = d.pick(d.names).encode()
        variant = d.pick(("random", "lower", "suffix", "prefix", "changed", "empty"))
        name = {
            "random": d.rng.bytes(int(d.rng.integers(1, 17))),
            "lower": real.lower(),
            "suffix": (real + b"X")[:16] if len(real) < 16 else real[:-1] + b"?",
            "prefix": real[:int(d.rng.integers(1, len(real)))],
            "changed": real[:-1] + bytes([int(d.rng.integers(33, 127))]),
            "empty": b"",
        }[variant]
        system, component = d.target()
        message = mavlink.MAVLink_param_set_message(
            system, component, name, d.hostile_float(), d.hostile_int("uint8_t"))
        if message.param_id not in names:
            return message
    raise RuntimeError("no unknown parameter name")


def request_list_burst(d: Draws) -> bytes:
    """1..10 (one time in ten 100..MAX_BURST) PARAM_REQUEST_LISTs in one datagram."""
    count = (int(d.rng.integers(100, MAX_BURST + 1)) if d.chance(0.1)
             else int(d.rng.integers(1, 11)))
    source = (int(d.rng.integers(256)), int(d.rng.integers(256)))
    variants = [d.pack(mavlink.MAVLink_param_request_list_message(*d.target()),
                       v1=d.chance(0.1), source=source)
                for _ in range(min(count, 8))]
    return b"".join(variants[i] for i in d.rng.integers(len(variants), size=count))


def request_read(d: Draws):
    """PARAM_REQUEST_READ with an index out of range or a hostile name."""
    n = len(d.names)
    index = d.pick((-1, -1, n, n + 1, -2**15, 2**15 - 1, int(d.rng.integers(n)),
                    d.hostile_int("int16_t")))
    name = (d.pick(d.names).encode() if d.chance(0.5)
            else d.hostile_text(16))
    system, component = d.target()
    return mavlink.MAVLink_param_request_read_message(system, component, name, index)
