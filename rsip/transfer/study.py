"""Transfer studies: run what was designed on one model against a list of plants, in one call.

:func:`transfer_study` takes a design (controllers by name or factory, the design model, a
reference or a pick-and-place plan, gains, ``x0``, ``t_final``, the control period) and a list of
plants (:mod:`rsip.transfer.plants`), checks every plant, task and controller, then runs every
(plant, controller) pair with :func:`rsip.simulate` and returns a :class:`TransferStudy`: one row
(a dict, keys :data:`ROW_KEYS`) per pair.

Row quantities:

* ``error_window_start``: when the base error starts to count [s]: 1 s (:data:`SETTLE`) after the
  reference's last breakpoint (its last jump, ``reference.breakpoints``), or after the start for a
  smooth reference (:func:`error_window_start`); the window runs to the end of the run. The error
  at a jump equals the jump for every controller, so the transient of the first second after it
  does not count.
* ``base_error_max``, ``base_error_rms``: the largest and the root-mean-square ``|theta_r -
  theta_rd|`` [rad] over the window's samples (the ``dt_out`` grid); None if the run ended before
  the window starts.
* ``base_error_final``: ``|theta_r - theta_rd|`` at the last sample [rad].
* ``tracked``: the run did not fail and ``base_error_final <= tracking_tol`` (a keyword of
  :func:`transfer_study`, default :data:`DEFAULT_TRACKING_TOL` = 0.01 rad). A run that ends far
  from the reference without diverging is not tracked, whatever its status.
* ``snapped``, ``snap_time``, ``snap_times``: whether :func:`rsip.planning.detect_snaps` finds a
  snap (for a plan: one after the grasp, ``t >= plan.t_act``, as
  :class:`rsip.planning.PickPlaceResult` counts it), the first one's time and all of them [s];
  ``final_branch``: the snap detector's branch label at the end (``+1`` / ``-1``: the sign of
  ``theta_0`` with hysteresis, :func:`rsip.planning.snap.branch_labels`; 0: never left the band
  around the straight rod).
* ``place_error``: for a plan, the final tip distance to the planned place point [m]; None otherwise.
* ``peak_torque``: the largest applied ``|tau|`` [N m].
* ``failed``, ``failure_time``, ``failure_reason``: a run that diverges (:class:`SimulationError`,
  :class:`NumericalError`, another ``ArithmeticError``, or a non-finite sample) is a row with
  ``failed = True``, the time [s] and the reason; the other quantities are then those of the part
  computed before the failure (None where it is too short). The study never stops at a failure.
* ``plan``: the plan's label for a pick-and-place task, None for a reference.
* ``n_links`` (chains; None for CP/SP), ``J_r``, ``rho``, ``dm``: the plant's; ``known``: the
  plant's overrides that the designer knew (the ``known`` fields it overrides, applied to the
  design model for its rows), a list of field names; ``wall_s``: the run's wall time [s].

Files (:meth:`TransferStudy.save`): ``transfer.json`` (strict JSON: a non-finite number is written
as the string ``"inf"``, ``"-inf"`` or ``"nan"`` and read back as the float), ``transfer.csv`` and
``transfer_trajectories.npz``, staged and moved into the folder together
(:func:`staged_outputs`): a save that fails leaves the folder as it was.
"""

from __future__ import annotations

import contextlib
import inspect
import json
import math
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rsip.control.base import paper_coordinates, plant_state
from rsip.errors import NumericalError, SimulationError
from rsip.params import validate_range
from rsip.progress import ProgressArg, check_progress, reporter
from rsip.transfer.controllers import Design, resolve_controllers, unique_labels
from rsip.transfer.plants import PlantSpec, parse_plants

__all__ = [
    "DATA_FILES",
    "DEFAULT_TRACKING_TOL",
    "FIGURE_FILES",
    "PLAN_NAMES",
    "PLOT_AXES",
    "ROW_KEYS",
    "TransferStudy",
    "error_window_start",
    "run_metrics",
    "staged_outputs",
    "transfer_study",
]

ROW_KEYS: tuple[str, ...] = (
    "plant", "controller", "plan", "n_links", "J_r", "rho", "dm", "known", "error_window_start",
    "base_error_max", "base_error_final", "base_error_rms", "tracked", "snapped", "snap_time", "snap_times",
    "final_branch", "place_error", "peak_torque", "failed", "failure_time", "failure_reason", "wall_s",
)
"""The keys of every row, in CSV column order."""

SETTLE = 1.0
"""[s] after the reference's last breakpoint (or the start) before the base error counts."""

DEFAULT_TRACKING_TOL = 1e-2
"""[rad] the largest final base error of a run that counts as ``tracked`` (0.57 degrees)."""

MAX_SAVED_VALUES = 2_000_000
""":meth:`TransferStudy.save` writes the trajectories (``t, theta_r, theta_rd, theta_0, tau`` per
row) only if they hold at most this many numbers in all (~16 MB before compression)."""

DEFAULT_KNOWN = ("J_r", "tau_max")

DATA_FILES = ("transfer.json", "transfer.csv", "transfer_trajectories.npz")
"""The files :meth:`TransferStudy.save` manages in its folder."""

FIGURE_FILES = ("transfer.png", "transfer.pdf")
"""The figure files of ``rsip transfer`` (:meth:`TransferStudy.plot` with ``path=folder / "transfer"``)."""

PLOT_AXES = ("n_links", "J_r", "plant")
"""The panels :meth:`TransferStudy.plot` can draw: the error against the chain's number of links,
against the hub inertia, or per plant."""

TRAJECTORY_KEYS = ("t", "theta_r", "theta_rd", "theta_0", "tau")

_BOOL_KEYS = ("tracked", "snapped", "failed")
_NUMBER_KEYS = ("J_r", "rho", "dm", "error_window_start", "base_error_max", "base_error_final", "base_error_rms",
                "snap_time", "place_error", "peak_torque", "failure_time", "wall_s")
_INT_KEYS = ("n_links", "final_branch")
_TEXT_KEYS = ("plan", "failure_reason")  # str or None; plant and controller: str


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


_METRIC_KEYS = ("base_error_max", "base_error_final", "base_error_rms", "snap_time", "final_branch", "place_error",
                "peak_torque")


def run_metrics(traj, reference, *, t0: float = 0.0, place_point=None, t_act: float | None = None) -> dict:
    """The row quantities of one trajectory (see the module documentation): ``error_window_start``,
    ``base_error_max``, ``base_error_final``, ``base_error_rms``, ``snapped``, ``snap_time``,
    ``snap_times``, ``final_branch``, ``place_error``, ``peak_torque`` (None where the trajectory is
    too short to define them)."""
    from rsip.planning import detect_snaps
    from rsip.planning.snap import branch_labels

    t = np.asarray(traj.t, dtype=float)
    start = error_window_start(reference, t0)
    out: dict[str, Any] = dict.fromkeys(_METRIC_KEYS)
    out.update(error_window_start=start, snapped=False, snap_times=[])
    if len(t) == 0:
        return out
    q = np.asarray(traj.q, dtype=float)
    th_d = np.asarray(reference(t)[0], dtype=float).reshape(-1)
    err = np.abs(q[:, 0] - th_d)
    win = t >= start - 1e-9 * max(1.0, abs(start))
    if np.any(win):
        out["base_error_max"] = _opt(np.max(err[win]))
        out["base_error_rms"] = _opt(np.sqrt(np.mean(err[win] ** 2)))
    out["base_error_final"] = _opt(err[-1])
    tau = np.asarray(traj.tau, dtype=float)
    if tau.size:
        out["peak_torque"] = _opt(np.max(np.abs(tau)))
    lab = branch_labels(q[:, 1])
    out["final_branch"] = int(lab[-1])
    if len(t) >= 3 and np.all(np.isfinite(q)):
        times = [float(s.time) for s in detect_snaps(traj) if t_act is None or s.time >= t_act]
        if times:
            out.update(snapped=True, snap_time=times[0], snap_times=times)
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


# --- files ----------------------------------------------------------------------------------------
_NONFINITE_TEXT = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _json_safe(obj):
    """``obj`` with every non-finite float as the string ``"inf"``, ``"-inf"`` or ``"nan"`` (JSON
    has no such numbers) and numpy values as Python ones."""
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if math.isfinite(v):
            return v
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return obj


def _number_back(v):
    """A number written by :func:`_json_safe` (``"inf"`` and the like as floats), other values as they are."""
    return _NONFINITE_TEXT.get(v, v) if isinstance(v, str) else v


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


_STAGING_PREFIX = ".transfer-staging."
_STAGING_NAME = re.compile(r"^\.transfer-staging\.(?P<pid>\d+)\.")


def _remove_dead_staging(folder: Path) -> None:
    """Remove the staging folders of writers that were killed (their process is gone)."""
    for p in folder.glob(_STAGING_PREFIX + "*"):
        m = _STAGING_NAME.match(p.name)
        if m and p.is_dir() and not p.is_symlink() and not _alive(int(m["pid"])):
            shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def staged_outputs(folder, names: Sequence[str]) -> Iterator[Path]:
    """Write a set of files into ``folder`` together: yield a staging folder (inside ``folder``,
    so that the final moves are renames); on a clean exit move the files of ``names`` found there
    into ``folder``, and remove from ``folder`` those of ``names`` that were not staged (a previous
    run's, which would no longer match the new ones). On an exception, ``KeyboardInterrupt``
    included, or a failed move, ``folder`` is left as it was (the old files put back) and the
    staging folder is removed.

    ``folder`` is created if needed. Each file is put in place through :func:`rsip.io.atomic_path`,
    so a caller that records its writes (:func:`rsip.io.recording_writes`) sees them. The staging
    folder of a writer killed outright (SIGKILL) is removed by the next one.
    """
    from rsip.io import atomic_path, interrupts_ignored

    folder = Path(folder)
    names = tuple(names)
    bad = [n for n in names if not n or Path(n).name != n or n.startswith(".")]
    if bad:
        raise ValueError(f"staged_outputs: names must be plain file names, got {bad}")
    folder.mkdir(parents=True, exist_ok=True)
    _remove_dead_staging(folder)
    stage = Path(tempfile.mkdtemp(prefix=f"{_STAGING_PREFIX}{os.getpid()}.", dir=folder))
    try:
        yield stage
        with interrupts_ignored():  # a Ctrl-C must not leave half of the files moved
            old = stage / ".previous"
            old.mkdir()
            moved, placed = [], []
            try:
                for n in names:
                    if (folder / n).is_file() or (folder / n).is_symlink():
                        os.replace(folder / n, old / n)
                        moved.append(n)
                for n in names:
                    if (stage / n).is_file():
                        with atomic_path(folder / n) as tmp:
                            os.replace(stage / n, tmp)
                        placed.append(n)
            except BaseException:
                for n in placed:
                    with contextlib.suppress(OSError):
                        (folder / n).unlink()
                for n in moved:
                    with contextlib.suppress(OSError):
                        os.replace(old / n, folder / n)
                raise
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _row_problem(r, i: int) -> str | None:
    """Why row ``i`` of a loaded study is not a row of :data:`ROW_KEYS` (None: it is)."""
    from rsip.transfer.plants import parse_plant

    if not isinstance(r, dict):
        return f"row {i} is a {type(r).__name__}, not an object"
    missing = [k for k in ROW_KEYS if k not in r]
    if missing:
        return f"row {i} lacks {missing}"

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    for k in ("plant", "controller"):
        if not isinstance(r[k], str):
            return f"row {i}: {k} must be a string, got {r[k]!r}"
    for k in _TEXT_KEYS:
        if r[k] is not None and not isinstance(r[k], str):
            return f"row {i}: {k} must be a string or null, got {r[k]!r}"
    for k in _BOOL_KEYS:
        if not isinstance(r[k], bool):
            return f"row {i}: {k} must be true or false, got {r[k]!r}"
    for k in _NUMBER_KEYS:
        if r[k] is not None and not number(r[k]):
            return f"row {i}: {k} must be a number or null, got {r[k]!r}"
    for k in _INT_KEYS:
        if r[k] is not None and (not isinstance(r[k], int) or isinstance(r[k], bool)):
            return f"row {i}: {k} must be an integer or null, got {r[k]!r}"
    if not isinstance(r["snap_times"], list) or not all(number(v) for v in r["snap_times"]):
        return f"row {i}: snap_times must be a list of numbers, got {r['snap_times']!r}"
    if not isinstance(r["known"], list) or not all(isinstance(v, str) for v in r["known"]):
        return f"row {i}: known must be a list of field names, got {r['known']!r}"
    try:
        parse_plant(r["plant"])
    except ValueError as exc:
        return f"row {i}: {exc}"
    return None


def _load_trajectories(npz: Path, n_rows: int) -> list[dict | None]:
    """The per-row arrays of ``transfer_trajectories.npz``; ValueError naming the file and the
    entry for anything that is not what :meth:`TransferStudy.save` writes."""
    import zipfile

    from rsip.io import load_npz

    try:
        arrays, meta = load_npz(npz)
    except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile) as exc:
        raise ValueError(f"cannot read {npz}: {type(exc).__name__}: {exc}") from None
    if not isinstance(meta, dict) or meta.get("n_rows", n_rows) != n_rows:
        raise ValueError(f"{npz} is for {meta.get('n_rows') if isinstance(meta, dict) else '?'} rows, the study "
                         f"has {n_rows}")
    trajs: list[dict | None] = [None] * n_rows
    pattern = re.compile(r"^(0|[1-9][0-9]*)/(" + "|".join(TRAJECTORY_KEYS) + r")$")
    for key, v in arrays.items():
        m = pattern.match(key)
        if m is None:
            raise ValueError(f"{npz}: entry {key!r} is not ROW/NAME (ROW an index in [0, {n_rows - 1}], NAME one "
                             f"of {', '.join(TRAJECTORY_KEYS)})")
        i = int(m[1])
        if i >= n_rows:
            raise ValueError(f"{npz}: entry {key!r} names row {i}, the study has {n_rows} rows")
        if v.ndim != 1 or not np.issubdtype(v.dtype, np.number):
            raise ValueError(f"{npz}: entry {key!r} must be a 1-D numeric array, got {v.dtype} of shape {v.shape}")
        if trajs[i] is None:
            trajs[i] = {}
        trajs[i][m[2]] = v
    for i, tr in enumerate(trajs):
        if tr is not None:
            if "t" not in tr:
                raise ValueError(f"{npz}: row {i} has {sorted(tr)} but no 't'")
            bad = [k for k, v in tr.items() if len(v) != len(tr["t"])]
            if bad:
                raise ValueError(f"{npz}: row {i}: {bad} differ in length from its 't' ({len(tr['t'])})")
    return trajs


# --- the result ---------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TransferStudy:
    """The result of :func:`transfer_study`.

    Attributes:
      rows: one dict per (plant, controller) pair, keys :data:`ROW_KEYS` (module documentation).
      meta: the design (controllers, model, reference, gains, ``t_final``, ``control_period``,
        ``known``, ``tracking_tol``, ...).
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
        """The rows as CSV (columns :data:`ROW_KEYS`; None is an empty cell, a list is JSON),
        written atomically."""
        from rsip.io import atomic_write_csv

        return atomic_write_csv(path, ROW_KEYS, ([r.get(k) for k in ROW_KEYS] for r in self.rows))

    def _n_values(self) -> int:
        return sum(sum(np.size(v) for v in tr.values()) for tr in self.trajectories if tr)

    def save(self, folder) -> list[Path]:
        """Write ``transfer.json`` (meta and rows, strict JSON: non-finite numbers as the strings
        ``"inf"``, ``"-inf"``, ``"nan"``), ``transfer.csv`` and, if the trajectories are small
        (:data:`MAX_SAVED_VALUES`), ``transfer_trajectories.npz`` into ``folder`` (created if
        needed), together (:func:`staged_outputs`): a save that fails leaves ``folder`` as it was,
        and a previous study's trajectory file is removed when this one writes none. Returns the
        paths written."""
        from rsip.io import atomic_write_text, json_default, save_npz

        out = Path(folder)
        kept = any(self.trajectories) and self._n_values() <= MAX_SAVED_VALUES
        meta = {**self.meta, "trajectories_saved": bool(kept)}
        text = json.dumps(_json_safe({"meta": meta, "rows": self.rows}), indent=2, allow_nan=False,
                          default=json_default)
        names = ["transfer.json", "transfer.csv"]
        with staged_outputs(out, DATA_FILES) as stage:
            atomic_write_text(stage / "transfer.json", text + "\n")
            self.to_csv(stage / "transfer.csv")
            if kept:
                arrays = {f"{i}/{k}": v for i, tr in enumerate(self.trajectories) if tr for k, v in tr.items()}
                save_npz(stage / "transfer_trajectories.npz", arrays, {"n_rows": len(self.rows)})
                names.append("transfer_trajectories.npz")
        return [out / n for n in names]

    @classmethod
    def load(cls, folder) -> TransferStudy:
        """Read a study written by :meth:`save`. ``ValueError`` naming the file (and the row or
        entry) for a missing, corrupt or foreign file."""
        folder = Path(folder)
        path = folder / "transfer.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"cannot read transfer study {path}: {exc}") from None
        if not isinstance(data, dict) or not isinstance(data.get("rows"), list):
            raise ValueError(f"{path} is not a transfer study (no 'rows' list)")
        meta = data.get("meta", {})
        if not isinstance(meta, dict):
            raise ValueError(f"{path} is not a transfer study ('meta' is a {type(meta).__name__}, not an object)")
        rows = data["rows"]
        for i, r in enumerate(rows):
            problem = _row_problem(r, i)
            if problem is not None:
                raise ValueError(f"{path}: {problem}")
        rows = [{k: (_number_back(v) if k in _NUMBER_KEYS else v) for k, v in r.items()} for r in rows]
        if isinstance(meta.get("design_params"), dict):
            meta = {**meta, "design_params": {k: _number_back(v) for k, v in meta["design_params"].items()}}
        trajs: list[dict | None] = [None] * len(rows)
        npz = folder / "transfer_trajectories.npz"
        if meta.get("trajectories_saved") and npz.exists():
            trajs = _load_trajectories(npz, len(rows))
        return cls(rows=rows, meta=meta, trajectories=trajs)

    # --- text and figures -----------------------------------------------------------------------
    def table(self) -> str:
        """A plain-text table of the rows (for the command line): units in the headers, and
        above it the error window, what ``tracked`` means and which plant fields the designer knew."""
        rows = self.rows
        starts = sorted({r["error_window_start"] for r in rows if r.get("error_window_start") is not None})
        per_row_window = len(starts) > 1
        head = ["plant", "controller", "known"] + (["window from [s]"] if per_row_window else []) + [
            "err max [rad]", "err rms [rad]", "err final [rad]", "tracked", "snap [s]", "branch", "place [mm]",
            "peak |tau| [N m]", "run"]
        lines = [head]
        for r in rows:
            run = ((f"FAILED at {r['failure_time']:.3g} s" if r["failure_time"] is not None else "FAILED")
                   if r["failed"] else "to the end")
            snaps = r.get("snap_times") or ([r["snap_time"]] if r["snapped"] else [])
            snap = "no" if not snaps else _g(snaps[0]) + (f" (+{len(snaps) - 1})" if len(snaps) > 1 else "")
            lines.append([r["plant"], _label(r), ",".join(r.get("known") or []) or "-"]
                         + ([_g(r.get("error_window_start"))] if per_row_window else [])
                         + [_g(r["base_error_max"]), _g(r.get("base_error_rms")), _g(r["base_error_final"]),
                            "yes" if r.get("tracked") else "no", snap, _g(r["final_branch"]),
                            "-" if r["place_error"] is None else f"{1e3 * r['place_error']:.3g}",
                            _g(r["peak_torque"]), run])
        w = [max(len(str(x[i])) for x in lines) for i in range(len(head))]
        body = ["  ".join(str(c).ljust(w[i]) for i, c in enumerate(x)).rstrip() for x in lines]
        notes = []
        if len(starts) == 1:
            notes.append(f"base error window: t >= {starts[0]:g} s to the end of each run ({SETTLE:g} s after the "
                         "reference's last jump, or after the start)")
        elif per_row_window:
            notes.append(f"base error window: from 'window from' to the end of each run ({SETTLE:g} s after the "
                         "reference's last jump, or after the start)")
        tol = self.meta.get("tracking_tol")
        notes.append("tracked: did not fail and the final error is"
                     + (f" <= {tol:g} rad" if isinstance(tol, (int, float)) else " within the tracking tolerance"))
        known = self.meta.get("known")
        if isinstance(known, list):
            notes.append(f"known: the plant fields the designer knew ({', '.join(known) or 'none'}), applied to "
                         "the design model where a plant sets them; a plant's other fields are unknown to the design")
        if any(r["base_error_max"] is None and not r["failed"] for r in rows):
            notes.append("-: not defined (a run that ended before its error window)")
        return "\n".join(notes + body)

    def panels(self) -> tuple[str, ...]:
        """The panels :meth:`plot` draws by default, from what varies among the rows:
        ``"n_links"`` if the chains have two numbers of links or more, ``"J_r"`` if a plant
        (apart from ``J_r``) has two hub inertias or more; ``("plant",)`` (one point per row)
        when neither varies."""
        out = []
        if len({r["n_links"] for r in self.rows if r["n_links"] is not None}) >= 2:
            out.append("n_links")
        fams: dict[str, set] = {}
        for r in self.rows:
            fams.setdefault(_plant_key(r), set()).add(r["J_r"] or 0.0)
        if any(len(v) >= 2 for v in fams.values()):
            out.append("J_r")
        return tuple(out) or ("plant",)

    def plot(self, path=None, *, ax=None, x: str | None = None):
        """``base_error_max`` of every row, one series per controller (and per plant family):

        * ``x = "n_links"``: the chains against their number of links (one series per controller
          and plant variant; a variant at one N only is a point named beside it, or, if it belongs
          to a J_r sweep, left to the J_r panel), CP and SP rows as horizontal lines;
        * ``x = "J_r"``: the J_r sweeps against the hub inertia, one series per controller and
          plant apart from ``J_r`` (every row if no plant has two hub inertias);
        * ``x = "plant"``: every row, the plants side by side;
        * ``x = None`` (default): the panels of :meth:`panels`, chosen from what varies among the
          rows; every row is on at least one of them.

        A failed run is a cross at the top with its time, a run without a value (it ended before
        the error window) an open marker at the bottom; a panel without any value says so and
        keeps these markers. ``path``: also save it there (``.png``
        and ``.pdf`` beside each other, atomically; a path with a suffix writes that format
        only). ``ax`` (or an Axes as the first argument): draw one panel into it (``x`` default:
        the first of :meth:`panels`). Returns the figure (never shows it)."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        if ax is None and isinstance(path, matplotlib.axes.Axes):  # plot(ax): "path or ax"
            path, ax = None, path
        if x is not None and x not in PLOT_AXES:
            raise ValueError(f"x must be one of {', '.join(map(repr, PLOT_AXES))} or None (chosen from the rows), "
                             f"got {x!r}")
        panels = self.panels() if x is None else (x,)
        with plt.rc_context({"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 6.5,
                             "xtick.labelsize": 7, "ytick.labelsize": 7, "lines.linewidth": 1.1}):
            if ax is not None:
                panels = panels[:1]
                axes, fig = [ax], ax.figure
            else:
                fig, axs = plt.subplots(1, len(panels), figsize=(3.8 * len(panels), 3.0), constrained_layout=True,
                                        squeeze=False)
                axes = list(axs[0])
            for a, p in zip(axes, panels):
                if p == "J_r":  # beside an N panel, which has every row, only the J_r sweeps
                    _panel_jr(a, self.rows, every_row=x is None and "n_links" not in panels)
                else:
                    _PANELS[p](a, self.rows)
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
_LINESTYLES = ("-", "--", ":", "-.")
_TOP, _BOTTOM = 0.96, 0.04  # axes fractions of the failure crosses and of the rows without a value


def _style(label: str, i: int) -> tuple[str, str]:
    return _CTRL_STYLE.get(label, (f"C{4 + i % 6}", "D"))


def _plant_key(r: dict) -> str:
    """The plant without ``J_r`` (the family a J_r sweep runs over)."""
    from rsip.transfer.plants import parse_plant

    s = parse_plant(r["plant"])
    return str(PlantSpec(s.kind, s.n_links, tuple((k, v) for k, v in s.overrides if k != "J_r")))


def _overrides_text(r: dict) -> str:
    """A row's plant overrides as text (``""`` for the design's parameters)."""
    from rsip.transfer.plants import parse_plant

    return ":".join(f"{k}={v:g}" for k, v in parse_plant(r["plant"]).overrides)


def _value(r: dict) -> float | None:
    """The row's plotted value: ``base_error_max`` where positive (a log axis), else None."""
    v = r["base_error_max"]
    return v if v is not None and v > 0.0 and math.isfinite(v) else None


class _Panel:
    """What one panel has drawn, for its axis and legend: values, failures, rows without a value."""

    def __init__(self, ax) -> None:
        self.ax = ax
        self.values = 0
        self.failures = 0
        self.missing = 0

    def series(self, xs, rows, *, color, marker, ls, label) -> None:
        """One series: a line through the rows with a value, a cross at the top (with its time)
        for each failed row, an open marker at the bottom for each row without a value."""
        ax = self.ax
        pts = [(xv, _value(r)) for xv, r in zip(xs, rows) if not r["failed"] and _value(r) is not None]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], ls, color=color, marker=marker, ms=4, label=label)
            self.values += len(pts)
            label = None
        trans = ax.get_xaxis_transform()
        for xv, r in zip(xs, rows):
            if r["failed"]:
                ax.plot([xv], [_TOP], "x", color=color, ms=6, mew=1.4, transform=trans, clip_on=False, label=label)
                if r["failure_time"] is not None:
                    ax.annotate(f"{r['failure_time']:.3g} s", (xv, _TOP), xycoords=trans, textcoords="offset points",
                                xytext=(0, -10), ha="center", fontsize=5.5, color=color)
                self.failures += 1
            elif _value(r) is None:
                ax.plot([xv], [_BOTTOM], marker, mfc="none", color=color, ms=5, transform=trans, clip_on=False,
                        label=label)
                self.missing += 1
            else:
                continue
            label = None

    def finish(self, *, title: str, n_rows: int, notes: Sequence[str] = ()) -> None:
        ax = self.ax
        ax.set_title(title)
        ax.set_ylabel(r"max $|\theta_r - \theta_{rd}|$ after settling [rad]")
        if self.values:
            ax.set_yscale("log")
            ax.grid(alpha=0.3, which="both")
        else:
            ax.set_ylim(0.0, 1.0)
            ax.set_yticks([])
            what = "no rows" if n_rows == 0 else "no error values: " + (
                "every run failed or ended before its error window" if self.failures or self.missing
                else "see the notes")
            ax.text(0.5, 0.5, what, ha="center", va="center", transform=ax.transAxes, color="0.4", fontsize=7)
        if self.failures:
            ax.plot([], [], "x", color="0.3", label="diverged (at time)")
        if self.missing:
            ax.plot([], [], "o", mfc="none", color="0.3", label="no value (ended before the error window)")
        if notes:
            ax.text(0.02, 0.12, "\n".join(notes), transform=ax.transAxes, fontsize=5.5, va="bottom", color="0.25")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(frameon=False, loc="best")


def _swept(rows) -> set[tuple[str, str]]:
    """``(controller label, plant apart from J_r)`` of the J_r sweeps: two hub inertias or more."""
    jrs: dict[tuple[str, str], set] = {}
    for r in rows:
        jrs.setdefault((_label(r), _plant_key(r)), set()).add(r["J_r"] or 0.0)
    return {k for k, v in jrs.items() if len(v) >= 2}


def _panel_n(ax, rows):
    pan = _Panel(ax)
    ctrls = list(dict.fromkeys(_label(r) for r in rows))
    chain = [r for r in rows if r["n_links"] is not None]
    notes = []
    fams: dict[tuple[str, str], list[dict]] = {}
    for r in chain:
        fams.setdefault((_label(r), _overrides_text(r)), []).append(r)
    lines = any(len({r["n_links"] for r in rs}) >= 2 for rs in fams.values())
    if lines:  # beside lines over N, a J_r sweep's other rows are left to the J_r panel
        swept = _swept(rows)
        fams = {k: rs for k, rs in fams.items() if len({r["n_links"] for r in rs}) >= 2
                or (k[0], _plant_key(rs[0])) not in swept}
    # any other variant at one N only is a point named beside it, not a legend entry
    for i, c in enumerate(ctrls):
        color, marker = _style(c, i)
        for j, fam in enumerate(f for (lab, f) in fams if lab == c):
            rs = sorted(fams[(c, fam)], key=lambda r: r["n_links"])
            point = lines and len({r["n_links"] for r in rs}) == 1
            pan.series([r["n_links"] for r in rs], rs, color=color, marker=marker, ls=_LINESTYLES[j % 4],
                       label=None if point else f"{c}, chain" + (f" ({fam})" if fam else ""))
            if point and not rs[0]["failed"] and _value(rs[0]) is not None:
                ax.annotate(fam or "design", (rs[0]["n_links"], _value(rs[0])), textcoords="offset points",
                            xytext=(4, 0), va="center", fontsize=5.5, color=color)
        for k, r in enumerate(r for r in rows if r["n_links"] is None and _label(r) == c):
            if not r["failed"] and _value(r) is not None:
                ax.axhline(r["base_error_max"], color=color, ls=("--", ":", "-.")[k % 3], lw=0.8,
                           label=f"{c}, {r['plant']}")
                pan.values += 1
            else:  # a CP/SP row has no N: said in a note
                notes.append(f"{c}, {r['plant']}: " + (f"diverged at {_g(r['failure_time'])} s" if r["failed"]
                                                         else "no value (ended before the error window)"))
    ns = sorted({r["n_links"] for r in chain})
    if ns:  # N roughly doubles from one chain to the next: a log axis spaces them evenly
        ax.set_xscale("log")
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
        ax.set_xlim(ns[0] / 1.25, ns[-1] * 1.25)
    ax.set_xlabel("chain links N")
    pan.finish(title="base error vs N", n_rows=len(rows), notes=notes)


def _panel_jr(ax, rows, *, every_row: bool = False):
    """The J_r sweeps (plants apart from J_r with two hub inertias or more); the other rows too
    where ``every_row`` or where no plant has a sweep."""
    pan = _Panel(ax)
    ctrls = list(dict.fromkeys(_label(r) for r in rows))
    fams: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        fams.setdefault((_label(r), _plant_key(r)), []).append(r)
    swept = _swept(rows)
    every_row = every_row or not swept
    for i, c in enumerate(ctrls):
        color, marker = _style(c, i)
        for j, fam in enumerate(f for (lab, f) in fams if lab == c and (every_row or (lab, f) in swept)):
            rs = sorted(fams[(c, fam)], key=lambda r: r["J_r"] or 0.0)
            pan.series([r["J_r"] or 0.0 for r in rs], rs, color=color, marker=marker, ls=_LINESTYLES[j % 4],
                       label=f"{c}, {fam}")
    positive = [r["J_r"] for r in rows if r["J_r"]]
    ax.set_xscale("symlog", linthresh=min([1e-3, *positive]))
    ax.set_xlim(left=0.0, right=1.5 * max([1e-3, *positive]))
    ax.set_xlabel(r"hub inertia $J_r$ [kg m$^2$]")
    pan.finish(title=r"base error vs $J_r$", n_rows=len(rows))


def _panel_plant(ax, rows):
    pan = _Panel(ax)
    ctrls = list(dict.fromkeys(_label(r) for r in rows))
    plants = list(dict.fromkeys(r["plant"] for r in rows))
    where = {p: k for k, p in enumerate(plants)}
    for i, c in enumerate(ctrls):
        color, marker = _style(c, i)
        rs = [r for r in rows if _label(r) == c]
        shift = 0.12 * (i - (len(ctrls) - 1) / 2)
        pan.series([where[r["plant"]] + shift for r in rs], rs, color=color, marker=marker, ls="none", label=c)
    ax.set_xticks(range(len(plants)), plants, rotation=20 if len(plants) > 3 else 0, ha="right" if len(plants) > 3
                  else "center")
    ax.set_xlim(-0.5, max(0.5, len(plants) - 0.5))
    ax.set_xlabel("plant")
    pan.finish(title="base error per plant", n_rows=len(rows))


_PANELS = {"n_links": _panel_n, "J_r": _panel_jr, "plant": _panel_plant}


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
    from rsip.sim import simulate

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
    """``model`` with the plant's known parameters (``overrides``) applied: ``type(model)(params)``,
    in the model's own curvature basis."""
    key = tuple(sorted(overrides.items()))
    if not overrides or all(getattr(model.params, k) == v for k, v in overrides.items()):
        return model
    if key not in cache:
        extra = {}
        if hasattr(model, "basis") and "basis" in inspect.signature(type(model)).parameters:
            extra["basis"] = model.basis
        cache[key] = type(model)(model.params.replace(**overrides), **extra)
    return cache[key]


def _check_known(known) -> tuple[str, ...]:
    from rsip.params import Params

    if isinstance(known, str):
        raise ValueError(f"known must be a list of Params field names, e.g. ('J_r', 'tau_max'), got the string "
                         f"{known!r} (write ({known!r},) for one field)")
    if known is None:
        raise ValueError("known must be a list of Params field names, e.g. ('J_r', 'tau_max'), got None "
                         "(give () if the designer knows none of the plant's fields)")
    try:
        known = tuple(known)
    except TypeError:
        raise ValueError(f"known must be a list of Params field names, e.g. ('J_r', 'tau_max'), got "
                         f"{known!r}") from None
    bad = [k for k in known if not isinstance(k, str) or k not in Params.__dataclass_fields__]
    if bad:
        raise ValueError(f"known: {bad} are not Params fields; valid: {', '.join(Params.__dataclass_fields__)}")
    return known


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


@dataclass
class _Run:
    """One (plant, task, controller) run, prepared before any run starts."""

    plant: Any
    row: dict
    reference: Any
    payload: Any
    x0: Any
    t_final: float
    place: Any
    t_act: float | None
    controller: Any
    extra: dict


def _on_grid(name: str, value: float, step: float, where: str) -> None:
    k = round(value / step)
    if k < 1 or abs(k * step - value) > 1e-9 * max(value, step):
        raise ValueError(f"{where}: {name} = {value:g} s must be a positive multiple of the chain's timestep "
                         f"{step:g} s")


def _check_chain(spec: PlantSpec, plant, *, t_final: float, dt_out: float, control_period, measurement) -> None:
    """What the chain's driver would refuse at the start of its run, asked before any run."""
    where = f"plant {str(spec)!r}"
    step = float(plant.model.opt.timestep)
    _on_grid("t_final", t_final, step, where)
    _on_grid("dt_out", dt_out, step, where)
    if control_period is not None:
        _on_grid("control_period", control_period, step, where)
    orders = {int(plant.params.n)}
    if measurement is not None and getattr(measurement, "n", None) is not None:
        orders.add(int(measurement.n))
    for n in sorted(orders):
        try:
            plant.fit_matrix(n)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None


def _check_controller(spec: PlantSpec, label: str, plant, ctrl, *, control_period, measurement) -> None:
    """A built controller against its plant, before any run: its own sampling period against the
    study's, its model's coordinates against the plant's."""
    where = f"plant {str(spec)!r}, controller {label!r}"
    own = getattr(ctrl, "control_period", None)
    if control_period is not None and isinstance(own, (int, float)) and not isinstance(own, bool) \
            and not math.isclose(float(own), control_period, rel_tol=1e-9):
        raise ValueError(f"{where}: the controller is sampled every {float(own):g} s, the study's control_period "
                         f"is {control_period:g} s; build it for that period (or leave control_period out)")
    cmodel = getattr(ctrl, "model", None)
    if cmodel is None or not hasattr(cmodel, "nq"):
        return
    from rsip.control.base import check_coordinate_basis

    try:
        if spec.is_chain:  # the chain fits its reduced view to the controller model's order
            n = getattr(measurement, "n", None) or getattr(getattr(cmodel, "params", None), "n", None)
            if n is not None:
                plant.fit_matrix(int(n))
            check_coordinate_basis(plant, ctrl, fitted=True)
            return
        if cmodel.nq != plant.nq:
            raise ValueError(f"the controller's model has nq = {cmodel.nq} coordinates, the plant {plant.nq}")
        check_coordinate_basis(plant, ctrl)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _in_design_basis(plant, model):
    """A CP/SP ``plant`` built in the curvature basis of the design ``model`` (its ``basis``), so
    that the design's states and controllers read it without conversion; a chain, or a plant
    already in that basis, as it is."""
    basis = getattr(model, "basis", "monomial")
    if hasattr(plant, "simulate_native") or getattr(plant, "basis", "monomial") == basis:
        return plant
    return type(plant)(plant.params, basis=basis)


def _plant_identity(spec: PlantSpec, plant, params) -> tuple:
    """What makes two plant specs the same plant (``"chain"`` is ``"chain:21"``; ``"CP:J_r=0"`` is
    ``"CP"`` when the design has ``J_r = 0``)."""
    return (spec.kind, int(plant.n_links) if spec.is_chain else None, params)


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
    tracking_tol: float = DEFAULT_TRACKING_TOL,
    dt_out: float = 0.01,
    keep_trajectories: bool = True,
    progress: ProgressArg = False,
) -> TransferStudy:
    """Run each controller, designed on ``model``, on each plant; one row per (plant, controller).

    Args:
      plants: plant specs (:mod:`rsip.transfer.plants`: ``"CP"``, ``"SP"``, ``"chain:21"``,
        ``"chain:41:J_r=0.01"``, ...), a list or one comma-separated string. Each plant is the
        design model's parameters with the spec's overrides; two specs of the same plant
        (``"chain"`` and ``"chain:21"``) are refused. A spec's ``n`` must be the design model's.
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
        ``control_period``; on a chain a multiple of its timestep); None: the plant's default. The
        ``"robust"`` design is built for this period; a controller sampled at another period
        is refused.
      measurement: what controllers on a chain see (``rsip.mujoco.Measurement``); chains only.
      known: Params fields of a plant spec that the designer knows (motor data): they are applied to
        the design model too for that plant's rows (default ``("J_r", "tau_max")``; ``()``: none);
        other overrides (``rho``, ``dm``, ...) are unknown to the design. A list of names, not
        one string.
      tracking_tol: [rad] a row is ``tracked`` if its run did not fail and its final base error is
        at most this (default :data:`DEFAULT_TRACKING_TOL`, 0.01 rad).
      dt_out: output interval [s].
      keep_trajectories: keep ``t, theta_r, theta_rd, theta_0, tau`` per row in the result.
      progress: the protocol of :mod:`rsip.progress`, in runs: False / None (default): silent; True:
        a bar of the runs on stderr when it is a terminal; a callable ``progress(done, total, what)``
        gets the runs done of all after each run, ``what`` its plant, controller and outcome
        (``"chain:21 / paper: base error max ... (1.2 s)"``). :func:`rsip.progress.as_lines` turns
        those into the command line's lines (``transfer [2/6] ...``).

    Returns:
      :class:`TransferStudy`. A run that diverges is a failed row, never an exception. Bad
      arguments raise ``ValueError`` before anything runs: every plant is built, every task made
      and every controller built and checked against its plant first (the message names the plant
      spec and the controller).
    """
    check_progress(progress)
    specs = parse_plants(plants)
    if controller is not None:
        if controllers != ("exact", "paper"):
            raise ValueError("give either controller (one) or controllers (several), not both")
        controllers = [controller]
    ctrls = resolve_controllers(controllers)
    known = _check_known(known)
    tracking_tol = validate_range("tracking_tol", tracking_tol, lo=0.0)
    task = _study_task(scenario=scenario, model=model, reference=reference, plan=plan, kp=kp, kd=kd, x0=x0,
                       t_final=t_final)
    dt_out, control_period, sim_extra = _sim_options(dt_out=dt_out, control_period=control_period,
                                                     measurement=measurement)
    runs = _prepare_runs(specs, ctrls, task.plans, task.model, known=known, reference=task.reference, x0=task.x0,
                         t_final=task.t_final, dt_out=dt_out, control_period=control_period,
                         measurement=measurement, kp=task.kp, kd=task.kd, sim_extra=sim_extra)
    meta = _study_meta(task, specs=specs, ctrls=ctrls, control_period=control_period, dt_out=dt_out, known=known,
                       tracking_tol=tracking_tol, measurement=measurement)
    rows, trajs = _run_all(runs, dt_out=dt_out, tracking_tol=tracking_tol, keep_trajectories=keep_trajectories,
                           progress=progress)
    return TransferStudy(rows=rows, meta=meta, trajectories=trajs)


class _StudyTask(NamedTuple):
    """What :func:`transfer_study` runs, its arguments checked and its defaults filled in."""

    scn: Any
    model: Any
    kp: float
    kd: float
    plan: Any
    plans: list
    reference: Any
    x0: np.ndarray | None
    t_final: float | None


def _study_task(*, scenario, model, reference, plan, kp, kd, x0, t_final) -> _StudyTask:
    """The scenario, design model, gains, plans or reference, ``x0`` and ``t_final`` of
    :func:`transfer_study` (its arguments of these names), checked (``ValueError``) and defaulted."""
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params
    from rsip.scenario import Scenario, load_scenario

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
    x0 = _initial_state(x0, scn=scn, model=model, reference=reference, plan=plan)
    if t_final is None and plan is None:
        t_final = (scn.simulation.get("t_final") if scn is not None else None)
        if t_final is None:
            raise ValueError("t_final: give it (the scenario has no simulation.t_final)")
    if t_final is not None:
        t_final = validate_range("t_final", t_final, lo=0.0, lo_open=True, hi=1e7)
    return _StudyTask(scn=scn, model=model, kp=kp, kd=kd, plan=plan, plans=plans, reference=reference, x0=x0,
                      t_final=t_final)


def _initial_state(x0, *, scn, model, reference, plan) -> np.ndarray | None:
    """``x0`` checked, or the default initial state (None for a plan: the plan's)."""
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
    return x0


def _sim_options(*, dt_out, control_period, measurement) -> tuple[float, float | None, dict]:
    """``(dt_out, control_period, the extra keywords of rsip.simulate)``, checked."""
    dt_out = validate_range("dt_out", dt_out, lo=0.0, lo_open=True, hi=1e3)
    sim_extra = {}
    if control_period is not None:
        control_period = validate_range("control_period", control_period, lo=0.0, lo_open=True, hi=1e3)
        if not _simulate_accepts("control_period"):
            raise ValueError("control_period needs rsip.simulate(control_period=), which this version lacks")
        sim_extra["control_period"] = control_period
    if measurement is not None and not _simulate_accepts("measurement"):
        raise ValueError("measurement needs rsip.simulate(measurement=), which this version lacks")
    return dt_out, control_period, sim_extra


def _study_meta(task: _StudyTask, *, specs, ctrls, control_period, dt_out, known, tracking_tol,
                measurement) -> dict:
    """The study's ``meta``: its configuration."""
    model = task.model
    return {
        "controllers": [lab for lab, _ in ctrls],
        "plants": [str(s) for s in specs],
        "design_model": getattr(model, "name", type(model).__name__),
        "design_params": model.params.to_dict(),
        "scenario": None if task.scn is None else task.scn.name,
        "reference": repr(task.reference) if task.plan is None else "plan",
        "plans": [lab for lab, _ in task.plans],
        "kp": task.kp, "kd": task.kd, "x0": None if task.x0 is None else task.x0.tolist(), "t_final": task.t_final,
        "control_period": control_period, "dt_out": dt_out, "known": list(known), "tracking_tol": tracking_tol,
        "measurement": None if measurement is None else repr(measurement),
        "error_window": f"from {SETTLE:g} s after the reference's last breakpoint (or the start) to the end",
    }


def _run_all(runs: Sequence[_Run], *, dt_out: float, tracking_tol: float, keep_trajectories: bool,
             progress) -> tuple[list[dict], list[dict | None]]:
    """Run the prepared jobs in order: ``(rows, trajectories)``; ``progress`` after each run."""
    rows, trajs = [], []
    with reporter(progress, len(runs), desc="transfer", unit="run", counts=True) as rep:
        for job in runs:
            row, row_traj = _execute(job, dt_out=dt_out, tracking_tol=tracking_tol)
            rows.append(row)
            trajs.append(row_traj if keep_trajectories else None)
            what = row["controller"] if row["plan"] is None else f"{row['controller']}, plan {row['plan']}"
            rep.advance(1, f"{row['plant']} / {what}: {_run_status(row)} ({row['wall_s']:.1f} s)")
    return rows, trajs


def _run_status(row: dict) -> str:
    """A row's outcome in words (the progress line's)."""
    if row["failed"]:
        return f"FAILED at t = {_g(row['failure_time'])} s: {row['failure_reason']}"
    return (f"base error max {_g(row['base_error_max'])} rad, final {_g(row['base_error_final'])} rad "
            f"({'tracked' if row['tracked'] else 'NOT tracked'}), "
            f"{'snap at ' + _g(row['snap_time']) + ' s' if row['snapped'] else 'no snap'}"
            + ("" if row["place_error"] is None else f", place error {1e3 * row['place_error']:.3g} mm"))


def _execute(job: _Run, *, dt_out: float, tracking_tol: float) -> tuple[dict, dict | None]:
    """Run one prepared job: ``(its row, keys ROW_KEYS; its trajectory arrays or None)``."""
    row = dict(job.row)
    row_traj, res = _run_one(job.plant, job.controller, job.reference, job.x0, job.t_final, job.payload, dt_out,
                             job.extra, job.place, job.t_act)
    row.update(res)
    row["tracked"] = bool(not row["failed"] and row["base_error_final"] is not None
                          and row["base_error_final"] <= tracking_tol)
    return {kk: row.get(kk) for kk in ROW_KEYS}, row_traj


def _prepare_runs(specs, ctrls, plans, model, *, known, reference, x0, t_final, dt_out, control_period,
                  measurement, kp, kd, sim_extra, build_plant=None) -> list[_Run]:
    """Every run of the study, each plant built, each task made and each controller built and
    checked before the first run starts (``ValueError`` naming the plant spec). ``build_plant``:
    ``f(spec, base_params) -> plant`` instead of ``spec.build(base_params)`` (a chain of another
    timestep)."""
    runs: list[_Run] = []
    design_cache: dict = {}
    seen: dict[tuple, str] = {}
    for spec in specs:
        where = f"plant {str(spec)!r}"
        plant_params = spec.params(model.params)
        n = dict(spec.overrides).get("n")
        if n is not None and n != model.params.n:
            raise ValueError(f"{where}: n = {n} differs from the design model's n = {model.params.n}: the design's "
                             f"x0 and controllers have its {model.nq} coordinates (a CP/SP plant and the chain's "
                             "reduced view have 1 + n); give the design model that order instead")
        try:
            built = spec.build(model.params) if build_plant is None else build_plant(spec, model.params)
            plant = _in_design_basis(built, model)
        except ValueError as exc:
            raise ValueError(exc if str(exc).startswith(where) else f"{where}: {exc}") from None
        ident = _plant_identity(spec, plant, plant_params)
        if ident in seen:
            raise ValueError(f"plants: {seen[ident]!r} and {str(spec)!r} are the same plant (with the design's "
                             "parameters); give it once")
        seen[ident] = str(spec)
        known_over = {kk: v for kk, v in spec.overrides if kk in known}
        dmodel = _design_model(model, known_over, design_cache)
        try:
            tasks = _tasks(plans, plant, reference, x0, t_final)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        for plan_label, ref, payload, x_init, t_end, place, t_act in tasks:
            # the horizon on the output grid (a chain runs whole timesteps; dt_out is a multiple of one)
            t_end = round(math.ceil(t_end / dt_out - 1e-9) * dt_out, 12)
            if x_init is not None:  # the design's state in the plant's coordinates (CP vs SP scale, basis)
                try:
                    x_init = plant_state(plant, dmodel, x_init)
                except ValueError as exc:
                    raise ValueError(f"{where}: {exc}") from None
            if control_period is not None and control_period > t_end * (1.0 + 1e-12):
                raise ValueError(f"control_period = {control_period:g} s is longer than the run (t_final = "
                                 f"{t_end:g} s{'' if plan_label is None else ', plan ' + repr(plan_label)})")
            if spec.is_chain:
                _check_chain(spec, plant, t_final=t_end, dt_out=dt_out, control_period=control_period,
                             measurement=measurement)
            design = Design(model=dmodel, reference=ref, kp=kp, kd=kd, control_period=control_period)
            for label, build in ctrls:
                try:
                    ctrl = build(plant, design)
                except ValueError as exc:
                    raise ValueError(f"{where}, controller {label!r}: {exc}") from None
                _check_controller(spec, label, plant, ctrl, control_period=control_period, measurement=measurement)
                row = {"plant": str(spec), "controller": label, "plan": plan_label,
                       "n_links": int(plant.n_links) if spec.is_chain else None,
                       "J_r": plant_params.J_r, "rho": plant_params.rho, "dm": plant_params.dm,
                       "known": sorted(known_over)}
                extra = dict(sim_extra)
                if measurement is not None and spec.is_chain:
                    extra["measurement"] = measurement
                runs.append(_Run(plant=plant, row=row, reference=ref, payload=payload, x0=x_init, t_final=t_end,
                                 place=place, t_act=t_act, controller=ctrl, extra=extra))
    return runs


def _run_one(plant, controller, ref, x0, t_final, payload, dt_out, extra, place, t_act):
    """Simulate one pair; ``(trajectory arrays or None, row quantities)``; divergence is caught."""
    from rsip.sim import simulate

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
                  "theta_0": paper_coordinates(plant, traj.q)[:, 1],  # kappa(0) on every plant
                  "tau": np.asarray(traj.tau, dtype=float).reshape(len(t), -1)[:, 0].copy()}
    else:
        res.update(dict.fromkeys(_METRIC_KEYS))
        res.update(snapped=False, snap_times=[], error_window_start=error_window_start(ref, 0.0))
    return arrays, res


def _reason(exc: BaseException) -> str:
    """One line: the exception's class and message (a SimulationError's without its time, which
    the row has in ``failure_time``)."""
    import re

    msg = str(exc)
    if isinstance(exc, SimulationError):
        msg = re.sub(r"^simulation failed at t = [^:]*: ", "", msg)
    return " ".join(f"{type(exc).__name__}: {msg}".split())
