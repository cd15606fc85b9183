"""Fidelity of the ArduCopter model against ArduPilot's SITL, flown side by side.

    ARDUPILOT_SITL=.../build/sitl/bin/arducopter ARDUPILOT_DEFAULTS=.../copter.parm \\
        python benchmarks/sitl_fidelity.py [--speedup 10] [--only NAME] [--update-reference tests/data]

For each case: a plan (solved here), a mission exported from it, flown by SITL (sim.sitl: the
binary in a private network namespace, the mission uploaded with planner's uploader, its .parm
loaded as defaults) and by the model (sim.arducopter, what `sim replay` flies), both evaluated
against the plan the same way (sim.replay.evaluate on SITL's telemetry log, sim.tlog). Printed
side by side: the path phase (first to last path waypoint) and the whole flight (MISSION_START
to disarmed), SITL, model and their ratio; the largest distance between the two tracks at equal
progress along the mission; the deviation of SITL's track from the planned positions (both
ways); and the EE of each track with the plan's schedule, against the plan's own.

Cases: the stock-multicopter plan with every encoding the exporter produces (its choice, and its
other encodings at the same parameters; and the plain 1 m chords with the stock parameters that
the exporter wrote before it flew candidates), and two scenarios of other users, durations and
speed limits, exported with the exporter's choice.

--update-reference writes the measured times (and the missions) to the folder the model's
regression test reads (tests/data/sitl_reference.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mavlink_bridge import export_mission, load_mission
from mavlink_bridge.mission import plan_to_mission
from mavlink_bridge.formats import write_mission
from mavlink_bridge.profiles import format_parameter_file, get_profile
from planner.optimiser import optimise
from planner.params import load_scenario, validate
from sim.arducopter import ArduCopterConfig, ArduCopterParams
from sim.replay import evaluate, replay
from sim.sitl import SitlError, SitlSetup, fly_on_sitl
from sim.tlog import read_tlog, to_flight


def scenarios():
    """The plans flown: the stock multicopter's, and others of other users, durations and speeds.

    The last one is hard on purpose (12 m/s, tight loops near its users): the exporter says that
    no mission meets the bounds, and the model must still predict what SITL does.
    """
    stock = load_scenario("stock-multicopter")

    def variant(**kw):
        return validate(dataclasses.replace(stock, **kw))

    return {
        "stock": stock,
        "ring5_8mps": variant(duration_s=320.0, max_speed_mps=8.0, max_accel_mps2=2.0,
                              users_m=tuple((350.0 * math.cos(a), 350.0 * math.sin(a) + 50.0)
                                            for a in np.linspace(0.3, 5.5, 5))),
        "tri_10mps_jerk3": variant(duration_s=300.0, max_speed_mps=10.0, max_accel_mps2=2.0, max_jerk_mps3=3.0,
                                   users_m=((-400.0, 150.0), (250.0, 300.0), (500.0, -150.0))),
        "six_9mps": variant(duration_s=420.0, max_speed_mps=9.0, max_accel_mps2=2.5,
                            users_m=((200.0, 500.0), (-350.0, 250.0), (-300.0, -200.0), (150.0, -350.0),
                                     (450.0, 0.0), (0.0, 150.0))),
        "line3_12mps_hard": variant(duration_s=260.0, max_speed_mps=12.0, max_accel_mps2=3.0, max_jerk_mps3=4.0,
                                    users_m=((-400.0, 150.0), (250.0, 300.0), (650.0, -150.0))),
    }


def cases(plans: dict, work: Path):
    """(name, plan, mission path, params) of every flight."""
    out = []
    stock = plans["stock"]
    chosen = export_mission(stock, work / "stock_chosen.waypoints", vehicle="arducopter")
    params = dict(chosen.parameters)
    out.append(("stock_chosen", stock, work / "stock_chosen.waypoints", params, chosen.prediction))
    tol = chosen.tolerance_m
    for enc in ("straddled chords", "chords", "splines"):
        if enc == chosen.encoding:
            continue
        name = f"stock_{enc.replace(' ', '_')}_{tol:g}m"
        m, _ = plan_to_mission(stock, tolerance_m=tol, profile="arducopter", straddle=enc == "straddled chords",
                               splines=enc == "splines")
        write_mission(m, work / f"{name}.waypoints", "waypoints")
        out.append((name, stock, work / f"{name}.waypoints", params, None))
    # The plain export of before: 1 m chords, the stock parameters it wrote.
    m, rep = plan_to_mission(stock, tolerance_m=1.0, profile="arducopter")
    write_mission(m, work / "stock_chords_1m_stock_parm.waypoints", "waypoints")
    legacy = {"WPNAV_SPEED": 1000.0, "WPNAV_ACCEL": 250.0, "WPNAV_RADIUS": 100.0, "ANGLE_MAX": 3000.0}
    out.append(("stock_chords_1m_stock_parm", stock, work / "stock_chords_1m_stock_parm.waypoints", legacy, None))
    for key in [k for k in plans if k != "stock"]:
        plan = plans[key]
        rep = export_mission(plan, work / f"{key}.waypoints", vehicle="arducopter")
        out.append((key, plan, work / f"{key}.waypoints", dict(rep.parameters), rep.prediction))
    return out


def progress_track(flight, t_grid):
    """Where the track is when the mission's clock (progress along the path) first reaches each of t_grid."""
    sel = np.flatnonzero((flight.phase == 1) & np.isfinite(flight.mission_time_s))
    tau = flight.mission_time_s[sel]
    first = np.concatenate([[True], np.diff(tau) > 0])  # the clock stands while the vehicle waits
    sel, tau = sel[first], tau[first]
    return np.column_stack([np.interp(t_grid, tau, flight.position_m[sel, i]) for i in range(2)])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=10.0, help="SITL clock speed-up (default 10)")
    ap.add_argument("--only", action="append", help="fly only these cases (repeatable)")
    ap.add_argument("--keep", metavar="DIR", help="keep missions, .parm files and telemetry logs here")
    ap.add_argument("--update-reference", metavar="DIR", help="write the SITL times for the model's regression test")
    args = ap.parse_args()
    setup = SitlSetup.from_environment(speedup=args.speedup)
    if setup is None:
        print("ARDUPILOT_SITL (the arducopter binary) and ARDUPILOT_DEFAULTS (its copter.parm) must be set", file=sys.stderr)
        return 2
    try:
        setup.check()
    except SitlError as exc:
        print(f"SitlError: {exc}", file=sys.stderr)
        return 2
    tmp = tempfile.TemporaryDirectory(prefix="sitl-fidelity-")
    work = Path(args.keep) if args.keep else Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    plans = {k: optimise(s, "gpecm") for k, s in scenarios().items()}
    print(f"plans solved in {time.perf_counter() - t0:.1f} s: "
          + ", ".join(f"{k} EE {p.ee_bits_per_joule:.1f} bit/J over {p.scenario.duration_s:g} s" for k, p in plans.items()))
    rows, reference = [], {}
    for name, plan, mission_path, params, pred in cases(plans, work):
        if args.only and name not in args.only:
            continue
        parm = mission_path.with_suffix(".parm")
        parm.write_text(format_parameter_file(get_profile("arducopter"), params, f"{name}, for SITL"))
        mission = load_mission(mission_path)
        t1 = time.perf_counter()
        flown = fly_on_sitl(mission_path, work / f"{name}.tlog", setup, param_files=(parm,))
        sitl = evaluate(to_flight(read_tlog(work / f"{name}.tlog"), mission=mission), mission, plan)
        model = replay(mission, plan, config=ArduCopterConfig(ArduCopterParams().with_values(params)))
        grid = np.linspace(0.0, plan.scenario.duration_s, 4001)
        gap = float(np.max(np.linalg.norm(progress_track(sitl.flight, grid) - progress_track(model.flight, grid), axis=1)))
        s, m = sitl.results, model.results
        total_sitl = flown.end_s - flown.start_s
        rows.append((name, len(mission.items), s["path_phase_s"], m["path_phase_s"], total_sitl, model.flight.end_s,
                     gap, s["max_deviation_m"], s["ee_flown_bits_per_joule"], m["ee_flown_bits_per_joule"],
                     plan.ee_bits_per_joule, plan.scenario.duration_s,
                     "" if pred is None else ("met" if pred.get("met") else "NOT met")))
        reference[name] = {"mission": f"sitl_{name}.waypoints", "params": params,
                           "path_phase_s": round(s["path_phase_s"], 3), "flight_time_s": round(total_sitl, 3)}
        if args.update_reference:
            shutil.copyfile(mission_path, Path(args.update_reference) / f"sitl_{name}.waypoints")
        print(f"  flew {name} ({time.perf_counter() - t1:.0f} s)", file=sys.stderr)
    head = (f"{'case':30s} {'items':>5s} | {'path phase: SITL':>18s} {'model':>7s} {'ratio':>6s} | "
            f"{'flight: SITL':>12s} {'model':>7s} {'ratio':>6s} | {'gap':>5s} | {'dev':>5s} | "
            f"{'EE: SITL':>9s} {'model':>7s} {'plan':>7s} {'SITL/plan':>9s} | bounds")
    print(head)
    for r in rows:
        name, items, ps, pm, ts, tm, gap, dev, es, em, ep, plan_s, met = r
        print(f"{name:30s} {items:5d} | {ps:9.1f} ({ps / plan_s:5.3f}x) {pm:7.1f} {pm / ps:6.3f} | "
              f"{ts:12.1f} {tm:7.1f} {tm / ts:6.3f} | {gap:5.2f} | {dev:5.2f} | {es:9.1f} {em:7.1f} {ep:7.1f} "
              f"{100 * (es / ep - 1):+8.2f}% | {met}")
    print("path phase (first to last path waypoint), s, with its ratio to the plan's duration; ratio: model / SITL; "
          "gap: largest distance between the SITL and model tracks at equal progress, m; dev: SITL track to the "
          "planned positions, both ways, m; EE in bit/J with the plan's schedule; bounds: what the exporter's "
          "model predicted for its own choice (3 % time, 2.5 m)")
    if args.update_reference:
        out = Path(args.update_reference) / "sitl_reference.json"
        doc = json.loads(out.read_text()) if out.exists() else {"about": "", "flights": {}}
        doc["flights"].update(reference)
        out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
