"""The bench's speed reference: the MPC's own prediction model as a plain QP.

Built here a second time, from the controller's public model (``model``, ``first_model`` for
the first stage, ``terminal_cost``, ``lqr.k``) and its tuning, not from its QP: the dynamics as
equality rows and the input box, the same stage, input-change and terminal costs, and nothing
else — no terminal set, no slacks, no rate rows, no thrust/tilt coupling. OSQP at eps 1e-4, warm-started from the previous step. Fed
each step the state, targets and disturbance the full controller's QP was given
(``MpcController.qp_inputs``), it times what any QP over that model costs, so the full
controller's figure can be read as a ratio to it.
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from companion.control.model import INPUT_SIZE as NU, STATE_SIZE as NX6
from companion.control.mpc import MpcController

EPS = 1e-4


class PlainQp:
    def __init__(self, controller: MpcController) -> None:
        t, n = controller.tuning, controller.horizon
        a, b = controller.model.a, controller.model.b
        first = controller.first_model
        self.bd, self.bd_first = controller.model.bd, first.bd
        nx = a.shape[0]
        self.n, self.nx = n, nx
        q = np.zeros((nx, nx))
        q[:NX6, :NX6] = t.q
        self.q_mat, self.r_mat, self.p_mat = q, t.r, controller.terminal_cost
        self.k, self.s = controller.lqr.k, t.s
        self.r_weights = np.repeat(np.r_[t.control_dt_s / t.ts_s, np.ones(n - 1)], NU)
        nz = nx * (n + 1) + NU * n
        iu = nx * (n + 1)
        # the input-change cost: sum over k of |u_k - u_{k-1}|_S^2, and |-K x_N - u_{N-1}|_S^2
        # written as squares of difference operators: E' S E for each change
        change = sp.lil_matrix((NU * (n + 1), nz))
        for k in range(n):
            change[NU * k:NU * (k + 1), iu + NU * k:iu + NU * (k + 1)] = np.eye(NU)
            if k > 0:
                change[NU * k:NU * (k + 1), iu + NU * (k - 1):iu + NU * k] = -np.eye(NU)
        change[NU * n:, nx * n:nx * (n + 1)] = self.k
        change[NU * n:, iu + NU * (n - 1):iu + NU * n] = np.eye(NU)
        self.change = change.tocsr()
        s_blocks = sp.block_diag([self.s] * (n + 1), format="csr")
        weights = np.r_[np.ones(nx * (n + 1)), self.r_weights]
        cost = sp.block_diag([q] * n + [self.p_mat] + [t.r] * n, format="csc")
        cost = (sp.diags(np.sqrt(weights)) @ cost @ sp.diags(np.sqrt(weights))
                + self.change.T @ s_blocks @ self.change).tocsc()
        cost.eliminate_zeros()
        self.s_blocks = s_blocks
        dyn = sp.lil_matrix((nx * (n + 1), nz))
        dyn[:nx, :nx] = np.eye(nx)
        for k in range(n):
            r0 = nx * (k + 1)
            a_k, b_k = (first.a, first.b) if k == 0 else (a, b)
            dyn[r0:r0 + nx, r0:r0 + nx] = np.eye(nx)
            dyn[r0:r0 + nx, nx * k:nx * (k + 1)] = -a_k
            dyn[r0:r0 + nx, iu + NU * k:iu + NU * (k + 1)] = -b_k
        box = sp.hstack([sp.csr_matrix((NU * n, iu)), sp.eye(NU * n)])
        self.a_mat = sp.vstack([dyn.tocsr(), box], format="csc")
        self.l = np.concatenate([np.zeros(nx * (n + 1)), np.tile(t.u_min, n)])
        self.u = np.concatenate([np.zeros(nx * (n + 1)), np.tile(t.u_max, n)])
        self.q = np.zeros(nz)
        self.iu = iu
        self.solver = osqp.OSQP()
        self.solver.setup(cost, self.q, self.a_mat, self.l, self.u, verbose=False,
                          warm_starting=True, polishing=False, eps_abs=EPS, eps_rel=EPS,
                          rho=t.osqp_rho, max_iter=t.osqp_max_iter)

    @property
    def variable_count(self) -> int:
        return self.q.size

    @property
    def constraint_count(self) -> int:
        return self.l.size

    def solve(self, x0: np.ndarray, x_s: np.ndarray, u_s: np.ndarray,
              d_mps2: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, int]:
        """The first move (roll rad, pitch rad, Δc N) and OSQP's iteration count, for the state
        ``x0`` (model frame), targets ``x_s`` (N+1 rows) and ``u_s``, disturbance ``d`` and the
        input sent before ``u_prev``. Positions relative to ``x0``'s, as the full controller's QP."""
        n, nx = self.n, self.nx
        x0 = np.asarray(x0, float).copy()
        x_s = np.asarray(x_s, float).copy()
        x_s[:, :3] -= x0[:3]
        x0[:3] = 0.0
        self.q[:nx * n] = -(x_s[:n] @ self.q_mat).ravel()
        self.q[nx * n:nx * (n + 1)] = -self.p_mat @ x_s[n]
        u_s = np.asarray(u_s, float)
        self.q[self.iu:] = -(u_s[:n] @ self.r_mat).ravel() * self.r_weights
        # the changes' constant parts: u_0 - u_prev, and -K x_N - u_{N-1} + (K xs_N + us_N)
        offsets = np.zeros(NU * (n + 1))
        offsets[:NU] = -np.asarray(u_prev, float)
        offsets[NU * n:] = -(self.k @ x_s[n] + u_s[n])
        self.q += self.change.T @ (self.s_blocks @ offsets)
        self.l[:nx] = self.u[:nx] = x0
        d = np.asarray(d_mps2, float)
        drift = np.tile(self.bd @ d, n)
        drift[:nx] = self.bd_first @ d
        self.l[nx:nx * (n + 1)] = self.u[nx:nx * (n + 1)] = drift
        self.solver.update(q=self.q, l=self.l, u=self.u)
        res = self.solver.solve(raise_error=False)
        return res.x[self.iu:self.iu + NU], int(res.info.iter)
