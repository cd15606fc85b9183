"""Local east/north offsets of a plan <-> WGS-84 latitude/longitude, through pymap3d.

Units: distances in metres, angles in degrees, altitudes in metres. The local frame of a plan is
east/north/up (ENU) with its origin at the home point, so q = (x, y) = (east, north); a plan's
points are taken at home's height, since mission altitudes are relative to home
(MAV_FRAME_GLOBAL_RELATIVE_ALT). The home altitude is above mean sea level as an autopilot
reports it, used as the ellipsoidal height h0 of the ENU origin: over a mission, a few km, the
geoid-ellipsoid separation is a constant offset and moves nothing horizontally.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from mavlink_bridge.errors import MissionOptionError


@dataclass(frozen=True)
class Home:
    """Where the local frame's origin is: latitude and longitude in degrees, altitude in metres AMSL."""

    lat_deg: float
    lon_deg: float
    alt_m: float


#: The home used when none is given: ArduPilot SITL's default location, CMAC (Canberra Model
#: Aircraft Club, Australia), -35.363261, 149.165230 at 584 m, so an exported mission flies in
#: a stock `sim_vehicle.py -v ArduCopter` without setting a location.
DEFAULT_HOME = Home(-35.363261, 149.165230, 584.0)


def local_to_geodetic(east_m, north_m, home: Home = DEFAULT_HOME) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (degrees) of points `east_m`, `north_m` (metres) from `home`.

    The points lie at home's height (the surface a mission's relative altitudes are measured
    from), not on home's tangent plane, so geodetic_to_local gives back exactly the same metres:
    the up offset of that surface at (east, north), -8 cm at 1 km, is found by fixed-point
    iteration through pymap3d (three rounds reach well below a micrometre at 50 km).
    """
    e = np.asarray(east_m, dtype=float)
    n = np.asarray(north_m, dtype=float)
    h0 = home.alt_m
    up = np.zeros_like(e)
    for _ in range(3):
        lat, lon, _ = pymap3d.enu2geodetic(e, n, up, home.lat_deg, home.lon_deg, h0)
        _, _, up = pymap3d.geodetic2enu(lat, lon, np.full_like(e, h0), home.lat_deg, home.lon_deg, h0)
    lat, lon, _ = pymap3d.enu2geodetic(e, n, up, home.lat_deg, home.lon_deg, h0)
    return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)


def geodetic_to_local(lat_deg, lon_deg, home: Home = DEFAULT_HOME) -> tuple[np.ndarray, np.ndarray]:
    """East and north offsets (metres) from `home` of points at `lat_deg`, `lon_deg` (degrees), at home's height."""
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    e, n, _ = pymap3d.geodetic2enu(lat, lon, np.full_like(lat, home.alt_m), home.lat_deg, home.lon_deg,
                                   home.alt_m)
    return np.asarray(e, dtype=float), np.asarray(n, dtype=float)


def check_home(home: Home, name: str = "home") -> Home:
    """Return `home` if its fields are finite and in range, else raise MissionOptionError naming the field."""
    for field, value, lo, hi in (("latitude", home.lat_deg, -90.0, 90.0), ("longitude", home.lon_deg, -180.0, 180.0),
                                 ("altitude", home.alt_m, -500.0, 10000.0)):
        if not math.isfinite(value) or not lo <= value <= hi:
            raise MissionOptionError(f"{name}: {field} {value!r} is outside {lo:g}..{hi:g}")
    return home


def parse_home(text: str, name: str = "--home") -> Home:
    """Parse "LAT,LON,ALT" (degrees, degrees, metres AMSL) into a checked Home.

    Raises MissionOptionError naming `name`, the field and the value on anything else.
    """
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise MissionOptionError(f"{name}: expected LAT,LON,ALT (degrees, degrees, metres AMSL), got {text!r}")
    values = []
    for field, part in zip(("latitude", "longitude", "altitude"), parts):
        try:
            values.append(float(part))
        except ValueError:
            raise MissionOptionError(f"{name}: {field} {part!r} is not a number (expected LAT,LON,ALT)") from None
    return check_home(Home(*values), name)
