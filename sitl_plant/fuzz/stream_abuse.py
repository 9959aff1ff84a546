"""The "stream-abuse" datagrams: hostile SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE and
REQUEST_DATA_STREAM."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.fuzz.draws import Draws
from sitl_plant.fuzz.obeyed import REQUESTABLE


def stream_abuse(d: Draws) -> bytes:
    """One stream-control frame: SET_MESSAGE_INTERVAL 45 %, REQUEST_MESSAGE 35 %,
    GET_MESSAGE_INTERVAL 10 %, REQUEST_DATA_STREAM 10 %."""
    what = d.rng.random()
    if what < 0.45:
        message = d.filtered(lambda: set_message_interval(d))
    elif what < 0.8:
        message = d.filtered(lambda: request_message(d))
    elif what < 0.9:
        message = d.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                            [d.pick((0.0, float(d.hostile_int("uint32_t")),
                                     d.hostile_float()))])
    else:
        system, component = d.target()
        message = mavlink.MAVLink_request_data_stream_message(
            system, component, d.hostile_int("uint8_t"), d.hostile_int("uint16_t"),
            d.hostile_int("uint8_t"))
    return d.pack(message)


def message_id(d: Draws) -> float:
    """A message id parameter: 0, a 16- or 32-bit int, or a hostile float."""
    return d.pick((0.0, 0.0, float(d.hostile_int("uint16_t")),
                   float(d.hostile_int("uint32_t")), d.hostile_float()))


def set_message_interval(d: Draws):
    """SET_MESSAGE_INTERVAL of a hostile id with a hostile interval (µs)."""
    interval = d.pick((math.nan, math.inf, -math.inf, -1.0, 0.0, 1.0, 1e38, -1e38,
                       float(d.rng.uniform(-1e7, 1e7))))
    extra = [d.pick((0.0, 0.0, math.nan, d.hostile_float())) for _ in range(3)]
    return d.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                     [message_id(d), interval, extra[0], extra[1], 0.0, 0.0, extra[2]])


def request_message(d: Draws):
    """REQUEST_MESSAGE of a requestable or hostile id, other parameters hostile."""
    msg_id = (float(d.pick(sorted(REQUESTABLE))) if d.chance(0.3) else message_id(d))
    return d.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                     [msg_id] + [d.hostile_float() for _ in range(6)])
