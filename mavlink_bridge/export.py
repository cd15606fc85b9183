"""Export a plan as a mission file plus the autopilot parameters it needs; the `planner export` shell.

export_mission is the library call; add_export_arguments and run_export are the thin command
line layer that `planner export` uses once it holds a plan (solved or loaded):

    planner export [--scenario FILE | --plan plan.json] --mission PATH [--format waypoints|plan]
                   [--home=LAT,LON,ALT] [--tolerance-m X] [--vehicle PROFILE] [--end rtl|land] [--json]

(``--home=`` with the equals sign: argparse takes a southern latitude, ``-35.36,...``, for an
option otherwise.)

The default vehicle profile is ``generic`` (any MAVLink multicopter, limits from the plan), so
that exporting the paper's plan, which flies at up to 40 m/s, works with no options;
``--vehicle arducopter`` or ``--vehicle px4`` check the plan against that autopilot's limits
and write its parameter file.
"""

from __future__ import annotations

import argparse
import math
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import TextIO

from mavlink_bridge.errors import MissionOptionError
from mavlink_bridge.flight import FlightRequest, describe_prediction, flight_model
from mavlink_bridge.formats import FORMATS, mission_format, write_mission
from mavlink_bridge.geodesy import DEFAULT_HOME, Home, parse_home
from mavlink_bridge.mission import END_ACTIONS, ExportReport, plan_to_mission
from mavlink_bridge.profiles import (DEFAULT_VEHICLE, PROFILES, format_parameter_file, get_profile,
                                     parameter_path)
from planner.errors import PlannerError
from planner.plan import Plan, write_atomic


def export_mission(plan: Plan, path: str | Path, fmt: str | None = None, home: Home | None = None,
                   tolerance_m: float | None = None, vehicle: str = DEFAULT_VEHICLE, end: str = "rtl",
                   max_deviation_m: float = 2.5, max_time_error: float = 0.03, max_ee_loss: float = 0.03) -> ExportReport:
    """Write `plan` as a mission to `path`, and the vehicle's parameter file beside it.

    fmt: ``waypoints`` or ``plan`` (from the suffix of `path` when None). home: the geodetic
    point of the plan's origin (DEFAULT_HOME when None). vehicle: a profile name
    (mavlink_bridge.profiles.PROFILES). end: ``rtl`` or ``land``.

    When a flight model is registered for the profile (mavlink_bridge.flight; `sim` models
    ArduCopter), it chooses the mission and the parameters by flying candidates, so that the
    predicted path phase is within `max_time_error` (fraction) of the plan, the track within
    `max_deviation_m` (m) of the planned positions and the flown EE at most `max_ee_loss`
    (fraction) below the plan's; tolerance_m then fixes the merge tolerance
    (None: the model tries several). Otherwise the mission is the plain compression with
    tolerance_m (None: 1 m). Nothing is written when the plan breaks a limit (MissionLimitError)
    or an option is wrong (MissionOptionError). Returns the report, with the files written and
    the prediction.
    """
    profile = get_profile(vehicle)
    path = Path(path)
    kind = mission_format(path, fmt)
    model = flight_model(profile.name)
    if model is not None:
        choice = model(FlightRequest(plan, home, end, tolerance_m, max_deviation_m, max_time_error, max_ee_loss))
        mission, report = choice.mission, choice.report
    else:
        tolerance_m = 1.0 if tolerance_m is None else tolerance_m
        mission, report = plan_to_mission(plan, home, tolerance_m=tolerance_m, profile=profile, end=end)
    written = [write_mission(mission, path, kind, firmware_type=profile.firmware_type)]
    param_file = parameter_path(profile, path)
    if param_file is not None:
        comment = (f"{profile.name} parameters for {path.name}, written by uav-ee-planner's export:\n"
                   f"commanded speeds {report.min_speed_mps:g}..{report.max_speed_mps:g} m/s, "
                   f"{report.encoding}, tolerance {report.tolerance_m:g} m")
        if report.prediction:
            comment += "\npredicted: " + describe_prediction(report.prediction)
        write_atomic(param_file, format_parameter_file(profile, report.parameters, comment))
        written.append(param_file)
    return _with_files(report, written)


def _with_files(report: ExportReport, files: list[Path]) -> ExportReport:
    return replace(report, files=tuple(str(f) for f in files))


def add_export_arguments(parser: argparse.ArgumentParser, json_flag: bool = True) -> argparse.ArgumentParser:
    """Add the mission export options to `parser` (the `planner export` sub-parser).

    Adds --mission (required), --format, --home, --tolerance-m, --vehicle, --end and, unless
    `json_flag` is False (the caller defines its own), --json. The plan options (--scenario,
    --plan) belong to the caller.
    """
    g = parser.add_argument_group("mission export")
    g.add_argument("--mission", required=True, metavar="PATH",
                   help="mission file to write (.waypoints: QGC WPL 110; .plan: QGroundControl)")
    g.add_argument("--format", choices=FORMATS, default=None, help="mission format (default: from the suffix)")
    g.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                   help=f"home point in degrees, degrees, metres AMSL; write --home=LAT,LON,ALT when LAT is "
                        f"negative (default: ArduPilot SITL's CMAC, "
                        f"{DEFAULT_HOME.lat_deg},{DEFAULT_HOME.lon_deg},{DEFAULT_HOME.alt_m:g})")
    g.add_argument("--tolerance-m", type=float, default=None, metavar="X",
                   help="merge tolerance: how far the mission's legs may stray from the plan, m (default: 1; "
                        "for --vehicle arducopter, chosen by flying candidates on its model)")
    g.add_argument("--max-deviation-m", type=float, default=2.5, metavar="D",
                   help="with a flight model (arducopter): the largest distance the predicted track may keep "
                        "from the planned positions, m (default 2.5)")
    g.add_argument("--max-time-error", type=float, default=3.0, metavar="PERCENT",
                   help="with a flight model (arducopter): how far the predicted path phase may be from the "
                        "plan's duration, %% (default 3)")
    g.add_argument("--max-ee-loss", type=float, default=3.0, metavar="PERCENT",
                   help="with a flight model (arducopter): how much less EE the predicted flight may deliver "
                        "than the plan, %% (default 3)")
    g.add_argument("--vehicle", choices=sorted(PROFILES), default=DEFAULT_VEHICLE,
                   help=f"autopilot profile to check limits against and write parameters for "
                        f"(default: {DEFAULT_VEHICLE}, any MAVLink multicopter with limits from the plan)")
    g.add_argument("--end", choices=sorted(END_ACTIONS), default="rtl",
                   help="what the mission ends with: return to launch or land in place (default: rtl)")
    if json_flag:
        g.add_argument("--json", action="store_true", help="print the export report as JSON")
    return parser


def format_report(report: ExportReport) -> str:
    """A short human summary of an export."""
    rows = [
        ("vehicle", report.vehicle),
        ("items", f"{report.items} (one waypoint per slot: {report.items_uncompressed})"),
        ("waypoints", str(report.waypoints)),
        ("speed changes", f"{report.speed_changes} ({report.min_speed_mps:g}..{report.max_speed_mps:g} m/s)"),
        ("hold spans", f"{report.hold_spans} ({report.hold_time_s:g} s)"),
        ("longest leg", f"{report.longest_leg_m:.1f} m"),
        ("position error", f"{report.max_position_error_m:.3f} m (bound {report.tolerance_m:g} m)"),
        ("timing error", f"{report.max_timing_error_s:.2f} s (bound {report.timing_tolerance_s:g} s per leg)"),
        ("duration", f"{report.mission_duration_s:.1f} s (plan {report.plan_duration_s:g} s)"),
        ("encoding", f"{report.encoding}, tolerance {report.tolerance_m:g} m"),
        ("predicted flight", describe_prediction(report.prediction)),
        ("files", ", ".join(report.files)),
    ]
    if report.parameters:
        rows.insert(-1, ("parameters", ", ".join(f"{k} {v:g}" for k, v in report.parameters.items())))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def check_export_options(args: argparse.Namespace) -> None:
    """Refuse bad export options before any work: --home, --format/suffix, --tolerance-m, the folder."""
    if getattr(args, "home", None) is not None:
        parse_home(args.home)
    mission_format(args.mission, getattr(args, "format", None))
    tol = getattr(args, "tolerance_m", None)
    if tol is not None and not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise MissionOptionError(f"--tolerance-m: must be a positive number of metres, got {tol!r}")
    for name, value in (("--max-deviation-m", getattr(args, "max_deviation_m", 2.5)),
                        ("--max-time-error", getattr(args, "max_time_error", 3.0)),
                        ("--max-ee-loss", getattr(args, "max_ee_loss", 3.0))):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise MissionOptionError(f"{name}: must be a positive number, got {value!r}")
    folder = Path(args.mission).parent
    if not folder.is_dir():
        raise MissionOptionError(f"--mission: folder {str(folder)!r} does not exist")


def report_option_error(check, args: argparse.Namespace, err: TextIO | None = None) -> int:
    """Run check(args); a MissionOptionError prints as ``ErrorType: message`` and gives exit code 2, else 0."""
    try:
        check(args)
    except MissionOptionError as exc:
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr if err is None else err)
        return 2
    return 0


def run_export(args: argparse.Namespace, plan: Plan, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Export `plan` as the parsed `args` say; print the summary (or JSON with --json). Returns the exit code.

    Errors print as one line ``ErrorType: message`` on stderr: exit code 2 for a bad option
    (--home, --tolerance-m, ...), 1 when the plan breaks the vehicle's limits.
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    try:
        check_export_options(args)
        home = parse_home(args.home) if getattr(args, "home", None) is not None else None
        report = export_mission(plan, args.mission, fmt=getattr(args, "format", None), home=home,
                                tolerance_m=getattr(args, "tolerance_m", None),
                                vehicle=getattr(args, "vehicle", DEFAULT_VEHICLE), end=getattr(args, "end", "rtl"),
                                max_deviation_m=getattr(args, "max_deviation_m", 2.5),
                                max_time_error=getattr(args, "max_time_error", 3.0) / 100.0,
                                max_ee_loss=getattr(args, "max_ee_loss", 3.0) / 100.0)
    except MissionOptionError as exc:
        print(f"{type(exc).__name__}: {exc}", file=err)
        return 2
    except PlannerError as exc:
        print(f"{type(exc).__name__}: {exc}", file=err)
        return 1
    pred = report.prediction
    if pred and not pred.get("met", True):
        print(f"warning: no mission met the bounds on the {report.vehicle} model; this one comes closest: "
              f"{pred.get('advice', '')}", file=err)
    note = stock_arducopter_note(report)
    if note:
        print(note, file=err)
    if getattr(args, "json", False):
        print(json.dumps(report.to_dict(), indent=1, allow_nan=False), file=out)
    else:
        print(format_report(report), file=out)
    return 0


#: What a stock ArduCopter can be commanded (WPNAV_SPEED's range) and the cruise its default
#: ANGLE_MAX of 30 deg holds on a quad (about 10 m/s on ArduPilot SITL's), m/s.
ARDUCOPTER_SPEED_MAX_MPS = 20.0
ARDUCOPTER_STOCK_CRUISE_MPS = 10.0


def stock_arducopter_note(report: ExportReport) -> str | None:
    """A one-line note when a generic export commands more than a stock ArduCopter can fly."""
    if report.vehicle != "generic" or report.max_speed_mps <= ARDUCOPTER_STOCK_CRUISE_MPS * 1.05:
        return None
    return (f"note: this mission commands up to {report.max_speed_mps:g} m/s; a stock ArduCopter cannot fly it "
            f"(WPNAV_SPEED tops out at {ARDUCOPTER_SPEED_MAX_MPS:g} m/s, ANGLE_MAX 30 deg holds about "
            f"{ARDUCOPTER_STOCK_CRUISE_MPS:g} m/s): for an ArduCopter, plan with --scenario stock-multicopter "
            f"and export with --vehicle arducopter")
