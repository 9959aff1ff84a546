"""The solve-time benchmark: its plant (the linear model with the input delay the MPC compensates
for and the attitude lag it models), its closed loop and its first-move accuracy figure."""

import dataclasses

import numpy as np
import pytest

from companion.evaluation.bench import TIGHT_EPS, DelayedPlant, first_move_accuracy, fly_closed_loop
from companion.control.factory import make_controller
from companion.control.model import GRAVITY_MPS2, linear_model, step
from companion.control.tuning import Tuning, load_tuning


def test_without_delay_the_plant_is_the_zoh_model():
    plant, model = DelayedPlant(1.0, 0.0), linear_model(1.0, 0.05, "zoh")
    rng = np.random.default_rng(1)
    x = y = np.zeros(6)
    for k in range(10):
        u, d = rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3)
        x = plant.advance(x, k * 0.05, 0.05, u, d)
        y = step(model, y, u, d)
    np.testing.assert_allclose(x, y, atol=1e-12)


def test_an_input_takes_effect_after_the_delay():
    """0.06 s delay at 0.05 s steps: over [t_k, t_k + 0.01) u_{k-2} acts, then u_{k-1}."""
    plant = DelayedPlant(1.0, 0.06)
    first, rest = linear_model(1.0, 0.01, "zoh"), linear_model(1.0, 0.04, "zoh")
    inputs = [np.array([0.1, -0.2, 0.5]) * (k + 1) for k in range(6)]
    x = y = np.zeros(6)
    zero = np.zeros(3)
    for k, u in enumerate(inputs):
        x = plant.advance(x, k * 0.05, 0.05, u, zero)
        y = step(first, y, inputs[k - 2] if k >= 2 else zero, zero)
        y = step(rest, y, inputs[k - 1] if k >= 1 else zero, zero)
        if k == 0:
            np.testing.assert_allclose(x, 0.0)  # nothing sent has arrived yet
    np.testing.assert_allclose(x, y, atol=1e-12)


def test_the_attitude_lags_its_delayed_setpoint_and_the_thrust_has_its_own_delay():
    """Closed form from rest: a roll setpoint held from t = 0, taking effect after L and followed
    as a first-order lag of tau, gives v_e(t) = g roll (s - tau (1 - exp(-s / tau))), s = t - L;
    a thrust step taking effect after L_T gives v_d(t) = -dc (t - L_T) / m."""
    tau, delay, thrust_delay, mass = 0.15, 0.1, 0.03, 1.2
    plant = DelayedPlant(mass, delay, tau, thrust_delay)
    roll, dc = 0.2, 0.6
    x = np.zeros(6)
    for k in range(12):
        x = plant.advance(x, k * 0.05, 0.05, np.array([roll, 0.0, dc]), np.zeros(3))
    t = 12 * 0.05
    s = t - delay
    assert x[4] == pytest.approx(GRAVITY_MPS2 * roll * (s - tau * (1.0 - np.exp(-s / tau))), rel=1e-9)
    assert x[5] == pytest.approx(-dc * (t - thrust_delay) / mass, rel=1e-9)
    assert x[3] == pytest.approx(0.0, abs=1e-12)


def test_the_default_profile_settles_on_its_bench_plant():
    """The plant is the one the default model describes, so the loop holds still between the
    steps (on a plant without the attitude lag it limit-cycled at +-30 deg, and the solve times
    the bench reported were that cycle's)."""
    t = dataclasses.replace(load_tuning("default"), horizon_steps=20)
    steps = list(fly_closed_loop(make_controller("mpc", t), t, 200))
    per_s = round(1.0 / t.control_dt_s)
    for step_s in (0, 5):   # 2-3.75 s after each step: settled, and before the next one's preview
        hold = steps[(step_s + 2) * per_s:int((step_s + 3.75) * per_s)]
        tilt = np.degrees(np.abs(np.array([out.u[:2] for *_, out, _ in hold])))
        assert tilt.max() < 3.0, (step_s, tilt.max())


def test_the_flown_loop_feeds_each_output_back_as_the_next_last_input():
    t = dataclasses.replace(Tuning(), horizon_steps=10)
    steps = list(fly_closed_loop(make_controller("mpc", t), t, 40))
    assert len(steps) == 40
    for (_, _, _, out, seconds), (x, _, u_prev, _, _) in zip(steps, steps[1:]):
        np.testing.assert_array_equal(u_prev, out.u)
        assert seconds > 0.0
    assert np.abs(steps[-1][0][:3]).max() > 0.1  # the step reference moved it


def test_first_move_accuracy_is_zero_against_itself_and_not_at_a_loose_tolerance():
    """At the tight tolerance itself the two solves agree; at 1e-2 they do not (it can fail)."""
    t = dataclasses.replace(Tuning(), horizon_steps=10, time_budget_s=10.0, osqp_max_iter=400_000)
    exact = first_move_accuracy(dataclasses.replace(t, osqp_eps_abs=TIGHT_EPS, osqp_eps_rel=TIGHT_EPS), "mpc", 60)
    loose = first_move_accuracy(dataclasses.replace(t, osqp_eps_abs=1e-2, osqp_eps_rel=1e-2), "mpc", 60)
    assert max(exact.values()) < 1e-4
    assert loose["max_dc_n"] > 10 * exact["max_dc_n"] and loose["max_dc_n"] > 1e-3


def test_the_qp_cost_matrix_stores_no_zeros():
    """Every stored entry of P is one OSQP factorises and multiplies on every iteration."""
    controller = make_controller("mpc", dataclasses.replace(Tuning(), horizon_steps=20))
    p = controller._p_mat
    assert p.nnz > 0 and np.count_nonzero(p.data) == p.nnz
