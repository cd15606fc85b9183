"""QGroundControl .plan JSON: structure, round trip, agreement with .waypoints, refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pymavlink import mavutil

from mavlink_bridge import MissionFileError, load_mission, plan_to_mission, write_mission
from mavlink_bridge.profiles import get_profile
from planner.params import load_scenario
from planner.plan import Plan

mavlink = mavutil.mavlink


def test_plan_file_has_the_qgroundcontrol_structure(mission, tmp_path):
    path = write_mission(mission, tmp_path / "ht.plan", firmware_type=get_profile("arducopter").firmware_type)
    doc = json.loads(path.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1 and isinstance(doc["groundStation"], str)
    assert doc["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert doc["rallyPoints"] == {"points": [], "version": 2}
    m = doc["mission"]
    assert m["version"] == 2
    assert m["firmwareType"] == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert m["vehicleType"] == mavlink.MAV_TYPE_QUADROTOR
    assert m["cruiseSpeed"] == m["hoverSpeed"] == mission.speeds_mps[0]
    home = mission.items[0]
    assert m["plannedHomePosition"] == [home.x, home.y, home.z]
    # Home is plannedHomePosition, not an item: the items are seq 1.. with doJumpId = seq.
    assert len(m["items"]) == len(mission.items) - 1
    for entry, item in zip(m["items"], mission.items[1:]):
        assert entry["type"] == "SimpleItem"
        assert entry["doJumpId"] == item.seq
        assert entry["command"] == item.command and entry["frame"] == item.frame
        assert entry["autoContinue"] is True
        assert len(entry["params"]) == 7 and entry["params"] == list(item.params)
        if item.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            assert entry["Altitude"] == item.z and entry["AltitudeMode"] == 1 and entry["AMSLAltAboveTerrain"] is None


def test_speed_commands_have_no_position_in_the_plan(mission):
    from mavlink_bridge.formats import plan_document
    for entry in plan_document(mission)["mission"]["items"]:
        if entry["command"] == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            assert entry["frame"] == mavlink.MAV_FRAME_MISSION
            assert entry["params"][4:] == [0, 0, 0] and "Altitude" not in entry


def test_plan_write_then_load_is_the_same_mission(mission, tmp_path):
    assert load_mission(write_mission(mission, tmp_path / "ht.plan")) == mission


def test_both_formats_load_into_the_same_mission(mission, tmp_path):
    a = load_mission(write_mission(mission, tmp_path / "ht.plan"))
    b = load_mission(write_mission(mission, tmp_path / "ht.waypoints"))
    assert a == b


def test_format_is_explicit_or_from_the_suffix(mission, tmp_path):
    path = write_mission(mission, tmp_path / "ht.json", fmt="plan")
    assert json.loads(path.read_text())["fileType"] == "Plan"
    assert load_mission(path) == mission  # sniffed: JSON
    assert load_mission(path, fmt="plan") == mission


def test_qgc_nulls_load_as_unset_parameters(mission, tmp_path):
    doc = json.loads(write_mission(mission, tmp_path / "ht.plan").read_text())
    doc["mission"]["items"][0]["params"][3] = None  # take-off yaw left unset, as QGC writes it
    doc["mission"]["items"][2]["params"][4:] = [None, None, None]  # a DO_CHANGE_SPEED without position
    (tmp_path / "q.plan").write_text(json.dumps(doc))
    m = load_mission(tmp_path / "q.plan")
    assert np.isnan(m.items[1].param4)
    assert m.items[3].params[4:] == (0.0, 0.0, 0.0)


def _broken(mission, tmp_path, edit) -> str:
    doc = json.loads(write_mission(mission, tmp_path / "ht.plan").read_text())
    edit(doc)
    (tmp_path / "bad.plan").write_text(json.dumps(doc, indent=2))
    with pytest.raises(MissionFileError) as exc:
        load_mission(tmp_path / "bad.plan")
    msg = str(exc.value)
    assert msg.startswith("bad.plan: ") and "\n" not in msg
    return msg


def _set_item(i, key, value):
    def edit(doc):
        doc["mission"]["items"][i][key] = value
    return edit


@pytest.mark.parametrize("edit, reason", [
    (lambda d: d.update(fileType="Mission"), "fileType: expected 'Plan', got 'Mission'"),
    (lambda d: d.update(version=2), "version: expected 1, got 2"),
    (lambda d: d["mission"].update(version=1), "mission.version: expected 2, got 1"),
    (lambda d: d["mission"].update(plannedHomePosition=[1, 2]), "mission.plannedHomePosition: expected [lat, lon, alt]"),
    (lambda d: d["mission"].pop("items"), "mission.items: missing"),
    (_set_item(2, "frame", 42), "item 3: unknown frame 42"),
    (_set_item(2, "command", 54321), "item 3: unknown command 54321"),
    (_set_item(2, "doJumpId", 7), "item 3: doJumpId 7, expected 3"),
    (_set_item(2, "type", "ComplexItem"), "item 3: type 'ComplexItem' is not supported"),
    (_set_item(1, "params", [0, 0, 0]), "item 2: params: expected 7 numbers"),
    (_set_item(1, "params", [0, 0, 0, 0, None, 149.1, 100]), "item 2: params[4] None is not a finite number"),
    (_set_item(1, "autoContinue", 1), "item 2: autoContinue: expected true or false"),
])
def test_malformed_plans_are_refused_naming_file_and_item(mission, tmp_path, edit, reason):
    assert reason in _broken(mission, tmp_path, edit)


def test_invalid_json_names_the_line(tmp_path):
    (tmp_path / "bad.plan").write_text('{\n  "fileType": "Plan",\n  oops\n}\n')
    with pytest.raises(MissionFileError, match=r"^bad\.plan: line 3: not valid JSON"):
        load_mission(tmp_path / "bad.plan")


def test_nan_position_in_plan_is_refused(mission, tmp_path):
    text = write_mission(mission, tmp_path / "ht.plan").read_text()
    doc = json.loads(text)
    doc["mission"]["items"][1]["params"][4] = float("nan")  # Python's json writes the bare NaN literal
    (tmp_path / "bad.plan").write_text(json.dumps(doc))
    assert "NaN" in (tmp_path / "bad.plan").read_text()
    with pytest.raises(MissionFileError, match="item 2: params\\[4\\] nan is not a finite number"):
        load_mission(tmp_path / "bad.plan")


def test_px4_plan_writes_unset_yaw_as_null(tmp_path):
    from planner.baselines import feasible_start
    stock = load_scenario("stock-multicopter")
    m, _ = plan_to_mission(Plan(stock, "x", feasible_start(stock), np.full(stock.n_slots, -1)), profile="px4")
    doc = json.loads(write_mission(m, tmp_path / "px4.plan", firmware_type=mavlink.MAV_AUTOPILOT_PX4).read_text())
    waypoints = [e for e in doc["mission"]["items"] if e["command"] == mavlink.MAV_CMD_NAV_WAYPOINT]
    assert waypoints and all(e["params"][3] is None for e in waypoints)
    back = load_mission(tmp_path / "px4.plan")
    assert all(np.isnan(it.param4) for it in back.nav_waypoints)
