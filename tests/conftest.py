import dataclasses

import numpy as np
import pytest

from planner.baselines import hover_tour
from planner.params import load_scenario, validate
from planner.plan import Plan


@pytest.fixture(scope="session")
def paper():
    return load_scenario()


@pytest.fixture(scope="session")
def small():
    """A quick scenario: three users close by, 40 slots, the paper's airframe and link."""
    base = load_scenario()
    return validate(dataclasses.replace(base, duration_s=40.0, max_speed_mps=30.0,
                                        users_m=((150.0, 0.0), (150.0, 150.0), (0.0, 150.0))))


@pytest.fixture(scope="session")
def small_accel(small):
    return validate(dataclasses.replace(small, duration_s=50.0, max_accel_mps2=4.0))


@pytest.fixture(scope="module")
def mission():
    """The paper's PECM-HT plan as a mission (holds, speed changes, few items)."""
    from mavlink_bridge import plan_to_mission

    s = load_scenario()
    m, _ = plan_to_mission(Plan(s, "pecm-ht", hover_tour(s), np.full(s.n_slots, -1)))
    return m
