"""Compiled closed-loop right-hand side: plant + collocated PFL + reference, see :mod:`rsip.fast`.

The same mathematics as :func:`rsip.simulate` with :class:`rsip.control.CollocatedPFL` and the
references of :mod:`rsip.references`, for one state

    y = [q, qd, W_in, W_diss],   M qdd = A[:, 0] tau - C qd - G - K q - D qd   (eqs. 9 / 25)

with ``tau`` from eq. (44)-(45) (Tikhonov-damped ``M22^-1`` as in the Python controller) or zero.

``ctx`` is a :class:`rsip.fast.layout.LawContext` (built by :mod:`rsip.sim.compiled` and
:mod:`rsip.fast.chain_loop`; every slot named in :mod:`rsip.fast.layout`):

* ``kinds`` (:class:`~rsip.fast.layout.Kinds`): the plant's and the controller model's kernel
  groups (0 CP, :mod:`rsip.fast.cp`; 1 planar SP, :mod:`rsip.fast.sp`), the law
  (:data:`LAW_KINDS`: 0 no input, 1 the collocated PFL, 2 the sampled robust PFL of
  :class:`rsip.control.robust.RobustPFL`, :func:`robust_control`), ``ctrl_same`` (1 when the
  controller's model is the plant), the reference (:data:`REFERENCE_KINDS`: 0 constant, 1
  arctan, 2 step, 3 sine, 4 ramp) and ``nq``.
* ``cf`` float64, slots ``CF_*``: the gains, the ``rcond`` thresholds, the controller's torque
  limit (inf: none); the payload (kind 0 the constant ``dm``, 1 the pick-and-place sigmoid
  ``m_obj / (1 + exp(-rate (t - t_act)))``, :class:`rsip.control.payload.SigmoidPayload`); the
  plant's motor limit ``params.tau_max`` (the applied torque is ``clip(tau, -tau_max,
  tau_max)``); the hold flag: under a zero-order hold the right-hand side applies the held
  torque (set at each sample by :func:`sample_input` or by Python) instead of evaluating the
  controller.
* ``mats`` float64 ``(MAT_SIZE, nq, nq)``: the plant's ``K``, ``D``, the controller's ``K``,
  ``D``, and row 0 of the last slice the plant's base-torque column ``A[:, 0]``.
* ``log_stats`` (slots ``LOG_*``), ``log_times (3, cap)`` and ``log_counts (3,)``: near-singular,
  damped, saturated times (the controller's :class:`~rsip.control.pfl.ControllerLog`).
* ``state`` float64 ``(STATE_SIZE,)``: the discrete state of a sampled law (:func:`law_state`
  makes it, fresh for each run; unused by the collocated PFL): the robust PFL's options and its
  memory of the last sample (slots ``ST_*``).

Each kernel data (:class:`~rsip.fast.layout.KernelData`) carries the hub (rotor) inertia
``params.J_r`` in its field ``hub_inertia``; the kernels leave it out and :func:`model_terms`
adds it to ``M[0, 0]``, so every caller of the model terms here (plant, controller's model,
forward dynamics, energies) sees it.

Status codes: 0 ok, 2 non-finite, 3 singular mass matrix (:data:`rsip.fast.radau.STATUS_TEXT`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rsip.fast import cp as _cp
from rsip.fast import sp as _sp
from rsip.fast.layout import (CF_DM, CF_HOLD, CF_KD, CF_KP, CF_M_OBJ, CF_PAYLOAD_KIND, CF_RATE,  # noqa: F401
                              CF_RCOND_TOL, CF_RCOND_WARN, CF_SIZE, CF_T_ACT, CF_TAU_HELD, CF_TAU_MAX, CF_TORQUE_LIMIT,
                              LOG_CALLS, LOG_DAMPED, LOG_MIN_RCOND, LOG_NEAR, LOG_SATURATED, LOG_T_MIN_RCOND,
                              LAW_PFL, LAW_ROBUST, MAT_D, MAT_D_CTRL, MAT_INPUT, MAT_K, MAT_K_CTRL)
from rsip.fast.linalg import sym_eig_jacobi
from rsip._numerics import SINGULAR_RCOND

__all__ = ["rhs", "control", "robust_control", "model_terms", "model_potential", "sample_input", "sample_robust",
           "law_state",
           "SINGULAR_RCOND", "CF_TAU_MAX", "CF_HOLD", "CF_TAU_HELD", "CF_SIZE", "LAW_KINDS", "REFERENCE_KINDS",
           "PAYLOAD_KINDS", "SAMPLED_LAWS", "STATE_SIZE"]


LAW_KINDS = {"collocated_pfl": LAW_PFL, "robust_pfl": LAW_ROBUST}
"""The control laws of :func:`control` (``kinds.law``; 0 is no input), by the name a controller's
``compiled_form`` gives (:mod:`rsip.control.base`)."""
SAMPLED_LAWS = frozenset({"robust_pfl"})
"""Laws with a discrete state: they run only under a zero-order hold, one call per sample."""
REFERENCE_KINDS = {"constant": 0, "arctan": 1, "step": 2, "sine": 3, "ramp": 4}
"""The reference laws of :func:`reference` (``kinds.reference``), by ``reference.compiled_form()[0]``."""
PAYLOAD_KINDS = {"sigmoid": 1}
"""The payload laws of :func:`payload` (``cf[CF_PAYLOAD_KIND]``; 0 is a constant), by ``payload.compiled_form()[0]``."""

(ST_GAIN, ST_INERTIA_MODE, ST_INERTIA, ST_N, ST_T_PREV, ST_THD_PREV, ST_J_PREV, ST_B_PREV, ST_TAU_PREV, ST_DHAT,
 ST_J_INITIAL, ST_BANDWIDTH, ST_EM, ST_EMD, ST_REF, ST_REFD, ST_REFDD) = range(17)
"""Slots of ``state`` for the robust PFL: observer gain ``g``; nominal-inertia mode (0 the Schur
complement at the first sample, 1 at every sample, 2 the constant ``state[ST_INERTIA]``); samples
taken; the last sample's time, base velocity, nominal inertia, bias torque and torque (after the
controller's own limit); the disturbance estimate ``dhat``; the first sample's inertia.
``ST_BANDWIDTH`` the model-following loop's ``omega_c`` [rad/s] (0: off), ``ST_EM, ST_EMD`` the
reference model's error ``(e_m, ed_m)`` at the last sample, ``ST_REF, ST_REFD, ST_REFDD`` the
reference there (see :func:`error_flow` and :class:`rsip.control.robust.RobustPFL`)."""
STATE_SIZE = 17


def law_state(form) -> np.ndarray:
    """The initial ``state`` of the law of a controller's compiled ``form`` (a
    :class:`rsip.control.base.CompiledLaw`; None: no controller),
    what :meth:`rsip.control.robust.RobustPFL.reset` sets: ``(STATE_SIZE,)``."""
    st = np.zeros(STATE_SIZE)
    st[ST_T_PREV] = -math.inf
    st[ST_J_INITIAL] = math.nan
    if form is None or form.law != "robust_pfl":
        return st
    g = float(form.observer_gain)
    if not 0.0 <= g <= 1.0:
        raise ValueError(f"observer_gain must be in [0, 1], got {g}")
    inertia = form.inertia
    if inertia == "initial":
        st[ST_INERTIA_MODE] = 0.0
    elif inertia is None:
        st[ST_INERTIA_MODE] = 1.0
    else:
        J = float(inertia)
        if not (J > 0.0 and math.isfinite(J)):
            raise ValueError(f"inertia must be 'initial', None or a float > 0 [kg m^2], got {inertia!r}")
        st[ST_INERTIA_MODE], st[ST_INERTIA] = 2.0, J
    st[ST_GAIN] = g
    w = float(form.bandwidth)
    if not (w >= 0.0 and math.isfinite(w)):
        raise ValueError(f"bandwidth must be a finite number >= 0 [rad/s], got {w}")
    st[ST_BANDWIDTH] = w
    return st


def error_flow(kp, kd, h):
    """``exp(A h)`` of the nominal error dynamics ``ed = A e``, ``A = [[0, 1], [-kp, -kd]]``
    (eq. 45's closed loop ``edd + kd ed + kp e = 0``), as ``(p00, p01, p10, p11)``: a 16-term
    Taylor series of ``exp(A h / 2^s)`` with ``|A h| / 2^s <= 1/2``, squared ``s`` times (error
    ~1e-19 relative). Plain Python, compiled as :data:`error_flow_jit` for the compiled law: the
    Python and the compiled robust PFL share one formula."""
    nrm = h * max(1.0 + kp, 1.0 + kd)
    s = 0
    while nrm > 0.5:
        nrm *= 0.5
        s += 1
    x = h / (2.0 ** s)
    a01, a10, a11 = x, -kp * x, -kd * x
    # sum_k (A x)^k / k!, term by term: T_{k+1} = T_k (A x) / (k + 1)
    p00, p01, p10, p11 = 1.0, 0.0, 0.0, 1.0
    t00, t01, t10, t11 = 1.0, 0.0, 0.0, 1.0
    for k in range(1, 17):
        n00 = t01 * a10
        n01 = t00 * a01 + t01 * a11
        n10 = t11 * a10
        n11 = t10 * a01 + t11 * a11
        t00, t01, t10, t11 = n00 / k, n01 / k, n10 / k, n11 / k
        p00 += t00
        p01 += t01
        p10 += t10
        p11 += t11
    for _ in range(s):
        p00, p01, p10, p11 = (p00 * p00 + p01 * p10, p00 * p01 + p01 * p11,
                              p10 * p00 + p11 * p10, p10 * p01 + p11 * p11)
    return p00, p01, p10, p11


error_flow_jit = njit(cache=True, inline="always")(error_flow)


@njit(cache=True, inline="always")
def model_terms(kind, q, qd, dm, data, M, c, G):
    """``M``, ``c = C qd``, ``G`` of one state, the hub inertia (last entry of ``F``) in ``M[0, 0]``."""
    if kind == 0:
        _cp.terms(q, qd, dm, data, M, c, G)
    else:
        _sp.terms(q, qd, dm, data, M, c, G)
    M[0, 0] += data.hub_inertia


@njit(cache=True, inline="always")
def saturate(tau, lim):
    """``clip(tau, -lim, lim)`` (``lim = inf``: unchanged; NaN passes through)."""
    if tau > lim:
        return lim
    if tau < -lim:
        return -lim
    return tau


@njit(cache=True, inline="always")
def model_potential(kind, q, dm, data):
    if kind == 0:
        return _cp.gravity_potential(q, dm, data)
    return _sp.gravity_potential(q, dm, data)


@njit(cache=True, inline="always")
def payload(cf, t):
    """Tip payload ``dm(t)`` [kg]."""
    if cf[CF_PAYLOAD_KIND] == 0.0:
        return cf[CF_DM]
    z = cf[CF_RATE] * (t - cf[CF_T_ACT])
    if z >= 0.0:
        return cf[CF_M_OBJ] / (1.0 + math.exp(-z))
    e = math.exp(z)
    return cf[CF_M_OBJ] * e / (1.0 + e)


@njit(cache=True, inline="always")
def reference(kind, par, t):
    """``(th, thd, thdd)`` of :mod:`rsip.references` (same formulas)."""
    if kind == 0:
        return par[0], 0.0, 0.0
    if kind == 1:
        a, ts, r, off = par[0], par[1], par[2], par[3]
        z = r * (t - ts)
        d = 1.0 / (1.0 + z * z)
        return off + a * math.atan(z), a * r * d, -2.0 * a * r * r * z * d * d
    if kind == 2:
        a, ts, init, T = par[0], par[1], par[2], par[3]
        if T == 0.0:
            return init + (a if t >= ts else 0.0), 0.0, 0.0
        u = min(max((t - ts) / T + 0.5, 0.0), 1.0)
        s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        if 0.0 < u < 1.0:
            ds = 30.0 * u * u * (1.0 - u) ** 2 / T
            dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T)
        else:
            ds = 0.0
            dds = 0.0
        return init + a * s, a * ds, a * dds
    if kind == 3:
        a, f, off, ph0, t0 = par[0], par[1], par[2], par[3], par[4]
        w = 2.0 * math.pi * f
        if t >= t0:
            ph = w * (t - t0) + ph0
            return off + a * math.sin(ph), a * w * math.cos(ph), -a * w * w * math.sin(ph)
        return off + a * math.sin(ph0), 0.0, 0.0
    # ramp: [start, end, t_start, rate, t_end, direction]
    start, t0, rate, t_end, dr = par[0], par[2], par[3], par[4], par[5]
    th = start + dr * rate * min(max(t - t0, 0.0), t_end - t0)
    thd = dr * rate if (t > t0 and t < t_end) else 0.0
    return th, thd, 0.0


@njit(cache=True, inline="always")
def _sym_eig(A, w, V):
    """Eigenvalues ascending ``w`` and vectors (columns of ``V``) of a small symmetric matrix
    (``A`` is destroyed when it is larger than 2 x 2)."""
    n = A.shape[0]
    if n == 1:
        w[0] = A[0, 0]
        V[0, 0] = 1.0
    elif n == 2:
        a, b, d = A[0, 0], A[0, 1], A[1, 1]
        mean = 0.5 * (a + d)
        r = math.hypot(0.5 * (a - d), b)
        w1 = mean + r
        w[1] = w1
        w[0] = (a * d - b * b) / w1 if w1 != 0.0 else mean - r
        th = 0.5 * math.atan2(2.0 * b, a - d)
        ct, st = math.cos(th), math.sin(th)
        V[0, 1], V[1, 1] = ct, st
        V[0, 0], V[1, 0] = -st, ct
    else:  # cyclic Jacobi, in place: ``A`` (the caller's scratch copy of M22) is overwritten
        sym_eig_jacobi(A, w, V, A)


@njit(cache=True, inline="always")
def _log_time(log_times, log_counts, j, t):
    n = log_counts[j]
    if n < log_times.shape[1] and (n == 0 or log_times[j, n - 1] != t):
        log_times[j, n] = t
        log_counts[j] = n + 1


@njit(cache=True, inline="always")
def _clip_logged(tau, lim, t, record, log_stats, log_times, log_counts):
    """``tau`` clipped to the controller's limit ``lim``; a clip is counted and its time logged
    (the saturated slot of the controller log) when ``record``."""
    if abs(tau) > lim:
        if record:
            log_stats[LOG_SATURATED] += 1
            _log_time(log_times, log_counts, 2, t)
        tau = lim if tau > 0.0 else -lim
    return tau


@njit(cache=True, inline="always")
def control(t, q, qd, dm, ctx, work, record):
    """Base torque of the collocated PFL (eq. 44-45) at one state; logs when ``record``.

    The sampled robust law (``kinds.law == LAW_ROBUST``) is not evaluated here but once per sample by
    :func:`sample_robust` / :func:`robust_control` (the plans accept it only under a hold, where
    the right-hand side applies the held torque); keeping it out of this inlined law leaves the
    machine code of the collocated PFL's paths as it was (their results bit for bit)."""
    kinds, plant_data, ctrl_data, cf, ref_par, mats, log_stats, log_times, log_counts, state = ctx
    Mp, cp, Gp, Mc, cc, Gc, M22, w, V, hv = work
    nq = kinds.nq
    if kinds.law == 0:
        return 0.0
    if kinds.ctrl_same == 1:
        Mu, cu, Gu = Mp, cp, Gp  # the plant's terms, already evaluated by the caller
    else:
        model_terms(kinds.ctrl_model, q, qd, dm, ctrl_data, Mc, cc, Gc)
        Mu, cu, Gu = Mc, cc, Gc
    Kc = mats[MAT_K_CTRL]
    Dc = mats[MAT_D_CTRL]
    for i in range(nq):
        s = cu[i]
        for j in range(nq):
            s += Kc[i, j] * q[j] + Dc[i, j] * qd[j]
        hv[i] = s
    m = nq - 1
    for i in range(m):
        for j in range(m):
            M22[i, j] = Mu[i + 1, j + 1]
    _sym_eig(M22, w, V)
    w_max = max(abs(w[m - 1]), 2.2250738585072014e-308)
    lam = cf[CF_RCOND_TOL] * w_max
    schur = Mu[0, 0]
    bias = hv[0] + Gu[0]
    for k in range(m):
        y1 = 0.0
        y2 = 0.0
        for i in range(m):
            y1 += V[i, k] * Mu[0, i + 1]
            y2 += V[i, k] * (hv[i + 1] + Gu[i + 1])
        winv = w[k] / (w[k] * w[k] + lam * lam)
        schur -= winv * y1 * y1
        bias -= winv * y1 * y2
    rc = w[0] / w_max
    th, thd, thdd = reference(kinds.reference, ref_par, t)
    v = thdd + cf[CF_KD] * (thd - qd[0]) + cf[CF_KP] * (th - q[0])
    tau = schur * v + bias
    if record:
        log_stats[LOG_CALLS] += 1
        if rc < log_stats[LOG_MIN_RCOND]:
            log_stats[LOG_MIN_RCOND] = rc
            log_stats[LOG_T_MIN_RCOND] = t
        if rc < cf[CF_RCOND_WARN]:
            log_stats[LOG_NEAR] += 1
            _log_time(log_times, log_counts, 0, t)
            if rc < cf[CF_RCOND_TOL]:
                log_stats[LOG_DAMPED] += 1
                _log_time(log_times, log_counts, 1, t)
    tau = _clip_logged(tau, cf[CF_TORQUE_LIMIT], t, record, log_stats, log_times, log_counts)
    return tau


@njit(cache=True, inline="always")
def _base_response(M, c, G, q, qd, K, D, tau, Ms, x, nq):
    """``[M^-1 (e_0 tau - c - G - K q - D qd)]_0`` (``M`` kept, ``Ms`` and ``x (2 nq,)`` scratch):
    the operations of :func:`forward_single` with the input matrix ``e_0``; NaN on failure."""
    for i in range(nq):
        f = -c[i] - G[i]
        f += (1.0 if i == 0 else 0.0) * tau
        for j in range(nq):
            f -= K[i, j] * q[j] + D[i, j] * qd[j]
        x[nq + i] = f
        for j in range(nq):
            Ms[i, j] = M[i, j]
    if _chol_solve(Ms, x, nq) != 0:
        return math.nan
    for i in range(nq):
        if not math.isfinite(x[nq + i]):
            return math.nan
    return x[nq]


@njit(cache=True)
def robust_control(t, q, qd, dm, ctx, work, record):
    """One sample of :class:`rsip.control.robust.RobustPFL` (the same formulas, the same order):
    the collocated PFL with a disturbance observer on the base, its memory in ``ctx``'s ``state``.

    ``J, b`` of eq. (44) from two forward-dynamics solves of the controller's model
    (``[M^-1]_00 = 1 / J``), the observer update ``dhat += g (tau_{k-1} - b_{k-1} - J_{k-1} a_k -
    dhat)`` with ``a_k`` the base acceleration over the last interval, then ``tau = J_n v + b +
    dhat`` clipped by the controller's limit ``cf[CF_TORQUE_LIMIT]``, where ``v`` of eq. (45) carries the
    model-following term ``w^2 (e - e_m) + 2 w (ed - ed_m)`` (``w = state[ST_BANDWIDTH]``, the
    reference model's error ``e_m`` flowed by :func:`error_flow`). The same ``t`` again returns the held
    torque; NaN where the Python law raises (a singular mass matrix, a non-finite torque, time
    going back)."""
    kinds, plant_data, ctrl_data, cf, ref_par, mats, log_stats, log_times, log_counts, st = ctx
    Mp, cp, Gp, Mc, cc, Gc, M22, w, V, hv = work
    nq = kinds.nq
    if t == st[ST_T_PREV]:
        return st[ST_TAU_PREV]
    if not t > st[ST_T_PREV]:
        return math.nan
    model_terms(kinds.ctrl_model, q, qd, dm, ctrl_data, Mc, cc, Gc)  # ctrl_data is the plant's when ctrl_same
    Mu, cu, Gu, Ms = Mc, cc, Gc, Mp
    x = np.empty(2 * nq)
    a0 = _base_response(Mu, cu, Gu, q, qd, mats[MAT_K_CTRL], mats[MAT_D_CTRL], 0.0, Ms, x, nq)
    a1 = _base_response(Mu, cu, Gu, q, qd, mats[MAT_K_CTRL], mats[MAT_D_CTRL], 1.0, Ms, x, nq)
    gain = a1 - a0
    if not (gain > 0.0 and math.isfinite(gain)):
        return math.nan
    J = 1.0 / gain
    b = -a0 / gain
    thd_r = qd[0]
    n = st[ST_N]
    g = st[ST_GAIN]
    if n > 0.0 and g > 0.0:
        acc = (thd_r - st[ST_THD_PREV]) / (t - st[ST_T_PREV])
        d_meas = st[ST_TAU_PREV] - st[ST_B_PREV] - st[ST_J_PREV] * acc
        st[ST_DHAT] += g * (d_meas - st[ST_DHAT])
    mode = st[ST_INERTIA_MODE]
    if mode == 0.0:
        if n == 0.0:
            st[ST_J_INITIAL] = J
        J_n = st[ST_J_INITIAL]
    elif mode == 1.0:
        J_n = J
    else:
        J_n = st[ST_INERTIA]
    th, thd, thdd = reference(kinds.reference, ref_par, t)
    e0 = th - q[0]
    e1 = thd - thd_r
    v = thdd + cf[CF_KD] * e1 + cf[CF_KP] * e0
    w = st[ST_BANDWIDTH]
    if w > 0.0:
        if n == 0.0:
            em, emd = e0, e1
        else:
            hs = t - st[ST_T_PREV]
            p00, p01, p10, p11 = error_flow_jit(cf[CF_KP], cf[CF_KD], hs)
            em0, emd0 = st[ST_EM], st[ST_EMD]
            r, rd, rdd = st[ST_REF], st[ST_REFD], st[ST_REFDD]
            em = p00 * em0 + p01 * emd0 + (th - (r + rd * hs + 0.5 * rdd * hs * hs))
            emd = p10 * em0 + p11 * emd0 + (thd - (rd + rdd * hs))
        v += w * w * (e0 - em) + 2.0 * w * (e1 - emd)
        st[ST_EM] = em
        st[ST_EMD] = emd
        st[ST_REF] = th
        st[ST_REFD] = thd
        st[ST_REFDD] = thdd
    tau = J_n * v + b + st[ST_DHAT]
    if not math.isfinite(tau):
        return math.nan
    tau = _clip_logged(tau, cf[CF_TORQUE_LIMIT], t, record, log_stats, log_times, log_counts)
    if record:
        log_stats[LOG_CALLS] += 1
    st[ST_THD_PREV] = thd_r
    st[ST_J_PREV] = J_n
    st[ST_B_PREV] = b
    st[ST_T_PREV] = t
    st[ST_TAU_PREV] = tau
    st[ST_N] = n + 1.0
    return tau


@njit(cache=True)
def rhs(t, y, dy, ctx, work):
    """``dy = f(t, y)`` of the closed loop; returns a status code (0 ok)."""
    kinds, plant_data, ctrl_data, cf, ref_par, mats, log_stats, log_times, log_counts, state = ctx
    Mp, cp, Gp, Mc, cc, Gc, M22, w, V, hv = work
    nq = kinds.nq
    for i in range(2 * nq + 2):
        if not math.isfinite(y[i]):
            return 2
    q = y[0:nq]
    qd = y[nq:2 * nq]
    dm = payload(cf, t)
    model_terms(kinds.plant, q, qd, dm, plant_data, Mp, cp, Gp)
    if cf[CF_HOLD] != 0.0:
        tau = cf[CF_TAU_HELD]
    else:
        tau = saturate(control(t, q, qd, dm, ctx, work, True), cf[CF_TAU_MAX])
    if not math.isfinite(tau):
        return 2
    Kp = mats[MAT_K]
    Dp = mats[MAT_D]
    a0 = mats[MAT_INPUT][0]
    w_in = 0.0
    w_d = 0.0
    for i in range(nq):
        f = a0[i] * tau - cp[i] - Gp[i]
        dq = 0.0
        for j in range(nq):
            f -= Kp[i, j] * q[j] + Dp[i, j] * qd[j]
            dq += Dp[i, j] * qd[j]
        dy[nq + i] = f
        w_in += a0[i] * tau * qd[i]
        w_d += qd[i] * dq
        dy[i] = qd[i]
    st = _chol_solve(Mp, dy, nq)  # overwrites Mp: the controller is done with it
    if st != 0:
        return st
    dy[2 * nq] = w_in
    dy[2 * nq + 1] = w_d
    for i in range(nq, 2 * nq + 2):
        if not math.isfinite(dy[i]):
            return 2
    return 0


@njit(cache=True, inline="always")  # called by the sampled loop only: no compile of its own
def sample_input(t, y, ctx, work):
    """Sample the compiled controller at ``t`` on the state ``y`` (logging it), saturate it by the
    plant's limit and hold it (``cf[CF_TAU_HELD]``); returns the held torque (NaN: not finite)."""
    kinds, plant_data, ctrl_data, cf, ref_par, mats, log_stats, log_times, log_counts, state = ctx
    Mp, cp, Gp, Mc, cc, Gc, M22, w, V, hv = work
    nq = kinds.nq
    q = y[0:nq]
    qd = y[nq:2 * nq]
    dm = payload(cf, t)
    if kinds.law != 0 and kinds.ctrl_same == 1:
        model_terms(kinds.plant, q, qd, dm, plant_data, Mp, cp, Gp)
    tau = saturate(control(t, q, qd, dm, ctx, work, True), cf[CF_TAU_MAX])
    if not math.isfinite(tau):
        tau = math.nan
    cf[CF_TAU_HELD] = tau
    return tau


@njit(cache=True, inline="always")  # as sample_input
def sample_robust(t, y, ctx, work):
    """:func:`sample_input` for the sampled robust law (``kinds.law == LAW_ROBUST``): one sample of
    :func:`robust_control` on the state ``y``, saturated by the plant's limit and held."""
    kinds, plant_data, ctrl_data, cf, ref_par, mats, log_stats, log_times, log_counts, state = ctx
    nq = kinds.nq
    tau = saturate(robust_control(t, y[0:nq], y[nq:2 * nq], payload(cf, t), ctx, work, True), cf[CF_TAU_MAX])
    if not math.isfinite(tau):
        tau = math.nan
    cf[CF_TAU_HELD] = tau
    return tau


@njit(cache=True, inline="always")
def _chol_solve(M, dy, nq):
    """Solve ``M x = dy[nq:2nq]`` in place by Cholesky (``M`` is overwritten), with the
    ``rsip.models.base.solve_spd`` checks: not positive definite or ``rcond < 1e-13`` -> 3."""
    for j in range(nq):
        s = M[j, j]
        for k in range(j):
            s -= M[j, k] * M[j, k]
        if not s > 0.0:
            return 3
        d = math.sqrt(s)
        M[j, j] = d
        for i in range(j + 1, nq):
            s2 = M[i, j]
            for k in range(j):
                s2 -= M[i, k] * M[j, k]
            M[i, j] = s2 / d
    dmin = M[0, 0]
    dmax = M[0, 0]
    for j in range(1, nq):
        dmin = min(dmin, M[j, j])
        dmax = max(dmax, M[j, j])
    if not (dmin / dmax) ** 2 > SINGULAR_RCOND:
        return 3
    for i in range(nq):
        s = dy[nq + i]
        for k in range(i):
            s -= M[i, k] * dy[nq + k]
        dy[nq + i] = s / M[i, i]
    for i in range(nq - 1, -1, -1):
        s = dy[nq + i]
        for k in range(i + 1, nq):
            s -= M[k, i] * dy[nq + k]
        dy[nq + i] = s / M[i, i]
    return 0


@njit(cache=True)
def post(t_out, Y, n, ctx, work, tau_out, kin, pot, tip):
    """Applied input (NaN under a hold), kinetic and potential energy (and, for CP, the tip
    ``(n, 2)``; NaN otherwise) at the first ``n`` samples (no controller logging)."""
    kinds, plant_data, ctrl_data, cf, ref_par, mats, log_stats, log_times, log_counts, state = ctx
    Mp, cp, Gp, Mc, cc, Gc, M22, w, V, hv = work
    nq = kinds.nq
    Kp = mats[MAT_K]
    extra = np.empty(3)
    for s in range(n):
        q = Y[s, 0:nq].copy()
        qd = Y[s, nq:2 * nq].copy()
        dm = payload(cf, t_out[s])
        if kinds.plant == 0:
            _cp.terms_extra(q, qd, dm, plant_data, Mp, cp, Gp, extra)
        else:
            _sp.terms(q, qd, dm, plant_data, Mp, cp, Gp)
            extra[0] = _sp.gravity_potential(q, dm, plant_data)
            extra[1] = math.nan
            extra[2] = math.nan
        Mp[0, 0] += plant_data.hub_inertia
        if cf[CF_HOLD] != 0.0:
            tau_out[s] = math.nan  # the held inputs: the caller fills them in
        else:
            tau_out[s] = saturate(control(t_out[s], q, qd, dm, ctx, work, False), cf[CF_TAU_MAX])
        e = 0.0
        u = 0.0
        for i in range(nq):
            for j in range(nq):
                e += qd[i] * Mp[i, j] * qd[j]
                u += q[i] * Kp[i, j] * q[j]
        kin[s] = 0.5 * e
        pot[s] = extra[0] + 0.5 * u
        tip[s, 0] = extra[1]
        tip[s, 1] = extra[2]


@njit(cache=True, inline="always")  # inlined: its own library would re-optimise both kernels once more
def _forward_one(kind, data, q, qd, tau, dm, A, K, D, M, c, G, x):
    nq = q.shape[0]
    model_terms(kind, q, qd, dm, data, M, c, G)
    for i in range(nq):
        f = -c[i] - G[i]
        for j in range(tau.shape[0]):
            f += A[i, j] * tau[j]
        for j in range(nq):
            f -= K[i, j] * q[j] + D[i, j] * qd[j]
        x[nq + i] = f
    st = _chol_solve(M, x, nq)
    if st == 0:
        for i in range(nq):
            if not math.isfinite(x[nq + i]):
                st = 2
    return st


@njit(cache=True, nogil=True)  # no GIL: rsip.fast.dispatch runs row blocks of a large batch in threads
def forward_batch(kind, data, Q, QD, T, DM, A, K, D, out):
    """``qdd`` for each row (eq. 9/25); returns the first failing row, or -1."""
    n, nq = Q.shape
    M = np.empty((nq, nq))
    c = np.empty(nq)
    G = np.empty(nq)
    x = np.empty(2 * nq)
    for s in range(n):
        if _forward_one(kind, data, Q[s], QD[s], T[s], DM[s], A, K, D, M, c, G, x) != 0:
            return s
        for i in range(nq):
            out[s, i] = x[nq + i]
    return -1


@njit(cache=True)
def forward_single(kind, data, q, qd, tau, dm, A, K, D, out):
    """``qdd`` of one state into ``out``; returns a status code (0 ok)."""
    nq = q.shape[0]
    M = np.empty((nq, nq))
    c = np.empty(nq)
    G = np.empty(nq)
    x = np.empty(2 * nq)
    st = _forward_one(kind, data, q, qd, tau, dm, A, K, D, M, c, G, x)
    for i in range(nq):
        out[i] = x[nq + i]
    return st
