"""The exported stock mission flown by ArduCopter SITL: as planned, and as the model predicts."""

from __future__ import annotations

import numpy as np
import pytest

from mavlink_bridge import export_mission, load_mission
from planner.optimiser import optimise
from planner.params import load_scenario
from sim.arducopter import ArduCopterConfig, ArduCopterParams
from sim.replay import evaluate, replay
from sim.sitl import fly_on_sitl
from sim.tlog import read_tlog, to_flight

pytestmark = pytest.mark.sitl


@pytest.fixture(scope="module")
def stock_flight(sitl_setup, tmp_path_factory):
    work = tmp_path_factory.mktemp("sitl")
    plan = optimise(load_scenario("stock-multicopter"), "gpecm")
    report = export_mission(plan, work / "stock.waypoints", vehicle="arducopter")
    flown = fly_on_sitl(work / "stock.waypoints", work / "stock.tlog", sitl_setup, param_files=(work / "stock.parm",))
    mission = load_mission(work / "stock.waypoints")
    sitl = evaluate(to_flight(read_tlog(work / "stock.tlog"), mission=mission), mission, plan)
    params, _ = ArduCopterParams.from_file(work / "stock.parm")
    model = replay(mission, plan, config=ArduCopterConfig(params))
    return plan, report, flown, sitl, model


def test_sitl_flies_the_stock_export_as_planned(stock_flight):
    """Path phase within 3 % of the plan, track within 2.5 m of the planned positions, EE within 3 %."""
    plan, report, flown, sitl, _ = stock_flight
    assert flown.landed
    r = sitl.results
    assert abs(r["path_phase_s"] / plan.scenario.duration_s - 1) <= 0.03
    assert r["max_deviation_m"] <= 2.5
    assert abs(r["ee_flown_bits_per_joule"] / plan.ee_bits_per_joule - 1) <= 0.03


def test_the_model_predicts_the_sitl_flight(stock_flight):
    """Times within 3 %, and the two tracks within 2 m of each other at equal progress."""
    plan, _, flown, sitl, model = stock_flight
    assert model.results["path_phase_s"] == pytest.approx(sitl.results["path_phase_s"], rel=0.03)
    assert model.flight.end_s == pytest.approx(flown.end_s - flown.start_s, rel=0.03)
    grid = np.linspace(0.0, plan.scenario.duration_s, 2001)

    def at(f):  # where the track is when the mission's clock first reaches each grid time
        sel = np.flatnonzero((f.phase == 1) & np.isfinite(f.mission_time_s))
        tau = f.mission_time_s[sel]
        first = np.concatenate([[True], np.diff(tau) > 0])
        return np.column_stack([np.interp(grid, tau[first], f.position_m[sel[first], i]) for i in range(2)])

    assert np.max(np.linalg.norm(at(sitl.flight) - at(model.flight), axis=1)) <= 2.0
