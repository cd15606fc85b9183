"""The exporter chooses an ArduCopter mission by flying candidates on the model (sim.choose)."""

from __future__ import annotations

import argparse
import dataclasses
import io

import pytest

from mavlink_bridge import add_export_arguments, export_mission, load_mission, run_export
from planner.optimiser import optimise
from planner.params import load_scenario, validate
from sim.arducopter import RANGES, ArduCopterConfig, ArduCopterParams
from sim.replay import replay


@pytest.fixture(scope="module")
def small_stock_plan():
    """A 90 s plan at the stock multicopter's limits (8 m/s, 2.5 m/s^2) around three close users."""
    base = load_scenario("stock-multicopter")
    sc = validate(dataclasses.replace(base, duration_s=90.0, max_speed_mps=8.0,
                                      users_m=((120.0, 0.0), (120.0, 120.0), (0.0, 120.0))))
    return optimise(sc, "gpecm")


def test_the_arducopter_export_meets_the_bounds_when_flown_on_its_model(small_stock_plan, tmp_path):
    report = export_mission(small_stock_plan, tmp_path / "m.waypoints", vehicle="arducopter")
    pred = report.prediction
    assert pred["met"] and pred["candidates"] >= 5
    assert abs(pred["path_phase_s"] / pred["plan_s"] - 1) <= 0.03 and pred["deviation_m"] <= 2.5
    for name, value in report.parameters.items():
        lo, hi = RANGES[name]
        assert lo <= value <= hi, name
    # Flying what was written (mission and .parm, at the replay's 50 Hz) gives the flight predicted.
    params, ignored = ArduCopterParams.from_file(tmp_path / "m.parm")
    assert ignored == []
    flown = replay(load_mission(tmp_path / "m.waypoints"), small_stock_plan, config=ArduCopterConfig(params)).results
    assert flown["path_phase_s"] == pytest.approx(pred["path_phase_s"], rel=0.01)
    assert flown["max_deviation_m"] == pytest.approx(pred["deviation_m"], abs=0.2)
    assert flown["ee_flown_bits_per_joule"] == pytest.approx(pred["ee_flown_bits_per_joule"], rel=0.01)
    # The plain compression it replaces is flown far slower: what the choice is for.
    plain = export_mission(small_stock_plan, tmp_path / "plain.waypoints", vehicle="px4", tolerance_m=1.0)
    slow = replay(load_mission(tmp_path / "plain.waypoints"), small_stock_plan).results  # stock ArduCopter
    assert plain.prediction == {} and slow["path_phase_s"] > 1.2 * pred["plan_s"]


def test_bounds_no_candidate_meets_are_said_with_what_would_help(small_stock_plan, tmp_path):
    parser = add_export_arguments(argparse.ArgumentParser())
    args = parser.parse_args(["--mission", str(tmp_path / "m.waypoints"), "--vehicle", "arducopter",
                              "--max-deviation-m", "0.05"])
    out, err = io.StringIO(), io.StringIO()
    assert run_export(args, small_stock_plan, out, err) == 0  # the closest mission is written
    line = err.getvalue()
    assert line.startswith("warning: no mission met the bounds on the arducopter model")
    assert "--max-deviation-m" in line and line.count("\n") == 1
    assert "predicted flight" in out.getvalue() and (tmp_path / "m.waypoints").exists()


def test_a_profile_without_a_flight_model_exports_the_plain_compression(small_stock_plan, tmp_path):
    report = export_mission(small_stock_plan, tmp_path / "m.waypoints", vehicle="generic", tolerance_m=2.0)
    assert report.prediction == {} and report.encoding == "chords" and report.tolerance_m == 2.0


def test_straddled_corners_halve_the_chords_error(small_stock_plan):
    from mavlink_bridge.mission import plan_to_mission
    from sim.replay import max_deviation_m

    q = small_stock_plan.positions_m
    chords, _ = plan_to_mission(small_stock_plan, tolerance_m=3.0, profile="arducopter")
    straddled, rep = plan_to_mission(small_stock_plan, tolerance_m=3.0, profile="arducopter", straddle=True)
    a = max_deviation_m(chords.waypoints_local(), q)
    b = max_deviation_m(straddled.waypoints_local(), q)
    assert rep.encoding == "straddled chords" and len(straddled.items) <= len(chords.items) + 2
    assert a == pytest.approx(3.0, rel=0.1) and b < 0.75 * a


def test_advice_names_the_limits_the_scenario_already_sets_and_those_it_leaves_free():
    import dataclasses
    from types import SimpleNamespace

    from planner.params import load_scenario
    from sim.choose import _limits_advice

    stock = load_scenario("stock-multicopter")
    free = dataclasses.replace(stock, max_accel_mps2=None, max_jerk_mps3=None, max_corner_accel_mps2=None)
    assert "max_corner_accel_mps2" in _limits_advice(SimpleNamespace(scenario=free))
    hard = dataclasses.replace(stock, max_accel_mps2=3.0, max_jerk_mps3=4.0, max_corner_accel_mps2=None)
    text = _limits_advice(SimpleNamespace(scenario=hard))
    assert "names max_accel_mps2 3, max_jerk_mps3 4" in text and "max_corner_accel_mps2 unset" in text
