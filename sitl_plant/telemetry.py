"""Telemetry messages built from one snapshot of the vehicle, as PX4 fills them.

Every builder is a pure function of a :class:`Snapshot` (true state, no estimator noise) and
returns a pymavlink message object. Units follow each MAVLink field's definition (mm, cm/s,
cdeg, degE7, ...). Positions are NED relative to home; latitude/longitude come from home by
PX4's azimuthal-equidistant projection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import streams
from sitl_plant.rotation import rotate_ned_to_frd

EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH
UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF

#: SYS_STATUS sensors the plant reports present, enabled and healthy (what SIH reports).
SENSORS_PRESENT = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)

#: ESTIMATOR_STATUS flags of a healthy EKF2 with GPS.
ESTIMATOR_FLAGS_OK = (
    mavlink.ESTIMATOR_ATTITUDE
    | mavlink.ESTIMATOR_VELOCITY_HORIZ
    | mavlink.ESTIMATOR_VELOCITY_VERT
    | mavlink.ESTIMATOR_POS_HORIZ_REL
    | mavlink.ESTIMATOR_POS_HORIZ_ABS
    | mavlink.ESTIMATOR_POS_VERT_ABS
    | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL
    | mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS
)

#: Earth magnetic field in NED, gauss (about Zurich, PX4 SITL's default home).
MAG_FIELD_NED_GAUSS = (0.21, 0.015, 0.43)


@dataclass(frozen=True)
class Home:
    """The home position: origin of the local NED frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    """Altitude above mean sea level, m."""


@dataclass(frozen=True)
class Snapshot:
    """What the telemetry reports at one instant (simulated time ``t_s``)."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    acc_ned_mps2: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]
    euler_rad: tuple[float, float, float]
    """(roll, pitch, yaw)."""
    rates_frd_radps: tuple[float, float, float]
    air_vel_ned_mps: tuple[float, float, float]
    """Wind (air velocity) at the vehicle."""
    target_q_ned_frd: tuple[float, float, float, float]
    target_thrust_norm: float
    base_mode: int
    custom_mode: int
    system_status: int
    landed_state: int
    """MAV_LANDED_STATE_*."""
    battery_voltage_v: float
    battery_current_a: float
    battery_consumed_mah: float
    battery_remaining_pct: int
    home: Home
    prearm_ok: bool
    """Arming would pass its checks now (SYS_STATUS pre-arm health bit)."""
    gravity_mps2: float
    unix_time_at_boot_s: float
    """Wall-clock epoch of sim time 0 for SYSTEM_TIME (0 = unknown)."""
    unhealthy_sensors: int = 0
    """SYS_STATUS sensor bits reported present and enabled but not healthy (injected failures)."""
    gps_fix_type: int = mavlink.GPS_FIX_TYPE_3D_FIX
    """GPS_RAW_INT fix_type (GPS_FIX_TYPE_NO_GPS while the GPS is failed)."""

    @property
    def time_boot_ms(self) -> int:
        return int(round(self.t_s * 1000.0)) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(round(self.t_s * 1e6))

    @property
    def lat_lon_deg(self) -> tuple[float, float]:
        return ned_to_lat_lon(self.home, self.pos_ned_m[0], self.pos_ned_m[1])

    @property
    def alt_amsl_m(self) -> float:
        return self.home.alt_m - self.pos_ned_m[2]


def ned_to_lat_lon(home: Home, north_m: float, east_m: float) -> tuple[float, float]:
    """Latitude and longitude (deg) of a local NED offset from ``home`` (PX4 map projection)."""
    lat0 = math.radians(home.lat_deg)
    lon0 = math.radians(home.lon_deg)
    x = north_m / EARTH_RADIUS_M
    y = east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-15:
        return home.lat_deg, home.lon_deg
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return math.degrees(lat), math.degrees(lon)


def lat_lon_to_ned(home: Home, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """North/east offsets (m) of ``lat_deg, lon_deg`` from ``home`` (inverse of ned_to_lat_lon)."""
    lat0 = math.radians(home.lat_deg)
    lat = math.radians(lat_deg)
    dlon = math.radians(lon_deg - home.lon_deg)
    cos_c = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * math.cos(dlon)
    cos_c = max(-1.0, min(1.0, cos_c))
    c = math.acos(cos_c)
    k = c / math.sin(c) if c > 1e-12 else 1.0
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(dlon))
    east = k * math.cos(lat) * math.sin(dlon)
    return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M


def _heading_deg(yaw_rad: float) -> float:
    return math.degrees(yaw_rad) % 360.0


def heartbeat(s: Snapshot):
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, s.base_mode, s.custom_mode,
        s.system_status, 3)


def attitude(s: Snapshot):
    roll, pitch, yaw = s.euler_rad
    p, q, r = s.rates_frd_radps
    return mavlink.MAVLink_attitude_message(s.time_boot_ms, roll, pitch, yaw, p, q, r)


def attitude_quaternion(s: Snapshot):
    w, x, y, z = s.q_ned_frd
    p, q, r = s.rates_frd_radps
    return mavlink.MAVLink_attitude_quaternion_message(
        s.time_boot_ms, w, x, y, z, p, q, r, [0.0, 0.0, 0.0, 0.0])


def local_position_ned(s: Snapshot):
    (n, e, d), (vn, ve, vd) = s.pos_ned_m, s.vel_ned_mps
    return mavlink.MAVLink_local_position_ned_message(s.time_boot_ms, n, e, d, vn, ve, vd)


def global_position_int(s: Snapshot):
    lat, lon = s.lat_lon_deg
    vn, ve, vd = s.vel_ned_mps
    return mavlink.MAVLink_global_position_int_message(
        s.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
        int(round(s.alt_amsl_m * 1000.0)), int(round(-s.pos_ned_m[2] * 1000.0)),
        _int16(vn * 100.0), _int16(ve * 100.0), _int16(vd * 100.0),
        int(round(_heading_deg(s.euler_rad[2]) * 100.0)) % 36000)


def home_position(s: Snapshot):
    home = s.home
    return mavlink.MAVLink_home_position_message(
        int(round(home.lat_deg * 1e7)), int(round(home.lon_deg * 1e7)),
        int(round(home.alt_m * 1000.0)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
        s.time_usec)


def sys_status(s: Snapshot):
    health = SENSORS_PRESENT & ~s.unhealthy_sensors
    if not s.prearm_ok:
        health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    return mavlink.MAVLink_sys_status_message(
        SENSORS_PRESENT, SENSORS_PRESENT, health, 250,
        int(round(s.battery_voltage_v * 1000.0)), int(round(s.battery_current_a * 100.0)),
        s.battery_remaining_pct, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def extended_sys_state(s: Snapshot):
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                      s.landed_state)


def battery_status(s: Snapshot):
    cells = 4
    cell_mv = int(round(s.battery_voltage_v * 1000.0 / cells))
    voltages = [cell_mv] * cells + [UINT16_MAX] * (10 - cells)
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, INT16_MAX, voltages,
        int(round(s.battery_current_a * 100.0)), int(round(s.battery_consumed_mah)), -1,
        s.battery_remaining_pct, 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)


def gps_raw_int(s: Snapshot):
    lat, lon = s.lat_lon_deg
    vn, ve, _ = s.vel_ned_mps
    ground_speed = math.hypot(vn, ve)
    cog = math.degrees(math.atan2(ve, vn)) % 360.0 if ground_speed > 0.1 else 0.0
    alt_mm = int(round(s.alt_amsl_m * 1000.0))
    if s.gps_fix_type < mavlink.GPS_FIX_TYPE_2D_FIX:  # no receiver data: PX4 zeroes the fields
        return mavlink.MAVLink_gps_raw_int_message(
            s.time_usec, s.gps_fix_type, 0, 0, 0, UINT16_MAX, UINT16_MAX, UINT16_MAX, UINT16_MAX,
            0, 0, 0, 0, 0, 0, 0)
    return mavlink.MAVLink_gps_raw_int_message(
        s.time_usec, s.gps_fix_type, int(round(lat * 1e7)), int(round(lon * 1e7)),
        alt_mm, 70, 100, int(round(ground_speed * 100.0)), int(round(cog * 100.0)) % 36000, 16,
        alt_mm, 500, 800, 100, 0, 0)


def altitude(s: Snapshot):
    height = -s.pos_ned_m[2]
    amsl = s.alt_amsl_m
    return mavlink.MAVLink_altitude_message(s.time_usec, amsl, amsl, height, height,
                                            float("nan"), height)


def attitude_target(s: Snapshot):
    w, x, y, z = s.target_q_ned_frd
    return mavlink.MAVLink_attitude_target_message(
        s.time_boot_ms,
        mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        [w, x, y, z], 0.0, 0.0, 0.0, s.target_thrust_norm)


def vfr_hud(s: Snapshot):
    vn, ve, vd = s.vel_ned_mps
    wn, we, wd = s.air_vel_ned_mps
    airspeed = math.sqrt((vn - wn) ** 2 + (ve - we) ** 2 + (vd - wd) ** 2)
    return mavlink.MAVLink_vfr_hud_message(
        airspeed, math.hypot(vn, ve), int(round(_heading_deg(s.euler_rad[2]))) % 360,
        int(round(100.0 * s.target_thrust_norm)), s.alt_amsl_m, -vd)


def highres_imu(s: Snapshot):
    an, ae, ad = s.acc_ned_mps2
    specific_force_ned = (an, ae, ad - s.gravity_mps2)
    fx, fy, fz = rotate_ned_to_frd(s.q_ned_frd, specific_force_ned)
    mx, my, mz = rotate_ned_to_frd(s.q_ned_frd, MAG_FIELD_NED_GAUSS)
    p, q, r = s.rates_frd_radps
    amsl = s.alt_amsl_m
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * amsl) ** 5.25588
    return mavlink.MAVLink_highres_imu_message(
        s.time_usec, fx, fy, fz, p, q, r, mx, my, mz, pressure_hpa, 0.0, amsl, 20.0, 0x1FFF, 0)


def odometry(s: Snapshot):
    n, e, d = s.pos_ned_m
    vx, vy, vz = rotate_ned_to_frd(s.q_ned_frd, s.vel_ned_mps)
    p, q, r = s.rates_frd_radps
    unknown = [float("nan")] + [0.0] * 20
    return mavlink.MAVLink_odometry_message(
        s.time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, n, e, d,
        list(s.q_ned_frd), vx, vy, vz, p, q, r, unknown, unknown, 0,
        mavlink.MAV_ESTIMATOR_TYPE_GPS_INS, 100)


def system_time(s: Snapshot):
    unix_us = int(round((s.unix_time_at_boot_s + s.t_s) * 1e6)) if s.unix_time_at_boot_s else 0
    return mavlink.MAVLink_system_time_message(unix_us, s.time_boot_ms)


def timesync(s: Snapshot):
    """A TIMESYNC request (tc1 = 0) stamped with sim time in ns, as PX4 streams on onboard links."""
    return mavlink.MAVLink_timesync_message(0, int(round(s.t_s * 1e9)))


def estimator_status(s: Snapshot):
    flags = ESTIMATOR_FLAGS_OK
    if s.gps_fix_type < mavlink.GPS_FIX_TYPE_3D_FIX:  # no absolute horizontal position without GPS
        flags &= ~(mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS)
    return mavlink.MAVLink_estimator_status_message(
        s.time_usec, flags, 0.05, 0.05, 0.05, 0.05, 0.0, 0.0, 0.5, 0.8)


BUILDERS: dict[int, Callable[[Snapshot], object]] = {
    streams.HEARTBEAT: heartbeat,
    streams.ATTITUDE: attitude,
    streams.ATTITUDE_QUATERNION: attitude_quaternion,
    streams.LOCAL_POSITION_NED: local_position_ned,
    streams.GLOBAL_POSITION_INT: global_position_int,
    streams.HOME_POSITION: home_position,
    streams.SYS_STATUS: sys_status,
    streams.EXTENDED_SYS_STATE: extended_sys_state,
    streams.BATTERY_STATUS: battery_status,
    streams.GPS_RAW_INT: gps_raw_int,
    streams.ALTITUDE: altitude,
    streams.ATTITUDE_TARGET: attitude_target,
    streams.VFR_HUD: vfr_hud,
    streams.HIGHRES_IMU: highres_imu,
    streams.ODOMETRY: odometry,
    streams.SYSTEM_TIME: system_time,
    streams.TIMESYNC: timesync,
    streams.ESTIMATOR_STATUS: estimator_status,
}
assert set(BUILDERS) == set(streams.STREAMABLE), "every streamed message needs a builder"


def _int16(value: float) -> int:
    return max(-32768, min(32767, int(round(value))))
