"""End to end: take off, fly the paper mission in each paper wind case and in a breeze, land,
disarm — real MAVSDK, real plant server, errors measured on the plant's ground truth."""

import asyncio
import json
import subprocess
import sys

import numpy as np
import pytest

from companion.evaluation.logs import read_flight_log
from conftest import SPEED, fast_config, fly_on_plant, read_truth, takeoff_point

# (scenario, controller, plant speed factor, bound on the mean |error| per axis over the last
# second of the hold, m). The paper's winds are small (0.1-0.5 N on 1 kg): the MPC ends within
# about a centimetre. The breeze (3 m/s through drag, ~3 N) needs integral action: the
# offset-free MPC removes the offset, the plain MPC keeps one of ~0.17 m east (asserted below).
# The paper's two cases fly in lockstep at full speed (the same flight, faster); the breeze on
# the plant's own clock, as `companion fly` flies.
CASES = [
    ("paper-gust", "mpc", 0.0, 0.05),
    ("paper-gaussian", "mpc", 0.0, 0.05),
    ("breeze", "mpc-offset-free", SPEED, 0.03),
]


@pytest.mark.parametrize("scenario, controller, speed, bound_m", CASES)
def test_paper_mission_lands_on_target(tmp_path, scenario, controller, speed, bound_m):
    summary, plant, _ = asyncio.run(fly_on_plant(tmp_path, scenario=scenario,
                                                 controller=controller, speed=speed,
                                                 lockstep=speed == 0.0))
    assert summary.outcome == "landed", summary.events
    assert summary.mission_completed and summary.landed
    assert not [e for e in summary.events if "limit cycle" in e]      # the MPC flew it all
    assert summary.stats.steps > 100 and summary.stats.solve_ms_p50 > 0.0
    flight = read_flight_log(summary.log_path)
    _assert_landed_on_target(read_truth(plant.log_path), flight, scenario, bound_m)
    # Steps run on a grid of control periods (the reference is sampled on it, so a step in it
    # falls on the same tick whatever the wake-up jitter); the log keeps 6 digits.
    periods = np.diff(flight["t_s"][flight["phase"] == "mission"]) / fast_config().tuning.control_dt_s
    assert np.abs(periods - np.round(periods)).max() < 0.01


def test_plain_mpc_keeps_an_offset_in_the_breeze(tmp_path):
    """Without the observer the breeze leaves the steady offset of the paper's MPC (east: the
    wind blows from the west), which is what the offset-free case above removes."""
    summary, plant, _ = asyncio.run(fly_on_plant(tmp_path, scenario="breeze", controller="mpc",
                                                 speed=0.0, lockstep=True))
    assert summary.outcome == "landed", summary.events
    error = _final_error(read_truth(plant.log_path), read_flight_log(summary.log_path))
    assert error[1] > 0.08, f"final error N/E/D {error.round(3)} m"


def test_demo_without_a_terminal_flies_lands_and_plots(tmp_path):
    """The README's main command (paper mission in paper-constant wind), as a subprocess with
    no TTY: exit 0, the plot, the logs and the summary, and the same error bound."""
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--speed-factor", f"{SPEED:g}",
         "--out", str(out)], capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    assert "outcome: landed" in proc.stdout and "mission complete" in proc.stdout
    assert f"plot: {out / 'flight.png'}" in proc.stdout
    assert (out / "flight.png").stat().st_size > 10_000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "landed" and summary["stats"]["steps"] > 100
    _assert_landed_on_target(read_truth(out / "plant.csv"), read_flight_log(out / "flight.csv"),
                             "paper-constant", 0.15)


def _assert_landed_on_target(truth, flight, scenario, bound_m):
    assert truth["armed"][-1] == 0 and truth["landed"][-1] == 1   # landed and disarmed
    assert "OFFBOARD" in set(truth["mode"]) and truth["sp_rejected_count"][-1] == 0

    error = _final_error(truth, flight)
    assert np.all(error < bound_m), f"final error N/E/D {error.round(3)} m in {scenario}"
    # ... and the vehicle came down near where the mission ended, not somewhere else.
    target = takeoff_point(truth) + np.array([1.0, 1.0, -3.0])
    last = np.array([truth["pos_n_m"][-1], truth["pos_e_m"][-1]])
    assert np.linalg.norm(last - target[:2]) < 1.0   # PX4 LAND drifts a little in wind


def _final_error(truth, flight) -> np.ndarray:
    """|mean position - target| per axis (m) over the last second of the +1 m N/E/up hold, on
    the plant's true state."""
    mission_rows = flight["phase"] == "mission"
    t_end = flight["vehicle_time_s"][mission_rows][-1]
    window = (truth["t_s"] > t_end - 1.0) & (truth["t_s"] <= t_end)
    target = takeoff_point(truth) + np.array([1.0, 1.0, -3.0])
    pos = np.column_stack([truth["pos_n_m"], truth["pos_e_m"], truth["pos_d_m"]])[window]
    return np.abs(pos.mean(axis=0) - target)


def test_an_mpc_that_limit_cycles_hands_over_to_the_pid_and_lands(tmp_path):
    """A vehicle whose attitude loop is 2.5x slower than the default model's (docs/control.md
    1c): the MPC bangs between its tilt bounds, the supervisor sees it and the PID baseline
    flies the rest of the mission: no setpoint near the bound over the last 2 s, and the hold
    ends within 15 cm (the PID is still settling from the swing it took over)."""
    from companion.evaluation.robustness import plant_args

    summary, plant, _ = asyncio.run(fly_on_plant(tmp_path, controller="mpc", speed=0.0,
                                                 lockstep=True, plant_args=plant_args(2.5, 0.0)))
    assert summary.outcome == "landed", summary.events
    handovers = [e for e in summary.events if "limit cycle" in e]
    assert len(handovers) == 1 and "pid flies from here" in handovers[0], summary.events
    flight = read_flight_log(summary.log_path)
    mission = flight["phase"] == "mission"
    status = flight["status"][mission]
    first = int(np.flatnonzero(np.char.startswith(status.astype(str), "fallback: pid"))[0])
    assert all(s.startswith("fallback: pid (limit cycle)") for s in status[first:])
    t = flight["t_s"][mission]
    hold = t >= t[-1] - 2.0
    tilt = np.abs(np.column_stack([flight["u_roll_rad"], flight["u_pitch_rad"]])[mission][hold])
    assert tilt.max() < 0.8 * np.radians(30.0)
    _assert_landed_on_target(read_truth(plant.log_path), flight, "calm", 0.15)
