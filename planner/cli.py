"""`planner`: solve, compare, figures, export, upload. A thin shell over the library.

Errors the product raises on purpose print as one line ``ErrorType: message`` and exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from planner.errors import PlannerError, ScenarioError
from planner.params import Scenario, load_scenario

SCHEMES = ("gpecm", "zeng", "pecm-ht")


def _progress(entry: dict) -> None:
    print(f"  {entry['phase']:6s} iter {entry['iteration']:3d}  EE(SCA) {entry['ee_surrogate_bits_per_joule']:9.2f}"
          f"  EE(exact, rounded) {entry['ee_exact_bits_per_joule']:9.2f} bit/J", file=sys.stderr)


def _scenario(args) -> Scenario:
    scenario = load_scenario(getattr(args, "scenario", None))
    if getattr(args, "T", None) is not None:
        scenario = scenario.with_duration(args.T)
    return scenario


def _parse_durations(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]  # an empty entry fails here too
    except ValueError:
        raise ScenarioError(f"--T: expected comma-separated seconds, got {text!r}") from None


def solve_plan(scenario: Scenario, model: str, quiet: bool = False):
    from planner.optimiser import solve

    if not quiet:
        print(f"solving {model} for T = {scenario.duration_s:g} s, N = {scenario.n_slots} slots, "
              f"K = {len(scenario.users_m)} users", file=sys.stderr)
    kw = {} if model == "pecm-ht" else {"progress": None if quiet else _progress}
    return solve(scenario, model, **kw)


def cmd_solve(args) -> int:
    from planner.plan import save_plan

    if args.out and not Path(args.out).parent.is_dir():
        raise ScenarioError(f"--out: folder {str(Path(args.out).parent)!r} does not exist")
    plan = solve_plan(_scenario(args), args.model, quiet=args.quiet)
    if args.out:
        save_plan(plan, args.out)
    s = plan.summary()
    if args.json:
        print(json.dumps(s, indent=1, allow_nan=False))
    else:
        rows = [("model", s["model"]), ("EE", f"{s['ee_bits_per_joule']:.2f} bit/J"),
                ("worst-user bits", f"{s['min_user_bits']:.4e}"), ("energy", f"{s['energy_j']:.1f} J"),
                ("mean power", f"{s['mean_power_w']:.1f} W"), ("flight time", f"{s['flight_time_s']:g} s"),
                ("AO iterations", str(s["ao_iterations"])), ("converged", str(s["converged"])),
                ("solve time", f"{s['solve_seconds']:.2f} s")]
        if args.out:
            rows.append(("plan", args.out))
        for k, v in rows:
            print(f"{k:16s} {v}")
    return 0


def compare(scenario: Scenario, durations: list[float], quiet: bool = True) -> list[dict]:
    """EE, energy, worst-user bits and smoothness of the three schemes for each T."""
    from planner.metrics import smoothness

    rows = []
    sweep = [scenario.with_duration(t) for t in durations]  # every T checked before any solve
    for sc in sweep:
        for scheme in SCHEMES:
            plan = solve_plan(sc, scheme, quiet=quiet)
            s = plan.summary()
            rows.append({"T_s": sc.duration_s, "scheme": scheme, "ee_bits_per_joule": s["ee_bits_per_joule"],
                         "energy_j": s["energy_j"], "min_user_bits": s["min_user_bits"],
                         "mean_power_w": s["mean_power_w"], **smoothness(plan.positions_m, sc.slot_s),
                         "solve_seconds": s["solve_seconds"]})
    return rows


def cmd_compare(args) -> int:
    scenario = load_scenario(args.scenario)
    rows = compare(scenario, _parse_durations(args.T), quiet=args.quiet)
    if args.json:
        print(json.dumps(rows, indent=1, allow_nan=False))
        return 0
    print(f"{'T (s)':>6} {'scheme':8} {'EE (bit/J)':>11} {'energy (J)':>11} {'worst user (Mbit)':>18} "
          f"{'mean P (W)':>10} {'mean |a|':>9} {'max |a|':>8} {'start':>6} {'end stop':>8} {'turns>90':>8}")
    for r in rows:
        print(f"{r['T_s']:6g} {r['scheme']:8} {r['ee_bits_per_joule']:11.1f} {r['energy_j']:11.0f} "
              f"{r['min_user_bits'] / 1e6:18.2f} {r['mean_power_w']:10.1f} {r['mean_accel_mps2']:9.2f} "
              f"{r['max_accel_mps2']:8.1f} {r['start_mps2']:6.1f} {r['final_stop_mps2']:8.1f} {r['sharp_turns']:8d}")
    return 0


def cmd_figures(args) -> int:
    from planner.figures import make_figures

    paths = make_figures(load_scenario(args.scenario), Path(args.out), _parse_durations(args.T),
                         progress=lambda msg: print(msg, file=sys.stderr))
    for p in paths:
        print(p)
    return 0


def cmd_export(args) -> int:
    # The shell composes the packages; planner's library never imports mavlink_bridge.
    from mavlink_bridge.errors import MissionOptionError
    from mavlink_bridge.export import check_export_options, run_export
    from planner.plan import load_plan

    if args.plan and args.scenario:
        raise ScenarioError("--plan and --scenario: give one, not both")
    try:
        check_export_options(args)  # before a solve that may take a while
    except MissionOptionError as exc:
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    plan = load_plan(args.plan) if args.plan else solve_plan(load_scenario(args.scenario), args.model,
                                                              quiet=args.quiet or args.json)
    return run_export(args, plan)


def cmd_upload(args) -> int:
    from mavlink_bridge.upload import run_upload

    return run_upload(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="planner", description="Energy-efficient UAV trajectory and schedule (GPECM).")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("solve", help="optimise trajectory and schedule; write a plan")
    s.add_argument("--scenario", help="scenario TOML (default: the paper's, missions/paper.toml)")
    s.add_argument("--T", type=float, help="mission duration in s (overrides the scenario)")
    s.add_argument("--model", choices=SCHEMES, default="gpecm")
    s.add_argument("--out", help="write the plan JSON here")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.add_argument("--quiet", action="store_true", help="no progress on stderr")
    s.set_defaults(func=cmd_solve)

    c = sub.add_parser("compare", help="GPECM vs Zeng vs PECM-HT for several T")
    c.add_argument("--scenario")
    c.add_argument("--T", default="100,150,200,250", help="comma-separated durations, s")
    c.add_argument("--json", action="store_true")
    c.add_argument("--quiet", action="store_true", default=True, help=argparse.SUPPRESS)
    c.set_defaults(func=cmd_compare)

    f = sub.add_parser("figures", help="the paper's three figures as PNG")
    f.add_argument("--scenario")
    f.add_argument("--out", default="figs")
    f.add_argument("--T", default="100,150,200,250", help="durations of the EE-vs-T figure, s")
    f.set_defaults(func=cmd_figures)

    e = sub.add_parser("export", help="write the plan as a MAVLink mission (.waypoints or .plan)")
    src = e.add_mutually_exclusive_group()
    src.add_argument("--scenario", help="solve this scenario (default: the paper's)")
    src.add_argument("--plan", help="export an existing plan JSON instead of solving")
    e.add_argument("--model", choices=SCHEMES, default="gpecm", help="scheme to solve when no --plan is given")
    e.add_argument("--quiet", action="store_true")
    # The shell composes the packages (planner's library never imports mavlink_bridge).
    from mavlink_bridge.export import add_export_arguments
    from mavlink_bridge.upload import add_upload_arguments

    add_export_arguments(e)
    e.set_defaults(func=cmd_export)

    u = sub.add_parser("upload", help="upload a mission to a vehicle over MAVLink (and --verify it)")
    add_upload_arguments(u)
    u.set_defaults(func=cmd_upload)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except PlannerError as exc:
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
