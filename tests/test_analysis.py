"""Structural analysis (paper Sections III-C, III-D; Figs. 2, 3, 4): equilibria by continuation
against an independent multistart search, folds against a direct extended-system solve, the
index relation, eqs. (33)-(34), controllability tests against a constructed uncontrollable system
and against each other, conditioning, result objects and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mp_fold import mp_fold

from rsip.analysis import (
    condition_grid,
    controllability,
    controllability_scan,
    critical_angle,
    critical_angle_map,
    evaluation_cost,
    fig3a_study,
    linearize,
    mass_null_vector,
    multistart_equilibria,
    potential_hessian,
    solve_fold,
    stability,
    torque_equilibria,
    trace_torque_equilibria,
    trace_zero_dynamics,
    zero_dynamics_equilibria,
    zero_dynamics_sweep,
)
from rsip.analysis.conditioning import ConditionGrid, CostTable
from rsip.analysis.controllability import ControllabilityScan
from rsip.analysis.equilibria import CriticalAngleMap, EquilibriumMap, EquilibriumTable
from rsip.models.base import DynamicsModel
from rsip.models.cp import CurvatureModel
from rsip.params import PAPER, Params

try:  # the SP model may not be there yet
    from rsip.models import sp as sp_module
except ImportError:  # pragma: no cover - depends on the checkout
    sp_module = None

needs_sp = pytest.mark.skipif(sp_module is None, reason="rsip.models.sp not available")

# --- tolerances (one place) -------------------------------------------------------------------
SAME_EQ = 1e-7  # two equilibria are the same [rad] (Newton-converged, relative to 1 + |q|)
RESIDUAL = 1e-10  # |F| at a reported equilibrium [N m]
FOLD_AGREE = 1e-9  # fold angle: continuation vs extended system [rad]
CP_SP = 1e-6  # CP against SP (same mass model): fold angles, configurations
FD_HESS = 1e-6  # Hessian against finite differences of the potential (relative)
LOST = 1e-9  # margin at a loss of controllability
ISOLATED = 1e-5  # margin a little away from it
# theta_rd*(0) of CP(2) at the paper's parameters (the paper says pi/2): 1.5838501152368 rad. The
# tests take it from an independent route, the fold solved at 30 digits by mpmath from the paper's
# formulas (tests/mp_fold.py); this literal is the regression pin the docs quote, to 1e-12.
THETA_STAR_0 = 1.5838501152368
MP_AGREE = 1e-12  # critical_angle against the 30-digit fold [rad] (its Newton is converged to ~1e-14)


@pytest.fixture(scope="module")
def cp():
    return CurvatureModel(PAPER)


@pytest.fixture(scope="module")
def zd(cp):
    return trace_zero_dynamics(cp)


@pytest.fixture(scope="module")
def sp():
    if sp_module is None:
        pytest.skip("rsip.models.sp not available")
    return sp_module.StrainModel(PAPER)


def _same_sets(A, B, tol=SAME_EQ):
    """Every q of A is in B and vice versa (theta_r compared modulo 2 pi)."""
    def has(X, q):
        for x in X:
            d = np.asarray(x) - q
            d[0] = (d[0] + math.pi) % (2 * math.pi) - math.pi
            if np.linalg.norm(d) < tol * (1 + np.linalg.norm(q)):
                return True
        return False

    missing = [q for q in B if not has(A, q)]
    extra = [q for q in A if not has(B, q)]
    return missing, extra


# --- eq. (32)-(34): the Hessian -----------------------------------------------------------------
def eq34(p, sign):
    """Eq. (34): the Hessian at q = 0 (sign = +1, upright) and q = [pi, 0, 0] (sign = -1)."""
    a = p.L * p.g * p.m
    k = p.k
    return np.array([
        [-sign * a, -sign * a / 2, -sign * a / 6],
        [-sign * a / 2, k - sign * a / 3, k / 2 - sign * a / 8],
        [-sign * a / 6, k / 2 - sign * a / 8, k / 3 - sign * a / 20],
    ])


@pytest.mark.parametrize("p", [PAPER, Params(k=0.4, m=1.7, L=0.8)])
def test_hessian_matches_eq34(p):
    model = CurvatureModel(p)
    np.testing.assert_allclose(potential_hessian(model, np.zeros(3)), eq34(p, +1), atol=1e-12)
    np.testing.assert_allclose(potential_hessian(model, [math.pi, 0, 0]), eq34(p, -1), atol=1e-12)
    assert stability(model, np.zeros(3)).kind == "saddle"  # eq. (33): not positive definite for any k
    assert stability(model, np.array([math.pi, 0, 0])).stable


def test_hessian_is_second_derivative_of_the_potential(cp):
    rng = np.random.default_rng(3)
    h = 1e-4
    for q in rng.uniform(-3, 3, (4, 3)):
        H = potential_hessian(cp, q)
        Hfd = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                ei, ej = np.eye(3)[i] * h, np.eye(3)[j] * h
                U = cp.potential_energy
                Hfd[i, j] = (U(q + ei + ej) - U(q + ei - ej) - U(q - ei + ej) + U(q - ei - ej)) / (4 * h * h)
        assert np.abs(H - Hfd).max() < FD_HESS * np.abs(H).max() + 1e-6


# --- eq. (33): equilibria at zero torque ----------------------------------------------------
def test_eq33_equilibria_at_zero_torque(cp):
    eqs = torque_equilibria(cp, 0.0)
    assert len(eqs) == 2
    up = [e for e in eqs if abs(e.q[0]) < 1.0]
    down = [e for e in eqs if abs(e.q[0]) > 1.0]
    assert len(up) == len(down) == 1
    np.testing.assert_allclose(up[0].q, [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.abs(down[0].q), [math.pi, 0, 0], atol=1e-12)
    assert not up[0].stable and up[0].kind == "saddle"
    assert down[0].stable and down[0].kind == "minimum"
    np.testing.assert_allclose(up[0].eigenvalues, np.linalg.eigvalsh(eq34(PAPER, +1)), atol=1e-10)


# --- completeness against an independent multistart search --------------------------------
@pytest.mark.parametrize(("theta", "dm"), [(-2.6, 0.0), (0.0, 0.0), (1.58, 0.0), (1.6, 0.0), (-1.0, 0.3),
                                           (0.7, 0.3), (2.02, 0.3), (3.0, 0.3)])
def test_zero_dynamics_continuation_finds_every_multistart_solution(cp, theta, dm):
    cont = zero_dynamics_equilibria(cp, theta, dm=dm)
    ms = multistart_equilibria(cp, theta, dm=dm, n_per_axis=25)
    missing, extra = _same_sets([e.q for e in cont], [e.q for e in ms])
    assert missing == []
    assert extra == []  # at the paper's parameters the multistart grid finds them all too
    for e in cont:
        assert e.residual < RESIDUAL and e.q[0] == theta
    for a in ms:  # stability agrees between the two routes
        b = min(cont, key=lambda e: np.linalg.norm(e.q - a.q))
        assert a.kind == b.kind


@pytest.mark.slow
@pytest.mark.parametrize(("params", "thetas"), [
    (Params(k=0.3), (-2.9, -2.0, 0.0, 0.3, 1.3, 2.9)),  # five equilibria near 0 and near pi
    (Params(k=1.0, phi=0.4), (-2.0, 0.3, 1.3, 2.9)),  # gravity inclined: no symmetry
    (Params(k=2.0, rho=0.3), (0.3, 1.3)),  # distributed mass (slow to evaluate)
])
def test_completeness_at_sampled_parameters(params, thetas):
    model = CurvatureModel(params)
    emap = trace_zero_dynamics(model)
    assert emap.index_violations() == {}
    for theta in thetas:
        cont = [e.q for e in emap.equilibria(theta)]
        ms = [e.q for e in multistart_equilibria(model, theta, n_per_axis=25 if params.rho == 0 else 17)]
        missing, _ = _same_sets(cont, ms)
        assert missing == []


@pytest.mark.parametrize("tau", [-4.0, 0.0, 6.0, 6.2])
def test_torque_continuation_finds_every_multistart_solution(cp, tau):
    cont = torque_equilibria(cp, tau)
    ms = multistart_equilibria(cp, tau, problem="torque", n_per_axis=9, theta_r_points=8)
    missing, extra = _same_sets([e.q for e in cont], [e.q for e in ms])
    assert missing == [] and extra == []
    assert all(e.residual < RESIDUAL for e in cont)
    assert len(cont) == (2 if abs(tau) < 6.1 else 0)


def test_torque_set_is_the_zero_dynamics_set_held_by_its_torque(cp, zd):
    """Rows 2..nq of eq. (31) are the zero-dynamics equations: every zero-dynamics equilibrium
    is an equilibrium under its holding torque, and the torque branches give it back."""
    for theta in (-1.2, 0.4, 2.2):
        for e in zd.equilibria(theta):
            found = torque_equilibria(cp, e.tau)
            missing, _ = _same_sets([f.q for f in found], [e.q])
            assert missing == []


def test_fig2_window_has_two_equilibria_and_no_fold(cp):
    emap = trace_torque_equilibria(cp, tau_range=(-5.0, 5.0))
    assert emap.folds == ()
    table = emap.sample(np.linspace(-5, 5, 41))
    assert np.all(table.counts() == 2)
    st = table.stable
    for v in table.values:  # one stable, one unstable at every torque
        assert st[table.value == v].sum() == 1
    assert emap.index_violations() == {}


# --- folds ------------------------------------------------------------------------------------
def test_fold_continuation_agrees_with_direct_extended_system(cp, zd):
    assert len(zd.folds) == 2
    for f in zd.folds:
        assert abs(f.value - f.value_continuation) < FOLD_AGREE
        assert abs(f.index_before - f.index_after) == 1
        assert abs(f.eigenvalues).min() < 1e-9
    # direct solve from a crude guess: the paper's pi/2 and the nearest saddle there
    sad = next(e for e in zero_dynamics_equilibria(cp, math.pi / 2) if e.kind == "saddle")
    direct = solve_fold(cp, sad.q)
    pos = next(f for f in zd.folds if f.value > 0)
    assert abs(direct.value - pos.value) < FOLD_AGREE
    np.testing.assert_allclose(direct.q, pos.q, atol=1e-7)
    # the Z2 symmetry (theta, q_sip) -> (-theta, -q_sip) of the map
    neg = next(f for f in zd.folds if f.value < 0)
    assert abs(pos.value + neg.value) < 1e-12


def test_critical_angle(cp, zd):
    th = critical_angle(cp)
    pos = next(f for f in zd.folds if f.value > 0)
    exact = mp_fold(PAPER, 2, 0.0, np.round(np.r_[pos.value, pos.q[1:]], 2))  # Newton from 2 digits
    assert abs(th - exact[0]) < MP_AGREE
    np.testing.assert_allclose(pos.q[1:], exact[1:], rtol=0, atol=1e-9)
    assert abs(exact[0] - THETA_STAR_0) < 1e-12
    assert th - math.pi / 2 > 0.013  # the paper's pi/2 is 0.0131 rad short
    # three equilibria inside (-theta*, theta*), one outside
    assert len(zero_dynamics_equilibria(cp, th - 1e-6)) == 3
    assert len(zero_dynamics_equilibria(cp, th + 1e-6)) == 1


def test_folds_of_a_one_coefficient_rod_are_found():
    """Params(n=1) (constant curvature) has a single passive coordinate, so dF/dx is 1 x 1: the
    extended-system check once compared its smallest singular value with its largest (the same
    number) and dropped every fold, and critical_angle reported no snap. The fold must agree with
    the continuation's own location and with an independent multistart count (3 -> 1)."""
    m = CurvatureModel(Params(n=1))
    emap = trace_zero_dynamics(m)
    assert len(emap.folds) == 2
    for f in emap.folds:
        assert abs(f.value - f.value_continuation) < FOLD_AGREE
        assert abs(f.eigenvalues).min() < 1e-9 and abs(f.index_before - f.index_after) == 1
    th = critical_angle(m)
    assert abs(th + min(f.value for f in emap.folds)) < 1e-12  # Z2 symmetry
    assert len(multistart_equilibria(m, th - 0.01)) == 3
    assert len(multistart_equilibria(m, th + 0.01)) == 1


def test_critical_angle_map_continuation_equals_tracing(cp):
    dms = [0.0, 0.1, 0.2, 0.3]
    a = critical_angle_map(cp, dms)
    b = critical_angle_map(cp, [0.2], method="trace")
    assert abs(a.theta_star[2] - b.theta_star[0]) < FOLD_AGREE
    np.testing.assert_allclose(a.theta_star, -a.theta_star_negative, atol=1e-12)
    assert abs(a.theta_star[0] - critical_angle(cp)) < FOLD_AGREE
    assert abs(a.theta_star[3] - critical_angle(cp, dm=0.3)) < FOLD_AGREE
    assert np.all(np.diff(a.theta_star) > 0)  # a heavier tip snaps later


def test_index_relation_along_branches(zd, cp):
    assert zd.index_violations() == {}
    for b in zd.branches:
        idx = b.index
        # the index changes only at the inserted fold points, by one
        for i in np.flatnonzero(np.diff(idx) != 0):
            assert b.is_fold[i] or b.is_fold[i + 1]
        assert set(np.abs(np.diff(idx))) <= {0, 1}


def test_sweep_counts_and_branches(cp):
    table = zero_dynamics_sweep(cp, n_angles=721)
    th = critical_angle(cp)
    counts = table.counts()
    inside = np.abs(table.values) < th
    assert np.all(counts[inside] == 3) and np.all(counts[~inside] == 1)
    assert table.residual.max() < RESIDUAL
    assert table.meta["wall_s"] > 0
    # inside: two minima and one saddle; outside: one minimum
    for v in table.values[::40]:
        kinds = sorted(table.kinds[table.value == v])
        assert kinds == (["minimum", "minimum", "saddle"] if abs(v) < th else ["minimum"])


# --- CP against SP (same mass model) ---------------------------------------------------------
@needs_sp
@pytest.mark.slow
def test_cp_and_sp_agree(cp, zd, sp):
    zsp = trace_zero_dynamics(sp)
    assert len(zsp.branches) == len(zd.branches)
    np.testing.assert_allclose(zsp.fold_values, zd.fold_values, atol=CP_SP)
    assert abs(critical_angle(sp) - critical_angle(cp)) < CP_SP
    for theta in (-2.0, -0.5, 0.0, 1.0, 1.58):
        a = zd.equilibria(theta)
        b = zsp.equilibria(theta)
        assert len(a) == len(b)
        qb = [sp_module.cp_from_sp(e.q, PAPER.L) for e in b]
        missing, extra = _same_sets([e.q for e in a], qb, tol=CP_SP)
        assert missing == [] and extra == []
        for e in a:
            j = int(np.argmin([np.linalg.norm(e.q - q) for q in qb]))
            assert e.kind == b[j].kind
    # completeness on SP too (a smaller grid: SP is slower)
    ms = multistart_equilibria(sp, 0.7, n_per_axis=15)
    missing, _ = _same_sets([e.q for e in zsp.equilibria(0.7)], [e.q for e in ms])
    assert missing == []


# --- controllability -----------------------------------------------------------------------------
class _Chain(DynamicsModel):
    """A linear test system with constant M, no gravity: controllable iff the passive part is
    coupled to theta_r (through M or K). Not a pendulum; only the contract."""

    name = "chain"

    def __init__(self, M, K, D):
        self.params = Params()
        self._M, self._K, self._D = (np.asarray(a, dtype=float) for a in (M, K, D))

    @property
    def nq(self):
        return self._M.shape[0]

    def mass_matrix(self, q, *, dm=None):
        return np.broadcast_to(self._M, np.shape(q)[:-1] + self._M.shape).copy()

    def coriolis_matrix(self, q, qd, *, dm=None):
        return np.zeros(np.shape(q)[:-1] + self._M.shape)

    def gravity(self, q, *, dm=None):
        return np.zeros(np.shape(q))

    def gravity_potential(self, q, *, dm=None):
        return np.zeros(np.shape(q)[:-1])

    def stiffness_matrix(self):
        return self._K

    def damping_matrix(self):
        return self._D

    def input_matrix(self, q=None):
        return np.eye(self.nq)[:, :1]

    def backbone(self, q, s):
        raise NotImplementedError

    @property
    def regularized(self):
        return self


def test_controllability_detects_a_decoupled_mode():
    K = np.diag([0.0, 2.0, 3.0])
    D = np.diag([0.5, 0.1, 0.1])
    M_dec = np.diag([1.0, 1.0, 1.0])
    M_cpl = np.array([[1.0, 0.3, 0.1], [0.3, 1.0, 0.2], [0.1, 0.2, 1.0]])
    lost = controllability(_Chain(M_dec, K, D), np.zeros(3))
    assert not lost.controllable and lost.margin < 1e-14 and lost.margin_pbh < 1e-14
    ok = controllability(_Chain(M_cpl, K, D), np.zeros(3))
    assert ok.controllable and ok.margin > 1e-2 and ok.margin_pbh > 1e-6
    # the first-order eigenvalues are the roots of det(lambda^2 M + lambda D + H)
    for lam in ok.eigenvalues_pbh:
        assert np.min(np.abs(ok.eigenvalues - lam)) < 1e-10 * (1 + abs(lam))


def test_linearisation_eq35(cp):
    q = np.array([math.pi, 0.0, 0.0])
    lin = linearize(cp, q)
    assert lin.mass == "regularized"  # the tip-mass M is singular at the straight rod
    assert lin.residual < 1e-12
    reg = cp.regularized.mass_matrix(q)
    np.testing.assert_allclose(lin.A[3:, :3], -np.linalg.solve(reg, potential_hessian(cp, q)), rtol=1e-12)
    np.testing.assert_allclose(lin.B[3:, 0], np.linalg.solve(reg, np.eye(3)[0]), rtol=1e-12)
    bent = linearize(cp, np.array([-2.82894241, -0.70744931, 0.86198288]), tau=1.0)
    assert bent.mass == "model" and bent.residual < 1e-6


def test_controllability_at_eq33_equilibria(cp):
    for q in (np.zeros(3), np.array([math.pi, 0.0, 0.0])):
        c = controllability(cp, q)
        assert c.controllable and c.margin > 1e-2
        assert c.mass == "regularized" and c.cond_M > 1e15
        assert np.isfinite(c.distance) and c.distance <= c.margin_pbh * (1 + 1e-9)


def test_isolated_losses_of_controllability(cp):
    """The paper's "controllable at every equilibrium" fails at isolated equilibria on the
    unstable branch: a real mode of the free system coincides with one of the clamped system
    (theta_r fixed), so its shape has u_0 = 0. Both PBH tests vanish there and nowhere near."""
    emap = trace_torque_equilibria(cp, tau_range=(0.30, 0.55), h_max=0.02)
    scan = controllability_scan(cp, emap)
    lost = scan.lost
    assert len(lost) == 2
    # the same points by an independent route: Newton on the conditions themselves, from the
    # torques rounded to 5 digits (0.38275, 0.46455 N m, the values the docs quote)
    exact = [_uncontrollable_point(cp, tau) for tau in (0.38275, 0.46455)]
    order = np.argsort(lost[:, 4])
    for row, (q, tau) in zip(lost[order], exact):
        assert abs(row[4] - tau) < 1e-8
        np.testing.assert_allclose(row[5:], q, rtol=0, atol=1e-7)
    assert abs(exact[0][1] - 0.38275) < 1e-5 and abs(exact[1][1] - 0.46455) < 1e-5
    for row in lost:
        q, tau = row[5:], row[4]
        c = controllability(cp, q, tau=tau)
        assert c.margin < LOST and c.mass == "model" and c.margin_pbh < 1e-12
        assert not c.controllable
        assert not stability(cp, q).stable
    # isolated: a little away along the branch it is controllable again
    for v in (0.36, 0.42, 0.50):
        for e in torque_equilibria(cp, v):
            if not e.stable:
                assert controllability(cp, e.q, tau=v).margin > ISOLATED
    assert not scan.controllable_everywhere


def _uncontrollable_point(model, tau_guess):
    """``(q, tau)``: an equilibrium ``G(q) + K q = tau e_0`` with a real mode ``s`` that has no
    base motion, ``(s^2 M + s D + H) v = 0`` with ``v = [0, v_2]`` (the PBH condition for the
    input ``e_0``: two scalar conditions, ``det P_22 = 0`` and ``P_02 v_2 = 0``, ``P = s^2 M + s D
    + H``, ``H = dG/dq + K``), solved by ``fsolve`` from ``tau_guess`` [N m], an unstable
    equilibrium there (:func:`torque_equilibria`) and the clamped system's real mode nearest one
    of the free system's. Raises ``AssertionError`` when no start converges."""
    from scipy.optimize import fsolve

    K, D = model.stiffness_matrix(), model.damping_matrix()
    nq = model.nq
    e0 = np.eye(nq)[0]

    def P(q, s):
        H = model.gravity_jacobian(q) + K
        return s * s * model.mass_matrix(q) + s * D + 0.5 * (H + H.T)

    def residual(y):
        q, tau, s = y[:nq], y[nq], y[nq + 1]
        p = P(q, s)
        v2 = np.array([-p[1, 2], p[1, 1]])  # the null vector of the 2 x 2 P_22 where det P_22 = 0
        return np.r_[model.gravity(q) + K @ q - tau * e0, np.linalg.det(p[1:, 1:]), p[0, 1:] @ v2]

    def modes(M, H, Dm):
        n = len(M)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, H), -np.linalg.solve(M, Dm)]])
        return np.linalg.eigvals(A)

    for e in torque_equilibria(model, tau_guess):
        if e.stable:
            continue
        M, H = model.mass_matrix(e.q), model.gravity_jacobian(e.q) + K
        free = modes(M, H, D)
        clamped = modes(M[1:, 1:], H[1:, 1:], D[1:, 1:])
        real = clamped[np.abs(clamped.imag) < 1e-9].real
        s0 = min(real, key=lambda s: np.min(np.abs(free - s)))
        y, _, ier, _ = fsolve(residual, np.r_[e.q, tau_guess, s0], full_output=True, xtol=1e-13)
        if ier == 1 and np.max(np.abs(residual(y))) < 1e-12 and abs(y[nq] - tau_guess) < 1e-3:
            return y[:nq], float(y[nq])
    raise AssertionError(f"no uncontrollable equilibrium found near tau = {tau_guess}")


# --- conditioning (Fig. 3a) and cost (Fig. 3b) ------------------------------------------------
def test_tip_mass_M_is_singular_at_the_straight_rod(cp):
    ratio, v = mass_null_vector(cp, np.zeros(3))
    assert ratio < 1e-15
    np.testing.assert_allclose(v, np.array([1.0, -4.0, 6.0]) / math.sqrt(53), atol=1e-9)
    ratio_rho, _ = mass_null_vector(CurvatureModel(PAPER.replace(rho=0.1)), np.zeros(3))
    assert ratio_rho > 1e-7


@needs_sp
def test_sp_M_is_singular_at_the_straight_rod_too(sp):
    ratio, v = mass_null_vector(sp, np.zeros(3))
    assert ratio < 1e-14
    np.testing.assert_allclose(v, np.array([1.0, -4.0, 6.0]) / math.sqrt(53), atol=1e-7)


def test_conditioning_intrinsic_versus_formula():
    t1 = np.concatenate([-np.logspace(0, -9, 10), [0.0], np.logspace(-9, 0, 10)])
    for rho in (0.0, 0.1):
        p = PAPER.replace(rho=rho)
        g = condition_grid({"cf": CurvatureModel(p, route="closed_form"), "q": CurvatureModel(p)},
                           theta0=[0.5, 2.0], theta1=t1, references={"cf": "q"})
        err = g.route_error["cf"]
        big = np.abs(t1) >= 0.1
        tiny = np.abs(t1) <= 1e-5
        assert err[:, big].max() < 1e-12  # the formula is fine away from theta_1 = 0
        assert err[:, tiny].min() > 1e-3  # and loses digits (then clamps) near it
        if rho > 0:  # with a rod, the true M is well conditioned there
            assert np.nanmax(g.cond[1]) < 1e7
    # on the singular curve every route is singular (intrinsic): theta_1 = -2.5 theta_0 near 0
    grid = condition_grid({"q": CurvatureModel(PAPER), "cf": CurvatureModel(PAPER, route="closed_form")},
                          theta0=[-0.02, 0.02], theta1=[0.05, -0.05])
    assert grid.cond[0, 0, 0] > 1e8 and grid.cond[1, 0, 0] > 1e8


def test_fig3a_study_shapes_and_maxima():
    g = fig3a_study(n=7, span=1.0, include_sp=False)
    assert g.cond.shape == (4, 7, 7) and len(g.labels) == 4
    mx = g.maxima()
    assert mx["CP quadrature, tip"]["log10_max"] > 12  # the origin (a node) is on the singular curve
    assert mx["CP quadrature, rho=0.1"]["log10_max"] < 7


def test_evaluation_cost_table(cp):
    table = evaluation_cost({"CP": cp, "CP closed form": CurvatureModel(PAPER, route="closed_form")},
                            n_configs=5, repeat=2)
    assert table.seconds.shape == (2, 3) and np.all(table.seconds > 0)
    np.testing.assert_allclose(table.ratio, table.seconds / table.seconds[0])


class _FakeClock:
    """``perf_counter`` that moves only when a priced model call charges it [s]."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now


class _PricedModel:
    """A model whose ``M``, ``G``, ``C`` calls cost a known time on a fake clock: round ``r`` of
    ``evaluation_cost`` charges ``prices[term][r]`` per call (``M`` has one untimed warm-up call
    per round); every state it is called with is recorded."""

    def __init__(self, model, clock, prices, n_configs):
        self._model, self._clock, self._prices, self._n = model, clock, prices, n_configs
        self.calls = {"M": [], "G": [], "C": []}

    def __getattr__(self, name):
        return getattr(self._model, name)

    def _charge(self, term, q):
        k = len(self.calls[term])
        self.calls[term].append(np.array(q))
        self._clock.now += self._prices[term][k // (self._n + (term == "M"))]

    def mass_matrix(self, q, *, dm=None):
        self._charge("M", q)
        return self._model.mass_matrix(q, dm=dm)

    def gravity(self, q, *, dm=None):
        self._charge("G", q)
        return self._model.gravity(q, dm=dm)

    def coriolis_matrix(self, q, qd, *, dm=None):
        self._charge("C", q)
        return self._model.coriolis_matrix(q, qd, dm=dm)


def test_evaluation_cost_is_the_median_time_per_call_on_the_same_states(cp, monkeypatch):
    """On a fake clock with known per-call prices: seconds = the median round's price, spread =
    (max - min) / median, ratio against the first model, each model on the same states."""
    import types

    from rsip.analysis import conditioning

    clock = _FakeClock()
    monkeypatch.setattr(conditioning, "time", types.SimpleNamespace(perf_counter=clock.perf_counter))
    us = 1e-6
    a = _PricedModel(cp, clock, {"M": [1 * us, 5 * us, 2 * us], "G": [4 * us] * 3, "C": [1 * us, 2 * us, 3 * us]}, 4)
    b = _PricedModel(cp, clock, {"M": [3 * us, 3 * us, 9 * us], "G": [2 * us, 8 * us, 6 * us],
                                 "C": [10 * us, 1 * us, 4 * us]}, 4)
    table = evaluation_cost({"A": a, "B": b}, n_configs=4, repeat=3)
    np.testing.assert_allclose(table.seconds, [[2 * us, 4 * us, 2 * us], [3 * us, 6 * us, 4 * us]], rtol=1e-9)
    np.testing.assert_allclose(table.ratio, [[1.0, 1.0, 1.0], [1.5, 1.5, 2.0]], rtol=1e-9)
    np.testing.assert_allclose(table.increase_percent()[1], [50.0, 50.0, 100.0], rtol=1e-9)
    np.testing.assert_allclose(table.spread, [[2.0, 0.0, 1.0], [2.0, 1.0, 2.25]], rtol=1e-9, atol=1e-12)
    for term, per_round in (("M", 5), ("G", 4), ("C", 4)):
        assert len(a.calls[term]) == len(b.calls[term]) == 3 * per_round
        np.testing.assert_array_equal(np.array(a.calls[term]), np.array(b.calls[term]))
    first = np.array(a.calls["G"][:4])
    assert len({tuple(x) for x in first}) == 4  # four distinct configurations, the same every round
    np.testing.assert_array_equal(np.array(a.calls["G"]), np.tile(first, (3, 1)))


# --- results: files and plots ------------------------------------------------------------------
def _csv(path):
    """``{column: [cell, ...]}`` of a CSV file, read back with the csv module."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert all(len(r) == len(header) for r in body), path
    return {h: [r[i] for r in body] for i, h in enumerate(header)}


def _num(col):
    return np.array([float(x) for x in col])


def _line_points(ax, *, marker=None):
    """The ``(x, y)`` points of the axes' lines (those with ``marker``, or without a marker), a set."""
    pts = set()
    for ln in ax.get_lines():
        m = ln.get_marker()
        if (marker is None and m in ("None", "", None)) or (marker is not None and m == marker):
            pts |= set(zip(np.asarray(ln.get_xdata(), dtype=float).tolist(),
                           np.asarray(ln.get_ydata(), dtype=float).tolist()))
    return pts


def _branch_points(emap, c, wrap=False):
    pts = set()
    for b in emap.branches:
        y = b.q[:, c]
        if wrap:
            y = np.angle(np.exp(1j * y))
        pts |= set(zip(b.value.tolist(), y.tolist()))
    return pts


def test_results_save_load_csv_plot(tmp_path, cp, zd):
    import matplotlib.pyplot as plt

    zd.save(tmp_path / "zd.npz")
    back = EquilibriumMap.load(tmp_path / "zd.npz")
    assert len(back.branches) == len(zd.branches)
    np.testing.assert_array_equal(back.branches[0].q, zd.branches[0].q)
    np.testing.assert_array_equal(back.fold_values, zd.fold_values)
    assert len(back.sample([0.3], model=cp)) == 3
    with pytest.raises(ValueError, match="model="):
        back.sample([0.3])
    zd.to_csv(tmp_path / "zd.csv")
    assert (tmp_path / "zd.csv").read_text().startswith("branch,s,theta_rd,q0")
    col = _csv(tmp_path / "zd.csv")
    cat = {k: np.concatenate([getattr(b, k) for b in zd.branches]) for k in ("s", "value", "q", "tau", "eigenvalues")}
    np.testing.assert_array_equal(_num(col["branch"]), np.concatenate([np.full(len(b), i)
                                                                       for i, b in enumerate(zd.branches)]))
    np.testing.assert_array_equal(_num(col["s"]), cat["s"])
    np.testing.assert_array_equal(_num(col["theta_rd"]), cat["value"])
    np.testing.assert_array_equal(np.stack([_num(col[f"q{i}"]) for i in range(3)], 1), cat["q"])
    np.testing.assert_array_equal(_num(col["tau_hold"]), cat["tau"])
    np.testing.assert_array_equal(np.stack([_num(col[f"eig{i}"]) for i in range(2)], 1), cat["eigenvalues"])
    assert col["stable"] == [str(bool(np.all(e > 0))) for e in cat["eigenvalues"]]
    table = zd.sample(np.linspace(-1, 1, 5))
    table.save(tmp_path / "t.npz")
    np.testing.assert_array_equal(EquilibriumTable.load(tmp_path / "t.npz").q, table.q)
    table.to_csv(tmp_path / "t.csv")
    col = _csv(tmp_path / "t.csv")
    np.testing.assert_array_equal(_num(col["theta_rd"]), table.value)
    np.testing.assert_array_equal(np.stack([_num(col[f"q{i}"]) for i in range(3)], 1), table.q)
    np.testing.assert_array_equal(_num(col["tau_hold"]), table.tau)
    np.testing.assert_array_equal(_num(col["residual"]), table.residual)
    np.testing.assert_array_equal(_num(col["branch"]), table.branch)
    assert col["kind"] == [str(k) for k in table.kinds]
    cam = critical_angle_map(cp, [0.0, 0.1])
    cam.save(tmp_path / "c.npz")
    np.testing.assert_array_equal(CriticalAngleMap.load(tmp_path / "c.npz").theta_star, cam.theta_star)
    cam.to_csv(tmp_path / "c.csv")
    col = _csv(tmp_path / "c.csv")
    np.testing.assert_array_equal(_num(col["dm"]), cam.dm)
    np.testing.assert_array_equal(_num(col["theta_star"]), cam.theta_star)
    np.testing.assert_array_equal(_num(col["theta_star_negative"]), cam.theta_star_negative)
    np.testing.assert_array_equal(np.stack([_num(col[f"q{i}"]) for i in range(3)], 1), cam.q_star)
    tmap = trace_torque_equilibria(cp, tau_range=(-1.0, 1.0))
    scan = controllability_scan(cp, tmap, refine=False)
    scan.save(tmp_path / "s.npz")
    np.testing.assert_array_equal(ControllabilityScan.load(tmp_path / "s.npz").margin, scan.margin)
    scan.to_csv(tmp_path / "s.csv")
    col = _csv(tmp_path / "s.csv")
    for k in ("branch", "s", "tau", "margin", "margin_pbh"):
        np.testing.assert_array_equal(_num(col[k]), getattr(scan, k))
    np.testing.assert_array_equal(np.stack([_num(col[f"q{i}"]) for i in range(3)], 1), scan.q)
    assert col["stable"] == [str(bool(x)) for x in scan.stable]
    assert col["mass_regularized"] == [str(bool(x)) for x in scan.mass_regularized]
    grid = fig3a_study(n=5, include_sp=False)
    grid.save(tmp_path / "g.npz")
    np.testing.assert_array_equal(ConditionGrid.load(tmp_path / "g.npz").cond, grid.cond)
    grid.to_csv(tmp_path / "g.csv")
    col = _csv(tmp_path / "g.csv")
    T0, T1 = np.meshgrid(grid.theta0, grid.theta1, indexing="ij")
    np.testing.assert_array_equal(_num(col["theta0"]), T0.ravel())
    np.testing.assert_array_equal(_num(col["theta1"]), T1.ravel())
    for i, lab in enumerate(grid.labels):
        with np.errstate(divide="ignore"):
            np.testing.assert_array_equal(_num(col[f"log10_cond[{lab}]"]), np.log10(grid.cond[i]).ravel())
    cost = evaluation_cost({"CP": cp}, n_configs=2, repeat=1)
    cost.save(tmp_path / "k.npz")
    np.testing.assert_array_equal(CostTable.load(tmp_path / "k.npz").seconds, cost.seconds)
    cost.to_csv(tmp_path / "k.csv")
    col = _csv(tmp_path / "k.csv")
    assert col["model"] == ["CP"] * 3 and col["term"] == list(cost.terms)
    np.testing.assert_allclose(_num(col["us_per_eval"]), cost.seconds[0] * 1e6, rtol=1e-15)
    np.testing.assert_array_equal(_num(col["ratio_to_first"]), cost.ratio[0])

    # the plots hold the data: each line's points are the object's
    fig = zd.plot()
    for ax, c in zip(fig.axes, (1, 2)):
        assert _line_points(ax) == _branch_points(zd, c)
        assert _line_points(ax, marker="^") == {(f.value, float(f.q[c])) for f in zd.folds}
    fig = table.plot()
    st = table.stable
    for ax, c in zip(fig.axes, (1, 2)):
        assert _line_points(ax, marker="o") == set(zip(table.value[st].tolist(), table.q[st, c].tolist()))
        assert _line_points(ax, marker="x") == set(zip(table.value[~st].tolist(), table.q[~st, c].tolist()))
    fig = cam.plot()
    (ax,) = fig.axes
    assert _line_points(ax, marker="o") == set(zip(cam.dm.tolist(), cam.theta_star.tolist()))
    assert _line_points(ax, marker="x") == set(zip(cam.dm.tolist(), (-cam.theta_star_negative).tolist()))
    fig = tmap.plot()
    assert len(fig.axes) == 3
    for ax, c in zip(fig.axes[1:], (1, 2)):
        assert _line_points(ax) == _branch_points(tmap, c)
    def by_angle(pts):  # sorted by x, then by the point on the circle (a wrap may give -pi or pi)
        return np.array(sorted(pts, key=lambda p: (p[0], round(math.cos(p[1]), 9), round(math.sin(p[1]), 9))))

    wrapped = by_angle(_line_points(fig.axes[0]))  # theta_r wrapped into (-pi, pi]
    raw = by_angle(_branch_points(tmap, 0, wrap=True))
    assert np.all(np.abs(wrapped[:, 1]) <= math.pi)
    np.testing.assert_array_equal(wrapped[:, 0], raw[:, 0])
    np.testing.assert_allclose(np.exp(1j * wrapped[:, 1]), np.exp(1j * raw[:, 1]), rtol=0, atol=1e-12)
    fig = scan.plot()
    (ax,) = fig.axes
    solid = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    for lines, key in ((solid, "margin"), (dashed, "margin_pbh")):
        assert len(lines) == len(np.unique(scan.branch))
        got = set()
        for ln in lines:
            got |= set(zip(np.asarray(ln.get_xdata()).tolist(), np.asarray(ln.get_ydata()).tolist()))
        assert got == set(zip(scan.s.tolist(), getattr(scan, key).tolist()))
    fig = grid.plot()
    with np.errstate(divide="ignore"):
        L = np.log10(grid.cond)
    L = np.where(np.isinf(L), 17.0, L)
    for i, lab in enumerate(grid.labels):
        ax = fig.axes[[a.get_title() for a in fig.axes].index(lab)]
        np.testing.assert_array_equal(np.asarray(ax.collections[0].get_array()).reshape(L[i].T.shape), L[i].T)
    fig = cost.plot()
    ax = fig.axes[0]
    np.testing.assert_allclose([p.get_height() for p in ax.patches], cost.seconds[0] * 1e6, rtol=1e-15)
    plt.close("all")
    with pytest.raises(ValueError, match="does not exist"):
        zd.save(tmp_path / "missing" / "zd.npz")


# --- bad input -----------------------------------------------------------------------------------
class _NoGravity:
    nq = 3
    params = PAPER

    def mass_matrix(self, q, *, dm=None):
        return np.eye(3)


@pytest.mark.parametrize("theta", [3.2, -4.0, float("nan"), float("inf")])
def test_bad_angle(cp, theta):
    with pytest.raises(ValueError, match="theta_rd"):
        zero_dynamics_equilibria(cp, theta)


@pytest.mark.parametrize("dm", [-1.5, float("nan")])
def test_bad_payload(cp, dm):
    with pytest.raises(ValueError, match="dm"):
        zero_dynamics_equilibria(cp, 0.0, dm=dm)
    with pytest.raises(ValueError, match="dm"):
        critical_angle(cp, dm=dm)
    with pytest.raises(ValueError, match="dm"):
        controllability(cp, np.zeros(3), dm=dm)


def test_bad_model_and_arguments(cp):
    for f in (lambda m: zero_dynamics_equilibria(m, 0.0), lambda m: critical_angle(m),
              lambda m: torque_equilibria(m, 0.0), lambda m: controllability(m, np.zeros(3))):
        with pytest.raises(ValueError, match="lacks"):
            f(_NoGravity())
    with pytest.raises(ValueError, match="tau_bar"):
        torque_equilibria(cp, float("nan"))
    with pytest.raises(ValueError, match="q_eq"):
        controllability(cp, np.zeros(2))
    with pytest.raises(ValueError, match="tau_range"):
        trace_torque_equilibria(cp, tau_range=(1.0, -1.0))
    assert torque_equilibria(cp, 50.0) == []  # beyond the largest holding torque: none
