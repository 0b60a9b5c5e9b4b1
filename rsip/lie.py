"""SE(3) and se(3) utilities for the Strain Parametrization (paper Section III-B).

Conventions (SoRoSim's): a twist is ``xi = [omega, v]`` with the **angular part first**,
``omega, v in R^3``; ``hat(xi) = [[hat3(omega), v], [0, 0]]`` is its ``4 x 4`` matrix. A pose
``g = [[R, p], [0, 1]]``. Adjoint maps act on twists in the same ordering:

    Ad_g = [[R, 0], [p^ R, R]],     ad_xi = [[w^, 0], [v^, w^]],
    coad_xi = ad*_xi = -ad_xi^T = [[w^, v^], [0, w^]],     coAd_g = Ad_g^{-T}.

The tangent operator (right-trivialised differential of the exponential, SoRoSim's ``T_Omega``)

    dexp(Omega) = sum_k ad_Omega^k / (k + 1)!   so that   d/dt exp(Omega) exp(Omega)^{-1}
                = (dexp(Omega) Omega_dot)^,    exp(-Omega) d/dt exp(Omega) = (dexp(-Omega) Omega_dot)^.

All functions accept leading batch dimensions (``(..., 6)``, ``(..., 4, 4)``). Closed forms are
used for rotation angles ``theta = |omega| >= 2``; below, Taylor series in ``theta^2`` (exact to
rounding: the truncation error is < 1e-28), so the straight rod (``omega = 0``) is exact and free of
``0 / 0``. The series coefficients of ``dexp`` are derived once, exactly, from the minimal
polynomial of ``ad`` on se(3), ``x (x^2 + theta^2)^2``.

Magnus expansion (:func:`magnus`) for the rod equation ``g' = g hat(xi(X))`` (right action): Zanna's
Gauss-point formulas of order 2 and 4, as SoRoSim uses, and the 6th-order Blanes-Casas-Ros formula.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from fractions import Fraction

import numpy as np

__all__ = [
    "MAGNUS_ORDERS",
    "Ad",
    "Ad_inv",
    "ad",
    "ad_transpose_operand",
    "bracket",
    "coAd",
    "coad",
    "dexp",
    "dexp_dot",
    "dexp_series",
    "exp_se3",
    "exp_so3",
    "hat",
    "hat3",
    "inv_se3",
    "magnus",
    "magnus_combine",
    "magnus_points",
    "se2_phi",
    "vee",
    "vee3",
]

SERIES_THRESHOLD = 2.0
"""Rotation angles below this use the Taylor series (in ``theta^2``) instead of closed forms."""

MAGNUS_ORDERS = (2, 4, 6)

_N_TERMS = 16  # series terms in t = theta^2: |t|^16 / (2*16 + 1)! < 1e-27 for theta < 2


# --- hat / vee ---------------------------------------------------------------------------------
def _levi_civita() -> np.ndarray:
    e = np.zeros((3, 3, 3))
    e[0, 1, 2] = e[1, 2, 0] = e[2, 0, 1] = 1.0
    e[0, 2, 1] = e[2, 1, 0] = e[1, 0, 2] = -1.0
    return e


# Linear maps applied by one matmul (fewer numpy calls than assembling blocks):
_HAT3 = -_levi_civita().reshape(3, 9)  # w -> vec(hat3(w)): hat3(w)_ij = -eps_ijk w_k
_AD = np.zeros((6, 6, 6))  # xi -> ad_xi
_AD[:3, :3, :3] = _AD[:3, 3:, 3:] = _HAT3.reshape(3, 3, 3)
_AD[3:, 3:, :3] = _HAT3.reshape(3, 3, 3)
_AD = _AD.reshape(6, 36)
_BRACKET = _AD.reshape(6, 6, 6).transpose(0, 2, 1).reshape(36, 6)  # vec(a b^T) -> [a, b]
_ADT = np.zeros((6, 6, 6))  # p -> B(p) = [[p_w^, p_v^], [p_v^, 0]]
_ADT[:3, :3, :3] = _ADT[3:, :3, 3:] = _ADT[3:, 3:, :3] = _HAT3.reshape(3, 3, 3)
_ADT = _ADT.reshape(6, 36)


def hat3(w) -> np.ndarray:
    """Skew matrix ``w^`` with ``w^ u = w x u``: ``(..., 3) -> (..., 3, 3)``."""
    w = np.asarray(w, dtype=float)
    return (w @ _HAT3).reshape(w.shape[:-1] + (3, 3))


def vee3(W) -> np.ndarray:
    """Inverse of :func:`hat3`: ``(..., 3, 3) -> (..., 3)`` (uses the skew part)."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]], -1
    )


def hat(xi) -> np.ndarray:
    """se(3) matrix of a twist ``[omega, v]``: ``(..., 6) -> (..., 4, 4)``."""
    xi = np.asarray(xi, dtype=float)
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = hat3(xi[..., :3])
    out[..., :3, 3] = xi[..., 3:]
    return out


def vee(X) -> np.ndarray:
    """Inverse of :func:`hat`: ``(..., 4, 4) -> (..., 6)``."""
    X = np.asarray(X, dtype=float)
    return np.concatenate([vee3(X[..., :3, :3]), X[..., :3, 3]], axis=-1)


# --- scalar coefficient functions with small-angle series ---------------------------------------
def _series_eval(coeffs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Horner evaluation of ``sum_n coeffs[n] t^n``."""
    out = np.full_like(t, coeffs[-1])
    for c in coeffs[-2::-1]:
        out = out * t + c
    return out


def _alt_fact_series(offset: int) -> np.ndarray:
    """Coefficients of ``sum_n (-1)^n t^n / (2 n + offset)!``."""
    return np.array([(-1) ** n / math.factorial(2 * n + offset) for n in range(_N_TERMS)])


_SIN_C = _alt_fact_series(1)  # sin(theta) / theta
_COS_C = _alt_fact_series(2)  # (1 - cos(theta)) / theta^2
_SIN3_C = _alt_fact_series(3)  # (theta - sin(theta)) / theta^3


def _exp_coefficients(t: np.ndarray):
    """``(sin th / th, (1 - cos th) / th^2, (th - sin th) / th^3)`` at ``t = th^2``."""
    small = t < SERIES_THRESHOLD**2
    a = _series_eval(_SIN_C, t)
    b = _series_eval(_COS_C, t)
    c = _series_eval(_SIN3_C, t)
    if not np.all(small):
        th = np.sqrt(np.where(small, 1.0, t))
        s, co = np.sin(th), np.cos(th)
        a = np.where(small, a, s / th)
        b = np.where(small, b, (1.0 - co) / th**2)
        c = np.where(small, c, (th - s) / th**3)
    return a, b, c


def _dexp_series_coefficients(f: Callable[[int], Fraction], n_terms: int) -> list[list[Fraction]]:
    """Series in ``t = theta^2`` of the coefficients ``a_1..a_4`` with
    ``sum_k f(k) ad^k = f(0) I + sum_i a_i(t) ad^i`` on se(3).

    ``ad`` satisfies its minimal polynomial ``x^5 = -2 t x^3 - t^2 x``; reduce every power
    ``x^k`` to ``sum_i r_{k,i}(t) x^i`` (polynomials in ``t`` with integer coefficients).
    """
    kmax = 2 * n_terms + 6
    a = [[Fraction(0)] * n_terms for _ in range(4)]
    r = [[Fraction(1)], [], [], []]  # x^1

    def padd(p, q, scale_t=0, c=1):
        out = list(p)
        for j, v in enumerate(q):
            idx = j + scale_t
            while len(out) <= idx:
                out.append(Fraction(0))
            out[idx] += c * v
        return out

    for k in range(1, kmax + 1):
        fk = f(k)
        for i in range(4):
            for j, v in enumerate(r[i]):
                if j < n_terms:
                    a[i][j] += fk * v
        r1, r2, r3, r4 = r
        r = [padd([], r4, 2, -1), list(r1), padd(r2, r4, 1, -2), list(r3)]
    return a


def dexp_series(n_terms: int = _N_TERMS) -> np.ndarray:
    """Taylor coefficients (in ``t = theta^2``) of the ``dexp`` coefficients ``a_1..a_4``,
    ``(4, n_terms)``; exact rationals rounded to float."""
    a = _dexp_series_coefficients(lambda k: Fraction(1, math.factorial(k + 1)), n_terms)
    return np.array([[float(v) for v in row] for row in a])


_DEXP_C = dexp_series()
_DEXP_DC = _DEXP_C[:, 1:] * np.arange(1, _N_TERMS)  # d a_i / dt


def _dexp_coefficients(t: np.ndarray, derivative: bool = False):
    """``a_i(t)`` (and ``d a_i / dt`` if asked) of ``dexp = I + sum_i a_i ad^i``, each ``t.shape``.

    Closed forms (theta >= 2; c = cos theta, s = sin theta):
    ``a1 = (4 - 4c - th s) / (2 th^2)``, ``a2 = (4 th - 5 s + th c) / (2 th^3)``,
    ``a3 = (2 - 2c - th s) / (2 th^4)``, ``a4 = (2 th - 3 s + th c) / (2 th^5)``.
    """
    small = t < SERIES_THRESHOLD**2
    a = [_series_eval(_DEXP_C[i], t) for i in range(4)]
    da = [_series_eval(_DEXP_DC[i], t) for i in range(4)] if derivative else None
    if not np.all(small):
        th = np.sqrt(np.where(small, 1.0, t))
        s, c = np.sin(th), np.cos(th)
        n1 = 4 - 4 * c - th * s
        n2 = 4 * th - 5 * s + th * c
        n3 = 2 - 2 * c - th * s
        n4 = 2 * th - 3 * s + th * c
        big = [n1 / (2 * th**2), n2 / (2 * th**3), n3 / (2 * th**4), n4 / (2 * th**5)]
        a = [np.where(small, ai, bi) for ai, bi in zip(a, big)]
        if derivative:
            # d/dth, then d/dt = (d/dth) / (2 th); n2' = n1, n4' = n3
            d1 = (3 * s - th * c) / (2 * th**2) - n1 / th**3
            d2 = n1 / (2 * th**3) - 3 * n2 / (2 * th**4)
            d3 = (s - th * c) / (2 * th**4) - 2 * n3 / th**5
            d4 = n3 / (2 * th**5) - 5 * n4 / (2 * th**6)
            da = [np.where(small, di, bi / (2 * th)) for di, bi in zip(da, [d1, d2, d3, d4])]
    return a, da


# --- exponential and adjoints ---------------------------------------------------------------
def exp_so3(w) -> np.ndarray:
    """Rodrigues: ``(..., 3) -> (..., 3, 3)``."""
    w = np.asarray(w, dtype=float)
    a, b, _ = _exp_coefficients(np.einsum("...i,...i->...", w, w))
    W = hat3(w)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def exp_se3(xi) -> np.ndarray:
    """Closed-form exponential of a twist: ``(..., 6) -> (..., 4, 4)``.

    ``R = I + A w^ + B w^2``, ``p = (I + B w^ + C w^2) v`` with ``A = sin th / th``,
    ``B = (1 - cos th) / th^2``, ``C = (th - sin th) / th^3`` (series below ``th = 2``).
    """
    xi = np.asarray(xi, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    a, b, c = _exp_coefficients(np.einsum("...i,...i->...", w, w))
    W = hat3(w)
    W2 = W @ W
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = np.eye(3) + a[..., None, None] * W + b[..., None, None] * W2
    out[..., :3, 3] = v + ((b[..., None, None] * W + c[..., None, None] * W2) @ v[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def inv_se3(g) -> np.ndarray:
    """Inverse pose ``[[R^T, -R^T p], [0, 1]]``, ``(..., 4, 4)``."""
    g = np.asarray(g, dtype=float)
    Rt = np.swapaxes(g[..., :3, :3], -1, -2)
    out = np.zeros_like(g)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, g[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def Ad(g) -> np.ndarray:
    """Adjoint ``Ad_g = [[R, 0], [p^ R, R]]``: ``(..., 4, 4) -> (..., 6, 6)``."""
    g = np.asarray(g, dtype=float)
    R, p = g[..., :3, :3], g[..., :3, 3]
    out = np.zeros(g.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = hat3(p) @ R
    return out


def Ad_inv(g) -> np.ndarray:
    """``Ad_g^{-1} = Ad_{g^{-1}} = [[R^T, 0], [-R^T p^, R^T]]``, ``(..., 6, 6)``."""
    g = np.asarray(g, dtype=float)
    Rt = np.swapaxes(g[..., :3, :3], -1, -2)
    out = np.zeros(g.shape[:-2] + (6, 6))
    out[..., :3, :3] = Rt
    out[..., 3:, 3:] = Rt
    out[..., 3:, :3] = -Rt @ hat3(g[..., :3, 3])
    return out


def coAd(g) -> np.ndarray:
    """Coadjoint ``coAd_g = Ad_g^{-T} = [[R, p^ R], [0, R]]`` (maps body to spatial wrenches)."""
    return np.swapaxes(Ad_inv(g), -1, -2)


def ad(xi) -> np.ndarray:
    """``ad_xi = [[w^, 0], [v^, w^]]``: ``(..., 6) -> (..., 6, 6)``; ``ad_a b = [a, b]``."""
    xi = np.asarray(xi, dtype=float)
    return (xi @ _AD).reshape(xi.shape[:-1] + (6, 6))


def coad(xi) -> np.ndarray:
    """``ad*_xi = -ad_xi^T = [[w^, v^], [0, w^]]`` (SoRoSim's ``coadj``), ``(..., 6, 6)``."""
    return -np.swapaxes(ad(xi), -1, -2)


def bracket(a, b) -> np.ndarray:
    """Lie bracket ``[a, b] = ad_a b = [wa x wb, wa x vb + va x wb]``, broadcasting, ``(..., 6)``."""
    a = np.asarray(a)
    b = np.asarray(b)
    outer = a[..., :, None] * b[..., None, :]
    return outer.reshape(outer.shape[:-2] + (36,)) @ _BRACKET


def ad_transpose_operand(p) -> np.ndarray:
    """``B(p)`` with ``ad_x^T p = B(p) x`` for all ``x``: ``[[p_w^, p_v^], [p_v^, 0]]``.

    ``B(p)`` is skew-symmetric; it is what makes the Christoffel-consistent Coriolis matrix
    skew (see :mod:`rsip.models.sp`). ``(..., 6) -> (..., 6, 6)``.
    """
    p = np.asarray(p, dtype=float)
    return (p @ _ADT).reshape(p.shape[:-1] + (6, 6))


# --- tangent operator -------------------------------------------------------------------------
def dexp(Omega) -> np.ndarray:
    """Tangent operator ``T(Omega) = sum_k ad_Omega^k / (k + 1)!`` in closed form, ``(..., 6, 6)``.

    ``T = I + a1 ad + a2 ad^2 + a3 ad^3 + a4 ad^4`` (coefficients in :func:`_dexp_coefficients`).
    ``exp(Omega)^{-1} d exp(Omega) = (T(-Omega) dOmega)^ = (Ad_{exp(-Omega)} T(Omega) dOmega)^``.
    """
    Omega = np.asarray(Omega, dtype=float)
    w = Omega[..., :3]
    (a1, a2, a3, a4), _ = _dexp_coefficients(np.einsum("...i,...i->...", w, w))
    X = ad(Omega)
    X2 = X @ X
    X3 = X2 @ X
    X4 = X3 @ X
    e = (..., None, None)
    return np.eye(6) + a1[e] * X + a2[e] * X2 + a3[e] * X3 + a4[e] * X4


def dexp_dot(Omega, Omega_dot) -> np.ndarray:
    """Time derivative of :func:`dexp` along ``Omega_dot``, ``(..., 6, 6)``.

    ``d/dt T = sum_i (da_i/dt) ad^i + a_i d(ad^i)/dt`` with ``d(ad)/dt = ad_{Omega_dot}``,
    ``da_i/dt = a_i'(t) * 2 w . w_dot`` (``t = |w|^2``).
    """
    Omega = np.asarray(Omega, dtype=float)
    Od = np.asarray(Omega_dot, dtype=float)
    w, wd = Omega[..., :3], Od[..., :3]
    (a1, a2, a3, a4), (d1, d2, d3, d4) = _dexp_coefficients(
        np.einsum("...i,...i->...", w, w), derivative=True
    )
    td = 2.0 * np.einsum("...i,...i->...", w, wd)
    X = ad(Omega)
    Y = ad(Od)
    X2 = X @ X
    X3 = X2 @ X
    X4 = X3 @ X
    Y2 = Y @ X + X @ Y
    Y3 = Y2 @ X + X2 @ Y
    Y4 = Y3 @ X + X3 @ Y
    e = (..., None, None)
    return (
        (d1 * td)[e] * X + (d2 * td)[e] * X2 + (d3 * td)[e] * X3 + (d4 * td)[e] * X4
        + a1[e] * Y + a2[e] * Y2 + a3[e] * Y3 + a4[e] * Y4
    )


# --- Magnus expansion -----------------------------------------------------------------------
def magnus_points(order: int) -> np.ndarray:
    """Gauss-Legendre abscissae on ``[0, 1]`` where :func:`magnus` samples the strain."""
    if order == 2:
        return np.array([0.5])
    if order == 4:
        r = math.sqrt(3.0) / 6.0
        return np.array([0.5 - r, 0.5 + r])
    if order == 6:
        r = math.sqrt(15.0) / 10.0
        return np.array([0.5 - r, 0.5, 0.5 + r])
    raise ValueError(f"Magnus order must be one of {MAGNUS_ORDERS}, got {order!r}")


def magnus_combine(points: Sequence, order: int, br: Callable = bracket):
    """Magnus approximation ``Omega`` of one step of ``g' = g hat(xi)`` from the *scaled* strain
    samples ``h * xi(X0 + c_i h)`` at :func:`magnus_points` ``c_i``.

    Works for any objects with ``+``, ``-``, scalar ``*`` and a bilinear bracket ``br`` (arrays,
    polynomials in q, jets); every term of degree ``r`` in the samples carries ``h^r``, so the
    samples come pre-multiplied by ``h``.

    * order 2: ``Omega = h xi_1`` (midpoint);
    * order 4 (Zanna, SoRoSim): ``Omega = h/2 (xi_1 + xi_2) + sqrt(3) h^2 / 12 [xi_1, xi_2]``;
    * order 6 (Blanes-Casas-Ros for ``Y' = A Y``, applied as ``Omega(xi) = -Omega_left(-xi)``
      because the rod frame obeys ``g' = g xi`` and ``(g^{-1})' = -xi g^{-1}``).
    """
    if order == 2:
        (x1,) = points
        return x1
    if order == 4:
        x1, x2 = points
        return 0.5 * (x1 + x2) + (math.sqrt(3.0) / 12.0) * br(x1, x2)
    if order == 6:
        a_1, a_2, a_3 = (-1.0 * x for x in points)
        r15 = math.sqrt(15.0)
        al1 = a_2
        al2 = (r15 / 3.0) * (a_3 - a_1)
        al3 = (10.0 / 3.0) * (a_3 - 2.0 * a_2 + a_1)
        c1 = br(al1, al2)
        c2 = (-1.0 / 60.0) * br(al1, 2.0 * al3 + c1)
        om = al1 + (1.0 / 12.0) * al3 + (1.0 / 240.0) * br(-20.0 * al1 - al3 + c1, al2 + c2)
        return -1.0 * om
    raise ValueError(f"Magnus order must be one of {MAGNUS_ORDERS}, got {order!r}")


def magnus(xi, h, order: int = 4) -> np.ndarray:
    """Magnus step ``Omega`` for strain samples ``xi (..., m, 6)`` taken at
    ``X0 + magnus_points(order) * h``; ``h`` scalar or ``(...)``. Returns ``(..., 6)``;
    ``g(X0 + h) ~ g(X0) exp(Omega)``."""
    xi = np.asarray(xi, dtype=float)
    c = magnus_points(order)
    if xi.shape[-2:] != (len(c), 6):
        raise ValueError(f"xi must have shape (..., {len(c)}, 6) for order {order}, got {xi.shape}")
    h = np.asarray(h, dtype=float)[..., None, None]
    pts = h * xi
    return magnus_combine([pts[..., i, :] for i in range(len(c))], order)


# --- planar helper ----------------------------------------------------------------------------
_PHI_X, _PHI_W = np.polynomial.legendre.leggauss(8)
_PHI_X = (_PHI_X + 1.0) / 2.0
_PHI_W = _PHI_W / 2.0
_PHI_Q = np.stack([_PHI_W, _PHI_W * 1j * _PHI_X, _PHI_W * (1j * _PHI_X) ** 2], axis=-1)  # (8, 3)


def se2_phi(w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``phi(w) = (e^{iw} - 1) / (i w) = int_0^1 e^{i w u} du`` and its first two derivatives.

    In SE(2) (complex positions) ``exp([w, v]) = (w, v phi(w))``. For ``|w| <= 2`` an 8-point
    Gauss rule in ``u`` (error < 1e-18, no cancellation at ``w -> 0``); closed forms beyond.
    Returns three complex arrays of ``w``'s shape.
    """
    w = np.asarray(w, dtype=float)
    out = np.exp(1j * w[..., None] * _PHI_X) @ _PHI_Q
    phi, d1, d2 = out[..., 0], out[..., 1], out[..., 2]
    big = np.abs(w) > SERIES_THRESHOLD
    if np.any(big):
        wb = np.where(big, w, 1.0)
        e = np.exp(1j * wb)
        p0 = (e - 1.0) / (1j * wb)
        p1 = (e - p0) / wb
        p2 = (1j * e - 2.0 * p1) / wb
        phi, d1, d2 = (np.where(big, b, s) for b, s in ((p0, phi), (p1, d1), (p2, d2)))
    return phi, d1, d2
