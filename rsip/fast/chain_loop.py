"""A compiled controller driving the MuJoCo chain: one call per control sample.

:meth:`rsip.mujoco.Chain.simulate` steps MuJoCo from Python (``mj_step1`` / ``mj_step2``); at
each control sample it calls :func:`measured_control`, which fits the reduced coordinates of the
chain's joint state (the measurement of :class:`rsip.mujoco.Measurement`: the least-squares fit
``q = [qpos_0, fit @ qpos_1:] + noise``, the same for the velocities) and evaluates the
controller's law with :func:`rsip.fast.closed_loop.control` -- the compiled law of the Radau
backend (the collocated PFL, or the sampled robust PFL with its state in the context), with the
context built as :func:`rsip.sim.compiled.compiled_plan` builds it. The controller's model is
never the plant here (``ctrl_same = 0``): the chain has no compiled model, so the context's plant
slot is an empty tuple.

The cost of a call is mostly numba unboxing its array arguments (~0.1-0.2 us each): the law's
scratch arrays are therefore made inside the call (:func:`scratch`, the layout of
:func:`rsip.sim.compiled._work`, checked by the tests) and the plant slot stays empty.

:func:`chain_plan` asks the controller for its compiled form (the protocol of
:mod:`rsip.control.base`) and raises :class:`~rsip.errors.UnsupportedModel` naming what it does not
cover; the chain then calls the controller's Python law.

The native loop. :func:`run_steps` is the whole closed loop of
:meth:`rsip.mujoco.Chain.simulate` in compiled code: it steps MuJoCo itself by calling
libmujoco's C functions (``mj_step1``, ``mj_step2``, and ``mj_factorM`` / ``mj_solveM`` for the
chain's exact PFL) as external symbols of the machine code, holds the input between samples,
saturates and checks it, records the output samples and watches MuJoCo's warning counters and
the state's finiteness -- the statements of the Python loop, in its order, so that both give the
same numbers bit for bit. It runs without the GIL (``nogil``): chains of a batch
(:func:`rsip.mujoco.simulate_batch`) step in parallel threads. It returns to Python every chunk
of steps (progress, Ctrl-C) and when it stops early, with a status code (:data:`STOP_TEXT`).
:func:`load_library` makes the bindings' own libmujoco (one instance: the same global warning
handler) resolvable by name before any of this compiles or loads from the cache.
"""

from __future__ import annotations

import glob
import math
import os
from dataclasses import dataclass

import numpy as np
from numba import njit, types

from rsip.errors import UnsupportedModel
from rsip.fast import closed_loop, layout
from rsip.fast.layout import KernelData, Kinds, LawContext, Work

__all__ = ["STOP_TEXT", "ChainPlan", "block_sums", "chain_plan", "dummy_ctx", "load_library", "measured_control",
           "native_available", "output_energies", "run_steps", "scratch"]


@njit(cache=True, inline="always")
def scratch(nq):
    """The work arrays of :func:`rsip.fast.closed_loop.control` for ``nq`` coordinates."""
    m = max(nq - 1, 1)
    return Work(np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq), np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq),
                np.zeros((m, m)), np.zeros(m), np.zeros((m, m)), np.zeros(nq))


@njit(cache=True)
def measured_control(t, qpos, qvel, fit, noise, dm, ctx, q, qd):
    """Base torque of the compiled law at the measured state (logged in ``ctx``).

    ``qpos, qvel (N,)`` the chain's joint state, ``fit (n, N - 1)``, ``noise (2, 1 + n)`` the
    sample's ``[dq, dqd]``; ``q, qd (1 + n,)`` receive the measurement."""
    return _measured_law(t, qpos, qvel, fit, noise, dm, ctx, q, qd, scratch(q.shape[0]))


@njit(cache=True, inline="always")
def _measured_law(t, qpos, qvel, fit, noise, dm, ctx, q, qd, work):
    """:func:`measured_control` with its work arrays (:func:`scratch`) given: the native loop
    makes them once per run (each call overwrites what it reads)."""
    nq = q.shape[0]
    nh = qpos.shape[0] - 1
    q[0] = qpos[0] + noise[0, 0]
    qd[0] = qvel[0] + noise[1, 0]
    for i in range(nq - 1):
        s = 0.0
        sd = 0.0
        for j in range(nh):
            s += fit[i, j] * qpos[j + 1]
            sd += fit[i, j] * qvel[j + 1]
        q[i + 1] = s + noise[0, i + 1]
        qd[i + 1] = sd + noise[1, i + 1]
    if ctx.kinds.law == layout.LAW_ROBUST:  # the sampled robust law, its state in ctx.state
        # the controller's data in the plant slot (never read: ctrl_same = 0) gives the context
        # the type of the integrator's: the sampled robust law is one compile for both
        law = LawContext(ctx.kinds, ctx.ctrl, ctx.ctrl, ctx.cf, ctx.ref_par, ctx.mats, ctx.log_stats, ctx.log_times,
                         ctx.log_counts, ctx.state)
        return closed_loop.robust_control(t, q, qd, dm, law, work, True)
    return closed_loop.control(t, q, qd, dm, ctx, work, True)


@dataclass(frozen=True)
class _ReducedView:
    """What a controller's ``compiled_form(plant)`` is told of the chain: its measured ``nq``."""

    nq: int


@dataclass(frozen=True, eq=False)
class ChainPlan:
    """The compiled law of one run: ``ctx`` (its ``state`` fresh for this run) and
    the measurement buffers ``q, qd`` of :func:`measured_control`, and the controller's
    ``on_finish`` and ``on_state`` (or None)."""

    ctx: LawContext
    q: np.ndarray
    qd: np.ndarray
    on_finish: object
    on_state: object = None

    def scratch_ctx(self) -> LawContext:
        """``ctx`` with fresh copies of what a call writes (log and state): for a warm-up call
        that must leave the run's own context untouched."""
        return self.ctx._replace(log_stats=self.ctx.log_stats.copy(), log_times=np.zeros((3, 1)),
                                 log_counts=np.zeros(3, dtype=np.int64), state=self.ctx.state.copy())

    def finish(self) -> None:
        """Hand the controller what its compiled law met (its log and, for a sampled law, its state)."""
        if self.on_finish is not None:
            self.on_finish(self.ctx.log_stats, self.ctx.log_times, self.ctx.log_counts)
        if self.on_state is not None:
            self.on_state(self.ctx.state.copy())


def chain_plan(controller, nq: int) -> ChainPlan:
    """The compiled form of ``controller`` seeing ``nq`` reduced coordinates of the chain, or
    UnsupportedModel saying why there is none."""
    from rsip import fast

    if not fast.available():
        raise UnsupportedModel("numba is not importable")
    ask = getattr(controller, "compiled_form", None)
    if ask is None:
        raise UnsupportedModel(f"controller {type(controller).__name__} has no compiled form")
    form = ask(_ReducedView(int(nq)))
    laws, refs = closed_loop.LAW_KINDS, closed_loop.REFERENCE_KINDS
    if form.law not in laws:
        raise UnsupportedModel(f"control law {form.law!r} has no compiled kernel (known: {', '.join(laws)})")
    c_mkind, c_data = form.model
    Kc, Dc = (np.asarray(a, dtype=float) for a in (form.K, form.D))
    if Kc.shape != (nq, nq) or Dc.shape != (nq, nq):
        raise ValueError(f"controller model has nq = {Kc.shape[0]}, the measurement gives {nq}")
    r_name, ref_par = form.reference
    if r_name not in refs:
        raise UnsupportedModel(f"reference law {r_name!r} has no compiled kernel (known: {', '.join(refs)})")
    cf = np.zeros(layout.CF_SIZE)  # the payload slots unused: dm is passed
    cf[layout.CF_GAINS] = form.gains()
    kinds = Kinds(plant=int(c_mkind), law=int(laws[form.law]), ctrl_model=int(c_mkind), ctrl_same=0,
                  reference=int(refs[r_name]), nq=int(nq))
    mats = np.zeros((layout.MAT_SIZE, nq, nq))
    mats[layout.MAT_K_CTRL], mats[layout.MAT_D_CTRL] = Kc, Dc
    mats[layout.MAT_INPUT, 0, 0] = 1.0
    log_stats, log_times, log_counts = layout.fresh_log(form.log_capacity)
    ctx = LawContext(kinds=kinds, plant=(), ctrl=c_data, cf=cf, ref_par=np.asarray(ref_par, dtype=float), mats=mats,
                     log_stats=log_stats, log_times=log_times, log_counts=log_counts, state=closed_loop.law_state(form))
    return ChainPlan(ctx=ctx, q=np.zeros(nq), qd=np.zeros(nq), on_finish=form.on_finish, on_state=form.on_state)


def dummy_ctx(nq: int) -> LawContext:
    """A context of :func:`measured_control`'s type with no law (``kinds.law = 0``): what
    :func:`run_steps` is given when it runs the exact PFL or no input (one compile for all modes)."""
    kinds = Kinds(plant=0, law=0, ctrl_model=0, ctrl_same=0, reference=0, nq=int(nq))
    data = KernelData(np.zeros(1), np.zeros(1, dtype=np.int64), *(np.zeros((1, 1)) for _ in range(6)), hub_inertia=0.0)
    _, log_times, log_counts = layout.fresh_log(1)
    return LawContext(kinds=kinds, plant=(), ctrl=data, cf=np.zeros(layout.CF_SIZE), ref_par=np.zeros(1),
                      mats=np.zeros((layout.MAT_SIZE, nq, nq)), log_stats=np.zeros(layout.LOG_SIZE), log_times=log_times,
                      log_counts=log_counts, state=closed_loop.law_state(None))


# --- the native loop ---------------------------------------------------------------------------
_lib: dict = {}


def _library_path() -> str | None:
    """The libmujoco file beside the ``mujoco`` package (the one its bindings load), or None."""
    try:
        import mujoco
    except Exception:  # pragma: no cover - mujoco is a dependency
        return None
    pkg = os.path.dirname(os.path.realpath(mujoco.__file__))
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        found = sorted(p for p in glob.glob(os.path.join(pkg, pattern)) if "filament" not in os.path.basename(p))
        if found:
            return found[-1]
    return None


_SYMBOLS = ("mj_step1", "mj_step2", "mj_factorM", "mj_solveM", "mj_fwdPosition", "mj_energyPos", "mj_energyVel")


def load_library() -> bool:
    """Make libmujoco's functions resolvable by name for the compiled code (once per process):
    ``llvmlite.binding.load_library_permanently`` of the library of the installed ``mujoco``
    package (the instance its Python bindings use). True when every symbol :func:`run_steps`
    calls is found."""
    ok = _lib.get("ok")
    if ok is None:
        ok = False
        path = _library_path()
        if path is not None:
            try:
                import llvmlite.binding as llvm

                llvm.load_library_permanently(path)
                ok = all(llvm.address_of_symbol(name) for name in _SYMBOLS)
            except Exception:  # noqa: BLE001 - no native loop; the chain's Python loop runs
                ok = False
        _lib.update(ok=ok, path=path)
    return ok


def native_available() -> bool:
    """Whether :func:`run_steps` can run (numba and libmujoco's symbols): :func:`load_library`."""
    return load_library()


_PTR2 = types.void(types.uintp, types.uintp)
_mj_step1 = types.ExternalFunction("mj_step1", _PTR2)
_mj_step2 = types.ExternalFunction("mj_step2", _PTR2)
_mj_factorM = types.ExternalFunction("mj_factorM", _PTR2)
_mj_fwdPosition = types.ExternalFunction("mj_fwdPosition", _PTR2)
_mj_energyPos = types.ExternalFunction("mj_energyPos", _PTR2)
_mj_energyVel = types.ExternalFunction("mj_energyVel", _PTR2)
_mj_solveM = types.ExternalFunction("mj_solveM", types.void(types.uintp, types.uintp, types.uintp, types.uintp,
                                                            types.int32))

# run_steps' configuration: integer slots of ``ip``, float slots of ``fp``, state slots of ``st`` / ``ist``
(IP_NSTEPS, IP_HOLD, IP_EVERY, IP_BLOCK, IP_MODE, IP_CHECKED, IP_VARYING, IP_DISCRETE, IP_PAYLOAD, IP_WARN0,
 IP_NOISY) = range(11)
IP_SIZE = 11
FP_H, FP_TAU_MAX, FP_TAU_BOUND, FP_KP, FP_KD, FP_D2 = range(6)
FP_SIZE = 6
ST_TAU, ST_WORK, ST_DISS, ST_DM = range(4)
IST_K, IST_J, IST_OUT, IST_SAT = range(4)
MODE_OPEN, MODE_LAW, MODE_EXACT = 0, 1, 2
"""``ip[IP_MODE]``: no input, the compiled law of :func:`measured_control`, the chain's exact PFL."""

STOP_RUNNING, STOP_DONE, STOP_TAU_NONFINITE, STOP_TAU_BOUND, STOP_WARNED_OUT, STOP_NONFINITE, STOP_WARNED_STEP = range(7)
STOP_TEXT = {STOP_RUNNING: "chunk done", STOP_DONE: "finished", STOP_TAU_NONFINITE: "non-finite controller torque",
             STOP_TAU_BOUND: "torque outside the validated range", STOP_WARNED_OUT: "MuJoCo warned (output sample)",
             STOP_NONFINITE: "non-finite state", STOP_WARNED_STEP: "MuJoCo warned (step)"}
"""The status codes of :func:`run_steps`."""


@njit(cache=True, inline="always")
def _block_sums(tbuf, vbuf, j, damping):
    dw = 0.0
    dd = 0.0
    n = vbuf.shape[1]
    for i in range(j):
        dw += tbuf[i] * vbuf[i, 0]
        r = 0.0
        for c in range(n):
            r += vbuf[i, c] * vbuf[i, c] * damping[c]
        dd += r
    return dw, dd


@njit(cache=True)
def block_sums(tbuf, vbuf, j, damping):
    """``(sum_i tbuf_i vbuf_i0, sum_i vbuf_i . D vbuf_i)`` over the first ``j`` buffered steps, in
    index order (the work and dissipation sums of the chain's loops, Python and native alike)."""
    return _block_sums(tbuf, vbuf, j, damping)


@njit(cache=True, inline="always")
def _warned(warn, warn0):
    s = 0
    for i in range(warn.shape[0]):
        s += warn[i]
    return s > warn0


@njit(cache=True, inline="always")
def _exact_pfl(m, d, v, M, metric, saved, passive, bias, qvel, h_stiff, discrete, x, y):
    """:meth:`rsip.mujoco.Chain.pfl_torque` (eq. 44 with the integrator's metric), statement for
    statement: factor ``M + h D`` (``+ h^2 K``) with ``mj_factorM``, restore ``M``, solve for
    ``[f, e_0]`` with ``mj_solveM``."""
    for i in range(M.shape[0]):
        saved[i] = M[i]
        M[i] = M[i] + metric[i]
    _mj_factorM(m, d)
    for i in range(M.shape[0]):
        M[i] = saved[i]
    for i in range(y.shape[1]):
        y[0, i] = passive[i] - bias[i]
    if discrete:
        for i in range(y.shape[1]):
            y[0, i] = y[0, i] - h_stiff[i] * qvel[i]
    _mj_solveM(m, d, x.ctypes.data, y.ctypes.data, 2)
    return (v - x[0, 0]) / x[1, 0]


@njit(cache=True, nogil=True, error_model="numpy")
def run_steps(k_end, ptr, ip, fp, st, ist, qpos, qvel, ctrl, warn, body_mass, body_inertia,
              M, passive, bias, damping, metric, saved, h_stiff, px, py,
              fit, noise, ctx, qbuf, qdbuf, ref, ref0, dms, dm0,
              rec_qpos, rec_qvel, rec, vbuf, tbuf):
    """Steps ``ist[IST_K] .. k_end - 1`` of the chain's closed loop (the loop of
    :meth:`rsip.mujoco.Chain.simulate`, step ``k`` at ``t = k h``); returns a status of
    :data:`STOP_TEXT` and leaves the loop's state in ``st`` / ``ist`` (``ist[IST_K]`` the step it
    stopped at: the next to run after a chunk, the failing one otherwise).

    ``ptr = [mjModel*, mjData*]``; ``qpos .. bias`` views into that mjData / mjModel (``warn`` the
    warning counters); ``ref (., 3)`` the exact PFL's reference ``(th, thd, thdd)`` at steps
    ``ref0 ..``, ``dms`` the payload at steps ``dm0 ..`` (when it varies); ``rec*`` the output
    arrays, ``vbuf, tbuf`` the work/dissipation buffer of ``ip[IP_BLOCK]`` steps."""
    m = ptr[0]
    d = ptr[1]
    n_steps = ip[IP_NSTEPS]
    hold = ip[IP_HOLD]
    every = ip[IP_EVERY]
    block = ip[IP_BLOCK]
    mode = ip[IP_MODE]
    checked = ip[IP_CHECKED] != 0
    varying = ip[IP_VARYING] != 0
    discrete = ip[IP_DISCRETE] != 0
    pb = ip[IP_PAYLOAD]
    warn0 = ip[IP_WARN0]
    noisy = ip[IP_NOISY] != 0
    hstep = fp[FP_H]
    tau_max = fp[FP_TAU_MAX]
    tau_bound = fp[FP_TAU_BOUND]
    kp = fp[FP_KP]
    kd = fp[FP_KD]
    D2 = fp[FP_D2]
    tau = st[ST_TAU]
    work = st[ST_WORK]
    diss = st[ST_DISS]
    dm = st[ST_DM]
    k = ist[IST_K]
    j = ist[IST_J]
    i_out = ist[IST_OUT]
    n_sat = ist[IST_SAT]
    nv = qpos.shape[0]
    law_work = scratch(qbuf.shape[0])  # the law's work arrays, once per call
    status = STOP_RUNNING
    while k < k_end:
        t = k * hstep
        if varying and k > 0:
            dm = dms[k - dm0]
            body_mass[pb] = dm
            inertia = dm * D2 / 12.0
            body_inertia[pb, 0] = inertia
            body_inertia[pb, 1] = inertia
            body_inertia[pb, 2] = inertia
        _mj_step1(m, d)
        if k % hold == 0:
            if mode == MODE_LAW:
                row = noise[k // hold] if noisy else noise[0]
                tau = _measured_law(t, qpos, qvel, fit, row, dm, ctx, qbuf, qdbuf, law_work)
            elif mode == MODE_EXACT:
                r = k - ref0
                v = ref[r, 2] + kd * (ref[r, 1] - qvel[0]) + kp * (ref[r, 0] - qpos[0])
                tau = _exact_pfl(m, d, v, M, metric, saved, passive, bias, qvel, h_stiff, discrete, px, py)
            else:
                tau = 0.0
            if checked and not math.isfinite(tau):
                status = STOP_TAU_NONFINITE
                break
            if tau > tau_max:
                tau = tau_max
                n_sat += 1
            elif tau < -tau_max:
                tau = -tau_max
                n_sat += 1
            if tau > tau_bound or tau < -tau_bound:
                status = STOP_TAU_BOUND
                break
        if k % every == 0 or k == n_steps:
            if _warned(warn, warn0):
                status = STOP_WARNED_OUT
                break
            sp = 0.0
            sv = 0.0
            for i in range(nv):
                sp += qpos[i]
                sv += qvel[i]
            if not (math.isfinite(sp) and math.isfinite(sv)):
                status = STOP_NONFINITE
                break
            if j:
                dw, dd = _block_sums(tbuf, vbuf, j, damping)
                work += dw
                diss += dd
                j = 0
            for i in range(nv):
                rec_qpos[i_out, i] = qpos[i]
                rec_qvel[i_out, i] = qvel[i]
            rec[i_out, 0] = t
            rec[i_out, 1] = tau
            rec[i_out, 2] = dm
            rec[i_out, 3] = hstep * work
            rec[i_out, 4] = hstep * diss
            i_out += 1
            if k == n_steps:
                status = STOP_DONE
                k += 1
                break
        ctrl[0] = tau
        _mj_step2(m, d)
        if _warned(warn, warn0):
            status = STOP_WARNED_STEP
            break
        for i in range(nv):
            vbuf[j, i] = qvel[i]
        tbuf[j] = tau
        j += 1
        if j == block:
            dw, dd = _block_sums(tbuf, vbuf, j, damping)
            work += dw
            diss += dd
            j = 0
        k += 1
    st[ST_TAU] = tau
    st[ST_WORK] = work
    st[ST_DISS] = diss
    st[ST_DM] = dm
    ist[IST_K] = k
    ist[IST_J] = j
    ist[IST_OUT] = i_out
    ist[IST_SAT] = n_sat
    return status


@njit(cache=True, nogil=True)
def output_energies(ptr, qpos, qvel, energy, site_xpos, tip_site, body_mass, body_inertia, pb, D2, varying,
                    rec_qpos, rec_qvel, dm_rec, kin, pot, tip):
    """MuJoCo's kinetic and potential energies and the tip of each output sample on a scratch
    mjData (``ptr = [mjModel*, mjData*]``, ``qpos .. site_xpos`` its views): what
    :meth:`rsip.mujoco.Chain.energy` computes per sample (``mj_fwdPosition``, ``mj_energyPos``,
    ``mj_energyVel``), with the payload of each sample written first when it varies."""
    m = ptr[0]
    d = ptr[1]
    nv = qpos.shape[0]
    for i in range(rec_qpos.shape[0]):
        if varying:
            dm = dm_rec[i]
            body_mass[pb] = dm
            inertia = dm * D2 / 12.0
            body_inertia[pb, 0] = inertia
            body_inertia[pb, 1] = inertia
            body_inertia[pb, 2] = inertia
        for c in range(nv):
            qpos[c] = rec_qpos[i, c]
            qvel[c] = rec_qvel[i, c]
        _mj_fwdPosition(m, d)
        _mj_energyPos(m, d)
        _mj_energyVel(m, d)
        kin[i] = energy[1]
        pot[i] = energy[0]
        tip[i, 0] = site_xpos[tip_site, 0]
        tip[i, 1] = site_xpos[tip_site, 1]
