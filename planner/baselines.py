"""PECM-HT, the paper's heuristic benchmark (Sec. V), and the feasible start of the optimiser.

PECM-HT: fly the shortest tour start -> users -> start at Vmax, hover above each user for an
equal share of the time left, and schedule users by the max-min LP on that trajectory. It is
evaluated under the exact GPECM like everything else. When T is too short to fly the whole tour
at Vmax, the tour is shrunk towards the start until it fits (no hovering): users need not be
flown over to be served.
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp

from planner.errors import SolverError
from planner.params import Scenario, shortest_tour_m


def hover_tour(scenario: Scenario) -> np.ndarray:
    """q[0..N] of the heuristic: Vmax between users, equal hovering above each, back to start.

    If the tour takes longer than T at Vmax, its stops are pulled towards the start by the factor
    Vmax T / tour length, so that it takes exactly T with no hovering.
    """
    tour, order = shortest_tour_m(scenario.start, scenario.users)
    stops = [scenario.start] + [scenario.users[i] for i in order] + [scenario.start]
    reach = scenario.max_speed_mps * scenario.duration_s
    if tour > reach:
        stops = [scenario.start + (reach / tour) * (p - scenario.start) for p in stops]
    k = len(order)
    legs = [np.linalg.norm(b - a) for a, b in zip(stops, stops[1:])]
    hover = max(scenario.duration_s - sum(legs) / scenario.max_speed_mps, 0.0) / k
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
    with one, its corners (and its start from rest and final stop) are rounded until
    |a| <= a_max in every charged slot -1..N-1 (planner.power.charged_kinematics). The SCA needs
    a feasible start. A quadratic programme in Clarabel's conic form, positions in Vmax dt:

        min |y - y0|^2  s.t.  y[0] = y[N] = start,  |y[n+1] - y[n]| <= 1,
                              |second difference of y, with y[-1] = y[0], y[N+1] = y[N]| <= a_max dt / Vmax
    """
    q0 = hover_tour(scenario) if guess is None else np.asarray(guess, dtype=float)
    if scenario.max_accel_mps2 is None and scenario.max_jerk_mps3 is None:
        return q0
    n, dt, vmax = scenario.n_slots, scenario.slot_s, scenario.max_speed_mps
    lq = vmax * dt
    nv = 2 * (n + 1)  # y[k, c] at 2 k + c
    y0 = (q0 / lq).ravel()
    start = scenario.start / lq
    k = np.arange(n)
    rows, cols, vals, b, cones = [], [], [], [], []
    row = 0

    def block(r, c, v, bb):
        nonlocal row
        rows.append(np.asarray(r).ravel() + row)
        cols.append(np.asarray(c).ravel())
        vals.append(np.asarray(v, dtype=float).ravel())
        b.append(np.asarray(bb, dtype=float))
        row += len(bb)

    # y[0] = y[N] = start (s = b - A y = 0).
    block(np.arange(4), [0, 1, 2 * n, 2 * n + 1], np.ones(4), np.tile(start, 2))
    cones.append(clarabel.ZeroConeT(4))
    # Speed, slot n: s = [1; y[n+1] - y[n]] in SOC3 (s = b - A y: A holds the negated difference).
    r3 = np.stack([3 * k + 1, 3 * k + 2], 1)  # (n, 2): the row of each component
    block(np.repeat(r3[..., None], 2, -1), np.stack([2 * (k + 1)[:, None] + [0, 1], 2 * k[:, None] + [0, 1]], -1),
          np.tile([-1.0, 1.0], (n, 2, 1)), np.tile([1.0, 0.0, 0.0], n))
    cones += [clarabel.SecondOrderConeT(3)] * n
    # Acceleration, charged slots -1..N-1: s = [cap; y[j+1] - 2 y[j] + y[j-1]], j = 0..N, ends padded.
    j = np.arange(n + 1)
    prev, nxt = np.maximum(j - 1, 0)[:, None], np.minimum(j + 1, n)[:, None]
    comp = np.array([0, 1])
    if scenario.max_accel_mps2 is not None:
        cap = scenario.max_accel_mps2 * dt / vmax
        r3 = np.stack([3 * j + 1, 3 * j + 2], 1)
        block(np.repeat(r3[..., None], 3, -1),
              np.stack([2 * nxt + comp, 2 * j[:, None] + comp, 2 * prev + comp], -1),
              np.tile([-1.0, 2.0, -1.0], (n + 1, 2, 1)), np.tile([cap, 0.0, 0.0], n + 1))
        cones += [clarabel.SecondOrderConeT(3)] * (n + 1)
    if scenario.max_jerk_mps3 is not None:
        # Jerk: differences of those accelerations, from the hover's zero to the rest's (n + 2 rows).
        acc = sp.csr_matrix((np.tile([1.0, -2.0, 1.0], n + 1), (np.repeat(j, 3), np.stack([nxt[:, 0], j, prev[:, 0]], 1).ravel())),
                            shape=(n + 1, n + 1))
        zero = sp.csr_matrix((1, n + 1))
        jerk = (sp.vstack([acc, zero]) - sp.vstack([zero, acc])).tocoo()
        jerk.sum_duplicates()
        keep = jerk.data != 0
        jr, jc, jv = jerk.row[keep], jerk.col[keep], jerk.data[keep]
        cap_j = scenario.max_jerk_mps3 * dt * dt / vmax
        m = n + 2
        block(np.concatenate([3 * jr + 1, 3 * jr + 2]), np.concatenate([2 * jc, 2 * jc + 1]), -np.concatenate([jv, jv]),
              np.tile([cap_j, 0.0, 0.0], m))
        cones += [clarabel.SecondOrderConeT(3)] * m
    a = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(row, nv))
    from planner.scheduling import solver_settings

    solver = clarabel.DefaultSolver(sp.identity(nv, format="csc") * 2.0, -2.0 * y0, a, np.concatenate(b),
                                    cones, solver_settings())
    sol = solver.solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        raise SolverError(f"scenario.max_accel_mps2: no start trajectory within max_speed_mps, max_accel_mps2 and "
                          f"max_jerk_mps3 (Clarabel status {sol.status})")
    q = np.asarray(sol.x).reshape(n + 1, 2) * lq
    q[0] = q[-1] = scenario.start
    return q
