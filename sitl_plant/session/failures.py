"""Injected sensor failures (MAV_CMD_INJECT_FAILURE), as PX4's failure injection.

* Denied unless SYS_FAILURE_EN = 1. Sensor units can be turned OFF or back OK (instance 0 = all,
  or 1: the plant has one of each sensor); other units and failure types are UNSUPPORTED.
* A failed sensor stays present and enabled but loses its SYS_STATUS health bit (a failed GPS
  reports no fix); arming is refused with PX4's pre-arm text. Physics flies on truth.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.session.common import ACK_ACCEPTED, ACK_DENIED, ACK_UNSUPPORTED, Result

#: FAILURE_UNIT_* the plant honours -> (SYS_STATUS sensor bit, PX4's pre-arm text).
SENSOR_FAILURES = {
    mavlink.FAILURE_UNIT_SENSOR_GYRO: (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, "Gyro Sensor 0 missing"),
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: (mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                                        "Accel Sensor 0 missing"),
    mavlink.FAILURE_UNIT_SENSOR_MAG: (mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, "Compass Sensor 0 missing"),
    mavlink.FAILURE_UNIT_SENSOR_BARO: (mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
                                       "Barometer 0 missing"),
    mavlink.FAILURE_UNIT_SENSOR_GPS: (mavlink.MAV_SYS_STATUS_SENSOR_GPS,
                                      "No valid global position estimate"),
}
FAILURE_UNIT_NAMES = {mavlink.FAILURE_UNIT_SENSOR_GYRO: "gyro", mavlink.FAILURE_UNIT_SENSOR_ACCEL: "accel",
                      mavlink.FAILURE_UNIT_SENSOR_MAG: "mag", mavlink.FAILURE_UNIT_SENSOR_BARO: "baro",
                      mavlink.FAILURE_UNIT_SENSOR_GPS: "gps"}


class SensorFailures:
    """The FAILURE_UNIT_* currently off, and what that means for telemetry and arming."""

    def __init__(self) -> None:
        self.units: set[int] = set()

    def inject(self, unit: int, failure_type: int, instance: int, *, enabled: bool) -> Result:
        """MAV_CMD_INJECT_FAILURE (param1 unit, param2 type, param3 instance); ``enabled`` is
        SYS_FAILURE_EN = 1."""
        if not enabled:
            return ACK_DENIED, "Failure injection disabled (SYS_FAILURE_EN = 0)"
        if (unit not in SENSOR_FAILURES or instance not in (0, 1)
                or failure_type not in (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF)):
            return ACK_UNSUPPORTED, None
        name = FAILURE_UNIT_NAMES[unit]
        if failure_type == mavlink.FAILURE_TYPE_OFF:
            self.units.add(unit)
            return ACK_ACCEPTED, f"Failure injected: {name} off"
        self.units.discard(unit)
        return ACK_ACCEPTED, f"Failure cleared: {name} ok"

    def unhealthy_bits(self) -> int:
        """MAV_SYS_STATUS_SENSOR_* bits to clear from the health mask."""
        bits = 0
        for unit in self.units:
            bits |= SENSOR_FAILURES[unit][0]
        return bits

    def gps_fix_type(self) -> int:
        """GPS_RAW_INT fix type: none while the GPS is failed, else 3D."""
        if mavlink.FAILURE_UNIT_SENSOR_GPS in self.units:
            return mavlink.GPS_FIX_TYPE_NO_GPS
        return mavlink.GPS_FIX_TYPE_3D_FIX

    def prearm_text(self) -> str | None:
        """PX4's pre-arm failure for the lowest failed unit, or None if all are healthy."""
        if not self.units:
            return None
        return f"Preflight Fail: {SENSOR_FAILURES[min(self.units)][1]}"
