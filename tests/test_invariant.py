"""O_inf: invariance checked numerically, the general and decoupled algorithms agree, disk cache."""

import numpy as np
import pytest
from scipy.optimize import linprog

from companion.control import invariant
from companion.control.invariant import (CACHE_ENV_VAR, cached_maximal_invariant_set, closed_loop_constraints,
                                 decoupled_maximal_invariant_set, lqr, maximal_invariant_set)
from companion.control.model import linear_model
from companion.control.tuning import Tuning


@pytest.fixture(scope="module", params=["box", "coupled"])
def design(request):
    """The per-axis box constraints (decoupled path) and the MPC's own set with the thrust/tilt
    coupling rows, which tie the three axes together (general 6-D path)."""
    t = Tuning()
    model = linear_model(t.mass_kg, t.ts_s)
    lq = lqr(model.a, model.b, t.q, t.r)
    polytope = t.input_polytope if request.param == "coupled" else None
    f_mat, f_vec = closed_loop_constraints(lq.k, lq.a_cl, t.x_max, t.u_min, t.u_max, t.u_rate_max_per_s * t.ts_s,
                                           u_polytope=polytope)
    return t, lq, f_mat, f_vec, decoupled_maximal_invariant_set(lq.a_cl, f_mat, f_vec)


def sample_inside(poly, rng, count):
    """Points of the polytope by rejection from its bounding box (found by LP)."""
    n = poly.h_mat.shape[1]
    lo, hi = np.empty(n), np.empty(n)
    for i in range(n):
        e = np.eye(n)[i]
        hi[i] = invariant._lp_max(e, poly.h_mat, poly.h_vec)
        lo[i] = -invariant._lp_max(-e, poly.h_mat, poly.h_vec)
    points = []
    while len(points) < count:
        cand = rng.uniform(lo, hi, size=(20000, n))
        points.extend(cand[np.all(cand @ poly.h_mat.T <= poly.h_vec, axis=1)])
    return np.array(points[:count]), lo, hi


def test_sampled_points_stay_inside_and_respect_every_constraint(design):
    t, lq, f_mat, f_vec, poly = design
    points, _, _ = sample_inside(poly, np.random.default_rng(1), 3000)
    x = points.copy()
    for _ in range(60):
        assert np.all(x @ poly.h_mat.T <= poly.h_vec + 1e-9)
        assert np.all(x @ f_mat.T <= f_vec + 1e-9)  # state, input and input-rate constraints
        x = x @ lq.a_cl.T


def test_it_is_maximal_points_just_outside_a_facet_violate_a_constraint_later(design):
    t, lq, f_mat, f_vec, poly = design
    for i in range(poly.facets):
        res = linprog(-poly.h_mat[i], A_ub=poly.h_mat, b_ub=poly.h_vec, bounds=[(None, None)] * 6, method="highs")
        x = res.x + 1e-4 * poly.h_mat[i]  # just beyond facet i
        violated = False
        for _ in range(poly.iterations + 2):
            if np.any(f_mat @ x > f_vec + 1e-9):
                violated = True
                break
            x = lq.a_cl @ x
        assert violated, f"facet {i} is not tight: O_inf is not maximal"


def test_general_algorithm_gives_the_same_set(design):
    t, lq, f_mat, f_vec, poly = design
    general = maximal_invariant_set(lq.a_cl, f_mat, f_vec)
    assert general.facets == poly.facets
    # same support function in every facet direction of either set
    for direction in np.vstack([poly.h_mat, general.h_mat]):
        a = invariant._lp_max(direction, poly.h_mat, poly.h_vec)
        b = invariant._lp_max(direction, general.h_mat, general.h_vec)
        assert a == pytest.approx(b, rel=1e-6, abs=1e-9)


def test_input_constraints_bind_and_the_set_is_smaller_than_the_state_box(design):
    t, lq, f_mat, f_vec, poly = design
    _, lo, hi = sample_inside(poly, np.random.default_rng(0), 1)
    assert np.all(hi[:3] < 1.0)  # far smaller than the 1000 m box: the tilt/thrust limits bind
    assert poly.facets >= 12  # at least the 2-D polygon of each axis


def test_cache_is_written_read_and_keyed(design, tmp_path, monkeypatch):
    t, lq, f_mat, f_vec, poly = design
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    first = cached_maximal_invariant_set(lq.a_cl, f_mat, f_vec)
    files = list(tmp_path.glob("oinf-*.npz"))
    assert len(files) == 1
    calls = []
    monkeypatch.setattr(invariant, "decoupled_maximal_invariant_set", lambda *a: calls.append(a))
    second = cached_maximal_invariant_set(lq.a_cl, f_mat, f_vec)
    assert not calls and np.array_equal(first.h_mat, second.h_mat)
    assert invariant.cache_key(lq.a_cl, f_mat, f_vec * 0.9) != invariant.cache_key(lq.a_cl, f_mat, f_vec)


def test_cache_dir_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert invariant.cache_dir() == tmp_path / "px4-mpc-companion"


def test_empty_constraint_set_raises():
    with pytest.raises(invariant.InvariantSetError):
        maximal_invariant_set(np.eye(1) * 0.5, np.array([[1.0], [-1.0]]), np.array([-1.0, 2.0]))


def test_the_terminal_cost_is_the_lqr_laws_cost_to_go_with_the_input_change_cost():
    """P_S against a simulation of the law: sum the stage cost, input changes included, along
    u = -K x from random states. S = 0 gives the DARE's P."""
    from companion.control.invariant import lqr_cost_to_go
    from companion.control.model import attitude_model
    t = Tuning()
    model = attitude_model(t.mass_kg, t.ts_s, t.attitude_time_constant_s)
    q = np.zeros((8, 8))
    q[:6, :6] = t.q
    design = lqr(model.a, model.b, q, t.r)
    np.testing.assert_allclose(lqr_cost_to_go(design, q, t.r, np.zeros((3, 3))), design.p,
                               rtol=1e-9, atol=1e-9)
    s = np.diag([2.0, 3.0, 0.05])
    p_s = lqr_cost_to_go(design, q, t.r, s)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x0 = rng.normal(size=8)
        x, u, cost = x0, -design.k @ x0, 0.0
        for _ in range(3000):
            x_next = design.a_cl @ x
            u_next = -design.k @ x_next
            cost += x @ q @ x + u @ t.r @ u + (u_next - u) @ s @ (u_next - u)
            x, u = x_next, u_next
        assert x0 @ p_s @ x0 == pytest.approx(cost, rel=1e-9)
        assert x0 @ p_s @ x0 > x0 @ design.p @ x0      # the changes cost something
