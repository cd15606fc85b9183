import re

import pytest

from planner.errors import ScenarioError
from planner.params import PAPER_SCENARIO, load_scenario

BASE = PAPER_SCENARIO.read_text()


def write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_paper_scenario_is_the_default(paper):
    assert paper.altitude_m == 100 and paper.duration_s == 150 and paper.n_slots == 150
    assert paper.airframe.weight_n == 50 and len(paper.users_m) == 4
    assert paper.channel.reference_snr == pytest.approx(1e5)


def test_stock_multicopter_scenario_loads():
    s = load_scenario(PAPER_SCENARIO.parent / "stock-multicopter.toml")
    assert s.max_speed_mps <= 12 and s.max_accel_mps2 == 2.5


@pytest.mark.parametrize("old,new,field", [
    ("duration_s = 150.0", "duration_s = -150.0", "duration_s"),
    ("slot_s = 1.0", "slot_s = 0.7", "slot_s"),
    ("duration_s = 150.0", "duration_s = 30.0", "duration_s"),  # Vmax*T shorter than the tour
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
