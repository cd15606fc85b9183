"""QGC WPL 110 (.waypoints): our writer, pymavlink's reader, our loader and its refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil, mavwp

from mavlink_bridge import Home, Mission, MissionFileError, MissionItem, load_mission, plan_to_mission, write_mission
from mavlink_bridge.formats import format_waypoints
from planner.baselines import feasible_start
from planner.params import load_scenario
from planner.plan import Plan

mavlink = mavutil.mavlink


def test_mission_round_trips_through_mavwp(mission, tmp_path):
    path = write_mission(mission, tmp_path / "ht.waypoints")
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(mission.items)
    for ours, theirs in zip(mission.items, (loader.wp(i) for i in range(loader.count()))):
        assert (theirs.seq, theirs.current, theirs.frame, theirs.command, theirs.autocontinue) == \
            (ours.seq, ours.current, ours.frame, ours.command, ours.autocontinue)
        assert [theirs.param1, theirs.param2, theirs.param3, theirs.param4] == \
            pytest.approx([ours.param1, ours.param2, ours.param3, ours.param4], abs=1e-6)
        assert (theirs.x, theirs.y, theirs.z) == pytest.approx((ours.x, ours.y, ours.z), abs=1e-9)


def test_waypoints_lines_have_twelve_tab_separated_fields(mission, tmp_path):
    path = write_mission(mission, tmp_path / "ht.waypoints")
    lines = path.read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    assert len(lines) == 1 + len(mission.items)
    for line in lines[1:]:
        assert len(line.split("\t")) == 12 and " " not in line


def test_waypoints_write_then_load_is_the_same_mission(mission, tmp_path):
    path = write_mission(mission, tmp_path / "ht.waypoints")
    assert load_mission(path) == mission
    assert load_mission(path).home == mission.home


def test_latitude_longitude_keep_nine_decimals(mission):
    line = format_waypoints(mission).splitlines()[5].split("\t")
    assert len(line[8].split(".")[1]) >= 8 and len(line[9].split(".")[1]) >= 8


@settings(max_examples=40, deadline=None)
@given(points=st.lists(st.tuples(st.floats(-3000, 3000), st.floats(-3000, 3000)), min_size=1, max_size=8),
       lat0=st.floats(-70, 70), lon0=st.floats(-179, 179))
def test_positions_survive_write_and_read_within_2_cm(points, lat0, lon0, tmp_path_factory):
    from mavlink_bridge import local_to_geodetic
    home = Home(lat0, lon0, 100.0)
    q = np.asarray(points)
    lat, lon = local_to_geodetic(q[:, 0], q[:, 1], home)
    items = [MissionItem(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, current=1, x=lat0, y=lon0, z=100.0)]
    items += [MissionItem(i + 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_CMD_NAV_WAYPOINT, x=float(a), y=float(b),
                          z=50.0) for i, (a, b) in enumerate(zip(lat, lon))]
    path = write_mission(Mission(home, tuple(items)), tmp_path_factory.mktemp("wpl") / "m.waypoints")
    back = load_mission(path).waypoints_local()
    assert np.max(np.linalg.norm(back - q, axis=1)) < 0.02


def _write(tmp_path, text: str, name: str = "bad.waypoints"):
    path = tmp_path / name
    path.write_text(text)
    return path


HOME = "0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.16523\t584\t1\n"
WP = "1\t0\t3\t16\t0\t0\t0\t0\t-35.36\t149.16\t100\t1\n"


@pytest.mark.parametrize("text, where, reason", [
    ("QGC WPL 100\n" + HOME, "line 1", "expected header 'QGC WPL 110'"),
    ("", "line 1", "expected header"),
    ("QGC WPL 110\n" + HOME + "1\t0\t3\t16\t0\t0\t0\t0\t-35.36\t149.16\t100\n", "line 3", "expected 12 TAB-separated fields, got 11"),
    ("QGC WPL 110\n" + HOME + WP.replace("\t3\t16", "\t99\t16"), "line 3", "unknown frame 99"),
    ("QGC WPL 110\n" + HOME + WP.replace("\t3\t16", "\t3\t12345"), "line 3", "unknown command 12345"),
    ("QGC WPL 110\n" + HOME + WP.replace("-35.36", "nan"), "line 3", "x is 'nan', not a finite number"),
    ("QGC WPL 110\n" + HOME + WP.replace("\t100\t", "\tinf\t"), "line 3", "z is 'inf'"),
    ("QGC WPL 110\n" + HOME + WP.replace("1\t0\t3", "2\t0\t3", 1), "line 3", "sequence number 2, expected 1"),
    ("QGC WPL 110\n" + HOME + WP.replace("1\t0\t3", "1\t7\t3", 1), "line 3", "current 7, expected 0 or 1"),
    ("QGC WPL 110\n" + HOME + WP.replace("\t0\t0\t0\t0\t", "\t0\tx\t0\t0\t", 1), "line 3", "param2 'x' is not a number"),
    ("QGC WPL 110\n" + HOME + WP.replace("1\t0\t3", "1.5\t0\t3", 1), "line 3", "seq '1.5' is not an integer"),
    ("QGC WPL 110\n\n# only a comment\n", "", "no mission items"),
])
def test_malformed_waypoints_are_refused_naming_file_and_line(tmp_path, text, where, reason):
    path = _write(tmp_path, text)
    with pytest.raises(MissionFileError) as exc:
        load_mission(path)
    msg = str(exc.value)
    assert msg.startswith("bad.waypoints: ") and where in msg and reason in msg and "\n" not in msg


def test_missing_file_is_a_mission_file_error(tmp_path):
    with pytest.raises(MissionFileError, match="not found"):
        load_mission(tmp_path / "nowhere.waypoints")
    with pytest.raises(MissionFileError, match="cannot read"):
        load_mission(tmp_path)  # a directory


def test_comments_and_blank_lines_are_skipped_and_spaces_accepted(tmp_path):
    path = _write(tmp_path, "QGC WPL 110\n# home\n" + HOME.replace("\t", " ") + "\n" + WP)
    m = load_mission(path)
    assert [it.seq for it in m.items] == [0, 1] and m.home == Home(-35.363261, 149.16523, 584.0)


def test_writes_are_atomic_and_leave_no_temporary_files(mission, tmp_path):
    path = tmp_path / "ht.waypoints"
    path.write_text("old")
    write_mission(mission, path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ht.waypoints"]
    assert path.read_text().startswith("QGC WPL 110\n")


def test_unset_parameters_are_nan_but_positions_never(tmp_path):
    path = _write(tmp_path, "QGC WPL 110\n" + HOME + WP.replace("\t0\t0\t0\t0\t", "\t0\t0\t0\tnan\t", 1))
    assert np.isnan(load_mission(path).items[1].param4)
    path = _write(tmp_path, "QGC WPL 110\n" + HOME + WP.replace("\t0\t0\t0\t0\t", "\t0\t0\t0\tinf\t", 1))
    with pytest.raises(MissionFileError, match="line 3: param4 is 'inf'"):
        load_mission(path)


def test_px4_waypoints_leave_yaw_unset(tmp_path):
    stock = load_scenario("stock-multicopter")
    m, _ = plan_to_mission(Plan(stock, "x", feasible_start(stock), np.full(stock.n_slots, -1)), profile="px4")
    back = load_mission(write_mission(m, tmp_path / "px4.waypoints"))
    nav = [it for it in back.items[1:] if it.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF)]
    assert nav and all(np.isnan(it.param4) for it in nav)
    assert [it.params[4:] for it in back.items] == [it.params[4:] for it in m.items]
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(tmp_path / "px4.waypoints")) == len(m.items)
