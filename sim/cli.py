"""`sim`: replay a mission with the kinematic vehicle into an MCAP log, and review a log. A thin shell.

    sim replay MISSION [--plan plan.json] [--scenario FILE] --mcap flight.mcap [--rate HZ] [--accel A]
               [--radius M] [--speed V] [--time-origin UNIX_NS] [--json]
    sim review flight.mcap [--plots DIR] [--json]
    sim stream MISSION [--plan plan.json] [--scenario FILE] [--gcs udpout:127.0.0.1:14550] [--speedup X]
               [--duration S] [--mcap FILE] [--signing-key FILE] [--allow-upload-in-flight]
               [--wait-for-start] [--rate HZ] [--accel A] [--radius M] [--speed V]

Errors the product raises on purpose print as one line ``ErrorType: message`` and exit 2; an
interrupted replay (Ctrl-C or SIGTERM) finishes the log of the steps written, marked
interrupted, and exits 130.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from planner.cli import ArgumentParser
from planner.errors import PlannerError
from sim.errors import SimOptionError


def _replay_table(res: dict) -> str:
    rows = [("flight time", f"{res['flight_time_s']:.2f} s (mission {res['mission_time_s']:.2f} s"
                            + (f", planned {res['planned_time_s']:g} s)" if "planned_time_s" in res else ")")),
            ("energy", f"{res['energy_j']:.0f} J (mission {res['mission_energy_j']:.0f} J"
                       + (f", planned {res['planned_energy_j']:.0f} J)" if "planned_energy_j" in res else ")")),
            ("vehicle", f"{res['vehicle']}" + (f" ({res['vehicle_parameters']})" if res.get("vehicle_parameters") else "")),
            ("path phase", f"{res['path_phase_s']:.2f} s (first to last path waypoint)"),
            ("acceleration limit", f"{res['accel_mps2']:g} m/s^2 ({res['accel_source']})")]
    if "ee_planned_bits_per_joule" in res:
        ee_p, ee_f = res["ee_planned_bits_per_joule"], res["ee_flown_bits_per_joule"]
        rows += [("EE planned", f"{ee_p:.1f} bit/J"),
                 ("EE flown", f"{ee_f:.1f} bit/J ({100 * (ee_f / ee_p - 1):+.2f} %)"),
                 ("  difference", f"{res['ee_difference_bits_per_joule']:+.1f} bit/J, of which:")]
        labels = {"timing": "timing (flown clock, plan positions)", "path_error": "path error (flown positions)",
                  "speed_profile": "speed profile (energy at a = 0)",
                  "acceleration": "acceleration (start, speed changes, corners)"}
        for key, value in res["ee_difference_terms"].items():
            rows.append((f"    {labels[key]}", f"{value:+.1f} bit/J"))
        rows.append(("max path error", f"{res['max_path_error_m']:.2f} m from the planned path "
                                       f"(tracking {res['max_tracking_error_m']:.1f} m at equal mission time)"))
    else:
        rows += [("EE flown", f"{res['ee_flown_bits_per_joule']:.1f} bit/J (best schedule for the flown path)"),
                 ("max path error", f"{res['max_path_error_m']:.2f} m from the mission's legs")]
    rows += [("EE whole flight", f"{res['ee_whole_flight_bits_per_joule']:.1f} bit/J (with take-off and landing)"),
             ("EE best schedule", f"{res['ee_best_schedule_bits_per_joule']:.1f} bit/J (LP on the flown path)"),
             ("log", res["mcap"])]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _interrupt_on_sigterm() -> None:
    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # pragma: no cover - not the main thread
        pass


def _read_mission(path: Path):
    """The mission file's bytes (attached to the log as read) and the mission they hold."""
    from mavlink_bridge.formats import read_mission

    data, mission = read_mission(path)
    _warn_if_open_ended(mission, path)
    return data, mission


def _warn_if_open_ended(mission, path: Path) -> None:
    """A mission that ends without RTL or LAND is legal, but often a file cut short: say so."""
    from pymavlink import mavutil

    mav = mavutil.mavlink
    ends = (mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_LAND)
    if not any(item.command in ends for item in mission.items[1:]):
        print(f"warning: {path.name} has no RETURN_TO_LAUNCH or LAND item ({len(mission.items)} items): "
              "the flight ends hovering at its last waypoint; is the file complete?", file=sys.stderr)


def _read_scenario(args):
    """The scenario to fly with and its attachment: --scenario, or the paper's built-in when there
    is no plan either (the log then says which users and airframe it was evaluated with); None
    and None when the plan's own scenario is used."""
    from planner.params import read_scenario
    from sim.log import Attachment

    if args.scenario is None and args.plan:
        return None, None
    src = read_scenario(args.scenario)
    return src.scenario, Attachment(src.name, "application/toml", src.data)


def _vehicle(args, mission_path: Path):
    """The vehicle the CLI options describe: ArduCopter's model (with MISSION.parm beside the mission,
    --params and --param) or the ideal vehicle; and a line saying where its parameters came from."""
    from sim.arducopter import ArduCopterConfig, ArduCopterParams
    from sim.vehicle import VehicleConfig

    if args.vehicle == "ideal":
        if args.param or args.params:
            raise SimOptionError("--param/--params: set the ArduCopter model's parameters; the ideal vehicle takes "
                                 "--accel, --radius and --speed")
        cfg = VehicleConfig(rate_hz=args.rate, accept_radius_m=2.0 if args.radius is None else args.radius,
                            default_speed_mps=10.0 if args.speed is None else args.speed).check()
        return cfg, "ideal vehicle"
    params, source = ArduCopterParams(), "ArduCopter defaults"
    beside = mission_path.with_suffix(".parm")
    parm = Path(args.params) if args.params else (beside if beside.is_file() else None)
    if parm is not None:
        params, ignored = ArduCopterParams.from_file(parm, params)
        source = f"{parm.name}" + (f" ({len(ignored)} parameters the model does not read)" if ignored else "")
    changes = {}
    for text in args.param or ():
        name, sep, value = text.partition("=")
        try:
            changes[name.strip()] = float(value)
        except ValueError:
            raise SimOptionError(f"--param: expected NAME=VALUE with a number, got {text!r}") from None
        if not sep:
            raise SimOptionError(f"--param: expected NAME=VALUE, got {text!r}")
    for option, name, scale in (("radius", "WPNAV_RADIUS", 100.0), ("speed", "WPNAV_SPEED", 100.0)):
        if getattr(args, option) is not None:
            changes.setdefault(name, getattr(args, option) * scale)
    if changes:
        params = params.with_values(changes)
        source += ", " + ", ".join(f"{k}={v:g}" for k, v in changes.items())
    return ArduCopterConfig(params, rate_hz=args.rate).check(), source


def cmd_replay(args) -> int:
    from planner.plan import read_plan
    from sim.log import Attachment, write_log
    from sim.replay import replay

    out = Path(args.mcap)
    if not out.parent.is_dir():
        raise SimOptionError(f"--mcap: folder {str(out.parent)!r} does not exist")
    if out.suffix.lower() != ".mcap":
        raise SimOptionError(f"--mcap: expected a .mcap file name, got {args.mcap!r}")
    origin = args.time_origin if args.time_origin is not None else time.time_ns() // 1_000_000_000 * 1_000_000_000
    if origin <= 0:
        raise SimOptionError(f"--time-origin: expected positive UNIX nanoseconds, got {origin!r}")
    mission_path = Path(args.mission)
    cfg, vehicle_source = _vehicle(args, mission_path)
    mission_bytes, mission = _read_mission(mission_path)
    plan = plan_att = None
    if args.plan:
        plan_bytes, plan = read_plan(args.plan)
        plan_att = Attachment(Path(args.plan).name, "application/json", plan_bytes)
    scenario, scenario_att = _read_scenario(args)
    media = "application/json" if mission_path.suffix.lower() == ".plan" else "text/plain"
    r = replay(mission, plan, scenario, config=cfg, accel_mps2=args.accel)
    _interrupt_on_sigterm()
    res = write_log(r, out, origin, Attachment(mission_path.name, media, mission_bytes), plan_att,
                    scenario=scenario_att)
    res["mcap"] = str(out)
    res["vehicle_parameters"] = vehicle_source
    if args.json:
        print(json.dumps(res, indent=1, allow_nan=False))
    else:
        print(_replay_table(res))
    return 0


def cmd_review(args) -> int:
    from sim.review import format_summary, make_plots, read_log, read_telemetry, summarise_log

    if Path(args.log).suffix.lower() == ".tlog":
        from planner.params import load_scenario
        from planner.plan import load_plan

        if not (args.plan or args.scenario):
            raise SimOptionError("review of a .tlog: give --plan (planned vs flown) or --scenario (users and link)")
        plan = load_plan(args.plan) if args.plan else None
        scenario = load_scenario(args.scenario) if args.scenario else None
        mission = _read_mission(Path(args.mission))[1] if args.mission else None
        log = read_telemetry(args.log, plan, scenario, mission)
    else:
        if args.plan or args.scenario or args.mission:
            raise SimOptionError("--plan/--scenario/--mission: for a .tlog; a sim replay log carries its own")
        log = read_log(args.log)
    s = summarise_log(log)
    if "results" in log and "ee_planned_bits_per_joule" in log["results"]:
        res = log["results"]
        s["ee_planned_bits_per_joule"] = res["ee_planned_bits_per_joule"]
        s["ee_flown_vs_planned"] = s["ee_flown_bits_per_joule"] / res["ee_planned_bits_per_joule"] - 1.0
        s["path_phase_s"] = res.get("path_phase_s")
        s["max_deviation_m"] = res.get("max_deviation_m")
    if args.plots:
        folder = Path(args.plots)
        if folder.exists() and not folder.is_dir():
            raise SimOptionError(f"--plots: {args.plots!r} is not a folder")
        s["plots"] = [str(p) for p in make_plots(log, folder)]
    if args.json:
        print(json.dumps(s, indent=1, allow_nan=False))
    else:
        print(format_summary(s))
        for p in s.get("plots", []):
            print(p)
    return 0


def cmd_stream(args) -> int:
    from mavlink_bridge.link import open_link, setup_signing
    from planner.plan import read_plan
    from sim.stream import COMPONENT_ID, SYSTEM_ID, FlightSettings, StreamVehicle, bind_towards

    out = Path(args.mcap) if args.mcap else None
    if out is not None and (not out.parent.is_dir() or out.suffix.lower() != ".mcap"):
        raise SimOptionError(f"--mcap: expected a .mcap file in an existing folder, got {args.mcap!r}")
    mission_path = Path(args.mission)
    cfg, vehicle_source = _vehicle(args, mission_path)
    mission_bytes, mission = _read_mission(mission_path)
    plan = plan_bytes = None
    if args.plan:
        plan_bytes, plan = read_plan(args.plan)
    scenario, scenario_att = _read_scenario(args)
    settings = FlightSettings(plan, scenario, cfg, args.accel)

    def progress(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    conn = open_link(args.gcs, source_system=SYSTEM_ID, source_component=COMPONENT_ID)
    try:
        bind_towards(conn)
        if args.signing_key:
            setup_signing(conn, args.signing_key)
        vehicle = StreamVehicle(conn, mission, settings=settings, speedup=args.speedup, duration_s=args.duration,
                                wait_for_start=args.wait_for_start, allow_upload_in_flight=args.allow_upload_in_flight,
                                mcap=out, mission_bytes=mission_bytes, mission_name=mission_path.name,
                                plan_bytes=plan_bytes, plan_name=Path(args.plan).name if args.plan else "plan.json",
                                scenario_attachment=scenario_att, progress=progress)
        r = vehicle.flight
        progress(f"vehicle {SYSTEM_ID}/{COMPONENT_ID} on {args.gcs}: {len(mission.items)} items, "
                 f"{r.n_steps * r.flight.dt_s:.1f} s of flight at speedup {args.speedup:g}, {args.vehicle} ({vehicle_source}); "
                 + ("waiting for arm and MISSION_START" if args.wait_for_start else "flying now"))
        _interrupt_on_sigterm()
        try:
            rep = vehicle.run()
        except KeyboardInterrupt:
            rep = vehicle.report
            code = 130
        else:
            code = 0
    finally:
        conn.close()
    rows = [("status", rep.status), ("sim time", f"{rep.sim_time_s:.1f} s"),
            ("steps shown", f"{rep.steps_shown} of the last flight ({rep.flights} flight{'s' if rep.flights != 1 else ''})"),
            ("uploads accepted", str(rep.uploads_accepted)), ("messages handled", str(rep.messages_handled))]
    if rep.log is not None:
        rows.append(("log", f"{rep.log['mcap']} ({rep.log['energy_j']:.0f} J, "
                            f"EE {rep.log['ee_flown_bits_per_joule']:.1f} bit/J)"))
    width = max(len(k) for k, _ in rows)
    print("\n".join(f"{k:<{width}}  {v}" for k, v in rows), flush=True)
    return code


def _vehicle_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("vehicle")
    g.add_argument("--vehicle", choices=("arducopter", "ideal"), default="arducopter",
                   help="arducopter (default): a model of ArduCopter's waypoint controller, as a real one flies the "
                        "mission; ideal: the plan's kinematics, what the plan could be")
    g.add_argument("--params", metavar="FILE", default=None,
                   help="ArduPilot parameter file for the arducopter model (default: MISSION.parm beside the "
                        "mission, if there is one; then ArduCopter's defaults)")
    g.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="set one ArduCopter parameter, in its own units (repeatable; e.g. --param WPNAV_ACCEL=500)")
    g.add_argument("--rate", type=float, default=50.0, help="simulation and log rate, Hz (default: 50)")
    g.add_argument("--accel", type=float, default=None,
                   help="horizontal acceleration limit, m/s^2 (arducopter: sets WPNAV_ACCEL; ideal: default the "
                        "scenario's max_accel_mps2, else with --plan the plan's peak |a|, else 2.5)")
    g.add_argument("--radius", type=float, default=None,
                   help="waypoint radius, m (WPNAV_RADIUS; default 2)")
    g.add_argument("--speed", type=float, default=None,
                   help="speed before any DO_CHANGE_SPEED and for RTL, m/s (WPNAV_SPEED; default 10)")


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="sim", description="Kinematic replay of MAVLink missions into MCAP flight logs.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("replay", help="fly a mission with the kinematic vehicle; write an MCAP log")
    r.add_argument("mission", help="mission file (.waypoints QGC WPL 110, or .plan)")
    r.add_argument("--plan", help="the plan the mission was exported from: serve its schedule, compare its EE")
    r.add_argument("--scenario", help="scenario for users, airframe and link: a built-in name (paper, "
                                      "stock-multicopter) or a TOML file (default: the plan's, else paper)")
    r.add_argument("--mcap", required=True, help="flight log to write (.mcap)")
    _vehicle_arguments(r)
    r.add_argument("--time-origin", type=int, default=None, metavar="UNIX_NS",
                   help="UNIX time of the first step, ns (default: now, whole seconds)")
    r.add_argument("--json", action="store_true", help="print the results as JSON")
    r.set_defaults(func=cmd_replay)
    v = sub.add_parser("review", help="summary and plots of a flight log, simulated (.mcap) or real (.tlog)")
    v.add_argument("log", help="flight log: .mcap written by sim replay or sim stream, or a MAVLink telemetry "
                               "log (.tlog, as MAVProxy and SITL write)")
    v.add_argument("--plan", help=".tlog: the plan flown (planned vs flown EE, its schedule served)")
    v.add_argument("--scenario", help=".tlog: users, airframe and link (default: the plan's)")
    v.add_argument("--mission", help=".tlog: the mission flown (its first and last waypoints bound the mission phase)")
    v.add_argument("--plots", metavar="DIR", help="write track.png, power.png and snr.png here")
    v.add_argument("--json", action="store_true", help="print the summary as JSON")
    v.set_defaults(func=cmd_review)
    s = sub.add_parser("stream", help="fly a mission in (scaled) real time as a MAVLink vehicle to a ground station")
    s.add_argument("mission", help="mission file (.waypoints QGC WPL 110, or .plan)")
    s.add_argument("--plan", help="the plan the mission was exported from: serve its schedule")
    s.add_argument("--scenario", help="scenario for users, airframe and link: a built-in name (paper, "
                                      "stock-multicopter) or a TOML file (default: the plan's, else paper)")
    s.add_argument("--gcs", default="udpout:127.0.0.1:14550", metavar="CONNECTION",
                   help="pymavlink connection string to the ground station (default udpout:127.0.0.1:14550; "
                        "udpin:127.0.0.1:PORT to wait for one; binds only to what it names)")
    s.add_argument("--speedup", type=float, default=1.0, help="sim seconds per wall second (default 1)")
    s.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds of sim time (default: at the end of the flight)")
    s.add_argument("--mcap", default=None, help="also write the flight as sim replay's MCAP log")
    s.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (32 bytes, 64 hex digits or base64): sign and accept only signed")
    s.add_argument("--allow-upload-in-flight", action="store_true",
                   help="accept mission uploads while flying (the new mission restarts from home)")
    s.add_argument("--wait-for-start", action="store_true",
                   help="wait on the ground for arm and MISSION_START (default: start the mission at once)")
    _vehicle_arguments(s)
    s.set_defaults(func=cmd_stream)
    return p


def main(argv: list[str] | None = None) -> int:
    from planner.errors import show_warnings_as_lines

    show_warnings_as_lines()
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except PlannerError as exc:
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        from sim.log import ReplayInterrupted
        if isinstance(exc, ReplayInterrupted):
            print(f"Interrupted: {exc}", file=sys.stderr)
        else:
            print("Interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
