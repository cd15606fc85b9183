"""What a replayed flight looks like to a ground station: the MAVLink telemetry of each step.

Units: metres, seconds, m/s, watts, joules, radians inside; on the wire what each MAVLink field
declares (1e-7 degrees, mm, cm/s, centidegrees, mV, cA, mAh, hJ). Positions come from
mavlink_bridge.geodesy.local_to_geodetic, exactly as `sim replay` logs them.

Everything is computed once per flight, vectorised over its steps (Telemetry.from_replay);
sending a message is then an index into arrays (`send_*(mav, k, time_boot_ms)`).

- Attitude from the thrust direction. The rotors' thrust balances the weight and produces
  the horizontal force the model gives (planner.power.thrust_to_weight): horizontal thrust
  H = m a_h + (1/2) rho S_FP |v_h| v_h, vertical thrust W. Yaw follows the horizontal velocity
  (held while slower than 0.1 m/s; east before the vehicle first moves, as the MCAP pose);
  with F and R the components of H forward and to the right of the heading,
  pitch = atan2(-F, W) (nose down to accelerate) and roll = atan2(R, hypot(F, W)): the body's
  up axis is then along (H, W). Angular rates are finite differences over the steps.
- Battery: a constant-voltage pack (Battery: 22.2 V, 10 Ah by default; no discharge curve).
  Energy consumed is the replay's own integral (left rectangle rule, sim.replay), so
  BATTERY_STATUS.energy_consumed at step k is sum_{j<k} P_j dt; current = P / V.
- Power and links as NAMED_VALUE_FLOAT: P_total, P_blade, P_induced, P_parasite, P_climb (W) and
  SNR_u0, SNR_u1, ... (dB, one per ground user).
- Throttle (VFR_HUD) is 50 % times the thrust-to-weight ratio kappa (50 % in hover), capped at 100.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink import mavutil

from mavlink_bridge.geodesy import local_to_geodetic
from planner.params import Airframe
from planner.power import horizontal_thrust_n
from sim.replay import Replay

mavlink = mavutil.mavlink

#: Below this horizontal speed (m/s) the heading is held, not taken from the velocity.
HEADING_MIN_SPEED_MPS = 0.1
_INT16 = 32767
_UINT16_MAX = 65535
POWER_NAMES = ("P_total", "P_blade", "P_induced", "P_parasite", "P_climb")


@dataclass(frozen=True)
class Battery:
    """The pack BATTERY_STATUS and SYS_STATUS report: nominal voltage (V), capacity (mAh)."""

    voltage_v: float = 22.2
    capacity_mah: float = 10000.0

    @property
    def capacity_j(self) -> float:
        """Stored energy, J (mAh * 3.6 C/mAh * V)."""
        return self.capacity_mah * 3.6 * self.voltage_v


def snr_names(n_users: int) -> tuple[str, ...]:
    """The NAMED_VALUE_FLOAT names of the users' SNR (at most 10 characters each)."""
    return tuple(f"SNR_u{k}" for k in range(n_users))


def heading_rad(velocity_mps: np.ndarray) -> np.ndarray:
    """Compass heading (rad, from north, clockwise, -pi..pi) along the horizontal velocity (n, >= 2) ENU.

    Held while the vehicle is slower than HEADING_MIN_SPEED_MPS; east (pi/2) before it first moves.
    """
    v = np.asarray(velocity_mps, dtype=float)
    moving = np.hypot(v[:, 0], v[:, 1]) > HEADING_MIN_SPEED_MPS
    last = np.maximum.accumulate(np.where(moving, np.arange(len(v)), 0))
    psi = np.arctan2(v[:, 0], v[:, 1])  # atan2(east, north)
    return np.where(moving[last], psi[last], 0.5 * math.pi)


def thrust_attitude(airframe: Airframe, velocity_mps: np.ndarray, acceleration_mps2: np.ndarray,
                    heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) that point the thrust along (m a_h + c |v_h| v_h, W); see the module docstring.

    velocity_mps, acceleration_mps2: (n, >= 2) ENU, m/s and m/s^2 (only east and north are used).
    heading: (n,) compass heading, rad. The horizontal thrust is planner.power's.
    """
    h = horizontal_thrust_n(airframe, np.asarray(velocity_mps, dtype=float)[:, :2],
                            np.asarray(acceleration_mps2, dtype=float)[:, :2])  # east, north, N
    sin, cos = np.sin(heading), np.cos(heading)
    forward = h[:, 0] * sin + h[:, 1] * cos
    right = h[:, 0] * cos - h[:, 1] * sin
    return np.arctan2(right, np.hypot(forward, airframe.weight_n)), np.arctan2(-forward, airframe.weight_n)


def _rates(angle: np.ndarray, dt: float) -> np.ndarray:
    if len(angle) < 2:
        return np.zeros_like(angle)
    return np.gradient(np.unwrap(angle), dt)


@dataclass(frozen=True)
class Telemetry:
    """Per-step telemetry of one flight (arrays over its n steps), ready to encode.

    lat_e7, lon_e7: int 1e-7 degrees; alt_amsl_m, rel_alt_m: m; vel_ned_mps: (n, 3) north, east,
    down; roll, pitch, yaw (rad) and their rates (rad/s); groundspeed_mps, climb_mps;
    power_w: (n, 5) in POWER_NAMES order; snr_db: (n, K); energy_j: (n,) consumed before the
    step; throttle_pct; item_seq; reached: (seq, step) of each mission item the vehicle flies,
    in seq order, the step at which it counts as reached.
    """

    dt_s: float
    lat_e7: np.ndarray
    lon_e7: np.ndarray
    alt_amsl_m: np.ndarray
    rel_alt_m: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    rates: np.ndarray  # (n, 3) roll, pitch, yaw rates
    groundspeed_mps: np.ndarray
    climb_mps: np.ndarray
    power_w: np.ndarray
    snr_db: np.ndarray
    energy_j: np.ndarray
    throttle_pct: np.ndarray
    item_seq: np.ndarray
    reached: tuple[tuple[int, int], ...]

    @property
    def n_steps(self) -> int:
        return len(self.item_seq)

    @classmethod
    def from_replay(cls, r: Replay) -> "Telemetry":
        """The telemetry of every step of the replay `r`."""
        f, af = r.flight, r.scenario.airframe
        dt = f.dt_s
        pos, vel, acc = f.position_m, f.velocity_mps, f.acceleration_mps2
        lat, lon = local_to_geodetic(pos[:, 0], pos[:, 1], r.mission.home)
        yaw = heading_rad(vel)
        roll, pitch = thrust_attitude(af, vel, acc, yaw)
        p = r.power
        power = np.column_stack([r.total_w, p.blade_w, p.induced_w, p.parasite_w, r.climb_w])
        energy = np.concatenate([[0.0], np.cumsum(r.total_w[:-1]) * dt])
        return cls(dt, np.round(np.asarray(lat) * 1e7).astype(np.int64), np.round(np.asarray(lon) * 1e7).astype(np.int64),
                   r.mission.home.alt_m + pos[:, 2], pos[:, 2].copy(),
                   np.column_stack([pos[:, 1], pos[:, 0], -pos[:, 2]]),
                   np.column_stack([vel[:, 1], vel[:, 0], -vel[:, 2]]), roll, pitch, yaw,
                   np.column_stack([_rates(roll, dt), _rates(pitch, dt), _rates(yaw, dt)]),
                   np.hypot(vel[:, 0], vel[:, 1]), vel[:, 2].copy(), power, r.snr_db.copy(), energy,
                   np.minimum(50.0 * p.kappa, 100.0), f.item_seq.copy(), _reached(r))

    # -- encoding: k is the step shown, time_boot_ms the vehicle's clock for it ----------------

    def send_global_position_int(self, mav, k: int, time_boot_ms: int) -> None:
        v = _cm_s(self.vel_ned_mps[k])
        hdg = int(round(math.degrees(self.yaw[k]) * 100.0)) % 36000
        mav.global_position_int_send(time_boot_ms, int(self.lat_e7[k]), int(self.lon_e7[k]),
                                     int(round(self.alt_amsl_m[k] * 1000.0)), int(round(self.rel_alt_m[k] * 1000.0)),
                                     *v, hdg)

    def send_local_position_ned(self, mav, k: int, time_boot_ms: int) -> None:
        mav.local_position_ned_send(time_boot_ms, *map(float, self.pos_ned_m[k]), *map(float, self.vel_ned_mps[k]))

    def send_attitude(self, mav, k: int, time_boot_ms: int) -> None:
        mav.attitude_send(time_boot_ms, float(self.roll[k]), float(self.pitch[k]), float(self.yaw[k]),
                          *map(float, self.rates[k]))

    def send_vfr_hud(self, mav, k: int, flying: bool) -> None:
        heading = int(round(math.degrees(self.yaw[k]))) % 360
        throttle = int(round(self.throttle_pct[k])) if flying else 0
        mav.vfr_hud_send(float(self.groundspeed_mps[k]), float(self.groundspeed_mps[k]), heading, throttle,
                         float(self.alt_amsl_m[k]), float(self.climb_mps[k]))

    def send_power(self, mav, k: int, time_boot_ms: int, flying: bool) -> None:
        """NAMED_VALUE_FLOAT for each power component (0 W with the motors stopped) and each user's SNR."""
        for name, value in zip(POWER_NAMES, self.power_w[k]):
            mav.named_value_float_send(time_boot_ms, name.encode(), float(value) if flying else 0.0)
        for name, value in zip(snr_names(self.snr_db.shape[1]), self.snr_db[k]):
            mav.named_value_float_send(time_boot_ms, name.encode(), float(value))


def _cm_s(v: np.ndarray) -> list[int]:
    return [int(min(max(round(c * 100.0), -_INT16), _INT16)) for c in v]


def _reached(r: Replay) -> tuple[tuple[int, int], ...]:
    """(seq, step) of every mission item as the vehicle reaches it, in step order.

    A NAV_WAYPOINT counts at the flight's own reaching time (the middle of a cut corner); any
    other item the vehicle flies (take-off, return, land) when the vehicle moves on from it,
    and the last one at the end of the flight.
    """
    f = r.flight
    events = {int(s): int(math.floor(t / f.dt_s + 1e-9)) for s, t in zip(f.waypoint_seq, f.waypoint_reached_s)}
    seq = f.item_seq
    change = np.flatnonzero(np.diff(seq)) + 1
    for k in change:
        events.setdefault(int(seq[k - 1]), int(k))
    if len(seq):
        events.setdefault(int(seq[-1]), len(seq) - 1)
    # Items are flown in seq order: a take-off ends on the step its first waypoint is reached.
    ordered = sorted(events.items())
    steps = np.maximum.accumulate([k for _, k in ordered]) if ordered else []
    return tuple((s, int(k)) for (s, _), k in zip(ordered, steps))


def battery_fields(battery: Battery, energy_j: float, power_w: float) -> tuple[int, int, int, int, int]:
    """(voltage mV, current cA, consumed mAh, consumed hJ, remaining %) after `energy_j` J at `power_w` W."""
    current_a = power_w / battery.voltage_v
    remaining = 100.0 * (1.0 - energy_j / battery.capacity_j)
    return (int(round(battery.voltage_v * 1000.0)), int(min(round(current_a * 100.0), _INT16)),
            int(round(energy_j / battery.voltage_v / 3.6)), int(round(energy_j / 100.0)),
            int(min(max(round(remaining), 0), 100)))


def send_battery_status(mav, battery: Battery, energy_j: float, power_w: float) -> None:
    """BATTERY_STATUS of the pack: total voltage in cell 0 (cells unknown), the rest UINT16_MAX."""
    mv, ca, mah, hj, pct = battery_fields(battery, energy_j, power_w)
    mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                            [mv] + [_UINT16_MAX] * 9, ca, mah, hj, pct)


#: SYS_STATUS sensors: what the kinematic vehicle "has" (all present, enabled and healthy).
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)


def send_sys_status(mav, battery: Battery, energy_j: float, power_w: float) -> None:
    mv, ca, _, _, pct = battery_fields(battery, energy_j, power_w)
    mav.sys_status_send(SENSORS, SENSORS, SENSORS, 0, mv, ca, pct, 0, 0, 0, 0, 0, 0)
