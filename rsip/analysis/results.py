"""Result objects of the equilibrium analysis (:mod:`rsip.analysis.equilibria`), with their files,
tables and plots, and how they are built from the continuation's output.

* :class:`Equilibrium`: one equilibrium with its stability (eq. 32).
* :class:`Branch`, :class:`Fold`: a continuation branch and its saddle-node points.
* :class:`EquilibriumMap`: all branches and folds of one problem over a parameter window
  (Figs. 2 and 4); :meth:`EquilibriumMap.sample` reads the equilibria at given parameter values.
* :class:`EquilibriumTable`: equilibria at a list of parameter values.
* :class:`CriticalAngleMap`: the blue-sky angles ``theta_rd*(dm)`` over payloads.

Each saves to ``.npz`` (:func:`rsip.io.save_npz`, atomically) and loads back, writes a CSV table
(:func:`rsip.io.atomic_write_csv`) and plots itself (never ``show``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize

from rsip.analysis.continuation import FoldSolution, Trace, correct, hermite, newton_fixed, wrap_periodic
from rsip.analysis.problems import EquilibriumProblem, dedupe_q, make_problem
from rsip.analysis.stability import kinds_of, new_figure
from rsip.errors import NumericalError
from rsip.io import atomic_write_csv, load_npz, save_npz

__all__ = [
    "Branch",
    "CriticalAngleMap",
    "Equilibrium",
    "EquilibriumMap",
    "EquilibriumTable",
    "Fold",
    "branch_from_trace",
    "fold_record",
]

TWO_PI = 2.0 * math.pi


def _wrap(a):
    return wrap_periodic(a, TWO_PI)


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
            prob = make_problem(model, self.problem, self.dm)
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
        atomic_write_csv(path, header, rows)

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
        atomic_write_csv(path, header, rows)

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
        atomic_write_csv(path, ["dm", "theta_star", "theta_star_negative"] + [f"q{i}" for i in range(nq)],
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
# Building the results from the continuation's output
# =============================================================================================
def fold_record(prob: EquilibriumProblem, sol: FoldSolution, *, value_continuation: float, branch: int,
                index_before: int, index_after: int) -> Fold:
    """The :class:`Fold` of an extended-system solution ``sol``
    (:func:`rsip.analysis.continuation.fold_newton`): unit null vector of ``dF/dx`` (sign: its
    largest component positive), stability eigenvalues, ``theta_r`` wrapped."""
    n = prob.n
    _, _, vt = np.linalg.svd(sol.J[:, :n])
    v = vt[-1]
    v = v * (np.sign(v[np.argmax(np.abs(v))]) or 1.0)
    yq = prob.wrap(sol.y)
    return Fold(
        parameter=prob.parameter, value=float(sol.y[-1]), value_continuation=float(value_continuation),
        q=prob.q_of(yq), null_vector=v, eigenvalues=np.linalg.eigvalsh(prob.block(sol.aux)),
        index_before=int(index_before), index_after=int(index_after), branch=int(branch),
        residual=sol.residual, det=sol.det,
    )


def branch_from_trace(prob: EquilibriumProblem, tr: Trace, branch_id: int) -> tuple[Branch, list[Fold]]:
    """The :class:`Branch` and its :class:`Fold` list from a traced branch
    (:func:`rsip.analysis.continuation.trace_all`; ``aux`` is the Hessian of eq. 32). Each fold
    gets the Morse indices of the points on both sides of it."""
    Y, T, Hs = tr.Y, tr.T, tr.aux
    eig = np.linalg.eigvalsh(prob.block(Hs))
    idx = np.sum(eig < 0, axis=-1)
    folds = []
    for k, fp in enumerate(tr.folds):
        at = fp.segment + 1 + k  # where its node was inserted
        folds.append(fold_record(prob, fp.solution, value_continuation=fp.y_branch[-1], branch=branch_id,
                                 index_before=idx[at - 1], index_after=idx[at + 1]))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Y, axis=0), axis=-1))])
    br = Branch(parameter=prob.parameter, s=s, value=Y[:, -1].copy(), q=prob.q_of(Y), tangent=T, eigenvalues=eig,
                tau=np.asarray(prob.holding_torque(Y), dtype=float), is_fold=tr.is_fold, closed=tr.closed,
                ends=tr.ends)
    return br, folds


# =============================================================================================
# Sampling the branches at given parameter values
# =============================================================================================
def _sample(prob: EquilibriumProblem, emap: EquilibriumMap, values: np.ndarray) -> EquilibriumTable:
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
            fm = hermite(Ya, Ta, Yb, Tb, um)[:, -1] - target
            left = np.sign(fm) == np.sign(fa)
            ua = np.where(left, um, ua)
            fa = np.where(left, fm, fa)
            ub = np.where(left, ub, um)
        yg = hermite(Ya, Ta, Yb, Tb, 0.5 * (ua + ub))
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
    Y, conv, H = newton_fixed(prob, Yg, maxit=30)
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
        keep.extend(sel[dedupe_q(prob, Yw[sel])])
    keep = np.array(sorted(keep, key=lambda j: (Yw[j, -1], tuple(prob.q_of(Yw[j])))), dtype=int)
    Yw, eig, F, bid, tau = Yw[keep], eig[keep], F[keep], bid[keep], tau[keep]
    return EquilibriumTable(
        problem=prob.kind, parameter=prob.parameter, dm=prob.dm, values=values, value=Yw[:, -1].copy(),
        q=prob.q_of(Yw), eigenvalues=eig, tau=np.asarray(tau, dtype=float), branch=bid,
        residual=np.linalg.norm(F, axis=-1),
        meta={"wall_s": time.perf_counter() - t_start, "fallbacks": len(bad)},
    )


def _sample_exact(prob: EquilibriumProblem, b: Branch, yg: np.ndarray) -> np.ndarray:
    """Point of branch ``b`` at parameter ``yg[-1]`` by Brent on the pseudo-arclength corrector
    from the nearest branch point before it (robust fallback of :func:`_sample`)."""
    Y = prob.y_of(b.q, b.value)
    i = int(np.argmin(np.linalg.norm(Y[:-1] - yg, axis=-1)))
    target = yg[-1]
    for j in (i, max(i - 1, 0), min(i + 1, len(Y) - 2)):
        ya, ta = Y[j], b.tangent[j]
        sb = float(ta @ (Y[j + 1] - ya))

        def g(sig, ya=ya, ta=ta):
            res = correct(prob, ya + sig * ta, ta, ta @ ya + sig, maxit=20)
            if res is None:
                raise NumericalError("corrector failed", where="sample")
            return res[0][-1] - target

        try:
            sig = optimize.brentq(g, 0.0, sb, xtol=1e-14)
            y = correct(prob, ya + sig * ta, ta, ta @ ya + sig, maxit=20)[0]
            e = np.zeros_like(y)
            e[-1] = 1.0
            res = correct(prob, y, e, target, maxit=20)
            return res[0] if res is not None else y
        except (NumericalError, ValueError):
            continue
    return yg


