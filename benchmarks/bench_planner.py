"""Planner speed, measured side by side in one run.

    python benchmarks/bench_planner.py [--quick]

(a) the whole paper-scenario solve (T = 150 s) with the native Clarabel assembly against the
    plain re-implementation that states the problem in cvxpy and rebuilds it for every solve;
(b) the share of the native run spent inside Clarabel;
(c) one SCA step for N = 150 ... 2400 slots with K = 4 and K = 16 users, and the growth exponent
    of its time in N (least-squares slope of log time against log N).
Times are wall-clock on whatever machine runs this; the ratios are what to compare.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from planner.baselines import feasible_start
from planner.optimiser import SolveOptions, optimise
from planner.params import load_scenario, validate
from planner.scheduling import schedule_lp
from planner.trajectory import TrajectoryProblem, rates_at


def whole_solve(repeats: int) -> None:
    paper = load_scenario()
    native = [optimise(paper, "gpecm") for _ in range(repeats)]
    t_native = min(p.solve_seconds for p in native)
    ref = optimise(paper, "gpecm", SolveOptions(backend="cvxpy"))
    p = min(native, key=lambda p: p.solve_seconds)
    share = p.stats["clarabel_seconds"] / p.solve_seconds
    print("(a) paper scenario, T = 150 s, whole GPECM solve")
    print(f"    native conic assembly : {t_native:7.3f} s  ({p.stats['solves']} convex solves, "
          f"EE {p.ee_bits_per_joule:.2f} bit/J; best of {repeats})")
    print(f"    cvxpy, rebuilt per solve: {ref.solve_seconds:7.3f} s  ({ref.stats['solves']} convex solves, "
          f"EE {ref.ee_bits_per_joule:.2f} bit/J)")
    print(f"    speed-up              : {ref.solve_seconds / t_native:7.1f} x")
    print(f"(b) share of the native run inside Clarabel: {100 * share:.1f} %")


def users_for(k: int) -> tuple[tuple[float, float], ...]:
    if k == 4:
        return load_scenario().users_m
    rng = np.random.default_rng(7)
    return tuple(map(tuple, rng.uniform(-400, 700, size=(k, 2)).round(1)))


def one_step(n: int, k: int) -> tuple[float, float, int]:
    base = load_scenario()
    sc = validate(dataclasses.replace(base, duration_s=float(n), users_m=users_for(k)))
    q = feasible_start(sc)
    alpha, rate = schedule_lp(rates_at(sc, q))
    t0 = time.perf_counter()
    prob = TrajectoryProblem(sc, "gpecm", settings=SolveOptions().clarabel_settings())
    lam = 1.0 / (prob.surrogate_power_w(q).sum() / prob.ph)
    res = prob.step(q, alpha, lam, rate)
    return time.perf_counter() - t0, res.solve_seconds, res.iterations


def scaling(sizes: list[int]) -> None:
    print("(c) one SCA step (assembly + Clarabel), GPECM")
    for k in (4, 16):
        times = []
        for n in sizes:
            wall, inside, its = one_step(n, k)
            times.append(wall)
            print(f"    K = {k:2d}  N = {n:5d}: {wall * 1e3:8.1f} ms  ({inside * 1e3:8.1f} ms in Clarabel, "
                  f"{its} interior-point iterations, {wall / n * 1e6:6.1f} us per slot)")
        slope = np.polyfit(np.log(sizes), np.log(times), 1)[0]
        print(f"    K = {k:2d}  growth: time ~ N^{slope:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats and sizes")
    args = ap.parse_args()
    whole_solve(1 if args.quick else 3)
    scaling([150, 300, 600] if args.quick else [150, 300, 600, 1200, 2400])


if __name__ == "__main__":
    main()
