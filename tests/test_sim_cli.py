"""The `sim` command line: replay and review, errors as one line."""

from __future__ import annotations

import json
import subprocess
import sys

from mavlink_bridge import write_mission
from sim.cli import main
from test_sim_vehicle import make_mission


def test_replay_json_then_review_with_plots(tmp_path, capsys):
    mission = tmp_path / "m.waypoints"
    write_mission(make_mission([(0, 0), (300, -100), (500, 400), (0, 0)], speeds=[None, 12, 12, 12], alt=100.0),
                  mission, "waypoints")
    log = tmp_path / "flight.mcap"
    assert main(["replay", str(mission), "--mcap", str(log), "--rate", "10", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in ("ee_flown_bits_per_joule", "energy_j", "flight_time_s", "max_path_error_m"):
        assert isinstance(res[key], float)
    assert res["accel_mps2"] == 2.5 and res["status"] == "complete"
    assert main(["review", str(log), "--plots", str(tmp_path / "plots"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["energy_j"] == res["energy_j"] or abs(s["energy_j"] / res["energy_j"] - 1) < 1e-12
    assert s["ee_flown_bits_per_joule"] == res["ee_flown_bits_per_joule"] or \
        abs(s["ee_flown_bits_per_joule"] / res["ee_flown_bits_per_joule"] - 1) < 1e-9
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == ["power.png", "snr.png", "track.png"]
    assert main(["review", str(log)]) == 0
    assert "worst-user bits" in capsys.readouterr().out


def test_replay_without_a_plan_attaches_the_scenario_it_used_and_says_there_was_no_plan(tmp_path, capsys):
    from mcap.reader import make_reader

    from planner.params import builtin_scenario_text
    from sim import schemas as S

    mission = tmp_path / "m.waypoints"
    write_mission(make_mission([(0, 0), (300, -100), (0, 0)], speeds=[None, 12, 12], alt=100.0), mission, "waypoints")
    scenario = tmp_path / "mine.toml"
    scenario.write_text(builtin_scenario_text("paper").replace("tx_power_dbm = 20.0", "tx_power_dbm = 23.0"))
    for extra, name, data in (([], "paper.toml", builtin_scenario_text("paper").encode()),
                              (["--scenario", str(scenario)], "mine.toml", scenario.read_bytes())):
        log = tmp_path / f"{name}.mcap"
        assert main(["replay", str(mission), "--mcap", str(log), "--rate", "10", *extra]) == 0
        capsys.readouterr()
        with open(log, "rb") as f:
            reader = make_reader(f)
            run = next(m.metadata for m in reader.iter_metadata() if m.name == S.METADATA_RUN)
            atts = {a.name: a.data for a in reader.iter_attachments()}
        assert run["plan"] == "none" and run["planner_attachment"] == ""
        assert run["scenario_attachment"] == name and atts[name] == data


def test_errors_are_one_line_and_exit_2(tmp_path):
    for argv in (["replay", str(tmp_path / "missing.waypoints"), "--mcap", str(tmp_path / "f.mcap")],
                 ["replay", str(tmp_path / "missing.waypoints"), "--mcap", str(tmp_path / "no" / "f.mcap")],
                 ["review", str(tmp_path / "missing.mcap")]):
        r = subprocess.run([sys.executable, "-m", "sim.cli", *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        line = r.stderr.strip()
        assert "\n" not in line and line.split(":")[0].endswith("Error")
    assert not (tmp_path / "f.mcap").exists()


def test_a_bad_option_is_one_line_naming_it():
    for argv in ([sys.executable, "-m", "sim.cli", "replay", "m.waypoints", "--mcap", "f.mcap", "--rate", "fast"],
                 [sys.executable, "-m", "planner.cli", "export", "--mission", "m.waypoints", "--tolerance-m", "abc"]):
        r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2
        assert r.stderr.count("\n") == 1 and "invalid float value" in r.stderr and "--help" in r.stderr, r.stderr


def test_review_refuses_a_file_that_is_not_a_finished_log(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n not really")
    r = subprocess.run([sys.executable, "-m", "sim.cli", "review", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("LogFileError: ")



def test_a_mission_without_return_or_land_is_flown_with_a_warning(tmp_path):
    """A file cut at an item boundary still loads; the replay says it looks incomplete."""
    import subprocess
    import sys

    full = tmp_path / "full.waypoints"
    full.write_text("QGC WPL 110\n"
                    "0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.16523\t584\t1\n"
                    "1\t0\t3\t22\t0\t0\t0\t0\t-35.363261\t149.16523\t20\t1\n"
                    "2\t0\t3\t16\t0\t0\t0\t0\t-35.362361\t149.16523\t20\t1\n"
                    "3\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1\n")
    cut = tmp_path / "cut.waypoints"
    cut.write_text("".join(full.read_text().splitlines(keepends=True)[:4]))
    runs = {}
    for f in (full, cut):
        runs[f.name] = subprocess.run([sys.executable, "-m", "sim.cli", "replay", str(f), "--mcap",
                                       str(tmp_path / f"{f.stem}.mcap")], capture_output=True, text=True, timeout=120)
    assert runs["full.waypoints"].returncode == 0 and "warning" not in runs["full.waypoints"].stderr
    assert runs["cut.waypoints"].returncode == 0 and "no RETURN_TO_LAUNCH or LAND" in runs["cut.waypoints"].stderr
