"""`sim stream` as a process: it streams to the ground station its --gcs names, a download through
that link matches the file, it stops by itself after --duration and writes its MCAP log."""

from __future__ import annotations

import subprocess
import sys

from mavlink_bridge import write_mission
from mavlink_bridge.link import open_link
from mavlink_bridge.protocol import mission_differences
from mavlink_bridge.upload import download_mission
from sim.review import read_log
from test_sim_vehicle import make_mission


def test_sim_stream_to_a_listening_ground_station_then_stops_after_duration(tmp_path):
    mission = make_mission([(0, 0), (150, 0), (150, 150)], speeds=[None, 12, 12], alt=30.0)
    path = tmp_path / "m.waypoints"
    write_mission(mission, path, "waypoints")
    gcs = open_link("udpin:127.0.0.1:0")
    port = gcs.port.getsockname()[1]
    log = tmp_path / "stream.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "sim.cli", "stream", str(path), "--gcs", f"udpout:127.0.0.1:{port}",
                             "--speedup", "20", "--duration", "40", "--mcap", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = download_mission(gcs, timeout_s=0.5, retries=8, heartbeat_timeout_s=10.0)
        assert mission_differences(mission, got) == []
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
        gcs.close()
    assert proc.returncode == 0, err
    assert "duration" in out
    rec = read_log(log)
    assert rec["n"] == 40 * 50 + 1  # steps 0..2000 shown at sim time 40 s, 50 Hz
    assert rec["metadata"]["uavsim.run"]["status"] == "stopped"  # not the whole mission: never "complete"
