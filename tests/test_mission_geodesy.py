"""Local east/north metres <-> WGS-84 through pymap3d, and the plan -> mission -> metres round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge import DEFAULT_HOME, Home, MissionOptionError, geodetic_to_local, local_to_geodetic, parse_home
from mavlink_bridge import plan_to_mission
from planner.baselines import hover_tour
from planner.params import load_scenario
from planner.plan import Plan


def test_default_home_is_ardupilot_sitl_cmac():
    assert (DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, DEFAULT_HOME.alt_m) == (-35.363261, 149.165230, 584.0)


def test_origin_maps_to_home():
    lat, lon = local_to_geodetic(0.0, 0.0, DEFAULT_HOME)
    assert (float(lat), float(lon)) == pytest.approx((DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg), abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(e=st.floats(-20000, 20000), n=st.floats(-20000, 20000),
       lat0=st.floats(-80, 80), lon0=st.floats(-179, 179), alt0=st.floats(-100, 3000))
def test_local_to_geodetic_round_trips(e, n, lat0, lon0, alt0):
    home = Home(lat0, lon0, alt0)
    lat, lon = local_to_geodetic(e, n, home)
    e2, n2 = geodetic_to_local(lat, lon, home)
    assert float(e2) == pytest.approx(e, abs=1e-6)
    assert float(n2) == pytest.approx(n, abs=1e-6)


def test_offsets_agree_with_a_spherical_approximation():
    """Cross-check against an independent small-offset formula (sphere of the WGS-84 radii)."""
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    phi = math.radians(DEFAULT_HOME.lat_deg)
    m_radius = a * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5  # meridional
    n_radius = a / math.sqrt(1 - e2 * math.sin(phi) ** 2)  # prime vertical
    lat, lon = local_to_geodetic(np.array([500.0, -300.0]), np.array([400.0, 700.0]), DEFAULT_HOME)
    dn = np.radians(lat - DEFAULT_HOME.lat_deg) * m_radius
    de = np.radians(lon - DEFAULT_HOME.lon_deg) * n_radius * math.cos(phi)
    assert de == pytest.approx([500.0, -300.0], abs=0.2)  # the formula ignores meridian convergence
    assert dn == pytest.approx([400.0, 700.0], abs=0.2)  # the formula ignores meridian convergence


def test_plan_to_mission_to_local_metres_round_trips():
    s = load_scenario()
    plan = Plan(s, "pecm-ht", hover_tour(s), np.full(s.n_slots, -1))
    home = Home(47.397742, 8.545594, 488.0)  # another place than the default
    mission, _ = plan_to_mission(plan, home)
    wps = mission.waypoints_local()
    # Every waypoint is a planned position (or a hover's centre), to the metre.
    d = np.linalg.norm(wps[:, None, :] - plan.positions_m[None, :, :], axis=-1).min(axis=1)
    assert d.max() < 1.0
    assert wps[0] == pytest.approx(plan.positions_m[0], abs=1e-3)
    assert mission.home == home


@pytest.mark.parametrize("text, field", [
    ("95,149,584", "latitude 95.0"), ("-35,190,584", "longitude 190.0"), ("-35,149", "expected LAT,LON,ALT"),
    ("-35,abc,584", "longitude 'abc' is not a number"), ("nan,149,584", "latitude nan"),
])
def test_bad_home_is_refused_naming_the_field(text, field):
    with pytest.raises(MissionOptionError) as exc:
        parse_home(text)
    assert str(exc.value).startswith("--home: ") and field in str(exc.value) and "\n" not in str(exc.value)


def test_home_parses_lat_lon_alt():
    assert parse_home(" -35.5, 149.25 ,600") == Home(-35.5, 149.25, 600.0)
