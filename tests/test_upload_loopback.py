"""upload_mission / download_mission / `planner upload` against a vehicle on loopback UDP.

The vehicle is MissionVehicle (HEARTBEAT at 1 Hz from component 1, a quadrotor with a generic
autopilot, MissionServer) on its own thread; the lossy relay forwards datagrams between two
loopback ports, dropping, duplicating and reordering them with a seeded RNG. Every wait is
bounded by the library's own time-outs.
"""

from __future__ import annotations

import argparse
import io
import os
import random
import select
import socket
import threading
import time

import pytest
from pymavlink import mavutil

from mavlink_bridge import load_mission, write_mission
from mavlink_bridge.link import (LinkError, LinkTimeoutError, MissionRejectedError, open_link, recv_message,
                                 setup_signing)
from mavlink_bridge.protocol import MissionServer, MissionVehicle, mission_differences
from mavlink_bridge.upload import add_upload_arguments, download_mission, run_upload, upload_mission, verify_mission

mavlink = mavutil.mavlink
FAST = dict(timeout_s=0.3, retries=8, heartbeat_timeout_s=5.0)


class Vehicle:
    """A MissionVehicle on udpin:127.0.0.1:<free port>, run on a thread."""

    def __init__(self, mission=None, key=None, **server_kw):
        self.conn = open_link("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.port = self.conn.port.getsockname()[1]
        if key is not None:
            setup_signing(self.conn, key)
        self.server = MissionServer(self.conn, mission, **server_kw)
        self.intercept = None
        self.loop = MissionVehicle(self.conn, self.server, intercept=lambda m, now: bool(self.intercept and
                                                                                        self.intercept(m, now)))

    def __enter__(self):
        self.loop.start()
        return self

    def __exit__(self, *exc):
        self.loop.stop()
        self.conn.close()


class LossyRelay:
    """Forwards datagrams between a ground station (who sends to `port`) and a vehicle port.

    Each datagram, in either direction, is dropped with probability `drop`, else sent twice
    with `duplicate`, else held back and sent after the next one with `reorder`. After
    `blackout_after` datagrams towards the vehicle, everything is dropped.
    """

    def __init__(self, vehicle_port, seed, drop=0.2, duplicate=0.1, reorder=0.1, blackout_after=None):
        self.rng = random.Random(seed)
        self.drop, self.duplicate, self.reorder = drop, duplicate, reorder
        self.blackout_after = blackout_after
        self.to_vehicle = 0
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        self.port = self.gcs_side.getsockname()[1]
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.vehicle_addr = ("127.0.0.1", vehicle_port)
        self.gcs_addr = None
        self.held = {}
        self.stats = {"forwarded": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _send(self, sock, data, addr, direction):
        if direction == "up" and self.blackout_after is not None:
            self.to_vehicle += 1
            if self.to_vehicle > self.blackout_after:
                return
        r = self.rng.random()
        if r < self.drop:
            self.stats["dropped"] += 1
            return
        if r < self.drop + self.reorder and direction not in self.held:
            self.held[direction] = (sock, data, addr)
            self.stats["reordered"] += 1
            return
        sock.sendto(data, addr)
        self.stats["forwarded"] += 1
        if r > 1 - self.duplicate:
            sock.sendto(data, addr)
            self.stats["duplicated"] += 1
        if direction in self.held:  # the held datagram goes out after this one
            s, d, a = self.held.pop(direction)
            s.sendto(d, a)

    def _run(self):
        while not self._stop.is_set():
            ready, _, _ = select.select([self.gcs_side, self.vehicle_side], [], [], 0.02)
            if not ready:
                for s, d, a in self.held.values():
                    s.sendto(d, a)
                self.held.clear()
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.gcs_side:
                    self.gcs_addr = addr
                    self._send(self.vehicle_side, data, self.vehicle_addr, "up")
                elif self.gcs_addr is not None:
                    self._send(self.gcs_side, data, self.gcs_addr, "down")

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2)
        self.gcs_side.close()
        self.vehicle_side.close()


def gcs(port, key=None):
    conn = open_link(f"udpout:127.0.0.1:{port}")
    if key is not None:
        setup_signing(conn, key)
    return conn


def test_upload_then_download_matches_item_for_item(mission, tmp_path):
    path = write_mission(mission, tmp_path / "m.waypoints")
    from_file = load_mission(path)
    with Vehicle() as v:
        conn = gcs(v.port)
        try:
            report = upload_mission(conn, from_file, **FAST)
            assert (report.items, report.target_system, report.target_component) == (len(mission.items), 1, 1)
            assert mission_differences(from_file, v.server.mission) == []
            got = download_mission(conn, **FAST)
        finally:
            conn.close()
    verify_mission(mission, got)
    assert [(a.seq, a.command, a.frame) for a in got.items] == [(a.seq, a.command, a.frame) for a in mission.items]
    assert all(abs(a.x - b.x) <= 0.5e-7 and abs(a.y - b.y) <= 0.5e-7 for a, b in zip(mission.items, got.items))


@pytest.mark.parametrize("seed", [1, 2])
def test_lossy_link_transfers_the_whole_mission_both_ways(mission, seed):
    with Vehicle(rerequest_s=0.3, give_up_s=4.0) as v, LossyRelay(v.port, seed) as relay:
        conn = gcs(relay.port)
        try:
            upload_mission(conn, mission, **FAST)
            assert mission_differences(mission, v.server.mission) == []
            got = download_mission(conn, **FAST)
        finally:
            conn.close()
    verify_mission(mission, got)
    assert relay.stats["dropped"] > 0 and relay.stats["duplicated"] + relay.stats["reordered"] > 0


def test_link_dying_mid_upload_fails_loudly_and_leaves_no_partial_mission(mission):
    with Vehicle(mission, rerequest_s=0.2, give_up_s=1.0) as v, LossyRelay(v.port, 3, drop=0.0, duplicate=0.0,
                                                                         reorder=0.0, blackout_after=8) as relay:
        conn = gcs(relay.port)
        try:
            # The vehicle's re-requests still reach us: it gives up first (MISSION_ACK error) or we do.
            with pytest.raises(LinkError, match="vehicle 1/1"):
                upload_mission(conn, mission, timeout_s=0.3, retries=2, heartbeat_timeout_s=5.0)
        finally:
            conn.close()
        deadline = time.monotonic() + 4
        while v.server.receiving and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not v.server.receiving
        assert v.server.mission is None  # cleared first, never half replaced


class ScriptedVehicle:
    """A vehicle that asks for upload items in a fixed order with the legacy MISSION_REQUEST, then acks."""

    def __init__(self, order, result=mavlink.MAV_MISSION_ACCEPTED, texts=()):
        self.conn = open_link("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.port = self.conn.port.getsockname()[1]
        self.order, self.result, self.texts = order, result, texts
        self.received = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        mav, beat, pending = self.conn.mav, 0.0, None
        while not self._stop.is_set():
            if time.monotonic() > beat:
                mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 3)
                beat = time.monotonic() + 1.0
            msg = recv_message(self.conn, 0.02)
            if msg is None:
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if msg.get_type() == "MISSION_CLEAR_ALL":
                mav.mission_ack_send(*src, mavlink.MAV_MISSION_ACCEPTED, 0)
            elif msg.get_type() == "MISSION_COUNT":
                pending = list(self.order)
                mav.mission_request_send(*src, pending.pop(0), 0)
            elif msg.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM") and pending is not None:
                self.received.append(msg.seq)
                if pending:
                    mav.mission_request_send(*src, pending.pop(0), 0)
                else:
                    for text in self.texts:
                        mav.statustext_send(mavlink.MAV_SEVERITY_WARNING, text.encode())
                    mav.mission_ack_send(*src, self.result, 0)
                    pending = None

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


def test_items_asked_twice_or_out_of_order_are_answered(mission):
    n = len(mission.items)
    order = [0, 2, 1, 1] + list(range(3, n)) + [n - 1]
    with ScriptedVehicle(order) as v:
        conn = gcs(v.port)
        try:
            upload_mission(conn, mission, **FAST)
        finally:
            conn.close()
    assert v.received == order


def test_rejected_item_is_named_with_the_vehicles_reason(mission):
    too_fast = mavlink.MAV_MISSION_INVALID_PARAM2
    check = lambda it: too_fast if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 30 else 0
    with Vehicle(item_check=check) as v:
        conn = gcs(v.port)
        try:
            with pytest.raises(MissionRejectedError, match=r"item 3 \(MAV_CMD_DO_CHANGE_SPEED\).*MAV_MISSION_INVALID_PARAM2") as exc:
                upload_mission(conn, mission, **FAST)
        finally:
            conn.close()
    assert (exc.value.seq, exc.value.result) == (3, too_fast)
    assert v.server.mission is None


def test_no_space_is_reported_as_too_big_when_the_vehicle_is_ready(mission):
    with Vehicle(max_items=5) as v:
        conn = gcs(v.port)
        try:
            with pytest.raises(MissionRejectedError, match="the mission of 12 items: MAV_MISSION_NO_SPACE"):
                upload_mission(conn, mission, **FAST)
        finally:
            conn.close()


def test_ardupilot_starting_up_is_waited_out_and_said(mission):
    with Vehicle() as v:
        refusals = []

        def starting_up(msg, now):  # ArduPilot before its mission storage is ready
            if msg.get_type() == "MISSION_COUNT" and len(refusals) < 2:
                refusals.append(now)
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                v.conn.mav.statustext_send(mavlink.MAV_SEVERITY_WARNING, b"Only 0 items are supported")
                v.conn.mav.mission_ack_send(*src, mavlink.MAV_MISSION_NO_SPACE, 0)
                return True
            return False

        v.intercept = starting_up
        said = []
        conn = gcs(v.port)
        try:
            report = upload_mission(conn, mission, startup_retry_s=0.2, progress=said.append, **FAST)
        finally:
            conn.close()
    assert report.startup_waits == 2 and len(refusals) == 2
    assert any("starting up" in s and "Only 0 items are supported" in s for s in said)
    assert mission_differences(mission, v.server.mission) == []


def test_garbage_datagrams_do_not_crash_the_vehicle(mission):
    rng = random.Random(11)
    with Vehicle(mission) as v:
        junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for _ in range(200):
            blob = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400)))
            junk.sendto((b"\xfd" if rng.random() < 0.5 else b"") + blob, ("127.0.0.1", v.port))
        junk.close()
        conn = gcs(v.port)
        try:
            got = download_mission(conn, **FAST)
        finally:
            conn.close()
        assert v.loop._thread.is_alive() and v.loop.step_errors == 0
    verify_mission(mission, got)


def test_signed_link_works_and_unsigned_ground_station_is_ignored(mission, tmp_path):
    key = tmp_path / "key"
    key.write_text(os.urandom(32).hex())
    with Vehicle(mission, key=key) as v:
        conn = gcs(v.port, key=key)
        try:
            verify_mission(mission, download_mission(conn, **FAST))
        finally:
            conn.close()
        stranger = gcs(v.port)
        try:
            with pytest.raises(LinkTimeoutError):
                download_mission(stranger, timeout_s=0.3, retries=1, heartbeat_timeout_s=1.5)
        finally:
            stranger.close()


def parse(*argv):
    parser = argparse.ArgumentParser(prog="planner upload")
    add_upload_arguments(parser)
    return parser.parse_args(list(argv))


def test_planner_upload_to_a_udp_vehicle_verifies(mission, tmp_path):
    path = write_mission(mission, tmp_path / "m.waypoints")
    with Vehicle() as v:
        out, err = io.StringIO(), io.StringIO()
        code = run_upload(parse(str(path), "--to", f"udpout:127.0.0.1:{v.port}", "--verify", "--timeout", "5"),
                          out=out, err=err)
    assert code == 0, err.getvalue()
    assert out.getvalue().count("\n") == 1
    assert "uploaded 12 items to vehicle 1/1" in out.getvalue() and "verified" in out.getvalue()
    assert "vehicle 1/1 found" in err.getvalue()
    assert mission_differences(mission, v.server.mission) == []


def test_planner_upload_without_a_vehicle_is_a_one_line_timeout(mission, tmp_path):
    path = write_mission(mission, tmp_path / "m.waypoints")
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    out, err = io.StringIO(), io.StringIO()
    try:
        code = run_upload(parse(str(path), "--to", f"udpout:127.0.0.1:{port}", "--timeout", "0.5"), out=out, err=err)
    finally:
        free.close()
    assert code == 2 and out.getvalue() == ""
    assert err.getvalue().strip().splitlines()[-1].startswith("LinkTimeoutError: no vehicle HEARTBEAT within 0.5 s")


def test_planner_upload_rejected_exits_1(mission, tmp_path):
    path = write_mission(mission, tmp_path / "m.waypoints")
    with Vehicle(max_items=3) as v:
        err = io.StringIO()
        code = run_upload(parse(str(path), "--to", f"udpout:127.0.0.1:{v.port}"), out=io.StringIO(), err=err)
    assert code == 1
    assert err.getvalue().strip().splitlines()[-1].startswith("MissionRejectedError: vehicle 1/1 rejected the mission")
    assert isinstance(MissionRejectedError("x"), LinkError)
