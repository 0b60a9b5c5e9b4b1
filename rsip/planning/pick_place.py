"""The snap-based pick-and-place planner (paper Section V-A, Figs. 6 and 7).

The controlled R-SIP (collocated PFL, :mod:`rsip.control`) sits at an equilibrium of its zero
dynamics (eq. 46) for the held ``theta_rd``. Without load the map of those equilibria has a single
(stable) equilibrium for ``|theta_rd| > theta_rd*(0)`` and three inside; with the object's mass
``m_obj`` on the tip the same holds with ``theta_rd*(m_obj)``. The plan (paper, three phases):

1. *pick*: hold ``theta_rd^(1)``, ``|theta_rd^(1)| > theta_rd*(0)``: one equilibrium, so the
   pick configuration does not depend on history. The object is grasped at ``t_act``: the
   payload grows as ``dm(t) = m_obj / (1 + exp(-a (t - t_act)))`` (the paper's formula misses the
   ``1 +``).
2. *ramp*: from ``t_act`` move ``theta_rd`` at ``rate`` (0.1 rad/s in the paper) towards
   ``theta_rd^(2)``, on the other side. The loaded rod follows its branch quasi-statically until
   the branch folds at ``theta_rd = -sign(theta_rd^(1)) theta_rd*(m_obj)``: two equilibria vanish
   and the rod snaps to the remaining one (a catapult).
3. *place*: hold ``theta_rd^(2)``, ``|theta_rd^(2)| > theta_rd*(m_obj)``: one equilibrium, the
   place configuration.

:func:`plan_pick_and_place` chooses ``theta_rd^(1)`` and ``theta_rd^(2)`` so that the tip of those
unique equilibria is at the user's pick and place points. Each is a one-parameter family (the
equilibrium tips trace a curve as ``theta_rd`` varies), so a point is *reachable* when it lies
within ``reach_tol`` of its curve; otherwise a ``ValueError`` names the nearest reachable point.
The plan records the planned tips (on the curves) and the offsets to the user's points.

The snap does not come exactly at the fold: passing a saddle-node at a finite rate delays the jump
(dynamic bifurcation). :attr:`PickPlacePlan.predicted_delay` is that delay from the fold's normal
form: along the null vector ``v`` of the passive Hessian at the fold, ``x = v . (q_sip - q_fold)``
obeys ``m x'' + c x' + a (theta_rd - theta_fold) + b x^2 = 0`` (``m = v^T M22 v``, ``c = v^T D22 v``,
``a = v . dF/dtheta_r``, ``b = (d^3 U / dx^3) / 2``), integrated from the quasi-static state until
``x`` escapes; for the overdamped limit it is ``2.338 (|a b| rate / c^2)^(-1/3)``.

Equilibria come from :mod:`rsip.analysis` (``zero_dynamics_equilibria``, ``critical_angle``,
the folds of ``trace_zero_dynamics``); along a branch they are followed by the natural-parameter
continuation of :mod:`rsip.analysis.continuation` (:func:`~rsip.analysis.continuation.follow`,
Newton with a unit trust region) on the zero-dynamics problem
(:class:`~rsip.analysis.problems.ZeroDynamicsProblem`: ``G_2 + (K q)_2 = 0``, Jacobian from the
Hessian of eq. 32).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import integrate, optimize

from rsip._check import check_payload
from rsip.analysis.continuation import NEWTON_TOL, follow, newton_fixed
from rsip.analysis.problems import ZeroDynamicsProblem, potential_hessian
from rsip.control.payload import SigmoidPayload
from rsip.params import validate_payload, validate_range
from rsip.planning.snap import SnapEvent, detect_snaps
from rsip.progress import ProgressArg
from rsip.references import RampReference

__all__ = [
    "PickPlacePlan",
    "PickPlaceResult",
    "equilibrium_state",
    "plan_pick_and_place",
    "reachable_tips",
    "run_pick_and_place",
    "stable_equilibria",
    "track_branch",
]


# --- equilibria of the zero dynamics --------------------------------------------------------
def _problem(model, dm) -> ZeroDynamicsProblem:
    """The zero dynamics (eq. 46 at rest) at payload ``dm``: Newton from a known equilibrium needs
    no seed search, so the analysis' load limit does not apply (any ``dm`` in ``[0, DM_MAX]``)."""
    return ZeroDynamicsProblem(model, dm, load_check=False)


def _solve(prob: ZeroDynamicsProblem, q, *, tol: float = NEWTON_TOL, maxit: int = 30):
    """Equilibrium of ``prob`` with ``theta_r = q[0]`` fixed, from the guess ``q`` ``(nq,)``
    (:func:`~rsip.analysis.continuation.newton_fixed`, step tolerance ``tol``, with a unit trust
    region: a continuation step never needs more); None if not converged."""
    q = np.asarray(q, dtype=float)
    Y, conv, _ = newton_fixed(prob, prob.y_of(q, q[0])[None], maxit=maxit, tol=tol, max_step=1.0)
    return prob.q_of(Y[0]) if conv[0] else None


def _newton(model, q, dm, *, tol: float = NEWTON_TOL, maxit: int = 30):
    """Equilibrium of eq. (46) with ``theta_r = q[0]`` fixed, from the guess ``q``; None if not
    converged (:func:`_solve` on the zero dynamics at payload ``dm``)."""
    return _solve(_problem(model, dm), q, tol=tol, maxit=maxit)


def _stable(prob: ZeroDynamicsProblem, y) -> bool:
    """Whether the equilibrium ``y = (q_sip, theta_rd)`` is a strict minimum (``H_22 > 0``, eq. 32)."""
    return bool(np.linalg.eigvalsh(prob.block(prob.eval(y)[2]))[0] > 0.0)


def _load(model, q, dm: float, *, require_stable: bool):
    """The equilibrium at ``theta_r = q[0]`` followed as the payload grows from 0 to ``dm`` in five
    equal steps (Newton from the previous one): ``(q, None)``, or ``(None, payload)`` with the
    payload where it was lost (Newton failed, or the equilibrium is not stable when
    ``require_stable``)."""
    for dmi in np.linspace(0.0, dm, 6)[1:]:
        prob = _problem(model, dmi)
        q = _solve(prob, q)
        if q is None or (require_stable and not _stable(prob, prob.y_of(q, q[0]))):
            return None, float(dmi)
    return q, None


def _eq_q(eq, nq: int) -> np.ndarray:
    q = np.asarray(getattr(eq, "q", eq), dtype=float).reshape(-1)
    return q if q.size == nq else None


def stable_equilibria(model, theta_rd: float, *, dm: float | None = None) -> list[np.ndarray]:
    """Stable zero-dynamics equilibria at ``theta_rd`` (``rsip.analysis``), full ``q`` each; ``dm``
    [kg]: the payload (``None``: ``model.params.dm``)."""
    dm = check_payload(model, dm)
    from rsip.analysis import zero_dynamics_equilibria

    out = []
    for eq in zero_dynamics_equilibria(model, float(theta_rd), dm=dm):
        if not getattr(eq, "stable", False):
            continue
        q = _eq_q(eq, model.nq)
        if q is None:
            q = np.r_[theta_rd, np.asarray(eq.q, dtype=float).reshape(-1)]
        out.append(q)
    return out


def equilibrium_state(model, theta_rd: float, *, dm: float | None = None,
                      branch: int | None = None) -> np.ndarray:
    """Rest state ``x = [q, 0]`` ``(2 nq,)`` at a stable zero-dynamics equilibrium for ``theta_rd``
    with the payload ``dm`` [kg] (``None``: ``model.params.dm``).

    ``branch``: ``+1`` / ``-1`` picks the equilibrium with ``sign(theta_0)`` (the snap detector's
    branch label, :mod:`rsip.planning.snap`); None requires the stable equilibrium to be unique.
    """
    dm = check_payload(model, dm)
    theta_rd = validate_range("theta_rd", theta_rd, lo=-10.0, hi=10.0)
    eqs = stable_equilibria(model, theta_rd, dm=dm)
    if branch is not None:
        if branch not in (-1, 1):
            raise ValueError(f"branch must be +1, -1 or None, got {branch!r}")
        theta0 = getattr(model, "base_curvature", None)  # kappa(0): q[1] in the monomial basis
        eqs = [q for q in eqs if np.sign(float(theta0(q)) if theta0 is not None else q[1]) == branch]
    if len(eqs) != 1:
        found = [np.round(q, 4).tolist() for q in stable_equilibria(model, theta_rd, dm=dm)]
        if not eqs:
            hint = (f"no stable equilibrium on branch {branch} at this angle and payload" if branch is not None
                    else "no stable equilibrium")
        else:
            hint = "give branch=+1 or -1" if branch is None else "the branch label does not pick one"
        raise ValueError(f"theta_rd = {theta_rd}, dm = {dm}: {len(eqs)} stable equilibria match "
                         f"branch={branch} (stable ones: {found}); {hint}")
    return np.r_[eqs[0], np.zeros(model.nq)]


def track_branch(model, q_start, thetas, *, dm: float | None = None):
    """Follow a stable branch from the equilibrium ``q_start`` through the angles ``thetas`` with
    the payload ``dm`` [kg] (``None``: ``model.params.dm``).

    Returns ``(thetas_done (k,), qs (k, nq), folded)``: the angles reached before the branch lost
    stability, Newton failed or the solution jumped by more than 2 rad (``folded = True``), with
    its equilibria. Natural-parameter continuation (:func:`~rsip.analysis.continuation.follow`).
    """
    prob = _problem(model, dm)
    q = np.asarray(q_start, dtype=float)
    done, Y, folded = follow(prob, prob.y_of(q, q[0]), thetas, accept=lambda y: _stable(prob, y), max_jump=2.0,
                             max_step=1.0)
    return done, prob.q_of(Y).reshape(-1, model.nq), folded


def _unique_curve(model, theta_inner: float, theta_outer: float, dm: float, n: int):
    """Unique stable equilibria for ``theta`` from ``theta_outer`` (single equilibrium, found by
    the analysis) inwards to ``theta_inner``: ``(thetas (n,), qs (n, nq), tips (n, 2))``."""
    q0 = equilibrium_state(model, theta_outer, dm=dm)[: model.nq]
    ths = np.linspace(theta_outer, theta_inner, n)
    done, qs, folded = track_branch(model, q0, ths, dm=dm)
    if folded:
        raise ValueError(f"the equilibrium curve (dm = {dm}) could not be followed from "
                         f"theta_rd = {theta_outer} to {theta_inner} (stopped at {done[-1] if len(done) else theta_outer})")
    return done, qs, model.tip_position(qs)


def reachable_tips(model, *, m_obj: float = 0.3, direction: int = -1, margin: float = 0.05,
                   theta_max: float = math.pi, n: int = 61) -> dict[str, np.ndarray]:
    """The curves of reachable pick and place tips for a ramp ``direction`` (-1: the paper's
    ``theta_rd^(1) > 0`` ramping down).

    Returns ``{"theta_pick", "pick_tips", "theta_place", "place_tips", "critical_unloaded",
    "critical_loaded"}`` with ``(n,)`` angles and ``(n, 2)`` tips [m].
    """
    from rsip.analysis import critical_angle

    if direction not in (-1, 1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    th0 = float(critical_angle(model, dm=0.0))
    thm = float(critical_angle(model, dm=m_obj))
    s = -direction  # sign of theta_rd^(1)
    lo = max(th0, thm) + margin
    if theta_max <= lo:
        raise ValueError(f"theta_max = {theta_max} must exceed max(theta*(0), theta*(m_obj)) + margin = {lo:.4f}")
    t1, _, p1 = _unique_curve(model, s * (th0 + margin), s * theta_max, 0.0, n)
    t2, _, p2 = _unique_curve(model, -s * (thm + margin), -s * theta_max, m_obj, n)
    return {"theta_pick": t1, "pick_tips": p1, "theta_place": t2, "place_tips": p2,
            "critical_unloaded": th0, "critical_loaded": thm}


def _nearest_on_curve(model, thetas, qs, tips, target, dm):
    """``(theta, q, tip, distance)`` of the curve point nearest to ``target`` (grid, then a bounded
    1-D refinement with Newton from the grid neighbour)."""
    d = np.linalg.norm(tips - target, axis=1)
    k = int(np.argmin(d))
    lo, hi = thetas[max(k - 1, 0)], thetas[min(k + 1, len(thetas) - 1)]
    prob = _problem(model, dm)

    def eq(th):
        g = qs[k].copy()
        g[0] = th
        return _solve(prob, g)

    def dist(th):
        q = eq(th)
        return np.inf if q is None else float(np.linalg.norm(model.tip_position(q) - target))

    if lo != hi:
        res = optimize.minimize_scalar(dist, bounds=tuple(sorted((lo, hi))), method="bounded",
                                       options={"xatol": 1e-10})
        if res.fun <= d[k]:
            q = eq(res.x)
            return float(res.x), q, model.tip_position(q), float(res.fun)
    return float(thetas[k]), qs[k], tips[k], float(d[k])


def fold_delay(model, q_fold, *, dm: float, rate: float, direction: float) -> dict[str, float]:
    """Delayed loss of stability at a fold passed at ``rate`` [rad/s] (see the module doc).

    Returns ``{"delay", "delay_overdamped", "m", "c", "a", "b"}`` (delays in s).
    """
    dm = check_payload(model, dm)
    q_f = np.asarray(q_fold, dtype=float)
    Hf = potential_hessian(model, q_f, dm=dm)
    V = np.linalg.eigh(Hf[1:, 1:])[1]
    v = V[:, 0]
    a = float(v @ Hf[1:, 0])
    eps = 1e-4
    e = np.r_[0.0, v]
    hp = v @ potential_hessian(model, q_f + eps * e, dm=dm)[1:, 1:] @ v
    hm = v @ potential_hessian(model, q_f - eps * e, dm=dm)[1:, 1:] @ v
    b = float(0.5 * (hp - hm) / (2 * eps))
    dyn = model.regularized
    m = float(v @ dyn.mass_matrix(q_f, dm=dm)[1:, 1:] @ v)
    c = float(v @ dyn.damping_matrix()[1:, 1:] @ v)
    alpha = a * direction * rate  # forcing a * (theta - theta_f) = alpha * tau
    if alpha * b <= 0.0 or m <= 0.0:
        # the quasi-static roots x^2 = -alpha tau / b exist before the fold only if alpha b > 0:
        # otherwise the ramp enters the multi-equilibrium region here and nothing snaps
        return {"delay": math.nan, "delay_overdamped": math.nan, "m": m, "c": c, "a": a, "b": b}
    scale = (abs(a * b) * rate) ** (-1.0 / 3.0)
    overdamped = 2.3381074105 * (abs(a * b) * rate / c**2) ** (-1.0 / 3.0) if c > 0 else math.nan
    T0 = 30.0 * max(scale, overdamped if math.isfinite(overdamped) else 0.0, 1e-3)
    # quasi-static start at tau = -T0: b x^2 = -alpha tau, stable root has b x > 0
    x0 = math.copysign(math.sqrt(abs(alpha * T0 / b)), b)
    xd0 = -math.copysign(math.sqrt(abs(alpha / b)) / (2 * math.sqrt(T0)), b)
    x_esc = -math.copysign(50.0 * abs(x0), b)

    def rhs(tau, y):
        return [y[1], -(c * y[1] + alpha * tau + b * y[0] ** 2) / m]

    def escaped(tau, y):
        return y[0] - x_esc

    escaped.terminal = True
    sol = integrate.solve_ivp(rhs, (-T0, 10 * T0), [x0, xd0], events=escaped, rtol=1e-9, atol=1e-12)
    delay = float(sol.t_events[0][0]) if sol.t_events[0].size else math.nan
    return {"delay": delay, "delay_overdamped": float(overdamped), "m": m, "c": c, "a": a, "b": b}


# --- the plan ---------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PickPlacePlan:
    """A planned pick-and-place (see the module documentation). Angles [rad], times [s], m.

    Attributes:
      model: the model the plan was made on; m_obj, a, t_act, rate: task parameters.
      theta_rd1, theta_rd2: hold angles of the pick and place phases.
      critical_unloaded, critical_loaded: ``theta_rd*(0)``, ``theta_rd*(m_obj)`` (> 0).
      theta_fold: where the loaded branch folds (``~ -sign(theta_rd1) theta_rd*(m_obj)``);
      t_fold: when the ramp crosses it; predicted_delay: normal-form delay of the jump.
      reference: the three-phase :class:`~rsip.references.RampReference`; payload: ``dm(t)``.
      x0: initial state (the unloaded equilibrium at ``theta_rd1``), ``(2 nq,)``; t_final.
      q_pick, q_place: the pick (unloaded) and place (loaded) equilibria ``(nq,)``.
      pick_point, place_point: their tips ``(2,)``; pick_target, place_target: the user's points
      (None when the angles were given); pick_offset, place_offset: distances between them.
      q_fold: the fold configuration ``(nq,)``.
    """

    model: Any
    m_obj: float
    a: float
    t_act: float
    rate: float
    theta_rd1: float
    theta_rd2: float
    critical_unloaded: float
    critical_loaded: float
    theta_fold: float
    t_fold: float
    predicted_delay: float
    reference: RampReference
    payload: SigmoidPayload
    x0: np.ndarray
    t_final: float
    q_pick: np.ndarray
    q_place: np.ndarray
    pick_point: np.ndarray
    place_point: np.ndarray
    pick_target: np.ndarray | None
    place_target: np.ndarray | None
    pick_offset: float
    place_offset: float
    q_fold: np.ndarray
    fold_normal_form: dict = field(default_factory=dict)
    branch_thetas: np.ndarray = field(default_factory=lambda: np.zeros(0))
    branch_qs: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def pick(self) -> np.ndarray:
        """The planned pick tip ``(2,)`` [m] (alias of :attr:`pick_point`)."""
        return self.pick_point

    @property
    def place(self) -> np.ndarray:
        """The planned place tip ``(2,)`` [m] (alias of :attr:`place_point`)."""
        return self.place_point

    @property
    def predicted_snap_time(self) -> float:
        """``t_fold + predicted_delay`` [s]."""
        return self.t_fold + self.predicted_delay

    def quasi_static_state(self, t: float) -> np.ndarray:
        """State ``(2 nq,)`` on the followed loaded branch at time ``t`` of the ramp (before the
        fold): equilibrium at ``(theta_rd(t), dm(t))`` moving at ``thd_rd(t)``."""
        t = validate_range("t", t, lo=0.0, hi=self.t_fold)
        th, thd, _ = self.reference(t)
        dm = self.payload(t)
        q, lost = _load(self.model, self.q_pick, dm, require_stable=False)  # load at theta_rd1, then follow theta
        if q is None:
            raise ValueError(f"cannot follow the branch to dm = {lost}")
        d = self.reference.direction
        k = int(np.searchsorted(d * self.branch_thetas, d * th))
        ths = np.r_[self.branch_thetas[:k], th]
        _, qs, folded = track_branch(self.model, q, ths, dm=dm)
        if folded:
            raise ValueError(f"t = {t}: the loaded branch is not followed to theta_rd = {th}")
        q = qs[-1]
        H = potential_hessian(self.model, q, dm=dm)
        dq = -np.linalg.solve(H[1:, 1:], H[1:, 0])
        return np.r_[q, thd, dq * thd]

    def summary(self) -> dict:
        keys = ("m_obj", "a", "t_act", "rate", "theta_rd1", "theta_rd2", "critical_unloaded",
                "critical_loaded", "theta_fold", "t_fold", "predicted_delay", "t_final",
                "pick_offset", "place_offset")
        out = {k: float(getattr(self, k)) for k in keys}
        for k in ("pick_point", "place_point", "pick_target", "place_target", "q_pick", "q_place"):
            v = getattr(self, k)
            out[k] = None if v is None else np.asarray(v).tolist()
        out["model"] = getattr(self.model, "name", type(self.model).__name__)
        return out


def _point(name, p):
    if p is None:
        return None
    a = np.asarray(p, dtype=float).reshape(-1) if not isinstance(p, str) else None
    if a is None or a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a point (x, y) [m], got {p!r}")
    return a


def plan_pick_and_place(
    model,
    *,
    pick=None,
    place=None,
    theta_rd1: float | None = None,
    theta_rd2: float | None = None,
    m_obj: float = 0.3,
    a: float = 4.0,
    t_act: float = 40.0,
    rate: float = 0.1,
    t_hold: float = 60.0,
    reach_tol: float = 0.01,
    margin: float = 0.05,
    theta_max: float = math.pi,
    n_grid: int = 61,
) -> PickPlacePlan:
    """Plan a snap pick-and-place (Section V-A) from tip points or from the two hold angles.

    Args:
      model: the model (dynamics contract) to plan on.
      pick, place: tip points ``(x, y)`` [m] of the pick (unloaded) and place (loaded) rest
        states; or, instead of each, ``theta_rd1`` / ``theta_rd2`` [rad].
      m_obj [kg], a [1/s], t_act [s]: the payload sigmoid; rate: ramp speed [rad/s] (> 0).
      t_hold: how long the place phase is simulated after the ramp ends [s].
      reach_tol: largest distance [m] from a user point to the reachable curve.
      margin: the hold angles keep ``|theta_rd| >= theta_rd* + margin`` [rad].
      theta_max: the largest ``|theta_rd|`` considered [rad]; n_grid: points per curve.

    Raises:
      ValueError: a point farther than ``reach_tol`` from its reachable curve (the message names
        the nearest reachable point), angles inside the multi-equilibrium region, bad arguments.
    """
    from rsip.analysis import critical_angle, trace_zero_dynamics

    m_obj = validate_range("m_obj", m_obj, lo=0.0, lo_open=True, hi=1e3)
    a = validate_range("a", a, lo=0.0, lo_open=True, hi=1e6)
    t_act = validate_range("t_act", t_act, lo=0.0, hi=1e6)
    rate = validate_range("rate", rate, lo=0.0, lo_open=True, hi=100.0)
    t_hold = validate_range("t_hold", t_hold, lo=0.0, hi=1e6)
    reach_tol = validate_range("reach_tol", reach_tol, lo=0.0, lo_open=True, hi=10.0)
    margin = validate_range("margin", margin, lo=0.0, hi=1.0)
    theta_max = validate_range("theta_max", theta_max, lo=0.0, lo_open=True, hi=math.pi)
    if (pick is None) == (theta_rd1 is None):
        raise ValueError("give exactly one of pick (a point) and theta_rd1 (an angle)")
    if (place is None) == (theta_rd2 is None):
        raise ValueError("give exactly one of place (a point) and theta_rd2 (an angle)")
    pick_t, place_t = _point("pick", pick), _point("place", place)
    th0 = float(critical_angle(model, dm=0.0))
    thm = float(critical_angle(model, dm=m_obj))
    lo1, lo2 = th0 + margin, thm + margin
    if theta_max <= max(lo1, lo2):
        raise ValueError(f"theta_max = {theta_max} must exceed theta*(0) + margin = {lo1:.4f} and "
                         f"theta*(m_obj) + margin = {lo2:.4f}")

    def check_angle(name, th, lo):
        th = validate_range(name, th, lo=-theta_max, hi=theta_max)
        if abs(th) < lo:
            raise ValueError(f"{name} = {th:.4f} lies in the multi-equilibrium region; need "
                             f"|{name}| >= {lo:.4f} (theta_rd* + margin)")
        return th

    if theta_rd1 is not None:
        theta_rd1 = check_angle("theta_rd1", theta_rd1, lo1)
    if theta_rd2 is not None:
        theta_rd2 = check_angle("theta_rd2", theta_rd2, lo2)
    if theta_rd1 is not None and theta_rd2 is not None and np.sign(theta_rd1) == np.sign(theta_rd2):
        raise ValueError(f"theta_rd1 = {theta_rd1} and theta_rd2 = {theta_rd2} must have opposite "
                         "signs: the snap comes from crossing the other side's fold")
    # the side s = sign(theta_rd1); try both unless the angles fix it
    sides = [int(np.sign(theta_rd1))] if theta_rd1 is not None else (
        [-int(np.sign(theta_rd2))] if theta_rd2 is not None else [1, -1])
    best = None
    for s in sides:
        cand = {}
        for key, dm, lo, th_given, target in (("pick", 0.0, lo1, theta_rd1, pick_t),
                                              ("place", m_obj, lo2, theta_rd2, place_t)):
            sign = s if key == "pick" else -s
            if th_given is not None:
                q = equilibrium_state(model, th_given, dm=dm)[: model.nq]
                cand[key] = (th_given, q, model.tip_position(q), 0.0)
            else:
                ths, qs, tips = _unique_curve(model, sign * lo, sign * theta_max, dm, n_grid)
                cand[key] = _nearest_on_curve(model, ths, qs, tips, target, dm)
        worst = max(cand["pick"][3], cand["place"][3])
        if best is None or worst < best[0]:
            best = (worst, s, cand)
    _, s, cand = best
    for key, target in (("pick", pick_t), ("place", place_t)):
        th, q, tip, d = cand[key]
        if target is not None and d > reach_tol:
            raise ValueError(
                f"{key} point {target.tolist()} is not reachable: the nearest reachable {key} tip is "
                f"{np.round(tip, 4).tolist()} (theta_rd = {th:.4f} rad), {d:.4f} m away > reach_tol = "
                f"{reach_tol} m; reachable {key} tips are the unique equilibria for |theta_rd| in "
                f"[{(lo1 if key == 'pick' else lo2):.4f}, {theta_max:.4f}] (see reachable_tips)")
    th1, q1, tip1, d1 = cand["pick"]
    th2, q2, tip2, d2 = cand["place"]
    reference = RampReference(start=th1, end=th2, t_start=t_act, rate=rate)
    payload = SigmoidPayload(m_obj=m_obj, a=a, t_act=t_act)
    # follow the loaded branch from the pick state towards the place angle: it must fold
    q, lost = _load(model, q1, m_obj, require_stable=True)
    if q is None:
        raise ValueError(f"grasping at theta_rd1 = {th1:.4f}: the branch is lost while loading "
                         f"(dm = {lost:.3f}); choose a larger |theta_rd1|")
    step = 0.01 * np.sign(th2 - th1)
    ths = np.arange(th1 + step, th2, step)
    done, qs, folded = track_branch(model, q, ths, dm=m_obj)
    if not folded:
        raise ValueError(f"no snap: the loaded branch from theta_rd1 = {th1:.4f} reaches "
                         f"theta_rd2 = {th2:.4f} without a fold")
    # the analysis' fold (extended-system Newton) nearest to where the tracked branch ended
    end = qs[-1] if len(qs) else q
    folds = trace_zero_dynamics(model, dm=m_obj).folds
    fold = min(folds, key=lambda f: np.linalg.norm(np.asarray(f.q) - end)).q if folds else None
    # the tracked branch stops within a step of its fold in theta_r; in q the last step can be long
    # near a fold (square-root branch, and CP(n > 2)'s higher coefficients are large: ~15 at n = 3)
    if fold is None or abs(float(np.asarray(fold)[0]) - float(end[0])) > 2.0 * abs(step):
        raise ValueError("the fold that ends the loaded branch is not among the analysis' folds")
    fold = np.asarray(fold, dtype=float)
    theta_fold = float(fold[0])
    if abs(abs(theta_fold) - thm) > 1e-6 * max(1.0, thm) or np.sign(theta_fold) != -s:
        raise ValueError(f"the loaded branch folds at theta_rd = {theta_fold:.4f}, not at "
                         f"{-s * thm:.4f} = -sign(theta_rd1) theta*(m_obj): the map is not the "
                         "expected two-fold one")
    nf = fold_delay(model, fold, dm=m_obj, rate=rate, direction=reference.direction)
    x0 = np.r_[q1, np.zeros(model.nq)]
    return PickPlacePlan(
        model=model, m_obj=m_obj, a=a, t_act=t_act, rate=rate, theta_rd1=th1, theta_rd2=th2,
        critical_unloaded=th0, critical_loaded=thm, theta_fold=theta_fold,
        t_fold=reference.time_at(theta_fold), predicted_delay=nf["delay"], reference=reference,
        payload=payload, x0=x0, t_final=reference.t_end + t_hold, q_pick=q1, q_place=q2,
        pick_point=np.asarray(tip1), place_point=np.asarray(tip2), pick_target=pick_t,
        place_target=place_t, pick_offset=d1, place_offset=d2, q_fold=fold, fold_normal_form=nf,
        branch_thetas=done, branch_qs=qs,
    )


# --- running it -------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PickPlaceResult:
    """A simulated plan.

    Attributes:
      plan; trajectory (:class:`rsip.Trajectory`); snaps (:class:`SnapEvent` list);
      controller: the controller's log summary; wall_s: simulation wall time [s].
    """

    plan: PickPlacePlan
    trajectory: Any
    snaps: list[SnapEvent]
    controller: dict
    wall_s: float

    @property
    def snap(self) -> SnapEvent | None:
        """The first snap after the grasp (None if the rod did not snap)."""
        after = [e for e in self.snaps if e.time >= self.plan.t_act]
        return after[0] if after else None

    @property
    def snap_time(self) -> float:
        return self.snap.time if self.snap else math.nan

    @property
    def snap_lag(self) -> float:
        """``snap_time - t_fold`` [s]."""
        return self.snap_time - self.plan.t_fold

    @property
    def tip_path(self) -> np.ndarray:
        """Tip positions ``(nt, 2)`` [m]."""
        return self.trajectory.tip

    @property
    def place_error(self) -> float:
        """Final tip distance to the planned place point (the equilibrium tip) [m]."""
        return float(np.linalg.norm(self.trajectory.tip[-1] - self.plan.place_point))

    @property
    def place_error_target(self) -> float:
        """Final tip distance to the user's place point [m] (nan if angles were given)."""
        if self.plan.place_target is None:
            return math.nan
        return float(np.linalg.norm(self.trajectory.tip[-1] - self.plan.place_target))

    def settled_place_error(self, window: float = 10.0) -> float:
        """Distance from the place point to the tip averaged over the last ``window`` seconds [m]
        (the ringing of the weakly damped rod averages out)."""
        window = validate_range("window", window, lo=0.0, lo_open=True)
        tr = self.trajectory
        mean = tr.tip[tr.t >= tr.t[-1] - window].mean(axis=0)
        return float(np.linalg.norm(mean - self.plan.place_point))

    def summary(self) -> dict:
        return {
            "plan": self.plan.summary(),
            "snap_time": self.snap_time,
            "snap_lag": self.snap_lag,
            "n_snaps": len(self.snaps),
            "snap": None if self.snap is None else self.snap.to_dict(),
            "place_error": self.place_error,
            "place_error_target": self.place_error_target,
            "settled_place_error_10s": self.settled_place_error(10.0),
            "tip_final": self.trajectory.tip[-1].tolist(),
            "controller": self.controller,
            "wall_s": self.wall_s,
        }

    def save(self, path_stem) -> None:
        """``<stem>.npz`` (trajectory) and ``<stem>.json`` (summary)."""
        from pathlib import Path

        from rsip.io import atomic_write_json

        stem = Path(path_stem)
        self.trajectory.save(stem.with_suffix(".npz"))
        atomic_write_json(stem.with_suffix(".json"), self.summary(), indent=2)

    def plot(self, *, fig=None):
        """Fig. 6/7-style: ``q(t)`` with ``theta_rd``, the tip path, ``(theta_r, theta_0)`` phase
        plane. Returns the figure (no ``show``)."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        tr, plan = self.trajectory, self.plan
        if fig is None:
            fig = plt.figure(figsize=(11, 3.6), constrained_layout=True)
        ax = fig.subplots(1, 3)
        th, _, _ = plan.reference(tr.t)
        for i in range(tr.q.shape[1]):
            ax[0].plot(tr.t, tr.q[:, i], label=["$\\theta_r$", "$\\theta_0$", "$\\theta_1$"][i]
                       if i < 3 else f"q{i}")
        ax[0].plot(tr.t, th, "k--", lw=0.8, label="$\\theta_{rd}$")
        if self.snap:
            ax[0].axvline(self.snap.time, color="r", lw=0.8)
        ax[0].set(xlabel="t [s]", ylabel="[rad]", title="coordinates")
        ax[0].legend(fontsize=7)
        ax[1].plot(tr.tip[:, 0], tr.tip[:, 1], lw=0.8)
        ax[1].plot(*plan.pick_point, "go", label="pick")
        ax[1].plot(*plan.place_point, "m^", label="place")
        ax[1].set(xlabel="x [m]", ylabel="y [m]", title="tip path", aspect="equal")
        ax[1].legend(fontsize=7)
        ax[2].plot(tr.q[:, 0], tr.q[:, 1], lw=0.8)
        ax[2].plot(plan.branch_qs[:, 0], plan.branch_qs[:, 1], "b.", ms=2, label="loaded branch")
        ax[2].plot(tr.q[0, 0], tr.q[0, 1], "go")
        ax[2].plot(tr.q[-1, 0], tr.q[-1, 1], "m^")
        ax[2].set(xlabel="$\\theta_r$ [rad]", ylabel="$\\theta_0$ [rad]", title="phase plane")
        ax[2].legend(fontsize=7)
        return fig


def run_pick_and_place(
    plan: PickPlacePlan,
    *,
    plant=None,
    controller_model=None,
    t_start: float | None = None,
    t_final: float | None = None,
    kp: float | None = None,
    kd: float | None = None,
    Q=None,
    R: float | None = None,
    torque_limit: float | None = None,
    use_regularized: bool = True,
    rcond_warn: float = 1e-4,
    rcond_tol: float = 1e-9,
    dt_out: float = 0.01,
    rtol: float = 1e-7,
    atol: float = 1e-9,
    progress: ProgressArg = False,
) -> PickPlaceResult:
    """Simulate ``plan`` with :func:`rsip.simulate` under the collocated PFL.

    Args:
      plan: from :func:`plan_pick_and_place`.
      plant: the simulated model (default ``plan.model``); controller_model: the controller's
        (default ``plan.model``), e.g. CP controlling the SP plant.
      t_start: start later than 0 from :meth:`PickPlacePlan.quasi_static_state` (a shortcut
        through the quasi-static pick and ramp phases; must be before ``t_fold``).
      t_final: end time (default ``plan.t_final``).
      kp, kd, Q, R, torque_limit, use_regularized, rcond_warn, rcond_tol: controller options
        (:class:`rsip.control.CollocatedPFL`).
      dt_out, rtol, atol, progress: :func:`rsip.simulate` options (``progress``: :mod:`rsip.progress`,
        seconds simulated).
    """
    from rsip.control import CollocatedPFL
    from rsip.sim import simulate

    if not isinstance(plan, PickPlacePlan):
        raise ValueError(f"plan must be a PickPlacePlan, got {type(plan).__name__}")  # noqa: TRY004 (bad input: ValueError)
    plant = plan.model if plant is None else plant
    ctrl_model = plan.model if controller_model is None else controller_model
    if plant.nq != ctrl_model.nq:
        raise ValueError(f"plant (nq = {plant.nq}) and controller model (nq = {ctrl_model.nq}) differ")
    t0 = 0.0 if t_start is None else validate_range("t_start", t_start, lo=0.0, hi=plan.t_fold)
    x0 = plan.x0 if t_start is None else plan.quasi_static_state(t0)
    t_final = plan.t_final if t_final is None else validate_range("t_final", t_final, lo=t0, lo_open=True)
    ctrl = CollocatedPFL(ctrl_model, reference=plan.reference, kp=kp, kd=kd, Q=Q, R=R,
                         torque_limit=torque_limit, use_regularized=use_regularized, rcond_warn=rcond_warn,
                         rcond_tol=rcond_tol)
    wall = time.perf_counter()
    traj = simulate(plant, t_final=t_final, x0=x0, controller=ctrl, payload=plan.payload, t0=t0,
                    dt_out=dt_out, rtol=rtol, atol=atol, progress=progress)
    wall = time.perf_counter() - wall
    return PickPlaceResult(plan=plan, trajectory=traj, snaps=detect_snaps(traj),
                           controller=ctrl.log.summary(), wall_s=wall)
