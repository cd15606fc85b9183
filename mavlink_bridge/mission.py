"""Plan slots -> a MAVLink waypoint mission with speed commands and holds.

Units: metres, seconds, m/s; latitude/longitude in degrees; mission altitudes in metres above
home (MAV_FRAME_GLOBAL_RELATIVE_ALT), the home altitude in metres AMSL.

A mission is home (seq 0), MAV_CMD_NAV_TAKEOFF to the plan's altitude H, the path as
MAV_CMD_NAV_WAYPOINTs at H, MAV_CMD_DO_CHANGE_SPEED (ground speed) wherever the commanded speed
changes, hovering spans as a waypoint with a hold time, and MAV_CMD_NAV_RETURN_TO_LAUNCH (or
MAV_CMD_NAV_LAND, at the last planned position) at the end. The planned timeline starts
(t = 0) on reaching the first waypoint after the take-off: the plan's q[0], or the centre of
the hover the plan begins with. Home is the geodetic point of the plan's local origin.

Compression (plan_to_mission): consecutive slots merge into one straight leg flown at one speed
while

- every planned position q[k] of the merged slots lies within `tolerance_m` of the leg, so the
  mission path and the plan's path stay within `tolerance_m` of each other (both ways: the leg
  is the chord of a run of points that all lie in its tolerance tube); and
- flying the leg at its single speed passes each planned position's foot on the leg within
  `timing_tolerance_s` of the planned time, default max(1 s, slot_s): no planned point is
  passed more than a slot, and at least a second, early or late.

A hovering span is a run of slots lasting >= 1 s whose positions all stay within `tolerance_m`
of their mean: it becomes one waypoint there with a hold time (param1). Each leg's speed is
chosen so the vehicle reaches the leg's end at the planned time from wherever the mission clock
is, so the rounding of holds (ArduCopter keeps whole seconds) and of speeds (0.01 m/s) does not
accumulate. A DO_CHANGE_SPEED is emitted only when the speed needed differs from the one in
force by more than max(0.1 m/s, 2 %) or keeping it would miss the leg's planned arrival by more
than a quarter of the timing tolerance. ArduCopter runs a DO command when the preceding
waypoint completes, so the speed command of a leg sits right after the waypoint the leg starts
from. ArduCopter ignores speeds <= 0; legs slower than the profile's minimum speed are flown at
it and end with a hold for the time left. No command exceeds the plan's max_speed_mps or the
profile's limit, even to catch up: a late vehicle stays late until the next hold.

The errors the export achieves are measured, not assumed: the mission is turned back into a
timed path (Mission.timeline: straight legs at the commanded speeds, holds as waits, speed
changes instantaneous) and compared with every planned position. An autopilot adds what this
ideal path leaves out: acceleration to each new speed, and corners rounded at waypoints without
a hold (ArduCopter's S-curves), both bounded by its acceleration limit.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavlink_bridge.enums import mavlink
from mavlink_bridge.errors import MissionFileError, MissionLimitError, MissionOptionError
from mavlink_bridge.geodesy import DEFAULT_HOME, Home, check_home, geodetic_to_local, local_to_geodetic
from mavlink_bridge.profiles import (DEFAULT_VEHICLE, VehicleProfile, get_profile, required_tilt_deg,
                                     vehicle_parameters)
from planner.plan import Plan
from planner.power import thrust_to_weight


#: Frames: nav items are relative to home's altitude, DO commands have no position, home is AMSL.
NAV_FRAME = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
COMMAND_FRAME = mavlink.MAV_FRAME_MISSION
HOME_FRAME = mavlink.MAV_FRAME_GLOBAL

END_ACTIONS = {"rtl": mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, "land": mavlink.MAV_CMD_NAV_LAND}
#: The commands of the path: straight-line and spline waypoints.
PATH_COMMANDS = (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT)

#: Shortest stay within tolerance that becomes a hold, s.
MIN_HOVER_S = 1.0
#: Largest spread (m) of the points of a hover: a hover is the vehicle staying put, so its radius
#: does not grow with the path tolerance (with it, at 10 m/s and a 5 m tolerance, any two slots
#: would count as a hover and become a 1 s hold).
HOVER_RADIUS_M = 1.0
#: Resolution of commanded speeds, m/s.
SPEED_RESOLUTION_MPS = 0.01
#: Decimal places kept for latitude/longitude (1e-9 deg is 0.1 mm) and altitude (mm), so a
#: mission written to text and read back is the same mission, bit for bit.
LATLON_DECIMALS = 9
ALT_DECIMALS = 3


def speed_change_threshold_mps(speed_mps: float) -> float:
    """Smallest change of commanded speed worth a DO_CHANGE_SPEED item, m/s: max(0.1 m/s, 2 %)."""
    return max(0.1, 0.02 * abs(speed_mps))


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item (MISSION_ITEM fields). x, y: latitude, longitude (deg); z: altitude (m)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0

    @property
    def params(self) -> tuple[float, float, float, float, float, float, float]:
        """param1..param4, x, y, z: the seven parameters of a MAV_CMD."""
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)


@dataclass(frozen=True)
class MissionTimeline:
    """The ideal timed path of a mission: position (east, north, m) is linear in time between breakpoints.

    t_s: (K,) non-decreasing times, s, from reaching the first waypoint; positions_m: (K, 2);
    item_seq: (K,) the seq of the waypoint each breakpoint belongs to (arrival, or end of its hold).
    """

    t_s: np.ndarray
    positions_m: np.ndarray
    item_seq: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def position_at(self, t_s) -> np.ndarray:
        """Positions (..., 2) in m at times `t_s` (s); held at the ends outside the timeline."""
        t = np.asarray(t_s, dtype=float)
        return np.stack([np.interp(t, self.t_s, self.positions_m[:, 0]),
                         np.interp(t, self.t_s, self.positions_m[:, 1])], axis=-1)


@dataclass(frozen=True)
class Mission:
    """A mission: its home and its items, items[0] being home (seq 0, MAV_FRAME_GLOBAL, AMSL)."""

    home: Home
    items: tuple[MissionItem, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "items", tuple(self.items))

    @property
    def nav_waypoints(self) -> tuple[MissionItem, ...]:
        """The path's waypoints after home (MAV_CMD_NAV_WAYPOINT and NAV_SPLINE_WAYPOINT), in order."""
        return tuple(it for it in self.items[1:] if it.command in PATH_COMMANDS)

    @property
    def speeds_mps(self) -> tuple[float, ...]:
        """The speeds commanded by MAV_CMD_DO_CHANGE_SPEED items, in order, m/s."""
        return tuple(it.param2 for it in self.items if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED)

    @property
    def cruise_speed_mps(self) -> float:
        """The first commanded speed (what a ground station should assume before any change), m/s; 5 if none."""
        speeds = [s for s in self.speeds_mps if s > 0]
        return speeds[0] if speeds else 5.0

    def waypoints_local(self) -> np.ndarray:
        """East/north (m) from home of the NAV_WAYPOINT items, shape (M, 2)."""
        wps = self.nav_waypoints
        e, n = geodetic_to_local([w.x for w in wps], [w.y for w in wps], self.home)
        return np.stack([np.atleast_1d(e), np.atleast_1d(n)], axis=-1).reshape(-1, 2)

    def timeline(self, default_speed_mps: float | None = None) -> MissionTimeline:
        """The ideal timed path from the first NAV_WAYPOINT to the last (see MissionTimeline).

        Legs are flown at the speed of the last DO_CHANGE_SPEED with a positive speed
        (`default_speed_mps` before any), holds wait param1 seconds; the vehicle's own
        acceleration and corner rounding are not modelled.
        """
        speed = default_speed_mps
        t, pts, seqs = [], [], []
        pos = None
        local = iter(self.waypoints_local())  # one vectorised conversion, in NAV_WAYPOINT order
        for it in self.items[1:]:
            if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
                speed = it.param2
            elif it.command in PATH_COMMANDS:  # a spline's ideal path is its chord
                p = next(local)
                if pos is None:
                    clock = 0.0
                else:
                    if speed is None:
                        raise MissionFileError(f"item {it.seq}: a waypoint leg before any DO_CHANGE_SPEED "
                                               "and no default speed given")
                    clock = t[-1] + float(np.linalg.norm(p - pos)) / speed
                t.append(clock)
                pts.append(p)
                seqs.append(it.seq)
                if it.param1 > 0:
                    t.append(clock + it.param1)
                    pts.append(p)
                    seqs.append(it.seq)
                pos = p
            elif it.command in END_ACTIONS.values():
                break
        if not t:
            raise MissionFileError("mission: no NAV_WAYPOINT items")
        return MissionTimeline(np.asarray(t), np.asarray(pts).reshape(-1, 2), np.asarray(seqs, dtype=int))


@dataclass(frozen=True)
class ExportReport:
    """What the export did and the errors it achieved (measured on Mission.timeline against the plan).

    items_uncompressed: home + take-off + one waypoint per plan position q[0..N] + end, the
    mission without compression. Errors, over every planned position q[k] at its time t_k:
    max_position_error_m: distance from q[k] to the mission path flown within
    2 timing_tolerance_s + slot_s of t_k; max_timing_error_s: how far from t_k the mission
    comes within tolerance_m of q[k] (within its nearest distance, if larger);
    max_tracking_error_m: |mission position at t_k - q[k]|, at equal times (speed errors and
    fractional hover ends make it larger: at 40 m/s, 0.5 s is 20 m).
    """

    vehicle: str
    tolerance_m: float
    timing_tolerance_s: float
    slots: int
    items_uncompressed: int
    items: int
    waypoints: int
    speed_changes: int
    hold_spans: int
    hold_time_s: float
    longest_leg_m: float
    min_speed_mps: float
    max_speed_mps: float
    max_position_error_m: float
    max_timing_error_s: float
    max_tracking_error_m: float
    plan_duration_s: float
    mission_duration_s: float
    parameters: dict[str, float] = field(default_factory=dict)
    files: tuple[str, ...] = ()
    encoding: str = "chords"  # how the path is encoded: chords, straddled chords or splines
    #: The flight a model of the autopilot predicts for this mission (empty without one), see
    #: mavlink_bridge.flight: path_phase_s, plan_s, deviation_m, ee_flown_bits_per_joule, ...
    prediction: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["files"] = list(self.files)
        return d


# ----------------------------------------------------------------------------------------------
# Compression of the plan's slots into nodes (waypoints) and legs, in local metres.


@dataclass
class _Node:
    """A waypoint of the compressed path: reached at plan index `arrive`, left at `depart`."""

    arrive: int
    depart: int
    position: np.ndarray

    @property
    def is_hover(self) -> bool:
        return self.depart > self.arrive


def _hover_spans(q: np.ndarray, dt: float, tolerance_m: float) -> list[_Node]:
    """Maximal runs q[i..j] lasting >= MIN_HOVER_S whose points stay within min(tolerance, HOVER_RADIUS_M) of their mean."""
    tolerance_m = min(tolerance_m, HOVER_RADIUS_M)
    n = len(q)
    spans, i = [], 0
    while i < n - 1:
        j, total = i, q[i].copy()
        while j + 1 < n:
            total_next = total + q[j + 1]
            centre = total_next / (j + 2 - i)
            if np.max(np.linalg.norm(q[i:j + 2] - centre, axis=1)) > tolerance_m:
                break
            j, total = j + 1, total_next
        if (j - i) * dt >= MIN_HOVER_S - 1e-9:
            spans.append(_Node(i, j, total / (j + 1 - i)))
            i = j + 1
        else:
            i += 1
    return spans


def project_on_segments(points: np.ndarray, a: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The foot of each point on the segment a + [0, 1] d (arrays (..., 2), broadcast): its
    fraction u along the segment and the point's distance from it, m. A zero-length segment is
    its start (u = 0)."""
    rel = points - a
    u = np.clip(np.sum(rel * d, axis=-1) / np.maximum(np.sum(d * d, axis=-1), 1e-18), 0.0, 1.0)
    off = rel - u[..., None] * d
    return u, np.hypot(off[..., 0], off[..., 1])


def _leg_fits(q: np.ndarray, dt: float, i: int, m: int, start: np.ndarray, end: np.ndarray,
              tolerance_m: float, timing_s: float) -> bool:
    """Whether q[i..m] all lie within tolerance of the leg start->end and its speed keeps their times."""
    u, dist = project_on_segments(q[i:m + 1], start, end - start)
    if np.any(dist > tolerance_m):
        return False
    # At one speed the leg passes the foot of q[k] at fraction u of its duration.
    planned = np.arange(m - i + 1) * dt
    return bool(np.all(np.abs(u * (m - i) * dt - planned) <= timing_s))


def _compress(q: np.ndarray, dt: float, tolerance_m: float, timing_s: float) -> list[_Node]:
    """The nodes of the compressed path, in order: q[0]'s node first, q[N]'s last."""
    n_last = len(q) - 1
    hovers = _hover_spans(q, dt, tolerance_m)
    anchors = list(hovers)
    if not anchors or anchors[0].arrive != 0:
        anchors.insert(0, _Node(0, 0, q[0].copy()))
    if anchors[-1].depart != n_last:
        anchors.append(_Node(n_last, n_last, q[n_last].copy()))
    nodes = [anchors[0]]
    for a, b in zip(anchors, anchors[1:]):
        cur, start = a.depart, a.position  # hovers never touch, so b.arrive > a.depart
        while True:
            m = cur + 1  # a single slot always fits: its ends are within tolerance of the leg's
            while m < b.arrive:
                end = b.position if m + 1 == b.arrive else q[m + 1]
                if not _leg_fits(q, dt, cur, m + 1, start, end, tolerance_m, timing_s):
                    break
                m += 1
            if m == b.arrive:
                nodes.append(b)
                break
            nodes.append(_Node(m, m, q[m].copy()))
            cur, start = m, q[m]
    return nodes


def _straddle(nodes: list[_Node], q: np.ndarray, rounds: int = 3) -> list[_Node]:
    """The nodes moved so that the polygon straddles the planned curve: the smallest largest distance
    of any planned point from the polygon, the polygon's breakpoints kept.

    A chord between two planned points on a curve lies inside it by up to the tolerance (its
    sagitta); letting the corners move outward halves that error on a steady curve. For fixed feet
    (each planned point q[k] against the point (1 - u_k) V_a + u_k V_b of its leg, u_k its
    projection) the largest distance is convex in the corners V: a second-order cone programme
    (Clarabel), solved again after the feet are projected anew, `rounds` times. The first and the
    last node and hovers stay where they are.
    """
    import clarabel
    import scipy.sparse as sp

    free = [j for j in range(1, len(nodes) - 1) if not nodes[j].is_hover]
    if not free:
        return nodes
    col = {j: 2 * i for i, j in enumerate(free)}  # V_j at columns col[j], col[j] + 1; t last
    nv = 2 * len(free) + 1
    V = np.array([n.position for n in nodes], dtype=float)
    for _ in range(rounds):
        rows, cols, vals, b = [], [], [], []
        row = 0
        for j in range(len(nodes) - 1):
            a, c = nodes[j], nodes[j + 1]
            pts = q[a.depart:c.arrive + 1]
            d = V[j + 1] - V[j]
            l2 = float(d @ d)
            u = np.clip((pts - V[j]) @ d / l2, 0.0, 1.0) if l2 > 1e-12 else np.zeros(len(pts))
            for k, (pt, uk) in enumerate(zip(pts, u)):
                # s = [t; q - (1-u) V_j - u V_{j+1}] in SOC(3), s = b - A x.
                rows.append(row)
                cols.append(nv - 1)
                vals.append(-1.0)
                rhs = pt.copy()
                for node_j, w in ((j, 1.0 - uk), (j + 1, uk)):
                    if node_j in col and w != 0.0:
                        for axis in (0, 1):
                            rows.append(row + 1 + axis)
                            cols.append(col[node_j] + axis)
                            vals.append(w)
                    else:
                        rhs = rhs - w * V[node_j]
                b.extend([0.0, rhs[0], rhs[1]])
                row += 3
        A = sp.csc_matrix((vals, (rows, cols)), shape=(row, nv))
        c_obj = np.zeros(nv)
        c_obj[-1] = 1.0
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        sol = clarabel.DefaultSolver(sp.csc_matrix((nv, nv)), c_obj, A, np.array(b),
                                     [clarabel.SecondOrderConeT(3)] * (row // 3), settings).solve()
        if str(sol.status) not in ("Solved", "AlmostSolved"):
            return nodes  # keep the chords: never worse than the compression's own bound
        x = np.asarray(sol.x)
        for j in free:
            V[j] = x[col[j]:col[j] + 2]
    return [n if j not in col else _Node(n.arrive, n.depart, V[j].copy()) for j, n in enumerate(nodes)]


# ----------------------------------------------------------------------------------------------
# Plan -> mission.


def _round_step(x: float, step: float) -> float:
    """x rounded half up to a multiple of step, tidied to 2 decimals."""
    return round(math.floor(x / step + 0.5) * step, 2)


@dataclass
class _Step:
    """A waypoint of the mission: the speed commanded for the leg to it (None: unchanged), its hold."""

    node: _Node
    speed_mps: float | None
    hold_s: float


def _schedule(nodes: list[_Node], dt: float, prof: VehicleProfile, timing_s: float,
              top_mps: float) -> tuple[list[_Step], list[float]]:
    """Speeds and holds that fly `nodes` on the plan's clock; also the legs' lengths (m).

    Each leg's speed is the one that reaches its end at the planned time from the mission's
    own clock (which rounded holds and speeds move), kept from the previous leg when close
    enough; legs shorter than the profile's min_leg_m become hold time at the waypoint before.
    """
    def hold_for(wait_s: float) -> float:
        return max(0.0, _round_step(wait_s, prof.hold_step_s))

    first = nodes[0]
    clock = hold_for(first.depart * dt) if first.is_hover else 0.0
    steps = [_Step(first, None, clock)]
    pos, speed, legs = first.position, None, []
    for node in nodes[1:]:
        length = float(np.linalg.norm(node.position - pos))
        arrive_t, depart_t = node.arrive * dt, node.depart * dt
        if length < prof.min_leg_m:
            extra = hold_for(depart_t - clock)
            steps[-1].hold_s = round(steps[-1].hold_s + extra, 2)
            clock += extra
            continue
        left = arrive_t - clock
        needed = length / left if left > 1e-9 else math.inf
        keep = (speed is not None and abs(needed - speed) <= speed_change_threshold_mps(needed)
                and abs(clock + length / speed - arrive_t) <= 0.25 * timing_s)
        command = None
        if not keep:
            new = round(min(max(round(needed, 2), prof.min_speed_mps), top_mps), 2)
            if new != speed:
                command = speed = new
        clock += length / speed
        legs.append(length)
        hold = hold_for(depart_t - clock) if (node.is_hover or clock < arrive_t) else 0.0
        steps.append(_Step(node, command, hold))
        clock += hold
        pos = node.position
    return steps, legs


def leg_speeds(mission: Mission, default_mps: float) -> np.ndarray:
    """The speed in force on the leg to each path waypoint (the first has none: NaN), m/s."""
    out, speed = [], default_mps
    for it in mission.items[1:]:
        if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0 and int(it.param1) in (0, 1):
            speed = float(it.param2)
        elif it.command in PATH_COMMANDS:
            out.append(speed if out else math.nan)
    return np.asarray(out, dtype=float)


def respeed(mission: Mission, speeds_mps: np.ndarray) -> Mission:
    """The mission with its ground-speed commands rewritten: speeds_mps[i] on the leg to path waypoint i.

    Each command sits right after the waypoint its leg starts from (where ArduCopter runs it) and
    only where the speed in force changes by more than speed_change_threshold_mps; other items are
    kept in order. Speeds are rounded to SPEED_RESOLUTION_MPS.
    """
    speeds = np.asarray(speeds_mps, dtype=float)
    items: list[MissionItem] = []
    current = None
    k = 0
    for it in mission.items:
        if it.seq > 0 and it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and int(it.param1) in (0, 1):
            continue  # the ground-speed commands are written anew
        if it.seq > 0 and it.command in PATH_COMMANDS:
            if k > 0 and math.isfinite(speeds[k]):
                v = round(float(speeds[k]) / SPEED_RESOLUTION_MPS) * SPEED_RESOLUTION_MPS
                if current is None or abs(v - current) > speed_change_threshold_mps(v):
                    items.append(MissionItem(len(items), COMMAND_FRAME, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                                             param1=float(mavlink.SPEED_TYPE_GROUNDSPEED), param2=round(v, 2),
                                             param3=-1.0))
                    current = v
            k += 1
        items.append(dataclasses.replace(it, seq=len(items)))
    return Mission(mission.home, tuple(items))


def check_plan_limits(plan: Plan, profile: VehicleProfile, cap_mps: float | None = None) -> None:
    """Refuse a plan whose slot speeds or accelerations exceed the profile's limits (MissionLimitError).

    cap_mps: the speed limit, default the profile's, else the plan's max_speed_mps.
    """
    if cap_mps is None:
        cap_mps = profile.max_speed_mps if profile.max_speed_mps is not None else plan.scenario.max_speed_mps
    speeds = np.linalg.norm(plan.velocities_mps, axis=1)
    over = np.flatnonzero(speeds > cap_mps * (1 + 1e-9) + 1e-9)
    if over.size:
        n = int(over[0])
        what = (f"{profile.name}'s {profile.speed_limit_name} limit {cap_mps:g} m/s" if profile.max_speed_mps
                else f"the scenario's max_speed_mps {cap_mps:g} m/s")
        raise MissionLimitError(f"slot {n}: speed {speeds[n]:.1f} m/s exceeds {what}; {profile.advice}")
    if profile.max_accel_mps2 is not None:
        accels = np.linalg.norm(plan.accelerations_mps2, axis=1)
        over = np.flatnonzero(accels > profile.max_accel_mps2 * (1 + 1e-9) + 1e-9)
        if over.size:
            n = int(over[0])
            raise MissionLimitError(
                f"slot {n}: acceleration {accels[n]:.1f} m/s^2 exceeds {profile.name}'s {profile.accel_limit_name} "
                f"limit {profile.max_accel_mps2:g} m/s^2; plan with max_accel_mps2 <= {profile.max_accel_mps2:g} "
                f"(--scenario stock-multicopter sets 2.5) or use --vehicle generic")


def plan_to_mission(plan: Plan, home: Home | None = None, tolerance_m: float = 1.0,
                    profile: str | VehicleProfile = DEFAULT_VEHICLE, end: str = "rtl",
                    timing_tolerance_s: float | None = None, straddle: bool = False,
                    splines: bool = False) -> tuple[Mission, ExportReport]:
    """The mission that flies `plan` from `home`, and a report of its size and achieved errors.

    home: the geodetic point of the plan's local origin (DEFAULT_HOME, ArduPilot SITL's CMAC,
    when None). tolerance_m: the position bound of the compression, m. profile: a
    VehicleProfile or its name (``generic``, ``arducopter``, ``px4``). end: ``rtl`` or ``land``.
    timing_tolerance_s: the timing bound of the compression, s, default max(1 s, slot_s).
    straddle: move the corners so the polygon straddles the planned curve (`_straddle`: about
    half the chords' error), instead of chords through planned points. splines: path waypoints as MAV_CMD_NAV_SPLINE_WAYPOINT
    (the first, the last and hovers stay NAV_WAYPOINT).

    Raises MissionLimitError naming the slot, the limit and what to do when a slot's speed or
    acceleration, or the number of items, exceeds the profile's limits; MissionOptionError for
    bad options.
    """
    prof = get_profile(profile) if isinstance(profile, str) else profile
    home = check_home(DEFAULT_HOME if home is None else home)
    if not (isinstance(tolerance_m, (int, float)) and math.isfinite(tolerance_m) and tolerance_m > 0):
        raise MissionOptionError(f"--tolerance-m: must be a positive number of metres, got {tolerance_m!r}")
    if end not in END_ACTIONS:
        raise MissionOptionError(f"--end: unknown end action {end!r} (known: {', '.join(END_ACTIONS)})")
    sc = plan.scenario
    dt = plan.dt_s
    timing_s = max(1.0, dt) if timing_tolerance_s is None else float(timing_tolerance_s)
    if not (math.isfinite(timing_s) and timing_s > 0):
        raise MissionOptionError(f"timing_tolerance_s: must be a positive number of seconds, got {timing_tolerance_s!r}")
    cap = prof.max_speed_mps if prof.max_speed_mps is not None else sc.max_speed_mps
    check_plan_limits(plan, prof, cap)
    # Catching up after a rounded hold never commands more than the plan's own Vmax either.
    top = math.floor(min(cap, sc.max_speed_mps) / SPEED_RESOLUTION_MPS + 1e-9) * SPEED_RESOLUTION_MPS

    q = np.asarray(plan.positions_m, dtype=float)
    n_slots = len(q) - 1
    nodes = _compress(q, dt, tolerance_m, timing_s)
    if straddle:
        nodes = _straddle(nodes, q)
    alt = round(float(sc.altitude_m), ALT_DECIMALS)

    points = np.array([node.position for node in nodes])
    lats, lons = local_to_geodetic(points[:, 0], points[:, 1], home)  # one vectorised call
    latlon = {id(node): (round(float(a), LATLON_DECIMALS), round(float(b), LATLON_DECIMALS))
              for node, a, b in zip(nodes, lats, lons)}

    items: list[MissionItem] = []
    slot_of: list[int] = []  # the plan slot each item belongs to, for limit messages

    def add(slot: int, **fields: Any) -> None:
        items.append(MissionItem(seq=len(items), **fields))
        slot_of.append(slot)

    add(0, frame=HOME_FRAME, command=mavlink.MAV_CMD_NAV_WAYPOINT, current=1,
        x=round(home.lat_deg, LATLON_DECIMALS), y=round(home.lon_deg, LATLON_DECIMALS), z=round(home.alt_m, ALT_DECIMALS))
    add(0, frame=NAV_FRAME, command=mavlink.MAV_CMD_NAV_TAKEOFF, param4=prof.waypoint_yaw_deg,
        x=round(home.lat_deg, LATLON_DECIMALS), y=round(home.lon_deg, LATLON_DECIMALS), z=alt)

    steps, legs = _schedule(nodes, dt, prof, timing_s, top)
    for step in steps:
        if step.speed_mps is not None:
            add(step.node.arrive, frame=COMMAND_FRAME, command=mavlink.MAV_CMD_DO_CHANGE_SPEED,
                param1=float(mavlink.SPEED_TYPE_GROUNDSPEED), param2=step.speed_mps, param3=-1.0)
        lat, lon = latlon[id(step.node)]
        spline = splines and step is not steps[0] and step is not steps[-1] and step.hold_s == 0
        add(step.node.arrive, frame=NAV_FRAME,
            command=mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT if spline else mavlink.MAV_CMD_NAV_WAYPOINT,
            param1=step.hold_s, param4=prof.waypoint_yaw_deg, x=lat, y=lon, z=alt)
    last_lat, last_lon = latlon[id(steps[-1].node)]
    if end == "land":
        add(n_slots, frame=NAV_FRAME, command=END_ACTIONS[end], x=last_lat, y=last_lon, z=0.0)
    else:
        add(n_slots, frame=COMMAND_FRAME, command=END_ACTIONS[end])

    if len(items) > prof.max_items:
        raise MissionLimitError(
            f"slot {slot_of[prof.max_items]}: the mission reaches {prof.name}'s limit of {prof.max_items} items "
            f"(including home) there and needs {len(items)}; raise --tolerance-m (now {tolerance_m:g} m)"
            + ("" if prof.name == "generic" else " or use --vehicle generic"))

    mission = Mission(home, tuple(items))
    report = _measure(plan, mission, prof, tolerance_m, timing_s, legs, n_slots)
    encoding = "splines" if splines else ("straddled chords" if straddle else "chords")
    return mission, dataclasses.replace(report, encoding=encoding)


# ----------------------------------------------------------------------------------------------
# Measuring what the mission achieves.


def _window_pieces(timeline: MissionTimeline, t0: float, t1: float):
    """The timeline's straight pieces clipped to [t0, t1]: start/end times and positions."""
    ts = timeline.t_s
    first = max(int(np.searchsorted(ts, t0, side="left")) - 1, 0)
    last = min(int(np.searchsorted(ts, t1, side="right")), len(ts) - 1)
    if len(ts) == 1 or ts[-1] < t0 or ts[0] > t1:  # the window lies past an end: that end, as a point
        k = 0 if t1 < ts[0] else len(ts) - 1
        lo = hi = np.array([ts[k]])
    else:
        a_t, b_t = ts[first:last], ts[first + 1:last + 1]
        use = (b_t >= t0) & (a_t <= t1)
        lo, hi = np.maximum(a_t[use], t0), np.minimum(b_t[use], t1)
    return lo, hi, timeline.position_at(lo), timeline.position_at(hi)


def _point_errors(timeline: MissionTimeline, point: np.ndarray, t_plan: float, window_s: float,
                  radius_m: float) -> tuple[float, float]:
    """Distance from `point` to the mission path within `window_s` of `t_plan`, and the timing error.

    The timing error is how far from `t_plan` the mission comes within `radius_m` of `point`
    (or within its nearest distance, if that is larger): the first time it enters, or the last
    time it leaves, that ball, whichever is nearer.
    """
    lo, hi, pa, pb = _window_pieces(timeline, t_plan - window_s, t_plan + window_s)
    d = pb - pa
    rel = pa - point
    aa = np.einsum("ij,ij->i", d, d)
    moving = aa > 1e-18
    safe = np.where(moving, aa, 1.0)
    u = np.clip(np.where(moving, -np.einsum("ij,ij->i", rel, d) / safe, 0.0), 0.0, 1.0)
    dist = np.linalg.norm(rel + u[:, None] * d, axis=1)
    nearest = float(dist.min())
    r = max(radius_m, nearest + 1e-3)
    # Times where |pa + u d - point| <= r on each piece: a quadratic inequality in u.
    bb = 2.0 * np.einsum("ij,ij->i", d, rel)
    cc = np.einsum("ij,ij->i", rel, rel) - r * r
    disc = np.sqrt(np.maximum(bb * bb - 4.0 * aa * cc, 0.0))
    u1 = np.where(moving, np.clip((-bb - disc) / (2.0 * safe), 0.0, 1.0), 0.0)
    u2 = np.where(moving, np.clip((-bb + disc) / (2.0 * safe), 0.0, 1.0), 1.0)
    inside = np.where(moving, (bb * bb - 4.0 * aa * cc >= 0) & (u1 <= u2), cc <= 0) | (dist <= r)
    t_in, t_out = lo + u1 * (hi - lo), lo + u2 * (hi - lo)
    late = np.maximum(np.maximum(t_in - t_plan, t_plan - t_out), 0.0)
    return nearest, float(np.min(late[inside]))


def _measure(plan: Plan, mission: Mission, prof: VehicleProfile, tolerance_m: float, timing_s: float,
             legs: list[float], n_slots: int) -> ExportReport:
    q = np.asarray(plan.positions_m, dtype=float)
    dt = plan.dt_s
    timeline = mission.timeline()
    t_plan = np.arange(len(q)) * dt
    window = 2.0 * timing_s + dt
    pos_err = tim_err = 0.0
    for k in range(len(q)):
        dist, late = _point_errors(timeline, q[k], t_plan[k], window, tolerance_m)
        pos_err = max(pos_err, dist)
        tim_err = max(tim_err, late)
    track = float(np.max(np.linalg.norm(timeline.position_at(t_plan) - q, axis=1)))
    speeds = [s for s in mission.speeds_mps]
    holds = [it.param1 for it in mission.nav_waypoints if it.param1 > 0]
    kappa = thrust_to_weight(plan.scenario.airframe, plan.velocities_mps, plan.accelerations_mps2)
    params = vehicle_parameters(prof, max(speeds, default=0.0),
                                float(np.max(np.linalg.norm(plan.accelerations_mps2, axis=1), initial=0.0)),
                                required_tilt_deg(kappa), tolerance_m)
    return ExportReport(
        vehicle=prof.name, tolerance_m=float(tolerance_m), timing_tolerance_s=float(timing_s), slots=n_slots,
        items_uncompressed=1 + 1 + (n_slots + 1) + 1, items=len(mission.items),
        waypoints=len(mission.nav_waypoints), speed_changes=len(speeds), hold_spans=len(holds),
        hold_time_s=float(sum(holds)), longest_leg_m=float(max(legs, default=0.0)),
        min_speed_mps=float(min(speeds, default=0.0)), max_speed_mps=float(max(speeds, default=0.0)),
        max_position_error_m=pos_err, max_timing_error_s=tim_err, max_tracking_error_m=track,
        plan_duration_s=float(n_slots * dt), mission_duration_s=timeline.duration_s, parameters=params)
