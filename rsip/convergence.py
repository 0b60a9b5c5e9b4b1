"""The model hierarchy against the exact rod: CP(n), SP(n) and the MuJoCo chain(N) converging to the
elastica, and which one is the cheapest accurate enough.

:func:`convergence_study` measures, for the paper's robot (:data:`rsip.params.PAPER` unless given):

* **blue-sky angle** ``theta_rd*(dm)`` (the fold of the zero dynamics, Section IV) for each payload
  in ``dms``: CP(n) by its own fold search (:func:`rsip.analysis.critical_angle`) at every payload;
  SP(n) by its own search at the first payload and, at the next ones, by its own fold of the
  previous payload continued in ``dm`` (Newton on SP's extended system,
  :func:`rsip.analysis.solve_fold`; the row's ``wall_s`` is the whole route's, the search plus the
  continuation steps; a fold that does not continue to the check's angle is searched for again);
  a Newton solve of SP's extended system started from CP's fold mapped by eq. (42),
  ``q_i = theta_i / L^(i+1)``, checks CP(n) = SP(n) (the row's ``note``: how SP's angle was found,
  the angle and fold differences, and that polish's time, which is not SP's cost); the chain by
  :meth:`rsip.mujoco.Chain.blue_sky_angle`; each against the exact elastica
  (:func:`rsip.elastica.blue_sky_angle`) of the same rod (the chain's against the elastica with the
  chain's light rod ``Chain.rho``, the affine models' against the paper's massless rod);
* **statics**: the tip of every equilibrium with the base held at ``theta_rd`` (each of
  ``static_angles``) and the robot's own payload ``params.dm`` (the ``dm`` column) against the
  elastica's, the largest distance [m] (NaN where the number of equilibria differs, counted in
  ``n_eq`` / ``n_ref``);
* **dynamics**: the Fig. 5 step (scenario ``fig5_step``, collocated PFL; the chain with its exact
  PFL and the same gains) over ``t_step`` s and an open-loop fall (the base released at rest from
  the held ``theta_rd = 0`` equilibrium on the ``theta_0 < 0`` branch) over ``t_fall`` s: the tip
  trajectory against a reference, the largest tip distance before the reference's snap (less
  ``SNAP_GUARD`` s) and, separately, the snap time (first zero crossing of ``theta_0``,
  :func:`rsip.planning.detect_snaps`) and its error. The reference is the finest chain (the CP(n)
  carry the massless rod, and the monomial CP(n >= 5) cannot be simulated; CP(n >= 3) runs in the
  Legendre basis, :data:`DYNAMICS_BASIS_FROM`): its own convergence in N is measured from the
  successive differences of the chains at one timestep (observed order, Richardson estimate of
  its error), and its timestep error, first order for MuJoCo's implicitfast step and the same
  for every N, is taken off with runs at half the timestep (``timestep_links``). Every chain
  run, the finest included, is then measured against that reference at its own timestep
  (:attr:`ConvergenceStudy.reference`; ``reference="cp"``: the finest CP(n) instead, judged by
  its distance to the next-finest CP);
* **cost**: wall time per simulated second of every run (and the wall time of every blue-sky and
  statics solve: each model's own full computation, on a model object of its own, so that no
  traced branches of another row or another model are reused, after one untimed call per model
  family that loads the compiled kernels);
* **observed orders**: the least-squares slope of ``log error`` against ``log n`` (or ``log N``),
  the algebraic order ``p`` in ``error ~ n^-p``, and for CP / SP also the geometric factor per
  order ``r`` in ``error ~ r^n`` (polynomial curvature of an analytic shape converges
  spectrally);
* **Pareto table**: for each error measure, the runs not beaten in both error and cost
  (:func:`pareto_front`), and the cheapest run within a tolerance (:func:`cheapest_within`): "for
  1 mm tip accuracy use ..., for 1e-3 rad in theta_rd* use ...".

The result, :class:`ConvergenceStudy`, saves to / loads from JSON, writes its tables as CSV and
plots its figures (:meth:`ConvergenceStudy.plot`); every file is written atomically
(:mod:`rsip.io`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rsip.params import PAPER, Params

__all__ = [
    "ConvergenceStudy",
    "DEFAULT_CHAIN_LINKS",
    "DEFAULT_DMS",
    "DEFAULT_ORDERS",
    "SNAP_GUARD",
    "TABLES",
    "cheapest_within",
    "convergence_study",
    "observed_order",
    "pareto_front",
    "pareto_table",
]

DEFAULT_ORDERS = (2, 3, 4, 5, 6, 7, 8)  # CP(n) / SP(n) curvature orders
DEFAULT_CHAIN_LINKS = (11, 21, 41, 81, 161)  # chain links N (h = L / (N - 1) halves each time)
DEFAULT_DMS = (0.0, 0.3, 1.0)  # payloads [kg] of the blue-sky angle
DEFAULT_STATIC_ANGLES = (0.5, 1.0, 2.0)  # base angles [rad] of the statics comparison
SNAP_GUARD = 0.5  # [s] the pre-snap window ends this long before the reference's snap
TABLES = ("bluesky", "statics", "dynamics", "orders", "pareto")
TIP_TOLERANCE = 1e-3  # [m] the tip accuracy of the headline selection
ANGLE_TOLERANCE = 1e-3  # [rad] the theta_rd* accuracy of the headline selection

_COLUMNS: dict[str, tuple[str, ...]] = {
    "bluesky": ("model", "resolution", "dm", "theta_star", "reference", "error", "wall_s", "note"),
    "statics": ("model", "resolution", "theta_rd", "dm", "tip_error", "n_eq", "n_ref", "wall_s", "note"),
    "dynamics": ("model", "resolution", "scenario", "t_sim", "error_pre_snap", "error_max", "snap_time",
                 "snap_time_error", "wall_s", "cost", "note"),
    "orders": ("quantity", "model", "case", "order", "geometric_factor", "n_points", "resolutions"),
    "pareto": ("measure", "model", "resolution", "error", "error_unit", "cost", "cost_unit", "pareto"),
}


# --- fits and selection (pure functions) -------------------------------------------------------
def observed_order(resolutions: Sequence[float], errors: Sequence[float]) -> tuple[float, float, int]:
    """``(p, r, k)``: the algebraic order ``p`` (least-squares slope of ``-log error`` against
    ``log resolution``; ``error ~ resolution^-p``), the geometric factor per unit resolution ``r``
    (``error ~ r^resolution``, from the slope against ``resolution``) and the number ``k`` of
    points used (finite, positive errors). NaN for fewer than two points."""
    n = np.asarray(resolutions, dtype=float)
    e = np.asarray(errors, dtype=float)
    if n.shape != e.shape or n.ndim != 1:
        raise ValueError(f"resolutions and errors must be 1-D of one length, got {n.shape} and {e.shape}")
    ok = np.isfinite(e) & (e > 0.0) & np.isfinite(n) & (n > 0.0)
    k = int(ok.sum())
    if k < 2 or np.ptp(n[ok]) == 0.0:
        return math.nan, math.nan, k
    le = np.log(e[ok])
    p = -float(np.polyfit(np.log(n[ok]), le, 1)[0])
    r = float(np.exp(np.polyfit(n[ok], le, 1)[0]))
    return p, r, k


def _num(x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def pareto_front(rows: Sequence[Mapping[str, Any]], *, error: str = "error", cost: str = "cost") -> list[bool]:
    """For each row, whether no other row is at least as good in both ``error`` and ``cost`` and
    strictly better in one (the Pareto front of error against cost). Rows with a non-finite
    error or cost are never on it."""
    pts = [(_num(r.get(error)), _num(r.get(cost))) for r in rows]
    out = []
    for i, (e, c) in enumerate(pts):
        if not (math.isfinite(e) and math.isfinite(c)):
            out.append(False)
            continue
        dominated = any(math.isfinite(e2) and math.isfinite(c2) and e2 <= e and c2 <= c and (e2 < e or c2 < c)
                        for j, (e2, c2) in enumerate(pts) if j != i)
        out.append(not dominated)
    return out


def cheapest_within(rows: Sequence[Mapping[str, Any]], tolerance: float, *, error: str = "error",
                    cost: str = "cost") -> Mapping[str, Any] | None:
    """The row of least ``cost`` whose ``error <= tolerance`` (ties: the smaller error, then the
    first), or None if no row is that accurate. Rows with a non-finite error or cost are skipped."""
    tol = _num(tolerance)
    if not (math.isfinite(tol) and tol > 0.0):
        raise ValueError(f"tolerance must be a finite number > 0, got {tolerance!r}")
    best, key = None, None
    for r in rows:
        e, c = _num(r.get(error)), _num(r.get(cost))
        if math.isfinite(e) and math.isfinite(c) and e <= tol and (key is None or (c, e) < key):
            best, key = r, (c, e)
    return best


def pareto_table(study_rows: Mapping[str, Sequence[Mapping[str, Any]]]) -> list[dict]:
    """The Pareto rows of a study's tables: one block per error measure (``theta_star dm=...``
    against the solve's wall time; ``statics tip`` against the solve's wall time; ``<scenario>
    tip before the snap`` and ``<scenario> snap time`` against the wall time per simulated
    second), each row marked ``pareto``."""
    out: list[dict] = []

    def block(measure, rows, err_key, err_unit, cost_key, cost_unit):
        # the reference run (error 0 by definition) and the exact rod are not candidates
        rows = [r for r in rows if math.isfinite(_num(r.get(err_key))) and r.get("note") != "reference"
                and r["model"] != "elastica"]
        front = pareto_front(rows, error=err_key, cost=cost_key)
        for r, f in zip(rows, front):
            out.append({"measure": measure, "model": r["model"], "resolution": r["resolution"],
                        "error": _num(r[err_key]), "error_unit": err_unit, "cost": _num(r.get(cost_key)),
                        "cost_unit": cost_unit, "pareto": bool(f)})

    bs = study_rows.get("bluesky", ())
    for dm in sorted({_num(r["dm"]) for r in bs}):
        block(f"theta_star dm={dm:g}", [r for r in bs if _num(r["dm"]) == dm], "error", "rad", "wall_s", "s")
    st = study_rows.get("statics", ())
    merged: dict[tuple, dict] = {}
    for r in st:  # the worst angle per model and resolution, the summed solve time
        k = (r["model"], r["resolution"])
        m = merged.setdefault(k, {"model": r["model"], "resolution": r["resolution"], "tip_error": -math.inf,
                                  "wall_s": 0.0})
        e = _num(r["tip_error"])
        m["tip_error"] = max(m["tip_error"], e) if math.isfinite(e) else math.nan
        m["wall_s"] += _num(r["wall_s"])
    block("statics tip", list(merged.values()), "tip_error", "m", "wall_s", "s")
    dy = study_rows.get("dynamics", ())
    for sc in sorted({r["scenario"] for r in dy}):
        rows = [r for r in dy if r["scenario"] == sc]
        block(f"{sc} tip before the snap", rows, "error_pre_snap", "m", "cost", "s/s")
        if any(math.isfinite(_num(r.get("snap_time_error"))) for r in rows):
            block(f"{sc} snap time", rows, "snap_time_error", "s", "cost", "s/s")
    return out


# --- the result ----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ConvergenceStudy:
    """The result of :func:`convergence_study` (see the module notes).

    Attributes:
      bluesky, statics, dynamics, orders, pareto: the tables, tuples of dicts with the keys of
        ``TABLES``' columns (``resolution`` is n for CP / SP, N for the chain, 0 for the elastica;
        errors in rad / m / s; ``wall_s`` [s]; ``cost`` [s per simulated s]).
      elastica: ``{"rho=<r>": {"<dm>": theta_rd*}}`` of the exact rod(s) used as references.
      reference: the dynamics reference: ``{"<scenario>": {"model", "resolution", "self_error",
        "converged", "next", ...}}``, ``self_error`` the estimate of its tip error before the snap
        [m], ``converged`` whether that is below the tip tolerance. A CP reference: its distance
        to the next-finest CP. A chain reference (the finest chain, its timestep error taken
        off): ``pairs`` (successive links, their tip distance and snap-time difference at one
        timestep), ``order`` / ``snap_order`` (observed from the last two pairs),
        ``space_error`` / ``snap_error`` (Richardson estimates of the finest chain's error in
        N), ``timestep_correction`` (``used`` links, ``half_timestep``, ``size`` [m],
        ``spread`` [m] between the two finest ``timestep_links``, ``snap_shift`` [s]), and
        ``self_error = space_error + spread``.
      selection: the headline picks, ``{"tip_1mm": row or None, "theta_star_1e-3": row or None,
        ...}`` (rows of :attr:`pareto`; a dynamics pick within the tolerance less the reference's
        ``self_error``), and ``"notes"``: why a pick is None when the reference is the reason.
      meta: the options of the run, the parameters, the wall time, failures.
    """

    bluesky: tuple = ()
    statics: tuple = ()
    dynamics: tuple = ()
    orders: tuple = ()
    pareto: tuple = ()
    elastica: dict = field(default_factory=dict)
    reference: dict = field(default_factory=dict)
    selection: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def table(self, name: str) -> tuple:
        if name not in TABLES:
            raise ValueError(f"table must be one of {TABLES}, got {name!r}")
        return getattr(self, name)

    def to_dict(self) -> dict:
        return {"bluesky": list(self.bluesky), "statics": list(self.statics), "dynamics": list(self.dynamics),
                "orders": list(self.orders), "pareto": list(self.pareto), "elastica": self.elastica,
                "reference": self.reference, "selection": self.selection, "meta": self.meta}

    def save(self, path) -> Path:
        """Write the study as JSON to ``path`` (atomically); :meth:`load` reads it back."""
        from rsip.io import atomic_write_json

        return atomic_write_json(Path(path), {"kind": "rsip.convergence", "version": 1, **self.to_dict()},
                                 indent=1)

    @classmethod
    def load(cls, path) -> "ConvergenceStudy":
        """A study written by :meth:`save`. Raises ``ValueError`` naming the file if it is not one."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a readable convergence study ({exc})") from None
        if not isinstance(d, dict) or d.get("kind") != "rsip.convergence":
            raise ValueError(f"{path}: not a convergence study (no kind 'rsip.convergence')")
        return cls(**{k: (tuple(d.get(k, ())) if k in TABLES else d.get(k, {}))
                      for k in (*TABLES, "elastica", "reference", "selection", "meta")})

    def to_csv(self, folder, *, prefix: str = "convergence") -> list[Path]:
        """Write each table as ``<folder>/<prefix>_<table>.csv`` (atomically); returns the paths."""
        from rsip.io import atomic_write_csv

        folder = Path(folder)
        paths = []
        for name in TABLES:
            cols = _COLUMNS[name]
            paths.append(atomic_write_csv(folder / f"{prefix}_{name}.csv", cols,
                                          ([r.get(c) for c in cols] for r in getattr(self, name))))
        return paths

    def order(self, quantity: str, model: str, case: str) -> float:
        """The observed algebraic order of one row of :attr:`orders` (NaN if absent)."""
        for r in self.orders:
            if r["quantity"] == quantity and r["model"] == model and r["case"] == case:
                return _num(r["order"])
        return math.nan

    def sentences(self) -> list[str]:
        """The headline selection as sentences ("for 1 mm tip accuracy use ...")."""
        out = []
        for key, what in (("tip_1mm", f"{1e3 * TIP_TOLERANCE:g} mm tip accuracy in the Fig. 5 step before the snap"),
                          ("fall_tip_1mm", f"{1e3 * TIP_TOLERANCE:g} mm tip accuracy in the open-loop fall"),
                          ("statics_1mm", f"{1e3 * TIP_TOLERANCE:g} mm tip accuracy in the statics"),
                          ("theta_star_1e-3", f"{ANGLE_TOLERANCE:g} rad in theta_rd*(0)")):
            if key not in self.selection:
                continue
            r = self.selection[key]
            why = (self.selection.get("notes") or {}).get(key)
            if r is None and why:
                out.append(f"for {what}: no pick ({why})")
            elif r is None:
                out.append(f"for {what}: none of the models run reaches it")
            else:
                out.append(f"for {what} use {_label(r['model'], r['resolution'])} (error {_fmt(r['error'])} "
                           f"{r['error_unit']}, cost {_fmt(r['cost'])} {r['cost_unit']})")
        return out

    def plot(self) -> dict:
        """The figures, ``{stem: (fig, data)}``: ``convergence_bluesky`` (theta_rd* error vs
        resolution), ``convergence_statics`` (tip error vs resolution), ``convergence_dynamics``
        (tip error before the snap and snap-time error vs resolution), ``convergence_pareto``
        (error vs cost). Never shows them."""
        return {"convergence_bluesky": _plot_bluesky(self), "convergence_statics": _plot_statics(self),
                "convergence_dynamics": _plot_dynamics(self), "convergence_pareto": _plot_pareto(self)}


def _label(model: str, resolution) -> str:
    if model == "elastica":
        return "the elastica"
    return f"chain N = {int(resolution)}" if model == "chain" else f"{model}({int(resolution)})"


def _fmt(x) -> str:
    v = _num(x)
    return "-" if not math.isfinite(v) else f"{v:.3g}"


# --- the study -----------------------------------------------------------------------------------
def _check_orders(name: str, values, lo: int, hi: int) -> tuple[int, ...]:
    vals = tuple(values)
    bad = [v for v in vals if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi]
    if bad:
        raise ValueError(f"{name}: every entry must be an integer in [{lo}, {hi}], got {bad}")
    if len(set(vals)) != len(vals):
        raise ValueError(f"{name}: repeated entries in {list(vals)}")
    return tuple(sorted(int(v) for v in vals))


def _check_loads(params: Params, dms: Sequence[float], rho: float) -> None:
    """Refuse, before any work, a payload of ``dms`` or ``params.dm`` beyond the validated load
    range (``ValueError`` naming the payload and the largest accepted one)."""
    from rsip._check import check_load_ratio

    for d in (*dms, params.dm):
        try:
            check_load_ratio(params, d, rho=rho)
        except ValueError as exc:
            raise ValueError(f"convergence_study: {exc}") from None


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _warm(fn) -> None:
    """One untimed call that loads (or compiles) the compiled kernels a model family uses, so
    that the first timed row is not charged for it; a failure is left to the timed rows."""
    try:
        fn()
    except Exception:  # noqa: BLE001, S110 - the timed call reports it
        pass


def convergence_study(
    params: Params = PAPER,
    *,
    orders: Sequence[int] = DEFAULT_ORDERS,
    sp_orders: Sequence[int] | None = None,
    chain_links: Sequence[int] = DEFAULT_CHAIN_LINKS,
    dms: Sequence[float] | None = None,
    static_angles: Sequence[float] = DEFAULT_STATIC_ANGLES,
    static_orders: Sequence[int] | None = None,
    static_links: Sequence[int] | None = None,
    dynamics_orders: Sequence[int] = (2, 3, 4),
    dynamics_links: Sequence[int] = (11, 21, 41),
    scenarios: Sequence[str] = ("step", "fall"),
    t_step: float = 30.0,
    t_fall: float = 5.0,
    reference: str = "chain",
    timestep_links: Sequence[int] = (21, 41),
    log: Callable[[str], None] | None = None,
) -> ConvergenceStudy:
    """Run the convergence study (see the module notes) and return its :class:`ConvergenceStudy`.

    Args:
      params: the robot (``params.n`` is ignored: the orders are given here).
      orders: CP orders n of the blue-sky angle; sp_orders: SP's (default: ``orders``; ``()``
        for none); chain_links: the chain's N for the blue-sky angle.
      dms: payloads [kg] of the blue-sky angle (each the whole payload at the tip, replacing
        ``params.dm``); ``None`` (default): :data:`DEFAULT_DMS` for an unloaded robot
        (``params.dm = 0``), else ``(params.dm,)``. The statics and the dynamics are those of the
        robot's own payload ``params.dm``.
      static_angles: base angles [rad] of the statics; static_orders / static_links: the CP
        orders and chain links of the statics (default: ``orders`` / ``chain_links``).
      dynamics_orders / dynamics_links: the CP orders and chain links simulated;
        scenarios: ``"step"`` (Fig. 5 step, ``t_step`` s) and / or ``"fall"`` (open loop,
        ``t_fall`` s).
      reference: ``"chain"`` (the finest chain of ``dynamics_links``, its timestep error taken
        off, see ``timestep_links``) or ``"cp"`` (the finest CP(n) of ``dynamics_orders`` that
        ran) as the dynamics reference.
      timestep_links: chain links (a subset of ``dynamics_links``) run a second time at half the
        chain's timestep: the finest gives the reference's timestep correction, the two finest
        its dependence on N (``()``: no correction; the reference then keeps its timestep error
        and is not called converged).
      log: called with a progress line per item (None: quiet).

    A model that fails (no fold found, a simulation error) leaves a row with NaN and the reason
    in its ``note`` and in ``meta["failures"]``; the study goes on. A payload (in ``dms`` or
    ``params.dm``) beyond the validated load range of the equilibrium searches raises
    ``ValueError`` before any work (:func:`rsip._check.check_load_ratio`, the check of every plant).
    """
    if not isinstance(params, Params):
        raise ValueError(f"params must be an rsip.params.Params, got {type(params).__name__}")
    orders = _check_orders("orders", orders, 2, 12)
    sp_orders = orders if sp_orders is None else _check_orders("sp_orders", sp_orders, 2, 12)
    chain_links = _check_orders("chain_links", chain_links, 3, 2001)
    static_orders = orders if static_orders is None else _check_orders("static_orders", static_orders, 2, 12)
    static_links = chain_links if static_links is None else _check_orders("static_links", static_links, 3, 2001)
    dynamics_orders = _check_orders("dynamics_orders", dynamics_orders, 2, 12)
    dynamics_links = _check_orders("dynamics_links", dynamics_links, 3, 2001)
    timestep_links = _check_orders("timestep_links", timestep_links, 3, 2001)
    if set(timestep_links) - set(dynamics_links):
        raise ValueError(f"timestep_links: every entry must be one of dynamics_links {list(dynamics_links)}, "
                         f"got {sorted(set(timestep_links) - set(dynamics_links))}")
    if dms is None:
        dms = DEFAULT_DMS if params.dm == 0.0 else (params.dm,)
    dms = tuple(float(d) for d in dms)
    if not dms or any(not (math.isfinite(d) and d >= 0.0) for d in dms):
        raise ValueError(f"dms must be a non-empty list of finite payloads >= 0 kg, got {list(dms)}")
    _check_loads(params, dms, params.rho)
    static_angles = tuple(float(a) for a in static_angles)
    if any(not (math.isfinite(a) and abs(a) <= math.pi) for a in static_angles):
        raise ValueError(f"static_angles must be finite angles in [-pi, pi] rad, got {list(static_angles)}")
    bad = [s for s in scenarios if s not in ("step", "fall")]
    if bad or len(set(scenarios)) != len(tuple(scenarios)):
        raise ValueError(f"scenarios must be distinct names out of ('step', 'fall'), got {list(scenarios)}")
    if reference not in ("cp", "chain"):
        raise ValueError(f"reference must be 'cp' or 'chain', got {reference!r}")
    for name, v in (("t_step", t_step), ("t_fall", t_fall)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
            raise ValueError(f"{name} must be a finite time > 0 s, got {v!r}")
    say = log or (lambda msg: None)
    t_start = time.perf_counter()
    failures: dict[str, str] = {}

    def fail(key, exc):
        failures[key] = f"{type(exc).__name__}: {exc}"[:300]
        say(f"  {key} FAILED: {failures[key]}")
        return failures[key]

    from rsip.mujoco import Chain

    chains: dict[int, Chain] = {}

    def chain(N):
        if N not in chains:
            chains[N] = Chain(params, n_links=N)
        return chains[N]

    rho_chain = chain(min(chain_links + static_links + dynamics_links)).rho
    _check_loads(params, dms, rho_chain)  # the chain's own light rod too, before any solve
    elastica, bluesky = _bluesky(params, orders, sp_orders, chain_links, dms, chain, rho_chain, say, fail)
    statics = _statics(params, static_orders, static_links, static_angles, chain, say, fail)
    dynamics, ref_info = _dynamics(params, dynamics_orders, dynamics_links, scenarios, t_step, t_fall, reference,
                                   timestep_links, chain, say, fail)
    order_rows = _order_rows(bluesky, statics, dynamics, ref_info)
    tables = {"bluesky": bluesky, "statics": statics, "dynamics": dynamics}
    pareto = pareto_table(tables)
    selection = _selection(pareto, ref_info)
    meta = {"params": {k: v for k, v in vars(params).items()}, "orders": list(orders), "sp_orders": list(sp_orders),
            "chain_links": list(chain_links), "dms": list(dms), "static_angles": list(static_angles),
            "static_orders": list(static_orders), "static_links": list(static_links),
            "dynamics_orders": list(dynamics_orders), "dynamics_links": list(dynamics_links),
            "scenarios": list(scenarios), "t_step": t_step, "t_fall": t_fall, "reference": reference,
            "timestep_links": list(timestep_links),
            "rho_chain": rho_chain, "snap_guard_s": SNAP_GUARD, "tip_tolerance_m": TIP_TOLERANCE,
            "angle_tolerance_rad": ANGLE_TOLERANCE, "failures": failures,
            "wall_s": time.perf_counter() - t_start}
    return ConvergenceStudy(bluesky=tuple(bluesky), statics=tuple(statics), dynamics=tuple(dynamics),
                            orders=tuple(order_rows), pareto=tuple(pareto), elastica=elastica, reference=ref_info,
                            selection=selection, meta=meta)


_CP_CACHE: dict = {}


def _cp(params, n, basis="monomial"):
    """CP(n) of ``params`` in ``basis``, one object per ``(params, n, basis)`` so that the
    analysis' per-model caches (traced branches) serve every part of the study."""
    from rsip.models.cp import CurvatureModel

    key = (params, n, basis)
    if key not in _CP_CACHE:
        if len(_CP_CACHE) > 32:
            _CP_CACHE.clear()
        _CP_CACHE[key] = CurvatureModel(replace(params, n=n), basis=basis)
    return _CP_CACHE[key]


def _fresh_cp(params, n):
    """A CP(n) object of its own (no traced branches cached on it): what a timed search runs on."""
    from rsip.models.cp import CurvatureModel

    return CurvatureModel(replace(params, n=n))


DYNAMICS_BASIS_FROM = 3
"""CP(n) is simulated in the Legendre curvature basis from this n on (the same model, another
set of coordinates: ``CurvatureModel(basis="legendre")``): the monomial mass matrix's condition
(1e9 at n = 3, 1.3e15 at n = 6) makes its runs 20x slower at n = 3 and impossible from n = 5.
Tip trajectories do not depend on the coordinates; n = 2 stays in the paper's."""


FOLD_CONTINUATION_TOL = 1e-8
"""[rad] SP's fold continued in the payload is kept when it agrees this well with the check (SP's
extended system polished from CP's fold); otherwise SP(n) searches again at that payload."""


def _sp_search(sp, dm: float) -> tuple[float, np.ndarray, float]:
    """SP's full search at payload ``dm`` (:func:`rsip.analysis.critical_angle`, the smallest
    positive fold of its traced branches): ``(theta_rd*, fold q (nq,), wall [s])``."""
    from rsip.analysis import critical_angle, trace_zero_dynamics

    th, wall = _timed(lambda: critical_angle(sp, dm=dm))
    fold = min((f for f in trace_zero_dynamics(sp, dm=dm).folds if f.value > 0.0), key=lambda f: f.value)
    return float(th), np.asarray(fold.q, dtype=float), wall


def _sp_continue(sp, dm: float, q_prev: np.ndarray) -> tuple[float, np.ndarray, float] | None:
    """SP's own fold of another payload continued to ``dm``: Newton on SP's extended system
    (:func:`rsip.analysis.solve_fold`) from that fold's ``q_prev``; ``(theta_rd*, fold q, wall)``,
    or None when Newton fails or ends at an angle <= 0 (the fold moves smoothly in ``dm``, and the
    caller checks that it is the one the search finds)."""
    from rsip.analysis import solve_fold
    from rsip.errors import NumericalError

    try:
        f, wall = _timed(lambda: solve_fold(sp, q_prev, dm=dm))
    except NumericalError:
        return None
    th = float(f.value)
    return (th, np.asarray(f.q, dtype=float), wall) if math.isfinite(th) and th > 0.0 else None


def _bluesky(params, orders, sp_orders, chain_links, dms, chain, rho_chain, say, fail):
    from rsip import elastica as E
    from rsip.analysis import critical_angle, potential_hessian, solve_fold, trace_zero_dynamics
    from rsip.models.sp import StrainModel, cp_from_sp, sp_from_cp

    rows: list[dict] = []
    refs: dict[str, dict[str, float]] = {}
    for rho in sorted({params.rho, rho_chain}):
        refs[f"rho={rho:g}"] = {f"{dm:g}": float(E.blue_sky_angle(params, dm=dm, rho=rho)) for dm in dms}
    ref_affine, ref_chain = refs[f"rho={params.rho:g}"], refs[f"rho={rho_chain:g}"]
    for dm in dms:
        rows.append({"model": "elastica", "resolution": 0, "dm": dm, "theta_star": ref_affine[f"{dm:g}"],
                     "reference": f"elastica rho = {params.rho:g}", "error": 0.0, "wall_s": math.nan, "note": ""})
    cp_folds: dict[tuple[int, float], np.ndarray] = {}
    # the cost of a CP row is its model's own full search: a fresh model object (the analysis caches
    # traced branches per object), timed after one untimed call per family has loaded the kernels;
    # an SP row's is its route's (see _sp_search, _sp_continue)
    if orders:
        _warm(lambda: critical_angle(_fresh_cp(params, orders[0]), dm=dms[0]))
    for n in orders:
        for dm in dms:
            say(f"  blue-sky angle CP({n}), dm = {dm:g}")
            note = ""
            try:
                model = _fresh_cp(params, n)
                th, wall = _timed(lambda: critical_angle(model, dm=dm))
                fold = min((f for f in trace_zero_dynamics(model, dm=dm).folds if f.value > 0.0),
                           key=lambda f: f.value)
                cp_folds[(n, dm)] = np.asarray(fold.q, dtype=float)
            except Exception as exc:  # noqa: BLE001 - a row with the reason, the study goes on
                th, wall, note = math.nan, math.nan, fail(f"bluesky CP({n}) dm={dm:g}", exc)
            rows.append({"model": "CP", "resolution": n, "dm": dm, "theta_star": th,
                         "reference": f"elastica rho = {params.rho:g}", "error": abs(th - ref_affine[f"{dm:g}"]),
                         "wall_s": wall, "note": note})
    if sp_orders:  # one statics evaluation loads the compiled terms SP's search runs on
        _warm(lambda: potential_hessian(StrainModel(replace(params, n=sp_orders[0])),
                                        np.zeros(sp_orders[0] + 1), dm=dms[0]))
    for n in sp_orders:
        sp = None  # one SP(n) for its payloads (its search at the first, then its fold continued)
        own: tuple | None = None  # (dm, fold q, cost of the route there [s]) of SP(n)'s last fold
        for dm in dms:
            say(f"  blue-sky angle SP({n}), dm = {dm:g} (its own search; checked from CP's fold by eq. 42)")
            note = ""
            try:
                if sp is None:
                    sp = StrainModel(replace(params, n=n))
                got = _sp_continue(sp, dm, own[1]) if own is not None else None
                if own is None:
                    th, q_sp, wall = _sp_search(sp, dm)
                    how = "own search"
                q_cp = cp_folds.get((n, dm))
                if q_cp is None:
                    q_cp = np.asarray(min((f for f in trace_zero_dynamics(_cp(params, n), dm=dm).folds
                                           if f.value > 0.0), key=lambda f: f.value).q, dtype=float)
                # the check CP(n) = SP(n): SP's extended system polished from CP's fold (not the cost)
                f_sp, polish = _timed(lambda: solve_fold(sp, sp_from_cp(q_cp, params.L), dm=dm))
                if own is not None:
                    if got is not None and abs(got[0] - float(f_sp.value)) <= FOLD_CONTINUATION_TOL:
                        th, q_sp, wall = got[0], got[1], own[2] + got[2]
                        how = (f"own fold of dm = {own[0]:g} continued in dm ({got[2]:.2g} s; the cost is the "
                               f"route's: the search at dm = {dms[0]:g} and each continuation)")
                    else:  # not the fold the search finds: search again
                        th, q_sp, wall = _sp_search(sp, dm)
                        how = f"own search (its fold of dm = {own[0]:g} did not continue to this one)"
                own = (dm, q_sp, wall)
                dq = float(np.max(np.abs(cp_from_sp(np.asarray(f_sp.q), params.L) - q_cp)))
                note = (f"{how}; from CP's fold (eq. 42): |theta diff| = {abs(float(f_sp.value) - th):.2e}, "
                        f"fold max |q_SP mapped - q_CP| = {dq:.2e}, polish {polish:.2g} s")
            except Exception as exc:  # noqa: BLE001
                th, wall, note = math.nan, math.nan, fail(f"bluesky SP({n}) dm={dm:g}", exc)
            rows.append({"model": "SP", "resolution": n, "dm": dm, "theta_star": th,
                         "reference": f"elastica rho = {params.rho:g}", "error": abs(th - ref_affine[f"{dm:g}"]),
                         "wall_s": wall, "note": note})
    if chain_links:
        _warm(lambda: chain(chain_links[0]).blue_sky_angle(dms[0]))
    for N in chain_links:
        for dm in dms:
            say(f"  blue-sky angle chain N = {N}, dm = {dm:g}")
            note = ""
            try:
                ch = chain(N)  # built outside the timing, as the CP and SP models are
                th, wall = _timed(lambda: float(ch.blue_sky_angle(dm)))
            except Exception as exc:  # noqa: BLE001
                th, wall, note = math.nan, math.nan, fail(f"bluesky chain N={N} dm={dm:g}", exc)
            rows.append({"model": "chain", "resolution": N, "dm": dm, "theta_star": th,
                         "reference": f"elastica rho = {rho_chain:g}", "error": abs(th - ref_chain[f"{dm:g}"]),
                         "wall_s": wall, "note": note})
    return refs, rows


def _match_tips(tips, ref_tips) -> float:
    """Largest distance between each reference tip and the nearest model tip [m]; NaN when the
    counts differ (a missed or spurious equilibrium is not a small error)."""
    tips, ref_tips = np.asarray(tips, dtype=float).reshape(-1, 2), np.asarray(ref_tips, dtype=float).reshape(-1, 2)
    if len(tips) != len(ref_tips) or len(tips) == 0:
        return math.nan
    d = np.linalg.norm(ref_tips[:, None, :] - tips[None, :, :], axis=-1)
    return float(np.max(np.min(d, axis=1)))


def _statics(params, orders, links, angles, chain, say, fail):
    from rsip import elastica as E
    from rsip.analysis import zero_dynamics_equilibria

    rows: list[dict] = []
    refs = {}
    for th in angles:
        refs[(th, params.rho)] = [e.tip for e in E.elastica_equilibria(params, th)]
    for n in orders:
        for th in angles:
            say(f"  statics CP({n}), theta_rd = {th:g}")
            note = ""
            try:
                # a model of its own: its search, not the blue-sky part's cached branches, is timed
                model = _fresh_cp(params, n)
                eqs, wall = _timed(lambda: zero_dynamics_equilibria(model, th))
                tips = [model.tip_position(e.q) for e in eqs]
                err = _match_tips(tips, refs[(th, params.rho)])
                n_eq = len(eqs)
            except Exception as exc:  # noqa: BLE001
                err, wall, n_eq, note = math.nan, math.nan, -1, fail(f"statics CP({n}) theta={th:g}", exc)
            rows.append({"model": "CP", "resolution": n, "theta_rd": th, "dm": params.dm, "tip_error": err,
                         "n_eq": n_eq,
                         "n_ref": len(refs[(th, params.rho)]), "wall_s": wall, "note": note})
    for N in links:
        ch = chain(N)
        for th in angles:
            say(f"  statics chain N = {N}, theta_rd = {th:g}")
            key = (th, ch.rho)
            if key not in refs:
                refs[key] = [e.tip for e in E.elastica_equilibria(params, th, rho=ch.rho)]
            note = ""
            try:
                eqs, wall = _timed(lambda: ch.static_equilibria(th))
                err = _match_tips([e.tip for e in eqs], refs[key])
                n_eq = len(eqs)
            except Exception as exc:  # noqa: BLE001
                err, wall, n_eq, note = math.nan, math.nan, -1, fail(f"statics chain N={N} theta={th:g}", exc)
            rows.append({"model": "chain", "resolution": N, "theta_rd": th, "dm": params.dm, "tip_error": err,
                         "n_eq": n_eq,
                         "n_ref": len(refs[key]), "wall_s": wall, "note": note})
    return rows


def _chain_rest(ch, theta_rd: float = 0.0):
    """The chain's stable ``theta_0 < 0`` equilibrium with the base held at ``theta_rd`` (the
    Fig. 5 start), its ``qpos``."""
    from rsip.errors import NumericalError

    eqs = [e for e in ch.static_equilibria(theta_rd) if e.stable and e.reduced[1] < 0.0]
    if len(eqs) != 1:
        raise NumericalError(f"chain N = {ch.n_links}: {len(eqs)} stable theta_0 < 0 equilibria at theta_rd = "
                             f"{theta_rd}", where="convergence_study")
    return eqs[0].qpos


def _run(params, kind, res, scenario, t_final, chain):
    """One run: ``(t (nt,), tip (nt, 2), snap time or NaN, wall [s])``."""
    from rsip.planning import detect_snaps
    from rsip.planning.pick_place import equilibrium_state
    from rsip.scenario import load_scenario
    from rsip.sim import simulate

    scn = load_scenario("fig5_step")
    ref = scn.build_reference()
    cp2 = _cp(params, 2)
    if kind == "CP":
        model = _cp(params, res, "legendre" if res >= DYNAMICS_BASIS_FROM else "monomial")
        x0 = equilibrium_state(model, float(ref(0.0)[0]) if scenario == "step" else 0.0, branch=-1)
        ctrl = scn.build_controller(model, ref) if scenario == "step" else None
        sim = dict(scn.simulation, t_final=t_final) if scenario == "step" else {"t_final": t_final,
                                                                                "dt_out": scn.simulation["dt_out"]}
        simulate(model, x0=x0, controller=ctrl, **dict(sim, t_final=min(t_final, 0.5)))  # load the kernels
        tr, wall = _timed(lambda: simulate(model, x0=x0, controller=ctrl, **sim))
    else:
        ch = chain(res)
        qpos0 = _chain_rest(ch, float(ref(0.0)[0]) if scenario == "step" else 0.0)
        dt_out = float(scn.simulation["dt_out"])
        if scenario == "step":
            ctrl = scn.build_controller(cp2, ref)
            tr, wall = _timed(lambda: ch.simulate(t_final=t_final, reference=ref, kp=ctrl.kp, kd=ctrl.kd,
                                                  qpos0=qpos0, dt_out=dt_out))
        else:
            tr, wall = _timed(lambda: ch.simulate(t_final=t_final, qpos0=qpos0, dt_out=dt_out))
    snaps = detect_snaps(tr)
    return np.asarray(tr.t), np.asarray(tr.tip)[:, :2], (snaps[0].time if snaps else math.nan), wall


def _tip_distance(t, tip, t_ref, tip_ref, t_end: float) -> float:
    """Largest tip distance [m] at the samples of ``t`` up to ``t_end`` (the reference
    interpolated there); NaN when the window is empty."""
    sel = (t <= t_end + 1e-12) & (t <= t_ref[-1] + 1e-12)
    if not np.any(sel):
        return math.nan
    rx = np.interp(t[sel], t_ref, tip_ref[:, 0])
    ry = np.interp(t[sel], t_ref, tip_ref[:, 1])
    return float(np.max(np.hypot(tip[sel, 0] - rx, tip[sel, 1] - ry)))


def _successive(runs, links, t_end):
    """The chain's own convergence at one timestep: for each pair of successive links
    ``(N_k, N_k+1)`` the largest tip distance before ``t_end`` [m] and the snap-time difference
    [s]; the observed order of the last two pairs (``d ~ h^p``, ``h = L / (N - 1)``) and the
    Richardson estimate of the finest run's error, ``d_last / (r^p - 1)``,
    ``r = (N_max - 1) / (N_prev - 1)``."""
    pairs = []
    for a, b in zip(links[:-1], links[1:]):
        (ta, xa, sa, _), (tb, xb, sb, _) = runs[a], runs[b]
        pairs.append({"links": [a, b], "distance": _tip_distance(ta, xa, tb, xb, t_end),
                      "snap_diff": abs(sa - sb) if math.isfinite(sa) and math.isfinite(sb) else math.nan})
    out = {"pairs": pairs, "order": math.nan, "snap_order": math.nan, "space_error": math.nan,
           "snap_error": math.nan}
    if len(pairs) >= 2:
        cells = [links[-3] - 1, links[-2] - 1]  # the coarser run of each of the last two pairs
        r = (links[-1] - 1) / (links[-2] - 1)
        for key, order_key, err_key in (("distance", "order", "space_error"), ("snap_diff", "snap_order",
                                                                                "snap_error")):
            p, _, k = observed_order(cells, [pairs[-2][key], pairs[-1][key]])
            if k == 2 and p > 0.0:
                out[order_key] = p
                out[err_key] = pairs[-1][key] / (r ** p - 1.0)
    return out


def _dynamics(params, orders, links, scenarios, t_step, t_fall, reference, timestep_links, chain, say, fail):
    from rsip.mujoco import Chain

    rows: list[dict] = []
    info: dict[str, dict] = {}
    half: dict[int, Chain] = {}

    def half_chain(N):  # the chain at half the study's timestep (the timestep correction)
        if N not in half:
            half[N] = Chain(params, n_links=N, timestep=0.5 * chain(N).model.opt.timestep)
        return half[N]

    for sc in scenarios:
        t_final = t_step if sc == "step" else t_fall
        runs = {}
        for kind, resolutions in (("CP", orders), ("chain", links)):
            for res in resolutions:
                say(f"  dynamics {sc} {_label(kind, res)} ({t_final:g} s)")
                try:
                    runs[(kind, res)] = _run(params, kind, res, sc, t_final, chain)
                except Exception as exc:  # noqa: BLE001
                    runs[(kind, res)] = fail(f"dynamics {sc} {_label(kind, res)}", exc)
        ok = {k: v for k, v in runs.items() if not isinstance(v, str)}
        fam = "CP" if reference == "cp" else "chain"
        fam_runs = sorted((r for (k, r) in ok if k == fam))
        if not fam_runs:  # the other family then
            fam = "chain" if fam == "CP" else "CP"
            fam_runs = sorted((r for (k, r) in ok if k == fam))
        if not fam_runs:
            info[sc] = {"model": None, "note": "no run finished"}
            for (kind, res), v in runs.items():
                rows.append(_dyn_row(kind, res, sc, t_final, None, v))
            continue
        ref_key = (fam, fam_runs[-1])
        t_r, tip_r, snap_r, _ = ok[ref_key]
        tc = None
        if fam == "chain" and timestep_links:
            tc = _timestep_correction(params, sc, t_final, [n for n in timestep_links if ("chain", n) in ok],
                                      ok, t_r, snap_r, half_chain, say, fail)
        if tc is not None:  # the finest chain, its timestep error taken off (first-order Richardson)
            tip_r = tip_r + tc.pop("delta")
            if math.isfinite(snap_r):
                snap_r = snap_r + tc["snap_shift"]
        t_end = (snap_r - SNAP_GUARD) if math.isfinite(snap_r) else t_final
        nxt = (fam, fam_runs[-2]) if len(fam_runs) > 1 else None
        entry = {"model": fam, "resolution": ref_key[1], "snap_time": snap_r, "window_end": t_end,
                 "next": _label(*nxt) if nxt else None}
        if fam == "chain":
            entry["timestep"] = float(chain(ref_key[1]).model.opt.timestep)
            suc = _successive({n: ok[("chain", n)] for n in fam_runs}, fam_runs, t_end)
            entry.update(suc)
            entry["timestep_correction"] = tc
            spread = tc["spread"] if tc is not None and math.isfinite(tc["spread"]) else 0.0
            entry["self_error"] = (suc["space_error"] + spread if math.isfinite(suc["space_error"])
                                   else (suc["pairs"][-1]["distance"] if suc["pairs"] else math.nan))
            entry["time_corrected"] = tc is not None
        else:
            entry["self_error"] = (_tip_distance(ok[nxt][0], ok[nxt][1], t_r, tip_r, t_end) if nxt
                                   else math.nan)
        self_err = entry["self_error"]
        entry["converged"] = bool(math.isfinite(self_err) and self_err < TIP_TOLERANCE
                                  and (fam != "chain" or entry["time_corrected"]))
        info[sc] = entry
        # with the timestep correction the finest chain is a candidate too (its error: the timestep's)
        ref_row = None if tc is not None else ref_key
        for (kind, res), v in runs.items():
            rows.append(_dyn_row(kind, res, sc, t_final, (t_r, tip_r, snap_r, t_end, ref_row), v))
    return rows, info


def _timestep_correction(params, sc, t_final, tlinks, ok, t_ref, snap_ref, half_chain, say, fail):
    """The chain's timestep error, measured at the links ``tlinks`` (run at the study's timestep
    h, in ``ok``) by a second run at h / 2: MuJoCo's implicitfast step is first order, so the
    run at h is off by ``2 (x(h/2) - x(h))`` (Richardson). That correction, taken from the
    finest of ``tlinks`` on the reference's samples ``t_ref`` (``delta``, ``(nt, 2)`` [m]), and
    its size before the reference's snap (``snap_ref`` [s], uncorrected; NaN: none); ``spread``:
    its largest change there between the two finest ``tlinks`` (the error of assuming it
    independent of N; NaN with one) [m]; ``snap_shift`` [s]. None if no run at h / 2 finished."""
    done = {}
    for N in tlinks:
        say(f"  dynamics {sc} {_label('chain', N)} at half the timestep ({t_final:g} s)")
        try:
            done[N] = _run(params, "chain", N, sc, t_final, half_chain)
        except Exception as exc:  # noqa: BLE001
            fail(f"dynamics {sc} {_label('chain', N)} at half the timestep", exc)
    if not done:
        return None

    def delta(N):
        t1, x1, s1, _ = ok[("chain", N)]
        t2, x2, s2, _ = done[N]
        d = np.column_stack([2.0 * (np.interp(t_ref, t2, x2[:, i]) - np.interp(t_ref, t1, x1[:, i]))
                             for i in range(2)])
        return d, (2.0 * (s2 - s1) if math.isfinite(s1) and math.isfinite(s2) else 0.0)

    ns = sorted(done)
    d, shift = delta(ns[-1])
    t_end = snap_ref + shift - SNAP_GUARD if math.isfinite(snap_ref) else t_ref[-1]
    sel = t_ref <= t_end + 1e-12
    size = float(np.max(np.hypot(d[sel, 0], d[sel, 1]))) if np.any(sel) else math.nan
    spread = math.nan  # not measured with one run at h / 2
    if len(ns) > 1:
        d2, _ = delta(ns[-2])
        spread = float(np.max(np.hypot(*(d - d2)[sel].T))) if np.any(sel) else math.nan
    return {"delta": d, "links": ns, "used": ns[-1],
            "half_timestep": float(half_chain(ns[-1]).model.opt.timestep), "size": size, "spread": spread,
            "snap_shift": shift,
            "wall_s": {str(N): done[N][3] for N in ns}}


def _dyn_row(kind, res, sc, t_final, ref, v) -> dict:
    row = {"model": kind, "resolution": res, "scenario": sc, "t_sim": t_final, "error_pre_snap": math.nan,
           "error_max": math.nan, "snap_time": math.nan, "snap_time_error": math.nan, "wall_s": math.nan,
           "cost": math.nan, "note": ""}
    if isinstance(v, str):
        row["note"] = v
        return row
    t, tip, snap, wall = v
    row.update(snap_time=snap, wall_s=wall, cost=wall / t_final)
    if ref is None:
        return row
    t_r, tip_r, snap_r, t_end, ref_key = ref
    if (kind, res) == ref_key:
        row.update(error_pre_snap=0.0, error_max=0.0, snap_time_error=0.0 if math.isfinite(snap_r) else math.nan,
                   note="reference")
        return row
    row["error_pre_snap"] = _tip_distance(t, tip, t_r, tip_r, t_end)
    row["error_max"] = _tip_distance(t, tip, t_r, tip_r, t_final)
    if math.isfinite(snap_r) and math.isfinite(snap):
        row["snap_time_error"] = abs(snap - snap_r)
    elif math.isfinite(snap_r) != math.isfinite(snap):
        row["note"] = "snaps" if math.isfinite(snap) else "no snap (the reference snaps)"
    return row


def _order_rows(bluesky, statics, dynamics, reference=None) -> list[dict]:
    out = []

    def add(quantity, model, case, rows, err_key):
        rows = sorted(rows, key=lambda r: r["resolution"])
        res = [r["resolution"] for r in rows]
        p, r, k = observed_order(res, [_num(x[err_key]) for x in rows])
        out.append({"quantity": quantity, "model": model, "case": case, "order": p,
                    "geometric_factor": r if model != "chain" else math.nan, "n_points": k,
                    "resolutions": list(res)})

    for model in ("CP", "SP", "chain"):
        for dm in sorted({r["dm"] for r in bluesky}):
            rr = [r for r in bluesky if r["model"] == model and r["dm"] == dm]
            if rr:
                add("theta_star", model, f"dm={dm:g}", rr, "error")
        for th in sorted({r["theta_rd"] for r in statics}):
            rr = [r for r in statics if r["model"] == model and r["theta_rd"] == th]
            if rr:
                add("statics tip", model, f"theta_rd={th:g}", rr, "tip_error")
        for sc in sorted({r["scenario"] for r in dynamics}):
            ref = (reference or {}).get(sc) or {}
            if model == "chain" and ref.get("model") == "chain":
                # against a chain reference the coarse chains' errors level off at the timestep
                # error; their order in N is that of their successive differences (one timestep)
                pairs = ref.get("pairs") or []
                for quantity, key, order_key in (("tip before the snap", "distance", "order"),
                                                 ("snap time", "snap_diff", "snap_order")):
                    if len(pairs) >= 2 and math.isfinite(_num(ref.get(order_key))):
                        out.append({"quantity": f"{sc} {quantity}", "model": "chain",
                                    "case": "successive differences, one timestep", "order": ref[order_key],
                                    "geometric_factor": math.nan, "n_points": 2,
                                    "resolutions": [*(p["links"][0] for p in pairs[-2:]),
                                                    pairs[-1]["links"][1]]})
                continue
            rr = [r for r in dynamics if r["model"] == model and r["scenario"] == sc and r["note"] != "reference"]
            if len(rr) >= 2:
                add(f"{sc} tip before the snap", model, "vs reference", rr, "error_pre_snap")
    return out


def _selection(pareto, reference=None) -> dict:
    """The headline picks. A dynamics pick must be within the tolerance less the reference's
    own estimated error (so that its error against the exact rod is within the tolerance too);
    none is made against a reference that has not converged (the reason in ``notes``)."""
    notes: dict[str, str] = {}

    def pick(measure, tol):
        rows = [r for r in pareto if r["measure"] == measure and r["model"] != "elastica"]
        return cheapest_within(rows, tol) if rows else None

    def pick_dynamics(key, sc):
        ref = (reference or {}).get(sc) or {}
        err = _num(ref.get("self_error"))
        if not ref.get("converged") or not math.isfinite(err):
            notes[key] = (f"the {sc} reference ({_label(ref['model'], ref['resolution'])}) has not converged"
                          if ref.get("model") else f"no {sc} reference")
            return None
        return pick(f"{sc} tip before the snap", TIP_TOLERANCE - err)

    sel: dict[str, Any] = {}
    measures = {r["measure"] for r in pareto}
    if "step tip before the snap" in measures:
        sel["tip_1mm"] = pick_dynamics("tip_1mm", "step")
    if "fall tip before the snap" in measures:
        sel["fall_tip_1mm"] = pick_dynamics("fall_tip_1mm", "fall")
    if "statics tip" in measures:
        sel["statics_1mm"] = pick("statics tip", TIP_TOLERANCE)
    if "theta_star dm=0" in measures:
        sel["theta_star_1e-3"] = pick("theta_star dm=0", ANGLE_TOLERANCE)
    if notes:
        sel["notes"] = notes
    return sel


# --- figures -------------------------------------------------------------------------------------
_COLORS = {"CP": "#1f77b4", "SP": "#ff7f0e", "chain": "#2ca02c", "elastica": "#7f7f7f"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 6,
                         "xtick.labelsize": 7, "ytick.labelsize": 7, "lines.linewidth": 1.1})
    return plt


def _loglog_family(ax, rows, key, group_key, groups, *, models=("CP", "SP", "chain"), styles=("o-", "s--", "^:"),
                   logx: bool = True):
    """Error vs resolution per model and group; log-log (algebraic orders are lines) or, with
    ``logx=False``, semi-log (geometric convergence in the curvature order n is a line)."""
    data = {}
    for model in models:
        for j, g in enumerate(groups):
            rr = sorted((r for r in rows if r["model"] == model and r[group_key] == g), key=lambda r: r["resolution"])
            x = np.array([r["resolution"] for r in rr], dtype=float)
            y = np.array([_num(r[key]) for r in rr])
            ok = np.isfinite(y) & (y > 0)
            if not ok.any():
                continue
            mk = styles[j % len(styles)]
            (ax.loglog if logx else ax.semilogy)(x[ok], y[ok], mk, color=_COLORS[model], ms=3.5, mfc="none" if model == "SP" else None,
                      label=f"{model}, {group_key} = {g:g}")
            data[f"{model}_{group_key}{g:g}"] = np.column_stack([x, y])
    return data


def _plot_bluesky(study: ConvergenceStudy):
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(7.2, 3.0), constrained_layout=True)
    rows = list(study.bluesky)
    dms = sorted({r["dm"] for r in rows})
    d1 = _loglog_family(ax[0], [r for r in rows if r["model"] in ("CP", "SP")], "error", "dm", dms,
                        models=("CP", "SP"), logx=False)
    ax[0].set(xlabel="curvature order n", ylabel=r"$|\theta_{rd}^* - \theta_{rd,elastica}^*|$ [rad]",
              title="CP(n), SP(n) vs the exact elastica")
    d2 = _loglog_family(ax[1], [r for r in rows if r["model"] == "chain"], "error", "dm", dms, models=("chain",))
    links = np.array(sorted({r["resolution"] for r in rows if r["model"] == "chain"}), dtype=float)
    first = [r for r in rows if r["model"] == "chain" and r["dm"] == dms[0]]
    if len(links) and first and math.isfinite(_num(first[0]["error"])) and _num(first[0]["error"]) > 0:
        e0 = _num(min(first, key=lambda r: r["resolution"])["error"])
        ax[1].loglog(links, e0 * (links / links[0]) ** -2, "k:", lw=0.8, label="$O(N^{-2})$")
    ax[1].set(xlabel="chain links N", ylabel=r"$|\theta_{rd}^* - \theta_{rd,elastica}^*|$ [rad]",
              title="chain(N) vs the elastica of its rod")
    for a in ax:
        a.axhline(ANGLE_TOLERANCE, color="k", lw=0.5, ls="--")
        a.grid(alpha=0.3, which="both")
        if a.get_legend_handles_labels()[0]:
            a.legend(frameon=False, ncol=2)
    return fig, {**d1, **d2}


def _plot_statics(study: ConvergenceStudy):
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(7.2, 3.0), constrained_layout=True)
    rows = list(study.statics)
    ths = sorted({r["theta_rd"] for r in rows})
    d1 = _loglog_family(ax[0], rows, "tip_error", "theta_rd", ths, models=("CP",), logx=False)
    ax[0].set(xlabel="curvature order n", ylabel="tip error vs elastica [m]", title="statics: CP(n)")
    d2 = _loglog_family(ax[1], rows, "tip_error", "theta_rd", ths, models=("chain",))
    ax[1].set(xlabel="chain links N", ylabel="tip error vs elastica [m]", title="statics: chain(N)")
    for a in ax:
        a.axhline(TIP_TOLERANCE, color="k", lw=0.5, ls="--")
        a.grid(alpha=0.3, which="both")
        if a.get_legend_handles_labels()[0]:
            a.legend(frameon=False)
    return fig, {**d1, **d2}


def _plot_dynamics(study: ConvergenceStudy):
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(7.2, 3.0), constrained_layout=True)
    rows = [r for r in study.dynamics if r["note"] != "reference"]
    data = {}
    for sc, mk in (("step", "o-"), ("fall", "s--")):
        for model in ("CP", "chain"):
            rr = sorted((r for r in rows if r["scenario"] == sc and r["model"] == model),
                        key=lambda r: r["resolution"])
            if not rr:
                continue
            x = np.array([r["resolution"] for r in rr], dtype=float)
            for a, key in ((ax[0], "error_pre_snap"), (ax[1], "snap_time_error")):
                y = np.array([_num(r[key]) for r in rr])
                ok = np.isfinite(y) & (y > 0)
                if ok.any():
                    a.loglog(x[ok], y[ok], mk, color=_COLORS[model], ms=3.5, label=f"{model}, {sc}")
                    data[f"{model}_{sc}_{key}"] = np.column_stack([x, y])
    ref = study.reference
    title = "; ".join(f"{sc}: vs {_label(v['model'], v['resolution'])}"
                      + (", h -> 0" if v.get("time_corrected") else "")
                      + ("" if v.get("converged") else " (not converged)")
                      for sc, v in ref.items() if v.get("model")) or "no reference"
    ax[0].set(xlabel="resolution (n or N)", ylabel="tip error before the snap [m]", title=title)
    ax[0].axhline(TIP_TOLERANCE, color="k", lw=0.5, ls="--")
    ax[1].set(xlabel="resolution (n or N)", ylabel="snap time error [s]", title="snap time (step)")
    for a in ax:
        a.grid(alpha=0.3, which="both")
        if a.get_legend_handles_labels()[0]:
            a.legend(frameon=False)
    return fig, data


def _plot_pareto(study: ConvergenceStudy):
    from matplotlib.ticker import NullFormatter

    plt = _plt()
    measures = [m for m in dict.fromkeys(r["measure"] for r in study.pareto)
                if m in ("theta_star dm=0", "statics tip", "step tip before the snap", "fall tip before the snap")]
    k = max(len(measures), 1)
    fig, ax = plt.subplots(1, k, figsize=(2.6 * k, 2.8), constrained_layout=True, squeeze=False)
    data = {}
    for a, m in zip(ax[0], measures):
        rows = [r for r in study.pareto if r["measure"] == m]
        for model in ("CP", "SP", "chain"):
            rr = [r for r in rows if r["model"] == model and _num(r["error"]) > 0 and _num(r["cost"]) > 0]
            if not rr:
                continue
            c = np.array([r["cost"] for r in rr])
            e = np.array([r["error"] for r in rr])
            a.loglog(c, e, "o", color=_COLORS[model], ms=3.5, mfc="none", label=model)
            for r in rr:
                a.annotate(str(int(r["resolution"])), (r["cost"], r["error"]), fontsize=5, xytext=(2, 2),
                           textcoords="offset points")
            data[f"{m}_{model}"] = np.column_stack([c, e])
        front = sorted((r for r in rows if r["pareto"] and _num(r["error"]) > 0), key=lambda r: r["cost"])
        if front:
            a.loglog([r["cost"] for r in front], [r["error"] for r in front], "k-", lw=0.7, label="Pareto front")
        unit = rows[0]["error_unit"] if rows else ""
        a.axhline(ANGLE_TOLERANCE if unit == "rad" else TIP_TOLERANCE, color="k", lw=0.5, ls="--")
        a.set(xlabel=f"cost [{rows[0]['cost_unit'] if rows else ''}]", ylabel=f"error [{unit}]", title=m)
        a.xaxis.set_minor_formatter(NullFormatter())
        a.grid(alpha=0.3, which="both")
        if a.get_legend_handles_labels()[0]:
            a.legend(frameon=False)
    return fig, data
