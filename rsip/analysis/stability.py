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

This module also holds the argument checks and file helpers that the other analysis modules
share, so that every function rejects a bad model, angle or payload the same way.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rsip.io import atomic_path
from rsip.params import validate_payload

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

KINDS = ("minimum", "saddle", "maximum", "degenerate")


# --- argument checks shared by rsip.analysis ------------------------------------------------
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
    """Angles as a float array; ``ValueError`` if any is non-finite or outside ``[lo, hi]``."""
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if np.any(a < lo - 1e-12) | np.any(a > hi + 1e-12):
        raise ValueError(f"{name} = {value!r} is out of range; valid range [{lo:.6g}, {hi:.6g}] rad")
    return np.clip(a, lo, hi)


def check_real(name: str, value) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a real number, got {value!r}")  # noqa: TRY004
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


# --- the Hessian and the classification -----------------------------------------------------
def potential_hessian(model, q, *, dm: float | None = 0.0) -> np.ndarray:
    """``dG/dq + K`` at ``q`` (eq. 32), ``(..., nq, nq)``; symmetrised."""
    dm = check_payload(model, dm)
    q = np.asarray(q, dtype=float)
    H = np.asarray(model.gravity_jacobian(q, dm=dm)) + np.asarray(model.stiffness_matrix())
    return 0.5 * (H + np.swapaxes(H, -1, -2))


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


def stability(model, q, *, dm: float | None = 0.0, block: str = "full") -> Stability:
    """Stability of the equilibrium ``q`` ``(nq,)`` (eq. 32).

    Args:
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


# --- file helpers shared by the result objects of rsip.analysis -----------------------------
def save_npz(path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write ``arrays`` and ``meta`` (as JSON) to ``path`` atomically (``rsip.io.atomic_path``)."""
    out = {k: np.asarray(v) for k, v in arrays.items()}
    out["meta_json"] = np.array(json.dumps(meta, default=_json_default))
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **out)


def load_npz(path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta_json"}
        meta = json.loads(str(z["meta_json"])) if "meta_json" in z.files else {}
    return arrays, meta


def save_csv(path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """Write a CSV table atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(header))
    for row in rows:
        w.writerow([_fmt(x) for x in row])
    with atomic_path(path, suffix=".csv") as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")


def _fmt(x):
    if isinstance(x, (float, np.floating)):
        return repr(float(x))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def new_figure(figsize=(9.0, 4.0)):
    """A matplotlib figure (Agg backend, as :meth:`rsip.simulate.Trajectory.plot`; never ``show``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt.figure(figsize=figsize, constrained_layout=True)
