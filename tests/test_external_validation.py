"""The statics of CP(n) and of the MuJoCo chain against classical solutions that owe nothing to rsip.

References: the large-deflection cantilever under a tip load (Bisshopp and Drucker's elliptic
integral solution), Euler's buckling load pi^2 / 4 of the column under a tip load, and
Greenhill's 9/4 j_{-1/3}^2 = 7.837 under its own weight. Each reference is first checked against
a direct numerical solution of its boundary-value problem (scipy's ODE solver and root finder),
then the models are compared with it: CP(n) converges fast, the chain at second order in N.
"""

import numpy as np
import pytest
from scipy import integrate, optimize, special

from rsip import CurvatureModel, Params, equilibria
from rsip.mujoco import Chain

G = 9.81


def bisshopp_drucker(alpha):
    """Tip (x, y) of the horizontal cantilever (length 1, the rod along -x), load ratio alpha."""
    def residual(th0):
        m = (1 + np.sin(th0)) / 2
        return special.ellipk(m) - special.ellipkinc(np.arcsin(1 / np.sqrt(2 * m)), m) - np.sqrt(alpha)

    th0 = optimize.brentq(residual, 1e-12, np.pi / 2 - 1e-12, xtol=1e-15)
    m = (1 + np.sin(th0)) / 2
    phi1 = np.arcsin(1 / np.sqrt(2 * m))
    sag = 1 - 2 / np.sqrt(alpha) * (special.ellipe(m) - special.ellipeinc(phi1, m))
    return np.array([-np.sqrt(2 * np.sin(th0) / alpha), -sag])


def cantilever_by_shooting(alpha):
    """The same tip by shooting on theta'' = -alpha cos(theta) (slope from the horizontal, s in [0, 1],
    theta(0) = 0, theta'(1) = 0)."""
    def run(curv0):
        rhs = lambda s, y: [y[1], -alpha * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])]
        return integrate.solve_ivp(rhs, (0, 1), [0.0, curv0, 0.0, 0.0], rtol=1e-12, atol=1e-12).y[:, -1]

    curv0 = optimize.brentq(lambda c: run(c)[1], 0.0, alpha, xtol=1e-14)
    end = run(curv0)
    return np.array([-end[2], -end[3]])


def column_by_shooting(load):
    """Lowest load factor q of EI theta'' + q w(s) theta = 0, theta(0) = 0, theta'(1) = 0 (the
    linearised upright column clamped at s = 0), for the weight distribution load(s)."""
    def end_slope(q):
        rhs = lambda s, y: [y[1], -q * load(s) * y[0]]
        return integrate.solve_ivp(rhs, (0, 1), [0.0, 1.0], rtol=1e-12, atol=1e-12).y[1, -1]

    return optimize.brentq(end_slope, 1.0, 9.0, xtol=1e-13)


EULER = np.pi ** 2 / 4
GREENHILL = 9 / 4 * optimize.brentq(lambda x: special.jv(-1 / 3, x), 1.0, 2.5, xtol=1e-15) ** 2


@pytest.mark.parametrize("alpha", [1.0, 2.0, 5.0])
def test_bisshopp_drucker_solves_the_cantilever(alpha):
    assert np.allclose(bisshopp_drucker(alpha), cantilever_by_shooting(alpha), atol=1e-9)


def test_buckling_references_solve_their_columns():
    assert abs(column_by_shooting(lambda s: 1.0) - EULER) < 1e-9  # the tip load carried by every section
    assert abs(column_by_shooting(lambda s: 1.0 - s) - GREENHILL) < 1e-8  # the weight above s
    assert abs(GREENHILL - 7.837) < 5e-4


def _tip_error(plant, ref):
    return min(np.linalg.norm(e.tip - ref) for e in equilibria(plant, np.pi / 2))


@pytest.mark.parametrize("alpha", [1.0, 2.0, 5.0])
def test_cp_converges_to_the_cantilever(alpha):
    ref = bisshopp_drucker(alpha)
    p = Params(k=G / alpha)
    e2 = _tip_error(CurvatureModel(p), ref)
    e5 = _tip_error(CurvatureModel(p.replace(n=5), basis="legendre"), ref)
    assert e5 < 1e-2 * e2 and e5 < 5e-6


def test_chain_converges_to_the_cantilever_at_second_order():
    ref = bisshopp_drucker(2.0)
    e = [_tip_error(Chain(Params(k=G / 2.0), n_links=n, regularization=1e-9), ref) for n in (21, 41)]
    order = np.log(e[0] / e[1]) / np.log(41 / 21)
    assert 1.8 < order < 2.3 and e[1] < 2e-4


def _critical(hessian_at):
    """The weight w at which H(w) = K + w H_w becomes singular (H affine in w: two evaluations)."""
    ha, hb = hessian_at(0.5), hessian_at(1.0)
    hw = 2 * (hb - ha)
    lam = np.linalg.eigvals(np.linalg.solve(-hw, ha - 0.5 * hw)).real
    return lam[lam > 0].min()


def _cp_hessian(n, **fields):
    model = CurvatureModel(Params(n=n, **fields), basis="legendre")
    return (model.stiffness_matrix() + model.gravity_jacobian(np.zeros(model.nq)))[1:, 1:]


def test_cp_buckles_at_euler_and_greenhill_loads():
    assert abs(_critical(lambda m: _cp_hessian(5, m=m)) * G / EULER - 1) < 1e-7
    assert abs(_critical(lambda r: _cp_hessian(5, m=0.0, rho=r)) * G / GREENHILL - 1) < 1e-5


def test_chain_buckling_loads_converge_at_second_order():
    def chain_h(n, **fields):
        chain = Chain(Params(**fields), n_links=n, regularization=1e-9 if "rho" not in fields else 0.0)
        return chain.potential_hessian(np.zeros(n))

    for ref, hess in ((EULER, lambda n: lambda m: chain_h(n, m=m)),
                      (GREENHILL, lambda n: lambda r: chain_h(n, m=0.0, rho=r))):
        err = [abs(_critical(hess(n)) * G / ref - 1) for n in (21, 41)]
        order = np.log(err[0] / err[1]) / np.log(41 / 21)
        assert 1.8 < order < 2.3 and err[1] < 1e-3
