"""A real flight's track from a MAVLink telemetry log (.tlog, as MAVProxy, QGroundControl and sim.sitl write).

Units: metres, seconds, m/s, m/s^2; positions east/north/up from home (up: height above home).

A .tlog is a stream of MAVLink packets, each after an 8-byte big-endian UNIX time in
microseconds (the ground station's clock at reception). The vehicle's own clock,
``time_boot_ms``, is what times the track here: SITL may run faster than the wall clock, and
a radio link delays packets. The track is GLOBAL_POSITION_INT (position from lat/lon and the
height above home, velocity from vx/vy/vz), one sample per packet, from the vehicle heard first
(or `system`). Home is the vehicle's HOME_POSITION when the log has one, else `home`, else the
first position with the vehicle on the ground. ArduCopter's "Reached command #N" texts give when
each mission item was completed.

`to_flight` resamples the track at a fixed step into a sim.vehicle.Flight, so the replay's
evaluation (power, links, schedule, planned vs flown) runs on a real flight as on a simulated one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mavlink_bridge.geodesy import Home, geodetic_to_local
from sim.errors import LogFileError
from sim.vehicle import FixedStep


@dataclass
class Track:
    """What a telemetry log says of one vehicle's flight.

    t_s: (n,) the vehicle's clock, s (time_boot_ms / 1000). position_m / velocity_mps: (n, 3) ENU.
    home: where east/north/up are measured from. reached_s: mission seq -> time completed.
    armed_s: (first armed, last armed) times, or None. texts: (time, STATUSTEXT) in order.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    home: Home
    reached_s: dict[int, float] = field(default_factory=dict)
    armed_s: tuple[float, float] | None = None
    texts: list[tuple[float, str]] = field(default_factory=list)


def read_tlog(path: str | Path, home: Home | None = None, system: int | None = None) -> Track:
    """Read a .tlog into a Track (see the module docstring); LogFileError when it holds no position."""
    from pymavlink import mavutil  # it reads MAVLink 1 and 2 frames alike

    path = Path(path)
    if not path.is_file():
        raise LogFileError(f"{path}: not found" if not path.exists() else f"{path}: not a file")
    try:
        log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
    except Exception:  # pymavlink's indexer fails inside itself on bytes that only look like frames
        raise LogFileError(f"{path}: not a MAVLink telemetry log (pymavlink cannot index its frames)") from None
    rows, texts, reached = [], [], {}
    clock_ms = 0
    home_msg = None
    armed_first = armed_last = None
    try:
        while True:
            msg = log.recv_match(blocking=False)
            if msg is None:
                break
            kind = msg.get_type()
            if kind in ("BAD_DATA", "BAD_SIGNATURE"):
                continue
            src = msg.get_srcSystem()
            if kind == "HEARTBEAT" and getattr(msg, "autopilot", 8) == 8:  # a ground station's
                continue
            if system is None and kind in ("HEARTBEAT", "GLOBAL_POSITION_INT"):
                system = src
            if src != system:
                continue
            if hasattr(msg, "time_boot_ms"):
                clock_ms = max(clock_ms, int(msg.time_boot_ms))
            t = clock_ms / 1000.0
            if kind == "GLOBAL_POSITION_INT":
                rows.append((msg.time_boot_ms / 1000.0, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt / 1000.0,
                             msg.relative_alt / 1000.0, msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0))
            elif kind == "HOME_POSITION":
                home_msg = msg
            elif kind == "STATUSTEXT":
                text = msg.text.rstrip("\x00")
                texts.append((t, text))
                if text.startswith("Reached command #"):
                    try:
                        reached.setdefault(int(text.split("#", 1)[1].split()[0]), t)
                    except ValueError:
                        pass
            elif kind == "HEARTBEAT":
                if msg.base_mode & 128:
                    armed_first = t if armed_first is None else armed_first
                    armed_last = t
    except Exception as exc:
        raise LogFileError(f"{path}: unreadable telemetry ({exc})") from None
    if not rows:
        raise LogFileError(f"{path}: no GLOBAL_POSITION_INT from the vehicle (not a vehicle's telemetry log?)")
    a = np.array(sorted(set(rows)))  # by time; repeated packets once
    keep = np.concatenate([[True], np.diff(a[:, 0]) > 0])
    a = a[keep]
    if home is None:
        if home_msg is not None:
            home = Home(home_msg.latitude * 1e-7, home_msg.longitude * 1e-7, home_msg.altitude / 1000.0)
        else:
            ground = int(np.argmin(np.abs(a[:, 4]) + 1e3 * (np.arange(len(a)) > 0)))  # the first fix
            home = Home(float(a[ground, 1]), float(a[ground, 2]), float(a[ground, 3] - a[ground, 4]))
    e, n = geodetic_to_local(a[:, 1], a[:, 2], home)
    pos = np.column_stack([e, n, a[:, 4]])
    vel = np.column_stack([a[:, 6], a[:, 5], -a[:, 7]])  # NED cm/s -> ENU m/s
    armed = (armed_first, armed_last) if armed_first is not None else None
    return Track(a[:, 0], pos, vel, home, reached, armed, texts)


def to_flight(track: Track, mission=None, plan=None, rate_hz: float = 20.0, start_s: float | None = None,
              end_s: float | None = None):
    """The track as a sim.vehicle.Flight sampled at rate_hz, from start_s (default: arming) to end_s
    (default: disarming), with accelerations from the velocities (smoothed over 0.25 s).

    Phases: with `mission`, take-off until its first path waypoint is reached, the mission until
    its last path waypoint is completed, then return and landing (the descent); without one,
    with `plan`, the mission is the time spent at the plan's altitude, from leaving its first
    position to the last stop. mission_time_s (the plan's clock at the point of the path
    reached) comes from the mission's waypoints, else from the plan's own path.
    """
    from sim.arducopter import mission_clock
    from sim.vehicle import Flight

    lo = track.armed_s[0] if start_s is None and track.armed_s else (start_s if start_s is not None else track.t_s[0])
    hi = track.armed_s[1] if end_s is None and track.armed_s else (end_s if end_s is not None else track.t_s[-1])
    lo, hi = max(lo, track.t_s[0]), min(hi, track.t_s[-1])
    if hi - lo < 1.0:
        raise LogFileError(f"telemetry: the flight lasts {hi - lo:.1f} s between arming and disarming: nothing to review")
    dt = 1.0 / rate_hz
    t_abs = np.arange(lo, hi, dt)
    pos = np.column_stack([np.interp(t_abs, track.t_s, track.position_m[:, i]) for i in range(3)])
    vel = np.column_stack([np.interp(t_abs, track.t_s, track.velocity_mps[:, i]) for i in range(3)])
    acc = np.gradient(vel, dt, axis=0)
    w = max(1, int(round(0.25 / dt)))
    if w > 1:
        kernel = np.ones(w) / w
        acc = np.column_stack([np.convolve(acc[:, i], kernel, mode="same") for i in range(3)])
    t = t_abs - lo
    n = len(t)
    phase = np.zeros(n, dtype=int)
    seq = np.zeros(n, dtype=int)
    wp_seq = np.zeros(0, dtype=int)
    reached = np.zeros(0)
    if mission is not None:
        wps = mission.nav_waypoints
        wp_seq = np.array([it.seq for it in wps])
        # ArduCopter says "Reached command #N" when a waypoint is done, its hold (whole seconds) over.
        holds = np.array([math.floor(it.param1) if it.param1 > 0 else 0.0 for it in wps])
        reached = np.array([track.reached_s.get(int(s), np.nan) - lo for s in wp_seq]) - holds
        if np.all(np.isnan(reached)):
            raise LogFileError("telemetry: no 'Reached command' for any of the mission's waypoints: "
                               "is it the log of this mission's flight?")
        start = float(reached[0]) if np.isfinite(reached[0]) else float(np.nanmin(reached))
        end = float(np.nanmax(reached + holds))
    elif plan is not None:
        h = plan.scenario.altitude_m
        high = pos[:, 2] >= h - 1.0
        moving = np.hypot(vel[:, 0], vel[:, 1]) > 0.5
        at_alt = np.flatnonzero(high)
        if len(at_alt) == 0:
            raise LogFileError(f"telemetry: the vehicle never reached the plan's altitude {h:g} m")
        going = np.flatnonzero(high & moving)
        start = float(t[going[0]]) if len(going) else float(t[at_alt[0]])
        end = float(t[going[-1]]) if len(going) else float(t[at_alt[-1]])
    else:
        start, end = 0.0, float(t[-1])
    phase = np.where(t < start, 0, np.where(t <= end, 1, 2))
    descending = (t > end) & (vel[:, 2] < -0.3)
    if descending.any():
        phase = np.where((t >= t[np.flatnonzero(descending)[0]]) & (phase == 2), 3, phase)
    in_mission = phase == 1
    if mission is not None:
        # The item flown to: the first waypoint not yet completed.
        done = np.where(np.isfinite(reached), reached + holds, np.inf)
        k = np.searchsorted(np.sort(done), t, side="right")
        seq = wp_seq[np.clip(k, 0, len(wp_seq) - 1)]
        tau, ideal = mission_clock(mission, pos[:, :2], t, in_mission, wp_seq, seq, 10.0, reached)
    elif plan is not None:
        tau = _plan_clock(plan, pos[:, :2], in_mission)
        ideal = np.zeros(0)
    else:
        tau, ideal = np.full(n, np.nan), np.zeros(0)
    steps = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
    cfg = TelemetryConfig(rate_hz)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    return Flight(cfg, pos, vel, acc, speed, seq, phase.astype(int), tau, start, end, float(t[-1] + dt), wp_seq,
                  reached, ideal, float(np.sum(steps)), (), "logged")


def _plan_clock(plan, xy: np.ndarray, in_mission: np.ndarray) -> np.ndarray:
    """The plan's clock at the point of its path the vehicle has reached (projection, never back)."""
    q = np.asarray(plan.positions_m, dtype=float)
    seg = np.diff(q, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    t_plan = np.arange(len(q)) * plan.dt_s
    tau = np.full(len(xy), np.nan)
    idx = np.flatnonzero(in_mission)
    j = 0
    best = 0.0
    for k in idx:  # a forward search keeps the projection on the part of the path being flown
        p = xy[k]
        cand = (math.inf, j, best)
        for m in range(j, min(j + 6, len(seg))):
            l2 = max(seg_len[m] ** 2, 1e-18)
            u = min(max(float((p - q[m]) @ seg[m]) / l2, 0.0), 1.0)
            d = float(np.linalg.norm(p - (q[m] + u * seg[m])))
            if d < cand[0]:
                cand = (d, m, cum[m] + u * seg_len[m])
        j = cand[1]
        best = max(best, cand[2])
        tau[k] = float(np.interp(best, cum, t_plan))
    return tau


@dataclass(frozen=True)
class TelemetryConfig(FixedStep):
    """The 'vehicle' of a logged flight: only its sampling (what the replay's evaluation needs)."""

    rate_hz: float
    name: str = "telemetry log"

    @property
    def accel_mps2(self) -> float:
        return math.nan

    def describe(self) -> dict:
        return {"vehicle": self.name, "rate_hz": self.rate_hz}
