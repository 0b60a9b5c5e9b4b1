"""The equilibrium problems of the R-SIP as residuals for :mod:`rsip.analysis.continuation`.

Both are ``F(y) = 0`` with ``y = (x, lam)``, ``F: R^(n+1) -> R^n`` (paper Sections III-C-1 and IV):

* **Zero dynamics** (eq. 46 at rest; Fig. 4), :class:`ZeroDynamicsProblem`: ``theta_r = theta_rd``
  is held by the collocated controller, the passive coordinates solve

      F(q_sip; theta_rd) = G_2(theta_rd, q_sip) + K_22 q_sip = 0,     x = q_sip, lam = theta_rd.

* **Constant torque** (eq. 31; Fig. 2), :class:`TorqueProblem`: ``G(q) + K q = S^T tau`` with
  ``S^T = e_0``,

      F(q; tau) = G(q) + K q - e_0 tau = 0,                          x = q,     lam = tau.

  With ``k_r = 0`` the first row reads ``G_1(q) = tau`` and ``theta_r`` is free: the problem is
  ``2 pi`` periodic in ``theta_r`` (``period``).

Both Jacobians are blocks of one matrix, the Hessian of the potential (eq. 32),
``H(q) = dG/dq + K`` (:func:`potential_hessian`, symmetrised): ``dF/dy = [H_22, H_21]`` for the
zero dynamics, ``[H, -e_0]`` for the torque problem; the stability matrix of an equilibrium is
``H_22`` or ``H`` (:meth:`EquilibriumProblem.block`). Every evaluation returns ``H`` as the
continuation's ``aux``.

Also here: where equilibria can be (:meth:`EquilibriumProblem.bounds`, ``x_box``), the multistart
search that seeds the continuation (:func:`grid_starts`, :func:`multistart`), and the range of
payloads for which that search is validated (:data:`MAX_LOAD`, :func:`check_load`).
"""

from __future__ import annotations

import math
import weakref
from typing import Any

import numpy as np

from rsip import fast
from rsip._check import MAX_LOAD, check_load_ratio, check_model, check_payload
from rsip._check import load_ratio as _load_ratio
from rsip.analysis.continuation import DEDUP_TOL, NEWTON_TOL, dedupe, newton_damped, wrap_first
from rsip.errors import UnsupportedModel

__all__ = [
    "MAX_LOAD",
    "PROBLEMS",
    "EquilibriumProblem",
    "TorqueProblem",
    "ZeroDynamicsProblem",
    "check_load",
    "grid_starts",
    "lifted_starts",
    "load_ratio",
    "make_problem",
    "multistart",
    "potential_hessian",
    "slice_solutions",
]

TWO_PI = 2.0 * math.pi



def load_ratio(model, dm: float) -> float:
    """``(m + dm + rho L) g L / k`` of ``model.params``: gravity's torque over the bending stiffness
    (dimensionless; ``inf`` for ``k = 0``); :func:`rsip._check.load_ratio`."""
    return _load_ratio(model.params, dm)


def check_load(model, dm) -> float:
    """:func:`rsip._check.check_payload`, then ``ValueError`` if the load ratio exceeds
    :data:`MAX_LOAD`, the range where the equilibrium search is validated (the one check,
    :func:`rsip._check.check_load_ratio`, that the chain and the elastica use too)."""
    return check_load_ratio(model.params, check_payload(model, dm))


_KERNELS: weakref.WeakKeyDictionary[Any, Any] = weakref.WeakKeyDictionary()
_NO_KERNEL = object()


def _kernel(model):
    """The model's compiled static terms (:class:`rsip.fast.statics.StaticsKernel`), built once per
    model; None where there is none (no numba, the closed-form CP route, SP's SE(3) formulation)."""
    try:
        k = _KERNELS.get(model)
    except TypeError:  # not weak-referenceable: no cache
        k = None
    if k is None:
        k = _NO_KERNEL
        if fast.available() and hasattr(model, "statics_form"):
            from rsip.fast.statics import StaticsKernel

            try:
                k = StaticsKernel(model)
            except UnsupportedModel:
                k = _NO_KERNEL
        try:
            _KERNELS[model] = k
        except TypeError:
            pass
    return None if k is _NO_KERNEL else k


def _refined_kernel(model, r: int):
    """The model's compiled static terms on ``r`` sub-panels per panel, built once per model and ``r``."""
    from rsip.fast.statics import StaticsKernel

    cache = _REFINED.setdefault(model, {})
    if r not in cache:
        cache[r] = StaticsKernel(model, refinement=r)
    return cache[r]


_REFINED: weakref.WeakKeyDictionary[Any, dict] = weakref.WeakKeyDictionary()


def statics(model, q: np.ndarray, dm: float, *, hessian: bool, compiled: bool = True):
    """``G(q) (..., nq)`` and, with ``hessian``, ``dG/dq (..., nq, nq)`` (else None) at payload ``dm``.

    ``compiled``: the model's compiled static terms (:mod:`rsip.fast.statics`, closed-form
    derivatives) for the states where its compiled kernels are valid
    (``state_range_mask(q, compiled=True)``), the same kernels on the refined nodes the model
    asks for (``statics_refinement``, CP) for strongly curved states, and its numpy routes
    (``gravity``, ``gravity_jacobian``) for the rest; False: the numpy routes only (the reference)."""
    q = np.asarray(q, dtype=float)
    kern = _kernel(model) if compiled else None
    if kern is None or q.size == 0:
        G = np.asarray(model.gravity(q, dm=dm))
        return G, (np.asarray(model.gravity_jacobian(q, dm=dm)) if hessian else None)
    lead = q.shape[:-1]
    Q = q.reshape(-1, q.shape[-1])
    ok = np.asarray(model.state_range_mask(Q, compiled=True), dtype=bool)
    if ok.all():
        G, dG = kern.evaluate(Q, dm, hessian)
    else:
        nq = Q.shape[-1]
        G = np.empty(Q.shape)
        dG = np.empty((len(Q), nq, nq)) if hessian else None
        if ok.any():
            Gk, dGk = kern.evaluate(Q[ok], dm, hessian)
            G[ok] = Gk
            if hessian:
                dG[ok] = dGk
        bad = np.flatnonzero(~ok)
        levels = getattr(model, "statics_refinement", None)
        if levels is not None:  # strongly curved states: the same kernel on refined nodes
            r = np.asarray(levels(Q[bad]))
            for lev in np.unique(r[r > 0]):
                sel = bad[r == lev]
                k = kern if lev == 1 else _refined_kernel(model, int(lev))
                Gk, dGk = k.evaluate(Q[sel], dm, hessian)
                G[sel] = Gk
                if hessian:
                    dG[sel] = dGk
            bad = bad[r == 0]  # outside the model's range: the numpy route names the state
        if bad.size:
            G[bad] = np.asarray(model.gravity(Q[bad], dm=dm))
            if hessian:
                dG[bad] = np.asarray(model.gravity_jacobian(Q[bad], dm=dm))
    G = G.reshape(lead + G.shape[-1:])
    return G, (dG.reshape(lead + dG.shape[-2:]) if hessian else None)


def _symmetric(H: np.ndarray) -> np.ndarray:
    return 0.5 * (H + np.swapaxes(H, -1, -2))


def _hessian(model, q: np.ndarray, dm: float, K: np.ndarray, *, compiled: bool = True) -> np.ndarray:
    return _symmetric(statics(model, q, dm, hessian=True, compiled=compiled)[1] + K)


def potential_hessian(model, q, *, dm: float | None = None, compiled: bool = True) -> np.ndarray:
    """``dG/dq + K`` at ``q`` (eq. 32), ``(..., nq, nq)``; symmetrised. ``dm`` [kg]: the payload
    (``None``, the default: ``model.params.dm``). ``compiled``: as in :func:`statics` (False: numpy only)."""
    dm = check_payload(model, dm)
    return _hessian(model, np.asarray(q, dtype=float), dm, np.asarray(model.stiffness_matrix()),
                    compiled=compiled)


# =============================================================================================
# The problems
# =============================================================================================
class EquilibriumProblem:
    """``F(y) = 0``, ``y = (x, lam)``; ``n`` equations, ``n + 1`` unknowns; batched: ``y (..., n+1)``.

    The continuation contract (:class:`rsip.analysis.continuation.ContinuationProblem`) plus the
    R-SIP's coordinates: :meth:`q_of` / :meth:`y_of` convert between ``y`` and the configuration
    ``q (..., nq)``. Subclasses define ``kind``, ``parameter``, the coordinate maps, the residual
    rows and :meth:`block`.

    Args:
      model: a model with the dynamics contract (``theta_r`` first; :func:`rsip._check.check_model`).
      dm: payload [kg] (None: ``model.params.dm``).
      load_check: refuse payloads beyond :data:`MAX_LOAD` (:func:`check_load`), the range where the
        seed search is validated; False accepts any payload in ``[0, DM_MAX]`` (Newton from a good
        guess on a known branch needs no seed search).
      compiled: evaluate ``G`` and ``dG/dq`` by the model's compiled static terms where valid
        (:func:`statics`); False: by its numpy routes only (the reference path).
    """

    kind: str = ""
    parameter: str = ""
    n: int  # equations (set by the subclass)
    period: float | None = None  # of theta_r = y[0], for the periodic torque problem

    def __init__(self, model, dm, *, load_check: bool = True, compiled: bool = True) -> None:
        check_model(model)
        self.model = model
        self.compiled = bool(compiled)
        self.dm = check_load(model, dm) if load_check else check_payload(model, dm)
        self.nq = int(model.nq)
        self.K = np.asarray(model.stiffness_matrix(), dtype=float)
        self.k_r = float(self.K[0, 0])
        self.evaluations = 0
        self._gmax: np.ndarray | None = None
        # Beyond GRID_DIMS passive coordinates the unknowns are the passive coordinates in the
        # energy basis of K_22, z = P q_sip with K_22 = s P^T P (Cholesky, s = max diag K_22), and
        # the passive equations are scaled by P^-T: CP's K_22 is k times a Hilbert matrix
        # (condition 1e10 for n = 8), so Newton in q_sip cannot resolve its own step (the
        # coefficients are fixed only to ~1e-6 while the shape is fixed to rounding); in z the
        # Jacobian is I + P^-T dG P^-1 / s, conditioned like the load. For GRID_DIMS or fewer
        # passive coordinates nothing changes (P = I, bit for bit).
        d = self.nq - 1
        self._P = self._Pinv = None
        if d > GRID_DIMS:
            K22 = self.K[1:, 1:]
            ks = float(np.max(np.diag(K22)))
            try:
                P = np.linalg.cholesky(0.5 * (K22 + K22.T) / ks).T
            except np.linalg.LinAlgError:
                P = None  # K_22 not positive definite: no preconditioning
            if P is not None:
                self._P, self._Pinv, self._ks = P, np.linalg.inv(P), ks
                # rounding of G (~eps |G|) fixes z only to ~eps |G| |P^-T| / s (the energy
                # basis does not undo K_22's conditioning, it moves it into the evaluation of F):
                # the correctors' step tolerance is set a hundred times above that
                noise = np.finfo(float).eps * self.residual_scale * np.linalg.norm(self._Pinv, 2) / ks
                self.newton_tol = max(NEWTON_TOL, 100.0 * noise)

    # --- the continuation contract --------------------------------------------------------
    @property
    def periodic(self) -> bool:
        return self.period is not None

    @property
    def residual_scale(self) -> float:
        """``max(1, (m + dm + rho L) g L)`` [N m]: the size of ``G``."""
        p = self.model.params
        return max(1.0, p.g * (p.m + self.dm + getattr(p, "rho", 0.0) * p.L) * p.L)

    def eval(self, y: np.ndarray, *, jac: bool = True):
        """``F (..., n)``; with ``jac``: ``(F, J, H)`` with ``J = dF/dy (..., n, n+1)`` and
        ``H = dG/dq + K (..., nq, nq)`` (eq. 32)."""
        yr = self.to_raw(y)
        q = self._q_of(yr)
        self.evaluations += 1
        G, dG = statics(self.model, q, self.dm, hessian=jac, compiled=self.compiled)
        F = self._scale_rows(self._residual(G + q @ self.K.T, yr))
        if not jac:
            return F
        H = _symmetric(dG + self.K)
        J = self._scale_rows(self._jacobian(H), matrix=True)
        if self._P is not None:
            o, d = self._poff, self.nq - 1
            J = J.copy()
            J[..., :, o:o + d] = J[..., :, o:o + d] @ self._Pinv
        return F, J, H

    # --- the unknowns: y (the continuation's) and the raw y in q_sip (see __init__) --------
    _poff = 0  # where the passive coordinates start in x

    def to_raw(self, y: np.ndarray) -> np.ndarray:
        """``y`` with its passive part in ``q_sip`` (``q_sip = P^-1 z``); ``y`` itself for ``P = I``."""
        if self._P is None:
            return y
        o, d = self._poff, self.nq - 1
        yr = np.array(y, dtype=float)
        yr[..., o:o + d] = yr[..., o:o + d] @ self._Pinv.T
        return yr

    def from_raw(self, yr: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_raw` (``z = P q_sip``)."""
        if self._P is None:
            return yr
        o, d = self._poff, self.nq - 1
        y = np.array(yr, dtype=float)
        y[..., o:o + d] = y[..., o:o + d] @ self._P.T
        return y

    def _scale_rows(self, A: np.ndarray, *, matrix: bool = False) -> np.ndarray:
        """The passive equations (rows ``poff..poff + d`` of ``F (..., n)``, or with ``matrix`` of
        ``J (..., n, m)``) times ``P^-T``."""
        if self._P is None:
            return A
        o, d = self._poff, self.nq - 1
        A = np.array(A, dtype=float)
        if matrix:
            A[..., o:o + d, :] = self._Pinv.T @ A[..., o:o + d, :]
        else:
            A[..., o:o + d] = A[..., o:o + d] @ self._Pinv
        return A

    def q_of(self, y: np.ndarray) -> np.ndarray:
        """The configuration ``q (..., nq)`` of ``y (..., n + 1)``."""
        return self._q_of(self.to_raw(y))

    def y_of(self, q: np.ndarray, lam) -> np.ndarray:
        """``y (..., n + 1)`` of the configuration ``q (..., nq)`` and the parameter ``lam``."""
        return self.from_raw(self._y_of(q, lam))

    def x_box(self, lam_window: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Box ``(lo, hi)`` of ``x`` that contains every equilibrium (in ``z = P q_sip`` its passive
        part is ``|P^-T| g_max / s``: ``z = -P^-T G_2 / s`` at an equilibrium)."""
        lo, hi = self._x_box(lam_window)
        if self._P is not None:
            o, d = self._poff, self.nq - 1
            a = np.abs(self._Pinv.T) @ self.gmax()[1:] / self._ks
            lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
            lo[o:o + d], hi[o:o + d] = -a, a
        return lo, hi

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """``G(q)`` at this problem's payload, ``(..., nq)`` [N m] (:func:`statics`)."""
        return statics(self.model, q, self.dm, hessian=False, compiled=self.compiled)[0]

    def in_range(self, y: np.ndarray) -> np.ndarray:
        """Where the model is validated (``model.state_range_mask``; all True for a model without
        one), ``(...,)``. The multistart search drops starts and steps outside it, so that no
        equilibrium is read off an unresolved model (SP's Magnus steps; CP refines its nodes)."""
        return self.in_range_q(self.q_of(y))

    def in_range_q(self, q: np.ndarray) -> np.ndarray:
        """:meth:`in_range` in ``q``. Beyond ``GRID_DIMS`` passive coordinates with compiled static
        terms, the range of the compiled kernels (the default nodes: a panel phase of at most
        ~20 rad, far beyond the curvature of any equilibrium within :data:`MAX_LOAD`): the lifted
        search would otherwise spend its time on coiled non-solutions evaluated on refined nodes."""
        mask = getattr(self.model, "state_range_mask", None)
        if mask is None:
            return np.ones(q.shape[:-1], dtype=bool)
        if self.compiled and self.nq - 1 > GRID_DIMS and _kernel(self.model) is not None:
            return np.asarray(mask(q, compiled=True), dtype=bool)
        return np.asarray(mask(q), dtype=bool)

    def wrap(self, y: np.ndarray) -> np.ndarray:
        """``theta_r`` into ``(-pi, pi]`` for the periodic problem; a copy."""
        return wrap_first(y, self.period)

    # --- what subclasses define -----------------------------------------------------------
    def _q_of(self, yr: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _y_of(self, q: np.ndarray, lam) -> np.ndarray:
        raise NotImplementedError

    def _residual(self, R: np.ndarray, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _jacobian(self, H: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def block(self, H: np.ndarray) -> np.ndarray:
        """The stability matrix of this problem (from ``H = dG/dq + K``, eq. 32)."""
        raise NotImplementedError

    def residual_and_hold(self, y: np.ndarray):
        """``(F, tau_hold)`` with one gravity evaluation, ``(..., n)``, ``(...)``."""
        raise NotImplementedError

    def holding_torque(self, y: np.ndarray) -> np.ndarray:
        """``(G + K q)_0``: the base torque that holds the configuration, ``(...)`` [N m]."""
        raise NotImplementedError

    def _x_box(self, lam_window: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    # --- where equilibria can be ----------------------------------------------------------
    def bounds(self) -> tuple[np.ndarray, float]:
        """``(a, g1)``: ``a = |K_22^-1| g_max[1:]``, a box half-width for ``q_sip`` ``(nq-1,)`` that
        holds every equilibrium, and ``g1 = g_max[0]``, the bound of ``|G_1|`` [N m]; see :meth:`gmax`."""
        g = self.gmax()
        return np.abs(np.linalg.inv(self.K[1:, 1:])) @ g[1:], float(g[0])

    def gmax(self) -> np.ndarray:
        """Componentwise bound of ``|G(q)|`` ``(nq,)`` [N m]: 1.3 times the largest value over a
        deterministic sample of configurations (``G`` is bounded: it is the gradient of ``U_g``, of
        size ``(m + dm + rho L) g L``, and its largest values are near the straight rod, which the
        sample covers on log-spaced scales)."""
        if self._gmax is None:
            rng = np.random.default_rng(20240601)
            ns = 4096
            q = np.empty((ns, self.nq))
            q[:, 0] = rng.uniform(-math.pi, math.pi, ns)
            scale = 10.0 ** rng.uniform(-3.0, 1.7, (ns, 1))
            q[:, 1:] = rng.uniform(-1.0, 1.0, (ns, self.nq - 1)) * scale
            q[: self.nq * 8, 1:] = 0.0
            q = q[self.in_range_q(q)]
            G = np.abs(self.gravity(q))
            self._gmax = 1.3 * G.max(axis=0) + 1e-12
        return self._gmax


class ZeroDynamicsProblem(EquilibriumProblem):
    """The zero dynamics at rest (eq. 46): ``x = q_sip``, ``lam = theta_rd``; ``n = nq - 1``.
    Stability matrix: the passive block ``H_22`` of eq. (32)."""

    kind = "zero_dynamics"
    parameter = "theta_rd"

    def __init__(self, model, dm, *, load_check: bool = True, compiled: bool = True) -> None:
        super().__init__(model, dm, load_check=load_check, compiled=compiled)
        self.n = self.nq - 1

    def _q_of(self, y):
        return np.concatenate([y[..., -1:], y[..., :-1]], axis=-1)

    def _y_of(self, q, lam):
        lam = np.broadcast_to(np.asarray(lam, dtype=float), q.shape[:-1])[..., None]
        return np.concatenate([q[..., 1:], lam], axis=-1)

    def _residual(self, R, y):
        return R[..., 1:]

    def _jacobian(self, H):
        return np.concatenate([H[..., 1:, 1:], H[..., 1:, :1]], axis=-1)

    def block(self, H):
        return H[..., 1:, 1:]

    def residual_and_hold(self, y):
        q = self.q_of(y)
        self.evaluations += 1
        R = self.gravity(q) + q @ self.K.T
        return self._scale_rows(R[..., 1:]), R[..., 0]

    def holding_torque(self, y):
        q = self.q_of(y)
        return self.gravity(q)[..., 0] + q[..., 0] * self.k_r

    def _x_box(self, lam_window=None):
        a, _ = self.bounds()
        return -a, a


class TorqueProblem(EquilibriumProblem):
    """Equilibria under the constant base torque ``tau`` (eq. 31): ``x = q``, ``lam = tau``;
    ``n = nq``; ``2 pi`` periodic in ``theta_r`` when ``k_r = 0``. Stability matrix: the full
    ``H`` of eq. (32)."""

    kind = "torque"
    parameter = "tau"

    def __init__(self, model, dm, *, load_check: bool = True, compiled: bool = True) -> None:
        super().__init__(model, dm, load_check=load_check, compiled=compiled)
        self.n = self.nq
        # theta_r is an angle: with k_r = 0 the problem is 2 pi periodic in it
        self.period = TWO_PI if self.k_r == 0.0 else None

    _poff = 1

    def _q_of(self, y):
        return y[..., :-1]

    def _y_of(self, q, lam):
        lam = np.broadcast_to(np.asarray(lam, dtype=float), q.shape[:-1])[..., None]
        return np.concatenate([q, lam], axis=-1)

    def _residual(self, R, y):
        F = R.copy()
        F[..., 0] -= y[..., -1]
        return F

    def _jacobian(self, H):
        e0 = np.zeros(H.shape[:-1] + (1,))
        e0[..., 0, 0] = -1.0
        return np.concatenate([H, e0], axis=-1)

    def block(self, H):
        return H

    def residual_and_hold(self, y):
        q = self.q_of(y)
        self.evaluations += 1
        R = self.gravity(q) + q @ self.K.T
        return self._scale_rows(self._residual(R, self.to_raw(y))), y[..., -1].copy()

    def holding_torque(self, y):
        return y[..., -1]

    def _x_box(self, lam_window=None):
        """``theta_r`` in ``[-pi, pi]`` for the periodic problem; else from the torque window."""
        a, g1 = self.bounds()
        if self.periodic:
            return np.concatenate([[-math.pi], -a]), np.concatenate([[math.pi], a])
        tmax = max(abs(lam_window[0]), abs(lam_window[1])) if lam_window else 0.0
        r = (tmax + g1) / self.k_r
        return np.concatenate([[-r], -a]), np.concatenate([[r], a])


PROBLEMS: dict[str, type[EquilibriumProblem]] = {
    "zero_dynamics": ZeroDynamicsProblem,
    "torque": TorqueProblem,
}


def make_problem(model, kind: str, dm, *, load_check: bool = True, compiled: bool = True) -> EquilibriumProblem:
    """The problem ``kind`` (``'zero_dynamics'`` or ``'torque'``) of ``model`` at payload ``dm``
    (``compiled``: see :class:`EquilibriumProblem`)."""
    if kind not in PROBLEMS:
        raise ValueError(f"problem must be one of {tuple(PROBLEMS)}, got {kind!r}")
    return PROBLEMS[kind](model, dm, load_check=load_check, compiled=compiled)


# =============================================================================================
# The multistart search (seeds of the continuation, and the independent oracle)
# =============================================================================================
def dedupe_q(prob: EquilibriumProblem, Y: np.ndarray, tol: float = DEDUP_TOL) -> np.ndarray:
    """Indices of the distinct rows of ``Y`` (distance in ``q``, ``theta_r`` modulo 2 pi)."""
    return dedupe(prob.q_of(Y), tol, period=prob.period)


def max_step(prob: EquilibriumProblem) -> float:
    """Newton step limit for far starts: 3 rad, or a tenth of the smallest box half-width if the
    box is large (a very soft rod). Beyond ``GRID_DIMS`` passive coordinates the box of the first
    ``GRID_DIMS`` alone (the seed family of :func:`lifted_starts`): the full box
    ``|K_22^-1| g_max`` grows with the conditioning of ``K_22`` (a Hilbert matrix for CP, 1e5 rad
    for ``n = 8``) and says nothing about the step a Newton iteration should take."""
    if prob.nq - 1 > GRID_DIMS:
        Ksub = prob.K[1:1 + GRID_DIMS, 1:1 + GRID_DIMS]
        a = np.abs(np.linalg.inv(Ksub)) @ prob.gmax()[1:1 + GRID_DIMS]
        return max(3.0, 0.1 * float(np.min(a)))
    return max(3.0, 0.1 * float(np.min(prob.bounds()[0])))


def multistart(prob: EquilibriumProblem, Y0: np.ndarray, *, box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The distinct equilibria reached by damped Newton (:func:`~rsip.analysis.continuation.newton_damped`)
    from the starts ``Y0 (m, n + 1)``, ``(k, n + 1)``."""
    Yc = newton_damped(prob, Y0, box=box, max_step=max_step(prob))
    return Yc[dedupe_q(prob, Yc)] if len(Yc) else Yc


def grid_starts(prob: EquilibriumProblem, n_per_axis: int, *, parallelogram: bool) -> np.ndarray:
    """A grid of ``q_sip`` starts ``(n_per_axis^(nq-1), nq-1)`` over the region that holds every
    equilibrium: the box :meth:`EquilibriumProblem.bounds`, or the parallelogram
    ``-K_22^-1 [-g_max, g_max]`` (``q_sip = -K_22^-1 G_2`` with ``|G_2| <= g_max``)."""
    a, _ = prob.bounds()
    d = prob.nq - 1
    u = np.linspace(-1.0, 1.0, n_per_axis)
    U = np.stack(np.meshgrid(*([u] * d), indexing="ij"), axis=-1).reshape(-1, d)
    if parallelogram:
        Kinv = np.linalg.inv(prob.K[1:, 1:])
        return -(U * prob.gmax()[1:]) @ Kinv.T
    return U * a


# Passive coordinates up to which the seed search is a full grid (n_per_axis^d starts per slice);
# beyond, the grid covers the first GRID_DIMS coordinates and is lifted (:func:`lifted_starts`).
GRID_DIMS = 2


def lifted_starts(prob: ZeroDynamicsProblem, thetas: np.ndarray, n_per_axis: int) -> np.ndarray:
    """Seed starts ``(k, n + 1)`` for ``nq - 1 > GRID_DIMS`` passive coordinates, ``n_per_axis^2``
    per slice whatever ``n``.

    A full grid would need ``n_per_axis^(nq-1)`` starts per slice (16.8 million for ``n = 8``), and
    most of them are rods coiled far beyond any equilibrium. Every equilibrium is a fixed point of
    ``T(q) = [theta_rd, -K_22^-1 G_2(q)]``, so it lies in the image of ``T``; the starts are a
    grid of the first two passive coordinates (the affine-curvature subfamily of the model, over
    its own parallelogram ``-K_sub^-1 [-g_max, g_max]``), the other coordinates zero, each taken
    as it is and mapped once by ``T`` into the image where the equilibria lie. For the first two
    coordinates of CP and of SP (monomial or Legendre basis) this family is the paper's ``n = 2``
    model, whose seed grid finds all its branches; the higher coordinates then follow by Newton.
    """
    d = prob.nq - 1
    u = np.linspace(-1.0, 1.0, n_per_axis)
    U = np.stack(np.meshgrid(u, u, indexing="ij"), axis=-1).reshape(-1, GRID_DIMS)
    Ksub = prob.K[1:1 + GRID_DIMS, 1:1 + GRID_DIMS]
    X2 = -(U * prob.gmax()[1:1 + GRID_DIMS]) @ np.linalg.inv(Ksub).T
    X = np.zeros((len(X2), d))
    X[:, :GRID_DIMS] = X2
    Y0 = np.concatenate([np.tile(X, (len(thetas), 1)), np.repeat(thetas, len(X))[:, None]], axis=-1)
    q0 = prob._q_of(Y0)
    Y1 = Y0[prob.in_range_q(q0)].copy()
    Y1[:, :-1] = -np.linalg.solve(prob.K[1:, 1:], prob.gravity(prob._q_of(Y1))[:, 1:].T).T
    return prob.from_raw(np.concatenate([Y0, Y1[np.all(np.isfinite(Y1), axis=-1)]]))


def slice_solutions(prob: ZeroDynamicsProblem, thetas: np.ndarray, n_per_axis: int, *,
                    parallelogram: bool) -> np.ndarray:
    """All zero-dynamics solutions found on the slices ``theta_rd = thetas`` (one batched search):
    damped Newton from the grid :func:`grid_starts` (up to ``GRID_DIMS`` passive coordinates) or
    from :func:`lifted_starts` (more)."""
    thetas = np.asarray(thetas, dtype=float)
    if prob.nq - 1 > GRID_DIMS:
        Y0 = lifted_starts(prob, thetas, n_per_axis)
    else:
        X = grid_starts(prob, n_per_axis, parallelogram=parallelogram)
        Y0 = prob.from_raw(np.concatenate([np.tile(X, (len(thetas), 1)), np.repeat(thetas, len(X))[:, None]],
                                          axis=-1))
    return multistart(prob, Y0, box=prob.x_box())
