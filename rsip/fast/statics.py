"""Compiled static terms of the planar models: gravity ``G(q)`` and its Jacobian ``dG/dq`` in closed form.

What the equilibrium analysis (:mod:`rsip.analysis.problems`) evaluates thousands of times: the
residual ``G + K q`` and the Hessian of the potential ``H = dG/dq + K`` (eq. 32). Both kernels
take a batch ``Q (m, nq)`` and fill ``G (m, nq)`` and, with ``hessian``, ``dG (m, nq, nq)``; the
numpy routes of the models stay the reference (``tests/test_analysis_orders.py``).

CP (kind 0, :meth:`rsip.models.cp.CurvatureModel.statics_form`). Every mass element of the CP
model (the tip mass, the regularization's lumped masses, the distributed rod) enters gravity
through one weighted quadrature over the Gauss nodes of ``[0, 1]``:

    G_i  = -g L sum_k W_k sin(alpha_k + phi) Phi_i(s_k)
    dG_il = -g L sum_k W_k cos(alpha_k + phi) Phi_i(s_k) Phi_l(s_k),      alpha_k = Phi(s_k) . q

with ``W_k = (m + dm) w_k + W1_k``: a lumped mass at ``s_j`` sees the nodes below it
(``int_0^{s_j}``), the rod the factor ``rho L (1 - s_k)`` (``int_0^1 int_0^s = int_0^1 (1 - v)``);
``W1_k`` collects the payload-independent part. This is exactly the numpy model's formula
(eq. 12 and its derivative), on the default nodes.

SP (kind 1, :meth:`rsip.models.sp.StrainModel.statics_form`), the planar formulation. The
position of mass node ``k`` is ``p_k = sum_{j<k} f_j`` with ``f_j = u_j dp_j``,
``u_j = exp(i a_j)`` (``a_j = A_j . q + pi/2``), ``dp_j = Omega_v,j(q) phi(w_j)``,
``w_j = Zw_j . q`` and ``Omega_v,j`` the Magnus polynomial of step ``j`` (``sum_m C_mj q^E_m``).
With ``Mu_j`` the mass beyond step ``j``, ``U_g = -Re(conj(g) sum_j Mu_j f_j)``, hence

    G   = -Re(conj(g) sum_j Mu_j df_j),      dG = -Re(conj(g) sum_j Mu_j d^2 f_j),
    df_j   = u (i dp A + ddp),               ddp = phi grad Omega_v + Omega_v phi' Zw,
    d^2f_j = u (-dp A A^T + i (A ddp^T + ddp A^T) + d^2 dp),
    d^2 dp = phi Hess Omega_v + phi' (grad Omega_v Zw^T + Zw grad Omega_v^T) + Omega_v phi'' Zw Zw^T,

the Hessian of the polynomial taken term by term (no finite differences).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rsip.errors import UnsupportedModel
from rsip.fast.sp import _phi_any

__all__ = ["KIND_CP", "KIND_SP", "StaticsKernel", "cp_statics", "sp_statics"]

KIND_CP = 0
KIND_SP = 1


@njit(cache=True)
def cp_statics(Q, dm, F, PhiT, w, W1, hessian, G, dG):
    """CP gravity for the batch ``Q (m, nq)``: ``G (m, nq)`` and, if ``hessian``, ``dG (m, nq, nq)``.
    ``F = [g, L, phi, m]``, ``PhiT (nq, K)`` shape functions at the nodes, ``w (K)`` the nodes'
    weights, ``W1 (K)`` the payload-independent mass weights (see the module notes)."""
    nb, nq = Q.shape
    K = PhiT.shape[1]
    gl = F[0] * F[1]
    phi = F[2]
    mt = F[3] + dm
    Wk = np.empty(K)
    for k in range(K):
        Wk[k] = mt * w[k] + W1[k]
    sn = np.empty(K)
    cs = np.empty(K)
    for b in range(nb):
        for k in range(K):
            a = phi
            for i in range(nq):
                a += PhiT[i, k] * Q[b, i]
            sn[k] = -gl * Wk[k] * math.sin(a)
            cs[k] = -gl * Wk[k] * math.cos(a)
        for i in range(nq):
            acc = 0.0
            for k in range(K):
                acc += sn[k] * PhiT[i, k]
            G[b, i] = acc
        if hessian:
            for i in range(nq):
                for l in range(i + 1):
                    acc = 0.0
                    for k in range(K):
                        acc += cs[k] * PhiT[i, k] * PhiT[l, k]
                    dG[b, i, l] = acc
                    dG[b, l, i] = acc
    return 0


@njit(cache=True)
def sp_statics(Q, dm, F, Zw, As, Cre, Cim, E, Mu, hessian, G, dG):
    """Planar SP gravity for the batch ``Q (m, nq)``: ``G (m, nq)`` and, if ``hessian``,
    ``dG (m, nq, nq)``. ``F = [g_x, g_y, m]``; ``Zw, As (nq, S)`` the step and section angle
    Jacobians; ``Cre, Cim (nu, S)`` the Magnus polynomials' coefficients of the monomials
    ``E (nu, nq)``; ``Mu (S)`` the mass (tip excepted) beyond each step."""
    nb, nq = Q.shape
    S = Zw.shape[1]
    nu = E.shape[0]
    npair = nq * (nq + 1) // 2
    gc = complex(F[0], -F[1])  # conj(g)
    mt = F[2] + dm
    # Omega_v, its gradient and Hessian (lower triangle, pair p = i (i + 1) / 2 + l) per step,
    # real and imaginary parts in separate rows so that the loops over the steps vectorise
    Z = np.empty((2, S))
    DZ = np.empty((2 * nq, S))
    HZ = np.empty((2 * npair, S))
    var = np.empty(nq, np.int64)
    gv = np.empty(nq)
    ddp = np.empty(nq, np.complex128)
    Gc = np.empty(nq, np.complex128)
    Hc = np.empty(npair, np.complex128)
    for b in range(nb):
        q = Q[b]
        Z[:, :] = 0.0
        DZ[:, :] = 0.0
        if hessian:
            HZ[:, :] = 0.0
        for m in range(nu):
            nv = 0
            v = 1.0
            for i in range(nq):
                e = E[m, i]
                if e > 0:
                    v *= q[i] ** e
                    var[nv] = i
                    nv += 1
            for j in range(S):
                Z[0, j] += Cre[m, j] * v
                Z[1, j] += Cim[m, j] * v
            for t in range(nv):  # gradient: e_i q_i^(e_i - 1) times the other factors
                i = var[t]
                g_ = float(E[m, i]) * q[i] ** (E[m, i] - 1)
                for t2 in range(nv):
                    if t2 != t:
                        g_ *= q[var[t2]] ** E[m, var[t2]]
                gv[t] = g_
                if g_ != 0.0:
                    for j in range(S):
                        DZ[i, j] += Cre[m, j] * g_
                        DZ[nq + i, j] += Cim[m, j] * g_
            if not hessian:
                continue
            for t in range(nv):
                i = var[t]
                for t1 in range(t + 1):
                    l = var[t1]
                    ei = E[m, i]
                    el = E[m, l]
                    if t1 == t:
                        if ei < 2:
                            continue
                        h_ = float(ei * (ei - 1)) * q[i] ** (ei - 2)
                    else:
                        h_ = float(ei * el) * q[i] ** (ei - 1) * q[l] ** (el - 1)
                    for t2 in range(nv):
                        if t2 != t and t2 != t1:
                            h_ *= q[var[t2]] ** E[m, var[t2]]
                    if h_ != 0.0:
                        ii, ll = (i, l) if i >= l else (l, i)
                        p = ii * (ii + 1) // 2 + ll
                        for j in range(S):
                            HZ[p, j] += Cre[m, j] * h_
                            HZ[npair + p, j] += Cim[m, j] * h_
        for i in range(nq):
            Gc[i] = 0.0
        for p in range(npair):
            Hc[p] = 0.0
        for j in range(S):
            wj = 0.0
            aj = 0.5 * math.pi
            for i in range(nq):
                wj += Zw[i, j] * q[i]
                aj += As[i, j] * q[i]
            p0r, p0i, p1r, p1i, p2r, p2i = _phi_any(wj)
            p0 = complex(p0r, p0i)
            p1 = complex(p1r, p1i)
            p2 = complex(p2r, p2i)
            u = complex(math.cos(aj), math.sin(aj)) * (Mu[j] + mt)  # mass-weighted direction
            zv = complex(Z[0, j], Z[1, j])
            dp = zv * p0
            for i in range(nq):
                ddp[i] = complex(DZ[i, j], DZ[nq + i, j]) * p0 + zv * p1 * Zw[i, j]
                Gc[i] += u * (1j * dp * As[i, j] + ddp[i])
            if hessian:
                for i in range(nq):
                    dzi = complex(DZ[i, j], DZ[nq + i, j])
                    for l in range(i + 1):
                        p = i * (i + 1) // 2 + l
                        d2 = (complex(HZ[p, j], HZ[npair + p, j]) * p0
                              + p1 * (dzi * Zw[l, j] + Zw[i, j] * complex(DZ[l, j], DZ[nq + l, j]))
                              + zv * p2 * Zw[i, j] * Zw[l, j])
                        Hc[p] += u * (-dp * As[i, j] * As[l, j]
                                      + 1j * (As[i, j] * ddp[l] + ddp[i] * As[l, j]) + d2)
        for i in range(nq):
            G[b, i] = -(gc * Gc[i]).real
            if hessian:
                for l in range(i + 1):
                    v = -(gc * Hc[i * (i + 1) // 2 + l]).real
                    dG[b, i, l] = v
                    dG[b, l, i] = v
    return 0


class StaticsKernel:
    """The compiled ``G`` and ``dG/dq`` of one model, from its ``statics_form() -> (kind, data)``.

    ``evaluate(Q, dm, hessian)`` for ``Q (m, nq)`` returns ``(G (m, nq), dG (m, nq, nq) or None)``.
    Valid where ``model.state_range_mask(q, compiled=True)`` holds (the default nodes / Magnus
    steps); the caller sends other states to the model's numpy route.
    Raises :class:`~rsip.errors.UnsupportedModel` for a model without a compiled static form.
    """

    def __init__(self, model, *, refinement: int = 1) -> None:
        form = getattr(model, "statics_form", None)
        if form is None:
            raise UnsupportedModel(f"{type(model).__name__} has no compiled static terms (no statics_form)")
        kind, data = form() if refinement == 1 else form(refinement=refinement)
        if kind not in (KIND_CP, KIND_SP):
            raise UnsupportedModel(f"unknown statics kind {kind!r} from {type(model).__name__}")
        self.kind = int(kind)
        self.data = data
        self.nq = int(model.nq)

    def evaluate(self, Q: np.ndarray, dm: float, hessian: bool):
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, self.nq)
        nb = Q.shape[0]
        G = np.empty((nb, self.nq))
        dG = np.empty((nb, self.nq, self.nq) if hessian else (1, 1, 1))
        if self.kind == KIND_CP:
            cp_statics(Q, float(dm), *self.data, bool(hessian), G, dG)
        else:
            sp_statics(Q, float(dm), *self.data, bool(hessian), G, dG)
        return G, (dG if hessian else None)
