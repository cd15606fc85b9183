"""The alternating optimisation of the paper (Sec. IV): scheduling LP, trajectory SCA, Dinkelbach.

Each alternating (AO) iteration solves the scheduling LP for the current trajectory, then one
SCA step of the trajectory with Dinkelbach's lambda set to the current ratio (lambda is updated
once per SCA step rather than driven to convergence for every linearisation: the step with
lambda = R(q^t)/E(q^t) already guarantees a ratio no lower than lambda, so the ratio rises
monotonically and each step costs one conic solve; see `dinkelbach_inner`). The loop stops
when the EE of the convexified problem changes by less than epsilon (relative).

At convergence alpha is made binary (each slot to its largest alpha) and, with `polish`, the
trajectory gets further SCA steps for that binary schedule: the relaxed schedule's fractional
slots are what rounding loses, and re-optimising for the rounded one wins it back. The result
is always reported under the exact GPECM (kappa with a.v), never the surrogate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import clarabel
import numpy as np

from planner.baselines import feasible_start, hover_tour
from planner.errors import SolverError, require_extra
from planner.params import Scenario
from planner.plan import Plan
from planner.scheduling import ScheduleLP, round_schedule, schedule_lp, schedule_one_hot, solver_settings
from planner.trajectory import TrajectoryProblem, rates_at

MODELS = ("gpecm", "zeng")


@dataclass(frozen=True)
class SolveOptions:
    """How hard to try. Defaults reproduce the paper's algorithm with epsilon from the scenario."""

    max_iterations: int = 200
    polish: bool = True  # SCA steps for the rounded (binary) schedule after convergence
    polish_iterations: int = 50
    dinkelbach_inner: bool = False  # drive lambda to convergence for every linearisation
    dinkelbach_tolerance: float = 1e-6
    tol_gap: float = 1e-6  # Clarabel's gap tolerances (abs and rel); scaled objective is O(1)
    tol_feas: float = 1e-8
    backend: str = "clarabel"  # "clarabel": native conic assembly; "cvxpy": the readable reference

    def clarabel_settings(self) -> clarabel.DefaultSettings:
        return solver_settings(tol_gap_abs=self.tol_gap, tol_gap_rel=self.tol_gap, tol_feas=self.tol_feas)


Progress = Callable[[dict], None]


def _fair_rate(alpha: np.ndarray, rates: np.ndarray) -> float:
    """min_k sum_n alpha_k[n] r_k[n], bit/s/Hz."""
    return float(np.min(np.sum(alpha * rates, axis=0)))


def _exact_ee(scenario: Scenario, q: np.ndarray, schedule: np.ndarray) -> float:
    return Plan(scenario, "", q, schedule).ee_bits_per_joule


class _Counter:
    def __init__(self):
        self.clarabel_seconds = 0.0
        self.solves = 0


def _schedule(lp_solve, rates: np.ndarray, counter: _Counter) -> np.ndarray:
    """The scheduling LP: one Clarabel call (its data update and solve), timed as such."""
    t0 = time.perf_counter()
    alpha, _ = lp_solve(rates)
    counter.clarabel_seconds += time.perf_counter() - t0
    counter.solves += 1
    return alpha


def _sca_step(problem: TrajectoryProblem, q: np.ndarray, alpha: np.ndarray, options: SolveOptions,
              counter: _Counter) -> np.ndarray:
    """One SCA linearisation around q: one Dinkelbach solve, or Dinkelbach to convergence."""
    rate_scale = max(_fair_rate(alpha, rates_at(problem.scenario, q)), 1e-9)
    lam = 1.0 / (problem.surrogate_power_w(q).sum() / problem.ph)  # R/E at q^t, scaled (R = 1)
    for _ in range(50 if options.dinkelbach_inner else 1):
        res = problem.step(q, alpha, lam, rate_scale)
        counter.clarabel_seconds += res.solve_seconds
        counter.solves += 1
        if not options.dinkelbach_inner or res.objective <= options.dinkelbach_tolerance:
            break
        lam = res.rate / res.energy  # Dinkelbach: lambda <- R(x*) / E(x*)
    return res.positions_m


def optimise(scenario: Scenario, model: str = "gpecm", options: SolveOptions | None = None,
             progress: Progress | None = None, start: np.ndarray | None = None) -> Plan:
    """Jointly optimise trajectory and schedule for EE under `model` ('gpecm' or 'zeng').

    Returns a Plan whose summary is evaluated under the exact GPECM. `progress`, when given,
    is called with a dict after every AO iteration. `start`: initial q[0..N] (default: the
    hover tour, made feasible for the acceleration limit).
    """
    if model not in MODELS:
        raise ValueError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")
    options = options or SolveOptions()
    t0 = time.perf_counter()
    counter = _Counter()
    settings = options.clarabel_settings()
    if options.backend == "cvxpy":
        require_extra("cvxpy", "reference", "the cvxpy reference backend")
        from planner.reference import CvxpyTrajectoryProblem, schedule_lp_cvxpy as lp_solve

        problem = CvxpyTrajectoryProblem(scenario, model, settings=settings)
    elif options.backend == "clarabel":
        problem = TrajectoryProblem(scenario, model, settings=settings)
        lp_solve = ScheduleLP(scenario.n_slots, len(scenario.users_m), settings).solve
    else:
        raise ValueError(f"backend: expected 'clarabel' or 'cvxpy', got {options.backend!r}")
    q = feasible_start(scenario) if start is None else np.asarray(start, dtype=float)
    history: list[dict] = []
    ee_prev = None
    converged = False
    k = len(scenario.users_m)
    iteration = 0
    alpha = None
    for iteration in range(1, options.max_iterations + 1):
        alpha = _schedule(lp_solve, rates_at(scenario, q), counter)
        q = _sca_step(problem, q, alpha, options, counter)
        ee = _fair_rate(alpha, rates_at(scenario, q)) * scenario.channel.bandwidth_hz / problem.surrogate_power_w(q).sum()
        entry = {"iteration": iteration, "phase": "ao", "ee_surrogate_bits_per_joule": ee,
                 "ee_exact_bits_per_joule": _exact_ee(scenario, q, round_schedule(alpha))}
        history.append(entry)
        if progress:
            progress(entry)
        if ee_prev is not None and abs(ee - ee_prev) <= scenario.epsilon * abs(ee_prev):
            converged = True
            break
        ee_prev = ee
    # The LP once more at the final trajectory, then the binary decision.
    alpha = _schedule(lp_solve, rates_at(scenario, q), counter)
    schedule = round_schedule(alpha)
    best_q, best_ee = q, _exact_ee(scenario, q, schedule)
    if options.polish:
        one_hot = schedule_one_hot(schedule, k)
        prev = None
        for j in range(1, options.polish_iterations + 1):
            q = _sca_step(problem, q, one_hot, options, counter)
            ee_sur = _fair_rate(one_hot, rates_at(scenario, q)) * scenario.channel.bandwidth_hz / problem.surrogate_power_w(q).sum()
            ee = _exact_ee(scenario, q, schedule)
            entry = {"iteration": iteration + j, "phase": "polish", "ee_surrogate_bits_per_joule": ee_sur,
                     "ee_exact_bits_per_joule": ee}
            history.append(entry)
            if progress:
                progress(entry)
            if ee > best_ee:
                best_q, best_ee = q, ee
            if prev is not None and abs(ee_sur - prev) <= scenario.epsilon * abs(prev):
                break
            prev = ee_sur
    elapsed = time.perf_counter() - t0
    return Plan(scenario, model, best_q, schedule, ao_iterations=iteration, solve_seconds=elapsed,
                converged=converged, history=history,
                stats={"clarabel_seconds": counter.clarabel_seconds, "solves": counter.solves})


def pecm_ht(scenario: Scenario) -> Plan:
    """The PECM-HT benchmark: hover tour at Vmax with the max-min LP schedule, rounded."""
    t0 = time.perf_counter()
    q = feasible_start(scenario, hover_tour(scenario))
    alpha, _ = schedule_lp(rates_at(scenario, q))
    return Plan(scenario, "pecm-ht", q, round_schedule(alpha), ao_iterations=0,
                solve_seconds=time.perf_counter() - t0)


def solve(scenario: Scenario, scheme: str = "gpecm", **kw) -> Plan:
    """One entry point for the three schemes: 'gpecm', 'zeng' (optimised with kappa = 1), 'pecm-ht'."""
    if scheme == "pecm-ht":
        return pecm_ht(scenario)
    if scheme in MODELS:
        return optimise(scenario, scheme, **kw)
    raise ValueError(f"model: expected gpecm, zeng or pecm-ht, got {scheme!r}")


__all__ = ["MODELS", "SolveOptions", "optimise", "pecm_ht", "solve", "SolverError"]
