"""A real QGC plan flown end to end on the bundled plant (real MAVSDK, real plant server), checked
on the plant's ground truth: straight up first, every waypoint reached, the clamped speed kept,
landed at the plan's end; and a plan refused before arming when the vehicle is far from its
planned home. In lockstep at full speed (the flight is the same at any load)."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np

from companion.flight.mission import load_mission
from companion.flight.mission_check import max_mission_speed_mps
from conftest import fast_config, fly_on_plant, read_truth, takeoff_point

PLANS = Path(__file__).parent / "data" / "plans"
BOX = PLANS / "MC_mission_box.plan"


def test_px4_box_plan_flies_as_planned_on_the_plant(tmp_path):
    config = fast_config()
    summary, plant, _ = asyncio.run(fly_on_plant(tmp_path, mission=str(BOX), speed=0.0,
                                                 config=config, lockstep=True))
    assert summary.outcome == "landed", summary.events
    assert summary.mission_completed
    assert any("clamped" in e for e in summary.events)       # QGC's 5 m/s hoverSpeed
    truth = read_truth(plant.log_path)
    origin = takeoff_point(truth)
    pos = np.column_stack([truth["pos_n_m"], truth["pos_e_m"], truth["pos_d_m"]]) - origin
    flying = truth["armed"] > 0.5
    # The plant's home is PX4 SITL's, the plan's plannedHomePosition: no shift.
    mission = load_mission(BOX)
    for i, wp in enumerate(mission.waypoints):
        miss = np.min(np.linalg.norm(pos[flying] - np.asarray(wp.pos_ned_m), axis=1))
        assert miss < 0.5, f"waypoints[{i}] missed by {miss:.2f} m"
    # Straight up first: below 4 m (the takeoff item is at 5 m) it stays over the takeoff point
    low = flying & (-pos[:, 2] < 4.0) & (truth["t_s"] < truth["t_s"][flying][0] + 15.0)
    assert np.max(np.hypot(pos[low, 0], pos[low, 1])) < 0.3
    speed = np.hypot(truth["vel_n_mps"], truth["vel_e_mps"])[flying]
    assert np.max(speed) < max_mission_speed_mps(config) * 1.25
    # Landed where the plan lands: its NAV_LAND item, 7 cm from the last waypoint
    n, e, _ = pos[-1]
    last = mission.waypoints[-1].pos_ned_m
    assert math.hypot(n - last[0], e - last[1]) < 0.5
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0


def test_plan_refused_before_arming_far_from_its_planned_home(tmp_path):
    # The plant's home 111 m north of the plan's plannedHomePosition
    summary, plant, _ = asyncio.run(fly_on_plant(
        tmp_path, mission=str(BOX), speed=0.0, lockstep=True,
        plant_args=["--home", "47.398742,8.545594,488"]))
    assert summary.outcome.startswith("refused"), summary.outcome
    assert "plannedHomePosition" in summary.outcome and "--reanchor" in summary.outcome
    truth = read_truth(plant.log_path)
    assert not np.any(truth["armed"] > 0.5)
