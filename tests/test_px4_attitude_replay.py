"""The plant's inner loop held against PX4 SITL's recorded attitude step responses.

PX4's recorded probe runs (tests/data/px4, the plant's package data) are replayed through the
plant's MAVLink session on simulated time, and once over the real wire; each step's t10, t63,
t90 must be within ±15 % of PX4's (the median over its recorded runs) and the overshoot within
5 points. The figures' code is first checked against closed-form responses.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server_harness import PlantProcess, free_udp_port
from sitl_plant.replay import replay
from sitl_plant.step_response import (ProbeRecord, Step, attitude_rms_deg, figures_of, hold_of,
                                      median_figures, probe_steps, read_probe_csv,
                                      reference_records, step_figures)

DATA = Path(__file__).parent / "data" / "px4"
TIME_TOLERANCE = 0.15
OVERSHOOT_TOLERANCE_PTS = 5.0


def within(plant, px4) -> list[str]:
    """What in one step's figures is off PX4's."""
    off = []
    for name in ("t10_ms", "t63_ms", "t90_ms"):
        a, b = getattr(plant, name), getattr(px4, name)
        if not abs(a - b) <= TIME_TOLERANCE * b:
            off.append(f"{name} {a:.0f} vs PX4 {b:.0f}")
    if not abs(plant.overshoot_pct - px4.overshoot_pct) <= OVERSHOOT_TOLERANCE_PTS:
        off.append(f"overshoot {plant.overshoot_pct:.1f} vs PX4 {px4.overshoot_pct:.1f} %")
    return off


# --- the figures themselves, against closed forms -----------------------------------------------

def trace(t: np.ndarray, y: np.ndarray, axis: int) -> np.ndarray:
    other = np.zeros_like(y)
    return np.column_stack([t, y, other] if axis == 0 else [t, other, y])


def test_step_figures_of_a_delayed_first_order_lag():
    dead_s, tau_s = 0.05, 0.2
    t = np.arange(0.0, 1.5, 0.0005)
    y = 10.0 - 20.0 * np.where(t > dead_s, 1 - np.exp(-(t - dead_s) / tau_s), 0.0)  # +10 → -10
    f = step_figures(trace(t + 3.0, y, 1), Step(3.0, 1, 10.0, -10.0), hold_s=1.5)
    assert f.t10_ms == pytest.approx(1e3 * (dead_s + tau_s * math.log(1 / 0.9)), abs=0.6)
    assert f.t63_ms == pytest.approx(1e3 * (dead_s + tau_s * math.log(1 / 0.37)), abs=0.6)
    assert f.t90_ms == pytest.approx(1e3 * (dead_s + tau_s * math.log(10)), abs=0.6)
    assert f.overshoot_pct == 0.0


def test_step_overshoot_of_an_underdamped_second_order_response():
    zeta, wn = 0.5, 20.0
    t = np.arange(0.0, 2.0, 0.0002)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                      * np.sin(wd * t))
    f = step_figures(trace(t, 10.0 * y, 0), Step(0.0, 0, 0.0, 10.0), hold_s=2.0)
    expected = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))   # 16.3 %
    assert f.overshoot_pct == pytest.approx(expected, abs=0.05)


def test_a_trace_that_never_gets_there_has_no_times():
    t = np.arange(0.0, 1.0, 0.01)
    f = step_figures(trace(t, np.full_like(t, 0.5), 0), Step(0.0, 0, 0.0, 10.0), hold_s=1.0)
    assert math.isnan(f.t10_ms) and math.isnan(f.t90_ms)


def test_malformed_probe_files_are_refused_naming_the_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,kind,roll_deg,pitch_deg\n1.0,sp,0,0\n1.1,att,nan,0\n")
    with pytest.raises(ValueError, match=r"bad.csv:3: malformed row"):
        read_probe_csv(bad)
    bad.write_text("time,what\n")
    with pytest.raises(ValueError, match="not a probe CSV"):
        read_probe_csv(bad)


def test_the_test_data_are_the_plants_reference_files():
    files = sorted(p.name for p in DATA.glob("attitude-steps-*deg-px4-sih*.csv"))
    assert len(files) == 9
    assert len(reference_records(10)) == 6 and len(reference_records(25)) == 3
    steps = probe_steps(reference_records(10)[0])
    assert [(s.axis, s.target_deg) for s in steps] == [(0, 10), (0, -10), (0, 0), (1, 10),
                                                       (1, -10), (1, 0)]


# --- the plant against PX4 ----------------------------------------------------------------------

@pytest.mark.parametrize("amplitude_deg", [10, 25])
def test_replayed_through_the_session_every_step_matches_px4(amplitude_deg):
    records = reference_records(amplitude_deg)
    px4, _, _ = median_figures(records)
    flown = replay(records[0])
    plant = figures_of(flown)
    off = {i: within(p, x) for i, (p, x) in enumerate(zip(plant, px4)) if within(p, x)}
    steps = probe_steps(records[0])
    rms = attitude_rms_deg(records[0].attitude, flown.attitude, steps[0].t_s,
                           steps[-1].t_s + hold_of(steps))
    print(f"\n±{amplitude_deg}°: attitude RMS difference over the steps, plant vs PX4 run 1: "
          f"roll {rms[0]:.3f}°, pitch {rms[1]:.3f}°")
    assert off == {}
    assert max(rms) < 0.1 * amplitude_deg


def test_a_slower_inner_loop_is_told_apart_from_px4():
    """The comparison can fail: MC_ROLL_P and MC_PITCH_P halved (a slower vehicle)."""
    records = reference_records(10)
    px4, _, _ = median_figures(records)
    slow = figures_of(replay(records[0], params=(("MC_ROLL_P", "2.0"), ("MC_PITCH_P", "2.0"))))
    assert all(within(p, x) for p, x in zip(slow, px4))


def test_over_the_wire_the_plant_answers_the_probe_as_px4_does(tmp_path):
    """The probe itself (sitl-plant probe), over UDP on loopback, against the plant server in
    real time: the link adds nothing PX4's does not."""
    port = free_udp_port()
    with PlantProcess(offboard_remote_port=port, gcs_remote_port=free_udp_port()):
        out = tmp_path / "probe.csv"
        done = subprocess.run([sys.executable, "-m", "sitl_plant", "probe", "--port", str(port),
                               "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "PX4:" in done.stdout
    px4, _, _ = median_figures(reference_records(10))
    plant = figures_of(read_probe_csv(out))
    medians = [np.median([getattr(f, name) for f in plant]) for name in
               ("t10_ms", "t63_ms", "t90_ms")]
    expected = [np.median([getattr(f, name) for f in px4]) for name in
                ("t10_ms", "t63_ms", "t90_ms")]
    assert medians == pytest.approx(expected, rel=TIME_TOLERANCE)
    assert max(f.overshoot_pct for f in plant) <= OVERSHOOT_TOLERANCE_PTS


def test_probe_record_round_trips_through_its_csv(tmp_path):
    from sitl_plant.probe import write_probe_csv
    record = reference_records(10)[1]
    write_probe_csv(record, str(tmp_path / "x.csv"))
    again = read_probe_csv(tmp_path / "x.csv")
    assert isinstance(again, ProbeRecord)
    np.testing.assert_allclose(again.setpoints, record.setpoints, atol=1e-3)
    np.testing.assert_allclose(again.attitude, record.attitude, atol=1e-3)
