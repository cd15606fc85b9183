"""Trajectory smoothness, the paper's qualitative claim made countable."""

from __future__ import annotations

import numpy as np

#: Below this speed a slot counts as hovering and its direction is not a turn (m/s).
TURN_MIN_SPEED_MPS = 0.5


def smoothness(positions_m: np.ndarray, dt: float) -> dict[str, float]:
    """Mean and peak |a| (m/s^2) in flight, the start and the final stop, and the turns sharper than 90 degrees.

    In flight is slots 0 .. N-2. The last slot's acceleration is the stop at the end of the
    mission (q[N+1] = q[N]: the speed of the last slot, gone in one slot), and the start from
    the hover (q[-1] = q[0]: v[0] / dt) is its mirror; the energy pays for both, but neither is
    a manoeuvre: they are reported on their own, as `start_mps2` and `final_stop_mps2`, not in
    the mean or the peak, where they would stand for the whole trajectory's smoothness.
    A turn is counted between consecutive slots both faster than TURN_MIN_SPEED_MPS whose
    velocity directions differ by more than 90 degrees (v[n] . v[n+1] < 0).
    """
    from planner.power import slot_kinematics

    v, a = slot_kinematics(positions_m, dt)
    speed = np.linalg.norm(v, axis=1)
    moving = (speed[:-1] > TURN_MIN_SPEED_MPS) & (speed[1:] > TURN_MIN_SPEED_MPS)
    sharp = np.sum(v[:-1] * v[1:], axis=1) < 0
    acc = np.linalg.norm(a, axis=1)
    return {"mean_accel_mps2": float(np.mean(acc[:-1])), "max_accel_mps2": float(np.max(acc[:-1])),
            "start_mps2": float(speed[0] / dt), "final_stop_mps2": float(acc[-1]),
            "sharp_turns": int(np.sum(moving & sharp))}
