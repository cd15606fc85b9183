"""`sim stream` as a vehicle on loopback: a pymavlink ground station downloads and uploads missions,
measures telemetry rates, checks positions against `sim replay`'s log, parameters and commands.

The vehicle (StreamVehicle) runs on its own thread on udpin:127.0.0.1:<free port>; every wait
has a time-out (the library's, or an explicit deadline) and every vehicle is stopped at the end.
"""

from __future__ import annotations

import argparse
import io
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil

from mavlink_bridge import write_mission
from mavlink_bridge.geodesy import local_to_geodetic
from mavlink_bridge.link import MissionRejectedError, open_link, recv_message, send_gcs_heartbeat, wait_vehicle
from mavlink_bridge.protocol import mission_differences
from mavlink_bridge.upload import add_upload_arguments, download_mission, run_upload, upload_mission
from sim.cli import main as sim_main
from sim.review import read_log
from sim.stream import RATES_HZ, FlightSettings, StreamVehicle
from sim.vehicle import VehicleConfig
from test_sim_vehicle import make_mission

mavlink = mavutil.mavlink
FAST = dict(timeout_s=0.3, retries=8, heartbeat_timeout_s=5.0)
SQUARE = [(0, 0), (200, 0), (200, 200), (0, 200)]


class Stream:
    """A StreamVehicle on udpin:127.0.0.1:<free port> on a thread, and a ground station talking to it."""

    def __init__(self, mission, **kw):
        self.conn = open_link("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.port = self.conn.port.getsockname()[1]
        kw.setdefault("settings", FlightSettings(config=VehicleConfig(rate_hz=50.0)))
        self.vehicle = StreamVehicle(self.conn, mission, **kw)
        self.gcs = open_link(f"udpout:127.0.0.1:{self.port}")

    def __enter__(self):
        self.vehicle.start()
        return self

    def __exit__(self, *exc):
        self.vehicle.stop()
        self.gcs.close()
        self.conn.close()

    def command(self, command, *params, timeout_s=3.0):
        """COMMAND_LONG to the vehicle; the result of its COMMAND_ACK (None if none came in time)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.gcs.mav.command_long_send(1, 1, command, 0, *p)
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = recv_message(self.gcs, left)
            if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == command:
                return msg.result
        return None

    def collect(self, seconds, types=None):
        """(wall time, message) of everything the vehicle sends for `seconds` s (a GCS heartbeat each second)."""
        out, end, beat = [], time.monotonic() + seconds, 0.0
        while (now := time.monotonic()) < end:
            if now >= beat:
                send_gcs_heartbeat(self.gcs)
                beat = now + 1.0
            msg = recv_message(self.gcs, min(end - now, 0.05))
            if msg is not None and (types is None or msg.get_type() in types):
                out.append((time.monotonic(), msg))
        return out


@pytest.fixture(scope="module")
def square():
    return make_mission(SQUARE, speeds=[None, 15, 15, 15], alt=40.0)


def test_ground_station_downloads_the_mission_it_flies_item_for_item(square):
    with Stream(square, speedup=5.0) as s:
        got = download_mission(s.gcs, **FAST)
        assert mission_differences(square, got) == []
        assert s.vehicle.flying  # it was flying all along (the default: start at once)


def test_upload_replaces_the_mission_and_reads_back(square, tmp_path):
    other = make_mission([(0, 0), (-100, 50), (80, 120)], speeds=[None, 8, 8], alt=25.0, end="land")
    path = tmp_path / "other.waypoints"
    write_mission(other, path, "waypoints")
    with Stream(square, wait_for_start=True) as s:
        args = add_upload_arguments(argparse.ArgumentParser()).parse_args(
            [str(path), "--to", f"udpout:127.0.0.1:{s.port}", "--verify", "--timeout", "5"])
        out, err = io.StringIO(), io.StringIO()
        assert run_upload(args, out, err) == 0, err.getvalue()
        assert "verified" in out.getvalue()
        assert mission_differences(other, download_mission(s.gcs, **FAST)) == []
        assert s.vehicle.flight.mission.items[-1].command == mavlink.MAV_CMD_NAV_LAND  # the flight is the new one
        assert s.vehicle.report.step_errors == 0


def test_upload_in_flight_is_refused_unless_allowed(square):
    other = make_mission([(0, 0), (50, 50)], alt=20.0)
    with Stream(square, speedup=2.0) as s:
        with pytest.raises(MissionRejectedError) as exc:
            upload_mission(s.gcs, other, **FAST)
        assert exc.value.result == mavlink.MAV_MISSION_DENIED
        assert "refused while flying" in str(exc.value)  # the vehicle's reason reaches the user
        assert mission_differences(square, download_mission(s.gcs, **FAST)) == []
    with Stream(square, speedup=2.0, allow_upload_in_flight=True) as s:
        upload_mission(s.gcs, other, **FAST)
        assert mission_differences(other, download_mission(s.gcs, **FAST)) == []
        assert s.vehicle.flying and s.vehicle.report.flights == 2
        assert mission_differences(other, s.vehicle.flight.mission) == []  # the flight is the new mission


def test_telemetry_rates_are_within_10_percent_of_the_stated_ones(square):
    """Rates in wall time at speedup 1, from the first to the last arrival of each message over 4 s."""
    with Stream(square, speedup=1.0) as s:
        wait_vehicle(s.gcs, 5.0)
        got = s.collect(4.0)
    times: dict[str, list[float]] = {}
    for t, msg in got:
        kind = msg.get_type()
        if kind == "NAMED_VALUE_FLOAT":
            kind = f"NAMED_VALUE_FLOAT {msg.name}"
        times.setdefault(kind, []).append(t)
    stated = {k: v for k, v in RATES_HZ.items() if k != "NAMED_VALUE_FLOAT"}
    stated.update({f"NAMED_VALUE_FLOAT {n}": RATES_HZ["NAMED_VALUE_FLOAT"]
                   for n in ("P_total", "P_blade", "P_induced", "P_parasite", "P_climb",
                             "SNR_u0", "SNR_u1", "SNR_u2", "SNR_u3")})
    measured = {}
    for kind, hz in stated.items():
        t = times.get(kind, [])
        assert len(t) >= 3, f"{kind}: only {len(t)} messages in 4 s"
        measured[kind] = (len(t) - 1) / (t[-1] - t[0])
    bad = {k: round(v, 2) for k, v in measured.items() if abs(v / stated[k] - 1) > 0.10}
    assert not bad, f"rates off by more than 10 %: {bad} (stated {stated})"


def test_global_position_int_matches_the_replay_log_at_the_same_times(square, tmp_path):
    path = tmp_path / "square.waypoints"
    write_mission(square, path, "waypoints")
    log_path = tmp_path / "replay.mcap"
    assert sim_main(["replay", str(path), "--mcap", str(log_path), "--rate", "50", "--vehicle", "ideal", "--json"]) == 0
    log = read_log(log_path)
    with Stream(square, speedup=20.0) as s:
        wait_vehicle(s.gcs, 5.0)
        got = [m for _, m in s.collect(3.0, ("GLOBAL_POSITION_INT",))]
    assert len(got) >= 20
    f = s.vehicle.flight.flight
    moved = 0
    for m in got:
        k = int(round(m.time_boot_ms / 1000.0 / f.dt_s))
        assert k < log["n"]
        # The log's flight (sim replay of the same file) at that step, through the same geodesy.
        x, y, z = log["x"][k], log["y"][k], log["z"][k]
        la, lo = local_to_geodetic(np.array([x]), np.array([y]), square.home)
        assert abs(m.lat - la[0] * 1e7) <= 0.51 and abs(m.lon - lo[0] * 1e7) <= 0.51
        assert abs(m.relative_alt - z * 1000.0) <= 0.51
        moved += np.hypot(x, y) > 1.0
    assert moved > 5  # the comparison covered the vehicle in motion, not only at home


def test_a_garbage_datagram_does_not_crash_the_vehicle(square):
    rng = np.random.default_rng(5)
    with Stream(square, speedup=5.0) as s:
        wait_vehicle(s.gcs, 5.0)
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for n in (1, 7, 280, 1400):
                raw.sendto(rng.integers(0, 256, n, dtype=np.uint8).tobytes(), ("127.0.0.1", s.port))
            raw.sendto(b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00\x00" + b"\x00" * 20, ("127.0.0.1", s.port))
        finally:
            raw.close()
        assert mission_differences(square, download_mission(s.gcs, **FAST)) == []
        assert s.vehicle._thread.is_alive()


def test_param_request_list_is_answered_with_param_value_count(square):
    with Stream(square, wait_for_start=True) as s:
        wait_vehicle(s.gcs, 5.0)
        s.gcs.mav.param_request_list_send(1, 1)
        values = {}
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and (not values or len(values) < next(iter(values.values())).param_count):
            msg = recv_message(s.gcs, 0.2)
            if msg is not None and msg.get_type() == "PARAM_VALUE":
                values[msg.param_id] = msg
        count = len(s.vehicle.params)
        assert len(values) == count and all(v.param_count == count for v in values.values())
        assert sorted(v.param_index for v in values.values()) == list(range(count))
        assert values["WPNAV_SPEED"].param_value == pytest.approx(1000.0)  # cm/s, 10 m/s
        s.gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", 1200.0, mavlink.MAV_PARAM_TYPE_REAL32)
        deadline = time.monotonic() + 3.0
        echoed = None
        while time.monotonic() < deadline and echoed is None:
            msg = recv_message(s.gcs, 0.2)
            if msg is not None and msg.get_type() == "PARAM_VALUE" and msg.param_id == "WPNAV_SPEED":
                echoed = msg.param_value
        assert echoed == pytest.approx(1200.0)
        assert s.vehicle.flight.flight.config.default_speed_mps == pytest.approx(12.0)


def test_commands_are_acknowledged(square):
    with Stream(square, wait_for_start=True, speedup=10.0) as s:
        wait_vehicle(s.gcs, 5.0)
        assert s.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_DENIED  # not armed
        assert s.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_AUTO_DISARMED) == mavlink.MAV_RESULT_ACCEPTED
        assert s.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_MANUAL_DISARMED) == mavlink.MAV_RESULT_DENIED
        assert s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert s.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_ACCEPTED
        assert s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_DENIED  # in flight
        assert s.command(mavlink.MAV_CMD_DO_FLIP if hasattr(mavlink, "MAV_CMD_DO_FLIP") else 31000) == \
            mavlink.MAV_RESULT_UNSUPPORTED
        beats = [m for _, m in s.collect(1.5, ("HEARTBEAT",)) if m.get_srcComponent() == 1]
        assert beats and beats[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert beats[-1].system_status == mavlink.MAV_STATE_ACTIVE
        assert beats[-1].autopilot == mavlink.MAV_AUTOPILOT_GENERIC and beats[-1].type == mavlink.MAV_TYPE_QUADROTOR


def test_stream_stops_by_itself_at_mission_end_and_reports_items_reached(tmp_path):
    short = make_mission([(0, 0), (60, 0)], speeds=[None, 10], alt=10.0, end="land")
    with Stream(short, speedup=25.0, linger_s=0.5, mcap=tmp_path / "s.mcap") as s:
        wait_vehicle(s.gcs, 5.0)
        got = s.collect(2.5, ("MISSION_ITEM_REACHED",))
        assert s.vehicle.join(10.0), "the stream did not stop by itself"
    assert s.vehicle.report.status == "complete"
    seqs = [m.seq for _, m in got]  # the take-off (1) and first waypoint (2) may pass before we listen
    assert seqs == sorted(seqs) and set(seqs) <= {1, 2, 4, 5} and seqs[-2:] == [4, 5]
    log = read_log(tmp_path / "s.mcap")
    assert log["n"] == s.vehicle.flight.n_steps
