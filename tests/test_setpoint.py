"""(roll, pitch, dc) + yaw -> attitude quaternion NED->FRD and normalised thrust."""

import math

import numpy as np
import pytest

from companion.control.setpoint import attitude_setpoint, euler_from_rotation, quaternion_from_euler, rotation_from_quaternion


def body_axes(q):
    return rotation_from_quaternion(np.array(q))


G = 9.80665


def specific_force(sp, hover):
    """Thrust per unit mass, NED, of a setpoint: independent of how it was made."""
    return body_axes(sp.q_ned_frd) @ [0, 0, -1] * sp.thrust_norm / hover * G


@pytest.mark.parametrize("yaw_deg", [0.0, 45.0, -120.0])
@pytest.mark.parametrize("u", [[0.4887, -0.4887, 0.0], [0.5, 0.5, 2.0], [-0.3, 0.1, -1.0],
                               [0.05, 0.0, 0.0]])
def test_the_thrust_gives_the_linear_models_acceleration_at_any_tilt(u, yaw_deg):
    mass, hover = 1.5, 0.42
    sp = attitude_setpoint(u, math.radians(yaw_deg), mass, hover)
    accel = specific_force(sp, hover) + [0, 0, G]
    roll, pitch, dc = u
    np.testing.assert_allclose(accel, [-G * pitch, G * roll, -dc / mass], atol=1e-9)


def test_the_thrust_vector_tilt_is_limited_keeping_the_vertical_acceleration():
    """30 deg of roll asked for at a fifth of the weight's thrust would tilt the thrust 69 deg:
    it is held at 45 deg (PX4's MPC_TILTMAX_AIR), the vertical acceleration kept, the horizontal
    one short but in the asked direction."""
    mass, hover = 1.0, 0.5
    u = [math.radians(30.0), 0.0, -0.8 * mass * G]
    sp = attitude_setpoint(u, 0.0, mass, hover)
    f = specific_force(sp, hover)
    assert math.degrees(math.atan2(math.hypot(f[0], f[1]), -f[2])) == pytest.approx(45.0, abs=1e-9)
    assert f[2] + G == pytest.approx(0.8 * G, abs=1e-9)          # the vertical part as asked
    assert abs(f[0]) < 1e-9 and 0 < f[1] < G * math.radians(30.0)  # east, short of g * roll
    assert attitude_setpoint(u, 0.0, mass, hover, tilt_max_deg=80.0).roll_deg > 60.0


def test_small_tilts_are_the_euler_angles():
    sp = attitude_setpoint(np.array([0.05, -0.03, 0.0]), 0.0, 1.0, 0.5)
    assert sp.roll_deg == pytest.approx(math.degrees(0.05), rel=2e-3)
    assert sp.pitch_deg == pytest.approx(math.degrees(-0.03), rel=2e-3)
    assert sp.yaw_deg == pytest.approx(0.0, abs=1e-9)


def test_right_roll_puts_the_right_side_down_and_nose_down_points_thrust_north():
    right = body_axes(attitude_setpoint([math.radians(5), 0.0, 0.0], 0.0, 1.0, 0.5).q_ned_frd)
    assert right[2, 1] > 0  # body y (right) has a positive down component
    assert (right @ [0, 0, -1])[1] > 0  # thrust leans east
    nose_down = body_axes(attitude_setpoint([0.0, math.radians(-5), 0.0], 0.0, 1.0, 0.5).q_ned_frd)
    assert nose_down[2, 0] > 0  # body x (nose) points below the horizon
    assert (nose_down @ [0, 0, -1])[0] > 0  # thrust leans north


@pytest.mark.parametrize("yaw_deg", [30.0, 90.0, -135.0, 179.0])
def test_yaw_turns_about_the_vertical_keeping_the_thrust_direction(yaw_deg):
    u = [0.25, -0.15, 1.0]
    level = body_axes(attitude_setpoint(u, 0.0, 1.0, 0.5).q_ned_frd) @ [0, 0, -1]
    sp = attitude_setpoint(u, math.radians(yaw_deg), 1.0, 0.5)
    turned = body_axes(sp.q_ned_frd)
    np.testing.assert_allclose(turned @ [0, 0, -1], level, atol=1e-12)
    assert sp.yaw_deg == pytest.approx(yaw_deg, abs=1e-9)
    assert math.degrees(math.atan2(turned[1, 0], turned[0, 0])) == pytest.approx(yaw_deg, abs=1e-9)
    roll, pitch, yaw = euler_from_rotation(turned)
    assert (math.degrees(roll), math.degrees(pitch)) == pytest.approx((sp.roll_deg, sp.pitch_deg))
    assert abs(np.linalg.norm(sp.q_ned_frd) - 1) < 1e-12 and sp.q_ned_frd[0] >= 0


def test_thrust_norm_is_hover_scaled_and_tilt_compensated():
    mass, hover = 1.5, 0.42
    weight = mass * G
    assert attitude_setpoint([0, 0, 0], 0, mass, hover).thrust_norm == pytest.approx(hover)
    assert attitude_setpoint([0, 0, 0.2 * weight], 0, mass, hover).thrust_norm == pytest.approx(1.2 * hover)
    tilted = attitude_setpoint([0.3, 0.2, 0.0], 0.7, mass, hover).thrust_norm
    assert tilted == pytest.approx(hover * math.sqrt(1 + 0.3 ** 2 + 0.2 ** 2))
    assert attitude_setpoint([0, 0, 5 * weight], 0, mass, hover).thrust_norm == 1.0
    free_fall = attitude_setpoint([0.2, 0, -2 * weight], 0.5, mass, hover)
    assert free_fall.thrust_norm == 0.0 and free_fall.roll_deg == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("u, yaw", [([math.nan, 0, 0], 0.0), ([0, math.inf, 0], 0.0), ([0, 0, 0], math.nan),
                                    ([0, 0], 0.0)])
def test_non_finite_or_malformed_input_raises(u, yaw):
    with pytest.raises(ValueError, match="attitude_setpoint"):
        attitude_setpoint(u, yaw, 1.0, 0.5)


def test_bad_vehicle_numbers_raise():
    with pytest.raises(ValueError, match="mass_kg"):
        attitude_setpoint([0, 0, 0], 0.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="hover_thrust_norm"):
        attitude_setpoint([0, 0, 0], 0.0, 1.0, 1.5)
