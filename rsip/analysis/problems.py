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

import numpy as np

from rsip._check import check_model, check_payload
from rsip.analysis.continuation import DEDUP_TOL, dedupe, newton_damped, wrap_first

__all__ = [
    "MAX_LOAD",
    "PROBLEMS",
    "EquilibriumProblem",
    "TorqueProblem",
    "ZeroDynamicsProblem",
    "check_load",
    "grid_starts",
    "load_ratio",
    "make_problem",
    "multistart",
    "potential_hessian",
    "slice_solutions",
]

TWO_PI = 2.0 * math.pi

# Largest load ratio (m + dm + rho L) g L / k for which the equilibrium search is validated: CP and
# SP give the same folds to 1e-10 rad at the paper's rod for dm = 0, 1, 3, 10 kg (load 9.8 ... 108;
# tests/test_robustness_models.py re-checks dm = 10). Heavier loads coil the rod into equilibria
# with curvatures that the seed grid does not resolve (at dm = 1e3 kg no equilibrium is found at
# all, though a minimum always exists), so they are refused instead of answered wrongly.
MAX_LOAD = 110.0


def load_ratio(model, dm: float) -> float:
    """``(m + dm + rho L) g L / k``: gravity's torque over the bending stiffness (dimensionless;
    ``inf`` for ``k = 0``)."""
    p = model.params
    w = (p.m + dm + p.rho * p.L) * p.g * p.L
    return w / p.k if p.k > 0.0 else (0.0 if w == 0.0 else math.inf)


def check_load(model, dm) -> float:
    """:func:`rsip._check.check_payload`, then ``ValueError`` if the load ratio exceeds
    :data:`MAX_LOAD`, the range where the equilibrium search is validated."""
    dm = check_payload(model, dm)
    lam = load_ratio(model, dm)
    if not lam <= MAX_LOAD:
        p = model.params
        dm_max = MAX_LOAD * p.k / (p.g * p.L) - p.m - p.rho * p.L if p.g * p.L > 0.0 else math.inf
        raise ValueError(
            f"dm = {dm} kg gives the load ratio (m + dm + rho L) g L / k = {lam:.4g} > {MAX_LOAD:g}, "
            "beyond which the equilibrium analysis is not validated (the rod coils into equilibria "
            "the search does not resolve); "
            + (f"for these parameters use dm <= {dm_max:.4g} kg" if dm_max >= 0.0 else
               "these parameters are too soft even without payload (raise k)")
        )
    return dm


def _hessian(model, q: np.ndarray, dm: float, K: np.ndarray) -> np.ndarray:
    H = np.asarray(model.gravity_jacobian(q, dm=dm)) + K
    return 0.5 * (H + np.swapaxes(H, -1, -2))


def potential_hessian(model, q, *, dm: float | None = 0.0) -> np.ndarray:
    """``dG/dq + K`` at ``q`` (eq. 32), ``(..., nq, nq)``; symmetrised. ``dm`` [kg]: the payload
    (``None``: ``model.params.dm``)."""
    dm = check_payload(model, dm)
    return _hessian(model, np.asarray(q, dtype=float), dm, np.asarray(model.stiffness_matrix()))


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
    """

    kind: str = ""
    parameter: str = ""
    n: int  # equations (set by the subclass)
    period: float | None = None  # of theta_r = y[0], for the periodic torque problem

    def __init__(self, model, dm, *, load_check: bool = True) -> None:
        check_model(model)
        self.model = model
        self.dm = check_load(model, dm) if load_check else check_payload(model, dm)
        self.nq = int(model.nq)
        self.K = np.asarray(model.stiffness_matrix(), dtype=float)
        self.k_r = float(self.K[0, 0])
        self.evaluations = 0
        self._gmax: np.ndarray | None = None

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
        q = self.q_of(y)
        self.evaluations += 1
        R = np.asarray(self.model.gravity(q, dm=self.dm)) + q @ self.K.T
        F = self._residual(R, y)
        if not jac:
            return F
        H = _hessian(self.model, q, self.dm, self.K)
        return F, self._jacobian(H), H

    def in_range(self, y: np.ndarray) -> np.ndarray:
        """Where the model is validated (``model.state_range_mask``; all True for a model without
        one), ``(...,)``. The multistart search drops starts and steps outside it, so that no
        equilibrium is read off an unresolved model (SP's Magnus steps; CP refines its nodes)."""
        return self.in_range_q(self.q_of(y))

    def in_range_q(self, q: np.ndarray) -> np.ndarray:
        mask = getattr(self.model, "state_range_mask", None)
        return np.ones(q.shape[:-1], dtype=bool) if mask is None else np.asarray(mask(q), dtype=bool)

    def wrap(self, y: np.ndarray) -> np.ndarray:
        """``theta_r`` into ``(-pi, pi]`` for the periodic problem; a copy."""
        return wrap_first(y, self.period)

    # --- what subclasses define -----------------------------------------------------------
    def q_of(self, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def y_of(self, q: np.ndarray, lam) -> np.ndarray:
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

    def x_box(self, lam_window: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Box ``(lo, hi)`` of ``x`` that contains every equilibrium."""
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
            G = np.abs(np.asarray(self.model.gravity(q, dm=self.dm)))
            self._gmax = 1.3 * G.max(axis=0) + 1e-12
        return self._gmax


class ZeroDynamicsProblem(EquilibriumProblem):
    """The zero dynamics at rest (eq. 46): ``x = q_sip``, ``lam = theta_rd``; ``n = nq - 1``.
    Stability matrix: the passive block ``H_22`` of eq. (32)."""

    kind = "zero_dynamics"
    parameter = "theta_rd"

    def __init__(self, model, dm, *, load_check: bool = True) -> None:
        super().__init__(model, dm, load_check=load_check)
        self.n = self.nq - 1

    def q_of(self, y):
        return np.concatenate([y[..., -1:], y[..., :-1]], axis=-1)

    def y_of(self, q, lam):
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
        R = np.asarray(self.model.gravity(q, dm=self.dm)) + q @ self.K.T
        return R[..., 1:], R[..., 0]

    def holding_torque(self, y):
        q = self.q_of(y)
        return np.asarray(self.model.gravity(q, dm=self.dm))[..., 0] + q[..., 0] * self.k_r

    def x_box(self, lam_window=None):
        a, _ = self.bounds()
        return -a, a


class TorqueProblem(EquilibriumProblem):
    """Equilibria under the constant base torque ``tau`` (eq. 31): ``x = q``, ``lam = tau``;
    ``n = nq``; ``2 pi`` periodic in ``theta_r`` when ``k_r = 0``. Stability matrix: the full
    ``H`` of eq. (32)."""

    kind = "torque"
    parameter = "tau"

    def __init__(self, model, dm, *, load_check: bool = True) -> None:
        super().__init__(model, dm, load_check=load_check)
        self.n = self.nq
        # theta_r is an angle: with k_r = 0 the problem is 2 pi periodic in it
        self.period = TWO_PI if self.k_r == 0.0 else None

    def q_of(self, y):
        return y[..., :-1]

    def y_of(self, q, lam):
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
        R = np.asarray(self.model.gravity(q, dm=self.dm)) + q @ self.K.T
        return self._residual(R, y), y[..., -1].copy()

    def holding_torque(self, y):
        return y[..., -1]

    def x_box(self, lam_window=None):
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


def make_problem(model, kind: str, dm, *, load_check: bool = True) -> EquilibriumProblem:
    """The problem ``kind`` (``'zero_dynamics'`` or ``'torque'``) of ``model`` at payload ``dm``."""
    if kind not in PROBLEMS:
        raise ValueError(f"problem must be one of {tuple(PROBLEMS)}, got {kind!r}")
    return PROBLEMS[kind](model, dm, load_check=load_check)


# =============================================================================================
# The multistart search (seeds of the continuation, and the independent oracle)
# =============================================================================================
def dedupe_q(prob: EquilibriumProblem, Y: np.ndarray, tol: float = DEDUP_TOL) -> np.ndarray:
    """Indices of the distinct rows of ``Y`` (distance in ``q``, ``theta_r`` modulo 2 pi)."""
    return dedupe(prob.q_of(Y), tol, period=prob.period)


def max_step(prob: EquilibriumProblem) -> float:
    """Newton step limit for far starts: 3 rad, or a tenth of the smallest box half-width if the
    box is large (a very soft rod)."""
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


def slice_solutions(prob: ZeroDynamicsProblem, thetas: np.ndarray, n_per_axis: int, *,
                    parallelogram: bool) -> np.ndarray:
    """All zero-dynamics solutions found on the slices ``theta_rd = thetas`` (one batched search)."""
    X = grid_starts(prob, n_per_axis, parallelogram=parallelogram)
    Y0 = np.concatenate([np.tile(X, (len(thetas), 1)), np.repeat(thetas, len(X))[:, None]], axis=-1)
    return multistart(prob, Y0, box=prob.x_box())
