"""Compiled kernel of the planar SP model (:class:`rsip.models.sp.StrainModel`, ``engine="se2"``).

A loop port of ``StrainModel._se2_terms``: the same formulas, evaluated for one state with plain
loops (no numpy temporaries). The numpy implementation stays the reference
(``tests/test_fast_sp.py``).

Magnus steps as polynomials
---------------------------
The planar engine stores the translational part of every Magnus step as a symmetric homogeneous
tensor ``T_j`` of degree ``r`` in ``x = [1, q]``. :func:`pack` expands it once into an ordinary
polynomial in ``q``, ``Omega_v,j(q) = sum_m c_{j,m} q^m`` over the monomials ``m`` whose coefficient
is non-zero for some step (``theta_r`` never enters the strain, so its monomials drop out), and
differentiates it symbolically:

* target 0: the value ``Omega_v``;
* target 1: ``qd^T H qd`` (``H`` the Hessian in ``q``), one entry per monomial of ``H_il`` with the
  factor ``qd_i qd_l`` (and 2 for ``i != l``) applied at run time;
* target ``2 + i``: the gradient ``d Omega_v / d q_i``.

Each *entry* is (target, monomial, coefficient row over the ``S`` steps); the kernel computes the
monomials of ``q`` once (``mono[k] = mono[parent[k]] * q[var[k]]``) and accumulates
``acc[target, :] += coef[entry, :] * mono`` with the inner loop over the steps (contiguous,
vectorised). ``d Omega_v / dt = grad . qd`` follows per step.

``phi(w) = (e^{iw} - 1) / (i w)`` and its two derivatives (see :func:`_phi_rows`): a Taylor series
of ``phi_3`` for ``|w| <= 1`` (truncation < 1e-17), the closed form (as :func:`rsip.lie.se2_phi`) beyond (rounding a
few 1e-16 at ``|w| = 1``). The section's direction ``u_j = exp(i a_j)`` follows the recurrence
``u_{j+1} = u_j e^{i w_j}`` (``a_{j+1} = a_j + w_j``), restarted from ``cos, sin`` every
``U_RESET`` steps. The per-step work is written in real arithmetic; phases without a recurrence are
separate loops over the steps (vectorisable), the prefix sums one fused loop.

Cost (default model, ``S = 160`` steps, 23 entries): ~9-10 us per ``terms`` call from Python on a
shared 2-core machine, against ~230 us for the numpy engine; agreement ~1e-15 relative.

Packed data (``pack``)
----------------------
``F = [g_x, g_y, params.m, mu0[0..Km-1]]``;
``I = [nq, S, r, Km, tip_pos, Nm, Ne, n_value_entries, ntarget]`` followed by the blocks
``mstep (S)`` (mass index whose node ends step ``j``, else -1), ``parent (Nm)``, ``var (Nm)``,
``target (Ne)``, ``monomial (Ne)``, ``hess_i (Ne)``, ``hess_l (Ne)`` (-1 where not a Hessian entry);
``A0 = Zw1^T (nq, S)`` (step angle Jacobian), ``A1 = A_steps^T (nq, S)`` (node angle Jacobian),
``A2, A3`` = real and imaginary coefficient rows ``(Ne, S)``, ``A4 = Irot0``, ``A5 = Irot_tip``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from rsip.fast import UnsupportedModel

__all__ = ["gravity_potential", "pack", "terms"]

HEADER = 9
PHI_SERIES_THRESHOLD = 1.0
PHI_TERMS = 10
U_RESET = 32  # steps between direct evaluations of the section angle's cos / sin


def _phi3_series() -> np.ndarray:
    """``phi_3(w) = sum_k (i w)^k / (k + 3)!`` as two series in ``z = w^2``:
    ``Re = sum (-1)^n z^n / (2n+3)!``, ``Im = w sum (-1)^n z^n / (2n+4)!`` (rows 0, 1; n < PHI_TERMS);
    truncation below 1e-17 for ``|w| <= 1``."""
    n = np.arange(PHI_TERMS)
    sign = (-1.0) ** n
    return np.stack([
        sign / np.array([math.factorial(2 * k + 3) for k in n], float),
        sign / np.array([math.factorial(2 * k + 4) for k in n], float),
    ])


_PHI3 = _phi3_series()


# --- packing -------------------------------------------------------------------------------------
def _expand_tensor(T3: np.ndarray, nq: int, r: int):
    """Symmetric tensor rows ``T3 (n1^r, S)`` (flattened C order over ``x = [1, q]``) ->
    exponent vectors ``E (nu, nq)`` and polynomial coefficients ``C (nu, S)`` (non-zero rows)."""
    n1 = nq + 1
    idx = np.indices((n1,) * r).reshape(r, -1)
    E = np.stack([(idx == v + 1).sum(axis=0) for v in range(nq)], axis=1)
    Eu, inv = np.unique(E, axis=0, return_inverse=True)
    inv = np.asarray(inv).reshape(-1)
    C = np.zeros((Eu.shape[0], T3.shape[1]), complex)
    np.add.at(C, inv, T3)
    keep = np.any(C != 0.0, axis=1)
    return Eu[keep], C[keep]


def pack(model) -> tuple:
    """The constants of the planar StrainModel ``model`` as the kernel tuple (see the module notes).

    Raises :class:`~rsip.fast.UnsupportedModel` for anything but the planar (``se2``) engine."""
    from rsip.models.sp import StrainModel

    if not isinstance(model, StrainModel):
        raise UnsupportedModel(f"rsip.fast.sp packs a StrainModel, got {type(model).__name__}")
    if model.engine != "se2":
        raise UnsupportedModel(
            f"rsip.fast.sp covers the planar engine only (engine='se2'); this model uses "
            f"engine={model.engine!r} (modes {tuple(model.modes)}, gravity {tuple(model.gravity_direction)})"
        )
    if model.coriolis != "christoffel":
        raise UnsupportedModel(f"rsip.fast.sp covers coriolis='christoffel' only, got {model.coriolis!r}")
    nq, S, r = int(model.nq), int(model._h.size), int(model._r)
    if r < 1 or r > 6:
        raise UnsupportedModel(f"rsip.fast.sp: Magnus tensor degree r = {r} outside 1..6")
    mk = np.asarray(model._mk, dtype=np.int64)
    if mk.size == 0 or mk.min() < 1:
        raise UnsupportedModel("rsip.fast.sp: a mass at the base node (index 0) is not covered")
    W3 = np.asarray(model._W3)
    T3 = W3[:, 0::2] + 1j * W3[:, 1::2]  # (n1^r, S)
    E, C = _expand_tensor(T3, nq, r)

    monos: dict[tuple, None] = {}

    def need(e):
        e = e0 = tuple(int(v) for v in e)
        while e not in monos:
            monos[e] = None
            nz = [i for i, v in enumerate(e) if v > 0]
            if not nz:
                break
            e = tuple(v - (i == nz[-1]) for i, v in enumerate(e))
        return e0

    need((0,) * nq)
    entries = []  # (target, exponent, i, l, coefficient row)
    for e, c in zip(E, C):
        entries.append((0, need(e), -1, -1, c))
    for e, c in zip(E, C):
        for i in range(nq):
            for l in range(i, nq):
                d = e.copy()
                d[i] -= 1
                d[l] -= 1
                if d[i] < 0 or d[l] < 0:
                    continue
                f = e[i] * (e[i] - 1) if i == l else 2 * e[i] * e[l]
                entries.append((1, need(d), i, l, f * c))
    for e, c in zip(E, C):
        for i in range(nq):
            if e[i] > 0:
                d = e.copy()
                d[i] -= 1
                entries.append((2 + i, need(d), -1, -1, e[i] * c))
    order = sorted(monos, key=lambda e: (sum(e), e))
    mid = {e: k for k, e in enumerate(order)}
    Nm = len(order)
    parent = np.zeros(Nm, np.int64)
    var = np.zeros(Nm, np.int64)
    for k, e in enumerate(order[1:], start=1):
        v = max(i for i, x in enumerate(e) if x > 0)
        p = tuple(x - (i == v) for i, x in enumerate(e))
        parent[k], var[k] = mid[p], v
    entries.sort(key=lambda t: (t[0], mid[t[1]], t[2], t[3]))
    Ne = len(entries)
    nval = sum(1 for t in entries if t[0] == 0)
    et = np.array([t[0] for t in entries], np.int64)
    em = np.array([mid[t[1]] for t in entries], np.int64)
    ei = np.array([t[2] for t in entries], np.int64)
    el = np.array([t[3] for t in entries], np.int64)
    coef = np.array([t[4] for t in entries]).reshape(Ne, S)
    Km = mk.size
    mstep = -np.ones(S, np.int64)
    mstep[mk - 1] = np.arange(Km)
    tip = int(model._tip_pos)
    header = [nq, S, r, Km, tip, Nm, Ne, nval, 2 + nq]
    I = np.concatenate([np.array(header, np.int64), mstep, parent, var, et, em, ei, el])
    g = np.asarray(model._gvec, dtype=float)
    F = np.concatenate([[g[0], g[1], float(model.params.m)], np.asarray(model._mu0, dtype=float)])

    def c2(a):
        return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(np.shape(a)[0], -1))

    return (
        np.ascontiguousarray(F, dtype=np.float64),
        np.ascontiguousarray(I, dtype=np.int64),
        c2(np.asarray(model._Zw1).T),
        c2(np.asarray(model._A_steps).T),
        c2(coef.real),
        c2(coef.imag),
        c2(model._Irot0),
        c2(model._Irot_tip),
    )


# --- kernels -------------------------------------------------------------------------------------
@numba.njit(cache=True)
def _phi_closed(w):
    """``phi(w), phi'(w), phi''(w)`` and ``e^{iw}`` by the closed forms (``|w|`` not small)."""
    e = complex(math.cos(w), math.sin(w))
    p0 = (e - 1.0) / complex(0.0, w)
    p1 = (e - p0) / w
    p2 = (1j * e - 2.0 * p1) / w
    return p0, p1, p2, e


@numba.njit(cache=True)
def _phi_rows(w, P):
    """``phi, phi', phi''`` and ``e^{iw}`` of every step angle ``w (S,)`` into the rows of ``P``
    (re, im of each: rows 0..7), accurate to ~1e-16 including ``w = 0``.

    ``|w| <= PHI_SERIES_THRESHOLD``: ``phi_3 = sum (i w)^k / (k + 3)!`` by its series (a loop over
    the steps that vectorises), then ``phi_n = 1/n! + i w phi_{n+1}`` and
    ``phi_n' = i (phi_n - n phi_{n+1})`` rearranged so that nothing cancels at ``w -> 0``:
    ``phi = phi_1``, ``phi' = i/2 - w (phi_2 - phi_3)``, ``phi'' = -(2 phi_3 + i w (phi_2 - 2 phi_3))``,
    ``e^{iw} = 1 + i w phi_1``. Larger ``|w|``: the closed forms of :func:`rsip.lie.se2_phi`."""
    S = w.shape[0]
    C = _PHI3
    n = C.shape[1]
    p0r, p0i, p1r, p1i, p2r, p2i, er, ei = P[0], P[1], P[2], P[3], P[4], P[5], P[6], P[7]
    big = False
    for j in range(S):
        x = w[j]
        z = x * x
        sr = C[0, n - 1]
        si = C[1, n - 1]
        for k in range(n - 2, -1, -1):
            sr = sr * z + C[0, k]
            si = si * z + C[1, k]
        si *= x
        # f3 = sr + i si; f2 = 1/2 + i x f3; f1 = 1 + i x f2
        f2r = 0.5 - x * si
        f2i = x * sr
        f1r = 1.0 - x * f2i
        f1i = x * f2r
        p0r[j] = f1r
        p0i[j] = f1i
        p1r[j] = -x * (f2r - sr)
        p1i[j] = 0.5 - x * (f2i - si)
        # -(2 f3 + i x (f2 - 2 f3))
        p2r[j] = -(2.0 * sr - x * (f2i - 2.0 * si))
        p2i[j] = -(2.0 * si + x * (f2r - 2.0 * sr))
        er[j] = 1.0 - x * f1i
        ei[j] = x * f1r
        big |= abs(x) > PHI_SERIES_THRESHOLD
    if big:
        for j in range(S):
            if abs(w[j]) > PHI_SERIES_THRESHOLD:
                a0, a1, a2, e = _phi_closed(w[j])
                p0r[j], p0i[j] = a0.real, a0.imag
                p1r[j], p1i[j] = a1.real, a1.imag
                p2r[j], p2i[j] = a2.real, a2.imag
                er[j], ei[j] = e.real, e.imag


@numba.njit(cache=True)
def _directions(q, As, er, ei, ur, ui):
    """``u_j = exp(i a_j)``, ``a_j = pi/2 + A_j q``, by ``u_{j+1} = u_j e^{i w_j}`` restarted from
    ``cos, sin`` every ``U_RESET`` steps."""
    nq, S = As.shape
    xr = 0.0
    xi = 0.0
    for j in range(S):
        if j % U_RESET == 0:
            a = 0.5 * math.pi
            for i in range(nq):
                a += As[i, j] * q[i]
            xr = math.cos(a)
            xi = math.sin(a)
        ur[j] = xr
        ui[j] = xi
        t = xr * er[j] - xi * ei[j]
        xi = xr * ei[j] + xi * er[j]
        xr = t


@numba.njit(cache=True)
def _poly(q, qd, I, Cr, Ci, Ar, Ai, n_entries):
    """Accumulate the first ``n_entries`` polynomial entries into the target rows ``Ar, Ai``."""
    S = I[1]
    Nm, Ne = I[5], I[6]
    o_par = HEADER + S
    o_et = o_par + 2 * Nm
    o_em = o_et + Ne
    o_ei = o_em + Ne
    o_el = o_ei + Ne
    mono = np.empty(Nm)
    mono[0] = 1.0
    for k in range(1, Nm):
        mono[k] = mono[I[o_par + k]] * q[I[o_par + Nm + k]]
    for e in range(n_entries):
        x = mono[I[o_em + e]]
        i = I[o_ei + e]
        if i >= 0:
            x *= qd[i] * qd[I[o_el + e]]
        t = I[o_et + e]
        for j in range(S):
            Ar[t, j] += Cr[e, j] * x
            Ai[t, j] += Ci[e, j] * x


@numba.njit(cache=True)
def terms(q, qd, dm, data, M, c, G):
    """Fill ``M (nq, nq)``, ``c = C(q, qd) qd (nq,)`` and ``G (nq,)`` for one state (the loops of
    ``StrainModel._se2_terms``: ``F_j = d(u_j dp_j)/dq``, ``Fdq_j = d^2(u_j dp_j)/dt^2`` at
    ``qdd = 0``; ``J_k``, ``dJ_k/dt qd`` their prefix sums at the mass nodes)."""
    F, I, Zw, As, Cr, Ci, Ir0, Irt = data
    nq, S, tip, Ne, nt = I[0], I[1], I[4], I[6], I[8]
    Ar = np.zeros((nt, S))
    Ai = np.zeros((nt, S))
    _poly(q, qd, I, Cr, Ci, Ar, Ai, Ne)
    R = np.zeros((15, S))  # per-step scratch rows
    w, wd, ad = R[0], R[1], R[2]
    for i in range(nq):
        qi = q[i]
        qdi = qd[i]
        zr = Zw[i]
        ar = As[i]
        for j in range(S):
            w[j] += zr[j] * qi
            wd[j] += zr[j] * qdi
            ad[j] += ar[j] * qdi
    o_ms = HEADER
    P = R[3:11]
    _phi_rows(w, P)
    p0r, p0i, p1r, p1i, p2r, p2i = P[0], P[1], P[2], P[3], P[4], P[5]
    ur, ui = R[11], R[12]
    _directions(q, As, P[6], P[7], ur, ui)
    zdr, zdi = R[13], R[14]  # d Omega_v / dt = grad . qd
    for i in range(nq):
        qdi = qd[i]
        gr = Ar[2 + i]
        gi = Ai[2 + i]
        for j in range(S):
            zdr[j] += qdi * gr[j]
            zdi[j] += qdi * gi[j]
    zvr, zvi, hhr, hhi = Ar[0], Ai[0], Ar[1], Ai[1]
    for i in range(nq):
        c[i] = 0.0
        G[i] = 0.0
        for l in range(nq):
            M[i, l] = 0.0
    Jr = np.zeros(nq)
    Ji = np.zeros(nq)
    jdr = 0.0
    jdi = 0.0
    gx, gy = F[0], F[1]
    mtip = F[2] + dm
    for j in range(S):  # complex arithmetic written out in (re, im)
        xr, xi = ur[j], ui[j]  # u
        vr, vi = zvr[j], zvi[j]  # Omega_v
        ar0, ai0 = p0r[j], p0i[j]
        ar1, ai1 = p1r[j], p1i[j]
        dpr = vr * ar0 - vi * ai0
        dpi = vr * ai0 + vi * ar0
        car = -(xr * dpi + xi * dpr)  # i u dp
        cai = xr * dpr - xi * dpi
        cbr = xr * ar0 - xi * ai0  # u phi
        cbi = xr * ai0 + xi * ar0
        tr = vr * ar1 - vi * ai1  # zv phi'
        ti = vr * ai1 + vi * ar1
        ccr = xr * tr - xi * ti
        cci = xr * ti + xi * tr
        wdj = wd[j]
        adj = ad[j]
        zr_ = zdr[j]
        zi_ = zdi[j]
        # dpd = phi zvd + zv phi' wd;  ddq = phi zvhh + (2 phi' zvd + zv phi'' wd) wd
        dr = ar0 * zr_ - ai0 * zi_ + tr * wdj
        di = ar0 * zi_ + ai0 * zr_ + ti * wdj
        sr = 2.0 * (ar1 * zr_ - ai1 * zi_) + (vr * p2r[j] - vi * p2i[j]) * wdj
        si = 2.0 * (ar1 * zi_ + ai1 * zr_) + (vr * p2i[j] + vi * p2r[j]) * wdj
        hr = ar0 * hhr[j] - ai0 * hhi[j] + sr * wdj
        hi = ar0 * hhi[j] + ai0 * hhr[j] + si * wdj
        # d^2 (u dp) / dt^2 at qdd = 0: u (2 i ad dpd - ad^2 dp + ddq)
        a2 = adj * adj
        br = -2.0 * adj * di - a2 * dpr + hr
        bi = 2.0 * adj * dr - a2 * dpi + hi
        jdr += xr * br - xi * bi
        jdi += xr * bi + xi * br
        for i in range(nq):  # F_j = i u dp A_j + u phi grad Omega_v + u Omega_v phi' Zw_j
            a_ = As[i, j]
            z_ = Zw[i, j]
            gr = Ar[2 + i, j]
            gi = Ai[2 + i, j]
            Jr[i] += car * a_ + cbr * gr - cbi * gi + ccr * z_
            Ji[i] += cai * a_ + cbr * gi + cbi * gr + cci * z_
        k = I[o_ms + j]
        if k >= 0:
            mu = F[3 + k]
            if k == tip:
                mu += mtip
            for i in range(nq):
                jr = Jr[i]
                ji = Ji[i]
                for l in range(i + 1):
                    M[i, l] += mu * (jr * Jr[l] + ji * Ji[l])
                c[i] += mu * (jdr * jr + jdi * ji)
                G[i] -= mu * (gx * jr + gy * ji)
    for i in range(nq):
        for l in range(i + 1):
            v = M[i, l] + Ir0[i, l] + mtip * Irt[i, l]
            M[i, l] = v
            M[l, i] = v


@numba.njit(cache=True)
def gravity_potential(q, dm, data):
    """``U_g(q) = -sum_k mu_k g . p_k`` [J] for one state (``p_k = sum_{j < k} u_j Omega_v,j phi_j``)."""
    F, I, Zw, As, Cr, Ci = data[0], data[1], data[2], data[3], data[4], data[5]
    nq, S, tip, nval = I[0], I[1], I[4], I[7]
    Ar = np.zeros((1, S))
    Ai = np.zeros((1, S))
    _poly(q, q, I, Cr, Ci, Ar, Ai, nval)
    R = np.zeros((11, S))
    w = R[0]
    for i in range(nq):
        qi = q[i]
        zr = Zw[i]
        for j in range(S):
            w[j] += zr[j] * qi
    P = R[1:9]
    _phi_rows(w, P)
    ur, ui = R[9], R[10]
    _directions(q, As, P[6], P[7], ur, ui)
    p0r, p0i = P[0], P[1]
    gx, gy = F[0], F[1]
    xr = 0.0
    xi = 0.0
    U = 0.0
    for j in range(S):
        dpr = Ar[0, j] * p0r[j] - Ai[0, j] * p0i[j]
        dpi = Ar[0, j] * p0i[j] + Ai[0, j] * p0r[j]
        xr += ur[j] * dpr - ui[j] * dpi
        xi += ur[j] * dpi + ui[j] * dpr
        k = I[HEADER + j]
        if k >= 0:
            mu = F[3 + k]
            if k == tip:
                mu += F[2] + dm
            U -= mu * (gx * xr + gy * xi)
    return U
