"""Planner speed, measured side by side in one run.

    python benchmarks/bench_planner.py [--quick]

(a) the whole paper-scenario solve (T = 150 s) with the native Clarabel assembly against the
    plain re-implementation: the paper's algorithm as stated (Dinkelbach to convergence for each
    SCA linearisation), each problem stated in cvxpy and rebuilt for every solve; and the split
    of that speed-up into modelling and algorithm;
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
    """(a) and (b). Four runs of the same scenario, differing in modelling and in algorithm:

    plain   : the paper's algorithm as stated (Dinkelbach driven to convergence for every SCA
              linearisation), each convex problem stated in cvxpy and rebuilt for every solve;
    native  : the product (Clarabel conic form, lambda updated once per SCA step);
    and the two mixed runs, which split the speed-up into its modelling and its algorithm part.
    All four polish the rounded schedule the same way, so they compute the same plan.
    """
    paper = load_scenario()
    runs = {
        "native": SolveOptions(),
        "native, Dinkelbach to convergence": SolveOptions(dinkelbach_inner=True),
        "cvxpy rebuilt per solve, lambda once": SolveOptions(backend="cvxpy"),
        "plain: cvxpy rebuilt per solve, Dinkelbach to convergence": SolveOptions(backend="cvxpy", dinkelbach_inner=True),
    }
    plans = {}
    for name, options in runs.items():
        tries = [optimise(paper, "gpecm", options) for _ in range(repeats if options.backend == "clarabel" else 1)]
        plans[name] = min(tries, key=lambda p: p.solve_seconds)
    print(f"(a) paper scenario, T = 150 s, whole GPECM solve (native runs: best of {repeats})")
    width = max(map(len, plans))
    for name, p in plans.items():
        print(f"    {name:<{width}} : {p.solve_seconds:7.3f} s  ({p.stats['solves']:2d} convex solves, "
              f"EE {p.ee_bits_per_joule:.2f} bit/J)")
    t = {name: p.solve_seconds for name, p in plans.items()}
    native, plain = t["native"], t["plain: cvxpy rebuilt per solve, Dinkelbach to convergence"]
    print(f"    speed-up over the plain re-implementation : {plain / native:6.1f} x")
    print(f"      of which modelling (same algorithm, cvxpy against native) : "
          f"{t['cvxpy rebuilt per solve, lambda once'] / native:5.1f} x")
    print(f"      of which algorithm (same modelling, Dinkelbach to convergence against once) : "
          f"{t['native, Dinkelbach to convergence'] / native:5.1f} x")
    p = plans["native"]
    print(f"(b) share of the native run inside Clarabel: {100 * p.stats['clarabel_seconds'] / p.solve_seconds:.1f} %")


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


def scaling(sizes: list[int], repeats: int) -> None:
    print(f"(c) one SCA step (assembly + Clarabel), GPECM, best of {repeats}")
    for k in (4, 16):
        times = []
        for n in sizes:
            wall, inside, its = min(one_step(n, k) for _ in range(repeats))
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
    scaling([150, 300, 600] if args.quick else [150, 300, 600, 1200, 2400], 1 if args.quick else 3)


if __name__ == "__main__":
    main()
