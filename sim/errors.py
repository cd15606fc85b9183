"""Errors of the simulator, in the product's one hierarchy (see planner.errors).

    PlannerError                      planner.errors
    └── SimError                      anything the replay refuses
        ├── SimOptionError            a replay option is wrong (--rate, --accel, ...): names it and its value
        ├── MissionReplayError        the mission uses something the vehicle cannot fly (names the item)
        └── LogFileError              a flight log cannot be read or is not a uavsim log
"""

from planner.errors import PlannerError


class SimError(PlannerError):
    """Base class of the simulator's errors."""


class SimOptionError(SimError, ValueError):
    """A replay or review option is invalid."""


class MissionReplayError(SimError, ValueError):
    """The mission holds a command or frame the kinematic vehicle does not fly."""


class LogFileError(SimError, ValueError):
    """A flight log is missing, unreadable, unindexed or not written by `sim replay`."""
