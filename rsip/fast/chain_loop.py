"""A compiled controller driving the MuJoCo chain: one call per control sample.

:meth:`rsip.mujoco.Chain.simulate` steps MuJoCo from Python (``mj_step1`` / ``mj_step2``); at
each control sample it calls :func:`measured_control`, which fits the reduced coordinates of the
chain's joint state (the measurement of :class:`rsip.mujoco.Measurement`: the least-squares fit
``q = [qpos_0, fit @ qpos_1:] + noise``, the same for the velocities) and evaluates the
controller's law with :func:`rsip.fast.closed_loop.control` -- the compiled law of the Radau
backend (the collocated PFL, or the sampled robust PFL with its state in the context), with the
context built as :func:`rsip.fast.engine.compiled_plan` builds it. The controller's model is
never the plant here (``ctrl_same = 0``): the chain has no compiled model, so the context's plant
slot is an empty tuple.

The cost of a call is mostly numba unboxing its array arguments (~0.1-0.2 us each): the law's
scratch arrays are therefore made inside the call (:func:`scratch`, the layout of
:func:`rsip.fast.engine._work`, checked by the tests) and the plant slot stays empty.

:func:`chain_plan` asks the controller for its compiled form (the protocol of
:mod:`rsip.control.base`) and raises :class:`~rsip.errors.UnsupportedModel` naming what it does not
cover; the chain then calls the controller's Python law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rsip.errors import UnsupportedModel
from rsip.fast import closed_loop

__all__ = ["ChainPlan", "chain_plan", "measured_control", "scratch"]


@njit(cache=True, inline="always")
def scratch(nq):
    """The work arrays of :func:`rsip.fast.closed_loop.control` for ``nq`` coordinates."""
    m = max(nq - 1, 1)
    return (np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq), np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq),
            np.zeros((m, m)), np.zeros(m), np.zeros((m, m)), np.zeros(nq))


@njit(cache=True)
def measured_control(t, qpos, qvel, fit, noise, dm, ctx, q, qd):
    """Base torque of the compiled law at the measured state (logged in ``ctx``).

    ``qpos, qvel (N,)`` the chain's joint state, ``fit (n, N - 1)``, ``noise (2, 1 + n)`` the
    sample's ``[dq, dqd]``; ``q, qd (1 + n,)`` receive the measurement."""
    nq = q.shape[0]
    work = scratch(nq)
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
    if ctx[0][1] == 2:  # the sampled robust law (closed_loop.LAW_KINDS), its state in ctx[9]
        # the controller's data in the plant slot (never read: ctrl_same = 0) gives the context
        # the type of the integrator's: the sampled robust law is one compile for both
        law = (ctx[0], ctx[2], ctx[2], ctx[3], ctx[4], ctx[5], ctx[6], ctx[7], ctx[8], ctx[9])
        return closed_loop.robust_control(t, q, qd, dm, law, work, True)
    return closed_loop.control(t, q, qd, dm, ctx, work, True)


@dataclass(frozen=True)
class _ReducedView:
    """What a controller's ``compiled_form(plant)`` is told of the chain: its measured ``nq``."""

    nq: int


@dataclass(frozen=True, eq=False)
class ChainPlan:
    """The compiled law of one run: ``ctx`` (its ``state``, ``ctx[9]``, fresh for this run) and
    the measurement buffers ``q, qd`` of :func:`measured_control`, and the controller's
    ``on_finish`` and ``on_state`` (or None)."""

    ctx: tuple
    q: np.ndarray
    qd: np.ndarray
    on_finish: object
    on_state: object = None

    def scratch_ctx(self) -> tuple:
        """``ctx`` with fresh copies of what a call writes (log and state): for a warm-up call
        that must leave the run's own context untouched."""
        return self.ctx[:6] + (self.ctx[6].copy(), np.zeros((3, 1)), np.zeros(3, dtype=np.int64),
                               self.ctx[9].copy())

    def finish(self) -> None:
        """Hand the controller what its compiled law met (its log and, for a sampled law, its state)."""
        if self.on_finish is not None:
            self.on_finish(*self.ctx[6:9])
        if self.on_state is not None:
            self.on_state(self.ctx[9].copy())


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
    if form["law"] not in laws:
        raise UnsupportedModel(f"control law {form['law']!r} has no compiled kernel (known: {', '.join(laws)})")
    c_mkind, c_data = form["model"]
    Kc, Dc = (np.asarray(form[k], dtype=float) for k in ("K", "D"))
    if Kc.shape != (nq, nq) or Dc.shape != (nq, nq):
        raise ValueError(f"controller model has nq = {Kc.shape[0]}, the measurement gives {nq}")
    r_name, ref_par = form["reference"]
    if r_name not in refs:
        raise UnsupportedModel(f"reference law {r_name!r} has no compiled kernel (known: {', '.join(refs)})")
    g = form["gains"]
    cf = np.array([g["kp"], g["kd"], g["rcond_tol"], g["rcond_warn"], g["torque_limit"],
                   0.0, 0.0, 0.0, 0.0, 0.0], dtype=float)  # payload slots unused: dm is passed
    kinds = np.array([c_mkind, laws[form["law"]], c_mkind, 0, refs[r_name], nq],
                     dtype=np.int64)
    mats = np.zeros((5, nq, nq))
    mats[2], mats[3] = Kc, Dc
    mats[4, 0, 0] = 1.0
    cap = max(int(form["log_capacity"]), 1)
    log_stats = np.array([0.0, 0.0, 0.0, math.inf, math.nan, 0.0])
    ctx = (kinds, (), c_data, cf, np.asarray(ref_par, dtype=float), mats, log_stats, np.zeros((3, cap)),
           np.zeros(3, dtype=np.int64), closed_loop.law_state(form))
    return ChainPlan(ctx=ctx, q=np.zeros(nq), qd=np.zeros(nq), on_finish=form["on_finish"],
                     on_state=form.get("on_state"))
