"""Real flights from MAVLink telemetry logs: reading a .tlog, and reviewing it against a plan."""

from __future__ import annotations

import random
import struct

import numpy as np
import pytest

from pymavlink.dialects.v20 import ardupilotmega as apm  # MAVLink 2 frames, as ArduPilot sends

from mavlink_bridge import DEFAULT_HOME, local_to_geodetic, write_mission
from sim.errors import LogFileError
from sim.tlog import read_tlog, to_flight
from test_sim_vehicle import make_mission

T0_US = 1_700_000_000_000_000


def synthetic_tlog(path, speedup=10.0):
    """A flight as an autopilot reports it: climb to 30 m, 200 m east at 5 m/s, back, land; 10 Hz.

    Wall times run `speedup` times slower than the vehicle's clock (as SITL's may), and a ground
    station's heartbeat is mixed in: the reader must time by time_boot_ms and skip it.
    """
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = apm.MAVLink(None, srcSystem=255, srcComponent=190)
    packets = []

    def put(msg, t_s, m=mav):
        packets.append((t_s, len(packets), struct.pack(">Q", T0_US + int(t_s / speedup * 1e6)) + msg.pack(m)))

    t = np.arange(0.0, 120.0, 0.1)
    z = np.clip(np.minimum(t * 2.5, 30.0), 0, 30) - np.clip((t - 110.0) * 3.0, 0, 30)
    x = np.interp(t, [0, 12, 52, 92, 110], [0, 0, 200, 0, 0])
    vx = np.gradient(x, t)
    vz = np.gradient(z, t)
    lat, lon = local_to_geodetic(x, np.zeros_like(x), DEFAULT_HOME)
    for k, tk in enumerate(t):
        ms = int(round(tk * 1000))
        if k % 10 == 0:
            base = 128 if tk < 119 else 0
            put(apm.MAVLink_heartbeat_message(2, 3, base | 1, 3, 4, 3), tk)
            put(apm.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), tk, gcs)
        put(apm.MAVLink_global_position_int_message(ms, int(round(lat[k] * 1e7)), int(round(lon[k] * 1e7)),
                                                    int((DEFAULT_HOME.alt_m + z[k]) * 1000), int(z[k] * 1000),
                                                    0, int(vx[k] * 100), int(-vz[k] * 100), 0), tk)
    for seq, tk in ((2, 12.0), (4, 52.0), (6, 92.0)):
        put(apm.MAVLink_statustext_message(6, f"Reached command #{seq}".encode()), tk + 0.05)
    path.write_bytes(b"".join(p for _, _, p in sorted(packets)))  # in the order they were heard
    return t, x, z


def test_a_tlog_is_read_on_the_vehicles_clock_into_a_track(tmp_path):
    t, x, z = synthetic_tlog(tmp_path / "f.tlog")
    tr = read_tlog(tmp_path / "f.tlog")
    assert len(tr.t_s) == len(t) and tr.t_s[-1] == pytest.approx(t[-1], abs=1e-3)
    assert tr.home.lat_deg == pytest.approx(DEFAULT_HOME.lat_deg, abs=1e-7)
    assert np.max(np.abs(tr.position_m[:, 0] - x)) < 0.02 and np.max(np.abs(tr.position_m[:, 2] - z)) < 0.002
    assert tr.reached_s == {2: pytest.approx(12.0, abs=0.11), 4: pytest.approx(52.0, abs=0.11),
                            6: pytest.approx(92.0, abs=0.11)}
    assert tr.armed_s[0] == pytest.approx(0.0, abs=0.11) and tr.armed_s[1] == pytest.approx(118.0, abs=0.11)


def test_a_logged_flight_has_the_mission_phases_of_its_waypoints(tmp_path):
    synthetic_tlog(tmp_path / "f.tlog")
    mission = make_mission([(0, 0), (200, 0), (0, 0)], speeds=[None, 5, 5], alt=30.0)
    f = to_flight(read_tlog(tmp_path / "f.tlog"), mission=mission)
    assert f.mission_start_s == pytest.approx(12.0, abs=0.15) and f.mission_end_s == pytest.approx(92.0, abs=0.15)
    clock = f.mission_time_s[f.phase == 1]
    assert np.nanmax(clock) == pytest.approx(80.0, abs=1.0)  # the mission's own 80 s timeline, reached
    assert np.all(np.diff(clock) >= -1e-9)
    speed = np.hypot(f.velocity_mps[:, 0], f.velocity_mps[:, 1])
    assert np.median(speed[f.phase == 1]) == pytest.approx(5.0, abs=0.05)


def test_sim_review_of_a_tlog_reports_planned_against_flown(tmp_path, capsys):
    import json

    from sim.cli import main

    synthetic_tlog(tmp_path / "f.tlog")
    mission = make_mission([(0, 0), (200, 0), (0, 0)], speeds=[None, 5, 5], alt=30.0)
    write_mission(mission, tmp_path / "m.waypoints", "waypoints")
    assert main(["review", str(tmp_path / "f.tlog"), "--scenario", "paper", "--mission", str(tmp_path / "m.waypoints"),
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == "logged" and s["mission_time_s"] == pytest.approx(80.0, abs=0.2)
    assert s["ee_flown_bits_per_joule"] > 0 and len(s["user_bits"]) == 4
    assert main(["review", str(tmp_path / "f.tlog")]) == 2  # a .tlog needs --plan or --scenario
    assert "give --plan" in capsys.readouterr().err


@pytest.mark.parametrize("seed", range(8))  # seed 6 looks enough like frames to trip pymavlink's indexer
def test_random_bytes_are_not_a_telemetry_log_in_one_line(tmp_path, seed):
    (tmp_path / "junk.tlog").write_bytes(random.Random(seed).randbytes(4000))
    with pytest.raises(LogFileError, match=r"junk\.tlog: (not a MAVLink telemetry log|no GLOBAL_POSITION_INT)") as err:
        read_tlog(tmp_path / "junk.tlog")
    assert "\n" not in str(err.value) and "NoneType" not in str(err.value)


def test_what_is_not_a_vehicles_tlog_is_one_line(tmp_path):
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)  # a vehicle that only ever says it is there
    beats = [struct.pack(">Q", T0_US + k * 1_000_000) + apm.MAVLink_heartbeat_message(2, 3, 1, 3, 4, 3).pack(mav)
             for k in range(20)]
    (tmp_path / "beats.tlog").write_bytes(b"".join(beats))
    with pytest.raises(LogFileError, match="no GLOBAL_POSITION_INT"):
        read_tlog(tmp_path / "beats.tlog")
    with pytest.raises(LogFileError, match="not found"):
        read_tlog(tmp_path / "none.tlog")
