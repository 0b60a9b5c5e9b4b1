"""Argument checks shared by :mod:`rsip.analysis` and :mod:`rsip.planning`.

Every function that takes a model, a payload, an angle or a count rejects a bad one the same way:
a ``ValueError`` that names the argument and the valid range (STYLE rule 4). The value checks of
the parameters themselves are :func:`rsip.params.validate_range` and
:func:`rsip.params.validate_payload` (the one payload check); the helpers here add what needs a
model (``dm=None`` means ``model.params.dm``) or is specific to arrays of angles.

This module sits at the bottom of the import graph: it imports numpy and :mod:`rsip.params` only.
"""

from __future__ import annotations

import math

import numpy as np

from rsip.params import validate_payload

__all__ = [
    "MAX_LOAD",
    "REQUIRED_METHODS",
    "check_angle",
    "check_int",
    "check_load_ratio",
    "check_model",
    "check_payload",
    "check_real",
    "load_ratio",
]

# Largest load ratio (m + dm + rho L) g L / k for which the equilibrium searches are validated: CP and
# SP give the same folds to 1e-10 rad at the paper's rod for dm = 0, 1, 3, 10 kg (load 9.8 ... 108;
# tests/test_robustness_models.py re-checks dm = 10). Heavier loads coil the rod into equilibria
# with curvatures that the seed grid does not resolve (at dm = 1e3 kg no equilibrium is found at
# all, though a minimum always exists), so they are refused instead of answered wrongly. The
# elastica's and the chain's shooting searches use the same bound (beyond it their tip-angle grids
# under-resolve the coiled shapes, and their fold searches return angles of many turns).
MAX_LOAD = 110.0

#: What the analysis uses of a model (the dynamics contract, :mod:`rsip.models.base`).
REQUIRED_METHODS = (
    "gravity",
    "gravity_jacobian",
    "stiffness_matrix",
    "damping_matrix",
    "mass_matrix",
    "input_matrix",
    "potential_energy",
)


def check_model(model) -> None:
    """Raise ``ValueError`` unless ``model`` offers what the analysis needs.

    Needs the methods in :data:`REQUIRED_METHODS`, an integer ``nq >= 2`` and ``params``; the
    first coordinate must be the actuated base angle ``theta_r`` (first column of the input
    matrix ``= e_0``, the ``S^T`` of eq. 31) and the passive stiffness block ``K[1:, 1:]`` must be
    positive definite (otherwise the equilibria are not bounded).
    """
    missing = [name for name in REQUIRED_METHODS if not callable(getattr(model, name, None))]
    for attr in ("nq", "params"):
        if getattr(model, attr, None) is None:
            missing.append(attr)
    if missing:
        raise ValueError(
            f"{type(model).__name__} lacks {', '.join(missing)}: the analysis needs a model with the "
            "dynamics contract of rsip.models.base.DynamicsModel"
        )
    nq = model.nq
    if isinstance(nq, bool) or not isinstance(nq, (int, np.integer)) or nq < 2:
        raise ValueError(f"model.nq must be an integer >= 2 (theta_r plus the soft coordinates), got {nq!r}")
    K = np.asarray(model.stiffness_matrix(), dtype=float)
    if K.shape != (nq, nq):
        raise ValueError(f"model.stiffness_matrix() must be ({nq}, {nq}), got {K.shape}")
    if np.any(K[0, 1:] != 0.0) or np.any(K[1:, 0] != 0.0):
        raise ValueError("the analysis assumes K = diag(k_r, K_22) (eq. 13/29): no elastic coupling of theta_r")
    if np.min(np.linalg.eigvalsh(0.5 * (K[1:, 1:] + K[1:, 1:].T))) <= 0.0:
        raise ValueError("the soft stiffness block K[1:, 1:] must be positive definite (params.k > 0)")
    A = np.asarray(model.input_matrix(), dtype=float)
    e0 = np.eye(nq)[0]
    if A.ndim != 2 or A.shape[0] != nq or not np.allclose(A[:, 0], e0, rtol=0.0, atol=1e-14):
        raise ValueError("the first input of the model must be the base torque acting on theta_r alone (S^T = e_0)")


def check_payload(model, dm) -> float:
    """Return ``dm`` [kg] as a float; ``ValueError`` naming ``dm`` unless it is a finite real
    number in ``[0, DM_MAX]`` (:func:`rsip.params.validate_payload`, the check ``Params.dm`` uses).

    ``None`` means ``model.params.dm``.
    """
    if dm is None:
        dm = model.params.dm
    return validate_payload(dm)


def load_ratio(params, dm: float, *, rho: float | None = None) -> float:
    """``(m + dm + rho L) g L / k``: gravity's torque over the bending stiffness (dimensionless;
    ``inf`` for ``k = 0``). ``rho`` [kg/m]: the line density of the rod solved (default
    ``params.rho``)."""
    rho = params.rho if rho is None else rho
    w = (params.m + dm + rho * params.L) * params.g * params.L
    return w / params.k if params.k > 0.0 else (0.0 if w == 0.0 else math.inf)


def check_load_ratio(params, dm, *, rho: float | None = None) -> float:
    """The one load-range check of every equilibrium and fold search (CP, SP, the chain, the
    elastica): ``dm`` [kg] through :func:`rsip.params.validate_payload` (``None``:
    ``params.dm``), then ``ValueError`` if :func:`load_ratio` exceeds :data:`MAX_LOAD`, naming the
    largest payload that is accepted. Returns ``dm`` as a float."""
    dm = validate_payload(params.dm if dm is None else dm)
    lam = load_ratio(params, dm, rho=rho)
    if not lam <= MAX_LOAD:
        rho_v = params.rho if rho is None else rho
        p = params
        dm_max = MAX_LOAD * p.k / (p.g * p.L) - p.m - rho_v * p.L if p.g * p.L > 0.0 else math.inf
        raise ValueError(
            f"dm = {dm} kg gives the load ratio (m + dm + rho L) g L / k = {lam:.4g} > {MAX_LOAD:g}, "
            "beyond which the equilibrium analysis is not validated (the rod coils into equilibria "
            "the search does not resolve); "
            + (f"for these parameters use dm <= {dm_max:.4g} kg" if dm_max >= 0.0 else
               "these parameters are too soft even without payload (raise k)")
        )
    return dm


def check_angle(name: str, value, *, lo: float = -math.pi, hi: float = math.pi) -> np.ndarray:
    """Angles as a float array; ``ValueError`` if any is non-finite or outside ``[lo, hi]`` (values
    within 1e-12 rad outside are rounding and are clipped onto the interval)."""
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if np.any(a < lo - 1e-12) | np.any(a > hi + 1e-12):
        raise ValueError(f"{name} = {value!r} is out of range; valid range [{lo:.6g}, {hi:.6g}] rad")
    return np.clip(a, lo, hi)


def check_real(name: str, value) -> float:
    """``value`` as a finite float; ``ValueError`` naming ``name`` otherwise (booleans refused)."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a real number, got {value!r}")  # noqa: TRY004
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def check_int(name: str, value, lo: int, hi: int) -> int:
    """``value`` as an int in ``[lo, hi]``; ``ValueError`` naming ``name`` otherwise (booleans and
    floats refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)
