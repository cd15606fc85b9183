"""The kinematic vehicle: limits, holds, corners, and the closed form on a straight leg."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pymavlink import mavutil

from mavlink_bridge import DEFAULT_HOME, Mission, MissionItem, local_to_geodetic
from sim.vehicle import PHASES, VehicleConfig, fly

mavlink = mavutil.mavlink
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT


def make_mission(points, speeds=None, holds=None, alt=30.0, end="rtl"):
    """Home, take-off to alt, a waypoint per point (east, north m) with a speed command before each leg."""
    home = DEFAULT_HOME
    items = [MissionItem(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, x=home.lat_deg, y=home.lon_deg,
                         z=home.alt_m),
             MissionItem(1, REL, mavlink.MAV_CMD_NAV_TAKEOFF, z=alt)]
    pts = np.asarray(points, dtype=float)
    lat, lon = local_to_geodetic(pts[:, 0], pts[:, 1], home)
    for j, (a, b) in enumerate(zip(lat, lon)):
        if speeds is not None and speeds[j] is not None:
            items.append(MissionItem(len(items), mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                                     param1=1.0, param2=float(speeds[j])))
        items.append(MissionItem(len(items), REL, mavlink.MAV_CMD_NAV_WAYPOINT,
                                 param1=float(holds[j]) if holds else 0.0, x=float(a), y=float(b), z=alt))
    if end == "rtl":
        items.append(MissionItem(len(items), mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    elif end == "land":
        items.append(MissionItem(len(items), REL, mavlink.MAV_CMD_NAV_LAND))
    return Mission(home, tuple(items))


def horizontal(a):
    return np.linalg.norm(a[:, :2], axis=1)


def check_limits(flight, cfg):
    speed = horizontal(flight.velocity_mps)
    assert np.all(speed <= flight.commanded_speed_mps + 1e-9)
    assert np.all(horizontal(flight.acceleration_mps2) <= cfg.accel_mps2 * (1 + 1e-9))
    assert np.all(np.abs(flight.velocity_mps[:, 2]) <= max(cfg.climb_speed_mps, cfg.descent_speed_mps) + 1e-9)
    # The logged velocity is the derivative of the logged positions (within what a step of acceleration moves it).
    fd = np.diff(flight.position_m, axis=0) / flight.dt_s
    mid = 0.5 * (flight.velocity_mps[1:] + flight.velocity_mps[:-1])
    assert np.max(np.abs(fd - mid)) <= cfg.accel_mps2 * flight.dt_s + 1e-6


def test_vehicle_never_exceeds_commanded_speed_or_acceleration_on_a_sharp_mission():
    pts = [(0, 0), (200, 0), (200, 150), (50, 20), (60, -80), (-100, 40), (0, 0)]
    cfg = VehicleConfig(accel_mps2=2.5)
    f = fly(make_mission(pts, speeds=[None, 12, 8, 15, 5, 20, 10]), cfg)
    check_limits(f, cfg)
    assert horizontal(f.velocity_mps).max() > 14.0  # it does reach the fast legs' speed


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(-300, 300), st.floats(-300, 300)), min_size=2, max_size=7),
       st.lists(st.floats(0.5, 30.0), min_size=7, max_size=7), st.floats(1.0, 20.0), st.sampled_from([10.0, 50.0]))
def test_vehicle_limits_hold_for_any_mission(points, speeds, accel, rate):
    cfg = VehicleConfig(accel_mps2=accel, rate_hz=rate)
    f = fly(make_mission(points, speeds=speeds[:len(points)], alt=20.0), cfg)
    check_limits(f, cfg)
    assert np.all(np.isfinite(f.position_m)) and f.position_m[-1, 2] == pytest.approx(0.0, abs=0.05)


def test_hold_time_is_honoured_on_the_waypoint():
    cfg = VehicleConfig()
    f = fly(make_mission([(0, 0), (100, 0), (100, 100)], speeds=[None, 8, 8], holds=[0, 7, 0]), cfg)
    at = np.linalg.norm(f.position_m[:, :2] - [100, 0], axis=1) < 1e-6
    still = at & (horizontal(f.velocity_mps) == 0)
    assert np.sum(still) * f.dt_s == pytest.approx(7.0, abs=2 * f.dt_s)
    idx = np.flatnonzero(still)
    assert np.all(np.diff(idx) == 1)  # one uninterrupted wait


def test_corner_without_hold_is_cut_within_the_acceptance_radius_and_not_stopped_at():
    cfg = VehicleConfig(accel_mps2=2.5, accept_radius_m=2.0)
    f = fly(make_mission([(0, 0), (300, 0), (300, 300)], speeds=[None, 10, 10]), cfg)
    d = np.linalg.norm(f.position_m[:, :2] - [300, 0], axis=1)
    near = np.argmin(d)
    assert 0.1 < d[near] <= 2.0 + 0.01  # cut inside, within WPNAV_RADIUS (the arc middle falls between steps)
    assert horizontal(f.velocity_mps)[near] > 1.0  # no stop


def test_sharper_turns_are_flown_slower():
    cfg = VehicleConfig(accel_mps2=2.5)

    def corner_speed(angle_deg):
        a = math.radians(angle_deg)
        pts = [(0, 0), (300, 0), (300 + 300 * math.cos(a), 300 * math.sin(a))]
        f = fly(make_mission(pts, speeds=[None, 15, 15]), cfg)
        near = np.argmin(np.linalg.norm(f.position_m[:, :2] - [300, 0], axis=1))
        return horizontal(f.velocity_mps)[near]

    speeds = [corner_speed(a) for a in (10, 45, 90, 135)]
    assert all(a > b for a, b in zip(speeds, speeds[1:])), speeds


def test_speed_change_applies_from_the_preceding_waypoint():
    cfg = VehicleConfig(accel_mps2=2.5)
    f = fly(make_mission([(0, 0), (400, 0), (800, 0)], speeds=[None, 6, 14]), cfg)
    x, speed, out = f.position_m[:, 0], horizontal(f.velocity_mps), f.in_phase("mission")
    assert speed[out & (x > 100) & (x < 380)].max() == pytest.approx(6.0)
    assert speed[out & (x > 400) & (x < 700)].max() == pytest.approx(14.0)
    assert speed[f.in_phase("return")].max() == pytest.approx(cfg.default_speed_mps)  # RTL at WPNAV_SPEED


def test_takeoff_and_landing_follow_the_vertical_limits():
    cfg = VehicleConfig()
    f = fly(make_mission([(0, 0), (50, 0)], speeds=[None, 5], alt=40.0, end="land"), cfg)
    climb = f.in_phase("takeoff")
    assert f.velocity_mps[climb, 2].max() == pytest.approx(cfg.climb_speed_mps)
    landing = f.in_phase("landing")
    assert f.velocity_mps[landing, 2].min() == pytest.approx(-cfg.descent_speed_mps)
    low = landing & (f.position_m[:, 2] < cfg.land_alt_low_m - 0.5)
    assert f.velocity_mps[low, 2].min() >= -cfg.land_speed_mps - 1e-9
    assert f.position_m[-1, :2] == pytest.approx([50, 0], abs=1e-6)  # NAV_LAND at 0/0 lands where it is
    # Climb at 2.5 m/s with 1 m/s^2: 40 m take 40/2.5 + 2.5/1 s.
    assert f.mission_start_s == pytest.approx(40 / 2.5 + 2.5, abs=0.05)


def test_mission_clock_matches_the_ideal_timeline_at_every_waypoint(mission):
    f = fly(mission, VehicleConfig(accel_mps2=40.0))
    tl = mission.timeline()
    arrivals = {}
    for t, seq in zip(tl.t_s, tl.item_seq):
        arrivals.setdefault(int(seq), float(t))
    assert f.waypoint_ideal_s == pytest.approx([arrivals[int(s)] for s in f.waypoint_seq], abs=1e-6)
    assert np.nanmax(f.mission_time_s) == pytest.approx(tl.duration_s, abs=f.dt_s)


def test_phases_are_in_order():
    f = fly(make_mission([(0, 0), (100, 0)], speeds=[None, 5]), VehicleConfig())
    assert np.all(np.diff(f.phase) >= 0)
    assert set(np.unique(f.phase)) == set(range(len(PHASES)))
