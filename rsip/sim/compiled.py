"""The compiled simulation backend of :func:`rsip.simulate`: which runs it covers, and the run.

:func:`rsip.simulate` calls :func:`simulate_compiled` for ``backend="compiled"``, or for
``backend="auto"`` (the default) whenever :func:`compiled_plan` accepts the run. The backend
asks each object for its compiled form; it never inspects types or private attributes:

* plant: ``model.regularized.compiled_kernel()`` (:meth:`~rsip.models.base.DynamicsModel.compiled_form`:
  CP on the quadrature route, planar SP);
* controller: none (zero input) or one with ``compiled_form(plant)`` (the protocol of
  :mod:`rsip.control.base`; :class:`~rsip.control.CollocatedPFL` has one, and so has the sampled
  :class:`~rsip.control.robust.RobustPFL`, whose law runs only under a hold; their reference asks
  ``reference.compiled_form()``);
* payload: ``None``, a constant, or one with ``compiled_form()``
  (:class:`~rsip.control.payload.SigmoidPayload`);
* no ``events``; ``method="Radau"``.

Under a zero-order hold (``control_period=T``) a compiled controller runs the whole sampled loop
in compiled code (:func:`rsip.fast.radau.integrate_sampled`); a controller without a compiled
form (a Python sampled controller) is called from Python once per sample and the compiled
integrator does each sample's segment with the torque held. The plant's torque limit
(``params.tau_max``) and hub inertia (``params.J_r``, in the kernel data) apply on every path.

Anything else runs under scipy's integrators (``auto``) or is refused with the reason
(``compiled``). This module imports no model or controller class (only the sampling instants of
the controller protocol, :func:`rsip.control.base.hold_grid`) and not :mod:`rsip.sim.api`, which
imports it; the kernels of :mod:`rsip.fast` import nothing from here.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rsip._check import grown, pace_exceeded, stall_message, torque_bound
from rsip.control.base import held_at, hold_grid
from rsip.errors import NumericalError, SimulationError, UnsupportedModel
from rsip.fast import closed_loop, compile_notice, layout, radau
from rsip.fast.layout import KernelData, KernelForm, Kinds, LawContext, Work
from rsip.sim.trajectory import Trajectory

__all__ = ["CompiledPlan", "compiled_plan", "simulate_compiled", "PAUSE_STEPS", "SAMPLED_CHUNK", "SAMPLED_PAUSE_STEPS"]


def _kernel_of(model, what: str) -> KernelForm:
    ask = getattr(model, "compiled_kernel", None)
    if ask is None:
        raise UnsupportedModel(f"{what} {type(model).__name__} has no compiled form")
    return ask()


def _payload_code(payload, params) -> np.ndarray:
    """``[kind, dm, m_obj, rate, t_act]``: the payload's slots of ``cf`` (``rsip.fast.layout.CF_PAYLOAD``)."""
    if payload is None:
        return np.array([0.0, params.dm, 0.0, 0.0, 0.0])
    if callable(payload):
        form = getattr(payload, "compiled_form", None)
        if form is None:
            raise UnsupportedModel(f"payload {type(payload).__name__} is a Python callable without a compiled form "
                                   "(rsip.control.payload.SigmoidPayload has one)")
        name, par = form()
        if name not in closed_loop.PAYLOAD_KINDS:
            raise UnsupportedModel(f"payload law {name!r} has no compiled kernel "
                                   f"(known: {', '.join(closed_loop.PAYLOAD_KINDS)})")
        m_obj, a, t_act = (float(v) for v in par)
        return np.array([float(closed_loop.PAYLOAD_KINDS[name]), 0.0, m_obj, a, t_act])
    dm = float(payload)
    if not (math.isfinite(dm) and params.m + dm >= 0.0):
        raise ValueError(f"dm = {dm} makes the tip mass negative or non-finite (m = {params.m})")
    return np.array([0.0, dm, 0.0, 0.0, 0.0])


def _same_data(a: KernelData, b: KernelData) -> bool:
    return a.hub_inertia == b.hub_inertia and all(x.shape == y.shape and np.array_equal(x, y)
                                                  for x, y in zip(a[:8], b[:8]))


@dataclass(frozen=True, eq=False)
class CompiledPlan:
    """What :func:`compiled_plan` found a run to need: the compiled context's parts (``kinds``,
    the plant's and the controller model's kernel data, ``cf``, ``ref_par``, ``mats``, the law's
    initial ``state``: :class:`rsip.fast.layout.LawContext`), the run's sizes and objects, and
    what the run hands back to the controller (``on_finish``, ``on_state``)."""

    kinds: Kinds
    plant_data: KernelData
    ctrl_data: KernelData
    cf: np.ndarray
    ref_par: np.ndarray
    mats: np.ndarray
    nq: int
    nu: int
    dyn: object
    """The integrated model (``model.regularized``)."""
    payload: object
    log_capacity: int
    on_finish: Callable | None
    hold: bool
    state: np.ndarray
    on_state: Callable | None
    python_controller: object
    """A controller without a compiled form, called from Python once per sample (or None)."""
    controller_name: str
    held: tuple | None = None
    """``(times, torques, period)`` of the samples a held run applied (set after the run)."""


def compiled_plan(model, *, controller=None, payload=None, events=(), method: str = "Radau",
                  hold: bool = False) -> CompiledPlan:
    """Everything the compiled run needs, or UnsupportedModel naming what it does not cover.

    ``hold``: the run has a zero-order hold; a controller without a compiled form is then run
    from Python once per sample (``plan.python_controller``) instead of being refused."""
    from rsip import fast

    if not fast.available():
        raise UnsupportedModel("numba is not importable")
    if method != "Radau":
        raise UnsupportedModel(f"the compiled integrator is Radau IIA; method={method!r} runs under scipy's "
                               "integrators")
    if events:
        raise UnsupportedModel("event functions are Python callables: they run under scipy's integrators")
    dyn = model.regularized
    p_kind, p_data = _kernel_of(dyn, "model")
    nq = dyn.nq
    A = np.asarray(dyn.input_matrix(), dtype=float)
    if not np.allclose(A[:, 0], np.eye(nq)[0]):
        raise UnsupportedModel("the compiled path drives the base torque: input_matrix()[:, 0] must be e_0")
    pay = _payload_code(payload, model.params)
    on_finish = None
    python_controller = None
    form = None
    if controller is not None:
        ask = getattr(controller, "compiled_form", None)
        if ask is None:
            if not hold:
                raise UnsupportedModel(f"controller {type(controller).__name__} is a Python callable without a "
                                       "compiled form: it runs under scipy's integrators (rsip.control.CollocatedPFL "
                                       "has one)")
        else:
            try:
                form = ask(dyn)
            except UnsupportedModel:
                if not hold:
                    raise
        if form is None:
            if A.shape[1] != 1:
                raise UnsupportedModel("a Python controller under a hold on the compiled backend drives the base "
                                       f"torque only; this model has {A.shape[1]} inputs")
            python_controller = controller
    on_state = None
    if form is None:
        c_kind, c_mkind, c_data, same = 0, p_kind, p_data, 1
        gains = np.array([0.0, 0.0, 1e-9, 1e-4, math.inf])  # kp, kd, rcond_tol, rcond_warn, torque_limit
        ref_kind, ref_par = 0, np.zeros(1)
        Kc, Dc = np.zeros((nq, nq)), np.zeros((nq, nq))
        log_cap = 1
    else:
        if form.law not in closed_loop.LAW_KINDS:
            raise UnsupportedModel(f"control law {form.law!r} has no compiled kernel "
                                   f"(known: {', '.join(closed_loop.LAW_KINDS)})")
        if form.law in closed_loop.SAMPLED_LAWS and not hold:
            raise UnsupportedModel(f"control law {form.law!r} is sampled: it runs only under a zero-order hold "
                                   "(give control_period)")
        c_kind = closed_loop.LAW_KINDS[form.law]
        c_mkind, c_data = form.model
        Kc, Dc = (np.asarray(a, dtype=float) for a in (form.K, form.D))
        if Kc.shape != (nq, nq):
            raise ValueError(f"controller {type(controller).__name__}'s model has nq = {Kc.shape[0]}, the plant "
                             f"{getattr(model, 'name', type(model).__name__)} nq = {nq}")
        same = int(c_mkind == p_kind and (c_data is p_data or _same_data(c_data, p_data)))
        gains = form.gains()
        r_name, ref_par = form.reference
        if r_name not in closed_loop.REFERENCE_KINDS:
            raise UnsupportedModel(f"reference law {r_name!r} has no compiled kernel "
                                   f"(known: {', '.join(closed_loop.REFERENCE_KINDS)})")
        ref_kind = closed_loop.REFERENCE_KINDS[r_name]
        log_cap = int(form.log_capacity)
        on_finish = form.on_finish
        on_state = form.on_state
    state = closed_loop.law_state(form)
    kinds = Kinds(plant=int(p_kind), law=int(c_kind), ctrl_model=int(c_mkind), ctrl_same=int(same),
                  reference=int(ref_kind), nq=int(nq))
    mats = np.zeros((layout.MAT_SIZE, nq, nq))
    mats[layout.MAT_K], mats[layout.MAT_D] = dyn.stiffness_matrix(), dyn.damping_matrix()
    mats[layout.MAT_K_CTRL], mats[layout.MAT_D_CTRL] = Kc, Dc
    mats[layout.MAT_INPUT, 0] = A[:, 0]
    cf = np.zeros(layout.CF_SIZE)
    cf[layout.CF_GAINS] = gains
    cf[layout.CF_PAYLOAD] = pay
    cf[layout.CF_TAU_MAX] = float(model.params.tau_max)
    cf[layout.CF_HOLD] = 1.0 if hold else 0.0
    return CompiledPlan(kinds=kinds, plant_data=p_data, ctrl_data=c_data, cf=cf,
                        ref_par=np.asarray(ref_par, dtype=float), mats=mats, nq=nq, nu=A.shape[1], dyn=dyn,
                        payload=payload, log_capacity=max(log_cap, 1), on_finish=on_finish, hold=bool(hold),
                        state=state, on_state=on_state, python_controller=python_controller,
                        controller_name="" if controller is None else _name(controller))


def _work(nq: int) -> Work:
    return Work.zeros(nq)


def _ctx(plan: CompiledPlan) -> LawContext:
    log_stats, log_times, log_counts = layout.fresh_log(plan.log_capacity)
    return LawContext(kinds=plan.kinds, plant=plan.plant_data, ctrl=plan.ctrl_data, cf=plan.cf.copy(),
                      ref_par=plan.ref_par, mats=plan.mats, log_stats=log_stats, log_times=log_times,
                      log_counts=log_counts, state=plan.state.copy())


PAUSE_STEPS = 2000
"""Accepted steps per call into the compiled integrator (~0.05-0.3 s): between calls Python runs
its signal handlers (Ctrl-C) and counts the steps against ``max_steps``; the integrator resumes
exactly (see :func:`rsip.fast.radau.integrate_segment`), so this does not change the results."""


PROGRESS_PAUSE_STEPS = 16
PROGRESS_FRACTION = 0.01
"""While progress is reported the compiled integrator pauses every ``PROGRESS_PAUSE_STEPS``
accepted steps and reports at a pause when the run has gone on by ``PROGRESS_FRACTION`` of its
horizon since the last report (and at every breakpoint and the end): about a hundred reports,
as many on every machine. The pauses are exact: the results are those of a run without
progress, bit for bit."""

SAMPLED_CHUNK = 2000
"""Segments per call into the compiled sampled loop (a zero-order hold): between calls Python
handles signals and reports progress; the loop restarts the method at every segment anyway."""


SAMPLED_PAUSE_STEPS = 20000
"""Accepted steps after which a call into the compiled sampled loop returns early (a sound run
takes a few steps per sample, so only a collapsing step meets it): Python then checks the held
torques and the pace of the run, and resumes the interrupted segment from the integrator's saved
state (the segment after it starts from the mean step of the resumed part)."""


class _OutOfRange(ArithmeticError):
    """A run left the validated range (a torque beyond :func:`rsip._check.torque_bound`, or a
    step that collapsed): ``t`` [s] where, and whether the trajectory is cut there."""

    def __init__(self, message: str, t: float, *, cut: bool = True):
        super().__init__(message)
        self.t = t
        self.cut = cut


def _torque_error(name: str, t: float, tau: float, bound: float, before=None) -> _OutOfRange:
    """The error of a torque ``tau`` [N m] at ``t`` outside ``+-bound``; ``before``: the held torques
    of the samples before it, from which a hundredfold growth is reported as a diverging loop."""
    text = (f"controller {name} applies a base torque of {tau:.4g} N m, outside the validated range "
            f"|tau| <= {bound:.3g} N m (rsip._check.torque_bound)")
    if before is not None and len(before):
        typical = float(np.median(np.abs(before)))
        if abs(tau) > 100.0 * max(typical, 1.0):
            return _OutOfRange(f"{text}: the closed loop diverges (|tau| grew from {typical:.3g} N m, the median of "
                               f"the {len(before)} samples before, to {abs(tau):.3g} N m); tighter or looser "
                               "tolerances do not help: check the controller against this plant (design model, "
                               "gains, control period)", t)
    return _OutOfRange(f"{text}; saturate it (Params.tau_max) or check the controller", t)


def _check_held(held, ts, k0: int, k: int, bound: float, name: str) -> None:
    """The samples ``k0 <= j < k`` of a held run within the validated torque range, else _OutOfRange
    at the first one outside it."""
    if k > k0:
        bad = np.flatnonzero(np.abs(held[k0:k]) > bound)
        if bad.size:
            j = k0 + int(bad[0])
            raise _torque_error(name, float(ts[j]), float(held[j]), bound, held[max(0, j - 20):j])


def _check_pace(t: float, t_final: float, steps: float, elapsed: float, max_steps: int, stats, qd_from: float,
                y, nq: int, tau_from: float = 0.0, tau_to: float = 0.0) -> None:
    """_OutOfRange (not cut) when, at the pace of the last ``steps`` steps, the run cannot finish."""
    left = max_steps - stats[0]
    qd_to = float(np.max(np.abs(y[nq:2 * nq])))
    projected = pace_exceeded(t, t_final, steps, elapsed, left, diverging=grown(qd_from, qd_to, tau_from, tau_to))
    if projected is not None:
        raise _OutOfRange(stall_message(t=t, t_final=t_final, steps=steps, elapsed=elapsed, projected=projected,
                                        steps_left=left, qd_from=qd_from, qd_to=qd_to, tau_from=tau_from,
                                        tau_to=tau_to), t, cut=False)


def _python_input(controller, t: float, q, qd, dm, lim: float) -> float:
    """One sample of a Python controller on the compiled backend: checked, saturated by ``lim``."""
    tau = controller(t, q, qd, dm=dm) if getattr(controller, "wants_payload", False) else controller(t, q, qd)
    name = getattr(controller, "__qualname__", None) or type(controller).__name__
    try:
        a = np.asarray(tau, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"controller {name} returned {tau!r} at t = {t:.6g} s: expected a "
                         "number or an array of shape (1,)") from None
    if a.shape not in ((), (1,)):
        raise ValueError(f"controller {name} returned an input of shape {a.shape} at "
                         f"t = {t:.6g} s; expected () or (1,) (nu = 1)")
    v = float(a.reshape(-1)[0])
    if not math.isfinite(v):
        raise NumericalError(f"controller {name} returned a non-finite input {tau}",
                             where="controller")
    return min(max(v, -lim), lim)


def simulate_compiled(model, *, t_final, x0, controller, payload, t0, dt_out, rtol, atol, max_step,
                      breakpoints, progress, plan: CompiledPlan | None = None, max_steps: int = 10**6,
                      control_period: float | None = None):
    """The compiled counterpart of :func:`rsip.simulate` (same arguments, already validated)."""
    hold = control_period is not None
    if plan is None:
        plan = compiled_plan(model, controller=controller, payload=payload, hold=hold)
    if plan.hold != hold:
        raise ValueError("the compiled plan was made for another control_period (hold= of compiled_plan)")
    nq, ny = plan.nq, 2 * plan.nq + 2
    ctx = _ctx(plan)
    work = _work(nq)
    if hold:
        return _simulate_held(model, plan, ctx, work, t_final=t_final, x0=x0, t0=t0, dt_out=dt_out, rtol=rtol,
                              atol=atol, max_step=max_step, breakpoints=breakpoints, progress=progress,
                              max_steps=max_steps, period=float(control_period))
    bps = sorted({float(b) for b in list(breakpoints) + list(getattr(controller, "breakpoints", ()))
                  if t0 < float(b) < t_final})
    t_out, Y, y, stats, ms = _run_buffers(x0, t0, t_final, dt_out, ny, max_step)
    i_out = 1
    wall0 = time.perf_counter()
    stops = [t0] + bps + [t_final]
    pause = PROGRESS_PAUSE_STEPS if progress else PAUSE_STEPS
    t_reported, report_every = t0, PROGRESS_FRACTION * (t_final - t0)
    status = 0
    carry = np.zeros(radau.carry_size(ny))
    capped = False
    error = None
    qd_from = float(np.max(np.abs(y[nq:2 * nq])))
    with compile_notice(plan.kinds.plant, "integrate"):
        try:
            for a, b in zip(stops[:-1], stops[1:]):
                h = -1.0
                carry[0] = 0.0
                t_start = t_window = a
                window = 0  # steps since the pace was last checked: every PAUSE_STEPS, progress or not
                while True:
                    budget = min(pause, max_steps - int(stats[0]))
                    status, i_out, h = radau.integrate_segment(t_start, b, y, h, rtol, atol, ms, 2 * nq, ctx,
                                                               work, radau.TABLEAU, t_out, Y, i_out, stats,
                                                               budget, carry)
                    if status != 4:
                        break
                    if int(stats[0]) >= max_steps:
                        capped = True
                        break
                    # paused: Python handles signals here, checks the pace, reports, then resumes exactly
                    t_start = float(stats[5])
                    window += budget
                    if window >= PAUSE_STEPS or budget < pause:
                        _check_pace(t_start, t_final, window, t_start - t_window, max_steps, stats, qd_from, y, nq)
                        t_window, window = t_start, 0
                    if progress and t_start - t_reported >= report_every:
                        progress(t_start, t_final)
                        t_reported = t_start
                if status != 0:
                    break
                if progress:
                    progress(b, t_final)
        except _OutOfRange as exc:
            error, status = exc, -1
    return _finish(model, plan, ctx, work, status, capped, max_steps, t_out, Y, i_out, y, stats, wall0, rtol, atol,
                   error=error, qd_from=qd_from)


def _run_buffers(x0, t0: float, t_final: float, dt_out: float, ny: int, max_step) -> tuple:
    """The output grid ``t_out`` (every ``dt_out``, plus ``t_final``), the output array ``Y`` with the
    initial state ``y = [x0, W_in = 0, W_diss = 0]`` in its first row, the integrator's ``stats``
    and the step bound ``ms`` of one compiled run (continuous or held)."""
    n_out = int(math.floor((t_final - t0) / dt_out + 1e-9)) + 1
    t_out = t0 + dt_out * np.arange(n_out)
    if t_out[-1] < t_final - 1e-12:
        t_out = np.append(t_out, t_final)
    Y = np.zeros((len(t_out), ny))
    y = np.concatenate([np.asarray(x0, dtype=float), [0.0, 0.0]])
    Y[0] = y
    stats = np.zeros(6)
    stats[5] = t0
    ms = math.inf if max_step is None else float(max_step)
    return t_out, Y, y, stats, ms


def _simulate_held(model, plan, ctx, work, *, t_final, x0, t0, dt_out, rtol, atol, max_step, breakpoints,
                   progress, max_steps, period):
    """The zero-order-hold run: the compiled sampled loop, or a Python controller sampled from here.

    Between calls (at most :data:`SAMPLED_CHUNK` segments or about :data:`SAMPLED_PAUSE_STEPS`
    steps) the held torques are checked against the plant's validated range
    (:func:`rsip._check.torque_bound`) and the pace of the run (:func:`rsip._check.pace_exceeded`):
    a diverging loop stops at the first sample outside the range, not at ``max_steps``."""
    nq, ny = plan.nq, 2 * plan.nq + 2
    bounds, is_sample, ts = hold_grid(t0, t_final, period, breakpoints)
    n_seg = len(is_sample)
    held = np.full(len(ts), np.nan)
    t_out, Y, y, stats, ms = _run_buffers(x0, t0, t_final, dt_out, ny, max_step)
    i_out = 1
    wall0 = time.perf_counter()
    carry = np.zeros(radau.carry_size(ny))
    cf = ctx.cf
    ctrl = plan.python_controller
    pay = plan.payload
    lim = float(cf[closed_loop.CF_TAU_MAX])
    dm0 = float(cf[layout.CF_DM]) if cf[layout.CF_PAYLOAD_KIND] == 0.0 else float(pay(t0))
    bound = torque_bound(model.params, dm0)
    name = plan.controller_name
    qd_from = float(np.max(np.abs(y[nq:2 * nq])))
    status, capped, i, k, h = 0, False, 0, 0, -1.0
    step = max(1, n_seg // 10) if progress else SAMPLED_CHUNK
    tab = radau.TABLEAU
    error = None
    with compile_notice(plan.kinds.plant, "integrate_sampled" if ctrl is None else "integrate"):
        try:
            while i < n_seg and status == 0:
                i1 = min(n_seg, i + min(step, SAMPLED_CHUNK))
                k0, t_mark, n_mark = k, float(bounds[i]), stats[0]
                if ctrl is None:
                    cap = min(max_steps, int(stats[0]) + SAMPLED_PAUSE_STEPS)
                    status, i_out, h, i, k = radau.integrate_sampled(bounds, is_sample, i, i1, y, h, rtol, atol, ms,
                                                                     2 * nq, ctx, work, tab, t_out, Y, i_out, stats,
                                                                     cap, carry, held, k)
                    _check_held(held, ts, k0, k, bound, name)
                    if status == 4 and cap < max_steps:
                        # paused inside segment i (its sample is taken and held in ctx): check, then
                        # finish the segment exactly from the integrator's saved state
                        status, i_out, h, i = _resume_segment(plan, ctx, work, bounds, i, y, h, rtol, atol, ms,
                                                              t_out, Y, i_out, stats, max_steps, carry, t_final,
                                                              t_mark, n_mark, qd_from, held, k0, k)
                else:
                    integrate = radau.integrate_segment
                    while i < i1:
                        ta = bounds[i]
                        if is_sample[i]:
                            dm = float(cf[layout.CF_DM]) if cf[layout.CF_PAYLOAD_KIND] == 0.0 else float(pay(ta))
                            stats[5] = ta
                            tau = _python_input(ctrl, float(ta), y[:nq].copy(), y[nq:2 * nq].copy(), dm, lim)
                            cf[closed_loop.CF_TAU_HELD] = tau
                            held[k] = tau
                            k += 1
                            _check_held(held, ts, k - 1, k, bound, name)
                        carry[0] = 0.0
                        n0 = stats[0]
                        t_seg = float(ta)
                        while True:
                            cap = min(max_steps, int(stats[0]) + SAMPLED_PAUSE_STEPS)
                            n_call = stats[0]
                            status, i_out, h_end = integrate(t_seg, bounds[i + 1], y, h, rtol, atol, ms, 2 * nq,
                                                             ctx, work, tab, t_out, Y, i_out, stats,
                                                             cap - int(stats[0]), carry)
                            if status != 4 or cap >= max_steps:
                                break
                            _check_pace(float(stats[5]), t_final, stats[0] - n_call, float(stats[5]) - t_seg,
                                        max_steps, stats, qd_from, y, nq, *_held_growth(held, k))
                            t_seg, h = float(stats[5]), h_end
                        if status != 0:
                            break
                        # as radau.integrate_sampled: the cut last step must not shrink the next start
                        h = max(h_end, (bounds[i + 1] - ta) / max(stats[0] - n0, 1.0))
                        i += 1
                if status == 4:
                    capped = True
                if status == 0:
                    _check_pace(float(bounds[i]) if i < n_seg else t_final, t_final, stats[0] - n_mark,
                                (float(bounds[i]) if i < n_seg else t_final) - t_mark, max_steps, stats, qd_from,
                                y, nq, *_held_growth(held, k))
                if status == 0 and progress:
                    progress(float(bounds[i]), t_final)
        except (NumericalError, ArithmeticError) as exc:  # _OutOfRange included
            error = exc
            status = -1
    plan = dataclasses.replace(plan, held=(ts[:k], held[:k], period))
    return _finish(model, plan, ctx, work, status, capped, max_steps, t_out, Y, i_out, y, stats, wall0, rtol, atol,
                   error=error, meta_extra={"control_period": period, "samples": int(k)}, qd_from=qd_from)


def _name(controller) -> str:
    return getattr(controller, "__qualname__", None) or type(controller).__name__


def _held_growth(held, k: int) -> tuple[float, float]:
    """``(|tau|`` of the first samples, ``|tau|`` of the last ones``)`` of a held run: how much the
    held torque grew (for the diagnosis of a stalled run)."""
    if k == 0:
        return 0.0, 0.0
    first = float(np.max(np.abs(held[: min(k, 10)])))
    return first, float(np.max(np.abs(held[max(0, k - 10):k])))


def _resume_segment(plan, ctx, work, bounds, i, y, h, rtol, atol, ms, t_out, Y, i_out, stats, max_steps, carry,
                    t_final, t_mark, n_mark, qd_from, held, k0, k):
    """Finish segment ``i`` of the compiled sampled loop after it paused (status 4 with steps left),
    checking the pace at every pause. Returns ``(status, i_out, h, i)`` as the loop goes on: ``i + 1``
    when the segment is done."""
    nq = plan.nq
    ta = float(bounds[i])
    n0 = stats[0]
    while True:
        # the pace since the call began (the chunk of segments, then each resumed call)
        _check_pace(float(stats[5]), t_final, stats[0] - n_mark, float(stats[5]) - t_mark, max_steps, stats,
                    qd_from, y, nq, *_held_growth(held, k))
        t_mark, n_mark = float(stats[5]), stats[0]
        cap = min(max_steps, int(stats[0]) + SAMPLED_PAUSE_STEPS)
        status, i_out, h_end = radau.integrate_segment(float(stats[5]), bounds[i + 1], y, h, rtol, atol, ms, 2 * nq,
                                                       ctx, work, radau.TABLEAU, t_out, Y, i_out, stats,
                                                       cap - int(stats[0]), carry)
        if status != 4 or cap >= max_steps:
            break
        h = h_end
    if status != 0:
        return status, i_out, h_end, i
    return 0, i_out, max(h_end, (bounds[i + 1] - ta) / max(stats[0] - n0, 1.0)), i + 1


def _finish(model, plan, ctx, work, status, capped, max_steps, t_out, Y, i_out, y, stats, wall0, rtol, atol, *,
            error=None, meta_extra=None, qd_from: float = 0.0):
    """The trajectory of a compiled run (partial on failure, then raised in a SimulationError).

    A run that finished is checked once more: a torque at an output sample outside the plant's
    validated range (:func:`rsip._check.torque_bound`; the continuous compiled laws are
    evaluated in compiled code only) is a SimulationError at the first such sample."""
    nq = plan.nq
    while status == 0 and i_out < len(t_out):  # t_final itself
        Y[i_out] = y
        i_out += 1
    n_keep = i_out
    if isinstance(error, _OutOfRange) and error.cut:  # the trajectory ends at the offending sample
        n_keep = int(np.searchsorted(t_out[:i_out], error.t, side="right"))
    with compile_notice(plan.kinds.plant, "post"):
        traj = _trajectory(model, plan, ctx, work, t_out[:n_keep], Y[:n_keep])
    if plan.on_finish is not None:  # the controller takes what its compiled law met
        plan.on_finish(ctx.log_stats, ctx.log_times, ctx.log_counts)
    if plan.on_state is not None:  # a sampled law's memory at the end of the run
        plan.on_state(ctx.state.copy())
    meta = {**(meta_extra or {}), **traj.meta, "wall_s": time.perf_counter() - wall0, "method": "Radau",
            "rtol": rtol, "atol": atol,
            "backend": "compiled", "engine": "compiled", "steps": int(stats[0]),
            "rejected": int(stats[1]), "rhs_evals": int(stats[2]),
            "jacobians": int(stats[3]), "factorizations": int(stats[4])}
    object.__setattr__(traj, "meta", meta)
    if status == 0 and len(traj.t):
        bound = torque_bound(model.params, float(traj.dm[0]))
        bad = np.flatnonzero(np.abs(traj.tau[:, 0]) > bound)
        if bad.size:
            j = int(bad[0])
            err = _torque_error(plan.controller_name or "(compiled law)", float(traj.t[j]),
                                float(traj.tau[j, 0]), bound)
            raise SimulationError(str(err), t=err.t, x=np.concatenate([traj.q[j], traj.qd[j]]),
                                  trajectory=_trajectory(model, plan, ctx, work, t_out[:j + 1], Y[:j + 1]))
    if status != 0:
        text = radau.STATUS_TEXT.get(status, f"status {status}")
        text += getattr(model, "singular_mass_hint", "") if status == 3 else ""  # a model's advice (CP: basis)
        if capped:
            qd_to = float(np.max(np.abs(y[nq:2 * nq])))
            if qd_to > 100.0 * max(qd_from, 1.0):
                text = (f"maximum number of steps ({max_steps}) reached: the closed loop diverges (max |qd| grew "
                        f"from {qd_from:.3g} to {qd_to:.3g}); tolerances do not help: check the controller "
                        "against this plant")
            else:
                text = f"maximum number of steps ({max_steps}) reached; loosen rtol/atol or raise max_steps"
        if isinstance(error, _OutOfRange):
            x = (np.concatenate([traj.q[-1], traj.qd[-1]]) if error.cut and len(traj.t) else y[: 2 * nq].copy())
            raise SimulationError(str(error), t=error.t, x=x, trajectory=traj) from None
        if error is not None:
            raise SimulationError(f"{type(error).__name__}: {error}", t=float(stats[5]), x=y[: 2 * nq].copy(),
                                  trajectory=traj) from error
        raise SimulationError(f"compiled Radau ({getattr(model, 'name', 'model')}): {text}",
                              t=float(stats[5]), x=y[: 2 * nq].copy(), trajectory=traj)
    return traj


def _trajectory(model, plan, ctx, work, t, Y):
    nq, n = plan.nq, len(t)
    tau0, kin, pot, tip = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, 2))
    if n:
        closed_loop.post(t, Y, n, ctx, work, tau0, kin, pot, tip)
    tau = np.zeros((n, plan.nu))
    held = plan.held
    tau[:, 0] = tau0 if held is None else held_at(t, *held[:2], held[2])
    q, qd = Y[:, :nq].copy(), Y[:, nq:2 * nq].copy()
    if n and plan.kinds.plant != 0:  # the SP kernel has no tip output: numpy
        tip = model.tip_position(q)
    cf = plan.cf
    pay = plan.payload
    dm = (np.full(n, cf[layout.CF_DM]) if cf[layout.CF_PAYLOAD_KIND] == 0.0
          else np.asarray(pay(np.asarray(t, dtype=float)), dtype=float))
    meta = {"model": getattr(model, "name", type(model).__name__)}
    params = getattr(model, "params", None)
    if params is not None and hasattr(params, "to_dict"):
        meta["params"] = params.to_dict()
    return Trajectory(t=np.asarray(t, dtype=float).copy(), q=q, qd=qd, tau=tau, tip=tip, dm=dm, kinetic=kin,
                      potential=pot, work_in=Y[:, 2 * nq].copy(), dissipated=Y[:, 2 * nq + 1].copy(),
                      events={}, meta=meta)
