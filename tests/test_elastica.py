"""The exact elastica (rsip.elastica): closed forms, completeness, stability, blue-sky angle."""

import math

import numpy as np
import pytest
from scipy import optimize, special

from rsip import elastica as E
from rsip.params import PAPER

SHOOT_TOL = 1e-10  # rad or m: shooting (DOP853, rtol 1e-12) against closed forms


def _buckled_closed_form(params, dm=0.0):
    """Clamped-free column under its tip load at theta_rd = 0 (rho = 0): with p = sin(phi/2),
    lambda = K(p^2), tip = (2 p / lambda, 2 E(p^2) / K(p^2) - 1) L (elliptic integrals)."""
    lam = E.critical_load_ratio(params, dm=dm)
    phi = optimize.brentq(
        lambda a: special.ellipk(math.sin(a / 2) ** 2) - lam, 1e-6, math.pi - 1e-9, xtol=1e-15
    )
    p = math.sin(phi / 2)
    K, Ek = special.ellipk(p * p), special.ellipe(p * p)
    return phi, np.array([2 * p / lam, 2 * Ek / K - 1]) * params.L


@pytest.mark.parametrize("dm", [0.0, 0.3])
def test_buckled_rod_matches_elliptic_closed_form(dm):
    phi, tip = _buckled_closed_form(PAPER, dm)
    sols = E.elastica_equilibria(PAPER, 0.0, dm=dm)
    assert len(sols) == 3
    left, straight, right = sols
    assert straight.tip_angle == 0.0 and np.allclose(straight.tip, [0.0, PAPER.L], atol=SHOOT_TOL)
    assert abs(left.tip_angle + phi) < SHOOT_TOL and abs(right.tip_angle - phi) < SHOOT_TOL
    # the rod bends towards -x for a positive tip angle (counter-clockwise from +y)
    assert np.allclose(right.tip, [-tip[0], tip[1]], atol=SHOOT_TOL)
    assert np.allclose(left.tip, tip, atol=SHOOT_TOL)
    assert [s.stable for s in sols] == [True, False, True]


def test_straight_rod_stability_follows_euler_load():
    # lambda = L sqrt(W / EJ): buckling at pi / 2
    stiff = PAPER.replace(k=PAPER.g * PAPER.m / (0.9 * math.pi / 2) ** 2)  # lambda = 0.9 pi/2
    soft = PAPER.replace(k=PAPER.g * PAPER.m / (1.1 * math.pi / 2) ** 2)
    s1 = E.elastica_equilibria(stiff, 0.0)
    assert len(s1) == 1 and s1[0].stable and s1[0].tip_angle == 0.0
    s2 = E.elastica_equilibria(soft, 0.0)
    assert len(s2) == 3 and not s2[1].stable
    assert math.isnan(E.blue_sky_angle(stiff))


def test_hanging_rod_is_stable_and_unique():
    sols = E.elastica_equilibria(PAPER, math.pi)
    assert len(sols) == 1 and sols[0].stable
    assert np.allclose(sols[0].tip, [0.0, -PAPER.L], atol=1e-9)


def test_shooting_is_odd_and_its_slope_is_the_jacobi_field():
    phis = np.linspace(-3.0, 3.0, 13)
    f, df = E.shooting_function(PAPER, phis, rho=0.2)
    f2, _ = E.shooting_function(PAPER, -phis, rho=0.2)
    assert np.allclose(f, -f2, atol=1e-12)
    h = 1e-6
    fp, _ = E.shooting_function(PAPER, phis + h, rho=0.2)
    fm, _ = E.shooting_function(PAPER, phis - h, rho=0.2)
    assert np.allclose((fp - fm) / (2 * h), df, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("theta_rd", [0.3, 1.0, 2.5])
def test_solutions_are_equilibria_and_mirror(theta_rd):
    sols = E.elastica_equilibria(PAPER, theta_rd, rho=0.1)
    mirror = E.elastica_equilibria(PAPER, -theta_rd, rho=0.1)
    assert len(sols) == len(mirror)
    for s, t in zip(sols, mirror[::-1]):
        assert abs(s.alpha[0] - theta_rd) < 1e-10
        assert abs(s.tip_angle + t.tip_angle) < 1e-9
        assert np.allclose(s.tip, t.tip * [-1, 1], atol=1e-9)
        # the backbone is unit speed and ends at the tip
        seg = np.linalg.norm(np.diff(s.points, axis=0), axis=1)
        assert np.allclose(seg.sum(), PAPER.L, rtol=1e-4)
        assert np.allclose(s.points[-1], s.tip)
        assert s.stable == (s.jacobi_min > 0)


def test_blue_sky_angle_separates_three_from_one():
    th = E.blue_sky_angle(PAPER)
    assert 1.45 < th < 1.55  # the paper's CP value is about pi/2; the exact rod snaps earlier
    assert len(E.elastica_equilibria(PAPER, th - 1e-3)) == 3
    assert len(E.elastica_equilibria(PAPER, th + 1e-3)) == 1
    # the payload raises it (Fig. 4)
    assert E.blue_sky_angle(PAPER, dm=0.3) > th + 0.2


def test_inclined_gravity_is_a_rotation():
    tilted = PAPER.replace(phi=0.3)
    a = E.elastica_equilibria(tilted, 0.5)
    b = E.elastica_equilibria(PAPER, 0.8)
    c, s = math.cos(0.3), math.sin(0.3)
    rot = np.array([[c, -s], [s, c]])  # p = R(-phi) p'
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert abs(x.tip_angle - (y.tip_angle - 0.3)) < 1e-9
        assert np.allclose(x.tip, y.tip @ rot, atol=1e-9)


def test_curvature_fit_recovers_cp_coefficients():
    sols = E.elastica_equilibria(PAPER, 0.5)
    q = sols[0].curvature_coefficients(2)
    assert q.shape == (2,) and np.all(np.isfinite(q))
    # a fit of an exactly affine curvature is exact
    s = sols[0]
    X = s.X / PAPER.L
    fake = E.ElasticaSolution(**{**s.__dict__, "alpha": 0.5 + 1.5 * X - 0.7 * X**2 / 2})
    assert np.allclose(fake.curvature_coefficients(2), [1.5, -0.7], atol=1e-12)


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="k must be > 0"):
        E.elastica_equilibria(PAPER.replace(k=0.0), 0.0)
    with pytest.raises(ValueError, match="dm"):
        E.elastica_equilibria(PAPER, 0.0, dm=-0.1)
    with pytest.raises(ValueError, match="n_grid"):
        E.elastica_equilibria(PAPER, 0.0, n_grid=3)
    with pytest.raises(ValueError, match="theta_rd"):
        E.elastica_equilibria(PAPER, float("nan"))
