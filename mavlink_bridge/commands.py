"""The `planner` commands that `mavlink_bridge` owns: ``export`` and ``upload``.

Registered in pyproject.toml's entry-point group ``uav_ee_planner.commands`` (read by
planner.cli), so the planner's shell finds them without importing the MAVLink side. This module
is imported to list the commands (``planner --help``): it stays light, and everything heavy is
imported only when a command's arguments are added or it runs.
"""

from __future__ import annotations

import argparse

from planner.cli import SCENARIO_HELP, SCHEMES, Command


def _export_arguments(e: argparse.ArgumentParser) -> None:
    from mavlink_bridge.export import add_export_arguments

    src = e.add_mutually_exclusive_group()
    src.add_argument("--scenario", help=SCENARIO_HELP + "; solved, then exported")
    src.add_argument("--plan", help="export an existing plan JSON instead of solving")
    e.add_argument("--model", choices=SCHEMES, default="gpecm", help="scheme to solve when no --plan is given")
    e.add_argument("--quiet", action="store_true")
    add_export_arguments(e)


def _export(args: argparse.Namespace) -> int:
    from mavlink_bridge.export import check_export_options, run_export, report_option_error
    from planner.cli import solve_plan
    from planner.params import load_scenario
    from planner.plan import load_plan

    code = report_option_error(check_export_options, args)  # before a solve that may take a while
    if code:
        return code
    plan = load_plan(args.plan) if args.plan else solve_plan(load_scenario(args.scenario), args.model,
                                                              quiet=args.quiet or args.json)
    return run_export(args, plan)


def _upload_arguments(u: argparse.ArgumentParser) -> None:
    from mavlink_bridge.upload import add_upload_arguments

    add_upload_arguments(u)


def _upload(args: argparse.Namespace) -> int:
    from mavlink_bridge.upload import run_upload

    return run_upload(args)


EXPORT = Command("export", "write the plan as a MAVLink mission (.waypoints or .plan)", _export_arguments, _export)
UPLOAD = Command("upload", "upload a mission to a vehicle over MAVLink (and --verify it)", _upload_arguments, _upload)
