"""The controller protocol: what :func:`rsip.simulate` asks of a controller, on every plant.

A controller is any callable ``tau = u(t, q, qd)``; the attributes below are optional and read
with their defaults when absent, so a plain function or lambda is a controller. :class:`Controller`
writes the protocol down once (with those defaults); deriving from it is optional.

Adding a controller
-------------------
1. Implement ``__call__(self, t, q, qd)`` returning the input ``tau``: ``t`` a float [s], ``q,
   qd`` the plant's coordinates ``(nq,)`` [rad, rad/s]; the result a float (``nu == 1``) or
   ``(nu,)`` [N m]. Raise ``FloatingPointError`` (or :class:`~rsip.errors.NumericalError`) on a
   non-finite torque: the driver reports it as a ``SimulationError`` with the time and state.
2. Optional attributes (class attributes are enough):

   * ``wants_payload = True``: the driver calls ``u(t, q, qd, dm=dm)`` with the payload ``dm(t)``
     [kg] of the run (the controller's model may then use the same tip mass as the plant).
   * ``batched = True``: ``__call__`` also takes ``q, qd (k, nq)`` and returns ``(k,)`` (or
     ``(k, nu)``); the scipy driver then evaluates its finite-difference Jacobian in one
     call instead of ``2 nq`` calls.
   * ``breakpoints``: times [s] at which ``tau`` is not smooth (a reference step); the driver
     restarts its integrator there (not under a hold: the input then jumps only at samples).
   * ``control_period`` (a float [s]): a *sampled* controller, run under a zero-order hold at
     that period when ``simulate(..., control_period=None)`` (an explicit ``control_period=``
     overrides it). See "Sampled controllers" below.
   * ``reset()``: called by the driver once at the start of each run, before the first call
     (a controller with internal state: integrators, filters, the last sample).
3. Optional compiled form, ``compiled_form(plant) -> dict``, for the compiled backend
   (:mod:`rsip.fast.engine`); without one ``backend="auto"`` runs the controller under scipy's
   integrators and ``backend="compiled"`` refuses.
   ``plant`` is the integrated model (``model.regularized``). Return the law and its data::

       {"law": "collocated_pfl",                 # a law rsip.fast.closed_loop implements
                                                  # (rsip.fast.closed_loop.LAW_KINDS)
        "model": controller_model.compiled_kernel(),  # (kind, data) of the controller's model
        "K": (nq, nq), "D": (nq, nq),            # the controller model's stiffness, damping
        "gains": {"kp", "kd", "rcond_tol", "rcond_warn", "torque_limit" (inf: none)},
        "reference": reference.compiled_form(),  # (law, parameters), rsip.references
        "log_capacity": int,                      # most event times the run may record
        "on_finish": callable(stats, times, counts)}  # what the compiled law met, see below

   or raise :class:`~rsip.errors.UnsupportedModel` saying why there is none (then ``"auto"``
   runs under scipy and ``"compiled"`` refuses). ``on_finish`` gets ``stats (6,)``
   ``[n_calls, n_near_singular, n_damped, min_rcond, t_min_rcond, n_saturated]``, ``times (3,
   log_capacity)`` (near-singular, damped, saturated evaluation times) and ``counts (3,)``
   (how many of each row are filled); it may be None. A subclass that changes ``__call__`` must
   not inherit a compiled form of its parent (the compiled code would run the parent's law).

   A *sampled* law (``rsip.fast.closed_loop.SAMPLED_LAWS``: ``"robust_pfl"``, of
   :class:`rsip.control.robust.RobustPFL`) keeps a discrete state between samples and runs only
   under a zero-order hold. Its form adds the law's options (``"observer_gain"``, ``"inertia"``),
   from which :func:`rsip.fast.closed_loop.law_state` makes the state, fresh for every run (what
   the Python ``reset()`` does), and optionally ``"on_state": callable(state)``, handed a copy of
   the state at the end of the run.

Sampled controllers (a zero-order hold)
---------------------------------------
Under ``simulate(..., control_period=T)`` (or a controller's own ``control_period``) the driver,
on every plant and backend:

1. calls ``reset()`` once, if the controller has it;
2. calls the controller exactly once per sample, in time order, at ``t_k = t0 + k T``
   (``k = 0, 1, ...`` while ``t_k < t_final``) with the plant's state at ``t_k``
   (:func:`hold_grid` gives the instants, both backends use it);
3. holds the returned torque, saturated by the plant (``clip(tau, -params.tau_max,
   params.tau_max)``), constant until ``t_{k+1}`` (the integrator restarts at each sample);
4. records the held torque in ``traj.tau`` (right-continuous: at ``t_k`` the new value,
   :func:`held_at`).

So a controller with internal state (a discrete integrator, a filter) may update it on every
call: each call is one sample. On the compiled backend a controller with a compiled form runs the
whole sampled loop in compiled code; any other one is called from Python once per sample, the
compiled integrator doing each segment (a 60 s run at 1 kHz costs 60 000 Python calls).

Which plants. With the dynamics contract (CP, SP) the driver passes ``q, qd`` of the model;
with :class:`rsip.mujoco.Chain` (``simulate(chain, controller=...)``) it passes the chain's
reduced coordinates (the same meaning as CP's for ``nq = 3``) at the chain's fixed MuJoCo step,
never batched. A controller with a compiled form is evaluated there in compiled code too, once
per sample from the MuJoCo loop (:mod:`rsip.fast.chain_loop`; ``Chain.simulate(backend=
"reference")`` calls its Python law instead); ``compiled_form`` then gets a view with only
``nq`` (the measured order). A controller that reads no model attribute of the plant runs on
every plant.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rsip.errors import UnsupportedModel

__all__ = ["Controller", "hold_grid", "held_at", "check_coordinate_basis"]


def check_coordinate_basis(plant, controller) -> None:
    """Refuse a controller whose model reads the plant's state in another curvature basis.

    A controller designed on a model (its ``model`` attribute: :class:`~rsip.control.CollocatedPFL`,
    :class:`~rsip.control.robust.RobustPFL`) reads the plant's ``q, qd`` as that model's
    coordinates. CP and SP (and the MuJoCo chain's reduced view, which reports monomial CP
    coordinates) share them only in the same basis (``basis`` attribute, ``"monomial"`` when
    absent): a ``CurvatureModel(..., basis="legendre")`` controller on a monomial plant would act
    on the wrong curvature, silently. ValueError naming both."""
    model = getattr(controller, "model", None)
    if model is None or not hasattr(model, "nq"):
        return
    mine = getattr(model, "basis", "monomial")
    theirs = getattr(plant, "basis", "monomial")
    if mine != theirs:
        name = getattr(model, "name", type(model).__name__)
        pname = getattr(plant, "name", type(plant).__name__)
        raise ValueError(f"the controller's model {name} has basis={mine!r} coordinates, the plant {pname} "
                         f"basis={theirs!r}: build both in one basis (the chain's reduced view is monomial; "
                         "CurvatureModel.monomial_coordinates / from_monomial convert states)")


def hold_grid(t0: float, t_final: float, period: float, breakpoints=()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments of a zero-order-hold run: the sample times ``t_k = t0 + k period`` (``< t_final``),
    plus the ``breakpoints`` strictly inside and not on a sample, plus ``t_final``.

    Returns ``bounds (n_seg + 1,)``, ``is_sample (n_seg,)`` (whether the controller is sampled at
    ``bounds[i]``) and the sample times ``(n_samples,)``. Shared by both backends of
    :func:`rsip.simulate`, so that they hold at the same instants."""
    n = max(1, int(math.ceil((t_final - t0) / period - 1e-9)))
    ts = t0 + period * np.arange(n)
    tol = 1e-9 * period
    extra = sorted({float(b) for b in breakpoints if t0 < float(b) < t_final - tol})
    extra = [b for b in extra if abs(ts[min(int(round((b - t0) / period)), n - 1)] - b) > tol]
    starts = np.concatenate([ts, np.asarray(extra, dtype=float)])
    flag = np.concatenate([np.ones(n, dtype=bool), np.zeros(len(extra), dtype=bool)])
    order = np.argsort(starts, kind="stable")
    return np.append(starts[order], t_final), flag[order], ts


def held_at(t: np.ndarray, sample_times: np.ndarray, held: np.ndarray, period: float) -> np.ndarray:
    """The held value at each time ``t``: ``held[k]`` for ``t_k <= t < t_{k+1}`` (right-continuous:
    at a sample time the new value), ``(len(t),)``."""
    k = np.searchsorted(sample_times, np.asarray(t, dtype=float) + 1e-9 * period, side="right") - 1
    return held[np.clip(k, 0, len(held) - 1)] if len(held) else np.full(len(t), np.nan)



class Controller:
    """Optional base of controllers: the protocol above with its defaults (no payload, not
    batched, no breakpoints, no compiled form)."""

    wants_payload: bool = False
    batched: bool = False
    breakpoints: tuple[float, ...] = ()
    control_period: float | None = None

    def __call__(self, t: float, q, qd, **kw):  # pragma: no cover - abstract
        raise NotImplementedError

    def compiled_form(self, plant) -> dict[str, Any]:
        """The compiled law (see the module documentation), or UnsupportedModel: none here."""
        raise UnsupportedModel(f"controller {type(self).__name__} has no compiled form: it runs under scipy")
