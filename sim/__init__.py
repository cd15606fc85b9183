"""`sim`: the replay simulator. A kinematic vehicle flies a MAVLink mission (`sim.vehicle`), each
step is evaluated with `planner`'s power and channel models (`sim.replay`), written to an MCAP
flight log (`sim.log`, topics and schemas in `sim.schemas`) and reviewed (`sim.review`).

Units everywhere: metres, seconds, watts, joules, bit/s; latitude and longitude in degrees.
Depends on `planner` and `mavlink_bridge`, never the other way round.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("uav-ee-planner")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without installing
    __version__ = "0.0.0"

from planner.lazy import lazy_exports  # noqa: E402

#: Public name -> the module that defines it, imported on first use (PEP 562): `sim --help` and
#: `from sim.errors import ...` do not pay for numpy, pymavlink and the models.
_EXPORTS = {
    "Flight": "sim.vehicle", "LogFileError": "sim.errors", "MissionReplayError": "sim.errors",
    "PHASES": "sim.vehicle", "Replay": "sim.replay", "SimError": "sim.errors", "SimOptionError": "sim.errors",
    "VehicleConfig": "sim.vehicle", "default_accel": "sim.replay", "fly": "sim.vehicle", "replay": "sim.replay",
    "summarise": "sim.replay",
}


__getattr__ = lazy_exports("sim", globals(), _EXPORTS)

__all__ = [
    "Flight",
    "LogFileError",
    "MissionReplayError",
    "PHASES",
    "Replay",
    "SimError",
    "SimOptionError",
    "VehicleConfig",
    "__version__",
    "default_accel",
    "fly",
    "replay",
    "summarise",
]
