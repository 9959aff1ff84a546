"""PX4-like inner loop: attitude P on the quaternion error → rate PID → torque → X-quad mixer.

The attitude law follows PX4's ``AttitudeControl``: tilt (the thrust axis) is corrected first and
yaw enters with ``yaw_weight``; the error is 2·sign(q_e,w)·vec(q_e) of q_e = q⁻¹ ⊗ q_sp; a yaw-rate
feed-forward is added in the body frame; rates are limited. The rate law follows PX4's
``RateControl``: P on the rate error, a bounded integral (frozen on the ground), D on the measured
angular acceleration. Gains are in angular-acceleration units and multiplied by the inertia.
The mixer allocates collective thrust and torques to the four rotors (PX4 quadx order) with
per-rotor saturation 0..T_max, giving priority to roll and pitch, then thrust, then yaw (as PX4 does
with airmode off: thrust is only reduced to keep roll/pitch authority, yaw goes first).
"""

from __future__ import annotations

import math

from sitl_plant.rotation import (Quat, Vec3, body_z_in_ned, quat_between, quat_canonical,
                                 quat_conjugate, quat_multiply, rotate_ned_to_frd)
from sitl_plant.vehicle import VehicleParams

Rotors = tuple[float, float, float, float]

_I_FADE_RADPS = math.radians(400.0)  # PX4 RateControl: no integration beyond this rate error


def attitude_rate_setpoint(q: Quat, q_sp: Quat, gains_per_s: Vec3, yaw_weight: float,
                           rate_max_radps: Vec3, yaw_rate_ff_radps: float = 0.0) -> Vec3:
    """Body-rate setpoint (FRD, rad/s) that turns attitude ``q`` towards ``q_sp`` (PX4's law)."""
    e_z, e_z_d = body_z_in_ned(q), body_z_in_ned(q_sp)
    qd_red = quat_between(e_z, e_z_d)
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        qd_red = q_sp  # thrust axes opposite: full attitude control gives the right answer
    else:
        qd_red = quat_multiply(qd_red, q)
    q_mix = quat_canonical(quat_multiply(quat_conjugate(qd_red), q_sp))
    mix_w = max(-1.0, min(1.0, q_mix[0]))
    mix_z = max(-1.0, min(1.0, q_mix[3]))
    qd = quat_multiply(qd_red, (math.cos(yaw_weight * math.acos(mix_w)), 0.0, 0.0,
                                math.sin(yaw_weight * math.asin(mix_z))))
    qe = quat_canonical(quat_multiply(quat_conjugate(q), qd))
    # PX4 divides the yaw gain by the yaw weight to keep the yaw response of the full error.
    kyaw = gains_per_s[2] / yaw_weight if yaw_weight > 1e-4 else gains_per_s[2]
    rate = [2.0 * qe[1] * gains_per_s[0], 2.0 * qe[2] * gains_per_s[1], 2.0 * qe[3] * kyaw]
    if yaw_rate_ff_radps:
        ff = rotate_ned_to_frd(q, (0.0, 0.0, yaw_rate_ff_radps))
        rate = [rate[0] + ff[0], rate[1] + ff[1], rate[2] + ff[2]]
    lx, ly, lz = rate_max_radps
    return (_clamp(rate[0], lx), _clamp(rate[1], ly), _clamp(rate[2], lz))


def _clamp(value: float, limit: float) -> float:
    """``value`` limited to ±``limit``."""
    return limit if value > limit else (-limit if value < -limit else value)


def mix_quad_x(vehicle: VehicleParams, thrust_n: float, torque_frd_nm: Vec3) -> Rotors:
    """Rotor thrust commands (N, PX4 quadx order) for collective thrust and body torques.

    Roll/pitch come first: the collective is lowered if a rotor would exceed T_max, and roll/pitch
    are scaled down only if they alone do not fit; yaw gets what headroom is left.
    """
    t_max = vehicle.rotor_thrust_max_n
    arm = vehicle.arm_length_m
    k_yaw = vehicle.rotor_torque_max_nm / t_max
    a = torque_frd_nm[0] / (4.0 * arm)
    b = torque_frd_nm[1] / (4.0 * arm)
    c = torque_frd_nm[2] / (4.0 * k_yaw)
    t = 0.25 * thrust_n
    t = 0.0 if t < 0.0 else (t_max if t > t_max else t)
    # Roll/pitch parts per rotor are (b − a, a − b, a + b, −a − b): symmetric, spread ±(|a| + |b|).
    spread = abs(a) + abs(b)
    if 2.0 * spread > t_max:  # roll/pitch alone do not fit: scale them
        s = t_max / (2.0 * spread)
        a, b, spread = a * s, b * s, spread * s
    if t + spread > t_max:  # lower the collective to keep roll/pitch
        t = t_max - spread
    if t - spread < 0.0:  # low collective: scale roll/pitch down rather than add thrust
        s = t / spread
        a, b = a * s, b * s
    base = (t + b - a, t + a - b, t + a + b, t - a - b)
    # Yaw enters with + on rotors 1, 2 (CCW) and − on rotors 3, 4 (CW), within the headroom.
    c_hi = min(t_max - base[0], t_max - base[1], base[2], base[3])
    c_lo = max(-base[0], -base[1], base[2] - t_max, base[3] - t_max)
    c = (c_hi if c > c_hi else (c_lo if c < c_lo else c)) if c_lo <= c_hi else 0.0
    return (_clip(base[0] + c, t_max), _clip(base[1] + c, t_max),
            _clip(base[2] - c, t_max), _clip(base[3] - c, t_max))


def _clip(f: float, t_max: float) -> float:
    return 0.0 if f < 0.0 else (t_max if f > t_max else f)


class AttitudeController:
    """Attitude + rate controller and mixer; one ``update`` per physics step."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.vehicle = vehicle
        p = vehicle.attitude_control
        self._att_p = p.attitude_p_per_s
        self._yaw_weight = p.yaw_weight
        self._rate_max = tuple(math.radians(r) for r in p.rate_max_degps)
        self._kp, self._ki, self._kd = p.rate_p_per_s, p.rate_i_per_s2, p.rate_d
        self._i_lim = p.rate_integrator_limit_radps2
        self.reset()

    def reset(self) -> None:
        """Forget the integral and the derivative history (after disarm, on the ground)."""
        self._integral = [0.0, 0.0, 0.0]
        self._prev_rates: Vec3 | None = None
        self.rate_setpoint_radps: Vec3 = (0.0, 0.0, 0.0)

    def update(self, q: Quat, rates_frd_radps: Vec3, q_sp: Quat, thrust_norm: float,
               yaw_rate_ff_radps: float, dt_s: float, integrate: bool = True) -> Rotors:
        """Rotor thrust commands (N) that track ``q_sp`` and collective ``thrust_norm`` (0..1)."""
        rate_sp = attitude_rate_setpoint(q, q_sp, self._att_p, self._yaw_weight, self._rate_max,
                                         yaw_rate_ff_radps)
        self.rate_setpoint_radps = rate_sp
        prev = self._prev_rates if self._prev_rates is not None else rates_frd_radps
        self._prev_rates = rates_frd_radps
        j, kp, ki, kd, i_lim = self.vehicle.inertia_kgm2, self._kp, self._ki, self._kd, self._i_lim
        integral = self._integral
        torque = [0.0, 0.0, 0.0]
        for i in (0, 1, 2):
            err = rate_sp[i] - rates_frd_radps[i]
            if integrate:
                # PX4: weaken the integral for large rate errors (no bounce-back after a flip).
                i_factor = 1.0 - (err / _I_FADE_RADPS) ** 2
                if i_factor > 0.0:
                    integral[i] = _clamp(integral[i] + i_factor * ki[i] * err * dt_s, i_lim[i])
            else:
                integral[i] = 0.0
            rate_dot = (rates_frd_radps[i] - prev[i]) / dt_s
            torque[i] = j[i] * (kp[i] * err + integral[i] - kd[i] * rate_dot)
        return mix_quad_x(self.vehicle, thrust_norm * self.vehicle.thrust_max_n, torque)
