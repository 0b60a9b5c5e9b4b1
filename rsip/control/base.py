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
     restarts its integrator there.
3. Optional compiled form, ``compiled_form(plant) -> dict``, for the compiled backend
   (:mod:`rsip.fast.engine`); without one ``backend="auto"`` runs the controller under scipy's
   integrators and ``backend="compiled"`` refuses.
   ``plant`` is the integrated model (``model.regularized``). Return the law and its data::

       {"law": "collocated_pfl",                 # a law rsip.fast.closed_loop implements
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
   (how many of each row are filled). A subclass that changes ``__call__`` must not inherit a
   compiled form of its parent (the compiled code would run the parent's law).

Which plants. With the dynamics contract (CP, SP) the driver passes ``q, qd`` of the model;
with :class:`rsip.mujoco.Chain` (``simulate(chain, controller=...)``) it passes the chain's
reduced coordinates (the same meaning as CP's for ``nq = 3``) at the chain's fixed MuJoCo step,
never batched and never compiled. A controller that reads no model attribute of the plant runs
on every plant.
"""

from __future__ import annotations

from typing import Any

from rsip.errors import UnsupportedModel

__all__ = ["Controller"]


class Controller:
    """Optional base of controllers: the protocol above with its defaults (no payload, not
    batched, no breakpoints, no compiled form)."""

    wants_payload: bool = False
    batched: bool = False
    breakpoints: tuple[float, ...] = ()

    def __call__(self, t: float, q, qd, **kw):  # pragma: no cover - abstract
        raise NotImplementedError

    def compiled_form(self, plant) -> dict[str, Any]:
        """The compiled law (see the module documentation), or UnsupportedModel: none here."""
        raise UnsupportedModel(f"controller {type(self).__name__} has no compiled form: it runs under scipy")
