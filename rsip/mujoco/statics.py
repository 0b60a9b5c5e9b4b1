"""Statics of the MuJoCo chain: its equilibria with the base held, their stability, the blue-sky
angle.

Every function takes the :class:`rsip.mujoco.Chain` as its first argument and reads its compiled
model, so MuJoCo's own generalized forces check the formulas; :class:`~rsip.mujoco.Chain` exposes
them as methods (``chain.static_equilibria(theta_rd)``). This module does not import
:mod:`rsip.mujoco.chain`, which imports it.

Every equilibrium with the base at ``theta_rd`` is a root of a 1-D shooting function of the last
link's angle (:func:`shooting_function`), an exact recurrence from the free end; the roots are
then verified on MuJoCo's full equations ``qfrc_passive - qfrc_bias = 0``.

Every ``dm`` is ``None`` by default: the chain's ``params.dm`` (not the payload :meth:`Chain.simulate`
last wrote into the model); a number is the whole payload at the tip [kg] and replaces it. The
equilibrium and fold searches refuse a load ratio ``(m + dm + rho L) g L / k`` (with the chain's
``rho``) beyond :data:`rsip._check.MAX_LOAD`, the check of CP's analysis
(:func:`rsip._check.check_load_ratio`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from rsip._check import check_load_ratio
from rsip.elastica import bracket_roots
from rsip.errors import NumericalError
from rsip.params import validate_payload, validate_range

if TYPE_CHECKING:
    from rsip.mujoco.chain import Chain

__all__ = [
    "ChainEquilibrium",
    "blue_sky_angle",
    "potential_hessian",
    "shooting_function",
    "static_equilibria",
]


@dataclass(frozen=True, eq=False)
class ChainEquilibrium:
    """A static equilibrium of the chain with the base held at ``theta_rd``.

    Attributes:
      theta_rd: base angle [rad]; dm: payload [kg].
      qpos: joint angles ``(n_links,)`` [rad] (``qpos[0] = theta_rd``).
      tip: tip position ``(2,)`` [m]; tip_angle: angle of the last link [rad].
      stable: the Hessian of the potential in the free joints (finite differences of MuJoCo's
        generalized forces) is positive definite.
      min_eigenvalue: its smallest eigenvalue [N m / rad] (the stability margin).
      residual: largest generalized force on a free joint at ``qpos`` from MuJoCo [N m].
      base_torque: motor torque that holds the base there [N m].
      reduced: fitted CP coordinates ``[theta_r, theta_0, ..]`` ``(1 + n,)``.
      backbone: the hinge points and the tip ``(n_links + 1, 2)`` [m] (:meth:`Chain.backbone`).

    ``q`` (``qpos``) is the name every plant's equilibrium uses
    (:class:`rsip.statics.StaticEquilibrium`).
    """

    theta_rd: float
    dm: float
    qpos: np.ndarray
    tip: np.ndarray
    tip_angle: float
    stable: bool
    min_eigenvalue: float
    residual: float
    base_torque: float
    reduced: np.ndarray
    backbone: np.ndarray

    @property
    def q(self) -> np.ndarray:
        """The joint angles :attr:`qpos` ``(n_links,)`` [rad]: the chain's coordinates."""
        return self.qpos


def potential_hessian(chain: Chain, qpos, *, step: float = 1e-6) -> np.ndarray:
    """Hessian of the potential in the free joints ``1..N-1`` by central differences of
    :meth:`~rsip.mujoco.Chain.generalized_forces`, symmetrised, ``(N - 1, N - 1)`` [N m / rad]."""
    qpos = np.asarray(qpos, dtype=float)
    n = chain.n_links - 1
    H = np.empty((n, n))
    for j in range(n):
        e = np.zeros(chain.n_links)
        e[j + 1] = step
        H[:, j] = -(chain.generalized_forces(qpos + e)[1:] - chain.generalized_forces(qpos - e)[1:]) / (
            2 * step
        )
    return 0.5 * (H + H.T)


def _statics_arrays(chain: Chain, dm: float):
    """Hinge stiffnesses ``k_j`` and load moments ``Q_j`` of the tip-shooting recurrence, read
    from the compiled model (so that MuJoCo's forces check the formula): ``Q_j`` is ``g`` times
    link ``j``'s first mass moment plus its length times everything outboard of it."""
    m = chain.model
    links = chain._links
    child = np.append(links[1:], chain._tip_body)
    lengths = m.body_pos[child, 1].copy()
    com = m.body_ipos[links, 1].copy()
    mass = m.body_mass[links].copy()
    m_end = m.body_mass[chain._tip_body] + dm
    outboard = np.append(np.cumsum(mass[::-1])[::-1][1:], 0.0) + m_end
    g = float(np.linalg.norm(m.opt.gravity))
    Q = g * (mass * com + lengths * outboard)
    return m.jnt_stiffness[1:].copy(), Q


def _payload(chain: Chain, dm: float | None) -> float:
    return validate_payload(chain.params.dm if dm is None else dm)


def _load_checked(chain: Chain, dm: float | None) -> float:
    """``dm`` resolved (``None``: ``params.dm``) and refused beyond the validated load range."""
    return check_load_ratio(chain.params, _payload(chain, dm), rho=chain.rho)


def shooting_function(chain: Chain, tip_angle, *, dm: float | None = None):
    """Base angle and its derivative, ``(f, df)``, of the chain equilibrium whose last link has
    absolute angle ``tip_angle`` (any shape), by the exact recurrence from the free end:
    ``mu_j = mu_{j+1} + Q_j sin(alpha_j + phi)``, ``alpha_{j-1} = alpha_j - mu_j / k_j``.
    Also returns the link angles ``(..., n_links)``. ``dm`` [kg]: the payload (``None``:
    ``params.dm``)."""
    dm = _payload(chain, dm)
    phi_g = chain.params.phi
    k, Q = _statics_arrays(chain, dm)
    a = np.asarray(tip_angle, dtype=float)
    da = np.ones_like(a)
    mu = np.zeros_like(a)
    dmu = np.zeros_like(a)
    N = chain.n_links
    alphas = [None] * N
    alphas[N - 1] = a
    for j in range(N - 1, 0, -1):
        mu = mu + Q[j] * np.sin(a + phi_g)
        dmu = dmu + Q[j] * np.cos(a + phi_g) * da
        a, da = a - mu / k[j - 1], da - dmu / k[j - 1]
        alphas[j - 1] = a
    return a, da, np.stack(alphas, axis=-1)


def static_equilibria(
    chain: Chain, theta_rd: float, dm: float | None = None, *, n_grid: int = 4001, window: float = 2 * math.pi
) -> tuple[ChainEquilibrium, ...]:
    """All equilibria with the base held at ``theta_rd`` and payload ``dm`` [kg] (``None``:
    ``params.dm``), by tip angle.

    Every equilibrium is a root of the 1-D shooting function (:func:`shooting_function`);
    the roots are bracketed on ``n_grid`` tip angles within ``window`` of ``theta_rd`` (mod
    2 pi), refined by ``brentq``, then verified (and Newton-polished if needed) on MuJoCo's
    full equations ``qfrc_passive - qfrc_bias = 0``; stability from the finite-difference
    Hessian. Raises :class:`NumericalError` if MuJoCo disagrees with the recurrence, ``ValueError``
    beyond the validated load range (:func:`rsip._check.check_load_ratio`).
    """
    theta_rd = validate_range("theta_rd", theta_rd, lo=-1e3, hi=1e3)
    dm = _load_checked(chain, dm)
    shift = 2.0 * math.pi * round(theta_rd / (2.0 * math.pi))
    th = theta_rd - shift
    grid = np.linspace(-window, window, int(n_grid) | 1)
    f, df, _ = shooting_function(chain, grid, dm=dm)
    roots = bracket_roots(
        grid,
        f - th,
        df,
        lambda p: float(shooting_function(chain, np.array(p), dm=dm)[0]) - th,
        lambda ps: shooting_function(chain, ps, dm=dm)[0] - th,
    )
    old = chain.payload
    try:
        chain._write_payload(dm)
        eqs = [_equilibrium(chain, p, th, shift, dm) for p in roots]
    finally:
        chain._write_payload(old)
    return tuple(sorted(eqs, key=lambda e: e.tip_angle))


def _equilibrium(chain: Chain, tip_angle: float, th: float, shift: float, dm: float) -> ChainEquilibrium:
    _, _, alphas = shooting_function(chain, np.array(tip_angle), dm=dm)
    qpos = np.diff(alphas, prepend=0.0)
    qpos[0] = th  # exact: the root's residual is below brentq's tolerance
    p = chain.params
    scale = p.g * (p.m + dm + chain.rho * p.L) * p.L
    scale = max(scale, p.k)
    fr = chain.generalized_forces(qpos)
    res = float(np.max(np.abs(fr[1:])))
    if res > 1e-6 * scale:
        raise NumericalError(
            f"MuJoCo's residual {res:.3g} N m at the shooting root (tip angle {tip_angle:.6g}): "
            "the statics recurrence and the model disagree",
            where="static_equilibria",
        )
    H = potential_hessian(chain, qpos)
    for _ in range(3):  # Newton polish on MuJoCo's own equations (rounding level)
        if res <= 1e-13 * scale:
            break
        try:
            step = np.linalg.solve(H, fr[1:])
        except np.linalg.LinAlgError:
            break
        trial = qpos.copy()
        trial[1:] += step
        fr_t = chain.generalized_forces(trial)
        res_t = float(np.max(np.abs(fr_t[1:])))
        if res_t >= res:
            break
        qpos, fr, res = trial, fr_t, res_t
    lam = float(np.linalg.eigvalsh(H)[0])
    qpos[0] += shift
    scratch = chain._scratch
    scratch.qpos[:] = qpos
    mujoco.mj_kinematics(chain.model, scratch)
    tip = scratch.site_xpos[chain._tip_site, :2].copy()
    return ChainEquilibrium(
        theta_rd=th + shift,
        dm=dm,
        qpos=qpos,
        tip=tip,
        tip_angle=float(np.sum(qpos)),
        stable=lam > 0.0,
        min_eigenvalue=lam,
        residual=res,
        base_torque=float(-fr[0]),
        reduced=chain.reduced_coordinates(qpos),
        backbone=chain.backbone(qpos),
    )


def blue_sky_angle(chain: Chain, dm: float | None = None, *, n_grid: int = 4001) -> float:
    """The chain's blue-sky angle ``theta_rd*(dm)`` [rad]: the local maximum of the shooting
    function on tip angles ``(-pi, 0)``, where the two upper branches meet and vanish (the
    elastica's counterpart is :func:`rsip.elastica.blue_sky_angle`); ``nan`` without a fold
    (:func:`rsip.blue_sky_angle` raises :class:`~rsip.errors.NoFoldError` there instead).

    ``dm`` [kg]: the payload (``None``, the default: ``params.dm``). Raises ``ValueError`` beyond the
    validated load range (:func:`rsip._check.check_load_ratio`, CP's check).
    """
    from scipy import optimize

    dm = _load_checked(chain, dm)
    grid = np.linspace(-math.pi, 0.0, int(n_grid))
    _, df, _ = shooting_function(chain, grid, dm=dm)
    idx = np.nonzero((df[:-1] > 0.0) & (df[1:] <= 0.0))[0]
    if idx.size == 0:
        return float("nan")
    i = int(idx[-1])
    p_star = optimize.brentq(
        lambda p: float(shooting_function(chain, np.array(p), dm=dm)[1]), grid[i], grid[i + 1], xtol=1e-15
    )
    return float(shooting_function(chain, np.array(p_star), dm=dm)[0])
