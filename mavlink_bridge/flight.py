"""Flight models: how the exporter learns what an autopilot will really fly, without knowing the simulator.

A mission is a file; what an autopilot flies from it depends on its waypoint controller
(ArduCopter plans every leg from rest to rest, so short legs are flown slowly). A package that
models an autopilot registers a *flight model* for a vehicle profile in the entry-point group
``uav_ee_planner.flight_models`` (pyproject.toml): `sim` registers ``arducopter``. For such a
profile, `export_mission` asks the model to choose the mission (the encoding of the path, the
speed commands and the autopilot's parameters) by flying candidates, instead of writing the
plain compression; the choice carries the flight the model predicts. Without a registered
model the export is the plain compression, and its report says the flight was not predicted.

A flight model is a callable ``model(request: FlightRequest) -> FlownChoice``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from mavlink_bridge.geodesy import Home
from mavlink_bridge.mission import ExportReport, Mission
from planner.plan import Plan

#: The entry-point group in which packages register flight models, by vehicle profile name.
FLIGHT_MODEL_GROUP = "uav_ee_planner.flight_models"


@dataclass(frozen=True)
class FlightRequest:
    """What the exporter asks of a flight model.

    tolerance_m: the merge tolerance to use, m, or None to let the model choose. The bounds a
    choice must meet: max_deviation_m, the largest distance between the flown track and the
    planned positions (both ways); max_time_error, the path phase's relative difference from
    the plan's duration; max_ee_loss, how much less EE the flown track may deliver than the plan
    (fractions).
    """

    plan: Plan
    home: Home | None
    end: str = "rtl"
    tolerance_m: float | None = None
    max_deviation_m: float = 2.5
    max_time_error: float = 0.03
    max_ee_loss: float = 0.03


@dataclass(frozen=True)
class FlownChoice:
    """The mission a flight model chose, the parameters it flies it with, and the flight it predicts.

    report.prediction holds the prediction (path_phase_s, plan_s, deviation_m,
    ee_flown_bits_per_joule, ee_planned_bits_per_joule, flight_time_s, met, candidates, and,
    when no candidate met the bounds, advice).
    """

    mission: Mission
    report: ExportReport
    parameters: dict[str, float] = field(default_factory=dict)


FlightModel = Callable[[FlightRequest], FlownChoice]


def flight_model(profile_name: str) -> FlightModel | None:
    """The flight model registered for a vehicle profile, or None."""
    from importlib.metadata import entry_points

    for ep in entry_points(group=FLIGHT_MODEL_GROUP):
        if ep.name == profile_name:
            return ep.load()
    return None


def describe_prediction(pred: dict[str, Any]) -> str:
    """One line of a flight model's prediction, for the export report."""
    if not pred:
        return "not predicted (no flight model for this vehicle)"
    late = pred["path_phase_s"] / pred["plan_s"] - 1.0
    planned = pred["ee_planned_bits_per_joule"]
    ee = (f"EE {pred['ee_flown_bits_per_joule']:.1f} bit/J ({100 * (pred['ee_flown_bits_per_joule'] / planned - 1):+.1f} %)"
          if planned > 0 else "EE 0 (the plan serves no one)")
    return (f"path phase {pred['path_phase_s']:.1f} s (plan {pred['plan_s']:g} s, {100 * late:+.1f} %), "
            f"deviation {pred['deviation_m']:.2f} m, {ee}, {pred['model']}")
