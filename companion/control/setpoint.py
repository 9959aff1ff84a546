"""(roll, pitch, dc) + yaw -> PX4 attitude setpoint (quaternion NED->FRD and normalised thrust)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.model import GRAVITY_MPS2


@dataclass(frozen=True)
class AttitudeSetpoint:
    """MAVSDK ``Attitude`` fields plus the quaternion PX4's SET_ATTITUDE_TARGET carries."""

    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    thrust_norm: float
    """0..1, PX4's collective thrust (hover = MPC_THR_HOVER)."""
    q_ned_frd: tuple[float, float, float, float]
    """(w, x, y, z), rotation from FRD body to NED."""


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """ZYX (yaw, pitch, roll) Euler angles -> (w, x, y, z), as PX4's ``Quatf(Eulerf(...))``."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """(w, x, y, z) -> rotation matrix (FRD vector -> NED vector)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def euler_from_rotation(rot: np.ndarray) -> tuple[float, float, float]:
    """Rotation matrix -> ZYX Euler (roll_rad, pitch_rad, yaw_rad)."""
    pitch = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
    roll = math.atan2(rot[2, 1], rot[2, 2])
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    return roll, pitch, yaw


def _attitude_from_body_z(body_z_ned: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Rotation whose body z axis is ``body_z_ned`` with heading ``yaw_rad`` (PX4's bodyzToAttitude)."""
    body_z = body_z_ned / np.linalg.norm(body_z_ned)
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    body_x = np.cross(y_c, body_z)
    if body_z[2] < 0.0:
        body_x = -body_x
    body_x /= np.linalg.norm(body_x)
    body_y = np.cross(body_z, body_x)
    return np.column_stack([body_x, body_y, body_z])


def _quaternion_from_rotation(rot: np.ndarray) -> np.ndarray:
    roll, pitch, yaw = euler_from_rotation(rot)
    return quaternion_from_euler(roll, pitch, yaw)


TILT_MAX_DEG = 45.0
"""Largest tilt of the thrust vector a setpoint may ask for (deg): PX4's MPC_TILTMAX_AIR default."""


def attitude_setpoint(u: np.ndarray, yaw_rad: float, mass_kg: float, hover_thrust_norm: float,
                      tilt_max_deg: float = TILT_MAX_DEG) -> AttitudeSetpoint:
    """Convert the controller input ``u = (roll_rad, pitch_rad, dc_n)`` and a yaw setpoint.

    ``u`` is read as the linear model reads it: the acceleration it asks for, NED,
    ``(-g pitch, g roll, -dc / m)`` m/s^2. The setpoint is the thrust vector that gives exactly
    that acceleration against gravity, as PX4's position controller turns an acceleration into
    attitude and thrust (``thrustToAttitude``: body z along the thrust, heading ``yaw_rad``), so
    the model's input gain holds at any tilt and on both axes at once (ZYX Euler angles of
    (roll, pitch) instead give tan/cos: +9 % north and +23 % east at 28 deg on both axes).
    ``thrust_norm = hover * |specific force| / g``, clipped to [0, 1]; at or below free fall
    (dc <= -m g) the thrust is 0 and the attitude level at ``yaw_rad``. The thrust vector's tilt
    is limited to ``tilt_max_deg`` keeping its vertical part (PX4's limitTilt, vertical first):
    a large horizontal acceleration at low thrust would otherwise lay the vehicle on its side
    (87 deg was measured on a mismatched model); beyond the limit the horizontal part falls short.
    Raises ValueError for non-finite input or non-positive mass / hover thrust.
    """
    u = np.asarray(u, dtype=float)
    if u.shape != (3,) or not np.all(np.isfinite(u)) or not math.isfinite(yaw_rad):
        raise ValueError(f"attitude_setpoint: u must be 3 finite numbers and yaw finite, got {u!r}, {yaw_rad!r}")
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise ValueError(f"attitude_setpoint: mass_kg must be > 0, got {mass_kg!r}")
    if not (math.isfinite(hover_thrust_norm) and 0 < hover_thrust_norm <= 1):
        raise ValueError(f"attitude_setpoint: hover_thrust_norm must be in (0, 1], got {hover_thrust_norm!r}")
    roll, pitch, dc = (float(v) for v in u)
    if abs(roll) >= math.pi / 2 or abs(pitch) >= math.pi / 2:
        raise ValueError(f"attitude_setpoint: |roll|, |pitch| must be < 90 deg, got {roll!r}, {pitch!r}")
    accel = np.array([-GRAVITY_MPS2 * pitch, GRAVITY_MPS2 * roll, -dc / mass_kg])
    specific = accel - np.array([0.0, 0.0, GRAVITY_MPS2])     # thrust per unit mass, NED
    lifting = specific[2] < 0.0
    horizontal = math.hypot(specific[0], specific[1])
    room = -specific[2] * math.tan(math.radians(tilt_max_deg))
    if lifting and horizontal > room:
        specific[:2] *= room / horizontal
    rot = _attitude_from_body_z(-specific if lifting else np.array([0.0, 0.0, 1.0]), yaw_rad)
    q = _quaternion_from_rotation(rot)
    if q[0] < 0:
        q = -q
    roll_sp, pitch_sp, yaw_sp = euler_from_rotation(rot)
    thrust = hover_thrust_norm * float(np.linalg.norm(specific)) / GRAVITY_MPS2 if lifting else 0.0
    return AttitudeSetpoint(
        roll_deg=math.degrees(roll_sp), pitch_deg=math.degrees(pitch_sp), yaw_deg=math.degrees(yaw_sp),
        thrust_norm=float(min(1.0, max(0.0, thrust))), q_ned_frd=tuple(float(v) for v in q))
