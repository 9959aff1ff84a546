"""Quaternion helpers for the plant side (plain floats, Hamilton product, scalar first).

A quaternion is a 4-tuple ``(w, x, y, z)``. ``q_ned_frd`` is PX4's attitude quaternion: it rotates a
vector given in the FRD body frame into the NED earth frame, ``v_ned = q ⊗ v_frd ⊗ q*``.
Euler angles are PX4's intrinsic Z-Y-X (yaw, pitch, roll) in radians: roll > 0 is right side down,
pitch > 0 is nose up, yaw > 0 turns the nose from north towards east.

Plain Python floats on purpose: for 3- and 4-vectors they are several times faster than numpy.
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

QUAT_IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a ⊗ b``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conjugate(q: Quat) -> Quat:
    """Inverse of a unit quaternion."""
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q: Quat) -> Quat:
    """Unit quaternion with the same orientation; raises ValueError on a zero quaternion."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not n > 1e-12:
        raise ValueError(f"cannot normalise quaternion {q}")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_canonical(q: Quat) -> Quat:
    """The same rotation with w >= 0 (the shorter way round)."""
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def rotate_frd_to_ned(q: Quat, v: Vec3) -> Vec3:
    """Express the body-frame vector ``v`` in NED (``R(q) v``)."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


def rotate_ned_to_frd(q: Quat, v: Vec3) -> Vec3:
    """Express the NED vector ``v`` in the body frame (``R(q)ᵀ v``)."""
    return rotate_frd_to_ned(quat_conjugate(q), v)


def body_z_in_ned(q: Quat) -> Vec3:
    """The body down axis (third column of R(q)) in NED."""
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """``q_ned_frd`` from Z-Y-X Euler angles (rad)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q: Quat) -> Vec3:
    """Z-Y-X Euler angles ``(roll_rad, pitch_rad, yaw_rad)`` of ``q_ned_frd``."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - x * z))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (roll, pitch, yaw)


def quat_between(src: Vec3, dst: Vec3) -> Quat:
    """Shortest-arc rotation taking the unit vector ``src`` onto the unit vector ``dst``.

    From the angle atan2(|src × dst|, src · dst) about src × dst, which stays accurate when the
    vectors are nearly opposite (the half-way form 1 + src · dst loses its digits there)."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dot = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    s = math.sqrt(cx * cx + cy * cy + cz * cz)
    if s < 1e-12:
        if dot > 0.0:
            return (1.0, 0.0, 0.0, 0.0)
        # Opposite vectors: any axis perpendicular to src will do.
        ax = (0.0, -src[2], src[1]) if abs(src[0]) < 0.9 else (-src[1], src[0], 0.0)
        return quat_normalize((0.0, *ax))
    half = 0.5 * math.atan2(s, dot)
    k = math.sin(half) / s
    return (math.cos(half), cx * k, cy * k, cz * k)


def quat_from_yaw(yaw_rad: float) -> Quat:
    """Pure yaw rotation about NED down."""
    return (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))


def quat_from_rotmat(r: tuple[Vec3, Vec3, Vec3]) -> Quat:
    """Unit quaternion of the rotation matrix given as rows ``r[i][j]`` (Shepperd's method)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return quat_normalize(quat_canonical(q))
