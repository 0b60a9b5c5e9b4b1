"""Compiled kernel of the planar SP model (:class:`rsip.models.sp.StrainModel`, ``formulation="se2"``).

A loop port of ``StrainModel._se2_terms``: the same formulas, evaluated for one state with plain
loops (no numpy temporaries). The numpy implementation stays the reference
(``tests/test_fast_sp.py``).

Magnus steps as polynomials
---------------------------
The planar formulation stores the translational part of every Magnus step as a symmetric homogeneous
tensor ``T_j`` of degree ``r`` in ``x = [1, q]``. :func:`pack` expands it once into an ordinary
polynomial in ``q``, ``Omega_v,j(q) = sum_m c_{j,m} q^m`` over the monomials ``m`` whose coefficient
is non-zero for some step (``theta_r`` never enters the strain, so its monomials drop out), and
differentiates it symbolically:

* target 0: the value ``Omega_v``;
* target 1: ``qd^T H qd`` (``H`` the Hessian in ``q``), one entry per monomial of ``H_il`` with the
  factor ``qd_i qd_l`` (and 2 for ``i != l``) applied at run time;
* target ``2 + i``: the gradient ``d Omega_v / d q_i``.

Each complex entry is split into real *rows* (real part into the target's real row, imaginary
part into its imaginary row), dropping rows that are zero at every step (in bending-only models
each coefficient is real or imaginary, which halves the rows). Each row is (output row, monomial,
coefficient row over the ``S`` steps); the kernel computes the monomials of ``q`` once
(``mono[k] = mono[parent[k]] * q[var[k]]``) and accumulates ``out[row, :] += coef[e, :] * x_e``,
two entries per pass, with the inner loop over the steps (contiguous, vectorised).
``d Omega_v / dt = grad . qd`` follows per step.

Per-step phase
--------------
``phi(w) = (e^{iw} - 1) / (i w)`` and its two derivatives (see :func:`_phi_series`): a Taylor
series of ``phi_3`` for ``|w| <= 1`` (truncation < 1e-17), the closed form (as
:func:`rsip.lie.se2_phi`) beyond (rounding a few 1e-16 at ``|w| = 1``). The section's direction
``u_j = exp(i a_j)`` comes from :func:`rsip.fast.mathx.sincos` at every step (no recurrence, so
the steps are independent); libm beyond :data:`~rsip.fast.mathx.SINCOS_MAX`. All per-step work is
one element-wise loop (LLVM vectorises it; the rare closed-form / libm steps are redone after it).

Scratch rows are indexed in one 2-D block allocated once per call (no row views: views cost a
reference count each). LLVM's loop vectoriser does not vectorise floating-point reductions
without ``reassoc`` (not in :data:`~rsip.fast.mathx.FASTMATH`) and numba runs no SLP vectoriser,
so the mass sums use ``LANES`` explicit partial sums (an element-wise inner loop of run-time
length) and the prefix sums at the mass nodes run eight independent chains per pass.

``M = sum_k mu_k Re(J_k^H J_k)``, ``c = sum_k mu_k Re(J_k^H Jdq_k)``, ``G = -sum_k mu_k Re(conj(g) J_k)``
(``J_k``, ``Jdq_k`` the prefix sums at the mass nodes); the potential needs no prefix sums:
``U = -Re(conj(g) sum_j Mu_j u_j dp_j)`` with ``Mu_j`` the mass beyond step ``j``.

Cost (default ``StrainModel(PAPER)``, ``S = 160`` steps, 23 rows; inside numba on a shared 2-core
machine, minimum of repeated runs): ~4.4 us per ``terms`` (rho = 0.3: ~5.6 us; the previous loop
port: ~9.5 / ~11 us), ~1.4 us per ``gravity_potential``; agreement ~1e-15 relative with numpy.

Packed data (``pack``)
----------------------
``F = [g_x, g_y, params.m, mu0[0..Km-1], Mu[0..S-1]]`` (``Mu_j``: ``mu0`` at nodes beyond step ``j``);
``I = [nq, S, r, Km, tip_pos, Nm, Ne, n_value_rows, ntarget, LANES]`` followed by the blocks
``ends (Km)`` (mass node indices = exclusive step ends), ``parent (Nm)``, ``var (Nm)``,
``row_start (2 ntarget + 1)`` (rows of output row ``2 t`` (real) / ``2 t + 1`` (imaginary) of
target ``t``), ``monomial (Ne)``, ``hess_i (Ne)``, ``hess_l (Ne)`` (-1 where not a Hessian entry);
``A0 = Zw1^T (nq, S)`` (step angle Jacobian), ``A1 = A_steps^T (nq, S)`` (node angle Jacobian),
``A2`` = coefficient rows ``(Ne, S)``, ``A3`` unused, ``A4 = Irot0``, ``A5 = Irot_tip``; the hub
inertia in ``hub_inertia`` (:class:`rsip.fast.layout.KernelData`), which this kernel does not read:
:func:`rsip.fast.closed_loop.model_terms` adds it to ``M[0, 0]``.

Numba caches callers with the callee compiled in and does not track this module: after changing
it, clear the caches of :mod:`rsip.fast.closed_loop` / :mod:`rsip.fast.radau` (``__pycache__``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rsip.errors import UnsupportedModel
from rsip.fast.mathx import FASTMATH, SINCOS_MAX, sincos

__all__ = ["gravity_potential", "pack", "terms"]

HEADER = 10
LANES = 16  # partial sums per reduction (a run-time value in I, so that LLVM vectorises rather than unrolls)
PHI_SERIES_THRESHOLD = 1.0
PHI_TERMS = 10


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


# --- packing: beside the model (rsip.models.sp_kernel) -------------------------------------------
def pack(model) -> tuple:
    """``data`` of ``model.compiled_form()`` for a planar SP model (kind 1); UnsupportedModel otherwise."""
    form = getattr(model, "compiled_form", None)
    if form is None:
        raise UnsupportedModel(f"rsip.fast.sp packs a StrainModel, got {type(model).__name__}")
    kind, data = form()
    if kind != 1:
        raise UnsupportedModel(f"rsip.fast.sp packs a StrainModel, got {type(model).__name__}")
    return data


# --- kernels -------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _phi_series(x):
    """``phi, phi', phi''`` of one step angle ``|x| <= PHI_SERIES_THRESHOLD`` (re, im of each) from the
    series of ``phi_3``: ``phi_n = 1/n! + i x phi_{n+1}``, rearranged so that nothing cancels at
    ``x -> 0``: ``phi = phi_1``, ``phi' = i/2 - x (phi_2 - phi_3)``,
    ``phi'' = -(2 phi_3 + i x (phi_2 - 2 phi_3))``."""
    C = _PHI3
    n = C.shape[1]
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
    return (f1r, f1i, -x * (f2r - sr), 0.5 - x * (f2i - si),
            -(2.0 * sr - x * (f2i - 2.0 * si)), -(2.0 * si + x * (f2r - 2.0 * sr)))


@njit(cache=True)
def _phi_closed(w):
    """``phi(w), phi'(w), phi''(w)`` and ``e^{iw}`` by the closed forms (``|w|`` not small)."""
    e = complex(math.cos(w), math.sin(w))
    p0 = (e - 1.0) / complex(0.0, w)
    p1 = (e - p0) / w
    p2 = (1j * e - 2.0 * p1) / w
    return p0, p1, p2, e


@njit(cache=True)
def _phi_any(x):
    """:func:`_phi_series` inside its range, the closed forms beyond (re, im of ``phi, phi', phi''``)."""
    if abs(x) <= PHI_SERIES_THRESHOLD:
        return _phi_series(x)
    p0, p1, p2, _ = _phi_closed(x)
    return p0.real, p0.imag, p1.real, p1.imag, p2.real, p2.imag


@njit(cache=True)
def _phi_rows(w, P):
    """``phi, phi', phi''`` and ``e^{iw}`` of every step angle ``w (S,)`` into the rows of ``P``
    (re, im of each: rows 0..7), accurate to ~1e-16 including ``w = 0``: :func:`_phi_series` for
    ``|w| <= PHI_SERIES_THRESHOLD`` (``e^{iw} = 1 + i w phi``), the closed forms of
    :func:`rsip.lie.se2_phi` beyond."""
    for j in range(w.shape[0]):
        x = w[j]
        if abs(x) <= PHI_SERIES_THRESHOLD:
            a, b, c, d, e, f = _phi_series(x)
            P[0, j], P[1, j], P[2, j], P[3, j], P[4, j], P[5, j] = a, b, c, d, e, f
            P[6, j] = 1.0 - x * b
            P[7, j] = x * a
        else:
            a0, a1, a2, e = _phi_closed(x)
            P[0, j], P[1, j] = a0.real, a0.imag
            P[2, j], P[3, j] = a1.real, a1.imag
            P[4, j], P[5, j] = a2.real, a2.imag
            P[6, j], P[7, j] = e.real, e.imag


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _poly(q, qd, I, Cr, R, nt, rx):
    """Targets ``0..nt-1`` of the Magnus polynomials into their rows of ``R`` (``0, 1``: Omega_v;
    ``2, 3``: ``qd^T H qd``; ``4 + i``, ``4 + nq + i``: ``d Omega_v / d q_i``; real, imaginary
    part): ``out = sum_e coef[e] x_e`` over the row's entries, two entries per pass over the steps.
    Row ``rx`` of ``R`` holds the monomials and entry weights (``Nm + Ne``). Rows are indexed in
    place (no views, so no reference counting in the loops)."""
    nq, S, Nm, Ne = I[0], I[1], I[5], I[6]
    o_par = HEADER + I[3]
    o_ts = o_par + 2 * Nm
    o_em = o_ts + 2 * I[8] + 1
    R[rx, 0] = 1.0
    for k in range(1, Nm):
        R[rx, k] = R[rx, I[o_par + k]] * q[I[o_par + Nm + k]]
    for e in range(I[o_ts + 2 * nt]):
        v = R[rx, I[o_em + e]]
        i = I[o_em + Ne + e]
        if i >= 0:
            v *= qd[i] * qd[I[o_em + 2 * Ne + e]]
        R[rx, Nm + e] = v
    for t2 in range(2 * nt):
        t = t2 >> 1
        if t < 2:
            rr = t2
        else:
            rr = 4 + (t - 2) + (nq if t2 & 1 else 0)
        e = I[o_ts + t2]
        e1 = I[o_ts + t2 + 1]
        n = e1 - e
        if n == 0:
            for j in range(S):
                R[rr, j] = 0.0
            continue
        if n % 2 == 1:
            xa = R[rx, Nm + e]
            for j in range(S):
                R[rr, j] = Cr[e, j] * xa
            e += 1
        else:
            xa, xb = R[rx, Nm + e], R[rx, Nm + e + 1]
            for j in range(S):
                R[rr, j] = Cr[e, j] * xa + Cr[e + 1, j] * xb
            e += 2
        while e < e1:
            xa, xb = R[rx, Nm + e], R[rx, Nm + e + 1]
            for j in range(S):
                R[rr, j] += Cr[e, j] * xa + Cr[e + 1, j] * xb
            e += 2


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _angles(q, qd, Zw, As, R, o, rates):
    """Rows ``o``, ``o + 1``: step angles ``w = Zw q``, section angles ``a = pi/2 + A q``; with
    ``rates`` also rows ``o + 2``, ``o + 3``: their rates ``wd``, ``ad`` (one pass per coordinate)."""
    nq, S = Zw.shape
    q0 = q[0]
    if rates:
        qd0 = qd[0]
        for j in range(S):
            R[o, j] = Zw[0, j] * q0
            R[o + 1, j] = As[0, j] * q0 + 0.5 * math.pi
            R[o + 2, j] = Zw[0, j] * qd0
            R[o + 3, j] = As[0, j] * qd0
        for i in range(1, nq):
            qi = q[i]
            qdi = qd[i]
            for j in range(S):
                R[o, j] += Zw[i, j] * qi
                R[o + 1, j] += As[i, j] * qi
                R[o + 2, j] += Zw[i, j] * qdi
                R[o + 3, j] += As[i, j] * qdi
    else:
        for j in range(S):
            R[o, j] = Zw[0, j] * q0
            R[o + 1, j] = As[0, j] * q0 + 0.5 * math.pi
        for i in range(1, nq):
            qi = q[i]
            for j in range(S):
                R[o, j] += Zw[i, j] * qi
                R[o + 1, j] += As[i, j] * qi


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _step(xr, xi, vr, vi, ar0, ai0, ar1, ai1, a2r, a2i, wdj, adj, zr_, zi_, hr_, hi_):
    """Per-step coefficients of ``F_j = ca A_j + cb grad Omega_v + cc Zw_j`` (``ca = i u dp``,
    ``cb = u phi``, ``cc = u Omega_v phi'``) and ``b = d^2 (u dp) / dt^2`` at ``qdd = 0``
    (complex arithmetic written out in (re, im))."""
    dpr = vr * ar0 - vi * ai0  # dp = Omega_v phi
    dpi = vr * ai0 + vi * ar0
    car = -(xr * dpi + xi * dpr)
    cai = xr * dpr - xi * dpi
    cbr = xr * ar0 - xi * ai0
    cbi = xr * ai0 + xi * ar0
    tr = vr * ar1 - vi * ai1  # Omega_v phi'
    ti = vr * ai1 + vi * ar1
    ccr = xr * tr - xi * ti
    cci = xr * ti + xi * tr
    # dpd = phi zvd + zv phi' wd;  ddq = phi zvhh + (2 phi' zvd + zv phi'' wd) wd
    dr = ar0 * zr_ - ai0 * zi_ + tr * wdj
    di = ar0 * zi_ + ai0 * zr_ + ti * wdj
    sr = 2.0 * (ar1 * zr_ - ai1 * zi_) + (vr * a2r - vi * a2i) * wdj
    si = 2.0 * (ar1 * zi_ + ai1 * zr_) + (vr * a2i + vi * a2r) * wdj
    hr = ar0 * hr_ - ai0 * hi_ + sr * wdj
    hi = ar0 * hi_ + ai0 * hr_ + si * wdj
    # u (2 i ad dpd - ad^2 dp + ddq)
    a2 = adj * adj
    br = -2.0 * adj * di - a2 * dpr + hr
    bi = 2.0 * adj * dr - a2 * dpi + hi
    return car, cai, cbr, cbi, ccr, cci, xr * br - xi * bi, xr * bi + xi * br


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _wdot(Y, m, a, b, c, d, n, ra, V):
    """``sum_k Y[m,k] (Y[a,k] Y[b,k] + Y[c,k] Y[d,k])``, ``k < n``: ``V`` partial sums in row
    ``ra`` of ``Y`` (an element-wise inner loop, which LLVM vectorises), then their sum."""
    for v in range(V):
        Y[ra, v] = 0.0
    nb = n // V
    for bk in range(nb):
        k0 = bk * V
        for v in range(V):
            k = k0 + v
            Y[ra, v] += Y[m, k] * (Y[a, k] * Y[b, k] + Y[c, k] * Y[d, k])
    s = 0.0
    for v in range(V):
        s += Y[ra, v]
    for k in range(nb * V, n):
        s += Y[m, k] * (Y[a, k] * Y[b, k] + Y[c, k] * Y[d, k])
    return s


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _wdiag(Y, m, a, b, cr, ci, ga, gb, n, ra, V):
    """One pass for the three sums of coordinate ``i`` (rows ``a, b`` = Re, Im J_i):
    ``sum mu (J_r^2 + J_i^2)``, ``sum mu (J_r Jd_r + J_i Jd_i)`` (rows ``cr, ci``) and
    ``sum mu (ga J_r + gb J_i)``, with ``V`` partial sums each in rows ``ra .. ra + 2``."""
    for v in range(V):
        Y[ra, v] = 0.0
        Y[ra + 1, v] = 0.0
        Y[ra + 2, v] = 0.0
    nb = n // V
    for bk in range(nb):
        k0 = bk * V
        for v in range(V):
            k = k0 + v
            xr = Y[m, k] * Y[a, k]
            xi = Y[m, k] * Y[b, k]
            Y[ra, v] += xr * Y[a, k] + xi * Y[b, k]
            Y[ra + 1, v] += xr * Y[cr, k] + xi * Y[ci, k]
            Y[ra + 2, v] += ga * xr + gb * xi
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for v in range(V):
        s0 += Y[ra, v]
        s1 += Y[ra + 1, v]
        s2 += Y[ra + 2, v]
    for k in range(nb * V, n):
        xr = Y[m, k] * Y[a, k]
        xi = Y[m, k] * Y[b, k]
        s0 += xr * Y[a, k] + xi * Y[b, k]
        s1 += xr * Y[cr, k] + xi * Y[ci, k]
        s2 += ga * xr + gb * xi
    return s0, s1, s2


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _wlin(Y, m, a, b, ga, gb, n, ra, V):
    """``sum_k Y[m,k] (ga Y[a,k] + gb Y[b,k])``, ``k < n``, as :func:`_wdot`."""
    for v in range(V):
        Y[ra, v] = 0.0
    nb = n // V
    for bk in range(nb):
        k0 = bk * V
        for v in range(V):
            k = k0 + v
            Y[ra, v] += Y[m, k] * (ga * Y[a, k] + gb * Y[b, k])
    s = 0.0
    for v in range(V):
        s += Y[ra, v]
    for k in range(nb * V, n):
        s += Y[m, k] * (ga * Y[a, k] + gb * Y[b, k])
    return s


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _prefix(R, r0, nr, Y, y0, I, o_ends, Km):
    """Prefix sums of rows ``r0 .. r0+nr-1`` of ``R`` taken at the step ends ``I[o_ends + k]``
    into the columns ``k`` of rows ``y0 .. y0+nr-1`` of ``Y``: eight, then four, then single rows
    per pass (independent dependency chains)."""
    r = 0
    while r + 8 <= nr:
        a = r0 + r
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        s4 = 0.0
        s5 = 0.0
        s6 = 0.0
        s7 = 0.0
        j = 0
        for k in range(Km):
            e = I[o_ends + k]
            while j < e:
                s0 += R[a, j]
                s1 += R[a + 1, j]
                s2 += R[a + 2, j]
                s3 += R[a + 3, j]
                s4 += R[a + 4, j]
                s5 += R[a + 5, j]
                s6 += R[a + 6, j]
                s7 += R[a + 7, j]
                j += 1
            y = y0 + r
            Y[y, k] = s0
            Y[y + 1, k] = s1
            Y[y + 2, k] = s2
            Y[y + 3, k] = s3
            Y[y + 4, k] = s4
            Y[y + 5, k] = s5
            Y[y + 6, k] = s6
            Y[y + 7, k] = s7
        r += 8
    while r + 4 <= nr:
        a = r0 + r
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        j = 0
        for k in range(Km):
            e = I[o_ends + k]
            while j < e:
                s0 += R[a, j]
                s1 += R[a + 1, j]
                s2 += R[a + 2, j]
                s3 += R[a + 3, j]
                j += 1
            y = y0 + r
            Y[y, k] = s0
            Y[y + 1, k] = s1
            Y[y + 2, k] = s2
            Y[y + 3, k] = s3
        r += 4
    while r < nr:
        a = r0 + r
        s0 = 0.0
        j = 0
        for k in range(Km):
            e = I[o_ends + k]
            while j < e:
                s0 += R[a, j]
                j += 1
            Y[y0 + r, k] = s0
        r += 1


@njit(cache=True, fastmath=FASTMATH)
def terms(q, qd, dm, data, M, c, G):
    """Fill ``M (nq, nq)``, ``c = C(q, qd) qd (nq,)`` and ``G (nq,)`` for one state (the formulas
    of ``StrainModel._se2_terms``: ``F_j = d(u_j dp_j)/dq``, ``Fdq_j = d^2(u_j dp_j)/dt^2`` at
    ``qdd = 0``; ``J_k``, ``dJ_k/dt qd`` their prefix sums at the mass nodes)."""
    F, I, Zw, As, Cr, _, Ir0, Irt, _ = data  # KernelData (hub_inertia: model_terms')
    nq, S, Km, tip, Nm, Ne, nt = I[0], I[1], I[3], I[4], I[5], I[6], I[8]
    nr = 2 * nq + 2  # prefix rows: Re F_i, Im F_i, Re b, Im b
    NR = 10 + nr  # rows 0..3, the prefix rows, w, a, wd, ad, zd (2) overwritten by ca, cb, cc (2 each)
    # one scratch block: per-step rows, then (from row NR) J at the mass nodes and the masses
    # (columns < Km <= S), then the monomials and entry weights (last row)
    V = I[9]
    R = np.empty((NR + nr + 5, max(S, Nm + Ne, V)))
    _poly(q, qd, I, Cr, R, nt, NR + nr + 1)
    o = 4 + nr
    _angles(q, qd, Zw, As, R, o, True)
    W, A, WD, AD, ZR, ZI = o, o + 1, o + 2, o + 3, o + 4, o + 5
    o_ts = HEADER + Km + 2 * Nm  # row starts: grad i has entries iff ts[4 + 2 i] < ts[6 + 2 i]
    for j in range(S):
        R[ZR, j] = 0.0
        R[ZI, j] = 0.0
    for i in range(nq):  # d Omega_v / dt = grad . qd
        if I[o_ts + 6 + 2 * i] > I[o_ts + 4 + 2 * i]:
            qdi = qd[i]
            for j in range(S):
                R[ZR, j] += qdi * R[4 + i, j]
                R[ZI, j] += qdi * R[4 + nq + i, j]
    CAR, CAI, CBR, CBI, CCR, CCI = W, A, WD, AD, ZR, ZI  # in place
    BR, BI = 4 + 2 * nq, 5 + 2 * nq
    big = False
    for j in range(S):
        x_ = R[W, j]
        aj = R[A, j]
        big |= (abs(x_) > PHI_SERIES_THRESHOLD) | (abs(aj) > SINCOS_MAX)
        p0r, p0i, p1r, p1i, p2r, p2i = _phi_series(x_)
        ui, ur = sincos(aj)
        (R[CAR, j], R[CAI, j], R[CBR, j], R[CBI, j], R[CCR, j], R[CCI, j], R[BR, j], R[BI, j]) = _step(
            ur, ui, R[0, j], R[1, j], p0r, p0i, p1r, p1i, p2r, p2i, R[WD, j], R[AD, j], R[ZR, j], R[ZI, j],
            R[2, j], R[3, j])
    if big:  # closed-form phi beyond the series' range; libm beyond sincos's
        for j in range(S):
            # the inputs of step j again (their rows now hold its outputs), summed in the same order
            x_ = Zw[0, j] * q[0]
            aj = As[0, j] * q[0] + 0.5 * math.pi
            wdj = Zw[0, j] * qd[0]
            adj = As[0, j] * qd[0]
            for i in range(1, nq):
                x_ += Zw[i, j] * q[i]
                aj += As[i, j] * q[i]
                wdj += Zw[i, j] * qd[i]
                adj += As[i, j] * qd[i]
            if abs(x_) > PHI_SERIES_THRESHOLD or abs(aj) > SINCOS_MAX:
                zr_ = 0.0
                zi_ = 0.0
                for i in range(nq):
                    if I[o_ts + 6 + 2 * i] > I[o_ts + 4 + 2 * i]:
                        zr_ += qd[i] * R[4 + i, j]
                        zi_ += qd[i] * R[4 + nq + i, j]
                p0r, p0i, p1r, p1i, p2r, p2i = _phi_any(x_)
                if abs(aj) <= SINCOS_MAX:
                    ui, ur = sincos(aj)
                else:
                    ur, ui = math.cos(aj), math.sin(aj)
                (R[CAR, j], R[CAI, j], R[CBR, j], R[CBI, j], R[CCR, j], R[CCI, j], R[BR, j], R[BI, j]) = _step(
                    ur, ui, R[0, j], R[1, j], p0r, p0i, p1r, p1i, p2r, p2i, wdj, adj, zr_, zi_, R[2, j], R[3, j])
    for i in range(nq):  # F_j = i u dp A_j + u phi grad Omega_v + u Omega_v phi' Zw_j (in place)
        fr = 4 + i
        fi = 4 + nq + i
        if I[o_ts + 6 + 2 * i] > I[o_ts + 4 + 2 * i]:
            for j in range(S):
                gr = R[fr, j]
                gi = R[fi, j]
                R[fr, j] = R[CAR, j] * As[i, j] + R[CBR, j] * gr - R[CBI, j] * gi + R[CCR, j] * Zw[i, j]
                R[fi, j] = R[CAI, j] * As[i, j] + R[CBR, j] * gi + R[CBI, j] * gr + R[CCI, j] * Zw[i, j]
        else:
            for j in range(S):
                R[fr, j] = R[CAR, j] * As[i, j] + R[CCR, j] * Zw[i, j]
                R[fi, j] = R[CAI, j] * As[i, j] + R[CCI, j] * Zw[i, j]
    Y = NR  # first row of J
    _prefix(R, 4, nr, R, Y, I, HEADER, Km)
    mtip = F[2] + dm
    m_ = Y + nr
    for k in range(Km):
        R[m_, k] = F[3 + k]
    R[m_, tip] += mtip
    gx, gy = F[0], F[1]
    ra = m_ + 2  # partial sums, rows ra .. ra + 2 (row m_ + 1 holds the monomials)
    for i in range(nq):
        for l in range(i):
            v = _wdot(R, m_, Y + i, Y + l, Y + nq + i, Y + nq + l, Km, ra, V) + Ir0[i, l] + mtip * Irt[i, l]
            M[i, l] = v
            M[l, i] = v
        mii, ci, gi = _wdiag(R, m_, Y + i, Y + nq + i, Y + 2 * nq, Y + 2 * nq + 1, gx, gy, Km, ra, V)
        M[i, i] = mii + Ir0[i, i] + mtip * Irt[i, i]
        c[i] = ci
        G[i] = -gi


@njit(cache=True, fastmath=FASTMATH)
def gravity_potential(q, dm, data):
    """``U_g(q) = -sum_k mu_k g . p_k`` [J] for one state: ``p_k = sum_{j < k} u_j dp_j`` summed as
    ``-g . sum_j Mu_j u_j dp_j`` with ``Mu_j`` the mass beyond step ``j``."""
    F, I, Zw, As, Cr = data.F, data.I, data.A0, data.A1, data.A2
    nq, S, Km = I[0], I[1], I[3]
    V = I[9]
    R = np.empty((9, max(S, I[5] + I[6], V)))
    _poly(q, q, I, Cr, R, 1, 7)  # rows 0, 1: Omega_v
    _angles(q, q, Zw, As, R, 2, False)  # rows 2, 3: w, a
    big = False
    for j in range(S):
        x = R[2, j]
        aj = R[3, j]
        big |= (abs(x) > PHI_SERIES_THRESHOLD) | (abs(aj) > SINCOS_MAX)
        p0r, p0i, _, _, _, _ = _phi_series(x)
        ui, ur = sincos(aj)
        dpr = R[0, j] * p0r - R[1, j] * p0i
        dpi = R[0, j] * p0i + R[1, j] * p0r
        R[4, j] = ur * dpr - ui * dpi
        R[5, j] = ur * dpi + ui * dpr
    if big:
        for j in range(S):
            x = R[2, j]
            aj = R[3, j]
            if abs(x) > PHI_SERIES_THRESHOLD or abs(aj) > SINCOS_MAX:
                p0r, p0i, _, _, _, _ = _phi_any(x)
                if abs(aj) <= SINCOS_MAX:
                    ui, ur = sincos(aj)
                else:
                    ur, ui = math.cos(aj), math.sin(aj)
                dpr = R[0, j] * p0r - R[1, j] * p0i
                dpi = R[0, j] * p0i + R[1, j] * p0r
                R[4, j] = ur * dpr - ui * dpi
                R[5, j] = ur * dpi + ui * dpr
    mt = F[2] + dm
    o = 3 + Km
    for j in range(S):
        R[6, j] = F[o + j] + mt  # mass beyond step j
    return -_wlin(R, 6, 4, 5, F[0], F[1], S, 8, V)
