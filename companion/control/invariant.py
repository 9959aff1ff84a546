"""Terminal ingredients of the MPC: P_inf, the LQR gain K and the maximal invariant set O_inf.

O_inf is the largest set of deviations ``dx = x - x_s`` from a steady state from which the LQR
closed loop ``dx+ = (A - B K) dx`` never violates the constraints (state bounds, input bounds
on ``u = u_s - K dx`` and the input-rate bound between consecutive steps). It is computed with
the standard recursive algorithm (Gilbert & Tan 1991): add the constraints propagated one step
further until every new row is redundant (an LP each), then remove redundant rows. Sets are
cached on disk, keyed by a hash of everything that determines them.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov
from scipy.optimize import linprog

CACHE_ENV_VAR = "COMPANION_CACHE_DIR"
"""Overrides the cache directory (default ``$XDG_CACHE_HOME/px4-mpc-companion`` or ``~/.cache/...``)."""
_ALGORITHM_VERSION = "oinf-v1"
_LP_TOL = 1e-9
_COUPLING_TOL = 1e-10  # entries this small relative to the largest count as structural zeros


class InvariantSetError(ValueError):
    """O_inf could not be computed (empty, unbounded, or no convergence)."""


@dataclass(frozen=True)
class LqrDesign:
    """Infinite-horizon LQR of ``(A, B, Q, R)``: ``u = -K x``, cost-to-go ``x' P x``."""

    k: np.ndarray  # (m, n)
    p: np.ndarray  # (n, n)
    a_cl: np.ndarray  # (n, n), A - B K


def lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> LqrDesign:
    """Discrete LQR from scipy's DARE solution. Raises ValueError if there is no stabilising one."""
    try:
        p = solve_discrete_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"the DARE has no stabilising solution ({exc})") from None
    k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    a_cl = a - b @ k
    if not np.all(np.isfinite(p)) or np.max(np.abs(np.linalg.eigvals(a_cl))) >= 1.0:
        raise ValueError("the DARE has no stabilising solution (closed loop not stable)")
    return LqrDesign(k=k, p=p, a_cl=a_cl)


def lqr_cost_to_go(design: LqrDesign, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """P_S: the cost of the law ``u = -K x`` from ``x`` on, ``sum_k x_k' Q x_k + u_k' R u_k +
    (u_{k+1} - u_k)' S (u_{k+1} - u_k)`` = ``x' P_S x``. Along the law ``u_{k+1} - u_k =
    -K (A_cl - I) x_k``, so ``P_S = A_cl' P_S A_cl + Q + K'RK + D'SD`` with ``D = K (A_cl - I)``;
    for S = 0 it is the DARE's P."""
    k, a_cl = design.k, design.a_cl
    d = k @ (a_cl - np.eye(a_cl.shape[0]))
    stage = q + k.T @ r @ k + d.T @ s @ d
    p_s = solve_discrete_lyapunov(a_cl.T, stage)
    return 0.5 * (p_s + p_s.T)


@dataclass(frozen=True)
class Polytope:
    """``{dx : H dx <= h}`` in deviation coordinates; rows normalised to unit length."""

    h_mat: np.ndarray  # (m, n)
    h_vec: np.ndarray  # (m,)
    iterations: int  # steps of propagation until convergence (the determinedness index)

    @property
    def facets(self) -> int:
        """Number of irredundant half-spaces."""
        return int(self.h_vec.shape[0])

    def contains(self, dx: np.ndarray, tol: float = 1e-9) -> bool:
        """True if ``dx`` (n,) lies in the set."""
        return bool(np.all(self.h_mat @ np.asarray(dx, float) <= self.h_vec + tol))


def closed_loop_constraints(
    k: np.ndarray, a_cl: np.ndarray, x_max: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
    du_max: np.ndarray, u_s: np.ndarray | None = None,
    u_polytope: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Constraints ``F dx <= f`` on a deviation for the closed loop ``u = u_s - K dx``.

    |x| <= x_max (about a steady state at the origin), u_min <= u <= u_max, the extra input
    half-spaces ``G u <= g`` of ``u_polytope`` and |u+ - u| = |K (A_cl - I) dx| <= du_max.
    """
    n = a_cl.shape[0]
    u_s = np.zeros(k.shape[0]) if u_s is None else np.asarray(u_s, float)
    eye = np.eye(n)
    rate = k @ (a_cl - eye)
    f_mat = np.vstack([eye, -eye, -k, k, rate, -rate])
    f_vec = np.concatenate([x_max, x_max, u_max - u_s, u_s - u_min, du_max, du_max])
    if u_polytope is not None:
        g_mat, g_vec = u_polytope
        f_mat = np.vstack([f_mat, -g_mat @ k])
        f_vec = np.concatenate([f_vec, g_vec - g_mat @ u_s])
    return f_mat, f_vec


def _normalise(f_mat: np.ndarray, f_vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norms = np.linalg.norm(f_mat, axis=1)
    keep = norms > 1e-12
    if np.any(f_vec[~keep] < 0):
        raise InvariantSetError("a constraint 0 <= f with f < 0: the constraint set is empty")
    return f_mat[keep] / norms[keep, None], f_vec[keep] / norms[keep]


def _lp_max(c: np.ndarray, a_ub: np.ndarray, b_ub: np.ndarray) -> float:
    """max c'x s.t. a_ub x <= b_ub (inf if unbounded)."""
    res = linprog(-c, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * c.size, method="highs")
    if res.status == 2:
        raise InvariantSetError("the constraint set is empty")
    if res.status == 3:
        return float("inf")
    if res.status != 0:
        raise InvariantSetError(f"LP failed: {res.message}")
    return float(-res.fun)


def remove_redundant(h_mat: np.ndarray, h_vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop every half-space implied by the others (one LP per row)."""
    h_mat, h_vec = _normalise(h_mat, h_vec)
    # exact duplicates first (cheap)
    _, first = np.unique(np.round(np.column_stack([h_mat, h_vec]), 12), axis=0, return_index=True)
    order = np.sort(first)
    h_mat, h_vec = h_mat[order], h_vec[order]
    keep = np.ones(h_vec.size, dtype=bool)
    for i in range(h_vec.size):
        keep[i] = False
        relaxed_vec = np.append(h_vec[keep], h_vec[i] + 1.0)
        relaxed_mat = np.vstack([h_mat[keep], h_mat[i]])
        if _lp_max(h_mat[i], relaxed_mat, relaxed_vec) > h_vec[i] + 1e-9:
            keep[i] = True
    return h_mat[keep], h_vec[keep]


def maximal_invariant_set(
    a_cl: np.ndarray, f_mat: np.ndarray, f_vec: np.ndarray, max_iterations: int = 500,
) -> Polytope:
    """O_inf of ``dx+ = a_cl dx`` under ``f_mat dx <= f_vec`` (general n, any polytope).

    Raises InvariantSetError if the set is empty (origin excluded) or the recursion does not
    terminate within ``max_iterations`` steps.
    """
    f_mat, f_vec = _normalise(np.asarray(f_mat, float), np.asarray(f_vec, float))
    if np.any(f_vec < 0):
        raise InvariantSetError("the steady state violates the constraints: O_inf is empty")
    h_mat, h_vec = f_mat.copy(), f_vec.copy()
    power = np.eye(a_cl.shape[0])
    for t in range(1, max_iterations + 1):
        power = power @ a_cl
        new_mat = f_mat @ power
        redundant = all(
            _lp_max(row, h_mat, h_vec) <= bound + _LP_TOL * max(1.0, abs(bound))
            for row, bound in zip(new_mat, f_vec)
        )
        if redundant:
            h_mat, h_vec = remove_redundant(h_mat, h_vec)
            return Polytope(h_mat=h_mat, h_vec=h_vec, iterations=t - 1)
        h_mat = np.vstack([h_mat, new_mat])
        h_vec = np.concatenate([h_vec, f_vec])
    raise InvariantSetError(f"O_inf recursion did not terminate in {max_iterations} steps")


def _axis_blocks(a_cl: np.ndarray, f_mat: np.ndarray) -> list[np.ndarray] | None:
    """Index sets that decouple both the closed loop and every constraint row, or None."""
    n = a_cl.shape[0]
    a_big = np.abs(a_cl) > _COUPLING_TOL * np.abs(a_cl).max()
    coupling = a_big | a_big.T
    for row in f_mat:
        idx = np.flatnonzero(np.abs(row) > _COUPLING_TOL * np.abs(row).max())
        coupling[np.ix_(idx, idx)] = True
    label = -np.ones(n, dtype=int)
    blocks = []
    for start in range(n):
        if label[start] >= 0:
            continue
        stack, members = [start], []
        label[start] = len(blocks)
        while stack:
            i = stack.pop()
            members.append(i)
            for j in np.flatnonzero(coupling[i]):
                if label[j] < 0:
                    label[j] = len(blocks)
                    stack.append(j)
        blocks.append(np.array(sorted(members)))
    return blocks if len(blocks) > 1 else None


def decoupled_maximal_invariant_set(a_cl: np.ndarray, f_mat: np.ndarray, f_vec: np.ndarray) -> Polytope:
    """O_inf, computed per decoupled block when the loop and the constraints decouple.

    The product of the blocks' maximal invariant sets is the maximal invariant set of the whole
    (each block's constraints involve only its own coordinates); otherwise the general
    algorithm runs on the full state. Couplings below ``_COUPLING_TOL`` (round-off of the DARE)
    are treated as zero.
    """
    f_mat, f_vec = _normalise(np.asarray(f_mat, float), np.asarray(f_vec, float))
    blocks = _axis_blocks(a_cl, f_mat)
    if blocks is None:
        return maximal_invariant_set(a_cl, f_mat, f_vec)
    n = a_cl.shape[0]
    rows, vecs, iterations = [], [], 0
    for idx in blocks:
        others = np.abs(np.delete(f_mat, idx, axis=1))
        sel = np.flatnonzero(np.all(others <= _COUPLING_TOL * np.abs(f_mat).max(axis=1, keepdims=True), axis=1))
        part = maximal_invariant_set(a_cl[np.ix_(idx, idx)], f_mat[np.ix_(sel, idx)], f_vec[sel])
        full = np.zeros((part.facets, n))
        full[:, idx] = part.h_mat
        rows.append(full)
        vecs.append(part.h_vec)
        iterations = max(iterations, part.iterations)
    return Polytope(h_mat=np.vstack(rows), h_vec=np.concatenate(vecs), iterations=iterations)


def cache_dir() -> Path:
    """Where O_inf sets are cached: ``$COMPANION_CACHE_DIR``, else the XDG user cache."""
    override = os.environ.get(CACHE_ENV_VAR)
    if override:
        return Path(override)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "px4-mpc-companion"


def cache_key(a_cl: np.ndarray, f_mat: np.ndarray, f_vec: np.ndarray) -> str:
    """Hash of everything that determines O_inf (closed loop and constraints, incl. A, B, K)."""
    digest = hashlib.sha256(_ALGORITHM_VERSION.encode())
    for arr in (a_cl, f_mat, f_vec):
        arr = np.ascontiguousarray(np.asarray(arr, dtype=np.float64))
        digest.update(str(arr.shape).encode())
        digest.update(arr.tobytes())
    return digest.hexdigest()[:32]


def cached_maximal_invariant_set(
    a_cl: np.ndarray, f_mat: np.ndarray, f_vec: np.ndarray, directory: Path | None = None,
) -> Polytope:
    """:func:`decoupled_maximal_invariant_set`, read from or written to the disk cache.

    An unreadable or unwritable cache only costs the computation.
    """
    directory = cache_dir() if directory is None else Path(directory)
    path = directory / f"oinf-{cache_key(a_cl, f_mat, f_vec)}.npz"
    try:
        with np.load(path) as data:
            return Polytope(h_mat=data["h_mat"], h_vec=data["h_vec"], iterations=int(data["iterations"]))
    except (OSError, KeyError, ValueError):
        pass
    polytope = decoupled_maximal_invariant_set(a_cl, f_mat, f_vec)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=directory, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, h_mat=polytope.h_mat, h_vec=polytope.h_vec, iterations=polytope.iterations)
        os.replace(tmp, path)
    except OSError:
        pass
    return polytope
