"""The PID baseline is PX4's mc_pos_control: fed what PX4's position controller read in five
PX4 SITL flights of the paper step (its estimate at 125 Hz and the position setpoint), our
PidController asks for the acceleration PX4's asked for (tests/data/px4-position).

The integrator's state when a log starts is not logged, so each signal's mean over the
second before the step is taken off both (the integral term is the only constant between
them: with no limit reached, it adds the same increments to both).
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companion.control.baselines import PidController
from companion.control.model import GRAVITY_MPS2
from companion.control.tuning import Tuning

DATA = Path(__file__).parent / "data" / "px4-position"
FLIGHTS = sorted(DATA.glob("flight-*.csv"))


def read_flight(path: Path) -> dict[str, np.ndarray]:
    rows: dict[str, list] = {"est": [], "acc": [], "ref": []}
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            rows[r["kind"]].append([float(r["t_s"])] + [float(r[k]) for k in "abcdef" if r[k]])
    return {k: np.array(v) for k, v in rows.items()}


def replay(flight: dict[str, np.ndarray], deriv_lp_hz: float) -> np.ndarray:
    """Our PID at every estimate PX4 read, at its rate, the tilt-rate band off (PX4 has none):
    the NED acceleration (m/s²) each output asks for, one row per estimate."""
    est, ref = flight["est"], flight["ref"]
    tuning = dataclasses.replace(Tuning(), control_dt_s=float(np.median(np.diff(est[:, 0]))),
                                 tilt_rate_max_degps=1e6, dc_rate_max_nps=1e6,
                                 pid_vel_deriv_lp_hz=deriv_lp_hz)
    pid = PidController(tuning)
    u, out = np.zeros(3), []
    for row in est:
        sp = ref[np.searchsorted(ref[:, 0], row[0], side="right") - 1, 1:4]
        u = pid.step(row[1:7], np.r_[sp, 0.0, 0.0, 0.0][None], u).u
        a_d = -u[2] / tuning.mass_kg
        # the input asks for the horizontal acceleration a (g - a_d) / g (the thrust vector)
        scale = GRAVITY_MPS2 * GRAVITY_MPS2 / (GRAVITY_MPS2 - a_d)
        out.append((-u[1] * scale, u[0] * scale, a_d))
    return np.array(out)


def agreement(flight: dict[str, np.ndarray], deriv_lp_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Per axis n, e, d: correlation and RMS difference (m/s²) of ours against PX4's logged
    acceleration setpoint, from 1 s into the log (each published setpoint against our output
    for the latest estimate before it)."""
    ours_all, acc, est = replay(flight, deriv_lp_hz), flight["acc"], flight["est"]
    i = np.searchsorted(est[:, 0], acc[:, 0], side="right") - 1
    use = (i >= 0) & (acc[:, 0] > est[0, 0] + 1.0)
    ours, px4, t = ours_all[i[use]], acc[use, 1:4], acc[use, 0]
    before = t < flight["ref"][1, 0] - 0.3
    ours, px4 = ours - ours[before].mean(axis=0), px4 - px4[before].mean(axis=0)
    corr = np.array([np.corrcoef(ours[:, k], px4[:, k])[0, 1] for k in range(3)])
    return corr, np.sqrt(np.mean((ours - px4) ** 2, axis=0))


def test_the_flights_are_there_and_hold_a_step():
    assert len(FLIGHTS) == 5
    for path in FLIGHTS:
        f = read_flight(path)
        assert len(f["est"]) > 900 and len(f["acc"]) > 60
        assert np.abs(f["ref"][1, 1:4] - f["ref"][0, 1:4]) == pytest.approx([1.0, 1.0, 1.0], abs=1e-6)


@pytest.mark.parametrize("path", FLIGHTS, ids=lambda p: p.stem)
def test_our_pid_asks_for_the_acceleration_px4s_position_controller_asked_for(path):
    corr, rms = agreement(read_flight(path), deriv_lp_hz=Tuning().pid_vel_deriv_lp_hz)
    print(f"\n{path.stem}: corr n/e/d {corr.round(4)}, RMS difference {rms.round(3)} m/s²")
    assert np.all(corr[:2] > 0.999) and np.all(rms[:2] < 0.03), (corr, rms)   # n, e
    assert corr[2] > 0.995 and rms[2] < 0.06, (corr, rms)                       # d


def test_without_px4s_derivative_filter_it_does_not():
    """The check can tell: the D term on the raw difference (MPC_VELD_LP off) misses on the
    horizontal axes of every flight."""
    for path in FLIGHTS:
        corr, rms = agreement(read_flight(path), deriv_lp_hz=0.0)
        assert min(corr[:2]) < 0.999 and max(rms[:2]) > 0.1, (path.stem, corr, rms)
