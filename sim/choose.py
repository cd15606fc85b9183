"""Choosing the mission an ArduCopter flies as planned: encodings and parameters flown on its model.

The flight model `sim` registers for the ``arducopter`` profile (entry-point group
``uav_ee_planner.flight_models``; mavlink_bridge.flight). Units: metres, seconds, m/s, m/s^2.

Why a choice is needed: ArduCopter plans each straight leg from rest to rest (sim.arducopter),
so the one-waypoint-a-metre mission a tight tolerance gives is flown at the speed a 10 m leg
reaches (2.75 m/s at the defaults: the stock plan takes 2.2 times as long). Longer legs fly at
speed but cut the planned curve by their sagitta. What works: legs of a few metres' tolerance
whose corners are moved outward so the polygon straddles the curve (mavlink_bridge.mission's
``straddle``), with the acceleration, jerk and lean angle the plan's speeds need.

How: candidates (merge tolerances with straddled chords, plain chords, splines; parameter
sets) are each exported and flown on the ArduCopter model with the plan's schedule
(sim.replay); a candidate meets the bounds when its path phase (first to last path waypoint)
is within `max_time_error` of the plan's duration and the flown track stays within
`max_deviation_m` of the planned positions, both ways. Of those, the highest flown EE wins
(fewer items on a tie); when none does, the closest one is returned with the advice of what
would (a larger tolerance; a plan solved with the vehicle's limits).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mavlink_bridge.flight import FlightRequest, FlownChoice
from mavlink_bridge.errors import MissionLimitError
from mavlink_bridge.mission import check_plan_limits, plan_to_mission
from mavlink_bridge.profiles import get_profile
from sim.arducopter import GRAVITY, RANGES, Airframe, ArduCopterConfig, ArduCopterParams

#: Merge tolerances tried when the user names none, m.
TOLERANCES_M = (2.0, 2.5, 3.0, 3.5)
#: The parameter sets tried: WPNAV_ACCEL (m/s^2; None: the plan's own peak), WPNAV_JERK (m/s^3).
#: Agile first (on time), then gentler ones (less energy spent on accelerations).
MOTION = ((5.0, 20.0), (5.0, 10.0), (5.0, 5.0), (None, 20.0), (None, 10.0))
#: How many of the best candidates get their speed commands re-timed.
RETIMED = 2
#: Lean angle above what the plan's speed and acceleration need against the airframe's drag, deg.
TILT_MARGIN_DEG = 5.0


def parameters_for(plan, mission, accel: float, jerk: float, radius_m: float, airframe: Airframe) -> dict[str, float]:
    """ArduCopter parameters (its units) for flying `mission` with WPNAV_ACCEL `accel`, WPNAV_JERK `jerk`.

    WPNAV_SPEED: the fastest commanded speed. ANGLE_MAX: the tilt that holds that speed against
    the airframe's drag while accelerating at `accel`, plus TILT_MARGIN_DEG, at least ArduCopter's
    30 deg and at most the airframe's max_tilt_deg. All within the documented ranges (RANGES).
    """
    speeds = [s for s in mission.speeds_mps if s > 0] or [float(plan.scenario.max_speed_mps)]
    v = max(speeds)
    tilt = math.degrees(math.atan((airframe.drag(v) + accel) / GRAVITY)) + TILT_MARGIN_DEG
    values = {
        "WPNAV_SPEED": math.ceil(v * 100.0),
        "WPNAV_ACCEL": round(accel * 100.0),
        "WPNAV_JERK": jerk,
        "WPNAV_RADIUS": round(radius_m * 100.0),
        "ANGLE_MAX": 100.0 * math.ceil(min(max(tilt, 30.0), airframe.max_tilt_deg)),
    }
    return {k: float(min(max(x, RANGES[k][0]), RANGES[k][1])) for k, x in values.items()}


def predict(mission, plan, params: ArduCopterParams, airframe: Airframe | None = None, flight: list | None = None) -> dict:
    """The flight the ArduCopter model flies of `mission` with `params`, against `plan` (the Flight
    itself is appended to `flight` when a list is given)."""
    from sim.replay import replay

    cfg = ArduCopterConfig(params, airframe or Airframe(), rate_hz=25.0)
    rep = replay(mission, plan, config=cfg)
    if flight is not None:
        flight.append(rep.flight)
    r = rep.results
    return {"path_phase_s": r["path_phase_s"], "plan_s": float(plan.scenario.duration_s),
            "deviation_m": r["max_deviation_m"], "ee_flown_bits_per_joule": r["ee_flown_bits_per_joule"],
            "ee_planned_bits_per_joule": r["ee_planned_bits_per_joule"], "flight_time_s": r["flight_time_s"],
            "model": "ArduCopter model (sim.arducopter)"}


def _ee_loss(pred: dict) -> float:
    planned = pred["ee_planned_bits_per_joule"]
    return 1.0 - pred["ee_flown_bits_per_joule"] / planned if planned > 0 else 0.0


def _violation(pred: dict, req: FlightRequest) -> float:
    """How far a prediction is outside the bounds, in units of the bounds (0 inside)."""
    time_err = abs(pred["path_phase_s"] / pred["plan_s"] - 1.0) if math.isfinite(pred["path_phase_s"]) else math.inf
    return (max(time_err / req.max_time_error - 1.0, 0.0) + max(pred["deviation_m"] / req.max_deviation_m - 1.0, 0.0)
            + max(_ee_loss(pred) / req.max_ee_loss - 1.0, 0.0))


def choose_arducopter(req: FlightRequest) -> FlownChoice:
    """The mission, parameters and predicted flight for an ArduCopter (see the module docstring)."""
    plan, airframe = req.plan, Airframe()
    profile = get_profile("arducopter")
    check_plan_limits(plan, profile)  # a plan too fast or too hard for any encoding: refused as the plain export does
    peak = float(np.max(np.linalg.norm(plan.accelerations_mps2, axis=1), initial=0.0))
    plan_accel = min(max(math.ceil(peak * 10.0) / 10.0, 2.5), 5.0)
    tolerances = (req.tolerance_m,) if req.tolerance_m is not None else TOLERANCES_M
    tried = []

    def attempt(tol: float, encoding: str, accel: float | None, jerk: float):
        try:
            mission, report = plan_to_mission(plan, req.home, tolerance_m=tol, profile=profile, end=req.end,
                                              straddle=encoding == "straddled chords", splines=encoding == "splines")
        except MissionLimitError:  # more items than the autopilot holds at this tolerance
            return None
        a = plan_accel if accel is None else accel
        values = parameters_for(plan, mission, a, jerk, max(2.0, tol), airframe)
        pred = predict(mission, plan, ArduCopterParams().with_values(values), airframe)
        pred.update(encoding=encoding, tolerance_m=tol)
        cand = (mission, report, values, pred)
        tried.append(cand)
        return cand

    # Stage 1: the encodings at full agility; stage 2: gentler motion for the best of them.
    for tol in tolerances:
        attempt(tol, "straddled chords", *MOTION[0])
    attempt(min(tolerances), "chords", *MOTION[0])
    attempt(min(tolerances), "splines", *MOTION[0])
    if not tried:
        raise MissionLimitError(f"arducopter: at tolerances {', '.join(f'{t:g}' for t in tolerances)} m every mission "
                                f"needs more than the {profile.max_items} items the autopilot holds; raise --tolerance-m")
    best = _pick(tried, req)
    _, _, _, pred = best
    for accel, jerk in MOTION[1:]:
        attempt(pred["tolerance_m"], pred["encoding"], accel, jerk)
    ranked = sorted(tried, key=lambda c: (_violation(c[3], req), -c[3]["ee_flown_bits_per_joule"]))
    tried.extend(_retime(c, plan, req, airframe) for c in ranked[:RETIMED])
    best = _pick(tried, req)
    mission, report, values, pred = best
    met = _violation(pred, req) == 0.0
    pred = {**pred, "met": met, "candidates": len(tried),
            "bounds": {"max_deviation_m": req.max_deviation_m, "max_time_error": req.max_time_error,
                       "max_ee_loss": req.max_ee_loss}}
    if not met:
        pred["advice"] = _advice(pred, req, plan)
    report = dataclasses.replace(report, parameters=values, prediction=pred)
    return FlownChoice(mission, report, values)


#: Rounds of re-timing the speed commands on the model.
RETIME_ROUNDS = 3


def _retime(cand, plan, req: FlightRequest, airframe: Airframe):
    """The candidate with its speed commands re-timed on the model, when that brings the path phase
    nearer the plan's duration within the deviation bound.

    The exporter's speeds reach each waypoint on the plan's clock for an ideal vehicle; ArduCopter
    loses time at each leg's start and in corners, most where the plan slows down and speeds up
    again. Each round scales every leg's speed by the time the model took on it over the time the
    plan gives it, never above the plan's max_speed_mps (nor the autopilot's), and keeps the result
    if it is better.
    """
    from mavlink_bridge.mission import leg_speeds, respeed

    mission, report, values, pred = cand
    if abs(pred["path_phase_s"] / pred["plan_s"] - 1.0) <= 0.2 * req.max_time_error:
        return cand  # on time already
    profile = get_profile("arducopter")
    top = min(plan.scenario.max_speed_mps, profile.max_speed_mps or math.inf)
    params = ArduCopterParams().with_values(values)
    flights: list = []
    predict(mission, plan, params, airframe, flights)
    target = flights[-1].waypoint_ideal_s  # the plan's clock at each waypoint, as exported
    speeds = leg_speeds(mission, params.wp_speed)
    best = cand
    for _ in range(RETIME_ROUNDS):
        f = flights[-1]
        flown = np.diff(f.waypoint_reached_s)
        planned = np.diff(target)
        ratio = np.where((planned > 0.05) & np.isfinite(flown), flown / np.maximum(planned, 1e-9), 1.0)
        speeds[1:] = np.clip(speeds[1:] * np.clip(ratio, 0.5, 2.0), profile.min_speed_mps, top)
        m2 = respeed(mission, speeds)
        vals2 = {**values, "WPNAV_SPEED": float(min(max(math.ceil(np.nanmax(speeds) * 100.0), values["WPNAV_SPEED"]),
                                                    RANGES["WPNAV_SPEED"][1]))}
        pred2 = {**pred, **predict(m2, plan, ArduCopterParams().with_values(vals2), airframe, flights)}
        if (_violation(pred2, req), -pred2["ee_flown_bits_per_joule"]) < \
                (_violation(best[3], req), -best[3]["ee_flown_bits_per_joule"]):
            n_speed = sum(1 for it in m2.items if it.command == 178)
            rep2 = dataclasses.replace(report, items=len(m2.items), speed_changes=n_speed,
                                       min_speed_mps=float(min(m2.speeds_mps, default=0.0)),
                                       max_speed_mps=float(max(m2.speeds_mps, default=0.0)))
            best = (m2, rep2, vals2, {**pred2, "retimed": True})
    return best


def _pick(tried, req: FlightRequest):
    """Within the bounds: the best flown EE (fewer items on a tie); else the least outside them."""
    inside = [c for c in tried if _violation(c[3], req) == 0.0]
    if inside:
        return max(inside, key=lambda c: (round(c[3]["ee_flown_bits_per_joule"], 1), -len(c[0].items)))
    return min(tried, key=lambda c: (_violation(c[3], req), -c[3]["ee_flown_bits_per_joule"]))


def _limits_advice(plan) -> str:
    """A plan solved with the vehicle's limits: which the scenario names, and which it leaves free."""
    names = ("max_accel_mps2", "max_jerk_mps3", "max_corner_accel_mps2")
    sc = plan.scenario if plan is not None else None
    named = {k: getattr(sc, k, None) for k in names} if sc is not None else {}
    set_ = [f"{k} {v:g}" for k, v in named.items() if v is not None]
    unset = [k for k in names if named.get(k) is None]
    if not set_:
        return "a plan solved with the vehicle's limits (scenario max_accel_mps2, max_jerk_mps3, max_corner_accel_mps2)"
    return ("a plan solved with tighter limits (the scenario names " + ", ".join(set_)
            + ("; " + ", ".join(unset) + " unset" if unset else "") + ")")


def _advice(pred: dict, req: FlightRequest, plan) -> str:
    late = pred["path_phase_s"] / pred["plan_s"] - 1.0
    parts = []
    if pred["deviation_m"] > req.max_deviation_m:
        parts.append(f"the track strays {pred['deviation_m']:.2f} m (bound {req.max_deviation_m:g} m): "
                     "a larger --max-deviation-m, or a plan with gentler curves")
    if abs(late) > req.max_time_error:
        parts.append(f"the path phase is {100 * late:+.1f} % off the plan (bound {100 * req.max_time_error:g} %): "
                     f"a larger --tolerance-m, or {_limits_advice(plan)}")
    if _ee_loss(pred) > req.max_ee_loss:
        parts.append(f"the flown EE is {100 * _ee_loss(pred):.1f} % below the plan's (bound {100 * req.max_ee_loss:g} %): "
                     f"{_limits_advice(plan)}, whose accelerations the autopilot can follow")
    return "; ".join(parts)
