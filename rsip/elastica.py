"""Exact statics of the clamped Euler-Bernoulli rod (the elastica): the continuum reference.

The rod of the R-SIP with its base clamped at the angle ``theta_rd`` (the motor held, zero dynamics
eq. 46), bending stiffness ``EJ = k L`` (see :attr:`rsip.params.Params.youngs_modulus`), tip mass
``m + dm`` and an optional line density ``rho`` [kg/m]. Material abscissa ``X in [0, L]``, section
angle ``alpha(X)`` measured counter-clockwise from ``+y`` (``alpha = 0`` upright), gravity along
``-y``. The equilibria are the critical points of

    V[alpha] = EJ/2 int_0^L alpha'^2 dX + g (m + dm) y(L) + g rho int_0^L y(X) dX,

    EJ alpha'' + w(X) sin(alpha) = 0,   w(X) = g (m + dm + rho (L - X)),
    alpha(0) = theta_rd,                alpha'(L) = 0 (free end: no tip moment).

**Shooting from the tip.** The free end carries no moment, so one number, the tip angle
``phi = alpha(L)``, fixes the whole solution: integrating backwards from ``X = L`` gives the base
angle ``f(phi) = alpha(0)``. Every equilibrium is a root of ``f(phi) = theta_rd``; the roots are
bracketed on a fine grid of ``phi`` (one vectorised integration for the whole grid) and refined
with ``brentq``. For ``rho = 0`` the ODE is a pendulum in ``X`` with a turning point at ``X = L``,
so ``alpha`` librates inside ``[-|phi|, |phi|]``: for ``theta_rd`` in ``[-pi, pi]`` every root lies
in ``phi in [-pi, pi]`` and the search is complete. With ``rho > 0`` the default window is wider
(``[-2 pi, 2 pi]``).

**Stability.** With ``eta = d alpha / d phi`` (the Jacobi field that satisfies the free-end
condition ``eta(L) = 1, eta'(L) = 0``, integrated with the solution), the second variation
``int EJ u'^2 - w cos(alpha) u^2`` on ``u(0) = 0`` is positive definite iff ``eta`` has no zero on
``[0, L]`` (Jacobi's condition with a natural boundary condition; Sturm oscillation). In
particular ``eta(0) = f'(phi) > 0``. The straight upright rod, ``eta = cos(lambda (L - X) / L)``
with ``lambda = L sqrt(W / EJ)``, is unstable beyond Euler's load ``lambda > pi / 2``.

**Blue-sky angle.** The equilibria with ``theta_rd`` near 0 form three branches when
``lambda > pi / 2``; two of them meet at a fold where ``f'(phi) = 0`` and disappear (the paper's
blue-sky catastrophe, Section IV). :func:`blue_sky_angle` returns ``theta_rd*`` = the local maximum
of ``f`` on ``phi < 0``.

The tip-load, ``rho = 0``, ``theta_rd = 0`` case has a closed form ``lambda = K(sin^2(phi / 2))``
(complete elliptic integral), used by the tests as an independent check.

**The plant.** :class:`Elastica` wraps these functions as a plant object beside CP, SP and the
MuJoCo chain, with the chain's statics methods (``static_equilibria``, ``blue_sky_angle``), so that
:func:`rsip.equilibria` and :func:`rsip.blue_sky_angle` answer for it as for the others.

**Payload and load range.** Every ``dm`` is ``None`` by default: ``params.dm``; a number is the
whole payload at the tip [kg] and replaces it. The equilibrium and fold searches refuse a load
ratio ``(m + dm + rho L) g L / k`` beyond :data:`rsip._check.MAX_LOAD` with the ``ValueError`` of
CP's analysis (:func:`rsip._check.check_load_ratio`, the one check of every plant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import integrate, optimize

from rsip._check import check_load_ratio
from rsip.params import Params, validate_payload, validate_range

__all__ = [
    "Elastica",
    "ElasticaSolution",
    "blue_sky_angle",
    "bracket_roots",
    "critical_load_ratio",
    "elastica_equilibria",
    "shooting_function",
]

_RTOL = 1e-12
_ATOL = 1e-13


@dataclass(frozen=True, eq=False)
class ElasticaSolution:
    """One static equilibrium of the clamped rod.

    Attributes:
      theta_rd: base angle [rad]; dm: payload [kg]; rho: line density used [kg/m].
      tip_angle: ``phi = alpha(L)`` [rad].
      tip: tip position ``(2,)`` [m] in the paper's frame (base at the origin).
      stable: the second variation is positive definite (Jacobi field without zeros).
      jacobi_min: ``min eta / max |eta|`` over ``[0, L]`` (> 0 iff stable; a margin, not a yes/no).
      dtheta_dphi: ``f'(phi) = eta(0)``; 0 at a fold.
      base_moment: bending moment ``EJ alpha'(0)`` at the clamp [N m].
      base_torque: the motor torque that holds the base there [N m], ``k_r theta_rd - EJ alpha'(0)``
        (the sign of CP's holding torque ``(G + K q)_0``, eq. 31).
      X: sample abscissae ``(K,)`` [m]; alpha: section angles there ``(K,)`` [rad];
      points: backbone points ``(K, 2)`` [m].

    ``q`` (the sampled configuration ``alpha``) and ``backbone`` (``points``) are the names every
    plant's equilibrium uses (:class:`rsip.statics.StaticEquilibrium`).
    """

    theta_rd: float
    dm: float
    rho: float
    tip_angle: float
    tip: np.ndarray
    stable: bool
    jacobi_min: float
    dtheta_dphi: float
    base_moment: float
    base_torque: float
    X: np.ndarray
    alpha: np.ndarray
    points: np.ndarray

    @property
    def q(self) -> np.ndarray:
        """The section angles ``alpha`` ``(K,)`` [rad] at :attr:`X`: the rod's configuration."""
        return self.alpha

    @property
    def backbone(self) -> np.ndarray:
        """Backbone points ``(K, 2)`` [m] from the base to the tip (:attr:`points`)."""
        return self.points

    def curvature_coefficients(self, n: int) -> np.ndarray:
        """Least-squares fit of ``alpha(s) - theta_rd`` by the CP basis ``s^(i+1)/(i+1)``,
        ``i < n`` (``s = X / L``): the CP coordinates ``[theta_0 .. theta_{n-1}]`` of this shape."""
        s = self.X / self.X[-1]
        B = np.stack([s ** (i + 1) / (i + 1) for i in range(n)], axis=-1)
        w = np.sqrt(np.gradient(s))
        return np.linalg.lstsq(B * w[:, None], (self.alpha - self.theta_rd) * w, rcond=None)[0]


def _payload(params: Params, dm: float | None) -> float:
    """``dm`` [kg] checked (:func:`rsip.params.validate_payload`); ``None``: ``params.dm``."""
    return validate_payload(params.dm if dm is None else dm)


def _rho(params: Params, rho: float | None) -> float:
    return params.rho if rho is None else validate_range("rho", rho, lo=0.0, hi=1e6)


def _loads(params: Params, dm: float | None, rho: float | None) -> tuple[float, float, float]:
    """``(EJ, W, q)``: bending stiffness [N m^2], tip weight [N], rod weight per length [N/m]."""
    dm = _payload(params, dm)
    rho = _rho(params, rho)
    ej = params.k * params.L
    if ej <= 0.0:
        raise ValueError(f"Params.k must be > 0 for an elastic rod, got {params.k}")
    w_tip = params.g * (params.m + dm)
    q = params.g * rho
    if w_tip + q * params.L <= 0.0 and params.g > 0.0:
        raise ValueError("the rod carries no weight: set m, dm or rho > 0")
    return ej, w_tip, q


def critical_load_ratio(params: Params, *, dm: float | None = None) -> float:
    """``lambda = L sqrt(W / EJ)`` of the tip load (``dm`` [kg]: the payload; ``None``:
    ``params.dm``); the straight rod buckles for ``lambda > pi/2``."""
    ej, w_tip, _ = _loads(params, dm, 0.0)
    return params.L * math.sqrt(w_tip / ej)


def _rhs(ej: float, w_tip: float, q: float, L: float, with_xy: bool):
    """Right-hand side in ``X`` for states stacked as rows ``(nstate, G)``.

    Rows: alpha, moment ``EJ alpha'``, eta, eta moment [, x, y relative to the tip]."""

    def f(X, y):
        Y = y.reshape(6 if with_xy else 4, -1)
        a, mom, eta, eta_m = Y[0], Y[1], Y[2], Y[3]
        w = w_tip + q * (L - X)
        s, c = np.sin(a), np.cos(a)
        out = [mom / ej, -w * s, eta_m / ej, -w * c * eta]
        if with_xy:
            out += [-s, c]
        return np.concatenate(out)

    return f


def shooting_function(params: Params, phi, *, dm: float | None = None, rho: float | None = None):
    """Base angle ``f(phi) = alpha(0)`` and its derivative ``f'(phi)`` for tip angles ``phi``.

    Args:
      phi: tip angles [rad], any shape.
      dm: payload at the tip [kg] (``None``: ``params.dm``); rho: line density (``None``:
        ``params.rho``).
    Returns:
      ``(f, df)`` of the shape of ``phi``.
    """
    ej, w_tip, q = _loads(params, dm, rho)
    phi = np.asarray(phi, dtype=float)
    flat = phi.reshape(-1)
    G = flat.size
    y0 = np.concatenate([flat, np.zeros(G), np.ones(G), np.zeros(G)])
    sol = integrate.solve_ivp(
        _rhs(ej, w_tip, q, params.L, False),
        (params.L, 0.0),
        y0,
        method="DOP853",
        rtol=_RTOL,
        atol=_ATOL,
    )
    if not sol.success:
        raise RuntimeError(f"elastica shooting failed: {sol.message}")
    Y = sol.y[:, -1].reshape(4, G)
    return Y[0].reshape(phi.shape), Y[2].reshape(phi.shape)


def _base_angle(phi: float, ej, w_tip, q, L) -> float:
    sol = integrate.solve_ivp(
        _rhs(ej, w_tip, q, L, False),
        (L, 0.0),
        np.array([phi, 0.0, 1.0, 0.0]),
        method="DOP853",
        rtol=_RTOL,
        atol=_ATOL,
    )
    return float(sol.y[0, -1])


def _grid(n_grid: int, half_width: float) -> np.ndarray:
    # odd number of points: phi = 0 (the straight rod) is a grid point
    n = int(n_grid) | 1
    return np.linspace(-half_width, half_width, n)


def _default_window(rho: float) -> float:
    return math.pi if rho == 0.0 else 2.0 * math.pi


def elastica_equilibria(
    params: Params,
    theta_rd: float,
    *,
    dm: float | None = None,
    rho: float | None = None,
    n_grid: int = 2001,
    n_samples: int = 201,
    window: float | None = None,
) -> tuple[ElasticaSolution, ...]:
    """All static equilibria of the rod clamped at ``theta_rd``, sorted by tip angle.

    Args:
      params: rod parameters (``L``, ``k``, ``m``, ``g``; ``rho`` unless given).
      theta_rd: base angle [rad] (any real; reduced to ``[-pi, pi]`` and shifted back).
      dm: payload at the tip [kg] (>= 0); ``None`` (default): ``params.dm``.
      rho: line density [kg/m]; default ``params.rho``.
      n_grid: grid points of the tip angle for bracketing.
      n_samples: backbone samples stored in each solution.
      window: tip angles searched, ``|phi - theta_c| <= window`` (default ``pi`` for ``rho = 0``,
        complete there, ``2 pi`` otherwise).

    Raises ``ValueError`` for a load ratio beyond :data:`rsip._check.MAX_LOAD` (the check of CP's
    analysis, :func:`rsip._check.check_load_ratio`).
    """
    theta_rd = validate_range("theta_rd", theta_rd, lo=-1e3, hi=1e3)
    rho_v = _rho(params, rho)
    ej, w_tip, q = _loads(params, dm, rho_v)
    dm = check_load_ratio(params, dm, rho=rho_v)
    if n_grid < 11 or n_samples < 2:
        raise ValueError(f"n_grid must be >= 11 and n_samples >= 2, got {n_grid}, {n_samples}")
    # gravity inclined by phi (eq. 12): in the frame rotated by phi it is the phi = 0 problem for
    # alpha + phi; the angles are shifted and the points rotated back below
    tilt = params.phi
    shift = 2.0 * math.pi * round((theta_rd + tilt) / (2.0 * math.pi))
    th = theta_rd + tilt - shift
    L = params.L
    half = _default_window(rho_v) if window is None else validate_range("window", window, lo=0.1, hi=50.0)
    phis = _grid(n_grid, half)
    f, df = shooting_function(params, phis, dm=dm, rho=rho_v)
    r = f - th
    roots = bracket_roots(
        phis,
        r,
        df,
        lambda p: _base_angle(p, ej, w_tip, q, L) - th,
        lambda ps: shooting_function(params, ps, dm=dm, rho=rho_v)[0] - th,
    )
    sols = [_solution(params, p, th, shift - tilt, dm, rho_v, ej, w_tip, q, n_samples) for p in roots]
    return tuple(sorted(sols, key=lambda s: s.tip_angle))


def bracket_roots(x: np.ndarray, r: np.ndarray, dr: np.ndarray, fun, fun_vec) -> list[float]:
    """Roots of ``fun`` from its samples ``r`` and slopes ``dr`` on the grid ``x`` (all 1-D).

    Used by both shooting solvers (this module and :meth:`rsip.mujoco.Chain.static_equilibria`).

    Sign changes are refined by ``brentq``. A cell whose endpoints agree in sign but whose slope
    changes sign holds an extremum; if the extremum may reach zero (``|r|`` within one cell width
    of slope) the cell is resampled finely (``fun_vec``, one vectorised call) and the two roots
    near the fold, if any, are refined.
    """
    roots: list[float] = []
    xtol = 1e-14
    for i in range(len(x) - 1):
        a, b = x[i], x[i + 1]
        ra, rb = r[i], r[i + 1]
        if ra == 0.0:
            roots.append(float(a))
            continue
        if ra * rb < 0.0:
            roots.append(optimize.brentq(fun, a, b, xtol=xtol))
        elif (
            dr[i] * dr[i + 1] < 0.0
            and rb != 0.0
            and min(abs(ra), abs(rb)) < (b - a) * max(abs(dr[i]), abs(dr[i + 1]))
        ):
            xs = np.linspace(a, b, 129)
            vs = fun_vec(xs)
            k = int(np.argmin(vs * np.sign(ra)))
            if vs[k] * ra < 0.0:
                roots.append(optimize.brentq(fun, xs[0], xs[k], xtol=xtol))
                roots.append(optimize.brentq(fun, xs[k], xs[-1], xtol=xtol))
    if r[-1] == 0.0:
        roots.append(float(x[-1]))
    return roots


def _solution(params, phi, th, shift, dm, rho, ej, w_tip, q, n_samples) -> ElasticaSolution:
    L = params.L
    sol = integrate.solve_ivp(
        _rhs(ej, w_tip, q, L, True),
        (L, 0.0),
        np.array([phi, 0.0, 1.0, 0.0, 0.0, 0.0]),
        method="DOP853",
        rtol=_RTOL,
        atol=_ATOL,
        dense_output=True,
    )
    X = np.linspace(0.0, L, n_samples)
    Y = sol.sol(X)
    fine = sol.sol(np.linspace(0.0, L, 20 * n_samples + 1))[2]
    eta_all = np.concatenate([fine, sol.y[2]])
    x0, y0 = Y[4, 0], Y[5, 0]
    pts = np.stack([Y[4] - x0, Y[5] - y0], axis=-1)
    if params.phi != 0.0:  # back from the frame rotated by phi: p = R(-phi) p'
        c, s_ = math.cos(params.phi), math.sin(params.phi)
        pts = pts @ np.array([[c, -s_], [s_, c]])
    scale = float(np.max(np.abs(eta_all)))
    k_r = params.k_r
    return ElasticaSolution(
        theta_rd=th + shift,
        dm=float(dm),
        rho=float(rho),
        tip_angle=float(phi) + shift,
        tip=pts[-1].copy(),
        stable=bool(np.min(eta_all) > 0.0),
        jacobi_min=float(np.min(eta_all) / scale),
        dtheta_dphi=float(Y[2, 0]),
        base_moment=float(Y[1, 0]),
        base_torque=float(k_r * (th + shift) - Y[1, 0]),
        X=X,
        alpha=Y[0] + shift,
        points=pts,
    )


def blue_sky_angle(params: Params, *, dm: float | None = None, rho: float | None = None,
                   n_grid: int = 2001) -> float:
    """The blue-sky angle ``theta_rd*(dm)`` [rad]: beyond it only one equilibrium is left.

    The local maximum of the shooting function ``f(phi)`` on ``phi in (-pi, 0)`` (the fold of the
    branch that bends against the base angle); ``nan`` if the straight rod does not buckle
    (``lambda <= pi/2``, a single equilibrium for every ``theta_rd``; :func:`rsip.blue_sky_angle`
    raises :class:`~rsip.errors.NoFoldError` there instead). With gravity inclined by
    ``params.phi`` the map is no longer symmetric; this is the fold on the positive side minus phi.
    ``dm`` [kg]: the payload (``None``, the default: ``params.dm``). Raises ``ValueError`` for a
    load ratio beyond :data:`rsip._check.MAX_LOAD` (:func:`rsip._check.check_load_ratio`).
    """
    rho_v = _rho(params, rho)
    ej, w_tip, q = _loads(params, dm, rho_v)
    dm = check_load_ratio(params, dm, rho=rho_v)
    phis = _grid(n_grid, math.pi)
    _, df = shooting_function(params, phis, dm=dm, rho=rho_v)
    neg = (phis < 0.0) & (phis > -math.pi)
    idx = np.nonzero(neg[:-1] & (df[:-1] > 0.0) & (df[1:] <= 0.0))[0]
    if idx.size == 0:
        return float("nan")
    i = int(idx[-1])

    def slope(p):
        return float(shooting_function(params, np.array([p]), dm=dm, rho=rho_v)[1][0])

    p_star = optimize.brentq(slope, phis[i], phis[i + 1], xtol=1e-14)
    return _base_angle(p_star, ej, w_tip, q, params.L) - params.phi


class Elastica:
    """The exact rod as a plant: the clamped Euler-Bernoulli rod of ``params`` (see the module notes).

    A statics plant only (it has no dynamics): it answers the questions the MuJoCo chain answers
    about its equilibria with the same method names, so that :func:`rsip.equilibria` and
    :func:`rsip.blue_sky_angle` take it as they take CP, SP and the chain.

    Args:
      params: the rod (``L``, ``k``, ``k_r``, ``m``, ``g``, ``phi``, ``dm``).
      rho: line density [kg/m] (default ``params.rho``; the chain's own light rod is ``Chain.rho``).
    """

    name = "elastica"

    def __init__(self, params: Params, *, rho: float | None = None) -> None:
        if not isinstance(params, Params):
            raise ValueError(f"params must be an rsip.params.Params, got {type(params).__name__}")  # noqa: TRY004
        self.params = params
        self.rho = _rho(params, rho)
        _loads(params, None, self.rho)  # an elastic rod that carries weight

    def __repr__(self) -> str:
        p = self.params
        return (f"Elastica(L={p.L:g} m, k={p.k:g} N m/rad, m={p.m:g} kg, dm={p.dm:g} kg, "
                f"rho={self.rho:g} kg/m)")

    def static_equilibria(self, theta_rd: float, dm: float | None = None, *, n_grid: int = 2001,
                          n_samples: int = 201, window: float | None = None) -> tuple[ElasticaSolution, ...]:
        """:func:`elastica_equilibria` of this rod: every equilibrium with the base held at
        ``theta_rd`` [rad], sorted by tip angle; ``dm`` [kg] (``None``: ``params.dm``)."""
        return elastica_equilibria(self.params, theta_rd, dm=dm, rho=self.rho, n_grid=n_grid,
                                   n_samples=n_samples, window=window)

    def blue_sky_angle(self, dm: float | None = None, *, n_grid: int = 2001) -> float:
        """:func:`blue_sky_angle` of this rod [rad]; ``nan`` without a fold."""
        return blue_sky_angle(self.params, dm=dm, rho=self.rho, n_grid=n_grid)

    def shooting_function(self, phi, *, dm: float | None = None):
        """:func:`shooting_function` of this rod: ``(f, df)`` for tip angles ``phi``."""
        return shooting_function(self.params, phi, dm=dm, rho=self.rho)

    def critical_load_ratio(self, *, dm: float | None = None) -> float:
        """:func:`critical_load_ratio` of the tip load (the rod's own weight not included)."""
        return critical_load_ratio(self.params, dm=dm)
