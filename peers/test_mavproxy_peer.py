"""MAVProxy (a real ground station, from PyPI) against `sim stream`: `wp list`, `wp save FILE`, and
the saved file is the exported mission (MAVProxy writes 6 decimals: compared within that).

Not part of the main test run (outside `testpaths`): CI runs it with MAVProxy installed in its own
virtualenv, `MAVPROXY=.venv-mavproxy/bin/mavproxy.py python -m pytest peers`. Without MAVPROXY
the test fails, loudly: a peer test that skips proves nothing.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from mavlink_bridge import load_mission, plan_to_mission, write_mission
from planner.baselines import hover_tour
from planner.params import load_scenario
from planner.plan import Plan

mavlink = mavutil.mavlink
DEADLINE_S = 60.0


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _stop(proc: subprocess.Popen) -> None:
    """Terminate `proc`, then kill it if it has not gone within 5 s; always reaped."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _saved_items(path: Path) -> list[list[float]]:
    lines = path.read_text().splitlines()
    assert lines[0].startswith("QGC WPL 110"), lines[:1]
    return [[float(v) for v in line.split("\t")] for line in lines[1:] if line.strip() and not line.startswith("#")]


def test_mavproxy_downloads_the_mission_sim_stream_flies(tmp_path):
    mavproxy = os.environ.get("MAVPROXY")
    assert mavproxy, "MAVPROXY is not set: point it at mavproxy.py (CI: .venv-mavproxy/bin/mavproxy.py)"
    mavproxy = Path(mavproxy).resolve()
    assert mavproxy.is_file(), f"MAVPROXY={mavproxy}: no such file"
    python = mavproxy.parent / "python"
    s = load_scenario()
    mission, _ = plan_to_mission(Plan(s, "pecm-ht", hover_tour(s), np.full(s.n_slots, -1)))
    exported = tmp_path / "exported.waypoints"
    write_mission(mission, exported, "waypoints")
    saved = tmp_path / "saved.waypoints"
    port = _free_udp_port()
    procs = []
    try:
        # The vehicle listens first; MAVProxy sends to it, so its start-up `wp list` reaches the vehicle.
        stream_out = tmp_path / "stream.out"
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "sim.cli", "stream", str(exported), "--gcs", f"udpin:127.0.0.1:{port}",
             "--speedup", "5", "--duration", "300"],
            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=open(stream_out, "w"), stdin=subprocess.DEVNULL))
        ready = time.monotonic() + 20.0
        while "vehicle 1/1 on" not in stream_out.read_text():
            assert procs[0].poll() is None, f"sim stream exited: {stream_out.read_text()[-2000:]}"
            assert time.monotonic() < ready, "sim stream did not come up within 20 s"
            time.sleep(0.1)
        procs.append(subprocess.Popen(
            [str(python if python.exists() else sys.executable), str(mavproxy), f"--master=udpout:127.0.0.1:{port}",
             "--non-interactive", "--state-basedir", str(tmp_path / "state"), "--aircraft", "streamtest",
             "--cmd", f"wp list; wp save {saved}"],
            cwd=tmp_path, stdout=open(tmp_path / "mavproxy.out", "w"), stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL))
        deadline = time.monotonic() + DEADLINE_S
        want = len(mission.items)
        while time.monotonic() < deadline:
            if saved.exists() and len(_saved_items(saved)) == want:
                break
            for p in procs:
                assert p.poll() is None, (f"{p.args[1]} exited early ({p.returncode}):\n"
                                          + (tmp_path / "mavproxy.out").read_text()[-2000:])
            time.sleep(0.2)
        else:
            raise AssertionError(f"MAVProxy saved no complete mission in {DEADLINE_S:g} s:\n"
                                 + (tmp_path / "mavproxy.out").read_text()[-3000:])
    finally:
        for p in reversed(procs):
            _stop(p)
    rows = _saved_items(saved)
    assert len(rows) == len(load_mission(exported).items)
    for row, item in zip(rows, load_mission(exported).items):
        seq, _current, frame, command = (int(v) for v in row[:4])
        assert (seq, frame, command, int(row[11])) == (item.seq, item.frame, item.command, item.autocontinue)
        # What MISSION_ITEM_INT carries exactly: float32 parameters and altitude, 1e-7 degree integers;
        # MAVProxy prints each with 6 decimals, so the saved value is within 0.5e-6 of it.
        exact = [float(np.float32(v)) for v in (item.param1, item.param2, item.param3, item.param4)]
        exact += [round(item.x * 1e7) / 1e7, round(item.y * 1e7) / 1e7, float(np.float32(item.z))]
        for got, want, name in zip(row[4:11], exact, ("param1", "param2", "param3", "param4", "x", "y", "z")):
            assert abs(got - want) <= 0.5e-6 + 1e-9, f"item {seq} {name}: saved {got}, exported {want}"
