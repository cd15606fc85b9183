"""Errors of the mission export, in the product's one hierarchy (see planner.errors).

    PlannerError                      planner.errors
    ├── MissionFileError              a mission file cannot be read: names file, line or item, reason
    ├── MissionLimitError             a plan breaks a vehicle profile's limit: names slot, limit, remedy
    └── MissionOptionError            an export option is wrong (--home, --vehicle, ...): names it and its value
"""

from planner.errors import PlannerError


class MissionFileError(PlannerError, ValueError):
    """A .waypoints or .plan file is malformed or uses something we cannot represent."""


class MissionLimitError(PlannerError, ValueError):
    """The plan cannot be flown by the chosen vehicle profile without breaking one of its limits."""


class MissionOptionError(PlannerError, ValueError):
    """An export option (home point, tolerance, vehicle, end action, format) is invalid."""
