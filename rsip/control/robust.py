"""A collocated controller that transfers: sampled PFL with a disturbance observer on the base.

The paper's collocated PFL (eq. 44) computes the base torque from the controller's model,

    tau = J(q) v + b(q, qd),   J = M11 - M12 M22^-1 M12^T,   b = h1 + G1 - M12 M22^-1 (h2 + G2),

and makes ``thdd_r = v`` only when the model is the plant. On another plant (the MuJoCo chain,
another ``J_r``, ``k`` or ``m``) the base obeys ``J_p thdd_r = tau - b_p``: the static part of
``b_p - b`` (the model's statics at the plant's equilibria) becomes a steady offset of the base,
the dynamic part a large transient wherever ``J_p`` is small.

:func:`robust_controller` keeps the model's law as the nominal part and adds a discrete
disturbance observer (DOB) on the base channel. At each sample ``t_k`` (period ``T``) it

1. measures the base acceleration over the last interval, ``a_k = (thd_k - thd_{k-1}) / dt``;
2. forms the lumped torque error that the last held torque ``tau_{k-1}`` did not explain,
   ``d_k = tau_{k-1} - b_{k-1} - J a_k`` (exactly ``b_p - b + (J_p - J) a``; ``J`` the nominal
   base inertia, by default the model's Schur complement at the first sample);
3. filters it, ``dhat_k = dhat_{k-1} + g (d_k - dhat_{k-1})`` (``g = observer_gain``);
4. applies ``tau_k = J v_k + b_k + dhat_k``, held until ``t_{k+1}``, with ``v`` of eq. (45) plus a
   model-following term (step 5).
5. Model following (``bandwidth`` ``omega_c``, default ``0.1 / T``): a reference model carries
   the error ``e_m`` that the exact PFL would have, ``edd_m + kd ed_m + kp e_m = 0`` (flowed
   exactly over each interval, :func:`rsip.fast.closed_loop.error_flow`; a jump of the reference
   between samples moves ``e_m`` with it), started on the measured error at the first sample;
   ``v = thdd_rd + kd ed + kp e + omega_c^2 (e - e_m) + 2 omega_c (ed - ed_m)``. The nominal
   response to the reference is unchanged (the deviation ``e - e_m`` stays zero on the model),
   while what the observer leaves (its one-sample lag, ``(J_p - J) a``) is rejected by a loop
   of ``omega_c`` instead of ``sqrt(kp)``: during a snap, where the rod's reaction on the base
   changes fast and the observer learns it one sample late, the base error stays near the exact
   PFL's (the documentation's transfer results).

With ``J`` the plant's inertia the base then follows ``thdd_r = v`` up to the change of ``b_p`` over
one sample (one-sample delay), as the exact PFL does; a constant torque error is removed exactly
(integral action), so the base ends on the reference. The observer's own loop has the pole
``1 - g J / J_p`` (``rsip.analysis.actuation.discrete_stability_limit`` with ``observer_gain``):
it needs ``J / J_p < 2 / g``, where ``J_p`` is the inertia the plant's base shows over one
sample. On the MuJoCo chain at ``J_r = 0`` that is not its first link's 6e-8 kg m^2 but the first
link plus ``h D`` of its hinge, 1.25e-3 at a 1 ms step (``rsip.analysis.actuation.
effective_base_inertia(chain, discrete_time=True)``), close to CP's 1.4e-3: the observer
transfers at 1 kHz; at 0.5 ms the ratio exceeds 2 and ``g = 1`` diverges (``g = 0.5`` holds).
``J`` is held constant by default (``inertia="initial"``, see :class:`RobustPFL`).

Sampled controller: ``control_period`` (read by :func:`rsip.simulate`, which holds the output
and calls the controller once per sample in time order) and :meth:`RobustPFL.reset` (called
by the driver at the start of each run). :meth:`RobustPFL.compiled_form` gives the same law to
the compiled code (:func:`rsip.fast.closed_loop.robust_control`): under a hold on the compiled
backend of CP/SP and on the MuJoCo chain the whole sampled loop then runs compiled. In Python, per
sample it costs two single-state evaluations of
the model's compiled forward dynamics (``[M^-1 (e_0 tau - c - K q - D qd - G)]_0`` at
``tau = 0, 1`` gives ``J`` and ``b``, the route of :meth:`rsip.mujoco.Chain.pfl_torque`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rsip.control.base import CompiledLaw, Controller
from rsip.errors import UnsupportedModel
from rsip.params import validate_range
from rsip.references import ConstantReference

__all__ = ["RobustPFL", "robust_controller"]


class RobustPFL(Controller):
    """Sampled collocated PFL (eq. 44-45) with a disturbance observer on the base channel.

    Args:
      model: the controller's model (dynamics contract, e.g. CP or SP with the plant's ``J_r``);
        the only plant knowledge used.
      reference: (keyword-only) ``ref(t) -> (th_rd, thd_rd, thdd_rd)`` or a constant [rad].
      kp, kd: outer-loop gains of eq. (45) [1/s^2], [1/s].
      control_period: sample period ``T`` [s] (> 0); default 1 ms.
      observer_gain: ``g`` in ``(0, 1]``: the fraction of the new torque-error measurement taken
        per sample (1: dead-beat, the error of the last interval is applied at once; smaller:
        a first-order filter of time constant ``~T / g``, less noise, slower); 0 switches the
        observer off (the paper's law, sampled).
      inertia: the nominal base inertia ``J`` of step 4: ``"initial"`` (default): the model's
        Schur complement at the first sample after :meth:`reset`, then held; ``None``: the
        model's ``J(q)`` at every sample (eq. 44 literally); a float [kg m^2]: that constant. A
        constant is the default because the observer needs ``J / J_p < 2 / g`` at every state,
        and CP's ``J(q)`` swings over decades along a snap (from ~0 for the straight rod to
        4e-2 kg m^2 over |theta_i| <= 10) while a plant's base inertia with its hub varies far
        less: on the chain at ``J_r = 0`` the state-dependent choice peaks at 1.6x the exact
        PFL's error (N = 41, step), the initial one at 1.06x. Start from a bent state or give a
        float: at the straight upright rod the tip-mass CP's ``J`` vanishes.
      torque_limit: clip ``|tau|`` [N m]; default the model's ``params.tau_max`` (the plant
        saturates there too, so the observer sees the torque that was applied).
      bandwidth: ``omega_c`` [rad/s] of the model-following loop (step 5 of the module notes),
        critically damped; in ``[0, 0.5 / control_period]``, default ``0.1 / control_period``
        (100 rad/s at 1 kHz); 0 switches it off (the observer alone, as before).

    Attributes:
      disturbance: the current estimate ``dhat`` [N m]; ``n_calls``: samples taken since reset.
    """

    wants_payload = True

    def __init__(self, model, *, reference, kp: float, kd: float, control_period: float = 1e-3,
                 observer_gain: float = 1.0, inertia: float | str | None = "initial",
                 torque_limit: float | None = None, bandwidth: float | None = None) -> None:
        if not hasattr(model, "forward_dynamics") or not hasattr(model, "nq"):
            raise ValueError(f"model must follow the dynamics contract, got {type(model).__name__}")
        if model.nq < 2:
            raise ValueError(f"the collocated PFL needs passive coordinates (nq >= 2), got nq = {model.nq}")
        A = np.asarray(model.regularized.input_matrix(), dtype=float)
        if A.ndim != 2 or A.shape[1] != 1 or not np.allclose(A[:, 0], np.eye(model.nq)[0]):
            raise ValueError("the model's only input must be the base torque (input_matrix() = e_0)")
        self.model = model
        if isinstance(reference, (int, float)) and not isinstance(reference, bool):
            reference = ConstantReference(float(reference))
        if not callable(reference):
            raise ValueError(f"reference must be callable ref(t) -> (th, thd, thdd) or a number, "  # noqa: TRY004
                             f"got {type(reference).__name__}")
        self.reference: Callable = reference
        self.kp = validate_range("kp", kp, lo=0.0, lo_open=True, hi=1e8)
        self.kd = validate_range("kd", kd, lo=0.0, hi=1e8)
        self.control_period = validate_range("control_period", control_period, lo=0.0, lo_open=True, hi=10.0)
        self.observer_gain = validate_range("observer_gain", observer_gain, lo=0.0, hi=1.0)
        if bandwidth is None:
            bandwidth = 0.1 / self.control_period
        self.bandwidth = validate_range("bandwidth", bandwidth, lo=0.0, hi=0.5 / self.control_period)
        if inertia is None or inertia == "initial":
            self.inertia = inertia
        elif isinstance(inertia, str):
            raise ValueError(f"inertia must be 'initial', None or a float [kg m^2], got {inertia!r}")
        else:
            self.inertia = validate_range("inertia", inertia, lo=0.0, lo_open=True, hi=1e6)
        if torque_limit is None:
            torque_limit = float(getattr(getattr(model, "params", None), "tau_max", math.inf))
        if isinstance(torque_limit, (bool, np.bool_)) or not isinstance(torque_limit, (int, float, np.integer,
                                                                                         np.floating)):
            raise ValueError(f"torque_limit must be a number > 0 [N m] (inf: none), got {torque_limit!r}")
        torque_limit = float(torque_limit)
        if not torque_limit > 0.0:  # inf allowed (no limit); nan fails here too
            raise ValueError(f"torque_limit must be > 0 [N m] (inf: none), got {torque_limit}")
        self.torque_limit = torque_limit
        self._hot = self._hot_path(model)
        self._table_t0, self._table = math.nan, None
        self._flow = None  # (h, exp(A h)) of the model-following loop, see _error_flow
        self._scalar_only = False  # set once the reference is found not to take an array of times
        self.reset()

    @staticmethod
    def _hot_path(model):
        """The model's compiled single-state kernel and a one-dot-product bound of the range
        where it is validated, or None (then :meth:`model_terms` uses ``model.forward_dynamics``).

        The bound ``sum_i |q_i| w_i <= 1`` with ``w_i`` the largest of the model's range
        weights scaled by their limits is looser than ``model.state_range_mask(q,
        compiled=True)`` only in the safe direction: a state it passes is inside that mask."""
        reg = model.regularized
        need = ("compiled_kernel", "angle_weights", "angle_limit", "phase_weights", "phase_limit")
        if not all(hasattr(reg, a) for a in need):
            return None
        try:
            from rsip.fast import closed_loop
            kind, data = reg.compiled_kernel()
        except Exception:  # noqa: BLE001 - no kernel (numba missing, model without one): numpy route
            return None
        w_angle = np.abs(np.asarray(reg.angle_weights, dtype=float)).reshape(reg.nq, -1) / reg.angle_limit
        w_phase = np.abs(np.asarray(reg.phase_weights, dtype=float)).reshape(-1, reg.nq).T / reg.phase_limit
        w = np.max(np.concatenate([w_angle, w_phase], axis=1), axis=1).tolist()
        mats = tuple(np.ascontiguousarray(a, dtype=float) for a in
                     (reg.input_matrix(), reg.stiffness_matrix(), reg.damping_matrix()))
        return closed_loop.forward_single, kind, data, mats, w, np.zeros(1), np.ones(1), np.empty(reg.nq)

    def __repr__(self) -> str:
        return (f"RobustPFL(model={getattr(self.model, 'name', type(self.model).__name__)}, kp={self.kp:.6g}, "
                f"kd={self.kd:.6g}, control_period={self.control_period:g}, observer_gain={self.observer_gain:g}, "
                f"inertia={self.inertia}, bandwidth={self.bandwidth:g})")

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return tuple(getattr(self.reference, "breakpoints", ()))

    def reset(self) -> None:
        """Forget the observer's state (the driver calls this at the start of each run)."""
        self.disturbance = 0.0
        self.n_calls = 0
        self._t_prev = -math.inf
        self._tau_prev = 0.0
        self._prev = None  # (thd_r, J, b) at the last sample
        self._J_initial = None
        self._em = None  # the reference model's (e_m, ed_m) and the reference at the last sample

    def nominal_inertia(self, q, qd, *, dm: float | None = None) -> float:
        """The base inertia ``J`` [kg m^2] that the law assumes at the first sample from the state
        ``q, qd`` (the model's coordinates): ``inertia`` if a float, else the model's Schur
        complement there (``"initial"`` holds that value; ``None`` re-evaluates it every sample)."""
        if self.inertia is not None and self.inertia != "initial":
            return float(self.inertia)
        q = np.array(q, dtype=float)
        qd = np.array(qd, dtype=float)
        return self.model_terms(q, qd, dm)[0]

    def check_plant(self, plant, *, x0=None, dm: float | None = None, control_period: float | None = None) -> None:
        """Warn with :class:`~rsip.errors.DesignWarning` before a run on ``plant`` from ``x0`` (the
        plant's coordinates; None: at rest, straight) when the sampled base loop is predicted
        unstable: the observer and the model-following loop need ``J / J_p`` inside the interval
        of :func:`rsip.control.stability.discrete_stability_limit` (``J`` the inertia the law
        assumes, :meth:`nominal_inertia`; ``J_p`` the plant's, :func:`rsip.control.stability.
        base_inertia`), at this controller's gains, ``observer_gain``, ``bandwidth`` and the
        run's period (``control_period``, default its own). :func:`rsip.control.base.for_plant`
        calls it (so :func:`rsip.simulate` does); it never stops a run (an inertia that cannot
        be evaluated skips the check)."""
        from rsip.control.base import model_state
        from rsip.control.stability import base_inertia, check_sampled_loop

        T = self.control_period if control_period is None else float(control_period)
        nq = getattr(plant, "nq", None) or getattr(getattr(plant, "params", None), "nq", self.model.nq)
        x_p = np.zeros(2 * nq) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if x_p.shape != (2 * nq,) or not np.all(np.isfinite(x_p)):
            return
        x_m = model_state(plant, self.model, x_p)
        if x_m is None:
            return
        J_p = base_inertia(plant, x_p, dm=dm)
        try:
            J_m = self.nominal_inertia(x_m[: self.model.nq], x_m[self.model.nq:], dm=dm)
        except (ValueError, ArithmeticError):
            return
        if J_p is None or not (math.isfinite(J_m) and J_m > 0.0):
            return
        pname = getattr(plant, "name", None) or repr(plant)
        check_sampled_loop(repr(self), pname, J_m, J_p, self.kp, self.kd, T, observer_gain=self.observer_gain,
                           bandwidth=self.bandwidth,
                           advice=(": design on a model with the plant's base inertia (e.g. its hub J_r), or give "
                                   "inertia=J_p, a smaller observer_gain or bandwidth"))

    def compiled_form(self, plant) -> CompiledLaw:
        """The law for the compiled code (the protocol of :mod:`rsip.control.base`): a
        :class:`~rsip.control.base.CompiledLaw` ``"robust_pfl"``
        (:func:`rsip.fast.closed_loop.robust_control`, the same formulas as :meth:`__call__`)
        with the model's kernel, ``K, D``, gains, the reference's compiled form, the observer's
        options and ``on_state`` (the law's state at the end of the run, copied back here). It runs only under a zero-order hold (on the compiled backend of
        CP/SP and on the chain, :mod:`rsip.fast.chain_loop`).

        One difference from :meth:`__call__`: outside the range where the model's kernel is
        validated (and for a model without the range bound, e.g. SP) the Python law evaluates
        ``model.forward_dynamics``; the compiled law keeps the kernel (as the compiled plant does). UnsupportedModel: no kernel, a reference without
        a compiled form, or a subclass that changes the law."""
        cls = type(self)
        if any(getattr(cls, a) is not getattr(RobustPFL, a) for a in ("__call__", "model_terms", "_reference")):
            raise UnsupportedModel(f"controller {cls.__name__} changes the RobustPFL law: it runs in Python")
        if int(plant.nq) != self.model.nq:
            raise ValueError(f"controller model has nq = {self.model.nq}, the plant {plant.nq}")
        reg = self.model.regularized
        kernel = getattr(reg, "compiled_kernel", None)
        if kernel is None:
            raise UnsupportedModel(f"model {getattr(self.model, 'name', type(self.model).__name__)} has no compiled "
                                   "kernel: the robust PFL runs in Python")
        ask = getattr(self.reference, "compiled_form", None)
        if ask is None:
            raise UnsupportedModel(f"reference {type(self.reference).__name__} has no compiled form "
                                   "(use rsip.references)")
        form = kernel()  # UnsupportedModel naming what the kernel does not cover
        K, D = (np.ascontiguousarray(a, dtype=float) for a in (reg.stiffness_matrix(), reg.damping_matrix()))
        return CompiledLaw(law="robust_pfl", model=form, K=K, D=D, kp=self.kp, kd=self.kd,
                           reference=ask(), torque_limit=self.torque_limit, log_capacity=1,
                           observer_gain=self.observer_gain, inertia=self.inertia, bandwidth=self.bandwidth,
                           on_state=self._take_state)

    def _take_state(self, state) -> None:
        """The compiled law's state at the end of a run (:data:`rsip.fast.closed_loop.STATE_SIZE`
        slots ``ST_*``) as this object's own, so that ``disturbance`` and ``n_calls`` read as
        after a Python run."""
        from rsip.fast import closed_loop as cl

        n = int(state[cl.ST_N])
        self.n_calls = n
        self.disturbance = float(state[cl.ST_DHAT])
        if n:
            self._t_prev, self._tau_prev = float(state[cl.ST_T_PREV]), float(state[cl.ST_TAU_PREV])
            self._prev = (float(state[cl.ST_THD_PREV]), float(state[cl.ST_J_PREV]), float(state[cl.ST_B_PREV]))
            if self.inertia == "initial":
                self._J_initial = float(state[cl.ST_J_INITIAL])
            if self.bandwidth > 0.0:
                self._em = tuple(float(state[i]) for i in (cl.ST_EM, cl.ST_EMD, cl.ST_REF, cl.ST_REFD, cl.ST_REFDD))

    def model_terms(self, q, qd, dm=None) -> tuple[float, float]:
        """``(J, b)`` of the model at one state: the Schur complement [kg m^2] and the bias torque
        [N m] of eq. (44), from two compiled forward-dynamics evaluations."""
        hot = self._hot
        a0 = a1 = math.nan
        if hot is not None:
            fn, kind, data, (A, K, D), w, zero, one, out = hot
            bound = 0.0
            for x, wi in zip(q.tolist(), w):
                bound += abs(x) * wi
            if bound <= 1.0:
                dmv = float(self.model.params.dm if dm is None else dm)
                if fn(kind, data, q, qd, zero, dmv, A, K, D, out) == 0:
                    a0 = float(out[0])
                    if fn(kind, data, q, qd, one, dmv, A, K, D, out) == 0:
                        a1 = float(out[0])
        if not math.isfinite(a1 - a0):  # outside the kernel's range, or it failed: the checked route
            fd = self.model.forward_dynamics
            a0 = float(fd(q, qd, 0.0, dm=dm)[0])
            a1 = float(fd(q, qd, 1.0, dm=dm)[0])
        gain = a1 - a0  # [M^-1]_00 = 1 / J
        if not (gain > 0.0 and math.isfinite(gain)):
            raise FloatingPointError(f"RobustPFL: model's [M^-1]_00 = {gain} at q = {q} (singular mass matrix?)")
        J = 1.0 / gain
        return J, -a0 / gain

    def __call__(self, t, q, qd, *, dm: float | None = None) -> float:
        nq = self.model.nq
        q = np.array(q, dtype=float)  # a fresh C-contiguous copy: the kernel's one specialisation
        qd = np.array(qd, dtype=float)
        if q.shape != (nq,) or qd.shape != (nq,):
            raise ValueError(f"RobustPFL is sampled: one state q, qd of shape ({nq},) per call, got "
                             f"{q.shape}, {qd.shape}")
        t = float(t)
        if t == self._t_prev:
            return self._tau_prev  # the same sample asked again: the held output
        if t < self._t_prev:
            raise ValueError(f"RobustPFL is a sampled controller: time went back from {self._t_prev} to {t} "
                             "(call reset() before a new run)")
        J, b = self.model_terms(q, qd, dm)
        thd_r = float(qd[0])
        if self._prev is not None and self.observer_gain > 0.0:
            thd_prev, J_prev, b_prev = self._prev
            acc = (thd_r - thd_prev) / (t - self._t_prev)
            d_meas = self._tau_prev - b_prev - J_prev * acc
            self.disturbance += self.observer_gain * (d_meas - self.disturbance)
        if self.inertia == "initial":
            if self._J_initial is None:
                self._J_initial = J
            J_n = self._J_initial
        else:
            J_n = J if self.inertia is None else self.inertia
        th, thd, thdd = self._reference(t)
        e0, e1 = th - float(q[0]), thd - thd_r
        v = thdd + self.kd * e1 + self.kp * e0
        w = self.bandwidth
        if w > 0.0:
            if self._em is None:
                em, emd = e0, e1
            else:  # the reference model's error, flowed over the interval, plus the reference's jump
                em0, emd0, r, rd, rdd = self._em
                hs = t - self._t_prev
                p00, p01, p10, p11 = self._error_flow(hs)
                em = p00 * em0 + p01 * emd0 + (th - (r + rd * hs + 0.5 * rdd * hs * hs))
                emd = p10 * em0 + p11 * emd0 + (thd - (rd + rdd * hs))
            v += w * w * (e0 - em) + 2.0 * w * (e1 - emd)
            self._em = (em, emd, th, thd, thdd)
        tau = J_n * v + b + self.disturbance
        if not math.isfinite(tau):
            raise FloatingPointError(f"RobustPFL: non-finite torque at t = {t} (q = {q})")
        lim = self.torque_limit
        tau = min(max(tau, -lim), lim)
        self._prev = (thd_r, J_n, b)
        self._t_prev, self._tau_prev = t, tau
        self.n_calls += 1
        return tau


    def _error_flow(self, h: float) -> tuple[float, float, float, float]:
        """``exp(A h)`` of the nominal error dynamics (:func:`rsip.fast.closed_loop.error_flow`),
        kept for the last ``h`` (the sample intervals are all the period but at breakpoints)."""
        if self._flow is None or self._flow[0] != h:
            from rsip.fast.closed_loop import error_flow  # here: `import rsip` stays free of numba

            self._flow = (h, error_flow(self.kp, self.kd, h))
        return self._flow[1]

    _TABLE = 1024  # samples of the reference evaluated per vectorised call

    def _reference(self, t: float) -> tuple[float, float, float]:
        """``reference(t)`` from a table on the sample grid ``t0 + k T`` (one vectorised call per
        1024 samples instead of one call per sample); off the grid, or for a reference that does
        not return arrays of the times' shape for an array of times, the reference itself."""
        T = self.control_period
        k = round((t - self._table_t0) / T) if self._table is not None else -1
        if not 0 <= k < self._TABLE or abs(t - (self._table_t0 + k * T)) > 1e-9 * max(1.0, abs(t)):
            grid = t + T * np.arange(self._TABLE)
            if self._scalar_only or any(t < b <= grid[-1] for b in self.breakpoints):
                return tuple(float(x) for x in self.reference(t))  # a jump ahead: no table across it
            try:
                with np.errstate(all="ignore"):
                    cols = [np.asarray(x, dtype=float) for x in self.reference(grid)]
            except Exception:  # noqa: BLE001 - a scalar-only callable: one call per sample from now on
                cols = None
            if cols is None or len(cols) != 3 or any(c.shape != grid.shape for c in cols):
                self._scalar_only = True  # e.g. lambda t: (0.0, 0.0, 0.0): scalars whatever t is
                return tuple(float(x) for x in self.reference(t))
            self._table = np.stack(cols, axis=1).tolist()
            self._table_t0, k = t, 0
        return self._table[k]


def robust_controller(model, *, reference, kp: float, kd: float, **options) -> RobustPFL:
    """A controller designed from ``model`` alone that transfers to other plants:
    :class:`RobustPFL`, the sampled collocated PFL with a disturbance observer on the base.

    ``options``: ``control_period`` (default 1e-3 s), ``observer_gain`` (default 1),
    ``inertia`` (default: the model's Schur complement), ``torque_limit`` (default
    ``model.params.tau_max``), ``bandwidth`` (the model-following loop's ``omega_c``, default
    ``0.1 / control_period``; 0 switches it off); any other name is a ValueError."""
    allowed = {"control_period", "observer_gain", "inertia", "torque_limit", "bandwidth"}
    bad = sorted(set(options) - allowed)
    if bad:
        raise ValueError(f"robust_controller: unknown option(s) {bad}; valid: {sorted(allowed)}")
    return RobustPFL(model, reference=reference, kp=kp, kd=kd, **options)
