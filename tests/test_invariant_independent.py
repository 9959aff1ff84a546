"""O_inf against answers the code under test did not produce.

tests/test_invariant.py checks the terminal set against the code's own constraint matrix
(``closed_loop_constraints``), so a constraint missing from that matrix, or a wrong bound in it,
is invisible there. Here:

(a) the MPC's terminal set (``MpcController(tuning).terminal_set``, exactly what the QP uses) is
    compared with a second construction written in this file: the per-axis models derived
    from the physics below, the LQR gain from scipy's DARE, the constraint rows rebuilt from
    the documented limits of :class:`Tuning` (fields, not derived arrays), Gilbert & Tan's
    recursion and an LP redundancy removal of its own. The two sets must have the same facets
    (support functions, both ways), the same radial function in 5000 random directions and
    the same membership of random points away from the boundary.
(b) the code's O_inf routines are run on 1-D and 2-D systems whose O_inf is derived by hand
    (in the comments) and must come out exactly so: interval ends, vertices, and the
    determinedness index.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are
from scipy.optimize import linprog

from companion.control.invariant import (CACHE_ENV_VAR, cached_maximal_invariant_set, closed_loop_constraints,
                                         decoupled_maximal_invariant_set, maximal_invariant_set)
from companion.control.mpc import MpcController
from companion.control.tuning import Tuning, load_tuning

G = 9.80665  # standard gravity, m/s^2 (PX4's CONSTANTS_ONE_G)


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    """A fresh O_inf cache: a set cached by an earlier (other) version of the code must not
    answer for this one."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV_VAR, str(tmp_path_factory.mktemp("oinf")))
        yield


# --- an independent O_inf ------------------------------------------------------------------------

def lp_max(c: np.ndarray, h_mat: np.ndarray, h_vec: np.ndarray) -> float:
    """Support function max c'x over {H x <= h} (inf if unbounded)."""
    res = linprog(-np.asarray(c, float), A_ub=h_mat, b_ub=h_vec, bounds=[(None, None)] * h_mat.shape[1],
                  method="highs")
    if res.status == 3:
        return math.inf
    assert res.status == 0, res.message
    return float(-res.fun)


def prune(h_mat: np.ndarray, h_vec: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Irredundant rows of {H x <= h}: row i goes if, with it removed, max H_i x over the rest
    does not exceed h_i. Rows are scaled to unit length first."""
    norms = np.linalg.norm(h_mat, axis=1)
    h_mat, h_vec = h_mat / norms[:, None], h_vec / norms
    keep = list(range(h_vec.size))
    for i in range(h_vec.size):
        others = [j for j in keep if j != i]
        if lp_max(h_mat[i], h_mat[others], h_vec[others]) <= h_vec[i] + tol * max(1.0, abs(h_vec[i])):
            keep = others
    return h_mat[keep], h_vec[keep]


def gilbert_tan(a_cl: np.ndarray, f_mat: np.ndarray, f_vec: np.ndarray, max_steps: int = 200):
    """O_inf of x+ = A_cl x under F x <= f: O_t = {F A_cl^k x <= f, k = 0..t}, stopping at the
    first t whose rows F A_cl^(t+1) are all implied by O_t (Gilbert & Tan 1991, Thm 2.3).
    Returns (H, h, t)."""
    h_mat, h_vec = f_mat.copy(), f_vec.copy()
    power = np.eye(a_cl.shape[0])
    for t in range(max_steps):
        power = a_cl @ power
        new = f_mat @ power
        if all(lp_max(row, h_mat, h_vec) <= b + 1e-9 * max(1.0, abs(b)) for row, b in zip(new, f_vec)):
            h_mat, h_vec = prune(h_mat, h_vec)
            return h_mat, h_vec, t
        h_mat, h_vec = np.vstack([h_mat, new]), np.concatenate([h_vec, f_vec])
    raise AssertionError("the reference recursion did not terminate")


def zoh(ac: np.ndarray, bc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = bc.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = ac, bc
    phi = expm(block * dt)
    return phi[:n, :n], phi[:n, n:]


@dataclasses.dataclass
class Axis:
    states: tuple[int, ...]  # indices in the MPC's state vector
    input: int  # index in u = (roll, pitch, dc)
    a: np.ndarray
    b: np.ndarray
    x_bound: np.ndarray
    u_lo: float
    u_hi: float
    du: float


def axes_of(t: Tuning) -> list[Axis]:
    """The three decoupled axes of the MPC's model, derived here from the physics.

    Body FRD thrust [0, 0, -T] rotated by roll phi and pitch theta (ZYX, zero yaw) is, to first
    order, T (-theta, phi, -1) in NED: nose down (theta < 0) accelerates north, right roll
    (phi > 0) east, and extra thrust dc accelerates up, dv_d/dt = -dc / m. With an attitude
    time constant tau > 0 the actual attitude follows its setpoint, d theta/dt = (theta_sp -
    theta) / tau, and becomes a state (the MPC orders x = (p_n, p_e, p_d, v_n, v_e, v_d, roll,
    pitch)); the attitude model is always discretised exactly (zero-order hold), the 6-state
    one as ``t.discretisation`` says. Q and R are diagonal, so each axis is its own LQR.
    """
    tau, dt = t.attitude_time_constant_s, t.ts_s
    tilt = math.radians(t.tilt_abs_max_deg)
    weight = t.mass_kg * G
    usable = t.thrust_usable_fraction * t.rotor_count * t.rotor_thrust_max_n
    dc_lo, dc_hi = max(-t.dc_abs_max_n, -weight), min(t.dc_abs_max_n, usable - weight)
    tilt_step = math.radians(t.tilt_rate_max_degps) * dt
    dc_step = t.dc_rate_max_nps * dt
    out = []
    for horizontal, accel_per_rad, pos, vel, att, u_index in (
            (True, -G, 0, 3, 7, 1),   # north: pitch
            (True, +G, 1, 4, 6, 0)):  # east: roll
        if tau > 0:
            ac = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, accel_per_rad], [0.0, 0.0, -1.0 / tau]])
            bc = np.array([[0.0], [0.0], [1.0 / tau]])
            a, b = zoh(ac, bc, dt)
            states, bound = (pos, vel, att), np.array([t.pos_abs_max_m, t.vel_abs_max_mps, tilt])
        else:
            ac = np.array([[0.0, 1.0], [0.0, 0.0]])
            bc = np.array([[0.0], [accel_per_rad]])
            a, b = zoh(ac, bc, dt) if t.discretisation == "zoh" else (np.eye(2) + dt * ac, dt * bc)
            states, bound = (pos, vel), np.array([t.pos_abs_max_m, t.vel_abs_max_mps])
        out.append(Axis(states, u_index, a, b, bound, -tilt, tilt, tilt_step))
    ac = np.array([[0.0, 1.0], [0.0, 0.0]])
    bc = np.array([[0.0], [-1.0 / t.mass_kg]])
    a, b = zoh(ac, bc, dt) if (tau > 0 or t.discretisation == "zoh") else (np.eye(2) + dt * ac, dt * bc)
    out.append(Axis((2, 5), 2, a, b, np.array([t.pos_abs_max_m, t.vel_abs_max_mps]), dc_lo, dc_hi, dc_step))
    return out


def independent_terminal_set(t: Tuning) -> tuple[np.ndarray, np.ndarray, int]:
    """O_inf of the MPC's terminal law u = -K dx under the constraints its predicted moves
    have: |state| <= bound, the input box, and |u+ - u| <= rate * ts_s between consecutive
    steps. The product of the three axes' sets (each axis' rows involve only its states)."""
    q = np.array(t.state_cost_q)
    r = np.array(t.input_cost_r)
    assert np.count_nonzero(q - np.diag(np.diag(q))) == 0 and np.count_nonzero(r - np.diag(np.diag(r))) == 0, \
        "the per-axis construction needs diagonal Q and R"
    nx = 8 if t.attitude_time_constant_s > 0 else 6
    rows, vecs, index = [], [], 0
    for ax in axes_of(t):
        n = len(ax.states)
        q_ax = np.diag([q[i, i] if i < 6 else 0.0 for i in ax.states])  # the attitude is not weighted
        r_ax = np.array([[r[ax.input, ax.input]]])
        p = solve_discrete_are(ax.a, ax.b, q_ax, r_ax)
        k = np.linalg.solve(r_ax + ax.b.T @ p @ ax.b, ax.b.T @ p @ ax.a)
        a_cl = ax.a - ax.b @ k
        eye = np.eye(n)
        step = k @ (a_cl - eye)  # u+ - u = -K A_cl x + K x
        f_mat = np.vstack([eye, -eye, -k, k, step, -step])
        f_vec = np.concatenate([ax.x_bound, ax.x_bound, [ax.u_hi], [-ax.u_lo], [ax.du], [ax.du]])
        h_ax, g_ax, steps = gilbert_tan(a_cl, f_mat, f_vec)
        full = np.zeros((h_ax.shape[0], nx))
        full[:, list(ax.states)] = h_ax
        rows.append(full)
        vecs.append(g_ax)
        index = max(index, steps)
    return np.vstack(rows), np.concatenate(vecs), index


def radial(h_mat: np.ndarray, h_vec: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance from the origin to the boundary along each direction (rows)."""
    proj = directions @ h_mat.T
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(proj > 1e-15, h_vec / proj, np.inf)
    return ratio.min(axis=1)


TUNINGS = {
    "default": lambda: load_tuning("default"),  # 8 states (attitude lag), ZOH
    "paper": lambda: load_tuning("paper"),  # 6 states, forward Euler, N = 5
    "slow-rates": lambda: dataclasses.replace(Tuning(), tilt_rate_max_degps=60.0, dc_rate_max_nps=10.0,
                                              terminal_set="soft"),  # rate rows propagate: index 2
}


@pytest.fixture(scope="module", params=list(TUNINGS))
def both_sets(request):
    t = TUNINGS[request.param]()
    code = MpcController(t).terminal_set
    assert code is not None
    h_ind, g_ind, index = independent_terminal_set(t)
    return t, code, h_ind, g_ind, index


def test_every_facet_of_either_set_supports_the_other(both_sets):
    """Same support function in every facet normal of both sets: each set lies in the other
    (<=) and every facet touches the other (=), so the sets are equal."""
    _, code, h_ind, g_ind, index = both_sets
    for a, b in zip(code.h_mat, code.h_vec):
        assert lp_max(a, h_ind, g_ind) == pytest.approx(b, rel=1e-6, abs=1e-7), "code facet off the reference set"
    for c, d in zip(h_ind, g_ind):
        assert lp_max(c, code.h_mat, code.h_vec) == pytest.approx(d, rel=1e-6, abs=1e-7), \
            "reference facet off the code's set"
    assert code.facets == g_ind.size
    assert code.iterations == index


def test_radial_function_agrees_in_random_directions(both_sets):
    _, code, h_ind, g_ind, _ = both_sets
    rng = np.random.default_rng(11)
    d = rng.normal(size=(5000, h_ind.shape[1]))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r_code, r_ind = radial(code.h_mat, code.h_vec, d), radial(h_ind, g_ind, d)
    assert np.all(np.isfinite(r_ind)) and np.all(r_ind > 0)
    np.testing.assert_allclose(r_code, r_ind, rtol=1e-6)


def test_membership_of_random_points_agrees_away_from_the_boundary(both_sets):
    """Points on random rays at random fractions of the reference boundary's distance, over
    the whole set (0..1.6) and close to its boundary (0.97..1.03): in the code's set exactly
    when in the reference set, except within 1e-7 (relative) of the boundary. (Uniform points
    in a bounding box would almost all fall outside: the set is a thin product of three.)"""
    _, code, h_ind, g_ind, _ = both_sets
    n = h_ind.shape[1]
    rng = np.random.default_rng(12)
    for low, high in ((0.0, 1.6), (0.97, 1.03)):
        d = rng.normal(size=(5000, n))
        points = d * (radial(h_ind, g_ind, d) * rng.uniform(low, high, size=5000))[:, None]
        margin = (g_ind[None, :] - points @ h_ind.T) / np.maximum(1.0, np.abs(g_ind))[None, :]
        inside_ref = np.all(margin >= 0.0, axis=1)
        clear = np.abs(margin).min(axis=1) > 1e-7
        inside_code = np.array([code.contains(p, tol=0.0) for p in points])
        assert inside_ref[clear].sum() > 1000 and (~inside_ref[clear]).sum() > 1000  # both kinds
        bad = np.flatnonzero(clear & (inside_code != inside_ref))
        assert bad.size == 0, f"{bad.size} of {points.shape[0]} points disagree, e.g. {points[bad[0]]}"


# --- hand-derived cases -------------------------------------------------------------------------

def interval_of(poly) -> tuple[float, float]:
    a, b = poly.h_mat[:, 0], poly.h_vec
    return float(np.max(b[a < 0] / a[a < 0])), float(np.min(b[a > 0] / a[a > 0]))


def all_routes(a_cl, f_mat, f_vec, tmp_path):
    """The set from each public O_inf routine (general, decoupled, cached)."""
    return [maximal_invariant_set(a_cl, f_mat, f_vec),
            decoupled_maximal_invariant_set(a_cl, f_mat, f_vec),
            cached_maximal_invariant_set(a_cl, f_mat, f_vec, directory=tmp_path)]


# 1-D: x+ = a x under the law u = -k x (k > 0), |x| <= x_max, u_min <= u <= u_max and
# |u+ - u| = |k (a - 1) x| <= du. At t = 0 this is C0 = [lo0, hi0] with
#   hi0 = min(x_max, -u_min / k, du / (k |a - 1|)),  lo0 = -min(x_max, u_max / k, du / (k |a - 1|)).
# 0 <= a < 1: a^t x keeps the sign of x and shrinks, so a^t x is in C0 whenever x is: O_inf = C0
#   (the closed form {|x| <= min(x_max, u_max / |k|)} when the input box is symmetric
#   and du is large).
# -1 < a < 0: the sign alternates; a x in C0 asks x <= lo0 / a = |lo0| / |a| and
#   x >= hi0 / a = -hi0 / |a|; a^2 x in C0 is implied by x in C0 (|a^2| < 1), a^3 x by a x, ...:
#   O_inf = [max(lo0, -hi0 / |a|), min(hi0, |lo0| / |a|)].
ONE_D_CASES = [
    # a, k, x_max, u_min, u_max, du, (lo, hi), determinedness index
    (0.5, 1.0, 1.0, -10.0, 10.0, 100.0, (-1.0, 1.0), 0),  # the state bound
    (0.5, 2.0, 10.0, -1.0, 1.0, 100.0, (-0.5, 0.5), 0),  # |u| <= 1: |x| <= 1 / |k|
    (0.5, 2.0, 10.0, -0.3, 1.0, 100.0, (-0.5, 0.15), 0),  # asymmetric input box
    (0.5, 2.0, 10.0, -1.0, 1.0, 0.2, (-0.2, 0.2), 0),  # the rate bound: 0.2 / (2 * 0.5)
    (0.8, 1.0, 10.0, -1.0, 1.0, 0.1, (-0.5, 0.5), 0),  # the rate bound: 0.1 / (1 * 0.2)
    (-0.5, 1.0, 10.0, -1.0, 0.2, 100.0, (-0.2, 0.4), 1),  # C0 = [-0.2, 1], one step: x <= 0.4
    (-0.5, 1.0, 10.0, -1.0, 1.0, 0.3, (-0.2, 0.2), 0),  # the rate bound: 0.3 / (1 * 1.5)
]


@pytest.mark.parametrize("a, k, x_max, u_min, u_max, du, expected, index", ONE_D_CASES)
def test_one_dimensional_closed_form(a, k, x_max, u_min, u_max, du, expected, index, tmp_path):
    f_mat, f_vec = closed_loop_constraints(np.array([[k]]), np.array([[a]]), np.array([x_max]),
                                           np.array([u_min]), np.array([u_max]), np.array([du]))
    for poly in all_routes(np.array([[a]]), f_mat, f_vec, tmp_path):
        assert interval_of(poly) == pytest.approx(expected, abs=1e-12)
        assert poly.facets == 2 and poly.iterations == index


def vertices(h_mat: np.ndarray, h_vec: np.ndarray) -> np.ndarray:
    """Vertices of a 2-D polygon {H x <= h}: feasible intersections of pairs of edges."""
    points = []
    for i in range(len(h_vec)):
        for j in range(i + 1, len(h_vec)):
            m = h_mat[[i, j]]
            if abs(np.linalg.det(m)) < 1e-12:
                continue
            p = np.linalg.solve(m, h_vec[[i, j]])
            if np.all(h_mat @ p <= h_vec + 1e-9):
                points.append(p)
    return np.unique(np.round(points, 9), axis=0)


def assert_same_polygon(poly, expected_rows, expected_vec, expected_vertices):
    exp_rows = np.array(expected_rows, float)
    exp_vec = np.array(expected_vec, float)
    np.testing.assert_allclose(vertices(poly.h_mat, poly.h_vec),
                               np.unique(np.round(expected_vertices, 9), axis=0), atol=1e-9)
    assert poly.facets == len(exp_vec)
    for c, d in zip(exp_rows, exp_vec):  # and the same support in each expected facet normal
        assert lp_max(c, poly.h_mat, poly.h_vec) == pytest.approx(d, abs=1e-9)


# 2-D rotation: A = rho R(60 deg), rho = 0.9, one output constraint |x1| <= 1. The constraint
# propagated k steps is |e1' A^k x| = rho^k |cos(k 60) x1 - sin(k 60) x2| <= 1:
#   k = 0: |x1| <= 1
#   k = 1: |x1 / 2 - (sqrt3/2) x2| <= 1 / rho
#   k = 2: |x1 / 2 + (sqrt3/2) x2| <= 1 / rho^2    (cos 120 = -1/2, sin 120 = sqrt3/2, sign absorbed)
#   k = 3: |x1| <= 1 / rho^3, implied by k = 0; k = 4, 5 likewise by k = 1, 2: index 2.
# None of the three strips is redundant: the normals are 60 deg apart, n1 = n0 + n2, and the
# corner of strips 0 and 2 has n1 . p = 1 + 1/rho^2 > 1/rho. So O_inf is a hexagon.
def test_rotation_hexagon(tmp_path):
    rho, th = 0.9, math.radians(60.0)
    a_cl = rho * np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    f_mat, f_vec = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0])
    s3 = math.sqrt(3.0) / 2
    rows = [[1, 0], [-1, 0], [0.5, -s3], [-0.5, s3], [0.5, s3], [-0.5, -s3]]
    vec = [1, 1, 1 / rho, 1 / rho, 1 / rho ** 2, 1 / rho ** 2]
    # vertices: intersections of neighbouring edges (normals at 0, 60 (-row 4), 120 ... deg)
    corners = []
    for i, j in ((0, 2), (0, 4), (1, 3), (1, 5), (2, 5), (3, 4)):
        corners.append(np.linalg.solve(np.array([rows[i], rows[j]], float), [vec[i], vec[j]]))
    for poly in all_routes(a_cl, f_mat, f_vec, tmp_path):
        assert_same_polygon(poly, rows, vec, corners)
        assert poly.iterations == 2


# 2-D double integrator, A = [[1, 1], [0, 1]], B = [1/2, 1]', with the dead-beat gain K = [1, 3/2]:
# A_cl = A - B K = [[1/2, 1/4], [-1, -1/2]], A_cl^2 = 0, so only the rows at t = 0 and t = 1
# matter. With s = x1 + x2/2, v = x1 + 3/2 x2 and w = x1 + x2:
#   t = 0: |x1| <= 1, |x2| <= 1, |u| = |v| <= u_max, rate |u+ - u| = |K (A_cl - I) x| = 2 |w| <= du
#   t = 1: A_cl x = (s/2, -s), u(A_cl x) = -s, rate of it = K A_cl^2 x - K A_cl x = s:
#          |s| <= 2, |s| <= 1, |s| <= u_max, |s| <= du      -> |s| <= 1 for u_max, du >= 1
# Case "rate" (u_max = 2, du = 2, so |w| <= 1): the box cut by the rate strip w. On x1 = 1,
#   w <= 1 needs x2 <= 0; along w = 1 from (1, 0) to (0, 1) s = 1 - x2/2 <= 1 and v = 1 + x2/2
#   <= 2 hold: vertices (1, 0), (0, 1), (-1, 1) and their mirror images; s and v only touch
#   vertices (redundant), the t = 1 rows are implied by the t = 0 ones: index 0.
# Case "propagated" (u_max = 2, du = 4, |w| <= 2 only touches the box corner): the box cut by
#   |s| <= 1 from t = 1: s = 1 meets x1 = 1 at (1, 0) and x2 = 1 at (1/2, 1), where v = 2 just
#   touches: vertices (1, 0), (1/2, 1), (-1, 1) and their mirror images: index 1.
@pytest.mark.parametrize("du, rows, vec, corners, index", [
    (2.0, [[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, -1]], [1, 1, 1, 1, 1, 1],
     [[1, 0], [0, 1], [-1, 1], [-1, 0], [0, -1], [1, -1]], 0),
    (4.0, [[1, 0], [-1, 0], [0, 1], [0, -1], [1, 0.5], [-1, -0.5]], [1, 1, 1, 1, 1, 1],
     [[1, 0], [0.5, 1], [-1, 1], [-1, 0], [-0.5, -1], [1, -1]], 1),
], ids=["rate", "propagated"])
def test_dead_beat_double_integrator(du, rows, vec, corners, index, tmp_path):
    a = np.array([[1.0, 1.0], [0.0, 1.0]])
    b = np.array([[0.5], [1.0]])
    k = np.array([[1.0, 1.5]])
    a_cl = a - b @ k
    np.testing.assert_allclose(a_cl @ a_cl, 0.0, atol=1e-15)
    f_mat, f_vec = closed_loop_constraints(k, a_cl, np.array([1.0, 1.0]), np.array([-2.0]), np.array([2.0]),
                                           np.array([du]))
    norms = np.linalg.norm(np.array(rows, float), axis=1)
    for poly in all_routes(a_cl, f_mat, f_vec, tmp_path):
        assert_same_polygon(poly, np.array(rows, float) / norms[:, None], np.array(vec, float) / norms, corners)
        assert poly.iterations == index


# Decoupled: A_cl = diag(1/2, -1/2), x1 in [-1, 2], x2 in [-0.2, 1]. By the 1-D result per axis,
# O_inf = [-1, 2] x [max(-0.2, -1/0.5), min(1, 0.2/0.5)] = [-1, 2] x [-0.2, 0.4] (the decoupled
# route computes each axis on its own; the product must be the same as the general one).
def test_decoupled_axes_are_the_product_of_their_intervals(tmp_path):
    a_cl = np.diag([0.5, -0.5])
    f_mat = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    f_vec = np.array([2.0, 1.0, 1.0, 0.2])
    for poly in all_routes(a_cl, f_mat, f_vec, tmp_path):
        assert_same_polygon(poly, f_mat, [2.0, 1.0, 0.4, 0.2],
                            [[2, 0.4], [-1, 0.4], [-1, -0.2], [2, -0.2]])
        assert poly.iterations == 1
