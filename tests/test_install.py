"""Installed like a real package: a wheel in a fresh virtualenv runs the main job from an empty folder."""

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _run(cmd, cwd, timeout=900):
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                       env={k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")})
    assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


@pytest.mark.slow
def test_a_wheel_in_a_fresh_venv_runs_the_main_job_from_an_empty_folder(tmp_path):
    dist, env, work = tmp_path / "dist", tmp_path / "venv", tmp_path / "work"
    work.mkdir()
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(dist), str(REPO)], tmp_path)
    wheel = next(dist.glob("uav_ee_planner-*.whl"))
    venv.create(env, with_pip=True)
    bin_ = env / "bin"
    _run([str(bin_ / "python"), "-m", "pip", "install", "--quiet", str(wheel)], tmp_path)

    r = _run([str(bin_ / "planner"), "export", "--mission", "out.waypoints", "--quiet"], work)
    assert "items" in r.stdout
    assert sorted(p.name for p in work.iterdir()) == ["out.waypoints"]
    assert (work / "out.waypoints").read_text().startswith("QGC WPL 110")
    # The code and the scenarios came from the venv, not from this source tree.
    probe = ("import planner, planner.params as p; print(planner.__file__); "
             "print(','.join(p.builtin_scenarios())); print(p.load_scenario('stock-multicopter').duration_s)")
    where, names, duration = _run([str(bin_ / "python"), "-c", probe], work).stdout.split()
    assert Path(where).is_relative_to(env) and not Path(where).is_relative_to(REPO)
    assert names == "paper,stock-multicopter" and float(duration) == 400.0
    # The MAVLink commands reach the shell through the entry points the wheel carries; the
    # default install leaves out the optional extras (cvxpy, matplotlib).
    assert "upload" in _run([str(bin_ / "planner"), "--help"], work).stdout
    extras = _run([str(bin_ / "python"), "-c", "import importlib.util as u; "
                   "print(u.find_spec('cvxpy') is None, u.find_spec('matplotlib') is None)"], work).stdout.split()
    assert extras == ["True", "True"]
    r = subprocess.run([str(bin_ / "planner"), "figures", "--out", "figs"], cwd=work, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "pip install 'uav-ee-planner[plots]'" in r.stderr and r.stderr.count("\n") == 1
    assert not (work / "figs").exists()
