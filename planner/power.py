"""Rotary-wing propulsion power: Zeng 2019 PECM and the generalised PECM (GPECM).

Every function is vectorised over slots: velocities and accelerations are arrays of shape
(..., 2) in m/s and m/s^2; powers are in W.

    P(a, v) = P0 (1 + 3|v|^2/U_tip^2)                                     blade profile
            + Pi kappa sqrt( sqrt(kappa^2 + |v|^4/(4 v0^4)) - |v|^2/(2 v0^2) ) induced
            + 1/2 d0 rho s A |v|^3                                        parasite

(paper eq. (5)). kappa, the thrust-to-weight ratio, is 1 in Zeng's PECM; in the GPECM it
follows from the force balance (paper eq. (4)) and in the SCA it is replaced by its upper
bound with a.v at its largest, |a||v|.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.params import Airframe

#: Thrust-to-weight models: exact GPECM, the GPECM upper bound of the SCA, Zeng's kappa = 1.
KAPPA_MODELS = ("gpecm", "gpecm_bound", "zeng")


@dataclass(frozen=True)
class PowerBreakdown:
    """Propulsion power per slot and its parts, W; kappa dimensionless."""

    total_w: np.ndarray
    blade_w: np.ndarray
    induced_w: np.ndarray
    parasite_w: np.ndarray
    kappa: np.ndarray


def horizontal_thrust_n(airframe: Airframe, velocity: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """Horizontal rotor thrust m a + (1/2) rho S_FP |v| v (paper, Sec. II force balance), N, shape (..., 2).

    It accelerates the airframe and cancels the fuselage drag; the vertical thrust is W.
    """
    v = np.asarray(velocity, dtype=float)
    a = np.asarray(acceleration, dtype=float)
    drag = 0.5 * airframe.air_density_kgpm3 * airframe.flat_plate_area_m2
    return airframe.mass_kg * a + drag * np.linalg.norm(v, axis=-1)[..., None] * v


def thrust_to_weight(airframe: Airframe, velocity: np.ndarray, acceleration: np.ndarray,
                     model: str = "gpecm") -> np.ndarray:
    """kappa(a, v), paper eq. (4) with the m^2 erratum fixed.

    The paper prints 4 m |a|^2 in the numerator; its own force balance (horizontal thrust
    m a + (1/2) rho S_FP |v| v, vertical thrust W) gives 4 m^2 |a|^2, which is also the only
    dimensionally consistent form. We compute kappa as |(m a + 1/2 rho S_FP |v| v, W)| / W, which
    equals eq. (4) with m^2 and cannot go below 1 through rounding.
    """
    v = np.asarray(velocity, dtype=float)
    a = np.asarray(acceleration, dtype=float)
    if model == "zeng":
        return np.ones(np.broadcast_shapes(v.shape, a.shape)[:-1])
    m, w = airframe.mass_kg, airframe.weight_n
    drag = 0.5 * airframe.air_density_kgpm3 * airframe.flat_plate_area_m2
    speed = np.linalg.norm(v, axis=-1)
    if model == "gpecm":
        horizontal = np.linalg.norm(horizontal_thrust_n(airframe, v, a), axis=-1)
    elif model == "gpecm_bound":
        # a.v replaced by |a||v|: the thrust components add in magnitude.
        horizontal = m * np.linalg.norm(a, axis=-1) + drag * speed ** 2
    else:
        raise ValueError(f"model: unknown thrust-to-weight model {model!r} (known: {', '.join(KAPPA_MODELS)})")
    return np.hypot(1.0, horizontal / w)


def induced_factor(kappa: np.ndarray, speed: np.ndarray, v0: float) -> np.ndarray:
    """kappa sqrt(sqrt(kappa^2 + b^2) - b), b = |v|^2 / (2 v0^2), dimensionless.

    Written as kappa^2 / sqrt(sqrt(kappa^2 + b^2) + b): the difference form cancels
    catastrophically at speed, this one does not.
    """
    b = np.asarray(speed, dtype=float) ** 2 / (2.0 * v0 ** 2)
    return kappa ** 2 / np.sqrt(np.hypot(kappa, b) + b)


def propulsion_power(airframe: Airframe, velocity: np.ndarray, acceleration: np.ndarray,
                     model: str = "gpecm") -> PowerBreakdown:
    """Propulsion power per slot and its components, W (paper eq. (5)).

    velocity, acceleration: arrays (..., 2), m/s and m/s^2. model: one of KAPPA_MODELS.
    """
    v = np.asarray(velocity, dtype=float)
    speed = np.linalg.norm(v, axis=-1)
    kappa = thrust_to_weight(airframe, v, acceleration, model)
    blade = airframe.blade_power_w * (1.0 + 3.0 * speed ** 2 / airframe.tip_speed_mps ** 2)
    induced = airframe.induced_power_w * induced_factor(kappa, speed, airframe.hover_induced_velocity_mps)
    parasite = airframe.parasite_coefficient * speed ** 3
    return PowerBreakdown(blade + induced + parasite, blade, induced, parasite, kappa)


def level_flight_power(airframe: Airframe, speed_mps: np.ndarray) -> np.ndarray:
    """Zeng's PECM for steady straight level flight at `speed_mps` (kappa = 1), W."""
    s = np.asarray(speed_mps, dtype=float)
    v = np.stack([s, np.zeros_like(s)], axis=-1)
    return propulsion_power(airframe, v, np.zeros_like(v), "zeng").total_w


def slot_kinematics(positions: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity v[n] and acceleration a[n] of slots n = 0..N-1 from positions q[0..N].

    v[n] = (q[n+1] - q[n]) / dt and a[n] = (q[n+2] + q[n] - 2 q[n+1]) / dt^2 (paper, Sec. III).
    a[N-1] needs q[N+1], which the paper leaves open: the UAV ends its mission at rest, so we
    take q[N+1] = q[N] (v[N] = 0) and a[N-1] = -v[N-1] / dt: the final stop is paid for.
    The start from rest is charged by `charged_kinematics` / `slot_power`.
    """
    q = np.asarray(positions, dtype=float)
    v = np.diff(q, axis=0) / dt
    a = np.diff(np.vstack([v, np.zeros((1, q.shape[1]))]), axis=0) / dt
    return v, a


def charged_kinematics(positions: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration of the N + 1 charged slots n = -1, 0, .., N-1 from q[0..N].

    The mission starts from a hover over q[0] and ends at rest at q[N], so the positions outside
    0..N are the end points: q[-1] = q[0] and q[N+1] = q[N]. Slot -1 is that hover (v[-1] = 0)
    with the acceleration that leaves it, a[-1] = (q[1] - q[0]) / dt^2 = v[0] / dt; slots
    0..N-1 are `slot_kinematics`'. Returns arrays of shape (N + 1, 2), slot -1 first.
    """
    v, a = slot_kinematics(positions, dt)
    v_start = np.zeros((1, v.shape[1]))
    return np.vstack([v_start, v]), np.vstack([v[:1] / dt, a])


def slot_power(airframe: Airframe, positions: np.ndarray, dt: float, model: str = "gpecm") -> PowerBreakdown:
    """Propulsion power of each slot n = 0..N-1 of a trajectory q[0..N], W, start and stop paid for.

    Every slot pays P(v[n], a[n]) (paper eq. (5)), the last one with the final stop
    (q[N+1] = q[N]). The start from rest is paid as well: the hover before the mission
    (slot -1 of `charged_kinematics`, v = 0, a = v[0] / dt) costs P(0, a[-1]), of which the
    hover power P0 + Pi belongs to the take-off that ends there, and the rest, what leaving the
    hover costs beyond hovering, is added to slot 0's induced (and total) power. So
    dt * sum(total_w) = dt * (sum over n = -1..N-1 of P(v[n], a[n]) - (P0 + Pi)): the energy of
    the mission's T from rest to rest. (At v = 0 only the induced term depends on a; under
    Zeng's kappa = 1 the start costs nothing.) kappa is each slot's own.
    """
    v, a = charged_kinematics(positions, dt)
    p = propulsion_power(airframe, v, a, model)
    start = p.induced_w[0] - airframe.induced_power_w  # P(0, a[-1]) - (P0 + Pi): induced only
    induced = p.induced_w[1:].copy()
    induced[0] += start
    total = p.total_w[1:].copy()
    total[0] += start
    return PowerBreakdown(total, p.blade_w[1:], induced, p.parasite_w[1:], p.kappa[1:])
