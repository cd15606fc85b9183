"""MAVLink's enums (MAV_CMD, MAV_FRAME, MAV_AUTOPILOT, ...) without mavutil's connection machinery.

Missions, formats and profiles need only MAVLink's numbers. `pymavlink.mavutil` costs over
0.1 s to import (its expression evaluator, numpy, both protocol versions); the generated
common dialect holds every enum these modules use, at a fifth of that. mavutil is imported
only where a link is opened (link.py, protocol.py, upload.py).
"""

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["mavlink"]
