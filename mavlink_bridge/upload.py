"""The ground station side of the MAVLink mission protocol, and the `planner upload` shell.

upload_mission, download_mission and verify_mission are the library calls; add_upload_arguments
and run_upload are the thin command line layer:

    planner upload MISSION --to CONNECTION [--verify] [--timeout S] [--retries N]
                   [--source-system N] [--target-system N] [--signing-key FILE]

Times are in seconds. Every wait has a time-out and every resend a limit, so each call ends by
itself: success is a return, failure an exception (link.py's hierarchy) that names what was
awaited, or the item and the MAV_MISSION_RESULT the vehicle gave. An upload first clears the
vehicle's mission, so a failed upload leaves no mission rather than part of one (a vehicle
that replaces its mission only on a complete upload, as MissionServer and ArduPilot do, never
holds a partial one either way); `--verify` reads the mission back and compares it item by item.

ArduPilot, while it is still starting up, answers MISSION_COUNT with MAV_MISSION_NO_SPACE and
the STATUSTEXT "Only 0 items are supported": that is waited out (and said through `progress`),
not reported as a mission too big for the vehicle.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from pymavlink import mavutil

from mavlink_bridge.formats import load_mission
from mavlink_bridge.geodesy import Home
from mavlink_bridge.link import (GCS_COMPONENT, EmptyMissionError, LinkError, LinkTimeoutError, MissionRejectedError, MissionVerifyError,
                                 mission_result_name, open_link, recv_message, send_gcs_heartbeat, setup_signing,
                                 wait_vehicle)
from mavlink_bridge.mission import Mission, MissionItem
from mavlink_bridge.protocol import MISSION_TYPE, item_from_message, mission_differences, send_item
from planner.errors import PlannerError

mavlink = mavutil.mavlink

#: Per-answer wait and resends: a vehicle answers within milliseconds on a good link and
#: re-requests an upload item after about 1 s, so 1.5 s of silence means a message was lost.
ANSWER_TIMEOUT_S = 1.5
RETRIES = 5
HEARTBEAT_TIMEOUT_S = 10.0
#: How long to keep retrying a vehicle that says it is still starting up, and how often.
STARTUP_TIMEOUT_S = 60.0
STARTUP_RETRY_S = 2.0
_ONLY_N_ITEMS = re.compile(r"Only (\d+) items are supported")

Progress = Callable[[str], None]


@dataclass(frozen=True)
class TransferReport:
    """What a transfer did: items moved, the vehicle's ids, how many messages were sent again, time (s)."""

    direction: str
    items: int
    target_system: int
    target_component: int
    resends: int
    startup_waits: int
    duration_s: float


@dataclass
class _Peer:
    """The vehicle we talk to: filters its messages and keeps its recent STATUSTEXTs."""

    conn: Any
    system: int
    component: int
    texts: list[tuple[float, str]] = field(default_factory=list)

    def recv(self, timeout_s: float, types: tuple[str, ...]) -> Any | None:
        """The next message of one of `types` from the vehicle to us within `timeout_s`, or None."""
        deadline = time.monotonic() + timeout_s
        me = (self.conn.mav.srcSystem, self.conn.mav.srcComponent)
        while (left := deadline - time.monotonic()) > 0:
            msg = recv_message(self.conn, left)
            if msg is None:
                return None
            if msg.get_srcSystem() != self.system or msg.get_srcComponent() not in (self.component, 0):
                continue
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                self.texts.append((time.monotonic(), _text(msg)))
                del self.texts[:-20]
                continue
            if kind not in types:
                continue
            if getattr(msg, "target_system", 0) not in (0, me[0]) or getattr(msg, "target_component", 0) not in (0, me[1]):
                continue
            if getattr(msg, "mission_type", MISSION_TYPE) != MISSION_TYPE:
                continue
            return msg
        return None

    def texts_since(self, t: float) -> list[str]:
        return [text for when, text in self.texts if when >= t]


def _text(msg: Any) -> str:
    text = msg.text
    if isinstance(text, (bytes, bytearray)):
        text = text.decode("utf-8", "replace")
    return text.rstrip("\x00").strip()


def _say(progress: Progress | None, text: str) -> None:
    if progress is not None:
        progress(text)


def _find_vehicle(conn: Any, target_system: int | None, target_component: int | None, heartbeat_timeout_s: float,
                  progress: Progress | None, wait_heartbeat: bool = True) -> _Peer:
    if not wait_heartbeat:
        if target_system is None or target_component is None:
            raise LinkError("wait_heartbeat=False needs target_system and target_component")
        send_gcs_heartbeat(conn)
        return _Peer(conn, target_system, target_component)
    _say(progress, f"waiting up to {heartbeat_timeout_s:g} s for a vehicle heartbeat")
    system, component = wait_vehicle(conn, heartbeat_timeout_s, target_system, target_component)
    _say(progress, f"vehicle {system}/{component} found")
    return _Peer(conn, system, component)


def _rejection(peer: _Peer, what: str, result: int, since: float, seq: int | None) -> MissionRejectedError:
    texts = peer.texts_since(since)
    said = f" (vehicle says: {'; '.join(texts[-2:])})" if texts else ""
    return MissionRejectedError(f"vehicle {peer.system}/{peer.component} rejected {what}: "
                                f"{mission_result_name(result)}{said}", seq=seq, result=result)


def _describe(item: MissionItem) -> str:
    entry = mavlink.enums["MAV_CMD"].get(item.command)
    return f"item {item.seq} ({entry.name if entry is not None else f'command {item.command}'})"


# ----------------------------------------------------------------------------------------------
# Upload


def _clear(peer: _Peer, timeout_s: float, retries: int, progress: Progress | None) -> int:
    """MISSION_CLEAR_ALL until acknowledged; the number of resends."""
    for attempt in range(retries + 1):
        sent = time.monotonic()
        peer.conn.mav.mission_clear_all_send(peer.system, peer.component, MISSION_TYPE)
        ack = peer.recv(timeout_s, ("MISSION_ACK",))
        if ack is None:
            continue
        if ack.type != mavlink.MAV_MISSION_ACCEPTED:
            raise _rejection(peer, "clearing its mission", ack.type, sent, None)
        # A resent clear may be answered twice; let a late answer pass before counting items.
        while peer.recv(min(0.2, timeout_s), ("MISSION_ACK",)) is not None:
            pass
        _say(progress, "mission cleared")
        return attempt
    raise LinkTimeoutError(f"vehicle {peer.system}/{peer.component}: no MISSION_ACK to MISSION_CLEAR_ALL "
                           f"after {retries + 1} tries, {timeout_s:g} s each")


class _StartingUp(Exception):
    """The vehicle answered NO_SPACE with 'Only 0 items are supported': not ready yet."""


def _send_items(peer: _Peer, mission: Mission, timeout_s: float, retries: int, deadline: float,
                legacy_as_int: bool, progress: Progress | None) -> int:
    """MISSION_COUNT, then every item the vehicle asks for, until MISSION_ACK; the number of resends."""
    items = mission.items
    n = len(items)
    mav = peer.conn.mav
    counted = time.monotonic()
    mav.mission_count_send(peer.system, peer.component, n, MISSION_TYPE)
    resends = silent = 0
    last_sent: int | None = None
    resent_item = False
    reported = 0
    while True:
        if time.monotonic() > deadline:
            raise LinkTimeoutError(f"vehicle {peer.system}/{peer.component}: upload of {n} items not acknowledged "
                                   f"in time (last item sent: {last_sent})")
        msg = peer.recv(timeout_s, ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
        if msg is None:
            silent += 1
            if silent > retries:
                awaited = ("a MISSION_REQUEST for the mission count" if last_sent is None else
                           "MISSION_ACK after the last item" if last_sent == n - 1 else
                           f"a MISSION_REQUEST after {_describe(items[last_sent])}")
                raise LinkTimeoutError(f"vehicle {peer.system}/{peer.component}: no {awaited} of {n} "
                                       f"after {retries + 1} waits of {timeout_s:g} s")
            resends += 1
            if last_sent is not None and not resent_item:
                send_item(mav, items[last_sent], peer.system, peer.component, MISSION_TYPE)
                resent_item = True
            else:  # start over: the vehicle restarts an upload on a new count
                mav.mission_count_send(peer.system, peer.component, n, MISSION_TYPE)
                last_sent, resent_item = None, False
            continue
        silent = 0
        if msg.get_type() == "MISSION_ACK":
            if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                if last_sent == n - 1:
                    return resends
                continue  # a late answer to something earlier (the clear): not this upload's
            if msg.type == mavlink.MAV_MISSION_NO_SPACE:
                texts = peer.texts_since(counted) or _late_texts(peer, counted, timeout_s)
                room = [int(m.group(1)) for t in texts if (m := _ONLY_N_ITEMS.search(t))]
                if room and room[-1] == 0:
                    raise _StartingUp(texts[-1])
            seq = last_sent
            what = (f"{_describe(items[seq])} of {n}" if seq is not None else f"the mission of {n} items")
            raise _rejection(peer, what, msg.type, counted, seq)
        seq = msg.seq
        if not 0 <= seq < n:
            continue  # the vehicle asks for an item we do not have: it will time out and say so
        as_int = msg.get_type() == "MISSION_REQUEST_INT" or legacy_as_int
        send_item(mav, items[seq], peer.system, peer.component, MISSION_TYPE, as_int=as_int)
        last_sent, resent_item = seq, False
        while progress is not None and (seq + 1) * 4 >= (reported + 1) * n and reported < 4:
            reported += 1
            _say(progress, f"sent {seq + 1}/{n} items")


def _late_texts(peer: _Peer, since: float, timeout_s: float) -> list[str]:
    """STATUSTEXTs that arrive within a short while (the reason may follow its MISSION_ACK)."""
    peer.recv(min(0.5, timeout_s), ())
    return peer.texts_since(since)


def upload_mission(conn: Any, mission: Mission, target_system: int | None = None, target_component: int | None = None,
                   *, timeout_s: float = ANSWER_TIMEOUT_S, retries: int = RETRIES,
                   heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S, clear: bool = True,
                   startup_timeout_s: float = STARTUP_TIMEOUT_S, startup_retry_s: float = STARTUP_RETRY_S,
                   legacy_as_int: bool = True, progress: Progress | None = None) -> TransferReport:
    """Upload `mission` (items[0] is home, seq 0) to the vehicle on `conn` and wait for its MISSION_ACK.

    Waits up to `heartbeat_timeout_s` for the vehicle's HEARTBEAT (from `target_system` /
    `target_component` when given, else the first vehicle heard), clears its mission (when
    `clear`), sends MISSION_COUNT and answers every MISSION_REQUEST_INT or legacy
    MISSION_REQUEST, in whatever order and as often as asked, with MISSION_ITEM_INT
    (`legacy_as_int` False: answer a legacy request with the float MISSION_ITEM). After
    `timeout_s` of silence the last item, then the count, is sent again, at most `retries`
    times in a row. A vehicle still starting up is retried every `startup_retry_s` for up to
    `startup_timeout_s`. progress(text) hears what is happening.

    Raises LinkTimeoutError (no heartbeat, no answer), MissionRejectedError (MISSION_ACK with an
    error: names the item and the MAV_MISSION_RESULT; .seq, .result).
    """
    if not mission.items:
        raise MissionRejectedError("nothing to upload: the mission has no items (not even home)")
    start = time.monotonic()
    peer = _find_vehicle(conn, target_system, target_component, heartbeat_timeout_s, progress)
    resends = _clear(peer, timeout_s, retries, progress) if clear else 0
    n = len(mission.items)
    startup_waits = 0
    startup_deadline = None
    _say(progress, f"uploading {n} items")
    while True:
        deadline = time.monotonic() + 30.0 + 2.0 * n * timeout_s
        try:
            resends += _send_items(peer, mission, timeout_s, retries, deadline, legacy_as_int, progress)
            break
        except _StartingUp as exc:
            now = time.monotonic()
            startup_deadline = startup_deadline if startup_deadline is not None else now + startup_timeout_s
            if now + startup_retry_s > startup_deadline:
                raise MissionRejectedError(
                    f"vehicle {peer.system}/{peer.component} still not ready for a mission after "
                    f"{startup_timeout_s:g} s: it answers MAV_MISSION_NO_SPACE, saying '{exc}'",
                    result=mavlink.MAV_MISSION_NO_SPACE) from None
            startup_waits += 1
            _say(progress, f"vehicle is still starting up (it says '{exc}', not that the mission is too big); "
                           f"retrying in {startup_retry_s:g} s")
            peer.recv(startup_retry_s, ())  # wait, still reading the link
    took = time.monotonic() - start
    _say(progress, f"vehicle accepted the mission ({n} items)")
    return TransferReport("upload", n, peer.system, peer.component, resends, startup_waits, took)


# ----------------------------------------------------------------------------------------------
# Download


def download_mission(conn: Any, target_system: int | None = None, target_component: int | None = None, *,
                     timeout_s: float = ANSWER_TIMEOUT_S, retries: int = RETRIES,
                     heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S, wait_heartbeat: bool = True,
                     progress: Progress | None = None) -> Mission:
    """Read the vehicle's mission: MISSION_REQUEST_LIST, MISSION_COUNT, one MISSION_REQUEST_INT per item.

    Waits for the vehicle's HEARTBEAT as upload_mission does (unless `wait_heartbeat` is False
    and both target ids are given: right after an upload to it); each request is sent again after
    `timeout_s` without its answer, at most `retries` times; a final MISSION_ACK tells the
    vehicle the transfer is complete. Returns the Mission (items[0] is home). Raises
    LinkTimeoutError naming the request left unanswered, MissionRejectedError when the vehicle
    answers with an error, EmptyMissionError when it holds no mission.
    """
    peer = _find_vehicle(conn, target_system, target_component, heartbeat_timeout_s, progress, wait_heartbeat)
    mav = conn.mav
    count = None
    for _ in range(retries + 1):
        mav.mission_request_list_send(peer.system, peer.component, MISSION_TYPE)
        msg = peer.recv(timeout_s, ("MISSION_COUNT", "MISSION_ACK"))
        if msg is not None and msg.get_type() == "MISSION_ACK":
            raise _rejection(peer, "the mission download", msg.type, time.monotonic() - timeout_s, None)
        if msg is not None:
            count = msg.count
            break
    if count is None:
        raise LinkTimeoutError(f"vehicle {peer.system}/{peer.component}: no MISSION_COUNT to MISSION_REQUEST_LIST "
                               f"after {retries + 1} tries, {timeout_s:g} s each")
    if count == 0:
        mav.mission_ack_send(peer.system, peer.component, mavlink.MAV_MISSION_ACCEPTED, MISSION_TYPE)
        raise EmptyMissionError(f"vehicle {peer.system}/{peer.component} holds no mission (MISSION_COUNT 0)")
    _say(progress, f"downloading {count} items")
    items: dict[int, MissionItem] = {}
    for seq in range(count):
        tries = 0
        while seq not in items:
            if tries > retries:
                raise LinkTimeoutError(f"vehicle {peer.system}/{peer.component}: no MISSION_ITEM_INT for item {seq} "
                                       f"of {count} after {retries + 1} requests, {timeout_s:g} s each")
            tries += 1
            asked = time.monotonic()
            mav.mission_request_int_send(peer.system, peer.component, seq, MISSION_TYPE)
            wait_until = asked + timeout_s
            while seq not in items and (left := wait_until - time.monotonic()) > 0:
                msg = peer.recv(left, ("MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"))
                if msg is None:
                    break
                if msg.get_type() == "MISSION_ACK":
                    if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                        continue  # a stray answer to something earlier
                    raise _rejection(peer, f"the request for item {seq} of {count}", msg.type, asked, seq)
                if 0 <= msg.seq < count and msg.seq not in items:  # late or duplicated answers included
                    items[msg.seq] = item_from_message(msg)
    mav.mission_ack_send(peer.system, peer.component, mavlink.MAV_MISSION_ACCEPTED, MISSION_TYPE)
    ordered = tuple(items[i] for i in range(count))
    home = ordered[0]
    _say(progress, f"downloaded {count} items")
    return Mission(Home(home.x, home.y, home.z), ordered)


def verify_mission(expected: Mission, got: Mission) -> None:
    """Raise MissionVerifyError naming the first differing items and fields (as MISSION_ITEM_INT carries them)."""
    diffs = mission_differences(expected, got)
    if diffs:
        more = f" (and {len(diffs) - 3} more differences)" if len(diffs) > 3 else ""
        raise MissionVerifyError("mission read back differs: " + "; ".join(diffs[:3]) + more)


# ----------------------------------------------------------------------------------------------
# planner upload


def add_upload_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the `planner upload` arguments to `parser`: MISSION, --to, --verify, --timeout, ..."""
    parser.add_argument("mission", metavar="MISSION", help="mission file (.waypoints or .plan)")
    parser.add_argument("--to", required=True, metavar="CONNECTION",
                        help="pymavlink connection string, e.g. udpin:127.0.0.1:14550, udpout:127.0.0.1:14550, "
                             "tcp:127.0.0.1:5760")
    parser.add_argument("--verify", action="store_true", help="download the mission back and compare item by item")
    parser.add_argument("--timeout", type=float, default=HEARTBEAT_TIMEOUT_S, metavar="S",
                        help=f"seconds to wait for the vehicle's heartbeat (default {HEARTBEAT_TIMEOUT_S:g})")
    parser.add_argument("--retries", type=int, default=RETRIES, metavar="N",
                        help=f"resends after {ANSWER_TIMEOUT_S:g} s without an answer (default {RETRIES})")
    parser.add_argument("--source-system", type=int, default=255, metavar="N",
                        help="our MAVLink system id (default 255, a ground station)")
    parser.add_argument("--target-system", type=int, default=None, metavar="N",
                        help="the vehicle's system id (default: the first vehicle heard)")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="sign with this MAVLink 2 key (32 bytes, or 64 hex digits, or base64)")
    return parser


def run_upload(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """`planner upload`: progress on `err`, a one-line result on `out`; the exit code.

    0 uploaded (and verified); 1 the vehicle rejected the mission or holds another one;
    2 no answer in time, a bad file or option (printed as ``ErrorType: message``).
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err

    def progress(text: str) -> None:
        print(text, file=err, flush=True)

    conn = None
    try:
        if not (args.timeout > 0 and args.retries >= 0 and 1 <= args.source_system <= 255):
            raise LinkError(f"--timeout {args.timeout:g}, --retries {args.retries}, --source-system "
                            f"{args.source_system}: need a positive time, retries >= 0 and a system id 1..255")
        mission = load_mission(Path(args.mission))
        conn = open_link(args.to, source_system=args.source_system, source_component=GCS_COMPONENT)
        if args.signing_key:
            setup_signing(conn, args.signing_key)
        report = upload_mission(conn, mission, args.target_system, retries=args.retries,
                                heartbeat_timeout_s=args.timeout, progress=progress)
        line = (f"uploaded {report.items} items to vehicle {report.target_system}/{report.target_component} "
                f"in {report.duration_s:.1f} s ({report.resends} resends)")
        if args.verify:
            got = download_mission(conn, report.target_system, report.target_component, retries=args.retries,
                                   wait_heartbeat=False, progress=progress)
            verify_mission(mission, got)
            line += f"; verified: the {len(got.items)} items read back match"
        print(line, file=out)
        return 0
    except (MissionRejectedError, MissionVerifyError, EmptyMissionError) as exc:
        print(f"{type(exc).__name__}: {exc}", file=err)
        return 1
    except PlannerError as exc:
        print(f"{type(exc).__name__}: {exc}", file=err)
        return 2
    finally:
        if conn is not None:
            conn.close()
