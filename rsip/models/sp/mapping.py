"""CP <-> SP: the material constants and coordinates that make the Strain Parametrization the same
robot as the Curvature Parametrization (:mod:`rsip.models.cp`).

Same parameters: ``E J_z = k L`` and ``3 beta_SP J_z = beta L`` (paper: ``E = 0.2037 MPa`` and
``beta_SP = 0.0067906 MPa s`` for ``k = 1 N m / rad``, ``beta = 0.1 N m s / rad``, ``L = 1 m``,
``D = 0.1 m``). Coordinates (planar bending, monomial basis): ``q_CP = T q_SP`` with
``T = diag(1, L, L^2, ..., L^n)`` (see :mod:`rsip.models.sp`).
"""

from __future__ import annotations

import math

import numpy as np

from rsip.params import Params, validate_range

__all__ = [
    "bending_stiffness_from_sp",
    "cp_from_sp",
    "cp_sp_scaling",
    "damping_from_sp",
    "material_damping_from_cp",
    "params_from_sp",
    "sp_from_cp",
    "youngs_modulus_from_cp",
]


def _second_moment(D: float) -> float:
    D = validate_range("D", D, lo=0.0, lo_open=True)
    return math.pi * D**4 / 64.0


def youngs_modulus_from_cp(k: float, L: float, D: float) -> float:
    """``E = k L / J_z`` [Pa] (``k`` [N m / rad] is CP's bending stiffness coefficient, eq. 13)."""
    return validate_range("k", k, lo=0.0) * validate_range("L", L, lo=0.0, lo_open=True) / _second_moment(D)


def bending_stiffness_from_sp(E: float, L: float, D: float) -> float:
    """``k = E J_z / L`` [N m / rad], the inverse of :func:`youngs_modulus_from_cp`."""
    return validate_range("E", E, lo=0.0) * _second_moment(D) / validate_range("L", L, lo=0.0, lo_open=True)


def material_damping_from_cp(beta: float, L: float, D: float) -> float:
    """``beta_SP = beta L / (3 J_z)`` [Pa s] (the 3 from ``Upsilon``'s bending entries)."""
    return validate_range("beta", beta, lo=0.0) * validate_range("L", L, lo=0.0, lo_open=True) / (
        3.0 * _second_moment(D)
    )


def damping_from_sp(beta_sp: float, L: float, D: float) -> float:
    """``beta = 3 beta_SP J_z / L`` [N m s / rad], the inverse of :func:`material_damping_from_cp`."""
    return 3.0 * validate_range("beta_sp", beta_sp, lo=0.0) * _second_moment(D) / validate_range(
        "L", L, lo=0.0, lo_open=True
    )


def params_from_sp(E: float, beta_sp: float, **fields) -> Params:
    """A :class:`~rsip.params.Params` whose ``k`` and ``beta`` reproduce SP's ``E`` and
    ``beta_SP`` (other fields as given, defaults otherwise); ``Params.youngs_modulus`` and
    ``Params.material_damping`` then return ``E`` and ``beta_SP``."""
    if "k" in fields or "beta" in fields:
        raise ValueError("params_from_sp sets k and beta from E and beta_sp; do not pass them")
    base = Params(**fields)
    return base.replace(
        k=bending_stiffness_from_sp(E, base.L, base.D), beta=damping_from_sp(beta_sp, base.L, base.D)
    )


def cp_sp_scaling(L: float, n: int) -> np.ndarray:
    """``T = diag(1, L, L^2, ..., L^n)`` with ``q_CP = T q_SP`` (planar bending, monomial basis),
    ``(n + 1, n + 1)``. ``M_SP = T^T M_CP T`` and likewise ``C, K, D``; ``G_SP = T^T G_CP``."""
    L = validate_range("L", L, lo=0.0, lo_open=True)
    return np.diag(np.concatenate([[1.0], L ** np.arange(1, n + 1)]))


def sp_from_cp(theta, L: float) -> np.ndarray:
    """SP coordinates from CP's ``[theta_r, theta_0, ..]``: ``q_i = theta_i / L^{i+1}``, ``(..., nq)``.
    (Velocities map the same way.)"""
    theta = np.asarray(theta, dtype=float)
    return theta / np.diag(cp_sp_scaling(L, theta.shape[-1] - 1))


def cp_from_sp(q, L: float) -> np.ndarray:
    """CP coordinates from SP's ``[theta_r, q_0, ..]``: ``theta_i = L^{i+1} q_i``, ``(..., nq)``."""
    q = np.asarray(q, dtype=float)
    return q * np.diag(cp_sp_scaling(L, q.shape[-1] - 1))

