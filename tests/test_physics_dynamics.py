"""Rigid-body physics of the plant against closed-form answers (no wind models beyond constants)."""

import math

import numpy as np
import pytest

from sitl_plant.plant import Plant
from sitl_plant.rotation import euler_from_quat, quat_from_euler
from sitl_plant.scenario import Scenario
from sitl_plant.vehicle import load_vehicle
from sitl_plant.wind import ConstantWind, WindComponent

VEHICLE = load_vehicle()
G = VEHICLE.gravity_mps2
CALM = Scenario("calm")


def airborne(scenario=CALM, altitude_m=50.0, **kwargs) -> Plant:
    plant = Plant(VEHICLE, scenario, **kwargs)
    plant.place((0.0, 0.0, -altitude_m))
    return plant


def test_hover_thrust_is_weight_over_max_thrust():
    assert VEHICLE.hover_thrust_norm == pytest.approx(1.0 * G / 20.0)
    assert 0.48 < VEHICLE.hover_thrust_norm < 0.5


def test_hover_stays_within_a_millimetre_for_ten_seconds():
    plant = airborne(altitude_m=10.0)
    plant.command_attitude((1, 0, 0, 0), VEHICLE.hover_thrust_norm)
    truth = plant.advance(10.0)
    assert len(truth) == 5000 and plant.time_s == pytest.approx(10.0)
    drift = max(np.linalg.norm(np.subtract(t.pos_ned_m, (0, 0, -10.0))) for t in truth)
    assert drift < 1e-3
    assert not plant.landed


def test_free_fall_reaches_the_analytic_terminal_velocity():
    plant = airborne(altitude_m=2000.0)
    plant.command_attitude((1, 0, 0, 0), 0.0)
    truth = plant.advance(12.0)
    k, m = VEHICLE.drag_linear_n_per_mps, VEHICLE.mass_kg
    terminal = m * G / k
    for t in truth[::500]:
        # rotors spin down from hover with their lag, so compare once they are nearly stopped
        if t.t_s >= 2.0:
            assert max(t.rotor_thrust_n) < 0.01 * VEHICLE.rotor_thrust_max_n
    assert truth[-1].vel_ned_mps[2] == pytest.approx(terminal, rel=0.01)
    assert abs(truth[-1].vel_ned_mps[0]) < 1e-9 and abs(truth[-1].vel_ned_mps[1]) < 1e-9


def test_free_fall_follows_the_exponential_approach():
    """Motors already stopped: v(t) = (m g / k)(1 − e^{−k t / m}) exactly (RK4 to 1e-6)."""
    plant = airborne(altitude_m=2000.0)
    plant.place((0, 0, -2000.0), rotor_thrust_n=(0, 0, 0, 0))
    plant.command_attitude((1, 0, 0, 0), 0.0)
    truth = plant.advance(3.0)
    tau = VEHICLE.mass_kg / VEHICLE.drag_linear_n_per_mps
    for t in truth[::100]:
        expected = G * tau * (1 - math.exp(-t.t_s / tau))
        assert t.vel_ned_mps[2] == pytest.approx(expected, abs=1e-6)


def test_constant_wind_force_gives_acceleration_force_over_mass():
    force = (0.3, -0.2, 0.1)
    scenario = Scenario("f", wind=(WindComponent(ConstantWind(force), "force"),))
    plant = airborne(scenario)
    plant.command_attitude((1, 0, 0, 0), VEHICLE.hover_thrust_norm)
    truth = plant.advance(0.01)
    # Velocity is still tiny, so drag is negligible: a = F / m.
    np.testing.assert_allclose(truth[0].acc_ned_mps2, np.array(force) / VEHICLE.mass_kg, rtol=2e-3)
    np.testing.assert_allclose(truth[0].wind_force_ned_n, force)


def test_constant_wind_velocity_gives_the_drag_force_and_steady_drift():
    air = (3.0, 0.0, 0.0)
    scenario = Scenario("v", wind=(WindComponent(ConstantWind(air), "velocity"),))
    plant = airborne(scenario)
    plant.command_attitude((1, 0, 0, 0), VEHICLE.hover_thrust_norm)
    first = plant.advance(0.002)[0]
    k = VEHICLE.drag_linear_n_per_mps
    assert first.acc_ned_mps2[0] == pytest.approx(k * 3.0 / VEHICLE.mass_kg, rel=2e-3)
    np.testing.assert_allclose(first.wind_velocity_ned_mps, air)
    truth = plant.advance(15.0)
    # Level attitude, hover thrust: the vehicle ends up drifting with the air.
    assert truth[-1].vel_ned_mps[0] == pytest.approx(3.0, rel=1e-3)


def test_quadratic_drag_adds_k_times_speed_squared():
    import dataclasses
    vehicle = dataclasses.replace(VEHICLE, drag_quadratic_n_per_mps2=0.2)
    scenario = Scenario("v", wind=(WindComponent(ConstantWind((0.0, 4.0, 0.0)), "velocity"),))
    plant = Plant(vehicle, scenario)
    plant.place((0, 0, -50.0))
    plant.command_attitude((1, 0, 0, 0), vehicle.hover_thrust_norm)
    first = plant.advance(0.002)[0]
    assert first.acc_ned_mps2[1] == pytest.approx((1.0 * 4 + 0.2 * 16) / 1.0, rel=3e-3)


def test_force_and_velocity_modes_agree_for_a_vehicle_at_rest_in_the_air():
    """3 m/s of air on a still vehicle (k = 1 N/(m/s)) is the same push as a 3 N force."""
    as_force = airborne(Scenario("f", wind=(WindComponent(ConstantWind((2.0, 3.0, 0.0)), "force"),)))
    as_air = airborne(Scenario("v", wind=(WindComponent(ConstantWind((2.0, 3.0, 0.0)),
                                                        "velocity"),)))
    for plant in (as_force, as_air):
        plant.command_attitude((1, 0, 0, 0), VEHICLE.hover_thrust_norm)
    a = as_force.advance(0.002)[0].acc_ned_mps2
    b = as_air.advance(0.002)[0].acc_ned_mps2
    np.testing.assert_allclose(a, b, rtol=2e-3)
    # Once moving they differ: the force keeps pushing, the air stops pushing at its own speed.
    a = as_force.advance(10.0)[-1].vel_ned_mps
    b = as_air.advance(10.0)[-1].vel_ned_mps
    np.testing.assert_allclose(b, (2.0, 3.0, 0.0), atol=1e-3)
    np.testing.assert_allclose(a, (2.0, 3.0, 0.0), atol=1e-3)  # terminal: F/k = 2, 3 m/s


def test_nose_down_pitch_accelerates_north_and_right_roll_accelerates_east():
    tilt = math.radians(10)
    extra = VEHICLE.hover_thrust_norm / math.cos(tilt)
    for euler, axis in (((0, -tilt, 0), 0), ((tilt, 0, 0), 1), ((0, -tilt, math.pi / 2), 1),
                        ((0, tilt, 0), 0)):
        plant = airborne()
        q = quat_from_euler(*euler)
        plant.place((0, 0, -50.0), q_ned_frd=q)
        plant.command_attitude(q, extra)
        acc = plant.advance(0.01)[-1].acc_ned_mps2
        expected = G * math.tan(tilt)
        sign = -1 if euler[1] > 0 else 1
        assert acc[axis] == pytest.approx(sign * expected, rel=0.05), euler
        assert abs(acc[1 - axis]) < 0.02 * expected, euler


def test_positive_yaw_rate_turns_the_nose_from_north_to_east():
    plant = airborne()
    plant.command_attitude(quat_from_euler(0, 0, math.radians(30)), VEHICLE.hover_thrust_norm)
    truth = plant.advance(3.0)
    assert truth[50].rates_frd_radps[2] > 0
    assert math.degrees(truth[-1].euler_rad[2]) == pytest.approx(30.0, abs=0.5)


def test_quaternion_stays_unit_under_fast_rotation():
    plant = airborne()
    plant.place((0, 0, -50.0), rates_frd_radps=(3.0, -2.0, 4.0))
    plant.command_motors_off()
    for t in plant.advance(2.0):
        assert sum(c * c for c in t.q_ned_frd) == pytest.approx(1.0, abs=1e-12)


def test_torque_free_spin_conserves_angular_momentum():
    """With no drag and no motors, Euler's equations conserve |J ω| (checks the gyroscopic term)."""
    import dataclasses
    vehicle = dataclasses.replace(VEHICLE, drag_rotational_nm_per_radps=0.0,
                                  drag_linear_n_per_mps=0.0, inertia_kgm2=(0.02, 0.03, 0.05))
    plant = Plant(vehicle, CALM)
    plant.place((0, 0, -1e4), rates_frd_radps=(1.0, 0.2, 0.5), rotor_thrust_n=(0, 0, 0, 0))
    plant.command_motors_off()
    j = np.array(vehicle.inertia_kgm2)
    h0 = np.linalg.norm(j * plant.state.rates_frd_radps)
    truth = plant.advance(5.0)
    rates = np.array(truth[-1].rates_frd_radps)
    assert not np.allclose(rates, (1.0, 0.2, 0.5), atol=0.05)  # it really precessed
    assert np.linalg.norm(j * rates) == pytest.approx(h0, rel=1e-6)


def test_motor_lag_is_first_order_with_the_vehicle_time_constant():
    plant = airborne()
    plant.place((0, 0, -50.0), rotor_thrust_n=(0, 0, 0, 0))
    plant.command_attitude((1, 0, 0, 0), 0.8)
    tau = VEHICLE.motor_time_constant_s
    truth = plant.advance(tau)
    target = 0.8 * VEHICLE.rotor_thrust_max_n
    for f in truth[-1].rotor_thrust_n:
        assert f == pytest.approx(target * (1 - math.exp(-1)), rel=0.02)


def test_zero_thrust_lands_on_the_ground_and_rests_not_below():
    plant = airborne(altitude_m=3.0)
    plant.command_attitude((1, 0, 0, 0), 0.0)
    truth = plant.advance(4.0)
    assert min(-t.pos_ned_m[2] for t in truth) >= 0.0
    assert plant.landed and truth[-1].landed
    last = truth[-1]
    assert last.pos_ned_m[2] == 0.0 and last.vel_ned_mps == (0.0, 0.0, 0.0)
    assert abs(euler_from_quat(last.q_ned_frd)[0]) < 1e-12


def test_ground_level_is_respected():
    plant = Plant(VEHICLE, CALM, ground_level_m=12.0)
    assert plant.state.pos_ned_m[2] == -12.0 and plant.landed
    plant.command_attitude((1, 0, 0, 0), 0.3)
    truth = plant.advance(2.0)
    assert all(t.pos_ned_m[2] == -12.0 and t.landed for t in truth)


def test_takes_off_from_rest_when_thrust_exceeds_weight():
    plant = Plant(VEHICLE, CALM)
    assert plant.landed
    plant.command_attitude((1, 0, 0, 0), 0.3)  # below hover: stays put
    assert all(t.landed for t in plant.advance(1.0))
    plant.command_attitude((1, 0, 0, 0), 0.6)
    truth = plant.advance(3.0)
    assert not plant.landed
    assert truth[-1].pos_ned_m[2] < -1.0 and truth[-1].vel_ned_mps[2] < 0


def test_rotational_drag_slows_a_free_spin():
    plant = airborne()
    plant.place((0, 0, -1e4), rates_frd_radps=(0.0, 0.0, 2.0), rotor_thrust_n=(0, 0, 0, 0))
    plant.command_motors_off()
    truth = plant.advance(1.0)
    tau = VEHICLE.inertia_kgm2[2] / VEHICLE.drag_rotational_nm_per_radps
    assert truth[-1].rates_frd_radps[2] == pytest.approx(2.0 * math.exp(-1.0 / tau), rel=1e-6)
