"""Replay speed: the paper mission flown and logged to MCAP, cost per step, growth with length.

    python benchmarks/bench_replay.py [--repeat 3] [--writers mcap,foxglove] [--compression zstd]

Solves the paper's plan once (about 1 s, not timed), exports it, then times at 25, 50 and
100 Hz: the flight and its evaluation (`sim.replay.replay`) and the MCAP writing
(`sim.log.write_log`) with each writer side by side (sim.log.WRITERS; "foxglove" only when
foxglove-sdk is installed), best of --repeat, as wall time and as the process's CPU time
(compute). Doubling the rate doubles the steps of the same mission, so the time per step staying
flat is linear growth with mission length.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import tempfile
import time
from pathlib import Path

from mavlink_bridge import export_mission, load_mission
from planner.optimiser import optimise
from planner.params import load_scenario
from sim import log as sim_log
from sim.log import WRITERS, write_log
from sim.replay import replay
from sim.vehicle import VehicleConfig

ORIGIN_NS = 1_700_000_000_000_000_000


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--writers", default=",".join(WRITERS), help="comma-separated, of " + ", ".join(WRITERS))
    ap.add_argument("--compression", default=None, help="zstd, lz4 or '' (default: write_log's)")
    args = ap.parse_args()
    writers = [w for w in args.writers.split(",") if w]
    if "foxglove" in writers and importlib.util.find_spec("foxglove") is None:
        print("foxglove-sdk not installed: writer 'foxglove' left out")
        writers.remove("foxglove")
    plan = optimise(load_scenario())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "paper.waypoints"
        out = Path(tmp) / "flight.mcap"
        export_mission(plan, path)
        mission = load_mission(path)
        print(f"paper mission, GPECM plan EE {plan.ee_bits_per_joule:.1f} bit/J, {len(mission.items)} items, "
              f"{len(plan.scenario.users_m)} users; best of {args.repeat}; float text "
              f"{'orjson' if sim_log._orjson is not None else 'float.__repr__'}; total = replay + MCAP")
        print(f"{'rate':>7} {'steps':>7} {'mission':>8} {'replay':>9} {'writer':>9} {'MCAP':>9} {'MCAP cpu':>9} "
              f"{'total':>9} {'total cpu':>9} {'per step':>9} {'MB':>6} {'EE flown':>9}")
        rows: dict[str, list[tuple[int, float]]] = {w: [] for w in writers}
        for rate in (25.0, 50.0, 100.0):
            cfg = VehicleConfig(rate_hz=rate)
            best_r = best_rc = math.inf
            for _ in range(args.repeat):
                r, wall, cpu = _timed(lambda cfg=cfg: replay(mission, plan, config=cfg))
                best_r, best_rc = min(best_r, wall), min(best_rc, cpu)
            n = r.n_steps
            for writer in writers:
                best_w = best_wc = math.inf
                for _ in range(args.repeat):
                    _, wall, cpu = _timed(lambda r=r, writer=writer: write_log(r, out, ORIGIN_NS, writer=writer,
                                                                                compression=args.compression))
                    best_w, best_wc = min(best_w, wall), min(best_wc, cpu)
                total, total_cpu = best_r + best_w, best_rc + best_wc
                rows[writer].append((n, total_cpu))
                print(f"{rate:5.0f}Hz {n:7d} {int(r.flight.in_phase('mission').sum()):8d} {best_r * 1e3:7.1f}ms "
                      f"{writer:>9} {best_w * 1e3:7.1f}ms {best_wc * 1e3:7.1f}ms {total * 1e3:7.1f}ms "
                      f"{total_cpu * 1e3:7.1f}ms {total_cpu / n * 1e6:7.1f}us {out.stat().st_size / 1e6:6.2f} "
                      f"{r.results['ee_flown_bits_per_joule']:9.1f}")
        for writer, pts in rows.items():
            (n0, t0), (n1, t1) = pts[0], pts[-1]
            print(f"growth ({writer}): cpu time ~ steps^{math.log(t1 / t0) / math.log(n1 / n0):.2f} "
                  f"({n0} -> {n1} steps, whole flight: take-off, mission, return and landing)")
        # The ArduCopter model (sim replay's default vehicle) steps the autopilot and airframe in
        # Python: its flight of the stock multicopter's exported mission, at 50 Hz.
        from sim.arducopter import ArduCopterConfig, ArduCopterParams

        stock = optimise(load_scenario("stock-multicopter"))
        rep = export_mission(stock, Path(tmp) / "stock.waypoints", vehicle="arducopter")
        cfg = ArduCopterConfig(ArduCopterParams().with_values(rep.parameters), rate_hz=50.0)
        sm = load_mission(Path(tmp) / "stock.waypoints")
        best = best_cpu = math.inf
        for _ in range(args.repeat):
            r, wall, cpu = _timed(lambda: replay(sm, stock, config=cfg))
            best, best_cpu = min(best, wall), min(best_cpu, cpu)
        print(f"ArduCopter model, stock multicopter mission ({len(sm.items)} items, {r.flight.end_s:.0f} s of flight): "
              f"{r.n_steps} steps at 50 Hz in {best * 1e3:.0f} ms ({best_cpu / r.n_steps * 1e6:.1f} us a step, "
              f"flight and evaluation)")


if __name__ == "__main__":
    main()
