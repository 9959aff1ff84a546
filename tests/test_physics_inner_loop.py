"""The PX4-like inner loop: step responses, signs, mixer saturation, rate limits."""

import math

import pytest

from sitl_plant.dynamics import rotor_wrench
from sitl_plant.inner_loop import attitude_rate_setpoint, mix_quad_x
from sitl_plant.plant import Plant
from sitl_plant.rotation import quat_from_euler
from sitl_plant.scenario import Scenario
from sitl_plant.vehicle import load_vehicle

VEHICLE = load_vehicle()
HOVER = VEHICLE.hover_thrust_norm


def step_response(axis: int, step_deg: float, duration_s: float = 1.5) -> list[float]:
    """Euler angle ``axis`` (deg, sign-normalised) after a step from level hover."""
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -100.0))
    plant.command_attitude((1, 0, 0, 0), HOVER)
    plant.advance(0.5)
    euler = [0.0, 0.0, 0.0]
    euler[axis] = math.radians(step_deg)
    plant.command_attitude(quat_from_euler(*euler), HOVER)
    truth = plant.advance(plant.time_s + duration_s)
    return [math.degrees(t.euler_rad[axis]) * math.copysign(1, step_deg) for t in truth]


def rise_time_90_s(response: list[float], final: float, dt_s: float = 0.002) -> float:
    return (next(i for i, v in enumerate(response) if v >= 0.9 * final) + 1) * dt_s


@pytest.mark.parametrize("axis,step_deg", [(0, 10.0), (0, -10.0), (1, 10.0), (1, -10.0)])
def test_ten_degree_tilt_step_is_fast_and_barely_overshoots(axis, step_deg):
    response = step_response(axis, step_deg)
    assert rise_time_90_s(response, 10.0) <= 0.15
    assert max(response) <= 11.0  # ≤ 10 % overshoot
    assert response[-1] == pytest.approx(10.0, abs=0.1)


def test_yaw_step_settles_without_large_overshoot():
    response = step_response(2, 45.0, duration_s=3.0)
    assert rise_time_90_s(response, 45.0) < 1.0
    assert max(response) <= 45.0 * 1.1
    assert response[-1] == pytest.approx(45.0, abs=1.0)


def test_roll_step_leaves_pitch_and_yaw_alone():
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -100.0))
    plant.command_attitude(quat_from_euler(math.radians(20), 0, 0), HOVER)
    for t in plant.advance(1.0):
        _, pitch, yaw = t.euler_rad
        assert abs(pitch) < 1e-6 and abs(yaw) < 1e-6


def test_rate_setpoint_signs_and_limits():
    level = (1.0, 0.0, 0.0, 0.0)
    p = VEHICLE.attitude_control
    limits = tuple(math.radians(r) for r in p.rate_max_degps)
    roll = attitude_rate_setpoint(level, quat_from_euler(0.05, 0.0, 0.0), p.attitude_p_per_s,
                                  p.yaw_weight, limits)
    assert roll[0] == pytest.approx(p.attitude_p_per_s[0] * 0.05, rel=0.01)
    assert abs(roll[1]) < 1e-9 and abs(roll[2]) < 1e-9
    pitch = attitude_rate_setpoint(level, quat_from_euler(0.0, -0.05, 0.0), p.attitude_p_per_s,
                                   p.yaw_weight, limits)
    assert pitch[1] == pytest.approx(-p.attitude_p_per_s[1] * 0.05, rel=0.01)
    large = attitude_rate_setpoint(level, quat_from_euler(1.5, 0.0, 0.0), p.attitude_p_per_s,
                                   p.yaw_weight, limits)
    assert large[0] == pytest.approx(limits[0])
    yaw = attitude_rate_setpoint(level, quat_from_euler(0, 0, 0.1), p.attitude_p_per_s,
                                 p.yaw_weight, limits)
    assert yaw[2] > 0 and abs(yaw[0]) < 1e-9 and abs(yaw[1]) < 1e-9


def test_mixer_reproduces_thrust_and_torques_when_unsaturated():
    torque = (0.2, -0.15, 0.03)
    rotors = mix_quad_x(VEHICLE, 10.0, torque)
    thrust, mx, my, mz = rotor_wrench(VEHICLE, rotors)
    assert (thrust, mx, my, mz) == pytest.approx((10.0, *torque), abs=1e-12)


def test_mixer_saturates_each_rotor_and_keeps_roll_over_yaw():
    t_max = VEHICLE.rotor_thrust_max_n
    rotors = mix_quad_x(VEHICLE, 19.0, (1.0, 0.0, 0.1))
    assert all(0.0 <= f <= t_max for f in rotors)
    thrust, mx, my, mz = rotor_wrench(VEHICLE, rotors)
    assert mx == pytest.approx(1.0)  # roll kept (thrust was lowered for it)
    assert thrust < 19.0
    assert mz < 0.1  # yaw gave way
    # Zero collective: no torque can be made without thrust, nothing negative
    assert mix_quad_x(VEHICLE, 0.0, (0.5, 0.5, 0.05)) == (0.0, 0.0, 0.0, 0.0)
    # A huge roll demand is scaled, never exceeding the limits
    rotors = mix_quad_x(VEHICLE, 10.0, (50.0, 0.0, 0.0))
    assert all(0.0 <= f <= t_max for f in rotors)
    assert rotor_wrench(VEHICLE, rotors)[1] > 0


def test_yaw_rate_feedforward_leads_the_yaw_setpoint():
    """As PX4: the feed-forward adds to the P law, so against a fixed yaw setpoint the vehicle
    settles ahead of it by ff / gain."""
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -100.0))
    plant.command_attitude((1, 0, 0, 0), HOVER, yaw_rate_radps=0.5)
    truth = plant.advance(4.0)
    assert truth[100].rates_frd_radps[2] > 0.1
    expected = 0.5 / VEHICLE.attitude_control.attitude_p_per_s[2]
    assert truth[-1].euler_rad[2] == pytest.approx(expected, rel=0.1)
