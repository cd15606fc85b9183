"""Jerk-limited motion along a line: the speed profiles an ArduCopter waypoint leg is flown with.

Units: metres, seconds (m/s, m/s^2, m/s^3). Written from ArduPilot's documented behaviour and
measured against its SITL; see sim.arducopter for how legs are chained.

A speed *transition* from v0 to v0 + dv raises the acceleration to a peak A and brings it back
to zero, symmetric in time: the jerk rises as a raised-cosine pulse of duration `tj`
(j = J/2 (1 - cos(pi t / tj))), holds at J for t2, falls as the mirrored pulse, so A = J (tj + t2)
after the ramp time tj + A/J; the acceleration holds at A for t4; then the same ramp with
-J brings it back to zero. So

    dv = A (tj + A/J + t4),   duration T = 2 (tj + A/J) + t4,   distance = (v0 + dv/2) T

(the acceleration is symmetric in time, so the speed is point-symmetric about the middle). The
fastest transition for dv under the limits (A <= accel, J <= jerk, pulses of `tj`) has t4 = 0
while dv is small and A = accel beyond. A *leg* of length L from rest to rest (or from an
origin speed) accelerates to the highest speed it can reach within L/2 (capped by the leg's
speed limit), cruises, and decelerates with the mirrored transition within the other half: a
short leg never reaches its speed limit (9 m legs: 2.56 m/s at ArduCopter's defaults, as flown).

`Profile` holds a motion as pieces of constant or raised-cosine jerk and evaluates position,
speed and acceleration at any time in closed form.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, replace

CONST, RISE, FALL = 0, 1, 2  # jerk constant; rising 0 -> J (raised cosine); falling J -> 0


@dataclass(frozen=True)
class Limits:
    """Kinematic limits of a leg: speed (m/s), acceleration (m/s^2), jerk (m/s^3) and the jerk pulse time tj (s)."""

    speed: float
    accel: float
    jerk: float
    pulse_s: float


@dataclass(frozen=True)
class Transition:
    """The shape of a speed transition by dv >= 0: jerk J, constant-jerk time t2, constant-acceleration time t4."""

    dv: float
    jerk: float
    t2: float
    t4: float
    tj: float

    @property
    def peak_accel(self) -> float:
        return self.jerk * (self.tj + self.t2)

    @property
    def ramp_s(self) -> float:
        """Time for the acceleration to rise from zero to its peak: 2 tj + t2."""
        return 2.0 * self.tj + self.t2 if self.dv > 0 else 0.0

    @property
    def duration_s(self) -> float:
        return 2.0 * self.ramp_s + self.t4 if self.dv > 0 else 0.0

    def distance_m(self, v0: float) -> float:
        return (v0 + 0.5 * self.dv) * self.duration_s


def shape(dv: float, accel: float, jerk: float, tj: float) -> Transition:
    """The fastest transition by dv >= 0 (m/s) with |a| <= accel, |j| <= jerk and jerk pulses of tj s.

    The pulse time tj is what the snap limit allows for the full jerk (snap = jerk pi / (2 tj)).
    A change too small for the full pulses is made with shorter ones at the same snap, as a
    multicopter does for a small step: two pulses of t' = (dv pi / (4 snap))^(1/3) each way.
    """
    if dv <= 1e-12:
        return Transition(0.0, 0.0, 0.0, 0.0, tj)
    j = min(jerk, accel / tj) if tj > 0 else jerk  # a ramp of two pulses alone reaches j tj
    # Peak acceleration with no constant-acceleration part: A (tj + A/j) = dv.
    a = 0.5 * j * (-tj + math.sqrt(tj * tj + 4.0 * dv / j))
    if a < j * tj:  # too small a change even for the two pulses at full jerk: shorter pulses
        snap = j * math.pi / (2.0 * tj)
        t_short = min(tj, (dv * math.pi / (4.0 * snap)) ** (1.0 / 3.0))
        return Transition(dv, dv / (2.0 * t_short * t_short), 0.0, 0.0, t_short)
    if a <= accel:
        return Transition(dv, j, a / j - tj, 0.0, tj)
    return Transition(dv, j, accel / j - tj, dv / accel - (tj + accel / j), tj)


def reachable_dv(v0: float, dv_cap: float, budget_m: float, lim: Limits) -> float:
    """The largest speed change <= dv_cap whose fastest transition from v0 fits in budget_m metres."""
    if dv_cap <= 0 or budget_m <= 0:
        return 0.0
    full = shape(dv_cap, lim.accel, lim.jerk, lim.pulse_s)
    if full.distance_m(v0) <= budget_m:
        return dv_cap
    lo, hi = 0.0, dv_cap
    for _ in range(50):  # distance grows with dv: bisection to ~1e-15 of dv_cap
        mid = 0.5 * (lo + hi)
        if shape(mid, lim.accel, lim.jerk, lim.pulse_s).distance_m(v0) <= budget_m:
            lo = mid
        else:
            hi = mid
    return lo


class Profile:
    """A 1-D motion from s = 0 at t = 0: pieces of constant or raised-cosine jerk, then at rest (or coasting).

    Built with add(); evaluated with at(t) -> (s, v, a). Times before 0 are the start state;
    after the last piece the motion continues with the final speed and zero acceleration.
    """

    __slots__ = ("_t0", "_dur", "_kind", "_j", "_s0", "_v0", "_a0", "marks")

    def __init__(self, v0: float = 0.0):
        self._t0 = [0.0]
        self._dur = [0.0]
        self._kind = [CONST]
        self._j = [0.0]
        self._s0 = [0.0]
        self._v0 = [v0]
        self._a0 = [0.0]
        self.marks: dict[str, float] = {}  # named times (accel_end, cruise_end, ...)

    # -- building ---------------------------------------------------------------------------
    @property
    def end_s(self) -> float:
        return self._t0[-1] + self._dur[-1]

    def end_state(self) -> tuple[float, float, float]:
        return _eval(self._kind[-1], self._dur[-1], self._j[-1], self._dur[-1], self._s0[-1], self._v0[-1], self._a0[-1])

    def add(self, kind: int, duration: float, jerk: float) -> "Profile":
        if duration <= 0:
            return self
        s, v, a = self.end_state()
        self._t0.append(self.end_s)
        self._dur.append(duration)
        self._kind.append(kind)
        self._j.append(jerk)
        self._s0.append(s)
        self._v0.append(v)
        self._a0.append(a)
        return self

    def add_transition(self, tr: Transition, sign: float = 1.0) -> "Profile":
        """Append a speed transition (up for sign +1, down for -1)."""
        if tr.dv <= 0:
            return self
        j = sign * tr.jerk
        self.add(RISE, tr.tj, j).add(CONST, tr.t2, j).add(FALL, tr.tj, j)
        self.add(CONST, tr.t4, 0.0)
        self.add(RISE, tr.tj, -j).add(CONST, tr.t2, -j).add(FALL, tr.tj, -j)
        self._snap_accel()
        return self

    def add_cruise(self, duration: float) -> "Profile":
        return self.add(CONST, duration, 0.0)

    def _snap_accel(self) -> None:
        """Zero the rounding left in the acceleration at the end of a transition."""
        s, v, _ = self.end_state()
        self._t0.append(self.end_s)
        self._dur.append(0.0)
        self._kind.append(CONST)
        self._j.append(0.0)
        self._s0.append(s)
        self._v0.append(v)
        self._a0.append(0.0)

    # -- evaluating ---------------------------------------------------------------------------
    def at(self, t: float) -> tuple[float, float, float]:
        """Position (m), speed (m/s) and acceleration (m/s^2) at time t (s)."""
        i = bisect_right(self._t0, t) - 1
        if i < 0:
            return self._s0[0], self._v0[0], self._a0[0]
        tau = t - self._t0[i]
        d = self._dur[i]
        if tau >= d:
            s, v, a = _eval(self._kind[i], d, self._j[i], d, self._s0[i], self._v0[i], self._a0[i])
            if i == len(self._t0) - 1:  # past the end: coast at the final speed
                return s + v * (tau - d), v, 0.0
            return s, v, a
        return _eval(self._kind[i], tau, self._j[i], d, self._s0[i], self._v0[i], self._a0[i])

    def copy_until(self, t: float) -> "Profile":
        """A new profile equal to this one up to time t and ending there (at that instant's state)."""
        p = Profile(self._v0[0])
        p.marks = {k: v for k, v in self.marks.items() if v <= t}
        i = max(bisect_right(self._t0, t) - 1, 0)
        p._t0, p._dur, p._kind = self._t0[:i + 1], self._dur[:i + 1], self._kind[:i + 1]
        p._j, p._s0, p._v0, p._a0 = self._j[:i + 1], self._s0[:i + 1], self._v0[:i + 1], self._a0[:i + 1]
        p._dur[-1] = max(0.0, min(p._dur[-1], t - p._t0[-1]))
        return p


def _eval(kind: int, t: float, j: float, d: float, s0: float, v0: float, a0: float) -> tuple[float, float, float]:
    """State after time t into a piece of duration d with jerk parameter j, from (s0, v0, a0)."""
    if kind == CONST or d <= 0:
        return (s0 + t * (v0 + t * (0.5 * a0 + t * j / 6.0)), v0 + t * (a0 + 0.5 * j * t), a0 + j * t)
    b = math.pi / d
    h = 0.5 * j
    sb, cb = math.sin(b * t), math.cos(b * t)
    if kind == RISE:
        a = a0 + h * (t - sb / b)
        v = v0 + a0 * t + h * (0.5 * t * t + (cb - 1.0) / (b * b))
        s = s0 + v0 * t + 0.5 * a0 * t * t + h * (t ** 3 / 6.0 - t / (b * b) + sb / b ** 3)
    else:
        a = a0 + h * (t + sb / b)
        v = v0 + a0 * t + h * (0.5 * t * t + (1.0 - cb) / (b * b))
        s = s0 + v0 * t + 0.5 * a0 * t * t + h * (t ** 3 / 6.0 + t / (b * b) - sb / b ** 3)
    return s, v, a


# ----------------------------------------------------------------------------------------------
# Legs.


@dataclass(frozen=True)
class Leg:
    """A straight leg's motion: its length, limits and speeds, and the profile along it.

    speed_max is the speed limit the leg was planned (or re-planned) with; cruise the speed its
    profile reaches. marks in the profile: accel_end (end of the speed-up), cruise_end (start of
    the slow-down, also the end of any speed change), accel_hold_end (end of the speed-up's
    constant acceleration).
    """

    length: float
    limits: Limits
    v_origin: float
    v_end: float
    cruise: float
    profile: Profile

    @property
    def duration_s(self) -> float:
        return self.profile.end_s

    @property
    def accel_end_s(self) -> float:
        return self.profile.marks["accel_end"]

    @property
    def decel_start_s(self) -> float:
        return self.profile.marks["cruise_end"]


def plan_leg(length: float, lim: Limits, v_origin: float = 0.0, v_end: float = 0.0) -> Leg:
    """A leg of `length` m: from v_origin up to the fastest speed reachable in half the leg (at most
    lim.speed), cruise, and down to v_end in the other half."""
    v_origin = min(max(v_origin, 0.0), lim.speed)
    half = 0.5 * length
    up = reachable_dv(v_origin, lim.speed - v_origin, half, lim)
    peak = v_origin + up
    v_end = min(max(v_end, 0.0), peak)
    down = reachable_dv(v_end, peak - v_end, half, lim)
    if v_end + down < peak - 1e-9:  # the slow-down is what limits: lower the peak to what it can shed
        peak = v_end + down
        up = max(peak - v_origin, 0.0)
    return _assemble(length, lim, v_origin, peak, v_end, Profile(v_origin))


def _assemble(length: float, lim: Limits, v_from: float, peak: float, v_end: float, prof: Profile,
              hold_mark: bool = True) -> Leg:
    """Append to `prof` (at speed v_from, zero acceleration): the transition to `peak`, the cruise,
    and the slow-down to v_end, so that the whole profile covers `length`."""
    s0 = prof.end_state()[0]
    up = shape(abs(peak - v_from), lim.accel, lim.jerk, lim.pulse_s)
    if hold_mark:
        prof.marks["accel_hold_end"] = prof.end_s + up.ramp_s + up.t4
    prof.add_transition(up, 1.0 if peak >= v_from else -1.0)
    prof.marks["accel_end"] = prof.end_s
    down = shape(peak - v_end, lim.accel, lim.jerk, lim.pulse_s)
    d_up = prof.end_state()[0] - s0
    cruise_len = length - s0 - d_up - down.distance_m(v_end)
    if peak > 1e-9 and cruise_len > 0:
        prof.add_cruise(cruise_len / peak)
    prof.marks["cruise_end"] = prof.end_s
    prof.add_transition(down, -1.0)
    return Leg(length, lim, prof._v0[0], v_end, peak, prof)


def change_speed(leg: Leg, t: float, speed: float) -> Leg:
    """The leg re-planned at time t (s into it) for the new speed limit (m/s), as the autopilot does
    when a DO_CHANGE_SPEED arrives while the leg is flown.

    Not started (t <= 0): planned anew. Slowing down already: unchanged. Still in the speed-up's
    constant acceleration, to a lower speed: the speed-up ends at the new speed (or the lowest it
    still can). Otherwise a speed change is added from the end of the speed-up (or now) if the
    cruise left is long enough (12 jerk pulses at the cruise speed) and within half of it, then
    the slow-down from the new speed.
    """
    lim = replace(leg.limits, speed=speed)
    if abs(speed - leg.limits.speed) < 1e-9:
        return leg
    if t <= 0:
        return plan_leg(leg.length, lim, leg.v_origin, leg.v_end)
    prof = leg.profile
    if t >= leg.decel_start_s:
        return Leg(leg.length, lim, leg.v_origin, leg.v_end, leg.cruise, prof)
    hold_end = prof.marks.get("accel_hold_end", 0.0)
    if t <= hold_end and speed < leg.cruise and leg.cruise > leg.v_origin:
        # Cutting the constant acceleration now leaves the speed-up at least this fast:
        a_peak = prof.at(t)[2]
        lowest = leg.cruise - max(a_peak, 0.0) * (hold_end - t)
        target = max(speed, lowest, leg.v_origin)
        start = prof.copy_until(0.0)
        return _assemble(leg.length, lim, leg.v_origin, target, leg.v_end, start)
    t_s = max(t, leg.accel_end_s)
    s_s, v_s, _ = prof.at(t_s)
    left = leg.length - s_s  # to cover from t_s: the change, the cruise, the slow-down

    def slow_down(v: float) -> float:
        return shape(v - leg.v_end, lim.accel, lim.jerk, lim.pulse_s).distance_m(leg.v_end)

    rest = left - slow_down(v_s)  # the cruise left at the present speed
    if v_s <= 1e-9 or rest / v_s <= 12.0 * lim.pulse_s:
        return Leg(leg.length, lim, leg.v_origin, leg.v_end, leg.cruise, prof)
    if speed > v_s:
        target = min(speed, rest / (12.0 * lim.pulse_s))
        new = v_s + reachable_dv(v_s, max(target - v_s, 0.0), 0.5 * rest, lim)

        def fits(v: float) -> bool:  # the faster slow-down must still fit
            return shape(v - v_s, lim.accel, lim.jerk, lim.pulse_s).distance_m(v_s) + slow_down(v) <= left

        if not fits(new):
            lo, hi = v_s, new
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if fits(mid) else (lo, mid)
            new = lo
    else:
        new = v_s - reachable_dv(speed, v_s - speed, 0.5 * rest, lim)
    start = prof.copy_until(t_s)
    start.marks.pop("cruise_end", None)
    start.marks["accel_end"] = leg.accel_end_s
    out = _assemble(leg.length, lim, v_s, new, leg.v_end, start, hold_mark=False)
    out.profile.marks["accel_end"] = leg.accel_end_s
    return Leg(leg.length, lim, leg.v_origin, leg.v_end, new, out.profile)
