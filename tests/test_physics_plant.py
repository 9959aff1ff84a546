"""The Plant facade: modes, setpoint validation, ground truth, configuration errors."""

import dataclasses
import math
import tomllib

import numpy as np
import pytest

from sitl_plant.plant import Plant
from sitl_plant.rotation import quat_from_euler
from sitl_plant.scenario import Scenario, load_scenario
from sitl_plant.vehicle import (AttitudeControlParams, ConfigError, VehicleParams, load_vehicle,
                                vehicle_from_dict)

VEHICLE = load_vehicle()
HOVER = VEHICLE.hover_thrust_norm


def test_bundled_vehicle_is_px4_sih_quadx():
    v = VEHICLE
    assert (v.mass_kg, v.inertia_kgm2, v.rotor_thrust_max_n, v.rotor_torque_max_nm) == \
        (1.0, (0.025, 0.025, 0.030), 5.0, 0.1)
    assert (v.arm_roll_m, v.arm_pitch_m, v.drag_linear_n_per_mps, v.drag_rotational_nm_per_radps,
            v.motor_time_constant_s) == (0.2, 0.2, 1.0, 0.025, 0.05)
    assert v == VehicleParams()  # the TOML and the dataclass defaults agree


def test_starts_on_the_ground_with_rotors_off():
    plant = Plant(VEHICLE, Scenario("calm"))
    assert plant.landed and plant.mode == "off" and plant.time_s == 0.0
    s = plant.state
    np.testing.assert_array_equal(s.pos_ned_m, (0, 0, 0))
    np.testing.assert_array_equal(s.q_ned_frd, (1, 0, 0, 0))
    assert s.rotor_thrust_n.shape == (4,)
    truth = plant.advance(1.0)
    assert len(truth) == 500 and all(t.landed for t in truth)
    assert truth[-1].t_s == pytest.approx(1.0)


def test_advance_is_idempotent_for_past_times_and_steps_exactly():
    plant = Plant(VEHICLE, Scenario("calm"))
    assert len(plant.advance(0.0101)) == 6  # 0.012 >= 0.0101
    assert plant.advance(0.005) == []
    assert plant.time_s == pytest.approx(0.012)


def test_takeoff_hold_and_land():
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.command_takeoff(2.0)
    truth = plant.advance(6.0)
    climb = max(-t.vel_ned_mps[2] for t in truth)
    assert climb == pytest.approx(VEHICLE.position_control.takeoff_speed_mps, rel=0.1)
    assert truth[-1].pos_ned_m[2] == pytest.approx(-2.0, abs=0.05)
    assert not plant.landed

    plant.command_position((1.0, -1.0, -3.0), math.radians(90))
    truth = plant.advance(plant.time_s + 15.0)
    np.testing.assert_allclose(truth[-1].pos_ned_m, (1.0, -1.0, -3.0), atol=0.06)
    assert math.degrees(truth[-1].euler_rad[2]) == pytest.approx(90, abs=1)

    plant.command_land()
    truth = plant.advance(plant.time_s + 8.0)
    descent = [t.vel_ned_mps[2] for t in truth if not t.landed]
    assert max(descent) == pytest.approx(VEHICLE.position_control.land_speed_mps, rel=0.1)
    assert plant.landed and truth[-1].pos_ned_m[2] == 0.0
    assert max(truth[-1].rotor_thrust_n) < 0.05  # spun down after touchdown
    assert abs(truth[-1].pos_ned_m[0] - 1.0) < 0.1


def test_hold_position_in_wind_rejects_it():
    plant = Plant(VEHICLE, load_scenario("breeze"))
    plant.place((0, 0, -5.0))
    plant.hold_position()
    truth = plant.advance(30.0)
    np.testing.assert_allclose(truth[-1].pos_ned_m, (0, 0, -5.0), atol=0.05)
    roll = truth[-1].euler_rad[0]
    assert roll < 0  # leans left, into the wind from the west (air moving east)


def test_motors_off_spins_down_and_falls():
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -20.0))
    plant.command_motors_off()
    truth = plant.advance(0.25)
    assert max(truth[-1].rotor_thrust_n) < 0.01 * 2.45
    assert truth[-1].vel_ned_mps[2] > 0


@pytest.mark.parametrize("q,thrust", [
    ((math.nan, 0, 0, 0), 0.5), ((1, 0, 0, 0), math.nan), ((1, 0, 0, 0), math.inf),
    ((2, 0, 0, 0), 0.5), ((1, 0, 0, 0), 1.01), ((1, 0, 0, 0), -0.1), ((1, 0, 0), 0.5),
    (None, 0.5), ((0, 0, 0, 0), 0.5),
])
def test_bad_attitude_setpoints_are_rejected_and_never_integrated(q, thrust):
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -10.0))
    good = quat_from_euler(0.1, 0, 0)
    plant.command_attitude(good, HOVER)
    with pytest.raises(ValueError):
        plant.command_attitude(q, thrust)
    q_sp, thrust_sp = plant.attitude_target
    np.testing.assert_allclose(q_sp, good)
    assert thrust_sp == HOVER
    for t in plant.advance(0.5):
        assert all(math.isfinite(c) for c in (*t.pos_ned_m, *t.q_ned_frd))


def test_bad_commands_raise():
    plant = Plant(VEHICLE, Scenario("calm"))
    with pytest.raises(ValueError):
        plant.command_position((0, math.nan, 0), 0.0)
    with pytest.raises(ValueError):
        plant.command_takeoff(-1.0)
    with pytest.raises(ValueError):
        plant.command_attitude((1, 0, 0, 0), 0.5, yaw_rate_radps=math.inf)
    with pytest.raises(ValueError):
        plant.advance(math.nan)
    with pytest.raises(ValueError):
        Plant(VEHICLE, Scenario("calm"), physics_rate_hz=0.0)
    with pytest.raises(ValueError, match="physics_rate_hz"):
        Plant(VEHICLE, Scenario("calm"), physics_rate_hz=50.0)


def test_ground_truth_records_setpoint_wind_and_rotors():
    plant = Plant(VEHICLE, load_scenario("paper-constant"))
    plant.place((0, 0, -5.0))
    q = quat_from_euler(0.05, -0.02, 0.3)
    plant.command_attitude(q, 0.52)
    truth = plant.advance(0.1)
    last = truth[-1]
    np.testing.assert_allclose(last.sp_q_ned_frd, q)
    assert last.sp_thrust_norm == 0.52
    np.testing.assert_allclose(last.wind_force_ned_n, (0.1, 0.1, -0.1))
    np.testing.assert_allclose(last.sp_euler_rad, (0.05, -0.02, 0.3), atol=1e-12)
    s = last.state
    np.testing.assert_array_equal(s.pos_ned_m, last.pos_ned_m)
    np.testing.assert_array_equal(s.rotor_thrust_n, last.rotor_thrust_n)
    force, air = plant.wind_now
    np.testing.assert_allclose(force, (0.1, 0.1, -0.1))
    np.testing.assert_allclose(air, (0, 0, 0))
    assert plant.state.acc_ned_mps2.shape == (3,)


def test_a_run_is_reproducible_from_its_seed():
    def run(seed):
        plant = Plant(VEHICLE, load_scenario("dryden-moderate"), seed=seed)
        plant.command_takeoff(3.0)
        return [t.pos_ned_m for t in plant.advance(4.0)]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_set_scenario_changes_the_wind_at_once_and_restarts_its_clock():
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -5.0))
    plant.command_attitude((1, 0, 0, 0), HOVER)
    plant.advance(10.0)
    plant.set_scenario(load_scenario("paper-gust"))
    truth = plant.advance(plant.time_s + 3.5)
    on = [t.t_s - 10.0 for t in truth if t.wind_force_ned_n != (0.0, 0.0, 0.0)]
    assert on[0] == pytest.approx(2.502) and on[-1] == pytest.approx(3.0)
    assert truth[0].wind_force_ned_n == (0.0, 0.0, 0.0)


def test_bad_vehicle_parameters_name_the_field():
    with pytest.raises(ConfigError, match="mass_kg"):
        dataclasses.replace(VEHICLE, mass_kg=-1.0)
    with pytest.raises(ConfigError, match="mc_rollrate_p"):
        AttitudeControlParams(mc_rollrate_p=math.nan)
    with pytest.raises(ConfigError, match=r"attitude_control\.mc_rollrate_d"):
        vehicle_from_dict({"attitude_control": {"mc_rollrate_d": float("nan")}})
    with pytest.raises(ConfigError, match=r"attitude_control\.rate_p_per_s: unknown field"):
        vehicle_from_dict({"attitude_control": {"rate_p_per_s": [1.0, 1.0, 1.0]}})
    with pytest.raises(ConfigError, match="wingspan_m: unknown field"):
        vehicle_from_dict({"wingspan_m": 1.0})
    with pytest.raises(ConfigError, match="inertia_kgm2"):
        vehicle_from_dict({"inertia_kgm2": [0.1, 0.1]})
    with pytest.raises(ConfigError, match="rotor_thrust_max_n"):
        vehicle_from_dict({"rotor_thrust_max_n": 2.0})  # cannot hover


def test_load_vehicle_from_a_file_and_its_errors(tmp_path):
    path = tmp_path / "heavy.toml"
    path.write_text('name = "heavy"\nmass_kg = 1.5\n')
    heavy = load_vehicle(str(path))
    assert heavy.mass_kg == 1.5 and heavy.hover_thrust_norm == pytest.approx(1.5 * 9.80665 / 20)
    path.write_text("mass_kg = -2\n")
    with pytest.raises(ConfigError, match="heavy.toml: mass_kg"):
        load_vehicle(str(path))
    path.write_text("mass_kg = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_vehicle(str(path))
    with pytest.raises(ConfigError, match="cannot read"):
        load_vehicle(str(tmp_path / "missing.toml"))


def test_vehicle_toml_documents_every_field():
    from importlib import resources
    text = resources.files("sitl_plant").joinpath("vehicles/quadx.toml").read_text()
    table = tomllib.loads(text)
    top = {f.name for f in dataclasses.fields(VehicleParams)}
    assert set(table) == top


def test_dryden_as_force_is_the_drag_force_of_the_same_air_at_rest():
    model = load_scenario("dryden-light").wind[0].model
    from sitl_plant.wind import WindComponent
    as_air = Plant(VEHICLE, Scenario("v", wind=(WindComponent(model, "velocity"),)), seed=4)
    as_force = Plant(VEHICLE, Scenario("f", wind=(WindComponent(model, "force"),)), seed=4)
    for plant in (as_air, as_force):
        plant.place((0, 0, -5.0))
        plant.hold_position()
    air = as_air.advance(1.0)
    force = as_force.advance(1.0)
    k = VEHICLE.drag_linear_n_per_mps
    for a, f in zip(air[::50], force[::50]):
        np.testing.assert_allclose(np.multiply(k, a.wind_velocity_ned_mps), f.wind_force_ned_n)
        assert f.wind_velocity_ned_mps == (0.0, 0.0, 0.0)
        # the air's whole force is its drag change, k·w for linear drag at any vehicle velocity
        np.testing.assert_allclose(a.wind_force_ned_n, np.multiply(k, a.wind_velocity_ned_mps))
    east = np.mean([a.wind_velocity_ned_mps[1] for a in air])
    assert 1.0 < east < 3.5  # wind from the west, about 2.1 m/s mean at 10 ft


def test_setpoints_accept_numpy_scalars_and_arrays():
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -10.0))
    plant.command_attitude(np.array([1, 0, 0, 0], dtype=np.float32), np.float32(HOVER))
    assert plant.attitude_target[1] == pytest.approx(HOVER, rel=1e-6)
    plant.command_position(np.array([0.0, 0.0, -10.0]), np.float64(0.0))
    assert plant.mode == "position"
    with pytest.raises(ValueError):
        plant.place((0, 0, -10.0), q_ned_frd=(0, 0, 0, 0))
    assert plant.state.pos_ned_m[2] == -10.0  # a rejected place changes nothing


def test_euler_attitude_command_matches_the_quaternion_one():
    a, b = Plant(VEHICLE, Scenario("calm")), Plant(VEHICLE, Scenario("calm"))
    for plant in (a, b):
        plant.place((0, 0, -10.0))
    a.command_attitude_euler(0.1, -0.05, 0.4, 0.55)
    b.command_attitude(quat_from_euler(0.1, -0.05, 0.4), 0.55)
    assert a.advance(0.5)[-1] == b.advance(0.5)[-1]
    with pytest.raises(ValueError):
        a.command_attitude_euler(math.nan, 0.0, 0.0, 0.5)


def test_position_hold_survives_the_strongest_bundled_turbulence():
    plant = Plant(VEHICLE, load_scenario("dryden-moderate"), seed=1)
    plant.place((0, 0, -5.0))
    plant.hold_position()
    truth = plant.advance(30.0)
    error = [math.dist(t.pos_ned_m, (0, 0, -5.0)) for t in truth]
    tilt = [math.degrees(math.acos(1 - 2 * (t.q_ned_frd[1] ** 2 + t.q_ned_frd[2] ** 2)))
            for t in truth]
    assert max(error) < 2.5 and np.mean(error[5000:]) < 1.0
    assert max(tilt) <= VEHICLE.position_control.tilt_max_deg + 2.0
    assert not any(t.landed for t in truth)


def test_ground_truth_force_of_a_velocity_wind_is_its_drag_change():
    """A breeze acts through drag; the ground truth reports the force it exerts (k_v·w at rest)."""
    plant = Plant(VEHICLE, load_scenario("breeze"))
    plant.place((0, 0, -5.0))
    plant.command_attitude((1.0, 0.0, 0.0, 0.0), VEHICLE.hover_thrust_norm)
    last = plant.advance(0.01)[-1]
    air = np.array(last.wind_velocity_ned_mps)
    assert np.linalg.norm(air) == pytest.approx(3.0, rel=1e-6)
    k = VEHICLE.drag_linear_n_per_mps + VEHICLE.drag_quadratic_n_per_mps2 * 3.0
    # the vehicle barely moved in 10 ms: the wind's force is the drag of the air on it at rest
    np.testing.assert_allclose(last.wind_force_ned_n, k * air, atol=0.05)
    force_now, _ = plant.wind_now
    np.testing.assert_allclose(force_now, last.wind_force_ned_n)
