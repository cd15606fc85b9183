"""Well-known names of the flight log and the JSON schemas of its channels (DESIGN.md, "Flight log").

Every schema's name is its `title`; every object in a schema has ``"type": "object"``; no type
lists and no null. The foxglove.* schemas are the subset of Foxglove's own JSON schemas this log
uses (same field names and types; per-step messages add `step`). The tests validate every
message against these with the `jsonschema` package.
"""

from __future__ import annotations

from typing import Any

TOPIC_FIX = "/uav/fix"
TOPIC_POSE = "/uav/pose"
TOPIC_STATE = "/uav/state"
TOPIC_POWER = "/uav/power"
TOPIC_LINKS = "/link/users"
TOPIC_GROUND_USERS = "/ground_users"
TOPIC_GROUND_USERS_MAP = "/map/ground_users"

METADATA_RUN = "uavsim.run"
METADATA_RESULTS = "uavsim.results"
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
PROFILE = ""
FRAME_MAP = "map"  # local east/north/up from home
FRAME_UAV = "uav"


def _num(desc: str = "") -> dict[str, Any]:
    return {"type": "number", "description": desc} if desc else {"type": "number"}


def _int(desc: str = "") -> dict[str, Any]:
    return {"type": "integer", "description": desc} if desc else {"type": "integer"}


def _obj(props: dict[str, Any], desc: str = "", title: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": props, "required": sorted(props)}
    if title:
        out["title"] = title
    if desc:
        out["description"] = desc
    return out


def _xyz(desc: str) -> dict[str, Any]:
    return _obj({"x": _num(), "y": _num(), "z": _num()}, desc)


_TIME = _obj({"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
             "Timestamp of the message (equals the log time)", title="time")
_STEP = _int("Simulation step k; the message's time is the log's origin + k dt")
_POSE = _obj({"position": _xyz("Position, m"),
              "orientation": _obj({"x": _num(), "y": _num(), "z": _num(), "w": _num()}, "Rotation quaternion")},
             "A position and orientation in 3D space", title="foxglove.Pose")
_COLOR = _obj({"r": _num(), "g": _num(), "b": _num(), "a": _num()}, "A colour in RGBA, 0..1", title="foxglove.Color")
_ANY_ARRAY = {"type": "array", "items": {"type": "object"}}

LOCATION_FIX = _obj({
    "timestamp": _TIME, "step": _STEP,
    "frame_id": {"type": "string", "description": "Frame for the sensor"},
    "latitude": _num("Latitude in degrees"),
    "longitude": _num("Longitude in degrees"),
    "altitude": _num("Altitude in metres (home's AMSL altitude used as ellipsoidal height, plus the height above home)"),
    "position_covariance": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9,
                            "description": "Position covariance (m^2), row-major ENU"},
    "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3],
                                 "description": "0 UNKNOWN, 1 APPROXIMATED, 2 DIAGONAL_KNOWN, 3 KNOWN"},
}, "A navigation satellite fix for any Global Navigation Satellite System", title="foxglove.LocationFix")

POSE_IN_FRAME = _obj({
    "timestamp": _TIME, "step": _STEP,
    "frame_id": {"type": "string", "description": "Frame of reference: 'map', local east/north/up from home"},
    "pose": _POSE,
}, "A timestamped pose for an object or reference frame in 3D space", title="foxglove.PoseInFrame")

STATE = _obj({
    "timestamp": _TIME, "step": _STEP,
    "mission_item_index": _int("seq of the mission item being flown (the waypoint flown to)"),
    "phase": {"type": "string", "enum": ["takeoff", "mission", "return", "landing"],
              "description": "takeoff (climb and the way to the first waypoint), mission (what a plan models), "
                             "return, landing"},
    "commanded_speed_mps": _num("Speed limit in force, m/s (leg ground speed; climb/descent speed; 0 waiting)"),
    "position": _obj({"latitude": _num("deg"), "longitude": _num("deg"),
                      "altitude_rel_m": _num("Height above home, m (the mission's relative altitude; "
                                             "/uav/fix.altitude is above mean sea level)"),
                      "x": _num("m east of home"), "y": _num("m north of home")}),
    "velocity": _xyz("Velocity east/north/up, m/s"),
    "acceleration": _xyz("Acceleration east/north/up, m/s^2"),
}, "Kinematic state of the simulated vehicle", title="uavsim.State")

POWER = _obj({
    "timestamp": _TIME, "step": _STEP,
    "total_w": _num("Propulsion power, W: the sum of the components"),
    "components": _obj({"blade_w": _num("Blade profile power (GPECM), W"),
                        "induced_w": _num("Induced power (GPECM), W"),
                        "parasite_w": _num("Parasite power (GPECM), W"),
                        "climb_w": _num("Climb power W v_z for v_z > 0, else 0, W")}),
    "thrust_to_weight": _num("kappa, the GPECM thrust-to-weight ratio"),
}, "Propulsion power of the simulated vehicle (planner.power, exact GPECM, plus climb)", title="uavsim.Power")

LINKS = _obj({
    "timestamp": _TIME, "step": _STEP,
    "users": {"type": "array", "items": _obj({"id": _int("User index"), "snr_db": _num("SNR, dB"),
                                              "rate_bps": _num("B log2(1 + SNR), bit/s")})},
    "scheduled_user": _int("User served in this step (the plan's schedule, else the best for the flown path), or -1"),
    "best_user": _int("User of the best schedule for the flown path (scheduling LP, rounded), or -1"),
}, "Air-to-ground links of every ground user", title="uavsim.Links")

SCENE_UPDATE = _obj({
    "deletions": _ANY_ARRAY,
    "entities": {"type": "array", "items": _obj({
        "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": _obj({"sec": _int(), "nsec": _int()}, title="duration"),
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": _obj({"key": {"type": "string"}, "value": {"type": "string"}})},
        "arrows": _ANY_ARRAY, "cubes": _ANY_ARRAY, "cylinders": _ANY_ARRAY, "lines": _ANY_ARRAY,
        "triangles": _ANY_ARRAY, "models": _ANY_ARRAY,
        "spheres": {"type": "array", "items": _obj({"pose": _POSE, "size": _xyz("Size, m"), "color": _COLOR})},
        "texts": {"type": "array", "items": _obj({"pose": _POSE, "billboard": {"type": "boolean"},
                                                  "font_size": _num(), "scale_invariant": {"type": "boolean"},
                                                  "color": _COLOR, "text": {"type": "string"}})},
    }, title="foxglove.SceneEntity")},
}, "An update to the entities displayed in a 3D scene", title="foxglove.SceneUpdate")

GEOJSON = _obj({"geojson": {"type": "string", "description": "GeoJSON data encoded as a UTF-8 string"}},
               "GeoJSON data for annotating maps", title="foxglove.GeoJSON")

#: topic -> schema, in the order the channels are registered.
CHANNELS: dict[str, dict[str, Any]] = {
    TOPIC_FIX: LOCATION_FIX, TOPIC_POSE: POSE_IN_FRAME, TOPIC_STATE: STATE, TOPIC_POWER: POWER,
    TOPIC_LINKS: LINKS, TOPIC_GROUND_USERS: SCENE_UPDATE, TOPIC_GROUND_USERS_MAP: GEOJSON,
}
#: The topics with one message per step.
PER_STEP_TOPICS = (TOPIC_FIX, TOPIC_POSE, TOPIC_STATE, TOPIC_POWER, TOPIC_LINKS)
