"""export_mission and the `planner export` layer (add_export_arguments / run_export)."""

from __future__ import annotations

import argparse
import io
import json

import numpy as np
import pytest
from pymavlink import mavutil

import mavlink_bridge
from mavlink_bridge import (DEFAULT_VEHICLE, Home, MissionLimitError, add_export_arguments, export_mission,
                            load_mission, run_export)
from planner.baselines import feasible_start, hover_tour
from planner.params import load_scenario
from planner.plan import Plan, save_plan, load_plan

mavlink = mavutil.mavlink


@pytest.fixture(scope="module")
def paper_plan() -> Plan:
    s = load_scenario()
    return Plan(s, "pecm-ht", hover_tour(s), np.full(s.n_slots, -1))


@pytest.fixture(scope="module")
def stock_plan() -> Plan:
    s = load_scenario("stock-multicopter")
    return Plan(s, "pecm-ht", feasible_start(s), np.full(s.n_slots, -1))


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="planner export")
    add_export_arguments(parser)
    return parser.parse_args(list(argv))


def run(args, plan) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = run_export(args, plan, out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def test_public_surface_is_sorted_and_stable():
    assert mavlink_bridge.__all__ == sorted(mavlink_bridge.__all__)
    assert set(mavlink_bridge.__all__) == {
        "DEFAULT_HOME", "DEFAULT_VEHICLE", "ExportReport", "Home", "Mission", "MissionFileError", "MissionItem",
        "MissionLimitError", "MissionOptionError", "MissionTimeline", "PROFILES", "VehicleProfile",
        "add_export_arguments", "export_mission", "geodetic_to_local", "get_profile", "load_mission",
        "local_to_geodetic", "parse_home", "plan_to_mission", "run_export", "write_mission",
        # the mission protocol
        "EmptyMissionError", "LinkError", "LinkTimeoutError", "MissionRejectedError", "MissionServer",
        "MissionVehicle", "MissionVerifyError", "SigningKeyError", "TransferReport", "download_mission",
        "open_link", "setup_signing", "upload_mission", "verify_mission"}


def test_errors_derive_from_planner_error():
    from planner.errors import PlannerError
    for name in ("MissionFileError", "MissionLimitError", "MissionOptionError"):
        assert issubclass(getattr(mavlink_bridge, name), PlannerError)


def test_no_module_of_planner_imports_mavlink_bridge_or_sim():
    """Dependencies point one way: planner -> mavlink_bridge -> sim. The MAVLink commands of the
    `planner` shell come from the entry-point group, not from an import."""
    import ast
    import pathlib

    import planner

    root = pathlib.Path(planner.__file__).parent
    files = sorted(root.rglob("*.py"))
    assert any(f.name == "cli.py" for f in files)
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            assert not any(n.split(".")[0] in ("mavlink_bridge", "sim") for n in names), (path, names)
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module":
                arg = node.args[0] if node.args else None
                assert not (isinstance(arg, ast.Constant) and str(arg.value).split(".")[0] in ("mavlink_bridge", "sim"))


def test_mavlink_bridge_never_imports_sim():
    import ast
    import pathlib

    root = pathlib.Path(mavlink_bridge.__file__).parent
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            assert not any(n.split(".")[0] == "sim" for n in names), (path, names)


def test_export_and_upload_are_registered_commands_of_mavlink_bridge():
    from importlib.metadata import entry_points

    from planner.cli import COMMAND_GROUP, commands

    eps = {ep.name: ep.value for ep in entry_points(group=COMMAND_GROUP)}
    assert eps == {"export": "mavlink_bridge.commands:EXPORT", "upload": "mavlink_bridge.commands:UPLOAD"}
    assert [c.name for c in commands()] == ["solve", "compare", "figures", "export", "upload"]


def test_export_with_no_options_succeeds_on_the_paper_plan(paper_plan, tmp_path):
    """`planner export --mission out.waypoints` with nothing else: generic profile, CMAC home."""
    assert DEFAULT_VEHICLE == "generic"
    code, out, err = run(parse("--mission", str(tmp_path / "out.waypoints")), paper_plan)
    assert code == 0
    # One line says a stock ArduCopter cannot fly it, and what to do instead.
    assert err.count("\n") == 1 and err.startswith("note:") and "--vehicle arducopter" in err
    assert "--scenario stock-multicopter" in err
    for word in ("items", "speed changes", "hold spans", "longest leg", "position error", "timing error", "files"):
        assert word in out
    assert str(tmp_path / "out.waypoints") in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.waypoints"]  # generic: no parameter file
    m = load_mission(tmp_path / "out.waypoints")
    assert max(m.speeds_mps) <= 40.0 and m.home == mavlink_bridge.DEFAULT_HOME


def test_json_report_lists_counts_errors_and_files(paper_plan, tmp_path):
    code, out, _ = run(parse("--mission", str(tmp_path / "out.plan"), "--json"), paper_plan)
    assert code == 0
    report = json.loads(out)
    assert report["items"] < report["items_uncompressed"]
    assert report["files"] == [str(tmp_path / "out.plan")]
    for key in ("speed_changes", "hold_spans", "longest_leg_m", "max_position_error_m", "max_timing_error_s"):
        assert key in report


def test_bad_home_is_one_line_naming_field_and_value(paper_plan, tmp_path):
    code, out, err = run(parse("--mission", str(tmp_path / "o.waypoints"), "--home=-35.3,200,584"), paper_plan)
    assert code == 2 and out == ""
    assert err == "MissionOptionError: --home: longitude 200.0 is outside -180..180\n"
    assert not list(tmp_path.iterdir())


def test_limit_breach_prints_one_line_and_writes_nothing(paper_plan, tmp_path):
    code, _, err = run(parse("--mission", str(tmp_path / "o.waypoints"), "--vehicle", "arducopter"), paper_plan)
    assert code == 1 and err.count("\n") == 1
    assert err.startswith("MissionLimitError: slot 0: speed 40.0 m/s exceeds arducopter's WPNAV_SPEED limit 20 m/s")
    assert not list(tmp_path.iterdir())


def test_unknown_suffix_needs_a_format(paper_plan, tmp_path):
    code, _, err = run(parse("--mission", str(tmp_path / "o.mav")), paper_plan)
    assert code == 2 and "--format" in err
    code, _, _ = run(parse("--mission", str(tmp_path / "o.mav"), "--format", "waypoints"), paper_plan)
    assert code == 0 and load_mission(tmp_path / "o.mav", fmt="waypoints").items


def test_arducopter_export_writes_a_parm_file(stock_plan, tmp_path):
    report = export_mission(stock_plan, tmp_path / "stock.waypoints", vehicle="arducopter", end="land",
                            home=Home(-35.363261, 149.165230, 584.0))
    parm = tmp_path / "stock.parm"
    assert report.files == (str(tmp_path / "stock.waypoints"), str(parm))
    values = {}
    for line in parm.read_text().splitlines():
        if line and not line.startswith("#"):
            name, value = line.split()
            values[name] = float(value)
    assert set(values) == {"WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_JERK", "WPNAV_RADIUS", "ANGLE_MAX"}
    assert values == report.parameters
    # The ArduCopter model chose the mission: its prediction is in the report and the file.
    pred = report.prediction
    assert pred["model"].startswith("ArduCopter model") and pred["candidates"] >= 3
    assert "predicted: path phase" in parm.read_text()
    m = load_mission(tmp_path / "stock.waypoints")
    assert values["WPNAV_SPEED"] >= 100 * max(m.speeds_mps)
    assert m.items[-1].command == mavlink.MAV_CMD_NAV_LAND


def test_px4_export_writes_a_qgc_params_file(stock_plan, tmp_path):
    report = export_mission(stock_plan, tmp_path / "stock.plan", vehicle="px4")
    rows = [line.split("\t") for line in (tmp_path / "stock.params").read_text().splitlines()
            if line and not line.startswith("#")]
    assert {r[2] for r in rows} == {"MPC_XY_VEL_MAX", "MPC_XY_CRUISE", "MPC_ACC_HOR", "MPC_TILTMAX_AIR"}
    assert all(len(r) == 5 and r[:2] == ["1", "1"] for r in rows)
    assert json.loads((tmp_path / "stock.plan").read_text())["mission"]["firmwareType"] == mavlink.MAV_AUTOPILOT_PX4
    assert report.parameters["MPC_XY_VEL_MAX"] >= max(load_mission(tmp_path / "stock.plan").speeds_mps)


def test_export_from_a_saved_plan_file(paper_plan, tmp_path):
    save_plan(paper_plan, tmp_path / "plan.json")
    report = export_mission(load_plan(tmp_path / "plan.json"), tmp_path / "m.waypoints", tolerance_m=2.0)
    assert report.tolerance_m == 2.0 and report.max_position_error_m <= 2.0 + 1e-3


def test_json_flag_can_be_left_to_the_caller():
    parser = argparse.ArgumentParser()
    parser.add_argument("--json", action="store_true")
    add_export_arguments(parser, json_flag=False)
    args = parser.parse_args(["--mission", "x.plan", "--json", "--tolerance-m", "0.5", "--end", "land"])
    assert (args.json, args.tolerance_m, args.end, args.vehicle, args.format, args.home) == \
        (True, 0.5, "land", "generic", None, None)
    with pytest.raises(SystemExit):
        parse("--mission", "x.plan", "--vehicle", "ardupilot")


def test_limit_error_is_raised_by_the_library_call(paper_plan, tmp_path):
    with pytest.raises(MissionLimitError):
        export_mission(paper_plan, tmp_path / "m.waypoints", vehicle="px4")
    assert not list(tmp_path.iterdir())
