"""Fly a mission on ArduPilot's SITL (a real ArduCopter, built from ArduPilot's source) and record it.

Units: metres, seconds; times are the vehicle's own clock (``time_boot_ms``), which SITL runs
`speedup` times faster than the wall clock.

    flight = fly_on_sitl("out.waypoints", "flight.tlog", SitlSetup(binary, defaults))

What it does: starts the SITL binary (``--model +``, the given defaults files, a fresh EEPROM,
home at the mission's home) inside a private network namespace, connects on tcp 127.0.0.1:5760,
asks for telemetry (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE at `telemetry_hz`),
uploads the mission with `mavlink_bridge.upload.upload_mission`, arms in GUIDED, switches to
AUTO and sends MISSION_START, then records every message to a MAVLink telemetry log (``.tlog``,
as MAVProxy writes it) until the vehicle has landed and disarmed, or `timeout_s` of its clock.
The parameter files beside a mission (``MISSION.parm``) are not read here: pass them in
`param_files`, as SITL's extra defaults files, so the flight uses them from boot.

Why a namespace: SITL listens on 0.0.0.0 (tcp 5760-5762, udp for RC input and the physics
back-end); inside ``unshare -n`` (root) or ``unshare -rn`` (an unprivileged user namespace)
only a loopback exists, so nothing is exposed. The part of this module that talks to SITL
(`_fly_inside`) runs in that namespace as ``python -m sim.sitl``; `fly_on_sitl` starts it and
reads its JSON answer. Every wait has a timeout; SITL is killed when the flight ends or fails.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from sim.errors import SimError

#: SITL's first serial port, the one a ground station uses.
SITL_PORT = 5760
#: Copter flight modes (ArduCopter's custom_mode numbers).
MODE_AUTO, MODE_GUIDED = 3, 4


class SitlError(SimError):
    """ArduPilot SITL could not be started, or the flight did not complete."""


@dataclass(frozen=True)
class SitlSetup:
    """How to run SITL: the arducopter binary, its defaults (e.g. Tools/autotest/default_params/copter.parm),
    the frame model, the clock speed-up, the telemetry rate and the limits on the flight."""

    binary: str
    defaults: str
    model: str = "+"
    speedup: float = 10.0
    telemetry_hz: float = 20.0
    timeout_s: float = 3600.0  # of the vehicle's clock
    ready_timeout_s: float = 180.0  # of wall time, for boot, EKF and GPS

    @classmethod
    def from_environment(cls, **kw) -> "SitlSetup | None":
        """From ARDUPILOT_SITL (the binary) and ARDUPILOT_DEFAULTS (its copter.parm); None when either is unset."""
        binary, defaults = os.environ.get("ARDUPILOT_SITL"), os.environ.get("ARDUPILOT_DEFAULTS")
        if not binary or not defaults:
            return None
        return cls(binary=binary, defaults=defaults, **kw)

    def check(self) -> "SitlSetup":
        """Itself, or SitlError naming the variable whose file is missing."""
        for what, path in (("ARDUPILOT_SITL", self.binary), ("ARDUPILOT_DEFAULTS", self.defaults)):
            if not Path(path).is_file():
                raise SitlError(f"{what}: {path!r} is not a file")
        return self


@dataclass
class SitlFlight:
    """What SITL reported: when each mission item was completed ("Reached command #N", s of its
    clock), when the flight started (AUTO's MISSION_START) and ended (disarmed), and the telemetry
    log written."""

    tlog: str
    reached_s: dict[int, float] = field(default_factory=dict)
    start_s: float = 0.0
    end_s: float = 0.0
    landed: bool = False
    texts: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def _namespace_prefix() -> list[str]:
    unshare = shutil.which("unshare")
    if unshare is None:
        raise SitlError("unshare (util-linux) is not installed: SITL is run only inside a private network namespace")
    return [unshare, "-n"] if os.geteuid() == 0 else [unshare, "-rn"]


def fly_on_sitl(mission_path: str | Path, tlog_path: str | Path, setup: SitlSetup,
                param_files: tuple[str | Path, ...] = (), params: dict[str, float] | None = None,
                dataflash_path: str | Path | None = None) -> SitlFlight:
    """Fly the mission file on SITL (see the module docstring); the flight, with its .tlog at `tlog_path`.

    param_files: further ArduPilot parameter files (``NAME VALUE`` lines) loaded as defaults
    after setup.defaults; params: single parameters set the same way (written to a file).
    dataflash_path: where to copy SITL's own onboard log (``.BIN``: the position controller's
    targets, PSCN/PSCE), when given. Raises SitlError with SITL's last words when the flight
    cannot be flown.
    """
    setup.check()
    tlog_path = Path(tlog_path).resolve()
    with tempfile.TemporaryDirectory(prefix="sitl-") as work:
        files = [str(Path(setup.defaults).resolve())] + [str(Path(p).resolve()) for p in param_files]
        if params:
            extra = Path(work) / "extra.parm"
            extra.write_text("".join(f"{k} {v:g}\n" for k, v in params.items()))
            files.append(str(extra))
        request = {"mission": str(Path(mission_path).resolve()), "tlog": str(tlog_path), "work": work,
                   "defaults": files, "setup": asdict(setup)}
        bin_out = Path(dataflash_path).resolve() if dataflash_path is not None else None
        cmd = _namespace_prefix() + [sys.executable, "-m", "sim.sitl", "--inside", json.dumps(request)]
        wall_limit = setup.ready_timeout_s + setup.timeout_s / max(setup.speedup, 0.1) * 3 + 120
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=wall_limit)
        except subprocess.TimeoutExpired:
            raise SitlError(f"SITL flight of {mission_path}: no end within {wall_limit:.0f} s of wall time") from None
        logs = sorted((Path(work) / "logs").glob("*.BIN"))
        if bin_out is not None and logs:
            shutil.copyfile(logs[-1], bin_out)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode != 0 or not lines:
        tail = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise SitlError(f"SITL flight of {mission_path} failed (exit {r.returncode}): {tail}")
    out = json.loads(lines[-1])
    return SitlFlight(str(tlog_path), {int(k): v for k, v in out["reached_s"].items()}, out["start_s"],
                      out["end_s"], out["landed"], out["texts"], out["wall_s"])


# ----------------------------------------------------------------------------------------------
# Inside the namespace.


def _fly_inside(request: dict) -> dict:
    os.environ["MAVLINK20"] = "1"
    from mavlink_bridge.formats import load_mission
    from mavlink_bridge.link import open_link, recv_message, send_gcs_heartbeat, wait_vehicle
    from mavlink_bridge.upload import upload_mission

    setup = SitlSetup(**request["setup"])
    mission = load_mission(request["mission"])
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True, timeout=10)
    home = mission.home
    work = Path(request["work"])
    sitl_cmd = [setup.binary, "--model", setup.model, "--speedup", f"{setup.speedup:g}", "--wipe", "-I0",
                "--home", f"{home.lat_deg:.9f},{home.lon_deg:.9f},{home.alt_m:.3f},0",
                "--defaults", ",".join(request["defaults"])]
    log = open(work / "sitl.out", "w")
    sitl = subprocess.Popen(sitl_cmd, cwd=work, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    wall0 = time.monotonic()
    try:
        conn = None
        deadline = time.monotonic() + 30.0
        while conn is None:
            try:
                conn = open_link(f"tcp:127.0.0.1:{SITL_PORT}", tcp_retries=0)
            except Exception:
                if time.monotonic() > deadline or sitl.poll() is not None:
                    raise SitlError(f"SITL did not open tcp {SITL_PORT} within 30 s")
                time.sleep(0.3)
        conn.setup_logfile(request["tlog"], mode="wb")
        system, component = wait_vehicle(conn, timeout_s=60.0)
        mav = conn.mav
        clock = {"ms": 0}
        texts: list[str] = []
        reached: dict[int, float] = {}

        def pump(seconds: float, until=None):
            """Read messages for up to `seconds` of wall time, or until until(msg) is true."""
            end = time.monotonic() + seconds
            last_beat = 0.0
            while time.monotonic() < end:
                if time.monotonic() - last_beat > 1.0:
                    send_gcs_heartbeat(conn)
                    last_beat = time.monotonic()
                msg = recv_message(conn, 0.2)
                if msg is None:
                    if sitl.poll() is not None:
                        raise SitlError("SITL exited: " + (texts[-1] if texts else "no message"))
                    continue
                if msg.get_srcSystem() != system:
                    continue
                t = msg.get_type()
                if hasattr(msg, "time_boot_ms"):
                    clock["ms"] = max(clock["ms"], msg.time_boot_ms)
                if t == "STATUSTEXT":
                    texts.append(msg.text)
                    # "Reached command #N": ArduCopter's own word for a completed waypoint (its
                    # MISSION_ITEM_REACHED seq is not always the item's).
                    if msg.text.startswith("Reached command #"):
                        try:
                            reached.setdefault(int(msg.text.split("#", 1)[1].split()[0]), clock["ms"] / 1000.0)
                        except ValueError:
                            pass
                if until is not None and until(msg):
                    return msg
            return None

        def command(cmd: int, *params: float, wait_s: float = 5.0) -> int:
            p = list(params) + [0.0] * (7 - len(params))
            mav.command_long_send(system, component, cmd, 0, *p)
            ack = pump(wait_s, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
            return -1 if ack is None else ack.result

        interval_us = 1e6 / setup.telemetry_hz
        for msg_id in (32, 33, 30, 74):  # LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD
            command(511, msg_id, interval_us)  # MAV_CMD_SET_MESSAGE_INTERVAL
        command(511, 42, 5e5)  # MISSION_CURRENT at 2 Hz
        upload_mission(conn, mission, system, component, startup_timeout_s=120.0)
        # Arm in GUIDED once the EKF and GPS allow it, then AUTO and MISSION_START.
        deadline = time.monotonic() + setup.ready_timeout_s
        armed = False
        while not armed:
            if time.monotonic() > deadline:
                raise SitlError("SITL would not arm: " + (texts[-1] if texts else "no reason given"))
            mav.set_mode_send(system, mavutil_flag(), MODE_GUIDED)
            pump(0.5)
            armed = command(400, 1.0) == 0  # MAV_CMD_COMPONENT_ARM_DISARM
            if not armed:
                pump(2.0)
        mav.set_mode_send(system, mavutil_flag(), MODE_AUTO)
        pump(0.5, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == MODE_AUTO)
        command(300, 0.0, 0.0)  # MAV_CMD_MISSION_START
        start_ms = clock["ms"]
        limit_ms = start_ms + setup.timeout_s * 1000.0

        def disarmed(msg) -> bool:
            return (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == component
                    and not (msg.base_mode & 128)) or clock["ms"] > limit_ms

        wall_left = setup.timeout_s / setup.speedup * 3 + 60
        end = pump(wall_left, disarmed)
        landed = end is not None and clock["ms"] <= limit_ms
        return {"reached_s": reached, "start_s": start_ms / 1000.0, "end_s": clock["ms"] / 1000.0,
                "landed": landed, "texts": texts, "wall_s": time.monotonic() - wall0}
    finally:
        try:
            os.killpg(sitl.pid, signal.SIGTERM)
            sitl.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(sitl.pid, signal.SIGKILL)
        log.close()


def mavutil_flag() -> int:
    """MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, for SET_MODE with a custom (ArduCopter) mode."""
    return 1


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.sitl", description="internal: the part of a SITL flight "
                                 "that runs inside the network namespace (see sim/sitl.py)")
    ap.add_argument("--inside", required=True, help="JSON request")
    args = ap.parse_args(argv)
    try:
        print(json.dumps(_fly_inside(json.loads(args.inside))), flush=True)
    except Exception as exc:
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(_main())
