"""`sim stream`: the kinematic vehicle of `sim replay` flies in (scaled) real time as a MAVLink vehicle.

Units: seconds, metres, m/s; "sim time" is wall time times `speedup`, counted from the start of
the stream; the vehicle's time_boot_ms is sim time of the step shown, in ms.

The vehicle is system 1, component 1 (MAVSDK recognises an autopilot only there), a
MAV_TYPE_QUADROTOR with MAV_AUTOPILOT_GENERIC: it claims no ArduPilot or PX4 behaviour.

How it flies: the whole flight is replayed first (sim.replay.replay, the same computation and
numbers as `sim replay`), then its steps are shown as sim time reaches them (step
k = floor((t_sim - t_start) / dt)). By default the mission starts at once (armed, AUTO);
with `wait_for_start` the vehicle waits on the ground, disarmed, for COMMAND_LONG
MAV_CMD_COMPONENT_ARM_DISARM and then MAV_CMD_MISSION_START. At the end of the flight it is
landed and disarmed; the stream lingers `linger_s` wall seconds (still answering) and stops. It
also stops after `duration_s` of sim time, and on Ctrl-C (KeyboardInterrupt).

Telemetry, at fixed rates in wall-clock time (what a ground station sees; not scaled with
speedup, so at speedup X each message is X times further apart in sim time):

    HEARTBEAT              1 Hz   base_mode MAV_MODE_AUTO_DISARMED (+ SAFETY_ARMED when armed),
                                  custom_mode 0, MAV_STATE_STANDBY on the ground, ACTIVE in flight;
                                  sent at once to a newly heard system, then 1 Hz from there
    SYS_STATUS             1 Hz
    BATTERY_STATUS         1 Hz   energy consumed from the power model (sim.telemetry)
    MISSION_CURRENT        1 Hz   and in answer to MISSION_SET_CURRENT
    GLOBAL_POSITION_INT   10 Hz
    LOCAL_POSITION_NED    10 Hz
    ATTITUDE              10 Hz   tilt from the thrust direction (sim.telemetry)
    VFR_HUD                4 Hz
    NAMED_VALUE_FLOAT      2 Hz   each of P_total, P_blade, P_induced, P_parasite, P_climb (W),
                                  SNR_u0, SNR_u1, ... (dB)
    MISSION_ITEM_REACHED   once per item, when the flight reaches it

Answers: the mission protocol (mavlink_bridge.protocol.MissionServer: a ground station
downloads the mission being flown); PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET with the
parameters of PARAMS (ArduCopter names and units where one exists; PARAM_SET on a read-only
one, or on a flight parameter while flying, answers with the value unchanged and a STATUSTEXT);
COMMAND_LONG (and COMMAND_INT) with COMMAND_ACK: arm/disarm (disarm refused in flight), DO_SET_MODE
(AUTO is the only mode: accepted when param1 has MAV_MODE_FLAG_AUTO_ENABLED, else DENIED),
MISSION_START (needs armed and a flyable mission); any other command MAV_RESULT_UNSUPPORTED.

Uploads: refused (MAV_MISSION_DENIED) while flying unless `allow_upload_in_flight`. An accepted
upload is replayed at once; the vehicle then flies the new mission **from its start, on the
ground at home** (the kinematic vehicle flies a mission from take-off): when it was flying it
restarts the new mission at once (its position jumps home), otherwise it waits as before.
Energy consumed carries over. A clear changes nothing the vehicle does until a new mission
arrives. A mission the vehicle cannot fly (a NAV command other than take-off, waypoint, return,
land) is refused item by item (MAV_MISSION_UNSUPPORTED); one that fails the replay as a whole is
announced by STATUSTEXT and not flown.

MCAP: with `mcap`, the flight being flown when the stream stops is written with sim.log.write_log,
the same log as `sim replay` of that mission, up to the last step shown (time origin: the UNIX
time the flight started). A stream that stops in the middle of the flight writes the steps shown
so far as a log of that shorter flight.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pymavlink import mavutil

from mavlink_bridge.formats import format_waypoints
from mavlink_bridge.link import LinkError, recv_message
from mavlink_bridge.mission import Mission, MissionItem
from mavlink_bridge.protocol import MissionServer
from planner.errors import PlannerError
from planner.params import Scenario
from planner.plan import Plan
from sim.errors import SimOptionError
from sim.replay import Replay, replay
from sim.telemetry import Battery, Telemetry, send_battery_status, send_sys_status
from sim.arducopter import ArduCopterConfig

mavlink = mavutil.mavlink

SYSTEM_ID = 1
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
#: Stated telemetry rates, Hz of wall time (see the module docstring).
RATES_HZ = {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "BATTERY_STATUS": 1.0, "MISSION_CURRENT": 1.0,
            "GLOBAL_POSITION_INT": 10.0, "LOCAL_POSITION_NED": 10.0, "ATTITUDE": 10.0, "VFR_HUD": 4.0,
            "NAMED_VALUE_FLOAT": 2.0}
#: Wall seconds the vehicle stays on the link after the flight has ended.
LINGER_S = 3.0
_FLYABLE_NAV = frozenset({mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF,
                          mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND})
_NAV_LAST = 95


@dataclass(frozen=True)
class FlightSettings:
    """How a mission is replayed: plan (served and compared; only for the mission it was exported
    to), scenario, waypoint controller, acceleration limit (m/s^2, None: sim.replay's default)."""

    plan: Plan | None = None
    scenario: Scenario | None = None
    config: Any = field(default_factory=ArduCopterConfig)  # ArduCopterConfig or the ideal VehicleConfig
    accel_mps2: float | None = None

    def replay(self, mission: Mission, with_plan: bool) -> Replay:
        return replay(mission, self.plan if with_plan else None, self.scenario, self.config, self.accel_mps2)


@dataclass
class _Param:
    """A parameter: value (the wire's float), whether it can be set, and whether only on the ground."""

    value: float
    writable: bool = False
    ground_only: bool = False


def flyable_item(item: MissionItem) -> int:
    """MissionServer item check: MAV_MISSION_UNSUPPORTED for a NAV command the kinematic vehicle does not fly."""
    if item.seq > 0 and item.command < _NAV_LAST and item.command not in _FLYABLE_NAV:
        return mavlink.MAV_MISSION_UNSUPPORTED
    return mavlink.MAV_MISSION_ACCEPTED


@dataclass
class StreamReport:
    """How a stream ended: status ('complete', 'duration', 'interrupted', 'stopped'), sim time (s),
    steps shown of the last flight, uploads accepted, messages handled, loop errors, log results."""

    status: str = "running"
    sim_time_s: float = 0.0
    flights: int = 0
    steps_shown: int = 0
    uploads_accepted: int = 0
    messages_handled: int = 0
    step_errors: int = 0
    log: dict | None = None


class StreamVehicle:
    """The streaming vehicle on a pymavlink connection `conn` (source ids 1/1); see the module docstring.

    mission: the mission held at start; mission_bytes / mission_name: its file, attached to the
    log (so are plan_bytes / plan_name, and scenario_attachment, a sim.log.Attachment); settings: how missions are replayed; speedup: sim seconds per wall second; duration_s:
    stop after this much sim time (None: no limit); wait_for_start: wait for arm and
    MISSION_START instead of starting at once; linger_s: wall seconds on the link after the
    flight ends; battery: the pack reported; clock: wall clock (s); progress(text): what happens.

    Run with `run(stop)` (returns a StreamReport) or `start()` / `stop()` on a thread.
    """

    def __init__(self, conn: Any, mission: Mission, *, settings: FlightSettings | None = None,
                 speedup: float = 1.0, duration_s: float | None = None, wait_for_start: bool = False,
                 allow_upload_in_flight: bool = False, linger_s: float = LINGER_S, battery: Battery | None = None,
                 mcap: str | Path | None = None, mission_bytes: bytes | None = None, mission_name: str = "mission.waypoints",
                 plan_bytes: bytes | None = None, plan_name: str = "plan.json", scenario_attachment: Any = None,
                 clock: Callable[[], float] = time.monotonic, progress: Callable[[str], None] | None = None):
        if not (isinstance(speedup, (int, float)) and math.isfinite(speedup) and 0 < speedup <= 1000):
            raise SimOptionError(f"--speedup: must be a number in (0, 1000], got {speedup!r}")
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
            raise SimOptionError(f"--duration: must be a positive number of seconds, got {duration_s!r}")
        self.conn = conn
        self.settings = settings or FlightSettings()
        self.speedup = float(speedup)
        self.duration_s = duration_s
        self.wait_for_start = wait_for_start
        self.linger_s = linger_s
        self.battery = battery or Battery()
        self.mcap = Path(mcap) if mcap is not None else None
        self._attachments = (mission_bytes, mission_name, plan_bytes, plan_name)
        self._scenario_attachment = scenario_attachment  # a sim.log.Attachment, or None
        self._clock = clock
        self._progress = progress
        self.server = MissionServer(conn, mission, allow_upload_while_flying=allow_upload_in_flight,
                                    item_check=flyable_item, on_mission=self._on_mission, clock=clock)
        self.report = StreamReport()
        self._wall0: float | None = None
        self._peers: set[tuple[int, int]] = set()
        self._due: dict[str, float] = {}
        self._replay: Replay | None = None
        self._telemetry: Telemetry | None = None
        self._original = True  # the flight is of the mission given at start (the plan applies)
        self._flight_t0: float | None = None  # sim time the flight started (None: not started)
        self._flight_unix_ns = 0
        self._shown = 0  # steps of the flight shown so far
        self._reached = 0  # MISSION_ITEM_REACHED events sent
        self._ended_wall: float | None = None
        self._energy_before_j = 0.0  # energy of flights abandoned for an uploaded mission
        self._last_boot_ms = 0
        self.armed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.params = self._initial_params()
        self._set_flight(mission, original=True)
        if not wait_for_start and self._replay is not None:
            self.armed = True
            self._start_flight(0.0)

    # -- state --------------------------------------------------------------------------------

    @property
    def flying(self) -> bool:
        """Whether a flight is in progress (started, not yet landed)."""
        return self._flight_t0 is not None and self._ended_wall is None

    @property
    def flight(self) -> Replay | None:
        """The replay of the flight being flown (or waiting to be), None when there is none."""
        return self._replay

    def sim_time(self, now: float) -> float:
        """Sim time (s) at wall time `now`."""
        return 0.0 if self._wall0 is None else (now - self._wall0) * self.speedup

    def _say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        if self._progress is not None:
            self._progress(text)
        try:
            self.server.mav.statustext_send(severity, text[:50].encode())
        except OSError:
            pass

    def _initial_params(self) -> dict[str, _Param]:
        from sim.arducopter import ArduCopterConfig

        cfg = self.settings.config
        if isinstance(cfg, ArduCopterConfig):  # the model's own parameters, settable on the ground
            params = {
                "BATT_CAPACITY": _Param(self.battery.capacity_mah, writable=True),  # mAh
                "BATT_VOLT_NOM": _Param(self.battery.voltage_v),  # V
                "SIM_RATE_HZ": _Param(cfg.rate_hz),
                "SIM_SPEEDUP": _Param(self.speedup),
                "SYSID_THISMAV": _Param(float(SYSTEM_ID)),
            }
            params.update({name: _Param(value, writable=True, ground_only=True)
                           for name, value in sorted(cfg.params.values.items())})
            return dict(sorted(params.items()))
        return {
            "BATT_CAPACITY": _Param(self.battery.capacity_mah, writable=True),  # mAh
            "BATT_VOLT_NOM": _Param(self.battery.voltage_v),  # V
            "LAND_SPEED": _Param(cfg.land_speed_mps * 100.0),  # cm/s
            "RTL_ALT": _Param(cfg.rtl_alt_m * 100.0),  # cm
            "SIM_RATE_HZ": _Param(cfg.rate_hz),
            "SIM_SPEEDUP": _Param(self.speedup),
            "SYSID_THISMAV": _Param(float(SYSTEM_ID)),
            "WPNAV_ACCEL": _Param(0.0, writable=True, ground_only=True),  # cm/s^2, set from the flight
            "WPNAV_RADIUS": _Param(cfg.accept_radius_m * 100.0, writable=True, ground_only=True),  # cm
            "WPNAV_SPEED": _Param(cfg.default_speed_mps * 100.0, writable=True, ground_only=True),  # cm/s
            "WPNAV_SPEED_DN": _Param(cfg.descent_speed_mps * 100.0),  # cm/s
            "WPNAV_SPEED_UP": _Param(cfg.climb_speed_mps * 100.0),  # cm/s
        }

    def _set_flight(self, mission: Mission | None, original: bool) -> bool:
        """Replay `mission` as the flight to fly; False (and said) when it cannot be flown."""
        if mission is None:
            return False
        try:
            r = self.settings.replay(mission, with_plan=original)
        except PlannerError as exc:
            self._say(f"mission not flyable: {exc}", mavlink.MAV_SEVERITY_ERROR)
            return False
        self._replay, self._telemetry, self._original = r, Telemetry.from_replay(r), original
        if "WPNAV_ACCEL" in self.params:
            self.params["WPNAV_ACCEL"].value = r.flight.config.accel_mps2 * 100.0
        self._reached = self._shown = 0
        return True

    def _start_flight(self, t_sim: float) -> None:
        self._flight_t0 = t_sim
        self._flight_unix_ns = time.time_ns()
        self._ended_wall = None
        self._reached = self._shown = 0
        self.report.flights += 1
        self._say(f"mission started: {self._replay.n_steps * self._replay.flight.dt_s:.0f} s of flight")

    def _on_mission(self, mission: Mission | None) -> None:
        """An upload (or clear) was accepted by the MissionServer."""
        if mission is None:
            return
        was_flying = self.flying
        energy = self._energy_now()
        if not self._set_flight(mission, original=False):
            if not was_flying:
                self._replay = self._telemetry = None
            return
        if was_flying:
            self._energy_before_j = energy
            self._start_flight(self.sim_time(self._clock()))
        else:
            self._flight_t0 = None
            self._say(f"new mission of {len(mission.items)} items ready")

    # -- the vehicle's clock ------------------------------------------------------------------

    def _step_index(self, t_sim: float) -> int:
        """The step of the flight shown at sim time t_sim (0 before the start, the last after the end)."""
        r = self._replay
        if r is None or self._flight_t0 is None:
            return 0
        k = int(math.floor((t_sim - self._flight_t0) / r.flight.dt_s + 1e-9))
        return min(max(k, 0), r.n_steps - 1)

    def _boot_ms(self, t_sim: float, k: int) -> int:
        if self.flying:
            ms = int(round((self._flight_t0 + k * self._replay.flight.dt_s) * 1000.0))
        else:
            ms = int(t_sim * 1000.0)
        self._last_boot_ms = max(self._last_boot_ms, ms)
        return self._last_boot_ms

    def _energy_now(self) -> float:
        if self._telemetry is None or self._flight_t0 is None:
            return self._energy_before_j
        return self._energy_before_j + float(self._telemetry.energy_j[min(self._shown, self._telemetry.n_steps - 1)])

    def _advance(self, now: float, t_sim: float) -> None:
        """Move the flight on to sim time t_sim: items reached, current item, landing."""
        if not self.flying:
            return
        r, tel = self._replay, self._telemetry
        raw = (t_sim - self._flight_t0) / r.flight.dt_s
        k = self._step_index(t_sim)
        self._shown = max(self._shown, k + 1)
        while self._reached < len(tel.reached) and tel.reached[self._reached][1] <= k:
            self.server.mav.mission_item_reached_send(tel.reached[self._reached][0])
            self._reached += 1
        self.server.set_current(int(tel.item_seq[k]))
        if raw >= r.n_steps - 1:
            self._ended_wall = now
            self.armed = False
            self._say("mission complete: landed and disarmed")

    # -- input --------------------------------------------------------------------------------

    def _for_us(self, msg: Any) -> bool:
        return (getattr(msg, "target_system", 0) in (0, SYSTEM_ID)
                and getattr(msg, "target_component", 0) in (0, COMPONENT_ID))

    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if source == (SYSTEM_ID, COMPONENT_ID):
            return  # our own message echoed back
        if source not in self._peers:
            self._peers.add(source)
            self._due["HEARTBEAT"] = now  # show ourselves at once to a new system
        if self.server.handle(msg, now):
            return
        if not self._for_us(msg):
            return
        if kind == "PARAM_REQUEST_LIST":
            for i, name in enumerate(self.params):
                self._send_param(name, i)
        elif kind == "PARAM_REQUEST_READ":
            name = _param_id(msg.param_id)
            names = list(self.params)
            if msg.param_index >= 0:
                name = names[msg.param_index] if msg.param_index < len(names) else None
            if name in self.params:
                self._send_param(name, names.index(name))
        elif kind == "PARAM_SET":
            self._param_set(_param_id(msg.param_id), float(msg.param_value))
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            result = self._command(msg.command, msg.param1, msg.param2, now)
            self.server.mav.command_ack_send(msg.command, result, 0, 0, source[0], source[1])

    def _send_param(self, name: str, index: int) -> None:
        self.server.mav.param_value_send(name.encode(), float(self.params[name].value),
                                         mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index)

    def _param_set(self, name: str, value: float) -> None:
        if name not in self.params:
            self._say(f"PARAM_SET: no parameter {name}", mavlink.MAV_SEVERITY_WARNING)
            return
        p = self.params[name]
        if not p.writable or not math.isfinite(value) or value <= 0:
            self._say(f"{name}: read-only or not positive", mavlink.MAV_SEVERITY_WARNING)
        elif p.ground_only and self.flying:
            self._say(f"{name}: cannot be set in flight", mavlink.MAV_SEVERITY_WARNING)
        elif name == "BATT_CAPACITY":
            p.value = value
            self.battery = dataclasses.replace(self.battery, capacity_mah=value)
        else:
            self._apply_flight_param(name, value)
        self._send_param(name, list(self.params).index(name))

    def _apply_flight_param(self, name: str, value: float) -> None:
        """A vehicle parameter set on the ground: replay the mission with the new value."""
        from sim.arducopter import ArduCopterConfig

        s = self.settings
        if isinstance(s.config, ArduCopterConfig):
            try:
                new = dataclasses.replace(s, config=dataclasses.replace(
                    s.config, params=s.config.params.with_values({name: value})))
            except PlannerError as exc:
                self._say(f"{name}: {exc}", mavlink.MAV_SEVERITY_WARNING)
                return
        elif name == "WPNAV_ACCEL":
            new = dataclasses.replace(s, accel_mps2=value / 100.0)
        else:
            field_name = "default_speed_mps" if name == "WPNAV_SPEED" else "accept_radius_m"
            new = dataclasses.replace(s, config=dataclasses.replace(s.config, **{field_name: value / 100.0}))
        old = s
        self.settings = new
        if self.server.mission is not None and not self._set_flight(self.server.mission, self._original):
            self.settings = old
            return
        if name != "WPNAV_ACCEL" or isinstance(s.config, ArduCopterConfig):  # else read back from the flight
            self.params[name].value = value

    def _command(self, command: int, p1: float, p2: float, now: float) -> int:
        ok, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        ended = self._ended_wall is not None
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p1 == 1:
                if self.flying or self.armed:
                    return ok
                if ended or self._replay is None:
                    return denied
                self.armed = True
                return ok
            if self.flying:
                return denied  # a kinematic replay has no way to stop its motors in the air
            self.armed = False
            return ok
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return ok if int(p1) & mavlink.MAV_MODE_FLAG_AUTO_ENABLED else denied
        if command == mavlink.MAV_CMD_MISSION_START:
            if self.flying:
                return ok
            if not self.armed or ended or self._replay is None:
                return denied
            self._start_flight(self.sim_time(now))
            return ok
        return mavlink.MAV_RESULT_UNSUPPORTED

    # -- output -------------------------------------------------------------------------------

    def _heartbeat(self) -> None:
        base = mavlink.MAV_MODE_AUTO_DISARMED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if self.flying else mavlink.MAV_STATE_STANDBY
        self.server.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, base, 0, status)

    def _send(self, name: str, t_sim: float) -> None:
        mav = self.server.mav
        if name == "HEARTBEAT":
            self._heartbeat()
            return
        if name == "MISSION_CURRENT":
            state = (mavlink.MISSION_STATE_NO_MISSION if self.server.mission is None else
                     mavlink.MISSION_STATE_ACTIVE if self.flying else
                     mavlink.MISSION_STATE_COMPLETE if self._ended_wall is not None else
                     mavlink.MISSION_STATE_NOT_STARTED)
            self.server.send_mission_current(state)
            return
        tel = self._telemetry
        if tel is None:
            return
        k = self._step_index(t_sim) if self._flight_t0 is not None else 0
        power = float(tel.power_w[k, 0]) if self.flying else 0.0
        if name == "SYS_STATUS":
            send_sys_status(mav, self.battery, self._energy_now(), power)
        elif name == "BATTERY_STATUS":
            send_battery_status(mav, self.battery, self._energy_now(), power)
        elif name == "GLOBAL_POSITION_INT":
            tel.send_global_position_int(mav, k, self._boot_ms(t_sim, k))
        elif name == "LOCAL_POSITION_NED":
            tel.send_local_position_ned(mav, k, self._boot_ms(t_sim, k))
        elif name == "ATTITUDE":
            tel.send_attitude(mav, k, self._boot_ms(t_sim, k))
        elif name == "VFR_HUD":
            tel.send_vfr_hud(mav, k, self.flying)
        elif name == "NAMED_VALUE_FLOAT":
            tel.send_power(mav, k, self._boot_ms(t_sim, k), self.flying)

    # -- the loop -----------------------------------------------------------------------------

    def step(self, now: float | None = None, max_messages: int = 200) -> float:
        """Handle waiting messages, move the flight on, send what is due; the wall time until the next send (s)."""
        now = self._clock() if now is None else now
        if self._wall0 is None:
            self._wall0 = now
            self._due = {name: now for name in RATES_HZ}
        for _ in range(max_messages):
            msg = recv_message(self.conn, 0.0)
            if msg is None:
                break
            self.report.messages_handled += 1
            self._handle(msg, now)
        self.server.poll(now)
        t_sim = self.sim_time(now)
        if self.duration_s is not None:  # the last step shown is the one at exactly duration_s
            t_sim = min(t_sim, self.duration_s)
        self._advance(now, t_sim)
        self.server.flying = self.flying
        for name, hz in RATES_HZ.items():
            if now >= self._due[name]:
                self._send(name, t_sim)
                due = self._due[name] + 1.0 / hz
                self._due[name] = due if due > now else now + 1.0 / hz
        self.report.sim_time_s = t_sim
        return max(0.0, min(self._due.values()) - self._clock())

    def finished(self, now: float) -> str | None:
        """Why the stream should stop now ('complete', 'duration'), or None."""
        if self._ended_wall is not None and now - self._ended_wall >= self.linger_s:
            return "complete"
        if self.duration_s is not None and self.sim_time(now) >= self.duration_s:
            return "duration"
        return None

    def run(self, stop: threading.Event | None = None) -> StreamReport:
        """Stream until the flight has ended (and lingered), `duration_s`, `stop` is set or Ctrl-C.

        Writes the MCAP log when asked (see the module docstring). A KeyboardInterrupt ends the
        stream with status 'interrupted' and is raised again after the log is written.
        """
        stop = stop or threading.Event()
        interrupted = False
        try:
            while True:
                try:
                    wait = self.step()
                except (KeyboardInterrupt, SystemExit):
                    raise
                except (OSError, LinkError):
                    raise
                except Exception:  # one bad message must not bring the vehicle down
                    self.report.step_errors += 1
                    wait = 0.005
                now = self._clock()
                reason = self.finished(now)
                if reason is not None:
                    self.report.status = reason
                    break
                if stop.is_set():
                    self.report.status = "stopped"
                    break
                self.conn.select(min(wait, 0.01))
        except KeyboardInterrupt:
            self.report.status = "interrupted"
            interrupted = True
        self.report.uploads_accepted = self.server.uploads_accepted
        self.report.steps_shown = self._shown
        if self.mcap is not None:
            self.report.log = self.write_log()
        if interrupted:
            raise KeyboardInterrupt
        return self.report

    def write_log(self) -> dict | None:
        """The flight flown so far as `sim replay`'s MCAP log (see the module docstring); its results, or None."""
        from sim.log import Attachment, write_log

        r = self._replay
        if r is None or self._flight_t0 is None or self._shown == 0:
            if self._progress is not None:
                self._progress("no flight was flown: no log written")
            return None
        status = "complete"
        if self._shown < r.n_steps:
            r, status = truncate_replay(r, self._shown), "stopped"  # the stream ended before the mission
        mission_bytes, mission_name, plan_bytes, plan_name = self._attachments
        if self._original and mission_bytes is not None:
            media = "application/json" if mission_name.lower().endswith(".plan") else "text/plain"
            mission_att = Attachment(mission_name, media, mission_bytes)
        else:
            mission_att = Attachment("uploaded.waypoints", "text/plain", format_waypoints(r.mission).encode())
        plan_att = (Attachment(plan_name, "application/json", plan_bytes)
                    if self._original and plan_bytes is not None else None)
        results = write_log(r, self.mcap, self._flight_unix_ns, mission_att, plan_att, status=status,
                            scenario=self._scenario_attachment)
        results["mcap"] = str(self.mcap)
        return results

    def start(self) -> "StreamVehicle":
        """Run on a daemon thread until stop() or the stream ends by itself."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, args=(self._stop,), name="sim-stream", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def join(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` s for a thread started by start() to end; whether it has."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def __enter__(self) -> "StreamVehicle":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _param_id(raw: Any) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00").strip()


def truncate_replay(r: Replay, n: int) -> Replay:
    """The replay `r` cut to its first `n` steps (the flight as far as it was streamed)."""
    from sim.replay import summarise

    f = r.flight
    cut = {name: getattr(f, name)[:n] for name in ("position_m", "velocity_mps", "acceleration_mps2",
                                                   "commanded_speed_mps", "item_seq", "phase", "mission_time_s")}
    flight = dataclasses.replace(f, **cut)
    p = r.power
    power = type(p)(p.total_w[:n], p.blade_w[:n], p.induced_w[:n], p.parasite_w[:n], p.kappa[:n])
    out = dataclasses.replace(r, flight=flight, power=power, climb_w=r.climb_w[:n], total_w=r.total_w[:n],
                              snr_db=r.snr_db[:n], rate_bps=r.rate_bps[:n], scheduled=r.scheduled[:n],
                              best=r.best[:n], results={})
    out.results = summarise(out)
    return out


def bind_towards(conn: Any) -> None:
    """Bind a `udpout:` socket to the local address that reaches its destination (loopback for 127.0.0.1).

    Unbound, the kernel would bind it to every interface (0.0.0.0) at the first send.
    """
    if not isinstance(conn, mavutil.mavudp) or conn.udp_server or conn.broadcast:
        return
    try:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.connect(conn.destination_addr)  # no packet is sent: it only picks the route
            local = probe.getsockname()[0]
        finally:
            probe.close()
        conn.port.bind((local, 0))
    except OSError as exc:
        raise LinkError(f"connection {conn.address}: cannot bind towards {conn.destination_addr} "
                        f"({exc.strerror or exc})") from None
