"""Numerical properties of the models: conditioning of ``M`` (Fig. 3a) and cost (Fig. 3b),
paper Section III-D.

Conditioning. The paper reports ``chi_max ~ 1e14`` for CP near the origin and ``~ 1e5`` for SP
and blames CP's formula. Two different things are mixed there:

* **Intrinsic** (the mass model, any formula): with all the mass at the tip (``rho = 0``) the map
  ``q -> (tip x, tip y, tip angle)`` from three coordinates to three tip quantities loses rank on a
  curve through the straight rod, so ``M`` itself is singular there: at ``q = 0`` its null vector
  is ``[1, -4, 6] / sqrt(53)`` (:func:`mass_null_vector`) and near the origin ``det M = 0`` along
  ``theta_1 ~ -2.5 theta_0``. Every exact route (CP quadrature, SP, closed form away from
  ``theta_1 = 0``) gives ``cond(M)`` up to ``1 / eps`` on that curve; on a grid the maximum just
  measures how close a node falls to it. A distributed rod (``rho > 0``) makes ``M`` positive
  definite and bounds ``cond(M)``.
* **Formula** (CP closed form only): the Fresnel/recurrence route divides by ``theta_1`` (up to
  ``theta_1^-4`` for ``M``); near ``theta_1 = 0`` it loses digits (relative error of ``M`` ~1e-9 at
  ``|theta_1| = 1e-3``, ~1e-4 at ``3e-5``) and under the published codes' clamp
  ``|theta_1| < 1e-5 -> +1e-5`` it evaluates the wrong configuration: ``M`` off by 1-30 % on the
  line ``theta_1 = 0`` (:attr:`ConditionGrid.route_error`, against the quadrature route of the same
  mass model). That line shows in the map as a band where ``cond(M)`` is wrong: by factors of a
  few for ``|theta_0| <= 2``, and by two decades at ``theta_0 = 10`` with a distributed rod
  (2.7e7 where the true value is below 2.2e5). It is present with a rod too, where the true
  ``cond(M)`` is moderate. SP (product of exponentials) and CP quadrature agree to ~1e-15.

Measured (``fig3a_study``, paper parameters, 101 x 101 grid of ``[-1, 1]^2``): tip mass, all three
routes ``cond(M) ~ 1e16-1e17`` on the singular curve (the origin is a node); ``rho = 0.1 kg/m``,
all three ``2.1e5`` at most (at the origin, set by the small section inertia ``D^2 / 12``).

Cost. :func:`evaluation_cost` times ``M``, ``G`` and ``C`` one configuration per call (a control
loop's use) for any list of models in one run, interleaved so that drift hits all alike.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rsip._check import check_model, check_payload
from rsip.analysis.stability import new_figure
from rsip.io import atomic_write_csv, load_npz, save_npz

__all__ = [
    "ConditionGrid",
    "CostTable",
    "condition_grid",
    "evaluation_cost",
    "fig3a_study",
    "mass_null_vector",
]


def mass_null_vector(model, q, *, dm: float | None = None) -> tuple[float, np.ndarray]:
    """``(sigma_min / sigma_max, v)`` of ``M(q)``: the relative smallest singular value and its unit
    right singular vector (sign: largest entry positive); ``dm`` [kg]: the payload (``None``, the
    default: ``model.params.dm``). At ``q = 0`` with the tip-mass model
    ``v = [1, -4, 6] / sqrt(53)`` and the ratio is at rounding level (``M`` is singular)."""
    check_model(model)
    dm = check_payload(model, dm)
    M = np.asarray(model.mass_matrix(np.asarray(q, dtype=float), dm=dm))
    _, s, vt = np.linalg.svd(M)
    v = vt[-1]
    v = v * np.sign(v[np.argmax(np.abs(v))])
    return float(s[-1] / s[0]), v


@dataclass(frozen=True, eq=False)
class ConditionGrid:
    """``cond(M)`` over a grid of CP curvature coordinates ``(theta_0, theta_1)`` (``theta_r`` fixed;
    ``M`` does not depend on it).

    Attributes:
      theta0 ``(a,)``, theta1 ``(b,)`` [rad]; labels: model labels ``(k,)``;
      cond: 2-norm condition numbers ``(k, a, b)`` (``inf`` where ``M`` is numerically singular,
        NaN where a route gave non-finite entries);
      route_error: ``{label: (a, b)}`` relative difference ``|M - M_ref| / |M_ref|`` of each model
        against its reference (e.g. CP closed form against CP quadrature, same mass model);
      meta: parameters, coordinate maps, timing.
    """

    theta0: np.ndarray
    theta1: np.ndarray
    labels: tuple[str, ...]
    cond: np.ndarray
    route_error: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def maxima(self) -> dict[str, dict[str, float]]:
        """Per label: the largest finite condition number and where, and the counts of
        singular (``inf``) and non-finite (NaN) nodes."""
        out = {}
        for i, lab in enumerate(self.labels):
            c = self.cond[i]
            fin = np.isfinite(c)
            if fin.any():
                j = np.nanargmax(np.where(fin, c, -np.inf))
                a, b = np.unravel_index(j, c.shape)
                out[lab] = {"max": float(c[a, b]), "theta0": float(self.theta0[a]), "theta1": float(self.theta1[b]),
                                "log10_max": float(np.log10(c[a, b])), "singular": int(np.sum(np.isinf(c))),
                                "nonfinite": int(np.sum(np.isnan(c)))}
            else:
                out[lab] = {"max": math.nan, "theta0": math.nan, "theta1": math.nan, "log10_max": math.nan,
                                "singular": int(np.sum(np.isinf(c))), "nonfinite": int(np.sum(np.isnan(c)))}
        return out

    def save(self, path) -> None:
        arrays = {"theta0": self.theta0, "theta1": self.theta1, "cond": self.cond,
                  "labels": np.array(self.labels, dtype="U64")}
        for k, v in self.route_error.items():
            arrays[f"route_error__{k}"] = v
        save_npz(path, arrays, self.meta)

    @classmethod
    def load(cls, path) -> ConditionGrid:
        a, meta = load_npz(path)
        err = {k[len("route_error__"):]: v for k, v in a.items() if k.startswith("route_error__")}
        return cls(theta0=a["theta0"], theta1=a["theta1"], labels=tuple(str(x) for x in a["labels"]),
                   cond=a["cond"], route_error=err, meta=meta)

    def to_csv(self, path) -> None:
        """Long format: one row per node, one column per label (``log10 cond``)."""
        T0, T1 = np.meshgrid(self.theta0, self.theta1, indexing="ij")
        cols = [np.log10(self.cond[i]).reshape(-1) for i in range(len(self.labels))]
        atomic_write_csv(path, ["theta0", "theta1", *[f"log10_cond[{lab}]" for lab in self.labels]],
                 zip(T0.reshape(-1), T1.reshape(-1), *cols))

    def plot(self, *, fig=None):
        """One panel per label: ``log10 cond(M)`` over ``(theta_0, theta_1)``."""
        k = len(self.labels)
        ncol = min(k, 3)
        nrow = math.ceil(k / ncol)
        if fig is None:
            fig = new_figure((4.0 * ncol, 3.4 * nrow))
        axes = np.atleast_1d(fig.subplots(nrow, ncol)).reshape(-1)
        with np.errstate(divide="ignore"):
            L = np.log10(self.cond)
        L = np.where(np.isinf(L), 17.0, L)
        for i, lab in enumerate(self.labels):
            ax = axes[i]
            im = ax.pcolormesh(self.theta0, self.theta1, L[i].T, shading="auto", vmin=0, vmax=17, cmap="viridis")
            ax.set(xlabel="$\\theta_0$ [rad]", ylabel="$\\theta_1$ [rad]", title=lab)
            fig.colorbar(im, ax=ax, label="log$_{10}$ cond(M)")
        for ax in axes[k:]:
            ax.set_visible(False)
        return fig


def _default_coordinates(theta):
    return theta


def condition_grid(models: Mapping[str, Any], *, theta0, theta1, theta_r: float = 0.0,
                   dm: float | None = None, coordinates: Mapping[str, Callable] | None = None,
                   references: Mapping[str, str] | None = None) -> ConditionGrid:
    """``cond(M)`` of each model over the grid ``theta0 x theta1`` (CP coordinates).

    Args:
      models: ``{label: model}``.
      theta0, theta1: 1-D grids [rad].
      dm: payload [kg]; ``None`` (default): each model's own ``params.dm``.
      coordinates: ``{label: f}`` with ``f(theta_cp (..., nq)) -> q_model``; default identity. SP
        needs ``rsip.models.sp.sp_from_cp`` (``theta_i = L^(i+1) q_i``; identity for ``L = 1``).
      references: ``{label: reference_label}``: also compute the relative difference of the two
        ``M`` (in the reference's coordinates; only for models with the same coordinates).
    """
    if not models:
        raise ValueError("models must be a non-empty {label: model} mapping")
    for m in models.values():
        check_model(m)
    t0 = np.asarray(theta0, dtype=float).reshape(-1)
    t1 = np.asarray(theta1, dtype=float).reshape(-1)
    if t0.size < 1 or t1.size < 1 or not (np.all(np.isfinite(t0)) and np.all(np.isfinite(t1))):
        raise ValueError("theta0 and theta1 must be non-empty finite 1-D grids")
    coordinates = dict(coordinates or {})
    T0, T1 = np.meshgrid(t0, t1, indexing="ij")
    labels = tuple(models)
    cond = np.empty((len(labels), t0.size, t1.size))
    Ms = {}
    tic = time.perf_counter()
    for i, lab in enumerate(labels):
        m = models[lab]
        nq = m.nq
        if nq != 3:
            raise ValueError(f"condition_grid needs affine curvature (nq = 3), {lab!r} has nq = {nq}")
        theta = np.stack([np.full_like(T0, theta_r), T0, T1], axis=-1)
        q = coordinates.get(lab, _default_coordinates)(theta)
        with np.errstate(all="ignore"):
            M = np.asarray(m.mass_matrix(q, dm=check_payload(m, dm)))
        Ms[lab] = M
        finite = np.all(np.isfinite(M), axis=(-1, -2))
        Msafe = np.where(finite[..., None, None], M, 0.0)
        sv = np.linalg.svd(Msafe, compute_uv=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = sv[..., 0] / sv[..., -1]
        c = np.where(sv[..., -1] <= 0.0, np.inf, c)
        cond[i] = np.where(finite, c, np.nan)
    err = {}
    for lab, ref in (references or {}).items():
        if lab not in Ms or ref not in Ms:
            raise ValueError(f"references: unknown label in {lab!r} -> {ref!r}")
        with np.errstate(all="ignore"):
            d = np.linalg.norm(Ms[lab] - Ms[ref], axis=(-1, -2)) / np.linalg.norm(Ms[ref], axis=(-1, -2))
        err[lab] = np.where(np.isfinite(d), d, np.inf)
    meta = {"theta_r": theta_r, "dm": dm, "wall_s": time.perf_counter() - tic,
                "models": {lab: repr(models[lab]) for lab in labels}, "references": dict(references or {})}
    return ConditionGrid(theta0=t0, theta1=t1, labels=labels, cond=cond, route_error=err, meta=meta)


def fig3a_study(params=None, *, rho: float = 0.1, n: int = 201, span: float = 1.0,
                include_sp: bool = True) -> ConditionGrid:
    """Fig. 3(a): ``cond(M)`` for CP closed form, CP default (quadrature) and SP, each with the
    tip-mass model (``rho = 0``) and with a distributed rod of line density ``rho`` [kg/m], on an
    ``n x n`` grid of ``[-span, span]^2`` (``n`` odd puts a node on ``theta_1 = 0``, where the closed
    form is clamped). SP is skipped if :mod:`rsip.models.sp` is not importable.
    ``route_error`` holds the closed form and SP against CP quadrature of the same mass model."""
    from rsip.models.cp import CurvatureModel
    from rsip.params import PAPER

    params = PAPER if params is None else params
    if not (isinstance(rho, (int, float)) and math.isfinite(rho) and rho > 0):
        raise ValueError(f"rho must be > 0 (the distributed-mass case), got {rho!r}")
    if isinstance(n, bool) or not isinstance(n, int) or not 3 <= n <= 2001:
        raise ValueError(f"n must be an integer in [3, 2001], got {n!r}")
    if not (isinstance(span, (int, float)) and 0 < span <= 50):
        raise ValueError(f"span must be in (0, 50] rad, got {span!r}")
    models: dict[str, Any] = {}
    coords: dict[str, Callable] = {}
    refs: dict[str, str] = {}
    sp = None
    if include_sp:
        try:
            from rsip.models import sp
        except ImportError:
            sp = None
    for tag, r in (("tip", 0.0), (f"rho={rho:g}", float(rho))):
        p = params.replace(rho=r)
        models[f"CP closed form, {tag}"] = CurvatureModel(p, route="closed_form")
        models[f"CP quadrature, {tag}"] = CurvatureModel(p)
        refs[f"CP closed form, {tag}"] = f"CP quadrature, {tag}"
        if sp is not None:
            lab = f"SP, {tag}"
            models[lab] = sp.StrainModel(p)
            coords[lab] = (lambda th, L=p.L: sp.sp_from_cp(th, L))
            if p.L == 1.0:
                refs[lab] = f"CP quadrature, {tag}"
    g = np.linspace(-span, span, n)
    out = condition_grid(models, theta0=g, theta1=g, coordinates=coords, references=refs)
    return ConditionGrid(theta0=out.theta0, theta1=out.theta1, labels=out.labels, cond=out.cond,
                         route_error=out.route_error, meta=dict(out.meta, rho=rho, span=span, n=n))


@dataclass(frozen=True, eq=False)
class CostTable:
    """Time per evaluation (Fig. 3b).

    Attributes:
      labels ``(k,)``; terms: ``('M', 'G', 'C')``; seconds: median time per single-configuration
      call ``(k, 3)`` [s]; spread: (max - min) / median over the repeats ``(k, 3)``;
      ratio: ``seconds / seconds[0]`` (relative to the first model) ``(k, 3)``; meta.
    """

    labels: tuple[str, ...]
    terms: tuple[str, ...]
    seconds: np.ndarray
    spread: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def ratio(self) -> np.ndarray:
        return self.seconds / self.seconds[:1]

    def increase_percent(self) -> np.ndarray:
        """``100 (t / t_first - 1)``, the paper's "increase of 86.49 % / 138.25 %" form."""
        return 100.0 * (self.ratio - 1.0)

    def save(self, path) -> None:
        save_npz(path, {"labels": np.array(self.labels, dtype="U64"), "terms": np.array(self.terms, dtype="U32"),
                        "seconds": self.seconds, "spread": self.spread}, self.meta)

    @classmethod
    def load(cls, path) -> CostTable:
        a, meta = load_npz(path)
        return cls(labels=tuple(str(x) for x in a["labels"]), terms=tuple(str(x) for x in a["terms"]),
                   seconds=a["seconds"], spread=a["spread"], meta=meta)

    def to_csv(self, path) -> None:
        rows = []
        for i, lab in enumerate(self.labels):
            for j, t in enumerate(self.terms):
                rows.append([lab, t, self.seconds[i, j] * 1e6, self.ratio[i, j], self.spread[i, j]])
        atomic_write_csv(path, ["model", "term", "us_per_eval", "ratio_to_first", "spread"], rows)

    def plot(self, *, fig=None):
        if fig is None:
            fig = new_figure((6.0, 3.6))
        ax = fig.subplots()
        k = len(self.labels)
        w = 0.8 / k
        x = np.arange(len(self.terms))
        for i, lab in enumerate(self.labels):
            ax.bar(x + (i - (k - 1) / 2) * w, self.seconds[i] * 1e6, w, label=lab)
        ax.set_xticks(x, self.terms)
        ax.set(ylabel="time per evaluation [$\\mu$s]", title="cost of the dynamics terms")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        return fig


FORWARD_BACKENDS = ("numpy", "compiled")
"""The ``backend=`` values of ``forward_dynamics`` that :func:`evaluation_cost` can time."""


def evaluation_cost(models: Mapping[str, Any], *, n_configs: int = 200, repeat: int = 5,
                    rng: np.random.Generator | None = None, scale: float = 3.0,
                    coordinates: Mapping[str, Callable] | None = None,
                    backends: tuple[str, ...] | Mapping[str, tuple[str, ...]] = ()) -> CostTable:
    """Time per evaluation of ``M(q)``, ``G(q)`` and ``C(q, qd)`` for each model, one configuration
    per call, on the same ``n_configs`` random states (CP coordinates uniform in
    ``[-scale, scale]``, mapped by ``coordinates`` as in :func:`condition_grid`), ``repeat`` rounds
    with the models interleaved; the median round is reported. A measurement, not a test.

    ``backends``: also time ``forward_dynamics(q, qd, 0, backend=b)`` for each ``b`` in
    :data:`FORWARD_BACKENDS` given (term ``"qdd (b)"``): ``M``, ``G``, ``C`` are the numpy terms,
    while a simulation runs the compiled kernel where the model has one. A tuple applies to every
    model, a mapping ``{label: backends}`` to those labels only (e.g. not to the CP closed form,
    whose ``forward_dynamics`` integrates the regularized quadrature route). A model without that
    backend, or not asked for it, gets NaN there, with the reason in ``meta["unavailable"]``."""
    if not models:
        raise ValueError("models must be a non-empty {label: model} mapping")
    for m in models.values():
        check_model(m)
        if not callable(getattr(m, "coriolis_matrix", None)):
            raise ValueError(f"{type(m).__name__} lacks coriolis_matrix")  # noqa: TRY004 (the project raises ValueError for bad input)
    for name, v, lo in (("n_configs", n_configs, 1), ("repeat", repeat, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    per_model = ({lab: tuple(backends.get(lab, ())) for lab in models} if isinstance(backends, Mapping)
                 else {lab: tuple(backends) for lab in models})
    if isinstance(backends, Mapping) and set(backends) - set(models):
        raise ValueError(f"backends: unknown model label(s) {sorted(set(backends) - set(models))}; "
                         f"valid: {list(models)}")
    for lab, bs in per_model.items():
        if any(b not in FORWARD_BACKENDS for b in bs) or len(set(bs)) != len(bs):
            raise ValueError(f"backends[{lab!r}] must be distinct names from {FORWARD_BACKENDS}, got {bs!r}")
    timed = tuple(b for b in FORWARD_BACKENDS if any(b in bs for bs in per_model.values()))
    rng = np.random.default_rng(0) if rng is None else rng
    nq = next(iter(models.values())).nq
    th = rng.uniform(-scale, scale, (n_configs, nq))
    thd = rng.uniform(-scale, scale, (n_configs, nq))
    coordinates = dict(coordinates or {})
    labels = tuple(models)
    states = {}
    for lab in labels:
        f = coordinates.get(lab, _default_coordinates)
        states[lab] = (np.ascontiguousarray(f(th)), np.ascontiguousarray(f(thd)))
    terms = ("M", "G", "C") + tuple(f"qdd ({b})" for b in timed)
    unavailable: dict[str, str] = {}
    for lab in labels:
        for b in timed:
            if b not in per_model[lab]:
                unavailable[f"{lab} / {b}"] = "not timed (not asked for)"
                continue
            try:  # also compiles (or loads) the kernel outside the timed loops
                models[lab].forward_dynamics(states[lab][0][0], states[lab][1][0], 0.0, backend=b)
            except ValueError as exc:  # the model has no such backend (e.g. the closed-form route)
                unavailable[f"{lab} / {b}"] = str(exc)
    times = np.zeros((repeat, len(labels), len(terms)))
    for r in range(repeat):
        for i, lab in enumerate(labels):
            m = models[lab]
            Q, Qd = states[lab]
            m.mass_matrix(Q[0])  # warm caches
            t = time.perf_counter()
            for j in range(n_configs):
                m.mass_matrix(Q[j])
            times[r, i, 0] = (time.perf_counter() - t) / n_configs
            t = time.perf_counter()
            for j in range(n_configs):
                m.gravity(Q[j])
            times[r, i, 1] = (time.perf_counter() - t) / n_configs
            t = time.perf_counter()
            for j in range(n_configs):
                m.coriolis_matrix(Q[j], Qd[j])
            times[r, i, 2] = (time.perf_counter() - t) / n_configs
            for k, b in enumerate(timed, start=3):
                if f"{lab} / {b}" in unavailable:
                    times[r, i, k] = np.nan
                    continue
                t = time.perf_counter()
                for j in range(n_configs):
                    m.forward_dynamics(Q[j], Qd[j], 0.0, backend=b)
                times[r, i, k] = (time.perf_counter() - t) / n_configs
    med = np.median(times, axis=0)
    spread = (times.max(axis=0) - times.min(axis=0)) / med
    meta = {"n_configs": n_configs, "repeat": repeat, "models": {lab: repr(models[lab]) for lab in labels},
                "note": "single-configuration calls, median of interleaved rounds", "unavailable": unavailable}
    return CostTable(labels=labels, terms=terms, seconds=med, spread=spread, meta=meta)
