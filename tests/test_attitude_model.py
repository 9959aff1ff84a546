"""The MPC's model with the attitude loop in it: its matrices against closed forms, and its
point — a lagging attitude loop that limit-cycles the 6-state MPC is flown still by the 8-state
one — on a plant simulated here, independently of the model code."""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np
import pytest

from companion.control.factory import make_controller
from companion.control.model import GRAVITY_MPS2, attitude_lag, attitude_model
from companion.control.tuning import load_tuning

TAU_S, DT_S = 0.15, 0.1


def test_zoh_matrices_follow_the_closed_form_of_a_held_roll_setpoint():
    m = attitude_model(1.0, DT_S, TAU_S)
    x = m.a @ np.zeros(8) + m.b @ np.array([0.1, 0.0, 0.0])
    decay = math.exp(-DT_S / TAU_S)
    assert x[6] == pytest.approx(0.1 * (1 - decay))                       # roll
    vel_e = GRAVITY_MPS2 * 0.1 * (DT_S - TAU_S * (1 - decay))              # ∫ g roll dt
    assert x[4] == pytest.approx(vel_e)
    pos_e = GRAVITY_MPS2 * 0.1 * (DT_S ** 2 / 2 - TAU_S * DT_S + TAU_S ** 2 * (1 - decay))
    assert x[1] == pytest.approx(pos_e)
    # pitch up accelerates south; dc up; nothing else moves
    x = m.b @ np.array([0.0, 0.1, 2.0])
    assert x[3] == pytest.approx(-vel_e) and x[5] == pytest.approx(-2.0 * DT_S)
    assert x[4] == 0.0 and x[6] == 0.0


def test_attitude_lag_end_and_mean_match_a_fine_integration():
    end, mean = attitude_lag(np.array([0.2, -0.1]), np.array([-0.1, 0.3]), 0.05, TAU_S)
    y = np.array([0.2, -0.1])
    samples = []
    for _ in range(50000):
        y = y + 1e-6 * (np.array([-0.1, 0.3]) - y) / TAU_S
        samples.append(y)
    np.testing.assert_allclose(end, y, atol=1e-5)
    np.testing.assert_allclose(mean, np.mean(samples, axis=0), atol=1e-5)


def test_terminal_set_of_the_8_state_model_is_invariant_and_admissible():
    tuning = load_tuning("default")
    mpc = make_controller("mpc", tuning)
    assert mpc.nx == 8 and mpc.terminal_set is not None
    k, a_cl = mpc.lqr.k, mpc.lqr.a_cl
    rng = np.random.default_rng(3)
    h, g = mpc.terminal_set.h_mat, mpc.terminal_set.h_vec
    inside = 0
    for _ in range(20000):
        x = rng.uniform(-1, 1, 8) * np.r_[0.3, 0.3, 0.3, 0.8, 0.8, 0.8, 0.3, 0.3]
        if np.all(h @ x <= g):
            inside += 1
            u = -k @ x
            # admissible by the tuning's own bounds, computed here
            assert np.all(u >= tuning.u_min - 1e-9) and np.all(u <= tuning.u_max + 1e-9)
            assert np.all(np.abs(x[6:]) <= math.radians(tuning.tilt_abs_max_deg) + 1e-9)
            nxt = a_cl @ x
            assert np.all(h @ nxt <= g + 1e-7)          # stays inside
            assert np.all(np.abs(-k @ nxt - u) <= tuning.u_rate_max_per_s * tuning.ts_s + 1e-7)
    assert inside > 100


def fly_lagged_plant(tuning, seconds: float = 12.0) -> np.ndarray:
    """North/east/down positions of a point mass whose attitude follows the setpoints as a
    first-order lag (0.15 s) after a 0.1 s delay, controlled every 50 ms: Euler at 1 ms."""
    ctl = make_controller("mpc", tuning)
    dt, every = 0.001, 50
    delay = deque([np.zeros(3)] * 100, maxlen=100)
    pos, vel, att, u = np.array([-1.0, -1.0, 1.0]), np.zeros(3), np.zeros(2), np.zeros(3)
    out = []
    for i in range(int(seconds / dt)):
        if i % every == 0:
            u = ctl.step(np.r_[pos, vel], np.zeros(6), u).u
        delay.append(u)
        acting = delay[0]
        att = att + dt * (acting[:2] - att) / TAU_S
        acc = np.array([-GRAVITY_MPS2 * att[1], GRAVITY_MPS2 * att[0], -acting[2] / 1.0])
        vel = vel + dt * acc
        pos = pos + dt * vel
        out.append(pos.copy())
    return np.array(out)


def test_the_attitude_model_flies_still_where_the_six_state_model_limit_cycles():
    base = dataclasses.replace(load_tuning("default"), latency_s=0.1)
    eight = fly_lagged_plant(dataclasses.replace(base, attitude_time_constant_s=TAU_S))
    six = fly_lagged_plant(dataclasses.replace(base, attitude_time_constant_s=0.0))
    last = slice(-2000, None)
    p2p = lambda p: (p[last].max(axis=0) - p[last].min(axis=0))  # noqa: E731
    assert np.all(p2p(eight) < 0.005) and np.all(np.abs(eight[-1]) < 0.01)
    assert np.max(p2p(six[:, :2])) > 0.05          # the same costs without the lag: ringing


def fopdt_fit(record) -> tuple[float, float]:
    """Least-squares first-order-plus-delay (delay L, time constant tau) of a probe run's six
    normalised attitude steps."""
    from scipy.optimize import least_squares
    from sitl_plant.step_response import hold_of, probe_steps
    steps = probe_steps(record)
    hold = hold_of(steps)

    def residuals(p):
        delay, tau = p
        out = []
        for s in steps:
            a = record.attitude
            w = (a[:, 0] >= s.t_s) & (a[:, 0] < s.t_s + hold)
            t = a[w, 0] - s.t_s
            y = (a[w, 1 + s.axis] - s.start_deg) / (s.target_deg - s.start_deg)
            out.append(y - np.where(t > delay, 1 - np.exp(-(t - delay) / tau), 0.0))
        return np.concatenate(out)

    return tuple(least_squares(residuals, [0.06, 0.15], bounds=([0, 0.01], [0.3, 1])).x)


def test_the_default_profile_is_the_fit_of_px4_sitls_recorded_steps():
    """latency_s and attitude_time_constant_s of the default profile against a fit of PX4 SITL's
    recorded ±10° and ±25° steps (tests/data/px4), within 10 %."""
    from sitl_plant.step_response import reference_records
    fits = np.array([fopdt_fit(r) for amp in (10, 25) for r in reference_records(amp)])
    delay, tau = np.median(fits, axis=0)
    print(f"\nPX4 SITL attitude steps, FOPDT fit over {len(fits)} runs: L {delay:.3f} s, "
          f"tau {tau:.3f} s")
    tuning = load_tuning("default")
    assert tuning.latency_s == pytest.approx(delay, rel=0.1)
    assert tuning.attitude_time_constant_s == pytest.approx(tau, rel=0.1)
