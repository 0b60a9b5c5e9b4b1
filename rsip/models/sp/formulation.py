"""The formulation interface of :class:`~rsip.models.sp.StrainModel`: how a model evaluates its
terms and its poses, and the base pose both formulations share.

A :class:`StrainModel` owns the options, the grid, the strain basis, the mass nodes, ``K``, ``D``,
``A``, the range checks and the batching; everything that depends on how the Magnus steps are
composed belongs to its formulation, one of

* :data:`rsip.models.sp.planar.PLANAR` (``"se2"``): planar modes and gravity in the plane, every
  Magnus step a precomputed polynomial in ``q``; the only one with a compiled form;
* :data:`rsip.models.sp.spatial.SPATIAL` (``"se3"``): the general GVS on SE(3), all six strain modes.

Adding a formulation
--------------------
1. Subclass :class:`Formulation` in a module of this package and give it a ``name``.
2. :meth:`~Formulation.build`: precompute from the model's grid (``model._hB (S, m, nq, 6)``, the
   Magnus samples ``h B`` of every step; ``model._hxi0 (S, 6)``; ``model._h (S,)``; the mass
   nodes ``model._mk (Km,)`` with their masses ``model._mu0 (Km,)``) and store the tables on the
   model: the formulation object holds no state, so that one instance serves every model and the
   :attr:`~rsip.models.sp.StrainModel.regularized` clone (whose masses differ) is rebuilt by
   calling ``build`` on it.
3. :meth:`~Formulation.terms`: the requested ``M, C, c = C qd, G, U, Jtip`` for a batch, without
   the hub inertia (the model adds it) and without range checks (the model runs them).
4. :meth:`~Formulation.node_poses`: the inertial poses at grid nodes.
5. Register it in ``rsip.models.sp.base.FORMULATIONS`` and say in ``StrainModel.__init__`` when it
   applies; the contract suite (``tests/test_contract.py``) and ``tests/test_sp.py``'s comparison of
   the formulations then cover it.
"""

from __future__ import annotations

import abc
import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rsip.models.sp.base import StrainModel

__all__ = ["Formulation", "base_pose"]


def base_pose(theta_r) -> np.ndarray:
    """``exp(xi_R theta_r) R_z(pi/2)`` (eq. 19 with the upright offset), ``(..., 4, 4)``."""
    a = np.asarray(theta_r) + math.pi / 2.0
    g = np.zeros(np.shape(a) + (4, 4))
    c, s = np.cos(a), np.sin(a)
    g[..., 0, 0], g[..., 0, 1], g[..., 1, 0], g[..., 1, 1] = c, -s, s, c
    g[..., 2, 2] = g[..., 3, 3] = 1.0
    return g


class Formulation(abc.ABC):
    """How a :class:`~rsip.models.sp.StrainModel` composes its Magnus steps (see the module notes)."""

    name: str
    """``"se2"`` or ``"se3"``: the model's :attr:`~rsip.models.sp.StrainModel.formulation`."""

    def build(self, model: StrainModel) -> None:
        """Precompute the formulation's tables on ``model`` (its grid and masses are built)."""

    @abc.abstractmethod
    def terms(self, model: StrainModel, q, qd, dm, need: tuple[str, ...]) -> tuple:
        """The terms named in ``need`` (``"M"``, ``"C"``, ``"c"``, ``"G"``, ``"U"``, ``"Jtip"``) at the
        states ``q (..., nq)`` (and ``qd``, ``None`` when no velocity term is asked for), payload
        ``dm`` (``None``, a float or an array of the batch's shape), in the order of ``need``."""

    @abc.abstractmethod
    def node_poses(self, model: StrainModel, q, j) -> np.ndarray:
        """Inertial poses at the grid nodes ``j (ns,)`` of the states ``q (..., nq)``, ``(..., ns, 4, 4)``."""
