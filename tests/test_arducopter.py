"""The ArduCopter model: how a real ArduCopter flies a mission, against measured SITL flights."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mavlink_bridge import load_mission
from sim.arducopter import DEFAULTS, ArduCopterConfig, ArduCopterParams, fly
from sim.errors import SimOptionError
from test_sim_vehicle import make_mission

DATA = Path(__file__).parent / "data"
AGILE = {"WPNAV_ACCEL": 500, "WPNAV_JERK": 20, "WPNAV_RADIUS": 300, "ANGLE_MAX": 4500}


def config(**values):
    return ArduCopterConfig(ArduCopterParams().with_values(values), rate_hz=50.0)


def horizontal_speed(f):
    return np.hypot(f.velocity_mps[:, 0], f.velocity_mps[:, 1])


def test_a_chain_of_short_legs_is_flown_at_the_speed_one_leg_reaches():
    """The measured slow-down: ArduCopter plans each leg from rest to rest, so 9 m legs at 10 m/s
    commanded fly at 2.56 m/s (SITL: 2.56 m/s); 60 m legs along the same line, with the jerk and
    acceleration to reach 10 m/s within half a leg, fly through their waypoints at speed."""
    short = fly(make_mission([(9.0 * i, 0.0) for i in range(30)], speeds=[None] + [10] * 29, alt=30.0), config())
    mid = (short.phase == 1) & (short.position_m[:, 0] > 60) & (short.position_m[:, 0] < 200)
    assert np.median(horizontal_speed(short)[mid]) == pytest.approx(2.56, abs=0.05)
    long = fly(make_mission([(60.0 * i, 0.0) for i in range(6)], speeds=[None] + [10] * 5, alt=30.0), config(**AGILE))
    mid = (long.phase == 1) & (long.position_m[:, 0] > 80) & (long.position_m[:, 0] < 220)
    assert np.min(horizontal_speed(long)[mid]) > 9.5  # collinear legs blend: no stop at the waypoints


def test_a_right_angle_is_turned_slowly_and_a_hold_stops_the_vehicle():
    corner = fly(make_mission([(0, 0), (200, 0), (200, 200)], speeds=[None, 10, 10], alt=30.0), config())
    near = np.hypot(corner.position_m[:, 0] - 200, corner.position_m[:, 1]) < 3.0
    assert horizontal_speed(corner)[near].min() < 4.0  # SITL: 2.97 m/s target speed through the corner
    held = fly(make_mission([(0, 0), (200, 0), (200, 200)], speeds=[None, 10, 10], holds=[0, 5, 0], alt=30.0),
               config())
    i = list(held.waypoint_seq).index(4)  # the waypoint with the 5 s hold
    stay = (held.t_s > held.waypoint_reached_s[i]) & (held.t_s < held.waypoint_reached_s[i] + 5.0)
    assert np.max(np.hypot(held.position_m[stay, 0] - 200, held.position_m[stay, 1])) < 2.0
    assert held.waypoint_reached_s[i + 1] > held.waypoint_reached_s[i] + 5.0 + 10.0


def test_the_lean_angle_caps_the_speed_against_drag():
    """At the stock 30 deg ANGLE_MAX the quad tops out near 10.3 m/s whatever it is commanded
    (measured on SITL); at 45 deg it reaches 15 m/s."""
    line = make_mission([(0, 0), (1500, 0)], speeds=[None, 15], alt=30.0)
    stock = fly(line, config())
    assert horizontal_speed(stock).max() == pytest.approx(10.3, abs=0.3)
    steep = fly(line, config(ANGLE_MAX=4500, WPNAV_SPEED=1500))
    assert horizontal_speed(steep).max() == pytest.approx(15.0, abs=0.2)


def test_spline_waypoints_fly_a_curve_through_their_points():
    import mavlink_bridge.enums as E
    from dataclasses import replace

    pts = [(60 * math.sin(a), 60 - 60 * math.cos(a)) for a in np.linspace(0, math.pi, 9)]
    m = make_mission(pts, speeds=[None] + [8] * 8, alt=30.0)
    items = [replace(it, command=E.mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT)
             if it.command == E.mavlink.MAV_CMD_NAV_WAYPOINT and 2 < it.seq < len(m.items) - 3 else it
             for it in m.items]
    f = fly(replace(m, items=tuple(items)), config(**AGILE))
    assert np.all(np.isfinite(f.waypoint_reached_s))
    xy = f.position_m[f.phase == 1, :2]
    for p in pts:  # the curve passes near every waypoint
        assert np.min(np.linalg.norm(xy - p, axis=1)) < 2.0
    turning = (f.phase == 1) & (f.position_m[:, 1] > 20) & (f.position_m[:, 1] < 100)
    assert np.min(horizontal_speed(f)[turning]) > 4.0  # speed is carried through spline waypoints


def test_parameter_files_and_overrides(tmp_path):
    parm = tmp_path / "m.parm"
    parm.write_text("# written by hand\nWPNAV_SPEED 1500\nWPNAV_ACCEL,500\nFRAME_CLASS 1\n")
    params, ignored = ArduCopterParams.from_file(parm)
    assert params["WPNAV_SPEED"] == 1500 and params["WPNAV_ACCEL"] == 500 and ignored == ["FRAME_CLASS"]
    assert params["ANGLE_MAX"] == DEFAULTS["ANGLE_MAX"]
    assert params.wp_speed == 15.0 and params.corner_accel == 10.0  # WPNAV_ACCEL_C 0: twice WPNAV_ACCEL
    with pytest.raises(SimOptionError, match="WPNAV_SPED"):
        params.with_values({"WPNAV_SPED": 1})
    with pytest.raises(SimOptionError, match="WPNAV_ACCEL must be positive"):
        params.with_values({"WPNAV_ACCEL": -5})
    (tmp_path / "bad.parm").write_text("WPNAV_SPEED fast\n")
    with pytest.raises(SimOptionError, match="line 1: WPNAV_SPEED value 'fast'"):
        ArduCopterParams.from_file(tmp_path / "bad.parm")


REFERENCE = json.loads((DATA / "sitl_reference.json").read_text())["flights"]


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_the_model_predicts_the_measured_sitl_flight_times(name):
    """Path phase and whole flight within 1.5 % of ArduCopter SITL's (tests/data, measured by
    benchmarks/sitl_fidelity.py): straight legs at 1 m and 3 m tolerances, splines, the
    exporter's choice, probes with the stock parameters."""
    ref = REFERENCE[name]
    mission = load_mission(DATA / ref["mission"])
    f = fly(mission, ArduCopterConfig(ArduCopterParams().with_values(ref["params"]), rate_hz=50.0))
    path = f.waypoint_reached_s[-1] - f.waypoint_reached_s[0]
    assert path == pytest.approx(ref["path_phase_s"], rel=0.015)
    assert f.end_s == pytest.approx(ref["flight_time_s"], rel=0.015)
