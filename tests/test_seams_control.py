"""Controllers against plants: one meaning for the state a controller reads, and design checks
before a run.

* Coordinates: CP's curvature is per unit normalised length, SP's per metre (``q_CP = diag(1, L,
  L^2) q_SP``), and each comes in a monomial or a Legendre basis. A controller designed on one
  model reads another plant's state through the exact linear map (:func:`coordinate_change`), or
  is refused naming both; the chain fits its reduced view in the controller model's coordinates;
  a transfer study hands each plant the design's state in that plant's coordinates.
* Design warnings: a sampled controller whose base loop
  :func:`rsip.analysis.actuation.discrete_stability_limit` predicts unstable on the plant warns
  (:class:`rsip.errors.DesignWarning`) before the run.
* The constructors take ``reference=`` keyword-only; a monomial CP(6) that cannot run names the
  Legendre basis; a trajectory prints in one line.
"""

from __future__ import annotations

import inspect
import math
import re
import warnings

import numpy as np
import pytest

from rsip import CurvatureModel, Params, StrainModel, simulate
from rsip.control import CollocatedPFL, RobustPFL, robust_controller
from rsip.control.base import ConvertedController, coordinate_change, for_plant, model_state, plant_state
from rsip.errors import DesignWarning, SimulationError
from rsip.models.sp import cp_sp_scaling
from rsip.references import step_reference

KP, KD = 10.0, 4.58
P2 = Params(L=2.0, k=4.0)


def _tip(model, q):
    return model.tip_pose(q)[0]


# --------------------------------------------------------------------------------------------
# Coordinates
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("plant_kind,model_kind", [("SP", "CP"), ("CP", "SP"), ("CP", "CP-legendre"),
                                                   ("SP-legendre", "CP"), ("SP", "SP-legendre")])
def test_coordinate_change_maps_the_same_shape(plant_kind, model_kind):
    # independent route: the map must carry a state to the one with the same backbone (tip pose)
    p = Params(L=2.0, k=4.0, n=3)
    build = {"CP": lambda: CurvatureModel(p), "CP-legendre": lambda: CurvatureModel(p, basis="legendre"),
             "SP": lambda: StrainModel(p), "SP-legendre": lambda: StrainModel(p, basis="legendre")}
    plant, model = build[plant_kind](), build[model_kind]()
    P = coordinate_change(plant, model)
    assert P is not None and np.allclose(P[0], np.eye(4)[0]) and np.allclose(P[:, 0], np.eye(4)[:, 0])
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = rng.uniform(-1.0, 1.0, 4) * np.array([1.0, 1.0, 0.5, 0.25])
        np.testing.assert_allclose(_tip(model, P @ q), _tip(plant, q), atol=1e-9)
        x = np.r_[q, 0.1 * q]
        np.testing.assert_allclose(plant_state(plant, model, model_state(plant, model, x)), x, atol=1e-12)


def test_same_coordinates_need_no_map_and_other_modes_are_refused():
    cp = CurvatureModel(Params(n=3))
    assert coordinate_change(cp, CurvatureModel(Params(n=3, J_r=0.1))) is None
    assert coordinate_change(StrainModel(Params(n=3)), cp) is None  # L = 1: the paper's eq. 42 holds
    shear = StrainModel(Params(n=3), modes={"kz": 1, "sx": 0})  # nq = 4, as CP(3)
    with pytest.raises(ValueError, match=r"CP\(basis='monomial', L=1\).*SP\(basis='monomial', L=1, modes="):
        coordinate_change(shear, cp)
    with pytest.raises(ValueError, match="no exact map"):
        simulate(cp, t_final=0.01, controller=CollocatedPFL(shear, reference=0.0, kp=KP, kd=KD))


def test_a_cp_designed_pfl_on_the_sp_plant_at_L2_tracks_as_on_cp():
    # The SP plant of the same robot, started from the same shape, under the CP-designed PFL: the
    # controller reads q_CP = T q_SP, so the base follows the reference as on the CP plant (CP and
    # SP agree to ~1e-6 in M, C, G on this coarse SP grid). Read as CP coordinates the SP state
    # ended far off (5.78 rad for this step at 3 s).
    cp, sp = CurvatureModel(P2), StrainModel(P2, intervals=4, gauss=2)
    T = cp_sp_scaling(P2.L, P2.n)
    x_cp = np.array([0.3, -0.5, 0.2, 0.0, 0.0, 0.0])
    x_sp = np.r_[np.linalg.solve(T, x_cp[:3]), np.zeros(3)]
    ref = step_reference(1.0, 0.2)
    kw = {"t_final": 1.0, "dt_out": 0.05}
    on_cp = simulate(cp, x0=x_cp, controller=CollocatedPFL(cp, reference=ref, kp=KP, kd=KD), **kw)
    on_sp = simulate(sp, x0=x_sp, controller=CollocatedPFL(cp, reference=ref, kp=KP, kd=KD), **kw)
    np.testing.assert_allclose(on_sp.q[:, 0], on_cp.q[:, 0], atol=1e-4)
    np.testing.assert_allclose(on_sp.tip, on_cp.tip, atol=1e-4)
    np.testing.assert_allclose(on_sp.q @ T.T, on_cp.q, atol=1e-3)
    assert abs(on_cp.q[-1, 0] - 1.0) < 0.2  # on its way to the step


def test_the_converted_controller_gives_the_designed_torque():
    # an SP-designed PFL on a CP plant (L = 2): the torque at a CP state is the SP law's at the
    # same shape in SP coordinates, batched or not
    cp, sp = CurvatureModel(P2), StrainModel(P2)
    ctrl = CollocatedPFL(sp, reference=step_reference(0.5, 0.0), kp=KP, kd=KD)
    run = for_plant(cp, ctrl)
    assert isinstance(run, ConvertedController) and run.batched and run.wants_payload
    T = cp_sp_scaling(P2.L, P2.n)
    q = np.array([[0.2, -1.0, 0.6], [0.1, 0.5, -0.2]])
    qd = 0.3 * q
    direct = ctrl(0.5, np.linalg.solve(T, q.T).T, np.linalg.solve(T, qd.T).T)
    np.testing.assert_allclose(run(0.5, q, qd), direct, rtol=1e-12)
    assert run(0.5, q[0], qd[0]) == pytest.approx(direct[0], rel=1e-12)
    assert for_plant(sp, ctrl) is ctrl


def test_a_legendre_cp_controller_on_the_chain_matches_the_monomial_one():
    # the chain fits its reduced view in the controller model's basis: a Legendre CP(3) design runs
    # there and is the monomial CP(3) design (same model, same law) to rounding
    from rsip.mujoco import Chain

    p = Params(n=3)
    chain = Chain(p, 11)
    ref = step_reference(0.5, 0.05)
    q0 = np.array([0.1, -1.5, 0.8, -0.3])
    runs = {}
    for basis in ("monomial", "legendre"):
        ctrl = CollocatedPFL(CurvatureModel(p, basis=basis), reference=ref, kp=KP, kd=KD)
        runs[basis] = simulate(chain, t_final=0.3, x0=np.r_[q0, np.zeros(4)], controller=ctrl)
    # the two bases' PFLs differ by rounding in M22^-1 (cond ~4e5 monomial against ~1e4 at n = 3)
    np.testing.assert_allclose(runs["legendre"].qpos, runs["monomial"].qpos, atol=1e-5)
    np.testing.assert_allclose(runs["legendre"].tau, runs["monomial"].tau, rtol=1e-4, atol=1e-5)
    assert np.max(np.abs(runs["monomial"].q[:, 0] - 0.1)) > 0.05  # it did move


def test_an_sp_controller_on_the_chain_reads_per_metre_strains():
    # L = 2: the chain's fit is CP's per-unit-s curvature; an SP design reads it divided by L^(i+1),
    # so it acts as the CP design of the same robot does (CP and SP agree to ~1e-10)
    from rsip.mujoco import Chain

    chain = Chain(P2, 11)
    ref = step_reference(0.5, 0.05)
    q0 = np.array([0.1, -0.5, 0.2])
    runs = [simulate(chain, t_final=0.3, x0=np.r_[q0, np.zeros(3)],
                     controller=CollocatedPFL(m, reference=ref, kp=KP, kd=KD))
            for m in (CurvatureModel(P2), StrainModel(P2))]
    np.testing.assert_allclose(runs[1].tau, runs[0].tau, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(runs[1].qpos, runs[0].qpos, atol=1e-8)


class _Recorder:
    """A plain controller that records the first state it is handed (zero torque)."""

    def __init__(self) -> None:
        self.first = None

    def __call__(self, t, q, qd):
        if self.first is None:
            self.first = (np.array(q, dtype=float), np.array(qd, dtype=float))
        return 0.0


def _first_states(plants, model, x0, **kw):
    from rsip.transfer import transfer_study

    seen = {}

    def factory(plant):
        seen[plant.name if hasattr(plant, "nq") else "chain"] = rec = _Recorder()
        rec.plant = plant
        return rec

    study = transfer_study(plants, model=model, controllers={"rec": factory}, reference=step_reference(0.5, 1.0),
                           x0=x0, t_final=0.02, kp=KP, kd=KD, **kw)
    assert not any(r["failed"] for r in study.rows)
    return seen, study


def test_transfer_hands_each_plant_the_designs_state_in_its_coordinates():
    # CP design at L = 2: the SP plant and the chain start from the design's shape (same tip)
    cp = CurvatureModel(P2)
    x0 = np.array([0.3, -0.5, 0.2, 0.0, 0.0, 0.0])
    seen, _ = _first_states("CP,SP,chain:11", cp, x0)
    tip = _tip(cp, x0[:3])
    for name in ("CP", "SP"):
        rec = seen[name]
        np.testing.assert_allclose(_tip(rec.plant, rec.first[0]), tip, atol=1e-9)
    chain = seen["chain"]
    np.testing.assert_allclose(chain.first[0], x0[:3], atol=1e-9)  # the chain's fit is CP's exactly here


def test_transfer_with_a_legendre_design_builds_its_plants_in_that_basis():
    from rsip.transfer import transfer_study

    leg = CurvatureModel(Params(n=3), basis="legendre")
    x0 = np.r_[0.0, leg.from_monomial(np.array([0.0, -1.5, 0.8, -0.3]))[1:], np.zeros(4)]
    seen, _ = _first_states("CP", leg, x0)
    np.testing.assert_allclose(_tip(seen["CP"].plant, seen["CP"].first[0]), _tip(leg, x0[:4]), atol=1e-9)
    study = transfer_study("CP", model=leg, controllers=["exact", "paper"], reference=step_reference(0.3, 0.1),
                           x0=x0, t_final=0.5, kp=KP, kd=KD)
    rows = {r["controller"]: r for r in study.rows}
    assert not rows["exact"]["failed"] and not rows["paper"]["failed"]
    # the plant is the design model: the paper's PFL is the exact one
    np.testing.assert_allclose(study.trajectories[1]["theta_r"], study.trajectories[0]["theta_r"], atol=1e-9)
    # theta_0 of a row is kappa(0), the paper's coordinate, on a Legendre plant too
    assert study.trajectories[0]["theta_0"][0] == pytest.approx(-1.5, abs=1e-9)


# --------------------------------------------------------------------------------------------
# Design warnings
# --------------------------------------------------------------------------------------------
def _numbers(text: str) -> dict[str, float]:
    num = r"([-+0-9.e]+)"
    out = {"ratio": float(re.search(rf"J_model / J_plant = {num} ", text).group(1))}
    m = re.search(rf"stable only for {num} < J_model / J_plant < {num} ", text)
    out["lo"], out["hi"] = float(m.group(1)), float(m.group(2))
    return out


def test_a_robust_design_without_the_plants_hub_warns_before_the_run():
    from rsip.analysis.actuation import discrete_stability_limit, effective_base_inertia
    from rsip.planning.pick_place import equilibrium_state

    model = CurvatureModel(Params())
    x0 = equilibrium_state(model, 0.0, branch=-1)
    ctrl = robust_controller(model, reference=step_reference(0.5, 0.2), kp=KP, kd=KD)
    heavy = CurvatureModel(Params(J_r=0.1))
    # the prediction holds: the loop diverges
    with pytest.warns(DesignWarning) as record, pytest.raises(SimulationError):
        simulate(heavy, t_final=2.0, x0=x0, controller=ctrl, dt_out=0.05)
    design = [w for w in record if issubclass(w.category, DesignWarning)]
    assert len(design) == 1
    text = str(design[0].message)
    # independent route: the analysis module on the inertias of the (unregularized) models
    lim = discrete_stability_limit(effective_base_inertia(model, x0[:3]), effective_base_inertia(heavy, x0[:3]),
                                   KP, KD, ctrl.control_period, observer_gain=ctrl.observer_gain,
                                   bandwidth=ctrl.bandwidth)
    got = _numbers(text)
    assert not lim.stable
    assert got["ratio"] == pytest.approx(lim.ratio, rel=0.02)
    assert got["lo"] == pytest.approx(lim.min_stable_ratio, rel=2e-3)
    assert got["hi"] == pytest.approx(lim.max_stable_ratio, rel=2e-3)
    assert "RobustPFL" in text and "J_r" in text
    # a plant with a hub the stable interval covers runs without a warning, and tracks
    with warnings.catch_warnings():
        warnings.simplefilter("error", DesignWarning)
        tr = simulate(CurvatureModel(Params(J_r=0.01)), t_final=2.0, x0=x0, controller=ctrl, dt_out=0.05)
    assert abs(tr.q[-1, 0] - 0.5) < 0.05


def test_the_chain_is_checked_with_the_inertia_its_step_sees():
    from rsip.analysis.actuation import discrete_stability_limit, effective_base_inertia
    from rsip.mujoco import Chain

    model = CurvatureModel(Params())
    q0 = np.array([0.0, -1.0, 0.5])
    ctrl = robust_controller(model, reference=0.0, kp=KP, kd=KD)
    chain = Chain(Params(J_r=0.1), 11)
    with pytest.warns(DesignWarning, match="J_model / J_plant") as record:
        simulate(chain, t_final=0.01, x0=np.r_[q0, np.zeros(3)], controller=ctrl)
    J_p = effective_base_inertia(chain, q=q0, discrete_time=True)
    J_m = effective_base_inertia(model.regularized, q0)
    lim = discrete_stability_limit(J_m, J_p, KP, KD, ctrl.control_period, observer_gain=1.0,
                                   bandwidth=ctrl.bandwidth)
    assert _numbers(str(record[0].message))["ratio"] == pytest.approx(lim.ratio, rel=1e-3)  # 4 digits
    with warnings.catch_warnings():
        warnings.simplefilter("error", DesignWarning)
        for_plant(Chain(Params(), 11), ctrl, x0=np.r_[q0, np.zeros(3)])


def test_a_held_paper_pfl_is_checked_and_a_continuous_one_is_not():
    # without observer the held PD is scaled by J / J_p: unstable above ~4 / (kd T)
    model = CurvatureModel(Params(J_r=0.1))
    plant = CurvatureModel(Params())
    ctrl = CollocatedPFL(model, reference=0.0, kp=KP, kd=40.0)
    x0 = np.array([0.0, -1.0, 0.5, 0.0, 0.0, 0.0])
    with pytest.warns(DesignWarning, match="J_model / J_plant < "):
        for_plant(plant, ctrl, x0=x0, control_period=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DesignWarning)
        for_plant(plant, ctrl, x0=x0)  # continuous time: no sampled bound
        for_plant(model, ctrl, x0=x0, control_period=0.01)  # its own model: ratio 1


# --------------------------------------------------------------------------------------------
# Constructors, messages, results
# --------------------------------------------------------------------------------------------
def test_every_controller_takes_reference_keyword_only():
    from rsip.mujoco import ExactPFL

    for fn in (CollocatedPFL.__init__, RobustPFL.__init__, robust_controller, ExactPFL.__init__):
        par = inspect.signature(fn).parameters["reference"]
        assert par.kind is inspect.Parameter.KEYWORD_ONLY, fn
    model = CurvatureModel(Params())
    with pytest.raises(TypeError):
        CollocatedPFL(model, 0.5)
    with pytest.raises(TypeError):
        RobustPFL(model, 0.5, kp=KP, kd=KD)
    assert CollocatedPFL(model, reference=0.5).reference(1.0) == (0.5, 0.0, 0.0)


@pytest.mark.parametrize("backend", ["auto", "reference"])
def test_a_singular_monomial_cp6_names_the_legendre_basis(backend):
    model = CurvatureModel(Params(n=6))
    x0 = np.r_[0.3, np.zeros(13)]
    with pytest.raises(SimulationError, match='basis="legendre"'):
        simulate(model, t_final=0.2, x0=x0, backend=backend)
    assert CurvatureModel(Params(n=6), basis="legendre").singular_mass_hint == ""
    assert CurvatureModel(Params(n=2)).singular_mass_hint == ""


def test_a_trajectory_prints_in_one_short_line_and_summarises_itself():
    model = CurvatureModel(Params())
    tr = simulate(model, t_final=0.5, x0=[0.3, 0, 0, 0, 0, 0], dt_out=0.01)
    text = repr(tr)
    assert len(text) < 200 and "\n" not in text
    for part in ("'CP'", f"{len(tr.t)} samples", "t = 0 .. 0.5 s", f"backend = {tr.meta['backend']!r}"):
        assert part in text
    s = tr.summary()
    assert s["n_samples"] == len(tr.t) and s["t_final"] == tr.t[-1] and s["model"] == "CP"
    np.testing.assert_array_equal(s["q_final"], tr.q[-1])
    np.testing.assert_array_equal(s["tip_final"], tr.tip[-1])
    balance = np.abs(tr.energy - tr.energy[0] - (tr.work_in - tr.dissipated))
    assert s["energy_balance_error"] == pytest.approx(balance.max()) and s["energy_balance_error"] < 1e-4
    import json

    json.dumps(s)  # JSON-ready


def test_a_chain_trajectory_prints_in_one_short_line():
    from rsip.mujoco import Chain

    tr = simulate(Chain(Params(), 6), t_final=0.05, x0=[0.3, 0, 0, 0, 0, 0])
    text = repr(tr)
    assert text.startswith("ChainTrajectory(") and len(text) < 200 and "mujoco" in text
    assert tr.summary()["backend"] == "mujoco"
    assert math.isfinite(tr.summary()["energy_balance_error"])
