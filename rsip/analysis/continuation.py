"""Numerical continuation of the solutions of ``F(x, lam) = 0``: Newton correctors, pseudo-arclength
branch tracing, natural-parameter following and fold (saddle-node) location.

Nothing here knows the R-SIP: the problems (:mod:`rsip.analysis.problems`) and the planner
(:mod:`rsip.planning.pick_place`) bring the residual; this module imports only numpy, scipy and
:mod:`rsip.errors`.

The contract (:class:`ContinuationProblem`). The unknowns are ``y = (x, lam)`` ``(..., n + 1)``,
the parameter ``lam = y[..., -1]`` last; a problem has

* ``n``: the number of equations (``x`` has ``n`` components);
* ``eval(y, *, jac=True)``: ``F (..., n)``, or with ``jac`` the triple ``(F, J, aux)`` with
  ``J = dF/dy (..., n, n + 1)`` and ``aux`` anything per point the caller wants back with the
  solution (the problems return the Hessian of eq. 32), batched over the leading dimensions;
* ``period``: the period of ``y[..., 0]`` (an angle), or None: closing a branch and telling two
  points apart are then modulo the period;
* ``residual_scale``: the size of ``F`` (an extended-system solution is accepted when
  ``|F| <= 1e-9 residual_scale``);
* ``in_range(y)``: where ``F`` may be evaluated, a boolean mask ``(...)`` (only
  :func:`newton_damped` asks);
* optionally ``newton_tol``: the step tolerance of the Newton correctors for this problem (default
  :data:`NEWTON_TOL`), for problems whose unknowns rounding fixes only more loosely.

The methods:

1. :func:`newton_fixed` (batched Newton at fixed ``lam``, optionally with a trust region) and
   :func:`newton_damped` (Armijo-damped Newton for far starts, the multistart search).
2. :func:`trace_branch`: pseudo-arclength continuation in both directions from a point; tangent
   from the bordered Jacobian (:func:`tangent`), Newton corrector on ``[F; t . (y - y_pred)] = 0``
   (:func:`correct`), step control on the Newton count and the tangent turning angle, stops at the
   parameter window (the exit solved exactly on its edge), a box, or where the branch closes.
3. :func:`branch_folds`: folds where the tangent's ``lam`` component changes sign, located along
   the branch by Brent's method (:func:`locate_fold`) and polished by Newton on the extended
   system ``F = 0, det dF/dx = 0`` (:func:`fold_newton`); :func:`insert_folds` puts them into the
   branch as nodes.
4. :func:`trace_all`: every branch through a set of seeds, each traced once.
5. :func:`follow`: natural-parameter continuation through given ``lam`` values (secant
   predictor), stopped where Newton fails, a jump or a caller's test (loss of stability).
6. :func:`hermite`, :func:`dense_curve`, :func:`covered`, :func:`dedupe`: the branch as a curve.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np
from scipy import optimize

from rsip.errors import NumericalError

__all__ = [
    "ContinuationProblem",
    "Corrected",
    "FoldPoint",
    "FoldSolution",
    "Trace",
    "branch_folds",
    "correct",
    "covered",
    "dedupe",
    "dense_curve",
    "fold_newton",
    "follow",
    "hermite",
    "insert_folds",
    "locate_fold",
    "newton_damped",
    "newton_fixed",
    "seg_dist",
    "solve_batch",
    "tangent",
    "trace_all",
    "trace_branch",
    "wrap_first",
    "wrap_periodic",
]

# Continuation settings (one place).
H0 = 0.05  # first step [units of y]
H_MAX = 0.25  # largest step
H_MIN = 1e-9  # smallest step before giving up
MAX_TURN = 0.25  # largest tangent turning angle per step [rad]
MAX_STEPS = 20000
NEWTON_TOL = 1e-11  # corrector step norm (relative to 1 + |y|)
DEDUP_TOL = 1e-7  # two solutions closer than this are one


class ContinuationProblem(Protocol):
    """What the continuation asks of a problem (see the module documentation)."""

    n: int
    period: float | None
    residual_scale: float

    def eval(self, y: np.ndarray, *, jac: bool = True): ...

    def in_range(self, y: np.ndarray) -> np.ndarray: ...


def newton_tol(problem) -> float:
    """The problem's Newton step tolerance (``problem.newton_tol``, else :data:`NEWTON_TOL`)."""
    return float(getattr(problem, "newton_tol", NEWTON_TOL))


def wrap_first(y: np.ndarray, period: float | None) -> np.ndarray:
    """A copy of ``y (..., d)`` with ``y[..., 0]`` in ``(-period/2, period/2]`` (unchanged for None)."""
    y = np.array(y, dtype=float)
    if period is not None:
        y[..., 0] = wrap_periodic(y[..., 0], period)
    return y


def wrap_periodic(a, period: float) -> np.ndarray:
    """``a`` into ``(-period/2, period/2]``."""
    h = 0.5 * period
    return h - np.mod(h - np.asarray(a, dtype=float), period)


# =============================================================================================
# Newton
# =============================================================================================
def solve_batch(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A x = b`` for ``(m, n, n)``, ``(m, n)``; singular members get a tiny diagonal shift."""
    try:
        return np.linalg.solve(A, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        scale = np.max(np.abs(A), axis=(-1, -2), keepdims=True) + 1e-300
        eye = np.eye(A.shape[-1])
        return np.linalg.solve(A + 1e-13 * scale * eye, b[..., None])[..., 0]


def newton_fixed(problem: ContinuationProblem, Y0: np.ndarray, *, maxit: int = 30, tol: float | None = None,
                 max_step: float | None = None):
    """Plain Newton in ``x`` at fixed ``lam`` for a batch ``Y0 (m, n + 1)`` of good guesses.

    Converged where the step is below ``tol (1 + |x|)``; ``max_step``: a trust region (a longer
    step is shortened to it). Returns ``(Y, converged (m,), aux)`` with each point's ``aux`` from
    its last iteration (its last step was below the tolerance, so that is the returned point's to
    ``~tol``). A non-finite step stops the iteration (those points stay unconverged).
    """
    n = problem.n
    tol = newton_tol(problem) if tol is None else tol
    Y = np.array(Y0, dtype=float)
    conv = np.zeros(len(Y), dtype=bool)
    aux_out = None
    for _ in range(maxit):
        act = np.flatnonzero(~conv)
        if act.size == 0:
            break
        F, J, aux = problem.eval(Y[act])
        if aux_out is None:
            aux_out = np.full((len(Y),) + np.shape(aux)[1:], np.nan)
        aux_out[act] = aux
        dx = solve_batch(J[:, :, :n], F)
        nrm = np.linalg.norm(dx, axis=-1)
        if max_step is not None:
            long = nrm > max_step
            dx[long] *= (max_step / nrm[long])[:, None]
            nrm = np.minimum(nrm, max_step)
        ok = np.all(np.isfinite(dx), axis=-1)
        Y[act[ok], :n] -= dx[ok]
        conv[act[ok & (nrm < tol * (1.0 + np.linalg.norm(Y[act, :n], axis=-1)))]] = True
        if not ok.all():
            break
    return Y, conv, aux_out


def newton_damped(problem: ContinuationProblem, Y0: np.ndarray, *, box: tuple[np.ndarray, np.ndarray],
                  maxit: int = 40, max_step: float = 3.0, halvings: int = 8, tol: float | None = None) -> np.ndarray:
    """Damped Newton in ``x`` at fixed ``lam`` with a backtracking (Armijo) line search on ``|F|^2``
    for a batch of far starts ``Y0 (m, n + 1)`` (a multistart search).

    Points that stall (no decrease after ``halvings`` halvings: a local minimum of ``|F|``), step
    outside ``problem.in_range``, leave twice the box ``(lo, hi)`` of ``x``, or become identical to
    another are dropped. Returns the converged points ``(k, n + 1)`` (``y[0]`` wrapped for a
    periodic problem); they may still repeat within ``DEDUP_TOL`` (see :func:`dedupe`).
    """
    n = problem.n
    tol = newton_tol(problem) if tol is None else tol
    period = problem.period
    Y = np.array(Y0, dtype=float)
    alive = np.ones(len(Y), dtype=bool)
    conv = np.zeros(len(Y), dtype=bool)
    lo, hi = box
    c, r = 0.5 * (lo + hi), (hi - lo)
    for _ in range(maxit):
        act = np.flatnonzero(alive & ~conv)
        if act.size == 0:
            break
        key = np.round(wrap_first(Y[act], period) / 1e-7)
        _, first = np.unique(key, axis=0, return_index=True)
        if first.size < act.size:
            keep = np.zeros(act.size, dtype=bool)
            keep[first] = True
            alive[act[~keep]] = False
            act = act[keep]
        inside = problem.in_range(Y[act])
        alive[act[~inside]] = False
        act = act[inside]
        if act.size == 0:
            break
        F, J, _ = problem.eval(Y[act])
        f0 = np.sum(F**2, axis=-1)
        dx = solve_batch(J[:, :, :n], F)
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
            ok = problem.in_range(Yt)  # a trial step outside the valid range is shortened
            if np.any(ok):
                f_new = np.sum(problem.eval(Yt[ok], jac=False) ** 2, axis=-1)
                ok[ok] = f_new <= (1.0 - 1e-4 * alpha[idx[ok]]) * f0[idx[ok]]
            Ynew[idx[ok]] = Yt[ok]
            pend[idx[ok]] = False
            alpha[idx[~ok]] *= 0.5
        small = nrm < tol * (1.0 + np.linalg.norm(Y[act, :n], axis=-1))
        # a step below tolerance is converged even where rounding stops the merit decreasing
        Ynew[pend & small] = Y[act[pend & small]]
        alive[act[pend & ~small]] = False
        Y[act] = Ynew
        if period is not None:
            Y[act, 0] = wrap_periodic(Y[act, 0], period)
        conv[act[small & finite]] = True
        out = np.any(np.abs(Y[act, :n] - c) > r, axis=-1)
        alive[act[out]] = False
    return wrap_first(Y[conv & alive], period)


def dedupe(X: np.ndarray, tol: float = DEDUP_TOL, *, period: float | None = None) -> np.ndarray:
    """Indices of the distinct rows of ``X (m, d)``: a row is dropped when it is within
    ``tol (1 + |row|)`` of a kept one (``X[:, 0]`` compared modulo ``period``)."""
    keep: list[int] = []
    for i in range(len(X)):
        d = X[keep] - X[i] if keep else np.zeros((0, X.shape[1]))
        if period is not None and keep:
            d[:, 0] = wrap_periodic(d[:, 0], period)
        if not keep or np.min(np.linalg.norm(d, axis=-1)) > tol * (1.0 + np.linalg.norm(X[i])):
            keep.append(i)
    return np.array(keep, dtype=int)


class Corrected(NamedTuple):
    """A corrector's solution: ``y (n + 1,)``, ``J = dF/dy`` and ``aux`` at its last iteration,
    and the number of iterations."""

    y: np.ndarray
    J: np.ndarray
    aux: Any
    iterations: int


def correct(problem: ContinuationProblem, y_pred: np.ndarray, row: np.ndarray, target: float, *,
            maxit: int = 10, tol: float | None = None) -> Corrected | None:
    """Newton on the bordered system ``[F(y); row . y - target] = 0`` from ``y_pred`` (``row``: the
    tangent for pseudo-arclength, ``e_lam`` to pin the parameter). None if it does not converge
    within ``maxit``, meets a singular matrix or a non-finite step, or a step longer than 10."""
    tol = newton_tol(problem) if tol is None else tol
    y = y_pred.copy()
    for it in range(1, maxit + 1):
        F, J, aux = problem.eval(y)
        r = np.append(F, row @ y - target)
        A = np.vstack([J, row])
        try:
            dy = np.linalg.solve(A, r)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(dy)):
            return None
        y = y - dy
        if np.linalg.norm(dy) < tol * (1.0 + np.linalg.norm(y)):
            return Corrected(y, J, aux, it)
        if np.linalg.norm(dy) > 10.0:
            return None
    return None


def tangent(J: np.ndarray, t_prev: np.ndarray | None) -> np.ndarray:
    """Unit null vector of ``J (n, n + 1)``, oriented along ``t_prev`` (from the SVD if None)."""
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


# =============================================================================================
# Pseudo-arclength continuation
# =============================================================================================
@dataclass
class _Raw:
    Y: list
    T: list
    A: list
    end: str = "max_steps"


def seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from ``p (d,)`` to the segments ``[a_i, b_i]`` ``(m, d)``, ``(m,)``."""
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    u = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(L2, 1e-300), 0.0, 1.0)
    return np.linalg.norm(a + u[:, None] * ab - p, axis=-1)


def _trace_one_way(problem, y0, t0, aux0, window, box, *, h_max: float, y_start, t_start) -> _Raw:
    lo, hi = window
    period = problem.period
    raw = _Raw([y0], [t0], [aux0])
    y, t, h = y0, t0, min(H0, h_max)
    travelled = 0.0
    cos_max = math.cos(MAX_TURN)
    (blo, bhi) = box
    bc, br = 0.5 * (blo + bhi), (bhi - blo)
    for _ in range(MAX_STEPS):
        y_pred = y + h * t
        res = correct(problem, y_pred, t, t @ y_pred)
        ok = res is not None
        if ok:
            y_new, J, aux, it = res
            t_new = tangent(J, t)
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
            res_b = correct(problem, y + u * (y_new - y), e, bound)
            if res_b is not None:
                raw.Y.append(res_b.y)
                raw.T.append(tangent(res_b.J, t))
                raw.A.append(res_b.aux)
            raw.end = "window"
            return raw
        if np.any(np.abs(y_new[:-1] - bc) > br):
            raw.end = "box"
            return raw
        step = np.linalg.norm(y_new - y)
        travelled += step
        if travelled > 3.0 * h_max and t_new @ t_start > 0.5:
            ys = y_start.copy()
            if period is not None:
                ys[0] += period * round((y_new[0] - ys[0]) / period)
            if seg_dist(ys, y[None], y_new[None])[0] < 0.25 * step + 1e-9:
                raw.Y.append(ys)
                raw.T.append(t_start)
                raw.A.append(raw.A[0] if len(raw.A) else aux)
                raw.end = "closed"
                return raw
        raw.Y.append(y_new)
        raw.T.append(t_new)
        raw.A.append(aux)
        y, t = y_new, t_new
        turn = math.acos(min(1.0, float(t_new @ raw.T[-2])))
        if it <= 3 and turn < 0.4 * MAX_TURN:
            h = min(h_max, 1.6 * h)
        elif it >= 6 or turn > 0.8 * MAX_TURN:
            h = max(H_MIN, 0.7 * h)
    return raw


def trace_branch(problem: ContinuationProblem, y0: np.ndarray, window: tuple[float, float],
                 box: tuple[np.ndarray, np.ndarray], *, h_max: float = H_MAX):
    """Pseudo-arclength continuation from the solution ``y0`` in both directions.

    Args:
      window: ``(lo, hi)`` of ``lam``; the branch ends exactly on its edges.
      box: ``(lo, hi)`` of ``x``; a step that leaves it ends the branch.
    Returns ``(Y (N, n + 1), T (N, n + 1), aux (N, ...), closed, ends)``: the points ordered by
    arclength (the first direction has ``dlam/ds > 0`` at ``y0``), their unit tangents, their
    ``aux``, whether the branch is a closed curve (its last point is its first, modulo the period),
    and why each end stopped (``'closed'``, ``'window'``, ``'box'``, ``'stalled'``, ``'max_steps'``).
    """
    _F, J, aux = problem.eval(y0)
    t0 = tangent(J, None)
    if t0[-1] < 0:
        t0 = -t0
    fwd = _trace_one_way(problem, y0, t0, aux, window, box, h_max=h_max, y_start=y0, t_start=t0)
    if fwd.end == "closed":
        return np.array(fwd.Y), np.array(fwd.T), np.array(fwd.A), True, ("closed", "closed")
    bwd = _trace_one_way(problem, y0, -t0, aux, window, box, h_max=h_max, y_start=y0, t_start=-t0)
    Y = np.array(bwd.Y[::-1] + fwd.Y[1:])
    T = np.array([-t for t in bwd.T[::-1]] + fwd.T[1:])
    A = np.array(bwd.A[::-1] + fwd.A[1:])
    return Y, T, A, False, (bwd.end, fwd.end)


# =============================================================================================
# Folds
# =============================================================================================
def locate_fold(problem: ContinuationProblem, ya: np.ndarray, ta: np.ndarray, yb: np.ndarray):
    """The fold between the branch points ``ya`` and ``yb`` by Brent's method on the tangent's
    ``lam`` component along the branch (pseudo-arclength ``sigma = ta . (y - ya)`` from ``ya``,
    ``ta`` its tangent); ``(y, t, aux)`` at the fold, or None if that component does not change
    sign there or a corrector fails."""
    sb = float(ta @ (yb - ya))
    cache = {}

    def point(sig):
        if sig not in cache:
            res = correct(problem, ya + sig * ta, ta, ta @ ya + sig, maxit=20)
            if res is None:
                raise NumericalError("corrector failed while locating a fold", where="locate_fold")
            cache[sig] = (res.y, tangent(res.J, ta), res.aux)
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


class FoldSolution(NamedTuple):
    """A solution of the extended system: ``y``, ``|F|``, ``det dF/dx``, and ``J``, ``aux`` there."""

    y: np.ndarray
    residual: float
    det: float
    J: np.ndarray
    aux: Any


def fold_newton(problem: ContinuationProblem, y0: np.ndarray, *, maxit: int = 40, h: float = 1e-5) -> FoldSolution:
    """Newton on the extended system ``F(y) = 0, det dF/dx (y) = 0`` (``n + 1`` equations) from
    ``y0``; ``d det / dy`` by central differences of step ``h``.

    Raises :class:`~rsip.errors.NumericalError` (``where='solve_fold'``) if the system is singular,
    Newton diverges, or the result is not a fold (``|F| > 1e-9 residual_scale`` or the smallest
    singular value of ``dF/dx`` above ``1e-8 |dF/dy|``).
    """
    n = problem.n
    y = np.array(y0, dtype=float)
    I = np.eye(n + 1)
    for _ in range(maxit):
        F, J, _ = problem.eval(y)
        d = np.linalg.det(J[:, :n])
        Yp = np.concatenate([y + h * I, y - h * I])
        _, Jp, _ = problem.eval(Yp)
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
    F, J, aux = problem.eval(y)
    sv = np.linalg.svd(J[:, :n], compute_uv=False)
    # singular relative to the whole Jacobian: for n = 1 the block's own largest singular value is
    # its smallest, and dF/dlam != 0 at a fold (transversality) keeps the scale away from zero
    if np.linalg.norm(F) > 1e-9 * problem.residual_scale or sv[-1] > 1e-8 * np.linalg.norm(J):
        raise NumericalError("extended-system Newton did not converge", where="solve_fold")
    return FoldSolution(y, float(np.linalg.norm(F)), float(np.linalg.det(J[:, :n])), J, aux)


@dataclass(frozen=True, eq=False)
class FoldPoint:
    """A fold of a traced branch.

    Attributes:
      segment: it lies between the traced points ``segment`` and ``segment + 1``.
      y_branch, t_branch, aux_branch: the point located along the branch (:func:`locate_fold`),
        its tangent and ``aux``.
      solution: the extended-system solution polished from it (:func:`fold_newton`).
    """

    segment: int
    y_branch: np.ndarray
    t_branch: np.ndarray
    aux_branch: Any
    solution: FoldSolution


def branch_folds(problem: ContinuationProblem, Y: np.ndarray, T: np.ndarray) -> list[FoldPoint]:
    """The folds of the traced branch ``(Y, T)`` (:func:`trace_branch`), in branch order: each
    sign change of ``T[:, -1]`` located (:func:`locate_fold`) and polished (:func:`fold_newton`).
    One whose polished solution moved by more than ``1e-6 (1 + |y|)`` (Newton went to another
    fold) or that cannot be located or polished is left out."""
    out = []
    sgn = np.sign(T[:, -1])
    for i in np.flatnonzero(sgn[:-1] * sgn[1:] < 0):
        loc = locate_fold(problem, Y[i], T[i], Y[i + 1])
        if loc is None:
            continue
        yf, tf, af = loc
        try:
            sol = fold_newton(problem, yf)
        except NumericalError:
            continue
        if np.linalg.norm(sol.y - yf) > 1e-6 * (1.0 + np.linalg.norm(yf)):
            continue
        out.append(FoldPoint(segment=int(i), y_branch=yf, t_branch=tf.copy(), aux_branch=af, solution=sol))
    return out


def insert_folds(Y: np.ndarray, T: np.ndarray, A: np.ndarray, folds: Sequence[FoldPoint]):
    """The branch with its folds' located points inserted as nodes: ``(Y, T, A, is_fold (N',))``."""
    if folds:
        at = [f.segment + 1 for f in folds]
        Y = np.insert(Y, at, np.array([f.y_branch for f in folds]), axis=0)
        T = np.insert(T, at, np.array([f.t_branch for f in folds]), axis=0)
        A = np.insert(A, at, np.array([f.aux_branch for f in folds]), axis=0)
    is_fold = np.zeros(len(Y), dtype=bool)
    is_fold[np.array([f.segment + 1 for f in folds], dtype=int) + np.arange(len(folds))] = True
    return Y, T, A, is_fold


# =============================================================================================
# The branch as a curve
# =============================================================================================
def hermite(Ya, Ta, Yb, Tb, u):
    """Cubic Hermite points between ``Ya`` and ``Yb`` ``(m, d)`` with unit tangents ``Ta, Tb``
    scaled by the chord length, at ``u (m,)`` in ``[0, 1]``."""
    ds = np.linalg.norm(Yb - Ya, axis=-1, keepdims=True)
    u = u[:, None]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    return h00 * Ya + h10 * ds * Ta + h01 * Yb + h11 * ds * Tb


def dense_curve(Y: np.ndarray, T: np.ndarray, per: int = 8) -> np.ndarray:
    """The branch's cubic Hermite curve sampled ``per`` times per segment, ``(k, d)`` (chords then
    deviate from the curve by ~1e-4 of a step, so a point on it is within a tight distance)."""
    if len(Y) < 2:
        return Y
    u = np.arange(per) / per
    Ya, Yb, Ta, Tb = (np.repeat(a, per, axis=0) for a in (Y[:-1], Y[1:], T[:-1], T[1:]))
    return np.concatenate([hermite(Ya, Ta, Yb, Tb, np.tile(u, len(Y) - 1)), Y[-1:]])


def covered(y: np.ndarray, dense: Sequence[np.ndarray], tol: float, *, period: float | None = None) -> bool:
    """Whether ``y`` lies within ``tol`` of one of the polylines ``dense`` (:func:`dense_curve`),
    ``y[0]`` modulo ``period``."""
    for Yb in dense:
        if len(Yb) < 2:
            continue
        if period is not None:
            # compare modulo the period: shift the point to each lap the branch visits
            for k in np.unique(np.round((Yb[:, 0] - y[0]) / period)):
                pk = y.copy()
                pk[0] += period * k
                if np.min(seg_dist(pk, Yb[:-1], Yb[1:])) < tol:
                    return True
        elif np.min(seg_dist(y, Yb[:-1], Yb[1:])) < tol:
            return True
    return False


@dataclass(frozen=True, eq=False)
class Trace:
    """One traced branch with its folds inserted as nodes (:func:`trace_all`).

    Attributes:
      Y, T, aux: points ``(N, n + 1)``, unit tangents, per-point ``aux``; is_fold ``(N,)``;
      closed, ends: as returned by :func:`trace_branch`; folds: the :class:`FoldPoint` list (their
      ``segment`` counts the points before the insertion).
    """

    Y: np.ndarray
    T: np.ndarray
    aux: np.ndarray
    is_fold: np.ndarray
    closed: bool
    ends: tuple[str, str]
    folds: tuple[FoldPoint, ...]


def trace_all(problem: ContinuationProblem, seeds: np.ndarray, window: tuple[float, float],
              box: tuple[np.ndarray, np.ndarray], *, h_max: float = H_MAX) -> tuple[list[Trace], int]:
    """Every branch through the solutions ``seeds (m, n + 1)``, each traced once
    (:func:`trace_branch`, then :func:`branch_folds`): a seed on a branch already traced is skipped.
    Returns ``(traces, seeds_traced)``."""
    traces: list[Trace] = []
    dense: list[np.ndarray] = []
    used = 0
    period = problem.period
    for y0 in seeds:
        if covered(y0, dense, tol=1e-3 * h_max + 1e-7, period=period):
            continue
        used += 1
        Y, T, A, closed, ends = trace_branch(problem, y0, window, box, h_max=h_max)
        probe = Y[[len(Y) // 4, len(Y) // 2, (3 * len(Y)) // 4]]
        if dense and all(covered(p, dense, tol=0.02 * h_max, period=period) for p in probe):
            continue  # the seed was on a traced branch after all (a strongly curved stretch)
        folds = branch_folds(problem, Y, T)
        Y, T, A, is_fold = insert_folds(Y, T, A, folds)
        traces.append(Trace(Y=Y, T=T, aux=A, is_fold=is_fold, closed=closed, ends=ends, folds=tuple(folds)))
        dense.append(dense_curve(Y, T))
    return traces, used


# =============================================================================================
# Natural-parameter continuation
# =============================================================================================
def follow(problem: ContinuationProblem, y0: np.ndarray, lams, *, accept: Callable[[np.ndarray], bool] | None = None,
           max_jump: float = math.inf, maxit: int = 30, tol: float | None = None, max_step: float | None = None):
    """Follow the solution ``y0 (n + 1,)`` through the parameter values ``lams (k,)`` in order.

    Each guess is the previous solution moved by the secant of the last two (the previous solution
    alone for the first two); Newton at fixed ``lam`` (:func:`newton_fixed` with ``maxit``, ``tol``,
    ``max_step``) corrects it. Stops before the first value where Newton fails, the solution jumps
    by more than ``max_jump`` in ``x``, or ``accept(y)`` is false (e.g. the branch lost stability).
    Returns ``(lams_done (j,), Y (j, n + 1), stopped)``.
    """
    n = problem.n
    y = np.array(y0, dtype=float)
    done: list[float] = []
    Ys: list[np.ndarray] = []
    for lam in np.asarray(lams, dtype=float):
        guess = y.copy()
        guess[-1] = lam
        if len(Ys) >= 2:  # secant predictor
            slope = (Ys[-1][:n] - Ys[-2][:n]) / (done[-1] - done[-2])
            guess[:n] = y[:n] + slope * (lam - done[-1])
        Y, conv, _ = newton_fixed(problem, guess[None], maxit=maxit, tol=tol, max_step=max_step)
        y_new = Y[0]
        if (not conv[0] or np.linalg.norm(y_new[:n] - y[:n]) > max_jump
                or (accept is not None and not accept(y_new))):
            return np.array(done), np.array(Ys).reshape(-1, n + 1), True
        y = y_new
        done.append(float(lam))
        Ys.append(y.copy())
    return np.array(done), np.array(Ys).reshape(-1, n + 1), False
