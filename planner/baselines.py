"""PECM-HT, the paper's heuristic benchmark (Sec. V), and the feasible start of the optimiser.

PECM-HT: fly the shortest tour start -> users -> start at Vmax, hover above each user for an
equal share of the time left, and schedule users by the max-min LP on that trajectory. It is
evaluated under the exact GPECM like everything else.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from planner.errors import SolverError
from planner.params import Scenario, shortest_tour_m


def hover_tour(scenario: Scenario) -> np.ndarray:
    """q[0..N] of the heuristic: Vmax between users, equal hovering above each, back to start."""
    _, order = shortest_tour_m(scenario.start, scenario.users)
    stops = [scenario.start] + [scenario.users[i] for i in order] + [scenario.start]
    k = len(order)
    legs = [np.linalg.norm(b - a) for a, b in zip(stops, stops[1:])]
    hover = (scenario.duration_s - sum(legs) / scenario.max_speed_mps) / k
    # Breakpoints of the piecewise-linear position in time: arrive at a user, leave after hover.
    times, points, t = [0.0], [stops[0]], 0.0
    for i, (leg, nxt) in enumerate(zip(legs, stops[1:])):
        t += leg / scenario.max_speed_mps
        times.append(t)
        points.append(nxt)
        if i < k:
            t += hover
            times.append(t)
            points.append(nxt)
    times[-1] = scenario.duration_s  # absorb rounding
    pts = np.asarray(points)
    ts = np.arange(scenario.n_slots + 1) * scenario.slot_s
    q = np.stack([np.interp(ts, times, pts[:, 0]), np.interp(ts, times, pts[:, 1])], axis=-1)
    q[0] = q[-1] = scenario.start
    return q


def feasible_start(scenario: Scenario, guess: np.ndarray | None = None) -> np.ndarray:
    """The trajectory closest (least squares) to `guess` that meets every constraint.

    With no acceleration limit the hover tour is already feasible and comes back unchanged;
    with one, its corners are rounded until |a| <= a_max. The SCA needs a feasible start.
    """
    q0 = hover_tour(scenario) if guess is None else np.asarray(guess, dtype=float)
    if scenario.max_accel_mps2 is None:
        return q0
    dt, n = scenario.slot_s, scenario.n_slots
    q = cp.Variable((n + 1, 2))
    v = (q[1:] - q[:-1]) / dt
    a = cp.vstack([v[1:] - v[:-1], -v[-1:]]) / dt  # q[N+1] = q[N], as in slot_kinematics
    cons = [q[0] == scenario.start, q[n] == scenario.start,
            cp.norm(v, 2, axis=1) <= scenario.max_speed_mps,
            cp.norm(a, 2, axis=1) <= scenario.max_accel_mps2]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(q - q0) / 1e4), cons)
    prob.solve(solver=cp.CLARABEL)
    if prob.status not in ("optimal", "optimal_inaccurate") or q.value is None:
        raise SolverError(f"scenario.duration_s: {scenario.duration_s!r} s is too short to visit every user "
                          f"within max_speed_mps and max_accel_mps2 (start trajectory: {prob.status})")
    return np.asarray(q.value)
