"""Baselines: PX4-style cascaded PID and saturated LQR."""

import dataclasses
import math

import numpy as np
import pytest

from companion.control.baselines import LqrController, PidController, _acceleration_to_input
from companion.control.model import GRAVITY_MPS2
from companion.control.tuning import Tuning


def test_acceleration_to_tilt_signs_and_tilt_limit():
    # The input is the model's: the acceleration asked for, over g (the setpoint conversion
    # turns it into the thrust vector)
    roll, pitch, dc = _acceleration_to_input(np.array([1.0, 0.0, 0.0]), 1.0, math.radians(45))
    assert pitch == pytest.approx(-1.0 / GRAVITY_MPS2) and abs(roll) < 1e-12  # north: nose down
    roll, pitch, dc = _acceleration_to_input(np.array([0.0, 1.0, -2.0]), 2.0, math.radians(45))
    assert roll > 0 and dc == 4.0  # east: right roll; up: more thrust (dc = -m a_d)
    # PX4 projects the collective on the tilted direction: climbing at 2 m/s^2, the direction
    # (0, -1, g) gives (g + 2) / g m/s^2 east
    assert roll * GRAVITY_MPS2 == pytest.approx((GRAVITY_MPS2 + 2.0) / GRAVITY_MPS2)
    # PX4's tilt limit on the thrust direction: 20 deg at most, whatever is asked
    roll, pitch, _ = _acceleration_to_input(np.array([100.0, 0.0, 0.0]), 1.0, math.radians(20))
    assert math.degrees(math.atan(-pitch)) == pytest.approx(20.0, abs=1e-9)


def test_pid_integrator_is_held_while_saturated():
    t = Tuning()
    pid = PidController(t)
    u = np.zeros(3)
    for _ in range(400):  # 20 s pinned 500 m away: outputs saturate
        out = pid.step(np.zeros(6), np.array([500.0, 0, -500.0, 0, 0, 0]), u)
        u = out.u
    assert abs(pid._vel_int[2]) <= GRAVITY_MPS2 + 1e-12
    # tracking anti-windup keeps the horizontal integral near what the saturated output produces
    assert abs(pid._vel_int[0]) < 2 * GRAVITY_MPS2 * math.tan(math.radians(t.tilt_abs_max_deg))
    tilt = math.radians(t.tilt_abs_max_deg)
    # full tilt north kept as the horizontal margin, and the most thrust the rotors leave at that tilt
    assert u[1] == pytest.approx(-tilt) and u[0] == pytest.approx(0.0, abs=1e-9)
    assert u[2] == pytest.approx(t.thrust_usable_n - t.weight_n - t.thrust_tilt_coupling_n_per_rad * tilt)


def test_pid_reset_and_lqr_law():
    t = Tuning()
    pid = PidController(t)
    pid.step(np.zeros(6), np.array([1.0, 0, 0, 0, 0, 0]), np.zeros(3))
    assert np.any(pid._vel_int != 0)
    pid.reset()
    assert np.all(pid._vel_int == 0)
    lqr = LqrController(dataclasses.replace(t, latency_s=0.0))
    x = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(lqr.step(x, np.zeros(6), -lqr.k @ x).u, -lqr.k @ x)


# --- the preview the MPC gets, given to the baselines ------------------------------------------

def _preview_design(t: Tuning):
    from companion.control.baselines import PreviewFeedForward
    from companion.control.invariant import lqr
    from companion.control.model import linear_model
    model = linear_model(t.mass_kg, t.control_dt_s, t.discretisation)
    design = lqr(model.a, model.b, t.q, t.r)
    return model, design, PreviewFeedForward(model.a, model.b, t.q, t.r, design.p, design.a_cl)


def test_preview_feed_forward_of_a_standing_reference_is_k_r():
    t = Tuning()
    _, design, ff = _preview_design(t)
    r = np.array([0.3, -0.2, -1.0, 0.0, 0.0, 0.0])  # a hover point: an equilibrium with u = 0
    assert np.allclose(ff(np.tile(r, (40, 1))), design.k @ r, atol=1e-9)


def test_preview_lqr_is_the_first_move_of_the_long_horizon_tracking_problem():
    """Against a second construction: the LQ tracking problem over 400 steps with terminal cost
    P, solved as one least-squares problem in the inputs (no Riccati recursion)."""
    t = Tuning()
    model, design, ff = _preview_design(t)
    a, b, q, r_cost, p = model.a, model.b, t.q, t.r, design.p
    horizon, n, m = 400, 6, 3
    x0 = np.array([0.1, 0.0, -0.05, 0.0, 0.2, 0.0])
    ref = np.zeros((horizon + 1, n))
    ref[15:, 0] = 1.0   # a north step 15 steps ahead
    ref[30:, 2] = -0.5  # and a climb later
    # x_k = A^k x0 + sum_j A^(k-1-j) B u_j: stack the prediction as X = Phi x0 + Gamma U
    phi = np.vstack([np.linalg.matrix_power(a, k) for k in range(1, horizon + 1)])
    gamma = np.zeros((horizon * n, horizon * m))
    for k in range(1, horizon + 1):
        for j in range(k):
            gamma[(k - 1) * n:k * n, j * m:(j + 1) * m] = np.linalg.matrix_power(a, k - 1 - j) @ b
    weights = [q] * (horizon - 1) + [p]
    sqrt_w = np.zeros((horizon * n, horizon * n))
    for k, w in enumerate(weights):
        sqrt_w[k * n:(k + 1) * n, k * n:(k + 1) * n] = np.linalg.cholesky(w).T
    sqrt_r = np.kron(np.eye(horizon), np.linalg.cholesky(r_cost).T)
    lhs = np.vstack([sqrt_w @ gamma, sqrt_r])
    rhs = np.concatenate([sqrt_w @ (ref[1:].ravel() - phi @ x0), np.zeros(horizon * m)])
    u_opt = np.linalg.lstsq(lhs, rhs, rcond=None)[0][:m]
    u_preview = -design.k @ x0 + ff(ref[1:])
    assert np.allclose(u_preview, u_opt, atol=1e-6)


def test_the_baselines_with_preview_start_before_the_step():
    t = Tuning()
    rows = np.zeros((t.horizon_steps + 1, 6))
    rows[4:, 0] = 0.3  # a 0.3 m north step 0.4 s ahead (rows ts_s apart)
    for name, controller in (("lqr", LqrController), ("pid", PidController)):
        blind = controller(t).step(np.zeros(6), rows, np.zeros(3)).u
        seeing = controller(t, preview=True).step(np.zeros(6), rows, np.zeros(3)).u
        assert np.allclose(blind, 0.0), name
        assert seeing[1] < -1e-3, name  # pitch nose down: moving north already


@pytest.mark.parametrize("cutoff_hz", [5.0, 0.0])
def test_pid_d_term_acts_on_the_velocity_difference_low_passed_as_mc_pos_control(cutoff_hz):
    """Only the D term on (P negligible, I off, no tilt-rate band): a north velocity ramp of 0.5 m/s² asks
    for a pitch of -D * vel_dot / g, with vel_dot PX4's AlphaFilter of the difference: after k
    differences 0.5 (1 - (1 - alpha)^k), alpha = dt / (dt + 1 / (2 pi f_c)); f_c = 0: 0.5."""
    dt = 0.05
    t = dataclasses.replace(Tuning(), pid_xy_pos_p_per_s=0.0, pid_xy_vel_p_per_s=1e-12,
                            pid_xy_vel_i_per_s2=0.0, pid_xy_vel_d=1.0,
                            pid_vel_deriv_lp_hz=cutoff_hz, tilt_rate_max_degps=1e6)
    pid = PidController(t)
    alpha = dt / (dt + 1 / (2 * math.pi * cutoff_hz)) if cutoff_hz else 1.0
    hold = np.zeros((1, 6))
    u = np.zeros(3)
    for k in range(8):
        x = np.array([0.0, 0.0, 0.0, 0.5 * k * dt, 0.0, 0.0])
        u = pid.step(x, hold, u).u
        want = 0.5 * (1 - (1 - alpha) ** k)
        assert u[1] == pytest.approx(want / GRAVITY_MPS2, abs=1e-12), k


def test_no_velocity_p_is_refused():
    """The horizontal anti-windup divides by it (PX4's minimum is 1.2): 0 would make the
    integrator NaN and the output silently zero."""
    from companion.control.tuning import TuningError, tuning_from_dict
    with pytest.raises(TuningError, match="pid.pid_xy_vel_p_per_s: must be > 0"):
        tuning_from_dict({"pid": {"pid_xy_vel_p_per_s": 0.0}})
