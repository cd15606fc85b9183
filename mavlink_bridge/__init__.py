"""Plan -> MAVLink mission: geodetic conversion, compression into waypoints with speed commands and
holds, vehicle profiles and their parameter files, the .waypoints / .plan file formats, and both sides of
the MAVLink 2 mission protocol (upload/download client, vehicle-side mission server).

Units everywhere: metres, seconds, m/s; latitude and longitude in degrees; mission altitudes in
metres above home, the home altitude in metres AMSL. Depends on `planner` (the plan file
contract), never the other way round.

Importing the package is cheap: each name is imported from its module on first use (PEP 562),
so `planner --help` does not pay for pymavlink.
"""

from planner.lazy import lazy_exports

#: Public name -> the module that defines it.
_EXPORTS = {
    "DEFAULT_HOME": "mavlink_bridge.geodesy",
    "DEFAULT_VEHICLE": "mavlink_bridge.profiles",
    "EmptyMissionError": "mavlink_bridge.link",
    "ExportReport": "mavlink_bridge.mission",
    "Home": "mavlink_bridge.geodesy",
    "LinkError": "mavlink_bridge.link",
    "LinkTimeoutError": "mavlink_bridge.link",
    "Mission": "mavlink_bridge.mission",
    "MissionFileError": "mavlink_bridge.errors",
    "MissionItem": "mavlink_bridge.mission",
    "MissionLimitError": "mavlink_bridge.errors",
    "MissionOptionError": "mavlink_bridge.errors",
    "MissionRejectedError": "mavlink_bridge.link",
    "MissionServer": "mavlink_bridge.protocol",
    "MissionTimeline": "mavlink_bridge.mission",
    "MissionVehicle": "mavlink_bridge.protocol",
    "MissionVerifyError": "mavlink_bridge.link",
    "PROFILES": "mavlink_bridge.profiles",
    "SigningKeyError": "mavlink_bridge.link",
    "TransferReport": "mavlink_bridge.upload",
    "VehicleProfile": "mavlink_bridge.profiles",
    "add_export_arguments": "mavlink_bridge.export",
    "download_mission": "mavlink_bridge.upload",
    "export_mission": "mavlink_bridge.export",
    "geodetic_to_local": "mavlink_bridge.geodesy",
    "get_profile": "mavlink_bridge.profiles",
    "load_mission": "mavlink_bridge.formats",
    "local_to_geodetic": "mavlink_bridge.geodesy",
    "open_link": "mavlink_bridge.link",
    "parse_home": "mavlink_bridge.geodesy",
    "plan_to_mission": "mavlink_bridge.mission",
    "run_export": "mavlink_bridge.export",
    "setup_signing": "mavlink_bridge.link",
    "upload_mission": "mavlink_bridge.upload",
    "verify_mission": "mavlink_bridge.upload",
    "write_mission": "mavlink_bridge.formats",
}


__getattr__ = lazy_exports("mavlink_bridge", globals(), _EXPORTS)


def __dir__():
    return sorted(__all__)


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
