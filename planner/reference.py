"""The readable reference: the same convex sub-problems written in cvxpy, rebuilt for every solve.

Tests check that the Clarabel conic assembly in `planner.trajectory` solves the same problem;
the benchmark times the whole paper solve with this backend against the native one. The
formulation is the paper's (problem (20) with constraints (19a)-(19c)), with G substituted and
the scaling of `TrajectoryProblem` (positions in Vmax*dt, power in hover power).
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from planner.errors import SolverError
from planner.scheduling import clean_schedule, solver_settings
from planner.trajectory import SPEED_MARGIN, StepResult, TrajectoryProblem


def schedule_lp_cvxpy(rates: np.ndarray, settings=None) -> tuple[np.ndarray, float]:
    """Problem (8) in cvxpy: relaxed max-min schedule, (alpha (N, K), max-min rate)."""
    n, k = rates.shape
    scale = max(float(np.mean(rates)) * n / k, 1e-12)
    alpha = cp.Variable((n, k), nonneg=True)
    r = cp.Variable()
    prob = cp.Problem(cp.Maximize(r), [r <= cp.sum(cp.multiply(alpha, rates / scale), axis=0),
                                       cp.sum(alpha, axis=1) <= 1])
    prob.solve(solver=cp.CLARABEL)
    if prob.status != "optimal":
        raise SolverError(f"scheduling LP (cvxpy): {prob.status}")
    return clean_schedule(alpha.value, rates)


class CvxpyTrajectoryProblem(TrajectoryProblem):
    """Same sub-problem, stated in cvxpy and compiled anew at every step."""

    def step(self, positions_m, alpha, lam, rate_scale) -> StepResult:
        sc, N, Ns = self.scenario, self.N, self.Ns
        lp = self.linearisation(positions_m)
        x = cp.Variable((N + 2, 2))  # q[-1..N], scaled: slots -1..N-1 are charged
        L, M, S, R = cp.Variable(Ns), cp.Variable(Ns), cp.Variable(Ns), cp.Variable()
        u = x[1:] - x[:-1]  # v / Vmax
        nxt = np.minimum(np.arange(Ns) + 2, N + 1)  # q[N+1] = q[N]
        acc_g = self.ca * (x[nxt] - 2 * x[1:] + x[:-1])  # a / g
        u2 = cp.sum(cp.square(u), axis=1)
        start = sc.start / self.lq
        cons = [x[0] == start, x[1] == start, x[N + 1] == start,  # q[-1] = q[0] = q[N] = start
                cp.norm(u, 2, axis=1) <= 1 - SPEED_MARGIN, M >= 0, S >= 0]
        g = sc.airframe.gravity_mps2
        if sc.max_accel_mps2 is not None:
            cons.append(cp.norm(acc_g, 2, axis=1) <= sc.max_accel_mps2 / g)
        if sc.max_jerk_mps3 is not None:  # from the hover's zero acceleration to the rest's
            zero = np.zeros((1, 2))
            jerk = cp.vstack([acc_g, zero]) - cp.vstack([zero, acc_g])
            cons.append(cp.norm(jerk, 2, axis=1) <= sc.max_jerk_mps3 * self.dt / g)
        if sc.max_corner_accel_mps2 is not None and Ns > 3:  # across the track, linearised at q^t
            ut = lp.u[1:Ns - 1]
            speed = np.linalg.norm(ut, axis=1)
            nrm = np.where(speed[:, None] > 1e-6, np.stack([-ut[:, 1], ut[:, 0]], 1) / np.maximum(speed, 1e-12)[:, None], 0.0)
            lateral = cp.sum(cp.multiply(nrm, acc_g[1:Ns - 1]), axis=1)
            cons.append(cp.abs(lateral) <= sc.max_corner_accel_mps2 / g)
        if self.model == "gpecm":
            mu = cp.norm(acc_g, 2, axis=1) + self.cd * u2
            cons.append(1 + cp.square(mu) <= 2 * cp.multiply(lp.L, L) - lp.L ** 2)  # (19a)
        else:
            cons.append(L == 1)
        lin = self.r * (2 * cp.sum(cp.multiply(lp.u, u), axis=1) - np.sum(lp.u ** 2, axis=1))
        cons.append(cp.SOC(2 * M + lin, cp.vstack([-lin, 2 * L]), axis=0))  # (19b): L^2 <= M (M + lin)
        cons.append(cp.square(L) <= lp.S ** 2 / lp.M + 2 * cp.multiply(lp.S / lp.M, S - lp.S)
                    - cp.multiply((lp.S / lp.M) ** 2, M - lp.M))  # (19c)
        h2, g0 = sc.altitude_m ** 2, sc.channel.reference_snr
        q_t = np.asarray(positions_m)[:N]
        for k, g in enumerate(sc.users):
            d_t = h2 + np.sum((q_t - g) ** 2, axis=1)
            slope = g0 / (np.log(2) * d_t * (d_t + g0))
            d_new = h2 + self.lq ** 2 * cp.sum(cp.square(x[1:N + 1] - g / self.lq), axis=1)  # q[0..N-1]
            rate_lb = np.log2(1 + g0 / d_t) - cp.multiply(slope, d_new - d_t)
            cons.append(R <= cp.sum(cp.multiply(alpha[:, k], rate_lb)) / rate_scale)
        energy = (self.const_power + self.w_blade * cp.sum(u2) + self.w_ind * cp.sum(S)
                  + self.w_par * cp.sum(cp.power(cp.norm(u, 2, axis=1), 3)))
        prob = cp.Problem(cp.Maximize(R - lam * energy), cons)
        t0 = time.perf_counter()
        # The SciPy canonicaliser is what cvxpy falls back to for this problem anyway; naming it
        # avoids the warning.
        prob.solve(solver=cp.CLARABEL, canon_backend=cp.SCIPY_CANON_BACKEND, **_cvxpy_settings(self.settings))
        wall = time.perf_counter() - t0
        if prob.status not in ("optimal", "optimal_inaccurate"):
            raise SolverError(f"trajectory SCA step (cvxpy): {prob.status}")
        q = np.asarray(x.value)[1:] * self.lq
        q[0] = q[N] = sc.start
        stats = prob.solver_stats
        return StepResult(q, float(prob.value), float(R.value), float(energy.value),
                          float(stats.solve_time or wall), int(stats.num_iters or 0), prob.status)


def _cvxpy_settings(settings) -> dict:
    if settings is None:
        return {}
    return {k: getattr(settings, k) for k in ("tol_gap_abs", "tol_gap_rel", "tol_feas")}


__all__ = ["CvxpyTrajectoryProblem", "schedule_lp_cvxpy", "solver_settings"]
