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

from sim.errors import LogFileError, MissionReplayError, SimError, SimOptionError  # noqa: E402
from sim.replay import Replay, default_accel, replay, summarise  # noqa: E402
from sim.vehicle import PHASES, Flight, VehicleConfig, fly  # noqa: E402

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
