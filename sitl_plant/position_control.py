"""The plant's own position/velocity controller (hold, land, take-off), after PX4's PositionControl.

Position P → velocity setpoint (limited) → velocity PID → acceleration setpoint → thrust vector
(hover thrust maps to g, tilt limited) → attitude + collective thrust for the inner loop, exactly
the cascade of PX4's ``PositionControl::_positionControl/_velocityControl/_accelerationControl``
and ``bodyzToAttitude``. NED throughout; a NaN position component means "velocity only on this
axis" as in PX4's trajectory setpoints, and a horizontal axis with NaN position and velocity is
not controlled at all (acceleration 0: level, drifting with the wind, as PX4's Descend task).
"""

from __future__ import annotations

import math

from sitl_plant.rotation import Quat, Vec3, quat_from_rotmat
from sitl_plant.vehicle import VehicleParams


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a: Vec3) -> Vec3:
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return (a[0] / n, a[1] / n, a[2] / n)


def attitude_from_thrust(thrust_ned: Vec3, yaw_rad: float) -> tuple[Quat, float]:
    """``(q_ned_frd, thrust_norm)`` whose body −z points along ``thrust_ned`` with heading yaw."""
    norm = math.sqrt(sum(c * c for c in thrust_ned))
    if norm < 1e-9:
        body_z = (0.0, 0.0, 1.0)
    else:
        body_z = (-thrust_ned[0] / norm, -thrust_ned[1] / norm, -thrust_ned[2] / norm)
    y_c = (-math.sin(yaw_rad), math.cos(yaw_rad), 0.0)
    body_x = _cross(y_c, body_z)
    if body_z[2] < 0.0:
        body_x = (-body_x[0], -body_x[1], -body_x[2])
    if abs(body_z[2]) < 1e-6:
        body_x = (0.0, 0.0, 1.0)
    body_x = _unit(body_x)
    body_y = _cross(body_z, body_x)
    rows = ((body_x[0], body_y[0], body_z[0]),
            (body_x[1], body_y[1], body_z[1]),
            (body_x[2], body_y[2], body_z[2]))
    return quat_from_rotmat(rows), norm


class PositionController:
    """One ``update`` per physics step; holds the velocity integrator."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.vehicle = vehicle
        self.p = vehicle.position_control
        self._hover = vehicle.hover_thrust_norm
        self._g = vehicle.gravity_mps2
        self.reset()

    def reset(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self.velocity_setpoint_ned_mps: Vec3 = (0.0, 0.0, 0.0)

    def update(self, pos_ned_m: Vec3, vel_ned_mps: Vec3, acc_ned_mps2: Vec3,
               pos_sp_ned_m: Vec3, vel_ff_ned_mps: Vec3, yaw_sp_rad: float, dt_s: float, *,
               integrate: bool = True) -> tuple[Quat, float]:
        """Attitude setpoint and collective thrust (0..1) that drive the vehicle to the target."""
        p = self.p
        # Position → velocity setpoint.
        vsp = [vel_ff_ned_mps[i] + (p.pos_p_per_s[i] * (pos_sp_ned_m[i] - pos_ned_m[i])
                                    if not math.isnan(pos_sp_ned_m[i]) else 0.0)
               for i in range(3)]
        speed_xy = math.hypot(vsp[0], vsp[1])  # NaN on an uncontrolled axis: no limit needed
        if speed_xy > p.vel_max_xy_mps:
            vsp[0] *= p.vel_max_xy_mps / speed_xy
            vsp[1] *= p.vel_max_xy_mps / speed_xy
        vsp[2] = max(-p.vel_max_up_mps, min(p.vel_max_down_mps, vsp[2]))
        self.velocity_setpoint_ned_mps = tuple(vsp)  # type: ignore[assignment]

        # Velocity → acceleration setpoint (0 on an uncontrolled axis).
        free = [math.isnan(vsp[i]) for i in range(3)]
        err = [0.0 if free[i] else vsp[i] - vel_ned_mps[i] for i in range(3)]
        acc = [0.0 if free[i] else
               p.vel_p_per_s[i] * err[i] + self._vel_int[i] - p.vel_d[i] * acc_ned_mps2[i]
               for i in range(3)]

        # Acceleration → thrust vector (PX4 _accelerationControl), hover thrust ↔ g.
        body_z = _unit((-acc[0], -acc[1], self._g))
        tilt_max = math.radians(p.tilt_max_deg)
        if math.acos(max(-1.0, min(1.0, body_z[2]))) > tilt_max:
            horizontal = math.hypot(body_z[0], body_z[1])
            s = math.sin(tilt_max) / horizontal
            body_z = (body_z[0] * s, body_z[1] * s, math.cos(tilt_max))
        collective = (acc[2] * (self._hover / self._g) - self._hover) / body_z[2]
        collective = min(collective, -p.thrust_min_norm)
        thr = [body_z[0] * collective, body_z[1] * collective, body_z[2] * collective]
        # Saturate: vertical first, then what is left for horizontal (PX4's priority).
        thr[2] = max(thr[2], -p.thrust_max_norm)
        thr_xy_max = math.sqrt(max(p.thrust_max_norm ** 2 - thr[2] ** 2, 0.0))
        thr_xy = math.hypot(thr[0], thr[1])
        if thr_xy > thr_xy_max:
            thr[0] *= thr_xy_max / thr_xy
            thr[1] *= thr_xy_max / thr_xy

        if integrate:
            # Vertical anti-windup as PX4: stop integrating into a saturated thrust.
            if (thr[2] >= -p.thrust_min_norm and err[2] >= 0.0) or \
                    (thr[2] <= -p.thrust_max_norm and err[2] <= 0.0):
                err[2] = 0.0
            for i in range(3):
                self._vel_int[i] += p.vel_i_per_s2[i] * err[i] * dt_s
                self._vel_int[i] = max(-self._g, min(self._g, self._vel_int[i]))
        return attitude_from_thrust((thr[0], thr[1], thr[2]), yaw_sp_rad)
