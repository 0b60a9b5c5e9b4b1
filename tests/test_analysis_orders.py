"""Analysis at every order n = 2..8: the compiled static terms against the numpy
routes, CP(n) = SP(n) for the blue-sky angle, the measured values, and the convergence of CP(n)
toward the exact elastica."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from mp_fold import mp_fold

from rsip.analysis import critical_angle, trace_zero_dynamics, zero_dynamics_equilibria
from rsip.analysis.problems import make_problem, statics
from rsip.elastica import blue_sky_angle
from rsip.fast.statics import StaticsKernel
from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel
from rsip.params import Params

ORDERS = range(2, 9)
CP_SP = 1e-9  # rad: CP(n) and SP(n) blue-sky angles
MP_AGREE = 1e-11  # rad: CP(n)'s blue-sky angle against the 30-digit fold (tests/mp_fold.py)


def _params(n: int, **kw) -> Params:
    return replace(Params(), n=n, **kw)


def _states(model, rng, count=6):
    """Random states in the compiled kernels' range: curvature coefficients falling with order."""
    n = model.nq - 1
    scale = np.r_[3.0, [3.0 / (i + 1) for i in range(n)]]
    Q = rng.uniform(-1.0, 1.0, (4 * count, model.nq)) * scale
    Q = Q[model.state_range_mask(Q, compiled=True)][:count]
    assert len(Q) >= 3
    return Q


@pytest.mark.parametrize("n", ORDERS)
@pytest.mark.parametrize("rho", [0.0, 0.3])
def test_cp_compiled_statics_match_numpy(n, rho):
    rng = np.random.default_rng(n)
    base = CurvatureModel(_params(n, rho=rho))
    for model in (base, base.regularized):
        Q = _states(model, rng)
        G, dG = StaticsKernel(model).evaluate(Q, 0.3, True)
        Gn = model.gravity(Q, dm=0.3)
        Hn = model.gravity_jacobian(Q, dm=0.3)
        assert np.max(np.abs(G - Gn)) <= 1e-12 * np.max(np.abs(Gn))
        assert np.max(np.abs(dG - Hn)) <= 1e-12 * np.max(np.abs(Hn))


@pytest.mark.parametrize("n", ORDERS)
def test_sp_compiled_statics_match_numpy(n):
    """G against the numpy planar engine; the closed-form Hessian against central differences of
    it (the numpy route's own ``gravity_jacobian``, accurate to ~1e-9 relative)."""
    rng = np.random.default_rng(10 + n)
    model = StrainModel(_params(n, rho=0.3 if n % 2 else 0.0))
    Q = _states(model, rng, count=3)
    G, dG = StaticsKernel(model).evaluate(Q, 0.3, True)
    Gn = model.gravity(Q, dm=0.3)
    Hn = model.gravity_jacobian(Q, dm=0.3)
    assert np.max(np.abs(G - Gn)) <= 1e-12 * np.max(np.abs(Gn))
    assert np.max(np.abs(dG - Hn)) <= 1e-7 * np.max(np.abs(Hn))
    assert np.allclose(dG, np.swapaxes(dG, -1, -2), rtol=0.0, atol=1e-12 * np.max(np.abs(dG)))


def test_cp_refined_kernel_matches_numpy(monkeypatch):
    """A strongly curved state beyond the default nodes goes to the kernel on refined nodes, which
    agrees with the numpy route (that refines the same way). The numpy route is disabled while
    ``statics`` runs, so a fall-back to it fails instead of comparing numpy with numpy."""
    from rsip.analysis import problems

    model = CurvatureModel(_params(3))
    q = np.array([[0.3, 150.0, -60.0, 10.0]])
    assert not model.state_range_mask(q, compiled=True)[0] and model.state_range_mask(q)[0]
    level = int(model.statics_refinement(q)[0])
    assert level > 1
    G_ref, dG_ref = model.gravity(q, dm=0.0), model.gravity_jacobian(q, dm=0.0)
    built = []
    refined = problems._refined_kernel

    def spy(m, r):
        built.append(r)
        return refined(m, r)

    def numpy_route(*args, **kwargs):
        raise AssertionError("statics fell back to the numpy route")

    with monkeypatch.context() as mp:
        mp.setattr(problems, "_refined_kernel", spy)
        mp.setattr(model, "gravity", numpy_route)
        mp.setattr(model, "gravity_jacobian", numpy_route)
        G, dG = statics(model, q, 0.0, hessian=True)
    assert built == [level]
    assert np.allclose(G, G_ref, rtol=1e-12, atol=1e-12)
    assert np.allclose(dG, dG_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [3, 8])
def test_problem_compiled_equals_numpy_route(n):
    """The equilibrium problem's residual and Jacobian by the compiled terms and by numpy."""
    model = CurvatureModel(_params(n))
    a = make_problem(model, "zero_dynamics", 0.3)
    b = make_problem(model, "zero_dynamics", 0.3, compiled=False)
    rng = np.random.default_rng(3)
    Q = _states(model, rng, count=3)
    Y = a.y_of(Q, rng.uniform(-2.0, 2.0, len(Q)))
    Fa, Ja, Ha = a.eval(Y)
    Fb, Jb, Hb = b.eval(Y)
    assert np.allclose(Ha, Hb, rtol=1e-12, atol=1e-12)
    assert np.allclose(Fa, Fb, rtol=1e-10, atol=1e-10)
    # beyond two passive coordinates J is in the energy basis of K_22, which multiplies the
    # rounding of H by up to |P^-1|^2 (~1e10 for n = 8): the two routes agree to that
    assert np.allclose(Ja, Jb, rtol=0.0, atol=(1e-12 if n <= 2 else 1e-5) * np.max(np.abs(Jb)))


def _cp(n):
    return CurvatureModel(_params(n))


def _sp(n):
    return StrainModel(_params(n))


@pytest.mark.parametrize("n", ORDERS)
def test_cp_equals_sp_blue_sky_angle(n):
    th_cp = critical_angle(_cp(n), dm=0.0)
    th_sp = critical_angle(_sp(n), dm=0.0)
    assert abs(th_cp - th_sp) < CP_SP, (n, th_cp, th_sp)


@pytest.mark.parametrize("n, dm, value", [(3, 0.0, 1.4755), (4, 0.0, 1.5010), (3, 0.3, 1.8078), (4, 0.3, 1.8593)])
def test_known_values(n, dm, value):
    """CP(n)'s blue-sky angle against the fold solved at 30 digits by mpmath from the paper's
    formulas (``tests/mp_fold.py``; Newton started from the analysis' fold rounded to 2 digits),
    and its fold configuration. ``value``: the 4-digit figure the docs quote (a regression pin)."""
    model = _cp(n)
    th = critical_angle(model, dm=dm)
    fold = min((f for f in trace_zero_dynamics(model, dm=dm).folds if f.value > 0.0), key=lambda f: f.value)
    exact = mp_fold(model.params, n, dm, np.round(np.r_[fold.value, fold.q[1:]], 2))
    assert abs(th - exact[0]) < MP_AGREE, (th, exact[0])
    np.testing.assert_allclose(fold.q[1:], exact[1:], rtol=0, atol=1e-8 * (1.0 + np.max(np.abs(exact[1:]))))
    assert abs(exact[0] - value) < 5e-5


def test_zero_dynamics_equilibria_any_order():
    """At theta_rd = 0 the straight rod is an equilibrium of every order (G_2 = 0 there), a saddle
    (the paper's load, (m g L / k = 9.8), is above the buckling load pi^2 / 4), with a stable
    buckled pair beside it; SP(n) has the same equilibria as CP(n) (L = 1 m: the same coordinates,
    ``cp_sp_scaling`` is the identity)."""
    for n in (3, 8):
        found = []
        for model in (_cp(n), _sp(n)):
            eqs = sorted(zero_dynamics_equilibria(model, 0.0), key=lambda e: tuple(e.q[1:3]))
            straight = [e for e in eqs if np.max(np.abs(e.q)) < 1e-8]
            assert len(straight) == 1 and straight[0].kind == "saddle", (model.name, n, eqs)
            assert sum(e.stable for e in eqs) == 2, (model.name, n, eqs)
            found.append(eqs)
        cp_eqs, sp_eqs = found
        assert [e.kind for e in cp_eqs] == [e.kind for e in sp_eqs]
        for a, b in zip(cp_eqs, sp_eqs):
            assert np.max(np.abs(a.q - b.q)) < 1e-6 * (1.0 + np.max(np.abs(a.q))), (n, a.q, b.q)


def test_convergence_toward_elastica():
    """CP(n) approaches the exact rod's blue-sky angle, from alternating sides for n = 2..7 (at
    n = 8 the error, ~1e-6 rad, is at the elastica solver's own accuracy), with an error that
    falls at every order."""
    exact = blue_sky_angle(Params())
    err = np.array([critical_angle(_cp(n), dm=0.0) - exact for n in ORDERS])
    assert np.all(np.abs(err[1:]) < np.abs(err[:-1])), err
    assert np.all(np.sign(err[:6][1:]) == -np.sign(err[:6][:-1])), err
    assert abs(err[-1]) < 1e-5
