"""Curvature Parametrization: accuracy, identities, limits, energy balance (paper Section III-A)."""

from __future__ import annotations

import dataclasses

import mpmath
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq
from tolerances import ENERGY_REL, FD_REL, MODEL_ABS, MODEL_REL, REG_REFINE_TIP

from rsip import CurvatureModel, NumericalError, Params, simulate

P = Params()
CP = CurvatureModel(P)
CF = CurvatureModel(P, route="closed_form")


def mp_moments(q, kmax, dps=30):
    """int_0^1 v^k (cos, sin)(alpha(v)) dv by mpmath at ``dps`` digits (independent route)."""
    with mpmath.workdps(dps):
        th = [mpmath.mpf(float(x)) for x in q]

        def alpha(v):
            return th[0] + sum(th[i + 1] * v ** (i + 1) / (i + 1) for i in range(len(th) - 1))

        pts = np.linspace(0, 1, 17).tolist()
        ic = [float(mpmath.quad(lambda v: v**k * mpmath.cos(alpha(v)), pts)) for k in range(kmax + 1)]
        is_ = [float(mpmath.quad(lambda v: v**k * mpmath.sin(alpha(v)), pts)) for k in range(kmax + 1)]
    return np.array(ic), np.array(is_)


def mp_reference(q, p=P):
    """M, G, tip from mpmath moments (tip-mass model)."""
    n = len(q) - 1
    Ic, Is = mp_moments(q, 2 * n)
    e = np.arange(n + 1)
    c = np.maximum(e, 1).astype(float)
    J = -p.L * np.stack([Ic[e] / c, Is[e] / c])
    a = 1.0 / c
    mt = p.m + p.dm
    M = mt * (J.T @ J + p.D**2 / 12 * np.outer(a, a))
    G = mt * p.g * J.T @ np.array([np.sin(p.phi), np.cos(p.phi)])
    tip = p.L * np.array([-Is[0], Ic[0]])
    return M, G, tip


def assert_close(a, b, rel=MODEL_REL, abs_=MODEL_ABS):
    scale = np.max(np.abs(b))
    np.testing.assert_allclose(a, b, rtol=rel, atol=abs_ + rel * scale)


@pytest.mark.parametrize("seed", range(6))
def test_default_route_matches_mpmath_large_angles(seed):
    q = np.random.default_rng(seed).uniform(-30, 30, 3)
    M, G, tip = mp_reference(q)
    assert_close(CP.mass_matrix(q), M)
    assert_close(CP.gravity(q), G)
    assert_close(CP.tip_position(q), tip)


@pytest.mark.parametrize(
    "q", [[0.0, 0.0, 0.0], [0.4, 1e-12, -1e-13], [-1.0, -3e-9, 2e-8], [0.2, 0.0, -1e-7], [0.0, 5e-6, -1e-9]]
)
def test_default_route_exact_near_straight(q):
    q = np.array(q)
    M, G, tip = mp_reference(q)
    assert np.all(np.isfinite(CP.mass_matrix(q)))
    assert_close(CP.mass_matrix(q), M)
    assert_close(CP.gravity(q), G)
    assert_close(CP.tip_position(q), tip)


def test_general_polynomial_order_matches_mpmath():
    p = Params(n=4)
    model = CurvatureModel(p)
    q = np.random.default_rng(3).uniform(-8, 8, 5)
    M, G, tip = mp_reference(q, p)
    assert_close(model.mass_matrix(q), M)
    assert_close(model.gravity(q), G)


def test_sign_is_kept_for_tiny_curvature():
    # a clamp to +1e-5 would bend both rods the same way
    qa, qb = np.array([0.0, 0.0, 1e-9]), np.array([0.0, 0.0, -1e-9])
    xa, xb = CP.tip_position(qa)[0], CP.tip_position(qb)[0]
    assert xa == pytest.approx(-xb, rel=1e-9) and xa < 0 < xb


def test_closed_form_agrees_where_sound():
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = np.array([rng.uniform(-3, 3), rng.uniform(-5, 5), rng.choice([-1, 1]) * rng.uniform(0.5, 5)])
        assert_close(CF.mass_matrix(q), CP.mass_matrix(q), rel=1e-9, abs_=1e-11)
        assert_close(CF.gravity(q), CP.gravity(q), rel=1e-9, abs_=1e-11)
        assert_close(CF.backbone(q, [0.3, 1.0]), CP.backbone(q, [0.3, 1.0]), rel=1e-9, abs_=1e-12)


def test_closed_form_breaks_down_near_straight():
    """The paper's route loses digits as theta_1 -> 0 (and drops the sign under the clamp)."""
    errs = []
    for t1 in [1e-1, 1e-3, 1e-4]:
        q = np.array([0.1, 0.5, t1])
        errs.append(np.max(np.abs(CF.mass_matrix(q) - CP.mass_matrix(q))))
    assert errs[0] < 1e-12
    assert errs[-1] > 1e3 * errs[0]  # cancellation grows as 1 / theta_1^k
    q = np.array([0.0, 0.0, -1e-9])
    assert np.sign(CF.tip_position(q)[0]) != np.sign(CP.tip_position(q)[0])


def test_eq34_hessians():
    """Eq. (34): Hessian of gravity + elastic potential at q = 0 (unstable) and q = [pi, 0, 0]."""
    Lgm = P.L * P.g * P.m
    k = P.k
    H0 = np.array(
        [[-Lgm, -Lgm / 2, -Lgm / 6], [-Lgm / 2, k - Lgm / 3, k / 2 - Lgm / 8], [-Lgm / 6, k / 2 - Lgm / 8, k / 3 - Lgm / 20]]
    )
    Hpi = H0.copy()
    Hpi[np.abs(H0) > 0] = np.array(
        [[Lgm, Lgm / 2, Lgm / 6], [Lgm / 2, k + Lgm / 3, k / 2 + Lgm / 8], [Lgm / 6, k / 2 + Lgm / 8, k / 3 + Lgm / 20]]
    )[np.abs(H0) > 0]
    # the closed form sits on its clamp theta_1 = 1e-5 here, hence its looser tolerance
    for model, tol in ((CP, 1e-12), (CF, 1e-4)):
        np.testing.assert_allclose(model.potential_hessian(np.zeros(3)), H0, atol=tol)
        np.testing.assert_allclose(model.potential_hessian(np.array([np.pi, 0, 0])), Hpi, atol=tol)
    assert np.linalg.eigvalsh(H0).min() < 0 < np.linalg.eigvalsh(Hpi).min()


def test_straight_rod_and_constant_curvature():
    s = np.linspace(0, 1, 11)
    pts = CP.backbone(np.zeros(3), s)
    np.testing.assert_allclose(pts, np.stack([0 * s, P.L * s], axis=-1), atol=1e-15)
    th0 = 2.0  # circle of radius L / th0, centred at (-L/th0, 0)
    pts = CP.backbone(np.array([0.0, th0, 0.0]), s)
    r = np.hypot(pts[:, 0] + P.L / th0, pts[:, 1])
    np.testing.assert_allclose(r, P.L / th0, rtol=1e-13)
    theta_r = 0.7  # the base angle rotates the whole rod
    R = np.array([[np.cos(theta_r), -np.sin(theta_r)], [np.sin(theta_r), np.cos(theta_r)]])
    np.testing.assert_allclose(CP.backbone(np.array([theta_r, th0, 0.0]), s), pts @ R.T, atol=1e-14)


def test_section_points_eq6():
    q = np.array([0.3, 1.0, -0.5])
    sp = CP.section_points(q, [1.0], [-0.5, 0.0, 0.5])[0]
    assert np.linalg.norm(sp[2] - sp[0]) == pytest.approx(P.D)
    np.testing.assert_allclose(sp[1], CP.tip_position(q), atol=1e-15)
    tangent = np.array([-np.sin(CP.orientation(q, [1.0])[0]), np.cos(CP.orientation(q, [1.0])[0])])
    assert abs((sp[2] - sp[0]) @ tangent) < 1e-14


def test_mass_matrix_singular_on_curve_through_origin():
    M0 = CP.mass_matrix(np.zeros(3))
    w, V = np.linalg.eigh(M0)
    v = V[:, 0] / V[0, 0]
    np.testing.assert_allclose(v, [1, -4, 6], atol=1e-9)
    assert w[0] < 1e-14 * w[-1]
    # det M = m_t^2 I_t det(B)^2 >= 0 (I_t = m_t D^2 / 12): it is det B (tip_singularity) that
    # changes sign across the singular curve theta_1 ~ -2.5 theta_0 near the origin, and det M
    # that vanishes there, against its size off the curve
    def q_of(t1):
        return np.array([0.0, 0.01, t1])

    s = [float(CP.tip_singularity(q_of(t1))) for t1 in (-0.02, -0.03)]
    assert s[0] * s[1] < 0
    t1_star = brentq(lambda t1: float(CP.tip_singularity(q_of(t1))), -0.03, -0.02, xtol=1e-15)
    assert t1_star == pytest.approx(-2.5 * 0.01, abs=1e-6)
    off = np.linalg.det(CP.mass_matrix(q_of(0.03)))
    assert off > 1e-12
    assert abs(np.linalg.det(CP.mass_matrix(q_of(t1_star)))) < 1e-8 * off
    c = (P.m + P.dm) ** 3 * P.D**2 / 12.0
    for t1 in (-0.02, -0.03, 0.03, 0.5):
        d = np.linalg.det(CP.mass_matrix(q_of(t1)))
        assert d > 0.0 and d == pytest.approx(c * float(CP.tip_singularity(q_of(t1))) ** 2, rel=1e-6)
    # the physical rod density makes it positive definite
    rod = CurvatureModel(Params(rho=0.1))
    assert np.linalg.eigvalsh(rod.mass_matrix(np.zeros(3))).min() > 1e-6
    with pytest.raises(NumericalError):
        CurvatureModel(P, regularization=0.0).forward_dynamics(np.zeros(3), np.zeros(3), 0.0)


states = st.tuples(*[st.floats(-4, 4) for _ in range(3)])
rates = st.tuples(*[st.floats(-3, 3) for _ in range(3)])


@pytest.mark.parametrize("model", [CP, CurvatureModel(Params(rho=0.3, dm=0.2)), CP.regularized],
                         ids=["tip", "rod", "regularized"])
@settings(max_examples=25, deadline=None)
@given(q=states, qd=rates)
def test_identities(model, q, qd):
    q, qd = np.array(q), np.array(qd)
    M = model.mass_matrix(q)
    np.testing.assert_allclose(M, M.T, atol=1e-14)
    assert np.linalg.eigvalsh(M).min() > -1e-12 * np.abs(M).max()
    h = 1e-6
    Mdot = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
    S = Mdot - 2 * model.coriolis_matrix(q, qd)
    np.testing.assert_allclose(S, -S.T, atol=FD_REL * (1 + np.abs(Mdot).max()))
    G = model.gravity(q)
    gradU = np.array([(model.gravity_potential(q + h * e) - model.gravity_potential(q - h * e)) / (2 * h)
                      for e in np.eye(3)])
    np.testing.assert_allclose(G, gradU, atol=FD_REL * (1 + np.abs(G).max()))
    dG = np.array([(model.gravity(q + h * e) - model.gravity(q - h * e)) / (2 * h) for e in np.eye(3)]).T
    np.testing.assert_allclose(model.gravity_jacobian(q), dG, atol=FD_REL * (1 + np.abs(dG).max()))
    T = model.kinetic_energy(q, qd)
    assert T == pytest.approx(0.5 * qd @ M @ qd, rel=1e-12, abs=1e-15)


def test_batches_match_single_states():
    rng = np.random.default_rng(0)
    q, qd, tau = rng.normal(size=(4, 5, 3)), rng.normal(size=(4, 5, 3)), rng.normal(size=(4, 5))
    for model in (CP, CurvatureModel(Params(rho=0.2))):
        Mb, Cb, Gb = model.mass_matrix(q), model.coriolis_matrix(q, qd), model.gravity(q)
        Fb = model.forward_dynamics(q, qd, tau)
        Bb = model.backbone(q, [0.0, 0.5, 1.0])
        assert Mb.shape == (4, 5, 3, 3) and Fb.shape == (4, 5, 3) and Bb.shape == (4, 5, 3, 2)
        i, j = 2, 3
        np.testing.assert_allclose(Mb[i, j], model.mass_matrix(q[i, j]), atol=1e-14)
        np.testing.assert_allclose(Cb[i, j], model.coriolis_matrix(q[i, j], qd[i, j]), atol=1e-14)
        np.testing.assert_allclose(Gb[i, j], model.gravity(q[i, j]), atol=1e-14)
        np.testing.assert_allclose(Fb[i, j], model.forward_dynamics(q[i, j], qd[i, j], tau[i, j]), rtol=1e-10)
        np.testing.assert_allclose(Bb[i, j], model.backbone(q[i, j], [0.0, 0.5, 1.0]), atol=1e-15)


def test_forward_dynamics_solves_equation_of_motion():
    rng = np.random.default_rng(5)
    model = CurvatureModel(Params(rho=0.2, dm=0.1))
    q, qd, tau = rng.normal(size=3), rng.normal(size=3), 0.7
    qdd = model.forward_dynamics(q, qd, tau)
    lhs = (model.mass_matrix(q) @ qdd + model.coriolis_matrix(q, qd) @ qd + model.gravity(q)
           + model.stiffness_matrix() @ q + model.damping_matrix() @ qd)
    np.testing.assert_allclose(lhs, model.input_matrix()[:, 0] * tau, atol=1e-11)


def test_soft_actuators_input_field_eq14():
    model = CurvatureModel(P, actuators=[0.5, 1.0])
    A = model.input_matrix()
    np.testing.assert_allclose(A[:, 0], [1, 0, 0])
    np.testing.assert_allclose(A[:, 1], [1, 0.5, 0.125])
    np.testing.assert_allclose(A[:, 2], [1, 1, 0.5])
    # A_R(s) is the transposed orientation Jacobian: alpha_dot(s) = A_R(s)^T qd
    qd = np.array([0.3, -1.0, 2.0])
    assert A[:, 1] @ qd == pytest.approx((model.orientation(qd, [0.5]))[0])


def test_stiffness_and_damping_eq13():
    np.testing.assert_allclose(CP.stiffness_matrix(), [[0, 0, 0], [0, 1, 0.5], [0, 0.5, 1 / 3]])
    np.testing.assert_allclose(CP.damping_matrix(), [[0.5, 0, 0], [0, 0.1, 0.05], [0, 0.05, 0.1 / 3]])


def test_energy_conserved_without_damping():
    # undamped and with a real rod mass the system is not stiff: an explicit 8th-order method
    p = Params(beta=0.0, beta_r=0.0, rho=1.0, m=0.2, D=0.2)
    model = CurvatureModel(p)
    x0 = np.array([0.3, 0.5, -0.4, 0.0, 0.0, 0.0])
    tr = simulate(model, t_final=10.0, x0=x0, method="DOP853", rtol=1e-10, atol=1e-11, dt_out=0.05)
    E = tr.energy
    scale = np.max(np.abs(tr.kinetic)) + np.max(np.abs(tr.potential))
    assert np.max(np.abs(E - E[0])) < ENERGY_REL * scale
    assert np.max(tr.kinetic) > 1.0  # the rod really moved
    assert np.all(tr.dissipated == 0.0)


def test_energy_drop_equals_dissipation():
    tr = simulate(CP, t_final=4.0, x0=np.array([0.3, 0, 0, 0, 0, 0]), dt_out=0.002)
    dE = tr.energy - tr.energy[0]
    np.testing.assert_allclose(dE, tr.work_in - tr.dissipated, atol=1e-6 * np.abs(dE).max())
    # independent route: trapezoid of the sampled dissipated power
    Dm = CP.regularized.damping_matrix()
    pw = np.einsum("ti,ij,tj->t", tr.qd, Dm, tr.qd)
    trap = np.concatenate([[0], np.cumsum((pw[1:] + pw[:-1]) / 2 * np.diff(tr.t))])
    np.testing.assert_allclose(trap, tr.dissipated, atol=2e-3 * tr.dissipated[-1])
    assert tr.dissipated[-1] > 1.0


def test_regularization_refined_through_singular_curve():
    """A fall from the upright crosses det M = 0 of the tip-mass model; refining the rod
    regularisation 10x changes the tip path by < 1e-3 m."""
    x0 = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    a = simulate(CP, t_final=4.0, x0=x0, dt_out=0.01, rtol=1e-7, atol=1e-9)
    b = simulate(CurvatureModel(P, regularization=CP.regularization / 10), t_final=4.0, x0=x0, dt_out=0.01,
                 rtol=1e-7, atol=1e-9)
    det = CP.tip_singularity(a.q)  # det M = m^2 I det(.)^2 >= 0 only touches zero; this changes sign
    crossings = np.count_nonzero(np.diff(np.sign(det)) != 0)
    assert crossings >= 2
    # det M = m^3 D^2 / 12 det(.)^2, with np.linalg.det's rounding as the floor: an LU solve is the
    # determinant of M + E, ||E|| <= 3 eps ||M||, which moves it by up to ||adj M|| ||E|| =
    # 3 eps s1^2 s2 (s the singular values of M): ~1e-19 here, under det M from the second sample
    M = CP.mass_matrix(a.q[:50])
    s = np.linalg.svd(M, compute_uv=False)
    floor = 3 * np.finfo(float).eps * s[:, 0] ** 2 * s[:, 1]
    err = np.abs(np.linalg.det(M) - P.m**3 * P.D**2 / 12 * det[:50] ** 2)
    assert np.all(err <= 1e-8 * P.m**3 * P.D**2 / 12 * det[:50] ** 2 + floor)
    assert np.max(np.linalg.norm(a.tip - b.tip, axis=1)) < REG_REFINE_TIP


def test_params_validation():
    with pytest.raises(ValueError, match="Params.L"):
        Params(L=-1.0)
    with pytest.raises(ValueError, match="Params.k"):
        Params(k=float("nan"))
    with pytest.raises(ValueError, match="Params.n"):
        Params(n=0)
    with pytest.raises(ValueError, match="Params.m"):
        dataclasses.replace(P, m="heavy")
    with pytest.raises(ValueError, match="route"):
        CurvatureModel(P, route="fresnel")
    with pytest.raises(ValueError, match="closed_form"):
        CurvatureModel(Params(n=3), route="closed_form")
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        CP.mass_matrix(np.zeros(2))
    with pytest.raises(ValueError, match="dm"):
        CP.gravity(np.zeros(3), dm=-2.0)
    with pytest.raises(ValueError, match=r"s must lie"):
        CP.backbone(np.zeros(3), [1.5])


def test_paper_sp_material_mapping():
    assert P.youngs_modulus == pytest.approx(0.2037e6, rel=1e-3)
    assert P.material_damping == pytest.approx(0.0067906e6, rel=1e-4)
