"""MissionServer, the vehicle side of the mission protocol, driven message by message on a fake clock.

Every message goes through real MAVLink 2 bytes (pymavlink's codec) both ways; no sockets.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import all as mav2

from mavlink_bridge.protocol import MissionServer, item_fields, mission_differences, wire_item

mavlink = mav2
GCS = (255, 190)


class Wire:
    """A byte sink that parses what is written into messages (as the receiving end would)."""

    def __init__(self):
        self.parser = mav2.MAVLink(None)
        self.parser.robust_parsing = True
        self.messages = []

    def write(self, buf):
        for i in range(len(buf)):
            msg = self.parser.parse_char(buf[i:i + 1])
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.messages.append(msg)

    def take(self, kind=None):
        got = [m for m in self.messages if kind is None or m.get_type() == kind]
        self.messages = []
        return got


class Bench:
    """A MissionServer for vehicle 1/1 and a ground station 255/190 whose messages it is fed."""

    def __init__(self, mission=None, **kw):
        self.out = Wire()
        self.vehicle_mav = mav2.MAVLink(self.out, srcSystem=1, srcComponent=1)
        self.server = MissionServer(self.vehicle_mav, mission, **kw)
        self.inbound = Wire()
        self.gcs = mav2.MAVLink(self.inbound, srcSystem=GCS[0], srcComponent=GCS[1])
        self.now = 100.0

    def send(self, name, *args, **kw):
        """Have the ground station send `name` (e.g. "mission_count") and feed it to the server."""
        getattr(self.gcs, f"{name}_send")(*args, **kw)
        handled = [self.server.handle(m, self.now) for m in self.inbound.take()]
        return all(handled)

    def upload_item(self, item):
        self.send("mission_item_int", 1, 1, mission_type=0, **item_fields(item))


def test_download_answers_count_and_each_item_as_mission_item_int(mission):
    b = Bench(mission)
    b.send("mission_request_list", 1, 1, 0)
    (count,) = b.out.take("MISSION_COUNT")
    assert count.count == len(mission.items) and (count.target_system, count.target_component) == GCS
    for seq in range(len(mission.items)):
        b.send("mission_request_int", 1, 1, seq, 0)
        (item,) = b.out.take()
        assert item.get_type() == "MISSION_ITEM_INT" and item.seq == seq
    b.send("mission_request", 1, 1, 4, 0)  # the legacy request, as ArduPilot-era ground stations send
    (legacy,) = b.out.take()
    assert legacy.get_type() == "MISSION_ITEM_INT" and legacy.seq == 4
    assert legacy.x == round(mission.items[4].x * 1e7)


def test_download_never_waits_for_a_final_ack(mission):
    b = Bench(mission)
    b.send("mission_request_list", 1, 1, 0)
    b.send("mission_request_int", 1, 1, 0, 0)
    b.out.take()
    b.now += 60.0
    b.server.poll(b.now)
    assert b.out.take() == [] and not b.server.receiving
    b.send("mission_request_list", 1, 1, 0)  # a second ground station (or MAVProxy again) is served at once
    assert b.out.take("MISSION_COUNT")[0].count == len(mission.items)


def test_upload_tolerates_duplicate_and_out_of_order_items_and_replaces_atomically(mission):
    b = Bench(None)
    b.send("mission_count", 1, 1, len(mission.items), 0)
    (req,) = b.out.take("MISSION_REQUEST_INT")
    assert req.seq == 0 and (req.target_system, req.target_component) == GCS
    order = [2, 0, 0, 1] + list(range(len(mission.items) - 1, 2, -1))
    for seq in order:
        assert b.server.mission is None  # nothing replaced before the last item
        b.upload_item(mission.items[seq])
    b.upload_item(mission.items[5])  # a late duplicate changes nothing
    acks = b.out.take("MISSION_ACK")
    assert [a.type for a in acks] == [mavlink.MAV_MISSION_ACCEPTED]
    assert mission_differences(mission, b.server.mission) == []


def test_upload_rerequests_after_a_second_and_gives_up_after_eight(mission):
    b = Bench(mission)
    b.send("mission_count", 1, 1, 3, 0)
    b.upload_item(mission.items[0])
    b.out.take()
    b.now += 0.5
    b.server.poll(b.now)
    assert b.out.take() == []
    b.now += 0.6
    b.server.poll(b.now)
    assert [m.seq for m in b.out.take("MISSION_REQUEST_INT")] == [1]
    b.now += 7.0
    b.server.poll(b.now)
    assert [a.type for a in b.out.take("MISSION_ACK")] == [mavlink.MAV_MISSION_ERROR]
    assert b.server.mission is mission and not b.server.receiving


def test_final_item_again_gets_the_lost_ack_again(mission):
    b = Bench(None)
    b.send("mission_count", 1, 1, len(mission.items), 0)
    for it in mission.items:
        b.upload_item(it)
    b.out.take()
    b.upload_item(mission.items[-1])
    assert [a.type for a in b.out.take("MISSION_ACK")] == [mavlink.MAV_MISSION_ACCEPTED]


def test_upload_while_flying_is_denied_unless_allowed(mission):
    b = Bench(mission)
    b.server.flying = True
    b.send("mission_count", 1, 1, 3, 0)
    b.send("mission_clear_all", 1, 1, 0)
    assert [a.type for a in b.out.take("MISSION_ACK")] == [mavlink.MAV_MISSION_DENIED] * 2
    assert b.server.mission is mission
    b.server.allow_upload_while_flying = True
    b.send("mission_count", 1, 1, 3, 0)
    assert b.out.take("MISSION_REQUEST_INT")[0].seq == 0


def test_only_the_mission_type_is_held(mission):
    b = Bench(mission)
    b.send("mission_request_list", 1, 1, mavlink.MAV_MISSION_TYPE_FENCE)
    (count,) = b.out.take("MISSION_COUNT")
    assert count.count == 0 and count.mission_type == mavlink.MAV_MISSION_TYPE_FENCE
    b.send("mission_count", 1, 1, 4, mavlink.MAV_MISSION_TYPE_RALLY)
    (ack,) = b.out.take("MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and ack.mission_type == mavlink.MAV_MISSION_TYPE_RALLY
    assert b.server.mission is mission


def test_clear_all_and_set_current(mission):
    b = Bench(mission)
    current = []
    b.server.on_current = current.append
    b.send("mission_set_current", 1, 1, 4)
    (cur,) = b.out.take("MISSION_CURRENT")
    assert cur.seq == 4 and cur.total == len(mission.items) - 1 and current == [4]
    b.send("mission_request_int", 1, 1, 4, 0)
    assert b.out.take("MISSION_ITEM_INT")[0].current == 1
    b.send("mission_clear_all", 1, 1, 0)
    assert b.out.take("MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert b.server.mission is None
    b.send("mission_request_list", 1, 1, 0)
    assert b.out.take("MISSION_COUNT")[0].count == 0


def test_rejected_item_ends_the_upload_with_its_reason_and_keeps_the_mission(mission):
    b = Bench(mission, item_check=lambda it: (mavlink.MAV_MISSION_INVALID_PARAM2
                                              if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 30
                                              else mavlink.MAV_MISSION_ACCEPTED))
    b.send("mission_count", 1, 1, len(mission.items), 0)
    for it in mission.items[:4]:
        b.upload_item(it)
    assert [a.type for a in b.out.take("MISSION_ACK")] == [mavlink.MAV_MISSION_INVALID_PARAM2]
    assert b.server.mission is mission and not b.server.receiving
    b.send("mission_count", 1, 1, 2, 0)
    b.upload_item(mission.items[0])
    b.upload_item(replace(mission.items[1], command=60000))  # not a MAV_CMD
    assert [a.type for a in b.out.take("MISSION_ACK")] == [mavlink.MAV_MISSION_UNSUPPORTED]


def test_messages_for_another_vehicle_are_left_alone(mission):
    b = Bench(mission)
    assert not b.send("mission_request_list", 7, 1, 0)
    assert not b.send("mission_clear_all", 1, 5, 0)
    assert b.out.take() == [] and b.server.mission is mission


def test_garbage_bytes_never_crash_the_server(mission):
    b = Bench(mission)
    rng = random.Random(5)
    wire = Wire()
    for _ in range(300):
        blob = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        if rng.random() < 0.5:  # a valid MAVLink 2 frame start, the rest noise
            blob = b"\xfd" + blob
        wire.write(blob)
    for msg in wire.take():
        b.server.handle(msg, b.now)
    b.server.poll(b.now + 10)
    b.send("mission_request_list", 1, 1, 0)
    assert b.out.take("MISSION_COUNT")[-1].count == len(mission.items)


@settings(max_examples=200, deadline=None)
@given(lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=st.floats(-500, 10000),
       p=st.lists(st.floats(-1e6, 1e6) | st.just(math.nan), min_size=4, max_size=4))
def test_item_round_trips_through_mission_item_int_within_wire_precision(lat, lon, alt, p):
    from mavlink_bridge.mission import MissionItem
    item = MissionItem(3, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, *p, lat, lon, alt)
    b = Bench(None)
    b.send("mission_count", 1, 1, 4, 0)
    b.upload_item(item)
    b.upload_item(replace(item, seq=0))
    b.upload_item(replace(item, seq=1))
    b.upload_item(replace(item, seq=2))
    got = b.server.mission.items[3]
    assert got == wire_item(item) or any(math.isnan(x) for x in p)
    assert abs(got.x - lat) <= 0.5e-7 + 1e-12 and abs(got.y - lon) <= 0.5e-7 + 1e-12
    # float32 on the wire, read back as its shortest decimal: up to one float32 ulp (2^-23 relative)
    assert got.z == pytest.approx(alt, rel=2.5e-7, abs=1e-4)
    assert mission_differences(b.server.mission, b.server.mission) == []
