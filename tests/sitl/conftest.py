"""Tests against a real ArduCopter: ArduPilot's SITL, when ARDUPILOT_SITL and ARDUPILOT_DEFAULTS name it.

ARDUPILOT_SITL: the arducopter binary (./waf configure --board sitl && ./waf copter);
ARDUPILOT_DEFAULTS: its Tools/autotest/default_params/copter.parm. Without them every test here
is skipped with that reason (CI has no SITL). SITL runs in a private network namespace
(sim.sitl), so nothing listens outside this machine.
"""

from __future__ import annotations

import pytest

from sim.sitl import SitlSetup


def pytest_collection_modifyitems(config, items):
    if SitlSetup.from_environment() is not None:
        return
    skip = pytest.mark.skip(reason="ARDUPILOT_SITL and ARDUPILOT_DEFAULTS are not set (no ArduPilot SITL here)")
    for item in items:
        if "sitl" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def sitl_setup():
    return SitlSetup.from_environment(speedup=10.0)
