"""The companion's controllers flying the nonlinear plant (sitl_plant.Plant), in process.

tests/test_closed_loop.py flies the controllers on the linear model they were designed with, so
an error shared by the model and the plant (a sign in B, a frame in the setpoint conversion) is
invisible there. Here the plant is the rigid-body quadrotor with PX4's attitude and rate loops,
rotor lag and drag, and every control period goes the way the flight loop sends it: the plant's
true position and velocity (NED) -> ``controller.step`` -> ``attitude_setpoint`` (the
companion's conversion) -> roll/pitch/yaw in degrees and a normalised thrust, which PX4 (here
the plant) turns into the quaternion ``Quatf(Eulerf(roll, pitch, yaw))`` -> ``advance``. No
sockets, no clock: a few seconds of flight take well under a second.

Each flight must move the right way at once, stay on its axis, keep the tilt within the
limit and settle; in a steady breeze the offset-free MPC must hold its position leaning into
the wind and estimate the wind's push, and the plain MPC must be pushed downwind.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.control.factory import make_controller
from companion.control.invariant import CACHE_ENV_VAR
from companion.control.setpoint import attitude_setpoint
from companion.flight.config import load_config
from sitl_plant.plant import Plant
from sitl_plant.rotation import quat_from_euler, quat_from_yaw
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import load_vehicle

VEHICLE = load_vehicle()
START = np.array([0.0, 0.0, -5.0])  # NED: 5 m up
STEPS = {  # NED offsets of the goal from the start
    "north": np.array([1.0, 0.0, 0.0]),
    "east": np.array([0.0, 1.0, 0.0]),
    "up": np.array([0.0, 0.0, -1.0]),
}


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV_VAR, str(tmp_path_factory.mktemp("oinf")))
        yield


def app_tuning():
    """The app's default config (the tuning it flies), with a wall-time budget that a loaded
    test machine cannot exceed: the MPC must answer, not its fallback."""
    config = load_config()
    assert config.controller == "mpc"
    return dataclasses.replace(config.tuning, time_budget_s=1.0)


@dataclasses.dataclass
class Flight:
    t_s: np.ndarray
    pos: np.ndarray  # (K, 3) true NED position at each control step
    vel: np.ndarray
    euler: np.ndarray  # (K, 3) true roll, pitch, yaw (rad)
    u: np.ndarray  # (K, 3) controller output
    statuses: list[str]
    disturbance: np.ndarray | None  # (K, 3) offset-free estimate, m/s^2
    tuning: object
    diverged: bool  # stopped early: more than 5 m from the goal or tilted past 80 deg


def fly(name: str, goal_offset: np.ndarray, *, scenario: str = "calm", seconds: float = 8.0,
        yaw_rad: float = 0.0) -> Flight:
    tuning = app_tuning()
    controller = make_controller(name, tuning)
    plant = Plant(VEHICLE, load_scenario(scenario), seed=0)
    plant.place(START, q_ned_frd=quat_from_yaw(yaw_rad))
    hover = plant.hover_thrust_norm  # what the flight loop reads as MPC_THR_HOVER
    goal = np.concatenate([START + goal_offset, np.zeros(3)])
    dt = tuning.control_dt_s
    u_prev = np.zeros(3)
    diverged = False
    rows = {k: [] for k in ("t", "pos", "vel", "euler", "u", "status", "d")}
    for k in range(int(round(seconds / dt))):
        s = plant.state
        x = np.concatenate([s.pos_ned_m, s.vel_ned_mps])
        out = controller.step(x, goal, u_prev)
        sp = attitude_setpoint(out.u, yaw_rad, tuning.mass_kg, hover)
        # on the wire: MAVSDK's Attitude (deg); PX4 makes the quaternion from the Euler angles
        q = np.array(quat_from_euler(math.radians(sp.roll_deg), math.radians(sp.pitch_deg),
                                     math.radians(sp.yaw_deg)))
        # SET_ATTITUDE_TARGET's quaternion of the same setpoint must be the same rotation
        assert min(np.abs(q - sp.q_ned_frd).max(), np.abs(q + sp.q_ned_frd).max()) < 1e-9
        plant.command_attitude(tuple(q), sp.thrust_norm)
        u_prev = out.u
        rows["t"].append(k * dt)
        rows["pos"].append(s.pos_ned_m)
        rows["vel"].append(s.vel_ned_mps)
        rows["euler"].append(s.euler_rad)
        rows["u"].append(out.u)
        rows["status"].append(out.status)
        rows["d"].append(out.disturbance_mps2)
        plant.advance((k + 1) * dt)
        if np.abs(s.pos_ned_m - goal[:3]).max() > 5.0 or np.abs(s.euler_rad[:2]).max() > math.radians(80.0):
            diverged = True
            break  # diverged: the assertions will say how; no need to fly it into the ground
    d = None if rows["d"][0] is None else np.array(rows["d"])
    return Flight(np.array(rows["t"]), np.array(rows["pos"]), np.array(rows["vel"]), np.array(rows["euler"]),
                  np.array(rows["u"]), rows["status"], d, tuning, diverged)


def along(flight: Flight, offset: np.ndarray) -> np.ndarray:
    """Displacement from the start along the step direction (m)."""
    return (flight.pos - START) @ (offset / np.linalg.norm(offset))


def across(flight: Flight, offset: np.ndarray) -> np.ndarray:
    """Largest displacement from the start off the step's axis (m), per sample."""
    axis = offset / np.linalg.norm(offset)
    moved = flight.pos - START
    return np.linalg.norm(moved - np.outer(moved @ axis, axis), axis=1)


def max_tilt_deg(flight: Flight) -> float:
    return math.degrees(np.abs(flight.euler[:, :2]).max())


@pytest.mark.parametrize("axis, yaw_deg", [("north", 0.0), ("east", 0.0), ("up", 0.0), ("north", 90.0)],
                         ids=["north", "east", "up", "north-heading-east"])
def test_mpc_steps_go_the_right_way_and_settle_on_the_nonlinear_plant(axis, yaw_deg):
    offset = STEPS[axis]
    f = fly("mpc", offset, yaw_rad=math.radians(yaw_deg))
    assert not any(s.startswith("fallback") for s in f.statuses), set(f.statuses)
    moved = along(f, offset)
    assert moved.min() > -0.02, "moved against the step"
    assert moved[f.t_s <= 1.0][-1] > 0.3, "not well under way after 1 s"
    assert not f.diverged
    off_axis = np.abs(f.pos - START)[:, offset == 0.0].max(axis=0)
    # the other horizontal axis does not move; the height sags a few cm while tilted
    assert off_axis.max() < (0.01 if axis == "up" else 0.06) and off_axis.min() < 0.01, "left the step's axis"
    assert moved.max() < 1.10  # overshoot <= 10 cm
    last = f.t_s >= f.t_s[-1] - 1.0
    assert np.abs(f.pos[last] - (START + offset)).max() < 0.02
    assert np.abs(f.vel[last]).max() < 0.05
    assert max_tilt_deg(f) <= f.tuning.tilt_abs_max_deg + 1.0
    if yaw_deg:  # heading held: the step is flown sideways, not turned into
        assert np.degrees(np.abs(f.euler[:, 2] - math.radians(yaw_deg))).max() < 2.0


def test_offset_free_mpc_holds_its_position_in_a_steady_breeze():
    """The breeze: 3 m/s of air moving east, 3 N of drag on the vehicle at rest (1 N per m/s)."""
    f = fly("mpc-offset-free", np.zeros(3), scenario="breeze", seconds=8.0)
    assert not any(s.startswith("fallback") for s in f.statuses), set(f.statuses)
    assert not f.diverged
    err = f.pos - START
    # pushed a little east before the estimate has it: 0.257 m with the thrust-vector mapping
    # (the model's gain exactly), 0.248 m with the Euler mapping's extra tan() gain at 17 deg
    assert np.abs(err).max() < 0.27
    last = f.t_s >= f.t_s[-1] - 1.0
    assert np.abs(err[last]).max() < 0.03
    push = VEHICLE.drag_linear_n_per_mps * 3.0 / VEHICLE.mass_kg  # m/s^2 east
    np.testing.assert_allclose(f.disturbance[last].mean(axis=0), [0.0, push, 0.0], atol=0.3)
    # leaning into the wind: thrust tilted west, i.e. rolled left, by atan(push / g)
    roll = f.euler[last, 0].mean()
    assert math.degrees(roll) == pytest.approx(-math.degrees(math.atan(push / 9.80665)), abs=2.0)


def test_plain_mpc_is_pushed_downwind_and_holds_there():
    f = fly("mpc", np.zeros(3), scenario="breeze", seconds=8.0)
    assert not f.diverged
    err = f.pos - START
    last = f.t_s >= f.t_s[-1] - 1.0
    east = err[last, 1]
    assert 0.1 < east.min() and east.max() < 1.0, "not pushed downwind (east), or not held"
    assert np.abs(err[last][:, [0, 2]]).max() < 0.03
    assert np.abs(f.vel[last]).max() < 0.05
    assert f.euler[last, 0].max() < 0.0  # leaning into the wind
    assert max_tilt_deg(f) <= f.tuning.tilt_abs_max_deg + 1.0


@pytest.mark.parametrize("axis", list(STEPS))
@pytest.mark.parametrize("name", ["lqr", "pid"])
def test_baselines_go_the_right_way_on_the_nonlinear_plant(name, axis):
    """The baselines: the LQR is designed on the 6-state model and limit-cycles against the
    real attitude lag (by ~0.1 m, as the tuning's notes say), the PID integrates slowly; both
    must head the right way at once, stay near the axis and end up near the goal."""
    offset = STEPS[axis]
    f = fly(name, offset, seconds=10.0)
    moved = along(f, offset)
    assert moved.min() > -0.02, "moved against the step"
    assert moved[f.t_s <= 1.5][-1] > 0.4, "not well under way after 1.5 s"
    assert not f.diverged
    assert across(f, offset).max() < 0.12
    late = f.t_s >= 5.0
    assert np.abs(f.pos[late] - (START + offset)).max() < (0.3 if name == "lqr" else 0.08)
    assert max_tilt_deg(f) <= f.tuning.tilt_abs_max_deg + 1.0
