import json
import subprocess
import sys

import pytest

from planner.cli import main


def test_solve_json_on_a_scenario_file(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    scen.write_text("""
[airframe]
weight_n = 50.0
[scenario]
altitude_m = 100.0
duration_s = 40.0
slot_s = 1.0
max_speed_mps = 30.0
users_m = [[150.0, 0.0], [150.0, 150.0], [0.0, 150.0]]
""")
    out = tmp_path / "plan.json"
    assert main(["solve", "--scenario", str(scen), "--json", "--quiet", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("ee_bits_per_joule", "min_user_bits", "energy_j", "ao_iterations", "solve_seconds"):
        assert key in summary
    plan = json.loads(out.read_text())
    assert plan["summary"]["ee_bits_per_joule"] == summary["ee_bits_per_joule"]


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "planner.cli", "solve", "--T", "-5"], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "duration_s" in r.stderr and "-5" in r.stderr
    assert not list(tmp_path.iterdir())


def test_export_options_are_checked_before_solving(tmp_path):
    r = subprocess.run([sys.executable, "-m", "planner.cli", "export", "--home=abc",
                        "--mission", str(tmp_path / "x.waypoints")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--home" in r.stderr
    assert "solving" not in r.stderr  # refused before the optimiser ran
    assert not list(tmp_path.iterdir())


def test_unwritable_output_is_one_line(tmp_path):
    from planner.errors import OutputError
    from planner.plan import write_atomic

    with pytest.raises(OutputError, match="cannot write"):
        write_atomic(tmp_path / "missing" / "plan.json", "{}")
    r = subprocess.run([sys.executable, "-m", "planner.cli", "solve", "--T", "100", "--quiet",
                        "--out", str(tmp_path / "missing" / "plan.json")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--out" in r.stderr and r.stderr.count("\n") == 1


def test_compare_checks_every_duration_before_solving(monkeypatch):
    import planner.cli as cli
    from planner.errors import ScenarioError
    from planner.params import load_scenario

    solved = []
    monkeypatch.setattr(cli, "solve_plan", lambda sc, scheme, quiet=True: solved.append(sc.duration_s))
    with pytest.raises(ScenarioError, match="duration_s"):
        cli.compare(load_scenario(), [150.0, -1.0])
    with pytest.raises(ScenarioError, match="--T"):
        cli._parse_durations("150,,200")
    assert solved == []


def test_figures_are_drawn_and_a_bad_duration_stops_them_before_any_solve(small, tmp_path):
    from planner.errors import ScenarioError
    from planner.figures import make_figures

    with pytest.raises(ScenarioError, match="duration_s"):
        make_figures(small, tmp_path / "bad", [40.0, -3.0])
    assert not (tmp_path / "bad").exists()
    paths = make_figures(small, tmp_path / "figs", [40.0, 50.0])
    assert [p.name for p in paths] == ["fig2_trajectories.png", "fig3_power.png", "fig4_ee_vs_T.png"]
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in paths)
