"""Transfer studies: run what was designed on one model against a list of plants, in one call.

:func:`transfer_study` takes a design (controllers by name or factory, the design model, a
reference or a pick-and-place plan, gains, ``x0``, ``t_final``, the control period) and a list of
plants (:mod:`rsip.transfer.plants`), runs every (plant, controller) pair with :func:`rsip.simulate`
and returns a :class:`TransferStudy`: one row (a dict, keys :data:`ROW_KEYS`) per pair.

Row quantities:

* ``base_error_max``: the largest ``|theta_r - theta_rd|`` from 1 s after the reference's last
  breakpoint (its last jump, ``reference.breakpoints``) to the end, or after the first second for
  a smooth reference (:func:`error_window_start`). The error at a jump equals the jump for every
  controller, so the transient of the first second after it does not count.
* ``base_error_final``: ``|theta_r - theta_rd|`` at the last sample.
* ``snapped``, ``snap_time``: whether :func:`rsip.planning.detect_snaps` finds a snap (for a plan:
  one after the grasp, ``t >= plan.t_act``, as :class:`rsip.planning.PickPlaceResult` counts it) and
  the first one's time [s]; ``final_branch``: the snap detector's branch label at the end (``+1`` /
  ``-1``: the sign of ``theta_0`` with hysteresis, :func:`rsip.planning.snap.branch_labels`; 0:
  never left the band around the straight rod).
* ``place_error``: for a plan, the final tip distance to the planned place point [m]; None otherwise.
* ``peak_torque``: the largest applied ``|tau|`` [N m].
* ``failed``, ``failure_time``, ``failure_reason``: a run that diverges (:class:`SimulationError`,
  :class:`NumericalError`, another ``ArithmeticError``, or a non-finite sample) is a row with
  ``failed = True``, the time [s] and the reason; the other quantities are then those of the part
  computed before the failure (None where it is too short). The study never stops at a failure.
* ``plan``: the plan's label for a pick-and-place task, None for a reference.
* ``n_links`` (chains; None for CP/SP), ``J_r``, ``rho``, ``dm``: the plant's; ``wall_s``: the run's
  wall time [s].
"""

from __future__ import annotations

import inspect
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rsip.errors import NumericalError, SimulationError
from rsip.params import validate_range
from rsip.transfer.controllers import Design, resolve_controllers, unique_labels
from rsip.transfer.plants import PlantSpec, parse_plants

__all__ = ["PLAN_NAMES", "ROW_KEYS", "TransferStudy", "error_window_start", "run_metrics", "transfer_study"]

ROW_KEYS: tuple[str, ...] = (
    "plant", "controller", "plan", "n_links", "J_r", "rho", "dm", "base_error_max", "base_error_final", "snapped",
    "snap_time", "final_branch", "place_error", "peak_torque", "failed", "failure_time", "failure_reason",
    "wall_s",
)
"""The keys of every row, in CSV column order."""

SETTLE = 1.0
"""[s] after the reference's last breakpoint (or the start) before the base error counts."""

MAX_SAVED_VALUES = 2_000_000
""":meth:`TransferStudy.save` writes the trajectories (``t, theta_r, theta_rd, theta_0, tau`` per
row) only if they hold at most this many numbers in all (~16 MB before compression)."""

DEFAULT_KNOWN = ("J_r", "tau_max")


def error_window_start(reference, t0: float = 0.0) -> float:
    """When the base error starts to count [s]: :data:`SETTLE` after the last of the reference's
    ``breakpoints`` (after ``t0`` for a reference without any)."""
    bps = [float(b) for b in getattr(reference, "breakpoints", ()) or ()]
    return (max(bps) if bps else float(t0)) + SETTLE


def _opt(x) -> float | None:
    """A finite float, or None (JSON- and CSV-friendly 'not defined')."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def run_metrics(traj, reference, *, t0: float = 0.0, place_point=None, t_act: float | None = None) -> dict:
    """The row quantities of one trajectory (see the module documentation): ``base_error_max``,
    ``base_error_final``, ``snapped``, ``snap_time``, ``final_branch``, ``place_error``,
    ``peak_torque`` (None where the trajectory is too short to define them)."""
    from rsip.planning import detect_snaps
    from rsip.planning.snap import branch_labels

    t = np.asarray(traj.t, dtype=float)
    out = dict.fromkeys(("base_error_max", "base_error_final", "snap_time", "final_branch", "place_error",
                         "peak_torque"))
    out["snapped"] = False
    if len(t) == 0:
        return out
    q = np.asarray(traj.q, dtype=float)
    th_d = np.asarray(reference(t)[0], dtype=float).reshape(-1)
    err = np.abs(q[:, 0] - th_d)
    start = error_window_start(reference, t0)
    win = t >= start - 1e-9 * max(1.0, abs(start))
    if np.any(win):
        out["base_error_max"] = _opt(np.max(err[win]))
    out["base_error_final"] = _opt(err[-1])
    tau = np.asarray(traj.tau, dtype=float)
    if tau.size:
        out["peak_torque"] = _opt(np.max(np.abs(tau)))
    lab = branch_labels(q[:, 1])
    out["final_branch"] = int(lab[-1])
    if len(t) >= 3 and np.all(np.isfinite(q)):
        snaps = [s for s in detect_snaps(traj) if t_act is None or s.time >= t_act]
        if snaps:
            out["snapped"], out["snap_time"] = True, float(snaps[0].time)
    if place_point is not None:
        out["place_error"] = _opt(np.linalg.norm(np.asarray(traj.tip)[-1] - np.asarray(place_point, dtype=float)))
    return out


def _first_nonfinite(traj) -> float | None:
    q = np.concatenate([np.asarray(traj.q, dtype=float), np.asarray(traj.qd, dtype=float)], axis=1)
    bad = ~np.all(np.isfinite(q), axis=1)
    if not np.any(bad):
        return None
    return float(np.asarray(traj.t)[int(np.argmax(bad))])


def _truncate(traj, n: int):
    """The first ``n`` samples of ``traj`` (the finite part of a run that went non-finite)."""
    import dataclasses

    kw = {}
    for f in dataclasses.fields(traj):
        v = getattr(traj, f.name)
        kw[f.name] = v[:n] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == len(traj.t) else v
    return type(traj)(**kw)


# --- the result ---------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TransferStudy:
    """The result of :func:`transfer_study`.

    Attributes:
      rows: one dict per (plant, controller) pair, keys :data:`ROW_KEYS` (module documentation).
      meta: the design (controllers, model, reference, gains, ``t_final``, ``control_period``, ...).
      trajectories: per row, ``{"t", "theta_r", "theta_rd", "theta_0", "tau"}`` arrays ``(nt,)``
        (the part before a failure), or None where not kept.
    """

    rows: list[dict]
    meta: dict = field(default_factory=dict)
    trajectories: list[dict | None] = field(default_factory=list)

    def row(self, plant: str, controller: str, plan: str | None = None) -> dict:
        """The row of ``plant`` (its spec text, canonical or not), ``controller`` (its label) and
        ``plan`` (its label; None: any, if only one matches)."""
        from rsip.transfer.plants import parse_plant

        key = str(parse_plant(plant))
        found = [r for r in self.rows if r["plant"] == key and r["controller"] == controller
                 and (plan is None or r["plan"] == plan)]
        if len(found) == 1:
            return found[0]
        raise KeyError(f"{len(found)} rows for plant {key!r}, controller {controller!r}, plan {plan!r}; rows: "
                       + ", ".join(f"{r['plant']}/{_label(r)}" for r in self.rows))

    # --- files ----------------------------------------------------------------------------------
    def to_csv(self, path) -> Path:
        """The rows as CSV (columns :data:`ROW_KEYS`; None is an empty cell), written atomically."""
        from rsip.io import atomic_write_csv

        return atomic_write_csv(path, ROW_KEYS, ([r.get(k) for k in ROW_KEYS] for r in self.rows))

    def _n_values(self) -> int:
        return sum(sum(np.size(v) for v in tr.values()) for tr in self.trajectories if tr)

    def save(self, folder) -> list[Path]:
        """Write ``transfer.json`` (meta and rows), ``transfer.csv`` and, if the trajectories are
        small (:data:`MAX_SAVED_VALUES`), ``transfer_trajectories.npz`` into ``folder`` (created if
        needed); every file atomically. Returns the paths written."""
        from rsip.io import atomic_write_json, save_npz

        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        kept = any(self.trajectories) and self._n_values() <= MAX_SAVED_VALUES
        meta = {**self.meta, "trajectories_saved": bool(kept)}
        paths = [atomic_write_json(out / "transfer.json", {"meta": meta, "rows": self.rows}, indent=2),
                 self.to_csv(out / "transfer.csv")]
        if kept:
            arrays = {f"{i}/{k}": v for i, tr in enumerate(self.trajectories) if tr for k, v in tr.items()}
            paths.append(save_npz(out / "transfer_trajectories.npz", arrays, {"n_rows": len(self.rows)}))
        return paths

    @classmethod
    def load(cls, folder) -> TransferStudy:
        """Read a study written by :meth:`save` (``ValueError`` naming a missing or foreign file)."""
        import json

        from rsip.io import load_npz

        folder = Path(folder)
        path = folder / "transfer.json"
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"cannot read transfer study {path}: {exc}") from None
        if not isinstance(data, dict) or not isinstance(data.get("rows"), list):
            raise ValueError(f"{path} is not a transfer study (no 'rows' list)")
        rows = data["rows"]
        for i, r in enumerate(rows):
            missing = [k for k in ROW_KEYS if k not in r]
            if missing:
                raise ValueError(f"{path}: row {i} lacks {missing}")
        trajs: list[dict | None] = [None] * len(rows)
        npz = folder / "transfer_trajectories.npz"
        if data.get("meta", {}).get("trajectories_saved") and npz.exists():
            arrays, _ = load_npz(npz)
            for key, v in arrays.items():
                i, k = key.split("/", 1)
                if trajs[int(i)] is None:
                    trajs[int(i)] = {}
                trajs[int(i)][k] = v
        return cls(rows=rows, meta=data.get("meta", {}), trajectories=trajs)

    # --- text and figures -----------------------------------------------------------------------
    def table(self) -> str:
        """A plain-text table of the rows (for the command line)."""
        head = ("plant", "controller", "err max", "err final", "snap", "branch", "place", "peak tau", "status")
        lines = [head]
        for r in self.rows:
            status = (f"FAILED at {r['failure_time']:.3g} s" if r["failure_time"] is not None else "FAILED") \
                if r["failed"] else "ok"
            lines.append((r["plant"], _label(r), _g(r["base_error_max"]), _g(r["base_error_final"]),
                          _g(r["snap_time"]) if r["snapped"] else "no", _g(r["final_branch"]),
                          "-" if r["place_error"] is None else f"{1e3 * r['place_error']:.3g} mm",
                          _g(r["peak_torque"]), status))
        w = [max(len(str(x[i])) for x in lines) for i in range(len(head))]
        return "\n".join("  ".join(str(c).ljust(w[i]) for i, c in enumerate(x)).rstrip() for x in lines)

    def plot(self, path=None, *, ax=None, x: str | None = None):
        """``base_error_max`` against the chain's number of links (``x = "n_links"``) and against the
        hub inertia (``x = "J_r"``), one line per controller (and per plant family); CP and SP rows
        as horizontal lines on the N panel; failed runs as crosses at the top with their time.

        ``path``: also save it there (``.png`` and ``.pdf`` beside each other, atomically; a path
        with a suffix writes that format only). ``ax`` (or an Axes as the first argument): draw one
        panel into it (``x`` default ``"n_links"``); otherwise a new figure with both panels (or
        the one ``x`` names).
        Returns the figure (never shows it)."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        if ax is None and isinstance(path, matplotlib.axes.Axes):  # plot(ax): "path or ax"
            path, ax = None, path
        panels = ("n_links", "J_r") if x is None else (x,)
        for p in panels:
            if p not in ("n_links", "J_r"):
                raise ValueError(f"x must be 'n_links', 'J_r' or None (both), got {x!r}")
        with plt.rc_context({"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 6.5,
                             "xtick.labelsize": 7, "ytick.labelsize": 7, "lines.linewidth": 1.1}):
            if ax is not None:
                panels = panels[:1]
                axes, fig = [ax], ax.figure
            else:
                fig, axs = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 2.9), constrained_layout=True,
                                        squeeze=False)
                axes = list(axs[0])
            for a, p in zip(axes, panels):
                (_panel_n if p == "n_links" else _panel_jr)(a, self.rows)
        if path is not None:
            _save_figure(fig, Path(path))
        return fig


def _label(r: dict) -> str:
    """The controller, with the plan's label when the row ran a plan."""
    return r["controller"] if r.get("plan") is None else f"{r['controller']} ({r['plan']} plan)"


def _g(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, (bool, int)):
        return str(v)
    return f"{v:.3g}"


_CTRL_STYLE = {"exact": ("k", "o"), "paper": ("C3", "s"), "robust": ("C2", "^")}


def _style(label: str, i: int) -> tuple[str, str]:
    return _CTRL_STYLE.get(label, (f"C{4 + i % 6}", "D"))


def _plant_key(r: dict) -> str:
    """The plant without ``J_r`` (the family a J_r sweep runs over)."""
    from rsip.transfer.plants import parse_plant

    s = parse_plant(r["plant"])
    return str(PlantSpec(s.kind, s.n_links, tuple((k, v) for k, v in s.overrides if k != "J_r")))


def _mark_failures(ax, xs, rows, color, marker_label):
    fx = [x for x, r in zip(xs, rows) if r["failed"]]
    if not fx:
        return
    ax.plot(fx, [0.96] * len(fx), "x", color=color, ms=6, mew=1.4, transform=ax.get_xaxis_transform(),
            clip_on=False, label=marker_label)
    for x, r in zip(xs, rows):
        if r["failed"] and r["failure_time"] is not None:
            ax.annotate(f"{r['failure_time']:.3g} s", (x, 0.96), xycoords=ax.get_xaxis_transform(),
                        textcoords="offset points", xytext=(0, -10), ha="center", fontsize=5.5, color=color)


def _finite_y(rows):
    return [r["base_error_max"] if r["base_error_max"] is not None else np.nan for r in rows]


def _variant(r: dict) -> str:
    """A chain row's overrides other than ``J_r`` as text (``""`` for the design's parameters)."""
    from rsip.transfer.plants import parse_plant

    return ":".join(f"{k}={v:g}" for k, v in parse_plant(r["plant"]).overrides if k != "J_r")


def _panel_n(ax, rows):
    ctrls = list(dict.fromkeys(_label(r) for r in rows))
    chain = [r for r in rows if r["n_links"] is not None and not r["J_r"]]
    any_data = False
    for i, c in enumerate(ctrls):
        color, marker = _style(c, i)
        mine = [r for r in chain if _label(r) == c]
        for j, fam in enumerate(dict.fromkeys(_variant(r) for r in mine)):
            rs = sorted((r for r in mine if _variant(r) == fam), key=lambda r: r["n_links"])
            ok = [r for r in rs if not r["failed"]]
            ax.plot([r["n_links"] for r in ok], _finite_y(ok), ["-", "--", ":", "-."][j % 4], color=color,
                    marker=marker, ms=4, label=f"{c}, chain" + (f" ({fam})" if fam else ""))
            _mark_failures(ax, [r["n_links"] for r in rs], rs, color, None)
            any_data = True
        for r in rows:
            if r["n_links"] is None and _label(r) == c and not r["J_r"] and not r["failed"] \
                    and r["base_error_max"] is not None:
                ax.axhline(r["base_error_max"], color=color, ls="--" if r["plant"].startswith("CP") else ":",
                           lw=0.8, label=f"{c}, {r['plant']}")
                any_data = True
    if any(r["failed"] for r in chain):
        ax.plot([], [], "x", color="0.3", label="diverged (at time)")
    ns = sorted({r["n_links"] for r in chain})
    if ns:  # N roughly doubles from one chain to the next: a log axis spaces them evenly
        ax.set_xscale("log")
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
        ax.set_xlim(ns[0] / 1.25, ns[-1] * 1.25)
    ax.set(xlabel="chain links N", ylabel=r"max $|\theta_r - \theta_{rd}|$ after settling [rad]",
           title="base error vs N")
    _log_y(ax, any_data)


def _panel_jr(ax, rows):
    ctrls = list(dict.fromkeys(_label(r) for r in rows))
    fams = list(dict.fromkeys(_plant_key(r) for r in rows))
    lines = 0
    for i, c in enumerate(ctrls):
        color, marker = _style(c, i)
        j = 0
        for fam in fams:
            rs = sorted((r for r in rows if _label(r) == c and _plant_key(r) == fam),
                        key=lambda r: r["J_r"] or 0.0)
            if len({r["J_r"] or 0.0 for r in rs}) < 2:
                continue  # a J_r sweep needs two values
            xs = [r["J_r"] or 0.0 for r in rs]
            ok = [r for r in rs if not r["failed"]]
            ax.plot([r["J_r"] or 0.0 for r in ok], _finite_y(ok), ["-", "--", ":", "-."][j % 4], color=color,
                    marker=marker, ms=4, label=f"{c}, {fam}")
            j += 1
            _mark_failures(ax, xs, rs, color, None)
            lines += 1
    ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlim(left=0.0)
    ax.set(xlabel=r"hub inertia $J_r$ [kg m$^2$]", ylabel=r"max $|\theta_r - \theta_{rd}|$ after settling [rad]",
           title=r"base error vs $J_r$")
    _log_y(ax, lines > 0)


def _log_y(ax, any_data: bool):
    if any_data:
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(frameon=False, loc="best")
    else:
        ax.text(0.5, 0.5, "no rows for this panel", ha="center", va="center", transform=ax.transAxes,
                color="0.4")


def _save_figure(fig, path: Path) -> list[Path]:
    from rsip.io import atomic_path

    formats = [path.suffix.lstrip(".")] if path.suffix else ["png", "pdf"]
    stem = path.with_suffix("") if path.suffix else path
    out = []
    for fmt in formats:
        p = Path(f"{stem}.{fmt}")
        with atomic_path(p) as tmp:
            fig.savefig(tmp, format=fmt, dpi=200)
        out.append(p)
    return out


# --- the study ------------------------------------------------------------------------------------
def _simulate_accepts(name: str) -> bool:
    from rsip.simulate import simulate

    return name in inspect.signature(simulate).parameters


def _gains(kp, kd, scn) -> tuple[float, float]:
    from rsip.control.pfl import lqr_gains

    if (kp is None) != (kd is None):
        raise ValueError("give both kp and kd, or neither (then the scenario's gains, or Fig. 5's)")
    if kp is not None:
        return (validate_range("kp", kp, lo=0.0, lo_open=True, hi=1e8), validate_range("kd", kd, lo=0.0, hi=1e8))
    c = scn.controller_options() if scn is not None else {"Q": np.array([100.0, 1.0]), "R": 1.0}
    if "kp" in c and "kd" in c:
        return float(c["kp"]), float(c["kd"])
    return lqr_gains(c.get("Q"), c.get("R", 1.0))


def _design_model(model, overrides: dict, cache: dict):
    """``model`` with the plant's known parameters (``overrides``) applied: ``type(model)(params)``."""
    key = tuple(sorted(overrides.items()))
    if not overrides or all(getattr(model.params, k) == v for k, v in overrides.items()):
        return model
    if key not in cache:
        cache[key] = type(model)(model.params.replace(**overrides))
    return cache[key]


def _say(progress, msg: str) -> None:
    if progress is True:
        print(msg, file=sys.stderr, flush=True)
    elif callable(progress):
        progress(msg)


PLAN_NAMES = ("model", "calibrated")
"""Plans by name: ``"model"``, the scenario's pick-and-place plan made on the design model (the
same on every plant); ``"calibrated"``, that plan re-made on each plant from what can be measured
there (:func:`rsip.planning.calibrate.calibrated_plan`)."""


def _is_plan(p) -> bool:
    return all(hasattr(p, a) for a in ("reference", "x0", "t_final", "place_point", "t_act"))


def _resolve_plans(plan, scn, model) -> list[tuple[str, Callable[[Any], Any]]]:
    """``[(label, plan_for(plant))]`` from ``plan`` (None: no plan; a plan, a name of
    :data:`PLAN_NAMES`, a callable ``plan(plant)``, or a list or dict of them)."""
    if plan is None:
        return []
    items = list(plan.items()) if isinstance(plan, Mapping) else [
        (None, p) for p in (plan if isinstance(plan, (list, tuple)) else [plan])]
    if not items:
        raise ValueError(f"plan: give at least one (a PickPlacePlan, a callable, or {', '.join(PLAN_NAMES)})")
    made: dict = {}

    def model_plan():
        if "plan" not in made:
            if scn is None or scn.kind != "pick_place":
                raise ValueError("plan 'model' and 'calibrated' need a pick_place scenario (e.g. scenario='pick_place')")
            made["plan"] = scn.plan(model)
        return made["plan"]

    out = []
    for label, p in items:
        if isinstance(p, str):
            if p not in PLAN_NAMES:
                raise ValueError(f"unknown plan {p!r}; valid: {', '.join(PLAN_NAMES)} (or a PickPlacePlan, or a "
                                 "callable plan(plant) -> PickPlacePlan)")
            model_plan()  # made now: a planning error is an error of the arguments, before any run
            if p == "model":
                out.append((label or p, lambda plant: model_plan()))
            else:
                calibrated = _calibrated_plan()
                out.append((label or p, lambda plant, f=calibrated: f(model_plan(), plant)))
        elif _is_plan(p):
            out.append((label or "plan", lambda plant, p=p: p))
        elif callable(p):
            out.append((label or getattr(p, "__name__", "plan"), p))
        else:
            raise ValueError(f"plan {label or p!r}: must be a PickPlacePlan, a callable plan(plant) -> PickPlacePlan "
                             f"or one of {', '.join(PLAN_NAMES)}; got {type(p).__name__}")
    return unique_labels(out, "plans")


def _calibrated_plan():
    import importlib
    import importlib.util

    if importlib.util.find_spec("rsip.planning.calibrate") is None:
        raise ValueError("plan 'calibrated' needs rsip.planning.calibrate, which this version of rsip does not have")
    return importlib.import_module("rsip.planning.calibrate").calibrated_plan


def _tasks(plans, plant, reference, x0, t_final):
    """``(plan label, reference, payload, x0, t_final, place point, t_act)`` of each task on ``plant``."""
    if not plans:
        return [(None, reference, None, x0, t_final, None, None)]
    out = []
    for label, plan_for in plans:
        p = plan_for(plant)
        if not _is_plan(p):
            raise ValueError(f"plan {label!r} gave {type(p).__name__} for {plant!r}, not a PickPlacePlan")
        out.append((label, p.reference, getattr(p, "payload", None),
                    np.asarray(p.x0, dtype=float) if x0 is None else x0,
                    float(p.t_final) if t_final is None else t_final, np.asarray(p.place_point, dtype=float),
                    float(p.t_act)))
    return out


def transfer_study(
    plants: Sequence[str | PlantSpec] | str,
    *,
    controllers: str | Callable | Sequence | Mapping = ("exact", "paper"),
    controller: str | Callable | None = None,
    scenario=None,
    model=None,
    reference=None,
    plan=None,
    kp: float | None = None,
    kd: float | None = None,
    x0=None,
    t_final: float | None = None,
    control_period: float | None = None,
    measurement=None,
    known: Sequence[str] = DEFAULT_KNOWN,
    dt_out: float = 0.01,
    keep_trajectories: bool = True,
    progress: bool | Callable[[str], None] = False,
) -> TransferStudy:
    """Run each controller, designed on ``model``, on each plant; one row per (plant, controller).

    Args:
      plants: plant specs (:mod:`rsip.transfer.plants`: ``"CP"``, ``"SP"``, ``"chain:21"``,
        ``"chain:41:J_r=0.01"``, ...), a list or one comma-separated string. Each plant is the
        design model's parameters with the spec's overrides.
      controllers: names of :data:`rsip.transfer.CONTROLLERS` (``"exact"``, ``"paper"``,
        ``"robust"``), callables ``factory(plant) -> controller``, a list of them, or a dict
        ``{label: name or factory}`` (the row's ``controller`` is the label, else the name).
      controller: one controller (a name or a factory), the same as ``controllers=[controller]``.
      scenario: a :class:`rsip.scenario.Scenario` or a scenario name/path (``"fig5_step"``,
        ``"fig5_arctan"``, ``"pick_place"``): the design model's parameters, the reference (or the
        plan, for a ``pick_place`` scenario), the gains, ``x0`` and ``t_final``, each overridden by
        the arguments below. Default ``"fig5_step"`` unless ``reference`` or ``plan`` is given.
      model: the design model (dynamics contract, CP or SP); default the scenario's (CP).
      reference: ``ref(t) -> (th, thd, thdd)`` (:mod:`rsip.references`) instead of the scenario's.
      plan: a :class:`rsip.planning.PickPlacePlan` (its reference, payload, ``x0``, ``t_final`` and
        place point), a callable ``plan(plant) -> PickPlacePlan`` (a plan made per plant), a name of
        :data:`PLAN_NAMES` (``"model"``: the pick_place scenario's plan on the design model;
        ``"calibrated"``: that plan re-made on each plant), or a list or dict ``{label: ...}`` of
        them (each row's ``plan`` is the label); default ``"model"`` for a pick_place scenario;
        not with ``reference``.
      kp, kd: outer-loop gains (both or neither; default the scenario's, or Fig. 5's LQR gains).
      x0: initial state ``[q, qd]`` of the design model's coordinates ``(2 nq,)`` (a chain samples
        that shape); default the plan's or the scenario's initial state, or (a reference without a
        scenario) Fig. 5's: at rest on the ``theta_0 < 0`` stable equilibrium at ``theta_rd(0)``.
      t_final: end time [s]; default the plan's or the scenario's.
      control_period: zero-order hold of every controller's output [s] (``rsip.simulate``'s
        ``control_period``); None: the plant's default.
      measurement: what controllers on a chain see (``rsip.mujoco.Measurement``); chains only.
      known: Params fields of a plant spec that the designer knows (motor data): they are applied to
        the design model too for that plant's rows (default ``("J_r", "tau_max")``); other
        overrides (``rho``, ``dm``, ...) are unknown to the design.
      dt_out: output interval [s].
      keep_trajectories: keep ``t, theta_r, theta_rd, theta_0, tau`` per row in the result.
      progress: True prints one line per run to stderr; a callable gets that line.

    Returns:
      :class:`TransferStudy`. A run that diverges is a failed row, never an exception; bad
      arguments (plant specs, controller names, options) raise ``ValueError`` before anything runs.
    """
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params
    from rsip.scenario import Scenario, load_scenario

    specs = parse_plants(plants)
    if controller is not None:
        if controllers != ("exact", "paper"):
            raise ValueError("give either controller (one) or controllers (several), not both")
        controllers = [controller]
    ctrls = resolve_controllers(controllers)
    known = tuple(known)
    bad = [k for k in known if k not in Params.__dataclass_fields__]
    if bad:
        raise ValueError(f"known: {bad} are not Params fields")
    if reference is not None and plan is not None:
        raise ValueError("give either reference or plan, not both")
    if scenario is None and reference is None and plan is None:
        scenario = "fig5_step"
    scn = load_scenario(scenario) if isinstance(scenario, (str, Path)) else scenario
    if scn is not None and not isinstance(scn, Scenario):
        raise ValueError(f"scenario must be a Scenario or a scenario name/path, got {type(scn).__name__}")
    if model is None:
        model = scn.build_model() if scn is not None else CurvatureModel(Params())
    if not hasattr(model, "dynamics_terms") or not hasattr(model, "params"):
        raise ValueError(f"model must be a design model of the dynamics contract (CP, SP), got {type(model).__name__}")
    kp, kd = _gains(kp, kd, scn)
    if plan is None and reference is None and scn is not None and scn.kind == "pick_place":
        plan = "model"
    plans = _resolve_plans(plan, scn, model)
    if reference is None and not plans:
        if scn.kind != "reference":
            raise ValueError(f"{scn.source} is a '{scn.kind}' scenario: give a reference or a plan")
        reference = scn.build_reference()
    if reference is not None and not callable(reference):
        raise ValueError("reference must be a callable ref(t) -> (th, thd, thdd)")
    if x0 is not None:
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (2 * model.nq,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be a finite [q, qd] of shape ({2 * model.nq},), got {x0.shape}")
    elif plan is None:
        if scn is not None and scn.kind == "reference":
            x0 = scn.initial_state(model, reference)
        else:  # Fig. 5's rule: at rest on the theta_0 < 0 stable equilibrium at theta_rd(0)
            from rsip.planning.pick_place import equilibrium_state

            th0 = float(reference(0.0)[0])
            try:
                x0 = equilibrium_state(model, th0, branch=-1)
            except ValueError as exc:
                raise ValueError(f"x0: no default initial state at theta_rd(0) = {th0:g} ({exc}); give x0") from None
    if t_final is None and plan is None:
        t_final = (scn.simulation.get("t_final") if scn is not None else None)
        if t_final is None:
            raise ValueError("t_final: give it (the scenario has no simulation.t_final)")
    if t_final is not None:
        t_final = validate_range("t_final", t_final, lo=0.0, lo_open=True, hi=1e7)
    dt_out = validate_range("dt_out", dt_out, lo=0.0, lo_open=True, hi=1e3)
    sim_extra = {}
    if control_period is not None:
        control_period = validate_range("control_period", control_period, lo=0.0, lo_open=True, hi=1e3)
        if not _simulate_accepts("control_period"):
            raise ValueError("control_period needs rsip.simulate(control_period=), which this version lacks")
        sim_extra["control_period"] = control_period
    if measurement is not None and not _simulate_accepts("measurement"):
        raise ValueError("measurement needs rsip.simulate(measurement=), which this version lacks")

    meta = {
        "controllers": [lab for lab, _ in ctrls],
        "plants": [str(s) for s in specs],
        "design_model": getattr(model, "name", type(model).__name__),
        "design_params": model.params.to_dict(),
        "scenario": None if scn is None else scn.name,
        "reference": repr(reference) if plan is None else "plan",
        "plans": [lab for lab, _ in plans],
        "kp": kp, "kd": kd, "x0": None if x0 is None else x0.tolist(), "t_final": t_final,
        "control_period": control_period, "dt_out": dt_out, "known": list(known),
        "measurement": None if measurement is None else repr(measurement),
        "error_window": f"from {SETTLE:g} s after the reference's last breakpoint (or the start)",
    }
    rows, trajs = [], []
    design_cache: dict = {}
    n_runs = len(specs) * len(ctrls) * max(1, len(plans))
    k = 0
    for spec in specs:
        plant_params = spec.params(model.params)
        plant = spec.build(model.params)
        dmodel = _design_model(model, {kk: v for kk, v in spec.overrides if kk in known}, design_cache)
        for plan_label, ref, payload, x_init, t_end, place, t_act in _tasks(plans, plant, reference, x0, t_final):
            # the horizon on the output grid (a chain runs whole timesteps; dt_out is a multiple of one)
            t_end = round(math.ceil(t_end / dt_out - 1e-9) * dt_out, 12)
            design = Design(model=dmodel, reference=ref, kp=kp, kd=kd)
            for label, build in ctrls:
                k += 1
                row = {"plant": str(spec), "controller": label, "plan": plan_label,
                       "n_links": spec.n_links if spec.is_chain else None,
                       "J_r": plant_params.J_r, "rho": plant_params.rho, "dm": plant_params.dm}
                if spec.is_chain and row["n_links"] is None:
                    row["n_links"] = int(plant.n_links)
                extra = dict(sim_extra)
                if measurement is not None and spec.is_chain:
                    extra["measurement"] = measurement
                row_traj, res = _run_one(plant, build(plant, design), ref, x_init, t_end, payload, dt_out, extra,
                                         place, t_act)
                row.update(res)
                rows.append({kk: row.get(kk) for kk in ROW_KEYS})
                trajs.append(row_traj if keep_trajectories else None)
                status = (f"FAILED at t = {_g(row['failure_time'])} s: {row['failure_reason']}" if row["failed"]
                          else f"base error max {_g(row['base_error_max'])} rad, final {_g(row['base_error_final'])} rad, "
                               f"{'snap at ' + _g(row['snap_time']) + ' s' if row['snapped'] else 'no snap'}"
                               + ("" if row["place_error"] is None else f", place error {1e3 * row['place_error']:.3g} mm"))
                what = label if plan_label is None else f"{label}, plan {plan_label}"
                _say(progress, f"transfer [{k}/{n_runs}] {row['plant']} / {what}: {status} ({row['wall_s']:.1f} s)")
    return TransferStudy(rows=rows, meta=meta, trajectories=trajs)


def _run_one(plant, controller, ref, x0, t_final, payload, dt_out, extra, place, t_act):
    """Simulate one pair; ``(trajectory arrays or None, row quantities)``; divergence is caught."""
    from rsip.simulate import simulate

    failed, t_fail, reason, traj = False, None, None, None
    wall = time.perf_counter()
    try:
        traj = simulate(plant, t_final=t_final, x0=x0, controller=controller, payload=payload, dt_out=dt_out,
                        **extra)
    except SimulationError as exc:
        failed, t_fail, reason, traj = True, float(exc.t), _reason(exc), exc.trajectory
    except (NumericalError, ArithmeticError, np.linalg.LinAlgError) as exc:
        failed, reason = True, _reason(exc)
    wall = time.perf_counter() - wall
    if traj is not None and not failed:
        t_bad = _first_nonfinite(traj)
        if t_bad is not None:
            failed, t_fail, reason = True, t_bad, "non-finite state"
    if traj is not None and failed:
        n_ok = int(np.argmax(~np.all(np.isfinite(np.asarray(traj.q)), axis=1))) \
            if not np.all(np.isfinite(np.asarray(traj.q))) else len(traj.t)
        traj = _truncate(traj, n_ok) if n_ok < len(traj.t) else traj
    res = {"failed": failed, "failure_time": t_fail, "failure_reason": reason, "wall_s": wall}
    arrays = None
    if traj is not None and len(traj.t):
        res.update(run_metrics(traj, ref, t0=float(traj.t[0]), place_point=place, t_act=t_act))
        t = np.asarray(traj.t, dtype=float)
        arrays = {"t": t, "theta_r": np.asarray(traj.q)[:, 0].copy(),
                  "theta_rd": np.asarray(ref(t)[0], dtype=float).reshape(-1),
                  "theta_0": np.asarray(traj.q)[:, 1].copy(),
                  "tau": np.asarray(traj.tau, dtype=float).reshape(len(t), -1)[:, 0].copy()}
    else:
        res.update(dict.fromkeys(("base_error_max", "base_error_final", "snap_time", "final_branch",
                                  "place_error", "peak_torque")))
        res["snapped"] = False
    return arrays, res


def _reason(exc: BaseException) -> str:
    """One line: the exception's class and message (a SimulationError's without its time, which
    the row has in ``failure_time``)."""
    import re

    msg = str(exc)
    if isinstance(exc, SimulationError):
        msg = re.sub(r"^simulation failed at t = [^:]*: ", "", msg)
    return " ".join(f"{type(exc).__name__}: {msg}".split())
