"""Replay: the vehicle flies the mission; each step's power and links come from `planner`'s models.

Units: metres, seconds, watts, joules, bit/s; EE in bits per joule.

Per step k (t = k dt, dt = 1/rate):

- Propulsion power: planner.power.propulsion_power (exact GPECM, kappa with a.v) of the
  horizontal velocity and acceleration, plus a climb term. **Climb model:** climbing at v_z > 0
  costs the rate of potential energy gain, climb_w = W v_z (W the weight, N); descending costs
  nothing extra and recovers nothing (climb_w = 0), and the vertical acceleration of the brief
  take-off and landing transients (<= WPNAV_ACCEL_Z) is neglected. total_w = blade + induced +
  parasite + climb.
- Links: planner.channel.snr of every user from the vehicle's actual position and height above
  home (clamped to at least 1 m, the reference distance of the path loss), snr_db =
  10 log10(SNR), rate_bps = B log2(1 + SNR).
- Schedule: with a plan, the user the plan serves at the point of the mission the vehicle has
  reached (Flight.mission_time_s, the mission's ideal clock mapped by progress along each leg,
  gives the plan slot floor(t / slot_s)); without one, the best schedule for the flown path.
  The best schedule is always computed too: the scheduling LP (planner.scheduling.schedule_lp)
  over the flown mission in bins of the plan's slot (1 s without a plan), on each bin's mean
  spectral efficiency, rounded to one user per bin.
- Energy integrates total_w with the left rectangle rule: E = sum_k P_k dt.

The EE comparison with the plan covers what the plan models: the mission phase, from reaching
the first waypoint to leaving the last, without take-off, return and landing. The difference
EE_flown - EE_planned is split into four terms that add up to it exactly, substituting one
factor at a time: `timing` (the plan's positions and schedule held for the flown time of each
slot), `path_error` (flown positions instead of planned ones), `speed_profile` (energy at zero
acceleration, flown speeds against planned ones) and `acceleration` (the energy of the
accelerations: the start from rest, speed changes, corners).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavlink_bridge.mission import Mission, project_on_segments
from planner.channel import snr as channel_snr
from planner.params import Scenario, load_scenario
from planner.plan import Plan
from planner.power import PowerBreakdown, propulsion_power
from planner.scheduling import round_schedule, schedule_lp
from sim.errors import SimOptionError
from sim.vehicle import PHASES, Flight

#: WPNAV_ACCEL's default, used when neither the plan nor the scenario sets an acceleration limit.
DEFAULT_ACCEL_MPS2 = 2.5
#: Below this height (m) the path loss is taken at this distance (the reference distance of rho0).
MIN_LINK_DISTANCE_M = 1.0


def default_accel(plan: Plan | None, scenario: Scenario | None) -> tuple[float, str]:
    """The horizontal acceleration limit to fly with when none is given, m/s^2, and where it came from.

    The scenario's max_accel_mps2 when it sets one (the plan's scenario first); else, with a
    plan, the largest |a| along the planned path (rounded up to 0.01 m/s^2), so the vehicle can
    fly what was planned: the paper's plan has no limit and reaches 5.22 m/s^2, which a stock
    ArduCopter (WPNAV_ACCEL 2.5 m/s^2) cannot; else WPNAV_ACCEL's default, 2.5 m/s^2. The plan's
    last slot is left out: a[N-1] is the plan's convention of stopping dead within one slot at
    q[N] (16.6 m/s^2 in the paper's plan), not an acceleration of its path. On the paper's
    mission the flown EE is best near this value: a lower limit loses time to every speed
    change, a higher one spends energy on harder accelerations.
    """
    for source, sc in (("plan scenario max_accel_mps2", plan.scenario if plan else None),
                       ("scenario max_accel_mps2", scenario)):
        if sc is not None and sc.max_accel_mps2 is not None:
            return float(sc.max_accel_mps2), source
    if plan is not None:
        peak = float(np.max(np.linalg.norm(plan.accelerations_mps2[:-1], axis=1), initial=0.0))
        return max(math.ceil(peak * 100.0) / 100.0, DEFAULT_ACCEL_MPS2), "plan peak |a|"
    return DEFAULT_ACCEL_MPS2, "WPNAV_ACCEL default"


@dataclass
class Replay:
    """A flown mission and its per-step evaluation (arrays over the n steps of `flight`)."""

    mission: Mission
    scenario: Scenario
    flight: Flight
    power: PowerBreakdown
    climb_w: np.ndarray  # (n,)
    total_w: np.ndarray  # (n,) blade + induced + parasite + climb
    snr_db: np.ndarray  # (n, K)
    rate_bps: np.ndarray  # (n, K)
    scheduled: np.ndarray  # (n,) user served, -1 for none
    best: np.ndarray  # (n,) user of the best schedule for the flown path, -1 outside the mission
    plan: Plan | None = None
    accel_source: str = ""
    results: dict[str, Any] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return self.flight.n_steps


def _segment_distance(points: np.ndarray, path: np.ndarray, near: np.ndarray, half: int = 6) -> np.ndarray:
    """Distance (m) from each of points (n, 2) to the polyline path (M, 2).

    Only the segments near[i] - half .. near[i] + half are searched for point i (near: the
    segment the point is expected by, from the mission's progress), so the cost is linear.
    """
    if len(points) == 0:
        return np.zeros(0)
    a, d = path[:-1], np.diff(path, axis=0)
    j = np.clip(np.asarray(near)[:, None] + np.arange(-half, half + 1)[None, :], 0, len(a) - 1)
    return np.min(project_on_segments(points[:, None, :], a[j], d[j])[1], axis=1)


def _farthest_from_polyline(points: np.ndarray, line: np.ndarray, spacing_m: float = 0.5) -> float:
    """max over points of the exact distance to the polyline `line`, m.

    The polyline is sampled every spacing_m or closer (a KD-tree over the samples): a point's
    nearest sample is at most spacing_m / 2 farther than the line, so only the points whose
    nearest sample comes within spacing_m / 2 of the worst can hold the maximum. For those, the
    segments of every sample within (nearest sample + spacing_m / 2) contain the closest point
    of the line, and their exact distances decide.
    """
    from scipy.spatial import cKDTree

    if len(points) == 0 or len(line) == 0:
        return 0.0
    if len(line) == 1:
        return float(np.max(np.hypot(*(points - line[0]).T)))
    a, d = line[:-1], np.diff(line, axis=0)
    n = np.maximum(np.ceil(np.hypot(*d.T) / spacing_m).astype(int), 1)
    seg = np.repeat(np.arange(len(a)), n + 1)
    first = np.concatenate([[0], np.cumsum(n + 1)[:-1]])
    u = (np.arange(len(seg)) - first[seg]) / n[seg]  # 0, 1/n, ..., 1 along each segment
    samples = a[seg] + u[:, None] * d[seg]
    tree = cKDTree(samples)
    near, _ = tree.query(points)
    half = 0.5 * spacing_m + 1e-9
    cand = np.flatnonzero(near >= near.max() - half)
    worst = 0.0
    for i, hits in zip(cand, tree.query_ball_point(points[cand], near[cand] + half)):
        js = np.unique(seg[hits])
        worst = max(worst, float(np.min(project_on_segments(points[i], a[js], d[js])[1])))
    return worst


def max_deviation_m(track: np.ndarray, path: np.ndarray) -> float:
    """The largest distance between a flown track (n, 2) and a planned path q[0..N] (M, 2), both ways, m.

    Every track point to the nearest segment of the path, and every planned position to the
    nearest segment of the track (a corner the vehicle cut far inside, or a point it never came
    near, counts as well as a point it strayed to).
    """
    track = np.asarray(track, dtype=float)
    path = np.asarray(path, dtype=float)
    thin = track[:: max(1, len(track) // 4000)]  # every step to 4000 points: at most ~1 m apart
    if len(track) and (len(thin) == 0 or not np.array_equal(thin[-1], track[-1])):
        thin = np.vstack([thin, track[-1:]])
    return max(_farthest_from_polyline(thin, path), _farthest_from_polyline(path, thin))


def _best_schedule(flight: Flight, rate_se: np.ndarray, bin_s: float) -> np.ndarray:
    """Rounded LP schedule over the mission phase in bins of bin_s, as a user per step (-1 outside)."""
    best = np.full(flight.n_steps, -1)
    idx = np.flatnonzero(flight.in_phase("mission"))
    if len(idx) == 0:
        return best
    per_bin = max(1, int(round(bin_s / flight.dt_s)))
    bins = (idx - idx[0]) // per_bin
    n_bins = int(bins[-1]) + 1
    k = rate_se.shape[1]
    sums = np.zeros((n_bins, k))
    np.add.at(sums, bins, rate_se[idx])
    counts = np.bincount(bins, minlength=n_bins)[:, None]
    alpha, _ = schedule_lp(sums / counts)
    best[idx] = round_schedule(alpha)[bins]
    return best


def vehicle_config(config=None, plan: Plan | None = None, scenario: Scenario | None = None,
                   accel_mps2: float | None = None):
    """The vehicle to fly with and where its acceleration limit came from.

    config: an ArduCopterConfig (the default: ArduCopter's waypoint controller, sim.arducopter)
    or a VehicleConfig (the ideal vehicle, sim.vehicle). accel_mps2 replaces the acceleration
    limit (WPNAV_ACCEL for ArduCopter); for the ideal vehicle, when None, default_accel's choice.
    """
    from sim.arducopter import ArduCopterConfig

    config = ArduCopterConfig() if config is None else config
    if accel_mps2 is not None and (isinstance(accel_mps2, bool) or not (isinstance(accel_mps2, (int, float))
                                                                     and math.isfinite(accel_mps2) and accel_mps2 > 0)):
        raise SimOptionError(f"--accel: must be a positive number of m/s^2, got {accel_mps2!r}")
    if isinstance(config, ArduCopterConfig):
        if accel_mps2 is None:
            return config, "WPNAV_ACCEL"
        params = config.params.with_values({"WPNAV_ACCEL": float(accel_mps2) * 100.0})
        return dataclasses.replace(config, params=params), "option"
    if accel_mps2 is None:
        accel_mps2, source = default_accel(plan, scenario)
    else:
        source = "option"
    return dataclasses.replace(config, accel_mps2=float(accel_mps2)), source


def replay(mission: Mission, plan: Plan | None = None, scenario: Scenario | None = None,
           config=None, accel_mps2: float | None = None) -> Replay:
    """Fly `mission` and evaluate it.

    plan: the plan the mission was exported from (its schedule is served, its EE compared);
    scenario: users, airframe and link (default: the plan's, else the paper's); config: the
    vehicle, ArduCopter's waypoint controller by default or the ideal vehicle (see
    vehicle_config); accel_mps2: its horizontal acceleration limit, m/s^2.
    """
    cfg, source = vehicle_config(config, plan, scenario, accel_mps2)
    flight = cfg.fly(mission)
    return evaluate(flight, mission, plan, scenario, source)


def evaluate(flight: Flight, mission: Mission, plan: Plan | None = None, scenario: Scenario | None = None,
             accel_source: str = "") -> Replay:
    """Power, links, schedule and results of a flight (simulated, or read from a telemetry log)."""
    sc = scenario if scenario is not None else (plan.scenario if plan is not None else load_scenario())
    af = sc.airframe
    vel, acc = flight.velocity_mps, flight.acceleration_mps2
    power = propulsion_power(af, vel[:, :2], acc[:, :2], "gpecm")
    climb = af.weight_n * np.maximum(vel[:, 2], 0.0)
    total = power.total_w + climb
    height = np.maximum(flight.position_m[:, 2], MIN_LINK_DISTANCE_M)[:, None]
    gamma = channel_snr(sc, flight.position_m[:, :2], altitude_m=height)
    se = np.log2(1.0 + gamma)
    bin_s = plan.dt_s if plan is not None else 1.0
    best = _best_schedule(flight, se, bin_s)
    mission_steps = flight.in_phase("mission")
    if plan is not None:
        if plan.scenario.users.shape != sc.users.shape:
            raise SimOptionError(f"--scenario: {len(sc.users_m)} users, but the plan schedules "
                                 f"{len(plan.scenario.users_m)}")
        slot = _plan_slot(flight, plan)
        scheduled = np.where(mission_steps, plan.schedule[slot], -1)
    else:
        scheduled = best.copy()
    r = Replay(mission, sc, flight, power, climb, total, 10.0 * np.log10(gamma), sc.channel.bandwidth_hz * se,
               scheduled, best, plan, accel_source)
    r.results = summarise(r)
    return r


def _path_phase(f: Flight) -> float:
    """From reaching the first path waypoint to reaching the last, s (NaN when either was not reached)."""
    r = np.asarray(f.waypoint_reached_s, dtype=float)
    return float(r[-1] - r[0]) if len(r) and np.isfinite(r[0]) and np.isfinite(r[-1]) else math.nan


def _plan_slot(flight: Flight, plan: Plan) -> np.ndarray:
    """The plan slot of each step: floor(mission clock / slot_s), within 0..N-1 (0 outside the mission)."""
    tau = np.nan_to_num(flight.mission_time_s, nan=0.0)
    return np.clip(np.floor(tau / plan.dt_s + 1e-9).astype(int), 0, len(plan.schedule) - 1)


def _user_bits(rate_bps: np.ndarray, scheduled: np.ndarray, dt: float) -> np.ndarray:
    k = rate_bps.shape[1]
    served = scheduled[:, None] == np.arange(k)[None, :]
    return np.sum(rate_bps * served, axis=0) * dt


def summarise(r: Replay, n: int | None = None) -> dict[str, Any]:
    """The replay's results over its first `n` steps (all by default): energies, times, bits, EE, errors."""
    f = r.flight
    n = f.n_steps if n is None else int(n)
    dt = f.dt_s
    total = r.total_w[:n]
    phase = f.phase[:n]
    mission = phase == PHASES.index("mission")
    landing = phase >= PHASES.index("return")
    takeoff = phase == PHASES.index("takeoff")
    bits = _user_bits(r.rate_bps[:n], r.scheduled[:n], dt)
    best_bits = _user_bits(r.rate_bps[:n], r.best[:n], dt)
    energy = float(np.sum(total)) * dt
    e_mission = float(np.sum(total[mission])) * dt
    steps_xy = np.linalg.norm(np.diff(f.position_m[:n, :2], axis=0), axis=1)
    wp = r.mission.waypoints_local()
    pos_m = f.position_m[:n][mission, :2]
    # The mission leg each step flies: the one ending at the waypoint it flies to.
    near_wp = np.clip(np.searchsorted(f.waypoint_seq, f.item_seq[:n][mission]) - 1, 0, max(len(wp) - 2, 0))
    res: dict[str, Any] = {
        "status": "complete" if n == f.n_steps else "interrupted",
        "n_steps": n,
        "dt_s": dt,
        "flight_time_s": n * dt,
        "mission_time_s": float(np.sum(mission)) * dt,
        "takeoff_time_s": float(np.sum(takeoff)) * dt,
        "takeoff_energy_j": float(np.sum(total[takeoff])) * dt,
        "landing_time_s": float(np.sum(landing)) * dt,
        "landing_energy_j": float(np.sum(total[landing])) * dt,
        "energy_j": energy,
        "energy_integration": "rectangle_left",
        "mission_energy_j": e_mission,
        "distance_m": float(np.sum(steps_xy)),
        "mean_power_w": float(np.mean(total)) if n else 0.0,
        "peak_power_w": float(np.max(total, initial=0.0)),
        "user_bits": [float(b) for b in bits],
        "min_user_bits": float(np.min(bits)),
        "ee_flown_bits_per_joule": float(np.min(bits) / e_mission) if e_mission > 0 else 0.0,
        "ee_whole_flight_bits_per_joule": float(np.min(bits) / energy) if energy > 0 else 0.0,
        "ee_best_schedule_bits_per_joule": float(np.min(best_bits) / e_mission) if e_mission > 0 else 0.0,
        "max_mission_path_error_m": float(np.max(_segment_distance(pos_m, wp, near_wp), initial=0.0))
        if len(wp) > 1 else 0.0,
        "accel_mps2": f.config.accel_mps2,
        "accel_source": r.accel_source,
        "rate_hz": f.config.rate_hz,
        "vehicle": getattr(f.config, "name", "ideal"),
        "path_phase_s": _path_phase(f),
    }
    res["max_path_error_m"] = res["max_mission_path_error_m"]
    if r.plan is not None:
        res.update(_compare_with_plan(r, n, bits, e_mission, pos_m))
    return res


def _compare_with_plan(r: Replay, n: int, bits: np.ndarray, e_flown: float, pos_m: np.ndarray) -> dict[str, Any]:
    """Planned vs flown over the mission phase, and the EE difference in four additive terms."""
    plan, f, sc = r.plan, r.flight, r.scenario
    dt = f.dt_s
    mission = f.phase[:n] == PHASES.index("mission")
    q = np.asarray(plan.positions_m, dtype=float)
    slot = _plan_slot(f, plan)[:n][mission]
    sched = r.scheduled[:n][mission]
    # Bits with the plan's own positions (a slot communicates from q[n]) on the flown clock.
    se_plan = np.log2(1.0 + channel_snr(sc, q[slot], altitude_m=plan.scenario.altitude_m))
    bits_timing = _user_bits(sc.channel.bandwidth_hz * se_plan, sched, dt)
    # Energies without acceleration, flown and planned.
    v_f, a0 = f.velocity_mps[:n][mission], np.zeros((int(np.sum(mission)), 2))
    e_f_still = (float(np.sum(propulsion_power(sc.airframe, v_f[:, :2], a0).total_w))
                 + float(np.sum(r.climb_w[:n][mission]))) * dt
    v_p = plan.velocities_mps
    e_p_still = float(np.sum(propulsion_power(sc.airframe, v_p, np.zeros_like(v_p)).total_w)) * plan.dt_s
    e_p = plan.energy_j
    ee_p = plan.ee_bits_per_joule
    b_t, b_f = float(np.min(bits_timing)), float(np.min(bits))
    d_speed = e_f_still - e_p_still
    d_accel = (e_flown - e_f_still) - (e_p - e_p_still)
    ee_f = b_f / e_flown if e_flown > 0 else 0.0
    terms = {
        "timing": b_t / e_p - ee_p,
        "path_error": (b_f - b_t) / e_p,
        "speed_profile": b_f / (e_p + d_speed) - b_f / e_p,
        "acceleration": ee_f - b_f / (e_p + d_speed),
    }
    tau = f.mission_time_s[:n][mission]
    t_plan = np.arange(len(q)) * plan.dt_s
    q_at = np.column_stack([np.interp(tau, t_plan, q[:, 0]), np.interp(tau, t_plan, q[:, 1])])
    return {
        "ee_planned_bits_per_joule": ee_p,
        "planned_energy_j": e_p,
        "planned_time_s": float(len(plan.schedule) * plan.dt_s),
        "planned_user_bits": [float(b) for b in plan.user_bits],
        "planned_min_user_bits": float(np.min(plan.user_bits)),
        "ee_difference_bits_per_joule": ee_f - ee_p,
        "ee_difference_terms": terms,
        "energy_difference_j": {"speed_profile": d_speed, "acceleration": d_accel},
        "max_path_error_m": float(np.max(_segment_distance(pos_m, q, slot), initial=0.0)),
        "max_deviation_m": max_deviation_m(pos_m, q),
        "max_tracking_error_m": float(np.max(np.linalg.norm(pos_m - q_at, axis=1), initial=0.0)),
    }
