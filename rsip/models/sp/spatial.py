"""The spatial formulation of :class:`~rsip.models.sp.StrainModel` (``formulation="se3"``): the
general Geometric Variable Strain model on SE(3), all six strain modes, gravity in any direction,
both Coriolis forms.

Magnus steps are jets: ``Omega (..., S, 6)`` with ``dOmega/dq`` and their time derivatives, through
the Magnus formulas of :func:`rsip.lie.magnus_combine`; the step exponentials are composed by a
log-depth prefix product (:meth:`SpatialFormulation._scan`).

Differential kinematics (eqs. 20-24) is computed recursively along the rod in the spatial frame,
``J^s_{k+1} = J^s_k + Ad_{g_k} T(Omega_k) dOmega_k/dq`` (a cumulative sum; ``T`` = :func:`rsip.lie.dexp`),
the body Jacobian is ``J_k = Ad_{g_k}^{-1} J^s_k``, and its time derivative follows the same sum,
``dJ^s/dt += Ad_{g_k} (ad_{eta_k} S_k + dS_k/dt)``, ``dJ_k/dt = -ad_{eta_k} J_k + Ad_{g_k}^{-1} dJ^s_k/dt``.
The terms are the sums of eqs. (26)-(28) over the mass nodes, with the body Coriolis matrix
``C_b`` of the Christoffel form or of eq. (28) (see :mod:`rsip.models.sp`).

It keeps no tables of its own: every call works from the model's grid (``_hB``, ``_hBflat``,
``_hxi0``) and mass nodes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rsip import lie
from rsip.models.sp.formulation import Formulation, base_pose

if TYPE_CHECKING:
    from rsip.models.sp.base import StrainModel

__all__ = ["SPATIAL", "SpatialFormulation"]


class _Jet:
    """A twist field with its derivatives: ``v (..., S, 6)``, ``dq = dv/dq (..., S, nq, 6)``,
    ``dt = dv/dt (..., S, 6)`` and ``dqt = d^2 v / dq dt (..., S, nq, 6)`` (``None`` = zero)."""

    __slots__ = ("dq", "dqt", "dt", "v")

    def __init__(self, v, dq, dt=None, dqt=None):
        self.v, self.dq, self.dt, self.dqt = v, dq, dt, dqt

    @staticmethod
    def _add(a, b):
        if a is None:
            return b
        if b is None:
            return a
        return a + b

    def __add__(self, o: _Jet) -> _Jet:
        return _Jet(self.v + o.v, self.dq + o.dq, self._add(self.dt, o.dt), self._add(self.dqt, o.dqt))

    def __sub__(self, o: _Jet) -> _Jet:
        return self + (-1.0) * o

    def __rmul__(self, c: float) -> _Jet:
        return _Jet(
            c * self.v, c * self.dq,
            None if self.dt is None else c * self.dt, None if self.dqt is None else c * self.dqt,
        )


def _jet_bracket(a: _Jet, b: _Jet) -> _Jet:
    br = lie.bracket
    av, bv = a.v[..., None, :], b.v[..., None, :]
    v = br(a.v, b.v)
    dq = br(a.dq, bv) + br(av, b.dq)
    dt = dqt = None
    if a.dt is not None:
        dt = br(a.dt, b.v) + br(a.v, b.dt)
        dqt = br(a.dq, b.dt[..., None, :]) + br(a.dt[..., None, :], b.dq)
        if a.dqt is not None:
            dqt = dqt + br(a.dqt, bv)
        if b.dqt is not None:
            dqt = dqt + br(av, b.dqt)
    return _Jet(v, dq, dt, dqt)


def _apply(A: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Apply ``A (..., S, 6, 6)`` to every row of ``X (..., S, nq, 6)``: ``X @ A^T``."""
    return X @ np.swapaxes(A, -1, -2)


def _flat(X: np.ndarray) -> np.ndarray:
    """``(..., K, nq, 6) -> (..., nq, K * 6)`` so that sums over nodes become one matmul."""
    X = np.swapaxes(X, -3, -2)
    return X.reshape(X.shape[:-2] + (-1,))



class SpatialFormulation(Formulation):
    """The general GVS on SE(3): jets through the Magnus formulas, closed-form ``exp`` / ``dexp`` /
    ``d dexp / dt``, a log-depth prefix product of the step exponentials."""

    name = "se3"

    @staticmethod
    def _steps(model: StrainModel, q, qd):
        """Magnus steps as jets: ``Omega (..., S, 6)``, ``dOmega/dq (..., S, nq, 6)`` and, with
        ``qd``, their time derivatives."""
        hB = model._hB
        m = hB.shape[1]
        pts = []
        for i in range(m):
            W = model._hBflat[i]
            v = (q @ W).reshape(q.shape[:-1] + model._hxi0.shape) + model._hxi0
            dt = None if qd is None else (qd @ W).reshape(v.shape)
            pts.append(_Jet(v, np.broadcast_to(hB[:, i], v.shape[:-1] + hB.shape[-2:]), dt))
        return lie.magnus_combine(pts, model.magnus, br=_jet_bracket)

    @staticmethod
    def _scan(E: np.ndarray) -> np.ndarray:
        """Prefix products ``E_0 E_1 ... E_k`` along axis -3 (Hillis-Steele, log2(S) batched steps)."""
        P = E.copy()
        d = 1
        S = P.shape[-3]
        while d < S:
            P[..., d:, :, :] = P[..., :-d, :, :] @ P[..., d:, :, :]
            d *= 2
        return P

    def all_node_poses(self, model: StrainModel, q, Z=None) -> np.ndarray:
        """Poses at all nodes, ``(..., K, 4, 4)`` (``Z``: the Magnus steps, when already made)."""
        if Z is None:
            Z = self._steps(model, q, None)
        g0 = base_pose(q[..., 0])
        P = self._scan(lie.exp_se3(Z.v))
        return np.concatenate([g0[..., None, :, :], g0[..., None, :, :] @ P], axis=-3)

    def node_poses(self, model: StrainModel, q, j) -> np.ndarray:
        return self.all_node_poses(model, q)[..., j, :, :]

    def kinematics(self, model: StrainModel, q, qd):
        """Body Jacobians at all nodes ``(..., K, nq, 6)`` (row ``i`` = column ``i`` of ``J``), the
        node poses, and with ``qd`` the body velocities ``(..., K, 6)`` and ``dJ/dt``."""
        Z = self._steps(model, q, qd)
        g = self.all_node_poses(model, q, Z)
        T = lie.dexp(Z.v)
        Sj = _apply(T, Z.dq)  # T(Omega) dOmega/dq
        AdG = lie.Ad(g[..., :-1, :, :])
        contrib = _apply(AdG, Sj)
        zero = np.zeros(contrib.shape[:-3] + (1,) + contrib.shape[-2:])
        Js = np.concatenate([zero, np.cumsum(contrib, axis=-3)], axis=-3)
        Js[..., 0, 2] = 1.0  # xi_R, the base joint, in the spatial frame
        AdI = lie.Ad_inv(g)
        J = _apply(AdI, Js)
        if qd is None:
            return g, J, None, None
        eta = (qd[..., None, None, :] @ J)[..., 0, :]
        Sd = _apply(lie.dexp_dot(Z.v, Z.dt), Z.dq)
        if Z.dqt is not None:
            Sd = Sd + _apply(T, Z.dqt)
        inner = _apply(lie.ad(eta[..., :-1, :]), Sj) + Sd
        contrib_d = _apply(AdG, inner)
        Jsd = np.concatenate([zero, np.cumsum(contrib_d, axis=-3)], axis=-3)
        Jd = _apply(AdI, Jsd) - _apply(lie.ad(eta), J)
        return g, J, eta, Jd

    def terms(self, model: StrainModel, q, qd, dm, need):
        """``M, C, c, G, U, Jtip`` as the sums of eqs. (26)-(28) over the mass nodes."""
        want_d = "C" in need or "c" in need
        g, J, eta, Jd = self.kinematics(model, q, qd if want_d else None)
        mk = model._mk
        g, J = g[..., mk, :, :], J[..., mk, :, :]
        mu = model._mu(dm)  # (..., Km)
        diag = np.concatenate([model.section_inertia, np.ones(3)])
        Mc = mu[..., None] * diag  # (..., Km, 6) diagonal of M_cal
        out = {}
        if "M" in need:
            Jt = _flat(J)
            out["M"] = (Jt * Mc.reshape(Mc.shape[:-2] + (1, -1))) @ np.swapaxes(Jt, -1, -2)
        if want_d:
            eta, Jd = eta[..., mk, :], Jd[..., mk, :, :]
            adE = lie.ad(eta)
            McM = Mc[..., :, None] * np.eye(6)
            if model.coriolis == "christoffel":
                Cb = 0.5 * (
                    McM @ adE - np.swapaxes(adE, -1, -2) @ McM
                    - lie.ad_transpose_operand(Mc * eta)
                )
            else:
                Cb = -np.swapaxes(adE, -1, -2) @ McM
            Cmat = _flat(J) @ np.swapaxes(_flat(Mc[..., None, :] * Jd + _apply(Cb, J)), -1, -2)
            if "C" in need:
                out["C"] = Cmat
            if "c" in need:
                out["c"] = (Cmat @ qd[..., None])[..., 0]
        if "G" in need:
            gb = mu[..., None] * (model._gvec @ g[..., :3, :3])  # mu R^T g_vec, (..., Km, 3)
            out["G"] = -np.sum((J[..., 3:] @ gb[..., None])[..., 0], axis=-2)
        if "U" in need:
            out["U"] = -np.sum(mu * (g[..., :3, 3] @ model._gvec), axis=-1)
        if "Jtip" in need:  # world-frame velocity of the tip point: R J_v
            t = model._tip_pos
            out["Jtip"] = (g[..., t, :3, :3] @ np.swapaxes(J[..., t, :, 3:], -1, -2))[..., :2, :]
        return tuple(out[k] for k in need)


SPATIAL = SpatialFormulation()
"""The spatial formulation (one instance serves every model: it keeps no state)."""
