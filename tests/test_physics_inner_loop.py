"""PX4's inner loop in the plant: filters, allocation and control law against hand-derived answers;
signs and cross-coupling; live gain changes."""

import math
from dataclasses import replace

import pytest

from sitl_plant.allocation import allocate, allocated_torque
from sitl_plant.dynamics import rotor_wrench
from sitl_plant.filters import AlphaFilter, LowPass2p
from sitl_plant.inner_loop import INNER_LOOP_RATE_HZ, AttitudeController, attitude_rate_setpoint
from sitl_plant.plant import Plant
from sitl_plant.rotation import quat_from_euler
from sitl_plant.scenario import Scenario
from sitl_plant.vehicle import AttitudeControlParams, ConfigError, load_vehicle

VEHICLE = load_vehicle()
HOVER = VEHICLE.hover_thrust_norm
DT = 1.0 / INNER_LOOP_RATE_HZ


def step_response(axis: int, step_deg: float, duration_s: float = 1.5, vehicle=VEHICLE):
    """Euler angle ``axis`` (deg, sign-normalised) after a step from level hover."""
    plant = Plant(vehicle, Scenario("calm"))
    plant.place((0, 0, -100.0))
    plant.command_attitude((1, 0, 0, 0), HOVER)
    plant.advance(0.5)
    euler = [0.0, 0.0, 0.0]
    euler[axis] = math.radians(step_deg)
    plant.command_attitude(quat_from_euler(*euler), HOVER)
    truth = plant.advance(plant.time_s + duration_s)
    return [math.degrees(t.euler_rad[axis]) * math.copysign(1, step_deg) for t in truth]


def time_to(response, level: float, dt_s: float = 0.002) -> float:
    return (next(i for i, v in enumerate(response) if v >= level) + 1) * dt_s


# --- filters ----------------------------------------------------------------------------------

def test_butterworth_has_unit_dc_gain_and_minus_3_db_at_its_cutoff():
    for freq, gain in ((0.0, 1.0), (40.0, 1 / math.sqrt(2))):
        f = LowPass2p(250.0, 40.0)
        f.reset(0.0)
        out = [f.apply(math.cos(2 * math.pi * freq * k / 250.0)) for k in range(5000)]
        assert max(abs(v) for v in out[2500:]) == pytest.approx(gain, rel=2e-3)


def test_butterworth_coefficients_are_pxs_at_250_hz_and_40_hz():
    f = LowPass2p(250.0, 40.0)
    assert (f.b0, f.a1, f.a2) == pytest.approx((0.145324, -0.671029, 0.252325), abs=1e-6)


def test_filters_pass_through_when_switched_off():
    assert LowPass2p(250.0, 0.0).apply(3.0) == 3.0 and LowPass2p(250.0, 200.0).apply(3.0) == 3.0
    assert AlphaFilter(DT, 0.0).apply(3.0) == 3.0


def test_alpha_filter_step_follows_its_closed_form():
    f = AlphaFilter(DT, 20.0)
    alpha = DT / (DT + 1 / (2 * math.pi * 20.0))
    assert [f.apply(1.0) for _ in range(5)][-1] == pytest.approx(1 - (1 - alpha) ** 5)


# --- allocation -------------------------------------------------------------------------------

def test_allocation_reproduces_thrust_and_torques_when_unsaturated():
    motors = allocate(0.5, (0.1, -0.08, 0.02))
    assert sum(motors) / 4 == pytest.approx(0.5)
    assert allocated_torque(motors) == pytest.approx((0.1, -0.08, 0.02))
    # normalised torque 1 is full differential thrust: 4·T_max·L/√2 about roll (SIH's 2.83 N m)
    thrust, mx, my, mz = rotor_wrench(VEHICLE, tuple(m * VEHICLE.rotor_thrust_max_n
                                                     for m in allocate(0.5, (0.1, 0.0, 0.0))))
    assert mx == pytest.approx(0.1 * 4 * 5.0 * 0.2 / math.sqrt(2), rel=1e-2)


def test_allocation_lowers_thrust_for_roll_by_hand():
    # u = 0.95 ± 0.2/√2: two motors at 1.0914; thrust is lowered by 0.0914, roll kept
    motors = allocate(0.95, (0.2, 0.0, 0.0))
    h = 0.2 / math.sqrt(2)
    assert motors == pytest.approx((0.95 - h - (0.95 + h - 1), 1.0, 1.0, 0.95 - h - (0.95 + h - 1)))


def test_allocation_gives_up_yaw_before_roll_and_never_adds_thrust():
    motors = allocate(0.9, (0.2, 0.0, 0.3))
    roll, _, yaw = allocated_torque(motors)
    assert roll == pytest.approx(0.2) and yaw < 0.3
    assert all(0.0 <= m <= 1.0 for m in motors)
    assert allocate(0.0, (0.5, 0.5, 0.05)) == (0.0, 0.0, 0.0, 0.0)   # no thrust, no torque


# --- control law ------------------------------------------------------------------------------

def test_rate_setpoint_signs_and_limits():
    level = (1.0, 0.0, 0.0, 0.0)
    p = VEHICLE.attitude_control
    gains, limits = p.attitude_p_per_s, p.rate_max_radps
    roll = attitude_rate_setpoint(level, quat_from_euler(0.05, 0.0, 0.0), gains,
                                  p.mc_yaw_weight, limits)
    # PX4's error is 2 sin(α/2): 4.0 · 2 sin(0.025) for a 0.05 rad roll error
    assert roll[0] == pytest.approx(4.0 * 2 * math.sin(0.025), rel=1e-9)
    assert abs(roll[1]) < 1e-9 and abs(roll[2]) < 1e-9
    pitch = attitude_rate_setpoint(level, quat_from_euler(0.0, -0.05, 0.0), gains,
                                   p.mc_yaw_weight, limits)
    assert pitch[1] == pytest.approx(-4.0 * 2 * math.sin(0.025), rel=1e-9)
    large = attitude_rate_setpoint(level, quat_from_euler(1.5, 0.0, 0.0), gains,
                                   p.mc_yaw_weight, limits)
    assert large[0] == pytest.approx(math.radians(220.0))
    yaw = attitude_rate_setpoint(level, quat_from_euler(0, 0, 0.1), gains, p.mc_yaw_weight,
                                 limits)
    assert yaw[2] == pytest.approx(2.8 / 0.4 * 2 * math.sin(0.4 * 0.05), rel=1e-9)


def test_rate_controller_first_tick_is_k_times_p_times_the_error():
    """Tick 1 makes the rate setpoint (the rate loop runs one tick behind); tick 2 applies
    torque = K·P·e (no integral yet, no D at constant rate) through the allocation."""
    params = replace(VEHICLE.attitude_control, mc_rollrate_k=2.0)
    ctl = AttitudeController(params, DT)
    q_sp = quat_from_euler(0.1, 0.0, 0.0)
    level = (1.0, 0.0, 0.0, 0.0)
    first = ctl.update(level, (0.0, 0.0, 0.0), q_sp, 0.5, 0.0)
    assert allocated_torque(first) == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
    rate_sp = ctl.rate_setpoint_radps[0]
    second = ctl.update(level, (0.0, 0.0, 0.0), q_sp, 0.5, 0.0)
    assert allocated_torque(second)[0] == pytest.approx(2.0 * 0.15 * rate_sp, abs=1e-3)


def test_integrator_holds_on_the_ground_and_stays_within_its_limit():
    ctl = AttitudeController(VEHICLE.attitude_control, DT)
    level, q_sp = (1.0, 0.0, 0.0, 0.0), quat_from_euler(0.5, 0.0, 0.0)
    for _ in range(500):
        ctl.update(level, (0.0, 0.0, 0.0), q_sp, 0.5, 0.0, integrate=False)
    assert ctl._integral == [0.0, 0.0, 0.0]
    for _ in range(5000):
        ctl.update(level, (0.0, 0.0, 0.0), q_sp, 0.5, 0.0)
    assert 0.0 < ctl._integral[0] <= 0.3 + 1e-12


# --- closed loop on the plant -----------------------------------------------------------------

@pytest.mark.parametrize("axis,step_deg", [(0, 10.0), (0, -10.0), (1, 10.0), (1, -10.0)])
def test_ten_degree_tilt_step_is_as_slow_as_px4s(axis, step_deg):
    response = step_response(axis, step_deg)
    assert 0.22 <= time_to(response, 6.3) <= 0.30   # PX4 SITL: 263 ms
    assert 0.35 <= time_to(response, 9.0) <= 0.48   # PX4 SITL: 416 ms
    assert max(response) <= 10.2
    assert response[-1] == pytest.approx(10.0, abs=0.1)


def test_a_slower_attitude_gain_slows_the_step():
    slow = replace(VEHICLE, attitude_control=replace(VEHICLE.attitude_control,
                                                     mc_roll_p=2.0))
    assert time_to(step_response(0, 10.0, vehicle=slow), 6.3) > \
        1.5 * time_to(step_response(0, 10.0), 6.3)


def test_yaw_step_settles():
    """PX4's yaw loop is slow and underdamped (rate P 0.2 through a 2 Hz torque filter against
    an attitude P of 2.8/s): a 45° step overshoots, then settles."""
    response = step_response(2, 45.0, duration_s=5.0)
    assert time_to(response, 0.9 * 45.0) < 1.5
    assert max(response) <= 45.0 * 1.35
    assert response[-1] == pytest.approx(45.0, abs=1.0)


def test_roll_step_leaves_pitch_and_yaw_alone():
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -100.0))
    plant.command_attitude(quat_from_euler(math.radians(20), 0, 0), HOVER)
    for t in plant.advance(1.0):
        _, pitch, yaw = t.euler_rad
        assert abs(pitch) < math.radians(0.1) and abs(yaw) < math.radians(0.1)


def test_yaw_rate_feedforward_leads_the_yaw_setpoint():
    """As PX4: the feed-forward adds to the P law, so against a fixed yaw setpoint the vehicle
    settles ahead of it by ff / gain."""
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -100.0))
    plant.command_attitude((1, 0, 0, 0), HOVER, yaw_rate_radps=0.5)
    truth = plant.advance(6.0)
    assert truth[250].rates_frd_radps[2] > 0.1
    assert truth[-1].euler_rad[2] == pytest.approx(0.5 / 2.8, rel=0.05)


def test_live_gain_change_takes_effect_on_the_plant():
    plant = Plant(VEHICLE, Scenario("calm"))
    plant.place((0, 0, -100.0))
    plant.set_attitude_params(replace(VEHICLE.attitude_control, mc_roll_p=8.0))
    plant.command_attitude(quat_from_euler(math.radians(10), 0, 0), HOVER)
    fast = [math.degrees(t.euler_rad[0]) for t in plant.advance(1.0)]
    assert time_to(fast, 6.3) < 0.8 * time_to(step_response(0, 10.0), 6.3)
    assert plant.vehicle.attitude_control.mc_roll_p == 8.0


def test_out_of_range_gains_are_refused_with_pxs_range():
    with pytest.raises(ConfigError, match=r"mc_rollrate_p: 0.9 is outside PX4's range "
                                          r"\[0.01, 0.5\] \(MC_ROLLRATE_P\)"):
        AttitudeControlParams(mc_rollrate_p=0.9)
    with pytest.raises(ConfigError, match="mc_roll_p"):
        AttitudeControlParams(mc_roll_p=math.nan)
