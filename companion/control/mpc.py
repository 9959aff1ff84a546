"""The paper's CFTOC (Eq. 2) as a sparse QP solved by OSQP, built once and updated each step.

Decision vector ``z = [x_0 .. x_N, u_0 .. u_{N-1}, s_1 .. s_N, s_T]`` (the slacks in scaled units,
see ``SLACK_COST``):

    min  sum_{k<N} (x_k - xs_k)' Q (x_k - xs_k) + w_k (u_k - us_k)' R (u_k - us_k)
         + (u_k - u_{k-1})' S (u_k - u_{k-1})                          (u_{-1} = u_prev)
         + (x_N - xs_N)' P_S (x_N - xs_N) + (u_N - u_{N-1})' S (u_N - u_{N-1})
         + rho_x sum_k s_k + rho_T s_T                                   (halved for OSQP)
    s.t. x_0 = x(t + L);  x_1 = A1 x_0 + B1 u_0 + Bd1 d;  x_{k+1} = A x_k + B u_k + Bd d
         u_min <= u_k <= u_max,  G u_0 <= g (thrust/tilt coupling)      (hard)
         |u_0 - u_prev| <= rate * dt_c;  |u_1 - u_0| <= rate * dt_c;
         |u_{k+1} - u_k| <= rate * ts_s                                 (hard)
         |x_k| <= x_max + s_k,  s_k >= 0,  k = 1..N                     (soft, exact penalty)
         H (x_N - xs_N) <= h + s_T;  |u_s - K (x_N - xs_N) - u_{N-1}| <= rate * ts_s + s_T
         s_T = 0 (hard terminal set) or s_T >= 0 (soft)

The first stage lasts one control period dt_c = ``control_dt_s`` (A1, B1: the model over dt_c),
the rest ``ts_s``: u_0 is applied for exactly as long as the model holds it, and the grid
``t + L + (0, dt_c, dt_c + ts, ...)`` starts where the latency-predicted state x_0 is (L =
``latency_s``); the reference rows are taken on that grid. w_0 = dt_c / ts_s, w_k = 1 after.
``u_N = us_N - K (x_N - xs_N)`` is the LQR law the terminal set is invariant under; P_S is that
law's exact cost-to-go with S in the stage cost (P_inf, the DARE's, when S = 0).
``xs_k, us_k`` are the reference rows (and u_s = 0) for the plain MPC, or the steady-state
targets that cancel the estimated disturbance for the offset-free MPC. Only ``q``, ``l`` and
``u`` change between steps; OSQP warm-starts from the previous solution.
"""

from __future__ import annotations

import signal

import numpy as np
import osqp
import scipy.sparse as sp

from companion.control.baselines import saturated_lqr
from companion.control.interface import (ControlOutput, check_step_inputs, first_move_bounds, limit_thrust_for_tilt,
                                   rows_at)
from companion.control.invariant import (Polytope, cached_maximal_invariant_set, closed_loop_constraints, lqr,
                                 lqr_cost_to_go, InvariantSetError)
from companion.control.model import (INPUT_SIZE as NU, STATE_SIZE as NX6, attitude_lag,
                                     attitude_model, LatencyPredictor, linear_model)
from companion.control.observer import DisturbanceObserver, TargetCalculator
from companion.control.tuning import Tuning, TuningError, field_path

_SLACK_QUADRATIC = 1.0  # small quadratic weight on the slacks (per physical unit squared)
SLACK_COST = 1000.0
"""Linear cost of one unit of a slack *variable*. The slacks are scaled (slack = unit * variable,
unit = SLACK_COST / penalty) so that the exact penalties (1e4 per m or m/s by default) appear to
OSQP as 1e3: the same problem, but OSQP's cost scaling, its termination tests (relative to
||q|| and ||A'y||) and its duality-gap test no longer see 1e4 entries and 1e4 multipliers of the
slack signs, which set the cost scale and held even quiet hover steps for hundreds of
iterations. Lower (1e2) converged a little faster still but stopped OSQP from proving an
unreachable hard terminal set infeasible (docs/bench-control.md)."""
_INF = np.inf
_S = osqp.SolverStatus
_OSQP_FIXED_SETTINGS = dict(adaptive_rho=True, adaptive_rho_interval=100, check_dualgap=False)
"""OSQP settings that are not tuning parameters. rho starts every solve at ``tuning.osqp_rho`` and
is adapted only past 100 iterations: a closed-loop step needs 15-45, and rho adapted to one
step's residuals and carried into the next (warm-started) steps made them thrash between
1e-4 and 0.2 and doubled the iteration tail. The duality-gap test is off: the residual tests
are the standard ones, and the gap, which carries the slack signs' multipliers, only delayed
termination (docs/bench-control.md)."""
_RELAXABLE = (_S.OSQP_PRIMAL_INFEASIBLE, _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE, _S.OSQP_TIME_LIMIT_REACHED,
              _S.OSQP_MAX_ITER_REACHED)  # a hard terminal set then gets a second, relaxed solve
COUPLED_STAGES = 1
"""Stages whose input carries the thrust/tilt coupling rows: the applied move always does; later
predicted moves keep only the box (the rows slow ADMM down several-fold when active)."""
FREE_SLACK_EPS_REL = 1e-4
"""OSQP's relative tolerance, at most, in a solve whose terminal slack is free (the soft
terminal set, the relaxed retry of a hard one). An active terminal slack carries multipliers of
SLACK_COST, against which a 1e-3 relative dual tolerance is ~1: in a wind using 93 % of the
tilt authority such answers eased off the tilt and the relaxed loop drifted downwind at
1.2-1.8 m/s (tests/test_mpc.py); at 1e-4 it holds its ground."""
REACHABILITY_STEP_M = 1.0
"""A hard terminal set must be reachable from rest this far from the reference (m, per axis)."""


class MpcController:
    """The paper's MPC (``offset_free=False``) or its offset-free extension (``True``). A little
    over 300 lines: the QP's layout (``_build``) and the per-step updates of its vectors index
    the same rows and must be read together."""

    def __init__(self, tuning: Tuning, *, offset_free: bool = False) -> None:
        self.tuning = tuning
        self.offset_free = offset_free
        self.horizon = tuning.horizon_steps
        self.position_model = linear_model(tuning.mass_kg, tuning.ts_s, tuning.discretisation)
        tau = tuning.attitude_time_constant_s
        self.with_attitude = tau > 0.0
        self.model = self._model_over(tuning.ts_s)
        dt_c = tuning.control_dt_s
        self.first_model = self.model if dt_c == tuning.ts_s else self._model_over(dt_c)
        """The model over the first stage, one control period."""
        self.stage_times_s = np.r_[0.0, dt_c + tuning.ts_s * np.arange(self.horizon)]
        """Times of x_0 .. x_N after x_0 (s); x_0 is the state ``latency_s`` ahead of now."""
        self.nx = self.model.a.shape[0]
        extra = self.nx - NX6     # roll and pitch: bounded by the tilt limit, not weighted
        self._q_full = np.block([[tuning.q, np.zeros((NX6, extra))],
                                 [np.zeros((extra, NX6)), np.zeros((extra, extra))]])
        self._x_max = np.concatenate([tuning.x_max, np.full(extra, tuning.u_max[0])])
        self._latency = LatencyPredictor(tuning.mass_kg, tuning.latency_s, tuning.control_dt_s,
                                         tuning.thrust_latency_s)
        try:
            self.lqr = lqr(self.model.a, self.model.b, self._q_full, tuning.r)
            self.terminal_cost = lqr_cost_to_go(self.lqr, self._q_full, tuning.r, tuning.s)
            """P_S: the terminal law's cost-to-go with the input-change cost S (P_inf if S = 0)."""
            control_model = linear_model(tuning.mass_kg, tuning.control_dt_s, tuning.discretisation)
            self._fallback_k = lqr(control_model.a, control_model.b, tuning.q, tuning.r).k
        except ValueError as exc:
            raise TuningError(f"{field_path('state_cost_q')}: {exc}") from None
        self.terminal_set: Polytope | None = None
        if tuning.terminal_set != "none":
            f_mat, f_vec = closed_loop_constraints(
                self.lqr.k, self.lqr.a_cl, self._x_max, tuning.u_min, tuning.u_max,
                tuning.u_rate_max_per_s * tuning.ts_s)  # the box, as the QP's predicted moves
            try:
                self.terminal_set = cached_maximal_invariant_set(self.lqr.a_cl, f_mat, f_vec)
            except InvariantSetError as exc:
                raise TuningError(f"{field_path('terminal_set')}: {exc}") from None
        self._observer = DisturbanceObserver(tuning) if offset_free else None
        self._targets = TargetCalculator(self.position_model)
        self._build()
        if self.terminal_set is not None and tuning.terminal_set == "hard":
            self._check_terminal_reachable()
        self.reset()

    def _model_over(self, dt_s: float):
        """The prediction model (with the attitude lag, if modelled) over ``dt_s``."""
        t = self.tuning
        if self.with_attitude:
            return attitude_model(t.mass_kg, dt_s, t.attitude_time_constant_s)
        return linear_model(t.mass_kg, dt_s, t.discretisation)

    # -- problem layout ------------------------------------------------------------------------
    def _build(self) -> None:
        t, n, NX = self.tuning, self.horizon, self.nx
        a, b = self.model.a, self.model.b
        self._iu = NX * (n + 1)
        self._is = self._iu + NU * n
        self._it = self._is + n
        nz = self._it + 1
        # cost; u_0 lasts one control period, its input cost is weighted by its share of ts_s
        q, r, p = self._q_full, t.r, self.terminal_cost
        self._input_weights = np.r_[t.control_dt_s / t.ts_s, np.ones(n - 1)]
        blocks = [q] * n + [p] + [w * r for w in self._input_weights]
        # slack variables in units where their exact penalty is SLACK_COST: slack = unit * variable
        unit = np.r_[np.full(n, SLACK_COST / t.state_slack_penalty), SLACK_COST / t.terminal_slack_penalty]
        self._p_mat = sp.block_diag(blocks + [sp.diags(unit ** 2 * _SLACK_QUADRATIC)], format="csc")
        if np.any(t.s):
            self._p_mat = (self._p_mat + self._input_change_cost(nz)).tocsc()
        # block_diag keeps the zeros of the dense Q, R blocks (736 of 957 entries at N = 20),
        # and OSQP would carry them through every KKT solve: 9 % of an iteration at N = 50
        self._p_mat.eliminate_zeros()
        # constraints
        rows, lo, hi = [], [], []

        def add(mat, l, u):
            rows.append(sp.csr_matrix(mat))
            lo.append(np.broadcast_to(l, mat.shape[0]).astype(float))
            hi.append(np.broadcast_to(u, mat.shape[0]).astype(float))

        def sel(start: int, size: int) -> sp.csr_matrix:
            return sp.csr_matrix((np.ones(size), (np.arange(size), start + np.arange(size))), shape=(size, nz))

        # dynamics: x_0 = x;  x_{k+1} - A x_k - B u_k = c
        dyn = sp.lil_matrix((NX * (n + 1), nz))
        dyn[0:NX, 0:NX] = np.eye(NX)
        for k in range(n):
            r0 = NX * (k + 1)
            a_k, b_k = (self.first_model.a, self.first_model.b) if k == 0 else (a, b)
            dyn[r0:r0 + NX, NX * (k + 1):NX * (k + 2)] = np.eye(NX)
            dyn[r0:r0 + NX, NX * k:NX * (k + 1)] = -a_k
            dyn[r0:r0 + NX, self._iu + NU * k:self._iu + NU * (k + 1)] = -b_k
        self._row_dyn = 0
        add(dyn.tocsr(), 0.0, 0.0)
        # input bounds (row block of u_0 also carries the first-move rate bound)
        self._row_u = sum(m.shape[0] for m in rows)
        add(sel(self._iu, NU * n), np.tile(t.u_min, n), np.tile(t.u_max, n))
        # what the rotors can do: thrust/tilt coupling G u_k <= g on the first COUPLED_STAGES moves
        g_mat, g_vec = t.input_polytope
        norms = np.linalg.norm(g_mat, axis=1)
        g_mat, g_vec = g_mat / norms[:, None], g_vec / norms  # unit rows: better scaled for OSQP
        k_c = min(n, COUPLED_STAGES)
        add(sp.kron(sp.eye(k_c), sp.csr_matrix(g_mat)) @ sel(self._iu, NU * k_c), -_INF, np.tile(g_vec, k_c))
        # input rate between predicted moves (u_1 follows u_0 one control period later)
        if n > 1:
            du = np.tile(t.u_rate_max_per_s * t.ts_s, n - 1)
            du[:NU] = t.u_rate_max_per_s * t.control_dt_s
            diff = sel(self._iu + NU, NU * (n - 1)) - sel(self._iu, NU * (n - 1))
            add(diff, -du, du)
        # soft state bounds, one slack per stage: x_k + s_k >= -x_max, x_k - s_k <= x_max
        xs = sel(NX, NX * n)
        slack_cols = sp.csr_matrix((np.full(NX * n, unit[0]), (np.arange(NX * n), self._is + np.repeat(np.arange(n), NX))),
                                   shape=(NX * n, nz))
        self._row_soft = sum(m.shape[0] for m in rows)
        add(xs + slack_cols, np.tile(-self._x_max, n), _INF)
        add(xs - slack_cols, -_INF, np.tile(self._x_max, n))
        # slack signs; s_T's upper bound is 0 for a hard terminal set
        self._row_slack = sum(m.shape[0] for m in rows)
        add(sel(self._is, n + 1), 0.0, _INF)
        self._row_terminal = sum(m.shape[0] for m in rows)
        if self.terminal_set is not None:
            hm = self.terminal_set.h_mat
            xn = sel(NX * n, NX)
            s_t = sel(self._it, 1) * unit[n]
            add(sp.csr_matrix(hm) @ xn - sp.csr_matrix(np.ones((hm.shape[0], 1))) @ s_t, -_INF, 0.0)
            # terminal rate: -K x_N - u_{N-1}, softened by s_T like the set itself
            kx = -sp.csr_matrix(self.lqr.k) @ xn - sel(self._iu + NU * (n - 1), NU)
            ones = sp.csr_matrix(np.ones((NU, 1))) @ s_t
            add(kx + ones, -_INF, _INF)
            add(kx - ones, -_INF, _INF)
        self._a_mat = sp.vstack(rows, format="csc")
        self._l = np.concatenate(lo)
        self._u = np.concatenate(hi)
        self._q = np.zeros(nz)
        self._q[self._is:self._it + 1] = SLACK_COST  # = penalty * unit
        if self.terminal_set is None or t.terminal_set == "hard":
            self._u[self._row_slack + n] = 0.0
        # a hard terminal set may need two solves (hard, then relaxed): each gets half the budget
        hard = self.terminal_set is not None and t.terminal_set == "hard"
        self._attempt_budget_s = t.time_budget_s / 2 if hard else t.time_budget_s
        self._solver = osqp.OSQP()
        self._solver.setup(
            self._p_mat, self._q, self._a_mat, self._l, self._u, verbose=False,
            warm_starting=True, polishing=t.osqp_polish, eps_abs=t.osqp_eps_abs,
            eps_rel=self._eps_rel(free_terminal_slack=t.terminal_set == "soft"), max_iter=t.osqp_max_iter,
            check_termination=t.osqp_check_termination, time_limit=self._attempt_budget_s,
            rho=t.osqp_rho, **_OSQP_FIXED_SETTINGS)
        self._cache_step_constants()

    def _input_change_cost(self, nz: int) -> sp.csr_matrix:
        """The quadratic part of ``sum_k (u_k - u_{k-1})' S (u_k - u_{k-1})`` (k = 0 .. N-1,
        u_{-1} known) and of the terminal law's first change ``(-K x_N - u_{N-1})' S (...)``."""
        n, NX, s, k = self.horizon, self.nx, self.tuning.s, self.lqr.k
        m = sp.lil_matrix((nz, nz))

        def u(j: int) -> slice:
            return slice(self._iu + NU * j, self._iu + NU * (j + 1))
        for j in range(n):  # every move is the later of one change and the earlier of the next
            m[u(j), u(j)] = 2 * s
            if j > 0:
                m[u(j), u(j - 1)] = -s
                m[u(j - 1), u(j)] = -s
        x_n = slice(NX * n, NX * (n + 1))
        m[x_n, x_n] = k.T @ s @ k
        m[x_n, u(n - 1)] = k.T @ s
        m[u(n - 1), x_n] = s @ k
        return m.tocsr()

    def _cache_step_constants(self) -> None:
        """Per-step constants and views, so ``step`` does no more than it must."""
        t, n, NX = self.tuning, self.horizon, self.nx
        self._q_mat, self._r_mat, self._p_terminal = self._q_full, t.r, self.terminal_cost
        self._r_weights = np.repeat(self._input_weights, NU)
        self._s_mat = t.s if np.any(t.s) else None
        self._neg_k = -self.lqr.k
        self._du_ts = t.u_rate_max_per_s * t.ts_s
        self._dyn_l = self._l[NX:NX * (n + 1)].reshape(n, NX)  # views: one write fills every stage
        self._dyn_u = self._u[NX:NX * (n + 1)].reshape(n, NX)
        self._no_targets = np.zeros((n + 1, NU))
        lo_rows = self._l[self._row_soft:self._row_soft + NX * n].reshape(n, NX)
        hi_rows = self._u[self._row_soft + NX * n:self._row_soft + 2 * NX * n].reshape(n, NX)
        self._pos_lo, self._pos_hi = lo_rows[:, :3], hi_rows[:, :3]
        self._pos_max = t.x_max[:3]
        self._origin = np.zeros(3)

    @property
    def variable_count(self) -> int:
        """Number of QP variables."""
        return self._q.size

    @property
    def constraint_count(self) -> int:
        """Number of QP constraint rows."""
        return self._l.size

    # -- per-step vector updates ---------------------------------------------------------------
    def _set_vectors(self, x0: np.ndarray, first_move: tuple[np.ndarray, np.ndarray], x_s: np.ndarray,
                     u_s: np.ndarray, d_mps2: np.ndarray, u_prev: np.ndarray) -> None:
        """Load one step's vectors. The QP's positions are relative to ``x0``'s (the model is
        translation invariant; only the position bounds move), so OSQP's relative tolerances
        mean the same 1 m from home as 500 m from it."""
        n, NX = self.horizon, self.nx
        self._origin = origin = x0[:3].copy()
        x0 = np.concatenate([np.zeros(3), x0[3:]])
        x_s = x_s.copy()
        x_s[:, :3] -= origin
        self._pos_lo[:] = -self._pos_max - origin
        self._pos_hi[:] = self._pos_max - origin
        self._q[:NX * n] = -(x_s[:n] @ self._q_mat).ravel()
        self._q[NX * n:NX * (n + 1)] = -self._p_terminal @ x_s[n]
        self._q[self._iu:self._is] = -(u_s[:n] @ self._r_mat).ravel() * self._r_weights
        if self._s_mat is not None:
            s = self._s_mat
            self._q[self._iu:self._iu + NU] -= s @ u_prev  # the change from the input sent
            c = -self._neg_k @ x_s[n] + u_s[n]           # u_N = c - K x_N, the terminal law
            self._q[NX * n:NX * (n + 1)] += self._neg_k.T @ s @ c
            self._q[self._iu + NU * (n - 1):self._is] -= s @ c
        self._l[:NX] = self._u[:NX] = x0
        self._dyn_l[:] = self._dyn_u[:] = self.model.bd @ d_mps2
        self._dyn_l[0] = self._dyn_u[0] = self.first_model.bd @ d_mps2
        self._l[self._row_u:self._row_u + NU], self._u[self._row_u:self._row_u + NU] = first_move
        if self.terminal_set is not None:
            row = self._row_terminal
            m = self.terminal_set.facets
            self._u[row:row + m] = self.terminal_set.h_vec + self.terminal_set.h_mat @ x_s[n]
            offset = self._neg_k @ x_s[n] - u_s[n]  # -K x_N - u_{N-1} = offset + (u_N - u_{N-1})
            self._l[row + m:row + m + NU] = offset - self._du_ts  # (the other sides are +-inf)
            self._u[row + m + NU:row + m + 2 * NU] = offset + self._du_ts
        self._solver.update(q=self._q, l=self._l, u=self._u)

    def _eps_rel(self, *, free_terminal_slack: bool) -> float:
        eps = self.tuning.osqp_eps_rel
        return min(eps, FREE_SLACK_EPS_REL) if free_terminal_slack else eps

    def _free_terminal_slack(self, free: bool) -> None:
        """Relax (``free``) or restore the hard terminal set, with the tolerance that goes with it."""
        self._u[self._row_slack + self.horizon] = _INF if free else 0.0
        self._solver.update(u=self._u)
        self._solver.update_settings(eps_rel=self._eps_rel(free_terminal_slack=free))

    # -- public API ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the observer estimate, the inputs in flight and the warm start."""
        self._latency.reset()
        if self._observer is not None:
            self._observer.reset()
        self._attitude = np.zeros(2)
        """Roll and pitch (rad) as of when the next setpoint takes effect (attitude model)."""
        self._last_solution: tuple[np.ndarray, np.ndarray] | None = None
        self.qp_inputs: tuple[np.ndarray, ...] | None = None
        """The last step's QP data in the model frame: the state carried over the latency (with
        the attitude, if modelled), the state and input targets (N+1 rows), the disturbance
        (m/s^2) and the input sent before; for the bench's plain-QP reference."""
        self._solver.warm_start(x=np.zeros(self._q.size), y=np.zeros(self._l.size))

    def _warm_start_from_last_solution(self) -> None:
        """Restart OSQP from the last converged solution, if any, rather than from the iterates
        of an attempt that just failed (a failed step's iterates are kept for the next step:
        they are how a solve longer than the budget eventually converges)."""
        if self._last_solution is not None:
            self._solver.warm_start(x=self._last_solution[0], y=self._last_solution[1])

    def step(self, x: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> ControlOutput:
        """Solve the CFTOC towards ``reference`` (rows at ``t + k ts_s``) from ``x`` carried over
        ``tuning.latency_s`` (the observer sees the measurement itself). With the attitude in
        the model, the vehicle's roll and pitch are the lag's response to the setpoints sent
        (``u_prev`` the one of the period that just ended), as of when the new one takes effect."""
        x, reference, u_prev = check_step_inputs(x, reference, u_prev)
        n = self.horizon
        rows = rows_at(reference, self.tuning.ts_s, self.tuning.latency_s + self.stage_times_s)
        reach = self.tuning.reference_distance_max_m
        rows[:, :3] = x[:3] + np.clip(rows[:, :3] - x[:3], -reach, reach)
        acting = u_prev
        if self.with_attitude:
            self._attitude, mean = attitude_lag(self._attitude, u_prev[:2],
                                                self.tuning.control_dt_s,
                                                self.tuning.attitude_time_constant_s)
            acting = np.array([mean[0], mean[1], u_prev[2]])
        d = np.zeros(3)
        if self._observer is not None:
            self._observer.update(x, acting)
            d = self._observer.disturbance_mps2
            x_s, u_s = self._targets.targets(rows, d)
        else:
            x_s, u_s = rows, self._no_targets
        x = self._latency.predict(x, acting, d)
        x_pos = x
        if self.with_attitude:
            x = np.concatenate([x, self._attitude])
            x_s = np.hstack([x_s, u_s[:, :2]])     # at rest the attitude is its setpoint
        disturbance = d.copy() if self._observer is not None else None
        lo, hi = first_move_bounds(u_prev, self.tuning)
        self.qp_inputs = (x, x_s, u_s, d, u_prev)
        self._set_vectors(x, (lo, hi), x_s, u_s, d, u_prev)
        try:
            res = self._solve()
            status_val, iterations = res.info.status_val, res.info.iter
            relaxed = False
            hard_status = res.info.status
            if status_val in _RELAXABLE and self.terminal_set is not None and self.tuning.terminal_set == "hard":
                self._free_terminal_slack(True)
                self._warm_start_from_last_solution()  # not from the failed attempt's iterates
                try:
                    res = self._solve()
                finally:
                    self._free_terminal_slack(False)
                status_val, iterations = res.info.status_val, iterations + res.info.iter
                relaxed = True
        except Exception as exc:  # OSQP raises on internal errors: never let them reach the loop
            return self._fallback(x_pos, x_s, u_s, u_prev, f"solver error {exc!r}", 0, disturbance)
        if status_val not in (_S.OSQP_SOLVED, _S.OSQP_SOLVED_INACCURATE) or res.x is None \
                or not np.all(np.isfinite(res.x)):
            return self._fallback(x_pos, x_s, u_s, u_prev, res.info.status, iterations, disturbance)
        self._last_solution = (res.x.copy(), res.y.copy())
        u = limit_thrust_for_tilt(np.clip(res.x[self._iu:self._iu + NU], lo, hi), self.tuning)
        status = "optimal" if status_val == _S.OSQP_SOLVED else "optimal-inaccurate"
        if relaxed:
            status = f"relaxed: terminal set ({hard_status})"
        return ControlOutput(u=u, status=status, fallback=False, iterations=int(iterations),
                             predicted_x=self._predicted_states(res.x),
                             disturbance_mps2=disturbance)

    def _predicted_states(self, z: np.ndarray) -> np.ndarray:
        """x_0 .. x_N of a solution, in NED (the QP's positions are relative to x_0)."""
        nx = self.nx
        states = z[:nx * (self.horizon + 1)].reshape(self.horizon + 1, nx).copy()
        states[:, :3] += self._origin
        return states

    def _solve(self):
        """One OSQP solve; rho goes back to ``tuning.osqp_rho`` if this solve adapted it."""
        res = self._solver.solve(raise_error=False)
        if res.info.status_val == _S.OSQP_SIGINT:
            # OSQP listens for SIGINT while it solves and takes a Ctrl-C meant for the process
            # (the flight then ignored it); its listener is gone now, so the signal is passed on.
            signal.raise_signal(signal.SIGINT)
        if res.info.rho_updates:
            self._solver.update_settings(rho=self.tuning.osqp_rho)
        return res

    def _fallback(self, x, x_s, u_s, u_prev, reason: str, iterations: int, disturbance) -> ControlOutput:
        u = saturated_lqr(self._fallback_k, x, x_s[0, :NX6], u_s[0], u_prev, self.tuning)
        return ControlOutput(u=u, status=f"fallback: {reason}", fallback=True, iterations=int(iterations),
                             predicted_x=None, disturbance_mps2=disturbance)

    def terminal_contains(self, x_n: np.ndarray, x_s: np.ndarray, tol: float = 1e-6) -> bool:
        """True if ``x_n`` lies in O_inf around the steady state ``x_s`` (always True without a set)."""
        if self.terminal_set is None:
            return True
        return self.terminal_set.contains(np.asarray(x_n) - np.asarray(x_s), tol)

    def _check_terminal_reachable(self) -> None:
        """The hard terminal set must be reachable within the horizon in the paper's manoeuvre:
        from hover at rest 1 m from the reference on every axis (all eight sign combinations)."""
        try:
            for signs in np.ndindex(2, 2, 2):
                x0 = np.concatenate([REACHABILITY_STEP_M * (2 * np.array(signs) - 1),
                                     np.zeros(self.nx - 3)])
                self._set_vectors(x0, first_move_bounds(np.zeros(NU), self.tuning),
                                  np.zeros((self.horizon + 1, self.nx)), self._no_targets,
                                  np.zeros(3), np.zeros(NU))
                res = self._solve()
                if res.info.status_val in (_S.OSQP_PRIMAL_INFEASIBLE, _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
                    raise TuningError(
                        f"{field_path('terminal_set')}: O_inf cannot be reached in {self.horizon} steps "
                        f"of {self.tuning.ts_s} s from rest {REACHABILITY_STEP_M} m away on each axis; "
                        f"raise mpc.horizon_steps or the limits.*_rate_max, or use terminal_set = \"soft\"")
        finally:
            self._solver.warm_start(x=np.zeros(self._q.size), y=np.zeros(self._l.size))
