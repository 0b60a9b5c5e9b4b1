"""Stability of equilibria from the Hessian of the potential (paper Section III-C-1, eq. 32).

An equilibrium ``q_bar`` of ``M qdd + C qd + G + K q + D qd = S^T tau_bar`` with constant
``tau_bar`` is a critical point of ``U(q) - tau_bar theta_r`` (``U = U_g + q^T K q / 2``; the input
matrix is constant). Its Hessian is the matrix of eq. (32),

    H(q) = dG/dq + K   (nq, nq),

and the equilibrium is stable (a strict minimum, asymptotically stable with the damping ``D``)
iff ``H > 0``. For the zero dynamics (eq. 46, ``theta_r = theta_rd`` held by the controller) the
relevant matrix is the passive block ``H[1:, 1:]``. The Morse index (number of negative
eigenvalues) classifies a non-degenerate critical point: index 0 is a minimum, index ``n`` a
maximum, anything between a saddle. Along a branch of equilibria the index changes by exactly
one at a simple fold (one eigenvalue of the block crosses zero there).

The argument checks live in :mod:`rsip._check`, the Hessian in :mod:`rsip.analysis.problems` (one
definition for the continuation and this classification) and the file helpers in :mod:`rsip.io`;
their names stay importable from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rsip._check import REQUIRED_METHODS, check_model
from rsip.analysis.problems import potential_hessian

# names that lived here before they moved, still importable from here
from rsip._check import check_angle, check_payload, check_real  # noqa: F401  # isort: skip
from rsip.io import atomic_write_csv as save_csv  # noqa: F401  # isort: skip
from rsip.io import load_npz, save_npz  # noqa: F401  # isort: skip

__all__ = [
    "REQUIRED_METHODS",
    "Stability",
    "check_model",
    "check_payload",
    "classify",
    "morse_index",
    "potential_hessian",
    "stability",
]

KINDS = ("minimum", "saddle", "maximum", "degenerate")


# --- the classification -----------------------------------------------------
def morse_index(eigenvalues) -> np.ndarray:
    """Number of negative eigenvalues, ``(...)``."""
    return np.sum(np.asarray(eigenvalues) < 0.0, axis=-1)


def classify(eigenvalues, *, tol: float = 0.0) -> str:
    """``'minimum'``, ``'saddle'``, ``'maximum'`` from Hessian eigenvalues ``(k,)``.

    ``'degenerate'`` if an eigenvalue has ``|lambda| <= tol`` (a fold point).
    """
    ev = np.asarray(eigenvalues, dtype=float).reshape(-1)
    if np.any(np.abs(ev) <= tol):
        return "degenerate"
    if np.all(ev > 0.0):
        return "minimum"
    if np.all(ev < 0.0):
        return "maximum"
    return "saddle"


@dataclass(frozen=True, eq=False)
class Stability:
    """Stability of one equilibrium from eq. (32).

    Attributes:
      hessian: the matrix tested, ``(k, k)`` (the full ``dG/dq + K`` or its passive block).
      eigenvalues: its eigenvalues, ascending, ``(k,)`` [N m / rad].
      kind: ``'minimum'``, ``'saddle'`` or ``'maximum'``.
      index: number of negative eigenvalues.
      stable: ``kind == 'minimum'``.
    """

    hessian: np.ndarray
    eigenvalues: np.ndarray
    kind: str
    index: int
    stable: bool


def stability(model, q, *, dm: float | None = None, block: str = "full") -> Stability:
    """Stability of the equilibrium ``q`` ``(nq,)`` (eq. 32).

    Args:
      dm: payload at the tip [kg]; ``None`` (default): ``model.params.dm``.
      block: ``"full"`` (equilibria under constant torque, eq. 31) or ``"passive"`` (the
        zero dynamics of eq. 46: ``theta_r`` is held, only ``q_sip`` moves).
    """
    check_model(model)
    if block not in ("full", "passive"):
        raise ValueError(f"block must be 'full' or 'passive', got {block!r}")
    q = np.asarray(q, dtype=float)
    if q.shape != (model.nq,):
        raise ValueError(f"q must have shape ({model.nq},), got {q.shape}")
    H = potential_hessian(model, q, dm=dm)
    if block == "passive":
        H = H[1:, 1:]
    ev = np.linalg.eigvalsh(H)
    kind = classify(ev)
    return Stability(hessian=H, eigenvalues=ev, kind=kind, index=int(morse_index(ev)), stable=kind == "minimum")


def kinds_of(eigenvalues) -> np.ndarray:
    """Vectorised :func:`classify` for ``(m, k)`` eigenvalues: ``(m,)`` strings."""
    ev = np.asarray(eigenvalues, dtype=float)
    out = np.full(ev.shape[0], "saddle", dtype=object)
    out[np.all(ev > 0.0, axis=-1)] = "minimum"
    out[np.all(ev < 0.0, axis=-1)] = "maximum"
    out[np.any(ev == 0.0, axis=-1)] = "degenerate"
    return out.astype(str)


def new_figure(figsize=(9.0, 4.0)):
    """A matplotlib figure (Agg backend, as :meth:`rsip.Trajectory.plot`; never ``show``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt.figure(figsize=figsize, constrained_layout=True)
