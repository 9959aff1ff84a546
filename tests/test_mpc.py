"""The MPC: textbook check against LQR, fallback path, outputs always finite and in bounds."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_discrete_are

from companion.evaluation.bench import DelayedPlant
from companion.control.factory import make_controller
from companion.control.interface import limit_thrust_for_tilt
from companion.control.invariant import CACHE_ENV_VAR
from companion.control.model import linear_model
from companion.control.mpc import MpcController
from companion.control.tuning import Tuning


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV_VAR, str(tmp_path_factory.mktemp("oinf")))
        yield


SIX_STATE = dataclasses.replace(Tuning(), attitude_time_constant_s=0.0, latency_s=0.06,
                                discretisation="euler", input_change_cost_s=((0.0,) * 3,) * 3)
"""The paper's 6-state formulation with the default costs (the default profile before it had
the attitude in its model and the input-change cost): the tests that fly the ideal linear plant
use it."""


def unconstrained(**changes) -> Tuning:
    return dataclasses.replace(
        SIX_STATE, control_dt_s=0.1, terminal_set="none", pos_abs_max_m=1e6, vel_abs_max_mps=1e6,
        tilt_abs_max_deg=60.0, dc_abs_max_n=1e6, rotor_thrust_max_n=50.0, tilt_rate_max_degps=1e8,
        dc_rate_max_nps=1e8, osqp_eps_abs=1e-9, osqp_eps_rel=1e-9, osqp_max_iter=200000,
        osqp_polish=True, time_budget_s=5.0, latency_s=0.0, **changes)


@pytest.mark.parametrize("horizon", [1, 5, 30])
def test_unconstrained_first_move_is_minus_k_x(horizon):
    t = unconstrained(horizon_steps=horizon)
    model = linear_model(t.mass_kg, t.ts_s)
    # textbook answer, independent of the code under test
    p = solve_discrete_are(model.a, model.b, t.q, t.r)
    k = np.linalg.solve(t.r + model.b.T @ p @ model.b, model.b.T @ p @ model.a)
    mpc = MpcController(t)
    rng = np.random.default_rng(horizon)
    for _ in range(3):
        x = rng.normal(0, 0.05, 6)
        out = mpc.step(x, np.zeros(6), -k @ x)  # u_prev irrelevant here
        assert out.status == "optimal"
        np.testing.assert_allclose(out.u, -k @ x, atol=1e-5)
        np.testing.assert_allclose(out.predicted_x[0], x, atol=1e-7)


@pytest.mark.parametrize("horizon", [1, 5])
def test_unconstrained_first_move_with_a_first_stage_of_one_control_period(horizon):
    """control_dt_s = 0.05 s < ts_s: the first stage is the model over 0.05 s with its input
    cost weighted 0.05 / 0.1, the later ones the ts model whose cost-to-go is the DARE's P (a
    fixed point of the Riccati recursion), so the first move is one Riccati step:
    u = -K0 x, K0 = (w R + B1' P B1)^-1 B1' P A1 (textbook, independent of the code)."""
    t = dataclasses.replace(unconstrained(horizon_steps=horizon), control_dt_s=0.05)
    model, first = linear_model(t.mass_kg, t.ts_s), linear_model(t.mass_kg, t.control_dt_s)
    p = solve_discrete_are(model.a, model.b, t.q, t.r)
    w = t.control_dt_s / t.ts_s
    k0 = np.linalg.solve(w * t.r + first.b.T @ p @ first.b, first.b.T @ p @ first.a)
    k_ts = np.linalg.solve(t.r + model.b.T @ p @ model.b, model.b.T @ p @ model.a)
    mpc = MpcController(t)
    rng = np.random.default_rng(horizon)
    for _ in range(3):
        x = rng.normal(0, 0.05, 6)
        out = mpc.step(x, np.zeros(6), -k0 @ x)
        assert out.status == "optimal"
        np.testing.assert_allclose(out.u, -k0 @ x, atol=1e-5)
        assert np.abs(k0 @ x - k_ts @ x).max() > 1e-3   # the ts law would be told apart


def test_unconstrained_first_move_with_the_attitude_model_is_minus_k_x():
    """The 8-state model: the first move is the textbook LQR law on (x, the attitude that the
    lag gives from the last setpoint), from scipy's DARE."""
    from companion.control.model import attitude_lag, attitude_model
    t = unconstrained(horizon_steps=10, attitude_time_constant_s=0.15, discretisation="zoh")
    model = attitude_model(t.mass_kg, t.ts_s, t.attitude_time_constant_s)
    q = np.zeros((8, 8))
    q[:6, :6] = t.q
    p = solve_discrete_are(model.a, model.b, q, t.r)
    k = np.linalg.solve(t.r + model.b.T @ p @ model.b, model.b.T @ p @ model.a)
    mpc = MpcController(t)
    assert mpc.nx == 8
    rng = np.random.default_rng(8)
    x, u_prev = rng.normal(0, 0.05, 6), np.array([0.02, -0.03, 0.1])
    attitude, _ = attitude_lag(np.zeros(2), u_prev[:2], t.control_dt_s, 0.15)
    out = mpc.step(x, np.zeros(6), u_prev)
    assert out.status == "optimal"
    np.testing.assert_allclose(out.u, -k @ np.r_[x, attitude], atol=1e-5)


def test_reference_preview_and_tracking_of_a_moving_reference():
    t = unconstrained(horizon_steps=10)
    mpc = MpcController(t)
    still = mpc.step(np.zeros(6), np.zeros(6), np.zeros(3)).u
    mpc.reset()
    ramp = np.array([[0.1 * k * t.ts_s, 0, 0, 0.1, 0, 0] for k in range(11)])
    moving = mpc.step(np.zeros(6), ramp, np.zeros(3))
    assert np.allclose(still, 0, atol=1e-6)
    assert moving.u[1] < -1e-3  # nose down to follow the reference going north
    assert moving.predicted_x.shape == (11, mpc.nx)


def test_far_reference_is_pulled_in_and_flown_at_full_rate():
    t = Tuning()
    mpc = make_controller("mpc", t)
    out = mpc.step(np.array([0, 0, 0, 0, 0, 0.0]), np.array([5.0, -5.0, -5.0, 0, 0, 0]), np.zeros(3))
    du = t.u_rate_max_per_s * t.control_dt_s
    assert np.all(np.abs(out.u) <= du + 1e-12)
    assert np.all(np.abs(out.u) >= du * 0.99)  # a far reference saturates the rate


def test_forced_solver_failure_falls_back_to_saturated_lqr():
    t = dataclasses.replace(Tuning(), osqp_max_iter=1, latency_s=0.0)
    mpc = MpcController(t)
    x = np.array([0.3, -0.2, 0.1, 0.0, 0.5, 0.0])
    out = mpc.step(x, np.zeros(6), np.zeros(3))
    assert out.fallback and out.status.startswith("fallback: ") and out.predicted_x is None
    lo = np.maximum(t.u_min, -t.u_rate_max_per_s * t.control_dt_s)
    hi = np.minimum(t.u_max, t.u_rate_max_per_s * t.control_dt_s)
    expected = np.clip(-mpc._fallback_k @ x, lo, hi)
    np.testing.assert_allclose(out.u, expected)


def test_time_budget_exceeded_falls_back():
    mpc = MpcController(dataclasses.replace(Tuning(), time_budget_s=1e-7))
    out = mpc.step(np.array([1.0, 1, 1, 1, 1, 1]), np.zeros(6), np.zeros(3))
    assert out.fallback and "time limit" in out.status


def test_unreachable_hard_terminal_set_relaxes_instead_of_failing():
    t = dataclasses.replace(Tuning(), time_budget_s=5.0, osqp_max_iter=50000, reference_distance_max_m=math.inf)
    mpc = MpcController(t)
    out = mpc.step(np.zeros(6), np.array([20.0, 0, 0, 0, 0, 0]), np.zeros(3))  # 20 m in 2 s at 2 m/s: no
    assert not out.fallback and out.status == "relaxed: terminal set (primal infeasible)"
    assert out.u[1] < 0  # still heads north


def test_bad_step_arguments_raise():
    mpc = MpcController(Tuning())
    with pytest.raises(ValueError, match="^x:"):
        mpc.step(np.array([math.nan, 0, 0, 0, 0, 0]), np.zeros(6), np.zeros(3))
    with pytest.raises(ValueError, match="^reference:"):
        mpc.step(np.zeros(6), np.zeros(5), np.zeros(3))
    with pytest.raises(ValueError, match="^u_prev:"):
        mpc.step(np.zeros(6), np.zeros(6), np.array([0, math.inf, 0]))
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("mpc2", Tuning())


@pytest.fixture(scope="module")
def controllers(_cache):
    return {name: make_controller(name, Tuning()) for name in ("mpc", "mpc-offset-free", "lqr", "pid")}



@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(["mpc", "mpc-offset-free", "lqr", "pid"]),
    pos=st.lists(st.floats(-2000, 2000), min_size=3, max_size=3),
    vel=st.lists(st.floats(-30, 30), min_size=3, max_size=3),
    ref=st.lists(st.lists(st.floats(-1500, 1500), min_size=6, max_size=6), min_size=1, max_size=30),
    u_prev=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    dc_prev=st.floats(-100, 100),
    repeats=st.integers(1, 3),
)
def test_every_output_is_finite_and_inside_the_input_bounds(controllers, name, pos, vel, ref, u_prev, dc_prev,
                                                           repeats):
    t = Tuning()
    controller = controllers[name]
    x = np.array(pos + vel)
    u = np.array(u_prev[:2] + [dc_prev])
    for _ in range(repeats):
        out = controller.step(x, np.array(ref), u)
        assert out.u.shape == (3,) and np.all(np.isfinite(out.u))
        assert np.all(out.u >= t.u_min - 1e-12) and np.all(out.u <= t.u_max + 1e-12)
        g_mat, g_vec = t.input_polytope
        assert np.all(g_mat @ out.u <= g_vec + 1e-9)  # thrust/tilt coupling
        anchor = limit_thrust_for_tilt(np.clip(u, t.u_min, t.u_max), t)
        assert np.all(np.abs(out.u - anchor) <= t.u_rate_max_per_s * t.control_dt_s + 1e-9)
        u = out.u


@pytest.mark.parametrize("name", ["mpc", "mpc-offset-free"])
@pytest.mark.parametrize("eps_rel, margin", [(1e-4, 0.01), (Tuning().osqp_eps_rel, 0.04)])
def test_velocity_bound_is_met_when_feasible_with_the_scaled_slacks(name, eps_rel, margin):
    """The exact penalty, seen by OSQP through scaled slack variables, still enforces the soft
    |v| <= 2 m/s bound on a long flight that saturates it, to OSQP's tolerance: within 1 cm/s
    at eps_rel = 1e-4 (Euler model, ZOH plant), 4 cm/s at the default 1e-3 (primal residuals
    up to ~1e-3 of the largest row, the 6 N of dc, in each dynamics row up to the bound: 2.0 cm/s
    measured with a uniform 0.1 s grid, 3.2 with the first stage one 0.05 s control period and
    3.9 with a uniform 0.05 s grid — the finer the grid, the more rows the residuals add over)."""
    t = dataclasses.replace(SIX_STATE, latency_s=0.0, time_budget_s=1.0, osqp_eps_rel=eps_rel)
    mpc = make_controller(name, t)
    plant = linear_model(t.mass_kg, t.control_dt_s, "zoh")
    x, u, flown, predicted = np.zeros(6), np.zeros(3), 0.0, 0.0
    for _ in range(int(6.0 / t.control_dt_s)):
        out = mpc.step(x, np.array([10.0, -10.0, -10.0, 0, 0, 0]), u)
        assert out.status == "optimal"
        predicted = max(predicted, np.abs(out.predicted_x[1:, 3:]).max())
        u = out.u
        x = plant.a @ x + plant.b @ u
        flown = max(flown, np.abs(x[3:]).max())
    assert flown > 1.95  # the bound is reached: the test exercises it
    assert flown <= t.vel_abs_max_mps + margin and predicted <= t.vel_abs_max_mps + 2 * margin


def test_warm_started_solution_equals_a_cold_start():
    """After a saturated transient, the warm-started step and a fresh controller agree (the
    fresh one is told the input still in flight over the latency by one step before)."""
    t = dataclasses.replace(SIX_STATE, osqp_eps_abs=1e-6, osqp_eps_rel=1e-6, osqp_max_iter=100000, time_budget_s=5.0)
    warm = MpcController(t)
    plant = linear_model(t.mass_kg, t.control_dt_s, "zoh")
    goal = np.array([1.0, 1.0, -1.0, 0, 0, 0])
    x, u = np.zeros(6), np.zeros(3)
    history = []
    for _ in range(6):
        history.append((x, u))
        u = warm.step(x, goal, u).u
        x = plant.a @ x + plant.b @ u
    ours = warm.step(x, goal, u)
    fresh = MpcController(t)
    x_before, u_before = history[-1]      # 0.06 s of latency over 0.05 s periods: two in flight
    fresh.step(x_before, goal, u_before)
    cold = fresh.step(x, goal, u)
    assert ours.status == cold.status == "optimal"
    np.testing.assert_allclose(ours.u, cold.u, atol=2e-3)
    np.testing.assert_allclose(ours.predicted_x, cold.predicted_x, atol=5e-3)


@pytest.mark.parametrize("name", ["mpc", "mpc-offset-free"])
def test_a_step_far_from_home_is_the_step_at_home(name):
    """The QP's positions are relative to the vehicle: 500 m away the same relative situation
    gives the same answer (absolute positions in the QP made OSQP's relative tolerance, and
    so the answer, depend on the distance from home)."""
    t = dataclasses.replace(Tuning(), time_budget_s=1.0)
    x = np.array([0.3, -0.2, 0.1, 0.5, 0.0, -0.2])
    goal = np.array([1.0, 1.0, -1.0, 0, 0, 0])
    away = np.array([500.0, -300.0, -40.0, 0, 0, 0])
    home, far = make_controller(name, t), make_controller(name, t)
    u_home = u_far = np.zeros(3)
    for _ in range(5):  # a few warm-started steps, through the observer too
        a, b = home.step(x, goal, u_home), far.step(x + away, goal + away, u_far)
        np.testing.assert_allclose(a.u, b.u, atol=1e-6)
        shift = np.r_[away, np.zeros(a.predicted_x.shape[1] - 6)]   # 8 states: roll, pitch too
        np.testing.assert_allclose(a.predicted_x + shift, b.predicted_x, atol=1e-6)
        u_home, u_far = a.u, b.u


def test_the_position_bound_holds_where_it_is_reached():
    """Flying at the 1000 m bound towards a reference beyond it, the vehicle stops at it."""
    t = dataclasses.replace(Tuning(), latency_s=0.0, time_budget_s=1.0)
    mpc = make_controller("mpc", t)
    plant = linear_model(t.mass_kg, t.control_dt_s, "zoh")
    x, u, north = np.array([997.0, 0, -10.0, 0, 0, 0]), np.zeros(3), []
    for _ in range(int(8.0 / t.control_dt_s)):
        out = mpc.step(x, np.array([1010.0, 0, -10.0, 0, 0, 0]), u)
        assert not out.fallback
        u = out.u
        x = plant.a @ x + plant.b @ u
        north.append(x[0])
    assert max(north) <= t.pos_abs_max_m + 0.02
    assert north[-1] > t.pos_abs_max_m - 0.05  # it flew up to the bound, not short of it


def test_the_relaxed_terminal_set_holds_against_a_wind_near_the_tilt_authority():
    """4.8 N of steady wind on 1 kg needs 0.49 rad of the 0.52 rad tilt: the hard terminal set
    is often unreachable and the relaxed retry decides. Knocked 3 m downwind at 1.2 m/s, the
    offset-free MPC must turn back (its relaxed answers at eps_rel 1e-3 eased off the tilt and
    the loop drifted away at 1.8 m/s: FREE_SLACK_EPS_REL)."""
    t = dataclasses.replace(Tuning(), time_budget_s=5.0, osqp_max_iter=200_000)
    mpc = make_controller("mpc-offset-free", t)
    plant = DelayedPlant(t.mass_kg, t.latency_s)
    hover = np.array([0.0, 0.0, -2.0, 0, 0, 0])
    wind = np.array([0.0, 4.8, 0.0]) / t.mass_kg
    x, u, relaxed = hover.copy(), np.zeros(3), 0
    for k in range(200):
        if k == 100:  # the observer has the wind by now
            x = x + np.array([0.0, 3.0, 0.0, 0.0, 1.2, 0.0])
            knocked_to = x[1]
        out = mpc.step(x, hover, u)
        relaxed += out.status.startswith("relaxed")
        u = out.u
        x = plant.advance(x, k * t.control_dt_s, t.control_dt_s, u, wind)
    assert relaxed > 20  # the relaxed retry was flown
    assert x[4] < 0.0 and x[1] < knocked_to + 1.5, (x[1], x[4])  # heading back upwind
