"""The compiled simulation backend of :func:`rsip.simulate`: which runs it covers, and the run.

:func:`rsip.simulate` calls :func:`simulate_compiled` for ``backend="compiled"``, or for
``backend="auto"`` (the default) whenever :func:`compiled_plan` accepts the run. The backend
asks each object for its compiled form; it never inspects types or private attributes:

* plant: ``model.regularized.compiled_kernel()`` (:meth:`~rsip.models.base.DynamicsModel.compiled_form`:
  CP on the quadrature route, planar SP);
* controller: none (zero input) or one with ``compiled_form(plant)`` (the protocol of
  :mod:`rsip.control.base`; :class:`~rsip.control.CollocatedPFL` has one, its reference asks
  ``reference.compiled_form()``);
* payload: ``None``, a constant, or one with ``compiled_form()``
  (:class:`~rsip.control.payload.SigmoidPayload`);
* no ``events``; ``method="Radau"``.

Anything else runs under scipy's integrators (``auto``) or is refused with the reason
(``compiled``). This module imports no model, controller or driver: the driver imports it.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from rsip.errors import SimulationError, UnsupportedModel
from rsip.fast import closed_loop, compile_notice, radau
from rsip.trajectory import Trajectory

__all__ = ["compiled_plan", "simulate_compiled", "PAUSE_STEPS"]

_CONTROLLER_KINDS = {"collocated_pfl": 1}  # the control laws of rsip.fast.closed_loop.control
_PAYLOAD_KINDS = {"sigmoid": 1}  # the payload laws of rsip.fast.closed_loop.payload
_REFERENCE_KINDS = {"constant": 0, "arctan": 1, "step": 2, "sine": 3, "ramp": 4}  # closed_loop.reference


def _kernel_of(model, what: str) -> tuple[int, tuple]:
    ask = getattr(model, "compiled_kernel", None)
    if ask is None:
        raise UnsupportedModel(f"{what} {type(model).__name__} has no compiled form")
    return ask()


def _payload_code(payload, params) -> np.ndarray:
    """``[kind, dm, m_obj, a, t_act]`` (see :mod:`rsip.fast.closed_loop`)."""
    if payload is None:
        return np.array([0.0, params.dm, 0.0, 0.0, 0.0])
    if callable(payload):
        form = getattr(payload, "compiled_form", None)
        if form is None:
            raise UnsupportedModel(f"payload {type(payload).__name__} is a Python callable without a compiled form "
                                   "(rsip.control.payload.SigmoidPayload has one)")
        name, par = form()
        if name not in _PAYLOAD_KINDS:
            raise UnsupportedModel(f"payload law {name!r} has no compiled kernel (known: {', '.join(_PAYLOAD_KINDS)})")
        m_obj, a, t_act = (float(v) for v in par)
        return np.array([float(_PAYLOAD_KINDS[name]), 0.0, m_obj, a, t_act])
    dm = float(payload)
    if not (math.isfinite(dm) and params.m + dm >= 0.0):
        raise ValueError(f"dm = {dm} makes the tip mass negative or non-finite (m = {params.m})")
    return np.array([0.0, dm, 0.0, 0.0, 0.0])


def _same_data(a: tuple, b: tuple) -> bool:
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b))


def compiled_plan(model, *, controller=None, payload=None, events=(), method: str = "Radau") -> dict:
    """Everything the compiled run needs, or UnsupportedModel naming what it does not cover."""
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
    if controller is None:
        c_kind, c_mkind, c_data, same = 0, p_kind, p_data, 1
        cf = np.array([0.0, 0.0, 1e-9, 1e-4, math.inf])
        ref_kind, ref_par = 0, np.zeros(1)
        Kc, Dc = np.zeros((nq, nq)), np.zeros((nq, nq))
        log_cap = 1
    else:
        ask = getattr(controller, "compiled_form", None)
        if ask is None:
            raise UnsupportedModel(f"controller {type(controller).__name__} is a Python callable without a compiled "
                                   "form: it runs under scipy's integrators (rsip.control.CollocatedPFL has one)")
        form = ask(dyn)
        if form["law"] not in _CONTROLLER_KINDS:
            raise UnsupportedModel(f"control law {form['law']!r} has no compiled kernel "
                                   f"(known: {', '.join(_CONTROLLER_KINDS)})")
        c_kind = _CONTROLLER_KINDS[form["law"]]
        c_mkind, c_data = form["model"]
        Kc, Dc = (np.asarray(form[k], dtype=float) for k in ("K", "D"))
        if Kc.shape != (nq, nq):
            raise ValueError(f"controller model has nq = {Kc.shape[0]}, the plant {nq}")
        same = int(c_mkind == p_kind and (c_data is p_data or _same_data(c_data, p_data)))
        g = form["gains"]
        cf = np.array([g["kp"], g["kd"], g["rcond_tol"], g["rcond_warn"], g["torque_limit"]], dtype=float)
        r_name, ref_par = form["reference"]
        if r_name not in _REFERENCE_KINDS:
            raise UnsupportedModel(f"reference law {r_name!r} has no compiled kernel "
                                   f"(known: {', '.join(_REFERENCE_KINDS)})")
        ref_kind = _REFERENCE_KINDS[r_name]
        log_cap = int(form["log_capacity"])
        on_finish = form["on_finish"]
    kinds = np.array([p_kind, c_kind, c_mkind, same, ref_kind, nq], dtype=np.int64)
    mats = np.zeros((5, nq, nq))
    mats[0], mats[1] = dyn.stiffness_matrix(), dyn.damping_matrix()
    mats[2], mats[3] = Kc, Dc
    mats[4, 0] = A[:, 0]
    return {"kinds": kinds, "plant_data": p_data, "ctrl_data": c_data,
            "cf": np.concatenate([cf, pay]), "ref_par": np.asarray(ref_par, dtype=float),
            "mats": mats, "nq": nq, "nu": A.shape[1], "dyn": dyn, "payload": payload,
            "log_capacity": max(log_cap, 1), "on_finish": on_finish}


def _work(nq: int) -> tuple:
    m = max(nq - 1, 1)
    return (np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq), np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq),
            np.zeros((m, m)), np.zeros(m), np.zeros((m, m)), np.zeros(nq))


def _ctx(plan: dict) -> tuple:
    log_stats = np.array([0.0, 0.0, 0.0, math.inf, math.nan, 0.0])
    return (plan["kinds"], plan["plant_data"], plan["ctrl_data"], plan["cf"], plan["ref_par"], plan["mats"],
            log_stats, np.zeros((3, plan["log_capacity"])), np.zeros(3, dtype=np.int64))


PAUSE_STEPS = 2000
"""Accepted steps per call into the compiled integrator (~0.05-0.3 s): between calls Python runs
its signal handlers (Ctrl-C) and counts the steps against ``max_steps``; the integrator resumes
exactly (see :func:`rsip.fast.radau.integrate_segment`), so this does not change the results."""


def simulate_compiled(model, *, t_final, x0, controller, payload, t0, dt_out, rtol, atol, max_step,
                      breakpoints, progress, plan: dict | None = None, max_steps: int = 10**6):
    """The compiled counterpart of :func:`rsip.simulate` (same arguments, already validated)."""
    if plan is None:
        plan = compiled_plan(model, controller=controller, payload=payload)
    nq, ny = plan["nq"], 2 * plan["nq"] + 2
    ctx = _ctx(plan)
    work = _work(nq)
    bps = sorted({float(b) for b in list(breakpoints) + list(getattr(controller, "breakpoints", ()))
                  if t0 < float(b) < t_final})
    n_out = int(math.floor((t_final - t0) / dt_out + 1e-9)) + 1
    t_out = t0 + dt_out * np.arange(n_out)
    if t_out[-1] < t_final - 1e-12:
        t_out = np.append(t_out, t_final)
    Y = np.zeros((len(t_out), ny))
    y = np.concatenate([np.asarray(x0, dtype=float), [0.0, 0.0]])
    Y[0] = y
    i_out = 1
    stats = np.zeros(6)
    stats[5] = t0
    wall0 = time.perf_counter()
    ms = math.inf if max_step is None else float(max_step)
    stops = [t0] + bps + [t_final]
    chunk = (t_final - t0) / 10.0 if progress else math.inf
    status = 0
    carry = np.zeros(radau.carry_size(ny))
    capped = False
    with compile_notice(plan["kinds"][0], "integrate"):
        for a, b in zip(stops[:-1], stops[1:]):
            h = -1.0
            ta = a
            while ta < b and status == 0:
                tb = min(b, ta + chunk)
                if b - tb < 1e-9 * max(1.0, abs(b)):
                    tb = b
                carry[0] = 0.0
                t_start = ta
                while True:
                    budget = min(PAUSE_STEPS, max_steps - int(stats[0]))
                    status, i_out, h = radau.integrate_segment(t_start, tb, y, h, rtol, atol, ms, 2 * nq, ctx,
                                                               work, radau.TABLEAU, t_out, Y, i_out, stats,
                                                               budget, carry)
                    if status != 4:
                        break
                    if int(stats[0]) >= max_steps:
                        capped = True
                        break
                    t_start = float(stats[5])  # paused: Python handles signals here, then resume
                ta = tb
                if status == 0 and progress:
                    if callable(progress):
                        progress(ta, t_final)
                    else:
                        print(f"  simulate: t = {ta:8.3f} / {t_final:g} s   wall {time.perf_counter() - wall0:6.1f} s",
                              file=sys.stderr, flush=True)
            if status != 0:
                break
    while status == 0 and i_out < len(t_out):  # t_final itself
        Y[i_out] = y
        i_out += 1
    with compile_notice(plan["kinds"][0], "post"):
        traj = _trajectory(model, plan, ctx, work, t_out[:i_out], Y[:i_out])
    if plan["on_finish"] is not None:  # the controller takes what its compiled law met
        plan["on_finish"](*ctx[6:9])
    meta = {**traj.meta, "wall_s": time.perf_counter() - wall0, "method": "Radau", "rtol": rtol, "atol": atol,
            "backend": "compiled", "engine": "compiled", "steps": int(stats[0]),
            "rejected": int(stats[1]), "rhs_evals": int(stats[2]),
            "jacobians": int(stats[3]), "factorizations": int(stats[4])}
    object.__setattr__(traj, "meta", meta)
    if status != 0:
        text = radau.STATUS_TEXT.get(status, f"status {status}")
        if capped:
            text = f"maximum number of steps ({max_steps}) reached; loosen rtol/atol or raise max_steps"
        raise SimulationError(f"compiled Radau ({getattr(model, 'name', 'model')}): {text}",
                              t=float(stats[5]), x=y[: 2 * nq].copy(), trajectory=traj)
    return traj


def _trajectory(model, plan, ctx, work, t, Y):
    nq, n = plan["nq"], len(t)
    tau0, kin, pot, tip = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, 2))
    if n:
        closed_loop.post(t, Y, n, ctx, work, tau0, kin, pot, tip)
    tau = np.zeros((n, plan["nu"]))
    tau[:, 0] = tau0
    q, qd = Y[:, :nq].copy(), Y[:, nq:2 * nq].copy()
    if n and plan["kinds"][0] != 0:  # the SP kernel has no tip output: numpy
        tip = model.tip_position(q)
    cf = plan["cf"]
    pay = plan["payload"]
    dm = np.full(n, cf[6]) if cf[5] == 0.0 else np.asarray(pay(np.asarray(t, dtype=float)), dtype=float)
    meta = {"model": getattr(model, "name", type(model).__name__)}
    params = getattr(model, "params", None)
    if params is not None and hasattr(params, "to_dict"):
        meta["params"] = params.to_dict()
    return Trajectory(t=np.asarray(t, dtype=float).copy(), q=q, qd=qd, tau=tau, tip=tip, dm=dm, kinetic=kin,
                      potential=pot, work_in=Y[:, 2 * nq].copy(), dissipated=Y[:, 2 * nq + 1].copy(),
                      events={}, meta=meta)
