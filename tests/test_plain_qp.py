"""The bench's plain-QP reference is the same model built a second time: where no constraint of
the full MPC is active (a small step, no terminal set), both give the same first move."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.control.mpc import MpcController
from companion.control.tuning import load_tuning
from companion.evaluation.plain_qp import PlainQp


@pytest.mark.parametrize("profile, change_cost", [("default", None), ("paper", None),
                                                 ("default", (2.0, 3.0, 0.05))])
def test_plain_qp_agrees_with_the_mpc_where_no_constraint_binds(profile, change_cost):
    # Both solved to the exact optimum (tight tolerances, polished): at the controller's own
    # tolerance its first move is only within a few per cent of it. With an input-change cost
    # the two build it differently (block rows here, difference operators there).
    tuning = dataclasses.replace(load_tuning(profile), terminal_set="none", osqp_eps_abs=1e-9,
                                 osqp_eps_rel=1e-9, time_budget_s=5.0, osqp_polish=True,
                                 osqp_max_iter=100_000)
    u_prev = np.zeros(3)
    if change_cost is not None:
        tuning = dataclasses.replace(tuning, input_change_cost_s=tuple(
            tuple(v if i == j else 0.0 for j in range(3)) for i, v in enumerate(change_cost)))
        u_prev = np.array([2e-4, -1e-4, 3e-3])        # the change from it is costed
    mpc = MpcController(tuning)
    plain = PlainQp(mpc)
    plain.solver.update_settings(eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=100_000)
    n = tuning.horizon_steps
    reference = np.zeros((n + 1, 6))
    reference[:, :3] = [0.002, -0.0015, -0.0001]     # millimetres: inside every rate bound
    out = mpc.step(np.zeros(6), reference, u_prev)
    assert out.status == "optimal"
    u_plain, iterations = plain.solve(*mpc.qp_inputs)
    assert iterations > 0
    assert u_plain == pytest.approx(out.u, rel=1e-4, abs=1e-9)
    assert np.abs(out.u).max() > 1e-4                 # it did move


def test_plain_qp_sees_the_state_it_is_given():
    tuning = dataclasses.replace(load_tuning("default"), terminal_set="none")
    plain = PlainQp(MpcController(tuning))
    n = tuning.horizon_steps
    x0 = np.zeros(plain.nx)
    x_s = np.zeros((n + 1, plain.nx))
    u_s = np.zeros((n + 1, 3))
    x0[0] = -0.005                                     # 5 mm south of the target
    u, _ = plain.solve(x0, x_s, u_s, np.zeros(3), np.zeros(3))
    x0[0] = 0.005                                      # 5 mm north: the opposite move
    u_north, _ = plain.solve(x0, x_s, u_s, np.zeros(3), np.zeros(3))
    assert np.sign(u[1]) == -np.sign(u_north[1]) and abs(u[1]) > 1e-5
