"""Compiled terms of the Curvature Parametrization (quadrature route), see :mod:`rsip.fast`.

The same formulas as :class:`rsip.models.cp.CurvatureModel` (paper eqs. 10-13; the module
docstring there derives them), written as loops over the Gauss nodes for one state:

* lumped point masses at the panel ends ``s_j = j / P`` (the tip mass ``m + dm`` at ``s = 1``;
  in the regularized model also the light rod ``reg L / P`` at every panel end), whose
  Jacobians are the partial sums ``J_j = -L int_0^{s_j} [cos, sin](alpha) Phi``, and
  ``Jdot_j qd = L [int sin(alpha) om^2, -int cos(alpha) om^2]``, ``om = Phi . qd``;
* the distributed rod (``rho > 0``) through the node Jacobians and the cumulative integration
  matrix, as in the numpy model.

``M = sum mu (J^T J + D^2/12 a a^T)``, ``c = sum mu J^T (Jdot qd)``, ``G = g sum mu J^T gdir``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rsip._numerics import SINGULAR_RCOND
from rsip.errors import UnsupportedModel
from rsip.fast.mathx import FASTMATH, SINCOS_MAX, sincos

__all__ = ["pack", "terms", "gravity_potential"]

def pack(model) -> tuple:
    """``data`` of ``model.compiled_form()`` for a CP model (kind 0); UnsupportedModel otherwise."""
    form = getattr(model, "compiled_form", None)
    if form is None:
        raise UnsupportedModel(f"rsip.fast.cp packs a CurvatureModel, got {type(model).__name__}")
    kind, data = form()
    if kind != 0:
        raise UnsupportedModel(f"rsip.fast.cp packs a CurvatureModel, got {type(model).__name__}")
    return data


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _node_trig(q, qd, PhiT, al, om, co, si):
    """Node angles ``alpha_k = Phi_k . q`` (eq. 2), rates ``om_k = Phi_k . qd`` and
    ``cos, sin(alpha_k)``; loops laid out so that LLVM vectorises them."""
    nq, K = PhiT.shape
    for k in range(K):
        al[k] = PhiT[0, k] * q[0]
        om[k] = PhiT[0, k] * qd[0]
    for i in range(1, nq):
        qi = q[i]
        qdi = qd[i]
        for k in range(K):
            al[k] += PhiT[i, k] * qi
            om[k] += PhiT[i, k] * qdi
    amax = 0.0
    for k in range(K):
        amax = max(amax, abs(al[k]))
    if amax <= SINCOS_MAX:
        for k in range(K):
            si[k], co[k] = sincos(al[k])
    else:  # beyond the reduction's exact range (|q| ~ 1e5: only for nonsense states)
        for k in range(K):
            co[k] = math.cos(al[k])
            si[k] = math.sin(al[k])


@njit(cache=True)
def terms(q, qd, dm, data, M, c, G):
    _terms_impl(q, qd, dm, data, M, c, G, np.empty(0))


@njit(cache=True)
def terms_extra(q, qd, dm, data, M, c, G, extra):
    """:func:`terms` plus ``extra = [U_g, tip_x, tip_y]`` from the same integrals (for sampling)."""
    _terms_impl(q, qd, dm, data, M, c, G, extra)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _terms_impl(q, qd, dm, data, M, c, G, extra):
    want = extra.shape[0] > 0
    u = 0.0
    F, I, PhiT, w2, Q, ends, wr2, rod_rot, _ = data  # KernelData (hub_inertia: model_terms')
    L, g, phi, Dth, m, rho, reg = F[0], F[1], F[2], F[3], F[4], F[5], F[6]
    nq, P, N = I[0], I[1], I[2]
    K = P * N
    w = w2[0]
    rot = Dth * Dth / 12.0
    gx, gy = math.sin(phi), math.cos(phi)
    scratch = np.empty((4, K))
    al, om, co, si = scratch[0], scratch[1], scratch[2], scratch[3]
    _node_trig(q, qd, PhiT, al, om, co, si)
    for i in range(nq):
        c[i] = 0.0
        G[i] = 0.0
        for j in range(nq):
            M[i, j] = 0.0
    acc = np.zeros((4, nq))  # Ac, As (partial sums up to the panel end), Jx, Jy
    Ac, As, Jx, Jy = acc[0], acc[1], acc[2], acc[3]
    bc = 0.0  # int cos(alpha) om^2, int sin(alpha) om^2 (Jdot qd needs only these)
    bs = 0.0
    for pnl in range(P):
        k0 = pnl * N
        for k in range(k0, k0 + N):
            wc = w[k] * co[k]
            ws = w[k] * si[k]
            o2 = om[k] * om[k]
            bc += wc * o2
            bs += ws * o2
            co[k] = wc
            si[k] = ws
        for i in range(nq):
            sc = 0.0
            ss = 0.0
            for k in range(k0, k0 + N):
                sc += co[k] * PhiT[i, k]
                ss += si[k] * PhiT[i, k]
            Ac[i] += sc
            As[i] += ss
        if reg > 0.0 or pnl == P - 1:
            mu = reg * L / P
            if pnl == P - 1:
                mu += m + dm
            e = pnl if reg > 0.0 else P - 1
            for i in range(nq):
                Jx[i] = -L * Ac[i]
                Jy[i] = -L * As[i]
            jdx = L * bs
            jdy = -L * bc
            for i in range(nq):
                ai = ends[e, i]
                for j in range(i, nq):
                    M[i, j] += mu * (Jx[i] * Jx[j] + Jy[i] * Jy[j] + rot * ai * ends[e, j])
                c[i] += mu * (Jx[i] * jdx + Jy[i] * jdy)
                G[i] += g * mu * (Jx[i] * gx + Jy[i] * gy)
            if want:  # point positions L [-As_0, Ac_0] (Phi_0 = 1)
                u += L * mu * (gy * Ac[0] - gx * As[0])
    if want:
        extra[1] = -L * As[0]
        extra[2] = L * Ac[0]
    if rho > 0.0 or want:
        # the rod and U_g need cos/sin again (co/si now hold the weighted values)
        _node_trig(q, qd, PhiT, al, om, co, si)
    if rho > 0.0:
        _rod_terms(q, qd, PhiT, w, Q, wr2[0], rod_rot, al, om, co, si, L, g, phi, rho * L, rot, K, nq, M, c, G)
        if want:
            wr = wr2[0]
            for k in range(K):
                u += rho * L * L * (co[k] * gy - si[k] * gx) * wr[k]  # cos(alpha + phi)
    if want:
        extra[0] = g * u
    for i in range(nq):
        for j in range(i):
            M[i, j] = M[j, i]


@njit(cache=True)
def _rod_terms(q, qd, PhiT, w, Q, wr, rod_rot, al, om, co, si, L, g, phi, mu_r, rot, K, nq, M, c, G):
    """The distributed rod: node Jacobians ``J_k = -L Q (cos, sin) Phi`` (eq. 10 integrand)."""
    fc = np.empty((K, nq))
    fs = np.empty((K, nq))
    for k in range(K):
        for i in range(nq):
            fc[k, i] = co[k] * PhiT[i, k]
            fs[k, i] = si[k] * PhiT[i, k]
    Jx = np.empty(nq)
    Jy = np.empty(nq)
    for k in range(K):
        for i in range(nq):
            Jx[i] = 0.0
            Jy[i] = 0.0
        ax = 0.0
        ay = 0.0
        for l in range(K):
            qkl = Q[k, l]
            if qkl != 0.0:
                for i in range(nq):
                    Jx[i] += qkl * fc[l, i]
                    Jy[i] += qkl * fs[l, i]
                o2 = om[l] * om[l]
                ax += qkl * si[l] * o2
                ay += qkl * co[l] * o2
        hx = L * ax  # Jdot_k qd = L [int_0^{s_k} sin om^2, -int_0^{s_k} cos om^2]
        hy = -L * ay
        wk = mu_r * w[k]
        for i in range(nq):
            jxi = -L * Jx[i]
            jyi = -L * Jy[i]
            for j in range(i, nq):
                M[i, j] += wk * (jxi * (-L * Jx[j]) + jyi * (-L * Jy[j]))
            c[i] += wk * (jxi * hx + jyi * hy)
    for i in range(nq):
        for j in range(i, nq):
            M[i, j] += mu_r * rot * rod_rot[i, j]
    cphi, sphi = math.cos(phi), math.sin(phi)
    for k in range(K):
        sk = (si[k] * cphi + co[k] * sphi) * mu_r * wr[k]  # sin(alpha + phi)
        for i in range(nq):
            G[i] -= g * L * sk * PhiT[i, k]


@njit(cache=True)
def gravity_potential(q, dm, data):
    F, I, PhiT, w2, Q, ends, wr2, rod_rot, _ = data  # KernelData (hub_inertia: model_terms')
    L, g, phi, m, rho, reg = F[0], F[1], F[2], F[4], F[5], F[6]
    nq, P, N = I[0], I[1], I[2]
    K = P * N
    w = w2[0]
    wr = wr2[0]
    cphi, sphi = math.cos(phi), math.sin(phi)
    u = 0.0
    ac = 0.0
    as_ = 0.0
    rod = 0.0
    for pnl in range(P):
        for kk in range(N):
            k = pnl * N + kk
            a = 0.0
            for i in range(nq):
                a += PhiT[i, k] * q[i]
            ac += w[k] * math.cos(a)
            as_ += w[k] * math.sin(a)
            if rho > 0.0:
                rod += math.cos(a + phi) * wr[k]
        if reg > 0.0 or pnl == P - 1:
            mu = reg * L / P
            if pnl == P - 1:
                mu += m + dm
            u += L * mu * (cphi * ac - sphi * as_)
    if rho > 0.0:
        u += rho * L * L * rod
    return g * u


_BLOCK = 32  # states per block of the batch-major kernel


@njit(cache=True, fastmath=FASTMATH)  # not inlined: the serial and the threaded batch share one compile
def _block_forward(data, Qm, QDm, T, DM, A, K, D, out, fail, b0, nb):
    """Forward dynamics (eq. 9) of the states ``b0 .. b0 + nb`` with the batch index innermost,
    so that the node loops vectorise across states (lumped masses only: ``rho = 0``)."""
    F, I, PhiT, w2, Q, ends, wr2, rod_rot, _ = data  # KernelData (hub_inertia: model_terms')
    L, g, phi, Dth, m, rho, reg = F[0], F[1], F[2], F[3], F[4], F[5], F[6]
    nq, P, N = I[0], I[1], I[2]
    nu = A.shape[1]
    w = w2[0]
    rot = Dth * Dth / 12.0
    gx, gy = math.sin(phi), math.cos(phi)
    B = _BLOCK
    q = np.empty((nq, B))
    qd = np.empty((nq, B))
    for i in range(nq):
        for b in range(B):
            bb = b0 + min(b, nb - 1)
            q[i, b] = Qm[bb, i]
            qd[i, b] = QDm[bb, i]
    al = np.empty(B)
    om = np.empty(B)
    sn = np.empty(B)
    cs = np.empty(B)
    Ac = np.zeros((nq, B))
    As = np.zeros((nq, B))
    bc = np.zeros(B)
    bs = np.zeros(B)
    Mb = np.zeros((nq, nq, B))
    cb = np.zeros((nq, B))
    Gb = np.zeros((nq, B))
    mt = np.empty(B)
    for b in range(B):
        mt[b] = m + DM[b0 + min(b, nb - 1)]
    for pnl in range(P):
        for k in range(pnl * N, (pnl + 1) * N):
            for b in range(B):
                al[b] = PhiT[0, k] * q[0, b]
                om[b] = PhiT[0, k] * qd[0, b]
            for i in range(1, nq):
                pik = PhiT[i, k]
                for b in range(B):
                    al[b] += pik * q[i, b]
                    om[b] += pik * qd[i, b]
            big = False
            for b in range(B):
                big = big or abs(al[b]) > SINCOS_MAX
            if big:
                for b in range(B):
                    sn[b] = math.sin(al[b])
                    cs[b] = math.cos(al[b])
            else:
                for b in range(B):
                    sn[b], cs[b] = sincos(al[b])
            wk = w[k]
            for b in range(B):
                wc = wk * cs[b]
                ws = wk * sn[b]
                o2 = om[b] * om[b]
                bc[b] += wc * o2
                bs[b] += ws * o2
                cs[b] = wc
                sn[b] = ws
            for i in range(nq):
                pik = PhiT[i, k]
                for b in range(B):
                    Ac[i, b] += cs[b] * pik
                    As[i, b] += sn[b] * pik
        if reg > 0.0 or pnl == P - 1:
            e = pnl if reg > 0.0 else P - 1
            mu0 = reg * L / P
            for i in range(nq):
                ai = ends[e, i]
                for j in range(i, nq):
                    aij = rot * ai * ends[e, j]
                    for b in range(B):
                        mu = mu0 + (mt[b] if pnl == P - 1 else 0.0)
                        Mb[i, j, b] += mu * (L * L * (Ac[i, b] * Ac[j, b] + As[i, b] * As[j, b]) + aij)
                for b in range(B):
                    mu = mu0 + (mt[b] if pnl == P - 1 else 0.0)
                    # J = -L [Ac; As], Jdot qd = L [bs, -bc]
                    cb[i, b] += mu * L * L * (-Ac[i, b] * bs[b] + As[i, b] * bc[b])
                    Gb[i, b] -= g * mu * L * (Ac[i, b] * gx + As[i, b] * gy)
    # right-hand side and a Cholesky solve per state, the batch index innermost
    f = np.empty((nq, B))
    for i in range(nq):
        for b in range(B):
            f[i, b] = -cb[i, b] - Gb[i, b]
        for j in range(nu):
            aij = A[i, j]
            if aij != 0.0:
                for b in range(B):
                    f[i, b] += aij * T[b0 + min(b, nb - 1), j]
        for j in range(nq):
            kij = K[i, j]
            dij = D[i, j]
            for b in range(B):
                f[i, b] -= kij * q[j, b] + dij * qd[j, b]
    for i in range(nq):
        for j in range(i):
            for b in range(B):
                Mb[i, j, b] = Mb[j, i, b]
    Lc = np.zeros((nq, nq, B))
    ok = np.ones(B, dtype=np.bool_)
    for j in range(nq):
        for b in range(B):
            s = Mb[j, j, b]
            for k in range(j):
                s -= Lc[j, k, b] * Lc[j, k, b]
            ok[b] = ok[b] and s > 0.0
            Lc[j, j, b] = math.sqrt(s) if s > 0.0 else 1.0
        for i in range(j + 1, nq):
            for b in range(B):
                s = Mb[i, j, b]
                for k in range(j):
                    s -= Lc[i, k, b] * Lc[j, k, b]
                Lc[i, j, b] = s / Lc[j, j, b]
    for b in range(B):
        dmin = Lc[0, 0, b]
        dmax = Lc[0, 0, b]
        for j in range(1, nq):
            dmin = min(dmin, Lc[j, j, b])
            dmax = max(dmax, Lc[j, j, b])
        ok[b] = ok[b] and (dmin / dmax) ** 2 > SINGULAR_RCOND
    for i in range(nq):
        for b in range(B):
            s = f[i, b]
            for k in range(i):
                s -= Lc[i, k, b] * f[k, b]
            f[i, b] = s / Lc[i, i, b]
    for i in range(nq - 1, -1, -1):
        for b in range(B):
            s = f[i, b]
            for k in range(i + 1, nq):
                s -= Lc[k, i, b] * f[k, b]
            f[i, b] = s / Lc[i, i, b]
    for b in range(nb):
        good = ok[b]
        for i in range(nq):
            out[b0 + b, i] = f[i, b]
            good = good and math.isfinite(f[i, b])
        if not good:
            fail[b0 + b] = 1


@njit(cache=True, nogil=True)
def forward_batch_blocks_serial(data, Qm, QDm, T, DM, A, K, D, out):
    """Compiled forward dynamics of a batch (``rho = 0`` models) in blocks of 32 states on one core;
    returns the first failing row or -1 (see :func:`rsip.fast.closed_loop.forward_batch`)."""
    n = Qm.shape[0]
    fail = np.zeros(n, dtype=np.int64)
    for b0 in range(0, n, _BLOCK):
        _block_forward(data, Qm, QDm, T, DM, A, K, D, out, fail, b0, min(_BLOCK, n - b0))
    for s in range(n):
        if fail[s]:
            return s
    return -1


def forward_batch_blocks(data, Qm, QDm, T, DM, A, K, D, out) -> int:
    """:func:`forward_batch_blocks_serial` over all cores: whole blocks of rows per thread
    (:func:`rsip.fast.run_rows_in_threads`); the same arguments and result."""
    from rsip.fast import run_rows_in_threads

    def rows(s0, s1):
        return forward_batch_blocks_serial(data, Qm[s0:s1], QDm[s0:s1], T[s0:s1], DM[s0:s1], A, K, D, out[s0:s1])

    return run_rows_in_threads(rows, Qm.shape[0], _BLOCK)
