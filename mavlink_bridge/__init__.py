"""Plan -> MAVLink mission: geodetic conversion, compression into waypoints with speed commands and
holds, vehicle profiles and their parameter files, the .waypoints / .plan file formats, and both sides of
the MAVLink 2 mission protocol (upload/download client, vehicle-side mission server).

Units everywhere: metres, seconds, m/s; latitude and longitude in degrees; mission altitudes in
metres above home, the home altitude in metres AMSL. Depends on `planner` (the plan file
contract), never the other way round.
"""

from mavlink_bridge.errors import MissionFileError, MissionLimitError, MissionOptionError
from mavlink_bridge.export import add_export_arguments, export_mission, run_export
from mavlink_bridge.formats import load_mission, write_mission
from mavlink_bridge.link import (EmptyMissionError, LinkError, LinkTimeoutError, MissionRejectedError,
                                 MissionVerifyError, SigningKeyError, open_link, setup_signing)
from mavlink_bridge.geodesy import DEFAULT_HOME, Home, geodetic_to_local, local_to_geodetic, parse_home
from mavlink_bridge.mission import ExportReport, Mission, MissionItem, MissionTimeline, plan_to_mission
from mavlink_bridge.profiles import DEFAULT_VEHICLE, PROFILES, VehicleProfile, get_profile
from mavlink_bridge.protocol import MissionServer, MissionVehicle
from mavlink_bridge.upload import TransferReport, download_mission, upload_mission, verify_mission

__all__ = [
    "DEFAULT_HOME",
    "DEFAULT_VEHICLE",
    "EmptyMissionError",
    "ExportReport",
    "Home",
    "LinkError",
    "LinkTimeoutError",
    "Mission",
    "MissionFileError",
    "MissionItem",
    "MissionLimitError",
    "MissionOptionError",
    "MissionRejectedError",
    "MissionServer",
    "MissionTimeline",
    "MissionVehicle",
    "MissionVerifyError",
    "PROFILES",
    "SigningKeyError",
    "TransferReport",
    "VehicleProfile",
    "add_export_arguments",
    "download_mission",
    "export_mission",
    "geodetic_to_local",
    "get_profile",
    "load_mission",
    "local_to_geodetic",
    "open_link",
    "parse_home",
    "plan_to_mission",
    "run_export",
    "setup_signing",
    "upload_mission",
    "verify_mission",
    "write_mission",
]
