"""Hostile files never become a traceback: generated missions (.toml, .plan), configs and raw
bytes either load into something finite and bounded or are refused with the loader's own error
naming the file; on the command line that is exit code 2 before any connection."""

from __future__ import annotations

import json
import math
import subprocess
import sys

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.flight.config import ConfigError, load_config
from companion.flight.mission import (MAX_HEIGHT_M, MAX_HOLD_S, MAX_HORIZONTAL_M, MissionError,
                                      load_mission)

HOSTILE_FLOATS = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-320, -0.0, 0.0, 5e8]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-2**70, max_value=2**70))
ODD_VALUES = st.one_of(HOSTILE_FLOATS, st.text(max_size=8), st.booleans(), st.none(),
                       st.lists(HOSTILE_FLOATS, max_size=4))
SETTINGS = settings(max_examples=120, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return '""'  # None: TOML has no null


def _check_mission(mission) -> None:
    """What a loaded mission must be: finite and inside the loader's bounds."""
    for wp in mission.waypoints:
        values = (*wp.pos_ned_m, wp.yaw_deg, wp.hold_s, wp.speed_mps)
        assert all(math.isfinite(v) for v in values), values
        assert max(abs(wp.pos_ned_m[0]), abs(wp.pos_ned_m[1])) <= MAX_HORIZONTAL_M
        assert -MAX_HEIGHT_M <= wp.pos_ned_m[2] < 0.0 and 0.0 <= wp.hold_s <= MAX_HOLD_S


@SETTINGS
@given(waypoints=st.lists(st.dictionaries(
    st.sampled_from(["pos_ned_m", "hold_s", "speed_mps", "yaw_deg", "junk"]),
    st.one_of(ODD_VALUES, st.lists(HOSTILE_FLOATS, min_size=3, max_size=3))),
    min_size=0, max_size=4),
    speed=ODD_VALUES)
def test_generated_toml_missions_load_bounded_or_are_refused(tmp_path_factory, waypoints, speed):
    body = f"[mission]\nname = \"fuzz\"\nspeed_mps = {_toml_value(speed)}\n"
    for wp in waypoints:
        body += "\n[[waypoints]]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in wp.items())
    path = tmp_path_factory.mktemp("m") / "fuzz.toml"
    path.write_text(body)
    try:
        _check_mission(load_mission(path))
    except MissionError as e:
        assert "fuzz.toml" in str(e)


def _plan_item(command, params):
    return {"type": "SimpleItem", "command": command, "frame": 3, "params": params,
            "autoContinue": True, "doJumpId": 1}


FENCE_SECTIONS = st.one_of(
    ODD_VALUES,
    st.fixed_dictionaries({"polygons": st.lists(st.fixed_dictionaries({
        "inclusion": ODD_VALUES, "polygon": st.lists(st.lists(HOSTILE_FLOATS, max_size=3),
                                                     max_size=5)}), max_size=2),
        "circles": st.lists(st.fixed_dictionaries({
            "inclusion": ODD_VALUES, "circle": st.fixed_dictionaries({
                "center": st.lists(HOSTILE_FLOATS, max_size=3), "radius": ODD_VALUES})}),
            max_size=2)}))
RALLY_SECTIONS = st.one_of(ODD_VALUES, st.fixed_dictionaries({
    "points": st.lists(st.lists(HOSTILE_FLOATS, max_size=4), max_size=3)}))


@SETTINGS
@given(items=st.lists(st.tuples(st.sampled_from([16, 19, 22, 21, 20, 178, 99]),
                                st.lists(ODD_VALUES, min_size=7, max_size=7)), max_size=4),
       home=st.lists(HOSTILE_FLOATS, min_size=3, max_size=3), hover=ODD_VALUES,
       fence=FENCE_SECTIONS, rally=RALLY_SECTIONS)
def test_generated_qgc_plans_load_bounded_or_are_refused(tmp_path_factory, items, home, hover,
                                                         fence, rally):
    plan = {"fileType": "Plan", "version": 1, "groundStation": "QGC",
            "mission": {"version": 2, "hoverSpeed": hover, "plannedHomePosition": home,
                        "items": [_plan_item(c, p) for c, p in items]},
            "geoFence": fence, "rallyPoints": rally}
    path = tmp_path_factory.mktemp("p") / "fuzz.plan"
    path.write_text(json.dumps(plan))  # NaN/Infinity literals included, as Python writes them
    try:
        _check_mission(load_mission(path))
    except MissionError as e:
        assert "fuzz.plan" in str(e)


@SETTINGS
@given(fence=FENCE_SECTIONS, rally=RALLY_SECTIONS)
def test_generated_plan_fences_and_rally_points_load_or_are_refused(tmp_path_factory, fence,
                                                                    rally):
    home = [47.397742, 8.545594, 488.0]
    items = [_plan_item(22, [0, 0, 0, None, 0, 0, 5.0]),
             _plan_item(16, [0, 0, 0, None, 47.39780, 8.54560, 5.0]),
             _plan_item(20, [0] * 7)]
    plan = {"fileType": "Plan", "version": 1, "groundStation": "QGC",
            "mission": {"version": 2, "hoverSpeed": 1.0, "plannedHomePosition": home,
                        "items": items},
            "geoFence": fence, "rallyPoints": rally}
    path = tmp_path_factory.mktemp("p") / "fuzz.plan"
    path.write_text(json.dumps(plan))
    try:
        mission = load_mission(path)
    except MissionError as e:
        assert "fuzz.plan" in str(e)
        return
    _check_mission(mission)
    for n, e, d in mission.rally_ned_m:
        assert all(math.isfinite(v) for v in (n, e, d))


@SETTINGS
@given(section=st.sampled_from(["link", "flight", "safety", "geofence", "controller", "junk"]),
       fields=st.dictionaries(st.sampled_from([
           "telemetry_timeout_s", "watchdog_period_wall_s", "setpoint_timeout_s",
           "reattach_timeout_s", "yielded_timeout_s", "landed_timeout_s", "takeoff_speed_mps",
           "position_rate_hz", "connect_url", "north_m", "abort_action", "clock", "name", "x"]),
           ODD_VALUES, max_size=4))
def test_generated_configs_load_bounded_or_are_refused(tmp_path_factory, section, fields):
    body = f"[{section}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in fields.items())
    path = tmp_path_factory.mktemp("c") / "fuzz.toml"
    path.write_text(body)
    try:
        config = load_config(path)
    except ConfigError as e:
        assert "fuzz.toml" in str(e)
        return
    s = config.safety
    assert 0 < s.watchdog_period_wall_s <= 1.0 and 0 < s.telemetry_timeout_s <= 3600.0


@SETTINGS
@given(data=st.binary(max_size=300), suffix=st.sampled_from([".toml", ".plan"]))
def test_arbitrary_bytes_are_refused_with_a_message(tmp_path_factory, data, suffix):
    path = tmp_path_factory.mktemp("b") / f"junk{suffix}"
    path.write_bytes(data)
    try:
        _check_mission(load_mission(path))
    except MissionError as e:
        assert "junk" in str(e)


def test_deep_nesting_and_a_non_utf8_file_are_refused(tmp_path):
    deep = tmp_path / "deep.plan"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe[[waypoints]]\n")
    for path in (deep, binary):
        try:
            load_mission(path)
        except MissionError as e:
            assert path.name in str(e)
        else:
            raise AssertionError(f"{path.name} loaded")


def test_the_cli_refuses_hostile_files_with_rc_2_before_connecting(tmp_path):
    plan = tmp_path / "nan.plan"
    plan.write_text(json.dumps({"fileType": "Plan", "mission": {
        "plannedHomePosition": [47.39, 8.54, 488.0], "hoverSpeed": 5,
        "items": [_plan_item(16, [0, 0, 0, None, float("nan"), 8.54, 3])]}}))
    config = tmp_path / "c.toml"
    config.write_text("[safety]\nwatchdog_period_wall_s = 1e10\n")
    for args in (["--mission", str(plan)], ["--config", str(config)]):
        out = subprocess.run([sys.executable, "-m", "companion", "fly", *args,
                              "--connect", "udpin://127.0.0.1:9"], capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 2, out
        assert "Traceback" not in out.stderr and "no autopilot" not in out.stderr + out.stdout
