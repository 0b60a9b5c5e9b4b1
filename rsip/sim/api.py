"""Simulation of any model with the dynamics contract: the driver :func:`simulate` and its backends.

Two backends integrate a model with the dynamics contract (the driver picks one, ``backend=``):

* ``"reference"``: scipy's integrators around the NumPy terms of the plant
  (``forward_dynamics(backend="numpy")``) and the controller's Python law; the plain, slow oracle.
  When ``"auto"`` cannot run compiled (a Python controller, events, another method), the same
  scipy driver runs with the plant's default forward dynamics (compiled where it has a kernel).
* ``"compiled"``: rsip's compiled Radau IIA around the numba kernels (:mod:`rsip.sim.compiled`),
  which asks the plant, the controller, its reference and the payload for their compiled forms.

A plant with its own driver (:class:`rsip.mujoco.Chain`) runs that instead. The driver imports
the backends; no backend imports the driver.

:func:`simulate` is a short sequence of private steps: ``_simulate_native`` (a plant with its own
driver), ``_checked_args`` (every argument checked, in a fixed order, into a ``_Run``),
``_compiled_run`` (the compiled backend, or None where ``"auto"`` falls back), ``_ScipyRoute``
(the scipy route: right-hand side, segments between breakpoints or samples of a hold, events) and
``_assemble`` (the :class:`Trajectory` at the output samples). :class:`Trajectory` lives in
:mod:`rsip.sim.trajectory`; :mod:`rsip.sim` re-exports this module's public names.
"""

from __future__ import annotations

import math
import time
from typing import Callable, NamedTuple, Sequence

import numpy as np
from scipy import integrate, optimize

from rsip._check import (
    MAX_CHAIN_STEPS,
    MAX_OUTPUTS,
    MAX_SAMPLES,
    MAX_VALUES,
    TORQUE_RANGE,
    check_outputs,
    check_samples,
    grown,
    pace_exceeded,
    stall_message,
    torque_bound,
)
from rsip.control.base import check_coordinate_basis, for_plant, held_at, hold_grid
from rsip.errors import NumericalError, SimulationError, UnsupportedModel
from rsip.params import validate_range
from rsip.progress import ProgressArg, check_progress, reporter
from rsip.sim.trajectory import Trajectory, _checked_arrays  # noqa: F401 (re-exported: rsip.Trajectory)

__all__ = ["Trajectory", "simulate", "constant_payload", "BACKENDS", "RTOL_RANGE", "ATOL_RANGE", "MAX_STEPS",
           "MAX_OUTPUTS", "MAX_VALUES", "MAX_SAMPLES", "MAX_CHAIN_STEPS", "TORQUE_RANGE", "PACE_STEPS"]

_METHODS = ("Radau", "BDF", "LSODA", "RK45", "DOP853")
BACKENDS = ("auto", "compiled", "reference")
"""Values of ``backend=``."""

RTOL_RANGE = (1e-13, 0.1)
"""Accepted ``rtol``: below ~1e-13 the error test asks for less than the rounding of the
right-hand side (the step size collapses and a run takes hours); above 0.1 the error
control no longer means anything (the integrator takes steps of the whole horizon)."""
ATOL_RANGE = (1e-16, 1.0)
"""Accepted ``atol`` (the states are O(1) rad and rad/s): below 1e-16 a state at zero asks
for sub-rounding precision, above 1 the error control accepts any step."""
MAX_STEPS = 1_000_000
"""Default cap on the accepted integrator steps of one run (all segments together): a 10 s
run takes ~10^3 steps at the default tolerances and ~10^5 at ``rtol = 1e-13``."""
PACE_STEPS = 200
"""Accepted steps between two checks of the pace of a run under scipy's integrators
(:func:`rsip._check.pace_exceeded`; the compiled backend checks at its pauses,
:data:`rsip.sim.compiled.PAUSE_STEPS`): a run whose step size has collapsed stops after a few such
blocks, not at ``max_steps``."""


def constant_payload(dm: float) -> Callable[[float], float]:
    return lambda t: dm


def _as_payload(payload) -> Callable[[float], float]:
    if payload is None:
        return None
    if callable(payload):
        return payload
    # the one payload check (Params.dm, the analysis, the chain's simulate): [0, DM_MAX] kg
    from rsip.params import validate_payload

    try:
        float(payload)
    except (TypeError, ValueError):
        raise ValueError(f"payload must be a number or a callable dm(t), got {payload!r}") from None
    return constant_payload(validate_payload(payload, name="payload"))


def simulate(model, *, t_final: float, x0=None, controller: Callable | None = None,
             payload: float | Callable[[float], float] | None = None, t0: float = 0.0, dt_out: float = 0.01,
             method: str = "Radau", rtol: float = 1e-7, atol: float = 1e-9, max_step: float = math.inf,
             breakpoints: Sequence[float] = (), events: Sequence[Callable] = (),
             progress: ProgressArg = False, max_steps: int = MAX_STEPS,
             backend: str | None = None, control_period: float | None = None, measurement=None) -> Trajectory:
    """Integrate ``M qdd + C qd + G + K q + D qd = A tau`` from ``x0 = [q0, qd0]``.

    Args:
      model: the plant: any model with the dynamics contract (:class:`rsip.models.base.DynamicsModel`: CP,
        SP), or a :class:`rsip.mujoco.Chain` (its fixed-step MuJoCo driver,
        :meth:`~rsip.mujoco.Chain.simulate_native`; ``method``, ``rtol``, ``atol``, ``max_step``,
        ``breakpoints`` and ``backend`` do not apply to it).
      t_final: end time [s] (> t0).
      x0: initial state ``(2 nq,)``; default zeros (straight, upright, at rest).
      controller: ``tau = u(t, q, qd)`` (scalar or ``(nu,)``); zero input if None. A controller with
        attribute ``wants_payload = True`` is called as ``u(t, q, qd, dm=dm(t))``. Its ``breakpoints``
        attribute (times of discontinuity), if any, is added to ``breakpoints``.
      payload: tip payload ``dm`` [kg], a constant or a callable ``dm(t)``; default ``params.dm``. It is the
        whole payload and replaces ``params.dm`` (as every ``dm`` argument does); a constant must be in
        ``[0, DM_MAX]`` (:func:`rsip.params.validate_payload`, the chain's check).
      dt_out: output sampling interval [s].
      method: scipy integrator; ``"Radau"`` (default) and ``"BDF"`` are stiff-capable.
      rtol, atol: relative and absolute error tolerances, scalars: ``rtol`` in :data:`RTOL_RANGE`
        ``[1e-13, 0.1]``, ``atol`` in :data:`ATOL_RANGE` ``[1e-16, 1]`` (``ValueError`` otherwise: tighter
        asks for less than rounding, looser means nothing).
      max_step: largest step [s] (> 0, ``inf``: no limit).
      breakpoints: times at which the integrator is restarted (input discontinuities).
      events: callables ``e(t, x)`` (solve_ivp convention: attributes ``terminal``, ``direction``, optional
        ``name``); zero crossings are located on the dense output.
      progress: the protocol of :mod:`rsip.progress`, in seconds simulated: False / None (default): silent;
        True: a bar on stderr when it is a terminal; a callable ``progress(done, total, what)`` gets ``done =
        t - t0`` of ``total = t_final - t0`` [s] as the run goes (after each accepted step on the scipy
        route; on the compiled one at the integrator's pauses, every 1 % of the horizon, which do not change
        the results; ``done == total`` at the end unless a terminal event stops the run first). On a
        :class:`rsip.mujoco.Chain` its driver reports the same way.
      backend: ``"reference"`` (scipy's integrators around the NumPy terms of the plant and the controller's
        Python law: the oracle), ``"compiled"`` (rsip's compiled Radau IIA around the numba kernels,
        :mod:`rsip.sim.compiled`; ``ValueError`` naming what it does not cover: events, controllers, payloads
        or references without a compiled form, models without one, methods other than Radau), or ``"auto"``
        (default: compiled when it covers the run, else scipy's integrators around the Python controller and
        the plant's default forward dynamics, its compiled kernel where it has one). ``traj.meta["backend"]``
        says which ran: ``"compiled"``, ``"reference"``, or ``"scipy"`` for that fallback of ``"auto"``
        (``meta["engine"]``: ``"compiled"`` or ``"scipy"``). Long compiled runs return to Python every few
        thousand steps, so Ctrl-C (``KeyboardInterrupt``) works.
      max_steps: most accepted integrator steps of the whole run (default :data:`MAX_STEPS`, 10^6); reaching
        it raises SimulationError with the partial trajectory.
      control_period: a zero-order hold of the controller's output at this period ``T`` [s] (finite, > 0,
        <= ``t_final - t0``); ``None`` (default) takes the controller's own ``control_period`` attribute (a
        *sampled* controller, :mod:`rsip.control.base`), else the controller acts in continuous time. A
        sampled controller is designed for its own period (its discrete model, its bandwidth bound ``0.5 /
        control_period``): another ``T`` is a ``ValueError`` naming both (build the controller for ``T``
        instead). Under a hold the controller is called exactly once per sample, in time order, at ``t_k =
        t0 + k T`` with the state at ``t_k``; its torque is held until ``t_{k+1}`` (the integrator restarts at
        every sample) and ``traj.tau`` holds the held, saturated torque (right-continuous: at ``t_k`` the new
        value); the controller's ``breakpoints`` do not apply (the input jumps only at samples). On the
        compiled backend a compiled controller runs the whole sampled loop in compiled code, a Python one is
        called from Python once per sample around compiled segments; a :class:`rsip.mujoco.Chain` gets ``T``
        in its driver (a multiple of its timestep).
      measurement: what a :class:`rsip.mujoco.Chain`'s controller sees (a :class:`rsip.mujoco.Measurement`),
        passed to its driver; ``ValueError`` on CP and SP, whose controllers see the model's own state.

    Actuation (every plant): the applied base torque is ``clip(tau, -params.tau_max, params.tau_max)`` (the
    motor limit; ``inf`` by default), recorded in ``traj.tau``; the hub inertia ``params.J_r`` is part of the
    plant's mass matrix (``M[0, 0]``) and energies; ``controller.reset()``, if any, runs once at the start.

    Limits. A run that cannot be done in bounded memory and time is refused before anything is allocated,
    with a ``ValueError`` naming the argument (the caps live in :mod:`rsip._check` and are re-exported here):

    * at most :data:`MAX_OUTPUTS` = 10^6 output samples, ``(t_final - t0) / dt_out + 1``;
    * at most :data:`MAX_SAMPLES` = 10^7 controller samples under a hold, ``(t_final - t0) / control_period``,
      and no more than ``max_steps`` (every sample restarts the integrator, so each costs at least one step);
    * ``(t_final - t0) / max_step`` at most ``max_steps``.

    While it runs, an applied torque outside the plant's validated range, ``|tau| <= TORQUE_RANGE *
    torque_scale(params)`` (:func:`rsip._check.torque_bound`: 10^6 times ``max(1 N m, k, k_r, g (J_r / L +
    (m + dm + rho L) L))``, ~1e7 N m for the paper's rod), stops it with a ``SimulationError`` naming the
    time and the torque; so does a run whose step size has collapsed so far that the rest would take more
    than :data:`rsip._check.PACE_FACTOR` = 1000 times the steps left to it, or 10 times
    (:data:`rsip._check.PACE_FACTOR_DIVERGING`) once its largest velocity or torque has grown a hundredfold
    (checked every :data:`PACE_STEPS` steps, at the compiled backend's pauses); the error says whether the
    closed loop diverges or the dynamics are stiff there.

    Returns:
      A :class:`Trajectory` sampled every ``dt_out`` (plus ``t_final``, or the terminal event).

    Raises:
      SimulationError: integrator failure, a non-finite state, a numerical failure in the model or the
        controller (``NumericalError``, ``FloatingPointError`` and other ``ArithmeticError``), or
        ``max_steps`` reached; ``.t``, ``.x`` say where, ``.trajectory`` holds the part computed before it.
      ValueError: bad arguments, or a controller returning an input of the wrong shape (the message names the
        controller, the time and the shapes).
    """
    check_progress(progress)
    controller = for_plant(model, controller, x0=x0, payload=payload, control_period=control_period)
    if getattr(model, "simulate_native", None) is not None:  # its own driver (rsip.mujoco.Chain: MuJoCo)
        return _simulate_native(model, controller, t_final=t_final, x0=x0, payload=payload, t0=t0,
                                dt_out=dt_out, events=events, progress=progress,
                                control_period=control_period, measurement=measurement)
    args = _checked_args(model, controller, t_final=t_final, x0=x0, payload=payload, t0=t0, dt_out=dt_out,
                         method=method, rtol=rtol, atol=atol, max_step=max_step, max_steps=max_steps,
                         breakpoints=breakpoints, events=events, progress=progress, backend=backend,
                         control_period=control_period, measurement=measurement)
    _reset(controller)
    traj = None if args.backend == "reference" else _compiled_run(model, controller, payload, args)
    return _ScipyRoute(model, controller, args).solve() if traj is None else traj


class _Run(NamedTuple):
    """The checked arguments of a run on a model with the dynamics contract (``_checked_args``)."""

    x0: np.ndarray
    t0: float
    t_final: float
    dt_out: float
    method: str
    rtol: float
    atol: float
    max_step: float
    max_steps: int
    breakpoints: Sequence[float]
    events: Sequence[Callable]
    progress: ProgressArg
    backend: str
    dm_of_t: Callable[[float], float] | None  # None: the model's own params.dm
    period: float | None  # the zero-order-hold period [s], None: continuous time


def _simulate_native(model, controller, *, t_final, x0, payload, t0, dt_out, events, progress, control_period,
                     measurement) -> Trajectory:
    """The run of a plant with its own driver (``model.simulate_native``; :class:`rsip.mujoco.Chain`:
    fixed-step MuJoCo): ValueError for what it does not support, the hold period checked and passed on."""
    if events:
        raise ValueError(f"events are not supported on {model!r}")
    if t0 != 0.0:
        raise ValueError(f"{model!r} starts at t0 = 0, got t0 = {t0}")
    period = _control_period(control_period, controller, t0=0.0, t_final=t_final)
    extra = {}
    if period is not None:
        extra["control_period"] = period
    if measurement is not None:
        extra["measurement"] = measurement
    return model.simulate_native(t_final=t_final, x0=x0, controller=controller, payload=payload,
                                 dt_out=dt_out, progress=progress, **extra)


def _checked_args(model, controller, *, t_final, x0, payload, t0, dt_out, method, rtol, atol, max_step,
                  max_steps, breakpoints, events, progress, backend, control_period, measurement) -> _Run:
    """The arguments of :func:`simulate` on a model with the dynamics contract, checked in this order (the
    first bad one is the ValueError), with the bounds on the run's memory and time."""
    check_coordinate_basis(model, controller)  # the chain's own driver checks it too
    if measurement is not None:
        raise ValueError(f"measurement= applies to a rsip.mujoco.Chain plant (what its controller sees); "
                         f"{getattr(model, 'name', type(model).__name__)} controllers see the model's own state: "
                         "pass measurement=None")
    nq = model.nq
    if x0 is None:
        x0 = np.zeros(2 * nq)
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (2 * nq,):
        raise ValueError(f"x0 must have shape ({2 * nq},) = [q, qd], got {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 must be finite")
    t0 = float(t0)
    t_final = float(t_final)
    if not math.isfinite(t_final) or t_final <= t0:
        raise ValueError(f"t_final must be finite and > t0 = {t0}, got {t_final}")
    if not (dt_out > 0 and math.isfinite(dt_out)):
        raise ValueError(f"dt_out must be > 0, got {dt_out}")
    check_outputs(t0, t_final, dt_out, state_size=2 * nq + 2)
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    rtol = _tolerance("rtol", rtol, RTOL_RANGE)
    atol = _tolerance("atol", atol, ATOL_RANGE)
    max_step = validate_range("max_step", max_step, lo=0.0, lo_open=True) if max_step != math.inf else math.inf
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
    max_steps = int(max_steps)
    if max_step != math.inf and (t_final - t0) / max_step > max_steps:
        raise ValueError(f"max_step = {max_step:g} s needs at least {(t_final - t0) / max_step:.4g} steps over "
                         f"t_final - t0 = {t_final - t0:g} s, more than max_steps = {max_steps:,}: raise max_step "
                         "or max_steps")
    backend = "auto" if backend is None else backend
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    dm_of_t = _as_payload(payload)  # validates a constant payload for both backends
    period = _control_period(control_period, controller, t0=t0, t_final=t_final)
    if period is not None:
        check_samples(t0, t_final, period, name="control_period", max_steps=max_steps)
    return _Run(x0=x0, t0=t0, t_final=t_final, dt_out=dt_out, method=method, rtol=rtol, atol=atol,
                max_step=max_step, max_steps=max_steps, breakpoints=breakpoints, events=events,
                progress=progress, backend=backend, dm_of_t=dm_of_t, period=period)


def _reset(controller) -> None:
    """A controller's ``reset()``, if it has one: once, at the start of the run."""
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()


def _compiled_run(model, controller, payload, args: _Run) -> Trajectory | None:
    """The run on the compiled backend (:mod:`rsip.sim.compiled`), or None when ``backend="auto"`` falls
    back to scipy's integrators; for ``backend="compiled"`` a ValueError naming what it does not cover."""
    from rsip.sim.compiled import compiled_plan, simulate_compiled

    try:
        plan = compiled_plan(model, controller=controller, payload=payload, events=args.events,
                             method=args.method, hold=args.period is not None)
    except UnsupportedModel as exc:
        if args.backend == "compiled":
            raise ValueError(f"backend='compiled' cannot run this: {exc}") from None
        return None
    t0 = args.t0
    with _sim_reporter(args) as rep:
        # the compiled route calls progress(t, t_final) at its pauses (when progress is truthy): the
        # Reporter's count is the time simulated since t0
        report = (lambda t, _t_final: rep.update(min(t - t0, rep.total))) if rep.active else False
        traj = simulate_compiled(model, t_final=args.t_final, x0=args.x0, controller=controller, payload=payload,
                                 t0=t0, dt_out=args.dt_out, rtol=args.rtol, atol=args.atol, max_step=args.max_step,
                                 breakpoints=args.breakpoints, progress=report, plan=plan,
                                 max_steps=args.max_steps, control_period=args.period)
    return _tag_branch(traj, model)


def _sim_reporter(args: _Run):
    """The run's :class:`rsip.progress.Reporter`: seconds simulated, of ``t_final - t0``."""
    return reporter(args.progress, args.t_final - args.t0, desc="simulate", unit="s", counts=False)


def _segments(args: _Run, controller) -> tuple[list[float], list[bool], np.ndarray]:
    """``(bounds, is_sample, sample_t)`` of the scipy route: the integrator restarts at every bound; under a
    hold, a segment per sample (plus the caller's breakpoints), ``is_sample[i]`` when segment ``i`` starts
    with a sample, at the times ``sample_t``; else the segments between the breakpoints of the caller and
    of the controller."""
    t0, t_final = args.t0, args.t_final
    if args.period is None:
        bps = sorted({float(b) for b in list(args.breakpoints) + list(getattr(controller, "breakpoints", ()))
                      if t0 < float(b) < t_final})
        segments = [t0] + bps + [t_final]
        return segments, [False] * (len(segments) - 1), np.zeros(0)
    bounds, is_sample, sample_t = hold_grid(t0, t_final, args.period, args.breakpoints)
    return bounds.tolist(), is_sample, sample_t


def _output_times(t0: float, t_final: float, dt_out: float) -> np.ndarray:
    """The output samples: every ``dt_out`` from ``t0``, plus ``t_final``."""
    n_out = int(math.floor((t_final - t0) / dt_out + 1e-9)) + 1
    t_out = t0 + dt_out * np.arange(n_out)
    if t_out[-1] < t_final - 1e-12:
        t_out = np.append(t_out, t_final)
    return t_out


class _ScipyRoute:
    """The scipy route of :func:`simulate`: ``backend="reference"``, or ``"auto"`` where the compiled
    backend does not cover the run.

    The state is ``y = [q, qd, W_in, W_diss]`` ``(2 nq + 2,)``: the input work and the dissipated work
    are integrated with it. :meth:`control`, :meth:`applied` and :meth:`bounded` give the torque the
    plant applies; :meth:`rhs_batch` and :meth:`jac` what the integrator asks; :meth:`solve` runs the
    segments (``_segments``) one after the other, ``_steps`` steps one of them and
    ``_events`` locates the event crossings of a step on its dense output.
    """

    def __init__(self, model, controller, args: _Run):
        self.model, self.controller, self.args = model, controller, args
        # "reference": the NumPy terms throughout (the oracle the compiled backend is tested against);
        # "auto" falling back here (a Python controller, events, another method): the plant's own
        # default forward dynamics, its compiled kernel where it has one
        self.fd_backend = "numpy" if args.backend == "reference" else "auto"
        self.dm_of_t = args.dm_of_t if args.dm_of_t is not None else constant_payload(model.params.dm)
        dyn = model.regularized
        self.Dmat = dyn.damping_matrix()
        self.wants_dm = bool(getattr(controller, "wants_payload", False))
        self.batched_ctrl = bool(getattr(controller, "batched", False))
        self.K_mat = dyn.stiffness_matrix()
        self.nq, self.nu = model.nq, model.nu
        self.ctrl_name = _describe(controller)
        self.tau_max = float(model.params.tau_max)
        self.held = []  # under a hold: the applied input of each sample so far
        self.tau_bound = torque_bound(model.params, self.dm_of_t(args.t0))

    def control(self, t, q, qd, dm):
        """Input for one state ``(nq,)`` or a batch ``(k, nq)``."""
        controller, nu = self.controller, self.nu
        if controller is None:
            shape = q.shape[:-1] + ((self.model.nu,) if self.model.nu > 1 else ())
            return np.zeros(shape)
        if q.ndim > 1 and not self.batched_ctrl:
            return np.array([self.control(t, q[i], qd[i], dm) for i in range(q.shape[0])])
        tau = controller(t, q, qd, dm=dm) if self.wants_dm else controller(t, q, qd)
        ctrl_name = self.ctrl_name
        try:
            tau_a = np.asarray(tau, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"controller {ctrl_name} returned {tau!r} at t = {t:.6g} s: expected a number "
                             f"or an array of shape {_tau_shapes(q.shape[:-1], nu)}") from None
        lead = q.shape[:-1]
        if tau_a.shape not in _tau_shapes(lead, nu):
            raise ValueError(f"controller {ctrl_name} returned an input of shape {tau_a.shape} at t = {t:.6g} s "
                             f"(q of shape {q.shape}); expected shape "
                             f"{' or '.join(str(x) for x in _tau_shapes(lead, nu))} (nu = {nu})")
        if not np.all(np.isfinite(tau_a)):
            raise NumericalError(f"controller {ctrl_name} returned a non-finite input {tau}", where="controller")
        return tau_a

    def applied(self, tau):
        """The torque the plant applies: the base torque (column 0) clipped to ``+-tau_max``."""
        tau_max = self.tau_max
        if tau_max == math.inf:
            return tau
        if self.nu == 1:
            return np.clip(tau, -tau_max, tau_max)
        tau = np.array(tau, dtype=float)
        tau[..., 0] = np.clip(tau[..., 0], -tau_max, tau_max)
        return tau

    def bounded(self, t, tau, q, qd):
        """``tau`` unless its base torque leaves the validated range (then a SimulationError)."""
        base = np.abs(np.asarray(tau, dtype=float).reshape(q.shape[:-1] + (-1,))[..., 0])
        if np.any(base > self.tau_bound):
            i = int(np.argmax(base))
            qi, qdi = (q, qd) if q.ndim == 1 else (q[i], qd[i])
            raise SimulationError(f"controller {self.ctrl_name} applies a base torque of "
                                  f"{float(base.flat[i]):.4g} N m, outside the validated range |tau| <= "
                                  f"{self.tau_bound:.3g} N m (rsip._check.torque_bound); saturate it "
                                  "(Params.tau_max) or check the controller",
                                  t=float(t), x=np.concatenate([qi, qdi]))
        return tau

    def rhs_batch(self, t, Y):
        """``Y (2 nq + 2, k)`` -> derivatives of the same shape (last two: input/dissipated work)."""
        nq, held = self.nq, self.held
        q, qd = Y[:nq].T, Y[nq : 2 * nq].T
        dm = self.dm_of_t(t)
        if self.args.period is None:
            tau = self.bounded(t, self.applied(self.control(t, q, qd, dm)), q, qd)
        else:
            tau = np.broadcast_to(held[-1], q.shape[:-1] + held[-1].shape)
        qdd = self.model.forward_dynamics(q, qd, tau, dm=dm, backend=self.fd_backend)
        p_in = self.model.generalized_force(q, qd, tau) + q @ self.K_mat.T + qd @ self.Dmat.T
        w_in = np.einsum("ki,ki->k", p_in, qd)
        w_d = np.einsum("ki,ij,kj->k", qd, self.Dmat, qd)
        return np.concatenate([qd.T, qdd.T, w_in[None], w_d[None]], axis=0)

    def rhs(self, t, y):
        return self.rhs_batch(t, y[:, None])[:, 0]

    def jac(self, t, y):
        # Forward differences, all columns in one batched model call; the two work states
        # feed nothing back, so their columns are zero.
        n_x = 2 * self.nq
        h = 1.5e-8 * np.maximum(1.0, np.abs(y[:n_x]))
        Y = np.repeat(y[:, None], n_x + 1, axis=1)
        Y[np.arange(n_x), np.arange(1, n_x + 1)] += h
        F = self.rhs_batch(t, Y)
        Jm = np.zeros((y.size, y.size))
        Jm[:, :n_x] = (F[:, 1:] - F[:, :1]) / h
        return Jm

    def inputs(self, t, q, qd, dm):
        """The applied input at the output samples ``t (n,)``: the held one under a hold."""
        period, held = self.args.period, self.held
        if period is None:
            return np.array([np.atleast_1d(self.applied(self.control(ti, q[i], qd[i], dm[i])))
                             for i, ti in enumerate(t)])
        if not held:
            return np.zeros((len(t), self.nu))
        H = np.array([np.atleast_1d(h) for h in held])
        return held_at(t, self.sample_t[: len(held)], H, period)

    def report(self, t):
        """The progress at ``t``: ``t - t0`` seconds simulated, to the run's Reporter when it moved."""
        rep = self.rep
        if rep.active:
            done = min(t - self.args.t0, rep.total)
            if done > rep.done:
                rep.update(done)

    def solve(self) -> Trajectory:
        """The run: the segments one after the other, then the trajectory (SimulationError with the part
        computed before a failure)."""
        args, model = self.args, self.model
        segments, is_sample, self.sample_t = _segments(args, self.controller)
        self.t_out = _output_times(args.t0, args.t_final, args.dt_out)
        self.samples: list[tuple[float, np.ndarray]] = []
        self.found: dict[str, list[float]] = {}
        self.ev_names = [getattr(e, "name", getattr(e, "__name__", f"event{i}"))
                         for i, e in enumerate(args.events)]
        self.y = np.concatenate([args.x0, [0.0, 0.0]])
        self.i_out = 0
        self.wall0 = time.perf_counter()
        self.stop = False
        self.t_cur, self.x_cur = args.t0, args.x0
        self.n_steps = 0
        self.qd_start = float(np.max(np.abs(args.x0[self.nq:]))) if self.nq else 0.0
        self.pace_mark = (args.t0, 0)  # (time, steps) at the last pace check
        try:
            with _sim_reporter(args) as self.rep:
                for a, b, sampled in zip(segments[:-1], segments[1:], is_sample):
                    self._steps(a, b, sampled)
                    if self.stop:
                        break
        except (SimulationError, NumericalError, np.linalg.LinAlgError, ArithmeticError) as exc:
            partial = _assemble(model, self.samples, self.inputs, self.dm_of_t, self.found, self.ev_names)
            if isinstance(exc, SimulationError):
                exc.trajectory = partial
                raise
            # a failure inside the model or the controller (e.g. CollocatedPFL's FloatingPointError):
            # reported at the last accepted step, which the partial trajectory ends near
            raise SimulationError(f"{type(exc).__name__}: {exc}", t=self.t_cur, x=np.array(self.x_cur),
                                  trajectory=partial) from exc
        while self.i_out < len(self.t_out) and not self.stop:  # the last sample at t_final exactly
            self.samples.append((self.t_out[self.i_out], self.y))
            self.i_out += 1
        traj = _assemble(model, self.samples, self.inputs, self.dm_of_t, self.found, self.ev_names)
        hold_meta = {} if args.period is None else {"control_period": args.period, "samples": len(self.held)}
        wall = time.perf_counter() - self.wall0
        object.__setattr__(traj, "meta", {**traj.meta, **hold_meta, "wall_s": wall, "method": args.method,
                                          "rtol": args.rtol, "atol": args.atol,
                                          "backend": "reference" if args.backend == "reference" else "scipy",
                                          "engine": "scipy", "steps": self.n_steps})
        return traj

    def _steps(self, a: float, b: float, sampled: bool) -> None:
        """The segment ``[a, b]``: the controller's sample at ``a`` under a hold, then scipy's steps, each
        checked, its events located and the output samples it spans taken from its dense output."""
        args, nq, t_out = self.args, self.nq, self.t_out
        y = self.y
        if sampled:  # the controller, once, on the state at the sample
            self.t_cur, self.x_cur = a, y[: 2 * nq].copy()
            qa, qda = y[:nq].copy(), y[nq:2 * nq].copy()
            tau = self.applied(self.control(a, qa, qda, self.dm_of_t(a)))
            self.held.append(self.bounded(a, tau, qa, qda))
        solver_cls = getattr(integrate, args.method)
        kw = {"jac": self.jac} if args.method in ("Radau", "BDF", "LSODA") else {}
        solver = solver_cls(self.rhs, a, y, b, rtol=args.rtol, atol=args.atol, max_step=args.max_step, **kw)
        ev_prev = [float(e(a, y[: 2 * nq])) for e in args.events]
        while solver.status == "running":
            self._check_pace()
            msg = solver.step()
            self.n_steps += 1
            if solver.status == "failed":
                raise SimulationError(str(msg), t=solver.t, x=solver.y[: 2 * nq])
            if not np.all(np.isfinite(solver.y)):
                raise SimulationError("non-finite state", t=solver.t, x=solver.y[: 2 * nq])
            sol = solver.dense_output()
            t_end_step = self._events(solver, sol, ev_prev)
            while self.i_out < len(t_out) and t_out[self.i_out] <= t_end_step + 1e-12:
                self.samples.append((t_out[self.i_out], sol(t_out[self.i_out])))
                self.i_out += 1
            if self.stop:
                if not self.samples or self.samples[-1][0] < t_end_step - 1e-12:
                    self.samples.append((t_end_step, sol(t_end_step)))
                break
            self.t_cur = solver.t
            self.x_cur = solver.y[: 2 * nq]
            self.report(self.t_cur)
        self.y = solver.y

    def _check_pace(self) -> None:
        """SimulationError once ``max_steps`` is reached, or (every :data:`PACE_STEPS` steps) when the run
        cannot finish at the pace of its last steps (:func:`rsip._check.pace_exceeded`)."""
        nq, n_steps, max_steps = self.nq, self.n_steps, self.args.max_steps
        t_cur, x_cur, qd_start = self.t_cur, self.x_cur, self.qd_start
        if n_steps >= max_steps:
            raise SimulationError(_capped_text(max_steps, qd_start, x_cur, nq), t=t_cur, x=np.array(x_cur))
        t_mark, n_mark = self.pace_mark
        if n_steps - n_mark >= PACE_STEPS:
            t_final = self.args.t_final
            qd_now = float(np.max(np.abs(x_cur[nq:2 * nq])))
            projected = pace_exceeded(t_cur, t_final, n_steps - n_mark, t_cur - t_mark, max_steps - n_steps,
                                      diverging=grown(qd_start, qd_now))
            if projected is not None:
                raise SimulationError(stall_message(
                    t=t_cur, t_final=t_final, steps=n_steps - n_mark, elapsed=t_cur - t_mark,
                    projected=projected, steps_left=max_steps - n_steps, qd_from=qd_start, qd_to=qd_now),
                    t=t_cur, x=np.array(x_cur))
            self.pace_mark = (t_cur, n_steps)

    def _events(self, solver, sol, ev_prev: list[float]) -> float:
        """The end of the step just taken: its end, or the first terminal event in it. Each event's sign
        change over the step (in its ``direction``, if any) is located on the dense output ``sol``;
        ``ev_prev`` holds the event values at the start of the step and is updated to its end."""
        nq = self.nq
        t_lo, t_hi = solver.t_old, solver.t
        t_end_step = t_hi
        for k, e in enumerate(self.args.events):
            v_new = float(e(t_hi, solver.y[: 2 * nq]))
            v_old = ev_prev[k]
            ev_prev[k] = v_new
            direction = getattr(e, "direction", 0)
            if np.sign(v_old) != np.sign(v_new) and v_old != 0.0:
                if direction and np.sign(v_new - v_old) != np.sign(direction):
                    continue
                tc = optimize.brentq(lambda tt: float(e(tt, sol(tt)[: 2 * nq])), t_lo, t_hi, xtol=1e-12)
                self.found.setdefault(self.ev_names[k], []).append(tc)
                if getattr(e, "terminal", False):
                    self.stop = True
                    t_end_step = min(t_end_step, tc)
        return t_end_step


def _capped_text(max_steps: int, qd_from: float, x, nq: int) -> str:
    """The message of a run that reached ``max_steps``: a diverging loop when its velocities grew a
    hundredfold (then the tolerances are not the cause), else the advice to loosen them."""
    qd_to = float(np.max(np.abs(np.asarray(x)[nq:2 * nq]))) if nq else 0.0
    if qd_to > 100.0 * max(qd_from, 1.0):
        return (f"maximum number of steps ({max_steps}) reached: the closed loop diverges (max |qd| grew from "
                f"{qd_from:.3g} to {qd_to:.3g}); tolerances do not help: check the controller against this plant")
    return f"maximum number of steps ({max_steps}) reached; loosen rtol/atol or raise max_steps"


def _control_period(control_period, controller, *, t0: float, t_final: float) -> float | None:
    """The hold period of the run: ``control_period``, else the controller's own ``control_period``
    attribute (a sampled controller), else None; ValueError naming the bad value, and naming both
    when ``control_period`` differs from the controller's own (a sampled controller's design
    assumes its period: running it under another hold is another, possibly unstable, loop)."""
    name = "control_period"
    own = getattr(controller, "control_period", None)
    if control_period is None:
        control_period = own
        name = f"controller {_describe(controller)}.control_period"
        if control_period is None:
            return None
    elif own is not None:
        check_same_period(control_period, own, controller)
    if isinstance(control_period, bool) or not isinstance(control_period, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number of seconds (the zero-order-hold period), got {control_period!r}")
    T = float(control_period)
    if not (math.isfinite(T) and T > 0.0):
        raise ValueError(f"{name} must be finite and > 0 [s], got {control_period!r}")
    try:
        span = float(t_final) - float(t0)
    except (TypeError, ValueError):
        span = math.inf  # a bad t_final is reported by its own check
    if T > span * (1.0 + 1e-12):
        raise ValueError(f"{name} = {T:g} s is longer than the run (t_final - t0 = {t_final - t0:g} s): the "
                         "controller would be sampled once")
    return T


def check_same_period(control_period, own, controller) -> None:
    """``ValueError`` naming both periods unless the hold ``control_period`` [s] equals the sampled
    ``controller``'s own ``control_period`` ``own`` (to 1e-9 relative). Shared with the chain."""
    try:
        T, T_own = float(control_period), float(own)
    except (TypeError, ValueError):
        return  # the period checks name the bad value
    if math.isfinite(T) and math.isfinite(T_own) and abs(T - T_own) > 1e-9 * max(abs(T), abs(T_own)):
        raise ValueError(f"control_period = {T:g} s differs from the controller's own period: "
                         f"{_describe(controller)}.control_period = {T_own:g} s (it was designed for that sample "
                         f"period; its bandwidth bound and discrete model assume it): build the controller with "
                         f"control_period={T:g}, or pass control_period=None to run it at its own period")


def _tolerance(name: str, value, rng: tuple[float, float]) -> float:
    if isinstance(value, np.ndarray) and value.ndim > 0:
        raise ValueError(f"{name} must be a scalar (per-state tolerances are not supported), "
                         f"got an array of shape {value.shape}")
    try:
        return validate_range(name, value, lo=rng[0], hi=rng[1])
    except ValueError as exc:
        raise ValueError(f"{exc} (tolerances outside this range make the integrator take no meaningful "
                         "steps or never finish)") from None


def _describe(controller) -> str:
    if controller is None:
        return "None"
    name = getattr(controller, "__qualname__", None) or getattr(controller, "__name__", None)
    return name if name else type(controller).__name__


def _tau_shapes(lead: tuple, nu: int) -> tuple[tuple, ...]:
    """Input shapes accepted from a controller for states of leading shape ``lead``."""
    return (lead, lead + (1,)) if nu == 1 else (lead + (nu,),)


def _assemble(model, samples, inputs, dm_of_t, found, ev_names) -> Trajectory:
    nq = model.nq
    dyn = model.regularized
    if samples:
        t = np.array([s[0] for s in samples])
        Y = np.array([s[1] for s in samples])
    else:
        t = np.zeros(0)
        Y = np.zeros((0, 2 * nq + 2))
    q, qd = Y[:, :nq], Y[:, nq : 2 * nq]
    dm = np.array([dm_of_t(ti) for ti in t])
    tau = inputs(t, q, qd, dm)
    tau = tau.reshape(len(t), -1) if len(t) else np.zeros((0, model.nu))
    if len(t):
        tip = model.tip_position(q)
        kin = np.array([dyn.kinetic_energy(q[i], qd[i], dm=dm[i]) for i in range(len(t))])
        pot = np.array([dyn.potential_energy(q[i], dm=dm[i]) for i in range(len(t))])
    else:
        tip = np.zeros((0, 2))
        kin = pot = np.zeros(0)
    meta = {"model": getattr(model, "name", type(model).__name__)}
    params = getattr(model, "params", None)
    if params is not None and hasattr(params, "to_dict"):
        meta["params"] = params.to_dict()
    return _tag_branch(Trajectory(
        t=t, q=q, qd=qd, tau=tau, tip=tip, dm=dm, kinetic=kin, potential=pot,
        work_in=Y[:, 2 * nq], dissipated=Y[:, 2 * nq + 1],
        events={k: np.array(v) for k, v in found.items()}, meta=meta,
    ), model)


def _tag_branch(traj, model):
    """``traj`` with ``meta["basis"]`` and ``meta["branch_weights"]`` (``w`` with ``theta_0 = q . w``,
    :meth:`~rsip.models.base.DynamicsModel.base_curvature`) where the base curvature is not
    ``q[1]`` (a Legendre-basis CP or SP): what the snap detector reads as its branch coordinate."""
    basis = getattr(model, "basis", "monomial")
    if basis != "monomial":
        traj.meta["basis"] = basis
        base_curvature = getattr(model, "base_curvature", None)
        if base_curvature is not None:
            w = np.asarray(base_curvature(np.eye(model.nq)), dtype=float)
            if not np.array_equal(w, np.eye(model.nq)[1]):
                traj.meta["branch_weights"] = w.tolist()
    return traj
