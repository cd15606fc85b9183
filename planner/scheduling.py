"""User scheduling for a fixed trajectory (paper, problem (8)): a max-min LP, and its rounding.

    max R  s.t.  R <= sum_n alpha_k[n] r_k[n]  (all k),  sum_k alpha_k[n] <= 1,  alpha >= 0

with r_k[n] = log2(1 + gamma_k[n]) in bit/s/Hz. Solved with Clarabel in its native conic form
(one nonnegative cone) on rates scaled to order one.
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp

from planner.errors import SolverError

_OK = {"Solved"}


def solver_settings(**overrides) -> clarabel.DefaultSettings:
    """Clarabel settings shared by the planner's solves: quiet, default tolerances."""
    s = clarabel.DefaultSettings()
    s.verbose = False
    for key, value in overrides.items():
        setattr(s, key, value)
    return s


def schedule_lp(rates: np.ndarray, settings: clarabel.DefaultSettings | None = None) -> tuple[np.ndarray, float]:
    """Relaxed max-min schedule for per-slot rates `rates` of shape (N, K), bit/s/Hz.

    Returns (alpha of shape (N, K) in [0, 1], the max-min sum of rates in bit/s/Hz).
    """
    r = np.asarray(rates, dtype=float)
    n, k = r.shape
    scale = max(float(np.mean(r)) * n / k, 1e-12)  # a user's fair share, so R is about 1
    rs = r / scale
    nv = n * k + 1  # alpha[n, k] flattened row-major, then R
    idx = np.arange(n * k)
    # Rows: R - sum_n r alpha_k <= 0 (K rows); sum_k alpha[n] <= 1 (N rows); -alpha <= 0.
    rows_fair = np.concatenate([idx % k, np.arange(k)])
    cols_fair = np.concatenate([idx, np.full(k, n * k)])
    vals_fair = np.concatenate([-rs.ravel(), np.ones(k)])
    a_fair = sp.csc_matrix((vals_fair, (rows_fair, cols_fair)), shape=(k, nv))
    a_slot = sp.csc_matrix((np.ones(n * k), (idx // k, idx)), shape=(n, nv))
    a_pos = sp.csc_matrix((-np.ones(n * k), (idx, idx)), shape=(n * k, nv))
    a = sp.vstack([a_fair, a_slot, a_pos], format="csc")
    b = np.concatenate([np.zeros(k), np.ones(n), np.zeros(n * k)])
    c = np.zeros(nv)
    c[-1] = -1.0
    solver = clarabel.DefaultSolver(sp.csc_matrix((nv, nv)), c, a, b,
                                    [clarabel.NonnegativeConeT(a.shape[0])], settings or solver_settings())
    sol = solver.solve()
    if str(sol.status) not in _OK:
        raise SolverError(f"scheduling LP: Clarabel status {sol.status} (N={n}, K={k})")
    x = np.asarray(sol.x)
    alpha = np.clip(x[:-1].reshape(n, k), 0.0, 1.0)
    return alpha, float(x[-1] * scale)


def round_schedule(alpha: np.ndarray) -> np.ndarray:
    """Binary schedule: each slot to the user with the largest alpha (paper, Sec. IV-C).

    A slot whose alpha are all zero (to 1e-9) stays idle (-1).
    """
    a = np.asarray(alpha, dtype=float)
    sched = np.argmax(a, axis=1)
    sched[np.max(a, axis=1) < 1e-9] = -1
    return sched


def schedule_one_hot(schedule: np.ndarray, n_users: int) -> np.ndarray:
    """alpha of shape (N, K) with a 1 in each served slot's user column."""
    s = np.asarray(schedule, dtype=int)
    return (s[:, None] == np.arange(n_users)[None, :]).astype(float)
