"""Nonlinear rigid-body quadrotor: equations of motion, RK4 step, ground contact.

State ``x`` (13 floats): position NED (m), velocity NED (m/s), attitude ``q_ned_frd`` (w, x, y, z),
body rates FRD (rad/s). Forces: rotor thrust along body −z, gravity, drag on the air-relative
velocity (linear + quadratic), an external force (wind as force); torques: rotor differential
thrust and reaction torques (X-quad, PX4 motor order), gyroscopic coupling, rotational drag.

Rotor thrusts follow a first-order lag towards their command, which is held over the step; the
lag is solved exactly (f(t) = f_cmd + (f_0 − f_cmd)·e^{−t/τ}) and fed to the RK4 stages, so the
motors add no stiffness. Plain floats and a hand-unrolled RK4: at 13 states this is several times
faster than numpy.
"""

from __future__ import annotations

import math

from sitl_plant.vehicle import VehicleParams

Vec3 = tuple[float, float, float]
Rotors = tuple[float, float, float, float]

# Indices into the state vector.
PN, PE, PD, VN, VE, VD, QW, QX, QY, QZ, WX, WY, WZ = range(13)


def rotor_wrench(vehicle: VehicleParams, f: Rotors) -> tuple[float, float, float, float]:
    """(total thrust N, roll, pitch, yaw torque N m) of rotor thrusts ``f`` (PX4 quadx order)."""
    arm = vehicle.arm_length_m
    k_yaw = vehicle.rotor_torque_max_nm / vehicle.rotor_thrust_max_n
    f1, f2, f3, f4 = f
    return (f1 + f2 + f3 + f4,
            arm * (-f1 + f2 + f3 - f4),
            arm * (f1 - f2 + f3 - f4),
            k_yaw * (f1 + f2 - f3 - f4))


class QuadrotorDynamics:
    """Equations of motion of one vehicle; ``step`` advances the state by one fixed step."""

    def __init__(self, vehicle: VehicleParams, dt_s: float) -> None:
        self.vehicle = vehicle
        self.dt_s = dt_s
        self._m = vehicle.mass_kg
        self._g = vehicle.gravity_mps2
        self._j = vehicle.inertia_kgm2
        self._kv = vehicle.drag_linear_n_per_mps
        self._kv2 = vehicle.drag_quadratic_n_per_mps2
        self._kw = vehicle.drag_rotational_nm_per_radps
        tau = vehicle.motor_time_constant_s
        self._decay_half = math.exp(-0.5 * dt_s / tau)
        self._decay_full = math.exp(-dt_s / tau)

    def derivative(self, x, thrust_n: float, mx: float, my: float, mz: float,
                   force_ned_n: Vec3, air_ned_mps: Vec3) -> list[float]:
        """ẋ for total rotor thrust and body torques held at the given values."""
        _, _, _, vn, ve, vd, qw, qx, qy, qz, wx, wy, wz = x
        m = self._m
        # Body z axis in NED (third column of R(q)); thrust acts along −z.
        bzn = 2.0 * (qx * qz + qw * qy)
        bze = 2.0 * (qy * qz - qw * qx)
        bzd = 1.0 - 2.0 * (qx * qx + qy * qy)
        rn, re, rd = vn - air_ned_mps[0], ve - air_ned_mps[1], vd - air_ned_mps[2]
        k = self._kv
        if self._kv2:
            k += self._kv2 * math.sqrt(rn * rn + re * re + rd * rd)
        jx, jy, jz = self._j
        kw = self._kw
        return [
            vn, ve, vd,
            (-thrust_n * bzn - k * rn + force_ned_n[0]) / m,
            (-thrust_n * bze - k * re + force_ned_n[1]) / m,
            (-thrust_n * bzd - k * rd + force_ned_n[2]) / m + self._g,
            0.5 * (-qx * wx - qy * wy - qz * wz),
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy - qx * wz + qz * wx),
            0.5 * (qw * wz + qx * wy - qy * wx),
            (mx - (jz - jy) * wy * wz - kw * wx) / jx,
            (my - (jx - jz) * wz * wx - kw * wy) / jy,
            (mz - (jy - jx) * wx * wy - kw * wz) / jz,
        ]

    def step(self, x: list[float], rotor_n: Rotors, rotor_cmd_n: Rotors,
             force_ned_n: Vec3, air_ned_mps: Vec3) -> tuple[list[float], Rotors]:
        """One RK4 step of ``dt_s``; returns (new state with unit quaternion, new rotor thrusts)."""
        v = self.vehicle
        w0 = rotor_wrench(v, rotor_n)
        wc = rotor_wrench(v, rotor_cmd_n)
        dh, df = self._decay_half, self._decay_full
        w_half = [c + (a - c) * dh for a, c in zip(w0, wc)]
        w_full = [c + (a - c) * df for a, c in zip(w0, wc)]
        h = self.dt_s
        f = self.derivative
        k1 = f(x, *w0, force_ned_n, air_ned_mps)
        k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)], *w_half, force_ned_n, air_ned_mps)
        k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)], *w_half, force_ned_n, air_ned_mps)
        k4 = f([a + h * b for a, b in zip(x, k3)], *w_full, force_ned_n, air_ned_mps)
        h6 = h / 6.0
        xn = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
        n = math.sqrt(xn[QW] ** 2 + xn[QX] ** 2 + xn[QY] ** 2 + xn[QZ] ** 2)
        xn[QW] /= n
        xn[QX] /= n
        xn[QY] /= n
        xn[QZ] /= n
        rotors = tuple(c + (a - c) * df for a, c in zip(rotor_n, rotor_cmd_n))
        return xn, rotors  # type: ignore[return-value]


def rest_on_ground(x: list[float], ground_d_m: float) -> list[float]:
    """The vehicle resting on the ground under ``x``: on the ground plane, still, level, same yaw."""
    qw, qz = x[QW], x[QZ]
    yaw = math.atan2(2.0 * (qw * qz + x[QX] * x[QY]), 1.0 - 2.0 * (x[QY] ** 2 + qz * qz))
    return [x[PN], x[PE], ground_d_m, 0.0, 0.0, 0.0,
            math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw), 0.0, 0.0, 0.0]
