"""The ``interval`` experiment: SET/GET_MESSAGE_INTERVAL results on the offboard link and the
stream rates (messages per s) they give."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.link_probe.readouts import (NAN, Figures, command_acks, heartbeats, measure,
                                            rate, start_heartbeats)
from sitl_plant.link_probe.vehicles import Session, Vehicle
from sitl_plant.link_probe.wire import Endpoint


SET_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
GET_INTERVAL = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def get_interval(s: Session, msg_id: float) -> list[int] | None:
    """GET_MESSAGE_INTERVAL on the offboard link: the reply's [message_id, interval_us]."""
    t0 = s.off.command(GET_INTERVAL, msg_id)
    s.wire.run(1.0, until=lambda: bool(s.off.messages("MESSAGE_INTERVAL", t0)))
    replies = s.off.messages("MESSAGE_INTERVAL", t0)
    return [replies[0][1].message_id, replies[0][1].interval_us] if replies else None


def set_interval(s: Session, msg_id: float, interval_us: float) -> list[str]:
    """SET_MESSAGE_INTERVAL on the offboard link: its ACK results."""
    return command_acks(s, s.off, SET_INTERVAL, msg_id, interval_us, linger_s=0.1)[1]


def vehicle_heartbeat_rate(e: Endpoint, window: tuple[float, float]) -> float:
    """The vehicle's HEARTBEATs per second on ``e`` in ``window``, 2 decimals."""
    n = sum(1 for t, _ in heartbeats([e], window[0]) if t < window[1])
    return round(n / (window[1] - window[0]), 2)


def exp_interval(vehicle: Vehicle) -> Figures:
    """SET/GET_MESSAGE_INTERVAL on the offboard link and the rates they give."""
    with vehicle.fresh() as s:
        start_heartbeats(s, [s.off])
        s.wire.run(0.5)
        f: Figures = {"LOCAL_POSITION_NED/s by default": rate(s.off, *measure(s, 1.5),
                                                               "LOCAL_POSITION_NED")}
        for msg_id in (0, 32, 70000, 99999, NAN):
            f[f"GET_MESSAGE_INTERVAL({msg_id:g}) -> [message_id, interval_us]"] = get_interval(s, msg_id)
        f["SET_MESSAGE_INTERVAL(HEARTBEAT, -1 µs) ACK"] = set_interval(s, 0, -1)
        f["SET_MESSAGE_INTERVAL(HEARTBEAT, 1000 µs) ACK"] = set_interval(s, 0, 1000)
        f["SET_MESSAGE_INTERVAL(70000, 100000 µs) ACK"] = set_interval(s, 70000, 100000)
        f["SET_MESSAGE_INTERVAL(NaN, 100000 µs) ACK"] = set_interval(s, NAN, 100000)
        f["SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, 1000 µs) ACK"] = set_interval(s, LPN, 1000)
        window = measure(s, 2.0)
        f["LOCAL_POSITION_NED/s at 1000 µs"] = rate(s.off, *window, "LOCAL_POSITION_NED")
        f["vehicle HEARTBEAT/s after the NaN request"] = vehicle_heartbeat_rate(s.off, window)
        f["SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, 100 µs) ACK"] = set_interval(s, LPN, 100)
        f["LOCAL_POSITION_NED/s at 100 µs"] = rate(s.off, *measure(s, 2.0), "LOCAL_POSITION_NED")
        return f
