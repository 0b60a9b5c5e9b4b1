"""The convergence study (rsip.convergence): CP(n) = SP(n), the chain's second order, CP toward the
elastica, the Pareto selection, save/load; the planner at n = 3; the compiled PFL's Jacobi solver."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from rsip import convergence as cv
from rsip.convergence import (
    ConvergenceStudy,
    cheapest_within,
    convergence_study,
    observed_order,
    pareto_front,
    pareto_table,
)
from rsip.io import json_default
from rsip.params import PAPER


@pytest.fixture(scope="module")
def small_study():
    """Blue-sky angles of CP(2), CP(3), SP(2), SP(3) and the chain, chain statics at three
    resolutions, no dynamics: a few seconds once the analysis is compiled."""
    return convergence_study(orders=(2, 3), chain_links=(11, 21, 41), dms=(0.0, 0.3), static_angles=(0.5,),
                             static_orders=(), static_links=(11, 21, 41), scenarios=())


def _theta(study, model, n, dm):
    (row,) = [r for r in study.bluesky if r["model"] == model and r["resolution"] == n and r["dm"] == dm]
    return row["theta_star"]


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("dm", [0.0, 0.3])
def test_cp_and_sp_blue_sky_angles_agree(small_study, n, dm):
    # SP's fold is an independent Newton solve on SP's own equations (started from CP's fold mapped
    # by eq. 42); the two parametrisations of one rod must fold at one angle
    cp, sp = _theta(small_study, "CP", n, dm), _theta(small_study, "SP", n, dm)
    assert math.isfinite(cp)
    assert abs(cp - sp) < 1e-9


def test_cp_converges_toward_the_elastica(small_study):
    for dm in (0.0, 0.3):
        ref = small_study.elastica[f"rho={PAPER.rho:g}"][f"{dm:g}"]
        e2, e3 = (abs(_theta(small_study, "CP", n, dm) - ref) for n in (2, 3))
        assert e3 < 0.5 * e2  # CP(3) more than halves CP(2)'s error
    # the paper's n = 2 is ~0.085 rad above the exact rod
    assert abs(_theta(small_study, "CP", 2, 0.0) - small_study.elastica["rho=0"]["0"] - 0.0847) < 1e-3


def test_chain_statics_and_blue_sky_are_second_order(small_study):
    # rsip/mujoco/spec.py: midpoint links make the statics second order in h = L / (N - 1)
    p = small_study.order("statics tip", "chain", "theta_rd=0.5")
    assert 1.8 < p < 2.3
    for dm in ("dm=0", "dm=0.3"):
        assert 1.8 < small_study.order("theta_star", "chain", dm) < 2.3


def test_observed_order_of_exact_power_and_geometric_laws():
    n = np.array([10.0, 20.0, 40.0, 80.0])
    p, _, k = observed_order(n, 3.0 * n**-2.0)
    assert k == 4 and abs(p - 2.0) < 1e-12
    m = np.array([2.0, 3.0, 4.0, 5.0])
    _, r, _ = observed_order(m, 0.5 * 0.1**m)
    assert abs(r - 0.1) < 1e-12
    p, r, k = observed_order([2, 3], [1e-3, math.nan])  # one usable point: no fit
    assert k == 1 and math.isnan(p) and math.isnan(r)
    with pytest.raises(ValueError, match="resolutions and errors"):
        observed_order([1, 2, 3], [1.0, 2.0])


def test_pareto_front_and_cheapest_within_on_a_synthetic_table():
    rows = [
        {"name": "a", "error": 1e-1, "cost": 1.0},   # front: cheapest
        {"name": "b", "error": 1e-2, "cost": 2.0},   # front
        {"name": "c", "error": 2e-2, "cost": 3.0},   # dominated by b
        {"name": "d", "error": 1e-4, "cost": 10.0},  # front: most accurate
        {"name": "e", "error": 1e-2, "cost": 2.0},   # ties b: neither dominates the other
        {"name": "f", "error": math.nan, "cost": 0.1},  # no error: never on the front
        {"name": "g", "error": 1e-3, "cost": math.inf},  # no finite cost: never
    ]
    front = dict(zip([r["name"] for r in rows], pareto_front(rows)))
    assert front == {"a": True, "b": True, "c": False, "d": True, "e": True, "f": False, "g": False}
    assert cheapest_within(rows, 1e-2)["name"] == "b"  # b and e tie: the first
    assert cheapest_within(rows, 0.5)["name"] == "a"
    assert cheapest_within(rows, 1e-3)["name"] == "d"  # g is as accurate but has no cost
    assert cheapest_within(rows, 1e-5) is None
    with pytest.raises(ValueError, match="tolerance"):
        cheapest_within(rows, 0.0)


def test_pareto_table_leaves_out_the_reference_run_and_the_elastica():
    dyn = [{"model": "CP", "resolution": 2, "scenario": "step", "error_pre_snap": 0.1, "snap_time_error": 0.2,
            "cost": 0.01, "note": ""},
           {"model": "CP", "resolution": 4, "scenario": "step", "error_pre_snap": 0.0, "snap_time_error": 0.0,
            "cost": 1.0, "note": "reference"},
           {"model": "chain", "resolution": 21, "scenario": "step", "error_pre_snap": 0.05,
            "snap_time_error": 0.05, "cost": 0.1, "note": ""}]
    bs = [{"model": "elastica", "resolution": 0, "dm": 0.0, "error": 0.0, "wall_s": math.nan},
          {"model": "CP", "resolution": 2, "dm": 0.0, "error": 0.08, "wall_s": 0.5}]
    table = pareto_table({"dynamics": dyn, "bluesky": bs})
    assert {(r["model"], r["resolution"]) for r in table if r["measure"] == "step tip before the snap"} == {
        ("CP", 2), ("chain", 21)}
    assert [r["model"] for r in table if r["measure"] == "theta_star dm=0"] == ["CP"]


def test_study_save_load_and_csv(small_study, tmp_path):
    path = small_study.save(tmp_path / "study.json")
    back = ConvergenceStudy.load(path)
    dump = lambda s: json.dumps(s.to_dict(), default=json_default, sort_keys=True)  # noqa: E731
    assert dump(back) == dump(small_study)
    paths = small_study.to_csv(tmp_path)
    assert [p.name for p in paths] == [f"convergence_{t}.csv" for t in ("bluesky", "statics", "dynamics", "orders",
                                                                        "pareto")]
    lines = (tmp_path / "convergence_bluesky.csv").read_text().splitlines()
    assert lines[0].startswith("model,resolution,dm,theta_star") and len(lines) == 1 + len(small_study.bluesky)
    (tmp_path / "bad.json").write_text('{"kind": "something else"}')
    with pytest.raises(ValueError, match="bad.json"):
        ConvergenceStudy.load(tmp_path / "bad.json")
    figs = small_study.plot()
    assert set(figs) == {"convergence_bluesky", "convergence_statics", "convergence_dynamics", "convergence_pareto"}
    import matplotlib.pyplot as plt

    for fig, _ in figs.values():
        plt.close(fig)


@pytest.mark.parametrize("bad, match", [
    (dict(orders=(1,)), "orders"),
    (dict(chain_links=(21, 21)), "chain_links: repeated"),
    (dict(dms=(-0.1,)), "dms"),
    (dict(scenarios=("jump",)), "scenarios"),
    (dict(reference="exact"), "reference"),
    (dict(t_step=0.0), "t_step"),
    (dict(dynamics_links=(11, 21), timestep_links=(41,)), "timestep_links"),
])
def test_study_rejects_bad_options_by_name(bad, match):
    with pytest.raises(ValueError, match=match):
        convergence_study(**bad)


def test_jacobi_eigen_solver_against_lapack():
    from rsip.fast.linalg import sym_eig_jacobi

    rng = np.random.default_rng(3)
    for m in (3, 5, 8):
        Q = np.linalg.qr(rng.standard_normal((m, m)))[0]
        lam = np.logspace(-10, 0, m)  # graded like the PFL's M22
        A = Q @ np.diag(lam) @ Q.T
        A = 0.5 * (A + A.T)
        w, V, S = np.empty(m), np.empty((m, m)), np.empty((m, m))
        assert sym_eig_jacobi(A, w, V, S) >= 0
        assert np.all(np.diff(w) >= 0.0)
        assert np.allclose(w, np.linalg.eigvalsh(A), rtol=0.0, atol=1e-15)
        assert np.allclose(V.T @ V, np.eye(m), atol=1e-14)
        assert np.allclose(A @ V, V * w, atol=1e-14)


def test_compiled_pfl_at_n3_matches_the_python_controller():
    # the compiled closed loop (Jacobi for the 3 x 3 M22) against the Python CollocatedPFL on the
    # reference backend: same torque law, two implementations
    from rsip.models.cp import CurvatureModel
    from rsip.planning.pick_place import equilibrium_state
    from rsip.scenario import load_scenario
    from rsip.sim import simulate

    scn = load_scenario("fig5_step")
    model = CurvatureModel(replace(PAPER, n=3))
    ref = scn.build_reference()
    x0 = equilibrium_state(CurvatureModel(PAPER), 0.0, branch=-1)
    x0 = np.r_[x0[:3], 0.0, x0[3:], 0.0]  # not an equilibrium of CP(3): a transient to follow
    runs = [simulate(model, x0=x0, controller=scn.build_controller(model, ref), t_final=0.5, dt_out=0.05,
                     backend=backend) for backend in ("compiled", "reference")]
    assert runs[0].meta["engine"] == "compiled"
    assert np.max(np.abs(runs[0].q - runs[1].q)) < 1e-5


def test_planner_at_n3():
    from rsip.models.cp import CurvatureModel
    from rsip.planning import plan_pick_and_place
    from rsip.scenario import load_scenario

    task = dict(load_scenario("pick_place").task)
    model = CurvatureModel(replace(PAPER, n=3))
    plan = plan_pick_and_place(model, **{k: (np.asarray(v) if k in ("pick", "place") else v)
                                         for k, v in task.items()})
    assert plan.x0.shape == (8,) and plan.q_fold.shape == (4,)
    # the points are CP(2)'s tips rounded to 0.1 mm: within reach of CP(3)'s reachable curves
    assert plan.pick_offset <= task["reach_tol"] and plan.place_offset <= task["reach_tol"]
    assert np.sign(plan.theta_rd1) == -np.sign(plan.theta_rd2)
    assert abs(abs(plan.theta_fold) - plan.critical_loaded) < 1e-6


def test_report_section_lists_orders_and_the_pareto_front():
    from rsip.report import convergence_section_html, convergence_section_md

    assert convergence_section_md({}) == [] and convergence_section_html({}) == ""
    summary = {"convergence_study": {
        "orders": [{"quantity": "theta_star", "model": "chain", "case": "dm=0", "order": 2.11,
                    "geometric_factor": None, "n_points": 5, "resolutions": [11, 21, 41, 81, 161]}],
        "bluesky": [{"model": "CP", "resolution": 2, "dm": 0.0, "theta_star": 1.58385, "error": 0.0847,
                     "wall_s": 0.6}],
        "dynamics": [],
        "pareto": [{"measure": "theta_star dm=0", "model": "chain", "resolution": 41, "error": 5.2e-4,
                    "error_unit": "rad", "cost": 0.03, "cost_unit": "s", "pareto": True},
                   {"measure": "theta_star dm=0", "model": "CP", "resolution": 2, "error": 0.0847,
                    "error_unit": "rad", "cost": 0.6, "cost_unit": "s", "pareto": False}],
        "sentences": ["for 0.001 rad in theta_rd*(0) use chain N = 41"],
        "reference": {"step": {"model": "CP", "resolution": 3, "converged": False, "next": "CP(2)",
                               "self_error": 0.25},
                      "fall": {"model": "chain", "resolution": 161, "converged": True, "next": "chain N = 81",
                               "self_error": 3.0e-5, "order": 2.0007, "snap_order": None, "snap_error": None,
                               "pairs": [{"links": [41, 81]}, {"links": [81, 161]}],
                               "timestep_correction": {"used": 41, "size": 1.33e-3, "spread": 4e-6}}}}}
    md = "\n".join(convergence_section_md(summary))
    assert ("fall reference: chain N = 161 (its timestep error taken off: 2 (x(h/2) - x(h)) at N = 41, "
            "1.33 mm, N-dependence 0.00 mm), converged: estimated tip error before the snap 0.03 mm "
            "(Richardson from N = 81 to 161, observed order 2.00") in md
    assert "| theta_star | chain | dm=0 | 2.11 |" in md
    assert "chain N = 41" in md and "NOT converged" in md
    pareto = md.split("Pareto front")[1]
    assert "CP(2)" not in pareto  # only the front's rows
    assert "<table" in convergence_section_html(summary)


def test_successive_differences_recover_an_exact_second_order_law():
    """Tips ``x(t) + c g(t) / (N - 1)^2``: the observed order is 2 and the Richardson estimate is
    the finest run's exact error; the snap time the same with its own constant."""
    t = np.linspace(0.0, 2.0, 201)
    g = np.column_stack([np.sin(t), np.cos(3 * t)])
    links = [11, 21, 41, 81]
    runs = {N: (t, np.column_stack([t, t ** 2]) + 0.3 * g / (N - 1) ** 2, 1.5 + 0.7 / (N - 1) ** 2, 0.0)
            for N in links}
    out = cv._successive(runs, links, t_end=2.0)
    assert [p["links"] for p in out["pairs"]] == [[11, 21], [21, 41], [41, 81]]
    assert out["order"] == pytest.approx(2.0, abs=1e-9) and out["snap_order"] == pytest.approx(2.0, abs=1e-9)
    exact = 0.3 * np.max(np.hypot(*g.T)) / 80 ** 2
    assert out["space_error"] == pytest.approx(exact, rel=1e-9)
    assert out["snap_error"] == pytest.approx(0.7 / 80 ** 2, rel=1e-9)


def test_dynamics_picks_only_against_a_converged_reference_within_its_error():
    rows = [{"measure": "step tip before the snap", "model": "chain", "resolution": N, "error": e,
             "error_unit": "m", "cost": c, "cost_unit": "s/s", "pareto": True}
            for N, e, c in ((41, 7e-4, 0.05), (81, 5e-4, 0.1))]
    ref = {"step": {"model": "chain", "resolution": 161, "converged": True, "self_error": 4e-4}}
    assert cv._selection(rows, ref)["tip_1mm"]["resolution"] == 81  # 7e-4 + 4e-4 > 1 mm
    sel = cv._selection(rows, {"step": dict(ref["step"], converged=False)})
    assert sel["tip_1mm"] is None and "has not converged" in sel["notes"]["tip_1mm"]
    study = ConvergenceStudy(selection=sel)
    assert "no pick (the step reference (chain N = 161) has not converged)" in study.sentences()[0]


@pytest.fixture(scope="module")
def fall_study():
    """The open-loop fall only (1.5 s) on the chain at N = 11, 21, 41, timestep-corrected from
    N = 11 and 21 at half the timestep; the blue-sky and statics parts at their cheapest."""
    return convergence_study(orders=(2,), sp_orders=(), chain_links=(11,), dms=(0.0,), static_angles=(0.5,),
                             static_orders=(), static_links=(11,), dynamics_orders=(2,),
                             dynamics_links=(11, 21, 41), timestep_links=(11, 21), scenarios=("fall",),
                             t_fall=1.5)


def test_chain_reference_converges_at_second_order_and_takes_off_its_timestep_error(fall_study):
    ref = fall_study.reference["fall"]
    assert (ref["model"], ref["resolution"], ref["time_corrected"]) == ("chain", 41, True)
    assert 1.8 < ref["order"] < 2.2  # the midpoint links
    case = "successive differences, one timestep"
    assert fall_study.order("fall tip before the snap", "chain", case) == ref["order"]
    tc = ref["timestep_correction"]
    assert tc["used"] == 21 and tc["half_timestep"] == pytest.approx(0.5e-3)
    # the timestep error hardly depends on N (first-order implicitfast step, the same damping)
    assert 0.0 < tc["spread"] < 0.1 * tc["size"]
    assert ref["self_error"] == pytest.approx(ref["space_error"] + tc["spread"])
    rows = {r["resolution"]: r for r in fall_study.dynamics if r["model"] == "chain"}
    # the finest chain is a run like the others: its error against the reference is its timestep error
    assert rows[41]["note"] == "" and rows[41]["error_pre_snap"] == pytest.approx(tc["size"], rel=1e-9)
    assert rows[11]["error_pre_snap"] > rows[21]["error_pre_snap"] > rows[41]["error_pre_snap"]
    cp = [r for r in fall_study.dynamics if r["model"] == "CP"]
    assert len(cp) == 1 and cp[0]["error_pre_snap"] > rows[41]["error_pre_snap"]


def test_timestep_correction_matches_a_run_at_a_quarter_of_the_timestep():
    """x(h) + 2 (x(h/2) - x(h)), the corrected run at h, is the same extrapolation to h = 0 as
    the one from h / 2 and h / 4, 2 x(h/4) - x(h/2), to far better than x(h)'s own timestep
    error (the step is first order in h)."""
    from rsip.mujoco import Chain

    made = {}

    def chain_at(h):
        def get(N):
            if (N, h) not in made:
                made[(N, h)] = Chain(PAPER, n_links=N, timestep=h)
            return made[(N, h)]
        return get

    t1, x1, _, _ = run1 = cv._run(PAPER, "chain", 11, "fall", 1.0, chain_at(1e-3))
    t2, x2, _, _ = cv._run(PAPER, "chain", 11, "fall", 1.0, chain_at(5e-4))
    t4, x4, _, _ = cv._run(PAPER, "chain", 11, "fall", 1.0, chain_at(2.5e-4))
    assert np.array_equal(t1, t2) and np.array_equal(t1, t4)
    tc = cv._timestep_correction(PAPER, "fall", 1.0, [11], {("chain", 11): run1}, t1, math.nan,
                                 chain_at(5e-4), lambda m: None, lambda k, e: None)
    assert math.isnan(tc["spread"])  # one run at h / 2: its N-dependence is not measured
    raw = np.max(np.hypot(*(x1 - x4).T))
    fixed = np.max(np.hypot(*(x1 + tc["delta"] - (2.0 * x4 - x2)).T))
    assert raw > 1e-4 and fixed < 0.02 * raw
