"""Robustness of the models, parameters and analysis at the edges of their input:
strongly curved states, huge payloads, mixed or empty batches, non-finite input."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import legendre

from rsip.analysis import equilibria as eq
from rsip.errors import NumericalError
from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel
from rsip.params import PAPER, Params, validate_payload


def _reference_gravity(q, *, panels: int = 2000, per_panel: int = 16) -> np.ndarray:
    """CP gravity of the tip-mass rod (eq. 12) by a plain, very fine composite Gauss rule."""
    x, w = legendre.leggauss(per_panel)
    h = 1.0 / panels
    s = ((np.arange(panels)[:, None] + (x + 1.0) / 2.0) * h).ravel()
    ws = np.tile(w * h / 2.0, panels)
    Phi = np.stack([np.ones_like(s), s, s**2 / 2.0], axis=-1)
    return -PAPER.g * PAPER.L * PAPER.tip_mass * ((ws * np.sin(Phi @ q)) @ Phi)


STRONG = np.array([[0.1, 0.5, 300.0], [0.1, -400.0, 800.0], [-2.0, 175.0, -160.0]])


# --- 1. strongly curved states ---------------------------------------------------------------
def test_cp_resolves_strongly_curved_states():
    cp = CurvatureModel()
    for q in STRONG:
        assert cp.panel_phase(q) > cp.phase_limit  # beyond the default nodes
        G = cp.gravity(q)
        np.testing.assert_allclose(G, _reference_gravity(q), rtol=0, atol=1e-11)


def test_cp_refined_agrees_with_a_fine_sp_and_batches_mix_levels():
    cp = CurvatureModel()
    sp = StrainModel(intervals=256)
    Q = np.concatenate([STRONG, [[0.3, 1.0, -2.0]]])
    M, c, G = cp.dynamics_terms(Q, np.ones_like(Q))
    for i, q in enumerate(Q):  # the grouped batch equals the states one by one
        Mi, ci, Gi = cp.dynamics_terms(q, np.ones(3))
        np.testing.assert_allclose(M[i], Mi, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(G[i], Gi, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(G, sp.gravity(Q), rtol=0, atol=1e-8)
    np.testing.assert_allclose(M, sp.mass_matrix(Q), rtol=0, atol=1e-8)
    # the regularized clone keeps its lumped masses at the original panel ends
    reg = cp.regularized
    np.testing.assert_allclose(reg.mass_matrix(STRONG[0]), sp.regularized.mass_matrix(STRONG[0]), atol=1e-8)


def test_cp_default_states_unchanged_bit_for_bit():
    cp = CurvatureModel()
    rng = np.random.default_rng(5)
    Q = rng.uniform(-10, 10, (50, 3))
    assert np.all(cp.panel_phase(Q) <= cp.phase_limit)
    G = cp._terms(Q, None, None, need=("G",))[0]  # the unwrapped evaluation
    np.testing.assert_array_equal(cp.gravity(Q), G)


@pytest.mark.parametrize("q", [[0.0, 0.0, 1e6], [0.0, 1e6, 0.0], [2e6, 0.0, 0.0]])
def test_cp_refuses_states_beyond_the_refinement_cap(q):
    cp = CurvatureModel()
    with pytest.raises(NumericalError, match="outside CP's validated range") as info:
        cp.mass_matrix(np.array(q))
    np.testing.assert_array_equal(info.value.state, q)
    assert not cp.state_range_mask(np.array(q))


def test_sp_detects_the_magnus_resolution_limit():
    sp = StrainModel()
    q = np.array([0.0, 0.0, 1e6])
    with pytest.raises(NumericalError, match="Magnus step"):
        sp.mass_matrix(q)
    with pytest.raises(NumericalError, match="Magnus step"):
        sp.gravity(STRONG[0])
    assert sp.step_angle(STRONG[0]) > sp.phase_limit
    # a finer grid resolves it (and agrees with CP)
    fine = StrainModel(intervals=256)
    np.testing.assert_allclose(fine.gravity(STRONG[0]), _reference_gravity(STRONG[0]), atol=1e-8)


def test_range_helpers_for_the_compiled_path():
    cp, sp = CurvatureModel(), StrainModel()
    Q = np.array([[0.0, 1.0, 2.0], STRONG[0]])
    np.testing.assert_array_equal(cp.state_range_mask(Q, compiled=True), [True, False])
    np.testing.assert_array_equal(cp.state_range_mask(Q), [True, True])  # the numpy route refines
    np.testing.assert_array_equal(sp.state_range_mask(Q, compiled=True), [True, False])
    with pytest.raises(NumericalError, match=r"q\[1\]"):
        cp.check_state_range(Q, compiled=True)
    cp.check_state_range(Q)
    # the linear-form description the kernels can evaluate
    ph = np.max(np.abs(Q) @ cp.phase_weights.T, axis=-1)
    np.testing.assert_array_equal(ph <= cp.phase_limit, [True, False])


def test_forward_dynamics_auto_falls_back_to_the_resolved_numpy_route():
    cp = CurvatureModel()
    q, qd = STRONG[0], np.zeros(3)
    a = cp.forward_dynamics(q, qd, 0.0, backend="numpy")
    np.testing.assert_array_equal(cp.forward_dynamics(q, qd, 0.0), a)


def test_analysis_refuses_huge_payloads_before_any_work():
    cp = CurvatureModel()
    for dm in (1e3, 1e6):
        with pytest.raises(ValueError, match="load ratio"):
            eq.zero_dynamics_equilibria(cp, 0.0, dm=dm)
        with pytest.raises(ValueError, match=r"dm = .* kg"):
            eq.critical_angle(cp, dm=dm)
    with pytest.raises(ValueError, match="load ratio"):
        eq.critical_angle_map(cp, [0.0, 50.0])


@pytest.mark.slow
def test_analysis_at_the_validated_load_cp_matches_sp():
    """At the top of the validated range (dm = 10 kg, load ratio 108) CP and SP give the same folds."""
    a = eq.critical_angle(CurvatureModel(), dm=10.0)
    b = eq.critical_angle(StrainModel(), dm=10.0)
    assert abs(a - b) < 1e-9


# --- 2., 3. shapes and non-finite input ----------------------------------------------------------
MODELS = [CurvatureModel(), StrainModel(), CurvatureModel(Params(rho=0.2)), StrainModel(formulation="se3")]


@pytest.mark.parametrize("model", MODELS, ids=["CP", "SP", "CP-rod", "SP-se3"])
def test_mixed_batch_shapes_are_named(model):
    q, qd = np.zeros((5, 3)), np.zeros((4, 3))
    calls = [
        lambda: model.coriolis_matrix(q, qd),
        lambda: model.dynamics_terms(q, qd),
        lambda: model.cached_terms(q, qd),
        lambda: model.forward_dynamics(q, qd, np.zeros(5), backend="numpy"),
        lambda: model.forward_dynamics(q, qd, np.zeros(5)),
        lambda: model.kinetic_energy(q, qd),
        lambda: model.generalized_force(q, qd, np.zeros(5)),
    ]
    for f in calls:
        with pytest.raises(ValueError, match=r"q \(5, 3\) and qd \(4, 3\)"):
            f()
    with pytest.raises(ValueError, match=r"tau \(3,\)"):
        model.generalized_force(q, q, np.zeros(3))


@pytest.mark.parametrize("model", MODELS[:2], ids=["CP", "SP"])
def test_non_finite_input_is_named_before_the_mass_matrix(model):
    q = np.zeros(3)
    q[2] = np.nan
    with pytest.raises(ValueError, match=r"q contains a non-finite value at index 2"):
        model.forward_dynamics(q, np.zeros(3), 0.0)
    with pytest.raises(ValueError, match=r"qd contains a non-finite value at index \(1, 0\)"):
        qd = np.array([[0, 0, 0], [np.inf, 0, 0]])
        model.forward_dynamics(np.zeros((2, 3)), qd, np.zeros(2), backend="numpy")
    with pytest.raises(ValueError, match=r"tau contains a non-finite value"):
        model.forward_dynamics(np.zeros(3), np.zeros(3), np.nan, backend="numpy")


# --- 4. empty batches -------------------------------------------------------------------------
@pytest.mark.parametrize("model", MODELS, ids=["CP", "SP", "CP-rod", "SP-se3"])
def test_empty_batches_work_on_every_method(model):
    z = np.zeros((0, 3))
    nq = 3
    shapes = {
        "mass_matrix": (model.mass_matrix(z), (0, nq, nq)),
        "coriolis": (model.coriolis_matrix(z, z), (0, nq, nq)),
        "gravity": (model.gravity(z), (0, nq)),
        "gravity_potential": (model.gravity_potential(z), (0,)),
        "kinetic": (model.kinetic_energy(z, z), (0,)),
        "potential": (model.potential_energy(z), (0,)),
        "gravity_jacobian": (model.gravity_jacobian(z), (0, nq, nq)),
        "hessian": (model.potential_hessian(z), (0, nq, nq)),
        "forward_numpy": (model.forward_dynamics(z, z, np.zeros(0), backend="numpy"), (0, nq)),
        "forward": (model.forward_dynamics(z, z, np.zeros(0)), (0, nq)),
        "backbone": (model.backbone(z, [0.0, 0.5]), (0, 2, 2)),
        "tip": (model.tip_position(z), (0, 2)),
        "tip_jacobian": (model.tip_jacobian(z), (0, 2, nq)),
        "force": (model.generalized_force(z, z, np.zeros(0)), (0, nq)),
    }
    M, c, G = model.dynamics_terms(z, z)
    shapes["terms"] = (M, (0, nq, nq))
    for name, (a, shape) in shapes.items():
        assert np.shape(a) == shape, name
    if model.name == "CP" or getattr(model, "formulation", "") == "se2":
        assert model.orientation(z, [0.5]).shape == (0, 1)
        assert model.section_points(z, [0.5], [0.1]).shape == (0, 1, 1, 2)


# --- 5. one payload validator -----------------------------------------------------------------
@pytest.mark.parametrize("dm", [-1.0, -0.5, np.nan, True, 2e6])
def test_payload_validator_is_the_same_everywhere(dm):
    with pytest.raises(ValueError, match="dm"):
        validate_payload(dm)
    with pytest.raises(ValueError, match="dm"):
        Params(dm=dm)
    cp = CurvatureModel()
    for f in (lambda: eq.trace_zero_dynamics(cp, dm=dm), lambda: eq.critical_angle(cp, dm=dm),
              lambda: eq.zero_dynamics_equilibria(cp, 0.0, dm=dm)):
        with pytest.raises(ValueError, match="dm"):
            f()
    if not isinstance(dm, bool):  # a list of payloads is read as floats
        with pytest.raises(ValueError, match="dm"):
            eq.critical_angle_map(cp, [0.0, dm])
    from rsip.planning import pick_place

    with pytest.raises(ValueError, match="dm"):
        pick_place.stable_equilibria(cp, 0.0, dm=dm)
    with pytest.raises(ValueError, match="dm"):
        pick_place.track_branch(cp, np.zeros(3), [0.0], dm=dm)


def test_cli_equilibria_refuses_a_negative_payload(tmp_path, capsys, monkeypatch):
    from rsip.cli import main

    def no_work(*a, **k):  # the check must come before any tracing
        raise AssertionError("the branches were traced")

    monkeypatch.setattr(eq, "_trace_all", no_work)
    assert main(["equilibria", "--dm", "-1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "dm = -1" in err and "valid range [0.0" in err


# --- 6. numpy integers in Params ----------------------------------------------------------------
def test_params_accepts_numpy_integers_only():
    p = Params(n=np.int64(3))
    assert p.n == 3 and type(p.n) is int
    assert CurvatureModel(p).nq == 4
    for bad in (True, np.bool_(True), 2.0, np.float64(2.0), 0, np.int32(0), 9):
        with pytest.raises(ValueError, match="Params.n"):
            Params(n=bad)
