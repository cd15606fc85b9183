"""Jerk-limited leg profiles: closed forms, limits, and ArduCopter's measured behaviour."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim.scurve import Limits, change_speed, plan_leg, shape

#: ArduCopter's defaults: WPNAV_SPEED 10 m/s, WPNAV_ACCEL 2.5 m/s^2, WPNAV_JERK 1 m/s^3 and jerk
#: pulses of 2 ATC_INPUT_TC = 0.3 s.
DEFAULT = Limits(10.0, 2.5, 1.0, 0.3)


def sample(leg, n=4000):
    t = np.linspace(0.0, leg.duration_s, n)
    s, v, a = (np.array(x) for x in zip(*(leg.profile.at(ti) for ti in t)))
    return t, s, v, a


def test_a_short_leg_flies_at_the_speed_half_its_length_allows():
    """9 m legs at ArduCopter's defaults: 2.56 m/s, as SITL flies a chain of them (2.56 m/s measured)."""
    leg = plan_leg(9.0, DEFAULT)
    assert leg.cruise == pytest.approx(2.56, abs=0.01)
    assert leg.cruise < DEFAULT.speed
    long = plan_leg(300.0, DEFAULT)
    assert long.cruise == pytest.approx(10.0)
    # The speed-up from rest to 10 m/s takes 6.8 s and 34 m (A = 2.5, jerk ramps of 0.3 + 2.5 s).
    assert long.accel_end_s == pytest.approx(6.8, abs=1e-9)
    assert long.profile.at(long.accel_end_s)[0] == pytest.approx(34.0, abs=1e-6)
    assert long.duration_s == pytest.approx(6.8 + (300 - 68) / 10 + 6.8, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(length=st.floats(0.05, 800.0), speed=st.floats(0.5, 20.0), accel=st.floats(0.5, 5.0),
       jerk=st.floats(1.0, 20.0), tc=st.floats(0.1, 0.4))
def test_a_leg_ends_at_rest_at_its_length_within_its_limits(length, speed, accel, jerk, tc):
    tj = 2.0 * tc  # ArduCopter's jerk pulse: twice the attitude input time constant
    lim = Limits(speed, accel, jerk, tj)
    leg = plan_leg(length, lim)
    s_end, v_end, a_end = leg.profile.at(leg.duration_s)
    assert s_end == pytest.approx(length, abs=1e-6 * max(1.0, length))
    assert abs(v_end) < 1e-6 and abs(a_end) < 1e-6
    t, s, v, a = sample(leg, 3000)
    assert np.all(v <= speed * (1 + 1e-9) + 1e-9) and np.all(v >= -1e-9)
    assert np.all(np.abs(a) <= accel * (1 + 1e-6) + 1e-9)
    dt = np.diff(t)
    jerk_num = np.diff(a) / dt
    assert np.max(np.abs(jerk_num)) <= jerk * 1.02 + 1e-6
    assert np.all(np.diff(s) >= -1e-9)  # never backwards
    # Position, speed and acceleration are one motion: the derivatives agree (h = 1e-5 s).
    h = 1e-5
    for tau in np.linspace(h, leg.duration_s - h, 200):
        (s0, v0, a0), (s1, v1, _), (sm, vm, _) = (leg.profile.at(x) for x in (tau, tau + h, tau - h))
        assert (s1 - sm) / (2 * h) == pytest.approx(v0, abs=1e-4 * max(1.0, speed))
        assert (v1 - vm) / (2 * h) == pytest.approx(a0, abs=1e-3 * max(1.0, accel))


def test_a_small_speed_change_uses_shorter_jerk_pulses():
    """A change too small for the full pulses is made faster with shorter ones at the same snap."""
    tiny = shape(0.01, 2.5, 1.0, 0.3)
    assert tiny.tj < 0.3 and tiny.t2 == 0 and tiny.t4 == 0
    assert tiny.peak_accel * (2 * tiny.tj) == pytest.approx(0.01)  # dv = A * 2 tj with pure pulses
    big = shape(8.0, 2.5, 1.0, 0.3)
    assert big.peak_accel == pytest.approx(2.5) and big.t4 > 0


def test_a_speed_change_replans_a_leg_not_started_and_reshapes_one_cruising():
    leg = plan_leg(300.0, DEFAULT)
    fresh = change_speed(leg, 0.0, 5.0)
    assert fresh.cruise == pytest.approx(5.0) and fresh.duration_s == pytest.approx(plan_leg(300.0, Limits(5, 2.5, 1, 0.3)).duration_s)
    slower = change_speed(leg, 10.0, 5.0)  # cruising at 10 m/s after 10 s
    assert slower.cruise == pytest.approx(5.0)
    for tau in (0.0, 5.0, 10.0):  # what was flown is unchanged
        assert slower.profile.at(tau) == pytest.approx(leg.profile.at(tau))
    end = slower.profile.at(slower.duration_s)
    assert end[0] == pytest.approx(300.0, abs=1e-6) and abs(end[1]) < 1e-6
    assert slower.duration_s > leg.duration_s
    braking = change_speed(leg, leg.decel_start_s + 1.0, 5.0)  # already slowing down: nothing changes
    assert braking.profile is leg.profile


def test_a_speed_change_in_the_constant_acceleration_ends_the_speed_up_at_the_new_speed():
    leg = plan_leg(300.0, DEFAULT)
    early = change_speed(leg, 3.0, 7.5)  # t = 3 s: accelerating at 2.5 m/s^2
    assert early.cruise == pytest.approx(7.5)
    assert early.profile.at(3.0) == pytest.approx(leg.profile.at(3.0))
    assert early.profile.at(early.duration_s)[0] == pytest.approx(300.0, abs=1e-6)
