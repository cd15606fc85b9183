"""A kinematic multicopter that flies a MAVLink mission the way ArduCopter's waypoint controller does.

Units: metres, seconds, m/s, m/s^2. Positions are local east/north/up (ENU) from home, up being
the height above home (the mission's MAV_FRAME_GLOBAL_RELATIVE_ALT). Wind-free.

What the vehicle does, item by item (defaults are ArduCopter 4.x parameters, see VehicleConfig):

- NAV_TAKEOFF: climbs vertically over its position to the item's altitude at `climb_speed_mps`
  (WPNAV_SPEED_UP), vertical acceleration `accel_z_mps2` (WPNAV_ACCEL_Z). A mission without a
  take-off climbs to its first waypoint's altitude the same way.
- NAV_WAYPOINT: flies straight legs at the ground speed in force, horizontal acceleration at most
  `accel_mps2` (WPNAV_ACCEL). Legs before any DO_CHANGE_SPEED fly at `default_speed_mps`
  (WPNAV_SPEED). A hold time (param1, s) stops the vehicle on the waypoint for that long. A
  waypoint without a hold is not stopped at: the corner is cut by a circular arc tangent to both
  legs, which passes within `accept_radius_m` (WPNAV_RADIUS) of the waypoint and uses at most
  half of either leg; the vehicle slows before the arc to v = sqrt(f a_max r) (f =
  `corner_lateral_share`), so the sharper the turn (the smaller r) the slower the corner. The
  waypoint counts as reached in the middle of its arc. Lat/lon 0/0 means "here" (ArduPilot).
- DO_CHANGE_SPEED: its speed (param2, ground or air speed alike without wind) applies from the
  completion of the preceding waypoint, i.e. to the leg after it; speeds <= 0 are ignored. The
  vehicle knows the mission ahead (as ArduCopter's S-curve planner does), so it slows down
  before a leg with a lower speed and accelerates after a waypoint to a higher one: it never
  exceeds the speed of the leg it is on.
- NAV_RETURN_TO_LAUNCH: climbs to `rtl_alt_m` (RTL_ALT) if lower, flies home at
  `rtl_speed_mps` (RTL_SPEED; WPNAV_SPEED when None), loiters `rtl_loiter_s` (RTL_LOIT_TIME),
  then lands. NAV_LAND: flies to the item's position (here when 0/0), then lands. Landing
  descends at `descent_speed_mps` (LAND_SPEED_HIGH / WPNAV_SPEED_DN) down to `land_alt_low_m`
  (LAND_ALT_LOW), then at `land_speed_mps` (LAND_SPEED). A mission with neither ends hovering at
  its last waypoint.
- Other DO commands are ignored (listed in Flight.ignored_items); other NAV commands are refused.

How: the mission becomes phases (vertical moves, horizontal paths of lines and arcs between
stops, waits). Each moving phase gets a time-optimal speed profile on a fine grid of its arc
length s: v(s) at most the cap of every point (the leg's speed, the corner speed), v^2 linear in
s between grid nodes (constant tangential acceleration), tangential acceleration at most the
budget of the segment (a_max on lines; sqrt(a_max^2 - (v_cap^2/r)^2) on arcs, so the total with
the centripetal v^2/r stays within a_max), at rest at both ends. The two passes of that profile
(accelerate forward, brake backward) are running minima, so the whole vehicle is vectorised:
sampling it at the fixed step is a search in the profile's time nodes. Altitude changes along
horizontal legs are flown as straight 3-D lines (the commanded speed is the horizontal one;
the missions from plans fly at one altitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mavlink_bridge.enums import mavlink
from mavlink_bridge.geodesy import geodetic_to_local
from mavlink_bridge.mission import PATH_COMMANDS, Mission
from sim.errors import MissionReplayError, SimOptionError


#: Phase labels of the flight, in order: climb and the way to the first waypoint; the mission
#: from its first waypoint to leaving its last (what a plan models); return; descent.
PHASES = ("takeoff", "mission", "return", "landing")

_LINE, _ARC = 0, 1
_NAV_LAST = 95  # MAV_CMD below this are NAV commands in MAVLink's numbering
_FRAMES_RELATIVE = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_FRAMES_AMSL = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}
_EPS_M = 1e-6


class FixedStep:
    """The step of a configuration flown at `rate_hz`: integer nanoseconds (the log's clock), and seconds from them."""

    rate_hz: float

    @property
    def dt_ns(self) -> int:
        return int(round(1e9 / self.rate_hz))

    @property
    def dt_s(self) -> float:
        return self.dt_ns / 1e9


@dataclass(frozen=True)
class VehicleConfig(FixedStep):
    """Waypoint-controller settings; defaults are ArduCopter 4.x's (parameter names in comments)."""

    rate_hz: float = 50.0  # simulation (and log) rate
    default_speed_mps: float = 10.0  # WPNAV_SPEED, before any DO_CHANGE_SPEED; RTL when rtl_speed_mps is None
    accel_mps2: float = 2.5  # WPNAV_ACCEL, horizontal acceleration limit (total: tangential and centripetal)
    accept_radius_m: float = 2.0  # WPNAV_RADIUS: how close a cut corner passes its waypoint
    climb_speed_mps: float = 2.5  # WPNAV_SPEED_UP
    descent_speed_mps: float = 1.5  # WPNAV_SPEED_DN / LAND_SPEED_HIGH
    land_speed_mps: float = 0.5  # LAND_SPEED, below land_alt_low_m
    land_alt_low_m: float = 10.0  # LAND_ALT_LOW
    accel_z_mps2: float = 1.0  # WPNAV_ACCEL_Z
    rtl_alt_m: float = 15.0  # RTL_ALT (metres above home)
    rtl_speed_mps: float | None = None  # RTL_SPEED (None: default_speed_mps)
    rtl_loiter_s: float = 5.0  # RTL_LOIT_TIME
    corner_lateral_share: float = 0.9  # f: the share of accel_mps2 a corner may spend on turning
    grid_m: float = 0.25  # resolution of the speed profile along the path

    name = "ideal"

    def fly(self, mission: Mission) -> "Flight":
        return fly(mission, self)

    def describe(self) -> dict:
        """What the log's metadata records of this vehicle."""
        return {"vehicle": self.name, **self.__dict__}

    def check(self) -> "VehicleConfig":
        """Return self if every setting is a finite positive number (rtl_loiter_s may be 0), else SimOptionError."""
        for name in ("rate_hz", "default_speed_mps", "accel_mps2", "accept_radius_m", "climb_speed_mps",
                     "descent_speed_mps", "land_speed_mps", "accel_z_mps2", "grid_m", "rtl_speed_mps",
                     "land_alt_low_m", "rtl_alt_m", "rtl_loiter_s", "corner_lateral_share"):
            value = getattr(self, name)
            if value is None and name == "rtl_speed_mps":
                continue
            zero_ok = name in ("land_alt_low_m", "rtl_alt_m", "rtl_loiter_s")
            if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
                    or value < 0 or (value == 0 and not zero_ok)):
                raise SimOptionError(f"{name}: must be a finite {'non-negative' if zero_ok else 'positive'} "
                                     f"number, got {value!r}")
        if self.corner_lateral_share >= 1:
            raise SimOptionError(f"corner_lateral_share: must be below 1, got {self.corner_lateral_share!r}")
        if not 1.0 <= self.rate_hz <= 10000.0:
            raise SimOptionError(f"--rate: must be between 1 and 10000 Hz, got {self.rate_hz!r}")
        return self


@dataclass
class Flight:
    """What the vehicle did, one entry per step k at t = k dt (dt = config.dt_s), k = 0..n-1.

    position_m, velocity_mps, acceleration_mps2: (n, 3) east/north/up, m, m/s, m/s^2.
    commanded_speed_mps: (n,) the speed limit in force (the leg's ground speed; the climb or
    descent speed in vertical moves; 0 while waiting). item_seq: (n,) the mission item being
    flown (the waypoint being flown to, or the take-off / end item). phase: (n,) index into PHASES.
    mission_time_s: (n,) the mission's own clock (the ideal timeline, t = 0 on reaching the first
    waypoint, see mavlink_bridge.mission.Mission.timeline) at the point of the mission the
    vehicle has reached, mapped by progress along each leg (NaN outside the mission phase).
    """

    config: VehicleConfig
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    commanded_speed_mps: np.ndarray
    item_seq: np.ndarray
    phase: np.ndarray
    mission_time_s: np.ndarray
    mission_start_s: float  # flown time of reaching the first waypoint
    mission_end_s: float  # flown time of leaving the last waypoint (after its hold)
    end_s: float  # flown time of the end (touchdown, or the last waypoint without an end action)
    waypoint_seq: np.ndarray  # (M,) seq of every NAV_WAYPOINT, in order
    waypoint_reached_s: np.ndarray  # (M,) flown time of reaching each
    waypoint_ideal_s: np.ndarray  # (M,) the ideal timeline's arrival time of each
    path_length_m: float  # horizontal distance flown, m
    ignored_items: tuple[int, ...] = ()
    end_action: str = "none"

    @property
    def n_steps(self) -> int:
        return len(self.phase)

    @property
    def dt_s(self) -> float:
        return self.config.dt_s

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(self.n_steps) * self.dt_s

    def in_phase(self, name: str) -> np.ndarray:
        """Boolean mask of the steps in phase `name` (one of PHASES)."""
        return self.phase == PHASES.index(name)


# ----------------------------------------------------------------------------------------------
# Speed profile along a path: the two passes as running minima.


@dataclass
class _Profile:
    """Nodes of a speed profile: s (m), v (m/s), t (s) at each node; a (m/s^2) on each interval."""

    s: np.ndarray
    v: np.ndarray
    t: np.ndarray
    a: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def sample(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, speed and tangential acceleration at local times `tau` (s)."""
        i = np.clip(np.searchsorted(self.t, tau, side="right") - 1, 0, len(self.a) - 1)
        dtau = np.clip(tau - self.t[i], 0.0, self.t[i + 1] - self.t[i])
        a = self.a[i]
        v = np.clip(self.v[i] + a * dtau, 0.0, np.maximum(self.v[i], self.v[i + 1]))
        s = np.minimum(self.s[i] + self.v[i] * dtau + 0.5 * a * dtau ** 2, self.s[i + 1])
        return s, v, a


def speed_profile(lengths_m: np.ndarray, caps_mps: np.ndarray, budgets_mps2: np.ndarray,
                  grid_m: float) -> _Profile:
    """Time-optimal speed profile over consecutive segments, at rest at both ends.

    Segment i has length lengths_m[i] (> 0), speed cap caps_mps[i] and tangential acceleration
    budget budgets_mps2[i]. With B the running sum of 2 b ds, the forward pass
    w[i+1] = min(cap^2[i+1], w[i] + 2 b ds) is w = B + cummin(cap^2 - B), and the backward pass
    the same from the end: v^2 is then within every cap and changes by at most 2 b ds per interval.
    """
    lengths = np.asarray(lengths_m, dtype=float)
    n_int = np.maximum(2, np.ceil(lengths / grid_m)).astype(int)  # >= 2: a lone segment needs a node to move at
    ds = np.repeat(lengths / n_int, n_int)
    b = np.repeat(np.asarray(budgets_mps2, dtype=float), n_int)
    cap2_int = np.repeat(np.asarray(caps_mps, dtype=float) ** 2, n_int)
    cap2 = np.empty(len(ds) + 1)
    cap2[1:-1] = np.minimum(cap2_int[:-1], cap2_int[1:])  # a node between segments takes the lower cap
    cap2[0] = cap2[-1] = 0.0
    big_b = np.concatenate([[0.0], np.cumsum(2.0 * b * ds)])
    w = big_b + np.minimum.accumulate(cap2 - big_b)
    w = -big_b + np.minimum.accumulate((w + big_b)[::-1])[::-1]
    w = np.maximum(w, 0.0)
    v = np.sqrt(w)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    a = np.clip((w[1:] - w[:-1]) / (2.0 * ds), -b, b)
    dt = 2.0 * ds / np.maximum(v[:-1] + v[1:], 1e-12)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return _Profile(s, v, t, a)


# ----------------------------------------------------------------------------------------------
# Phases.


@dataclass
class _Phase:
    """One piece of the flight: a wait, a vertical move or a horizontal path."""

    kind: str  # "wait", "vertical", "path"
    duration_s: float
    item_seq: int
    start: np.ndarray  # (3,) ENU where the phase starts
    profile: _Profile | None = None
    cap_mps: float = 0.0  # vertical: the speed limit
    direction: float = 0.0  # vertical: +1 up, -1 down
    seg: dict[str, np.ndarray] = field(default_factory=dict)  # path: segment arrays
    z_knots: tuple[np.ndarray, np.ndarray] | None = None  # path: (s, z) altitude along the path
    progress: bool = False  # whether arc length (or wait time) counts as mission progress
    t0: float = 0.0  # flown start time, set when the phases are laid end to end
    p0: float = 0.0  # mission progress at the phase start


def _vertical(start: np.ndarray, z_to: float, cap: float, cfg: VehicleConfig, seq: int) -> _Phase | None:
    dz = z_to - start[2]
    if abs(dz) < _EPS_M:
        return None
    prof = speed_profile(np.array([abs(dz)]), np.array([cap]), np.array([cfg.accel_z_mps2]), cfg.grid_m)
    return _Phase("vertical", prof.duration_s, seq, start.copy(), prof, cap, math.copysign(1.0, dz))


def _descent(start: np.ndarray, cfg: VehicleConfig, seq: int) -> _Phase | None:
    """Landing from start[2] to the ground: fast down to land_alt_low_m, then LAND_SPEED."""
    z = float(start[2])
    if z < _EPS_M:
        return None
    high = max(z - cfg.land_alt_low_m, 0.0)
    lengths, caps = [], []
    if high > _EPS_M:
        lengths.append(high)
        caps.append(cfg.descent_speed_mps)
    lengths.append(z - high)
    caps.append(cfg.land_speed_mps)
    prof = speed_profile(np.array(lengths), np.array(caps), np.full(len(caps), cfg.accel_z_mps2), cfg.grid_m)
    return _Phase("vertical", prof.duration_s, seq, start.copy(), prof, cfg.descent_speed_mps, -1.0)


def _wait(at: np.ndarray, seconds: float, seq: int, progress: bool = False) -> _Phase:
    return _Phase("wait", float(seconds), seq, at.copy(), progress=progress)


def _turn(u_in: np.ndarray, u_out: np.ndarray) -> tuple[float, float]:
    """Deflection angle (rad, 0..pi) and side (+1 left, -1 right) of a turn from u_in to u_out."""
    cross = float(u_in[0] * u_out[1] - u_in[1] * u_out[0])
    dot = float(u_in @ u_out)
    return math.atan2(abs(cross), dot), (1.0 if cross >= 0 else -1.0)


def _path(points: np.ndarray, z: np.ndarray, speeds: np.ndarray, seqs: np.ndarray, cfg: VehicleConfig,
          progress: bool) -> tuple[_Phase, np.ndarray]:
    """A horizontal path through points[0..m] (at rest at both ends), corners cut by arcs.

    speeds[j]: commanded speed of the leg points[j] -> points[j+1]; seqs[j]: the item seq of
    points[j+1] (what the vehicle flies to on that leg). Returns the phase and the arc length at
    which each of points[1..m] counts as reached (the middle of its arc).
    """
    legs = np.diff(points, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    units = legs / lengths[:, None]
    a_max, share = cfg.accel_mps2, cfg.corner_lateral_share
    m = len(legs)
    tangent = np.zeros(m + 1)  # how far before/after points[j] the arc at points[j] starts/ends
    arcs = [None] * (m + 1)
    for j in range(1, m):
        theta, side = _turn(units[j - 1], units[j])
        if theta < 1e-9:
            continue
        half = 0.5 * theta
        # The arc's middle is d = r (sec(theta/2) - 1) from the corner, at most accept_radius_m:
        # its tangent length r tan(theta/2) is then at most d cot(theta/4).
        reach = cfg.accept_radius_m / math.tan(0.25 * theta)
        length = min(reach, 0.5 * lengths[j - 1], 0.5 * lengths[j])
        radius = length / math.tan(half)
        tangent[j] = length
        arcs[j] = (radius, side, theta)
    seg = {k: [] for k in ("kind", "length", "cap", "budget", "p0", "u", "c", "r", "phi0", "sign", "seq", "cmd")}

    def add(kind, length, cap, budget, p0, u, c, r, phi0, sign, seq, cmd):
        if length <= 1e-9:
            return
        for k, v in zip(seg, (kind, length, cap, budget, p0, u, c, r, phi0, sign, seq, cmd)):
            seg[k].append(v)

    reached = np.zeros(m)
    s = 0.0
    for j in range(m):
        start = points[j] + tangent[j] * units[j]
        line = lengths[j] - tangent[j] - tangent[j + 1]
        add(_LINE, line, speeds[j], a_max, start, units[j], np.zeros(2), 0.0, 0.0, 0.0, seqs[j], speeds[j])
        s += max(line, 0.0)
        if arcs[j + 1] is None:
            reached[j] = s
            continue
        radius, side, theta = arcs[j + 1]
        t1 = points[j + 1] - tangent[j + 1] * units[j]
        normal = side * np.array([-units[j][1], units[j][0]])
        centre = t1 + radius * normal
        phi0 = math.atan2(t1[1] - centre[1], t1[0] - centre[0])
        cap_corner = math.sqrt(share * a_max * radius)
        half_len = 0.5 * radius * theta
        for h, (leg, seq) in enumerate(((j, seqs[j]), (j + 1, seqs[j + 1]))):
            cap = min(speeds[leg], cap_corner)
            budget = math.sqrt(max(a_max ** 2 - (cap ** 2 / radius) ** 2, 0.0))
            add(_ARC, half_len, cap, budget, np.zeros(2), np.zeros(2), centre, radius,
                phi0 + side * h * 0.5 * theta, side, seq, speeds[leg])
        reached[j] = s + half_len
        s += 2.0 * half_len
    arrays = {k: np.asarray(v, dtype=float) for k, v in seg.items()}
    arrays["seq"] = arrays["seq"].astype(int)
    arrays["s0"] = np.concatenate([[0.0], np.cumsum(arrays["length"])[:-1]])
    prof = speed_profile(arrays["length"], arrays["cap"], np.maximum(arrays["budget"], 1e-9), cfg.grid_m)
    start3 = np.array([points[0][0], points[0][1], z[0]])
    z_knots = (np.concatenate([[0.0], reached]), np.asarray(z, dtype=float))
    phase = _Phase("path", prof.duration_s, int(seqs[0]), start3, prof, seg=arrays, z_knots=z_knots,
                   progress=progress)
    return phase, reached


# ----------------------------------------------------------------------------------------------
# Mission -> route -> phases.


@dataclass
class _Waypoint:
    seq: int
    xy: np.ndarray
    z: float
    hold_s: float
    speed_mps: float  # commanded speed of the leg to this waypoint


def _altitude(it, home_alt_m: float) -> float:
    if it.frame in _FRAMES_RELATIVE:
        return float(it.z)
    if it.frame in _FRAMES_AMSL:
        return float(it.z) - home_alt_m
    raise MissionReplayError(f"item {it.seq}: frame {it.frame} is not flown (use a global frame, "
                             f"relative or AMSL altitude)")


def _route(mission: Mission, cfg: VehicleConfig):
    """Walk the items: take-off altitude and seq, waypoints, end action, ignored items."""
    home = mission.home
    here = np.zeros(2)
    speed = cfg.default_speed_mps
    takeoff = None
    waypoints: list[_Waypoint] = []
    ignored: list[int] = []
    end = ("none", None, None)
    for it in mission.items[1:]:
        cmd = it.command
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if it.param2 > 0:
                speed = float(it.param2)
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if takeoff is None and not waypoints:
                takeoff = (it.seq, _altitude(it, home.alt_m))
        elif cmd in PATH_COMMANDS:  # the ideal vehicle flies a spline waypoint as a plain one
            if it.x == 0 and it.y == 0:
                xy = waypoints[-1].xy if waypoints else here
            else:
                e, n = geodetic_to_local(it.x, it.y, home)
                xy = np.array([float(e), float(n)])
            if not (math.isfinite(it.param1) and it.param1 >= 0):
                raise MissionReplayError(f"item {it.seq}: hold time (param1) {it.param1!r} is not a time in s")
            waypoints.append(_Waypoint(it.seq, xy, _altitude(it, home.alt_m), float(it.param1), speed))
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            end = ("rtl", it.seq, None)
            break
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            if it.x == 0 and it.y == 0:
                xy = None
            else:
                e, n = geodetic_to_local(it.x, it.y, home)
                xy = np.array([float(e), float(n)])
            end = ("land", it.seq, xy)
            break
        elif cmd < _NAV_LAST:
            name = mavlink.enums["MAV_CMD"][cmd].name if cmd in mavlink.enums["MAV_CMD"] else str(cmd)
            raise MissionReplayError(f"item {it.seq}: {name} is not flown by the kinematic vehicle "
                                     "(NAV_TAKEOFF, NAV_WAYPOINT, DO_CHANGE_SPEED, NAV_RETURN_TO_LAUNCH, NAV_LAND)")
        else:
            ignored.append(it.seq)
    if not waypoints:
        raise MissionReplayError("mission: no NAV_WAYPOINT items to fly")
    if takeoff is None:
        takeoff = (waypoints[0].seq, waypoints[0].z)
    return takeoff, waypoints, end, tuple(ignored)


def _mission_phases(takeoff, waypoints: list[_Waypoint], cfg: VehicleConfig):
    """Phases from the take-off to leaving the last waypoint, and when (progress) each waypoint is reached."""
    seq0, z_to = takeoff
    pos = np.array([0.0, 0.0, 0.0])
    phases: list[_Phase] = []
    climb = _vertical(pos, z_to, cfg.climb_speed_mps, cfg, seq0)
    if climb:
        phases.append(climb)
    pos = np.array([0.0, 0.0, z_to])
    # Each waypoint: (phase index, arc length in it, or None for "at the phase's start") when reached.
    reach: list[tuple[int, float]] = []
    run_pts, run_z, run_speed, run_seq, run_wp = [pos[:2].copy()], [pos[2]], [], [], []
    in_mission = False

    def flush():
        nonlocal run_pts, run_z, run_speed, run_seq, run_wp
        if len(run_pts) > 1:
            ph, s_reach = _path(np.array(run_pts), np.array(run_z), np.array(run_speed), np.array(run_seq), cfg,
                                progress=in_mission)
            phases.append(ph)
            for j, s in zip(run_wp, s_reach):
                if j is not None:
                    reach.append((len(phases) - 1, float(s)))
        run_pts, run_z, run_speed, run_seq, run_wp = [run_pts[-1]], [run_z[-1]], [], [], []

    for j, wp in enumerate(waypoints):
        last_xy, last_z = run_pts[-1], run_z[-1]
        horizontal = float(np.linalg.norm(wp.xy - last_xy))
        if horizontal < _EPS_M:
            if abs(wp.z - last_z) >= _EPS_M:  # straight up or down: a stop, a vertical move, a stop
                flush()
                v = _vertical(np.array([*last_xy, last_z]), wp.z, cfg.climb_speed_mps if wp.z > last_z
                              else cfg.descent_speed_mps, cfg, wp.seq)
                phases.append(v)
                run_z[-1] = wp.z
            else:
                flush()
            reach.append((len(phases), -1.0))  # reached where the next phase starts
        else:
            if len(run_pts) > 1:
                theta, _ = _turn((run_pts[-1] - run_pts[-2]) / np.linalg.norm(run_pts[-1] - run_pts[-2]),
                                 (wp.xy - last_xy) / horizontal)
                if theta > math.pi - 1e-6:  # a reversal: stop on the waypoint and turn back
                    flush()
            run_pts.append(wp.xy.copy())
            run_z.append(wp.z)
            run_speed.append(wp.speed_mps)
            run_seq.append(wp.seq)
            run_wp.append(j)
        if j == 0:
            if reach and reach[-1][1] == -1.0:
                in_mission = True
            else:
                flush()  # the path to the first waypoint is take-off; it ends at rest there
                reach[-1] = (len(phases), -1.0)
                in_mission = True
        if wp.hold_s > 0 or j == len(waypoints) - 1:
            flush()
            if reach[-1][1] >= 0 and reach[-1][0] == len(phases) - 1:
                reach[-1] = (len(phases), -1.0)  # reached at the end of the path: where the wait starts
            phases.append(_wait(np.array([*run_pts[-1], run_z[-1]]), wp.hold_s, wp.seq, progress=True))
    return phases, reach, np.array([*run_pts[-1], run_z[-1]])


def _end_phases(end, pos: np.ndarray, cfg: VehicleConfig) -> list[_Phase]:
    kind, seq, xy = end
    out: list[_Phase] = []
    if kind == "none":
        return out
    if kind == "rtl":
        target, speed = np.zeros(2), cfg.rtl_speed_mps or cfg.default_speed_mps
        climb = _vertical(pos, cfg.rtl_alt_m, cfg.climb_speed_mps, cfg, seq) if pos[2] < cfg.rtl_alt_m else None
        if climb:
            out.append(climb)
            pos = np.array([pos[0], pos[1], cfg.rtl_alt_m])
    else:
        target, speed = (pos[:2] if xy is None else xy), cfg.default_speed_mps
    if np.linalg.norm(target - pos[:2]) >= _EPS_M:
        ph, _ = _path(np.array([pos[:2], target]), np.array([pos[2], pos[2]]), np.array([speed]),
                      np.array([seq]), cfg, progress=False)
        out.append(ph)
        pos = np.array([target[0], target[1], pos[2]])
    if kind == "rtl" and cfg.rtl_loiter_s > 0:
        out.append(_wait(pos, cfg.rtl_loiter_s, seq))
    d = _descent(pos, cfg, seq)
    if d:
        out.append(d)
    return out


# ----------------------------------------------------------------------------------------------
# Sampling the phases at the fixed step.


def _sample_path(ph: _Phase, tau: np.ndarray):
    s, v, a_t = ph.profile.sample(tau)
    g = ph.seg
    i = np.clip(np.searchsorted(g["s0"], s, side="right") - 1, 0, len(g["s0"]) - 1)
    sigma = np.clip(s - g["s0"][i], 0.0, g["length"][i])
    arc = g["kind"][i] == _ARC
    r = np.where(arc, g["r"][i], 1.0)
    phi = g["phi0"][i] + g["sign"][i] * sigma / r
    cos, sin = np.cos(phi), np.sin(phi)
    p_line = g["p0"][i] + sigma[:, None] * g["u"][i]
    p_arc = g["c"][i] + r[:, None] * np.stack([cos, sin], axis=1)
    xy = np.where(arc[:, None], p_arc, p_line)
    t_arc = g["sign"][i][:, None] * np.stack([-sin, cos], axis=1)
    tangent = np.where(arc[:, None], t_arc, g["u"][i])
    centripetal = np.where(arc[:, None], -np.stack([cos, sin], axis=1) * (v ** 2 / r)[:, None], 0.0)
    acc_xy = a_t[:, None] * tangent + centripetal
    zs, zz = ph.z_knots
    z = np.interp(s, zs, zz)
    k = np.clip(np.searchsorted(zs, s, side="right") - 1, 0, len(zs) - 2) if len(zs) > 1 else np.zeros(len(s), int)
    slope = (np.diff(zz) / np.maximum(np.diff(zs), 1e-12))[k] if len(zs) > 1 else np.zeros(len(s))
    pos = np.column_stack([xy, z])
    vel = np.column_stack([v[:, None] * tangent, slope * v])
    acc = np.column_stack([acc_xy, slope * a_t])
    return pos, vel, acc, g["cmd"][i], g["seq"][i], s


def fly(mission: Mission, config: VehicleConfig | None = None) -> Flight:
    """Fly `mission` from the ground at home with the waypoint controller `config`; see the module docstring."""
    cfg = (config or VehicleConfig()).check()
    takeoff, waypoints, end, ignored = _route(mission, cfg)
    phases, reach, last = _mission_phases(takeoff, waypoints, cfg)
    n_mission = len(phases)
    phases += _end_phases(end, last, cfg)
    t0 = p0 = 0.0
    for ph in phases:
        ph.t0, ph.p0 = t0, p0
        t0 += ph.duration_s
        if ph.progress:
            p0 += ph.profile.s[-1] if ph.kind == "path" else ph.duration_s
    end_s = t0
    # When (flown time) and where (progress) each waypoint is reached.
    reached_t, reached_p = [], []
    for idx, s in reach:
        if s < 0:  # at the start of phase idx (or the end of the flight's mission part)
            ph = phases[idx] if idx < len(phases) else None
            reached_t.append(ph.t0 if ph else end_s)
            reached_p.append(ph.p0 if ph else p0)
        else:
            ph = phases[idx]
            reached_t.append(ph.t0 + float(np.interp(s, ph.profile.s, ph.profile.t)))
            reached_p.append(ph.p0 + s)
    mission_start = reached_t[0]
    mission_end = phases[n_mission - 1].t0 + phases[n_mission - 1].duration_s
    # The ideal timeline (Mission.timeline): legs at their speeds, holds as waits, from the first waypoint.
    ideal_arr, ideal_dep, clock = [], [], 0.0
    for j, wp in enumerate(waypoints):
        if j:
            clock += float(np.linalg.norm(wp.xy - waypoints[j - 1].xy)) / wp.speed_mps
        ideal_arr.append(clock)
        clock += wp.hold_s
        ideal_dep.append(clock)
    knots_p = np.ravel(np.column_stack([reached_p, np.array(reached_p) + [w.hold_s for w in waypoints]]))
    knots_tau = np.ravel(np.column_stack([ideal_arr, ideal_dep]))

    dt = cfg.dt_s
    n = max(1, int(math.ceil(end_s / dt - 1e-9)))
    t = np.arange(n) * dt
    pos, vel, acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    cmd, seq, progress = np.zeros(n), np.zeros(n, int), np.zeros(n)
    starts = np.array([ph.t0 for ph in phases])
    which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(phases) - 1)
    bounds = np.searchsorted(which, np.arange(len(phases) + 1))
    path_length = 0.0
    for k, ph in enumerate(phases):
        if ph.kind == "path":
            path_length += float(ph.profile.s[-1])
        lo, hi = bounds[k], bounds[k + 1]
        if lo == hi:
            continue
        tau = t[lo:hi] - ph.t0
        seq[lo:hi] = ph.item_seq
        if ph.kind == "wait":
            pos[lo:hi] = ph.start
            progress[lo:hi] = ph.p0 + (np.minimum(tau, ph.duration_s) if ph.progress else 0.0)
        elif ph.kind == "vertical":
            s, v, a = ph.profile.sample(tau)
            pos[lo:hi] = ph.start + np.outer(ph.direction * s, [0.0, 0.0, 1.0])
            vel[lo:hi, 2] = ph.direction * v
            acc[lo:hi, 2] = ph.direction * a
            cmd[lo:hi] = ph.cap_mps
            progress[lo:hi] = ph.p0
        else:
            p, v, a, c, q, s = _sample_path(ph, tau)
            pos[lo:hi], vel[lo:hi], acc[lo:hi], cmd[lo:hi], seq[lo:hi] = p, v, a, c, q
            progress[lo:hi] = ph.p0 + (s if ph.progress else 0.0)
    phase = np.select([t < mission_start, t < mission_end, which < len(phases) - 1], [0, 1, 2], 3)
    if end[0] == "none":
        phase = np.where(t < mission_start, 0, 1)
    elif phases[-1].kind != "vertical":
        phase = np.where(phase == 3, 2, phase)
    mission_time = np.where(phase == 1, np.interp(progress, knots_p, knots_tau), np.nan)
    return Flight(cfg, pos, vel, acc, cmd, seq, phase.astype(int), mission_time, float(mission_start),
                  float(mission_end), float(end_s), np.array([w.seq for w in waypoints]), np.array(reached_t),
                  np.array(ideal_arr), float(path_length), ignored, end[0])
