"""The ``peer`` experiment: who gets the telemetry after a junk datagram, a valid frame, a later
sender (a link's peer is fixed by the first valid frame it hears)."""

from __future__ import annotations

from typing import Sequence

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.link_probe.readouts import Figures, measure, rate, start_heartbeats
from sitl_plant.link_probe.vehicles import Vehicle
from sitl_plant.link_probe.wire import Endpoint

JUNK = b"\x00garbage"


def _rates(endpoints: Sequence[Endpoint], window: tuple[float, float]) -> list[float]:
    return [rate(e, *window) for e in endpoints]


def peer_junk_first(vehicle: Vehicle) -> Figures:
    """A junk datagram from A first, then HEARTBEATs from B: who gets the telemetry (both links)."""
    with vehicle.fresh() as s:
        default = [s.off, s.gcs]
        a = [s.endpoint("A offboard", "offboard"), s.endpoint("A gcs", "gcs")]
        b = [s.endpoint("B offboard", "offboard"), s.endpoint("B gcs", "gcs")]
        s.wire.run(0.5)
        before = _rates(default, measure(s, 1.5))
        for e in a:
            e.raw(JUNK)
        s.wire.run(1.0)
        start_heartbeats(s, b, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        s.wire.run(0.5)
        window = measure(s, 2.0)
        return {
            "before anything is sent: msgs/s to the default port (offboard, gcs)": before,
            "junk from A, then B's heartbeats: msgs/s to A (offboard, gcs)": _rates(a, window),
            "junk from A, then B's heartbeats: msgs/s to B (offboard, gcs)": _rates(b, window),
            "junk from A, then B's heartbeats: msgs/s to the default port (offboard, gcs)":
                _rates(default, window),
        }


def peer_first_valid(vehicle: Vehicle) -> Figures:
    """HEARTBEATs from B first, then from C as well, then from C alone (both links)."""
    with vehicle.fresh() as s:
        b = [s.endpoint("B offboard", "offboard"), s.endpoint("B gcs", "gcs")]
        c = [s.endpoint("C offboard", "offboard"), s.endpoint("C gcs", "gcs")]
        s.wire.run(0.5)
        b_tasks = start_heartbeats(s, b, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        s.wire.run(1.0)
        start_heartbeats(s, c, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        s.wire.run(0.5)
        both = measure(s, 2.0)
        for task in b_tasks:
            s.wire.cancel(task)
        s.wire.run(0.5)
        c_only = measure(s, 1.5)
        return {
            "B first, C later, both sending: msgs/s to B (offboard, gcs)": _rates(b, both),
            "B first, C later, both sending: msgs/s to C (offboard, gcs)": _rates(c, both),
            "after B stops, C still sending: msgs/s to B (offboard, gcs)": _rates(b, c_only),
            "after B stops, C still sending: msgs/s to C (offboard, gcs)": _rates(c, c_only),
        }


def exp_peer(vehicle: Vehicle) -> Figures:
    """Peer capture: (a) junk first, (b) valid sender first then another (two fresh vehicles)."""
    return {**peer_junk_first(vehicle), **peer_first_valid(vehicle)}
