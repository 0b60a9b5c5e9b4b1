"""SE(3) utilities: closed forms against matrix exponentials and series, identities, Magnus order."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from rsip import lie

TOL = 1e-13  # closed forms vs dense references
TOL_FD = 1e-7  # central differences, h = 1e-6

# rotation angles on both sides of the series / closed-form switch, and at the straight rod
ANGLES = [0.0, 1e-12, 1e-6, 1e-3, 0.3, 1.0, lie.SERIES_THRESHOLD * (1 - 1e-9),
          lie.SERIES_THRESHOLD * (1 + 1e-9), 3.0, math.pi, 7.5]


def twist(rng, angle, vscale=1.0):
    w = rng.normal(size=3)
    w *= angle / np.linalg.norm(w)
    return np.concatenate([w, vscale * rng.normal(size=3)])


def series(X, coeff, n=80):
    out = np.zeros_like(X)
    P = np.eye(X.shape[-1])
    for k in range(n):
        out = out + coeff(k) * P
        P = P @ X
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(20240613)


def test_hat_vee_roundtrip(rng):
    xi = rng.normal(size=(4, 5, 6))
    assert np.array_equal(lie.vee(lie.hat(xi)), xi)
    w, u = rng.normal(size=(2, 7, 3))
    np.testing.assert_allclose((lie.hat3(w) @ u[..., None])[..., 0], np.cross(w, u), atol=1e-15)
    np.testing.assert_array_equal(lie.vee3(lie.hat3(w)), w)


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_se3_matches_expm(rng, angle):
    for _ in range(3):
        xi = twist(rng, angle, vscale=2.0)
        g = lie.exp_se3(xi)
        np.testing.assert_allclose(g, expm(lie.hat(xi)), atol=TOL * max(1.0, angle))
        R = g[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(lie.exp_so3(xi[:3]), R, atol=1e-15)


def test_exp_se3_straight_is_exact():
    v = np.array([1.0, -2.0, 0.5])
    g = lie.exp_se3(np.concatenate([np.zeros(3), v]))
    expected = np.eye(4)
    expected[:3, 3] = v
    assert np.array_equal(g, expected)


def test_exp_batched_equals_loop(rng):
    xi = rng.normal(size=(3, 4, 6)) * 2.0
    g = lie.exp_se3(xi)
    for idx in np.ndindex(3, 4):
        np.testing.assert_allclose(g[idx], lie.exp_se3(xi[idx]), atol=1e-15)


def test_adjoints(rng):
    xi, x, y = rng.normal(size=(3, 6))
    g = lie.exp_se3(xi)
    # Ad_g x^ = g x^ g^-1, Ad_{exp xi} = expm(ad_xi)
    np.testing.assert_allclose(lie.hat(lie.Ad(g) @ x), g @ lie.hat(x) @ lie.inv_se3(g), atol=TOL)
    np.testing.assert_allclose(lie.Ad(g), expm(lie.ad(xi)), atol=TOL * 10)
    np.testing.assert_allclose(lie.Ad_inv(g), np.linalg.inv(lie.Ad(g)), atol=TOL)
    np.testing.assert_allclose(lie.inv_se3(g) @ g, np.eye(4), atol=TOL)
    np.testing.assert_allclose(lie.coAd(g), np.linalg.inv(lie.Ad(g)).T, atol=TOL)
    np.testing.assert_allclose(lie.coad(x), -lie.ad(x).T, atol=0)
    # bracket = matrix commutator; ad_a b = [a, b]
    comm = lie.hat(x) @ lie.hat(y) - lie.hat(y) @ lie.hat(x)
    np.testing.assert_allclose(lie.hat(lie.bracket(x, y)), comm, atol=TOL)
    np.testing.assert_allclose(lie.ad(x) @ y, lie.bracket(x, y), atol=TOL)


def test_jacobi_identity(rng):
    a, b, c = rng.normal(size=(3, 6))
    br = lie.bracket
    total = br(a, br(b, c)) + br(b, br(c, a)) + br(c, br(a, b))
    np.testing.assert_allclose(total, 0.0, atol=TOL * 10)


def test_ad_transpose_operand(rng):
    x, p = rng.normal(size=(2, 5, 6))
    B = lie.ad_transpose_operand(p)
    np.testing.assert_allclose(B @ x[..., None], np.swapaxes(lie.ad(x), -1, -2) @ p[..., None], atol=TOL)
    np.testing.assert_allclose(B, -np.swapaxes(B, -1, -2), atol=0)


def test_dexp_series_coefficients():
    c = lie.dexp_series(4)
    np.testing.assert_allclose(c[:, 0], [1 / 2, 1 / 6, 1 / 24, 1 / 120], rtol=1e-15)


@pytest.mark.parametrize("angle", ANGLES)
def test_dexp_matches_series(rng, angle):
    xi = twist(rng, angle, vscale=1.5)
    T = lie.dexp(xi)
    ref = series(lie.ad(xi), lambda k: 1.0 / math.factorial(k + 1))
    np.testing.assert_allclose(T, ref, atol=TOL * max(1.0, angle**2))


@pytest.mark.parametrize("angle", [0.0, 1e-4, 0.7, 1.99, 2.01, 5.0])
def test_dexp_is_the_tangent_operator(rng, angle):
    """``exp(-O) d exp(O) = (dexp(-O) dO)^`` and ``d exp(O) exp(-O) = (dexp(O) dO)^``."""
    O = twist(rng, angle)
    dO = rng.normal(size=6)
    h = 1e-6
    dE = (lie.exp_se3(O + h * dO) - lie.exp_se3(O - h * dO)) / (2 * h)
    Einv = lie.inv_se3(lie.exp_se3(O))
    np.testing.assert_allclose(lie.vee(Einv @ dE), lie.dexp(-O) @ dO, atol=TOL_FD)
    np.testing.assert_allclose(lie.vee(dE @ Einv), lie.dexp(O) @ dO, atol=TOL_FD)
    np.testing.assert_allclose(lie.Ad(lie.exp_se3(-O)) @ lie.dexp(O), lie.dexp(-O), atol=TOL * 10)


@pytest.mark.parametrize("angle", [0.0, 1e-4, 0.7, 1.99, 2.01, 5.0])
def test_dexp_dot_matches_finite_differences(rng, angle):
    O = twist(rng, angle)
    Od = rng.normal(size=6)
    h = 1e-6
    fd = (lie.dexp(O + h * Od) - lie.dexp(O - h * Od)) / (2 * h)
    np.testing.assert_allclose(lie.dexp_dot(O, Od), fd, atol=TOL_FD)


def test_dexp_continuous_across_threshold(rng):
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    v = rng.normal(size=3)
    th = lie.SERIES_THRESHOLD
    lo, hi = (np.concatenate([t * d, v]) for t in (th * (1 - 1e-12), th * (1 + 1e-12)))
    np.testing.assert_allclose(lie.dexp(lo), lie.dexp(hi), atol=1e-13)
    np.testing.assert_allclose(lie.exp_se3(lo), lie.exp_se3(hi), atol=1e-13)
    np.testing.assert_allclose(lie.dexp_dot(lo, v.repeat(2)), lie.dexp_dot(hi, v.repeat(2)), atol=1e-12)


@pytest.mark.parametrize("w", [0.0, 1e-9, 0.2, 1.0, 1.999, 2.001, 6.0, -3.0])
def test_se2_phi(w):
    phi, d1, d2 = (x[0] for x in lie.se2_phi(np.array([w])))
    u, wu = np.polynomial.legendre.leggauss(40)
    u, wu = (u + 1) / 2, wu / 2
    ref = [np.sum(wu * (1j * u) ** k * np.exp(1j * w * u)) for k in range(3)]
    np.testing.assert_allclose([phi, d1, d2], ref, atol=1e-15)


def test_magnus_constant_strain_is_exact(rng):
    xi = rng.normal(size=6) * 3.0
    for order in lie.MAGNUS_ORDERS:
        m = lie.magnus_points(order).size
        Om = lie.magnus(np.tile(xi, (m, 1)), 0.7, order)
        np.testing.assert_allclose(Om, 0.7 * xi, atol=1e-15)


def _integrate(order, n, xi_of):
    """``g(1)`` of ``g' = g hat(xi(X))`` with ``n`` Magnus steps."""
    g = np.eye(4)
    c = lie.magnus_points(order)
    for k in range(n):
        X0, h = k / n, 1.0 / n
        Om = lie.magnus(np.array([xi_of(X0 + ci * h) for ci in c]), h, order)
        g = g @ lie.exp_se3(Om)
    return g


@pytest.mark.parametrize("order", lie.MAGNUS_ORDERS)
def test_magnus_convergence_order(order):
    """A 3D strain varying in every component: the error falls as ``h^order``."""

    def xi_of(X):
        return np.array([1.0 + X, 2.0 * X**2, -1.5 + np.sin(2 * X), 1.0 + 0.3 * X, 0.2 * X, -0.1])

    ref = _integrate(6, 400, xi_of)
    e = [np.abs(_integrate(order, n, xi_of) - ref).max() for n in (8, 16)]
    rate = math.log2(e[0] / e[1])
    assert abs(rate - order) < 0.35, (order, e, rate)


def test_magnus_bad_order():
    with pytest.raises(ValueError, match="Magnus order"):
        lie.magnus_points(3)
    with pytest.raises(ValueError, match="shape"):
        lie.magnus(np.zeros((3, 6)), 1.0, 4)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-6, 6, allow_nan=False), min_size=6, max_size=6),
    st.floats(1e-8, 4.0),
)
def test_property_exp_inverse_and_dexp(vals, scale):
    xi = np.array(vals) * scale
    g = lie.exp_se3(xi)
    np.testing.assert_allclose(g @ lie.exp_se3(-xi), np.eye(4), atol=1e-12 * max(1.0, np.abs(xi).max()) ** 2)
    # exp(-O) d exp(O) = Ad_{exp(-O)} (d exp(O) exp(-O)):  Ad_{exp O} dexp(-O) = dexp(O)
    np.testing.assert_allclose(
        lie.Ad(g) @ lie.dexp(-xi), lie.dexp(xi), atol=1e-12 * max(1.0, np.abs(xi).max()) ** 3
    )
