"""Replay speed: the paper mission flown and logged to MCAP, cost per step, growth with length.

    python benchmarks/bench_replay.py [--repeat 3]

Solves the paper's plan once (about 1 s, not timed), exports it, then times at 25, 50 and
100 Hz: the flight and its evaluation (`sim.replay.replay`) and the MCAP writing
(`sim.log.write_log`), best of --repeat. Doubling the rate doubles the steps of the same
mission, so the time per step staying flat is linear growth with mission length.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from mavlink_bridge import export_mission, load_mission
from planner.optimiser import optimise
from planner.params import load_scenario
from sim.log import write_log
from sim.replay import replay
from sim.vehicle import VehicleConfig

ORIGIN_NS = 1_700_000_000_000_000_000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    plan = optimise(load_scenario())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "paper.waypoints"
        export_mission(plan, path)
        mission = load_mission(path)
        print(f"paper mission, GPECM plan EE {plan.ee_bits_per_joule:.1f} bit/J, {len(mission.items)} items, "
              f"{len(plan.scenario.users_m)} users; best of {args.repeat}")
        print(f"{'rate':>7} {'steps':>7} {'mission':>8} {'replay':>9} {'MCAP':>9} {'total':>9} {'per step':>9} "
              f"{'MB':>6} {'EE flown':>9}")
        rows = []
        for rate in (25.0, 50.0, 100.0):
            cfg = VehicleConfig(rate_hz=rate)
            best_r = best_w = math.inf
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                r = replay(mission, plan, config=cfg)
                t1 = time.perf_counter()
                write_log(r, Path(tmp) / "flight.mcap", ORIGIN_NS)
                t2 = time.perf_counter()
                best_r, best_w = min(best_r, t1 - t0), min(best_w, t2 - t1)
            n = r.n_steps
            total = best_r + best_w
            rows.append((n, total))
            size = (Path(tmp) / "flight.mcap").stat().st_size / 1e6
            print(f"{rate:5.0f}Hz {n:7d} {int(r.flight.in_phase('mission').sum()):8d} {best_r * 1e3:7.1f}ms "
                  f"{best_w * 1e3:7.1f}ms {total * 1e3:7.1f}ms {total / n * 1e6:7.1f}us {size:6.2f} "
                  f"{r.results['ee_flown_bits_per_joule']:9.1f}")
        (n0, t0), (n1, t1) = rows[0], rows[-1]
        print(f"growth: time ~ steps^{math.log(t1 / t0) / math.log(n1 / n0):.2f} "
              f"({n0} -> {n1} steps, whole flight: take-off, mission, return and landing)")


if __name__ == "__main__":
    main()
