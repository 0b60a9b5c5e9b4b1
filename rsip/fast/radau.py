"""A compiled Radau IIA (order 5) integrator for the closed-loop R-SIP, see :mod:`rsip.fast`.

The method is Hairer & Wanner's ``RADAU5`` (*Solving ODEs II*, Section IV.8; the Fortran code
``radau5.f``), which scipy's ``Radau`` also follows: three-stage collocation at the Radau
points, simplified Newton iterations on the stages with the linear system block-diagonalised by
the eigenvectors of ``A^-1`` (one real ``n x n`` and one complex ``n x n`` LU), the embedded
error estimate ``(gamma/h - J) err = f(y0) + Z^T e / h`` (the estimate filtered by
``(I - h gamma J)^-1``; refined once on the first step and after a rejection) and Jacobian reuse
while Newton converges fast. The right-hand side is :func:`rsip.fast.closed_loop.rhs` (plant +
controller + reference); its Jacobian is the closed loop's, controller included, by forward
differences inside the compiled code (``n`` extra evaluations).

Step control, as ``radau5.f`` does it (where scipy differs, the difference is said):

* **Newton stopping.** ``eta ||dZ|| <= fnewt`` with ``eta = theta / (1 - theta)``, ``theta`` the
  contraction rate (from the third iteration on the geometric mean of the last two ratios) and
  ``eta`` carried over from the last step, so that a step can converge after one iteration.
  ``fnewt`` is ``radau5.f``'s absolute level: ``radau5.f`` runs on the tolerance
  ``rtol' = 0.1 rtol^(2/3)`` and stops at ``max(10 eps / rtol', min(0.03, rtol'^(1/2)))`` of
  it, which is ``~0.03`` of the user's tolerance (:func:`newton_tolerance`); scipy stops at
  ``rtol^(1/2)`` of the user's tolerance itself, ``~3e-4`` at ``rtol = 1e-7``.
* **Rounding floor.** The increments of a converged iteration cannot fall below the rounding
  noise of the right-hand side. The CP(n >= 4) mass matrices are ill-conditioned (the light rod
  is the only inertia of the higher curvature modes: ``cond M ~ 1e8`` at ``n = 4``, ``1e10`` at
  ``n = 8``), which puts a floor of ``~1e-9`` (n = 4) to ``~1e-6`` (n = 8) under the computed
  accelerations, and the Newton increments stop shrinking at ``~h`` times that. An iteration
  whose increment is at most :data:`NOISE_LEVEL` of the local error tolerance after two or more
  iterations is taken as converged (as SUNDIALS' CVODE does for a stagnating iteration): further
  iterations only stir the noise, and the error estimate still judges the step. Such a step
  limits the next one to ``h NOISE_LEVEL / (2 ||dZ||)`` (the floor grows with ``h``), a
  convergence-rate limit in the manner of Gustafsson & Soderlind (1997).
* **Newton failure.** A predicted-slow iteration shrinks ``h`` by ``0.8 q^(-1/(4 + k))``
  (``radau5.f``'s ``HHFAC``), a diverging one halves it; a stale Jacobian is refreshed.
* **Step size.** The predictive (Gustafsson) controller on accepted steps, the standard one
  ``h (fac err^-1/4)`` on rejections, ``h`` kept while the ratio stays in ``[1, 1.2]``; after a
  rejection the next step does not grow. Starting values extrapolate the last accepted step's
  collocation polynomial, after a rejection too.
* **Jacobian.** Recomputed after an accepted step that took more than two iterations at a rate
  above :data:`JACOBIAN_RATE` (``radau5.f``'s advice for costly Jacobians, ``0.1``).

Everything here works on one state vector ``y (ny,)``; the caller (:mod:`rsip.sim.compiled`)
splits the horizon at breakpoints and output chunks, and has :func:`integrate_segment` return
every ``max_steps`` accepted steps (status 4) with its whole state in ``carry``: the next call
resumes exactly where it stopped (same steps, same results), and in between Python can deliver
signals (Ctrl-C) and count the steps against the run's cap.

Under a zero-order hold (``simulate(..., control_period=T)``) :func:`integrate_sampled` runs the
sampled loop: at each sample it evaluates the compiled controller once and holds its torque, then
integrates to the next boundary, restarting the method there (the input jumps at the samples).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rsip.fast.closed_loop import rhs, sample_input, sample_robust
from rsip.fast.layout import LAW_ROBUST

__all__ = ["JACOBIAN_RATE", "NOISE_LEVEL", "STATUS_TEXT", "TABLEAU", "carry_size", "integrate_sampled",
           "integrate_segment", "newton_tolerance"]

_S6 = math.sqrt(6.0)
_A = np.array([
    [(88 - 7 * _S6) / 360, (296 - 169 * _S6) / 1800, (-2 + 3 * _S6) / 225],
    [(296 + 169 * _S6) / 1800, (88 + 7 * _S6) / 360, (-2 - 3 * _S6) / 225],
    [(16 - _S6) / 36, (16 + _S6) / 36, 1.0 / 9.0],
])
_C = np.array([(4 - _S6) / 10, (4 + _S6) / 10, 1.0])
_E = np.array([-13 - 7 * _S6, -13 + 7 * _S6, -1.0]) / 3.0


def _tableau() -> np.ndarray:
    """Real Schur-like form of ``A^-1 = T diag(gamma, [[a, b], [-b, a]]) T^-1``, packed as
    ``(7, 3)``: rows 0-2 ``T``, rows 3-5 ``T^-1``, row 6 ``[gamma, Re mu, Im mu]`` with the complex
    block acting as multiplication by ``mu`` on ``w2 + i w3``. Computed, then checked."""
    Ai = np.linalg.inv(_A)
    w, V = np.linalg.eig(Ai)
    i_r = int(np.argmin(np.abs(w.imag)))
    i_c = next(k for k in range(3) if w[k].imag > 0)
    T = np.stack([V[:, i_r].real, V[:, i_c].real, V[:, i_c].imag], axis=1)
    TI = np.linalg.inv(T)
    Lam = TI @ Ai @ T
    gamma, a, b = Lam[0, 0], Lam[1, 1], Lam[2, 1]
    expect = np.array([[gamma, 0, 0], [0, a, -b], [0, b, a]])
    if not np.allclose(Lam, expect, atol=1e-12):  # pragma: no cover - linear algebra sanity
        raise AssertionError("Radau tableau decomposition failed")
    out = np.zeros((7, 3))
    out[0:3], out[3:6], out[6] = T, TI, (gamma, a, b)
    return out


TABLEAU = _tableau()
"""Constants for :func:`integrate_segment` (see :func:`_tableau`)."""

STATUS_TEXT = {
    0: "ok",
    1: "step size fell below the minimum (the system is too stiff or discontinuous here)",
    2: "non-finite state or right-hand side",
    3: "mass matrix not positive definite or numerically singular",
    4: "maximum number of steps reached",
    5: "the controller returned a non-finite torque at a sample",
}

# [valid, current_jac, have_prev, h_prev, rejected_last, last_fail, steps_done, t, faccon, h_acc, err_acc]
_CARRY_HEAD = 11


def carry_size(ny: int) -> int:
    """Length of the ``carry`` array of :func:`integrate_segment` for ``ny`` states."""
    return _CARRY_HEAD + ny * ny + 5 * ny


_NEWTON_MAXITER = 7  # radau5.f's NIT
_MIN_FACTOR = 0.2  # radau5.f's FACL = 5: a step shrinks at most 5x ...
_MAX_FACTOR = 8.0  # ... and grows at most 8x (FACR = 1/8)
NOISE_LEVEL = 0.5
"""Newton increment (in units of the local error tolerance) at which an iteration of two or more
steps counts as converged: the rounding floor of the right-hand side (see the module notes)."""
JACOBIAN_RATE = 0.1
"""Contraction rate above which an accepted step that took more than two Newton iterations
recomputes the Jacobian (``radau5.f``'s ``THET``, its value for costly Jacobians)."""


@njit(cache=True)
def newton_tolerance(rtol):
    """The Newton stopping level ``fnewt`` of :func:`integrate_segment` in units of the user's
    tolerance ``atol + rtol |y|``: ``radau5.f``'s ``max(10 eps / r, min(0.03, r^(1/2)))`` of its
    internal tolerance ``r = 0.1 rtol^(2/3)`` (which is ``r / rtol`` times the user's): 0.03 for
    ``rtol >= 1e-3`` and ``0.1^(3/2) = 0.0316`` below, a fixed fraction of the user's tolerance
    (scipy's ``rtol^(1/2)`` shrinks with it)."""
    r = 0.1 * rtol ** (2.0 / 3.0)
    return max(10.0 * 2.220446049250313e-16 / r, min(0.03, math.sqrt(r))) * (r / rtol)


@njit(cache=True)
def _lu(a, piv):
    """In-place LU with partial pivoting (real or complex); returns False if singular."""
    n = a.shape[0]
    for k in range(n):
        p = k
        best = abs(a[k, k])
        for i in range(k + 1, n):
            v = abs(a[i, k])
            if v > best:
                best = v
                p = i
        piv[k] = p
        if best == 0.0:
            return False
        if p != k:
            for j in range(n):
                tmp = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = tmp
        inv = 1.0 / a[k, k]
        for i in range(k + 1, n):
            a[i, k] *= inv
            f = a[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]
    return True


@njit(cache=True)
def _lu_solve(a, piv, b):
    """Solve in place with the factors of :func:`_lu`."""
    n = a.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= a[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= a[i, j] * b[j]
        b[i] = s / a[i, i]


@njit(cache=True)
def _norm(x, scale):
    s = 0.0
    for i in range(x.shape[0]):
        v = x[i] / scale[i]
        s += v * v
    return math.sqrt(s / x.shape[0])


@njit(cache=True, inline="always")
def _jacobian(t, y, f0, ctx, work, J, n_x):
    """Forward-difference Jacobian of the closed loop; columns beyond ``n_x`` (the work
    integrals, which feed nothing back) are zero. Returns the rhs status."""
    ny = y.shape[0]
    yp = y.copy()
    fp = np.empty(ny)
    for j in range(ny):
        for i in range(ny):
            J[i, j] = 0.0
    for j in range(n_x):
        h = 1.5e-8 * max(1.0, abs(y[j]))
        yp[j] = y[j] + h
        st = rhs(t, yp, fp, ctx, work)
        if st != 0:
            return st
        yp[j] = y[j]
        for i in range(ny):
            J[i, j] = (fp[i] - f0[i]) / h
    return 0


@njit(cache=True, inline="always")
def _counted_jacobian(t, y, f0, ctx, work, J, n_x, stats):
    stats[3] += 1
    stats[2] += n_x
    return _jacobian(t, y, f0, ctx, work, J, n_x)


@njit(cache=True)
def _dense(tau, c1, c2, Z, i):
    """Collocation polynomial through (0, 0), (c1, Z0), (c2, Z1), (1, Z2) at ``tau``, row ``i``."""
    l1 = tau * (tau - c2) * (tau - 1.0) / (c1 * (c1 - c2) * (c1 - 1.0))
    l2 = tau * (tau - c1) * (tau - 1.0) / (c2 * (c2 - c1) * (c2 - 1.0))
    l3 = tau * (tau - c1) * (tau - c2) / ((1.0 - c1) * (1.0 - c2))
    return l1 * Z[0, i] + l2 * Z[1, i] + l3 * Z[2, i]


@njit(cache=True, inline="always")
def _save_carry(carry, t, current_jac, have_prev, h_prev, rejected_last, last_fail, steps_done,
                faccon, h_acc, err_acc, J, Zprev, f0, scale):
    ny = f0.shape[0]
    carry[0] = 1.0
    carry[1] = 1.0 if current_jac else 0.0
    carry[2] = 1.0 if have_prev else 0.0
    carry[3] = h_prev
    carry[4] = 1.0 if rejected_last else 0.0
    carry[5] = last_fail
    carry[6] = 1.0 if steps_done else 0.0
    carry[7] = t
    carry[8] = faccon
    carry[9] = h_acc
    carry[10] = err_acc
    o = _CARRY_HEAD
    for i in range(ny):
        for j in range(ny):
            carry[o + i * ny + j] = J[i, j]
    o += ny * ny
    for k in range(3):
        for i in range(ny):
            carry[o + k * ny + i] = Zprev[k, i]
    o += 3 * ny
    for i in range(ny):
        carry[o + i] = f0[i]
        carry[o + ny + i] = scale[i]


@njit(cache=True, inline="always")
def _restore_carry(carry, J, Zprev, f0, scale):
    """The integrator's state saved by :func:`_save_carry`: ``J, Zprev, f0, scale`` filled in place,
    the flags and scalars returned."""
    ny = f0.shape[0]
    o = _CARRY_HEAD
    for i in range(ny):
        for j in range(ny):
            J[i, j] = carry[o + i * ny + j]
    o += ny * ny
    for k in range(3):
        for i in range(ny):
            Zprev[k, i] = carry[o + k * ny + i]
    o += 3 * ny
    for i in range(ny):
        f0[i] = carry[o + i]
        scale[i] = carry[o + ny + i]
    return (carry[1] == 1.0, carry[2] == 1.0, carry[3], carry[4] == 1.0, int(carry[5]), carry[6] == 1.0,
            carry[8], carry[9], carry[10])


@njit(cache=True, inline="always")
def _starting_step(t0, span, y, f0, scale, ctx, work, stats):
    """Hairer's starting step from the local scale of ``y`` and ``f``."""
    ny = y.shape[0]
    d0 = _norm(y, scale)
    d1 = _norm(f0, scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, span)
    y1 = y + h0 * f0
    f1 = np.empty(ny)
    st = rhs(t0 + h0, y1, f1, ctx, work)
    stats[2] += 1
    if st != 0:
        return h0 * 0.01
    d2 = _norm(f1 - f0, scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** 0.25
    return min(100.0 * h0, h1)


@njit(cache=True, inline="always")
def _factorise(J, h, gam, mre, mim, LUr, LUc, piv_r, piv_c):
    """LU factors of ``(gamma/h I - J)`` and ``(mu/h I - J)``; False if either is singular."""
    ny = J.shape[0]
    for i in range(ny):
        for j in range(ny):
            LUr[i, j] = -J[i, j]
            LUc[i, j] = -J[i, j]
        LUr[i, i] += gam / h
        LUc[i, i] += complex(mre / h, mim / h)
    ok_r = _lu(LUr, piv_r)
    ok_c = _lu(LUc, piv_c)
    return ok_r and ok_c


@njit(cache=True, inline="always")
def _starting_values(Z, W, Zprev, have_prev, cc, h, h_prev, c1, c2, TI):
    """Newton's starting stages: the last accepted step's collocation polynomial, extrapolated
    (also after a rejection: ``t`` is still that step's end), and their transform ``W = TI Z``."""
    ny = Z.shape[1]
    for k in range(3):
        for i in range(ny):
            if have_prev:
                tau = 1.0 + cc[k] * h / h_prev
                Z[k, i] = _dense(tau, c1, c2, Zprev, i) - Zprev[2, i]
            else:
                Z[k, i] = 0.0
    for k in range(3):
        for i in range(ny):
            W[k, i] = TI[k, 0] * Z[0, i] + TI[k, 1] * Z[1, i] + TI[k, 2] * Z[2, i]


@njit(cache=True, inline="always")
def _newton(t, h, y, Z, W, F, ys, fs, rr, rc, scale, T, TI, gam, mre, mim, cc, LUr, piv_r, LUc, piv_c,
            faccon, newton_tol, nit, ctx, work, stats):
    """Simplified Newton on the stages (``radau5.f``): ``eta = faccon`` carried over, ``theta`` the
    contraction rate. ``Z, W`` updated in place. Returns ``(converged, stalled, slow, theta, dw,
    n_iter, failed_rhs, faccon)``: ``stalled`` when it converged at the rounding floor
    (:data:`NOISE_LEVEL`) rather than by ``eta ||dZ||``, ``slow > 0`` when predicted not to
    converge in time (``radau5.f``'s DYTH), ``failed_rhs`` the status of a failed right-hand side."""
    ny = y.shape[0]
    eps = 2.220446049250313e-16
    faccon = max(faccon, eps) ** 0.8
    converged = False
    stalled = False
    slow = 0.0
    theta = 0.0
    thq_old = 1.0
    dw_old = 1.0
    dw = 0.0
    n_iter = 0
    failed_rhs = 0
    while n_iter < nit:
        for k in range(3):
            for i in range(ny):
                ys[i] = y[i] + Z[k, i]
            st = rhs(t + cc[k] * h, ys, fs, ctx, work)
            stats[2] += 1
            if st != 0:
                failed_rhs = st
                break
            for i in range(ny):
                F[k, i] = fs[i]
        if failed_rhs != 0:
            break
        # transformed residuals: TI F - Lambda W / h
        for i in range(ny):
            g0 = TI[0, 0] * F[0, i] + TI[0, 1] * F[1, i] + TI[0, 2] * F[2, i]
            g1 = TI[1, 0] * F[0, i] + TI[1, 1] * F[1, i] + TI[1, 2] * F[2, i]
            g2 = TI[2, 0] * F[0, i] + TI[2, 1] * F[1, i] + TI[2, 2] * F[2, i]
            rr[i] = g0 - gam / h * W[0, i]
            wc = complex(W[1, i], W[2, i])
            rc[i] = complex(g1, g2) - complex(mre, mim) / h * wc
        _lu_solve(LUr, piv_r, rr)
        _lu_solve(LUc, piv_c, rc)
        dw2 = 0.0
        for i in range(ny):
            s = scale[i]
            dw2 += (rr[i] / s) ** 2 + (rc[i].real / s) ** 2 + (rc[i].imag / s) ** 2
        dw = math.sqrt(dw2 / (3 * ny))
        n_iter += 1
        if not math.isfinite(dw):
            break
        if n_iter > 1:
            thq = dw / dw_old
            theta = thq if n_iter == 2 else math.sqrt(thq * thq_old)
            thq_old = thq
            if theta < 0.99:
                faccon = theta / (1.0 - theta)
            elif dw > NOISE_LEVEL:
                break  # diverges
        for i in range(ny):
            W[0, i] += rr[i]
            W[1, i] += rc[i].real
            W[2, i] += rc[i].imag
        for k in range(3):
            for i in range(ny):
                Z[k, i] = T[k, 0] * W[0, i] + T[k, 1] * W[1, i] + T[k, 2] * W[2, i]
        dw_old = max(dw, eps)
        if (n_iter == 1 or theta < 0.99) and faccon * dw <= newton_tol:
            converged = True
            break
        if n_iter > 1 and dw <= NOISE_LEVEL:
            converged = True
            stalled = True
            break
        if n_iter > 1:
            # theta < 0.99 here: will eta ||dZ|| reach fnewt, or ||dZ|| the floor, in time?
            left = nit - n_iter
            dyth = faccon * dw * theta ** (left - 1) / newton_tol
            if dyth >= 1.0 and dw * theta ** left > NOISE_LEVEL:
                slow = dyth
                break
    return converged, stalled, slow, theta, dw, n_iter, failed_rhs, faccon


@njit(cache=True, inline="always")
def _error_norm(t, h, y, ynew, Z, f0, err, ys, fs, scale, LUr, piv_r, rtol, atol, refine, ctx, work, stats):
    """The embedded error estimate ``(gamma/h - J) err = f(y0) + Z^T e / h`` in the scaled norm,
    refined once through ``f(y0 + err)`` when ``refine`` and the first estimate fails. Writes
    ``ynew = y + Z[2]`` and the new error scale."""
    ny = y.shape[0]
    S6 = math.sqrt(6.0)
    e0 = (-13.0 - 7.0 * S6) / 3.0
    e1 = (-13.0 + 7.0 * S6) / 3.0
    e2 = -1.0 / 3.0
    for i in range(ny):
        ynew[i] = y[i] + Z[2, i]
        scale[i] = atol + max(abs(y[i]), abs(ynew[i])) * rtol
    for i in range(ny):
        err[i] = f0[i] + (e0 * Z[0, i] + e1 * Z[1, i] + e2 * Z[2, i]) / h
    _lu_solve(LUr, piv_r, err)
    en = _norm(err, scale)
    if en >= 1.0 and refine:
        for i in range(ny):
            ys[i] = y[i] + err[i]
        st = rhs(t, ys, fs, ctx, work)
        stats[2] += 1
        if st == 0:
            for i in range(ny):
                err[i] = fs[i] + (e0 * Z[0, i] + e1 * Z[1, i] + e2 * Z[2, i]) / h
            _lu_solve(LUr, piv_r, err)
            en = _norm(err, scale)
    return en


@njit(cache=True, inline="always")
def _dense_output(t, h, y, Z, c1, c2, t_out, Y_out, i_out):
    """Dense output for the samples in ``(t, t + h]``; returns the next sample's index."""
    ny = y.shape[0]
    t_new = t + h
    while i_out < t_out.shape[0] and t_out[i_out] <= t_new + 1e-12 * max(1.0, abs(t_new)):
        tau = (t_out[i_out] - t) / h
        for i in range(ny):
            Y_out[i_out, i] = y[i] + _dense(tau, c1, c2, Z, i)
        i_out += 1
    return i_out


@njit(cache=True, inline="always")
def _scratch(ny):
    """The work arrays of :func:`integrate_segment`: ``f0, J, scale, Z, W, F, Zprev, LUr, LUc,
    piv_r, piv_c, ys, fs, rr, rc, err, ynew``."""
    return (np.empty(ny), np.empty((ny, ny)), np.empty(ny), np.zeros((3, ny)), np.zeros((3, ny)),
            np.zeros((3, ny)), np.zeros((3, ny)), np.empty((ny, ny)), np.empty((ny, ny), dtype=np.complex128),
            np.empty(ny, dtype=np.int64), np.empty(ny, dtype=np.int64), np.empty(ny), np.empty(ny),
            np.empty(ny), np.empty(ny, dtype=np.complex128), np.empty(ny), np.empty(ny))


@njit(cache=True, inline="always")
def _after_newton_failure(h, slow, nit, n_iter):
    """The step after a Newton failure: reduced as ``radau5.f`` does when it predicted slow
    convergence (``slow`` = DYTH > 0), halved otherwise."""
    if slow > 0.0:
        q = max(1e-4, min(20.0, slow))
        return h * (0.8 * q ** (-1.0 / (4.0 + nit - 1 - n_iter)))
    return h * 0.5


@njit(cache=True, inline="always")
def _accepted_step(h, en, quot, safety, h_acc, err_acc, rejected_last, stalled, dw):
    """The step after an accepted one: the predictive (Gustafsson) controller, as ``radau5.f``'s
    PRED = 1, no growth right after a rejection, and kept at half :data:`NOISE_LEVEL` when Newton
    stopped on the rounding floor (which grows with ``h``)."""
    eps = 2.220446049250313e-16
    if h_acc > 0.0:
        facgus = (h_acc / h) * (en * en / err_acc) ** 0.25 / safety
        quot = max(quot, max(1.0 / _MAX_FACTOR, min(1.0 / _MIN_FACTOR, facgus)))
    h_next = h / quot
    if rejected_last:
        h_next = min(h_next, h)
    if stalled:
        h_next = min(h_next, h * max(0.5, 0.5 * NOISE_LEVEL / max(dw, eps)))
    return h_next


@njit(cache=True, inline="always")
def _accept(y, ynew, Z, Zprev):
    """Move to the accepted step's end; its stages become the next step's predictor."""
    for i in range(y.shape[0]):
        y[i] = ynew[i]
    for k in range(3):
        for i in range(y.shape[0]):
            Zprev[k, i] = Z[k, i]


@njit(cache=True)
def integrate_segment(t0, t1, y, h, rtol, atol, max_step, n_x, ctx, work, tab,
                      t_out, Y_out, i_out, stats, max_steps, carry):
    """Integrate ``y`` (in place) from ``t0`` to ``t1``; write dense output at ``t_out[i_out:]``
    ``<= t1`` into ``Y_out``. ``h``: proposed first step (<= 0: choose). ``stats`` (float64):
    ``[steps, rejected, fev, jev, lu, t_reached]`` accumulated (``rejected`` counts Newton
    failures and error-test rejections alike).

    ``carry`` (``(carry_size(ny),)`` float64): after ``max_steps`` accepted steps this call
    returns status 4 with the integrator's state (Jacobian, last collocation polynomial, error
    scale, Newton rate and step-size memory, flags) saved there; called again with
    ``t0 = stats[5]``, the returned ``h`` and the same ``carry``, it goes on as if it had not
    stopped. ``carry[0] = 0`` starts afresh (and any other return leaves it so).

    Returns ``(status, i_out, h_next)``; on failure ``y`` holds the last accepted state and
    ``stats[5]`` its time.
    """
    ny = y.shape[0]
    T, TI = tab[0:3], tab[3:6]
    gam, mre, mim = tab[6, 0], tab[6, 1], tab[6, 2]
    S6 = math.sqrt(6.0)
    c1, c2 = (4.0 - S6) / 10.0, (4.0 + S6) / 10.0
    cc = np.array([c1, c2, 1.0])
    eps = 2.220446049250313e-16
    newton_tol, nit = newton_tolerance(rtol), _NEWTON_MAXITER

    f0, J, scale, Z, W, F, Zprev, LUr, LUc, piv_r, piv_c, ys, fs, rr, rc, err, ynew = _scratch(ny)
    have_prev = False
    h_prev = 1.0
    last_fail = 0
    rejected_last = False
    steps_done = False
    faccon = 1.0  # eta = theta / (1 - theta) of the last converged iteration
    h_acc, err_acc = 0.0, 0.0  # the last accepted step and its error (> 0 once there is one: Gustafsson)
    resume = carry[0] == 1.0 and carry[7] == t0 and h > 0.0
    carry[0] = 0.0
    if resume:
        (current_jac, have_prev, h_prev, rejected_last, last_fail, steps_done, faccon, h_acc,
         err_acc) = _restore_carry(carry, J, Zprev, f0, scale)
    else:
        st = rhs(t0, y, f0, ctx, work)
        stats[2] += 1
        if st != 0:
            stats[5] = t0
            return st, i_out, h
        st = _counted_jacobian(t0, y, f0, ctx, work, J, n_x, stats)
        if st != 0:
            stats[5] = t0
            return st, i_out, h
        current_jac = True
        for i in range(ny):
            scale[i] = atol + abs(y[i]) * rtol
    span = t1 - t0
    if h <= 0.0:
        h = _starting_step(t0, span, y, f0, scale, ctx, work, stats)
    h = min(h, max_step, span)

    lu_h = -1.0
    t = t0
    min_step_abs = 10.0 * eps * max(abs(t0), abs(t1), 1.0)
    n_steps = 0
    while t < t1:
        if n_steps >= max_steps:
            stats[5] = t
            _save_carry(carry, t, current_jac, have_prev, h_prev, rejected_last, last_fail, steps_done,
                        faccon, h_acc, err_acc, J, Zprev, f0, scale)
            return 4, i_out, h
        if h < min_step_abs:
            stats[5] = t
            return (last_fail if last_fail != 0 else 1), i_out, h
        if t + h > t1 or t1 - (t + h) < min_step_abs:
            h = t1 - t
        if lu_h != h:
            ok = _factorise(J, h, gam, mre, mim, LUr, LUc, piv_r, piv_c)
            stats[4] += 1
            lu_h = h
            if not ok:
                h *= 0.5
                lu_h = -1.0
                continue
        _starting_values(Z, W, Zprev, have_prev, cc, h, h_prev, c1, c2, TI)
        converged, stalled, slow, theta, dw, n_iter, failed_rhs, faccon = _newton(
            t, h, y, Z, W, F, ys, fs, rr, rc, scale, T, TI, gam, mre, mim, cc, LUr, piv_r, LUc, piv_c,
            faccon, newton_tol, nit, ctx, work, stats)
        if not converged:
            if failed_rhs != 0:
                last_fail = failed_rhs
            h = _after_newton_failure(h, slow, nit, n_iter)
            lu_h = -1.0
            rejected_last = True
            stats[1] += 1
            if not current_jac and failed_rhs == 0:
                st = _counted_jacobian(t, y, f0, ctx, work, J, n_x, stats)
                if st != 0:
                    stats[5] = t
                    return st, i_out, h
                current_jac = True
            continue
        en = _error_norm(t, h, y, ynew, Z, f0, err, ys, fs, scale, LUr, piv_r, rtol, atol,
                         not steps_done or rejected_last, ctx, work, stats)
        if not math.isfinite(en):
            h *= 0.25
            lu_h = -1.0
            rejected_last = True
            stats[1] += 1
            continue
        en = max(en, 1e-10)
        safety = 0.9 * (2 * nit + 1) / (2 * nit + n_iter)
        quot = max(1.0 / _MAX_FACTOR, min(1.0 / _MIN_FACTOR, en ** 0.25 / safety))
        if en >= 1.0:
            h /= quot
            lu_h = -1.0
            rejected_last = True
            stats[1] += 1
            continue
        h_next = _accepted_step(h, en, quot, safety, h_acc, err_acc, rejected_last, stalled, dw)
        h_acc = h
        err_acc = max(1e-2, en)
        rejected_last = False
        i_out = _dense_output(t, h, y, Z, c1, c2, t_out, Y_out, i_out)
        _accept(y, ynew, Z, Zprev)
        t = t + h
        n_steps += 1
        steps_done = True
        stats[0] += 1
        have_prev = True
        h_prev = h
        st = rhs(t, y, f0, ctx, work)
        stats[2] += 1
        if st != 0:
            stats[5] = t
            return st, i_out, h
        h_next = min(h_next, max_step)
        recompute = n_iter > 2 and theta > JACOBIAN_RATE
        if recompute:
            st = _counted_jacobian(t, y, f0, ctx, work, J, n_x, stats)
            if st != 0:
                stats[5] = t
                return st, i_out, h
            current_jac = True
            lu_h = -1.0
        else:
            current_jac = False
        # keep the factorisation when the step barely changes (radau5.f: 1 <= ratio <= 1.2)
        if not recompute and 1.0 <= h_next / h <= 1.2:
            h_next = h
        h = h_next
        stats[5] = t
    return 0, i_out, h


@njit(cache=True)
def integrate_sampled(bounds, is_sample, i0, i1, y, h, rtol, atol, max_step, n_x, ctx, work, tab,
                      t_out, Y_out, i_out, stats, max_steps, carry, held, k):
    """Zero-order-hold closed loop over the segments ``[bounds[i], bounds[i + 1]]``, ``i0 <= i < i1``.

    Where ``is_sample[i]`` the compiled controller is sampled on the state at ``bounds[i]``
    (:func:`rsip.fast.closed_loop.sample_input`, or :func:`~rsip.fast.closed_loop.sample_robust`
    for the sampled robust law: once, logged, saturated) and the torque held,
    stored in ``held[k]`` (``k`` counts the samples); every segment restarts the method (the
    input jumps at samples). Other arguments as :func:`integrate_segment` (``max_steps``: the
    accepted steps left to the whole run). Returns ``(status, i_out, h_next, i, k)``: ``i`` the
    first segment not completed (``i1`` when all are); status 5 is a non-finite torque.
    """
    for i in range(i0, i1):
        ta = bounds[i]
        if is_sample[i]:
            if ctx.kinds.law == LAW_ROBUST:  # the sampled robust law
                tau = sample_robust(ta, y, ctx, work)
            else:
                tau = sample_input(ta, y, ctx, work)
            held[k] = tau
            k += 1
            if not math.isfinite(tau):
                stats[5] = ta
                return 5, i_out, h, i, k
        carry[0] = 0.0
        n0 = stats[0]
        st, i_out, h_end = integrate_segment(ta, bounds[i + 1], y, h, rtol, atol, max_step, n_x, ctx, work, tab,
                                             t_out, Y_out, i_out, stats, max_steps - int(stats[0]), carry)
        if st != 0:
            return st, i_out, h_end, i, k
        # the last step was cut to end on the boundary, so h_end may be tiny: start the next
        # segment with the mean step of this one if larger (else a few steps regrow it 10x each)
        h = max(h_end, (bounds[i + 1] - ta) / max(stats[0] - n0, 1.0))
    return 0, i_out, h, i1, k
