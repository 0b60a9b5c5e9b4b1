"""CP in the shifted-Legendre curvature basis: the same robot in other coordinates.

``CurvatureModel(params, basis="legendre")`` writes ``kappa(s) = sum q_{k+1} P_k(2 s - 1)``; with
``q_monomial = T q_legendre`` (:func:`rsip.models.cp.legendre_to_monomial`) every term must be the
monomial model's pulled back, ``M_L = T^T M T``, ``c_L = T^T c``, ``G_L = T^T G``, ``K_L = T^T K T``,
and every coordinate-free quantity (tip, backbone, energies, the blue-sky angle, trajectories)
must be equal.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import legendre as npleg

from rsip import Params, simulate
from rsip.analysis import critical_angle
from rsip.control import CollocatedPFL
from rsip.errors import SimulationError
from rsip.models.cp import CurvatureModel, legendre_to_monomial, shape_functions
from rsip.references import step_reference


def _pair(n, **kw):
    p = Params(n=n, **kw)
    return CurvatureModel(p), CurvatureModel(p, basis="legendre")


def test_transform_is_the_legendre_polynomials():
    # column k+1 of T: P_k(2 s - 1) in powers of s, checked at random s against numpy's legval
    n = 6
    T = legendre_to_monomial(n)
    s = np.random.default_rng(0).uniform(0, 1, 50)
    for k in range(n):
        c = np.zeros(k + 1)
        c[k] = 1.0
        np.testing.assert_allclose(np.polyval(T[1:, k + 1][::-1], s), npleg.legval(2 * s - 1, c), atol=1e-12)
    assert T[0, 0] == 1.0 and not T[0, 1:].any() and not T[1:, 0].any()


def test_shape_functions_integrate_the_basis():
    # Phi_{k+1}(s) = int_0^s P_k(2 u - 1) du, by a 40-point Gauss rule on [0, s]
    n = 7
    s = np.array([0.0, 0.13, 0.5, 0.77, 1.0])
    Phi = shape_functions("legendre", n, s)
    x, w = npleg.leggauss(40)
    for j, sj in enumerate(s):
        u = 0.5 * sj * (x + 1.0)
        for k in range(n):
            c = np.zeros(k + 1)
            c[k] = 1.0
            ref = 0.5 * sj * np.sum(w * npleg.legval(2 * u - 1, c))
            assert Phi[j, k + 1] == pytest.approx(ref, abs=1e-14)
    # the rod's end: int_0^1 P_k = 0 for k >= 1
    np.testing.assert_allclose(Phi[-1], np.r_[1.0, 1.0, np.zeros(n - 1)], atol=1e-15)


@pytest.mark.parametrize("n", [2, 3, 4, 6])
@pytest.mark.parametrize("rho", [0.0, 0.2])
def test_terms_are_the_monomial_terms_pulled_back(n, rho):
    mono, leg = _pair(n, rho=rho, dm=0.1)
    T = legendre_to_monomial(n)
    rng = np.random.default_rng(n)
    ql, qdl = rng.normal(size=(4, n + 1)), rng.normal(size=(4, n + 1))
    qm, qdm = leg.monomial_coordinates(ql), leg.monomial_coordinates(qdl)
    np.testing.assert_allclose(leg.from_monomial(qm), ql, atol=1e-12)
    Ml, cl, Gl = leg.dynamics_terms(ql, qdl)
    Mm, cm, Gm = mono.dynamics_terms(qm, qdm)
    tol = 1e-12 * 10 ** (n - 2)  # T's entries grow like 4^n: the monomial side loses the digits
    np.testing.assert_allclose(Ml, np.einsum("ji,bjk,kl->bil", T, Mm, T), rtol=tol, atol=tol * np.abs(Ml).max())
    np.testing.assert_allclose(Gl, Gm @ T, rtol=tol, atol=tol * np.abs(Gl).max())
    np.testing.assert_allclose(cl, cm @ T, rtol=tol, atol=tol * np.abs(cl).max())
    np.testing.assert_allclose(leg.stiffness_matrix(), T.T @ mono.stiffness_matrix() @ T, atol=tol)
    np.testing.assert_allclose(leg.damping_matrix(), T.T @ mono.damping_matrix() @ T, atol=tol)
    np.testing.assert_allclose(leg.backbone(ql, [0.2, 0.6, 1.0]), mono.backbone(qm, [0.2, 0.6, 1.0]), atol=1e-13)
    np.testing.assert_allclose(leg.potential_energy(ql), mono.potential_energy(qm), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(leg.kinetic_energy(ql, qdl), mono.kinetic_energy(qm, qdm), rtol=1e-10)


def test_stiffness_and_damping_are_diagonal():
    _, leg = _pair(5)
    K, D = leg.stiffness_matrix(), leg.damping_matrix()
    p = leg.params
    np.testing.assert_allclose(np.diag(K)[1:], p.k / (2 * np.arange(5) + 1), rtol=1e-15)
    np.testing.assert_allclose(np.diag(D)[1:], p.beta / (2 * np.arange(5) + 1), rtol=1e-15)
    assert not (K - np.diag(np.diag(K))).any() and not (D - np.diag(np.diag(D))).any()


def test_the_mass_matrix_is_far_better_conditioned():
    # the reason for the basis: the monomial Gram matrix is Hilbert-like
    mono, leg = _pair(6)
    ql = np.r_[0.2, -1.0, 0.5, np.zeros(4)]
    c_leg = np.linalg.cond(leg.regularized.mass_matrix(ql))
    c_mono = np.linalg.cond(mono.regularized.mass_matrix(leg.monomial_coordinates(ql)))
    assert c_leg < 1e10 < 1e14 < c_mono


@pytest.mark.parametrize("n", [2, 3, 5])
def test_blue_sky_angle_does_not_depend_on_the_basis(n):
    mono, leg = _pair(n)
    assert critical_angle(leg, dm=0.0) == pytest.approx(critical_angle(mono, dm=0.0), abs=1e-9)


@pytest.mark.parametrize("n", [2, 3])
def test_trajectories_agree_between_bases(n):
    # from the same physical state: open loop to rounding; under each basis's own PFL (the same
    # law: the Schur complement is invariant under a change of the passive coordinates) to 1e-9 m
    # at n = 2 and to 1e-4 m at n = 3, where the monomial M22 (cond ~4e5 against ~1e4) costs digits
    mono, leg = _pair(n)
    ref = step_reference(amplitude=0.5, t_step=0.2)
    xl = np.r_[np.r_[0.1, -1.5, 0.8, -0.3][: n + 1], np.zeros(n + 1)]
    xm = np.r_[leg.monomial_coordinates(xl[: n + 1]), np.zeros(n + 1)]
    kw = dict(t_final=2.0, dt_out=0.05, rtol=1e-10, atol=1e-12, backend="compiled")
    np.testing.assert_allclose(simulate(leg, x0=xl, **kw).tip, simulate(mono, x0=xm, **kw).tip, atol=1e-9)
    trl = simulate(leg, x0=xl, controller=CollocatedPFL(leg, reference=ref, kp=10.0, kd=math.sqrt(21)), **kw)
    trm = simulate(mono, x0=xm, controller=CollocatedPFL(mono, reference=ref, kp=10.0, kd=math.sqrt(21)),
                   **kw)
    tol = 1e-9 if n == 2 else 1e-4
    np.testing.assert_allclose(trl.tip, trm.tip, atol=tol)
    np.testing.assert_allclose(leg.monomial_coordinates(trl.q), trm.q, atol=100 * tol)


def test_cp6_simulates_in_the_legendre_basis_only():
    mono, leg = _pair(6)
    ref = step_reference(amplitude=0.5, t_step=0.2)
    xl = np.r_[0.1, -1.5, 0.3, np.zeros(4), np.zeros(7)]
    tr = simulate(leg, x0=xl, t_final=1.0,
                  controller=CollocatedPFL(leg, reference=ref, kp=10.0, kd=math.sqrt(21)), backend="compiled")
    assert np.all(np.isfinite(tr.q)) and abs(tr.q[-1, 0] - 0.5) < 0.1
    xm = np.r_[leg.monomial_coordinates(xl[:7]), np.zeros(7)]
    with pytest.raises(SimulationError, match="singular|step size"):
        simulate(mono, x0=xm, t_final=1.0,
                 controller=CollocatedPFL(mono, reference=ref, kp=10.0, kd=math.sqrt(21)), backend="compiled")


def test_bad_bases_are_refused():
    # a controller in the other basis is converted, not refused (tests/test_seams_control.py)
    with pytest.raises(ValueError, match="basis must be one of"):
        CurvatureModel(Params(n=3), basis="chebyshev")
    with pytest.raises(ValueError, match="route='quadrature'"):
        CurvatureModel(Params(n=2), basis="legendre", route="closed_form")


def test_branches_and_snaps_read_the_base_curvature():
    # the branch label is the sign of theta_0 = kappa(0); in the Legendre basis that is
    # sum_k (-1)^k q_{k+1}, not q[1] (the mean curvature): the same rest state and the same snap
    from rsip.planning import detect_snaps
    from rsip.planning.pick_place import equilibrium_state
    from rsip.scenario import load_scenario

    mono, leg = _pair(3)
    q = np.array([0.3, 1.0, -4.0, 2.0])
    assert leg.base_curvature(q) == pytest.approx(leg.monomial_coordinates(q)[1], abs=1e-14)
    assert mono.base_curvature(q) == q[1]
    sc = load_scenario("fig5_step")
    snaps = {}
    for m in (mono, leg):
        x0 = equilibrium_state(m, 0.0, branch=-1)
        np.testing.assert_allclose(m.tip_position(x0[:4]), mono.tip_position(equilibrium_state(mono, 0.0, branch=-1)[:4]),
                                   atol=1e-9)
        tr = simulate(m, x0=x0, controller=sc.build_controller(m), t_final=20.0, dt_out=0.01,
                      backend="compiled")
        snaps[m.basis] = [e.time for e in detect_snaps(tr)]
    assert len(snaps["legendre"]) == len(snaps["monomial"]) == 1
    assert snaps["legendre"][0] == pytest.approx(snaps["monomial"][0], abs=2e-3)
