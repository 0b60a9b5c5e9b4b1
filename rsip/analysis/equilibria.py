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

Where it lives: the generic continuation (Newton correctors, pseudo-arclength tracing, fold
location) in :mod:`rsip.analysis.continuation`; the two problems, their Jacobian (the Hessian of
eq. 32) and the seed search in :mod:`rsip.analysis.problems`; the result objects in
:mod:`rsip.analysis.results`; this module holds the public functions.
"""

from __future__ import annotations

import math
import time
import weakref
from typing import Any

import numpy as np

from rsip._check import check_angle, check_int, check_model, check_real
from rsip.analysis import continuation
from rsip.analysis.continuation import H_MAX, fold_newton
from rsip.analysis.problems import (
    MAX_LOAD,
    EquilibriumProblem,
    check_load,
    grid_starts,
    load_ratio,
    make_problem,
    multistart,
    slice_solutions,
)
from rsip.analysis.results import (
    Branch,
    CriticalAngleMap,
    Equilibrium,
    EquilibriumMap,
    EquilibriumTable,
    Fold,
    _branch_rows,
    branch_from_trace,
    fold_record,
)
from rsip.analysis.stability import kinds_of
from rsip.errors import NoFoldError, NumericalError

__all__ = [
    "MAX_LOAD",
    "Branch",
    "CriticalAngleMap",
    "Equilibrium",
    "EquilibriumMap",
    "EquilibriumTable",
    "Fold",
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

TWO_PI = 2.0 * math.pi


def _trace_all(prob: EquilibriumProblem, seeds: np.ndarray, window, box, *, h_max: float):
    """Every branch through ``seeds`` with its folds: ``(branches, folds, seeds_traced)``."""
    traces, used = continuation.trace_all(prob, seeds, window, box, h_max=h_max)
    branches: list[Branch] = []
    folds: list[Fold] = []
    for tr in traces:
        br, fl = branch_from_trace(prob, tr, len(branches))
        branches.append(br)
        folds.extend(fl)
    return branches, folds, used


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


def trace_zero_dynamics(model, *, dm: float | None = None, n_slices: int = 8, n_seed: int = 8,
                        h_max: float = H_MAX, cache: bool = True) -> EquilibriumMap:
    """All branches of zero-dynamics equilibria (eq. 46 at rest) for ``theta_rd`` in ``[-pi, pi]``.

    Args:
      model: any model with the dynamics contract (``theta_r`` first).
      dm: payload at the tip [kg]; ``None`` (default): ``model.params.dm``; a number replaces it.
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
    prob = make_problem(model, "zero_dynamics", dm)
    check_int("n_slices", n_slices, 1, 256)
    check_int("n_seed", n_seed, 2, 400)
    h_max = check_real("h_max", h_max)
    if not 1e-4 <= h_max <= 2.0:
        raise ValueError(f"h_max = {h_max} is out of range; valid range [1e-4, 2]")
    thetas = -math.pi + TWO_PI * (np.arange(n_slices) + 0.5) / n_slices
    seeds = slice_solutions(prob, thetas, n_seed, parallelogram=True)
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


def trace_torque_equilibria(model, *, tau_range: tuple[float, float] = (-5.0, 5.0), dm: float | None = None,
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
    prob = make_problem(model, "torque", dm)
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


def _laps(prob: EquilibriumProblem, lo, hi) -> int:
    _, g1 = prob.bounds()
    return math.ceil((max(abs(lo), abs(hi)) + g1) / (prob.k_r * TWO_PI)) + 1


def _meta(model, prob: EquilibriumProblem, **kw) -> dict:
    p = model.params
    return dict(model=getattr(model, "name", type(model).__name__), model_class=type(model).__name__,
                params=p.to_dict() if hasattr(p, "to_dict") else str(p), evaluations=prob.evaluations, **kw)


def _zd_map(model, dm) -> EquilibriumMap:
    return trace_zero_dynamics(model, dm=dm)


def _torque_map(model, dm, window) -> EquilibriumMap:
    return trace_torque_equilibria(model, tau_range=window, dm=dm)


def zero_dynamics_equilibria(model, theta_rd, *, dm: float | None = None) -> list[Equilibrium]:
    """All zero-dynamics equilibria (eq. 46 at rest) at ``theta_rd`` [rad] in ``[-pi, pi]``.

    Each :class:`Equilibrium` has ``q = [theta_rd, q_sip]``, the eigenvalues of the passive block of
    eq. (32), ``stable`` and ``kind``. The branches are traced once per ``(model, dm)`` and cached.
    ``dm`` [kg]: the payload (``None``, the default: ``model.params.dm``). :func:`rsip.equilibria`
    gives the same equilibria with tips and backbones, in the result type every plant shares.
    """
    check_model(model)
    th = float(check_angle("theta_rd", check_real("theta_rd", theta_rd)))
    return _zd_map(model, dm).equilibria(th)


def zero_dynamics_sweep(model, *, dm: float | None = None, n_angles: int = 721) -> EquilibriumTable:
    """The full zero-dynamics map: all equilibria at ``n_angles`` angles evenly in ``[-pi, pi]``
    (tracing, fold location and sampling all included in ``meta['wall_s']``; not cached)."""
    t0 = time.perf_counter()
    check_int("n_angles", n_angles, 2, 100000)
    emap = trace_zero_dynamics(model, dm=dm, cache=False)
    table = emap.sample(np.linspace(-math.pi, math.pi, n_angles))
    meta = dict(emap.meta, wall_s=time.perf_counter() - t0, trace_s=emap.meta["wall_s"],
                sample_s=table.meta["wall_s"], fallbacks=table.meta["fallbacks"],
                folds=[f.value for f in emap.folds], n_angles=n_angles)
    return EquilibriumTable(**{**table.__dict__, "meta": meta})


def critical_angle(model, *, dm: float | None = None) -> float:
    """``theta_rd*(dm) > 0`` [rad]: the smallest positive zero-dynamics fold angle (blue-sky
    catastrophe; Section IV), located by Newton on ``F = 0, det dF/dq_sip = 0`` to ~1e-12 rad.

    The paper states ``theta_rd*(0) = pi/2``; at its parameters this gives 1.5838501152368 rad
    (``pi/2 + 0.01305``; CP and SP agree to 1e-12), and 2.0247953504 rad for ``dm = 0.3`` kg.
    ``dm`` [kg]: the payload (``None``, the default: ``model.params.dm``). Raises
    :class:`~rsip.errors.NoFoldError` (a :class:`~rsip.errors.NumericalError`) if the branches have
    no positive fold (no snap), ``ValueError`` for a payload outside the validated load range (see
    :func:`trace_zero_dynamics`). :func:`rsip.blue_sky_angle` is the same angle for every plant.
    """
    check_model(model)
    emap = _zd_map(model, dm)
    pos = [f.value for f in emap.folds if f.value > 0.0]
    if not pos:
        raise NoFoldError(f"no positive saddle-node angle for dm = {emap.dm} kg (no snap: the rod "
                          "does not buckle under this load)", where="critical_angle", dm=emap.dm)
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
    prob = make_problem(model, "zero_dynamics", dm)
    out = []
    for y0, f0 in prev:
        if y0 is None:
            return None
        y0 = prob.from_raw(y0)  # (q_sip, theta_rd) -> the problem's unknowns
        try:
            sol = fold_newton(prob, y0)
        except NumericalError:
            return None
        if np.sign(sol.y[-1]) != np.sign(y0[-1]) or np.linalg.norm(sol.y - y0) > 1.0:
            return None
        f = fold_record(prob, sol, value_continuation=np.nan, branch=-1, index_before=f0.index_before,
                        index_after=f0.index_after)
        out.append((prob.to_raw(sol.y), f))
    return tuple(out)


def solve_fold(model, q_guess, *, problem: str = "zero_dynamics", dm: float | None = None,
               value_guess: float | None = None) -> Fold:
    """Direct solve of the extended system ``F = 0, det dF/dx = 0`` by Newton from a guess.

    Args:
      q_guess: configuration ``(nq,)``; for the zero dynamics ``q_guess[0]`` is the guessed angle.
      value_guess: the parameter guess for the torque problem (default: the holding torque).
    Returns the :class:`Fold` (``value`` is ``theta_rd*`` or the fold torque); ``value_continuation``
    is NaN and ``branch`` is -1.
    """
    prob = make_problem(model, problem, dm)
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
    return fold_record(prob, fold_newton(prob, y0), value_continuation=np.nan, branch=-1, index_before=-1,
                       index_after=-1)


def torque_equilibria(model, tau_bar, *, dm: float | None = None) -> list[Equilibrium]:
    """All equilibria of eq. (31) at the constant torque ``tau_bar`` [N m], ``theta_r`` in ``(-pi, pi]``.

    Read off the torque branches (traced once per model and payload over a window holding every
    equilibrium, cached) and refined by Newton. Stability from the full Hessian of eq. (32).
    """
    check_model(model)
    tau_bar = check_real("tau_bar", tau_bar)
    prob = make_problem(model, "torque", dm)
    _, g1 = prob.bounds()
    if prob.periodic:
        # with k_r = 0, |tau| = |G_1| <= g1 at any equilibrium: one window holds them all
        if abs(tau_bar) > g1:
            return []
        window = (-round(g1 + 1.0, 3), round(g1 + 1.0, 3))
    else:
        window = (min(-5.0, tau_bar - 1.0), max(5.0, tau_bar + 1.0))
    return _torque_map(model, prob.dm, window).equilibria(tau_bar)


def multistart_equilibria(model, value, *, problem: str = "zero_dynamics", dm: float | None = None,
                          n_per_axis: int = 41, theta_r_points: int = 24) -> list[Equilibrium]:
    """Oracle: equilibria at one parameter value by damped Newton from a dense grid covering the
    box that holds every equilibrium (``q_sip`` in ``|K_22^-1| g_max``; ``theta_r`` in ``[-pi, pi)``
    on ``theta_r_points`` values for the torque problem). Independent of the continuation; slow."""
    prob = make_problem(model, problem, dm)
    value = check_real("value", value)
    if problem == "zero_dynamics":
        check_angle("theta_rd", value)
    check_int("n_per_axis", n_per_axis, 2, 2000)
    X = grid_starts(prob, n_per_axis, parallelogram=False)
    if problem == "torque":
        if not prob.periodic:
            raise ValueError("multistart for the torque problem needs k_r = 0 (theta_r periodic)")
        th = -math.pi + TWO_PI * np.arange(theta_r_points) / theta_r_points
        X = np.concatenate([np.repeat(th, len(X))[:, None], np.tile(X, (len(th), 1))], axis=-1)
    Y0 = prob.from_raw(np.concatenate([X, np.full((len(X), 1), value)], axis=-1))
    Yc = multistart(prob, Y0, box=prob.x_box((value, value)))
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
