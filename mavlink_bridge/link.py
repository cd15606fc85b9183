"""MAVLink 2 links to a vehicle or a ground station: opening pymavlink connections, waiting for a
vehicle's heartbeat, message signing with a key file, and the errors of a link.

    PlannerError                      planner.errors
    └── LinkError                     a MAVLink exchange failed
        ├── LinkTimeoutError          no heartbeat or no answer within the timeout and its retries:
        │                             names what was awaited
        ├── MissionRejectedError      the vehicle answered MISSION_ACK with an error: names the item
        │                             and the MAV_MISSION_RESULT
        ├── MissionVerifyError        the mission read back differs from the one sent: names the
        │                             item and the field
        ├── EmptyMissionError         the vehicle holds no mission (MISSION_COUNT 0 to a download)
        └── SigningKeyError           a signing key file is missing or not a 32-byte key

Time-outs are in seconds. Connection strings are pymavlink's (``udpin:127.0.0.1:14550``,
``udpout:127.0.0.1:14550``, ``tcp:127.0.0.1:5760``, a serial device).

pymavlink picks its wire protocol for the whole process from the MAVLINK20 environment variable
at import time (MAVLink 1 by default) and switches globally when it first sees a MAVLink 2
packet. `open_link` instead gives each connection its own MAVLink 2 codec (`use_mavlink2`), so
a link speaks MAVLink 2 from its first packet (the extension fields, mission_type among them,
exist only there) and nothing global changes.
"""

from __future__ import annotations

import base64
import binascii
import importlib
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from planner.errors import PlannerError

mavlink = mavutil.mavlink

#: Component id of a ground station (MAV_COMP_ID_MISSIONPLANNER), the default for our client side.
GCS_COMPONENT = 190
#: Component id of an autopilot (MAV_COMP_ID_AUTOPILOT1): MAVSDK only recognises a vehicle by it.
AUTOPILOT_COMPONENT = 1
#: A MAVLink 2 signing key is 32 bytes (SHA-256 size).
SIGNING_KEY_BYTES = 32

#: The parser's expectation when it waits for a new frame (MAVLink 1 header + CRC).
_MIN_FRAME = 6 + 2
_NOT_VEHICLES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_ADSB,
                 mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_CAMERA}


class LinkError(PlannerError, RuntimeError):
    """A MAVLink exchange with a vehicle (or ground station) failed."""


class LinkTimeoutError(LinkError, TimeoutError):
    """Nothing, or not the expected answer, arrived within the timeout and its retries."""


class MissionRejectedError(LinkError):
    """The vehicle answered a mission transfer with MISSION_ACK carrying an error.

    seq: the item the vehicle was answering (the last one sent), None when it refused the
    transfer as a whole; result: the MAV_MISSION_RESULT value; result_name its enum name.
    """

    def __init__(self, message: str, seq: int | None = None, result: int = mavlink.MAV_MISSION_ERROR):
        super().__init__(message)
        self.seq = seq
        self.result = result
        self.result_name = mission_result_name(result)


class MissionVerifyError(LinkError):
    """The mission downloaded back from the vehicle is not the one uploaded."""


class EmptyMissionError(LinkError):
    """The vehicle holds no mission: it answered MISSION_REQUEST_LIST with MISSION_COUNT 0."""


class SigningKeyError(LinkError, ValueError):
    """A signing key file cannot be read or does not hold a 32-byte key."""


def mission_result_name(result: int) -> str:
    """The MAV_MISSION_RESULT enum name of `result` (``MAV_MISSION_NO_SPACE``), or the number."""
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT {result}"


def use_mavlink2(conn: Any) -> Any:
    """Give the pymavlink connection `conn` its own MAVLink 2 codec (same dialect, ids, callbacks).

    Does nothing if it already speaks MAVLink 2. Returns `conn`.
    """
    if ".v20." in type(conn.mav).__module__:
        return conn
    module = importlib.import_module(f"pymavlink.dialects.v20.{mavutil.current_dialect}")
    old = conn.mav
    new = module.MAVLink(conn, srcSystem=old.srcSystem, srcComponent=old.srcComponent)
    new.robust_parsing = True
    new.callback, new.callback_args, new.callback_kwargs = old.callback, old.callback_args, old.callback_kwargs
    new.send_callback, new.send_callback_args, new.send_callback_kwargs = (
        old.send_callback, old.send_callback_args, old.send_callback_kwargs)
    conn.mav = new
    # mavutil compares this to decide whether to switch the process to MAVLink 2 on a 253 magic.
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    return conn


def open_link(device: str, source_system: int = 255, source_component: int = GCS_COMPONENT,
              tcp_retries: int = 1) -> Any:
    """A MAVLink 2 pymavlink connection for the connection string `device`.

    source_system / source_component: the ids we send with (255 / 190 for a ground station;
    a vehicle uses its system id and component 1). tcp_retries: extra connection attempts, 1 s
    apart, for ``tcp:``. Binds or connects only to what `device` names. Raises LinkError when
    the string is malformed or the socket cannot be opened.
    """
    if not isinstance(device, str) or not device.strip():
        raise LinkError(f"connection {device!r}: empty connection string (e.g. udpin:127.0.0.1:14550)")
    kind = device.split(":", 1)[0]
    if kind in ("udpin", "udpout", "udp", "tcp", "tcpin", "udpbcast") and device.count(":") != 2:
        raise LinkError(f"connection {device!r}: expected {kind}:HOST:PORT")
    try:
        conn = mavutil.mavlink_connection(device, source_system=source_system, source_component=source_component,
                                          retries=tcp_retries, autoreconnect=False)
    except (OSError, ValueError) as exc:
        raise LinkError(f"connection {device!r}: cannot open ({exc})") from None
    return use_mavlink2(conn)


def read_signing_key(key_file: str | Path) -> bytes:
    """The 32-byte MAVLink 2 signing key in `key_file`: raw 32 bytes, or 64 hex digits, or base64 text."""
    path = Path(key_file)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"{path}: cannot read the signing key ({exc.strerror or exc})") from None
    if len(data) == SIGNING_KEY_BYTES:
        return data
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        text = ""
    if len(text) == 2 * SIGNING_KEY_BYTES:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    try:
        key = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        key = b""
    if len(key) == SIGNING_KEY_BYTES:
        return key
    raise SigningKeyError(f"{path}: not a signing key: expected {SIGNING_KEY_BYTES} raw bytes, "
                          f"{2 * SIGNING_KEY_BYTES} hex digits or base64 of {SIGNING_KEY_BYTES} bytes "
                          f"(got {len(data)} bytes)")


def setup_signing(conn: Any, key_file: str | Path, link_id: int = 0, allow_unsigned: bool = False) -> bytes:
    """Sign everything `conn` sends with the key in `key_file`, and accept only signed messages.

    allow_unsigned: also accept unsigned incoming messages (a mixed network while keys are
    rolled out). Switches `conn` to MAVLink 2 first (signing exists only there). Returns the key.
    """
    key = read_signing_key(key_file)
    use_mavlink2(conn)
    callback = (lambda _mav, _msg_id: True) if allow_unsigned else None
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=callback, link_id=link_id)
    return key


def is_vehicle_heartbeat(msg: Any) -> bool:
    """Whether `msg` is a HEARTBEAT of a vehicle (not a ground station, gimbal, camera, ADS-B receiver)."""
    return (msg.get_type() == "HEARTBEAT" and msg.type not in _NOT_VEHICLES
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


def _recv_once(conn: Any) -> Any | None:
    """One message from `conn` without waiting, or None; on UDP, datagram by datagram.

    pymavlink's parser runs on as a byte stream, so on UDP a torn or forged frame would swallow
    the start of the next datagram. No MAVLink message spans two datagrams: what is left of the
    last one when a new one arrives is dropped.
    """
    if not isinstance(conn, (mavutil.mavudp, mavutil.mavmcast)):
        return conn.recv_msg()
    mav = conn.mav
    msg = mav.parse_char(b"")  # a further message in the last datagram
    if msg is None:
        data = conn.recv()
        if not data:
            return None
        if conn.first_byte:
            conn.auto_mavlink_version(data)
            mav = conn.mav
        if mav.buf_len():
            mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, _MIN_FRAME
        msg = mav.parse_char(data)
    if msg is not None:
        conn.post_message(msg)
    return msg


def recv_message(conn: Any, timeout_s: float) -> Any | None:
    """The next message on `conn` within `timeout_s` seconds, or None. Bad data is skipped.

    Never raises for malformed input: a corrupt datagram is what a radio link delivers.
    """
    deadline = time.monotonic() + max(0.0, timeout_s)
    while True:
        try:
            msg = _recv_once(conn)
        except Exception:  # pymavlink raises MAVError (and others) on some malformed input
            msg = None
        if msg is not None:
            if msg.get_type() not in ("BAD_DATA", "BAD_SIGNATURE") and not msg.get_type().startswith("UNKNOWN"):
                return msg
            continue
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        conn.select(min(left, 0.05))


def send_gcs_heartbeat(conn: Any) -> None:
    """One ground station HEARTBEAT (MAV_TYPE_GCS, no autopilot): it makes us known to the vehicle."""
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)


def wait_vehicle(conn: Any, timeout_s: float = 10.0, target_system: int | None = None,
                 target_component: int | None = None, announce: bool = True) -> tuple[int, int]:
    """Wait up to `timeout_s` s for a vehicle's HEARTBEAT; its (system id, component id).

    target_system / target_component: accept only that vehicle (any when None). announce: send
    our own ground station HEARTBEAT once a second meanwhile (a ``udpin:`` vehicle learns where
    we are only from what we send). Raises LinkTimeoutError when none arrives.
    """
    deadline = time.monotonic() + timeout_s
    seen: set[tuple[int, int]] = set()
    next_beat = time.monotonic()
    while (left := deadline - time.monotonic()) > 0:
        if announce and time.monotonic() >= next_beat:
            send_gcs_heartbeat(conn)
            next_beat = time.monotonic() + 1.0
        msg = recv_message(conn, min(left, max(0.0, next_beat - time.monotonic())) if announce else left)
        if msg is None or not is_vehicle_heartbeat(msg):
            continue
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        seen.add(ids)
        if (target_system in (None, ids[0])) and (target_component in (None, ids[1])):
            return ids
    wanted = "" if target_system is None else f" from system {target_system}" + (
        "" if target_component is None else f" component {target_component}")
    others = f" (heard {', '.join(f'{s}/{c}' for s, c in sorted(seen))})" if seen else ""
    raise LinkTimeoutError(f"no vehicle HEARTBEAT{wanted} within {timeout_s:g} s on "
                           f"{getattr(conn, 'address', 'the link')}{others}")
