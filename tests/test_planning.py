"""Snap detection, the pick-and-place planner (paper Section V-A, Figs. 6-7) and the scenario files."""

import math
import types

import numpy as np
import pytest

from rsip import CurvatureModel
from rsip.planning import (
    PickPlacePlan,
    detect_snaps,
    plan_pick_and_place,
    reachable_tips,
    run_pick_and_place,
)
from rsip.planning.snap import branch_labels
from rsip.scenario import load_scenario, scenario_from_dict, scenario_names

ANGLE_TOL = 1e-3  # rad, angles recovered from tip points given to 0.1 mm
# The snap comes after the fold by the delay of a dynamic saddle-node passage. The fold's normal
# form predicts it (PickPlacePlan.predicted_delay); measured lag of the theta_0 zero crossing /
# prediction, full plan with theta_rd2 = -2.4: 3.309 / 3.415 s at 0.025 rad/s, 2.767 / 2.901 at
# 0.05, 2.311 / 2.471 at 0.1 (the paper's rate). The test allows 0.8 to 1.2 times the prediction.
LAG_FACTOR = (0.8, 1.2)
# Weakly damped ringing after the snap (slowest zero-dynamics mode ~ -0.17 1/s) keeps the tip
# moving long after it: full-length run, tip to place point 30 mm after 30 s of hold, 4 mm after
# 45 s, 0.55 mm after 60 s (the scenario's hold), 0.07 mm after 90 s (the floor: the light rod of
# the regularized plant moves the equilibrium tip by 0.07 mm). Here ~20 s after the snap: final tip
# 0.09 m off, its mean over the last 10 s 0.02 m off (the other branches' tips are ~1 m away).
PLACE_TOL_SHORT = 0.15  # m, final tip
PLACE_TOL_SHORT_MEAN = 0.05  # m, tip averaged over the last 10 s


# --- snap detection on synthetic trajectories ----------------------------------------------
def _traj(t, theta0, theta1=None):
    t = np.asarray(t, dtype=float)
    th0 = np.asarray(theta0, dtype=float)
    th1 = -th0 if theta1 is None else theta1
    q = np.column_stack([np.zeros_like(t), th0, th1])
    qd = np.gradient(q, t, axis=0)
    tip = np.column_stack([np.sin(th0 / 4), np.cos(th0 / 4)])
    pot = -np.abs(th0)
    return types.SimpleNamespace(t=t, q=q, qd=qd, tip=tip, dm=np.zeros_like(t),
                                 kinetic=0.5 * (qd[:, 1:] ** 2).sum(1), potential=pot)


T = np.linspace(0.0, 20.0, 2001)


def test_fast_jump_is_a_snap():
    th0 = -5.0 + 10.0 / (1.0 + np.exp(-(T - 8.0) / 0.05))
    ev = detect_snaps(_traj(T, th0))
    assert len(ev) == 1
    e = ev[0]
    assert e.time == pytest.approx(8.0, abs=0.01)
    assert (e.branch_before, e.branch_after) == (-1, 1)
    assert e.t_onset < e.time < e.t_end and e.peak_passive_speed > 3.0
    assert e.released_energy == pytest.approx(5.0, abs=0.05)


def test_ringing_through_straight_after_a_snap_is_one_event():
    th0 = 4.0 * np.tanh((T - 5.0) / 0.05) + 4.5 * np.exp(-(T - 5.0) / 3.0) * np.sin(4.0 * (T - 5.0)) * (T > 5.0)
    assert detect_snaps(_traj(T, th0)).__len__() == 1


def test_slow_sweep_and_returning_excursion_are_not_snaps():
    assert detect_snaps(_traj(T, -5.0 + 0.5 * T)) == []  # 0.5 rad/s through theta_0 = 0
    excursion = -5.0 + 7.0 * np.exp(-(((T - 8.0) / 0.3) ** 2))  # fast, but comes back
    assert detect_snaps(_traj(T, excursion)) == []


def test_branch_labels_hysteresis():
    np.testing.assert_array_equal(branch_labels([0.2, -2.0, -0.5, 0.9, 1.5, 0.0, -0.99]),
                                  [0, -1, -1, -1, 1, 1, 1])


@pytest.mark.parametrize("kw, match", [({"band": 0.0}, "band"), ({"speed_threshold": -1.0}, "speed"),
                                       ({"coordinate": 0}, "coordinate"), ({"coordinate": 3}, "coordinate")])
def test_detect_snaps_rejects_bad_options(kw, match):
    with pytest.raises(ValueError, match=match):
        detect_snaps(_traj(T, np.zeros_like(T)), **kw)


# --- the planner -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cp():
    return CurvatureModel()


@pytest.fixture(scope="module")
def plan(cp):
    scn = load_scenario("pick_place")
    return scn.plan(cp)


def test_plan_recovers_the_angles_from_the_scenario_points(plan):
    assert isinstance(plan, PickPlacePlan)
    assert plan.theta_rd1 == pytest.approx(1.7, abs=ANGLE_TOL)
    assert plan.theta_rd2 == pytest.approx(-2.2, abs=ANGLE_TOL)
    assert plan.pick_offset < 1e-4 and plan.place_offset < 1e-4
    th0, thm = plan.critical_unloaded, plan.critical_loaded
    assert abs(plan.theta_rd1) > th0 and abs(plan.theta_rd2) > thm  # outside both regions
    assert plan.theta_fold == pytest.approx(-thm, abs=1e-9)
    assert plan.t_fold == pytest.approx(40.0 + (plan.theta_rd1 + thm) / 0.1, abs=1e-9)
    assert plan.reference.direction == -1.0 and plan.reference(50.0)[1] == -0.1
    assert plan.payload(40.0) == pytest.approx(0.15)
    # the plan starts at rest on the unique unloaded equilibrium at theta_rd1
    assert np.linalg.norm(plan.model.tip_position(plan.x0[:3]) - plan.pick_point) < 1e-12
    assert plan.predicted_delay > 0.0


def test_plan_from_angles_matches(cp, plan):
    p = plan_pick_and_place(cp, theta_rd1=plan.theta_rd1, theta_rd2=plan.theta_rd2)
    np.testing.assert_allclose(p.pick_point, plan.pick_point, atol=1e-9)
    np.testing.assert_allclose(p.place_point, plan.place_point, atol=1e-9)
    assert p.pick_target is None and p.pick_offset == 0.0


@pytest.mark.parametrize("kw, match", [
    ({"pick": [0.0, 1.0], "place": [0.2627, -0.9283]}, "pick point .* not reachable: the nearest"),
    ({"pick": [-0.4252, -0.8212], "place": [0.5, 0.5]}, "place point .* not reachable"),
    ({"theta_rd1": 1.0, "theta_rd2": -2.2}, "theta_rd1 = 1.0000 lies in the multi-equilibrium region"),
    ({"theta_rd1": 1.7, "theta_rd2": -1.9}, "theta_rd2 = -1.9000 lies in the multi-equilibrium region"),
    ({"theta_rd1": 1.7, "theta_rd2": 2.2}, "opposite signs"),
    ({"pick": [-0.4252, -0.8212], "theta_rd1": 1.7, "theta_rd2": -2.2}, "exactly one of pick"),
    ({"theta_rd1": 1.7, "theta_rd2": -2.2, "m_obj": 0.0}, "m_obj"),
    ({"theta_rd1": 1.7, "theta_rd2": -2.2, "rate": -0.1}, "rate"),
    ({"pick": "here", "place": [0.0, 0.0]}, "pick must be a point"),
])
def test_bad_plans_raise(cp, kw, match):
    with pytest.raises(ValueError, match=match):
        plan_pick_and_place(cp, **kw)


def test_reachable_curves_hold_the_planned_points(cp, plan):
    curves = reachable_tips(cp, m_obj=plan.m_obj)
    assert curves["critical_unloaded"] == plan.critical_unloaded
    for key, point in (("pick_tips", plan.pick_point), ("place_tips", plan.place_point)):
        d = np.linalg.norm(curves[key] - point, axis=1)
        assert d.min() < 0.02  # grid of 61 points along ~1.5 rad of the curve
    assert np.all(np.abs(curves["theta_pick"]) >= plan.critical_unloaded)


def test_quasi_static_state_is_on_the_loaded_branch(plan):
    x = plan.quasi_static_state(plan.t_fold - 2.0)
    th, thd, _ = plan.reference(plan.t_fold - 2.0)
    assert x[0] == pytest.approx(th) and x[3] == pytest.approx(thd)
    assert x[1] > 0.0  # still on the theta_0 > 0 branch it will snap from
    r = plan.model.gravity(x[:3], dm=plan.m_obj) + plan.model.stiffness_matrix() @ x[:3]
    assert np.abs(r[1:]).max() < 1e-9


def test_pick_and_place_snaps_at_the_fold_and_places(plan):
    """From the quasi-static loaded state 1.5 s before the fold: the snap follows the crossing of
    theta_rd*(m_obj) by the predicted delay, from the theta_0 > 0 to the theta_0 < 0 branch, and
    the tip ends near the place point (see PLACE_TOL_SHORT; rtol 1e-6 changes the lag and the
    errors by < 1e-7 against 1e-7)."""
    res = run_pick_and_place(plan, t_start=plan.t_fold - 1.5, t_final=plan.t_fold + 22.0,
                             rtol=1e-6, atol=1e-8)
    assert res.snap is not None and len(res.snaps) == 1
    ev = res.snap
    assert (ev.branch_before, ev.branch_after) == (1, -1)
    lo, hi = (f * plan.predicted_delay for f in LAG_FACTOR)
    assert lo < res.snap_lag < hi
    assert ev.dm == pytest.approx(plan.m_obj)
    assert res.place_error < PLACE_TOL_SHORT
    assert res.settled_place_error(10.0) < PLACE_TOL_SHORT_MEAN
    assert res.controller["n_damped"] == 0
    summary = res.summary()
    assert summary["snap_time"] == res.snap_time and summary["plan"]["theta_rd1"] == plan.theta_rd1


# --- scenarios ------------------------------------------------------------------------------
def test_every_section_v_experiment_has_a_scenario():
    assert set(scenario_names()) >= {"fig5_arctan", "fig5_step", "fig5_sine", "pick_place"}
    for name in scenario_names():
        scn = load_scenario(name)
        assert scn.params.m == 1.0 and scn.params.beta == 0.1  # the paper's values
        if scn.kind == "reference":
            scn.build_reference()
    step = load_scenario("fig5_step").build_reference()
    assert (step.amplitude, step.t_step) == (math.pi / 2, 15.0)
    task = load_scenario("pick_place").task
    assert (task["m_obj"], task["a"], task["t_act"], task["rate"]) == (0.3, 4.0, 40.0, 0.1)


def test_scenario_initial_state_is_the_branch_equilibrium(cp):
    scn = load_scenario("fig5_arctan")
    x0 = scn.initial_state(cp)
    assert x0[0] == pytest.approx(math.atan(-15.0)) and x0[1] < 0.0 and np.all(x0[3:] == 0.0)


@pytest.mark.parametrize("data, match", [
    ({"name": "x", "reference": {"kind": "step"}, "controller": {"kpp": 1.0}}, "unknown key 'controller.kpp'"),
    ({"name": "x", "reference": {"kind": "step"}, "colour": "red"}, "unknown key 'colour'"),
    ({"name": "x", "reference": {"kind": "step", "t_step": "soon"}}, "'reference.t_step' must be a number"),
    ({"name": "x", "reference": {"kind": "step", "frequency": 1.0}}, "'reference.frequency' is not an argument"),
    ({"name": "x", "reference": {"kind": "saw"}}, "'reference.kind' must be one of"),
    ({"name": "x", "reference": {"kind": "step"}, "params": {"m": -1.0}}, "Params.m"),
    ({"name": "x", "reference": {"kind": "step"}, "params": {"n": 2.0}}, "'params.n' must be an integer"),
    ({"name": "x", "reference": {"kind": "step"}, "simulation": {"t_final": True}}, "'simulation.t_final' must be a number"),
    ({"name": "x", "kind": "pick_place", "task": {"pick": [0.0, "a"]}}, "'task.pick' must be a list of numbers"),
    ({"name": "x", "kind": "pick_place", "reference": {"kind": "step"}}, "table 'reference' does not belong"),
    ({"name": "x", "model": "FEM", "reference": {"kind": "step"}}, "'model' must be one of"),
    ({"reference": {"kind": "step"}}, "missing key 'name'"),
    ({"name": "x", "reference": {"kind": "step"}, "initial": {"branch": 2}}, "'initial.branch' must be"),
])
def test_bad_scenarios_name_the_key(data, match):
    with pytest.raises(ValueError, match=match):
        scenario_from_dict(data, where="scenario test.toml")


def test_bad_scenario_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('name = "bad"\n[reference]\nkind = "step"\nt_stop = 3.0\n')
    with pytest.raises(ValueError, match="bad.toml: unknown key 'reference.t_stop'"):
        load_scenario(p)
    p.write_text("name = \n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_scenario(p)
    with pytest.raises(ValueError, match="not found"):
        load_scenario("no_such_scenario")
