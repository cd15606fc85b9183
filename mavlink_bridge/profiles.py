"""Vehicle profiles: what an autopilot's mission can express, and the parameters it needs.

A profile holds the limits a mission is checked against before it is written (a plan that
breaks one is refused with MissionLimitError, never clipped) and writes the autopilot
parameters that let the vehicle fly the mission as planned, beside the mission file.

Profiles (speeds in m/s, accelerations in m/s^2, lengths in m, times in s):

- ``generic`` (the default): any MAVLink multicopter. Its limits come from the plan itself
  (its max_speed_mps, no acceleration cap), up to 10000 items; holds are whole seconds
  (the strictest autopilot, ArduCopter, keeps only those). No parameter file: we do not know
  the autopilot. It is the default so that exporting the paper's plan (40 m/s) always works.
- ``arducopter``: ArduCopter 4.x. DO_CHANGE_SPEED reaches the WPNAV_SPEED range, 0.2..20 m/s
  (ArduCopter ignores speeds <= 0); WPNAV_ACCEL up to 5 m/s^2; 650 items including home (SITL;
  boards with 32 KB of storage hold about 1300); holds in whole seconds. The default ANGLE_MAX
  (30 deg) caps cruise near 10 m/s on a real airframe, so the ``.parm`` file written beside the
  mission raises ANGLE_MAX to the tilt the plan needs. Writes a ``.parm`` file. When `sim` is
  installed, its ArduCopter model chooses the mission and the ``.parm`` values by flying
  candidates (mavlink_bridge.flight; vehicle_parameters below is then not used).
- ``px4``: PX4 1.14+. MPC_XY_VEL_MAX up to 20 m/s, MPC_ACC_HOR up to 15 m/s^2, 2000 items
  (dataman on flash boards), hold times to 0.01 s; waypoint yaw left unset (NaN) so PX4 keeps
  its yaw mode. Writes a QGroundControl ``.params`` file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavlink_bridge.enums import mavlink
from mavlink_bridge.errors import MissionOptionError



@dataclass(frozen=True)
class VehicleProfile:
    """Limits of one autopilot's missions; None means "from the plan" / unlimited."""

    name: str
    firmware_type: int  # MAV_AUTOPILOT, for the .plan file
    max_items: int  # mission items including home (seq 0)
    min_speed_mps: float  # the slowest speed a DO_CHANGE_SPEED can command
    max_speed_mps: float | None  # the fastest; None: the plan's max_speed_mps
    speed_limit_name: str  # the parameter that sets max_speed_mps, for messages
    max_accel_mps2: float | None  # horizontal acceleration the waypoint controller allows
    accel_limit_name: str
    min_leg_m: float  # shorter legs are reported (the autopilot may skip or stall on them)
    hold_step_s: float  # resolution of a waypoint's hold time (param1)
    parameter_suffix: str | None  # the parameter file written beside the mission, or None
    advice: str  # what to do when the plan breaks a limit
    #: param4 (yaw, deg) of NAV_TAKEOFF / NAV_WAYPOINT. NaN leaves the heading to the autopilot's
    #: yaw mode (PX4 would turn to face north for 0); ArduCopter ignores it, and its tools write 0.
    waypoint_yaw_deg: float = 0.0


PROFILES: dict[str, VehicleProfile] = {
    "generic": VehicleProfile(
        name="generic", firmware_type=mavlink.MAV_AUTOPILOT_GENERIC, max_items=10000,
        min_speed_mps=0.2, max_speed_mps=None, speed_limit_name="the plan's max_speed_mps",
        max_accel_mps2=None, accel_limit_name="none", min_leg_m=0.1, hold_step_s=1.0,
        parameter_suffix=None, advice="raise --tolerance-m or replan"),
    "arducopter": VehicleProfile(
        name="arducopter", firmware_type=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, max_items=650,
        min_speed_mps=0.2, max_speed_mps=20.0, speed_limit_name="WPNAV_SPEED",
        max_accel_mps2=5.0, accel_limit_name="WPNAV_ACCEL", min_leg_m=0.1, hold_step_s=1.0,
        parameter_suffix=".parm",
        advice="use --vehicle generic or plan with --scenario stock-multicopter"),
    "px4": VehicleProfile(
        name="px4", firmware_type=mavlink.MAV_AUTOPILOT_PX4, max_items=2000,
        min_speed_mps=0.2, max_speed_mps=20.0, speed_limit_name="MPC_XY_VEL_MAX",
        max_accel_mps2=15.0, accel_limit_name="MPC_ACC_HOR", min_leg_m=0.1, hold_step_s=0.01,
        parameter_suffix=".params",
        advice="use --vehicle generic or plan with --scenario stock-multicopter", waypoint_yaw_deg=math.nan),
}

#: The profile used when none is given (see the module docstring for why).
DEFAULT_VEHICLE = "generic"

# Defaults of the autopilots: the parameter files never lower a stock value.
_ARDU_ANGLE_MAX_CDEG = 3000
_ARDU_ACCEL_CMSS = 250
_PX4_TILT_DEG = 45.0
_PX4_ACC_HOR = 3.0
#: Tilt headroom above what the plan's own speeds and accelerations need, for the position
#: controller to correct errors and gusts, degrees.
TILT_MARGIN_DEG = 10.0


def get_profile(name: str) -> VehicleProfile:
    """The profile called `name`; MissionOptionError naming the value otherwise."""
    try:
        return PROFILES[name]
    except KeyError:
        raise MissionOptionError(f"--vehicle: unknown profile {name!r} (known: {', '.join(sorted(PROFILES))})") from None


def parameter_path(profile: VehicleProfile, mission_path: str | Path) -> Path | None:
    """Where the parameter file of a mission written to `mission_path` goes (None: no file)."""
    if profile.parameter_suffix is None:
        return None
    return Path(mission_path).with_suffix(profile.parameter_suffix)


def required_tilt_deg(kappa: np.ndarray) -> float:
    """Largest tilt the plan needs, degrees: cos(tilt) = W / |thrust| = 1 / kappa.

    With vertical thrust W and horizontal thrust m a + drag (planner.power.thrust_to_weight),
    tan(tilt) = horizontal thrust / W, which is the same angle.
    """
    k = np.maximum(np.asarray(kappa, dtype=float), 1.0)
    return float(np.degrees(np.arccos(1.0 / np.max(k)))) if k.size else 0.0


def vehicle_parameters(profile: VehicleProfile, max_speed_mps: float, max_accel_mps2: float,
                       tilt_deg: float, tolerance_m: float) -> dict[str, float]:
    """Autopilot parameters for a mission commanding up to `max_speed_mps` (m/s).

    max_accel_mps2: the plan's largest horizontal acceleration, m/s^2; tilt_deg: the largest
    tilt it needs (required_tilt_deg), degrees; tolerance_m: the export tolerance, m (the
    waypoint acceptance radius). Values are in the autopilot's own units (ArduCopter: cm, cm/s,
    cm/s^2, centidegrees). Empty for profiles without a parameter file.
    """
    tilt = min(tilt_deg + TILT_MARGIN_DEG, 80.0)
    if profile.name == "arducopter":
        return {
            "WPNAV_SPEED": float(min(max(math.ceil(max_speed_mps * 100.0), 20), 2000)),
            "WPNAV_ACCEL": float(min(max(math.ceil(max_accel_mps2 * 100.0), _ARDU_ACCEL_CMSS), 500)),
            "WPNAV_RADIUS": float(min(max(round(tolerance_m * 100.0), 5), 1000)),
            "ANGLE_MAX": float(min(max(math.ceil(tilt) * 100, _ARDU_ANGLE_MAX_CDEG), 8000)),
        }
    if profile.name == "px4":
        speed = round(min(max(max_speed_mps, 0.5), 20.0), 2)
        return {
            "MPC_XY_VEL_MAX": speed,
            "MPC_XY_CRUISE": speed,
            "MPC_ACC_HOR": round(min(max(max_accel_mps2, _PX4_ACC_HOR), 15.0), 2),
            "MPC_TILTMAX_AIR": float(min(max(math.ceil(tilt), _PX4_TILT_DEG), 89.0)),
        }
    return {}


def format_parameter_file(profile: VehicleProfile, params: dict[str, float], comment: str = "") -> str:
    """The text of the parameter file: ArduPilot ``NAME VALUE`` lines, or QGC's tab-separated PX4 form."""
    head = [f"# {line}" for line in comment.splitlines()]
    if profile.name == "px4":
        lines = head + ["# Vehicle-Id Component-Id Name Value Type"]
        lines += [f"1\t1\t{name}\t{value:.6f}\t{mavlink.MAV_PARAM_TYPE_REAL32}" for name, value in params.items()]
    else:
        lines = head + [f"{name} {value:g}" for name, value in params.items()]
    return "\n".join(lines) + "\n"
