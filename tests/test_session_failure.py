"""PX4's failure injection on the plant (MAV_CMD_INJECT_FAILURE), scripted on sim time:
only with SYS_FAILURE_EN = 1; a sensor OFF clears its SYS_STATUS health bit and the pre-arm bit
and refuses arming with a "Preflight Fail" reason; GPS OFF drops the fix; OK restores."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from server_harness import SessionDriver, make_session
from sitl_plant.params import encode_wire_value

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
INJECT = mavlink.MAV_CMD_INJECT_FAILURE
OFF, OK = mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_OK
GYRO, ACCEL, GPS = (mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_UNIT_SENSOR_ACCEL,
                    mavlink.FAILURE_UNIT_SENSOR_GPS)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK


def _driver(*params: str) -> SessionDriver:
    d = SessionDriver(make_session(*params))
    d.gcs_heartbeat("offboard")   # so STATUSTEXT reaches this link
    return d


def _sys_status(d: SessionDriver):
    d.run_until(d.now + 0.25)
    return d.messages("SYS_STATUS", link="offboard")[-1]


def _texts(d: SessionDriver) -> list[str]:
    return [m.text for m in d.messages("STATUSTEXT", link="offboard")]


def test_injection_is_denied_unless_sys_failure_en_is_1():
    d = _driver()
    assert d.session.params.get("SYS_FAILURE_EN") == 0
    assert d.command(INJECT, GYRO, OFF, 0) == [DENIED]
    assert d.session.failed_units == set()
    assert _sys_status(d).onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert d.arm() == [ACCEPTED]


@pytest.mark.parametrize("unit, sensor_bit, reason", [
    (GYRO, mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, "Preflight Fail: Gyro Sensor 0 missing"),
    (ACCEL, mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL, "Preflight Fail: Accel Sensor 0 missing"),
])
def test_imu_sensor_off_clears_health_and_prearm_and_refuses_arming(unit, sensor_bit, reason):
    d = _driver("SYS_FAILURE_EN=1")
    before = _sys_status(d)
    assert before.onboard_control_sensors_health & sensor_bit
    assert before.onboard_control_sensors_health & PREARM

    assert d.command(INJECT, unit, OFF, 0) == [ACCEPTED]
    status = _sys_status(d)
    assert status.onboard_control_sensors_present & sensor_bit      # still there, ...
    assert status.onboard_control_sensors_enabled & sensor_bit
    assert not status.onboard_control_sensors_health & sensor_bit   # ... but unhealthy
    assert not status.onboard_control_sensors_health & PREARM
    other = before.onboard_control_sensors_health & ~(sensor_bit | PREARM)
    assert status.onboard_control_sensors_health & other == other   # nothing else changed

    assert d.arm() == [DENIED]
    assert not d.session.armed
    assert reason in _texts(d)

    assert d.command(INJECT, unit, OK, 0) == [ACCEPTED]
    restored = _sys_status(d)
    assert restored.onboard_control_sensors_health == before.onboard_control_sensors_health
    assert d.arm() == [ACCEPTED] and d.session.armed


def test_forced_arming_overrides_a_failed_sensor_as_px4():
    d = _driver("SYS_FAILURE_EN=1")
    assert d.command(INJECT, GYRO, OFF, 1) == [ACCEPTED]   # instance 1: the only gyro
    assert d.arm(force=True) == [ACCEPTED] and d.session.armed


def test_gps_off_drops_the_fix_and_position_health_and_ok_restores_it():
    d = _driver("SYS_FAILURE_EN=1")
    d.run_until(0.5)
    assert d.messages("GPS_RAW_INT", link="offboard")[-1].fix_type == mavlink.GPS_FIX_TYPE_3D_FIX

    assert d.command(INJECT, GPS, OFF, 0) == [ACCEPTED]
    mark = d.now
    d.run_until(mark + 0.5)
    gps = d.messages("GPS_RAW_INT", link="offboard", since=mark + 1e-6)
    assert gps and all(m.fix_type == mavlink.GPS_FIX_TYPE_NO_GPS for m in gps)
    assert all((m.lat, m.lon, m.satellites_visible) == (0, 0, 0) for m in gps)
    status = d.messages("SYS_STATUS", link="offboard", since=mark + 1e-6)[-1]
    assert not status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert not status.onboard_control_sensors_health & PREARM
    d.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS)
    flags = d.messages("ESTIMATOR_STATUS")[-1].flags
    assert not flags & mavlink.ESTIMATOR_POS_HORIZ_ABS and flags & mavlink.ESTIMATOR_POS_HORIZ_REL
    assert d.arm() == [DENIED]

    assert d.command(INJECT, GPS, OK, 0) == [ACCEPTED]
    mark = d.now
    d.run_until(mark + 0.5)
    gps = d.messages("GPS_RAW_INT", link="offboard", since=mark + 1e-6)
    assert gps and gps[-1].fix_type == mavlink.GPS_FIX_TYPE_3D_FIX and gps[-1].lat != 0
    assert d.arm() == [ACCEPTED]


def test_unsupported_units_types_and_instances_are_answered_unsupported():
    d = _driver("SYS_FAILURE_EN=1")
    assert d.command(INJECT, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, OFF, 0) == [UNSUPPORTED]
    assert d.command(INJECT, GYRO, mavlink.FAILURE_TYPE_STUCK, 0) == [UNSUPPORTED]
    assert d.command(INJECT, GYRO, OFF, 2) == [UNSUPPORTED]    # there is no second gyro
    assert d.session.failed_units == set()


def test_sys_failure_en_can_be_enabled_by_param_set():
    d = _driver()
    d.deliver(mavlink.MAVLink_param_set_message(
        1, 1, b"SYS_FAILURE_EN", encode_wire_value(mavlink.MAV_PARAM_TYPE_INT32, 1),
        mavlink.MAV_PARAM_TYPE_INT32))
    assert d.session.params.get("SYS_FAILURE_EN") == 1
    assert d.command(INJECT, ACCEL, OFF, 0) == [ACCEPTED]
