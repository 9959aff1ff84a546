"""Mission files (TOML and QGroundControl .plan) and the reference they define."""

import json
import math

import numpy as np
import pytest

from companion.flight.mission import (MissionError, MissionReference, bundled_missions, load_mission,
                               ned_from_global, ramp_reference)


def test_bundled_paper_mission_is_the_papers_step():
    m = load_mission("paper")
    start, step = m.waypoints
    assert np.subtract(step.pos_ned_m, start.pos_ned_m).tolist() == [1.0, 1.0, -1.0]
    assert step.hold_s == 5.0 and step.speed_mps == 0.0


@pytest.mark.parametrize("name", bundled_missions())
def test_every_bundled_mission_loads(name):
    m = load_mission(name)
    assert m.waypoints and all(wp.pos_ned_m[2] < 0 for wp in m.waypoints)


def test_step_reference_holds_then_jumps():
    ref = MissionReference(load_mission("paper"), origin_ned_m=(10.0, -5.0, 0.5))
    assert ref.duration_s == 8.0
    before, after = ref.sample(2.99), ref.sample(3.0)
    assert before.x_ref[:3].tolist() == [10.0, -5.0, -1.5] and before.waypoint_index == 0
    assert after.x_ref[:3].tolist() == [11.0, -4.0, -2.5] and after.waypoint_index == 1
    h = ref.horizon(2.85, 0.1, 4)      # preview: the step appears inside the horizon
    assert h.shape == (4, 6)
    assert h[:, 0].tolist() == pytest.approx([10.0, 10.0, 11.0, 11.0])


def test_a_reference_sampled_on_a_tick_grid_steps_on_the_same_tick_whatever_the_rounding():
    ref = MissionReference(load_mission("paper"), origin_ned_m=(0.0, 0.0, 0.0))
    # The flight loop's mission time: tick (anchor + k dt) minus the tick the mission started on.
    for anchor, start in ((7.012, 4), (3.3, 19), (0.0, 0)):
        ticks = [(anchor + (start + k) * 0.1) - (anchor + start * 0.1) for k in range(40)]
        index = [ref.sample(t).waypoint_index for t in ticks]
        assert index.index(1) == 30, (anchor, ticks[30])
        last_row = [ref.horizon(t, 0.1, 6)[-1, 0] for t in ticks]
        # The last row averages the stage 0.45-0.55 s ahead: half of it past the step 5 ticks
        # ahead, all of it 4.5 ticks ahead.
        assert last_row[24:27] == [0.0, 0.5, 1.0], (anchor, ticks[25])


def test_the_preview_moves_a_step_through_the_rows_at_the_control_rate():
    """Control at 20 Hz over 0.1 s stages: point samples would see the step's share of the
    preview grow by 0, 1, 0, 1 rows per tick (the MPC's first move alternated with it); the
    stage means grow by half a row every tick."""
    ref = MissionReference(load_mission("paper"), origin_ned_m=(0.0, 0.0, 0.0))
    share = [ref.horizon(0.5 + 0.05 * k, 0.1, 21)[1:, 0].sum() for k in range(48)]
    growth = np.diff(share)
    assert growth[:9] == pytest.approx(np.zeros(9))            # the step not yet in the preview
    assert growth[9:] == pytest.approx(np.full(growth.size - 9, 0.5))


def test_stage_means_are_exact_on_a_ramp():
    ref = MissionReference(load_mission("square"), origin_ned_m=(0.0, 0.0, 0.0))
    h = ref.horizon(2.3, 0.1, 5)                   # on the first side, 1 m/s north
    assert h[:, 0] == pytest.approx(0.3 + 0.1 * np.arange(5))
    assert h[:, 3] == pytest.approx(np.ones(5))


def test_ramp_segments_move_at_speed_with_velocity_feedforward():
    ref = MissionReference(load_mission("square"), origin_ned_m=(0, 0, 0))
    s = ref.sample(2.0 + 1.5)           # 1.5 s into the first 4 m side at 1 m/s
    assert s.x_ref[:3] == pytest.approx([1.5, 0.0, -2.5])
    assert s.x_ref[3:] == pytest.approx([1.0, 0.0, 0.0])
    assert ref.sample(1e6).x_ref[:3] == pytest.approx([0.0, 0.0, -2.5])   # clamped at the end
    assert math.degrees(ref.sample(2.0 + 4.0 + 2.0 + 0.5).yaw_rad) == pytest.approx(90.0)


def test_ramp_reference_clamps_at_target():
    r = ramp_reference(np.zeros(3), np.array([0.0, 0.0, -2.0]), 1.0, 0.5)
    assert r.tolist() == [0.0, 0.0, -0.5, 0.0, 0.0, -1.0]
    assert ramp_reference(np.zeros(3), np.array([0, 0, -2.0]), 1.0, 5.0).tolist() == \
        [0.0, 0.0, -2.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("body, message", [
    ("[[waypoints]]\npos_ned_m = [0, 0]\n", "waypoints[0].pos_ned_m: expected [north, east, down]"),
    ("[[waypoints]]\npos_ned_m = [0, 0, 1]\n", "waypoints[0].pos_ned_m: down = 1 m is not above"),
    ("[[waypoints]]\npos_ned_m = [0, 0, -1]\nhold_s = -2\n", "waypoints[0].hold_s: must be >= 0"),
    ("[[waypoints]]\npos_ned_m = [0, 0, -1]\nhold = 2\n", "waypoints[0]: unknown field(s) ['hold']"),
    ("[[waypoints]]\npos_ned_m = [0, 'x', -1]\n", "waypoints[0].pos_ned_m: expected a number"),
    ("[mission]\nname = 'x'\n", "needs at least one [[waypoints]]"),
    ("[[waypoints]\n", "not valid TOML"),
])
def test_malformed_toml_names_the_problem(tmp_path, body, message):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(MissionError, match="bad.toml") as e:
        load_mission(path)
    assert message in str(e.value)


def test_missing_file_and_wrong_suffix(tmp_path):
    with pytest.raises(MissionError, match="no such file"):
        load_mission(tmp_path / "nope.toml")
    (tmp_path / "m.txt").write_text("")
    with pytest.raises(MissionError, match="expected a .toml or .plan"):
        load_mission(tmp_path / "m.txt")


HOME = (47.397742, 8.545594, 488.0)


def _plan(items):
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "plannedHomePosition": list(HOME), "hoverSpeed": 2.0,
                        "items": items}}


def _wp(lat, lon, alt, hold=0.0, yaw=None, command=16, frame=3):
    return {"type": "SimpleItem", "command": command, "frame": frame, "autoContinue": True,
            "params": [hold, 0, 0, yaw, lat, lon, alt]}


def test_qgc_plan_waypoints_become_ned_relative_to_home(tmp_path):
    north_deg = 10.0 / 111194.93       # ~10 m north (PX4's earth radius)
    items = [_wp(0, 0, 3.0, command=22),
             _wp(HOME[0] + north_deg, HOME[1], 5.0, hold=4.0, yaw=90.0),
             _wp(HOME[0], HOME[1], HOME[2] + 6.0, frame=0),
             {"type": "SimpleItem", "command": 21, "frame": 3, "params": [0] * 7}]
    path = tmp_path / "m.plan"
    path.write_text(json.dumps(_plan(items)))
    m = load_mission(path)
    assert len(m.waypoints) == 3
    takeoff, north, back = m.waypoints
    assert takeoff.pos_ned_m == pytest.approx((0.0, 0.0, -3.0))
    assert north.pos_ned_m == pytest.approx((10.0, 0.0, -5.0), abs=1e-3)
    assert north.hold_s == 4.0 and north.yaw_deg == 90.0 and north.speed_mps == 2.0
    assert back.pos_ned_m == pytest.approx((0.0, 0.0, -6.0), abs=1e-6)
    assert back.yaw_deg == 90.0          # null yaw keeps the previous heading


def test_qgc_plan_errors(tmp_path):
    path = tmp_path / "m.plan"
    path.write_text(json.dumps(_plan([_wp(HOME[0], HOME[1], 5.0, command=195)])))
    with pytest.raises(MissionError, match=r"items\[0\]: command 195 \(DO_SET_ROI_LOCATION\) "
                                           "is not supported"):
        load_mission(path)
    path.write_text(json.dumps(_plan([{"type": "ComplexItem", "complexItemType": "survey"}])))
    with pytest.raises(MissionError, match="only simple items"):
        load_mission(path)
    path.write_text("{not json")
    with pytest.raises(MissionError, match="not valid JSON"):
        load_mission(path)


def test_projection_east_scales_with_latitude():
    n, e = ned_from_global(60.0, 10.001, 60.0, 10.0)
    assert e == pytest.approx(6371000.0 * math.radians(0.001) * 0.5, rel=1e-4)
    assert abs(n) < 0.01
