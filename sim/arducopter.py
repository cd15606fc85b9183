"""A model of how ArduCopter (4.7, AUTO mode) flies a MAVLink mission, checked against ArduPilot's SITL.

Units: metres, seconds, m/s, m/s^2; positions east/north/up (ENU) from home, up being the height
above home. Parameters keep ArduPilot's own names and units (cm, cm/s, centidegrees, ms).
Wind-free. Written from ArduPilot's documented behaviour, its parameter descriptions and flights
of its SITL (benchmarks/sitl_fidelity.py), not from its code: where the two differ, the SITL
measurement is what this module reproduces.

What the autopilot does with a mission, as modelled:

- **Straight legs** (NAV_WAYPOINT): each leg is planned on its own, from rest to rest, as a
  jerk-limited S-curve (sim.scurve): up to the fastest speed it can reach in half its length
  (at most the speed in force, WPNAV_SPEED or the last DO_CHANGE_SPEED), cruise, and down in the
  other half, with acceleration WPNAV_ACCEL and jerk WPNAV_JERK (capped by ATC_RATE_R/P_MAX g),
  the jerk pulses lasting about 2 ATC_INPUT_TC (the snap the attitude controller allows). So a
  chain of short legs is flown at the speed one such leg reaches: 9 m legs at 2.56 m/s at the
  defaults. **One leg of look-ahead**: when a waypoint has no hold and the next nav command is a
  waypoint, the next leg starts while this one slows down, once this one has less time left than
  the next needs to speed up, and only while the middle of the blended turn stays within
  WPNAV_RADIUS of the waypoint, slower than both legs' speed limits and with less than
  WPNAV_ACCEL_C (0: twice WPNAV_ACCEL) of acceleration. The two profiles then add: collinear
  legs pass the waypoint without slowing, a sharp corner is flown slowly, a very sharp one stops.
  The waypoint counts as reached half-way through the blend (or at the leg's end).
- **Spline legs** (NAV_SPLINE_WAYPOINT): a cubic Hermite curve from the previous waypoint, its
  tangent at each end parallel to the previous leg (or the line between its neighbours, when
  the next is a spline too); the speed along it is limited so the lateral acceleration stays
  under half of WPNAV_ACCEL, changes by at most half of WPNAV_ACCEL, and brakes for the next
  leg. No acceleration is fed forward on splines, so the vehicle drifts outward on curves.
- **Speed changes** (DO_CHANGE_SPEED, ground or air speed alike, climb, descent): run when the
  waypoint before them completes, so they re-plan the leg already started in the blend and the
  next one (sim.scurve.change_speed). Speeds <= 0 are ignored.
- **Holds** (param1, whole seconds): stop within WPNAV_RADIUS, wait, go on.
- **Take-off** (NAV_TAKEOFF): motors spin up, then a vertical climb at WPNAV_SPEED_UP.
  **RTL**: climb to RTL_ALT if lower (RTL_CONE_SLOPE lowers it near home), fly home at
  RTL_SPEED (0: WPNAV_SPEED), wait RTL_LOIT_TIME, land. **LAND**: fly to the point, land.
  Landing descends at LAND_SPEED_HIGH (0: WPNAV_SPEED_DN) down to LAND_ALT_LOW, then LAND_SPEED;
  the motors disarm a moment after touchdown.
- **The vehicle** follows the target through ArduCopter's position controller (position P
  PSC_POSXY_P, velocity PID PSC_VELXY_P/I/D with its 5 Hz filters, the target's acceleration fed
  forward), its lean-angle limit (ANGLE_MAX, PSC_ANGLE_MAX: g tan(angle), cross-track first),
  an attitude lag and the airframe's drag (`Airframe`, fitted to SITL's `+` quad). When the
  vehicle falls behind, the target slows down with it (the S-curve's time runs slower, as
  ArduCopter does with its track time scalar), so a mission asking more than the airframe can
  give takes longer instead of being cut short.

Not modelled: wind, terrain frames, LOITER_* and other NAV commands (refused), DO_JUMP (ignored),
yaw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from mavlink_bridge.enums import mavlink
from mavlink_bridge.geodesy import geodetic_to_local
from mavlink_bridge.mission import Mission, project_on_segments
from sim.errors import MissionReplayError, SimOptionError
from sim.vehicle import FixedStep
from sim.scurve import Leg, Limits, Profile, change_speed, plan_leg, shape

GRAVITY = 9.80665

#: ArduCopter's defaults (Copter 4.7, as SITL boots with Tools/autotest/default_params/copter.parm),
#: for the parameters this model reads; ArduPilot's units.
DEFAULTS: dict[str, float] = {
    "WPNAV_SPEED": 1000.0,  # cm/s
    "WPNAV_ACCEL": 250.0,  # cm/s/s
    "WPNAV_ACCEL_C": 0.0,  # cm/s/s, 0: 2 x WPNAV_ACCEL
    "WPNAV_JERK": 1.0,  # m/s/s/s
    "WPNAV_RADIUS": 200.0,  # cm
    "WPNAV_SPEED_UP": 250.0,  # cm/s
    "WPNAV_SPEED_DN": 150.0,  # cm/s
    "WPNAV_ACCEL_Z": 100.0,  # cm/s/s
    "ANGLE_MAX": 3000.0,  # cdeg
    "PSC_ANGLE_MAX": 0.0,  # deg, 0: ANGLE_MAX
    "PSC_POSXY_P": 1.0,
    "PSC_VELXY_P": 2.0,
    "PSC_VELXY_I": 1.0,
    "PSC_VELXY_D": 0.25,
    "PSC_VELXY_IMAX": 1000.0,  # cm/s/s
    "PSC_JERK_Z": 5.0,  # m/s/s/s
    "ATC_INPUT_TC": 0.15,  # s
    "ATC_ACCEL_R_MAX": 110000.0,  # cdeg/s/s
    "ATC_ACCEL_P_MAX": 110000.0,  # cdeg/s/s
    "ATC_RATE_R_MAX": 0.0,  # deg/s, 0: none
    "ATC_RATE_P_MAX": 0.0,  # deg/s
    "RTL_ALT": 1500.0,  # cm
    "RTL_SPEED": 0.0,  # cm/s, 0: WPNAV_SPEED
    "RTL_LOIT_TIME": 5000.0,  # ms
    "RTL_ALT_FINAL": 0.0,  # cm, 0: land
    "RTL_CONE_SLOPE": 3.0,
    "RTL_CLIMB_MIN": 0.0,  # cm
    "LAND_SPEED": 50.0,  # cm/s
    "LAND_SPEED_HIGH": 0.0,  # cm/s, 0: WPNAV_SPEED_DN
    "LAND_ALT_LOW": 1000.0,  # cm
}

#: Documented ranges of the parameters the exporter may set (ArduPilot's parameter docs).
RANGES: dict[str, tuple[float, float]] = {
    "WPNAV_SPEED": (10.0, 2000.0), "WPNAV_ACCEL": (50.0, 500.0), "WPNAV_ACCEL_C": (0.0, 500.0),
    "WPNAV_JERK": (1.0, 20.0), "WPNAV_RADIUS": (5.0, 1000.0), "ANGLE_MAX": (1000.0, 8000.0),
}


@dataclass(frozen=True)
class ArduCopterParams:
    """ArduCopter parameters by name (ArduPilot units): DEFAULTS, then what a .parm file or --param sets."""

    values: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULTS))

    def __getitem__(self, name: str) -> float:
        return float(self.values[name])

    def with_values(self, changes: Mapping[str, float]) -> "ArduCopterParams":
        """These parameters with `changes` set; names must be ones this model reads."""
        unknown = sorted(set(changes) - set(DEFAULTS))
        if unknown:
            raise SimOptionError(f"--param: {unknown[0]} is not a parameter the ArduCopter model reads "
                                 f"(known: {', '.join(sorted(DEFAULTS))})")
        for name, value in changes.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise SimOptionError(f"--param: {name} must be a finite number, got {value!r}")
            if name in ("WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_JERK", "WPNAV_RADIUS", "ANGLE_MAX", "WPNAV_SPEED_UP",
                        "WPNAV_SPEED_DN", "WPNAV_ACCEL_Z", "LAND_SPEED") and value <= 0:
                raise SimOptionError(f"--param: {name} must be positive, got {value!r}")
        return ArduCopterParams({**self.values, **{k: float(v) for k, v in changes.items()}})

    @classmethod
    def from_file(cls, path: str | Path, base: "ArduCopterParams | None" = None) -> tuple["ArduCopterParams", list[str]]:
        """Read an ArduPilot parameter file (``NAME VALUE`` or ``NAME,VALUE`` lines, ``#`` comments).

        Returns the parameters with the file's values set on `base` (DEFAULTS when None) and the
        names in the file this model does not read (reported, not an error: a .parm sets more).
        """
        base = base or cls()
        changes, ignored = {}, []
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SimOptionError(f"parameter file {path}: cannot read ({exc})") from None
        for n, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.replace(",", " ").split()
            if len(parts) < 2:
                raise SimOptionError(f"parameter file {path}: line {n}: expected NAME VALUE, got {line!r}")
            try:
                value = float(parts[1])
            except ValueError:
                raise SimOptionError(f"parameter file {path}: line {n}: {parts[0]} value {parts[1]!r} is not a number") from None
            (changes.__setitem__(parts[0], value) if parts[0] in DEFAULTS else ignored.append(parts[0]))
        return base.with_values(changes), ignored

    # -- derived, in SI units ---------------------------------------------------------------------
    @property
    def wp_speed(self) -> float:
        return max(self["WPNAV_SPEED"], 10.0) / 100.0

    @property
    def wp_accel(self) -> float:
        return (self["WPNAV_ACCEL"] if self["WPNAV_ACCEL"] > 0 else 250.0) / 100.0

    @property
    def corner_accel(self) -> float:
        return self["WPNAV_ACCEL_C"] / 100.0 if self["WPNAV_ACCEL_C"] > 0 else 2.0 * self.wp_accel

    @property
    def radius(self) -> float:
        return max(self["WPNAV_RADIUS"], 5.0) / 100.0

    @property
    def jerk(self) -> float:
        """S-curve jerk, m/s^3: WPNAV_JERK, no more than the attitude rate limits allow (rate x g)."""
        j = self["WPNAV_JERK"] if self["WPNAV_JERK"] > 0 else self.wp_accel
        rates = [r for r in (self["ATC_RATE_R_MAX"], self["ATC_RATE_P_MAX"]) if r > 0]
        return min([j] + [math.radians(r) * GRAVITY for r in rates])

    @property
    def snap(self) -> float:
        """S-curve snap, m/s^4: the jerk reached in 2 ATC_INPUT_TC, or the attitude acceleration limit, halved."""
        s = self.jerk * math.pi / (2.0 * max(self["ATC_INPUT_TC"], 0.1))
        acc = min(self["ATC_ACCEL_R_MAX"], self["ATC_ACCEL_P_MAX"])
        if acc > 0:
            s = min(s, math.radians(acc / 100.0) * GRAVITY)
        return 0.5 * s

    @property
    def pulse_s(self) -> float:
        """Duration of a jerk pulse, s (the time to raise the jerk to its maximum at the snap limit)."""
        return self.jerk * math.pi / (2.0 * self.snap)

    @property
    def angle_max(self) -> float:
        """Lean-angle limit, rad."""
        psc = self["PSC_ANGLE_MAX"]
        return math.radians(psc if psc > 0 else self["ANGLE_MAX"] / 100.0)

    @property
    def speed_up(self) -> float:
        return self["WPNAV_SPEED_UP"] / 100.0

    @property
    def speed_down(self) -> float:
        return abs(self["WPNAV_SPEED_DN"]) / 100.0

    @property
    def accel_z(self) -> float:
        return self["WPNAV_ACCEL_Z"] / 100.0

    def leg_limits(self, direction: np.ndarray, speed_xy: float, speed_up: float, speed_down: float) -> Limits:
        """The speed and acceleration limits along a leg in `direction` (3-D unit vector)."""
        xy, z = math.hypot(direction[0], direction[1]), direction[2]
        speed = _kinematic_limit(xy, z, speed_xy, speed_up, speed_down)
        accel = _kinematic_limit(xy, z, self.wp_accel, self.accel_z, self.accel_z)
        return Limits(speed, accel, self.jerk, self.pulse_s)


def _kinematic_limit(xy: float, z: float, lim_xy: float, lim_up: float, lim_down: float) -> float:
    """The largest magnitude along a direction (horizontal part xy, vertical z) within each axis' limit."""
    out = math.inf
    if xy > 1e-9:
        out = lim_xy / xy
    if z > 1e-9:
        out = min(out, lim_up / z)
    elif z < -1e-9:
        out = min(out, lim_down / -z)
    return out if math.isfinite(out) else lim_xy


@dataclass(frozen=True)
class Airframe:
    """How the simulated multicopter answers its controller, fitted to ArduPilot SITL's ``+`` quad.

    drag: horizontal acceleration lost to drag, drag_linear v + drag_quadratic v^2 (m/s^2 at v
    m/s): SITL's quad needs its 30 deg ANGLE_MAX for about 10.3 m/s and 45 deg for 15.1 m/s.
    attitude_lag_s: how fast the tilt (the horizontal thrust) follows the controller's demand.
    spool_s: from the mission start to lift-off. takeoff_decel_mps2: how gently the climb ends.
    disarm_s: from touchdown to disarmed (the land detector and the disarm delay).
    max_tilt_deg: the largest lean the airframe's thrust allows with altitude held (SITL's quad
    hovers at 39 % throttle: about 60 deg), the most the exporter sets ANGLE_MAX to.
    """

    drag_linear: float = 0.341
    drag_quadratic: float = 0.0205
    attitude_lag_s: float = 0.15
    spool_s: float = 3.4
    takeoff_decel_mps2: float = 0.55
    disarm_s: float = 2.1
    max_tilt_deg: float = 60.0

    def drag(self, speed: float) -> float:
        return speed * (self.drag_linear + self.drag_quadratic * speed)


@dataclass(frozen=True)
class ArduCopterConfig(FixedStep):
    """The ArduCopter model: parameters, airframe, simulation (and log) rate in Hz."""

    params: ArduCopterParams = field(default_factory=ArduCopterParams)
    airframe: Airframe = field(default_factory=Airframe)
    rate_hz: float = 50.0
    name: str = "arducopter"

    @property
    def accel_mps2(self) -> float:
        """WPNAV_ACCEL, m/s^2 (what the replay reports as the acceleration limit)."""
        return self.params.wp_accel

    def check(self) -> "ArduCopterConfig":
        if isinstance(self.rate_hz, bool) or not (isinstance(self.rate_hz, (int, float)) and 10.0 <= self.rate_hz <= 1000.0):
            raise SimOptionError(f"--rate: the ArduCopter model runs at 10 to 1000 Hz, got {self.rate_hz!r}")
        return self

    def fly(self, mission: Mission):
        return fly(mission, self)

    def describe(self) -> dict:
        """What the log's metadata records of this vehicle."""
        return {"vehicle": self.name, "rate_hz": self.rate_hz, "params": dict(self.params.values),
                "airframe": self.airframe.__dict__}


# ----------------------------------------------------------------------------------------------
# The mission as the autopilot walks it.


@dataclass
class _Nav:
    """A navigation command and the DO commands that run when it completes (before the next starts)."""

    kind: str  # "takeoff", "wp", "spline", "rtl", "land"
    seq: int
    pos: np.ndarray | None  # (3,) ENU; NaN x/y: "here" (lat/lon 0); NaN z: "current altitude"
    hold_s: float = 0.0
    after: list[tuple[int, float]] = field(default_factory=list)  # (speed type, m/s) of DO_CHANGE_SPEED


_FRAMES_RELATIVE = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_FRAMES_AMSL = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}
_KINDS = {mavlink.MAV_CMD_NAV_TAKEOFF: "takeoff", mavlink.MAV_CMD_NAV_WAYPOINT: "wp",
          mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT: "spline", mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "rtl",
          mavlink.MAV_CMD_NAV_LAND: "land"}
_NAV_LAST = 95


def _position(it, home) -> np.ndarray:
    if it.frame not in _FRAMES_RELATIVE | _FRAMES_AMSL:
        raise MissionReplayError(f"item {it.seq}: frame {it.frame} is not flown (use a global frame, relative or "
                                 f"AMSL altitude)")
    if it.x == 0 and it.y == 0:
        e = n = math.nan
    else:
        ee, nn = geodetic_to_local(it.x, it.y, home)
        e, n = float(ee), float(nn)
    z = float(it.z) - (home.alt_m if it.frame in _FRAMES_AMSL else 0.0)
    return np.array([e, n, z if it.z != 0 else math.nan])


def _walk(mission: Mission) -> tuple[list[_Nav], list[tuple[int, float]], tuple[int, ...]]:
    """The nav commands in order, the DO_CHANGE_SPEEDs before the first, and the items ignored."""
    navs: list[_Nav] = []
    before: list[tuple[int, float]] = []
    ignored: list[int] = []
    for it in mission.items[1:]:
        cmd = it.command
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if it.param2 > 0:
                (navs[-1].after if navs else before).append((int(it.param1), float(it.param2)))
            continue
        if cmd in _KINDS:
            kind = _KINDS[cmd]
            if kind in ("wp", "spline") and not (math.isfinite(it.param1) and it.param1 >= 0):
                raise MissionReplayError(f"item {it.seq}: hold time (param1) {it.param1!r} is not a time in s")
            pos = None if kind == "rtl" else _position(it, mission.home)
            hold = float(math.floor(it.param1)) if kind in ("wp", "spline") else 0.0  # whole seconds, as Copter keeps
            navs.append(_Nav(kind, it.seq, pos, hold))
            if kind in ("rtl", "land"):
                break
        elif cmd < _NAV_LAST:
            name = mavlink.enums["MAV_CMD"][cmd].name if cmd in mavlink.enums["MAV_CMD"] else str(cmd)
            raise MissionReplayError(f"item {it.seq}: {name} is not flown by the ArduCopter model (NAV_TAKEOFF, "
                                     "NAV_WAYPOINT, NAV_SPLINE_WAYPOINT, DO_CHANGE_SPEED, NAV_RETURN_TO_LAUNCH, "
                                     "NAV_LAND)")
        else:
            ignored.append(it.seq)
    if not any(n.kind in ("wp", "spline") for n in navs):
        raise MissionReplayError("mission: no NAV_WAYPOINT items to fly")
    return navs, before, tuple(ignored)


# ----------------------------------------------------------------------------------------------
# Legs being flown. Vectors are plain (x, y, z) tuples: the model steps tens of thousands of
# times a flight, and numpy's per-call cost on 3-vectors would be most of it.


def _add(a, b, k=1.0):
    return (a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2])


def _norm(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


class _Run:
    """A straight leg being flown: its S-curve, its origin and unit direction, and its own clock."""

    __slots__ = ("leg", "origin", "unit", "tau")

    def __init__(self, leg: Leg, origin, unit):
        self.leg, self.origin, self.unit, self.tau = leg, tuple(origin), tuple(unit), 0.0

    @property
    def end(self) -> float:
        return self.leg.profile.end_s

    @property
    def left(self) -> float:
        return max(self.end - self.tau, 0.0)

    @property
    def finished(self) -> bool:
        return self.tau >= self.end - 1e-12

    def motion(self, tau: float | None = None, from_end: bool = False):
        """(position, velocity, acceleration) of this leg's motion at tau, relative to its origin
        (to its destination with from_end)."""
        s, v, a = self.leg.profile.at(self.tau if tau is None else tau)
        if from_end:
            s -= self.leg.length
        u = self.unit
        return (u[0] * s, u[1] * s, u[2] * s), (u[0] * v, u[1] * v, u[2] * v), (u[0] * a, u[1] * a, u[2] * a)


class _Spline:
    """A spline leg: a cubic Hermite curve from origin to destination, flown as fast as its curvature allows."""

    def __init__(self, origin, dest, v0, v1, limits: tuple[float, float, float, float, float]):
        o, d = np.asarray(origin, float), np.asarray(dest, float)
        v0, v1 = np.asarray(v0, float), np.asarray(v1, float)
        self.v1 = v1  # the end tangent as given: the next spline starts along it, unscaled
        chord = float(np.linalg.norm(d - o))
        total = float(np.linalg.norm(v0) + np.linalg.norm(v1))
        if total > 4.0 * chord > 0:  # keeps the curve from bulging when a neighbour leg is long
            v0, v1 = v0 * (4.0 * chord / total), v1 * (4.0 * chord / total)
        self.origin, self.dest = o, d
        self.c = (o, v0, -3.0 * o - 2.0 * v0 + 3.0 * d - v1, 2.0 * o + v0 - 2.0 * d + v1)
        self.limits = limits  # speed_xy, speed_up, speed_down, accel_xy, accel_z
        self.u = 0.0 if chord > 0 else 1.0
        self.origin_speed_max = self._at(0.0)[0]
        self.dest_speed_max = self._at(1.0)[0] if np.any(v1) else 0.0

    def _derivs(self, u: float):
        c0, c1, c2, c3 = self.c
        return c0 + u * (c1 + u * (c2 + u * c3)), c1 + u * (2.0 * c2 + 3.0 * u * c3), 2.0 * c2 + 6.0 * u * c3, 6.0 * c3

    def _at(self, u: float):
        """(speed limit, tangential acceleration limit, unit tangent, position, |dP/du|, d2P/du2, d3P/du3) at u."""
        pos, vel, acc, jerk = self._derivs(u)
        vlen = float(np.linalg.norm(vel))
        if vlen > 1e-9:
            unit = vel / vlen
        else:
            d = acc if np.any(acc) else jerk
            unit = d / max(float(np.linalg.norm(d)), 1e-12)
        sxy, sup, sdn, axy, az = self.limits
        xy, z = math.hypot(unit[0], unit[1]), float(unit[2])
        speed = _kinematic_limit(xy, z, sxy, sup, sdn)
        normal = acc - unit * float(acc @ unit)
        nlen = float(np.linalg.norm(normal))
        if nlen > 1e-9 and vlen > 1e-9:
            nu = normal / nlen
            lateral = 0.5 * _kinematic_limit(math.hypot(nu[0], nu[1]), float(nu[2]), axy, az, az)
            if nlen / lateral > (vlen / speed) ** 2:  # the lateral acceleration would exceed half the limit
                speed = vlen / math.sqrt(nlen / lateral)
        return speed, 0.5 * _kinematic_limit(xy, z, axy, az, az), unit, pos, vlen, acc, jerk

    def advance(self, dt: float, speed: float):
        """Move along the curve for dt at `speed` (the target speed so far): target position, velocity, done."""
        if self.u >= 1.0:
            return tuple(self.dest), (0.0, 0.0, 0.0), True
        speed_max, a_t, unit, pos, vlen, acc, jerk = self._at(self.u)
        dist = speed * dt
        if vlen > 1e-9:
            du = dist / vlen
        else:
            alen = float(np.linalg.norm(acc))
            du = math.sqrt(2.0 * dist / alen) if alen > 1e-9 else (6.0 * dist / max(float(np.linalg.norm(jerk)), 1e-12)) ** (1 / 3)
        to_go = float(np.linalg.norm(self.dest - pos))
        speed_max = min(speed_max, math.sqrt(2.0 * a_t * to_go + self.dest_speed_max ** 2))  # brake for the next leg
        new = min(max(speed_max, speed - a_t * dt), speed + a_t * dt)
        self.u = min(self.u + du, 1.0)
        return tuple(pos), tuple(unit * new), self.u >= 1.0


# ----------------------------------------------------------------------------------------------
# The flight.


class _Autopilot:
    """Autopilot (mission, navigation, position controller) and airframe, stepped at a fixed dt."""

    def __init__(self, cfg: ArduCopterConfig):
        self.cfg, self.p, self.af = cfg, cfg.params, cfg.airframe
        p = self.p
        self.dt = cfg.dt_s
        # Constants of the inner loop.
        self.kp, self.kv, self.ki, self.kd = p["PSC_POSXY_P"], p["PSC_VELXY_P"], p["PSC_VELXY_I"], p["PSC_VELXY_D"]
        self.imax = p["PSC_VELXY_IMAX"] / 100.0
        self.a_lean = GRAVITY * math.tan(p.angle_max)
        self.filt = self.dt / (self.dt + 1.0 / (2.0 * math.pi * 5.0))  # the PID's 5 Hz filters
        self.lag = 1.0 - math.exp(-self.dt / self.af.attitude_lag_s)
        self.track_tc = p.wp_accel / max(p["WPNAV_JERK"], 1e-3)
        # Vehicle and controller state.
        self.px = self.py = self.pz = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.ax = self.ay = self.az = 0.0
        self.tx = self.ty = 0.0  # horizontal thrust acceleration (the tilt), m/s^2
        self.ix = self.iy = 0.0  # velocity integrator
        self.ex = self.ey = 0.0  # filtered velocity error
        self.dx = self.dy = 0.0  # filtered derivative
        # Target.
        self.tp = (0.0, 0.0, 0.0)
        self.tv = (0.0, 0.0, 0.0)
        self.ta = (0.0, 0.0, 0.0)
        self.track_scalar = 1.0
        self.speed_xy, self.speed_up, self.speed_down = p.wp_speed, p.speed_up, p.speed_down
        self.t = 0.0
        self.limit_s = 6 * 3600.0  # beyond any multicopter's flight
        self.out = {k: [] for k in ("t", "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "cmd", "seq", "phase")}
        self.reached: dict[int, float] = {}
        self.completed: dict[int, float] = {}
        self.in_mission = False
        self.end_action = "none"

    # -- the vehicle --------------------------------------------------------------------------------
    @property
    def pos(self):
        return (self.px, self.py, self.pz)

    @property
    def vel(self):
        return (self.vx, self.vy, self.vz)

    def _control(self) -> None:
        """One step of the position controller and the airframe, towards the current target."""
        dt = self.dt
        tp, tv, ta = self.tp, self.tv, self.ta
        # Position P, velocity PID (filtered error and derivative), the target's acceleration fed forward.
        evx = tv[0] + self.kp * (tp[0] - self.px) - self.vx
        evy = tv[1] + self.kp * (tp[1] - self.py) - self.vy
        f = self.filt
        ex, ey = self.ex + f * (evx - self.ex), self.ey + f * (evy - self.ey)
        self.dx += f * ((ex - self.ex) / dt - self.dx)
        self.dy += f * ((ey - self.ey) / dt - self.dy)
        self.ex, self.ey = ex, ey
        cx = ta[0] + self.kv * ex + self.ix + self.kd * self.dx
        cy = ta[1] + self.kv * ey + self.iy + self.kd * self.dy
        # The lean-angle limit, cross-track first (along the target velocity).
        n = math.hypot(cx, cy)
        limited = n > self.a_lean
        if limited:
            s = math.hypot(tv[0], tv[1])
            if s < 1e-9:
                cx, cy = cx * self.a_lean / n, cy * self.a_lean / n
            else:
                ux, uy = tv[0] / s, tv[1] / s
                along = cx * ux + cy * uy
                kx, ky = cx - along * ux, cy - along * uy
                k = math.hypot(kx, ky)
                if k >= self.a_lean:
                    cx, cy = kx * self.a_lean / k, ky * self.a_lean / k
                else:
                    room = math.sqrt(self.a_lean ** 2 - k * k)
                    along = min(max(along, -room), room)
                    cx, cy = kx + along * ux, ky + along * uy
        if not limited or ex * cx + ey * cy < 0.0:  # no wind-up against the limit
            self.ix += self.ki * ex * dt
            self.iy += self.ki * ey * dt
            m = math.hypot(self.ix, self.iy)
            if m > self.imax:
                self.ix, self.iy = self.ix * self.imax / m, self.iy * self.imax / m
        # Attitude lag, then thrust against drag.
        self.tx += self.lag * (cx - self.tx)
        self.ty += self.lag * (cy - self.ty)
        speed = math.hypot(self.vx, self.vy)
        drag = self.af.drag(speed) / speed if speed > 1e-9 else 0.0
        self.ax, self.ay = self.tx - drag * self.vx, self.ty - drag * self.vy
        nvx, nvy = self.vx + self.ax * dt, self.vy + self.ay * dt
        self.px += 0.5 * (self.vx + nvx) * dt
        self.py += 0.5 * (self.vy + nvy) * dt
        self.vx, self.vy = nvx, nvy
        # Vertical: a stiff loop on the target height (critically damped, 0.25 s).
        w = 4.0
        self.az = ta[2] + 2.0 * w * (tv[2] - self.vz) + w * w * (tp[2] - self.pz)
        nvz = self.vz + self.az * dt
        self.pz += 0.5 * (self.vz + nvz) * dt
        self.vz = nvz
        if self.pz < 0.0 and tp[2] <= 0.0:  # on the ground
            self.pz = self.vz = self.az = 0.0
            self.vx = self.vy = self.ax = self.ay = self.tx = self.ty = 0.0

    def _step(self, seq: int, cmd: float, phase: int | None = None) -> None:
        self._control()
        o = self.out
        o["t"].append(self.t)
        o["x"].append(self.px)
        o["y"].append(self.py)
        o["z"].append(self.pz)
        o["vx"].append(self.vx)
        o["vy"].append(self.vy)
        o["vz"].append(self.vz)
        o["ax"].append(self.ax)
        o["ay"].append(self.ay)
        o["az"].append(self.az)
        o["cmd"].append(cmd)
        o["seq"].append(seq)
        o["phase"].append((1 if self.in_mission else 0) if phase is None else phase)
        self.t += self.dt
        if self.t > self.limit_s:
            raise MissionReplayError(f"mission: the ArduCopter model's flight passes {self.limit_s:.0f} s without "
                                     f"ending (item {seq})")

    def _track_dt(self) -> float:
        """The S-curve's time step: slower when the vehicle falls behind the target (ArduCopter's track scalar)."""
        tv, tp = self.tv, self.tp
        speed = _norm(tv)
        scalar = 1.0
        if speed > 1e-6:
            err = ((tp[0] - self.px) * tv[0] + (tp[1] - self.py) * tv[1] + (tp[2] - self.pz) * tv[2]) / speed
            along = (self.vx * tv[0] + self.vy * tv[1] + self.vz * tv[2]) / speed
            scalar = min(max(0.05 + (along - self.kp * err) / speed, 0.0), 1.0)
        self.track_scalar += (scalar - self.track_scalar) * min(self.dt / max(self.track_tc, 1e-3), 1.0)
        return self.track_scalar * self.dt

    def _hold_target(self, point) -> None:
        self.tp, self.tv, self.ta = tuple(point), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

    def _wait(self, seconds: float, seq: int, phase: int | None = None, cmd: float = 0.0) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self._step(seq, cmd, phase)

    def _vertical(self, z_to: float, speed: float, accel_up: float, accel_down: float, seq: int, phase: int,
                  end_speed: float = 0.0, until=None) -> None:
        """Move the target vertically to z_to (jerk-limited), the vehicle following; ends when the move is done."""
        x, y, z0 = self.tp
        h = abs(z_to - z0)
        if h < 1e-6:
            return
        sign = 1.0 if z_to > z0 else -1.0
        prof = _plan_move(h, speed, accel_up, accel_down, self.p["PSC_JERK_Z"], end_speed)
        tau = 0.0
        while tau < prof.end_s:
            tau += self.dt
            s, v, a = prof.at(tau)
            self.tp, self.tv, self.ta = (x, y, z0 + sign * s), (0.0, 0.0, sign * v), (0.0, 0.0, sign * a)
            self._step(seq, speed, phase)
            if until is not None and until():
                break
        self.tv, self.ta = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

    # -- straight legs ---------------------------------------------------------------------------------
    def _plan(self, origin, dest, v_origin: float = 0.0, v_end: float = 0.0, speed_xy: float | None = None) -> _Run:
        d = (dest[0] - origin[0], dest[1] - origin[1], dest[2] - origin[2])
        length = _norm(d)
        unit = (d[0] / length, d[1] / length, d[2] / length) if length > 1e-9 else (0.0, 0.0, 0.0)
        lim = self.p.leg_limits(unit, self.speed_xy if speed_xy is None else speed_xy, self.speed_up, self.speed_down)
        return _Run(plan_leg(length, lim, v_origin, v_end), origin, unit)

    def _turn_ok(self, this: _Run, nxt: _Run) -> bool:
        """Whether the blended turn, sampled half-way through the overlap, keeps within the corner's limits."""
        half = 0.5 * this.left
        p1, v1, a1 = this.motion(this.tau + half, from_end=True)
        p2, v2, a2 = nxt.motion(half)
        pos, vel, acc = _add(p1, p2), _add(v1, v2), _add(a1, a2)
        return (_norm(pos) < self.p.radius and _norm(vel) < min(this.leg.limits.speed, nxt.leg.limits.speed)
                and math.hypot(acc[0], acc[1]) < self.p.corner_accel and abs(acc[2]) < self.p.accel_z)

    def _advance_legs(self, prev: _Run | None, this: _Run, nxt: _Run | None, started: bool, fast: bool,
                      dtt: float) -> tuple[bool, bool]:
        """Advance the legs' clocks by dtt and set the target to their sum; (this leg finished, next started)."""
        pos, vel, acc = this.origin, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if prev is not None:  # the tail of the leg before, still slowing down
            prev.tau = min(prev.tau + dtt, prev.end)
            p, v, a = prev.motion(from_end=True)
            pos, vel, acc = _add(pos, p), _add(vel, v), _add(acc, a)
        this.tau = min(this.tau + dtt, this.end)
        p, v, a = this.motion()
        pos, vel, acc = _add(pos, p), _add(vel, v), _add(acc, a)
        finished = this.finished
        if fast and nxt is not None and not started:
            started = (this.tau >= this.leg.decel_start_s and this.left <= nxt.leg.accel_end_s
                       and self._turn_ok(this, nxt))
        if started and nxt is not None:
            nxt.tau = min(nxt.tau + dtt, nxt.end)
            p, v, a = nxt.motion()
            pos, vel, acc = _add(pos, p), _add(vel, v), _add(acc, a)
            finished = finished or nxt.tau >= this.left  # half-way through the turn
        self.tp, self.tv, self.ta = pos, vel, acc
        return finished, started

    # -- the mission ------------------------------------------------------------------------------------
    def fly(self, mission: Mission) -> "_Autopilot":
        navs, before, self.ignored = _walk(mission)
        self.navs = navs
        self.first_path = next(i for i, n in enumerate(navs) if n.kind in ("wp", "spline"))
        self.last_path = max(i for i, n in enumerate(navs) if n.kind in ("wp", "spline"))
        self.mission_start_s = self.mission_end_s = math.nan
        for speed_type, speed in before:
            self._set_speed(speed_type, speed)
        self.prev = self.this = self.next = self.spline = None
        self.next_started = False
        self.wp_dest = None  # the last waypoint's point: the next leg's origin
        for i, nav in enumerate(navs):
            if nav.kind == "takeoff":
                self._takeoff(nav)
                self.completed[nav.seq] = self.t
            elif nav.kind in ("rtl", "land"):
                self._finish(nav)
                break
            else:
                self._fly_waypoint(i)
        if math.isnan(self.mission_end_s):
            self.mission_end_s = self.t
        return self

    def _following(self, i: int) -> _Nav | None:
        """The nav command after navs[i] if the vehicle flies on to it without stopping, else None."""
        if self.navs[i].hold_s > 0 or i + 1 >= len(self.navs) or self.navs[i + 1].kind not in ("wp", "spline"):
            return None
        return self.navs[i + 1]

    def _resolve(self, nav: _Nav, ref) -> tuple[float, float, float]:
        """A nav command's point; lat/lon 0 or altitude 0 take `ref`'s."""
        x, y, z = (float(c) for c in nav.pos)
        if not math.isfinite(x):
            x, y = ref[0], ref[1]
        if not math.isfinite(z):
            z = ref[2]
        return (x, y, z)

    def _limits5(self) -> tuple[float, float, float, float, float]:
        return (self.speed_xy, self.speed_up, self.speed_down, self.p.wp_accel, self.p.accel_z)

    def _spline_end_vector(self, i: int, origin, dest):
        """A spline's tangent at its end: towards the next point from its origin if the next leg is a
        spline, along the next straight leg otherwise, zero where the vehicle stops."""
        nxt = self._following(i)
        if nxt is None:
            return (0.0, 0.0, 0.0)
        nd = self._resolve(nxt, dest)
        base = origin if nxt.kind == "spline" else dest
        return (nd[0] - base[0], nd[1] - base[1], nd[2] - base[2])

    def _start_leg(self, i: int) -> tuple[float, float, float]:
        """Make navs[i] the current leg, as the autopilot does when it starts a waypoint; its point."""
        nav = self.navs[i]
        origin = self.wp_dest if self.wp_dest is not None else self.stop_point
        if self.wp_dest is None:
            self._hold_target(origin)
        dest = self._resolve(nav, origin)
        if nav.kind == "spline":
            if self.spline is not None:
                v0 = tuple(self.spline.v1)
            elif self.this is not None:
                v0 = tuple(c * self.this.leg.length for c in self.this.unit)
            else:
                v0 = (0.0, 0.0, 0.0)
            self.spline = _Spline(origin, dest, v0, self._spline_end_vector(i, origin, dest), self._limits5())
            nxt = self._following(i)
            if nxt is not None and nxt.kind == "spline":
                nd = self._resolve(nxt, dest)
                after = _Spline(dest, nd, self.spline.v1, self._spline_end_vector(i + 1, dest, nd), self._limits5())
                self.spline.dest_speed_max = min(self.spline.dest_speed_max, after.origin_speed_max)
            self.prev = self.this = self.next = None
            self.next_started = False
            return dest
        if self.spline is not None:  # from a spline: the leg starts at the spline's speed
            self.this = self._plan(origin, dest, v_origin=_norm(self.tv))
            self.spline, self.prev = None, None
        elif self.next is not None and self.next_started and not self.next.finished:
            self.prev, self.this = self.this, self.next
        else:
            self.prev = self.this if self.this is not None and not self.this.finished else None
            self.this = self._plan(origin, dest)
        self.next, self.next_started = None, False
        nxt = self._following(i)
        if nxt is not None:
            nd = self._resolve(nxt, dest)
            if nxt.kind == "wp":
                self.next = self._plan(dest, nd)
            elif self.this.tau <= 0.0:  # slow down only to the speed the spline can start at
                after = _Spline(dest, nd, tuple(c * self.this.leg.length for c in self.this.unit),
                                self._spline_end_vector(i + 1, dest, nd), self._limits5())
                self.this = _Run(plan_leg(self.this.leg.length, self.this.leg.limits, self.this.leg.v_origin,
                                          after.origin_speed_max), self.this.origin, self.this.unit)
        return dest

    def _fly_waypoint(self, i: int) -> None:
        nav = self.navs[i]
        dest = self._start_leg(i)
        self.wp_dest = dest
        fast = self._following(i) is not None
        r2 = self.p.radius ** 2
        while True:
            dtt = self._track_dt()
            if self.spline is not None:
                self.tp, self.tv, finished = self.spline.advance(dtt, _norm(self.tv))
                self.ta = (0.0, 0.0, 0.0)  # no acceleration is fed forward on splines
            else:
                finished, self.next_started = self._advance_legs(self.prev, self.this, self.next, self.next_started,
                                                                 fast, dtt)
            self._step(nav.seq, self.speed_xy)
            if finished and (fast or (self.px - dest[0]) ** 2 + (self.py - dest[1]) ** 2
                             + (self.pz - dest[2]) ** 2 <= r2):
                break
        self.reached.setdefault(nav.seq, self.t)
        if i == self.first_path:
            self.in_mission = True
            self.mission_start_s = self.t
        if nav.hold_s > 0:
            self._hold_target(dest)
            self._wait(nav.hold_s, nav.seq, cmd=0.0)
        self.completed[nav.seq] = self.t
        if i == self.last_path:
            self.in_mission = False
            self.mission_end_s = self.t
        # The DO commands after the waypoint run now: they re-plan the legs already planned.
        for speed_type, speed in nav.after:
            self._set_speed(speed_type, speed)

    def _set_speed(self, speed_type: int, speed: float) -> None:
        """DO_CHANGE_SPEED: the new limit, and the legs planned so far re-planned for it."""
        if speed_type in (0, 1):  # air speed or ground speed: the same without wind
            self.speed_xy = max(speed, 0.1)
        elif speed_type == 2:
            self.speed_up = speed
        elif speed_type == 3:
            self.speed_down = speed
        else:
            return
        for run in (getattr(self, "this", None), getattr(self, "next", None)):
            if run is not None:
                lim = self.p.leg_limits(run.unit, self.speed_xy, self.speed_up, self.speed_down)
                run.leg = change_speed(run.leg, run.tau, lim.speed)
        if getattr(self, "spline", None) is not None:
            self.spline.limits = self._limits5()

    def _takeoff(self, nav: _Nav) -> None:
        """Spin up, climb; complete once within 0.1 m of the altitude (the vehicle still settling)."""
        alt = float(nav.pos[2]) if math.isfinite(nav.pos[2]) else 0.0
        self._hold_target((0.0, 0.0, 0.0))
        self._wait(self.af.spool_s, nav.seq, 0)
        self._vertical(alt, self.speed_up, self.p.accel_z, self.af.takeoff_decel_mps2, nav.seq, 0,
                       until=lambda: self.pz >= alt - 0.1)
        # The first leg starts where the vehicle would stop.
        self.stop_point = (self.px, self.py, self.pz + self.vz * abs(self.vz) / (2.0 * max(self.p.accel_z, 1e-3)))

    @property
    def stop_point(self):
        return getattr(self, "_stop_point", self.pos)

    @stop_point.setter
    def stop_point(self, value) -> None:
        self._stop_point = value

    def _finish(self, nav: _Nav) -> None:
        """RTL or LAND: fly there, (loiter,) descend, touch down, disarm."""
        p = self.p
        self.end_action = nav.kind
        self.in_mission = False
        if math.isnan(self.mission_end_s):
            self.mission_end_s = self.t
        here = self.pos
        self._hold_target(here)
        if nav.kind == "rtl":
            dist = math.hypot(here[0], here[1])
            min_alt = max(2.0, here[2] + max(0.0, p["RTL_CLIMB_MIN"] / 100.0))
            alt = max(p["RTL_ALT"] / 100.0, min_alt)
            if p["RTL_CONE_SLOPE"] >= 0.5:
                alt = min(alt, max(dist * p["RTL_CONE_SLOPE"], min_alt))
            alt = max(alt, here[2])
            self._vertical(alt, self.p.speed_up, p.accel_z, p.accel_z, nav.seq, 2)
            target = (0.0, 0.0, alt)
            speed = p["RTL_SPEED"] / 100.0 if p["RTL_SPEED"] > 0 else p.wp_speed
        else:
            target = self._resolve(nav, here)
            target = (target[0], target[1], here[2])
            speed = self.speed_xy
        start = self.tp
        if math.hypot(target[0] - start[0], target[1] - start[1]) > 1e-6:
            run = self._plan(start, (target[0], target[1], start[2]), speed_xy=speed)
            r2 = p.radius ** 2
            while True:
                finished, _ = self._advance_legs(None, run, None, False, False, self._track_dt())
                self._step(nav.seq, speed, 2)
                if finished and (self.px - target[0]) ** 2 + (self.py - target[1]) ** 2 <= r2:
                    break
        if nav.kind == "rtl":
            self._wait(p["RTL_LOIT_TIME"] / 1000.0, nav.seq, 2)
        fast = p["LAND_SPEED_HIGH"] / 100.0 if p["LAND_SPEED_HIGH"] > 0 else self.speed_down
        slow = abs(p["LAND_SPEED"]) / 100.0
        low = max(p["LAND_ALT_LOW"] / 100.0, 1.0)
        if self.tp[2] > low:
            self._vertical(low, max(fast, slow), p.accel_z, p.accel_z, nav.seq, 3, end_speed=slow)
        # The last metres at LAND_SPEED, to the ground.
        x, y, z = self.tp
        self.tv, self.ta = (0.0, 0.0, -slow), (0.0, 0.0, 0.0)
        while self.pz > 0.0:
            z -= slow * self.dt
            self.tp = (x, y, z)
            self._step(nav.seq, slow, 3)
        self._hold_target((x, y, 0.0))
        self._wait(self.af.disarm_s, nav.seq, 3)


def _plan_move(length: float, speed: float, accel_up: float, accel_down: float, jerk: float,
               end_speed: float = 0.0) -> Profile:
    """A 1-D move of `length`: up to `speed` with accel_up, down to end_speed with accel_down, jerk-limited."""
    tj = 0.05
    end_speed = min(end_speed, speed)

    def dist(v: float) -> float:
        return (shape(v, accel_up, jerk, tj).distance_m(0.0)
                + shape(max(v - end_speed, 0.0), accel_down, jerk, tj).distance_m(end_speed))

    peak = speed
    if dist(peak) > length:
        lo, hi = 0.0, speed
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if dist(mid) <= length else (lo, mid)
        peak = lo
    prof = Profile(0.0)
    prof.add_transition(shape(peak, accel_up, jerk, tj))
    cruise = length - dist(peak)
    if peak > 1e-9 and cruise > 0:
        prof.add_cruise(cruise / peak)
    prof.add_transition(shape(max(peak - end_speed, 0.0), accel_down, jerk, tj), -1.0)
    return prof


def fly(mission: Mission, config: ArduCopterConfig | None = None):
    """Fly `mission` from the ground at home as ArduCopter would; a sim.vehicle.Flight (see the module docstring)."""
    from sim.vehicle import Flight

    cfg = (config or ArduCopterConfig()).check()
    ap = _Autopilot(cfg).fly(mission)
    o = {k: np.asarray(v) for k, v in ap.out.items()}
    t = o["t"]
    pos = np.column_stack([o["x"], o["y"], o["z"]])
    vel = np.column_stack([o["vx"], o["vy"], o["vz"]])
    acc = np.column_stack([o["ax"], o["ay"], o["az"]])
    start, end = ap.mission_start_s, ap.mission_end_s
    # Phases: take-off until the first waypoint, the mission to leaving the last, return, landing.
    phase = np.where(t < start, 0, np.where(t < end, 1, np.where(o["phase"] == 3, 3, 2)))
    if ap.end_action == "none":
        phase = np.where(t < start, 0, 1)
    wps = [n for n in ap.navs if n.kind in ("wp", "spline")]
    reached = np.array([ap.reached.get(n.seq, np.nan) for n in wps])
    tau, ideal = mission_clock(mission, pos[:, :2], t, phase == 1, np.array([n.seq for n in wps]),
                               o["seq"].astype(int), ap.p.wp_speed, reached)
    steps = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
    return Flight(cfg, pos, vel, acc, o["cmd"], o["seq"].astype(int), phase.astype(int), tau, float(start), float(end),
                  float(t[-1] + cfg.dt_s), np.array([n.seq for n in wps]), reached, ideal, float(np.sum(steps)),
                  ap.ignored, ap.end_action)


def mission_clock(mission: Mission, xy: np.ndarray, t: np.ndarray, in_mission: np.ndarray, wp_seq: np.ndarray,
                  step_seq: np.ndarray, default_speed: float, arrive_s: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The mission's ideal clock (Mission.timeline) at the point of the path the vehicle has reached.

    Along a leg the clock runs from the ideal departure from its first waypoint to the ideal
    arrival at its last, by the vehicle's position projected on the leg it flies (the one ending
    at the waypoint it flies to, or a neighbour when strictly nearer), never going back. While
    the vehicle holds at a waypoint (from arrive_s, the flight's arrival there, for the hold
    time) the clock runs with the time spent there. Returns the clock per step (NaN outside the
    mission) and each waypoint's ideal arrival time.
    """
    try:
        tl = mission.timeline(default_speed_mps=default_speed)
    except Exception:  # a mission the ideal timeline cannot time has no clock
        return np.full(len(t), np.nan), np.full(len(wp_seq), np.nan)
    pts, ts, seqs = tl.positions_m, tl.t_s, tl.item_seq
    arrive = {}
    for q, s in zip(seqs, ts):
        arrive.setdefault(int(q), float(s))
    ideal = np.array([arrive.get(int(q), np.nan) for q in wp_seq])
    # The distinct waypoints (a hold repeats a point in the timeline): ideal arrival and departure.
    start = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0, axis=1)])
    first = np.flatnonzero(start)
    last = np.concatenate([first[1:] - 1, [len(pts) - 1]])
    P, S, t_arr, t_dep = pts[first], seqs[first], ts[first], ts[last]
    tau = np.full(len(t), np.nan)
    idx = np.flatnonzero(in_mission)
    if len(idx) == 0 or len(P) < 2:
        return tau, ideal
    seg = np.diff(P, axis=0)
    # The leg of each step: the one ending at the waypoint flown to; its neighbours are tried too.
    target = np.searchsorted(S, step_seq[idx], side="left")
    best = np.full(len(idx), np.inf)
    leg = np.zeros(len(idx), dtype=int)
    frac = np.zeros(len(idx))
    for shift in (0, 1, -1):  # the leg flown first: a neighbour wins only when strictly nearer (a reversal ties)
        m = np.clip(target - 1 + shift, 0, len(seg) - 1)
        u, dist = project_on_segments(xy[idx], P[m], seg[m])
        better = dist < best - 1e-9
        best, leg, frac = np.where(better, dist, best), np.where(better, m, leg), np.where(better, u, frac)
    clock = t_dep[leg] + frac * (t_arr[leg + 1] - t_dep[leg])
    # At a hold the clock runs with the time spent there (from the flight's arrival).
    if arrive_s is not None:
        held = {int(q): (float(a), float(arrive.get(int(q), np.nan))) for q, a in zip(wp_seq, arrive_s)}
        for j in np.flatnonzero(t_dep > t_arr):
            a_flown, _ = held.get(int(S[j]), (np.nan, np.nan))
            if not np.isfinite(a_flown):
                continue
            window = (t[idx] >= a_flown) & (t[idx] <= a_flown + (t_dep[j] - t_arr[j]))
            clock = np.where(window, np.minimum(t_arr[j] + (t[idx] - a_flown), t_dep[j]), clock)
    tau[idx] = np.maximum.accumulate(clock)
    return tau, ideal
