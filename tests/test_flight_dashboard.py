"""What the UIs show: the rich dashboard's content and the --json lines."""

import io
import json
import math

from rich.console import Console

from companion.flight.dashboard import JsonUI, PlainUI, render
from companion.flight.loop_record import FlightStatus


def _status(**kw):
    base = dict(
        t_s=12.5, phase="mission", stage="mission", mode="OFFBOARD", armed=True,
        link="connected", pos_ned_m=(1.02, 0.97, -2.95), vel_ned_mps=(0.0, 0.1, 0.0),
        ref_ned_m=(1.0, 1.0, -3.0), sp_roll_deg=0.6, sp_pitch_deg=-0.6, sp_yaw_deg=0.0,
        sp_thrust_norm=0.49, dist_ned_mps2=(0.1, 0.0, math.nan), solve_ms_p50=0.8,
        solve_ms_p99=4.2, rate_hz=20.0, missed_deadlines=3, state_age_ms=3.4, waypoint_index=1,
        waypoint_count=2, mission_t_s=4.0, mission_duration_s=8.0, controller="mpc",
        status="optimal", events=("t=1.00s armed",))
    base.update(kw)
    return FlightStatus(**base)


def test_dashboard_shows_state_reference_timing_and_progress():
    console = Console(record=True, width=100)
    console.print(render(_status(), ["t=1.00s armed", "t=3.00s OFFBOARD engaged"], "demo"))
    text = console.export_text()
    for expected in ("+1.02", "-3.00", "+0.02",            # position, reference, error
                     "0.490", "p50 0.80", "p99 4.20", "20.0 Hz, missed 3",
                     "OFFBOARD", "ARMED", "waypoint 2/2, 4.0/8.0 s", "mpc: optimal",
                     "OFFBOARD engaged"):
        assert expected in text, expected


def test_json_lines_are_valid_json_once_per_interval():
    out = io.StringIO()
    ui = JsonUI(out, every_s=3600.0)
    ui.update(_status())
    ui.update(_status(t_s=13.0))                           # within the interval: dropped
    ui.event("t=2.00s watchdog: ...")
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert len(lines) == 2
    assert lines[0]["t_s"] == 12.5 and lines[0]["dist_ned_mps2"][2] is None   # NaN -> null
    assert lines[1] == {"event": "t=2.00s watchdog: ..."}


def test_plain_lines_for_pipes():
    out = io.StringIO()
    ui = PlainUI(out, every_s=3600.0)
    ui.update(_status())
    ui.event("t=5.00s mission complete, descending")
    text = out.getvalue()
    assert "mission" in text and "error +0.02 -0.03 +0.05 m" in text
    assert text.rstrip().endswith("mission complete, descending")
