"""The vehicle side of the MAVLink mission protocol (MissionServer), a minimal vehicle loop around
it (MissionVehicle), and mission items to and from MISSION_ITEM_INT.

Units: latitude and longitude in degrees (1e-7 degree integers on the wire), altitudes in metres,
times in seconds on the caller's clock (time.monotonic by default).

Wire form (MISSION_ITEM_INT): x, y are int32: degrees * 1e7 for a command with a location
(mavutil's MAV_CMD has_location, as MAVProxy encodes them), metres * 1e4 in a local frame, the
plain integer otherwise (MAV_FRAME_MISSION commands); param1..param4 and z are float32. A
decoded float32 is read as the shortest decimal that encodes to it (10.53, not
10.529999732971191), so a parameter written with 7 significant digits survives the trip exactly
and a position within 0.5e-7 degrees (1 cm).

Driving a MissionServer from a vehicle loop (it never blocks and never sleeps):

    conn = open_link("udpin:127.0.0.1:14550", source_system=1, source_component=1)
    server = MissionServer(conn, mission)
    while running:
        now = time.monotonic()
        msg = recv_message(conn, 0.01)            # or conn.recv_msg(), skipping None
        if msg is not None and not server.handle(msg, now):
            ...                                   # not a mission message: the vehicle's own
        server.poll(now)                          # re-requests, gives up on a silent upload
        server.flying = vehicle_is_airborne       # uploads are refused while True

MissionVehicle does exactly this plus a HEARTBEAT at 1 Hz, on a thread or one `step` at a time.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np
from pymavlink import mavutil

from mavlink_bridge.geodesy import Home
from mavlink_bridge.link import recv_message
from mavlink_bridge.mission import Mission, MissionItem
from mavlink_bridge.profiles import get_profile

mavlink = mavutil.mavlink

MISSION_TYPE = mavlink.MAV_MISSION_TYPE_MISSION
#: ArduPilot re-asks for an upload item after about 1 s and gives up after about 8 s.
REREQUEST_S = 1.0
GIVE_UP_S = 8.0

_LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                           mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD,
                           mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_LOCAL_FLU})
_GLOBAL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                            mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
_FRAMES = frozenset(k for k, v in mavlink.enums["MAV_FRAME"].items() if not v.name.endswith("ENUM_END"))
_COMMANDS = frozenset(k for k, v in mavlink.enums["MAV_CMD"].items() if not v.name.endswith("ENUM_END"))
_INT32 = 2**31 - 1
_ITEM_TYPES = ("MISSION_ITEM_INT", "MISSION_ITEM")
_REQUEST_TYPES = ("MISSION_REQUEST_INT", "MISSION_REQUEST")


# ----------------------------------------------------------------------------------------------
# Items on the wire.


def xy_scale(frame: int, command: int) -> float:
    """The factor from x/y in a MissionItem to the int32 of MISSION_ITEM_INT (1e7, 1e4 or 1)."""
    if frame in _LOCAL_FRAMES:
        return 1e4
    entry = mavlink.enums["MAV_CMD"].get(command)
    has_location = getattr(entry, "has_location", True) if entry is not None else frame in _GLOBAL_FRAMES
    return 1e7 if has_location else 1.0


def _float32(value: float) -> float:
    """`value` through float32 and back, read as the shortest decimal of that float32."""
    return float(str(np.float32(value)))


def _to_int(value: float, scale: float) -> int:
    if not math.isfinite(value):
        return 0
    return int(min(max(round(value * scale), -_INT32 - 1), _INT32))


def item_fields(item: MissionItem) -> dict[str, Any]:
    """The MISSION_ITEM_INT fields of `item` (without target ids and mission_type)."""
    scale = xy_scale(item.frame, item.command)
    return {"seq": item.seq, "frame": item.frame, "command": item.command, "current": item.current,
            "autocontinue": item.autocontinue, "param1": item.param1, "param2": item.param2,
            "param3": item.param3, "param4": item.param4, "x": _to_int(item.x, scale), "y": _to_int(item.y, scale),
            "z": item.z}


def item_from_message(msg: Any) -> MissionItem:
    """The MissionItem carried by a MISSION_ITEM_INT or a legacy MISSION_ITEM message."""
    if msg.get_type() == "MISSION_ITEM_INT":
        scale = xy_scale(msg.frame, msg.command)
        x, y = msg.x / scale, msg.y / scale
        if scale == 1e7:  # a clean decimal of at most 7 places
            x, y = round(x, 7), round(y, 7)
    else:
        x, y = _float32(msg.x), _float32(msg.y)
    return MissionItem(seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
                       autocontinue=msg.autocontinue, param1=_float32(msg.param1), param2=_float32(msg.param2),
                       param3=_float32(msg.param3), param4=_float32(msg.param4), x=x, y=y, z=_float32(msg.z))


def wire_item(item: MissionItem) -> MissionItem:
    """`item` as it reads after a trip through MISSION_ITEM_INT."""
    scale = xy_scale(item.frame, item.command)
    x, y = _to_int(item.x, scale) / scale, _to_int(item.y, scale) / scale
    if scale == 1e7:
        x, y = round(x, 7), round(y, 7)
    return replace(item, param1=_float32(item.param1), param2=_float32(item.param2), param3=_float32(item.param3),
                   param4=_float32(item.param4), x=x, y=y, z=_float32(item.z))


def send_item(mav: Any, item: MissionItem, target_system: int, target_component: int,
              mission_type: int = MISSION_TYPE, as_int: bool = True) -> None:
    """Send `item` as MISSION_ITEM_INT (or the legacy float MISSION_ITEM when `as_int` is False)."""
    if as_int:
        mav.mission_item_int_send(target_system, target_component, mission_type=mission_type, **item_fields(item))
    else:
        mav.mission_item_send(target_system, target_component, item.seq, item.frame, item.command, item.current,
                              item.autocontinue, item.param1, item.param2, item.param3, item.param4, item.x, item.y,
                              item.z, mission_type=mission_type)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def mission_differences(expected: Mission, got: Mission) -> list[str]:
    """How `got` differs from `expected` as MISSION_ITEM_INT carries it, one line per field.

    The `current` flag is not compared: it is the vehicle's progress, not the mission.
    """
    diffs = []
    if len(expected.items) != len(got.items):
        diffs.append(f"{len(got.items)} items, expected {len(expected.items)}")
    for a, b in zip(expected.items, got.items):
        want = wire_item(a)
        for name in ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4",
                     "x", "y", "z"):
            if not _same(getattr(want, name), getattr(b, name)):
                diffs.append(f"item {a.seq}: {name} is {getattr(b, name)!r}, expected {getattr(want, name)!r}")
    return diffs


def check_item(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED if `item` is one we can store, else the MAV_MISSION_RESULT why not."""
    if item.frame not in _FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command not in _COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.current not in (0, 1) or item.autocontinue not in (0, 1):
        return mavlink.MAV_MISSION_INVALID
    for i, p in enumerate((item.param1, item.param2, item.param3, item.param4)):
        if math.isinf(p):
            return mavlink.MAV_MISSION_INVALID_PARAM1 + i
    if not math.isfinite(item.x) or (xy_scale(item.frame, item.command) == 1e7 and abs(item.x) > 90):
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if not math.isfinite(item.y) or (xy_scale(item.frame, item.command) == 1e7 and abs(item.y) > 180):
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    if not math.isfinite(item.z):
        return mavlink.MAV_MISSION_INVALID_PARAM7
    return mavlink.MAV_MISSION_ACCEPTED


# ----------------------------------------------------------------------------------------------
# The vehicle side.


@dataclass
class _Upload:
    """A mission upload in progress: who sends it, how many items, what has arrived."""

    source: tuple[int, int]
    count: int
    started: float
    last_progress: float
    last_request: float
    items: dict[int, MissionItem] = field(default_factory=dict)

    def next_missing(self) -> int:
        return next(i for i in range(self.count) if i not in self.items)


class MissionServer:
    """The mission protocol of a vehicle: serves downloads, receives uploads, clears, sets current.

    Feed every received message to `handle(msg, now)` and call `poll(now)` regularly (every
    loop, at least ten times a second); both return at once. Replies go out through `conn` (a
    pymavlink connection, or its `.mav`), addressed to the sender, with the connection's own
    source ids (a vehicle: its system id, component 1).

    conn: the link. mission: the mission held at start (None: none; items[0] is home, seq 0).
    allow_upload_while_flying: accept uploads and clears while `flying` is True (refused with
    MAV_MISSION_DENIED otherwise). rerequest_s / give_up_s: an upload item is asked for again
    after `rerequest_s` without progress, and the upload abandoned (MISSION_ACK
    MAV_MISSION_ERROR, the mission unchanged) after `give_up_s`, s. max_items: larger uploads
    are refused with MAV_MISSION_NO_SPACE. item_check(item) -> MAV_MISSION_RESULT: an extra
    check of each uploaded item (a rejected item ends the upload with its result).
    on_mission(mission): called after an upload or clear replaced the mission (None when
    cleared). on_current(seq): called when a ground station set the current item.
    legacy_as_int: answer a legacy MISSION_REQUEST with MISSION_ITEM_INT (cm precision; every
    current ground station reads it) rather than the float MISSION_ITEM.

    Only MAV_MISSION_TYPE_MISSION is held: a download of a fence or rally list gets
    MISSION_COUNT 0, an upload or clear of one MISSION_ACK MAV_MISSION_UNSUPPORTED. A download
    never waits for the ground station's final MISSION_ACK (MAVProxy sends none). An upload
    replaces the mission only when every item has arrived and passed its checks.
    """

    def __init__(self, conn: Any, mission: Mission | None = None, *, allow_upload_while_flying: bool = False,
                 rerequest_s: float = REREQUEST_S, give_up_s: float = GIVE_UP_S,
                 max_items: int = get_profile("generic").max_items,
                 item_check: Callable[[MissionItem], int] | None = None,
                 on_mission: Callable[[Mission | None], None] | None = None,
                 on_current: Callable[[int], None] | None = None, legacy_as_int: bool = True,
                 clock: Callable[[], float] = time.monotonic):
        self._conn = conn
        self._mission = mission if mission is not None and mission.items else None
        self.flying = False
        self.allow_upload_while_flying = allow_upload_while_flying
        self.rerequest_s = rerequest_s
        self.give_up_s = give_up_s
        self.max_items = max_items
        self.item_check = item_check
        self.on_mission = on_mission
        self.on_current = on_current
        self.legacy_as_int = legacy_as_int
        self._clock = clock
        self._upload: _Upload | None = None
        self._finished: tuple[tuple[int, int], int, float] | None = None  # source, count, when
        self._current = self._initial_current(self._mission)
        self.uploads_accepted = 0
        self.uploads_failed = 0

    # -- state --------------------------------------------------------------------------------

    @property
    def mav(self) -> Any:
        """The pymavlink MAVLink object replies are sent with (looked up each time: it may be swapped)."""
        return getattr(self._conn, "mav", self._conn)

    @property
    def mission(self) -> Mission | None:
        """The mission held (None when there is none)."""
        return self._mission

    @property
    def current_seq(self) -> int:
        """The current mission item (the one being flown; 0, home, before the mission starts)."""
        return self._current

    @property
    def receiving(self) -> bool:
        """Whether an upload is in progress."""
        return self._upload is not None

    @property
    def ids(self) -> tuple[int, int]:
        """Our (system id, component id): the connection's source ids."""
        return self.mav.srcSystem, self.mav.srcComponent

    def set_mission(self, mission: Mission | None) -> None:
        """Replace the mission locally (not from a ground station); an upload in progress is abandoned."""
        self._upload = None
        self._mission = mission if mission is not None and mission.items else None
        self._current = self._initial_current(self._mission)

    def set_current(self, seq: int) -> bool:
        """Make item `seq` current (the vehicle reached it, or a command asked); False if out of range."""
        if self._mission is None or not 0 <= seq < len(self._mission.items):
            return False
        self._current = int(seq)
        return True

    def send_mission_current(self, mission_state: int = 0) -> None:
        """Broadcast MISSION_CURRENT (seq, total without home, mission_state: a MISSION_STATE or 0)."""
        total = len(self._mission.items) - 1 if self._mission is not None else 65535
        self.mav.mission_current_send(self._current, total, mission_state)

    @staticmethod
    def _initial_current(mission: Mission | None) -> int:
        if mission is None:
            return 0
        return next((it.seq for it in mission.items if it.current == 1), 0)

    # -- input --------------------------------------------------------------------------------

    def handle(self, msg: Any, now: float | None = None) -> bool:
        """Act on `msg` if it is a mission protocol message for us; whether it was one.

        Anything else (other messages, garbage, messages for another system) is left alone.
        """
        try:
            kind = msg.get_type()
            if kind not in _HANDLERS or not self._for_us(msg):
                return False
            now = self._clock() if now is None else now
            getattr(self, _HANDLERS[kind])(msg, now)
        except (ValueError, OverflowError):
            return False  # absurd values in a well-formed message: not ours to act on
        return True

    def poll(self, now: float | None = None) -> None:
        """Re-request a missing upload item after `rerequest_s`; abandon a silent upload after `give_up_s`."""
        up = self._upload
        if up is None:
            return
        now = self._clock() if now is None else now
        if now - up.last_progress >= self.give_up_s:
            self._upload = None
            self.uploads_failed += 1
            self._ack(up.source, mavlink.MAV_MISSION_ERROR)
        elif now - up.last_request >= self.rerequest_s:
            up.last_request = now
            self._request(up, up.next_missing())

    def _for_us(self, msg: Any) -> bool:
        system, component = self.ids
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (system, component):
            return False  # our own message echoed back
        return msg.target_system in (0, system) and msg.target_component in (0, component)

    @staticmethod
    def _source(msg: Any) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _ack(self, to: tuple[int, int], result: int, mission_type: int = MISSION_TYPE) -> None:
        self.mav.mission_ack_send(to[0], to[1], result, mission_type)

    def _request(self, up: _Upload, seq: int) -> None:
        self.mav.mission_request_int_send(up.source[0], up.source[1], seq, MISSION_TYPE)

    def _refuse_change(self, source: tuple[int, int], mission_type: int) -> bool:
        if self.flying and not self.allow_upload_while_flying:
            # Say why before the ACK, which has no room for a reason; clients show the text.
            self.mav.statustext_send(mavlink.MAV_SEVERITY_WARNING, b"Mission change refused while flying")
            self._ack(source, mavlink.MAV_MISSION_DENIED, mission_type)
            return True
        return False

    # -- downloads ----------------------------------------------------------------------------

    def _on_request_list(self, msg: Any, now: float) -> None:
        mission_type = getattr(msg, "mission_type", MISSION_TYPE)
        count = len(self._mission.items) if (self._mission is not None and mission_type == MISSION_TYPE) else 0
        self.mav.mission_count_send(*self._source(msg), count, mission_type)

    def _on_request(self, msg: Any, now: float) -> None:
        source = self._source(msg)
        mission_type = getattr(msg, "mission_type", MISSION_TYPE)
        if mission_type != MISSION_TYPE:
            self._ack(source, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if self._mission is None or not 0 <= msg.seq < len(self._mission.items):
            self._ack(source, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        item = self._mission.items[msg.seq]
        item = replace(item, current=int(item.seq == self._current))
        as_int = msg.get_type() == "MISSION_REQUEST_INT" or self.legacy_as_int
        send_item(self.mav, item, source[0], source[1], MISSION_TYPE, as_int=as_int)

    # -- uploads ------------------------------------------------------------------------------

    def _on_count(self, msg: Any, now: float) -> None:
        source = self._source(msg)
        mission_type = getattr(msg, "mission_type", MISSION_TYPE)
        if mission_type != MISSION_TYPE:
            self._ack(source, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if self._upload is not None and self._upload.source != source:
            self._ack(source, mavlink.MAV_MISSION_DENIED)  # another ground station is uploading
            return
        if self._refuse_change(source, mission_type):
            return
        if msg.count == 0:
            self._replace(None, source, 0, now)
            return
        if msg.count > self.max_items:
            self._ack(source, mavlink.MAV_MISSION_NO_SPACE)
            return
        # A (re)sent count starts over: the ground station may be sending a different mission.
        self._upload = _Upload(source, int(msg.count), now, now, now)
        self._request(self._upload, 0)

    def _on_item(self, msg: Any, now: float) -> None:
        source = self._source(msg)
        if getattr(msg, "mission_type", MISSION_TYPE) != MISSION_TYPE:
            return
        up = self._upload
        if up is None or up.source != source:
            # The final item again: our MISSION_ACK was lost, so say it again.
            if (self._finished is not None and self._finished[0] == source and msg.seq == self._finished[1] - 1
                    and now - self._finished[2] < self.give_up_s):
                self._ack(source, mavlink.MAV_MISSION_ACCEPTED)
            return
        if not 0 <= msg.seq < up.count or msg.seq in up.items:
            return  # a duplicate, or a seq we never asked for
        item = item_from_message(msg)
        result = check_item(item)
        if result == mavlink.MAV_MISSION_ACCEPTED and self.item_check is not None:
            result = self.item_check(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None
            self.uploads_failed += 1
            self._ack(source, result)
            return
        up.items[msg.seq] = item
        up.last_progress = up.last_request = now
        if len(up.items) < up.count:
            self._request(up, up.next_missing())
            return
        items = tuple(up.items[i] for i in range(up.count))
        home = items[0]
        if home.frame in _GLOBAL_FRAMES and not (abs(home.x) <= 90 and abs(home.y) <= 180):
            self._upload = None
            self.uploads_failed += 1
            self._ack(source, mavlink.MAV_MISSION_INVALID)
            return
        self._replace(Mission(Home(home.x, home.y, home.z), items), source, up.count, now)

    def _replace(self, mission: Mission | None, source: tuple[int, int], count: int, now: float) -> None:
        self._upload = None
        self._mission = mission
        if mission is None or self._current >= len(mission.items):
            self._current = 0
        self._finished = (source, count, now)
        self.uploads_accepted += 1
        self._ack(source, mavlink.MAV_MISSION_ACCEPTED)
        if self.on_mission is not None:
            self.on_mission(mission)

    def _on_ack(self, msg: Any, now: float) -> None:
        up = self._upload
        if (up is not None and up.source == self._source(msg) and msg.type != mavlink.MAV_MISSION_ACCEPTED
                and getattr(msg, "mission_type", MISSION_TYPE) == MISSION_TYPE):
            self._upload = None  # the ground station cancelled its upload
            self.uploads_failed += 1

    # -- clear, current -----------------------------------------------------------------------

    def _on_clear(self, msg: Any, now: float) -> None:
        source = self._source(msg)
        mission_type = getattr(msg, "mission_type", MISSION_TYPE)
        if mission_type not in (MISSION_TYPE, mavlink.MAV_MISSION_TYPE_ALL):
            self._ack(source, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if self._refuse_change(source, mission_type):
            return
        self._upload = None
        self._mission = None
        self._current = 0
        self._ack(source, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        if self.on_mission is not None:
            self.on_mission(None)

    def _on_set_current(self, msg: Any, now: float) -> None:
        if self.set_current(msg.seq) and self.on_current is not None:
            self.on_current(self._current)
        self.send_mission_current()


_HANDLERS = {
    "MISSION_REQUEST_LIST": "_on_request_list",
    "MISSION_REQUEST_INT": "_on_request",
    "MISSION_REQUEST": "_on_request",
    "MISSION_COUNT": "_on_count",
    "MISSION_ITEM_INT": "_on_item",
    "MISSION_ITEM": "_on_item",
    "MISSION_ACK": "_on_ack",
    "MISSION_CLEAR_ALL": "_on_clear",
    "MISSION_SET_CURRENT": "_on_set_current",
}


# ----------------------------------------------------------------------------------------------
# A minimal vehicle around the server.


class MissionVehicle:
    """A MAVLink vehicle that only beats its heart and speaks the mission protocol.

    Each `step(now)` reads what has arrived (without blocking), gives `intercept` the first look
    at every message, then the MissionServer, then `on_message` whatever the server did not take;
    it polls the server and sends HEARTBEAT every 1 / heartbeat_hz s, and at once on hearing a
    new system (type `mav_type`,
    autopilot `autopilot`: generic by default, since this vehicle implements no firmware's
    extras). The heartbeat carries the connection's source ids: use component 1 (MAVSDK
    recognises an autopilot only there). `start()` runs steps on a daemon thread until
    `stop()`; it is also a context manager.

    intercept(msg, now) -> bool and on_message(msg, now): hooks for the embedding vehicle (a
    True from intercept consumes the message).
    """

    def __init__(self, conn: Any, server: MissionServer | None = None, *, mission: Mission | None = None,
                 heartbeat_hz: float = 1.0, mav_type: int = mavlink.MAV_TYPE_QUADROTOR,
                 autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC,
                 intercept: Callable[[Any, float], bool] | None = None,
                 on_message: Callable[[Any, float], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.conn = conn
        self.server = server if server is not None else MissionServer(conn, mission, clock=clock)
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.mav_type = mav_type
        self.autopilot = autopilot
        self.intercept = intercept
        self.on_message = on_message
        self._clock = clock
        self._next_heartbeat = -math.inf
        self._peers: set[tuple[int, int]] = set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.messages_handled = 0
        self.step_errors = 0

    @property
    def ids(self) -> tuple[int, int]:
        return self.server.ids

    def send_heartbeat(self) -> None:
        """One HEARTBEAT: armed and active while the server's `flying` is set, standby otherwise."""
        flying = self.server.flying
        base_mode = mavlink.MAV_MODE_FLAG_AUTO_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if flying else 0)
        status = mavlink.MAV_STATE_ACTIVE if flying else mavlink.MAV_STATE_STANDBY
        self.server.mav.heartbeat_send(self.mav_type, self.autopilot, base_mode, 0, status)

    def step(self, now: float | None = None, max_messages: int = 200) -> int:
        """Handle up to `max_messages` waiting messages, poll, beat if due; how many were handled."""
        now = self._clock() if now is None else now
        handled = 0
        for _ in range(max_messages):
            msg = recv_message(self.conn, 0.0)
            if msg is None:
                break
            handled += 1
            source = (msg.get_srcSystem(), msg.get_srcComponent())
            if source not in self._peers:  # a new ground station: show ourselves at once
                self._peers.add(source)
                self._next_heartbeat = now
            if self.intercept is not None and self.intercept(msg, now):
                continue
            if not self.server.handle(msg, now) and self.on_message is not None:
                self.on_message(msg, now)
        self.server.poll(now)
        if now >= self._next_heartbeat:
            self.send_heartbeat()
            self._next_heartbeat = now + self.heartbeat_period_s
        self.messages_handled += handled
        return handled

    def run(self, stop: threading.Event, idle_s: float = 0.005) -> None:
        """Step until `stop` is set, waiting up to `idle_s` s for input between steps."""
        while not stop.is_set():
            try:
                self.step()
            except Exception:  # the vehicle stays up whatever one message did
                self.step_errors += 1
            self.conn.select(idle_s)

    def start(self) -> "MissionVehicle":
        """Run on a daemon thread until stop()."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, args=(self._stop,), name="mission-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread started by start() (waits up to `timeout_s` s)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def __enter__(self) -> "MissionVehicle":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
