"""Free-space line-of-sight air-to-ground link (paper, Sec. III).

SNR of user k at UAV horizontal position q: gamma = gamma0 / (H^2 + |q - g_k|^2), linear.
Spectral efficiency log2(1 + gamma) in bit/s/Hz; times the bandwidth B for bit/s.
"""

from __future__ import annotations

import numpy as np

from planner.params import Scenario


def snr(scenario: Scenario, positions: np.ndarray, users: np.ndarray | None = None,
        altitude_m: float | None = None) -> np.ndarray:
    """Linear SNR of every user at each position: shape (..., K) for positions (..., 2) in m."""
    g = scenario.users if users is None else np.asarray(users, dtype=float)
    h = scenario.altitude_m if altitude_m is None else altitude_m
    q = np.asarray(positions, dtype=float)
    d2 = h ** 2 + np.sum((q[..., None, :] - g) ** 2, axis=-1)
    return scenario.channel.reference_snr / d2


def spectral_efficiency(scenario: Scenario, positions: np.ndarray, **kw) -> np.ndarray:
    """log2(1 + SNR) of every user at each position, bit/s/Hz, shape (..., K)."""
    return np.log2(1.0 + snr(scenario, positions, **kw))


def user_bits(scenario: Scenario, positions: np.ndarray, schedule: np.ndarray) -> np.ndarray:
    """Bits delivered to each user over the slots (schedule: user index per slot, or -1).

    Slot n communicates from q[n], n = 0..N-1 (q[N] = q[0] is the same point).
    """
    q = np.asarray(positions, dtype=float)[: len(schedule)]
    se = spectral_efficiency(scenario, q)
    sched = np.asarray(schedule, dtype=int)
    k = se.shape[-1]
    served = sched[:, None] == np.arange(k)[None, :]
    return scenario.channel.bandwidth_hz * scenario.slot_s * np.sum(se * served, axis=0)
