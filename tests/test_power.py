import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.optimize import minimize_scalar

from planner.params import Airframe
from planner.power import induced_factor, level_flight_power, propulsion_power, thrust_to_weight

AF20 = Airframe()  # Zeng 2019 Table I, W = 20 N
AF50 = Airframe(weight_n=50.0)
vec = st.tuples(st.floats(-60, 60), st.floats(-60, 60)).map(np.array)


def test_derived_zeng_table_values():
    assert AF20.blade_power_w == pytest.approx(79.86, abs=0.01)
    assert AF20.induced_power_w == pytest.approx(88.63, abs=0.01)
    assert AF20.hover_induced_velocity_mps == pytest.approx(4.03, abs=0.005)
    assert AF20.tip_speed_mps == pytest.approx(120.0)
    assert AF20.flat_plate_area_m2 == pytest.approx(0.6 * 0.05 * 0.503)


def test_derived_values_follow_weight():
    assert AF50.induced_power_w == pytest.approx(AF20.induced_power_w * (50 / 20) ** 1.5)
    assert AF50.hover_induced_velocity_mps == pytest.approx(AF20.hover_induced_velocity_mps * np.sqrt(50 / 20))
    assert AF50.mass_kg == pytest.approx(50 / 9.80665)
    assert AF50.blade_power_w == pytest.approx(AF20.blade_power_w)


@pytest.mark.parametrize("model", ["gpecm", "gpecm_bound", "zeng"])
def test_hover_power_is_profile_plus_induced(model):
    p = propulsion_power(AF50, np.zeros((1, 2)), np.zeros((1, 2)), model)
    assert p.total_w[0] == pytest.approx(AF50.blade_power_w + AF50.induced_power_w, rel=1e-12)
    assert p.kappa[0] == 1.0


def test_zeng_max_endurance_and_max_range_speeds():
    endurance = minimize_scalar(lambda v: level_flight_power(AF20, v), bounds=(0.1, 60), method="bounded").x
    rng = minimize_scalar(lambda v: level_flight_power(AF20, v) / v, bounds=(1, 60), method="bounded").x
    assert endurance == pytest.approx(10.2, abs=0.15)
    assert rng == pytest.approx(18.3, abs=0.15)


@given(vec, vec)
def test_components_sum_to_total(v, a):
    p = propulsion_power(AF50, v[None], a[None])
    assert p.total_w[0] == pytest.approx(p.blade_w[0] + p.induced_w[0] + p.parasite_w[0], rel=1e-12)


@given(vec, vec)
def test_surrogate_power_bounds_true_power(v, a):
    exact = propulsion_power(AF50, v[None], a[None], "gpecm").total_w[0]
    bound = propulsion_power(AF50, v[None], a[None], "gpecm_bound").total_w[0]
    assert bound >= exact * (1 - 1e-12)


@given(vec)
def test_kappa_without_acceleration_is_drag_only(v):
    rho, s, w = AF50.air_density_kgpm3, AF50.flat_plate_area_m2, AF50.weight_n
    expected = np.sqrt(1 + (rho * s * np.sum(v ** 2) / (2 * w)) ** 2)
    assert thrust_to_weight(AF50, v[None], np.zeros((1, 2)))[0] == pytest.approx(expected, rel=1e-12)


@given(vec, vec)
def test_kappa_matches_paper_formula_with_m_squared(v, a):
    m, rho, s, w = AF50.mass_kg, AF50.air_density_kgpm3, AF50.flat_plate_area_m2, AF50.weight_n
    sp = np.linalg.norm(v)
    num = 4 * m ** 2 * a @ a + rho ** 2 * s ** 2 * sp ** 4 + 4 * m * rho * s * (a @ v) * sp
    assert thrust_to_weight(AF50, v[None], a[None])[0] == pytest.approx(np.sqrt(1 + num / (4 * w ** 2)), rel=1e-9)


def test_induced_factor_is_stable_at_speed():
    # The difference form sqrt(sqrt(k^2+b^2) - b) loses every digit here; the rewritten one does not.
    kappa, speed, v0 = np.array([1.0]), np.array([1e4]), 4.0
    b = speed ** 2 / (2 * v0 ** 2)
    exact = kappa * np.sqrt(kappa ** 2 / (np.sqrt(kappa ** 2 + b ** 2) + b))
    assert induced_factor(kappa, speed, v0)[0] == pytest.approx(exact[0], rel=1e-12)
    assert induced_factor(kappa, speed, v0)[0] > 0


def test_turning_costs_more_than_straight_flight():
    v = np.array([[20.0, 0.0]])
    straight = propulsion_power(AF50, v, np.zeros((1, 2))).total_w[0]
    turning = propulsion_power(AF50, v, np.array([[0.0, 5.0]])).total_w[0]
    assert turning > straight
