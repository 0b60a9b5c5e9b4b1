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
    "REQUIRED_METHODS",
    "check_angle",
    "check_int",
    "check_model",
    "check_payload",
    "check_real",
]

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
