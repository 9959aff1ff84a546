"""The paper's own setup: the linear model as the plant, winds as forces, hover -> (1, 1, 1) m.

NED: "(1, 1, 1)" is 1 m north, 1 m east and 1 m up, i.e. pos_d = -1.
"""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from companion.evaluation.bench import paper_wind_force_n
from companion.control.factory import make_controller
from companion.control.invariant import CACHE_ENV_VAR
from companion.control.model import continuous_matrices, linear_model, step
from companion.control.tuning import Tuning, load_tuning

GOAL = np.array([1.0, 1.0, -1.0, 0.0, 0.0, 0.0])
WIND_CASES = ("constant", "gust", "gaussian")


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV_VAR, str(tmp_path_factory.mktemp("oinf")))
        yield


def fly(tuning, name, case, seconds=5.0, seed=0):
    # a generous wall-time budget: on a loaded machine the test must not depend on the clock
    # the paper's ideal attitude loop: no latency to bridge
    tuning = dataclasses.replace(tuning, time_budget_s=1.0, latency_s=0.0)
    controller = make_controller(name, tuning)
    plant = linear_model(tuning.mass_kg, tuning.control_dt_s, "zoh")
    rng = np.random.default_rng(seed)
    x, u = np.zeros(6), np.zeros(3)
    xs, outs, us_prev = [x], [], []
    for k in range(int(round(seconds / tuning.control_dt_s))):
        out = controller.step(x, GOAL, u)
        us_prev.append(u)
        outs.append(out)
        u = out.u
        x = step(plant, x, u, paper_wind_force_n(case, k * tuning.control_dt_s, rng) / tuning.mass_kg)
        xs.append(x)
    return controller, np.array(xs), outs, np.array(us_prev)


def rise_time_s(trace, goal, dt):
    frac = trace / goal
    return (np.argmax(frac >= 0.9) - np.argmax(frac >= 0.1)) * dt


@pytest.mark.parametrize("profile", ["default", "paper"])
@pytest.mark.parametrize("case", WIND_CASES)
def test_paper_properties_hold_in_every_wind(profile, case):
    t = load_tuning(profile)
    if t.attitude_time_constant_s > 0:   # the ideal plant has no attitude lag to model
        t = dataclasses.replace(t, attitude_time_constant_s=0.0, latency_s=0.06,
                                discretisation="euler")
    controller, xs, outs, u_prev = fly(t, "mpc", case)
    us = np.array([o.u for o in outs])
    before_gust = int(2.5 / t.control_dt_s)  # the step response; the gust case is judged on it too
    for axis in range(3):
        assert rise_time_s(xs[:, axis], GOAL[axis], t.control_dt_s) < 1.0
        assert (xs[:before_gust, axis] / GOAL[axis]).max() - 1.0 <= 0.10  # overshoot <= 10 cm
    # the gust (0.5 m/s^2 for 0.5 s) displaces by at most ~15 cm and is rejected by the end
    assert np.abs(xs[before_gust:, :3] - GOAL[:3]).max() < 0.2
    assert np.abs(xs[-1, :3] - GOAL[:3]).max() < 0.03
    assert all(o.status == "optimal" for o in outs), {o.status for o in outs}  # no infeasible, no relaxed
    assert np.all(us >= t.u_min - 1e-12) and np.all(us <= t.u_max + 1e-12)
    du = np.abs(us - u_prev)
    assert np.all(du <= t.u_rate_max_per_s * t.control_dt_s + 1e-9)
    assert np.all(np.abs(xs[:, 3:]) <= t.vel_abs_max_mps + 1e-3)
    for out in outs:  # predicted moves and x_N in O_inf (hard terminal set)
        pred = out.predicted_x
        assert np.all(np.abs(pred[1:, 3:]) <= t.vel_abs_max_mps + 2e-3)
        assert controller.terminal_contains(pred[-1], GOAL, tol=2e-3)
    assert np.degrees(np.abs(us[:, :2]).max()) > 25.0  # ~30 deg peak tilt, as reported


def test_offset_free_removes_the_constant_wind_offset_and_plain_mpc_keeps_the_analytic_one():
    t = Tuning(attitude_time_constant_s=0.0, latency_s=0.06, discretisation="euler",
               input_change_cost_s=((0.0,) * 3,) * 3)   # the closed form below is without S
    _, xs_free, outs_free, _ = fly(t, "mpc-offset-free", "constant", seconds=10.0)
    assert np.abs(xs_free[-1, :3] - GOAL[:3]).max() < 0.01
    wind_mps2 = np.full(3, 0.1) / t.mass_kg
    np.testing.assert_allclose(outs_free[-1].disturbance_mps2, wind_mps2, atol=2e-3)  # wind estimate

    controller, xs, outs, _ = fly(t, "mpc", "constant", seconds=10.0)
    offset = xs[-1, :3] - GOAL[:3]
    # Near the goal the MPC is unconstrained. Its stages after the first are the ts-model with
    # the DARE's P as cost-to-go (a fixed point of the Riccati recursion), so its first move is
    # one Riccati step over the first stage (one control period, input cost weighted by
    # dt_c / ts): u = -K0 (x - r), K0 = (w R + B1' P B1)^-1 B1' P A1. At equilibrium the input
    # cancels the wind (Bc u = -d) and the position error is -K0_pos^-1 u.
    first = linear_model(t.mass_kg, t.control_dt_s, t.discretisation)
    model = linear_model(t.mass_kg, t.ts_s, t.discretisation)
    p = solve_discrete_are(model.a, model.b, t.q, t.r)
    w = t.control_dt_s / t.ts_s
    k0 = np.linalg.solve(w * t.r + first.b.T @ p @ first.b, first.b.T @ p @ first.a)
    bc = continuous_matrices(t.mass_kg)[1][3:]
    u_eq = np.linalg.solve(bc, -wind_mps2)
    analytic = -np.linalg.solve(k0[:, :3], u_eq)
    assert np.all(np.abs(offset) > 1e-3)
    np.testing.assert_allclose(offset, analytic, rtol=0.05, atol=1e-3)  # OSQP eps 1e-3 on dc
    assert np.abs(analytic).max() < 0.02  # sizes: a few mm to about 1 cm for 0.1 N on 1 kg


@pytest.mark.parametrize("name", ["lqr", "pid"])
def test_baselines_reach_the_goal_in_the_same_loop(name):
    t = Tuning(attitude_time_constant_s=0.0, latency_s=0.06, discretisation="euler")
    _, xs, outs, _ = fly(t, name, "constant", seconds=10.0)
    us = np.array([o.u for o in outs])
    assert np.abs(xs[-1, :3] - GOAL[:3]).max() < (0.02 if name == "lqr" else 0.01)  # PID integrates the wind away
    assert np.all(us >= t.u_min - 1e-12) and np.all(us <= t.u_max + 1e-12)
