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
    k_yaw = vehicle.rotor_torque_max_nm / vehicle.rotor_thrust_max_n
    f1, f2, f3, f4 = f
    return (f1 + f2 + f3 + f4,
            vehicle.arm_roll_m * (-f1 + f2 + f3 - f4),
            vehicle.arm_pitch_m * (f1 - f2 + f3 - f4),
            k_yaw * (f1 + f2 - f3 - f4))


class QuadrotorDynamics:
    """Equations of motion of one vehicle; ``step`` advances the state by one fixed step."""

    def __init__(self, vehicle: VehicleParams, dt_s: float) -> None:
        self.vehicle = vehicle
        self.dt_s = dt_s
        m = vehicle.mass_kg
        jx, jy, jz = vehicle.inertia_kgm2
        kw = vehicle.drag_rotational_nm_per_radps
        self._inv_m = 1.0 / m
        self._g = vehicle.gravity_mps2
        self._kv_per_kg = vehicle.drag_linear_n_per_mps / m
        self._kv2_per_kg = vehicle.drag_quadratic_n_per_mps2 / m
        # ω̇ = M/J − (gyroscopic) − k_ω ω / J, per axis
        self._inv_j = (1.0 / jx, 1.0 / jy, 1.0 / jz)
        self._gyro = ((jz - jy) / jx, (jx - jz) / jy, (jy - jx) / jz)
        self._damp = (kw / jx, kw / jy, kw / jz)
        tau = vehicle.motor_time_constant_s
        self._decay_half = math.exp(-0.5 * dt_s / tau)
        self._decay_full = math.exp(-dt_s / tau)

    def derivative(self, x, thrust_n: float, mx: float, my: float, mz: float,
                   ext: tuple[float, float, float, float, float, float]) -> list[float]:
        """ẋ for total rotor thrust and body torques held at the given values.

        ``ext`` = (external acceleration NED (wind force / m + gravity), air velocity NED).
        """
        _, _, _, vn, ve, vd, qw, qx, qy, qz, wx, wy, wz = x
        gn, ge, gd, an, ae, ad = ext
        rn, re, rd = vn - an, ve - ae, vd - ad
        k = self._kv_per_kg
        if self._kv2_per_kg:
            k += self._kv2_per_kg * math.sqrt(rn * rn + re * re + rd * rd)
        # Thrust acts along body −z; body z in NED is the third column of R(q).
        tm = 2.0 * thrust_n * self._inv_m
        ix, iy, iz = self._inv_j
        cx, cy, cz = self._gyro
        dx, dy, dz = self._damp
        return [
            vn, ve, vd,
            gn - tm * (qx * qz + qw * qy) - k * rn,
            ge - tm * (qy * qz - qw * qx) - k * re,
            gd - tm * (0.5 - qx * qx - qy * qy) - k * rd,
            0.5 * (-qx * wx - qy * wy - qz * wz),
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy - qx * wz + qz * wx),
            0.5 * (qw * wz + qx * wy - qy * wx),
            mx * ix - cx * wy * wz - dx * wx,
            my * iy - cy * wz * wx - dy * wy,
            mz * iz - cz * wx * wy - dz * wz,
        ]

    def step(self, x: list[float], rotor_n: Rotors, rotor_cmd_n: Rotors,
             force_ned_n: Vec3, air_ned_mps: Vec3) -> tuple[list[float], Rotors]:
        """One RK4 step of ``dt_s``; returns (new state with unit quaternion, new rotor thrusts)."""
        v = self.vehicle
        w0 = rotor_wrench(v, rotor_n)
        wc = rotor_wrench(v, rotor_cmd_n)
        dh, df = self._decay_half, self._decay_full
        t_h, mx_h, my_h, mz_h = [c + (a - c) * dh for a, c in zip(w0, wc)]
        t_f, mx_f, my_f, mz_f = [c + (a - c) * df for a, c in zip(w0, wc)]
        inv_m = self._inv_m
        ext = (force_ned_n[0] * inv_m, force_ned_n[1] * inv_m, force_ned_n[2] * inv_m + self._g,
               air_ned_mps[0], air_ned_mps[1], air_ned_mps[2])
        h = self.dt_s
        hh = 0.5 * h
        f = self.derivative
        k1 = f(x, w0[0], w0[1], w0[2], w0[3], ext)
        k2 = f([a + hh * b for a, b in zip(x, k1)], t_h, mx_h, my_h, mz_h, ext)
        k3 = f([a + hh * b for a, b in zip(x, k2)], t_h, mx_h, my_h, mz_h, ext)
        k4 = f([a + h * b for a, b in zip(x, k3)], t_f, mx_f, my_f, mz_f, ext)
        h6 = h / 6.0
        xn = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
        n = 1.0 / math.sqrt(xn[QW] ** 2 + xn[QX] ** 2 + xn[QY] ** 2 + xn[QZ] ** 2)
        xn[QW] *= n
        xn[QX] *= n
        xn[QY] *= n
        xn[QZ] *= n
        rotors = lagged_rotors(rotor_n, rotor_cmd_n, df)
        return xn, rotors


def lagged_rotors(rotor_n: Rotors, rotor_cmd_n: Rotors, decay: float) -> Rotors:
    """Rotor thrusts after one step of the first-order lag (exact)."""
    return (rotor_cmd_n[0] + (rotor_n[0] - rotor_cmd_n[0]) * decay,
            rotor_cmd_n[1] + (rotor_n[1] - rotor_cmd_n[1]) * decay,
            rotor_cmd_n[2] + (rotor_n[2] - rotor_cmd_n[2]) * decay,
            rotor_cmd_n[3] + (rotor_n[3] - rotor_cmd_n[3]) * decay)


def rest_on_ground(x: list[float], ground_d_m: float) -> list[float]:
    """The vehicle resting on the ground under ``x``: on the ground plane, still, level, same yaw."""
    qw, qz = x[QW], x[QZ]
    yaw = math.atan2(2.0 * (qw * qz + x[QX] * x[QY]), 1.0 - 2.0 * (x[QY] ** 2 + qz * qz))
    return [x[PN], x[PE], ground_d_m, 0.0, 0.0, 0.0,
            math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw), 0.0, 0.0, 0.0]
