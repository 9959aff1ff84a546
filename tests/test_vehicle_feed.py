"""The link's telemetry feed survives a value it cannot read: counted, reported once, and the
values after it still arrive (the mode and armed state the safety rules depend on)."""

from __future__ import annotations

import asyncio

from companion.link.vehicle import VehicleLink, mode_name

ARMED_CUSTOM = 1 | 128          # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | SAFETY_ARMED
OFFBOARD = 6 << 16             # PX4 main mode OFFBOARD
POSCTL = 3 << 16


async def _values(*values):
    for v in values:
        yield v


def test_a_malformed_heartbeat_is_skipped_and_the_feed_goes_on():
    link = VehicleLink("udpin://127.0.0.1:14540")
    events: list[str] = []
    link.on_event(events.append)
    good = [{"system_status": 4, "base_mode": ARMED_CUSTOM, "custom_mode": OFFBOARD},
            {"system_status": 5, "base_mode": ARMED_CUSTOM, "custom_mode": POSCTL}]
    bad = [{"base_mode": ARMED_CUSTOM}, {"system_status": "x", "base_mode": 1, "custom_mode": 0}]
    asyncio.run(link._latest(_values(good[0], bad[0], bad[1], bad[0], good[1]), link._heartbeat))
    assert mode_name(link.flight_mode) == "POSCTL" and link.armed and link.failsafe
    assert sum(link.telemetry_errors.values()) == 3
    assert len(link.telemetry_errors) == 2                  # KeyError, ValueError
    assert sum("could not be read" in e for e in events) == 2   # once per kind
