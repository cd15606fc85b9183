"""Plan -> MAVLink mission: geodetic conversion, compression into waypoints with speed commands and
holds, vehicle profiles and their parameter files, and the .waypoints / .plan file formats.

Units everywhere: metres, seconds, m/s; latitude and longitude in degrees; mission altitudes in
metres above home, the home altitude in metres AMSL. Depends on `planner` (the plan file
contract), never the other way round.
"""

from mavlink_bridge.errors import MissionFileError, MissionLimitError, MissionOptionError
from mavlink_bridge.export import add_export_arguments, export_mission, run_export
from mavlink_bridge.formats import load_mission, write_mission
from mavlink_bridge.geodesy import DEFAULT_HOME, Home, geodetic_to_local, local_to_geodetic, parse_home
from mavlink_bridge.mission import ExportReport, Mission, MissionItem, MissionTimeline, plan_to_mission
from mavlink_bridge.profiles import DEFAULT_VEHICLE, PROFILES, VehicleProfile, get_profile

__all__ = [
    "DEFAULT_HOME",
    "DEFAULT_VEHICLE",
    "ExportReport",
    "Home",
    "Mission",
    "MissionFileError",
    "MissionItem",
    "MissionLimitError",
    "MissionOptionError",
    "MissionTimeline",
    "PROFILES",
    "VehicleProfile",
    "add_export_arguments",
    "export_mission",
    "geodetic_to_local",
    "get_profile",
    "load_mission",
    "local_to_geodetic",
    "parse_home",
    "plan_to_mission",
    "run_export",
    "write_mission",
]
