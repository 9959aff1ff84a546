"""PX4's multicopter inner loop as PX4 SITL (SIH) runs it: attitude → rate → allocation.

One ``update`` per inner-loop tick (PX4 SIH: 250 Hz, IMU_INTEG_RATE), on the vehicle's true
attitude and body rates (PX4's EKF2 attitude in SIH has no structural lag; the plant has no
sensor noise):

1. gyro: PX4's second-order low-pass at IMU_GYRO_CUTOFF; its derivative, low-passed at
   IMU_DGYRO_CUTOFF, is the angular acceleration the D term sees (PX4 differentiates the
   already filtered gyro);
2. rate controller (mc_rate_control's RateControl): the rate setpoint of the *previous* tick
   (PX4's attitude controller runs on its own work queue, one tick behind the rate loop),
   torque = K·P·e + I − K·D·α + FF·ω_sp, normalised; the integrator is fed K·I·e with PX4's
   i-factor 1 − (e / 400°/s)², blocked in the direction the allocation saturates, frozen on the
   ground, bounded by MC_*_INT_LIM; the yaw torque is low-passed at MC_YAW_TQ_CUTOFF;
3. control allocation (``allocation.allocate``): motor commands 0..1;
4. attitude controller (mc_att_control's AttitudeControl): the rate setpoint for the next tick
   from the quaternion error, tilt first, yaw weighted by MC_YAW_WEIGHT, rates limited.

The rotors (first-order lag SIH_T_TAU, thrust SIH_T_MAX · command) are the dynamics' business.
"""

from __future__ import annotations

import math

from sitl_plant.allocation import Motors, allocate, allocated_torque
from sitl_plant.filters import AlphaFilter, LowPass2p
from sitl_plant.rotation import (Quat, Vec3, body_z_in_ned, quat_between, quat_canonical,
                                 quat_conjugate, quat_multiply, rotate_ned_to_frd)
from sitl_plant.vehicle import AttitudeControlParams

INNER_LOOP_RATE_HZ = 250.0
"""PX4 SITL SIH's rate loop, attitude loop and allocation rate (min(IMU_GYRO_RATEMAX,
IMU_INTEG_RATE) = min(800, 250) Hz)."""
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


class AttitudeController:
    """PX4's attitude controller, rate controller and allocation; one ``update`` per tick of
    ``dt_s`` (1 / INNER_LOOP_RATE_HZ unless the physics rate says otherwise)."""

    def __init__(self, params: AttitudeControlParams, dt_s: float) -> None:
        self.dt_s = dt_s
        self.params = params
        self.reset()
        self.set_params(params)

    def set_params(self, params: AttitudeControlParams) -> None:
        """New gains from the next tick on (PX4 applies a parameter change at once); the
        integrators keep their state, the filters start again from the next sample."""
        self.params = params
        self._att_p = params.attitude_p_per_s
        self._rate_max = params.rate_max_radps
        self._kp, self._ki, self._kd, self._ff, self._i_lim = params.rate_gains()
        self._make_filters()

    def reset(self) -> None:
        """Forget integrators, filters and the held rate setpoint (disarmed, on the ground)."""
        self._integral = [0.0, 0.0, 0.0]
        self._prev_rates: Vec3 | None = None
        self._sat_pos = [False, False, False]
        self._sat_neg = [False, False, False]
        self.rate_setpoint_radps: Vec3 = (0.0, 0.0, 0.0)
        self._make_filters()

    def _make_filters(self) -> None:
        p, dt = self.params, self.dt_s
        self._gyro_lpf = [LowPass2p(1.0 / dt, p.imu_gyro_cutoff) for _ in range(3)]
        self._dgyro_lpf = [AlphaFilter(dt, p.imu_dgyro_cutoff) for _ in range(3)]
        self._yaw_tq_lpf = AlphaFilter(dt, p.mc_yaw_tq_cutoff)
        self._prev_rates = None

    def update(self, q: Quat, rates_frd_radps: Vec3, q_sp: Quat, thrust_norm: float,
               yaw_rate_ff_radps: float, integrate: bool = True) -> Motors:
        """Motor commands (0..1, PX4 quadx order) that track ``q_sp`` and collective
        ``thrust_norm`` (0..1); ``integrate`` False on the ground (PX4's landed flag)."""
        dt = self.dt_s
        rates = [f.apply(w) for f, w in zip(self._gyro_lpf, rates_frd_radps)]
        prev = self._prev_rates if self._prev_rates is not None else rates
        self._prev_rates = tuple(rates)  # type: ignore[assignment]
        accel = [f.apply((w - w0) / dt) for f, w, w0 in zip(self._dgyro_lpf, rates, prev)]
        rate_sp = self.rate_setpoint_radps
        kp, ki, kd, ff, i_lim = self._kp, self._ki, self._kd, self._ff, self._i_lim
        integral = self._integral
        torque = [0.0, 0.0, 0.0]
        for i in (0, 1, 2):
            err = rate_sp[i] - rates[i]
            torque[i] = kp[i] * err + integral[i] - kd[i] * accel[i] + ff[i] * rate_sp[i]
            if integrate:
                if self._sat_pos[i]:
                    err = min(err, 0.0)
                if self._sat_neg[i]:
                    err = max(err, 0.0)
                i_factor = max(0.0, 1.0 - (err / _I_FADE_RADPS) ** 2)
                value = integral[i] + i_factor * ki[i] * err * dt
                if math.isfinite(value):
                    integral[i] = _clamp(value, i_lim[i])
        torque[2] = self._yaw_tq_lpf.apply(torque[2])
        torque = [t if math.isfinite(t) else 0.0 for t in torque]
        motors = allocate(thrust_norm, (torque[0], torque[1], torque[2]))
        achieved = allocated_torque(motors)
        missing = [t - a for t, a in zip(torque, achieved)]
        saturated = sum(m * m for m in missing) >= 1e-6
        self._sat_pos = [saturated and m > 1e-7 for m in missing]
        self._sat_neg = [saturated and m < -1e-7 for m in missing]
        self.rate_setpoint_radps = attitude_rate_setpoint(
            q, q_sp, self._att_p, self.params.mc_yaw_weight, self._rate_max, yaw_rate_ff_radps)
        return motors
