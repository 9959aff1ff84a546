"""Latency compensation: the state is carried over ``tuning.latency_s`` before the controller decides.

A real link has latency the paper's model does not: the state is some milliseconds old when it
arrives, and the inner loop takes some tens of milliseconds to reach a new attitude. The plant
here is the paper's linear model behind a first-order attitude/thrust lag and a transport delay,
which is what the bundled plant and PX4 look like from the companion.
"""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from companion.control.factory import make_controller
from companion.control.invariant import CACHE_ENV_VAR
from companion.control.model import continuous_matrices, linear_model
from companion.control.mpc import MpcController
from companion.control.tuning import Tuning

GOAL = np.array([1.0, 1.0, -1.0, 0.0, 0.0, 0.0])

SIX_STATE = dataclasses.replace(Tuning(), attitude_time_constant_s=0.0, latency_s=0.06,
                                discretisation="euler", input_change_cost_s=((0.0,) * 3,) * 3)
"""The 6-state formulation whose latency compensation these tests check (a delayed linear
plant: no attitude lag to model; no input-change cost, so the first move is the LQR law)."""


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV_VAR, str(tmp_path_factory.mktemp("oinf")))
        yield


def test_first_move_is_the_lqr_law_on_the_state_carried_over_the_latency():
    t = dataclasses.replace(
        SIX_STATE, control_dt_s=0.1, terminal_set="none", pos_abs_max_m=1e6, vel_abs_max_mps=1e6,
        tilt_abs_max_deg=60.0, dc_abs_max_n=1e6, rotor_thrust_max_n=50.0, tilt_rate_max_degps=1e8,
        dc_rate_max_nps=1e8, osqp_eps_abs=1e-9, osqp_eps_rel=1e-9, osqp_max_iter=200000,
        osqp_polish=True, time_budget_s=5.0, horizon_steps=30, latency_s=0.07)
    model = linear_model(t.mass_kg, t.ts_s)
    p = solve_discrete_are(model.a, model.b, t.q, t.r)
    k = np.linalg.solve(t.r + model.b.T @ p @ model.b, model.b.T @ p @ model.a)
    ac, bc, _ = continuous_matrices(t.mass_kg)
    # the exact carry-over, written out: x + latency * (Ac x + Bc u) is exact up to the u term's
    # second order, which is 0.5 * latency^2 * Ac Bc u
    x = np.array([0.04, -0.03, 0.02, 0.1, -0.05, 0.02])
    u_prev = np.array([0.02, -0.01, 0.3])
    lat = t.latency_s
    x_carried = x + lat * (ac @ x + bc @ u_prev) + 0.5 * lat**2 * (ac @ bc @ u_prev)
    out = MpcController(t).step(x, np.zeros(6), u_prev)
    np.testing.assert_allclose(out.predicted_x[0], x_carried, atol=1e-9)
    np.testing.assert_allclose(out.u, -k @ x_carried, atol=1e-5)


def fly_laggy(tuning: Tuning, name: str, seconds: float = 8.0, tau_s: float = 0.05,
              delay_s: float = 0.05, dt_s: float = 0.005):
    """Linear model behind a first-order input lag ``tau_s`` and a transport delay ``delay_s``."""
    controller = make_controller(name, dataclasses.replace(tuning, time_budget_s=1.0))
    ac, bc, _ = continuous_matrices(tuning.mass_kg)
    per_control = int(round(tuning.control_dt_s / dt_s))
    queue = [np.zeros(3)] * int(round(delay_s / dt_s))
    x, u_applied, u_cmd = np.zeros(6), np.zeros(3), np.zeros(3)
    tilts = []
    for k in range(int(round(seconds / dt_s))):
        if k % per_control == 0:
            u_cmd = controller.step(x, GOAL, u_cmd).u
            tilts.append(u_cmd[:2].copy())
        queue.append(u_cmd)
        u_applied = u_applied + dt_s / tau_s * (queue.pop(0) - u_applied)
        x = x + dt_s * (ac @ x + bc @ u_applied)
    return x, np.degrees(np.array(tilts))


@pytest.mark.parametrize("name", ["mpc", "mpc-offset-free", "lqr"])
def test_without_compensation_the_default_costs_limit_cycle_and_with_it_they_settle(name):
    _, tilts_raw = fly_laggy(dataclasses.replace(SIX_STATE, latency_s=0.0), name)
    x, tilts = fly_laggy(SIX_STATE, name)
    tail = len(tilts) // 2
    assert tilts_raw[tail:].std(axis=0).max() > 5.0  # a sustained roll/pitch oscillation
    assert tilts[tail:].std(axis=0).max() < 0.5
    assert np.abs(x[:3] - GOAL[:3]).max() < 0.01


def test_the_observer_does_not_mistake_the_latency_for_a_disturbance():
    """A plant whose input (every channel, the thrust too) acts ``latency_s`` late, in calm air,
    flown through a step: the latency-aware filter keeps its disturbance estimate near zero;
    one that ignores the delay reads the late response as wind."""
    from companion.control.observer import DisturbanceObserver

    def peak_spurious_estimate(latency_model_s: float) -> float:
        t = dataclasses.replace(SIX_STATE, latency_s=latency_model_s,
                                thrust_latency_s=latency_model_s)
        obs = DisturbanceObserver(t)
        lat, dt = 0.03, t.control_dt_s   # the plant's true latency, within one period
        early, late = linear_model(t.mass_kg, lat, "zoh"), linear_model(t.mass_kg, dt - lat, "zoh")
        x, u_old, peak = np.zeros(6), np.zeros(3), 0.0
        for k in range(60):
            u = np.array([0.3, -0.3, 2.0]) if 5 <= k < 15 else np.zeros(3)   # a manoeuvre
            x = late.a @ (early.a @ x + early.b @ u_old) + late.b @ u
            u_old = u
            obs.update(x, u)
            peak = max(peak, np.abs(obs.disturbance_mps2).max())
        return peak

    assert peak_spurious_estimate(0.03) < 1e-6
    assert peak_spurious_estimate(0.0) > 0.05   # m/s^2: the unaware filter sees wind
