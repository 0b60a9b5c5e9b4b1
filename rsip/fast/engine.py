"""Python side of the compiled path: which runs it covers, packing, and the :class:`Trajectory`.

:func:`rsip.simulate` calls :func:`simulate_compiled` when ``engine="compiled"``, or for
``engine="auto"`` (the default) whenever :func:`compiled_plan` accepts the run:

* plant: a :class:`~rsip.models.cp.CurvatureModel` whose integrated model
  (``model.regularized``) uses the quadrature route, or a planar
  :class:`~rsip.models.sp.StrainModel` (``engine="se2"``);
* controller: none (zero input) or a :class:`~rsip.control.CollocatedPFL` whose model is of the
  same two kinds and whose reference is one of :mod:`rsip.references`;
* payload: a constant or :class:`~rsip.planning.pick_place.SigmoidPayload`;
* no ``events``; ``method="Radau"``.

Anything else runs on scipy (``auto``) or is refused with the reason (``compiled``).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from rsip.fast import UnsupportedModel, closed_loop, compile_notice, radau, run_noticed

__all__ = ["model_kernel", "compiled_plan", "simulate_compiled", "forward_dynamics"]



def model_kernel(model) -> tuple[int, tuple]:
    """``(kind, data)`` of the compiled kernel for exactly ``model``; raises UnsupportedModel."""
    from rsip.models.cp import CurvatureModel
    from rsip.models.sp import StrainModel

    if isinstance(model, CurvatureModel):
        from rsip.fast import cp

        return 0, cp.pack(model)
    if isinstance(model, StrainModel):
        from rsip.fast import sp

        return 1, sp.pack(model)
    raise UnsupportedModel(f"no compiled kernel for {type(model).__name__} (CP and planar SP have one)")


def _cached_kernel(model) -> tuple[int, tuple]:
    k = getattr(model, "_fast_kernel", None)
    if k is None:
        kind, data = model_kernel(model)
        # writable C copies: numba types read-only arrays apart, and one tuple type for all models
        # keeps each compiled function (closed loop, integrator) to a single specialisation
        k = (kind, tuple(np.array(a, order="C", copy=True) for a in data))
        model._fast_kernel = k
    return k


def _reference_code(ref) -> tuple[int, np.ndarray]:
    from rsip import references as R

    if isinstance(ref, R.ConstantReference):
        return 0, np.array([ref.value])
    if isinstance(ref, R.ArctanReference):
        return 1, np.array([ref.amplitude, ref.t_shift, ref.rate, ref.offset])
    if isinstance(ref, R.StepReference):
        return 2, np.array([ref.amplitude, ref.t_step, ref.initial, ref.smooth])
    if isinstance(ref, R.SineReference):
        return 3, np.array([ref.amplitude, ref.frequency, ref.offset, ref.phase, ref.t_start])
    if isinstance(ref, R.RampReference):
        return 4, np.array([ref.start, ref.end, ref.t_start, ref.rate, ref.t_end, ref.direction])
    raise UnsupportedModel(f"reference {type(ref).__name__} has no compiled form (use rsip.references)")


def _payload_code(payload, params) -> np.ndarray:
    """``[kind, dm, m_obj, a, t_act]`` (see :mod:`rsip.fast.closed_loop`)."""
    from rsip.planning.pick_place import SigmoidPayload

    if payload is None:
        return np.array([0.0, params.dm, 0.0, 0.0, 0.0])
    if isinstance(payload, SigmoidPayload):
        return np.array([1.0, 0.0, payload.m_obj, payload.a, payload.t_act])
    if callable(payload):
        raise UnsupportedModel("a payload callable other than SigmoidPayload has no compiled form")
    dm = float(payload)
    if not (math.isfinite(dm) and params.m + dm >= 0.0):
        raise ValueError(f"dm = {dm} makes the tip mass negative or non-finite (m = {params.m})")
    return np.array([0.0, dm, 0.0, 0.0, 0.0])


def _same_data(a: tuple, b: tuple) -> bool:
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b))


def compiled_plan(model, *, controller=None, payload=None, events=(), method: str = "Radau") -> dict:
    """Everything the compiled run needs, or UnsupportedModel naming what it does not cover."""
    from rsip import fast
    from rsip.control.pfl import CollocatedPFL

    if not fast.available():
        raise UnsupportedModel("numba is not importable")
    if method != "Radau":
        raise UnsupportedModel(f"the compiled integrator is Radau IIA; method={method!r} runs on scipy")
    if events:
        raise UnsupportedModel("event functions are Python callables: they run on scipy")
    dyn = model.regularized
    p_kind, p_data = _cached_kernel(dyn)
    nq = dyn.nq
    A = np.asarray(dyn.input_matrix(), dtype=float)
    if not np.allclose(A[:, 0], np.eye(nq)[0]):
        raise UnsupportedModel("the compiled path drives the base torque: input_matrix()[:, 0] must be e_0")
    pay = _payload_code(payload, model.params)
    if controller is None:
        c_kind, c_mkind, c_data, same = 0, p_kind, p_data, 1
        cf = np.array([0.0, 0.0, 1e-9, 1e-4, math.inf])
        ref_kind, ref_par = 0, np.zeros(1)
        Kc, Dc = np.zeros((nq, nq)), np.zeros((nq, nq))
    elif type(controller) is CollocatedPFL:
        cdyn = controller._dyn
        if cdyn.nq != nq:
            raise ValueError(f"controller model has nq = {cdyn.nq}, the plant {nq}")
        c_mkind, c_data = _cached_kernel(cdyn)
        same = int(cdyn is dyn or (c_mkind == p_kind and _same_data(c_data, p_data)))
        c_kind = 1
        lim = math.inf if controller.torque_limit is None else float(controller.torque_limit)
        cf = np.array([controller.kp, controller.kd, controller.rcond_tol, controller.rcond_warn, lim])
        ref_kind, ref_par = _reference_code(controller.reference)
        Kc, Dc = controller._K, controller._D
    else:
        raise UnsupportedModel(f"controller {type(controller).__name__} is a Python callable: it runs on scipy "
                               "(the compiled path has rsip.control.CollocatedPFL)")
    kinds = np.array([p_kind, c_kind, c_mkind, same, ref_kind, nq], dtype=np.int64)
    mats = np.zeros((5, nq, nq))
    mats[0], mats[1] = dyn.stiffness_matrix(), dyn.damping_matrix()
    mats[2], mats[3] = Kc, Dc
    mats[4, 0] = A[:, 0]
    return {"kinds": kinds, "plant_data": p_data, "ctrl_data": c_data,
            "cf": np.concatenate([cf, pay]), "ref_par": np.asarray(ref_par, dtype=float),
            "mats": mats, "nq": nq, "nu": A.shape[1], "dyn": dyn, "payload": payload}


def _work(nq: int) -> tuple:
    m = max(nq - 1, 1)
    return (np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq), np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq),
            np.zeros((m, m)), np.zeros(m), np.zeros((m, m)), np.zeros(nq))


def _ctx(plan: dict) -> tuple:
    from rsip.control.pfl import _MAX_LOGGED_TIMES

    log_stats = np.array([0.0, 0.0, 0.0, math.inf, math.nan, 0.0])
    return (plan["kinds"], plan["plant_data"], plan["ctrl_data"], plan["cf"], plan["ref_par"], plan["mats"],
            log_stats, np.zeros((3, _MAX_LOGGED_TIMES)), np.zeros(3, dtype=np.int64))


PAUSE_STEPS = 2000
"""Accepted steps per call into the compiled integrator (~0.05-0.3 s): between calls Python runs
its signal handlers (Ctrl-C) and counts the steps against ``max_steps``; the integrator resumes
exactly (see :func:`rsip.fast.radau.integrate_segment`), so this does not change the results."""


def simulate_compiled(model, *, t_final, x0, controller, payload, t0, dt_out, rtol, atol, max_step,
                      breakpoints, progress, plan: dict | None = None, max_steps: int = 10**6):
    """The compiled counterpart of :func:`rsip.simulate` (same arguments, already validated)."""
    from rsip.errors import SimulationError
    from rsip.simulate import Trajectory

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
        traj = _trajectory(model, plan, ctx, work, t_out[:i_out], Y[:i_out], Trajectory)
    _merge_log(controller, ctx)
    meta = {**traj.meta, "wall_s": time.perf_counter() - wall0, "method": "Radau", "rtol": rtol, "atol": atol,
            "engine": "compiled", "steps": int(stats[0]), "rejected": int(stats[1]), "rhs_evals": int(stats[2]),
            "jacobians": int(stats[3]), "factorizations": int(stats[4])}
    object.__setattr__(traj, "meta", meta)
    if status != 0:
        text = radau.STATUS_TEXT.get(status, f"status {status}")
        if capped:
            text = f"maximum number of steps ({max_steps}) reached; loosen rtol/atol or raise max_steps"
        raise SimulationError(f"compiled Radau ({getattr(model, 'name', 'model')}): {text}",
                              t=float(stats[5]), x=y[: 2 * nq].copy(), trajectory=traj)
    return traj


def _trajectory(model, plan, ctx, work, t, Y, Trajectory):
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


def _merge_log(controller, ctx) -> None:
    if controller is None:
        return
    st, times, counts = ctx[6], ctx[7], ctx[8]
    log = controller.log
    log.n_calls += int(st[0])
    log.n_near_singular += int(st[1])
    log.n_damped += int(st[2])
    if st[3] < log.min_rcond:
        log.min_rcond, log.t_min_rcond = float(st[3]), float(st[4])
    log.n_saturated += int(st[5])
    for j, lst in enumerate((log.near_singular_times, log.damped_times, log.saturated_times)):
        for tt in times[j, : counts[j]]:
            log._add_time(lst, float(tt))


def _singular(dyn, detail: str):
    from rsip.errors import NumericalError

    return NumericalError("mass matrix is not positive definite or numerically singular (rcond < 1e-13), or the "
                          "accelerations are not finite; use the model's regularization or a rod density rho > 0 "
                          f"({detail})", where=f"{dyn.name}.forward_dynamics (compiled)")


_PARALLEL_MIN = 256  # states per call above which the batch runs on all cores
_PARALLEL_BLOCKS_MIN = 4096  # the blocked CP kernel: ~0.4 us a state on one core, threads pay off later


def forward_dynamics(dyn, q: np.ndarray, qd: np.ndarray, tau, dm) -> np.ndarray:
    """Compiled ``qdd`` of ``dyn`` (the integrated model) for ``q, qd (..., nq)``; ``tau`` as in
    :meth:`~rsip.models.base.DynamicsModel.generalized_force`, ``dm`` a float or ``(...)``.
    Raises UnsupportedModel when ``dyn`` has no kernel, NumericalError like ``solve_spd``."""
    consts = dyn.__dict__.get("_fast_consts")
    if consts is None:
        kind, data = _cached_kernel(dyn)
        consts = (kind, data) + tuple(np.ascontiguousarray(a, dtype=float) for a in
                                      (dyn.input_matrix(), dyn.stiffness_matrix(), dyn.damping_matrix()))
        dyn._fast_consts = consts
    kind, data, A, K, D = consts
    nq = dyn.nq
    nu = A.shape[1]
    if q.ndim == 1 and qd.ndim == 1:  # the hot path: one state, no broadcasting
        if nu == 1 and type(tau) is float:
            tv = np.full(1, tau)
        else:
            tv = np.ascontiguousarray(np.asarray(tau, dtype=float).reshape(-1))
            if tv.shape[0] != nu:
                raise ValueError(f"tau must have {nu} entries for one state, got shape {np.shape(tau)}")
        dmv = dyn.params.dm if dm is None else dyn._dm(dm)
        out = np.empty(nq)
        # one specialisation: C-contiguous writable float64 (a column view or a read-only array
        # would make numba compile the kernel again for its own array type)
        if not (q.flags.c_contiguous and q.flags.writeable):
            q = np.array(q, dtype=float)
        if not (qd.flags.c_contiguous and qd.flags.writeable):
            qd = np.array(qd, dtype=float)
        if run_noticed(kind, "single", closed_loop.forward_single, kind, data, q, qd, tv, float(dmv), A, K, D,
                       out) != 0:
            raise _singular(dyn, f"q = {q}")
        return out
    lead = np.broadcast_shapes(q.shape[:-1], qd.shape[:-1])
    n = math.prod(lead)
    Qb = np.ascontiguousarray(np.broadcast_to(q, lead + (nq,)).reshape(n, nq))
    QDb = np.ascontiguousarray(np.broadcast_to(qd, lead + (nq,)).reshape(n, nq))
    tau = np.asarray(tau, dtype=float)
    if nu == 1:
        if tau.ndim == len(lead) + 1 and tau.shape[-1] == 1:
            tau = tau[..., 0]
        T = np.broadcast_to(tau, lead).reshape(n, 1)
    else:
        if tau.shape[-1] != nu:
            raise ValueError(f"tau must have shape (..., {nu}), got {tau.shape}")
        T = np.broadcast_to(tau, lead + (nu,)).reshape(n, nu)
    dmv = dyn._dm(dm)
    DM = np.broadcast_to(np.asarray(dmv, dtype=float), lead).reshape(n)
    out = np.empty((n, nq))
    T, DM = np.ascontiguousarray(T), np.ascontiguousarray(DM)
    if kind == 0 and data[0][5] == 0.0 and n >= 64:  # CP, lumped masses: batch-major blocks
        from rsip.fast import cp

        par = n >= _PARALLEL_BLOCKS_MIN
        fn = cp.forward_batch_blocks if par else cp.forward_batch_blocks_serial
        bad = run_noticed(kind, "blocks_parallel" if par else "blocks", fn, data, Qb, QDb, T, DM, A, K, D, out)
    else:
        par = n >= _PARALLEL_MIN
        fn = closed_loop.forward_batch_parallel if par else closed_loop.forward_batch
        bad = run_noticed(kind, "batch_parallel" if par else "batch", fn, kind, data, Qb, QDb, T, DM, A, K, D, out)
    if bad >= 0:
        raise _singular(dyn, f"state {bad} of the batch: q = {Qb[bad]}")
    return out.reshape(lead + (nq,))
