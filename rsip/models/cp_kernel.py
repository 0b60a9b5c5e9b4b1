"""The CP model's compiled form: its constants packed for the kernel :mod:`rsip.fast.cp`.

Beside the model because it reads the model (nodes, shape functions, the regularization); the
kernel itself never imports a model. :meth:`rsip.models.cp.CurvatureModel.compiled_form` calls
:func:`pack`; the layout is documented in :mod:`rsip.fast`.
"""

from __future__ import annotations

import numpy as np

from rsip.errors import UnsupportedModel
from rsip.fast.layout import KernelData

__all__ = ["KIND", "pack"]

KIND = 0
"""Kernel group of the CP model (``Kinds.plant`` of :mod:`rsip.fast.layout`)."""

_EMPTY = np.zeros((1, 1))


def pack(model) -> KernelData:
    """Constants of a quadrature-route :class:`~rsip.models.cp.CurvatureModel` (exactly this one)."""
    if model.route != "quadrature":
        raise UnsupportedModel(f"the compiled CP kernel implements the quadrature route, not {model.route!r}")
    p = model.params
    nodes = model.nodes
    F = np.array([p.L, p.g, p.phi, p.D, p.m, p.rho, model._reg_density], dtype=float)
    I = np.array([model.nq, nodes.panels, nodes.per_panel], dtype=np.int64)
    PhiT = np.ascontiguousarray(model._Phi.T, dtype=float)  # (nq, K): node loops innermost
    w = np.ascontiguousarray(nodes.w, dtype=float).reshape(1, -1)
    Q = np.ascontiguousarray(nodes.Q, dtype=float) if p.rho > 0.0 else _EMPTY
    ends = np.ascontiguousarray(model._Phi_ends, dtype=float)
    wr = np.ascontiguousarray(nodes.w * model._rod_weight, dtype=float).reshape(1, -1)
    rod_rot = (np.ascontiguousarray(np.tensordot(nodes.w, model._PhiPhi, axes=(0, 0)), dtype=float)
               if p.rho > 0.0 else _EMPTY)
    # fresh writable C arrays: numba types read-only arrays apart, and one tuple type for every
    # model kind keeps the closed loop to a single compilation
    return KernelData(*(np.array(a, order="C", copy=True) for a in (F, I, PhiT, w, Q, ends, wr, rod_rot)),
                      hub_inertia=float(p.J_r))
