"""Simulation of any model with the dynamics contract: the driver :func:`simulate` and its backends.

Two backends integrate a model with the dynamics contract (the driver picks one, ``backend=``):

* ``"reference"``: scipy's integrators around the NumPy terms of the plant
  (``forward_dynamics(backend="numpy")``) and the controller's Python law; the plain, slow oracle.
  When ``"auto"`` cannot run compiled (a Python controller, events, another method), the same
  scipy driver runs with the plant's default forward dynamics (compiled where it has a kernel).
* ``"compiled"``: rsip's compiled Radau IIA around the numba kernels (:mod:`rsip.sim.compiled`),
  which asks the plant, the controller, its reference and the payload for their compiled forms.

A plant with its own driver (:class:`rsip.mujoco.Chain`) runs that instead. The driver imports
the backends; no backend imports the driver. :class:`Trajectory` lives in :mod:`rsip.sim.trajectory`;
:mod:`rsip.sim` re-exports this module's public names.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Callable, Sequence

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
from rsip.control.base import for_plant, held_at, hold_grid
from rsip.errors import NumericalError, SimulationError, UnsupportedModel
from rsip.models.base import backend_name
from rsip.params import validate_range
from rsip.sim.trajectory import Trajectory, _checked_arrays  # noqa: F401 (re-exported: rsip.Trajectory)

__all__ = ["Trajectory", "simulate", "constant_payload", "BACKENDS", "RTOL_RANGE", "ATOL_RANGE", "MAX_STEPS",
           "MAX_OUTPUTS", "MAX_VALUES", "MAX_SAMPLES", "MAX_CHAIN_STEPS", "TORQUE_RANGE", "PACE_STEPS"]

_METHODS = ("Radau", "BDF", "LSODA", "RK45", "DOP853")
BACKENDS = ("auto", "compiled", "reference")
"""Values of ``backend=`` (``engine="scipy"``, the older spelling, means ``"reference"``)."""
_ALIASES = {"scipy": "reference"}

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


def simulate(
    model,
    *,
    t_final: float,
    x0=None,
    controller: Callable | None = None,
    payload: float | Callable[[float], float] | None = None,
    t0: float = 0.0,
    dt_out: float = 0.01,
    method: str = "Radau",
    rtol: float = 1e-7,
    atol: float = 1e-9,
    max_step: float = math.inf,
    breakpoints: Sequence[float] = (),
    events: Sequence[Callable] = (),
    progress: bool | Callable[[float, float], None] = False,
    engine: str | None = None,
    max_steps: int = MAX_STEPS,
    backend: str | None = None,
    control_period: float | None = None,
    measurement=None,
) -> Trajectory:
    """Integrate ``M qdd + C qd + G + K q + D qd = A tau`` from ``x0 = [q0, qd0]``.

    Args:
      model: the plant: any model with the dynamics contract
        (:class:`rsip.models.base.DynamicsModel`: CP, SP), or a :class:`rsip.mujoco.Chain` (its
        fixed-step MuJoCo driver, :meth:`~rsip.mujoco.Chain.simulate_native`; ``method``,
        ``rtol``, ``atol``, ``max_step``, ``breakpoints`` and ``engine`` do not apply to it).
      t_final: end time [s] (> t0).
      x0: initial state ``(2 nq,)``; default zeros (straight, upright, at rest).
      controller: ``tau = u(t, q, qd)`` (scalar or ``(nu,)``); zero input if None. A controller
        with attribute ``wants_payload = True`` is called as ``u(t, q, qd, dm=dm(t))``. Its
        ``breakpoints`` attribute (times of discontinuity), if any, is added to ``breakpoints``.
      payload: tip payload ``dm`` [kg], a constant or a callable ``dm(t)``; default ``params.dm``.
        It is the whole payload and replaces ``params.dm`` (as every ``dm`` argument does); a
        constant must be in ``[0, DM_MAX]`` (:func:`rsip.params.validate_payload`, the chain's check).
      dt_out: output sampling interval [s].
      method: scipy integrator; ``"Radau"`` (default) and ``"BDF"`` are stiff-capable.
      rtol, atol: relative and absolute error tolerances, scalars: ``rtol`` in
        :data:`RTOL_RANGE` ``[1e-13, 0.1]``, ``atol`` in :data:`ATOL_RANGE` ``[1e-16, 1]``
        (``ValueError`` otherwise: tighter asks for less than rounding, looser means nothing).
      max_step: largest step [s] (> 0, ``inf``: no limit).
      breakpoints: times at which the integrator is restarted (input discontinuities).
      events: callables ``e(t, x)`` (solve_ivp convention: attributes ``terminal``,
        ``direction``, optional ``name``); zero crossings are located on the dense output.
      progress: True prints a line every ~10 % of the horizon; a callable gets ``(t, t_final)``.
      backend: ``"reference"`` (scipy's integrators around the NumPy terms of the plant and the
        controller's Python law: the oracle), ``"compiled"`` (rsip's compiled Radau IIA around the
        numba kernels, :mod:`rsip.sim.compiled`; raises ``ValueError`` naming what it does not
        cover: events, controllers/payloads/references without a compiled form, models without
        one, methods other than Radau), or ``"auto"`` (default: compiled when it covers the run;
        otherwise scipy's integrators around the Python controller and the plant's default
        forward dynamics, its compiled kernel where it has one). ``traj.meta["backend"]`` says
        which ran: ``"compiled"``, ``"reference"``, or ``"scipy"`` for that fallback of ``"auto"``
        (``meta["engine"]`` is ``"compiled"`` or ``"scipy"``, as before). Long compiled runs return to Python every few
        thousand steps, so Ctrl-C (``KeyboardInterrupt``) works.
      engine: the older name of ``backend`` (an alias; ``"scipy"`` means ``"reference"``).
      max_steps: most accepted integrator steps of the whole run (default :data:`MAX_STEPS`,
        10^6); reaching it raises SimulationError with the partial trajectory.
      control_period: a zero-order hold of the controller's output at this period ``T`` [s]
        (finite, > 0, <= ``t_final - t0``); ``None`` (default) takes the controller's own
        ``control_period`` attribute (a *sampled* controller, :mod:`rsip.control.base`), else the
        controller acts in continuous time. A sampled controller is designed for its own period
        (its discrete model, its bandwidth bound ``0.5 / control_period``): another ``T`` is a
        ``ValueError`` naming both (build the controller for ``T`` instead). Under a hold the
        controller is called exactly once
        per sample, in time order, at ``t_k = t0 + k T`` with the state at ``t_k``; its torque is
        held until ``t_{k+1}`` (the integrator restarts at every sample) and ``traj.tau`` holds
        the held, saturated torque (right-continuous: at ``t_k`` the new value). The
        controller's ``breakpoints`` then do not apply (the input jumps only at samples). On the
        compiled backend a compiled controller runs the whole sampled loop in compiled code; a
        Python controller is called from Python once per sample around compiled segments. On a
        :class:`rsip.mujoco.Chain` it is passed to its driver (a multiple of its timestep).
      measurement: what the controller sees on a :class:`rsip.mujoco.Chain` (a
        :class:`rsip.mujoco.Measurement`), passed to its driver; ``ValueError`` on CP and SP,
        whose controllers see the model's own state.

    Actuation (every plant): the applied base torque is ``clip(tau, -params.tau_max,
    params.tau_max)`` (the plant's motor limit; ``inf`` by default), and ``traj.tau`` records it.
    The hub inertia ``params.J_r`` is part of the plant's mass matrix (``M[0, 0]``) and energies.
    A controller's ``reset()``, if it has one, is called once at the start of the run.

    Limits. A run that cannot be done in bounded memory and time is refused before anything is
    allocated, with a ``ValueError`` naming the argument (the caps live in :mod:`rsip._check` and
    are re-exported here):

    * at most :data:`MAX_OUTPUTS` = 10^6 output samples, ``(t_final - t0) / dt_out + 1``;
    * at most :data:`MAX_SAMPLES` = 10^7 controller samples under a hold,
      ``(t_final - t0) / control_period``, and no more than ``max_steps`` (every sample restarts
      the integrator, so each costs at least one step);
    * ``(t_final - t0) / max_step`` at most ``max_steps``.

    While it runs, an applied torque outside the plant's validated range, ``|tau| <=
    TORQUE_RANGE * torque_scale(params)`` (:func:`rsip._check.torque_bound`: 10^6 times
    ``max(1 N m, k, k_r, g (J_r / L + (m + dm + rho L) L))``, ~1e7 N m for the paper's rod),
    stops it with a ``SimulationError`` naming the time and the torque; so does a run whose
    step size has collapsed so far that the rest would take more than
    :data:`rsip._check.PACE_FACTOR` = 1000 times the steps left to it, or 10 times
    (:data:`rsip._check.PACE_FACTOR_DIVERGING`) once its largest velocity or torque has grown a
    hundredfold (checked every :data:`PACE_STEPS` steps, at the compiled backend's pauses); the
    error says whether the closed loop diverges or the dynamics are stiff there.

    Returns:
      A :class:`Trajectory` sampled every ``dt_out`` (plus ``t_final``, or the terminal event).

    Raises:
      SimulationError: integrator failure, a non-finite state, a numerical failure in the
        model or the controller (``NumericalError``, ``FloatingPointError`` and other
        ``ArithmeticError``), or ``max_steps`` reached; ``.t``, ``.x`` say where, ``.trajectory``
        holds the part computed before it.
      ValueError: bad arguments, or a controller returning an input of the wrong shape (the
        message names the controller, the time and the shapes).
    """
    controller = for_plant(model, controller, x0=x0, payload=payload, control_period=control_period)
    native = getattr(model, "simulate_native", None)
    if native is not None:  # a plant with its own driver (rsip.mujoco.Chain: fixed-step MuJoCo)
        if events:
            raise ValueError(f"events are not supported on {model!r}")
        if t0 != 0.0:
            raise ValueError(f"{model!r} starts at t0 = 0, got t0 = {t0}")
        if callable(progress):
            raise ValueError(f"progress on {model!r} is True or False, not a callable")
        period = _control_period(control_period, controller, t0=0.0, t_final=t_final)
        extra = {}
        if period is not None:
            extra["control_period"] = period
        if measurement is not None:
            extra["measurement"] = measurement
        return native(t_final=t_final, x0=x0, controller=controller, payload=payload, dt_out=dt_out,
                      progress=progress, **extra)
    from rsip.control.base import check_coordinate_basis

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
    backend = backend_name(backend, engine, choices=BACKENDS, default="auto", aliases=_ALIASES)
    dm_of_t = _as_payload(payload)  # validates a constant payload for both backends
    period = _control_period(control_period, controller, t0=t0, t_final=t_final)
    if period is not None:
        check_samples(t0, t_final, period, name="control_period", max_steps=max_steps)
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()
    if backend != "reference":
        from rsip.sim.compiled import compiled_plan, simulate_compiled

        try:
            plan = compiled_plan(model, controller=controller, payload=payload, events=events, method=method,
                                 hold=period is not None)
        except UnsupportedModel as exc:
            if backend == "compiled":
                raise ValueError(f"backend='compiled' (engine='compiled') cannot run this: {exc}") from None
        else:
            return _tag_branch(simulate_compiled(model, t_final=t_final, x0=x0, controller=controller,
                                                payload=payload, t0=t0, dt_out=dt_out, rtol=rtol, atol=atol,
                                                max_step=max_step, breakpoints=breakpoints, progress=progress,
                                                plan=plan, max_steps=max_steps, control_period=period), model)
    # "reference": the NumPy terms throughout (the oracle the compiled backend is tested against);
    # "auto" falling back here (a Python controller, events, another method): the plant's own
    # default forward dynamics, its compiled kernel where it has one
    fd_backend = "numpy" if backend == "reference" else "auto"
    if dm_of_t is None:
        dm0 = model.params.dm
        dm_of_t = constant_payload(dm0)
    dyn = model.regularized
    Dmat = dyn.damping_matrix()
    wants_dm = bool(getattr(controller, "wants_payload", False))

    batched_ctrl = bool(getattr(controller, "batched", False))
    K_mat = dyn.stiffness_matrix()
    nu = model.nu
    ctrl_name = _describe(controller)

    def control(t, q, qd, dm):
        """Input for one state ``(nq,)`` or a batch ``(k, nq)``."""
        if controller is None:
            shape = q.shape[:-1] + ((model.nu,) if model.nu > 1 else ())
            return np.zeros(shape)
        if q.ndim > 1 and not batched_ctrl:
            return np.array([control(t, q[i], qd[i], dm) for i in range(q.shape[0])])
        tau = controller(t, q, qd, dm=dm) if wants_dm else controller(t, q, qd)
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

    tau_max = float(model.params.tau_max)

    def applied(tau):
        """The torque the plant applies: the base torque (column 0) clipped to ``+-tau_max``."""
        if tau_max == math.inf:
            return tau
        if nu == 1:
            return np.clip(tau, -tau_max, tau_max)
        tau = np.array(tau, dtype=float)
        tau[..., 0] = np.clip(tau[..., 0], -tau_max, tau_max)
        return tau

    held = []  # under a hold: the applied input of each sample so far
    tau_bound = torque_bound(model.params, dm_of_t(t0))

    def bounded(t, tau, q, qd):
        """``tau`` unless its base torque leaves the validated range (then a SimulationError)."""
        base = np.abs(np.asarray(tau, dtype=float).reshape(q.shape[:-1] + (-1,))[..., 0])
        if np.any(base > tau_bound):
            i = int(np.argmax(base))
            qi, qdi = (q, qd) if q.ndim == 1 else (q[i], qd[i])
            raise SimulationError(f"controller {ctrl_name} applies a base torque of {float(base.flat[i]):.4g} N m, "
                                  f"outside the validated range |tau| <= {tau_bound:.3g} N m (rsip._check."
                                  "torque_bound); saturate it (Params.tau_max) or check the controller",
                                  t=float(t), x=np.concatenate([qi, qdi]))
        return tau

    def rhs_batch(t, Y):
        """``Y (2 nq + 2, k)`` -> derivatives of the same shape (last two: input/dissipated work)."""
        q, qd = Y[:nq].T, Y[nq : 2 * nq].T
        dm = dm_of_t(t)
        if period is None:
            tau = bounded(t, applied(control(t, q, qd, dm)), q, qd)
        else:
            tau = np.broadcast_to(held[-1], q.shape[:-1] + held[-1].shape)
        qdd = model.forward_dynamics(q, qd, tau, dm=dm, backend=fd_backend)
        p_in = model.generalized_force(q, qd, tau) + q @ K_mat.T + qd @ Dmat.T
        w_in = np.einsum("ki,ki->k", p_in, qd)
        w_d = np.einsum("ki,ij,kj->k", qd, Dmat, qd)
        return np.concatenate([qd.T, qdd.T, w_in[None], w_d[None]], axis=0)

    def rhs(t, y):
        return rhs_batch(t, y[:, None])[:, 0]

    n_x = 2 * nq

    def jac(t, y):
        # Forward differences, all columns in one batched model call; the two work states
        # feed nothing back, so their columns are zero.
        h = 1.5e-8 * np.maximum(1.0, np.abs(y[:n_x]))
        Y = np.repeat(y[:, None], n_x + 1, axis=1)
        Y[np.arange(n_x), np.arange(1, n_x + 1)] += h
        F = rhs_batch(t, Y)
        Jm = np.zeros((y.size, y.size))
        Jm[:, :n_x] = (F[:, 1:] - F[:, :1]) / h
        return Jm

    if period is None:
        bps = sorted({float(b) for b in list(breakpoints) + list(getattr(controller, "breakpoints", ()))
                      if t0 < float(b) < t_final})
        segments = [t0] + bps + [t_final]
        is_sample = [False] * (len(segments) - 1)
        sample_t = np.zeros(0)
    else:  # zero-order hold: a segment per sample (plus the caller's breakpoints)
        bounds, is_sample, sample_t = hold_grid(t0, t_final, period, breakpoints)
        segments = bounds.tolist()
    n_out = int(math.floor((t_final - t0) / dt_out + 1e-9)) + 1
    t_out = t0 + dt_out * np.arange(n_out)
    if t_out[-1] < t_final - 1e-12:
        t_out = np.append(t_out, t_final)
    samples: list[tuple[float, np.ndarray]] = []
    found: dict[str, list[float]] = {}
    ev_names = [getattr(e, "name", getattr(e, "__name__", f"event{i}")) for i, e in enumerate(events)]
    y = np.concatenate([x0, [0.0, 0.0]])
    i_out = 0
    wall0 = time.perf_counter()
    next_report = [t0]

    def report(t):
        if progress is True:
            if t >= next_report[0]:
                print(f"  simulate: t = {t:8.3f} / {t_final:g} s   wall {time.perf_counter() - wall0:6.1f} s",
                      file=sys.stderr, flush=True)
                next_report[0] = t + (t_final - t0) / 10
        elif callable(progress):
            progress(t, t_final)

    def inputs(t, q, qd, dm):
        """The applied input at the output samples ``t (n,)``: the held one under a hold."""
        if period is None:
            return np.array([np.atleast_1d(applied(control(ti, q[i], qd[i], dm[i]))) for i, ti in enumerate(t)])
        if not held:
            return np.zeros((len(t), nu))
        H = np.array([np.atleast_1d(h) for h in held])
        return held_at(t, sample_t[: len(held)], H, period)

    stop = False
    t_cur = t0
    x_cur = x0
    n_steps = 0
    qd_start = float(np.max(np.abs(x0[nq:]))) if nq else 0.0
    pace_mark = (t0, 0)  # (time, steps) at the last pace check
    try:
        for a, b, sampled in zip(segments[:-1], segments[1:], is_sample):
            if sampled:  # the controller, once, on the state at the sample
                t_cur, x_cur = a, y[: 2 * nq].copy()
                qa, qda = y[:nq].copy(), y[nq:2 * nq].copy()
                held.append(bounded(a, applied(control(a, qa, qda, dm_of_t(a))), qa, qda))
            solver_cls = getattr(integrate, method)
            kw = {"jac": jac} if method in ("Radau", "BDF", "LSODA") else {}
            solver = solver_cls(rhs, a, y, b, rtol=rtol, atol=atol, max_step=max_step, **kw)
            ev_prev = [float(e(a, y[: 2 * nq])) for e in events]
            while solver.status == "running":
                if n_steps >= max_steps:
                    raise SimulationError(_capped_text(max_steps, qd_start, x_cur, nq), t=t_cur, x=np.array(x_cur))
                if n_steps - pace_mark[1] >= PACE_STEPS:
                    qd_now = float(np.max(np.abs(x_cur[nq:2 * nq])))
                    projected = pace_exceeded(t_cur, t_final, n_steps - pace_mark[1], t_cur - pace_mark[0],
                                              max_steps - n_steps, diverging=grown(qd_start, qd_now))
                    if projected is not None:
                        raise SimulationError(stall_message(
                            t=t_cur, t_final=t_final, steps=n_steps - pace_mark[1], elapsed=t_cur - pace_mark[0],
                            projected=projected, steps_left=max_steps - n_steps, qd_from=qd_start,
                            qd_to=qd_now), t=t_cur, x=np.array(x_cur))
                    pace_mark = (t_cur, n_steps)
                msg = solver.step()
                n_steps += 1
                if solver.status == "failed":
                    raise SimulationError(str(msg), t=solver.t, x=solver.y[: 2 * nq])
                if not np.all(np.isfinite(solver.y)):
                    raise SimulationError("non-finite state", t=solver.t, x=solver.y[: 2 * nq])
                sol = solver.dense_output()
                t_lo, t_hi = solver.t_old, solver.t
                t_end_step = t_hi
                for k, e in enumerate(events):
                    v_new = float(e(t_hi, solver.y[: 2 * nq]))
                    v_old = ev_prev[k]
                    ev_prev[k] = v_new
                    direction = getattr(e, "direction", 0)
                    if np.sign(v_old) != np.sign(v_new) and v_old != 0.0:
                        if direction and np.sign(v_new - v_old) != np.sign(direction):
                            continue
                        tc = optimize.brentq(lambda tt: float(e(tt, sol(tt)[: 2 * nq])), t_lo, t_hi,
                                             xtol=1e-12)
                        found.setdefault(ev_names[k], []).append(tc)
                        if getattr(e, "terminal", False):
                            stop = True
                            t_end_step = min(t_end_step, tc)
                while i_out < len(t_out) and t_out[i_out] <= t_end_step + 1e-12:
                    samples.append((t_out[i_out], sol(t_out[i_out])))
                    i_out += 1
                if stop:
                    if not samples or samples[-1][0] < t_end_step - 1e-12:
                        samples.append((t_end_step, sol(t_end_step)))
                    break
                t_cur = t_hi
                x_cur = solver.y[: 2 * nq]
                report(t_cur)
            y = solver.y
            if stop:
                break
    except (SimulationError, NumericalError, np.linalg.LinAlgError, ArithmeticError) as exc:
        partial = _assemble(model, samples, inputs, dm_of_t, found, ev_names)
        if isinstance(exc, SimulationError):
            exc.trajectory = partial
            raise
        # a failure inside the model or the controller (e.g. CollocatedPFL's FloatingPointError):
        # reported at the last accepted step, which the partial trajectory ends near
        raise SimulationError(f"{type(exc).__name__}: {exc}", t=t_cur, x=np.array(x_cur),
                              trajectory=partial) from exc
    while i_out < len(t_out) and not stop:  # the last sample at t_final exactly
        samples.append((t_out[i_out], y))
        i_out += 1
    traj = _assemble(model, samples, inputs, dm_of_t, found, ev_names)
    hold_meta = {} if period is None else {"control_period": period, "samples": len(held)}
    object.__setattr__(traj, "meta", {**traj.meta, **hold_meta, "wall_s": time.perf_counter() - wall0,
                                      "method": method, "rtol": rtol, "atol": atol, "backend": "reference" if backend == "reference" else "scipy",
                                      "engine": "scipy",
                                      "steps": n_steps})
    return traj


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
