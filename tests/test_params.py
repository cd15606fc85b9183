import dataclasses
import re

import numpy as np

import pytest

from planner.errors import ScenarioError
from planner.params import builtin_scenario_text, builtin_scenarios, load_scenario

BASE = builtin_scenario_text("paper")


def write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_built_in_scenarios_are_found_by_name_and_files_by_path(tmp_path, monkeypatch):
    assert builtin_scenarios() == ["paper", "stock-multicopter"]
    assert load_scenario("paper") == load_scenario()
    assert load_scenario("stock-multicopter").duration_s == 400
    (tmp_path / "paper.toml").write_text(BASE.replace("duration_s = 150.0", "duration_s = 120.0"))
    monkeypatch.chdir(tmp_path)
    assert load_scenario("paper.toml").duration_s == 120  # a file name is a file
    assert load_scenario("paper").duration_s == 150  # a bare word is the built-in
    with pytest.raises(ScenarioError, match=r"'papr': no such built-in scenario \(built-in: paper, stock-multicopter; "
                                            r"write ./papr for a file\)"):
        load_scenario("papr")
    with pytest.raises(ScenarioError, match=r"duration_s: belongs in the \[scenario\] table"):
        load_scenario(write(tmp_path, "duration_s = 150.0\n" + BASE))


def test_paper_scenario_is_the_default(paper):
    assert paper.altitude_m == 100 and paper.duration_s == 150 and paper.n_slots == 150
    assert paper.airframe.weight_n == 50 and len(paper.users_m) == 4
    assert paper.channel.reference_snr == pytest.approx(1e5)


def test_stock_multicopter_scenario_loads():
    s = load_scenario("stock-multicopter")
    assert s.max_speed_mps <= 12 and s.max_accel_mps2 == 2.5


@pytest.mark.parametrize("old,new,field", [
    ("duration_s = 150.0", "duration_s = -150.0", "duration_s"),
    ("slot_s = 1.0", "slot_s = 0.7", "slot_s"),
    ("max_speed_mps = 40.0", "max_speed_mps = nan", "max_speed_mps"),
    ("altitude_m = 100.0", "altitude_m = 100.0\ncolour = 3", "colour"),
    ("weight_n = 50.0", "weight_n = 50.0\nwings = 2", "wings"),
    ("users_m = [[300.0, -100.0], [500.0, 400.0], [100.0, 700.0], [-300.0, 400.0]]", "users_m = [[300.0, -100.0]]", "users_m"),
    ("users_m = [[300.0, -100.0], [500.0, 400.0], [100.0, 700.0], [-300.0, 400.0]]", "users_m = [[300.0], [1.0, 2.0]]", "users_m[0]"),
    ("weight_n = 50.0", "weight_n = 0.0", "weight_n"),
    ("duration_s = 150.0", "duration_s = 1.0e9", "duration_s"),  # more slots than MAX_SLOTS
])
def test_bad_values_are_rejected_naming_the_field(tmp_path, old, new, field):
    assert old in BASE
    with pytest.raises(ScenarioError, match=re.escape(field)):
        load_scenario(write(tmp_path, BASE.replace(old, new)))


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="TOML"):
        load_scenario(write(tmp_path, "[scenario\n"))
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path)  # a directory
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(BASE.replace("# ", "# \xe9 ", 1).encode("latin-1"))
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(latin1)


def test_a_T_too_short_to_reach_every_user_warns_with_the_shortest_T_and_still_solves(tmp_path):
    """Users need not be flown over to be served: a short T is a warning, not an error."""
    from planner.errors import ScenarioWarning
    from planner.optimiser import solve
    from planner.params import shortest_reaching_duration_s

    with pytest.warns(ScenarioWarning, match=r"duration_s: 30 s .*\(T >= 59 s reaches every user\)"):
        short = load_scenario(write(tmp_path, BASE.replace("duration_s = 150.0", "duration_s = 30.0")))
    assert shortest_reaching_duration_s(short) == pytest.approx(2354.74 / 40.0, abs=0.1)  # the tour at Vmax
    for scheme in ("gpecm", "pecm-ht"):
        plan = solve(short, scheme)
        assert np.max(np.linalg.norm(plan.velocities_mps, axis=1)) <= short.max_speed_mps * (1 + 1e-6)
        assert np.min(plan.user_bits) > 0  # every user is served, from afar
    # An acceleration limit adds the start from and the stop to a hover.
    limited = dataclasses.replace(short, max_accel_mps2=4.0)
    assert shortest_reaching_duration_s(limited) == pytest.approx(2354.74 / 40.0 + 10.0, abs=0.1)


def test_a_T_that_reaches_every_user_does_not_warn(paper):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        paper.with_duration(100.0)
