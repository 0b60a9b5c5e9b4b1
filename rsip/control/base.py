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
     must equal it: a sampled controller is designed for its own period, so another hold is a
     ``ValueError`` naming both). See "Sampled controllers" below.
   * ``reset()``: called by the driver once at the start of each run, before the first call
     (a controller with internal state: integrators, filters, the last sample).
3. Optional compiled form, ``compiled_form(plant) -> CompiledLaw``, for the compiled backend
   (:mod:`rsip.sim.compiled`); without one ``backend="auto"`` runs the controller under scipy's
   integrators and ``backend="compiled"`` refuses.
   ``plant`` is the integrated model (``model.regularized``). Return a :class:`CompiledLaw`
   (its fields: the law's name, a law :mod:`rsip.fast.closed_loop` implements, the controller
   model's ``compiled_kernel()``, its ``K`` and ``D``, the gains and limits, the reference's
   ``compiled_form()``, and what the run hands back) or raise
   :class:`~rsip.errors.UnsupportedModel` saying why there is none (then ``"auto"`` runs under
   scipy and ``"compiled"`` refuses). A subclass that changes ``__call__`` must not inherit a
   compiled form of its parent (the compiled code would run the parent's law).

   A *sampled* law (``rsip.fast.closed_loop.SAMPLED_LAWS``: ``"robust_pfl"``, of
   :class:`rsip.control.robust.RobustPFL`) keeps a discrete state between samples and runs only
   under a zero-order hold. Its form sets the law's options (``observer_gain``, ``inertia``,
   ``bandwidth``), from which :func:`rsip.fast.closed_loop.law_state` makes the state, fresh
   for every run (what the Python ``reset()`` does), and optionally ``on_state``, handed a copy
   of the state at the end of the run.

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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rsip.errors import UnsupportedModel

__all__ = ["CompiledLaw", "Controller", "ConvertedController", "check_coordinate_basis", "coordinate_change", "for_plant",
           "held_at", "hold_grid", "model_state", "paper_coordinates", "plant_state"]


@dataclass(frozen=True, eq=False)
class CompiledLaw:
    """A controller's law for the compiled code (what ``compiled_form(plant)`` returns).

    ``law`` names a law of :data:`rsip.fast.closed_loop.LAW_KINDS` (``"collocated_pfl"``,
    ``"robust_pfl"``); ``model`` is the controller model's ``compiled_kernel()`` (a
    :class:`rsip.fast.layout.KernelForm`), ``K`` and ``D`` its stiffness and damping ``(nq,
    nq)``; ``reference`` the reference's ``compiled_form()`` ``(law, parameters)``
    (:mod:`rsip.references`). Gains ``kp`` [1/s^2] and ``kd`` [1/s]; ``torque_limit`` [N m]
    the controller's own clip (inf: none); ``rcond_tol`` the Tikhonov threshold and
    ``rcond_warn`` the warning threshold of ``rcond(M22)`` (the collocated PFL's).

    What the run hands back: ``on_finish(stats, times, counts)`` (or None) gets the compiled
    log, ``stats (6,)`` ``[n_calls, n_near_singular, n_damped, min_rcond, t_min_rcond,
    n_saturated]`` (:mod:`rsip.fast.layout` ``LOG_*``), ``times (3, log_capacity)``
    (near-singular, damped, saturated evaluation times) and ``counts (3,)`` (how many of each
    row are filled); ``on_state(state)`` (or None) a copy of a sampled law's state at the end.

    The sampled robust law's options: ``observer_gain`` in [0, 1], ``inertia`` (``"initial"``,
    None or a float [kg m^2]) and ``bandwidth`` [rad/s] of its reference model
    (:class:`rsip.control.robust.RobustPFL`)."""

    law: str
    model: tuple
    K: np.ndarray
    D: np.ndarray
    kp: float
    kd: float
    reference: tuple
    torque_limit: float = math.inf
    rcond_tol: float = 0.0
    rcond_warn: float = 0.0
    log_capacity: int = 1
    on_finish: Callable | None = None
    on_state: Callable | None = None
    observer_gain: float = 0.0
    inertia: Any = "initial"
    bandwidth: float = 0.0

    def gains(self) -> np.ndarray:
        """``[kp, kd, rcond_tol, rcond_warn, torque_limit]``: the controller's slots of the
        compiled ``cf`` (``rsip.fast.layout.CF_GAINS``)."""
        lim = math.inf if self.torque_limit is None else float(self.torque_limit)
        return np.array([self.kp, self.kd, self.rcond_tol, self.rcond_warn, lim], dtype=float)


def _describe(obj) -> str:
    """``CP(basis='legendre', L=2)``: a model's name and what fixes its coordinates."""
    name = getattr(obj, "name", type(obj).__name__)
    extra = [f"basis={getattr(obj, 'basis', 'monomial')!r}"]
    L = getattr(getattr(obj, "params", None), "L", None)
    if L is not None:
        extra.append(f"L={L:g}")
    modes = getattr(obj, "modes", None)
    if isinstance(modes, dict) and set(modes) != {"kz"}:
        extra.append(f"modes={modes}")
    return f"{name}({', '.join(extra)})"


def _cp_map(obj):
    """``(known, T)``: whether ``obj`` states its coordinates (``cp_coordinate_map``), and then
    ``T (nq, nq)`` with ``q_CP = T q`` (None: no CP coordinates describe them)."""
    ask = getattr(obj, "cp_coordinate_map", None)
    if not callable(ask):
        return False, None
    T = ask()
    return True, (None if T is None else np.asarray(T, dtype=float))


def coordinate_change(plant, model) -> np.ndarray | None:
    """``P (nq, nq)`` with ``q_model = P q_plant`` (velocities alike): how a controller designed on
    ``model`` reads the state of ``plant``; ``None`` when the two share their coordinates.

    Coordinates differ in the curvature basis (``basis``: monomial or Legendre) and, between CP
    and SP, in scale: CP's curvature is per unit normalised length, SP's per metre, so ``q_CP =
    diag(1, L, L^2, ..) q_SP`` (:func:`rsip.models.sp.cp_sp_scaling`; the paper's eq. 42 holds at
    ``L = 1`` only). Each model states its own map to the paper's CP coordinates,
    ``cp_coordinate_map()`` (``q_CP = T q``); then ``P = T_model^-1 T_plant``, exact (bending-only
    planar coordinates: a linear map of the same curvature polynomial). A model without that
    method is taken at its ``basis`` name (``"monomial"`` when absent), as before.

    ValueError naming both when no exact map exists: a model with other strain modes (shear,
    twist) against one in other coordinates, or a model that does not state its coordinates
    against one that differs. Models of different ``nq`` give None here (the controller itself
    refuses them, naming both orders)."""
    if model is None or not hasattr(model, "nq") or model is plant:
        return None
    if getattr(plant, "nq", None) != model.nq:
        return None
    known_m, Tm = _cp_map(model)
    known_p, Tp = _cp_map(plant)
    same_name = getattr(model, "basis", "monomial") == getattr(plant, "basis", "monomial")
    if Tm is not None and Tp is not None:
        P = np.linalg.solve(Tm, Tp)
        if np.allclose(P, np.eye(model.nq), rtol=0.0, atol=1e-13):
            return None
        return P
    if not known_m and not known_p and same_name:
        return None
    identity = [T is not None and np.allclose(T, np.eye(model.nq), rtol=0.0, atol=1e-13) for T in (Tm, Tp)]
    if same_name and (known_m != known_p) and any(identity):  # a user model on the paper's coordinates
        return None
    if (Tm is None and Tp is None and known_m and known_p and type(model) is type(plant) and same_name
            and getattr(model, "modes", None) == getattr(plant, "modes", None)
            and getattr(model.params, "L", None) == getattr(plant.params, "L", None)):
        return None  # the same model family in the same coordinates (e.g. SP with shear modes)
    raise ValueError(f"the controller's model {_describe(model)} and the plant {_describe(plant)} have different "
                     "coordinates and no exact map between them: build the controller on a model in the plant's "
                     "coordinates (CurvatureModel.monomial_coordinates / from_monomial and "
                     "rsip.models.sp.cp_from_sp / sp_from_cp convert states)")


def check_coordinate_basis(plant, controller, *, fitted: bool = False) -> None:
    """Refuse a controller whose model cannot read the plant's coordinates (ValueError naming
    both; see :func:`coordinate_change`).

    A controller designed on a model (its ``model`` attribute: :class:`~rsip.control.CollocatedPFL`,
    :class:`~rsip.control.robust.RobustPFL`) reads the plant's ``q, qd`` as that model's
    coordinates. ``fitted=True``: the plant's reduced view is a fit that is expressed in the
    controller model's own coordinates (the MuJoCo chain, :meth:`rsip.mujoco.Measurement.fit_matrix`):
    any model with an exact map to the paper's CP coordinates (``cp_coordinate_map``) is accepted,
    and a model without one must be in the monomial basis."""
    model = getattr(controller, "model", None)
    if model is None or not hasattr(model, "nq") or model is plant:
        return
    if fitted:
        known, T = _cp_map(model)
        if T is None and (known or getattr(model, "basis", "monomial") != "monomial"):
            pname = getattr(plant, "name", type(plant).__name__)
            raise ValueError(f"the controller's model {_describe(model)} has coordinates that no curvature fit of "
                             f"the plant {pname} describes (only bending, kz, maps to the chain's reduced view)")
        return
    coordinate_change(plant, model)


def model_state(plant, model, x) -> np.ndarray | None:
    """The state ``x = [q, qd] (2 nq,)`` of ``plant`` in the coordinates of ``model``
    (:func:`coordinate_change`; for a plant with its own driver, the chain, ``x`` is its reduced
    view, the paper's CP coordinates), or None where they have different orders."""
    x = np.asarray(x, dtype=float).reshape(-1)
    nq = x.size // 2
    if getattr(model, "nq", None) != nq:
        return None
    if hasattr(plant, "simulate_native"):  # the chain's reduced view: the paper's CP coordinates
        _, T = _cp_map(model)
        P = None if T is None else np.linalg.inv(T)
    else:
        P = coordinate_change(plant, model)
    if P is None:
        return x.copy()
    return np.concatenate([P @ x[:nq], P @ x[nq:]])


def plant_state(plant, model, x) -> np.ndarray:
    """The state ``x = [q, qd] (2 nq,)`` of ``model`` (a design's initial state) in the
    coordinates of ``plant``, the inverse of :func:`model_state`: ``P^-1`` of
    :func:`coordinate_change` for a model of the dynamics contract; the paper's CP coordinates
    (``T_model x``, ``cp_coordinate_map``) for a plant with its own driver (the chain, whose
    ``x0`` is its reduced view). ValueError naming both where no exact map exists."""
    x = np.asarray(x, dtype=float).reshape(-1)
    nq = x.size // 2
    if hasattr(plant, "simulate_native"):
        known, T = _cp_map(model)
        if T is None:
            if known or getattr(model, "basis", "monomial") != "monomial":
                check_coordinate_basis(plant, _Designed(model), fitted=True)  # raises, naming both
            return x.copy()
    else:
        P = coordinate_change(plant, model)
        if P is None:
            return x.copy()
        T = np.linalg.inv(P)
    if T.shape != (nq, nq):
        return x.copy()
    return np.concatenate([T @ x[:nq], T @ x[nq:]])


def paper_coordinates(plant, q) -> np.ndarray:
    """The paper's CP coordinates ``[theta_r, theta_0, ..]`` of the states ``q (..., nq)`` of
    ``plant`` (its ``cp_coordinate_map``; ``q`` itself for a plant that does not state one, e.g.
    the chain's reduced view, which is in them already): ``theta_0 = kappa(0)`` means the same on
    every plant."""
    q = np.asarray(q, dtype=float)
    _, T = _cp_map(plant)
    if T is None or T.shape != (q.shape[-1],) * 2:
        return q.copy()
    return q @ T.T


class _Designed:
    """A stand-in controller of ``model`` (for :func:`check_coordinate_basis`)."""

    def __init__(self, model) -> None:
        self.model = model


class ConvertedController:
    """A controller whose model reads another plant's coordinates: it is called with
    ``q_model = P q_plant``, ``qd_model = P qd_plant`` (:func:`coordinate_change`), so that its
    law acts on the curvature the plant has. The torque needs no map: ``theta_r`` is the same
    coordinate in every model (``P[0] = e_0``).

    Made by :func:`for_plant` (which :func:`rsip.simulate` calls); the protocol attributes
    (``wants_payload``, ``batched``, ``breakpoints``, ``control_period``, ``reset``) are the
    wrapped controller's, and what it records (a :class:`~rsip.control.pfl.ControllerLog`, an
    observer's state) stays on it. It has no compiled form (the compiled laws read the plant's
    state directly): a continuous controller then runs under scipy's integrators
    (``backend="auto"``), a sampled one from Python once per sample."""

    def __init__(self, controller, P: np.ndarray) -> None:
        self.controller = controller
        self.P = np.array(P, dtype=float)
        self.P.setflags(write=False)
        self._PT = np.ascontiguousarray(self.P.T)
        self.wants_payload = bool(getattr(controller, "wants_payload", False))
        self.batched = bool(getattr(controller, "batched", False))
        self.control_period = getattr(controller, "control_period", None)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return tuple(getattr(self.controller, "breakpoints", ()))

    def reset(self) -> None:
        """The wrapped controller's ``reset()``, if it has one."""
        inner = getattr(self.controller, "reset", None)
        if callable(inner):
            inner()

    def __repr__(self) -> str:
        return f"ConvertedController({self.controller!r})"

    def __call__(self, t, q, qd, **kw):
        q = np.asarray(q, dtype=float) @ self._PT
        qd = np.asarray(qd, dtype=float) @ self._PT
        return self.controller(t, q, qd, **kw)

    def compiled_form(self, plant) -> CompiledLaw:
        raise UnsupportedModel(f"controller {self.controller!r} reads the plant's state converted to its model's "
                               "coordinates: it runs in Python")


def for_plant(plant, controller, *, x0=None, payload=None, control_period=None):
    """What the driver runs on ``plant`` for ``controller``, checked before the run
    (:func:`rsip.simulate` calls it first):

    1. coordinates (:func:`coordinate_change`): the controller itself when its model reads the
       plant's coordinates, a :class:`ConvertedController` where an exact map converts them,
       ValueError naming both otherwise. A plant with its own driver (``simulate_native``: the
       MuJoCo chain) fits its reduced view to the controller model's coordinates itself
       (:func:`check_coordinate_basis` with ``fitted=True``).
    2. the design: a controller with ``check_plant(plant, *, x0, dm, control_period)`` is asked
       whether its design holds on this plant (it warns with :class:`~rsip.errors.DesignWarning`
       where an analysis predicts failure, e.g. an unstable sampled loop); ``x0`` the initial
       state in the plant's coordinates (None: zeros), ``dm`` the payload at the start [kg],
       ``control_period`` the hold the run uses (None: continuous).

    A plain callable (no ``model``, no ``check_plant``) is returned as it is."""
    if controller is None:
        return None
    model = getattr(controller, "model", None)
    run = controller
    if hasattr(plant, "simulate_native"):
        check_coordinate_basis(plant, controller, fitted=True)
    else:
        P = coordinate_change(plant, model)
        if P is not None:
            run = ConvertedController(controller, P)
    check = getattr(controller, "check_plant", None)
    if callable(check):
        period = control_period if control_period is not None else getattr(controller, "control_period", None)
        try:  # a bad payload or x0 is the driver's to report, with its own message
            dm = payload(0.0) if callable(payload) else payload
            dm = float(getattr(getattr(plant, "params", None), "dm", 0.0) if dm is None else dm)
        except (TypeError, ValueError, ArithmeticError):
            return run
        check(plant, x0=x0, dm=dm, control_period=period)
    return run


def hold_grid(t0: float, t_final: float, period: float, breakpoints=()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments of a zero-order-hold run: the sample times ``t_k = t0 + k period`` (``< t_final``),
    plus the ``breakpoints`` strictly inside and not on a sample, plus ``t_final``.

    Returns ``bounds (n_seg + 1,)``, ``is_sample (n_seg,)`` (whether the controller is sampled at
    ``bounds[i]``) and the sample times ``(n_samples,)``. Shared by both backends of
    :func:`rsip.simulate`, so that they hold at the same instants. More than
    :data:`rsip._check.MAX_SAMPLES` samples is a ``ValueError`` naming ``period``, raised before
    anything is allocated."""
    from rsip._check import check_samples

    n = check_samples(t0, t_final, period, name="period")
    ts = t0 + period * np.arange(n)
    tol = 1e-9 * period
    extra = sorted({float(b) for b in breakpoints if t0 < float(b) < t_final - tol})
    extra = [b for b in extra if abs(ts[min(round((b - t0) / period), n - 1)] - b) > tol]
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

    def compiled_form(self, plant) -> CompiledLaw:
        """The compiled law (see the module documentation), or UnsupportedModel: none here."""
        raise UnsupportedModel(f"controller {type(self).__name__} has no compiled form: it runs under scipy")
