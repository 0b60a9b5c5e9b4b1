"""Collocated partial feedback linearisation of the R-SIP (paper Section IV, eqs. 43-45).

Partition ``q = [theta_r, q_sip]`` and write the dynamics as eq. (43),

    M11 thdd_r + M12 qdd_sip + h1 + G1 = tau,
    M12^T thdd_r + M22 qdd_sip + h2 + G2 = 0,     h = C qd + K q + D qd.

Eliminating ``qdd_sip`` with the second row gives the collocated law (44)

    tau = (M11 - M12 M22^-1 M12^T) v + h1 + G1 - M12 M22^-1 (h2 + G2),

which makes ``thdd_r = v`` exactly when the controller's model is the plant. The outer loop is
the PD of eq. (45), ``v = thdd_rd + K_D (thd_rd - thd_r) + K_P (th_rd - th_r)``, so the tracking
error ``e = th_rd - th_r`` obeys ``e'' + K_D e' + K_P e = 0``. The gains come from LQR on the
double integrator ``e'' = -w`` (:func:`lqr_gains`) or are given.

Which model. :class:`CollocatedPFL` takes the *controller's* model; the plant is whatever
:func:`rsip.simulate` integrates, so a CP controller can drive the SP plant (model mismatch). By
default the controller uses the terms of ``model.regularized`` -- the system that ``simulate``
integrates -- so that with plant == controller model the linearisation is exact; with
``use_regularized=False`` it uses the model's own ``M`` (for the tip-mass CP singular where
``det M = 0``: there the Schur complement ``M11 - M12 M22^-1 M12^T = det M / det M22`` vanishes
and ``v`` has no effect on ``tau``, so that option is for studying model mismatch only).
The plant's coordinates must be the controller model's (CP and SP agree for ``L = 1``, eq. 42).

Singular ``M22``. ``M22`` (the passive block) is singular at isolated configurations of the
tip-mass model (``shared/PHYSICS.md``; e.g. ``q_sip = [8.98682, 0]``); the regularized model's
``M22`` there is only as well conditioned as its light rod makes it (``w_min / w_max ~ 1e-5``).
Two thresholds on ``rcond = w_min / w_max`` (eigenvalues of ``M22``):

* ``rcond < rcond_warn`` (default ``1e-4``): *near singular*. The law is applied unchanged, but the
  torque there hinges on the small eigenvalue (for the tip-mass model: on the regularization), so
  every such evaluation is counted with its time in :attr:`CollocatedPFL.log`.
* Always, ``M22^-1`` is applied through the eigen-decomposition ``M22 = V diag(w) V^T`` as the
  Tikhonov (damped least-squares) inverse ``V diag(w / (w^2 + lam^2)) V^T``, ``lam = rcond_tol *
  w_max`` (default ``rcond_tol = 1e-9``). Each mode differs from the exact inverse by the factor
  ``1 / (1 + (lam / w)^2)``: below ``1e-10`` relative for ``rcond > 1e-4``, so the linearisation is
  exact to rounding wherever the state is not near singular; at a singular ``M22`` the coupling
  terms stay bounded by ``|M12| |h2 + G2| / (2 lam)``, never NaN. Evaluations with
  ``rcond < rcond_tol`` (where the damping acts and ``thdd_r = v`` no longer holds exactly) are
  counted as *damped* events. The loop keeps running in both cases.

:meth:`CollocatedPFL.conditioning` evaluates ``rcond`` along a stored trajectory.

Torque limit (optional): ``tau`` is clipped to ``[-torque_limit, torque_limit]``; every clipped
evaluation is counted in the log (explicit saturation, never silent).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

from rsip.control.base import CompiledLaw, Controller
from rsip.errors import UnsupportedModel
from rsip.models.base import check_state
from rsip.params import validate_range
from rsip.references import ConstantReference

__all__ = ["CollocatedPFL", "ControllerLog", "linear_error", "lqr_gains"]

_MAX_LOGGED_TIMES = 100_000


def lqr_gains(Q=None, R: float = 1.0) -> tuple[float, float]:
    """PD gains ``(K_P, K_D)`` minimising ``int e^T Q e + R w^2`` for ``e'' = w``, ``e = [e, e']``.

    ``Q``: ``(2, 2)`` symmetric PSD, or the 2 diagonal entries; default ``diag(1, 1)``.
    ``R > 0``. Uses ``scipy.linalg.solve_continuous_are``; closed form (diagonal ``Q``):
    ``K_P = sqrt(q1 / R)``, ``K_D = sqrt(q2 / R + 2 K_P)``.
    """
    Qm = np.eye(2) if Q is None else np.asarray(Q, dtype=float)
    if Qm.shape == (2,):
        Qm = np.diag(Qm)
    if Qm.shape != (2, 2) or not np.all(np.isfinite(Qm)):
        raise ValueError(f"Q must be a finite (2, 2) matrix or 2 diagonal entries, got shape {np.shape(Q)}")
    if not np.allclose(Qm, Qm.T, rtol=0, atol=1e-12 * max(1.0, np.abs(Qm).max())):
        raise ValueError("Q must be symmetric")
    if np.linalg.eigvalsh(Qm).min() < -1e-12 * max(1.0, np.abs(Qm).max()):
        raise ValueError("Q must be positive semi-definite")
    if Qm[0, 0] <= 0.0:
        raise ValueError("Q[0, 0] must be > 0 (the position error must be weighted, or the "
                         "LQR gain K_P is zero and the loop does not track)")
    R = validate_range("R", R, lo=0.0, lo_open=True, hi=1e12)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    P = linalg.solve_continuous_are(A, B, Qm, np.array([[R]]))
    k = (B.T @ P / R)[0]
    return float(k[0]), float(k[1])


def linear_error(t, e0: float, ed0: float, kp: float, kd: float) -> np.ndarray:
    """Solution ``e(t)`` of ``e'' + kd e' + kp e = 0`` with ``e(0) = e0, e'(0) = ed0``, ``(len(t),)``."""
    Acl = np.array([[0.0, 1.0], [-kp, -kd]])
    t = np.asarray(t, dtype=float).reshape(-1)
    w, V = np.linalg.eig(Acl)
    if abs(w[0] - w[1]) < 1e-6 * max(1.0, abs(w[0])):  # (near-)critical damping: expm per time
        return np.array([(linalg.expm(Acl * ti) @ [e0, ed0])[0] for ti in t])
    c = np.linalg.solve(V, np.array([e0, ed0], dtype=complex))
    return np.real((V[0] * c) @ np.exp(np.outer(w, t)))


@dataclass
class ControllerLog:
    """What the controller met while running (every evaluation, accepted integrator step or not).

    Attributes:
      n_calls: evaluated states (a batch of ``k`` counts ``k``).
      n_near_singular, near_singular_times: states with ``rcond(M22) < rcond_warn`` and the
        evaluation times [s].
      n_damped, damped_times: states with ``rcond(M22) < rcond_tol`` (Tikhonov damping acts).
      min_rcond, t_min_rcond: the smallest ``w_min / w_max`` of ``M22`` met and when.
      n_saturated, saturated_times: evaluations clipped by ``torque_limit``.
    Time lists are sorted and de-duplicated by :meth:`summary` (at most 100000 kept).
    """

    n_calls: int = 0
    n_near_singular: int = 0
    near_singular_times: list[float] = field(default_factory=list)
    n_damped: int = 0
    damped_times: list[float] = field(default_factory=list)
    min_rcond: float = math.inf
    t_min_rcond: float = math.nan
    n_saturated: int = 0
    saturated_times: list[float] = field(default_factory=list)

    CAPACITY = _MAX_LOGGED_TIMES
    """Most times kept in each of the three lists."""

    @staticmethod
    def _add_time(times: list[float], t: float) -> None:
        if (not times or times[-1] != t) and len(times) < _MAX_LOGGED_TIMES:
            times.append(t)

    def merge(self, *, n_calls: int = 0, n_near_singular: int = 0, n_damped: int = 0, min_rcond: float = math.inf,
              t_min_rcond: float = math.nan, n_saturated: int = 0, near_singular_times=(), damped_times=(),
              saturated_times=()) -> None:
        """Add what another evaluator of the same law met (the compiled backend's counts and
        times, in evaluation order) to this log, with the same de-duplication and cap."""
        self.n_calls += int(n_calls)
        self.n_near_singular += int(n_near_singular)
        self.n_damped += int(n_damped)
        if min_rcond < self.min_rcond:
            self.min_rcond, self.t_min_rcond = float(min_rcond), float(t_min_rcond)
        self.n_saturated += int(n_saturated)
        for lst, new in ((self.near_singular_times, near_singular_times), (self.damped_times, damped_times),
                         (self.saturated_times, saturated_times)):
            for t in new:
                self._add_time(lst, float(t))

    def summary(self, gap: float = 0.05) -> dict:
        """Counts, and the event times merged into intervals ``(t_first, t_last)`` (gaps <= ``gap``)."""
        return {
            "n_calls": self.n_calls,
            "n_near_singular": self.n_near_singular,
            "near_singular_intervals": _intervals(sorted(set(self.near_singular_times)), gap),
            "n_damped": self.n_damped,
            "damped_intervals": _intervals(sorted(set(self.damped_times)), gap),
            "min_rcond": self.min_rcond,
            "t_min_rcond": self.t_min_rcond,
            "n_saturated": self.n_saturated,
            "saturated_intervals": _intervals(sorted(set(self.saturated_times)), gap),
        }


def _intervals(times, gap):
    out = []
    for t in times:
        if out and t - out[-1][1] <= gap:
            out[-1][1] = t
        else:
            out.append([t, t])
    return [(a, b) for a, b in out]


class CollocatedPFL(Controller):
    """Collocated PFL (eq. 44) on ``theta_r`` with the PD outer loop (eq. 45).

    Args:
      model: the controller's model (dynamics contract); the plant may differ.
      reference: (keyword-only, as for every controller of rsip) ``ref(t) -> (th_rd, thd_rd,
        thdd_rd)`` (see :mod:`rsip.references`) or a constant [rad]; its ``breakpoints`` become
        the controller's.
      kp, kd: explicit PD gains [1/s^2, 1/s] (both or neither).
      Q, R: LQR weights on ``[e, e']`` and on ``v`` (default ``diag(1, 1)``, 1: ``kp = 1``,
        ``kd = sqrt(3)``); not together with explicit gains.
      torque_limit: clip ``|tau|`` to this [N m] (None: no limit).
      use_regularized: use ``model.regularized`` (default; the system ``simulate`` integrates).
      rcond_warn: ``w_min / w_max`` of ``M22`` below which evaluations are logged as near singular.
      rcond_tol: Tikhonov level of the ``M22`` solve, and the ``damped`` event threshold (see the
        module documentation).

    Call: ``tau = ctrl(t, q, qd, dm=dm)``, ``q, qd`` of shape ``(nq,)`` or ``(k, nq)``; returns a
    float or ``(k,)`` (``(..., nu)`` when the model has embedded actuators, left at zero).
    """

    batched = True
    wants_payload = True

    def __init__(
        self,
        model,
        *,
        reference,
        kp: float | None = None,
        kd: float | None = None,
        Q=None,
        R: float | None = None,
        torque_limit: float | None = None,
        use_regularized: bool = True,
        rcond_warn: float = 1e-4,
        rcond_tol: float = 1e-9,
    ) -> None:
        if not hasattr(model, "dynamics_terms") or not hasattr(model, "nq"):
            raise ValueError(f"model must follow the dynamics contract, got {type(model).__name__}")
        self.model = model
        self.use_regularized = bool(use_regularized)
        self._dyn = model.regularized if self.use_regularized else model
        nq = model.nq
        if nq < 2:
            raise ValueError(f"the collocated PFL needs passive coordinates (nq >= 2), got nq = {nq}")
        A = np.asarray(self._dyn.input_matrix(), dtype=float)
        if A.ndim != 2 or not np.allclose(A[:, 0], np.eye(nq)[0]):
            raise ValueError("the model's first input must be the base torque (input_matrix()[:, 0] "
                             "= e_0); the collocated PFL drives theta_r only")
        self._nu = A.shape[1]
        if isinstance(reference, (int, float)) and not isinstance(reference, bool):
            reference = ConstantReference(float(reference))
        if not callable(reference):
            raise ValueError(f"reference must be callable ref(t) -> (th, thd, thdd) or a number, "  # noqa: TRY004 (bad input: ValueError)
                             f"got {type(reference).__name__}")
        self.reference: Callable = reference
        if (kp is None) != (kd is None):
            raise ValueError("give both kp and kd, or neither (then the LQR weights Q, R are used)")
        if kp is not None:
            if Q is not None or R is not None:
                raise ValueError("give either explicit gains (kp, kd) or LQR weights (Q, R), not both")
            self.kp = validate_range("kp", kp, lo=0.0, lo_open=True, hi=1e8)
            self.kd = validate_range("kd", kd, lo=0.0, hi=1e8)
            self.Q, self.R = None, None
        else:
            self.Q = np.eye(2) if Q is None else np.asarray(Q, dtype=float)
            self.R = 1.0 if R is None else R
            self.kp, self.kd = lqr_gains(self.Q, self.R)
        self.torque_limit = (None if torque_limit is None else
                             validate_range("torque_limit", torque_limit, lo=0.0, lo_open=True))
        self.rcond_tol = validate_range("rcond_tol", rcond_tol, lo=0.0, lo_open=True, hi=0.1)
        self.rcond_warn = validate_range("rcond_warn", rcond_warn, lo=0.0, hi=1.0)
        if self.rcond_tol > self.rcond_warn:
            raise ValueError(f"rcond_tol = {rcond_tol} must not exceed rcond_warn = {rcond_warn}")
        self._K = np.asarray(self._dyn.stiffness_matrix(), dtype=float)
        self._D = np.asarray(self._dyn.damping_matrix(), dtype=float)
        self.log = ControllerLog()

    def __repr__(self) -> str:
        return (f"CollocatedPFL(model={getattr(self.model, 'name', type(self.model).__name__)}, "
                f"kp={self.kp:.6g}, kd={self.kd:.6g}, torque_limit={self.torque_limit})")

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return tuple(getattr(self.reference, "breakpoints", ()))

    @property
    def gains(self) -> tuple[float, float]:
        """``(K_P, K_D)``."""
        return self.kp, self.kd

    def reset_log(self) -> None:
        self.log = ControllerLog()

    def check_plant(self, plant, *, x0=None, dm: float | None = None, control_period: float | None = None) -> None:
        """Under a zero-order hold (``control_period``, [s]) warn with
        :class:`~rsip.errors.DesignWarning` before a run on ``plant`` from ``x0`` (the plant's
        coordinates; None: at rest, straight) when the sampled base loop is predicted unstable:
        the law scales the PD by ``J / J_p`` (``J`` this model's Schur complement at ``x0``, ``J_p``
        the plant's, :func:`rsip.control.stability.base_inertia`), stable only below the edge of
        :func:`rsip.control.stability.discrete_stability_limit` (``~ 4 / (kd T)``). Continuous
        time (no hold) has no such bound: nothing is checked. :func:`rsip.control.base.for_plant`
        calls it; it never stops a run."""
        if control_period is None:
            return
        from rsip.control.base import model_state
        from rsip.control.stability import base_inertia, check_sampled_loop

        nq = getattr(plant, "nq", None) or getattr(getattr(plant, "params", None), "nq", self.model.nq)
        x_p = np.zeros(2 * nq) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if x_p.shape != (2 * nq,) or not np.all(np.isfinite(x_p)):
            return
        x_m = model_state(plant, self.model, x_p)
        J_p = base_inertia(plant, x_p, dm=dm)
        if x_m is None or J_p is None:
            return
        n = self.model.nq
        try:
            J_m = float(self._blocks(x_m[:n], x_m[n:], dm)[0])
        except (ValueError, ArithmeticError):
            return
        if not (math.isfinite(J_m) and J_m > 0.0):
            return
        check_sampled_loop(repr(self), getattr(plant, "name", None) or repr(plant), J_m, J_p, self.kp, self.kd,
                           float(control_period),
                           advice=": design on a model with the plant's base inertia, or shorten the period")

    def compiled_form(self, plant) -> CompiledLaw:
        """The law for the compiled backend (the protocol of :mod:`rsip.control.base`): the
        controller's model's kernel, its ``K, D``, the gains and the reference's compiled form.
        UnsupportedModel when the model or the reference has none, or a subclass changed the law."""
        if type(self).__call__ is not CollocatedPFL.__call__ or type(self)._blocks is not CollocatedPFL._blocks:
            raise UnsupportedModel(f"controller {type(self).__name__} changes the CollocatedPFL law: it runs "
                                   "under scipy")
        if self._dyn.nq != plant.nq:
            raise ValueError(f"controller model has nq = {self._dyn.nq}, the plant {plant.nq}")
        ask = getattr(self.reference, "compiled_form", None)
        if ask is None:
            raise UnsupportedModel(f"reference {type(self.reference).__name__} has no compiled form "
                                   "(use rsip.references)")
        return CompiledLaw(law="collocated_pfl", model=self._dyn.compiled_kernel(), K=self._K, D=self._D, kp=self.kp,
                           kd=self.kd, reference=ask(), torque_limit=self.torque_limit, rcond_tol=self.rcond_tol,
                           rcond_warn=self.rcond_warn, log_capacity=ControllerLog.CAPACITY,
                           on_finish=self._merge_compiled)

    def _merge_compiled(self, stats, times, counts) -> None:
        self.log.merge(n_calls=stats[0], n_near_singular=stats[1], n_damped=stats[2], min_rcond=stats[3],
                       t_min_rcond=stats[4], n_saturated=stats[5], near_singular_times=times[0, : counts[0]],
                       damped_times=times[1, : counts[1]], saturated_times=times[2, : counts[2]])

    # --- the law ----------------------------------------------------------------------------
    def _blocks(self, q, qd, dm):
        """Schur complement ``M11 - M12 M22^-1 M12^T``, ``h1 + G1 - M12 M22^-1 (h2 + G2)`` and
        ``rcond(M22)``, each ``(...,)``."""
        M, c, G = self._dyn.cached_terms(q, qd, dm=dm)
        h = c + q @ self._K.T + qd @ self._D.T
        m12 = M[..., 0, 1:]
        w, V = np.linalg.eigh(M[..., 1:, 1:])
        w_max = np.maximum(np.abs(w[..., -1]), np.finfo(float).tiny)
        lam = self.rcond_tol * w_max
        winv = w / (w * w + (lam * lam)[..., None])
        y1 = np.einsum("...ji,...j->...i", V, m12)
        y2 = np.einsum("...ji,...j->...i", V, h[..., 1:] + G[..., 1:])
        schur = M[..., 0, 0] - np.sum(winv * y1 * y1, axis=-1)
        bias = h[..., 0] + G[..., 0] - np.sum(winv * y1 * y2, axis=-1)
        return schur, bias, w[..., 0] / w_max

    def outer_loop(self, t, th_r, thd_r):
        """``v`` of eq. (45), same shape as ``th_r``."""
        th, thd, thdd = self.reference(t)
        return thdd + self.kd * (thd - thd_r) + self.kp * (th - th_r)

    def __call__(self, t, q, qd, *, dm: float | None = None):
        nq = self.model.nq
        q = check_state("q", q, nq)
        qd = check_state("qd", qd, nq)
        t = float(t)
        schur, bias, rcond = self._blocks(q, qd, dm)
        v = self.outer_loop(t, q[..., 0], qd[..., 0])
        tau = schur * v + bias
        log = self.log
        log.n_calls += int(np.size(rcond))
        r_min = float(np.min(rcond))
        if r_min < log.min_rcond:
            log.min_rcond, log.t_min_rcond = r_min, t
        n_near = int(np.count_nonzero(rcond < self.rcond_warn))
        if n_near:
            log.n_near_singular += n_near
            log._add_time(log.near_singular_times, t)
            n_damped = int(np.count_nonzero(rcond < self.rcond_tol))
            if n_damped:
                log.n_damped += n_damped
                log._add_time(log.damped_times, t)
        if self.torque_limit is not None:
            over = np.abs(tau) > self.torque_limit
            if np.any(over):
                log.n_saturated += int(np.count_nonzero(over))
                log._add_time(log.saturated_times, t)
                tau = np.clip(tau, -self.torque_limit, self.torque_limit)
        if not np.all(np.isfinite(tau)):
            # only a non-finite state or model term gets here; the damped solve itself is finite
            raise FloatingPointError(f"CollocatedPFL: non-finite torque at t = {t} (q = {q})")
        if self._nu > 1:
            full = np.zeros(np.shape(tau) + (self._nu,))
            full[..., 0] = tau
            return full
        return float(tau) if np.ndim(tau) == 0 else tau

    # --- diagnostics on a stored trajectory ------------------------------------------------
    def rcond(self, q, *, dm: float | None = None) -> np.ndarray:
        """``w_min / w_max`` of the controller's ``M22`` at ``q`` ``(..., nq)``, ``(...,)``."""
        q = check_state("q", q, self.model.nq)
        w = np.linalg.eigvalsh(self._dyn.mass_matrix(q, dm=dm)[..., 1:, 1:])
        return w[..., 0] / np.maximum(np.abs(w[..., -1]), np.finfo(float).tiny)

    def conditioning(self, traj) -> np.ndarray:
        """:meth:`rcond` at every sample of ``traj`` (with its payload), ``(nt,)``."""
        return np.array([self.rcond(traj.q[i], dm=traj.dm[i]) for i in range(len(traj.t))])

    def tracking_error(self, traj) -> np.ndarray:
        """``e = theta_rd - theta_r`` along ``traj``, ``(nt,)`` [rad]."""
        th, _, _ = self.reference(traj.t)
        return th - traj.q[:, 0]
