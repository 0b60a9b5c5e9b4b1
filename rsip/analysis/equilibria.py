"""Equilibria of the R-SIP by pseudo-arclength continuation (paper Sections III-C-1 and IV).

Two equilibrium problems, both ``F(x, lam) = 0`` with ``F: R^(n+1) -> R^n``:

* **Zero dynamics** (eq. 46 at rest; Fig. 4): ``theta_r = theta_rd`` is held by the collocated
  controller, the passive coordinates solve

      F(q_sip; theta_rd) = G_2(theta_rd, q_sip) + K_22 q_sip = 0,     x = q_sip, lam = theta_rd.

* **Constant torque** (eq. 31; Fig. 2): ``G(q) + K q = S^T tau_bar`` with ``S^T = e_0``,

      F(q; tau) = G(q) + K q - e_0 tau = 0,                          x = q,     lam = tau.

  With ``k_r = 0`` the first row reads ``G_1(q) = tau`` and ``theta_r`` is free, so the branches are
  closed curves in ``(q, tau)`` on the cylinder ``theta_r mod 2 pi``.

The two are the same set: rows 2..nq of eq. (31) do not contain ``tau`` and are the zero-dynamics
equations at ``theta_rd = theta_r``; the torque is then the *holding torque*
``tau = G_1(q) + k_r theta_r``. So every equilibrium under constant torque is a zero-dynamics
equilibrium held by its own torque, and vice versa; what differs is the parameter, hence the folds
(``d theta_rd / ds = 0`` versus ``d tau / ds = 0``) and the stability matrix (the passive block
``H_22`` of eq. 32 versus the full ``H``). Here the torque branches are continued in their own right
(pseudo-arclength in ``(q, tau)``) and seeded from points of the zero-dynamics branches; the tests
check the identity of the two sets and the completeness against a multistart search.

Method.
1. Seeds: all zero-dynamics solutions on a few slices ``theta_rd = const`` by damped Newton from a
   grid covering the region where equilibria can lie (``q_sip = -K_22^-1 G_2`` with ``G_2`` bounded,
   so every equilibrium is in the parallelogram ``K_22^-1 [-g_max, g_max]``).
2. Each seed not on a branch already traced is continued in both directions by pseudo-arclength
   (tangent from the bordered Jacobian, Newton corrector on ``[F; t . (y - y_pred)] = 0``, step
   control on the Newton count and the tangent turning angle) until it leaves the parameter window
   (the exit point is solved exactly on the window edge) or closes on itself.
3. Folds (saddle-node points) are where the parameter component of the tangent changes sign;
   each is bracketed, located along the branch by Brent's method on that component (a curve
   parametrised by pseudo-arclength from the last point before it) and then polished by Newton
   on the extended system ``F = 0, det dF/dx = 0`` (:func:`solve_fold`); both values are kept.
4. Every branch point carries the eigenvalues of ``dF/dx`` — the matrix of eq. (32) for that
   problem — so stability, kind and Morse index follow; the index must change by exactly one at
   each fold and nowhere else (:meth:`Branch.index_violations`).
5. Equilibria at given parameter values are read off the branches (cubic Hermite between the
   points, folds inserted as nodes so every segment is monotone in the parameter) and refined by
   Newton at the fixed parameter.
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize

from rsip.analysis.stability import (
    check_angle,
    check_model,
    check_payload,
    check_real,
    kinds_of,
    load_npz,
    new_figure,
    save_csv,
    save_npz,
)
from rsip.errors import NumericalError

__all__ = [
    "Branch",
    "CriticalAngleMap",
    "Equilibrium",
    "EquilibriumMap",
    "EquilibriumTable",
    "Fold",
    "MAX_LOAD",
    "check_load",
    "critical_angle",
    "critical_angle_map",
    "load_ratio",
    "multistart_equilibria",
    "solve_fold",
    "torque_equilibria",
    "trace_torque_equilibria",
    "trace_zero_dynamics",
    "zero_dynamics_equilibria",
    "zero_dynamics_sweep",
]

PROBLEMS = ("zero_dynamics", "torque")
_PARAM = {"zero_dynamics": "theta_rd", "torque": "tau"}
TWO_PI = 2.0 * math.pi

# Continuation settings (one place).
H0 = 0.05  # first step [units of y]
H_MAX = 0.25  # largest step
H_MIN = 1e-9  # smallest step before giving up
MAX_TURN = 0.25  # largest tangent turning angle per step [rad]
MAX_STEPS = 20000
NEWTON_TOL = 1e-11  # corrector step norm (relative to 1 + |y|)
DEDUP_TOL = 1e-7  # two equilibria closer than this in q are one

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
    """:func:`~rsip.analysis.stability.check_payload`, then ``ValueError`` if the load ratio
    exceeds :data:`MAX_LOAD`, the range where the equilibrium search is validated."""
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


# =============================================================================================
# The problem: F(y), y = (x, lam)
# =============================================================================================
class _Problem:
    """``F(y) = 0``, ``y = (x, lam)``; ``n`` equations, ``n + 1`` unknowns. Batched: ``y (..., n+1)``."""

    def __init__(self, model, kind: str, dm) -> None:
        if kind not in PROBLEMS:
            raise ValueError(f"problem must be one of {PROBLEMS}, got {kind!r}")
        check_model(model)
        self.model = model
        self.kind = kind
        self.dm = check_load(model, dm)
        self.nq = int(model.nq)
        self.K = np.asarray(model.stiffness_matrix(), dtype=float)
        self.n = self.nq - 1 if kind == "zero_dynamics" else self.nq
        self.parameter = _PARAM[kind]
        self.k_r = float(self.K[0, 0])
        # theta_r is an angle: with k_r = 0 the torque problem is 2 pi periodic in it
        self.periodic = kind == "torque" and self.k_r == 0.0
        self.evaluations = 0
        self._gmax: np.ndarray | None = None

    # --- coordinates ----------------------------------------------------------------------
    def q_of(self, y: np.ndarray) -> np.ndarray:
        if self.kind == "zero_dynamics":
            return np.concatenate([y[..., -1:], y[..., :-1]], axis=-1)
        return y[..., :-1]

    def y_of(self, q: np.ndarray, lam) -> np.ndarray:
        lam = np.broadcast_to(np.asarray(lam, dtype=float), q.shape[:-1])[..., None]
        if self.kind == "zero_dynamics":
            return np.concatenate([q[..., 1:], lam], axis=-1)
        return np.concatenate([q, lam], axis=-1)

    # --- F and its Jacobian ---------------------------------------------------------------
    def eval(self, y: np.ndarray, *, jac: bool = True):
        """``F (..., n)``; with ``jac``: also ``J = dF/dy (..., n, n+1)`` and ``H = dG/dq + K``."""
        q = self.q_of(y)
        m = self.model
        self.evaluations += 1
        R = np.asarray(m.gravity(q, dm=self.dm)) + q @ self.K.T
        if self.kind == "zero_dynamics":
            F = R[..., 1:]
        else:
            F = R.copy()
            F[..., 0] -= y[..., -1]
        if not jac:
            return F
        H = np.asarray(m.gravity_jacobian(q, dm=self.dm)) + self.K
        H = 0.5 * (H + np.swapaxes(H, -1, -2))
        if self.kind == "zero_dynamics":
            J = np.concatenate([H[..., 1:, 1:], H[..., 1:, :1]], axis=-1)
        else:
            e0 = np.zeros(H.shape[:-1] + (1,))
            e0[..., 0, 0] = -1.0
            J = np.concatenate([H, e0], axis=-1)
        return F, J, H

    def in_range(self, y: np.ndarray) -> np.ndarray:
        """Where the model is validated (``model.state_range_mask``; all True for a model without
        one), ``(...,)``. The multistart search drops starts and steps outside it, so that no
        equilibrium is read off an unresolved model (SP's Magnus steps; CP refines its nodes)."""
        return self.in_range_q(self.q_of(y))

    def in_range_q(self, q: np.ndarray) -> np.ndarray:
        mask = getattr(self.model, "state_range_mask", None)
        return np.ones(q.shape[:-1], dtype=bool) if mask is None else np.asarray(mask(q), dtype=bool)

    def residual_and_hold(self, y: np.ndarray):
        """``(F, tau_hold)`` with one gravity evaluation, ``(..., n)``, ``(...)``."""
        q = self.q_of(y)
        self.evaluations += 1
        R = np.asarray(self.model.gravity(q, dm=self.dm)) + q @ self.K.T
        if self.kind == "zero_dynamics":
            return R[..., 1:], R[..., 0]
        F = R.copy()
        F[..., 0] -= y[..., -1]
        return F, y[..., -1].copy()

    def block(self, H: np.ndarray) -> np.ndarray:
        """The stability matrix of this problem: ``H_22`` (zero dynamics) or ``H`` (eq. 32)."""
        return H[..., 1:, 1:] if self.kind == "zero_dynamics" else H

    def holding_torque(self, y: np.ndarray) -> np.ndarray:
        """``(G + K q)_0``: the base torque that holds the configuration, ``(...)`` [N m]."""
        if self.kind == "torque":
            return y[..., -1]
        q = self.q_of(y)
        return np.asarray(self.model.gravity(q, dm=self.dm))[..., 0] + q[..., 0] * self.k_r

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

    def x_box(self, lam_window: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Box ``(lo, hi)`` of ``x`` that contains every equilibrium (``theta_r`` in ``[-pi, pi]``
        for the periodic torque problem)."""
        a, g1 = self.bounds()
        if self.kind == "zero_dynamics":
            return -a, a
        if self.periodic:
            lo = np.concatenate([[-math.pi], -a])
            hi = np.concatenate([[math.pi], a])
            return lo, hi
        tmax = max(abs(lam_window[0]), abs(lam_window[1])) if lam_window else 0.0
        r = (tmax + g1) / self.k_r
        return np.concatenate([[-r], -a]), np.concatenate([[r], a])

    def wrap(self, y: np.ndarray) -> np.ndarray:
        """``theta_r`` into ``(-pi, pi]`` for the periodic problem; a copy."""
        y = np.array(y, dtype=float)
        if self.periodic:
            y[..., 0] = _wrap(y[..., 0])
        return y


def _wrap(a):
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), TWO_PI)


# =============================================================================================
# Result objects
# =============================================================================================
@dataclass(frozen=True, eq=False)
class Equilibrium:
    """One equilibrium.

    Attributes:
      q: full configuration ``(nq,)`` (``theta_r`` first; in ``(-pi, pi]`` for the torque problem).
      parameter: ``'theta_rd'`` (zero dynamics, eq. 46) or ``'tau'`` (constant torque, eq. 31).
      value: the parameter's value [rad or N m].
      dm: payload [kg].
      eigenvalues: eigenvalues of the stability matrix, ascending (``H_22`` of eq. 32 for the zero
        dynamics, the full ``dG/dq + K`` for eq. 31) [N m / rad].
      kind: ``'minimum'``, ``'saddle'`` or ``'maximum'`` (``'degenerate'`` only exactly at a fold).
      stable: ``kind == 'minimum'``.
      tau: holding torque ``(G + K q)_0`` [N m] (equal to ``value`` for the torque problem).
      branch: index of the branch it lies on (-1 if from a multistart search).
      residual: ``|F|`` at ``q`` [N m].
    """

    q: np.ndarray
    parameter: str
    value: float
    dm: float
    eigenvalues: np.ndarray
    kind: str
    stable: bool
    tau: float
    branch: int = -1
    residual: float = 0.0

    @property
    def index(self) -> int:
        """Morse index: number of negative eigenvalues."""
        return int(np.sum(self.eigenvalues < 0.0))

    @property
    def q_sip(self) -> np.ndarray:
        """Passive coordinates ``q[1:]``."""
        return self.q[1:]


@dataclass(frozen=True, eq=False)
class Fold:
    """A saddle-node (fold) point of a branch: ``F = 0`` and ``dF/dx`` singular.

    Attributes:
      parameter, value: the fold's parameter value from the extended-system Newton solve (the
        reported number; e.g. ``theta_rd*`` [rad] or the fold torque [N m]).
      value_continuation: the same located along the branch by Brent's method on the tangent's
        parameter component (independent of the extended system).
      q: configuration ``(nq,)``; null_vector: unit null vector of ``dF/dx`` ``(n,)``.
      eigenvalues: eigenvalues of the stability matrix at the fold (one is ~0).
      index_before, index_after: Morse indices of the branch on both sides (differ by one).
      branch: the branch index; residual: ``|F|``; det: ``det dF/dx`` at the solution.
    """

    parameter: str
    value: float
    value_continuation: float
    q: np.ndarray
    null_vector: np.ndarray
    eigenvalues: np.ndarray
    index_before: int
    index_after: int
    branch: int
    residual: float
    det: float


@dataclass(frozen=True, eq=False)
class Branch:
    """One continuation branch, ``N`` points ordered by arclength.

    Attributes:
      parameter: ``'theta_rd'`` or ``'tau'``.
      s: pseudo-arclength ``(N,)``; value: parameter ``(N,)``; q: configurations ``(N, nq)``
        (``theta_r`` unwrapped, continuous along the branch); tangent: unit tangents of
        ``y = (x, lam)`` ``(N, n + 1)``; eigenvalues: of the stability matrix ``(N, k)``;
        tau: holding torque ``(N,)`` [N m]; is_fold: ``(N,)`` points inserted at folds.
      closed: the branch is a closed curve (its last point equals its first, modulo 2 pi in
        ``theta_r`` for the periodic torque problem); ends: why each end stopped
        (``'closed'``, ``'window'``, ``'box'``, ``'stalled'``, ``'max_steps'``).
    """

    parameter: str
    s: np.ndarray
    value: np.ndarray
    q: np.ndarray
    tangent: np.ndarray
    eigenvalues: np.ndarray
    tau: np.ndarray
    is_fold: np.ndarray
    closed: bool
    ends: tuple[str, str]

    def __len__(self) -> int:
        return len(self.s)

    @property
    def stable(self) -> np.ndarray:
        return np.all(self.eigenvalues > 0.0, axis=-1)

    @property
    def index(self) -> np.ndarray:
        return np.sum(self.eigenvalues < 0.0, axis=-1)

    @property
    def kinds(self) -> np.ndarray:
        return kinds_of(self.eigenvalues)

    def index_violations(self) -> list[int]:
        """Segments ``i`` (between points ``i, i+1``) where the index relation fails: the Morse
        index may change only across a fold point, and then by exactly one. Empty if it holds."""
        idx = self.index
        fold = self.is_fold
        bad = []
        i = 0
        N = len(idx)
        while i < N - 1:
            if fold[i + 1] and i + 2 < N:
                if abs(int(idx[i + 2]) - int(idx[i])) != 1:
                    bad.append(i)
                i += 2
                continue
            if not fold[i] and idx[i + 1] != idx[i]:
                bad.append(i)
            i += 1
        return bad


def _branch_rows(branches: Sequence[Branch]) -> dict[str, np.ndarray]:
    if not branches:
        return {}
    return {
        "branch": np.concatenate([np.full(len(b), i) for i, b in enumerate(branches)]),
        "s": np.concatenate([b.s for b in branches]),
        "value": np.concatenate([b.value for b in branches]),
        "q": np.concatenate([b.q for b in branches]),
        "tangent": np.concatenate([b.tangent for b in branches]),
        "eigenvalues": np.concatenate([b.eigenvalues for b in branches]),
        "tau": np.concatenate([b.tau for b in branches]),
        "is_fold": np.concatenate([b.is_fold for b in branches]),
    }


@dataclass(frozen=True, eq=False)
class EquilibriumMap:
    """All branches of one equilibrium problem over a parameter window, with their folds.

    Attributes:
      problem: ``'zero_dynamics'`` (Fig. 4) or ``'torque'`` (Fig. 2); parameter: its name.
      dm: payload [kg]; window: parameter window ``(lo, hi)``.
      branches, folds: the :class:`Branch` and :class:`Fold` objects.
      meta: model name and parameters, seeds, evaluation count, wall time.
    """

    problem: str
    parameter: str
    dm: float
    window: tuple[float, float]
    branches: tuple[Branch, ...]
    folds: tuple[Fold, ...]
    meta: dict[str, Any] = field(default_factory=dict)
    _problem: Any = field(default=None, repr=False, compare=False)

    @property
    def fold_values(self) -> np.ndarray:
        """Parameter values of the folds, sorted ``(nf,)``."""
        return np.sort(np.array([f.value for f in self.folds]))

    def index_violations(self) -> dict[int, list[int]]:
        """``{branch: segments}`` where the index relation fails (empty if it holds everywhere)."""
        out = {}
        for i, b in enumerate(self.branches):
            v = b.index_violations()
            if v:
                out[i] = v
        return out

    def sample(self, values, *, model=None) -> EquilibriumTable:
        """All equilibria at the parameter values ``(m,)``, read off the branches and refined by
        Newton at the fixed parameter. ``model`` is needed only for a map loaded from a file."""
        prob = self._problem
        if prob is None:
            if model is None:
                raise ValueError("this map was loaded from a file: pass model= to sample it")
            prob = _Problem(model, self.problem, self.dm)
        values = np.atleast_1d(np.asarray(values, dtype=float))
        return _sample(prob, self, values)

    def equilibria(self, value) -> list[Equilibrium]:
        """Equilibria at one parameter value (see :meth:`sample`)."""
        return self.sample([value]).equilibria()

    # --- files and plots ------------------------------------------------------------------
    def save(self, path) -> None:
        """Write branches and folds to ``.npz`` atomically."""
        arrays = _branch_rows(self.branches)
        arrays["closed"] = np.array([b.closed for b in self.branches], dtype=bool)
        arrays["ends"] = np.array([f"{b.ends[0]},{b.ends[1]}" for b in self.branches], dtype="U32")
        fl = self.folds
        arrays["fold_value"] = np.array([f.value for f in fl])
        arrays["fold_value_continuation"] = np.array([f.value_continuation for f in fl])
        nq = self.branches[0].q.shape[1] if self.branches else 0
        arrays["fold_q"] = np.array([f.q for f in fl]).reshape(len(fl), nq)
        arrays["fold_null"] = np.array([f.null_vector for f in fl]).reshape(len(fl), -1 if fl else 0)
        arrays["fold_eigenvalues"] = np.array([f.eigenvalues for f in fl]).reshape(len(fl), -1 if fl else 0)
        arrays["fold_info"] = np.array(
            [[f.index_before, f.index_after, f.branch] for f in fl], dtype=int
        ).reshape(len(fl), 3)
        arrays["fold_residual"] = np.array([[f.residual, f.det] for f in fl]).reshape(len(fl), 2)
        meta = dict(self.meta, problem=self.problem, parameter=self.parameter, dm=self.dm, window=self.window)
        save_npz(path, arrays, meta)

    @classmethod
    def load(cls, path) -> EquilibriumMap:
        a, meta = load_npz(path)
        branches = []
        if "branch" in a:
            for i in range(len(a["closed"])):
                sel = a["branch"] == i
                e0, e1 = str(a["ends"][i]).split(",")
                branches.append(
                    Branch(
                        parameter=meta["parameter"], s=a["s"][sel], value=a["value"][sel], q=a["q"][sel],
                        tangent=a["tangent"][sel], eigenvalues=a["eigenvalues"][sel], tau=a["tau"][sel],
                        is_fold=a["is_fold"][sel], closed=bool(a["closed"][i]), ends=(e0, e1),
                    )
                )
        folds = []
        for j in range(len(a["fold_value"])):
            ib, ia, br = (int(v) for v in a["fold_info"][j])
            folds.append(
                Fold(
                    parameter=meta["parameter"], value=float(a["fold_value"][j]),
                    value_continuation=float(a["fold_value_continuation"][j]), q=a["fold_q"][j],
                    null_vector=a["fold_null"][j], eigenvalues=a["fold_eigenvalues"][j], index_before=ib,
                    index_after=ia, branch=br, residual=float(a["fold_residual"][j, 0]),
                    det=float(a["fold_residual"][j, 1]),
                )
            )
        meta = dict(meta)
        problem, parameter, dm, window = (meta.pop(k) for k in ("problem", "parameter", "dm", "window"))
        return cls(problem=problem, parameter=parameter, dm=float(dm), window=tuple(window),
                   branches=tuple(branches), folds=tuple(folds), meta=meta)

    def to_csv(self, path) -> None:
        """One row per branch point: branch, s, parameter, q, holding torque, eigenvalues, kind."""
        r = _branch_rows(self.branches)
        nq = r["q"].shape[1] if r else 0
        k = r["eigenvalues"].shape[1] if r else 0
        header = (["branch", "s", self.parameter] + [f"q{i}" for i in range(nq)] + ["tau_hold"]
                  + [f"eig{i}" for i in range(k)] + ["index", "kind", "stable", "fold"])
        rows = []
        if r:
            kinds = kinds_of(r["eigenvalues"])
            for j in range(len(r["s"])):
                ev = r["eigenvalues"][j]
                rows.append([int(r["branch"][j]), r["s"][j], r["value"][j], *r["q"][j], r["tau"][j], *ev,
                             int(np.sum(ev < 0)), kinds[j], bool(np.all(ev > 0)), bool(r["is_fold"][j])])
        save_csv(path, header, rows)

    def plot(self, *, fig=None):
        """Each coordinate against the parameter; stable parts blue, unstable red dashed, folds
        black. Zero dynamics: ``q_sip`` against ``theta_rd`` (Fig. 4); torque: ``q`` against ``tau``
        (Fig. 2), ``theta_r`` wrapped into ``(-pi, pi]``. Returns the figure."""
        zd = self.problem == "zero_dynamics"
        nq = self.branches[0].q.shape[1] if self.branches else 3
        coords = list(range(1, nq)) if zd else list(range(nq))
        if fig is None:
            fig = new_figure((4.0 * len(coords), 3.6))
        axes = np.atleast_1d(fig.subplots(1, len(coords)))
        names = ["\\theta_r"] + [f"\\theta_{i}" for i in range(nq - 1)]
        for ax, c in zip(axes, coords):
            for b in self.branches:
                y = b.q[:, c]
                if not zd and c == 0:
                    y = _wrap(y)
                _plot_stability_line(ax, b.value, y, b.stable, wrap=(not zd and c == 0))
            for f in self.folds:
                yv = f.q[c] if not (not zd and c == 0) else _wrap(f.q[c])
                ax.plot([f.value], [yv], "k^", ms=5)
            ax.set(xlabel=("$\\theta_{rd}$ [rad]" if zd else "$\\bar\\tau$ [N m]"),
                   ylabel=f"${names[c]}$ [rad]")
            ax.grid(alpha=0.3)
        axes[0].set_title(f"{self.meta.get('model', '')} {self.problem.replace('_', ' ')}, "
                          f"$\\Delta m$ = {self.dm:g} kg", fontsize=9)
        return fig


def _plot_stability_line(ax, x, y, stable, *, wrap: bool = False) -> None:
    x = np.asarray(x)
    y = np.asarray(y)
    brk = np.zeros(len(x), dtype=bool)
    if wrap and len(y) > 1:
        brk[1:] = np.abs(np.diff(y)) > math.pi
    seg_start = 0
    for i in range(1, len(x) + 1):
        if i == len(x) or stable[i] != stable[seg_start] or brk[i]:
            j = min(i + 1, len(x)) if (i < len(x) and not brk[i]) else i
            st = stable[seg_start]
            ax.plot(x[seg_start:j], y[seg_start:j], "-" if st else "--", color="tab:blue" if st else "tab:red",
                    lw=1.4)
            seg_start = i


@dataclass(frozen=True, eq=False)
class EquilibriumTable:
    """Equilibria at a list of parameter values (``m`` equilibria in all).

    Attributes:
      problem, parameter, dm: as in :class:`EquilibriumMap`.
      values: the parameter values asked for ``(nv,)``.
      value: parameter of each equilibrium ``(m,)``; q: ``(m, nq)``; eigenvalues ``(m, k)``;
      tau: holding torque ``(m,)``; branch ``(m,)``; residual ``(m,)``.
      meta: includes ``wall_s`` where timed.
    """

    problem: str
    parameter: str
    dm: float
    values: np.ndarray
    value: np.ndarray
    q: np.ndarray
    eigenvalues: np.ndarray
    tau: np.ndarray
    branch: np.ndarray
    residual: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    _ARRAYS = ("values", "value", "q", "eigenvalues", "tau", "branch", "residual")

    def __len__(self) -> int:
        return len(self.value)

    @property
    def stable(self) -> np.ndarray:
        return np.all(self.eigenvalues > 0.0, axis=-1)

    @property
    def kinds(self) -> np.ndarray:
        return kinds_of(self.eigenvalues)

    def counts(self) -> np.ndarray:
        """Number of equilibria at each of :attr:`values`, ``(nv,)``."""
        return np.array([np.sum(self.value == v) for v in self.values])

    def equilibria(self, value=None) -> list[Equilibrium]:
        """The equilibria (all, or those at ``value``) as :class:`Equilibrium` objects."""
        sel = np.ones(len(self.value), dtype=bool) if value is None else self.value == value
        kinds = self.kinds
        out = []
        for j in np.flatnonzero(sel):
            out.append(
                Equilibrium(
                    q=self.q[j].copy(), parameter=self.parameter, value=float(self.value[j]), dm=self.dm,
                    eigenvalues=self.eigenvalues[j].copy(), kind=str(kinds[j]), stable=bool(kinds[j] == "minimum"),
                    tau=float(self.tau[j]), branch=int(self.branch[j]), residual=float(self.residual[j]),
                )
            )
        return out

    def save(self, path) -> None:
        save_npz(path, {k: getattr(self, k) for k in self._ARRAYS},
                 dict(self.meta, problem=self.problem, parameter=self.parameter, dm=self.dm))

    @classmethod
    def load(cls, path) -> EquilibriumTable:
        a, meta = load_npz(path)
        meta = dict(meta)
        problem, parameter, dm = (meta.pop(k) for k in ("problem", "parameter", "dm"))
        return cls(problem=problem, parameter=parameter, dm=float(dm), meta=meta, **{k: a[k] for k in cls._ARRAYS})

    def to_csv(self, path) -> None:
        nq = self.q.shape[1]
        k = self.eigenvalues.shape[1]
        header = ([self.parameter] + [f"q{i}" for i in range(nq)] + ["tau_hold"] + [f"eig{i}" for i in range(k)]
                  + ["index", "kind", "stable", "branch", "residual"])
        kinds = self.kinds
        rows = [[self.value[j], *self.q[j], self.tau[j], *self.eigenvalues[j], int(np.sum(self.eigenvalues[j] < 0)),
                 kinds[j], bool(kinds[j] == "minimum"), int(self.branch[j]), self.residual[j]]
                for j in range(len(self.value))]
        save_csv(path, header, rows)

    def plot(self, *, fig=None):
        """Paper style: stable equilibria blue circles, unstable red crosses (Figs. 2 and 4)."""
        zd = self.problem == "zero_dynamics"
        nq = self.q.shape[1]
        coords = list(range(1, nq)) if zd else list(range(nq))
        if fig is None:
            fig = new_figure((4.0 * len(coords), 3.6))
        axes = np.atleast_1d(fig.subplots(1, len(coords)))
        st = self.stable
        names = ["\\theta_r"] + [f"\\theta_{i}" for i in range(nq - 1)]
        for ax, c in zip(axes, coords):
            y = self.q[:, c]
            ax.plot(self.value[st], y[st], "o", mfc="none", color="tab:blue", ms=3, label="stable")
            ax.plot(self.value[~st], y[~st], "x", color="tab:red", ms=3, label="unstable")
            ax.set(xlabel=("$\\theta_{rd}$ [rad]" if zd else "$\\bar\\tau$ [N m]"), ylabel=f"${names[c]}$ [rad]")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        return fig


@dataclass(frozen=True, eq=False)
class CriticalAngleMap:
    """Blue-sky angles ``theta_rd*(dm)`` over payloads (Fig. 4, Section V-A).

    Attributes:
      dm: payloads ``(p,)`` [kg]; theta_star: the positive fold angle ``(p,)`` [rad] (NaN where
      there is none); theta_star_negative: the negative one ``(p,)``; q_star: fold configuration
      ``(p, nq)``; meta: model, method.
    """

    dm: np.ndarray
    theta_star: np.ndarray
    theta_star_negative: np.ndarray
    q_star: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    _ARRAYS = ("dm", "theta_star", "theta_star_negative", "q_star")

    def save(self, path) -> None:
        save_npz(path, {k: getattr(self, k) for k in self._ARRAYS}, self.meta)

    @classmethod
    def load(cls, path) -> CriticalAngleMap:
        a, meta = load_npz(path)
        return cls(meta=meta, **{k: a[k] for k in cls._ARRAYS})

    def to_csv(self, path) -> None:
        nq = self.q_star.shape[1]
        save_csv(path, ["dm", "theta_star", "theta_star_negative"] + [f"q{i}" for i in range(nq)],
                 [[self.dm[j], self.theta_star[j], self.theta_star_negative[j], *self.q_star[j]]
                  for j in range(len(self.dm))])

    def plot(self, *, fig=None):
        if fig is None:
            fig = new_figure((5.0, 3.6))
        ax = fig.subplots()
        ax.plot(self.dm, self.theta_star, "o-", ms=3, label="$\\theta_{rd}^*$")
        ax.plot(self.dm, -self.theta_star_negative, "x--", ms=3, label="$-\\theta_{rd}^*$ (negative fold)")
        ax.axhline(math.pi / 2, color="gray", lw=0.8, ls=":", label="$\\pi/2$ (paper)")
        ax.set(xlabel="$\\Delta m$ [kg]", ylabel="$\\theta_{rd}^*$ [rad]", title="blue-sky angle")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        return fig


# =============================================================================================
# Newton solvers
# =============================================================================================
def _solve_batch(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A x = b`` for ``(m, n, n)``, ``(m, n)``; singular members get a tiny diagonal shift."""
    try:
        return np.linalg.solve(A, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        scale = np.max(np.abs(A), axis=(-1, -2), keepdims=True) + 1e-300
        eye = np.eye(A.shape[-1])
        return np.linalg.solve(A + 1e-13 * scale * eye, b[..., None])[..., 0]


def _newton_fixed(prob: _Problem, Y0: np.ndarray, *, maxit: int = 30):
    """Plain Newton at fixed parameter for a batch ``Y0 (m, n + 1)`` of good guesses (refinement);
    returns ``(Y, converged, H)`` with ``H = dG/dq + K`` from each point's last iteration (its
    last step was below the tolerance, so ``H`` is that of the returned point to ~1e-11)."""
    n = prob.n
    Y = np.array(Y0, dtype=float)
    conv = np.zeros(len(Y), dtype=bool)
    Hs = np.full((len(Y), prob.nq, prob.nq), np.nan)
    for _ in range(maxit):
        act = np.flatnonzero(~conv)
        if act.size == 0:
            break
        F, J, H = prob.eval(Y[act])
        Hs[act] = H
        dx = _solve_batch(J[:, :, :n], F)
        nrm = np.linalg.norm(dx, axis=-1)
        ok = np.all(np.isfinite(dx), axis=-1)
        Y[act[ok], :n] -= dx[ok]
        conv[act[ok & (nrm < NEWTON_TOL * (1.0 + np.linalg.norm(Y[act, :n], axis=-1)))]] = True
        if not ok.all():
            break
    return Y, conv, Hs


def _newton_global(prob: _Problem, Y0: np.ndarray, *, box: tuple[np.ndarray, np.ndarray], maxit: int = 40,
                   max_step: float = 3.0, halvings: int = 8):
    """Damped Newton with a backtracking (Armijo) line search on ``|F|^2`` for a batch of far
    starts ``Y0 (m, n + 1)`` (multistart). Points that stall (no decrease after ``halvings``
    halvings: a local minimum of ``|F|``), leave twice the box, or become identical to another
    are dropped. Returns the distinct converged points ``(k, n + 1)`` (``theta_r`` wrapped)."""
    n = prob.n
    Y = np.array(Y0, dtype=float)
    alive = np.ones(len(Y), dtype=bool)
    conv = np.zeros(len(Y), dtype=bool)
    lo, hi = box
    c, r = 0.5 * (lo + hi), (hi - lo)
    for _ in range(maxit):
        act = np.flatnonzero(alive & ~conv)
        if act.size == 0:
            break
        key = np.round(prob.wrap(Y[act]) / 1e-7)
        _, first = np.unique(key, axis=0, return_index=True)
        if first.size < act.size:
            keep = np.zeros(act.size, dtype=bool)
            keep[first] = True
            alive[act[~keep]] = False
            act = act[keep]
        inside = prob.in_range(Y[act])
        alive[act[~inside]] = False
        act = act[inside]
        if act.size == 0:
            break
        F, J, _ = prob.eval(Y[act])
        f0 = np.sum(F**2, axis=-1)
        dx = _solve_batch(J[:, :, :n], F)
        nrm = np.linalg.norm(dx, axis=-1)
        dx = dx * np.minimum(1.0, max_step / np.maximum(nrm, 1e-300))[:, None]
        finite = np.all(np.isfinite(dx), axis=-1)
        alive[act[~finite]] = False
        alpha = np.ones(act.size)
        pend = finite.copy()
        Ynew = Y[act].copy()
        for _ in range(halvings):
            idx = np.flatnonzero(pend)
            if idx.size == 0:
                break
            Yt = Y[act[idx]].copy()
            Yt[:, :n] -= alpha[idx, None] * dx[idx]
            ok = prob.in_range(Yt)  # a trial step outside the validated range is shortened
            if np.any(ok):
                f_new = np.sum(prob.eval(Yt[ok], jac=False) ** 2, axis=-1)
                ok[ok] = f_new <= (1.0 - 1e-4 * alpha[idx[ok]]) * f0[idx[ok]]
            Ynew[idx[ok]] = Yt[ok]
            pend[idx[ok]] = False
            alpha[idx[~ok]] *= 0.5
        small = nrm < NEWTON_TOL * (1.0 + np.linalg.norm(Y[act, :n], axis=-1))
        # a step below tolerance is converged even where rounding stops the merit decreasing
        Ynew[pend & small] = Y[act[pend & small]]
        alive[act[pend & ~small]] = False
        Y[act] = Ynew
        if prob.periodic:
            Y[act, 0] = _wrap(Y[act, 0])
        conv[act[small & finite]] = True
        out = np.any(np.abs(Y[act, :n] - c) > r, axis=-1)
        alive[act[out]] = False
    Yc = prob.wrap(Y[conv & alive])
    return Yc[_dedupe(prob, Yc)] if len(Yc) else Yc


def _dedupe(prob: _Problem, Y: np.ndarray, tol: float = DEDUP_TOL) -> np.ndarray:
    """Indices of the distinct rows of ``Y`` (distance in ``q``, ``theta_r`` modulo 2 pi)."""
    keep: list[int] = []
    Q = prob.q_of(Y)
    for i in range(len(Y)):
        d = Q[keep] - Q[i] if keep else np.zeros((0, Q.shape[1]))
        if prob.periodic and keep:
            d[:, 0] = _wrap(d[:, 0])
        if not keep or np.min(np.linalg.norm(d, axis=-1)) > tol * (1.0 + np.linalg.norm(Q[i])):
            keep.append(i)
    return np.array(keep, dtype=int)


def _tangent(J: np.ndarray, t_prev: np.ndarray | None) -> np.ndarray:
    """Unit null vector of ``J (n, n+1)``, oriented along ``t_prev``."""
    if t_prev is None:
        _, _, vt = np.linalg.svd(J)
        return vt[-1]
    A = np.vstack([J, t_prev])
    b = np.zeros(len(t_prev))
    b[-1] = 1.0
    try:
        t = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        _, _, vt = np.linalg.svd(J)
        t = vt[-1] * np.sign(vt[-1] @ t_prev)
    return t / np.linalg.norm(t)


def _correct(prob: _Problem, y_pred: np.ndarray, row: np.ndarray, target: float, *, maxit: int = 10):
    """Newton on ``[F(y); row . y - target] = 0`` from ``y_pred``; ``(y, J, H, iterations)`` or None."""
    y = y_pred.copy()
    for it in range(1, maxit + 1):
        F, J, H = prob.eval(y)
        r = np.append(F, row @ y - target)
        A = np.vstack([J, row])
        try:
            dy = np.linalg.solve(A, r)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(dy)):
            return None
        y = y - dy
        if np.linalg.norm(dy) < NEWTON_TOL * (1.0 + np.linalg.norm(y)):
            return y, J, H, it
        if np.linalg.norm(dy) > 10.0:
            return None
    return None


# =============================================================================================
# Continuation
# =============================================================================================
@dataclass
class _Raw:
    Y: list
    T: list
    H: list
    end: str = "max_steps"


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from ``p (d,)`` to the segments ``[a_i, b_i]`` ``(m, d)``, ``(m,)``."""
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    u = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(L2, 1e-300), 0.0, 1.0)
    return np.linalg.norm(a + u[:, None] * ab - p, axis=-1)


def _trace_one_way(prob: _Problem, y0, t0, H0_, window, box, *, h_max: float, y_start, t_start) -> _Raw:
    lo, hi = window
    raw = _Raw([y0], [t0], [H0_])
    y, t, h = y0, t0, min(H0, h_max)
    travelled = 0.0
    cos_max = math.cos(MAX_TURN)
    (blo, bhi) = box
    bc, br = 0.5 * (blo + bhi), (bhi - blo)
    for _ in range(MAX_STEPS):
        y_pred = y + h * t
        res = _correct(prob, y_pred, t, t @ y_pred)
        ok = res is not None
        if ok:
            y_new, J, H, it = res
            t_new = _tangent(J, t)
            ok = (t_new @ t > cos_max) and np.linalg.norm(y_new - y_pred) < 0.5 * h + 1e-12
        if not ok:
            h *= 0.5
            if h < H_MIN:
                raw.end = "stalled"
                return raw
            continue
        lam = y_new[-1]
        if lam > hi or lam < lo:
            bound = hi if lam > hi else lo
            u = (bound - y[-1]) / (lam - y[-1])
            e = np.zeros_like(y)
            e[-1] = 1.0
            res_b = _correct(prob, y + u * (y_new - y), e, bound)
            if res_b is not None:
                yb, Jb, Hb, _ = res_b
                raw.Y.append(yb)
                raw.T.append(_tangent(Jb, t))
                raw.H.append(Hb)
            raw.end = "window"
            return raw
        if np.any(np.abs(y_new[:-1] - bc) > br):
            raw.end = "box"
            return raw
        step = np.linalg.norm(y_new - y)
        travelled += step
        if travelled > 3.0 * h_max and t_new @ t_start > 0.5:
            ys = y_start.copy()
            if prob.periodic:
                ys[0] += TWO_PI * round((y_new[0] - ys[0]) / TWO_PI)
            if _seg_dist(ys, y[None], y_new[None])[0] < 0.25 * step + 1e-9:
                raw.Y.append(ys)
                raw.T.append(t_start)
                raw.H.append(raw.H[0] if len(raw.H) else H)
                raw.end = "closed"
                return raw
        raw.Y.append(y_new)
        raw.T.append(t_new)
        raw.H.append(H)
        y, t = y_new, t_new
        turn = math.acos(min(1.0, float(t_new @ raw.T[-2])))
        if it <= 3 and turn < 0.4 * MAX_TURN:
            h = min(h_max, 1.6 * h)
        elif it >= 6 or turn > 0.8 * MAX_TURN:
            h = max(H_MIN, 0.7 * h)
    return raw


def _locate_fold_on_branch(prob: _Problem, ya, ta, yb):
    """Brent's method on the tangent's parameter component along the branch from ``ya``
    (pseudo-arclength ``sigma = ta . (y - ya)``); returns ``(y, t, H)`` at the fold or None."""
    sb = float(ta @ (yb - ya))
    cache = {}

    def point(sig):
        if sig not in cache:
            res = _correct(prob, ya + sig * ta, ta, ta @ ya + sig, maxit=20)
            if res is None:
                raise NumericalError("corrector failed while locating a fold", where="locate_fold")
            y, J, H, _ = res
            cache[sig] = (y, _tangent(J, ta), H)
        return cache[sig]

    def phi(sig):
        return point(sig)[1][-1]

    try:
        fa, fb = phi(0.0), phi(sb)
        if fa * fb > 0:
            return None
        sig = optimize.brentq(phi, 0.0, sb, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200)
    except (NumericalError, ValueError, RuntimeError):
        return None
    return point(sig)


def _fold_newton(prob: _Problem, y0: np.ndarray, *, maxit: int = 40, h: float = 1e-5):
    """Newton on the extended system ``F(y) = 0, det dF/dx (y) = 0`` (``n + 1`` equations);
    ``d det / dy`` by central differences. Returns ``(y, |F|, det)``; raises on failure."""
    n = prob.n
    y = np.array(y0, dtype=float)
    I = np.eye(n + 1)
    for _ in range(maxit):
        F, J, _ = prob.eval(y)
        d = np.linalg.det(J[:, :n])
        Yp = np.concatenate([y + h * I, y - h * I])
        _, Jp, _ = prob.eval(Yp)
        dets = np.linalg.det(Jp[:, :, :n])
        grad = (dets[: n + 1] - dets[n + 1:]) / (2 * h)
        A = np.vstack([J, grad])
        r = np.append(F, d)
        try:
            dy = np.linalg.solve(A, r)
        except np.linalg.LinAlgError:
            raise NumericalError("singular extended system (degenerate fold?)", where="solve_fold") from None
        y = y - dy
        if np.linalg.norm(dy) < 1e-14 * (1.0 + np.linalg.norm(y)):
            break
        if not np.all(np.isfinite(y)) or np.linalg.norm(dy) > 10.0:
            raise NumericalError("extended-system Newton diverged", where="solve_fold")
    F, J, H = prob.eval(y)
    sv = np.linalg.svd(J[:, :n], compute_uv=False)
    if np.linalg.norm(F) > 1e-9 * _fscale(prob) or sv[-1] > 1e-8 * sv[0]:
        raise NumericalError("extended-system Newton did not converge", where="solve_fold")
    return y, float(np.linalg.norm(F)), float(np.linalg.det(J[:, :n])), J, H


def _fscale(prob: _Problem) -> float:
    p = prob.model.params
    return max(1.0, p.g * (p.m + prob.dm + getattr(p, "rho", 0.0) * p.L) * p.L)


def _make_fold(prob, y, J, H, *, value_cont, branch, index_before, index_after, resid, det):
    n = prob.n
    _, _, vt = np.linalg.svd(J[:, :n])
    v = vt[-1]
    v = v * (np.sign(v[np.argmax(np.abs(v))]) or 1.0)
    yq = prob.wrap(y)
    return Fold(
        parameter=prob.parameter, value=float(y[-1]), value_continuation=float(value_cont),
        q=prob.q_of(yq), null_vector=v, eigenvalues=np.linalg.eigvalsh(prob.block(H)),
        index_before=int(index_before), index_after=int(index_after), branch=int(branch),
        residual=resid, det=det,
    )


def _trace_branch(prob: _Problem, y0: np.ndarray, window, box, *, h_max: float):
    """Continue from ``y0`` in both directions; ``(Y, T, H, closed, ends)``."""
    _F, J, H = prob.eval(y0)
    t0 = _tangent(J, None)
    if t0[-1] < 0:
        t0 = -t0
    fwd = _trace_one_way(prob, y0, t0, H, window, box, h_max=h_max, y_start=y0, t_start=t0)
    if fwd.end == "closed":
        return np.array(fwd.Y), np.array(fwd.T), np.array(fwd.H), True, ("closed", "closed")
    bwd = _trace_one_way(prob, y0, -t0, H, window, box, h_max=h_max, y_start=y0, t_start=-t0)
    Y = np.array(bwd.Y[::-1] + fwd.Y[1:])
    T = np.array([-t for t in bwd.T[::-1]] + fwd.T[1:])
    Hs = np.array(bwd.H[::-1] + fwd.H[1:])
    return Y, T, Hs, False, (bwd.end, fwd.end)


def _assemble(prob: _Problem, Y, T, Hs, closed, ends, branch_id: int):
    """Insert the folds into a traced branch; returns ``(Branch, [Fold])``."""
    folds = []
    ins_Y, ins_T, ins_H, ins_at = [], [], [], []
    eig = np.linalg.eigvalsh(prob.block(Hs))
    idx = np.sum(eig < 0, axis=-1)
    sgn = np.sign(T[:, -1])
    for i in np.flatnonzero(sgn[:-1] * sgn[1:] < 0):
        loc = _locate_fold_on_branch(prob, Y[i], T[i], Y[i + 1])
        if loc is None:
            continue
        yf, tf, Hf = loc
        try:
            ys, resid, det, J, H = _fold_newton(prob, yf)
        except NumericalError:
            continue
        if np.linalg.norm(ys - yf) > 1e-6 * (1.0 + np.linalg.norm(yf)):
            continue  # Newton went to another fold: keep the branch as is
        folds.append(_make_fold(prob, ys, J, H, value_cont=yf[-1], branch=branch_id,
                                index_before=idx[i], index_after=idx[i + 1], resid=resid, det=det))
        tf = tf.copy()
        ins_Y.append(yf)
        ins_T.append(tf)
        ins_H.append(Hf)
        ins_at.append(i + 1)
    if ins_at:
        Y = np.insert(Y, ins_at, np.array(ins_Y), axis=0)
        T = np.insert(T, ins_at, np.array(ins_T), axis=0)
        Hs = np.insert(Hs, ins_at, np.array(ins_H), axis=0)
    is_fold = np.zeros(len(Y), dtype=bool)
    is_fold[np.array(ins_at, dtype=int) + np.arange(len(ins_at))] = True
    eig = np.linalg.eigvalsh(prob.block(Hs))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Y, axis=0), axis=-1))])
    Q = prob.q_of(Y)
    tau = prob.holding_torque(Y) if prob.kind == "zero_dynamics" else Y[:, -1]
    br = Branch(parameter=prob.parameter, s=s, value=Y[:, -1].copy(), q=Q, tangent=T, eigenvalues=eig,
                tau=np.asarray(tau, dtype=float), is_fold=is_fold, closed=closed, ends=ends)
    return br, folds


def _dense(prob: _Problem, b: Branch, per: int = 8) -> np.ndarray:
    """The branch's cubic Hermite curve sampled ``per`` times per segment, ``(k, n + 1)`` (chords
    then deviate from the curve by ~1e-4 of a step, so a point on it is within a tight distance)."""
    Y = prob.y_of(b.q, b.value)
    if len(Y) < 2:
        return Y
    u = np.arange(per) / per
    Ya, Yb, Ta, Tb = (np.repeat(a, per, axis=0) for a in (Y[:-1], Y[1:], b.tangent[:-1], b.tangent[1:]))
    return np.concatenate([_hermite(Ya, Ta, Yb, Tb, np.tile(u, len(Y) - 1)), Y[-1:]])


def _covered(prob: _Problem, y: np.ndarray, dense: list[np.ndarray], tol: float) -> bool:
    """Whether ``y`` lies on one of the traced branches (their dense Hermite polylines)."""
    for Yb in dense:
        if len(Yb) < 2:
            continue
        if prob.periodic:
            # compare modulo 2 pi: shift the point to each lap the branch visits
            for k in np.unique(np.round((Yb[:, 0] - y[0]) / TWO_PI)):
                pk = y.copy()
                pk[0] += TWO_PI * k
                if np.min(_seg_dist(pk, Yb[:-1], Yb[1:])) < tol:
                    return True
        elif np.min(_seg_dist(y, Yb[:-1], Yb[1:])) < tol:
            return True
    return False


def _trace_all(prob: _Problem, seeds: np.ndarray, window, box, *, h_max: float):
    branches: list[Branch] = []
    dense: list[np.ndarray] = []
    folds: list[Fold] = []
    used = 0
    for y0 in seeds:
        if _covered(prob, y0, dense, tol=1e-3 * h_max + 1e-7):
            continue
        used += 1
        Y, T, Hs, closed, ends = _trace_branch(prob, y0, window, box, h_max=h_max)
        probe = Y[[len(Y) // 4, len(Y) // 2, (3 * len(Y)) // 4]]
        if dense and all(_covered(prob, p, dense, tol=0.02 * h_max) for p in probe):
            continue  # the seed was on a traced branch after all (a strongly curved stretch)
        br, fl = _assemble(prob, Y, T, Hs, closed, ends, len(branches))
        branches.append(br)
        dense.append(_dense(prob, br))
        folds.extend(fl)
    return branches, folds, used


# =============================================================================================
# Sampling the branches at given parameter values
# =============================================================================================
def _hermite(Ya, Ta, Yb, Tb, u):
    ds = np.linalg.norm(Yb - Ya, axis=-1, keepdims=True)
    u = u[:, None]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    return h00 * Ya + h10 * ds * Ta + h01 * Yb + h11 * ds * Tb


def _sample(prob: _Problem, emap: EquilibriumMap, values: np.ndarray) -> EquilibriumTable:
    t_start = time.perf_counter()
    order = np.argsort(values, kind="stable")
    vs = values[order]
    guesses, bids, seglen = [], [], []
    for bi, b in enumerate(emap.branches):
        Y = prob.y_of(b.q, b.value)
        T = b.tangent
        lam = Y[:, -1]
        lo = np.minimum(lam[:-1], lam[1:])
        hi = np.maximum(lam[:-1], lam[1:])
        k0 = np.searchsorted(vs, lo, side="left")
        k1 = np.searchsorted(vs, hi, side="right")
        cnt = np.maximum(k1 - k0, 0)
        if cnt.sum() == 0:
            continue
        seg = np.repeat(np.arange(len(lo)), cnt)
        kk = np.concatenate([np.arange(a, c) for a, c in zip(k0, k1) if c > a])
        target = vs[kk]
        Ya, Yb, Ta, Tb = Y[seg], Y[seg + 1], T[seg], T[seg + 1]
        # cubic Hermite in the chord parameter; bisection for lam(u) = target (monotone segments)
        ua = np.zeros(len(seg))
        ub = np.ones(len(seg))
        fa = Ya[:, -1] - target
        for _ in range(52):
            um = 0.5 * (ua + ub)
            fm = _hermite(Ya, Ta, Yb, Tb, um)[:, -1] - target
            left = np.sign(fm) == np.sign(fa)
            ua = np.where(left, um, ua)
            fa = np.where(left, fm, fa)
            ub = np.where(left, ub, um)
        yg = _hermite(Ya, Ta, Yb, Tb, 0.5 * (ua + ub))
        yg[:, -1] = target
        guesses.append(yg)
        bids.append(np.full(len(seg), bi))
        seglen.append(np.linalg.norm(Yb - Ya, axis=-1))
    nq = prob.nq
    k = prob.n
    if not guesses:
        empty = np.zeros((0,))
        return EquilibriumTable(problem=prob.kind, parameter=prob.parameter, dm=prob.dm, values=values,
                                value=empty, q=np.zeros((0, nq)), eigenvalues=np.zeros((0, k)), tau=empty,
                                branch=np.zeros(0, dtype=int), residual=empty, meta={})
    Yg = np.concatenate(guesses)
    bid = np.concatenate(bids)
    slen = np.concatenate(seglen)
    Y, conv, H = _newton_fixed(prob, Yg, maxit=30)
    jumped = np.linalg.norm(Y - Yg, axis=-1) > 0.3 * slen + 1e-7
    bad = np.flatnonzero(~conv | jumped)
    for j in bad:  # rare: fall back to the exact corrector along the branch
        Y[j] = _sample_exact(prob, emap.branches[bid[j]], Yg[j])
        H[j] = prob.eval(Y[j])[2]
    F, tau = prob.residual_and_hold(Y)
    eig = np.linalg.eigvalsh(prob.block(H))
    Yw = prob.wrap(Y)
    # one entry per distinct equilibrium at each value (branch ends at +-pi, fold points)
    keep = []
    for v in np.unique(Yw[:, -1]):
        sel = np.flatnonzero(Yw[:, -1] == v)
        keep.extend(sel[_dedupe(prob, Yw[sel])])
    keep = np.array(sorted(keep, key=lambda j: (Yw[j, -1], tuple(prob.q_of(Yw[j])))), dtype=int)
    Yw, eig, F, bid, tau = Yw[keep], eig[keep], F[keep], bid[keep], tau[keep]
    return EquilibriumTable(
        problem=prob.kind, parameter=prob.parameter, dm=prob.dm, values=values, value=Yw[:, -1].copy(),
        q=prob.q_of(Yw), eigenvalues=eig, tau=np.asarray(tau, dtype=float), branch=bid,
        residual=np.linalg.norm(F, axis=-1),
        meta={"wall_s": time.perf_counter() - t_start, "fallbacks": len(bad)},
    )


def _sample_exact(prob: _Problem, b: Branch, yg: np.ndarray) -> np.ndarray:
    """Point of branch ``b`` at parameter ``yg[-1]`` by Brent on the pseudo-arclength corrector
    from the nearest branch point before it (robust fallback of :func:`_sample`)."""
    Y = prob.y_of(b.q, b.value)
    i = int(np.argmin(np.linalg.norm(Y[:-1] - yg, axis=-1)))
    target = yg[-1]
    for j in (i, max(i - 1, 0), min(i + 1, len(Y) - 2)):
        ya, ta = Y[j], b.tangent[j]
        sb = float(ta @ (Y[j + 1] - ya))

        def g(sig, ya=ya, ta=ta):
            res = _correct(prob, ya + sig * ta, ta, ta @ ya + sig, maxit=20)
            if res is None:
                raise NumericalError("corrector failed", where="sample")
            return res[0][-1] - target

        try:
            sig = optimize.brentq(g, 0.0, sb, xtol=1e-14)
            y = _correct(prob, ya + sig * ta, ta, ta @ ya + sig, maxit=20)[0]
            e = np.zeros_like(y)
            e[-1] = 1.0
            res = _correct(prob, y, e, target, maxit=20)
            return res[0] if res is not None else y
        except (NumericalError, ValueError):
            continue
    return yg


# =============================================================================================
# Seeds: all solutions on a few slices by damped Newton from a grid
# =============================================================================================
def _grid_starts(prob: _Problem, n_per_axis: int, *, parallelogram: bool) -> np.ndarray:
    a, _ = prob.bounds()
    d = prob.nq - 1
    u = np.linspace(-1.0, 1.0, n_per_axis)
    U = np.stack(np.meshgrid(*([u] * d), indexing="ij"), axis=-1).reshape(-1, d)
    if parallelogram:
        # q_sip = -K22^-1 G_2 with |G_2| <= g_max: a grid of the parallelogram that holds them all
        Kinv = np.linalg.inv(prob.K[1:, 1:])
        return -(U * prob.gmax()[1:]) @ Kinv.T
    return U * a


def _zd_slice_solutions(prob: _Problem, thetas: np.ndarray, n_per_axis: int, *, parallelogram: bool):
    """All zero-dynamics solutions found on the slices ``theta_rd = thetas`` (one batched search)."""
    X = _grid_starts(prob, n_per_axis, parallelogram=parallelogram)
    Y0 = np.concatenate([np.tile(X, (len(thetas), 1)), np.repeat(thetas, len(X))[:, None]], axis=-1)
    return _newton_global(prob, Y0, box=prob.x_box(), max_step=_max_step(prob))


def _max_step(prob: _Problem) -> float:
    """Newton step limit for far starts: 3 rad, or a tenth of the smallest box half-width if the
    box is large (a very soft rod)."""
    return max(3.0, 0.1 * float(np.min(prob.bounds()[0])))


# =============================================================================================
# Public functions
# =============================================================================================
_CACHE: weakref.WeakKeyDictionary[Any, dict] = weakref.WeakKeyDictionary()


def _cached(model, key, build):
    try:
        store = _CACHE.setdefault(model, {})
    except TypeError:  # not weak-referenceable: no cache
        return build()
    if key not in store:
        store[key] = build()
    return store[key]


def trace_zero_dynamics(model, *, dm: float | None = 0.0, n_slices: int = 8, n_seed: int = 8,
                        h_max: float = H_MAX, cache: bool = True) -> EquilibriumMap:
    """All branches of zero-dynamics equilibria (eq. 46 at rest) for ``theta_rd`` in ``[-pi, pi]``.

    Args:
      model: any model with the dynamics contract (``theta_r`` first).
      dm: payload [kg] (overrides ``params.dm``; ``None`` uses it).
      n_slices: slices ``theta_rd = -pi + 2 pi (j + 1/2) / n_slices`` where seeds are solved.
      n_seed: Newton starts per passive coordinate on each slice.
      h_max: largest continuation step.
      cache: reuse the map of an earlier call with the same model object and arguments (the
        result is immutable); ``False`` traces afresh.

    Returns an :class:`EquilibriumMap` whose folds are the blue-sky angles ``theta_rd*``.
    Raises ``ValueError`` before any work if ``dm`` is not in ``[0, DM_MAX]`` or the load ratio
    ``(m + dm + rho L) g L / k`` exceeds :data:`MAX_LOAD` (the validated range: CP and SP agree
    there; heavier loads are refused rather than answered wrongly). The seed search skips states
    outside the model's validated range (``model.state_range_mask``).
    """
    check_model(model)
    dm = check_load(model, dm)
    if cache:
        return _cached(model, ("zd", dm, n_slices, n_seed, h_max),
                       lambda: trace_zero_dynamics(model, dm=dm, n_slices=n_slices, n_seed=n_seed, h_max=h_max,
                                                   cache=False))
    t0 = time.perf_counter()
    prob = _Problem(model, "zero_dynamics", dm)
    _check_int("n_slices", n_slices, 1, 256)
    _check_int("n_seed", n_seed, 2, 400)
    h_max = check_real("h_max", h_max)
    if not 1e-4 <= h_max <= 2.0:
        raise ValueError(f"h_max = {h_max} is out of range; valid range [1e-4, 2]")
    thetas = -math.pi + TWO_PI * (np.arange(n_slices) + 0.5) / n_slices
    seeds = _zd_slice_solutions(prob, thetas, n_seed, parallelogram=True)
    if len(seeds) == 0:
        # U is bounded below and coercive in q_sip: every slice has at least one minimum
        raise NumericalError(f"no equilibrium found on the seed slices; increase n_seed (= {n_seed}) "
                             "(a very soft rod, m g L / k >> 10, has many coiled equilibria)",
                             where="trace_zero_dynamics")
    lo, hi = prob.x_box()
    window = (-math.pi, math.pi)
    branches, folds, used = _trace_all(prob, seeds, window, (2 * lo, 2 * hi), h_max=h_max)
    folds.sort(key=lambda f: f.value)
    meta = _meta(model, prob, seeds=len(seeds), branches_traced=used, wall_s=time.perf_counter() - t0)
    return EquilibriumMap(problem="zero_dynamics", parameter="theta_rd", dm=prob.dm, window=window,
                          branches=tuple(branches), folds=tuple(folds), meta=meta, _problem=prob)


def trace_torque_equilibria(model, *, tau_range: tuple[float, float] = (-5.0, 5.0), dm: float | None = 0.0,
                            h_max: float = H_MAX, cache: bool = True) -> EquilibriumMap:
    """All branches of equilibria under constant torque (eq. 31) for ``tau`` in ``tau_range`` [N m].

    Pseudo-arclength continuation in ``(q, tau)``, seeded from the zero-dynamics branches (the same
    set, see the module notes); ``theta_r`` is continuous along a branch (a closed branch winds
    by a multiple of 2 pi when ``k_r = 0``). Fig. 2 uses ``tau_range = (-5, 5)``. ``cache`` as in
    :func:`trace_zero_dynamics`.
    """
    check_model(model)
    dm = check_load(model, dm)
    try:
        lo_t, hi_t = (check_real("tau_range[0]", tau_range[0]), check_real("tau_range[1]", tau_range[1]))
    except (TypeError, IndexError):
        raise ValueError(f"tau_range must be (lo, hi) [N m], got {tau_range!r}") from None
    if not lo_t < hi_t:
        raise ValueError(f"tau_range must be (lo, hi) with lo < hi, got {tau_range}")
    if cache:
        return _cached(model, ("torque", dm, lo_t, hi_t, h_max),
                       lambda: trace_torque_equilibria(model, tau_range=(lo_t, hi_t), dm=dm, h_max=h_max, cache=False))
    t0 = time.perf_counter()
    prob = _Problem(model, "torque", dm)
    zd = _zd_map(model, prob.dm)
    rows = _branch_rows(zd.branches)
    if not rows:
        seeds = np.zeros((0, prob.n + 1))
    else:
        Q = rows["q"]
        tau = rows["tau"]
        seeds_list = []
        laps = [0] if prob.periodic else range(-_laps(prob, lo_t, hi_t), _laps(prob, lo_t, hi_t) + 1)
        for k in laps:
            Qk = Q.copy()
            Qk[:, 0] += TWO_PI * k
            tk = tau + prob.k_r * TWO_PI * k
            sel = (tk >= lo_t) & (tk <= hi_t)
            seeds_list.append(np.concatenate([Qk[sel], tk[sel, None]], axis=-1))
        seeds = np.concatenate(seeds_list)
    blo, bhi = prob.x_box((lo_t, hi_t))
    if prob.periodic:
        blo, bhi = blo.copy(), bhi.copy()
        blo[0], bhi[0] = -1e6, 1e6  # theta_r is unwrapped along a branch
    branches, folds, used = _trace_all(prob, seeds, (lo_t, hi_t), (2 * blo, 2 * bhi), h_max=h_max)
    folds.sort(key=lambda f: f.value)
    meta = _meta(model, prob, seeds=len(seeds), branches_traced=used, wall_s=time.perf_counter() - t0)
    return EquilibriumMap(problem="torque", parameter="tau", dm=prob.dm, window=(lo_t, hi_t),
                          branches=tuple(branches), folds=tuple(folds), meta=meta, _problem=prob)


def _laps(prob: _Problem, lo, hi) -> int:
    _, g1 = prob.bounds()
    return math.ceil((max(abs(lo), abs(hi)) + g1) / (prob.k_r * TWO_PI)) + 1


def _meta(model, prob: _Problem, **kw) -> dict:
    p = model.params
    return dict(model=getattr(model, "name", type(model).__name__), model_class=type(model).__name__,
                params=p.to_dict() if hasattr(p, "to_dict") else str(p), evaluations=prob.evaluations, **kw)


def _check_int(name, v, lo, hi) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
    return int(v)


def _zd_map(model, dm) -> EquilibriumMap:
    return trace_zero_dynamics(model, dm=dm)


def _torque_map(model, dm, window) -> EquilibriumMap:
    return trace_torque_equilibria(model, tau_range=window, dm=dm)


def zero_dynamics_equilibria(model, theta_rd, *, dm: float | None = 0.0) -> list[Equilibrium]:
    """All zero-dynamics equilibria (eq. 46 at rest) at ``theta_rd`` [rad] in ``[-pi, pi]``.

    Each :class:`Equilibrium` has ``q = [theta_rd, q_sip]``, the eigenvalues of the passive block of
    eq. (32), ``stable`` and ``kind``. The branches are traced once per ``(model, dm)`` and cached.
    """
    check_model(model)
    th = float(check_angle("theta_rd", check_real("theta_rd", theta_rd)))
    return _zd_map(model, dm).equilibria(th)


def zero_dynamics_sweep(model, *, dm: float | None = 0.0, n_angles: int = 721) -> EquilibriumTable:
    """The full zero-dynamics map: all equilibria at ``n_angles`` angles evenly in ``[-pi, pi]``
    (tracing, fold location and sampling all included in ``meta['wall_s']``; not cached)."""
    t0 = time.perf_counter()
    _check_int("n_angles", n_angles, 2, 100000)
    emap = trace_zero_dynamics(model, dm=dm, cache=False)
    table = emap.sample(np.linspace(-math.pi, math.pi, n_angles))
    meta = dict(emap.meta, wall_s=time.perf_counter() - t0, trace_s=emap.meta["wall_s"],
                sample_s=table.meta["wall_s"], fallbacks=table.meta["fallbacks"],
                folds=[f.value for f in emap.folds], n_angles=n_angles)
    return EquilibriumTable(**{**table.__dict__, "meta": meta})


def critical_angle(model, *, dm: float | None = 0.0) -> float:
    """``theta_rd*(dm) > 0`` [rad]: the smallest positive zero-dynamics fold angle (blue-sky
    catastrophe; Section IV), located by Newton on ``F = 0, det dF/dq_sip = 0`` to ~1e-12 rad.

    The paper states ``theta_rd*(0) = pi/2``; at its parameters this gives 1.5838501152368 rad
    (``pi/2 + 0.01305``; CP and SP agree to 1e-12), and 2.0247953504 rad for ``dm = 0.3`` kg.
    Raises :class:`~rsip.errors.NumericalError` if the branches have no positive fold (no snap),
    ``ValueError`` for a payload outside the validated load range (see :func:`trace_zero_dynamics`).
    """
    check_model(model)
    emap = _zd_map(model, dm)
    pos = [f.value for f in emap.folds if f.value > 0.0]
    if not pos:
        raise NumericalError(f"no positive saddle-node angle for dm = {emap.dm} kg (no snap)",
                             where="critical_angle")
    return float(min(pos))


def critical_angle_map(model, dms, *, method: str = "continuation") -> CriticalAngleMap:
    """``theta_rd*(dm)`` and its negative twin over payloads ``dms`` [kg] (Fig. 4).

    ``method='continuation'`` follows each fold in ``dm`` by Newton on the extended system from the
    previous payload's fold (tracing the branches again wherever that fails or the fold set
    changes); ``'trace'`` traces the branches at every payload.
    """
    check_model(model)
    if method not in ("continuation", "trace"):
        raise ValueError(f"method must be 'continuation' or 'trace', got {method!r}")
    dms = np.atleast_1d(np.asarray(dms, dtype=float))
    if dms.ndim != 1 or len(dms) == 0:
        raise ValueError("dms must be a non-empty 1-D list of payloads [kg]")
    for d in dms:
        check_load(model, float(d))
    t0 = time.perf_counter()
    nq = model.nq
    pos = np.full(len(dms), np.nan)
    neg = np.full(len(dms), np.nan)
    qs = np.full((len(dms), nq), np.nan)
    prev = None
    for j, d in enumerate(dms):
        got = None
        if method == "continuation" and prev is not None:
            got = _follow_folds(model, float(d), prev)
        if got is None:
            emap = trace_zero_dynamics(model, dm=float(d), cache=method == "continuation")
            got = _extreme_folds(emap.folds)
        prev = got
        (_yp, fp), (_yn, fn) = got
        if fp is not None:
            pos[j], qs[j] = fp.value, fp.q
        if fn is not None:
            neg[j] = fn.value
    meta = {"model": getattr(model, "name", type(model).__name__), "method": method,
                "wall_s": time.perf_counter() - t0}
    return CriticalAngleMap(dm=dms, theta_star=pos, theta_star_negative=neg, q_star=qs, meta=meta)


def _extreme_folds(folds):
    p = [f for f in folds if f.value > 0]
    n = [f for f in folds if f.value < 0]
    fp = min(p, key=lambda f: f.value) if p else None
    fn = max(n, key=lambda f: f.value) if n else None

    def y(f):
        return None if f is None else np.append(f.q[1:], f.value)

    return (y(fp), fp), (y(fn), fn)


def _follow_folds(model, dm, prev):
    prob = _Problem(model, "zero_dynamics", dm)
    out = []
    for y0, f0 in prev:
        if y0 is None:
            return None
        try:
            y, resid, det, J, H = _fold_newton(prob, y0)
        except NumericalError:
            return None
        if np.sign(y[-1]) != np.sign(y0[-1]) or np.linalg.norm(y - y0) > 1.0:
            return None
        f = _make_fold(prob, y, J, H, value_cont=np.nan, branch=-1, index_before=f0.index_before,
                       index_after=f0.index_after, resid=resid, det=det)
        out.append((y, f))
    return tuple(out)


def solve_fold(model, q_guess, *, problem: str = "zero_dynamics", dm: float | None = 0.0,
               value_guess: float | None = None) -> Fold:
    """Direct solve of the extended system ``F = 0, det dF/dx = 0`` by Newton from a guess.

    Args:
      q_guess: configuration ``(nq,)``; for the zero dynamics ``q_guess[0]`` is the guessed angle.
      value_guess: the parameter guess for the torque problem (default: the holding torque).
    Returns the :class:`Fold` (``value`` is ``theta_rd*`` or the fold torque); ``value_continuation``
    is NaN and ``branch`` is -1.
    """
    prob = _Problem(model, problem, dm)
    q = np.asarray(q_guess, dtype=float)
    if q.shape != (prob.nq,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q_guess must be a finite ({prob.nq},) array, got shape {q.shape}")
    if problem == "zero_dynamics":
        lam = q[0]
    elif value_guess is None:
        lam = float(np.asarray(model.gravity(q, dm=prob.dm))[0] + prob.k_r * q[0])
    else:
        lam = check_real("value_guess", value_guess)
    y0 = prob.y_of(q, lam)
    y, resid, det, J, H = _fold_newton(prob, y0)
    return _make_fold(prob, y, J, H, value_cont=np.nan, branch=-1, index_before=-1, index_after=-1,
                      resid=resid, det=det)


def torque_equilibria(model, tau_bar, *, dm: float | None = 0.0) -> list[Equilibrium]:
    """All equilibria of eq. (31) at the constant torque ``tau_bar`` [N m], ``theta_r`` in ``(-pi, pi]``.

    Read off the torque branches (traced once per model and payload over a window holding every
    equilibrium, cached) and refined by Newton. Stability from the full Hessian of eq. (32).
    """
    check_model(model)
    tau_bar = check_real("tau_bar", tau_bar)
    prob = _Problem(model, "torque", dm)
    _, g1 = prob.bounds()
    if prob.periodic:
        # with k_r = 0, |tau| = |G_1| <= g1 at any equilibrium: one window holds them all
        if abs(tau_bar) > g1:
            return []
        window = (-round(g1 + 1.0, 3), round(g1 + 1.0, 3))
    else:
        window = (min(-5.0, tau_bar - 1.0), max(5.0, tau_bar + 1.0))
    return _torque_map(model, prob.dm, window).equilibria(tau_bar)


def multistart_equilibria(model, value, *, problem: str = "zero_dynamics", dm: float | None = 0.0,
                          n_per_axis: int = 41, theta_r_points: int = 24) -> list[Equilibrium]:
    """Oracle: equilibria at one parameter value by damped Newton from a dense grid covering the
    box that holds every equilibrium (``q_sip`` in ``|K_22^-1| g_max``; ``theta_r`` in ``[-pi, pi)``
    on ``theta_r_points`` values for the torque problem). Independent of the continuation; slow."""
    prob = _Problem(model, problem, dm)
    value = check_real("value", value)
    if problem == "zero_dynamics":
        check_angle("theta_rd", value)
    _check_int("n_per_axis", n_per_axis, 2, 2000)
    X = _grid_starts(prob, n_per_axis, parallelogram=False)
    if problem == "torque":
        if not prob.periodic:
            raise ValueError("multistart for the torque problem needs k_r = 0 (theta_r periodic)")
        th = -math.pi + TWO_PI * np.arange(theta_r_points) / theta_r_points
        X = np.concatenate([np.repeat(th, len(X))[:, None], np.tile(X, (len(th), 1))], axis=-1)
    Y0 = np.concatenate([X, np.full((len(X), 1), value)], axis=-1)
    Yc = _newton_global(prob, Y0, box=prob.x_box((value, value)), max_step=_max_step(prob))
    if len(Yc) == 0:
        return []
    F, _J, H = prob.eval(Yc)
    eig = np.linalg.eigvalsh(prob.block(H))
    tau = prob.holding_torque(Yc)
    kinds = kinds_of(eig)
    return [
        Equilibrium(q=prob.q_of(Yc[j]), parameter=prob.parameter, value=value, dm=prob.dm, eigenvalues=eig[j],
                    kind=str(kinds[j]), stable=bool(kinds[j] == "minimum"), tau=float(tau[j]), branch=-1,
                    residual=float(np.linalg.norm(F[j])))
        for j in range(len(Yc))
    ]
