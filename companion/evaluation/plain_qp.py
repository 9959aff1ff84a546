"""The bench's speed reference: the MPC's own prediction model as a plain QP.

Built here a second time, from the controller's public model (``model.a``, ``model.b``,
``model.bd``, ``lqr.p``) and its tuning, not from its QP: the dynamics as equality rows and the
input box, the same stage and terminal costs, and nothing else — no terminal set, no slacks, no
rate rows, no thrust/tilt coupling. OSQP at eps 1e-4, warm-started from the previous step. Fed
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
        self.bd = controller.model.bd
        nx = a.shape[0]
        self.n, self.nx = n, nx
        q = np.zeros((nx, nx))
        q[:NX6, :NX6] = t.q
        self.q_mat, self.r_mat, self.p_mat = q, t.r, controller.lqr.p
        cost = sp.block_diag([q] * n + [self.p_mat] + [t.r] * n, format="csc")
        cost.eliminate_zeros()
        nz = nx * (n + 1) + NU * n
        iu = nx * (n + 1)
        dyn = sp.lil_matrix((nx * (n + 1), nz))
        dyn[:nx, :nx] = np.eye(nx)
        for k in range(n):
            r0 = nx * (k + 1)
            dyn[r0:r0 + nx, r0:r0 + nx] = np.eye(nx)
            dyn[r0:r0 + nx, nx * k:nx * (k + 1)] = -a
            dyn[r0:r0 + nx, iu + NU * k:iu + NU * (k + 1)] = -b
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
              d_mps2: np.ndarray) -> tuple[np.ndarray, int]:
        """The first move (roll rad, pitch rad, Δc N) and OSQP's iteration count, for the state
        ``x0`` (model frame), targets ``x_s`` (N+1 rows) and ``u_s`` and disturbance ``d``.
        Positions relative to ``x0``'s, as the full controller's QP."""
        n, nx = self.n, self.nx
        x0 = np.asarray(x0, float).copy()
        x_s = np.asarray(x_s, float).copy()
        x_s[:, :3] -= x0[:3]
        x0[:3] = 0.0
        self.q[:nx * n] = -(x_s[:n] @ self.q_mat).ravel()
        self.q[nx * n:nx * (n + 1)] = -self.p_mat @ x_s[n]
        self.q[self.iu:] = -(np.asarray(u_s)[:n] @ self.r_mat).ravel()
        self.l[:nx] = self.u[:nx] = x0
        drift = self.bd @ np.asarray(d_mps2, float)
        self.l[nx:nx * (n + 1)] = self.u[nx:nx * (n + 1)] = np.tile(drift, n)
        self.solver.update(q=self.q, l=self.l, u=self.u)
        res = self.solver.solve(raise_error=False)
        return res.x[self.iu:self.iu + NU], int(res.info.iter)
