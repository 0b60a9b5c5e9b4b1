"""Strain Parametrization: agreement with CP (eq. 42), identities of the 3D model, closed-form poses.

CP and SP are independent routes to the same planar robot (CP: Gauss-Legendre integrals of the
angle; SP: Magnus products of exponentials on SE(3)), so their agreement is the main check; the 3D
model is checked by identities (symmetry, skew-symmetry of ``Mdot - 2C``, ``G = grad U``, energy).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from rsip import lie
from rsip.models.cp import CurvatureModel
from rsip.models.sp import (
    MODES,
    StrainModel,
    bending_stiffness_from_sp,
    cp_from_sp,
    cp_sp_scaling,
    damping_from_sp,
    material_damping_from_cp,
    params_from_sp,
    sp_from_cp,
    youngs_modulus_from_cp,
)
from rsip.params import Params
from rsip.sim import simulate

# --- tolerances, in one place -------------------------------------------------------------------
REL_CP = 1e-9  # SP vs CP matrices, relative (Frobenius), |theta| <= 10
TIP_TRAJ = 1e-6  # SP vs CP tip over a 10 s open-loop run [m]
SE2_SE3 = 1e-11  # planar formulation vs SE(3) formulation, relative
FD = 1e-6  # identities checked by central differences, relative
ENERGY = 1e-7  # relative energy drift of a conservative 3D run
EXACT = 1e-14  # closed-form poses [m]

THETA_MAX = 10.0
OTHER_L = 0.6


def rel(a, b, floor: float = 1e-300) -> float:
    """Largest relative Frobenius error over the batch, ``|a - b| / max(|b|, floor)``."""
    a, b = np.asarray(a), np.asarray(b)
    n = len(a)
    nb = np.linalg.norm(b.reshape(n, -1), axis=-1)
    return float(np.max(np.linalg.norm((a - b).reshape(n, -1), axis=-1) / np.maximum(nb, floor)))


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(1234)


def cp_states(rng, n=60, nq=3):
    return rng.uniform(-THETA_MAX, THETA_MAX, (n, nq)), rng.uniform(-THETA_MAX, THETA_MAX, (n, nq))


_PAIRS: dict = {}


def pair(L=1.0, rho=0.0, **kw):
    """(CP, SP) for the same robot, cached."""
    key = (L, rho, tuple(sorted(kw.items())))
    if key not in _PAIRS:
        p = Params(L=L, rho=rho, **kw)
        _PAIRS[key] = (CurvatureModel(p), StrainModel(p))
    return _PAIRS[key]


# --- SP == CP (planar bending, eq. 42 corrected for L) ------------------------------------------
@pytest.mark.parametrize("L", [1.0, OTHER_L])
@pytest.mark.parametrize("rho", [0.0, 0.4])
@pytest.mark.parametrize("regularized", [False, True])
def test_matrices_equal_cp(rng, L, rho, regularized):
    cp, sp = pair(L, rho)
    if regularized:
        cp, sp = cp.regularized, sp.regularized
    th, thd = cp_states(rng)
    q, qd = sp_from_cp(th, L), sp_from_cp(thd, L)
    T = cp_sp_scaling(L, 2)
    assert rel(sp.mass_matrix(q), T.T @ cp.mass_matrix(th) @ T) < REL_CP
    assert rel(sp.coriolis_matrix(q, qd), T.T @ cp.coriolis_matrix(th, thd) @ T) < REL_CP
    assert rel(sp.gravity(q), cp.gravity(th) @ T) < REL_CP
    assert rel(sp.gravity_potential(q)[:, None], cp.gravity_potential(th)[:, None]) < REL_CP
    np.testing.assert_allclose(sp.stiffness_matrix(), T.T @ cp.stiffness_matrix() @ T, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(sp.damping_matrix(), T.T @ cp.damping_matrix() @ T, rtol=1e-14, atol=1e-16)
    _M, c, _G = sp.dynamics_terms(q, qd)
    assert rel(c, np.einsum("nij,nj->ni", T.T @ cp.coriolis_matrix(th, thd) @ T, qd)) < REL_CP
    assert rel(sp.tip_position(q), cp.tip_position(th)) < REL_CP


def test_paper_eq42_holds_only_for_unit_length(rng):
    """eq. (42) ``theta_i = L^i q_i`` misses the factor L between per-metre and per-unit-s
    curvature; ``theta_i = L^{i+1} q_i`` is the map (see rsip.models.sp)."""
    cp, sp = pair(OTHER_L)
    th, _ = cp_states(rng, 10)
    paper = th / OTHER_L ** np.array([0.0, 0.0, 1.0])
    assert rel(sp.tip_position(sp_from_cp(th, OTHER_L)), cp.tip_position(th)) < REL_CP
    assert rel(sp.tip_position(paper), cp.tip_position(th)) > 1e-2
    np.testing.assert_allclose(cp_from_sp(sp_from_cp(th, 2.3), 2.3), th, rtol=1e-15)


def test_payload_and_batched_payload(rng):
    cp, sp = pair()
    th, _ = cp_states(rng, 8)
    dm = rng.uniform(0.0, 0.5, 8)
    M_sp = sp.mass_matrix(th, dm=dm)
    for i in range(8):
        np.testing.assert_allclose(M_sp[i], cp.mass_matrix(th[i], dm=dm[i]), rtol=1e-9, atol=1e-12)
    assert rel(sp.gravity(th, dm=0.3), cp.gravity(th, dm=0.3)) < REL_CP
    with pytest.raises(ValueError, match="dm"):
        sp.mass_matrix(th, dm=-2.0)


def test_tip_mass_only_M_is_singular_like_cp():
    """At the straight rod the tip-mass model's null vector is CP's ``[1, -4, 6]`` (PHYSICS.md)."""
    _, sp = pair()
    w = np.linalg.eigh(sp.mass_matrix(np.zeros(3)))[1][:, 0]
    np.testing.assert_allclose(np.abs(w / w[0]), [1.0, 4.0, 6.0], rtol=1e-9)
    assert np.linalg.eigvalsh(sp.regularized.mass_matrix(np.zeros(3)))[0] > 1e-8


def test_gravity_jacobian_matches_cp(rng):
    cp, sp = pair(OTHER_L, 0.4)
    th, _ = cp_states(rng, 5, 3)
    th *= 0.3
    T = cp_sp_scaling(OTHER_L, 2)
    assert rel(sp.gravity_jacobian(sp_from_cp(th, OTHER_L)), T.T @ cp.gravity_jacobian(th) @ T) < FD


def test_actuators_match_cp():
    p = Params(L=OTHER_L)
    cp = CurvatureModel(p, actuators=(0.3, 1.0))
    sp = StrainModel(p, actuators=(0.3, 1.0))
    np.testing.assert_allclose(sp.input_matrix(), cp_sp_scaling(OTHER_L, 2) @ cp.input_matrix(), rtol=1e-14)
    with pytest.raises(ValueError, match="planar"):
        StrainModel(p, modes={"kx": 0, "kz": 1}, actuators=(0.5,))


def test_forward_dynamics_batched_equals_single(rng):
    _, sp = pair(rho=0.2)
    q, qd = rng.uniform(-2, 2, (2, 4, 3))
    tau = rng.uniform(-1, 1, 4)
    batch = sp.forward_dynamics(q, qd, tau)
    for i in range(4):
        # the batch and the single state sum in another order: agreement to rounding, not bits
        np.testing.assert_allclose(batch[i], sp.forward_dynamics(q[i], qd[i], tau[i]), rtol=1e-11, atol=1e-12)


@pytest.mark.slow
def test_open_loop_trajectory_equals_cp():
    """10 s open loop (tip-mass model, both regularized the same way): tips agree to 1e-6 m."""
    cp, sp = pair()
    x0 = np.array([0.3, 1.0, -0.5, 0.0, 0.5, 0.0])
    x0_sp = np.concatenate([sp_from_cp(x0[:3], 1.0), sp_from_cp(x0[3:], 1.0)])

    def torque(t, q, qd):
        return 0.5 * math.sin(2.0 * t)

    tc = simulate(cp, t_final=10.0, x0=x0, controller=torque)
    ts = simulate(sp, t_final=10.0, x0=x0_sp, controller=torque)
    np.testing.assert_array_equal(tc.t, ts.t)
    assert np.max(np.abs(tc.tip - ts.tip)) < TIP_TRAJ
    balance = (ts.energy - ts.energy[0]) - (ts.work_in - ts.dissipated)
    assert np.max(np.abs(balance)) < 1e-6


@pytest.mark.slow
def test_open_loop_trajectory_equals_cp_with_rod_density():
    cp, sp = pair(OTHER_L, 0.4)
    x0 = np.array([-0.2, 0.8, 1.5, 0.3, 0.0, -1.0])
    x0_sp = np.concatenate([sp_from_cp(x0[:3], OTHER_L), sp_from_cp(x0[3:], OTHER_L)])
    tc = simulate(cp, t_final=3.0, x0=x0)
    ts = simulate(sp, t_final=3.0, x0=x0_sp)
    assert np.max(np.abs(tc.tip - ts.tip)) < TIP_TRAJ


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-THETA_MAX, THETA_MAX, allow_nan=False), min_size=6, max_size=6))
def test_property_planar_equals_cp(vals):
    cp, sp = pair(1.0, 0.4)
    th, thd = np.array(vals[:3])[None], np.array(vals[3:])[None]
    assert rel(sp.mass_matrix(th), cp.mass_matrix(th)) < REL_CP
    # C vanishes at special states (straight rod); compare there against the scale of M |qd|
    floor = 1e-3 * np.linalg.norm(cp.mass_matrix(th)) * max(np.abs(thd).max(), 1e-3)
    assert rel(sp.coriolis_matrix(th, thd), cp.coriolis_matrix(th, thd), floor) < REL_CP


# --- planar formulation == SE(3) formulation ------------------------------------------------------
@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"magnus": 2, "intervals": 8, "gauss": 2},
        {"magnus": 4, "intervals": 8, "gauss": 3},
        {"modes": {"kz": 2, "sx": 1, "sy": 0}, "basis": "legendre", "intervals": 4, "gauss": 3},
        {"modes": {"kz": 1, "sy": 1}, "magnus": 6, "intervals": 4, "gauss": 2, "section": "disc"},
    ],
)
def test_planar_formulation_equals_se3_formulation(rng, kw):
    p = Params(rho=0.3, phi=0.4)
    a, b = StrainModel(p, formulation="se2", **kw), StrainModel(p, formulation="se3", **kw)
    assert (a.formulation, b.formulation) == ("se2", "se3")
    q, qd = rng.uniform(-3, 3, (2, 20, a.nq))
    q[:, 3:] *= 0.1  # keep stretch and shear moderate
    assert rel(a.mass_matrix(q), b.mass_matrix(q)) < SE2_SE3
    assert rel(a.coriolis_matrix(q, qd), b.coriolis_matrix(q, qd)) < SE2_SE3
    assert rel(a.gravity(q), b.gravity(q)) < SE2_SE3
    assert rel(a.gravity_potential(q)[:, None], b.gravity_potential(q)[:, None]) < SE2_SE3
    for x, y in zip(a.dynamics_terms(q, qd), b.dynamics_terms(q, qd)):
        assert rel(x, y) < SE2_SE3
    s = np.linspace(0, 1, 7)
    np.testing.assert_allclose(a.pose(q, s), b.pose(q, s), atol=1e-12)


def test_legendre_basis_is_a_change_of_coordinates(rng):
    L = OTHER_L
    p = Params(L=L, rho=0.3)
    mono, leg = StrainModel(p), StrainModel(p, basis="legendre")
    # k_z = a0 + a1 (2 X / L - 1) = (a0 - a1) + (2 a1 / L) X
    Tl = np.array([[1.0, 0, 0], [0, 1.0, -1.0], [0, 0, 2.0 / L]])
    q, qd = rng.uniform(-2, 2, (2, 10, 3))
    qm, qdm = q @ Tl.T, qd @ Tl.T
    assert rel(leg.mass_matrix(q), Tl.T @ mono.mass_matrix(qm) @ Tl) < 1e-10
    assert rel(leg.coriolis_matrix(q, qd), Tl.T @ mono.coriolis_matrix(qm, qdm) @ Tl) < 1e-10
    assert rel(leg.gravity(q), mono.gravity(qm) @ Tl) < 1e-10
    np.testing.assert_allclose(leg.stiffness_matrix(), Tl.T @ mono.stiffness_matrix() @ Tl, atol=1e-14)


# --- 3D identities ------------------------------------------------------------------------------
MODES_3D = {"kx": 1, "ky": 1, "kz": 1, "sx": 0, "sy": 0, "sz": 0}


@pytest.fixture(scope="module")
def model3d():
    p = Params(rho=0.5, m=0.5)
    return StrainModel(p, modes=MODES_3D, gravity_direction=[0.3, -0.8, 0.5], intervals=4, gauss=3, magnus=4)


def states3d(rng, model, n=6):
    q, qd = rng.uniform(-2, 2, (2, n, model.nq))
    q[:, 7:] *= 0.05
    return q, qd


def test_3d_mass_matrix_symmetric_positive_definite(rng, model3d):
    assert model3d.formulation == "se3"
    q, _ = states3d(rng, model3d, 20)
    M = model3d.mass_matrix(q)
    np.testing.assert_allclose(M, np.swapaxes(M, -1, -2), atol=1e-15)
    assert np.all(np.linalg.eigvalsh(M) > 0.0)


def test_3d_mdot_minus_2c_is_skew_and_c_is_christoffel(rng, model3d):
    q, qd = states3d(rng, model3d)
    h = 1e-6
    Md = (model3d.mass_matrix(q + h * qd) - model3d.mass_matrix(q - h * qd)) / (2 * h)
    C = model3d.coriolis_matrix(q, qd)
    N = Md - 2.0 * C
    assert np.abs(N + np.swapaxes(N, -1, -2)).max() < FD * np.abs(Md).max()
    # C is the Christoffel-symbol matrix of M
    n = model3d.nq
    dM = np.stack([(model3d.mass_matrix(q[0] + h * e) - model3d.mass_matrix(q[0] - h * e)) / (2 * h)
                   for e in np.eye(n)])  # (k, i, j)
    # Gam[i, j, k] = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2
    Gam = 0.5 * (np.einsum("kij->ijk", dM) + np.einsum("jik->ijk", dM) - np.einsum("ijk->ijk", dM))
    np.testing.assert_allclose(C[0], Gam @ qd[0], atol=FD * np.abs(C[0]).max())


def test_3d_eq28_form_has_same_bias_but_no_skew(rng):
    p = Params(rho=0.5)
    kw = {"modes": MODES_3D, "gravity_direction": [0.3, -0.8, 0.5], "intervals": 4, "gauss": 2, "magnus": 4}
    a, b = StrainModel(p, **kw), StrainModel(p, coriolis="eq28", **kw)
    q, qd = states3d(rng, a)
    Ca, Cb = a.coriolis_matrix(q, qd), b.coriolis_matrix(q, qd)
    np.testing.assert_allclose((Ca @ qd[..., None]), (Cb @ qd[..., None]), atol=1e-12)
    h = 1e-6
    Md = (a.mass_matrix(q + h * qd) - a.mass_matrix(q - h * qd)) / (2 * h)
    N = Md - 2.0 * Cb
    assert np.abs(N + np.swapaxes(N, -1, -2)).max() > 1e-3


def test_3d_gravity_is_gradient_of_potential(rng, model3d):
    q, _ = states3d(rng, model3d)
    h = 1e-6
    U = model3d.gravity_potential
    G_fd = np.stack([(U(q + h * e) - U(q - h * e)) / (2 * h) for e in np.eye(model3d.nq)], axis=-1)
    G = model3d.gravity(q)
    assert np.abs(G - G_fd).max() < FD * np.abs(G).max()


def test_3d_energy_conserved_without_damping():
    """Torsion and both bendings excited, gravity out of the plane, no damping."""
    p = Params(rho=0.5, m=0.5, beta=0.0, beta_r=0.0)
    m = StrainModel(p, modes={"kx": 0, "ky": 1, "kz": 1}, gravity_direction=[0.3, -0.8, 0.5],
                    intervals=4, gauss=2, magnus=4)
    x0 = np.array([0.2, 0.8, 0.6, -0.5, 0.7, -0.4, 0.5, 2.0, 1.0, -1.0, 0.5, 0.3])
    tr = simulate(m, t_final=1.0, x0=x0, method="DOP853", rtol=1e-9, atol=1e-11)
    assert min(np.ptp(tr.q[:, i]) for i in (1, 2, 4)) > 0.5  # torsion, bending y, bending z
    assert np.ptp(m.backbone3d(tr.q, [1.0])[:, 0, 2]) > 1e-2  # out of the plane
    E = tr.energy
    assert np.max(np.abs(E - E[0])) < ENERGY * np.max(np.abs(tr.kinetic))


# --- closed-form poses --------------------------------------------------------------------------
@pytest.mark.parametrize("formulation", ["se2", "se3"])
@pytest.mark.parametrize("magnus", [2, 4, 6])
def test_straight_rod_is_exact(formulation, magnus):
    L = 1.7
    m = StrainModel(Params(L=L), formulation=formulation, magnus=magnus)
    th_r = np.array([0.0, 0.4, -2.0])
    q = np.zeros((3, m.nq))
    q[:, 0] = th_r
    s = np.linspace(0.0, 1.0, 11)
    g = m.pose(q, s)
    x = L * s * -np.sin(th_r)[:, None]
    y = L * s * np.cos(th_r)[:, None]
    np.testing.assert_allclose(g[..., 0, 3], x, atol=EXACT)
    np.testing.assert_allclose(g[..., 1, 3], y, atol=EXACT)
    np.testing.assert_allclose(g[..., 2, 3], 0.0, atol=0)
    axis = np.stack([-np.sin(th_r), np.cos(th_r), 0 * th_r], -1)[:, None]
    np.testing.assert_allclose(g[..., :3, 0], np.broadcast_to(axis, g[..., :3, 0].shape), atol=EXACT)


def test_constant_strain_helix_is_exact(rng):
    """All six modes constant: ``g(X) = g_0 exp(X xi)`` exactly (a helix), even on one interval."""
    L = 1.3
    m = StrainModel(Params(L=L), modes={k: 0 for k in MODES}, intervals=1, gauss=1, magnus=2,
                    regularization=0.0)
    for _ in range(3):
        qx = rng.uniform(-6, 6, 6)
        qx[3:] *= 0.2
        q = np.concatenate([[rng.uniform(-1, 1)], qx])
        xi = qx + np.array([0, 0, 0, 1.0, 0, 0])
        s = np.linspace(0.0, 1.0, 9)
        g0 = expm(lie.hat(np.array([0, 0, q[0] + math.pi / 2, 0, 0, 0])))
        ref = np.stack([g0 @ expm(lie.hat(si * L * xi)) for si in s])
        np.testing.assert_allclose(m.pose(q, s), ref, atol=1e-12)
        # helix geometry: constant rise along the axis, chords of a circle of radius |w x v| / |w|^2
        w, v = xi[:3], xi[3:]
        nw = np.linalg.norm(w)
        axis = g0[:3, :3] @ w / nw
        p = m.backbone3d(q, s)
        X = s * L
        np.testing.assert_allclose(p @ axis, X * (w @ v) / nw, atol=1e-12)
        perp = p - np.outer(p @ axis, axis)
        r = np.linalg.norm(np.cross(w, v)) / nw**2
        chord = np.linalg.norm(perp[1:] - perp[0], axis=-1)
        np.testing.assert_allclose(chord, 2 * r * np.abs(np.sin(nw * X[1:] / 2)), atol=1e-12)


def test_planar_constant_curvature_is_an_arc():
    L, k = 0.8, 4.0
    m = StrainModel(Params(L=L), modes={"kz": 0}, intervals=4, gauss=1)
    s = np.linspace(0.0, 1.0, 6)
    b = m.backbone(np.array([0.0, k]), s)
    X = s * L
    np.testing.assert_allclose(b[:, 0], -(1 - np.cos(k * X)) / k, atol=EXACT)
    np.testing.assert_allclose(b[:, 1], np.sin(k * X) / k, atol=EXACT)


# --- parameters, mapping, errors -----------------------------------------------------------------
def test_cp_sp_parameter_mapping_paper_values():
    """Paper Section V: E = 0.2037 MPa and beta_SP = 0.0067906 MPa s for k = 1, beta = 0.1."""
    E = youngs_modulus_from_cp(1.0, 1.0, 0.1)
    b = material_damping_from_cp(0.1, 1.0, 0.1)
    assert abs(E - 0.2037e6) / 0.2037e6 < 1e-3
    assert abs(b - 0.0067906e6) / 0.0067906e6 < 1e-4
    assert bending_stiffness_from_sp(E, 1.0, 0.1) == pytest.approx(1.0, rel=1e-14)
    assert damping_from_sp(b, 1.0, 0.1) == pytest.approx(0.1, rel=1e-14)
    p = params_from_sp(0.2037e6, 6790.6, L=2.0)
    assert p.youngs_modulus == pytest.approx(0.2037e6, rel=1e-12)
    assert p.material_damping == pytest.approx(6790.6, rel=1e-12)
    m = StrainModel(Params())
    assert m.youngs_modulus == Params().youngs_modulus
    Jz = math.pi * 0.1**4 / 64
    assert m.stiffness_matrix()[1, 1] == pytest.approx(m.youngs_modulus * Jz * 1.0, rel=1e-14)
    with pytest.raises(ValueError, match="k and beta"):
        params_from_sp(1e5, 1e3, k=2.0)


def test_section_and_stiffness_of_all_modes():
    p = Params(L=1.0, D=0.1)
    m = StrainModel(p, modes={k: 0 for k in MODES}, poisson=0.3)
    A, Jz = math.pi * 0.01 / 4, math.pi * 1e-4 / 64
    E = p.youngs_modulus
    G = E / 2.6
    np.testing.assert_allclose(np.diag(m.stiffness_matrix())[1:], [G * 2 * Jz, E * Jz, E * Jz, E * A, G * A, G * A],
                               rtol=1e-14)
    b = p.material_damping
    np.testing.assert_allclose(np.diag(m.damping_matrix())[1:], b * np.array([2 * Jz, 3 * Jz, 3 * Jz, 3 * A, A, A]),
                               rtol=1e-14)
    assert m.coordinate_names == ("theta_r", "kx_0", "ky_0", "kz_0", "sx_0", "sy_0", "sz_0")
    np.testing.assert_allclose(StrainModel(p, section="disc").section_inertia, [1e-2 / 8, 1e-2 / 16, 1e-2 / 16])


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"modes": {"bend": 1}}, "unknown strain mode"),
        ({"modes": {"kz": -1}}, "order of strain mode"),
        ({"modes": {"kz": 1.5}}, "must be an integer"),
        ({"modes": {"kz": 1, "bending_z": 2}}, "given twice"),
        ({"modes": "kz"}, "mapping"),
        ({"magnus": 3}, "Magnus order"),
        ({"gauss": 0}, "gauss"),
        ({"intervals": 6}, "multiple of regularization_points"),
        ({"basis": "chebyshev"}, "basis"),
        ({"section": "square"}, "section"),
        ({"poisson": 0.7}, "poisson"),
        ({"youngs_modulus": -1.0}, "youngs_modulus"),
        ({"material_damping": float("nan")}, "material_damping"),
        ({"gravity_direction": [0.0, 0.0, 0.0]}, "gravity_direction"),
        ({"formulation": "se2", "modes": {"kx": 0, "kz": 1}}, "planar"),
        ({"formulation": "se2", "gravity_direction": [0, -1, 1]}, "planar"),
        ({"formulation": "gpu"}, "formulation"),
        ({"coriolis": "sorosim"}, "coriolis"),
    ],
)
def test_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        StrainModel(Params(), **kw)


def test_bad_params_and_states():
    with pytest.raises(ValueError, match="D must be > 0"):
        StrainModel(Params(D=0.0))
    with pytest.raises(ValueError, match="params"):
        StrainModel({"L": 1.0})
    m = StrainModel(Params())
    with pytest.raises(ValueError, match="shape"):
        m.mass_matrix(np.zeros(4))
    with pytest.raises(ValueError, match="s must lie"):
        m.backbone(np.zeros(3), [1.2])


def test_contract_and_sizes():
    m = StrainModel(Params(n=3))
    assert m.name == "SP" and m.nq == 4 and m.modes == {"kz": 2}
    assert m.regularized.name == "SP(regularized)" and m.regularized.regularized is m.regularized
    assert StrainModel(Params(rho=0.1)).regularized.name == "SP"
    assert m.backbone(np.zeros((2, 5, 4)), [0.0, 0.5, 1.0]).shape == (2, 5, 3, 2)
    assert m.tip_position(np.zeros((2, 4))).shape == (2, 2)
    assert m.kinetic_energy(np.zeros(4), np.ones(4)) > 0.0
    assert m.potential_energy(np.zeros((3, 4))).shape == (3,)
    assert m.input_matrix().shape == (4, 1)
    assert "StrainModel" in repr(m)


def test_planar_helpers_match_cp(rng):
    cp, sp = pair(OTHER_L)
    sp3 = StrainModel(Params(L=OTHER_L), formulation="se3")
    th, _ = cp_states(rng, 6)
    q = sp_from_cp(th, OTHER_L)
    T = cp_sp_scaling(OTHER_L, 2)
    for m in (sp, sp3):
        assert rel(m.tip_jacobian(q), cp.tip_jacobian(th) @ T) < REL_CP
    s, d = [0.0, 0.35, 1.0], [-0.5, 0.0, 0.5]
    np.testing.assert_allclose(sp.orientation(q, s), cp.orientation(th, s), atol=1e-13)
    np.testing.assert_allclose(sp.section_points(q, s, d), cp.section_points(th, s, d), atol=1e-9)
    (p1, a1), (p2, a2) = sp.tip_pose(q), cp.tip_pose(th)
    np.testing.assert_allclose(p1, p2, atol=1e-9)
    np.testing.assert_allclose(a1, a2, atol=1e-13)
    np.testing.assert_allclose(sp.tip_frame(q)[..., :2, 3], p1, atol=1e-15)
    with pytest.raises(ValueError, match="planar"):
        sp3.orientation(q, s)


def test_large_planar_models_fall_back_to_se3():
    modes = {"kz": 6, "sx": 6, "sy": 6}
    assert StrainModel(Params(), modes=modes).formulation == "se3"
    with pytest.raises(ValueError, match="formulation='se3'"):
        StrainModel(Params(), modes=modes, formulation="se2")
