import json

import numpy as np
import pytest

from planner.baselines import feasible_start, hover_tour
from planner.channel import spectral_efficiency
from planner.optimiser import SolveOptions, optimise, pecm_ht
from planner.plan import load_plan, save_plan
from planner.power import propulsion_power
from planner.reference import CvxpyTrajectoryProblem, schedule_lp_cvxpy
from planner.scheduling import round_schedule, schedule_lp
from planner.trajectory import TrajectoryProblem, rates_at


@pytest.fixture(scope="module")
def small_plan(small):
    return optimise(small, "gpecm")


def test_scheduling_lp_matches_cvxpy(small):
    r = rates_at(small, hover_tour(small))
    a1, r1 = schedule_lp(r)
    a2, r2 = schedule_lp_cvxpy(r)
    assert r1 == pytest.approx(r2, rel=1e-6)
    assert np.all(a1.sum(axis=1) <= 1 + 1e-7)
    assert np.min(np.sum(a1 * r, axis=0)) == pytest.approx(r1, rel=1e-6)


def test_scheduling_lp_returns_exact_zeros_for_unserved_slots(small):
    """An interior-point LP leaves 1e-9 ... 1e-7 where a user is not served; those are zeroed."""
    from planner.scheduling import ALPHA_ZERO

    r = rates_at(small, hover_tour(small))
    for alpha, rate in (schedule_lp(r), schedule_lp_cvxpy(r)):
        assert not np.any((alpha > 0) & (alpha < ALPHA_ZERO))
        assert np.count_nonzero(alpha) < alpha.size / 2  # most (slot, user) pairs are unserved
        assert rate == pytest.approx(np.min(np.sum(alpha * r, axis=0)), rel=1e-12)


def test_rounding_serves_each_slot_its_largest_share():
    alpha = np.array([[0.2, 0.8], [0.6, 0.4], [0.0, 0.0]])
    assert round_schedule(alpha).tolist() == [1, 0, -1]


@pytest.fixture(scope="module")
def small_autopilot(small_accel):
    """The acceleration limit and an autopilot's jerk and corner-acceleration limits."""
    import dataclasses

    from planner.params import validate

    return validate(dataclasses.replace(small_accel, max_jerk_mps3=3.0, max_corner_accel_mps2=2.0))


@pytest.mark.parametrize("model", ["gpecm", "zeng"])
@pytest.mark.parametrize("limits", ["none", "accel", "autopilot"])
def test_native_conic_step_solves_the_cvxpy_reference_problem(small, small_accel, small_autopilot, model, limits):
    sc = {"none": small, "accel": small_accel, "autopilot": small_autopilot}[limits]
    q = feasible_start(sc)
    alpha, rate = schedule_lp(rates_at(sc, q))
    native, ref = TrajectoryProblem(sc, model), CvxpyTrajectoryProblem(sc, model)
    lam = 1.0 / (native.surrogate_power_w(q).sum() / native.ph)
    a, b = native.step(q, alpha, lam, rate), ref.step(q, alpha, lam, rate)
    assert a.objective == pytest.approx(b.objective, abs=1e-5)
    assert a.objective > 0  # the start point is feasible with value 0: the step improves on it
    assert np.max(np.abs(a.positions_m - b.positions_m)) < 0.05  # m


def test_sca_constraints_are_tight_at_the_linearisation_point(small):
    q = feasible_start(small)
    p = TrajectoryProblem(small, "gpecm")
    lp = p.linearisation(q)
    bb = 0.5 * p.r * np.sum(lp.u ** 2, axis=1)
    assert np.allclose(lp.M * (lp.M + 2 * bb), lp.L ** 2)
    # The induced part of the surrogate at its own point is the kappa-bound induced power.
    from planner.power import charged_kinematics
    v, acc = charged_kinematics(q, small.slot_s)  # slots -1..N-1: the start from rest is charged
    ind = propulsion_power(small.airframe, v, acc, "gpecm_bound").induced_w
    assert np.allclose(small.airframe.induced_power_w * lp.S, ind)


def test_ee_never_decreases_across_sca_iterations(small_plan):
    ee = [h["ee_surrogate_bits_per_joule"] for h in small_plan.history if h["phase"] == "ao"]
    assert len(ee) >= 3
    assert all(b >= a * (1 - 1e-6) for a, b in zip(ee, ee[1:]))
    polish = [h["ee_surrogate_bits_per_joule"] for h in small_plan.history if h["phase"] == "polish"]
    assert all(b >= a * (1 - 1e-6) for a, b in zip(polish, polish[1:]))


def check_feasible(plan):
    sc = plan.scenario
    q = plan.positions_m
    steps = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert np.all(steps <= sc.max_speed_mps * sc.slot_s * (1 + 1e-6))
    assert np.array_equal(q[0], sc.start) and np.array_equal(q[-1], sc.start)
    if sc.max_accel_mps2 is not None:
        assert np.all(np.linalg.norm(plan.accelerations_mps2, axis=1) <= sc.max_accel_mps2 * (1 + 1e-5))
        # The start from the hover over q[0] (q[-1] = q[0]) is limited too.
        assert np.linalg.norm(q[1] - q[0]) / sc.slot_s ** 2 <= sc.max_accel_mps2 * (1 + 1e-5)


def test_trajectory_meets_speed_and_return_constraints(small_plan):
    check_feasible(small_plan)
    assert small_plan.converged


def test_acceleration_limit_is_met(small_accel):
    plan = optimise(small_accel, "gpecm")
    check_feasible(plan)
    unlimited = optimise(small_accel.__class__(**{**small_accel.__dict__, "max_accel_mps2": None}), "gpecm")
    assert plan.ee_bits_per_joule <= unlimited.ee_bits_per_joule * (1 + 1e-3)


def test_a_plan_keeps_the_autopilots_jerk_and_corner_acceleration(small_autopilot):
    """Jerk from the hover before the start to rest after the stop; the acceleration across the
    track (linearised at each SCA step) within the corner limit at convergence."""
    plan = optimise(small_autopilot, "gpecm")
    check_feasible(plan)
    sc = small_autopilot
    from planner.power import charged_kinematics

    v, a = charged_kinematics(plan.positions_m, sc.slot_s)
    padded = np.vstack([[0.0, 0.0], a, [0.0, 0.0]])
    jerk = np.linalg.norm(np.diff(padded, axis=0), axis=1) / sc.slot_s
    assert np.max(jerk) <= sc.max_jerk_mps3 * (1 + 1e-5)
    speed = np.linalg.norm(v, axis=1)
    moving = speed > 1.0
    lateral = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(speed, 1e-9)
    assert np.max(lateral[moving][1:-1]) <= sc.max_corner_accel_mps2 * 1.05
    loose = optimise(small_autopilot.__class__(**{**small_autopilot.__dict__, "max_jerk_mps3": None,
                                                  "max_corner_accel_mps2": None}), "gpecm")
    assert plan.ee_bits_per_joule <= loose.ee_bits_per_joule * (1 + 1e-3)  # limits cost EE, never gain it


def test_optimised_beats_the_heuristic_and_its_start(small, small_plan):
    assert small_plan.ee_bits_per_joule > pecm_ht(small).ee_bits_per_joule


def test_reported_ee_equals_recomputation_from_plan_file(small_plan, tmp_path):
    path = tmp_path / "plan.json"
    save_plan(small_plan, path)
    data = json.loads(path.read_text())
    sc = small_plan.scenario
    q, sched = np.array(data["positions_m"]), np.array(data["schedule"])
    assert q.shape == (sc.n_slots + 1, 2) and len(sched) == sc.n_slots
    # Independent recomputation: finite differences over q[-1..N+1] with q[-1] = q[0] and
    # q[N+1] = q[N] (the start from a hover and the final stop), exact GPECM over the charged
    # slots -1..N-1, minus the hover of slot -1, which belongs to the take-off; free-space rates.
    dt = data["dt_s"]
    padded = np.vstack([q[:1], q, q[-1:]])
    v = np.diff(padded, axis=0) / dt  # v[-1] = 0, v[0..N-1], v[N] = 0
    acc = np.diff(v, axis=0) / dt  # a[-1..N-1]
    charged = propulsion_power(sc.airframe, v[:-1], acc, "gpecm").total_w
    assert v[0] @ v[0] == 0 and len(charged) == sc.n_slots + 1
    energy = (charged.sum() - sc.airframe.hover_power_w) * dt
    se = spectral_efficiency(sc, q[:-1])
    bits = [sc.channel.bandwidth_hz * data["dt_s"] * se[sched == k, k].sum() for k in range(len(sc.users_m))]
    assert data["summary"]["energy_j"] == pytest.approx(energy, rel=1e-9)
    assert data["summary"]["ee_bits_per_joule"] == pytest.approx(min(bits) / energy, rel=1e-9)
    again = load_plan(path)
    assert again.ee_bits_per_joule == pytest.approx(small_plan.ee_bits_per_joule, rel=1e-12)


def test_single_dinkelbach_update_matches_inner_loop(small, small_plan):
    inner = optimise(small, "gpecm", SolveOptions(dinkelbach_inner=True))
    assert small_plan.ee_bits_per_joule >= inner.ee_bits_per_joule * (1 - 2e-3)
    assert small_plan.stats["solves"] < inner.stats["solves"]


def test_zeng_and_heuristic_run_through_the_same_evaluation(small):
    z, h = optimise(small, "zeng"), pecm_ht(small)
    for plan in (z, h):
        check_feasible(plan)
        assert plan.summary()["ee_bits_per_joule"] == pytest.approx(plan.ee_bits_per_joule)


def test_paper_scenario_beats_the_papers_algorithm_under_the_same_accounting(paper):
    """The full paper solve (T = 150 s), start and stop charged: above the paper's algorithm as written.

    The paper's algorithm is the AO loop rounded at convergence, without the polish; measured
    2082.5 bit/J against the product's 2092.1 (README, "Reproduction"). Before the start from
    rest was charged these were 2098.1 and 2122.6, against about 2,095 from an independent
    implementation of the paper.
    """
    plan = optimise(paper, "gpecm")
    check_feasible(plan)
    assert plan.converged
    papers = optimise(paper, "gpecm", SolveOptions(polish=False))
    assert plan.ee_bits_per_joule > papers.ee_bits_per_joule
    assert plan.ee_bits_per_joule >= 2085.0


def test_reused_solver_gives_the_same_step_as_a_fresh_one(small):
    """Clarabel's in-place data update (same pattern, new values) solves the new problem."""
    q = feasible_start(small)
    alpha = schedule_lp(rates_at(small, q))[0]
    one_hot = np.eye(len(small.users_m))[np.argmax(alpha, axis=1)]  # fixed support: reuse kicks in
    reused = TrajectoryProblem(small, "gpecm")
    lam = 1.0 / (reused.surrogate_power_w(q).sum() / reused.ph)
    q1 = reused.step(q, one_hot, lam, 1.0).positions_m
    solver_before = reused._solver
    second = reused.step(q1, one_hot, lam, 1.0)
    assert reused._solver is solver_before  # the pattern was the same: no new solver
    fresh = TrajectoryProblem(small, "gpecm").step(q1, one_hot, lam, 1.0)
    assert second.objective == pytest.approx(fresh.objective, abs=1e-7)
    assert np.max(np.abs(second.positions_m - fresh.positions_m)) < 1e-3


def test_reused_schedule_lp_matches_a_fresh_one(small):
    from planner.scheduling import ScheduleLP

    lp = ScheduleLP(small.n_slots, len(small.users_m))
    first, second = rates_at(small, hover_tour(small)), rates_at(small, feasible_start(small)[::-1])
    lp.solve(first)
    alpha, rate = lp.solve(second)
    assert rate == pytest.approx(schedule_lp(second)[1], rel=1e-7)
    assert np.min(np.sum(alpha * second, axis=0)) == pytest.approx(rate, rel=1e-6)


def test_unreadable_plan_files_are_plan_file_errors(tmp_path):
    from planner.errors import PlanFileError

    with pytest.raises(PlanFileError, match="cannot read"):
        load_plan(tmp_path)  # a directory
    bad = tmp_path / "plan.json"
    bad.write_bytes(b'{"version": "\xff"}')
    with pytest.raises(PlanFileError, match="not UTF-8"):
        load_plan(bad)


def test_smoothness_keeps_the_start_and_final_stop_apart_and_counts_reversals():
    from planner.metrics import smoothness

    straight = np.stack([np.arange(11) * 10.0, np.zeros(11)], 1)  # 10 m/s for 10 slots, then stop
    s = smoothness(straight, 1.0)
    assert s["mean_accel_mps2"] == 0.0 and s["max_accel_mps2"] == 0.0
    assert s["final_stop_mps2"] == pytest.approx(10.0) and s["sharp_turns"] == 0
    assert s["start_mps2"] == pytest.approx(10.0)  # from the hover to 10 m/s in one slot
    zigzag = np.array([[0, 0], [10, 0], [0, 0], [10, 0], [0, 0]], dtype=float)
    z = smoothness(zigzag, 1.0)
    assert z["sharp_turns"] == 3 and z["max_accel_mps2"] == pytest.approx(20.0)
