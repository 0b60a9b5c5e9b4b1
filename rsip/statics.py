"""One statics vocabulary for every plant: the equilibria with the base held, and the blue-sky angle.

Four plants answer the same two questions (paper Section IV, the zero dynamics of eq. 46 at rest):

* CP and SP (any model with the dynamics contract, :mod:`rsip.models.base`), by the continuation
  of :mod:`rsip.analysis` (:func:`rsip.analysis.zero_dynamics_equilibria`,
  :func:`rsip.analysis.critical_angle`);
* the MuJoCo chain (:class:`rsip.mujoco.Chain`) and the exact rod (:class:`rsip.elastica.Elastica`),
  by their 1-D tip shootings (:meth:`Chain.static_equilibria`, :meth:`Chain.blue_sky_angle` and the
  elastica's methods of the same names).

:func:`equilibria` returns every equilibrium as one result type, :class:`StaticEquilibrium`, with
the plant's own coordinates ``q``, the tip, the backbone, the stability and the holding torque;
:func:`blue_sky_angle` returns ``theta_rd*`` and raises :class:`~rsip.errors.NoFoldError` when the
plant has no fold at that payload. The plant-specific names stay and agree with these.

**Adding a plant.** A plant that is not a dynamics-contract model provides

1. ``params`` (:class:`rsip.params.Params`; ``params.dm`` is the payload of ``dm=None``);
2. ``static_equilibria(theta_rd, dm=None)``: a sequence of results, sorted by tip angle, each with
   ``q``, ``tip`` ``(2,)``, ``backbone`` ``(k, 2)``, ``stable``, ``base_torque`` and ``dm``;
3. ``blue_sky_angle(dm=None) -> float``: ``nan`` when there is no fold.

Every payload argument is ``dm=None``: the plant's own ``params.dm``; a number is the whole payload
at the tip [kg] and replaces it.

This module imports :mod:`rsip.analysis` only when a model is asked, and never imports MuJoCo:
the chain and the elastica answer through their own methods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rsip._check import check_payload
from rsip.errors import NoFoldError

__all__ = ["BACKBONE_POINTS", "StaticEquilibrium", "blue_sky_angle", "equilibria"]

BACKBONE_POINTS = 101
"""Backbone points of a CP or SP equilibrium (evenly in the normalised abscissa ``s``)."""


@dataclass(frozen=True, eq=False)
class StaticEquilibrium:
    """An equilibrium of any plant with the base held at ``theta_rd`` (zero dynamics, eq. 46).

    Attributes:
      plant: the plant's name (``"CP(2)"``, ``"Chain"``, ``"elastica"``, ...).
      theta_rd: base angle [rad]; dm: payload at the tip [kg].
      q: the plant's coordinates: CP / SP ``[theta_r, q_sip]`` ``(nq,)``; the chain's joint angles
        ``qpos`` ``(n_links,)`` [rad]; the elastica's section angles ``alpha(X)`` at its samples
        ``(K,)`` [rad].
      tip: tip position ``(2,)`` [m] in the paper's frame (base at the origin).
      backbone: points along the rod from the base to the tip ``(k, 2)`` [m] (``backbone[-1]`` is
        ``tip``).
      stable: a strict minimum of the potential with the base held (eq. 32's ``H_22 > 0``; the
        chain's Hessian; the elastica's Jacobi condition).
      base_torque: the motor torque that holds the base there [N m], ``(G + K q)_0`` of eq. (31)
        (spring of the base joint included).
      native: the plant's own result (:class:`rsip.analysis.Equilibrium`,
        :class:`rsip.mujoco.ChainEquilibrium`, :class:`rsip.elastica.ElasticaSolution`), for its
        plant-specific details (eigenvalues, stability margins, fitted coordinates).
    """

    plant: str
    theta_rd: float
    dm: float
    q: np.ndarray
    tip: np.ndarray
    backbone: np.ndarray
    stable: bool
    base_torque: float
    native: Any = None


def _name(plant) -> str:
    return str(getattr(plant, "name", None) or type(plant).__name__)


def _is_shooting_plant(plant) -> bool:
    """A plant that answers statics through its own methods (the chain, the elastica)."""
    return all(callable(getattr(plant, name, None)) for name in ("static_equilibria", "blue_sky_angle"))


def _check_plant(plant) -> None:
    if _is_shooting_plant(plant):
        if getattr(plant, "params", None) is None:
            raise ValueError(f"{type(plant).__name__} has static_equilibria but no params")
        return
    from rsip._check import check_model

    try:
        check_model(plant)
    except ValueError as exc:
        raise ValueError(f"plant must be CP, SP (a model with the dynamics contract), an rsip.mujoco.Chain "
                         f"or an rsip.elastica.Elastica; {exc}") from None


def _tip_order(backbone: np.ndarray) -> float:
    """The tangent angle at the tip, unwrapped along the backbone from the base (to sort by)."""
    d = np.diff(backbone, axis=0)
    ang = np.unwrap(np.arctan2(-d[:, 0], d[:, 1]))
    return float(ang[-1])


def equilibria(plant, theta_rd: float, *, dm: float | None = None) -> tuple[StaticEquilibrium, ...]:
    """Every equilibrium of ``plant`` with the base held at ``theta_rd`` [rad], sorted by tip angle.

    Args:
      plant: CP or SP (any model with the dynamics contract), an :class:`rsip.mujoco.Chain` or an
        :class:`rsip.elastica.Elastica`.
      theta_rd: base angle [rad]; for CP and SP in ``[-pi, pi]`` (the analysis' range).
      dm: payload at the tip [kg]; ``None`` (default): the plant's own ``params.dm``.

    Returns a tuple of :class:`StaticEquilibrium`. The same equilibria as
    :func:`rsip.analysis.zero_dynamics_equilibria`, :meth:`rsip.mujoco.Chain.static_equilibria`
    and :func:`rsip.elastica.elastica_equilibria`. Raises ``ValueError`` for a payload outside
    ``[0, DM_MAX]`` or beyond the validated load range (:func:`rsip._check.check_load_ratio`).
    """
    _check_plant(plant)
    name = _name(plant)
    if _is_shooting_plant(plant):
        out = []
        for e in plant.static_equilibria(theta_rd, dm):
            backbone = np.asarray(e.backbone, dtype=float)
            out.append(StaticEquilibrium(plant=name, theta_rd=float(e.theta_rd), dm=float(e.dm),
                                         q=np.asarray(e.q, dtype=float), tip=np.asarray(e.tip, dtype=float),
                                         backbone=backbone, stable=bool(e.stable),
                                         base_torque=float(e.base_torque), native=e))
        return tuple(out)
    from rsip.analysis import zero_dynamics_equilibria

    dm_v = check_payload(plant, dm)
    s = np.linspace(0.0, 1.0, BACKBONE_POINTS)
    out = []
    for e in zero_dynamics_equilibria(plant, theta_rd, dm=dm_v):
        q = np.asarray(e.q, dtype=float)
        backbone = np.asarray(plant.backbone(q, s), dtype=float)
        tip = np.asarray(plant.tip_position(q), dtype=float)
        out.append(StaticEquilibrium(plant=name, theta_rd=float(e.value), dm=float(e.dm), q=q, tip=tip,
                                     backbone=backbone, stable=bool(e.stable), base_torque=float(e.tau),
                                     native=e))
    return tuple(sorted(out, key=lambda e: _tip_order(e.backbone)))


def blue_sky_angle(plant, *, dm: float | None = None) -> float:
    """The blue-sky angle ``theta_rd*(dm) > 0`` [rad] of ``plant``: the base angle beyond which
    the two equilibria of the branch bent against the base meet and vanish (Section IV).

    Args:
      plant: as in :func:`equilibria`.
      dm: payload at the tip [kg]; ``None`` (default): the plant's own ``params.dm``.

    CP and SP: :func:`rsip.analysis.critical_angle`; the chain and the elastica: their
    ``blue_sky_angle`` methods (:meth:`rsip.mujoco.Chain.blue_sky_angle`,
    :func:`rsip.elastica.blue_sky_angle`), which agree with it.

    Raises:
      NoFoldError: the plant has no fold at this payload (the rod does not buckle: a single
        equilibrium for every ``theta_rd``). This is the one behaviour for every plant; the
        chain's and the elastica's own functions return ``nan`` there.
      ValueError: a payload outside ``[0, DM_MAX]`` or beyond the validated load range.
    """
    _check_plant(plant)
    if not _is_shooting_plant(plant):
        from rsip.analysis import critical_angle

        return float(critical_angle(plant, dm=dm))
    value = float(plant.blue_sky_angle(dm))  # the plant checks dm and its load range
    dm_v = float(plant.params.dm if dm is None else dm)
    if math.isnan(value):
        raise NoFoldError(f"{_name(plant)} has no blue-sky fold at dm = {dm_v:g} kg (the rod does not "
                          "buckle under this load: one equilibrium for every theta_rd)",
                          where="blue_sky_angle", dm=dm_v)
    return value
