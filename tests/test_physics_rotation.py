"""Quaternion helpers and the allocation under random inputs (hypothesis)."""

import math

from hypothesis import example, given, settings
from hypothesis import strategies as st

from sitl_plant.dynamics import rotor_wrench
from sitl_plant.allocation import allocate
from sitl_plant.position_control import attitude_from_thrust
from sitl_plant.rotation import (body_z_in_ned, euler_from_quat, quat_between, quat_conjugate,
                                 quat_from_euler, quat_from_rotmat, quat_multiply,
                                 rotate_frd_to_ned, rotate_ned_to_frd)
from sitl_plant.vehicle import load_vehicle

VEHICLE = load_vehicle()
angle = st.floats(-math.pi, math.pi)
tilt = st.floats(-1.5, 1.5)
unit = st.floats(-1.0, 1.0)


def close(a, b, tol=1e-9):
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def wrapped(angle_rad: float) -> float:
    """The angle in [-pi, pi): yaw pi and -pi are the same heading."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


@given(tilt, tilt, angle)
@example(1.5, -1.5, math.pi)          # found by hypothesis: comes back as yaw -pi
def test_euler_round_trip(roll, pitch, yaw):
    back = euler_from_quat(quat_from_euler(roll, pitch, yaw))
    assert close(back[:2], (roll, pitch), 1e-7)
    assert abs(wrapped(back[2] - yaw)) <= 1e-7


def test_known_rotations():
    # yaw 90°: body forward points east
    q = quat_from_euler(0, 0, math.pi / 2)
    assert close(rotate_frd_to_ned(q, (1, 0, 0)), (0, 1, 0))
    # roll +90° (right side down): body right points down
    q = quat_from_euler(math.pi / 2, 0, 0)
    assert close(rotate_frd_to_ned(q, (0, 1, 0)), (0, 0, 1))
    # pitch +90° (nose up): body forward points up
    q = quat_from_euler(0, math.pi / 2, 0)
    assert close(rotate_frd_to_ned(q, (1, 0, 0)), (0, 0, -1))


@given(tilt, tilt, angle, unit, unit, unit)
def test_rotation_is_consistent(roll, pitch, yaw, x, y, z):
    q = quat_from_euler(roll, pitch, yaw)
    v = (x, y, z)
    assert close(rotate_ned_to_frd(q, rotate_frd_to_ned(q, v)), v)
    assert close(body_z_in_ned(q), rotate_frd_to_ned(q, (0, 0, 1)))
    # rotating by q equals q ⊗ v ⊗ q*
    qv = quat_multiply(quat_multiply(q, (0.0, *v)), quat_conjugate(q))
    assert close(qv[1:], rotate_frd_to_ned(q, v))


@given(tilt, tilt, angle)
def test_rotation_matrix_round_trip(roll, pitch, yaw):
    q = quat_from_euler(roll, pitch, yaw)
    columns = [rotate_frd_to_ned(q, e) for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
    rows = tuple(tuple(columns[j][i] for j in range(3)) for i in range(3))
    back = quat_from_rotmat(rows)
    sign = 1 if back[0] * q[0] + back[3] * q[3] + back[1] * q[1] + back[2] * q[2] > 0 else -1
    assert close([sign * c for c in back], q, 1e-9)


@given(unit, unit, unit, unit, unit, unit)
def test_quat_between_maps_src_onto_dst(a, b, c, d, e, f):
    def norm(v):
        n = math.sqrt(sum(x * x for x in v))
        return tuple(x / n for x in v) if n > 1e-3 else (0.0, 0.0, 1.0)
    src, dst = norm((a, b, c)), norm((d, e, f))
    assert close(rotate_frd_to_ned(quat_between(src, dst), src), dst, 1e-7)


@given(st.floats(0.1, 25.0), unit, unit, angle)
def test_attitude_from_thrust_points_the_thrust_axis(magnitude, tn, te, yaw):
    thrust = (tn, te, -1.0)
    q, norm = attitude_from_thrust(thrust, yaw)
    n = math.sqrt(sum(c * c for c in thrust))
    assert norm == n
    assert close(body_z_in_ned(q), tuple(-c / n for c in thrust), 1e-9)
    if abs(tn) < 0.05 and abs(te) < 0.05:
        assert abs(math.remainder(euler_from_quat(q)[2] - yaw, 2 * math.pi)) < 0.2


@settings(max_examples=300)
@given(st.floats(0.0, 1.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-0.5, 0.5))
def test_allocation_output_is_always_within_the_motor_limits(thrust, tx, ty, tz):
    motors = allocate(thrust, (tx, ty, tz))
    assert all(0.0 <= u <= 1.0 for u in motors)
    total, rx, ry, _ = rotor_wrench(VEHICLE, tuple(u * VEHICLE.rotor_thrust_max_n
                                                   for u in motors))
    # roll and pitch never come out with the wrong sign
    assert rx * tx >= -1e-12 and ry * ty >= -1e-12
