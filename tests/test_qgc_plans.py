"""QGroundControl plans as PX4 flies them: real plans from PX4's and QGC's test suites, every item
kind, the plan's geofence and rally points, the config's box, home vs plannedHomePosition, and
the stage machine's arrival gates."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.flight.config import AppConfig, GeofenceConfig
from companion.flight.fence import Circle, Fence, Polygon
from companion.flight.mission import (PX4_ACCEPTANCE_M, MissionError, MissionReference,
                                      Waypoint, Mission, load_mission)
from companion.flight.mission_check import (max_mission_speed_mps, place_mission,
                                            prepare_mission)
from companion.flight.stages import Observation, StageMachine

PLANS = Path(__file__).parent / "data" / "plans"
HOME = (47.397742, 8.545594, 488.0)
M_PER_DEG_LAT = math.pi / 180.0 * 6371000.0


def _flat(lat: float, lon: float, home=HOME) -> tuple[float, float]:
    """North/east by the flat-earth approximation: within millimetres of PX4's projection over
    a few hundred metres (an independent construction)."""
    return ((lat - home[0]) * M_PER_DEG_LAT,
            (lon - home[1]) * M_PER_DEG_LAT * math.cos(math.radians(home[0])))


def _plan(tmp_path: Path, items: list, fence: dict | None = None, rally: list | None = None,
          home=HOME, hover=2.0) -> Path:
    doc = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
           "mission": {"version": 2, "plannedHomePosition": list(home), "hoverSpeed": hover,
                       "items": items}}
    if fence is not None:
        doc["geoFence"] = {"version": 2, "polygons": [], "circles": [], **fence}
    if rally is not None:
        doc["rallyPoints"] = {"version": 2, "points": rally}
    path = tmp_path / "t.plan"
    path.write_text(json.dumps(doc))
    return path


def _item(command: int, params: list, frame: int = 3) -> dict:
    return {"type": "SimpleItem", "command": command, "frame": frame, "autoContinue": True,
            "params": params}


def _at(north: float, east: float) -> tuple[float, float]:
    """lat/lon of a point north/east of HOME, m (flat earth)."""
    return (HOME[0] + north / M_PER_DEG_LAT,
            HOME[1] + east / (M_PER_DEG_LAT * math.cos(math.radians(HOME[0]))))


def _wp(north: float, east: float, alt: float, hold: float = 0.0, radius: float = 0.0) -> dict:
    return _item(16, [hold, radius, 0, None, *_at(north, east), alt])


TAKEOFF = _item(22, [0, 0, 0, None, 0, 0, 5.0])


# --- real plans -----------------------------------------------------------------------------

def test_px4_mc_mission_box_loads_as_px4_would_fly_it():
    m = load_mission(PLANS / "MC_mission_box.plan")
    doc = json.loads((PLANS / "MC_mission_box.plan").read_text())
    items = doc["mission"]["items"]
    assert [wp.kind for wp in m.waypoints] == ["takeoff"] + ["waypoint"] * 4
    for wp, item in zip(m.waypoints, items):
        lat, lon, alt = item["params"][4:7]
        assert wp.pos_ned_m[:2] == pytest.approx(_flat(lat, lon), abs=0.01)
        assert wp.pos_ned_m[2] == -alt
        assert wp.acceptance_m == PX4_ACCEPTANCE_M       # param2 0: NAV_ACC_RAD
    assert [wp.speed_mps for wp in m.waypoints] == [0.0, 5.0, 5.0, 5.0, 5.0]  # hoverSpeed
    # The NAV_LAND item lies 7 cm from the last waypoint: landed there, no extra leg
    assert len(m.waypoints) == 5


def test_px4_mc_safe_landing_flies_to_the_land_position_first():
    m = load_mission(PLANS / "MC_safe_landing.plan")
    assert [wp.kind for wp in m.waypoints] == ["takeoff", "waypoint", "waypoint"]
    assert m.waypoints[0].hold_s == 0.0       # NAV_TAKEOFF's param1 is a pitch, not a hold
    assert m.waypoints[0].pos_ned_m[2] == -18.0


def test_unsupported_real_plans_are_refused_by_index():
    with pytest.raises(MissionError, match=r"items\[0\]: command 84 \(NAV_VTOL_TAKEOFF\)"):
        load_mission(PLANS / "vtol_mission.plan")
    with pytest.raises(MissionError, match=r"items\[4\]: command 195 \(DO_SET_ROI_LOCATION\)"):
        load_mission(PLANS / "PX4SITL-PX4-MultiRotor.plan")


def test_qgc_square_is_refused_by_the_configured_box_before_connecting():
    m = load_mission(PLANS / "simple_square.plan")
    north, east = _flat(47.398742, 8.546594)
    assert m.waypoints[1].pos_ned_m[:2] == pytest.approx((north, east), abs=0.01)
    with pytest.raises(MissionError, match=r"mission\.items\[1\] \(waypoint\) at NED "
                                           r"\(111\.2, 75\.\d, -20\.0\) m is outside the "
                                           r"configured geofence box"):
        prepare_mission(m, AppConfig())
    wide = AppConfig(geofence=GeofenceConfig(north_m=(-150, 150), east_m=(-150, 150)))
    ready = prepare_mission(m, wide)
    limit = max_mission_speed_mps(wide)
    assert all(wp.speed_mps <= limit for wp in ready.waypoints)
    assert sum("clamped" in n for n in ready.notes) == 4     # 5 m/s QGC default, 4 legs


# --- item kinds -----------------------------------------------------------------------------

def test_change_speed_applies_to_later_legs_and_minus_one_resets(tmp_path):
    items = [TAKEOFF, _wp(5, 0, 5), _item(178, [1, 1.2, -1, 0, 0, 0, 0], frame=2),
             _wp(5, 5, 5), _item(178, [1, -1, -1, 0, 0, 0, 0], frame=2), _wp(0, 5, 5)]
    m = load_mission(_plan(tmp_path, items, hover=0.8))
    assert [wp.speed_mps for wp in m.waypoints] == [0.0, 0.8, 1.2, 0.8]
    assert any("DO_CHANGE_SPEED: 1.2 m/s" in n for n in m.notes)


def test_loiter_time_holds_and_without_a_position_stays_put(tmp_path):
    heading = _item(16, [0, 0, 0, 90.0, *_at(4, 2), 6])
    items = [TAKEOFF, heading, _item(19, [7.5, 0, 0, 0, 0, 0, 6])]
    m = load_mission(_plan(tmp_path, items))
    loiter = m.waypoints[-1]
    assert loiter.kind == "loiter" and loiter.hold_s == 7.5
    assert loiter.pos_ned_m == pytest.approx(m.waypoints[1].pos_ned_m)
    assert loiter.yaw_deg == 90.0       # its param4 (QGC writes 0) is not a heading


def test_rtl_returns_to_the_nearest_of_home_and_rally_points(tmp_path):
    items = [TAKEOFF, _wp(20, 20, 5), _item(20, [0] * 7, frame=2)]
    m = load_mission(_plan(tmp_path, items))
    assert m.waypoints[-1].kind == "rtl"
    assert m.waypoints[-1].pos_ned_m == pytest.approx((0.0, 0.0, -5.0))
    rally = [[*_at(18, 15), 10.0], [*_at(-30, 0), 10.0]]
    m = load_mission(_plan(tmp_path, items, rally=rally))
    assert m.waypoints[-1].pos_ned_m == pytest.approx((18.0, 15.0, -5.0), abs=0.01)
    assert m.rally_ned_m[0] == pytest.approx((18.0, 15.0, -10.0), abs=0.01)
    items.append(_wp(0, 0, 5))
    with pytest.raises(MissionError, match=r"items\[3\]: items after NAV_RETURN_TO_LAUNCH"):
        load_mission(_plan(tmp_path, items))


def test_bad_item_values_are_refused_naming_the_item(tmp_path):
    cases = [
        ([TAKEOFF, _item(16, [0, 0, 0, None, *_at(1, 1), None])], r"items\[1\]\.params\[6\]"),
        ([TAKEOFF, _item(16, [-1, 0, 0, None, *_at(1, 1), 5])], r"items\[1\]\.params\[0\]"),
        ([TAKEOFF, _item(16, [0, 0, 0, None, 0, 0, 5])], r"items\[1\].*latitude and longitude"),
        ([TAKEOFF, _item(178, [1, 80, -1, 0, 0, 0, 0], frame=2)], r"items\[1\]\.params\[1\]"),
        ([_item(21, [0] * 7)], r"items\[0\]: NAV_LAND as the first item"),
        ([TAKEOFF, _wp(1, 1, 5), TAKEOFF], r"items\[2\]: NAV_TAKEOFF must come before"),
        ([TAKEOFF, {**_wp(1, 1, 5), "autoContinue": False}], r"items\[1\]: autoContinue false"),
        ([TAKEOFF, _item(16, [0, 0, 0, None, *_at(1, 1), 5], frame=10)], r"items\[1\]\.frame"),
    ]
    for items, pattern in cases:
        with pytest.raises(MissionError, match=pattern):
            load_mission(_plan(tmp_path, items))


# --- geofence -------------------------------------------------------------------------------

def _square(half: float, inclusion: bool, center=(0.0, 0.0)) -> dict:
    n0, e0 = center
    corners = [(n0 - half, e0 - half), (n0 - half, e0 + half), (n0 + half, e0 + half),
               (n0 + half, e0 - half)]
    return {"inclusion": inclusion, "version": 1, "polygon": [list(_at(n, e)) for n, e in corners]}


def test_plan_fence_refuses_a_waypoint_outside_an_inclusion_polygon(tmp_path):
    items = [TAKEOFF, _wp(8, 0, 5), _wp(12, 0, 5)]
    with pytest.raises(MissionError, match=r"leg to mission\.items\[2\].*outside inclusion "
                                           r"polygon 0"):
        load_mission(_plan(tmp_path, items, fence={"polygons": [_square(10, True)]}))
    m = load_mission(_plan(tmp_path, items[:2], fence={"polygons": [_square(10, True)]}))
    assert len(m.fence.zones) == 1 and m.fence.contains((8.0, 0.0))


def test_plan_fence_refuses_a_leg_through_an_exclusion_circle(tmp_path):
    # Both ends outside the circle, the straight leg through it: PX4 checks the points only.
    circle = {"inclusion": False, "version": 1, "circle": {"center": list(_at(10, 0)),
                                                           "radius": 3.0}}
    items = [TAKEOFF, _wp(0, 0, 5), _wp(20, 0, 5)]
    with pytest.raises(MissionError, match=r"passes through exclusion circle 0"):
        load_mission(_plan(tmp_path, items, fence={"circles": [circle]}))
    items = [TAKEOFF, _wp(0, 0, 5), _wp(0, 8, 5), _wp(20, 8, 5)]     # around it
    assert load_mission(_plan(tmp_path, items, fence={"circles": [circle]}))


def test_fence_geometry_against_hand_cases():
    # A concave "U": the notch (1.5..2.5 east, above 1 north) is outside.
    u = Polygon(((0, 0), (0, 4), (3, 4), (3, 2.5), (1, 2.5), (1, 1.5), (3, 1.5), (3, 0)), True)
    assert u.contains((0.5, 2.0)) and u.contains((2.0, 0.5)) and u.contains((2.0, 3.5))
    assert not u.contains((2.0, 2.0)) and not u.contains((5.0, 1.0))
    fence = Fence((u,))
    assert fence.leg_breach((2.0, 0.5), (2.0, 3.5)) is not None      # crosses the notch
    assert fence.leg_breach((0.5, 0.5), (0.5, 3.5)) is None
    c = Circle((0.0, 0.0), 1.0, False)
    assert c.distance_to_segment((-2, 0.5), (2, 0.5)) == pytest.approx(0.5)
    assert c.distance_to_segment((2, 2), (3, 3)) == pytest.approx(math.sqrt(8))
    shifted = Fence((u,)).shifted(10.0, -1.0)
    assert shifted.contains((10.5, 1.0)) and not shifted.contains((0.5, 2.0))


# --- home vs plannedHomePosition ------------------------------------------------------------

def _box_mission(tmp_path: Path) -> Mission:
    items = [_item(22, [0, 0, 0, None, 0, 0, 5.0]), _wp(10, 0, 5),
             _item(16, [0, 0, 0, None, *_at(10, 10), HOME[2] + 8.0], frame=0)]
    return load_mission(_plan(tmp_path, items, fence={"polygons": [_square(30, True)]}))


def test_a_plan_flies_where_it_was_planned(tmp_path):
    m = _box_mission(tmp_path)
    lat, lon = _at(3.0, -4.0)       # the vehicle took off 5 m from the planned home
    placed = place_mission(m, AppConfig(), lat, lon, HOME[2] + 2.0)
    assert placed.waypoints[1].pos_ned_m == pytest.approx((7.0, 4.0, -5.0), abs=0.01)
    # AMSL altitude: 8 m above the planned home is 6 m above a takeoff point 2 m higher
    assert placed.waypoints[2].pos_ned_m == pytest.approx((7.0, 14.0, -6.0), abs=0.01)
    assert placed.fence.contains((-26.0, 33.0)) and not placed.fence.contains((28.0, 0.0))
    assert not any("plannedHomePosition" in n for n in placed.notes)
    lat, lon = _at(20.0, 0.0)
    placed = place_mission(m, AppConfig(), lat, lon, HOME[2])
    assert any("20.0 m from the plan's plannedHomePosition" in n for n in placed.notes)


def test_takeoff_and_rtl_are_where_the_vehicle_took_off_not_the_planned_home(tmp_path):
    items = [TAKEOFF, _wp(10, 0, 5), _item(20, [0] * 7, frame=2)]
    rally = [[*_at(60, 0), 10.0]]
    m = load_mission(_plan(tmp_path, items, rally=rally))
    lat, lon = _at(0.0, 30.0)          # took off 30 m east of the planned home
    placed = place_mission(m, AppConfig(), lat, lon, HOME[2])
    takeoff, wp, rtl = placed.waypoints
    assert takeoff.pos_ned_m[:2] == pytest.approx((0.0, 0.0))          # straight up from here
    assert wp.pos_ned_m[:2] == pytest.approx((10.0, -30.0), abs=0.01)  # where it was planned
    # home is the launch point, 31.6 m from the last waypoint; the rally point, (60, -30) m
    # from here, is 50 m from it
    assert rtl.pos_ned_m[:2] == pytest.approx((0.0, 0.0))


def test_a_plan_fence_is_checked_again_from_the_real_takeoff_point(tmp_path):
    circle = {"inclusion": True, "version": 1, "circle": {"center": list(_at(0, 0)),
                                                          "radius": 20.0}}
    m = load_mission(_plan(tmp_path, [TAKEOFF, _wp(5, 0, 5)], fence={"circles": [circle]}))
    lat, lon = _at(0.0, 30.0)          # outside the fence: the climb would start outside it
    with pytest.raises(MissionError, match=r"the climb .* outside inclusion circle 0"):
        place_mission(m, AppConfig(), lat, lon, HOME[2])


def test_far_from_the_planned_home_refused_unless_reanchored(tmp_path):
    m = _box_mission(tmp_path)
    lat, lon = _at(0.0, 80.0)
    with pytest.raises(MissionError, match=r"80 m from the plan's plannedHomePosition.*"
                                           r"--reanchor"):
        place_mission(m, AppConfig(), lat, lon, HOME[2])
    placed = place_mission(m, AppConfig(), lat, lon, HOME[2], reanchor=True)
    assert placed.waypoints == m.waypoints
    assert any("re-anchored" in n for n in placed.notes)
    # Moved 40 m, the mission leaves the configured ±50 m box: refused at preflight
    lat, lon = _at(-45.0, 0.0)
    with pytest.raises(MissionError, match="outside the configured geofence box"):
        place_mission(m, AppConfig(geofence=GeofenceConfig(north_m=(-50, 50))), lat, lon,
                      HOME[2])


# --- the stage machine: climb first, arrival gates ------------------------------------------

def _obs(t: float, pos, mode="OFFBOARD") -> Observation:
    return Observation(t_s=t, pos_ned_m=np.asarray(pos, float), vel_ned_mps=np.zeros(3),
                       mode=mode, armed=True, on_ground=False, in_air=True, telemetry_age_s=0.0)


def _machine(mission: Mission) -> StageMachine:
    m = StageMachine(mission, MissionReference(mission, np.zeros(3)), np.zeros(3), AppConfig())
    m.offboard_confirmed = True
    return m


def test_takeoff_climbs_straight_up_before_flying_to_a_distant_start():
    mission = Mission("far", (Waypoint((20.0, 0.0, -5.0), 0.0, 0.0, 0.0),), "test",
                      transit_speed_mps=2.0)
    m = _machine(mission)
    m.set_stage("climb", "takeoff", 0.0)
    for t in (0.5, 2.0, 4.9):
        ref = m.reference(t)[0]
        assert ref[0] == pytest.approx(0.0) and ref[2] == pytest.approx(-t)   # 1 m/s up
    ref = m.reference(5.0 + 4.0)[0]
    assert ref[:3] == pytest.approx((8.0, 0.0, -5.0)) and ref[3] == pytest.approx(2.0)
    assert m.reference(100.0)[0][:3] == pytest.approx((20.0, 0.0, -5.0))
    # The start timeout counts from the end of the 15 s climb, not from its beginning
    m.advance(_obs(40.0, (5.0, 0.0, -5.0)))
    assert m.stage == "climb"
    m.advance(_obs(45.5, (5.0, 0.0, -5.0)))
    assert m.stage == "hold" and "start not reached" in m.outcome


def _gated_mission(acceptance: float) -> Mission:
    wps = (Waypoint((0.0, 0.0, -5.0), 0.0, 0.0, 0.0, acceptance_m=acceptance),
           Waypoint((10.0, 0.0, -5.0), 0.0, 3.0, 1.0, acceptance_m=acceptance),
           Waypoint((10.0, 10.0, -5.0), 0.0, 0.0, 1.0, acceptance_m=acceptance))
    return Mission("gated", wps, "test")


def test_mission_time_waits_at_a_waypoint_until_the_vehicle_arrives():
    m = _machine(_gated_mission(1.0))
    m.set_stage("mission", "mission", 0.0)
    m.mission_t0 = 0.0
    m.advance(_obs(0.0, (0.0, 0.0, -5.0)))
    # The reference reaches waypoint 1 at 10 s; the vehicle lags, 1.5 m short until 14 s
    for t in np.arange(0.1, 14.0, 0.1):
        m.advance(_obs(t, (min(max(t - 4.0, 0.0), 8.5), 0.0, -5.0)))
    assert m.mission_time(13.9) == pytest.approx(10.0)           # held at the gate
    assert m.reference(13.9)[0][:3] == pytest.approx((10.0, 0.0, -5.0))
    preview = m.horizon(13.9, 0.1, 21)                            # and so is its preview
    assert preview[:, :3] == pytest.approx(np.tile((10.0, 0.0, -5.0), (21, 1)))
    assert preview[:, 3:] == pytest.approx(np.zeros((21, 3)))
    m.advance(_obs(14.0, (9.2, 0.0, -5.0)))                       # within 1 m: open
    assert m.mission_paused_s == pytest.approx(4.0, abs=0.11)
    # The 3 s hold counts from the arrival: still at waypoint 1 at 16.9 s
    for t in np.arange(14.1, 17.0, 0.1):
        m.advance(_obs(t, (10.0, 0.0, -5.0)))
    assert m.reference(16.9)[0][:3] == pytest.approx((10.0, 0.0, -5.0))
    assert m.reference(18.0)[0][1] > 0.5
    # The end: complete only once the vehicle is at the last waypoint
    for t in np.arange(17.0, 40.0, 0.1):
        m.advance(_obs(t, (10.0, 5.0, -5.0)))
    assert m.stage == "mission" and not m.mission_completed
    m.advance(_obs(40.0, (10.0, 9.5, -5.0)))
    assert m.stage == "descend" and m.mission_completed


def test_a_time_based_mission_never_waits():
    m = _machine(_gated_mission(math.inf))
    m.set_stage("mission", "mission", 0.0)
    for t in np.arange(0.0, 30.0, 0.1):
        m.advance(_obs(t, (0.0, 0.0, -5.0)))       # the vehicle never moves
    assert m.mission_completed and m.mission_paused_s == 0.0


def test_a_waypoint_never_reached_aborts_to_hold():
    m = _machine(_gated_mission(1.0))
    m.set_stage("mission", "mission", 0.0)
    m.advance(_obs(0.0, (0.0, 0.0, -5.0)))      # at the start
    for t in np.arange(0.1, 42.0, 0.1):
        m.advance(_obs(t, (3.0, 0.0, -5.0)))
        if m.stage != "mission":
            break
    assert m.stage == "hold" and "waypoints[1] not reached" in m.outcome
    assert t == pytest.approx(10.0 + 30.0, abs=0.2)


def test_leaving_the_plans_fence_in_flight_aborts():
    mission = replace(_gated_mission(math.inf),
                      fence=Fence((Polygon(((-5, -5), (-5, 15), (15, 15), (15, -5)), True),)))
    m = _machine(mission)
    m.set_stage("mission", "mission", 0.0)
    assert not m.check(_obs(1.0, (5.0, 5.0, -5.0)))
    actions = m.check(_obs(2.0, (16.0, 5.0, -5.0)))
    assert m.stage == "hold" and any("plan's fence" in getattr(a, "text", "") for a in actions)


def test_in_turbulence_the_start_is_reached_on_average():
    # +-0.5 m around the start at 1.25 Hz: never 1 s within 0.3 m, but there on average
    mission = Mission("hover", (Waypoint((0.0, 0.0, -2.0), 0.0, 5.0, 0.0),), "test")
    m = _machine(mission)
    m.set_stage("climb", "takeoff", 0.0)
    for t in np.arange(0.0, 6.0, 0.05):
        north = 0.5 * math.sin(2 * math.pi * 1.25 * t) if t > 2.0 else 0.0
        m.advance(_obs(t, (north, 0.0, -min(t, 2.0))))      # climbs for 2 s, then wobbles
        if m.stage != "climb":
            break
    assert m.stage == "mission" and 2.0 < t < 4.0
    # a vehicle held 1.5 m off is not there on average (nor a still offset under 1 m)
    m = _machine(mission)
    m.set_stage("climb", "takeoff", 0.0)
    for t in np.arange(0.0, 6.0, 0.05):
        m.advance(_obs(t, (1.5, 0.0, -min(t, 2.0))))
    assert m.stage == "climb"
