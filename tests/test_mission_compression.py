"""Plan -> mission compression: the tolerance band, the speeds, the holds and the limits."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink import mavutil

from mavlink_bridge import (MissionLimitError, MissionOptionError, geodetic_to_local, get_profile,
                            plan_to_mission)
from mavlink_bridge.mission import ExportReport
from planner.baselines import feasible_start, hover_tour
from planner.params import load_scenario
from planner.plan import Plan

mavlink = mavutil.mavlink
PAPER = load_scenario()


def plan_of(q: np.ndarray, vmax: float = 40.0, dt: float = 1.0, amax: float | None = None) -> Plan:
    """A Plan over the paper's users and airframe for an arbitrary path q (N+1, 2)."""
    n = len(q) - 1
    sc = dataclasses.replace(PAPER, duration_s=n * dt, slot_s=dt, max_speed_mps=vmax, max_accel_mps2=amax)
    return Plan(sc, "synthetic", np.asarray(q, dtype=float), np.full(n, -1))


def unicycle_path(pieces: list[tuple[int, float, float]], vmax: float, amax: float, dt: float = 1.0) -> np.ndarray:
    """A smooth path: each piece (slots, target speed m/s, turn rate rad/s), speed slewed at <= amax.

    Target speed 0 gives a hover; a steady turn rate gives circles and loops.
    """
    pos, heading, speed = np.zeros(2), 0.3, 0.0
    q = [pos.copy()]
    for slots, target, turn in pieces:
        for _ in range(slots):
            speed += float(np.clip(min(target, vmax) - speed, -amax * dt, amax * dt))
            heading += turn * dt
            pos = pos + speed * dt * np.array([math.cos(heading), math.sin(heading)])
            q.append(pos.copy())
    return np.asarray(q)


def point_to_polyline_m(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (m) of each of `points` (M, 2) to the polyline through `line` (K, 2)."""
    a, b = line[:-1], line[1:]
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    rel = points[:, None, :] - a[None, :, :]
    u = np.clip(np.einsum("mkj,kj->mk", rel, d) / dd, 0.0, 1.0)
    foot = a[None, :, :] + u[..., None] * d[None, :, :]
    dist = np.linalg.norm(points[:, None, :] - foot, axis=-1)
    if len(line) == 1:
        return np.linalg.norm(points - line[0], axis=1)
    return dist.min(axis=1)


def mission_path_m(mission) -> np.ndarray:
    """The mission's flown polyline in local metres: its NAV_WAYPOINTs, from home."""
    return mission.waypoints_local()


def densify(line: np.ndarray, step_m: float = 1.0) -> np.ndarray:
    out = [line[:1]]
    for a, b in zip(line[:-1], line[1:]):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
        out.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    return np.vstack(out)


def assert_in_band(plan: Plan, mission, tol: float) -> None:
    path = mission_path_m(mission)
    q = plan.positions_m
    assert point_to_polyline_m(q, path).max() <= tol + 1e-3
    assert point_to_polyline_m(densify(path), q).max() <= tol + 1e-3


@pytest.fixture(scope="module")
def ht_plan() -> Plan:
    return Plan(PAPER, "pecm-ht", hover_tour(PAPER), np.full(PAPER.n_slots, -1))


@pytest.fixture(scope="module")
def stock_plan() -> Plan:
    s = load_scenario("stock-multicopter")
    return Plan(s, "pecm-ht", feasible_start(s), np.full(s.n_slots, -1))


def _kinds(mission) -> list[int]:
    return [it.command for it in mission.items]


def test_mission_has_home_takeoff_waypoints_and_rtl(ht_plan):
    mission, _ = plan_to_mission(ht_plan)
    items = mission.items
    assert [it.seq for it in items] == list(range(len(items)))
    assert items[0].command == mavlink.MAV_CMD_NAV_WAYPOINT and items[0].frame == mavlink.MAV_FRAME_GLOBAL
    assert items[0].current == 1 and all(it.current == 0 for it in items[1:])
    assert items[1].command == mavlink.MAV_CMD_NAV_TAKEOFF and items[1].z == pytest.approx(PAPER.altitude_m)
    assert items[-1].command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    for it in items[1:-1]:
        if it.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF):
            assert it.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT and it.z == pytest.approx(PAPER.altitude_m)
        else:
            assert it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED
            assert (it.param1, it.param3) == (mavlink.SPEED_TYPE_GROUNDSPEED, -1.0) and it.param2 > 0


def test_land_ends_at_the_last_planned_position(ht_plan):
    mission, _ = plan_to_mission(ht_plan, end="land")
    last = mission.items[-1]
    assert last.command == mavlink.MAV_CMD_NAV_LAND and last.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    e, n = geodetic_to_local(last.x, last.y, mission.home)
    assert np.hypot(e - ht_plan.positions_m[-1][0], n - ht_plan.positions_m[-1][1]) < 0.01


def test_hover_tour_compresses_to_a_waypoint_per_user_with_holds(ht_plan):
    mission, report = plan_to_mission(ht_plan)
    print(f"paper HT plan: {report.items_uncompressed} items uncompressed -> {report.items} "
          f"({report.waypoints} waypoints, {report.speed_changes} speed changes, {report.hold_spans} holds)")
    assert report.items_uncompressed == 1 + 1 + (PAPER.n_slots + 1) + 1
    assert report.items * 10 < report.items_uncompressed
    # One hold above each of the four users, in whole seconds (ArduCopter keeps those).
    holds = [w for w in mission.nav_waypoints if w.param1 > 0]
    assert len(holds) == len(PAPER.users_m) == report.hold_spans
    assert all(h.param1 == int(h.param1) for h in holds)
    held = mission.waypoints_local()[[i for i, w in enumerate(mission.nav_waypoints) if w.param1 > 0]]
    assert point_to_polyline_m(PAPER.users, held).max() < 0.01 or \
        np.all(np.min(np.linalg.norm(held[:, None] - PAPER.users[None], axis=-1), axis=0) < 1.0)
    assert report.max_position_error_m <= 1.0 + 1e-3
    assert report.max_timing_error_s <= report.timing_tolerance_s
    assert report.mission_duration_s == pytest.approx(PAPER.duration_s, abs=1.0)
    assert report.longest_leg_m == pytest.approx(np.hypot(200, 500), rel=1e-3)  # user 2 -> user 3
    assert_in_band(ht_plan, mission, 1.0)


def test_speed_commands_follow_the_waypoint_they_start_from(ht_plan):
    """ArduCopter runs a DO command when the preceding waypoint completes: speed, then the leg's end."""
    mission, _ = plan_to_mission(ht_plan)
    kinds = _kinds(mission)
    for i, k in enumerate(kinds):
        if k == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            assert kinds[i - 1] in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF)
            assert kinds[i + 1] == mavlink.MAV_CMD_NAV_WAYPOINT
    speeds = mission.speeds_mps
    assert all(abs(a - b) > 0.1 for a, b in zip(speeds, speeds[1:]))  # no redundant commands


def test_timeline_reproduces_the_planned_arrival_times(ht_plan):
    mission, report = plan_to_mission(ht_plan)
    timeline = mission.timeline()
    assert timeline.t_s[0] == 0.0
    assert np.all(np.diff(timeline.t_s) >= 0)
    # The mission is above each user for (nearly) the planned hover time.
    for user in PAPER.users:
        t = np.arange(0, PAPER.duration_s, 0.1)
        near = np.linalg.norm(timeline.position_at(t) - user, axis=1) < 1.0
        plan_near = np.linalg.norm(ht_plan.positions_m - user, axis=1) < 1.0
        assert near.sum() * 0.1 == pytest.approx(plan_near.sum() - 1, abs=2.0)


def test_export_refuses_speed_above_arducopter_limit_naming_slot_and_limit(ht_plan):
    with pytest.raises(MissionLimitError) as exc:
        plan_to_mission(ht_plan, profile="arducopter")
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith("slot 0: speed 40.0 m/s exceeds arducopter's WPNAV_SPEED limit 20 m/s")
    assert "--vehicle generic" in msg and "--scenario stock-multicopter" in msg


def test_export_refuses_a_speed_slot_in_the_middle_of_the_plan():
    q = unicycle_path([(20, 10.0, 0.0), (5, 25.0, 0.0), (20, 10.0, 0.0)], vmax=30.0, amax=20.0)
    speeds = np.linalg.norm(np.diff(q, axis=0), axis=1)
    first = int(np.flatnonzero(speeds > 20.0)[0])
    with pytest.raises(MissionLimitError, match=rf"^slot {first}: speed 2\d\.\d m/s exceeds px4's MPC_XY_VEL_MAX limit 20 m/s"):
        plan_to_mission(plan_of(q, vmax=30.0), profile="px4")


def test_export_refuses_acceleration_above_the_profile(ht_plan):
    s = load_scenario("stock-multicopter")
    plan = Plan(s, "pecm-ht", hover_tour(s), np.full(s.n_slots, -1))  # sharp corners
    with pytest.raises(MissionLimitError, match=r"^slot \d+: acceleration \d+\.\d m/s\^2 exceeds arducopter's "
                                                r"WPNAV_ACCEL limit 5 m/s\^2; plan with max_accel_mps2"):
        plan_to_mission(plan, profile="arducopter")


def test_export_refuses_too_many_items_naming_slot_and_limit():
    # A zig-zag: every slot turns by 90 degrees, so nothing merges.
    n = 800
    q = np.zeros((n + 1, 2))
    q[1:, 0] = np.cumsum(np.where(np.arange(n) % 2 == 0, 2.0, 0.0))
    q[1:, 1] = np.cumsum(np.where(np.arange(n) % 2 == 1, 2.0, 0.0))
    with pytest.raises(MissionLimitError) as exc:
        plan_to_mission(plan_of(q, vmax=10.0, amax=None), profile="arducopter", tolerance_m=0.5)
    msg = str(exc.value)
    assert "arducopter's limit of 650 items (including home)" in msg
    slot = int(msg.split(":")[0].removeprefix("slot "))
    assert 600 <= slot <= 650
    assert "raise --tolerance-m (now 0.5 m)" in msg and "--vehicle generic" in msg
    mission, report = plan_to_mission(plan_of(q, vmax=10.0), profile="generic", tolerance_m=0.5)
    assert report.items > 650


def test_stock_scenario_exports_for_arducopter_within_its_limits(stock_plan):
    mission, report = plan_to_mission(stock_plan, profile="arducopter")
    prof = get_profile("arducopter")
    assert report.items <= prof.max_items
    assert all(prof.min_speed_mps <= v <= prof.max_speed_mps for v in mission.speeds_mps)
    assert report.max_position_error_m <= 1.0 + 1e-3
    assert report.max_timing_error_s <= report.timing_tolerance_s
    assert report.items * 5 < report.items_uncompressed
    assert_in_band(stock_plan, mission, 1.0)
    p = report.parameters
    assert p["WPNAV_SPEED"] >= 100 * max(mission.speeds_mps) and 20 <= p["WPNAV_SPEED"] <= 2000
    assert 250 <= p["WPNAV_ACCEL"] <= 500 and p["WPNAV_RADIUS"] == 100
    assert 3000 <= p["ANGLE_MAX"] <= 8000


def test_bad_options_are_refused_naming_the_option(ht_plan):
    with pytest.raises(MissionOptionError, match="--tolerance-m"):
        plan_to_mission(ht_plan, tolerance_m=0.0)
    with pytest.raises(MissionOptionError, match="--end: unknown end action 'hover'"):
        plan_to_mission(ht_plan, end="hover")
    with pytest.raises(MissionOptionError, match="--vehicle: unknown profile 'ardupilot'"):
        plan_to_mission(ht_plan, profile="ardupilot")


def test_report_counts_match_the_mission(ht_plan):
    mission, report = plan_to_mission(ht_plan)
    assert isinstance(report, ExportReport)
    d = report.to_dict()
    assert d["items"] == len(mission.items)
    assert d["waypoints"] == len(mission.nav_waypoints)
    assert d["speed_changes"] == sum(1 for it in mission.items if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED)


# ----------------------------------------------------------------------------------------------
# Properties over random smooth plans: straight runs, circles, loops, stops.

pieces = st.lists(st.tuples(st.integers(1, 40), st.sampled_from([0.0, 0.5, 3.0, 10.0, 25.0, 40.0]) | st.floats(0, 40),
                            st.floats(-0.4, 0.4)), min_size=1, max_size=6)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pieces=pieces, tol=st.sampled_from([0.5, 1.0, 3.0]), amax=st.sampled_from([2.5, 5.0, 40.0]))
def test_compressed_path_stays_in_the_tolerance_band(pieces, tol, amax):
    q = unicycle_path(pieces, vmax=40.0, amax=amax)
    plan = plan_of(q, vmax=40.0)
    mission, report = plan_to_mission(plan, tolerance_m=tol)
    assert_in_band(plan, mission, tol)
    assert report.max_position_error_m <= tol + 1e-3
    # Per leg the bound holds exactly; holds rounded to whole seconds may add up to half of one.
    assert report.max_timing_error_s <= report.timing_tolerance_s + 0.5
    prof = get_profile("generic")
    assert all(prof.min_speed_mps <= v <= 40.0 for v in mission.speeds_mps)
    assert report.items <= report.items_uncompressed + report.speed_changes


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pieces=pieces, tol=st.sampled_from([0.5, 1.0, 2.0]))
def test_arducopter_speeds_stay_in_its_range(pieces, tol):
    q = unicycle_path(pieces, vmax=20.0, amax=2.5)
    plan = plan_of(q, vmax=20.0, amax=2.5)
    accels = np.linalg.norm(plan.accelerations_mps2, axis=1)
    limit = get_profile("arducopter").max_accel_mps2
    # The final stop of a fast plan (a[N-1] = -v[N-1] / dt) can break the limit; a plan exactly at
    # it (to rounding) passes: the exporter allows the same 1e-9 the plan constraints do.
    if accels.max() > limit * (1 + 1e-9) + 1e-9:
        with pytest.raises(MissionLimitError, match="WPNAV_ACCEL"):
            plan_to_mission(plan, profile="arducopter", tolerance_m=tol)
        return
    mission, report = plan_to_mission(plan, profile="arducopter", tolerance_m=tol)
    prof = get_profile("arducopter")
    assert all(prof.min_speed_mps <= v <= prof.max_speed_mps for v in mission.speeds_mps)
    assert all(w.param1 == int(w.param1) for w in mission.nav_waypoints)
    assert_in_band(plan, mission, tol)
