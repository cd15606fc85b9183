"""Mission files: QGC WPL 110 text (``.waypoints``) and QGroundControl JSON (``.plan``).

Both load into the same Mission (items[0] is home), and a mission written in either format and
read back is the same mission. Writes are atomic (a temporary file in the same folder, then a
rename), so a reader never sees half a file.

``.waypoints``: first line ``QGC WPL 110``, then one item a line, 12 TAB-separated fields:
seq, current, frame, command, param1..param4, x (latitude), y (longitude), z (altitude),
autocontinue. Item 0 is home (MAV_FRAME_GLOBAL, altitude AMSL). Latitude and longitude are
written with 9 decimals (1e-9 deg is 0.1 mm; pymavlink's own writer keeps 6, about 10 cm),
other numbers with 6. param1..param4 may be ``nan``, MAVLink's "unset" (a PX4 waypoint's yaw);
a position (x, y, z) never may, and nothing may be infinite.

``.plan``: ``{"fileType": "Plan", "version": 1, "mission": {"version": 2, "items": [...],
"plannedHomePosition": [lat, lon, alt AMSL], ...}, "geoFence": ..., "rallyPoints": ...}``. Home
is ``plannedHomePosition``, not an item; each item is a ``SimpleItem`` whose ``doJumpId`` is its
seq (1, 2, ...) and whose ``params`` are param1..param4, latitude, longitude, altitude, with
``null`` for an unset (NaN) parameter, as QGroundControl writes them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from mavlink_bridge.enums import mavlink
from mavlink_bridge.errors import MissionFileError, MissionOptionError
from mavlink_bridge.geodesy import Home
from mavlink_bridge.mission import COMMAND_FRAME, HOME_FRAME, Mission, MissionItem
from planner.files import decode_text, read_bytes
from planner.plan import write_atomic


FORMATS = ("waypoints", "plan")
WPL_HEADER = "QGC WPL 110"
_SUFFIXES = {".waypoints": "waypoints", ".txt": "waypoints", ".mission": "waypoints", ".plan": "plan"}
_FRAMES = {k for k, v in mavlink.enums["MAV_FRAME"].items() if not v.name.endswith("ENUM_END")}
_COMMANDS = {k for k, v in mavlink.enums["MAV_CMD"].items() if not v.name.endswith("ENUM_END")}
_FIELDS = ("seq", "current", "frame", "command", "param1", "param2", "param3", "param4", "x", "y", "z",
           "autocontinue")
#: What writes the .plan files, in their "groundStation" field.
GROUND_STATION = "uav-ee-planner"


def mission_format(path: str | Path, fmt: str | None = None) -> str:
    """The format of `path`: `fmt` when given, else from the suffix (.waypoints/.txt/.mission, .plan)."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise MissionOptionError(f"--format: unknown mission format {fmt!r} (known: {', '.join(FORMATS)})")
        return fmt
    suffix = Path(path).suffix.lower()
    if suffix not in _SUFFIXES:
        raise MissionOptionError(f"--mission: cannot tell the format of {str(path)!r} from its suffix "
                                 f"(use .waypoints or .plan, or --format {'|'.join(FORMATS)})")
    return _SUFFIXES[suffix]


def _num(value: float, decimals: int) -> str:
    """Fixed-point text of `value` with at most `decimals` decimals, trailing zeros dropped; NaN as nan."""
    if math.isnan(value):
        return "nan"
    text = f"{value:.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


# ----------------------------------------------------------------------------------------------
# QGC WPL 110


def format_waypoints(mission: Mission) -> str:
    """The QGC WPL 110 text of `mission`."""
    lines = [WPL_HEADER]
    for it in mission.items:
        for name in ("param1", "param2", "param3", "param4", "x", "y", "z"):
            value = getattr(it, name)
            if math.isinf(value) or (math.isnan(value) and name in ("x", "y", "z")):
                raise MissionFileError(f"item {it.seq}: {name} is {value!r}, which a mission file cannot hold")
        fields = [str(it.seq), str(it.current), str(it.frame), str(it.command),
                  *(_num(p, 6) for p in (it.param1, it.param2, it.param3, it.param4)),
                  _num(it.x, 9), _num(it.y, 9), _num(it.z, 6), str(it.autocontinue)]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def _parse_wpl(text: str, source: str) -> Mission:
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        got = lines[0].strip() if lines else ""
        raise MissionFileError(f"{source}: line 1: expected header {WPL_HEADER!r}, got {got[:40]!r}")
    items: list[MissionItem] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{source}: line {lineno}"
        parts = line.split()
        if len(parts) != len(_FIELDS):
            raise MissionFileError(f"{where}: expected {len(_FIELDS)} TAB-separated fields, got {len(parts)}")
        values: dict[str, Any] = {}
        for name, part in zip(_FIELDS, parts):
            if name in ("seq", "current", "frame", "command", "autocontinue"):
                try:
                    values[name] = int(part)
                except ValueError:
                    raise MissionFileError(f"{where}: {name} {part!r} is not an integer") from None
            else:
                try:
                    x = float(part)
                except ValueError:
                    raise MissionFileError(f"{where}: {name} {part!r} is not a number") from None
                if math.isinf(x) or (math.isnan(x) and name in ("x", "y", "z")):
                    raise MissionFileError(f"{where}: {name} is {part!r}, not a finite number")
                values[name] = x
        items.append(_checked_item(values, len(items), where))
    return _mission_from_items(items, source)


def _checked_item(values: dict[str, Any], index: int, where: str) -> MissionItem:
    """A MissionItem from parsed fields, checking sequence, flags, frame and command."""
    if values["seq"] != index:
        raise MissionFileError(f"{where}: sequence number {values['seq']}, expected {index} "
                               "(items are numbered 0, 1, 2, ... in order)")
    for flag in ("current", "autocontinue"):
        if values[flag] not in (0, 1):
            raise MissionFileError(f"{where}: {flag} {values[flag]!r}, expected 0 or 1")
    if values["frame"] not in _FRAMES:
        raise MissionFileError(f"{where}: unknown frame {values['frame']} (not a MAV_FRAME)")
    if values["command"] not in _COMMANDS:
        raise MissionFileError(f"{where}: unknown command {values['command']} (not a MAV_CMD)")
    return MissionItem(**values)


def _mission_from_items(items: list[MissionItem], source: str) -> Mission:
    if not items:
        raise MissionFileError(f"{source}: no mission items (not even home)")
    h = items[0]
    if not (-90 <= h.x <= 90 and -180 <= h.y <= 180):
        raise MissionFileError(f"{source}: item 0 (home): latitude {h.x!r} / longitude {h.y!r} out of range")
    return Mission(Home(h.x, h.y, h.z), tuple(items))


# ----------------------------------------------------------------------------------------------
# QGroundControl .plan


def _json_number(x: float) -> float | None:
    return None if math.isnan(x) else x


def plan_document(mission: Mission, firmware_type: int = mavlink.MAV_AUTOPILOT_GENERIC) -> dict[str, Any]:
    """The QGroundControl .plan JSON object of `mission` (firmware_type: MAV_AUTOPILOT)."""
    home = mission.items[0]
    items = []
    for it in mission.items[1:]:
        entry: dict[str, Any] = {}
        if it.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            entry.update({"AMSLAltAboveTerrain": None, "Altitude": it.z, "AltitudeMode": 1})
        entry.update({"autoContinue": bool(it.autocontinue), "command": it.command, "doJumpId": it.seq,
                      "frame": it.frame, "params": [_json_number(p) for p in it.params], "type": "SimpleItem"})
        items.append(entry)
    speed = mission.cruise_speed_mps
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": GROUND_STATION,
        "mission": {
            "cruiseSpeed": speed,
            "firmwareType": int(firmware_type),
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": speed,
            "items": items,
            "plannedHomePosition": [home.x, home.y, home.z],
            "vehicleType": mavlink.MAV_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def format_plan(mission: Mission, firmware_type: int = mavlink.MAV_AUTOPILOT_GENERIC) -> str:
    """The QGroundControl .plan text of `mission`."""
    return json.dumps(plan_document(mission, firmware_type), indent=4, allow_nan=False) + "\n"


def _finite(value: Any, where: str, name: str, allow_null: bool) -> float:
    if value is None and allow_null:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MissionFileError(f"{where}: {name} {value!r} is not a finite number")
    return float(value)


def _parse_plan(text: str, source: str) -> Mission:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{source}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        got = doc.get("fileType") if isinstance(doc, dict) else type(doc).__name__
        raise MissionFileError(f"{source}: fileType: expected 'Plan', got {got!r}")
    if doc.get("version") != 1:
        raise MissionFileError(f"{source}: version: expected 1, got {doc.get('version')!r}")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise MissionFileError(f"{source}: mission: missing or not an object")
    if mission.get("version") != 2:
        raise MissionFileError(f"{source}: mission.version: expected 2, got {mission.get('version')!r}")
    home = mission.get("plannedHomePosition")
    if not isinstance(home, list) or len(home) != 3:
        raise MissionFileError(f"{source}: mission.plannedHomePosition: expected [lat, lon, alt], got {home!r}")
    lat, lon, alt = (_finite(v, source, f"mission.plannedHomePosition[{i}]", False) for i, v in enumerate(home))
    entries = mission.get("items")
    if not isinstance(entries, list):
        raise MissionFileError(f"{source}: mission.items: missing or not a list")
    items = [MissionItem(0, HOME_FRAME, mavlink.MAV_CMD_NAV_WAYPOINT, current=1, x=lat, y=lon, z=alt)]
    for index, entry in enumerate(entries, start=1):
        where = f"{source}: item {index}"
        if not isinstance(entry, dict):
            raise MissionFileError(f"{where}: expected an object, got {entry!r}")
        if entry.get("type") != "SimpleItem":
            raise MissionFileError(f"{where}: type {entry.get('type')!r} is not supported (only SimpleItem)")
        for key in ("command", "frame", "doJumpId"):
            if isinstance(entry.get(key), bool) or not isinstance(entry.get(key), int):
                raise MissionFileError(f"{where}: {key}: expected an integer, got {entry.get(key)!r}")
        if not isinstance(entry.get("autoContinue"), bool):
            raise MissionFileError(f"{where}: autoContinue: expected true or false, got {entry.get('autoContinue')!r}")
        params = entry.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{where}: params: expected 7 numbers, got {params!r}")
        # QGC writes null for an unset parameter; a position can be unset only without a frame.
        p = [_finite(v, where, f"params[{i}]", i < 4 or entry["frame"] == COMMAND_FRAME) for i, v in enumerate(params)]
        p[4:] = [0.0 if math.isnan(v) else v for v in p[4:]]
        values = {"seq": entry["doJumpId"], "current": 0, "frame": entry["frame"], "command": entry["command"],
                  "autocontinue": int(entry["autoContinue"]), "param1": p[0], "param2": p[1], "param3": p[2],
                  "param4": p[3], "x": p[4], "y": p[5], "z": p[6]}
        if values["seq"] != index:
            raise MissionFileError(f"{where}: doJumpId {values['seq']}, expected {index} "
                                   "(items are numbered 1, 2, 3, ... in order)")
        items.append(_checked_item(values, index, where))
    return _mission_from_items(items, source)


# ----------------------------------------------------------------------------------------------
# Files


def write_mission(mission: Mission, path: str | Path, fmt: str | None = None,
                  firmware_type: int = mavlink.MAV_AUTOPILOT_GENERIC) -> Path:
    """Write `mission` atomically to `path` in `fmt` (from the suffix when None); returns the path."""
    path = Path(path)
    kind = mission_format(path, fmt)
    text = format_waypoints(mission) if kind == "waypoints" else format_plan(mission, firmware_type)
    write_atomic(path, text)
    return path


def load_mission(path: str | Path, fmt: str | None = None) -> Mission:
    """Read a .waypoints or .plan file (format from `fmt`, the suffix, or the first character).

    Raises MissionFileError naming the file, the line or item, and the reason.
    """
    return read_mission(path, fmt)[1]


def read_mission(path: str | Path, fmt: str | None = None) -> tuple[bytes, Mission]:
    """The mission file's bytes, as read (for attaching to a log), and the mission they hold."""
    path = Path(path)
    raw = read_bytes(path, MissionFileError, str(path))
    text = decode_text(raw, MissionFileError, str(path))
    if fmt is None and path.suffix.lower() not in _SUFFIXES:
        kind = "plan" if text.lstrip().startswith("{") else "waypoints"
    else:
        kind = mission_format(path, fmt)
    return raw, (_parse_wpl(text, path.name) if kind == "waypoints" else _parse_plan(text, path.name))
