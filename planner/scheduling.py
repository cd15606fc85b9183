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

#: Schedule weights below this are zero to the LP's precision and are set to zero. An interior
#: point method returns them as 1e-9 ... 1e-7 in slots where a user is not served; kept, they
#: would put every slot into every user's rate cone of the trajectory step (four times the rows,
#: and a pattern no sparser than full) for a contribution below the solver's tolerance.
ALPHA_ZERO = 1e-6


def solver_settings(**overrides) -> clarabel.DefaultSettings:
    """Clarabel settings shared by the planner's solves: quiet, default tolerances.

    Presolve is off: it could only drop rows with infinite bounds (there are none), and with it
    on Clarabel refuses the in-place data updates that let a solver be reused.
    """
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.presolve_enable = False
    s.input_sparse_dropzeros = False
    for key, value in overrides.items():
        setattr(s, key, value)
    return s


class ScheduleLP:
    """The scheduling LP for N slots and K users, its Clarabel solver kept between solves.

    Only the rates change from one alternating iteration to the next, so the constraint
    pattern is fixed and the solver is updated in place instead of set up again.
    """

    def __init__(self, n: int, k: int, settings: clarabel.DefaultSettings | None = None):
        self.n, self.k = n, k
        self.settings = settings or solver_settings()
        nv = n * k + 1  # alpha[n, k] flattened row-major, then R
        idx = np.arange(n * k)
        # Rows: R - sum_n r alpha_k <= 0 (K rows); sum_k alpha[n] <= 1 (N rows); -alpha <= 0.
        rows_fair = np.concatenate([idx % k, np.arange(k)])
        cols_fair = np.concatenate([idx, np.full(k, n * k)])
        a_fair = sp.csc_matrix((np.ones(len(rows_fair)), (rows_fair, cols_fair)), shape=(k, nv))
        a_slot = sp.csc_matrix((np.ones(n * k), (idx // k, idx)), shape=(n, nv))
        a_pos = sp.csc_matrix((-np.ones(n * k), (idx, idx)), shape=(n * k, nv))
        self._a = sp.vstack([a_fair, a_slot, a_pos], format="csc")
        self._a.sort_indices()
        # Where the rate coefficients sit in A.data: column j < n*k holds -r[j] in row j % k.
        rows_of = self._a.indices
        col_of = np.repeat(np.arange(nv), np.diff(self._a.indptr))
        self._rate_pos = np.nonzero((rows_of < k) & (col_of < n * k))[0]
        self._rate_col = col_of[self._rate_pos]
        self._b = np.concatenate([np.zeros(k), np.ones(n), np.zeros(n * k)])
        self._c = np.zeros(nv)
        self._c[-1] = -1.0
        self._cones = [clarabel.NonnegativeConeT(self._a.shape[0])]
        self._solver = None

    def solve(self, rates: np.ndarray) -> tuple[np.ndarray, float]:
        """Relaxed max-min schedule for `rates` (N, K) in bit/s/Hz: (alpha (N, K), max-min rate)."""
        r = np.asarray(rates, dtype=float)
        if r.shape != (self.n, self.k):
            raise ValueError(f"rates: expected shape {(self.n, self.k)}, got {r.shape}")
        scale = max(float(np.mean(r)) * self.n / self.k, 1e-12)  # a user's fair share: R is about 1
        data = self._a.data.copy()
        data[self._rate_pos] = -r.ravel()[self._rate_col] / scale
        if self._solver is None or not self._solver.is_data_update_allowed():
            a = sp.csc_matrix((data, self._a.indices, self._a.indptr), shape=self._a.shape)
            self._solver = clarabel.DefaultSolver(sp.csc_matrix((len(self._c),) * 2), self._c, a, self._b,
                                                  self._cones, self.settings)
        else:
            self._solver.update(A=data)
        sol = self._solver.solve()
        if str(sol.status) not in _OK:
            raise SolverError(f"scheduling LP: Clarabel status {sol.status} (N={self.n}, K={self.k})")
        return clean_schedule(np.asarray(sol.x)[:-1].reshape(self.n, self.k), r)


def schedule_lp(rates: np.ndarray, settings: clarabel.DefaultSettings | None = None) -> tuple[np.ndarray, float]:
    """Relaxed max-min schedule for per-slot rates `rates` of shape (N, K), bit/s/Hz.

    Returns (alpha of shape (N, K) in [0, 1], the max-min sum of rates in bit/s/Hz).
    """
    r = np.asarray(rates, dtype=float)
    return ScheduleLP(*r.shape, settings=settings).solve(r)


def clean_schedule(alpha: np.ndarray, rates: np.ndarray) -> tuple[np.ndarray, float]:
    """alpha clipped to [0, 1] with weights below ALPHA_ZERO set to zero, and its max-min rate."""
    a = np.clip(np.asarray(alpha, dtype=float), 0.0, 1.0)
    a[a < ALPHA_ZERO] = 0.0
    return a, float(np.min(np.sum(a * rates, axis=0)))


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
