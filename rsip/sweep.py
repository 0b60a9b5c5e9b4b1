"""Parameter sweeps: a sweep described as data (TOML), run on local processes or a Dask cluster,
with resumable, tidy results.

A sweep file has these parts (every key is checked before anything runs; a bad key, type or range
raises ``ValueError`` naming it)::

    name = "fig4_payload"                  # required: names the sweep (and the default out folder)
    description = "theta_rd*(dm) for CP"   # optional
    seed = 7                               # optional: default seed of the random axes
    record = ["theta_star", "n_equilibria_at"]   # required: recorders (see RECORDERS)

    [base]                                 # the scenario every run starts from
    model = "cp"                           # "cp" (CurvatureModel), "sp" (StrainModel), "chain" (MuJoCo)
    [base.params]                          # any rsip.Params field
    k = 1.0
    [base.options]                         # any option of OPTIONS (defaults otherwise)
    theta_rd = 1.0

    [[axes]]                               # one table per axis; name = a Params field, an option,
    name = "dm"                            # or "model"
    start = 0.0                            # a grid: start, stop and num (or step); spacing =
    stop = 1.0                             # "linear" (default) or "log"
    num = 201

    [[axes]]
    name = "k"
    values = [0.5, 1.0, 2.0]               # a list

    [[axes]]
    name = "beta"
    random = "uniform"                     # random draws with numpy's Generator: "uniform"
    low = 0.05                             # (low, high), "normal" (mean, std), "lognormal"
    high = 0.2                             # (mean, sigma), "integers" (low, high, inclusive)
    num = 50                               # and num; seed = ... (else the file's seed)
    group = "mc"                           # axes of one group are zipped (equal lengths); groups
                                           # (and ungrouped axes) form a Cartesian product

``rsip sweep --list`` prints every recorder, option (with its default) and Params field.

Each run is the base scenario with one value per axis; it is keyed by a hash of its *full* scenario
(model kind, every Params field, every option, the recorders), so a re-run into the same output
folder skips the runs already done (``run_id`` column) and a changed base gives new runs.

Results in ``out``:

* ``runs/<run_id>.json``: one file per finished run, written by the driver as each run comes back
  (temporary file, flush, fsync, ``os.replace``): a file is either complete or absent, and names
  starting with ``.`` (temporaries) are never read. A file that does not parse, whose ``run_id``
  differs from its name, or that is not a complete row (an ``ok`` row needs a value for every
  recorder) is reported by name and ignored, and that run done again.
* ``results.csv``: the tidy table, one row per run, in sweep order: ``run_id``, ``index``, one
  column per axis, one per recorder, ``status`` (``ok`` / ``error``), ``error`` (the text of every
  recorder that raised, ``name: Type: message``; its column is empty), ``wall_s``. Floats are
  written with ``repr`` (round trip). Merged from ``runs/`` at the end of every run_sweep.
* ``plots/<axis>.png``: per axis, each numeric recorded quantity against it (every run a dot, the
  mean over the other axes a line; one line per value of a second axis with few values).
* ``sweep.json``: the validated sweep (base scenario, axis values, recorders).

Executors: ``"processes"`` (default) is a :class:`concurrent.futures.ProcessPoolExecutor` with
``workers`` processes (default: all cores); a crashed worker process breaks the pool, which is
restarted and the runs in flight submitted again (at most ``retries`` times each).
``"dask"`` submits every run to a ``dask.distributed`` cluster: the scheduler at ``scheduler``
(``tcp://host:port``; the workers need rsip installed) or, without one, a ``LocalCluster`` of
``workers`` single-threaded processes. Tasks have ``retries=retries``; the scheduler reschedules
the tasks of a lost worker; a task that kills its workers repeatedly (``KilledWorker``) becomes an
error row. Rows are identical (up to order and ``wall_s``) whichever executor runs them.

Inside a worker, models are cached per thread (the last few parameter sets), so runs that differ
only in the payload or held angle share a model and its traced equilibrium branches; open-loop
chain batches (``chain_drift``) go through ``mujoco.rollout`` on ``rollout_threads`` threads.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures as cf
import contextlib
import csv
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import sys
import threading
import time
import tomllib
import uuid
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rsip.errors import RsipError
from rsip.params import Params

__all__ = [
    "MODEL_KINDS",
    "OPTIONS",
    "RECORDERS",
    "Axis",
    "Recorder",
    "Run",
    "RunContext",
    "SweepResult",
    "SweepSpec",
    "build_sweep_parser",
    "describe",
    "execute_run",
    "load_spec",
    "parse_spec",
    "read_table",
    "register_recorder",
    "run_sweep",
    "sweep_command",
    "sweep_main",
]

SCHEMA_VERSION = 1
MODEL_KINDS = ("cp", "sp", "chain")
FIXED_COLUMNS_HEAD = ("run_id", "index")
FIXED_COLUMNS_TAIL = ("status", "error", "wall_s")
MAX_RUNS = 10_000_000

# =============================================================================================
# Options and parameter fields
# =============================================================================================
_FLOAT, _INT, _VEC2, _OPT_FLOAT = "a number", "an integer", "a point [x, y] (two numbers)", "a number"


@dataclass(frozen=True)
class Option:
    """A scenario option: ``type`` (one of the type names above), ``default``, range, doc."""

    name: str
    type: str
    default: Any
    lo: float | None = None
    hi: float | None = None
    doc: str = ""
    optional: bool = False  # default None: "not given"


def _options() -> dict[str, Option]:
    from rsip.mujoco.chain import DEFAULT_N_LINKS, DEFAULT_TIMESTEP

    pi = math.pi
    opts = [
        Option("theta_rd", _FLOAT, 1.0, -pi, pi, "held base angle [rad] of the *_at recorders and the chain "
               "comparisons"),
        Option("n_links", _INT, DEFAULT_N_LINKS, 2, 2000, "links of the MuJoCo chain"),
        Option("chain_timestep", _FLOAT, DEFAULT_TIMESTEP, 1e-7, 0.1, "MuJoCo time step [s]"),
        # the pick-and-place planner (rsip.planning.plan_pick_and_place), Section V-A
        Option("pick", _VEC2, (-0.4252, -0.8212), doc="pick point [m] (unless theta_rd1 is given)"),
        Option("place", _VEC2, (0.2627, -0.9283), doc="place point [m] (unless theta_rd2 is given)"),
        Option("theta_rd1", _OPT_FLOAT, None, -pi, pi, "pick hold angle [rad] instead of the pick point",
               optional=True),
        Option("theta_rd2", _OPT_FLOAT, None, -pi, pi, "place hold angle [rad] instead of the place point",
               optional=True),
        Option("m_obj", _FLOAT, 0.3, 0.0, 1e3, "object mass [kg] of the planner"),
        Option("a", _FLOAT, 4.0, 0.0, 1e6, "payload sigmoid steepness [1/s]"),
        Option("t_act", _FLOAT, 40.0, 0.0, 1e6, "grasp time [s]"),
        Option("rate", _FLOAT, 0.1, 0.0, 100.0, "ramp speed [rad/s]"),
        Option("t_hold", _FLOAT, 30.0, 0.0, 1e6, "simulated place phase after the ramp [s]"),
        Option("reach_tol", _FLOAT, 0.01, 0.0, 10.0, "largest pick/place point offset [m]"),
        Option("margin", _FLOAT, 0.05, 0.0, 1.0, "hold angles keep |theta_rd| >= theta_rd* + margin [rad]"),
        Option("lead_time", _FLOAT, 3.0, 0.0, 1e6, "simulate from lead_time before the fold, from the "
               "quasi-static state [s]; 0: the whole run from t = 0"),
        Option("rtol", _FLOAT, 1e-6, 1e-14, 1e-2, "integrator relative tolerance"),
        Option("atol", _FLOAT, 1e-8, 1e-16, 1e-2, "integrator absolute tolerance"),
        Option("dt_out", _FLOAT, 0.02, 1e-5, 10.0, "trajectory output interval [s]"),
        Option("place_tol", _FLOAT, 0.05, 0.0, 10.0, "planner success: final tip within place_tol of the "
               "place point [m]"),
        # open-loop chain batches through mujoco.rollout
        Option("rollout_batch", _INT, 8, 1, 100000, "chain rollouts per run"),
        Option("rollout_steps", _INT, 1000, 1, 10_000_000, "steps per chain rollout"),
        Option("rollout_threads", _INT, 1, 1, 256, "mujoco.rollout threads inside the task"),
        Option("rollout_perturbation", _FLOAT, 0.01, 0.0, 10.0, "std of the joint perturbations [rad]"),
        Option("seed", _INT, 0, 0, 2**63 - 1, "seed of the per-run random numbers (rollout perturbations)"),
    ]
    return {o.name: o for o in opts}


OPTIONS: dict[str, Option] = _options()
PARAM_FIELDS: dict[str, str] = {f.name: (_INT if f.name == "n" else _FLOAT) for f in dataclasses.fields(Params)}
assert not set(OPTIONS) & set(PARAM_FIELDS)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check_value(where: str, v, typ: str, *, lo=None, hi=None):
    """Type (and range) check of one value; returns it normalised (float, int or tuple)."""
    if typ == _FLOAT:
        if not _is_num(v):
            raise ValueError(f"{where} must be {typ}, got {v!r} ({type(v).__name__})")
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"{where} must be finite, got {v}")
    elif typ == _INT:
        if not _is_int(v):
            raise ValueError(f"{where} must be {typ}, got {v!r} ({type(v).__name__})")
        v = int(v)
    elif typ == _VEC2:
        if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_num(x) for x in v)):
            raise ValueError(f"{where} must be {typ}, got {v!r}")
        v = (float(v[0]), float(v[1]))
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"{where} must be finite, got {v}")
        return v
    else:  # pragma: no cover - schema error
        raise AssertionError(typ)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{where} = {v} is out of range; valid range [{lo}, {hi}]")
    return v


# =============================================================================================
# Recorders
# =============================================================================================
@dataclass(frozen=True)
class Recorder:
    """A named quantity recorded per run: ``func(ctx) -> float | int | str`` on a
    :class:`RunContext`; ``kinds``: the model kinds it works on; ``unit`` and ``doc`` for help."""

    name: str
    func: Callable[[RunContext], Any]
    kinds: tuple[str, ...] = MODEL_KINDS
    unit: str = ""
    doc: str = ""
    planner: bool = False  # uses the pick-and-place planner (needs dm = 0: m_obj is its payload)


RECORDERS: dict[str, Recorder] = {}


def register_recorder(name: str, *, kinds: Sequence[str] = MODEL_KINDS, unit: str = "", doc: str = "",
                      planner: bool = False):
    """Decorator adding ``func(ctx)`` to :data:`RECORDERS` as ``name``. The function must live in
    an importable module (the workers import it by name)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"recorder name must be an identifier, got {name!r}")
    if name in OPTIONS or name in PARAM_FIELDS or name in FIXED_COLUMNS_HEAD + FIXED_COLUMNS_TAIL + ("model",):
        raise ValueError(f"recorder name {name!r} clashes with a parameter, option or column")
    bad = [k for k in kinds if k not in MODEL_KINDS]
    if bad:
        raise ValueError(f"recorder {name!r}: unknown model kinds {bad}")

    def deco(func):
        RECORDERS[name] = Recorder(name, func, tuple(kinds), unit, doc or (func.__doc__ or "").strip(), planner)
        return func

    return deco


class _Lazy:
    """Compute once per run; an exception is kept and raised again for every later use."""

    def __init__(self, fn):
        self.fn = fn
        self.done = False
        self.value = None
        self.exc: BaseException | None = None

    def get(self):
        if not self.done:
            try:
                self.value = self.fn()
            except Exception as exc:  # noqa: BLE001 - re-raised to every user
                self.exc = exc
            self.done = True
        if self.exc is not None:
            raise self.exc
        return self.value


_LOCAL = threading.local()
_CACHE_SIZE = 4


def _cached_object(key, build):
    """Per-thread LRU of models/chains (thread-local: the models are not thread-safe)."""
    cache = getattr(_LOCAL, "cache", None)
    if cache is None:
        cache = _LOCAL.cache = collections.OrderedDict()
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    obj = build()
    cache[key] = obj
    while len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)
    return obj


class RunContext:
    """What a recorder sees of one run.

    Attributes:
      kind: ``'cp'``, ``'sp'`` or ``'chain'``; params: the run's :class:`Params` (``params.dm``
        is the payload); options: every option (defaults filled in); dm: ``params.dm``.
    Lazily built (shared by the recorders of the run): :attr:`model` (CP/SP, built with
    ``dm = 0``; pass ``dm`` explicitly), :attr:`chain` (MuJoCo chain, ``dm = 0``),
    :meth:`plan` and :meth:`pick_place` (the planner and its simulation).
    """

    def __init__(self, scenario: Mapping[str, Any]):
        self.kind = scenario["model"]
        self.params = Params(**scenario["params"])
        self.options = dict(scenario["options"])
        self.dm = self.params.dm
        self._bare = self.params.replace(dm=0.0)
        self._plan = _Lazy(self._make_plan)
        self._result = _Lazy(self._make_result)

    def option(self, name: str):
        return self.options[name]

    @property
    def model(self):
        """The CP or SP model of the run (``kind`` cp/sp), built on the params with ``dm = 0``."""
        if self.kind == "cp":
            from rsip.models.cp import CurvatureModel

            return _cached_object(("cp", self._bare), lambda: CurvatureModel(self._bare))
        if self.kind == "sp":
            from rsip.models.sp import StrainModel

            return _cached_object(("sp", self._bare), lambda: StrainModel(self._bare))
        raise ValueError(f"model kind {self.kind!r} has no CP/SP model")

    @property
    def chain(self):
        """The MuJoCo chain (``n_links``, ``chain_timestep``) on the params with ``dm = 0``."""
        from rsip.mujoco.chain import Chain

        n, h = self.options["n_links"], self.options["chain_timestep"]
        return _cached_object(("chain", self._bare, n, h), lambda: Chain(self._bare, n_links=n, timestep=h))

    def plan(self):
        """The pick-and-place plan (:func:`rsip.planning.plan_pick_and_place`) on :attr:`model`."""
        return self._plan.get()

    def _make_plan(self):
        from rsip.planning import plan_pick_and_place

        o = self.options
        kw = {k: o[k] for k in ("m_obj", "a", "t_act", "rate", "t_hold", "reach_tol", "margin")}
        if o["theta_rd1"] is None:
            kw["pick"] = list(o["pick"])
        else:
            kw["theta_rd1"] = o["theta_rd1"]
        if o["theta_rd2"] is None:
            kw["place"] = list(o["place"])
        else:
            kw["theta_rd2"] = o["theta_rd2"]
        return plan_pick_and_place(self.model, **kw)

    def pick_place(self):
        """The simulated plan (:func:`rsip.planning.run_pick_and_place`)."""
        return self._result.get()

    def _make_result(self):
        from rsip.planning import run_pick_and_place

        plan = self.plan()
        o = self.options
        lead = o["lead_time"]
        t_start = max(0.0, plan.t_fold - lead) if lead > 0.0 else None
        if t_start is not None and t_start <= 0.0:
            t_start = None
        return run_pick_and_place(plan, t_start=t_start, rtol=o["rtol"], atol=o["atol"], dt_out=o["dt_out"])


def _zd_equilibria(ctx: RunContext):
    from rsip.analysis import zero_dynamics_equilibria

    return zero_dynamics_equilibria(ctx.model, ctx.options["theta_rd"], dm=ctx.dm)


def _chain_equilibria(ctx: RunContext):
    return ctx.chain.static_equilibria(ctx.options["theta_rd"], ctx.dm)


@register_recorder("theta_star", unit="rad")
def _rec_theta_star(ctx: RunContext) -> float:
    """``theta_rd*(dm)``: smallest positive zero-dynamics fold angle (CP/SP:
    :func:`rsip.analysis.critical_angle`; chain: :meth:`Chain.blue_sky_angle`, nan without a fold)."""
    if ctx.kind == "chain":
        return ctx.chain.blue_sky_angle(ctx.dm)
    from rsip.analysis import critical_angle

    return critical_angle(ctx.model, dm=ctx.dm)


@register_recorder("theta_star_negative", kinds=("cp", "sp"), unit="rad")
def _rec_theta_star_negative(ctx: RunContext) -> float:
    """Largest negative zero-dynamics fold angle (the twin of ``theta_star``); nan if none."""
    from rsip.analysis import trace_zero_dynamics

    neg = [f.value for f in trace_zero_dynamics(ctx.model, dm=ctx.dm).folds if f.value < 0.0]
    return float(max(neg)) if neg else math.nan


@register_recorder("n_equilibria_at")
def _rec_n_equilibria(ctx: RunContext) -> int:
    """Number of zero-dynamics equilibria (chain: static equilibria) at ``theta_rd``."""
    return len(_chain_equilibria(ctx) if ctx.kind == "chain" else _zd_equilibria(ctx))


@register_recorder("n_stable_at")
def _rec_n_stable(ctx: RunContext) -> int:
    """Number of stable ones among them."""
    eqs = _chain_equilibria(ctx) if ctx.kind == "chain" else _zd_equilibria(ctx)
    return int(sum(bool(e.stable) for e in eqs))


@register_recorder("chain_theta_star", unit="rad")
def _rec_chain_theta_star(ctx: RunContext) -> float:
    """The chain's blue-sky angle at ``dm`` (``n_links`` links), for any model kind."""
    return ctx.chain.blue_sky_angle(ctx.dm)


@register_recorder("chain_theta_star_error", kinds=("cp", "sp"), unit="rad")
def _rec_chain_theta_star_error(ctx: RunContext) -> float:
    """``theta_star(model) - theta_star(chain)``."""
    return _rec_theta_star(ctx) - ctx.chain.blue_sky_angle(ctx.dm)


@register_recorder("chain_tip_error", kinds=("cp", "sp"), unit="m")
def _rec_chain_tip_error(ctx: RunContext) -> float:
    """Largest distance from a stable model equilibrium's tip at ``theta_rd`` to the nearest
    stable chain equilibrium's tip (``n_links``); nan if either has none."""
    mod = [ctx.model.tip_position(e.q) for e in _zd_equilibria(ctx) if e.stable]
    ch = [e.tip for e in _chain_equilibria(ctx) if e.stable]
    if not mod or not ch:
        return math.nan
    ch_arr = np.asarray(ch)
    return float(max(np.min(np.linalg.norm(ch_arr - np.asarray(p)[None, :], axis=1)) for p in mod))


@register_recorder("chain_drift", unit="m")
def _rec_chain_drift(ctx: RunContext) -> float:
    """Open-loop chain batch through ``mujoco.rollout``: from the first stable static equilibrium
    at ``theta_rd`` (perturbed: ``rollout_batch`` draws of N(0, rollout_perturbation) on the free
    joints, seeded by ``seed``), under its constant holding torque, ``rollout_steps`` steps on
    ``rollout_threads`` threads; the largest tip excursion from the equilibrium tip [m]."""
    from rsip.errors import NumericalError
    from rsip.mujoco.chain import open_loop_rollout

    o = ctx.options
    chain = ctx.chain
    stable = [e for e in chain.static_equilibria(o["theta_rd"], ctx.dm) if e.stable]
    if not stable:
        raise NumericalError(f"no stable chain equilibrium at theta_rd = {o['theta_rd']}", where="chain_drift")
    eq = stable[0]
    rng = np.random.default_rng(o["seed"])
    qpos = np.repeat(eq.qpos[None, :], o["rollout_batch"], axis=0)
    qpos[:, 1:] += rng.normal(0.0, o["rollout_perturbation"], size=(o["rollout_batch"], chain.n_links - 1))
    chain.set_payload(ctx.dm)
    try:
        states = chain.full_state(qpos)
        res = open_loop_rollout(chain, states, np.full((1, 1, 1), eq.base_torque), nstep=o["rollout_steps"],
                                nthread=o["rollout_threads"])
    finally:
        chain.set_payload(0.0)
    if not np.all(np.isfinite(res.tip)):
        raise NumericalError("non-finite chain state in the rollout", where="chain_drift")
    return float(np.max(np.linalg.norm(res.tip - eq.tip[None, None, :], axis=-1)))


@register_recorder("plan_ok", kinds=("cp", "sp"), planner=True)
def _rec_plan_ok(ctx: RunContext) -> int:
    """1 if the planner accepts the task (points reachable, a snap on the loaded branch), else 0."""
    try:
        ctx.plan()
    except ValueError:
        return 0
    return 1


@register_recorder("planner_success", kinds=("cp", "sp"), planner=True)
def _rec_planner_success(ctx: RunContext) -> int:
    """1 if the plan is made, the simulated rod snaps once after the grasp onto the place side and
    ends within ``place_tol`` of the place point; 0 otherwise (a rejected plan included)."""
    try:
        plan = ctx.plan()
    except ValueError:
        return 0
    res = ctx.pick_place()
    snaps = [e for e in res.snaps if e.time >= plan.t_act]
    side = int(np.sign(plan.q_place[1]))  # the branch of the planned place equilibrium
    ok = len(snaps) == 1 and snaps[0].branch_after == side and res.place_error <= ctx.options["place_tol"]
    return int(ok)


@register_recorder("predicted_snap_time", kinds=("cp", "sp"), unit="s", planner=True)
def _rec_predicted_snap(ctx: RunContext) -> float:
    """The plan's ``t_fold + predicted_delay`` (no simulation)."""
    return ctx.plan().predicted_snap_time


@register_recorder("snap_time", kinds=("cp", "sp"), unit="s", planner=True)
def _rec_snap_time(ctx: RunContext) -> float:
    """Simulated time of the first snap after the grasp [s] (nan without one)."""
    return ctx.pick_place().snap_time


@register_recorder("snap_lag", kinds=("cp", "sp"), unit="s", planner=True)
def _rec_snap_lag(ctx: RunContext) -> float:
    """``snap_time - t_fold`` [s]."""
    return ctx.pick_place().snap_lag


@register_recorder("n_snaps", kinds=("cp", "sp"), planner=True)
def _rec_n_snaps(ctx: RunContext) -> int:
    """Number of snaps detected in the simulated run."""
    return len(ctx.pick_place().snaps)


@register_recorder("place_error", kinds=("cp", "sp"), unit="m", planner=True)
def _rec_place_error(ctx: RunContext) -> float:
    """Final tip distance to the planned place point [m]."""
    return ctx.pick_place().place_error


@register_recorder("final_branch", kinds=("cp", "sp"), planner=True)
def _rec_final_branch(ctx: RunContext) -> int:
    """Branch label (``sign(theta_0)`` with hysteresis, :func:`rsip.planning.branch_labels`) at the
    end of the simulated run: +1, -1 (0: undecided)."""
    from rsip.planning import branch_labels

    return int(branch_labels(ctx.pick_place().trajectory.q[:, 1])[-1])


# =============================================================================================
# The sweep description
# =============================================================================================
@dataclass(frozen=True)
class Axis:
    """One axis: ``name`` (Params field, option or ``"model"``), its ``values``, how they were
    given (``kind``: grid, list, random) and its zip ``group`` (None: its own)."""

    name: str
    values: tuple
    kind: str
    group: str | None = None

    def __len__(self) -> int:
        return len(self.values)


@dataclass(frozen=True)
class Run:
    """One run: position ``index`` in the sweep, ``run_id`` (hash of ``scenario``), the axis
    ``values`` and the full ``scenario`` (model, params, options, record)."""

    index: int
    run_id: str
    values: dict
    scenario: dict


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep (see the module documentation). ``runs`` is the expanded list."""

    name: str
    model: str
    params: dict
    options: dict
    axes: tuple[Axis, ...]
    record: tuple[str, ...]
    description: str = ""
    seed: int | None = None
    source: str = "sweep"
    runs: tuple[Run, ...] = field(default=(), repr=False)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    @property
    def columns(self) -> tuple[str, ...]:
        return FIXED_COLUMNS_HEAD + self.axis_names + self.record + FIXED_COLUMNS_TAIL

    def __len__(self) -> int:
        return len(self.runs)

    def to_dict(self) -> dict:
        return {
            "schema": SCHEMA_VERSION,
            "name": self.name,
            "description": self.description,
            "seed": self.seed,
            "base": {"model": self.model, "params": self.params, "options": self.options},
            "axes": [{"name": a.name, "kind": a.kind, "group": a.group, "values": list(a.values)} for a in self.axes],
            "record": list(self.record),
            "n_runs": len(self.runs),
        }


_TOP_KEYS = {"name": "a string", "description": "a string", "seed": "an integer", "record": "a list of strings",
             "base": "a table", "axes": "an array of tables ([[axes]])"}
_BASE_KEYS = {"model", "params", "options"}
_AXIS_KEYS = {"name", "group", "values", "start", "stop", "num", "step", "spacing", "random", "low", "high",
              "mean", "std", "sigma", "seed"}
_RANDOM = {"uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("mean", "sigma"),
           "integers": ("low", "high")}


def _field_type(name: str) -> tuple[str, float | None, float | None]:
    if name in PARAM_FIELDS:
        return PARAM_FIELDS[name], None, None
    o = OPTIONS[name]
    return o.type, o.lo, o.hi


def _known_names() -> str:
    return (f"Params fields: {', '.join(PARAM_FIELDS)}; options: {', '.join(OPTIONS)}; or 'model'")


def load_spec(path: str | os.PathLike) -> SweepSpec:
    """Read and fully validate a sweep file (TOML); ``ValueError`` names the file and the key."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read sweep file {path}: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return parse_spec(data, source=str(path))


def parse_spec(data: Mapping[str, Any], *, source: str = "sweep") -> SweepSpec:
    """Validate a sweep given as a mapping (the parsed TOML) and expand its runs."""
    w = source
    if not isinstance(data, Mapping):
        raise ValueError(f"{w}: a sweep must be a table, got {type(data).__name__}")  # noqa: TRY004 (bad input: ValueError)
    for key in data:
        if key not in _TOP_KEYS:
            raise ValueError(f"{w}: unknown key '{key}' (allowed: {', '.join(_TOP_KEYS)})")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"{w}: 'name' (a non-empty string) is required")
    if any(c in name for c in "/\\\0"):
        raise ValueError(f"{w}: 'name' must not contain path separators, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{w}: 'description' must be a string, got {description!r}")  # noqa: TRY004 (bad input: ValueError)
    seed = data.get("seed")
    if seed is not None and (not _is_int(seed) or seed < 0):
        raise ValueError(f"{w}: 'seed' must be a non-negative integer, got {seed!r}")

    # --- record
    record = data.get("record")
    if record is None:
        raise ValueError(f"{w}: 'record' (a list of recorder names) is required; recorders: {', '.join(RECORDERS)}")
    if not isinstance(record, list) or not record or not all(isinstance(r, str) for r in record):
        raise ValueError(f"{w}: 'record' must be a non-empty list of strings, got {record!r}")
    for r in record:
        if r not in RECORDERS:
            raise ValueError(f"{w}: record: unknown recorder '{r}' (known: {', '.join(RECORDERS)})")
    if len(set(record)) != len(record):
        raise ValueError(f"{w}: record: a recorder is listed twice in {record}")

    # --- base
    base = data.get("base", {})
    if not isinstance(base, Mapping):
        raise ValueError(f"{w}: 'base' must be a table, got {base!r}")  # noqa: TRY004 (bad input: ValueError)
    for key in base:
        if key not in _BASE_KEYS:
            raise ValueError(f"{w}: unknown key 'base.{key}' (allowed: {', '.join(sorted(_BASE_KEYS))})")
    model = base.get("model", "cp")
    if model not in MODEL_KINDS:
        raise ValueError(f"{w}: 'base.model' must be one of {MODEL_KINDS}, got {model!r}")
    bparams = base.get("params", {})
    if not isinstance(bparams, Mapping):
        raise ValueError(f"{w}: 'base.params' must be a table, got {bparams!r}")  # noqa: TRY004 (bad input: ValueError)
    params: dict[str, Any] = {}
    for key, v in bparams.items():
        if key not in PARAM_FIELDS:
            raise ValueError(f"{w}: unknown key 'base.params.{key}' (Params fields: {', '.join(PARAM_FIELDS)})")
        params[key] = _check_value(f"{w}: 'base.params.{key}'", v, PARAM_FIELDS[key])
    try:
        Params(**params)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{w}: base.params: {exc}") from None
    bopts = base.get("options", {})
    if not isinstance(bopts, Mapping):
        raise ValueError(f"{w}: 'base.options' must be a table, got {bopts!r}")  # noqa: TRY004 (bad input: ValueError)
    options: dict[str, Any] = {}
    for key, v in bopts.items():
        if key not in OPTIONS:
            raise ValueError(f"{w}: unknown key 'base.options.{key}' (options: {', '.join(OPTIONS)})")
        o = OPTIONS[key]
        options[key] = _check_value(f"{w}: 'base.options.{key}'", v, o.type, lo=o.lo, hi=o.hi)

    # --- axes
    raw_axes = data.get("axes")
    if raw_axes is None:
        raise ValueError(f"{w}: at least one axis is required ([[axes]] tables)")
    if not isinstance(raw_axes, list) or not raw_axes or not all(isinstance(a, Mapping) for a in raw_axes):
        raise ValueError(f"{w}: 'axes' must be a non-empty array of tables ([[axes]]), got {raw_axes!r}")
    axes = tuple(_parse_axis(w, i, a, seed) for i, a in enumerate(raw_axes))
    names = [a.name for a in axes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{w}: axes: '{dup[0]}' is given twice")
    groups: dict[str, list[Axis]] = {}
    for a in axes:
        if a.group is not None:
            groups.setdefault(a.group, []).append(a)
    for g, members in groups.items():
        lens = {len(a) for a in members}
        if len(lens) > 1:
            raise ValueError(f"{w}: axes of group '{g}' must have equal lengths (zipped), got "
                             + ", ".join(f"{a.name}: {len(a)}" for a in members))
    spec = SweepSpec(name=name, model=model, params=params, options=options, axes=axes, record=tuple(record),
                     description=description, seed=seed, source=source)
    return dataclasses.replace(spec, runs=tuple(_expand(spec)))


def _parse_axis(w: str, i: int, a: Mapping[str, Any], seed: int | None) -> Axis:
    where = f"{w}: axes[{i}]"
    for key in a:
        if key not in _AXIS_KEYS:
            raise ValueError(f"{where}: unknown key '{key}' (allowed: {', '.join(sorted(_AXIS_KEYS))})")
    name = a.get("name")
    if not isinstance(name, str):
        raise ValueError(f"{where}: 'name' (a string) is required")  # noqa: TRY004 (bad input: ValueError)
    where = f"{w}: axes[{i}] ('{name}')"
    if name != "model" and name not in PARAM_FIELDS and name not in OPTIONS:
        raise ValueError(f"{where}: unknown axis '{name}' ({_known_names()})")
    group = a.get("group")
    if group is not None and (not isinstance(group, str) or not group):
        raise ValueError(f"{where}: 'group' must be a non-empty string, got {group!r}")
    modes = [m for m, keys in (("list", ("values",)), ("grid", ("start", "stop", "step", "spacing")),
                               ("random", ("random",))) if any(k in a for k in keys)]
    if len(modes) > 1 or (not modes and "num" not in a):
        raise ValueError(f"{where}: give exactly one of 'values' (a list), 'start'/'stop'/'num' or 'step' "
                         f"(a grid), 'random' (draws); got {'none' if not modes else ' and '.join(modes)}")
    if not modes and "num" in a:
        modes = ["grid"]
    mode = modes[0]
    allowed = {"list": {"values"}, "grid": {"start", "stop", "num", "step", "spacing"},
               "random": {"random", "num", "seed", *(k for ks in _RANDOM.values() for k in ks)}}[mode]
    for key in a:
        if key not in allowed | {"name", "group"}:
            raise ValueError(f"{where}: key '{key}' does not belong to a {mode} axis")
    if name == "model":
        if mode != "list":
            raise ValueError(f"{where}: the 'model' axis must be a list of {MODEL_KINDS}")
        vals = a["values"]
        if not isinstance(vals, list) or not vals:
            raise ValueError(f"{where}: 'values' must be a non-empty list, got {vals!r}")
        for v in vals:
            if v not in MODEL_KINDS:
                raise ValueError(f"{where}: 'values': unknown model kind {v!r} (one of {MODEL_KINDS})")
        return _checked_axis(where, Axis(name, tuple(vals), mode, group))
    typ, lo, hi = _field_type(name)
    if mode == "list":
        vals = a["values"]
        if not isinstance(vals, list):
            raise ValueError(f"{where}: 'values' must be a list, got {vals!r}")
        if not vals:
            raise ValueError(f"{where}: empty range: 'values' is an empty list")
        out = tuple(_check_value(f"{where}: values[{j}]", v, typ, lo=lo, hi=hi) for j, v in enumerate(vals))
        return _checked_axis(where, Axis(name, out, mode, group))
    if typ == _VEC2:
        raise ValueError(f"{where}: '{name}' is a point: give it as 'values' (a list of [x, y])")
    if mode == "grid":
        for key in ("start", "stop"):
            if key not in a:
                raise ValueError(f"{where}: a grid needs '{key}'")
            if not _is_num(a[key]) or not math.isfinite(a[key]):
                raise ValueError(f"{where}: '{key}' must be a finite number, got {a[key]!r}")
        start, stop = float(a["start"]), float(a["stop"])
        spacing = a.get("spacing", "linear")
        if spacing not in ("linear", "log"):
            raise ValueError(f"{where}: 'spacing' must be 'linear' or 'log', got {spacing!r}")
        if ("num" in a) == ("step" in a):
            raise ValueError(f"{where}: a grid needs exactly one of 'num' and 'step'")
        if "num" in a:
            num = a["num"]
            if not _is_int(num):
                raise ValueError(f"{where}: 'num' must be an integer, got {num!r}")
            if num < 1:
                raise ValueError(f"{where}: empty range: 'num' = {num} (need >= 1)")
            if num > 1 and start == stop:
                raise ValueError(f"{where}: empty range: start == stop = {start} with num = {num}")
            if num > MAX_RUNS:
                raise ValueError(f"{where}: 'num' = {num} is more than {MAX_RUNS}")
            if spacing == "log":
                if start <= 0 or stop <= 0:
                    raise ValueError(f"{where}: a log grid needs start, stop > 0, got {start}, {stop}")
                grid = np.geomspace(start, stop, num)
            else:
                grid = np.linspace(start, stop, num)
        else:
            step = a["step"]
            if spacing != "linear":
                raise ValueError(f"{where}: 'step' works with linear spacing only")
            if not _is_num(step) or not math.isfinite(step) or step == 0:
                raise ValueError(f"{where}: 'step' must be a non-zero finite number, got {step!r}")
            n = math.floor((stop - start) / step + 1e-9) + 1
            if n < 1:
                raise ValueError(f"{where}: empty range: from start = {start} by step = {step} never reaches "
                                 f"stop = {stop}")
            if n > MAX_RUNS:
                raise ValueError(f"{where}: the grid has {n} points, more than {MAX_RUNS}")
            grid = start + step * np.arange(n)
        vals = _typed_grid(where, grid, typ)
    else:
        dist = a["random"]
        if dist not in _RANDOM:
            raise ValueError(f"{where}: 'random' must be one of {tuple(_RANDOM)}, got {dist!r}")
        for key in (k for ks in _RANDOM.values() for k in ks):
            if key in a and key not in _RANDOM[dist]:
                raise ValueError(f"{where}: key '{key}' does not belong to a '{dist}' draw "
                                 f"(needs {', '.join(_RANDOM[dist])})")
        for key in _RANDOM[dist]:
            if key not in a:
                raise ValueError(f"{where}: a '{dist}' draw needs '{key}'")
            if not _is_num(a[key]) or not math.isfinite(a[key]):
                raise ValueError(f"{where}: '{key}' must be a finite number, got {a[key]!r}")
        num = a.get("num")
        if not _is_int(num):
            raise ValueError(f"{where}: random draws need 'num' (an integer), got {num!r}")
        if num < 1:
            raise ValueError(f"{where}: empty range: 'num' = {num} (need >= 1)")
        if num > MAX_RUNS:
            raise ValueError(f"{where}: 'num' = {num} is more than {MAX_RUNS}")
        aseed = a.get("seed")
        if aseed is not None and (not _is_int(aseed) or aseed < 0):
            raise ValueError(f"{where}: 'seed' must be a non-negative integer, got {aseed!r}")
        if aseed is None:
            if seed is None:
                raise ValueError(f"{where}: random draws need a 'seed' (here or at the top of the file)")
            aseed = [seed, zlib.crc32(name.encode())]
        rng = np.random.default_rng(aseed)
        p1, p2 = (float(a[k]) for k in _RANDOM[dist])
        if dist == "uniform":
            if not p1 < p2:
                raise ValueError(f"{where}: empty range: low = {p1} must be < high = {p2}")
            draws = rng.uniform(p1, p2, num)
        elif dist == "normal":
            if p2 < 0:
                raise ValueError(f"{where}: 'std' must be >= 0, got {p2}")
            draws = rng.normal(p1, p2, num)
        elif dist == "lognormal":
            if p2 < 0:
                raise ValueError(f"{where}: 'sigma' must be >= 0, got {p2}")
            draws = rng.lognormal(p1, p2, num)
        else:
            if typ != _INT:
                raise ValueError(f"{where}: 'integers' draws are for integer fields; '{name}' is {typ}")
            if not (float(p1).is_integer() and float(p2).is_integer()) or p1 > p2:
                raise ValueError(f"{where}: 'integers' needs integer low <= high, got {p1}, {p2}")
            draws = rng.integers(int(p1), int(p2), num, endpoint=True)
        if typ == _INT and dist != "integers":
            raise ValueError(f"{where}: '{name}' is an integer: use random = 'integers'")
        vals = tuple(int(v) for v in draws) if typ == _INT else tuple(float(v) for v in draws)
    for j, v in enumerate(vals):
        _check_value(f"{where}: value {j}", v, typ, lo=lo, hi=hi)
    return _checked_axis(where, Axis(name, vals, mode, group))


def _typed_grid(where: str, grid: np.ndarray, typ: str) -> tuple:
    if typ == _INT:
        r = np.round(grid)
        if np.any(np.abs(grid - r) > 1e-9 * np.maximum(1.0, np.abs(grid))):
            raise ValueError(f"{where}: the grid {grid.tolist()} has non-integer values for an integer field")
        return tuple(int(v) for v in r)
    # 12 significant digits: 0.015, not 0.015000000000000001, in the table and the run keys
    return tuple(float(f"{v:.12g}") for v in grid)


def _checked_axis(where: str, ax: Axis) -> Axis:
    if len(set(ax.values)) != len(ax.values) and ax.kind != "random":
        seen = set()
        for v in ax.values:
            if v in seen:
                raise ValueError(f"{where}: the value {v!r} is given twice")
            seen.add(v)
    return ax


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def run_key(scenario: Mapping[str, Any]) -> str:
    """The run's key: the first 20 hex digits of SHA-256 of its canonical scenario JSON."""
    return hashlib.sha256(_canonical(scenario).encode()).hexdigest()[:20]


def _expand(spec: SweepSpec) -> list[Run]:
    w = spec.source
    # product over groups (ungrouped axes are groups of one), zip within a group
    blocks: list[list[Axis]] = []
    index_of: dict[str, int] = {}
    for a in spec.axes:
        if a.group is None:
            blocks.append([a])
        elif a.group in index_of:
            blocks[index_of[a.group]].append(a)
        else:
            index_of[a.group] = len(blocks)
            blocks.append([a])
    total = math.prod(len(b[0]) for b in blocks)
    if total > MAX_RUNS:
        raise ValueError(f"{w}: the sweep has {total} runs, more than {MAX_RUNS}")
    defaults = {k: (list(o.default) if isinstance(o.default, tuple) else o.default) for k, o in OPTIONS.items()}
    runs: list[Run] = []
    seen: dict[str, int] = {}
    for index, combo in enumerate(itertools.product(*(range(len(b[0])) for b in blocks))):
        values: dict[str, Any] = {}
        for b, j in zip(blocks, combo):
            for a in b:
                values[a.name] = a.values[j]
        model = values.get("model", spec.model)
        pkw = dict(spec.params)
        opts = dict(defaults)
        opts.update({k: (list(v) if isinstance(v, tuple) else v) for k, v in spec.options.items()})
        for k, v in values.items():
            if k in PARAM_FIELDS:
                pkw[k] = v
            elif k in OPTIONS:
                opts[k] = list(v) if isinstance(v, tuple) else v
        what = ", ".join(f"{k} = {v!r}" for k, v in values.items())
        try:
            params = Params(**pkw)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{w}: run {index} ({what}): {exc}") from None
        for r in spec.record:
            rec = RECORDERS[r]
            if model not in rec.kinds:
                raise ValueError(f"{w}: record: '{r}' does not work on model '{model}' (run {index}); "
                                 f"it needs one of {rec.kinds}")
            if rec.planner and params.dm != 0.0:
                raise ValueError(f"{w}: record: '{r}' (the planner) needs dm = 0, got dm = {params.dm} "
                                 f"(run {index}); the planner's payload is the option 'm_obj'")
        if model == "sp":
            try:
                import rsip.models.sp  # noqa: F401
            except ImportError as exc:
                raise ValueError(f"{w}: model 'sp' is not available ({exc})") from None
        scenario = {"schema": SCHEMA_VERSION, "model": model, "params": params.to_dict(), "options": opts,
                    "record": sorted(spec.record)}
        key = run_key(scenario)
        if key in seen:
            raise ValueError(f"{w}: runs {seen[key]} and {index} ({what}) are the same scenario "
                             "(repeated axis values?)")
        seen[key] = index
        runs.append(Run(index=index, run_id=key, values=_jsonable(values), scenario=scenario))
    return runs


def _jsonable(values: Mapping[str, Any]) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in values.items()}


# =============================================================================================
# Executing one run (in a worker)
# =============================================================================================
def _scalar(name: str, v):
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, str):
        return v
    raise TypeError(f"recorder {name!r} returned {type(v).__name__}, not a number or string")


def execute_run(task: Mapping[str, Any]) -> dict:
    """Run the recorders of one run (``task``: ``run_id``, ``index``, ``values``, ``scenario``) and
    return its row. Exceptions of recorders are caught into the row; nothing here writes files."""
    t0 = time.perf_counter()
    scenario = task["scenario"]
    record: dict[str, Any] = {}
    # the recorders that failed, grouped by the exception (one failed plan fails several)
    errors: dict[int, tuple[list[str], BaseException]] = {}
    funcs = task.get("funcs") or {}
    names = task["record"] if "record" in task else scenario["record"]
    try:
        ctx = RunContext(scenario)
    except Exception as exc:  # noqa: BLE001 - any failure is the run's error
        ctx = None
        errors[id(exc)] = (["scenario"], exc)
    for name in names:
        record[name] = None
        if ctx is None:
            continue
        try:
            func = funcs.get(name) or RECORDERS[name].func
            record[name] = _scalar(name, func(ctx))
        except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
            errors.setdefault(id(exc), ([], exc))[0].append(name)
    text = "; ".join(f"{', '.join(who)}: {type(exc).__name__}: {_one_line(str(exc))}"
                     for who, exc in errors.values())
    return {
        "run_id": task["run_id"],
        "index": task["index"],
        "values": task["values"],
        "record": record,
        "status": "error" if errors else "ok",
        "error": text,
        "wall_s": time.perf_counter() - t0,
    }


def _one_line(s: str) -> str:
    return " ".join(s.split())[:2000]


def _task(run: Run, record: Sequence[str]) -> dict:
    # recorders registered outside this module travel as references (pickled by module and
    # name: the worker imports their module, which must be importable there)
    funcs = {r: RECORDERS[r].func for r in record if RECORDERS[r].func.__module__ != __name__}
    return {"run_id": run.run_id, "index": run.index, "values": run.values, "scenario": run.scenario,
            "record": list(record), "funcs": funcs}


# =============================================================================================
# Result storage
# =============================================================================================
def _write_row(runs_dir: Path, row: Mapping[str, Any]) -> Path:
    """Write ``runs/<run_id>.json`` atomically (temporary file, fsync, rename)."""
    path = runs_dir / f"{row['run_id']}.json"
    tmp = runs_dir / f".{row['run_id']}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
    data = json.dumps(row, allow_nan=True).encode()
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def _row_problem(row, stem: str, record: Sequence[str] | None) -> str | None:
    """What is wrong with a row read from ``runs/<stem>.json`` (None: a valid row). With
    ``record`` (the sweep's recorders), an ``ok`` row must hold a number or string for each."""
    if not isinstance(row, dict):
        return f"not a JSON object ({type(row).__name__})"
    if row.get("run_id") != stem:
        return f"run_id {row.get('run_id')!r} differs from the file name"
    if row.get("status") not in ("ok", "error"):
        return f"status {row.get('status')!r} is neither 'ok' nor 'error'"
    rec = row.get("record")
    if not isinstance(rec, dict):
        return f"record is {type(rec).__name__}, not an object"
    if not _is_int(row.get("index")) or not isinstance(row.get("values"), dict):
        return "index or values missing"
    if not isinstance(row.get("error"), str) or not _is_num(row.get("wall_s")):
        return "error or wall_s missing"
    if record is not None:
        missing = [r for r in record if r not in rec]
        extra = sorted(set(rec) - set(record))
        if missing or extra:
            return f"record lacks {missing}" if missing else f"record has recorders not in the sweep: {extra}"
    if row["status"] == "ok":
        if not rec:
            return "status 'ok' with an empty record"
        bad = [k for k, v in rec.items() if not (_is_num(v) or isinstance(v, str))]
        if bad:
            return f"status 'ok' but no value for {bad}"
        if row["error"]:
            return "status 'ok' with an error text"
    return None


def _read_rows(runs_dir: Path, record: Sequence[str] | None = None) -> tuple[dict[str, dict], list[str]]:
    """Every valid row in ``runs_dir`` by run_id, and ``"NAME: why"`` for each file that is not
    one (unreadable, truncated, or a row that fails :func:`_row_problem` against ``record``)."""
    rows: dict[str, dict] = {}
    bad: list[str] = []
    if not runs_dir.is_dir():
        return rows, bad
    for p in sorted(runs_dir.glob("*.json")):
        if p.name.startswith("."):
            continue
        try:
            row = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            bad.append(f"{p.name}: unreadable ({type(exc).__name__})")
            continue
        why = _row_problem(row, p.stem, record)
        if why is not None:
            bad.append(f"{p.name}: {why}")
            continue
        rows[p.stem] = row
    return rows, bad


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return json.dumps(v)
    return str(v)


def _write_csv(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    from rsip.io import atomic_path

    with atomic_path(path, suffix=".csv") as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        wr = csv.writer(fh)
        wr.writerow(columns)
        for row in rows:
            wr.writerow([_fmt(row.get(c)) for c in columns])
        fh.flush()
        os.fsync(fh.fileno())


def _flat(row: Mapping[str, Any]) -> dict:
    out = {"run_id": row["run_id"], "index": row["index"]}
    out.update(row["values"])
    out.update(row["record"])
    out.update(status=row["status"], error=row["error"], wall_s=row["wall_s"])
    return out


def _parse_cell(s: str):
    if s == "":
        return None
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        pass
    if s.startswith("["):
        with contextlib.suppress(ValueError):
            return json.loads(s)
    return s


def read_table(path: str | os.PathLike) -> list[dict]:
    """Read a ``results.csv`` back as a list of row dicts (numbers parsed, empty cells None)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: (v if k in ("run_id", "status", "error") else _parse_cell(v)) for k, v in r.items()}
                for r in csv.DictReader(fh)]


@dataclass
class SweepResult:
    """The outcome of :func:`run_sweep`.

    Attributes:
      spec; out: the output folder; rows: one dict per run in sweep order (the CSV's columns;
      recorded values that failed are None); columns; csv_path; plots: the per-axis PNGs;
      n_total: runs in the sweep; n_done_now: runs executed by this call; n_skipped: runs found
      already done; n_error: rows with status 'error'; n_missing: runs without a row (interrupted);
      wall_s: wall time of this call.
    """

    spec: SweepSpec
    out: Path
    rows: list[dict]
    columns: tuple[str, ...]
    csv_path: Path
    plots: list[Path]
    n_total: int
    n_done_now: int
    n_skipped: int
    n_error: int
    n_missing: int
    wall_s: float

    @property
    def complete(self) -> bool:
        return self.n_missing == 0

    def column(self, name: str) -> np.ndarray:
        """One column as an array (floats where possible; None -> nan)."""
        vals = [r.get(name) for r in self.rows]
        try:
            return np.array([math.nan if v is None else v for v in vals], dtype=float)
        except (TypeError, ValueError):
            return np.array(vals, dtype=object)

    def to_pandas(self):  # pragma: no cover - optional dependency
        import pandas as pd

        return pd.DataFrame(self.rows, columns=list(self.columns))


# =============================================================================================
# Progress
# =============================================================================================
class _Progress:
    def __init__(self, total: int, skipped: int, *, enabled: bool, stream=None):
        self.total, self.skipped = total, skipped
        self.todo = total - skipped
        self.done = 0
        self.errors = 0
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.t0 = time.perf_counter()
        self.last = -1e9
        try:
            self.tty = self.stream.isatty()
        except (AttributeError, ValueError):
            self.tty = False
        self.every = 0.25 if self.tty else 5.0

    def start(self, executor: str) -> None:
        if self.enabled:
            self.stream.write(f"sweep: {self.total} runs, {self.skipped} already done, {self.todo} to run "
                              f"({executor})\n")
            self.stream.flush()

    def update(self, row: Mapping[str, Any]) -> None:
        self.done += 1
        self.errors += row.get("status") == "error"
        now = time.perf_counter()
        step = max(1, self.todo // 20)
        if self.enabled and (now - self.last >= self.every or self.done == self.todo
                             or (not self.tty and self.done % step == 0)):
            self.last = now
            self._write(now)

    def _write(self, now: float) -> None:
        el = now - self.t0
        rate = self.done / el if el > 0 else 0.0
        left = self.todo - self.done
        eta = left / rate if rate > 0 else math.inf
        msg = (f"sweep: {self.skipped + self.done}/{self.total} done ({self.errors} errors), "
               f"{rate:.2f} runs/s, ETA {_hms(eta)}")
        if self.tty:
            self.stream.write("\r" + msg.ljust(78) + ("\n" if left == 0 else ""))
        else:
            self.stream.write(msg + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty and self.done != self.todo:
            self.stream.write("\n")
            self.stream.flush()


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = round(s)
    h, r = divmod(s, 3600)
    m, s = divmod(r, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


# =============================================================================================
# Executors
# =============================================================================================
def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _mp_context():
    """forkserver where there is one (a clean single-threaded parent for the workers, which are
    forked from it with rsip already imported), else spawn."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["rsip.sweep"])
        return ctx
    return multiprocessing.get_context("spawn")


def _lost_row(task: Mapping[str, Any], why: str) -> dict:
    return {"run_id": task["run_id"], "index": task["index"], "values": task["values"],
            "record": {r: None for r in task["record"]}, "status": "error", "error": _one_line(why),
            "wall_s": math.nan}


def _run_processes(tasks: list[dict], workers: int, retries: int, sink: Callable[[dict], None]) -> None:
    """ProcessPoolExecutor. A worker that dies (segfault, OOM kill) breaks the pool: the runs in
    flight then are each run alone in a one-process pool (so a crash is that run's own), up to
    ``retries + 1`` times, before the others go on in a new pool."""
    pending = {t["run_id"]: t for t in tasks}
    while pending:
        nproc = min(workers, len(pending))
        broken = _pool_pass(pending, nproc, sink)
        # the pool hands out work in submission order: the runs in flight when it broke are among
        # the first nproc + 1 of those left
        for rid in [rid for rid in pending if rid in broken][: nproc + 1]:
            task = pending.pop(rid)
            for _ in range(retries + 1):
                if not _pool_pass({rid: task}, 1, sink):
                    break
            else:
                sink(_lost_row(task, f"its worker process died each of {retries + 1} times it ran alone"))


def _pool_pass(pending: dict[str, dict], nproc: int, sink: Callable[[dict], None]) -> set[str]:
    """Run ``pending`` in one pool; finished runs are sunk and removed; returns the ids whose
    futures failed with a broken pool (still in ``pending``)."""
    pool = cf.ProcessPoolExecutor(max_workers=nproc, mp_context=_mp_context())
    broken: set[str] = set()
    try:
        futs = {pool.submit(execute_run, t): rid for rid, t in pending.items()}
        for fut in cf.as_completed(futs):
            rid = futs[fut]
            try:
                row = fut.result()
            except cf.process.BrokenProcessPool:
                broken.add(rid)
                continue
            except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                row = _lost_row(pending[rid], f"{type(exc).__name__}: {exc}")
            pending.pop(rid, None)
            sink(row)
    except BaseException:
        _terminate(pool)
        raise
    pool.shutdown(wait=not broken, cancel_futures=True)
    return broken


def _terminate(pool: cf.ProcessPoolExecutor) -> None:
    """Stop a pool now (interrupted sweep): cancel the queue and end the workers, which would
    otherwise finish their current run first."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(timeout=5)


def _run_dask(tasks: list[dict], *, scheduler: str | None, workers: int, retries: int,
              sink: Callable[[dict], None]) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - optional dependency
        raise ValueError(f"executor 'dask' needs dask[distributed] installed ({exc})") from None
    import logging

    with contextlib.ExitStack() as stack:
        if scheduler is None:
            cluster = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                       dashboard_address=":0", silence_logs=logging.ERROR))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout=30))
            except OSError as exc:
                raise ValueError(f"cannot connect to the Dask scheduler at {scheduler}: {exc}") from None
        token = uuid.uuid4().hex[:8]
        futs = {}
        for t in tasks:
            f = client.submit(execute_run, t, key=f"rsip-run-{t['run_id']}-{token}", pure=False, retries=retries)
            futs[f] = t
        try:
            for fut in as_completed(list(futs)):
                t = futs.pop(fut)
                try:
                    row = fut.result()
                except (cf.CancelledError, OSError) as exc:
                    # the cluster went away (not the run's fault): no row, a re-run resumes
                    raise RsipError(f"the Dask cluster lost run {t['run_id']} ({type(exc).__name__}: {exc}); "
                                    "the rows so far are kept, re-run to resume") from exc
                except Exception as exc:  # noqa: BLE001 - KilledWorker (it killed its workers): the run's error
                    row = _lost_row(t, f"{type(exc).__name__}: {exc}")
                fut.release()
                sink(row)
        finally:
            if futs:
                client.cancel(list(futs))


# =============================================================================================
# run_sweep
# =============================================================================================
def run_sweep(
    spec: SweepSpec | str | os.PathLike | Mapping[str, Any],
    *,
    out: str | os.PathLike | None = None,
    executor: str = "processes",
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    retries: int = 2,
    retry_errors: bool = False,
    plots: bool = True,
) -> SweepResult:
    """Run a sweep; resume from the rows already in ``out``.

    Args:
      spec: a :class:`SweepSpec`, a path to a sweep file, or the parsed mapping.
      out: output folder (default ``out/sweep_<name>``); created if needed.
      executor: ``"processes"`` (ProcessPoolExecutor, default) or ``"dask"``; a ``scheduler``
        address implies ``"dask"``.
      scheduler: Dask scheduler address (``tcp://host:port``); None with ``"dask"``: a LocalCluster.
      workers: worker processes (default: all cores; ignored with a scheduler address).
      progress: done/total, rate and ETA on stderr.
      retries: Dask task retries / process-pool restarts per run.
      retry_errors: run again the runs whose rows have status 'error'.
      plots: write the per-axis summary plots.
    """
    t0 = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec) if isinstance(spec, (str, os.PathLike)) else parse_spec(spec)
    if executor not in ("processes", "dask"):
        raise ValueError(f"executor must be 'processes' or 'dask', got {executor!r}")
    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler:
            raise ValueError(f"scheduler must be an address string, got {scheduler!r}")
        executor = "dask"
    if workers is None:
        workers = _default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
    out = Path(out) if out is not None else Path("out") / f"sweep_{spec.name}"
    runs_dir = out / "runs"
    try:
        runs_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create output folder {out}: {exc}") from None
    if not os.access(runs_dir, os.W_OK):
        raise ValueError(f"output folder {runs_dir} is not writable")
    from rsip.io import atomic_write_text

    atomic_write_text(out / "sweep.json", json.dumps(spec.to_dict(), indent=1, allow_nan=True) + "\n")

    existing, bad = _read_rows(runs_dir, spec.record)
    by_id = {r.run_id: r for r in spec.runs}
    have = {rid: row for rid, row in existing.items() if rid in by_id}
    if retry_errors:
        have = {rid: row for rid, row in have.items() if row["status"] == "ok"}
    stale = len(existing) - len({rid for rid in existing if rid in by_id})
    if progress and stale:
        print(f"sweep: {stale} row file(s) in {runs_dir} are not runs of this sweep (ignored)", file=sys.stderr)
    if bad:  # reported even when quiet: a bad row is never counted as done
        more = f"; ... ({len(bad) - 10} more)" if len(bad) > 10 else ""
        print(f"sweep: {len(bad)} row file(s) in {runs_dir} are not valid rows, those runs are done again: "
              + "; ".join(bad[:10]) + more, file=sys.stderr)
    todo = [_task(r, spec.record) for r in spec.runs if r.run_id not in have]
    prog = _Progress(len(spec.runs), len(spec.runs) - len(todo), enabled=progress)
    prog.start(executor if scheduler is None else f"dask at {scheduler}")
    done_now = 0

    def sink(row: dict) -> None:
        nonlocal done_now
        _write_row(runs_dir, row)
        have[row["run_id"]] = row
        done_now += 1
        prog.update(row)

    try:
        if todo:
            if executor == "processes":
                _run_processes(todo, workers, retries, sink)
            else:
                _run_dask(todo, scheduler=scheduler, workers=workers, retries=retries, sink=sink)
    finally:
        prog.close()
        rows_all, _ = _read_rows(runs_dir, spec.record)
        rows = [_flat(rows_all[r.run_id]) for r in spec.runs if r.run_id in rows_all]
        csv_path = out / "results.csv"
        _write_csv(csv_path, spec.columns, rows)
    plot_paths = _plot_axes(spec, rows, out / "plots") if plots and rows else []
    n_err = sum(r["status"] == "error" for r in rows)
    res = SweepResult(spec=spec, out=out, rows=rows, columns=spec.columns, csv_path=csv_path, plots=plot_paths,
                      n_total=len(spec.runs), n_done_now=done_now, n_skipped=len(spec.runs) - len(todo),
                      n_error=n_err, n_missing=len(spec.runs) - len(rows), wall_s=time.perf_counter() - t0)
    if progress:
        print(f"sweep: {len(rows)}/{len(spec.runs)} rows ({n_err} errors) in {csv_path}; "
              f"{done_now} run now in {res.wall_s:.1f} s", file=sys.stderr)
    return res


# =============================================================================================
# Summary plots
# =============================================================================================
def _numeric(v) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)):
        return float(v)
    return None


def _plot_axes(spec: SweepSpec, rows: list[dict], folder: Path) -> list[Path]:
    """One PNG per axis: each numeric recorded quantity (and the ok fraction if some runs failed)
    against the axis."""
    from matplotlib.figure import Figure

    from rsip.io import atomic_path

    folder.mkdir(parents=True, exist_ok=True)
    quantities = [q for q in spec.record if any(_numeric(r.get(q)) is not None for r in rows)]
    extra = any(r["status"] != "ok" for r in rows)
    panels = quantities + (["ok fraction"] if extra else [])
    if not panels:
        return []
    paths = []
    for ax_spec in spec.axes:
        name = ax_spec.name
        cats = list(ax_spec.values)
        numeric_axis = all(_numeric(v) is not None for v in cats)

        def xs_of(v, cats=cats, numeric_axis=numeric_axis):
            return float(v) if numeric_axis else float(cats.index(v) if v in cats else -1)

        # a second axis with few values (not zipped with this one) splits the lines
        others = [a for a in spec.axes if a.name != name and (a.group is None or a.group != ax_spec.group)
                  and 1 < len(set(map(_key, a.values))) <= 8]
        split = others[0] if len(others) == 1 else None
        ncol = min(3, len(panels))
        nrow = math.ceil(len(panels) / ncol)
        fig = Figure(figsize=(4.2 * ncol, 3.2 * nrow), constrained_layout=True)
        axs = fig.subplots(nrow, ncol, squeeze=False).ravel()
        for pan, ax in zip(panels, axs):
            def get(r, q=pan):
                return (1.0 if r["status"] == "ok" else 0.0) if q == "ok fraction" else _numeric(r.get(q))
            pts = [(xs_of(r[name]), get(r), r.get(split.name) if split else None) for r in rows]
            pts = [p for p in pts if p[1] is not None]
            if not pts:
                continue
            x = np.array([p[0] for p in pts])
            y = np.array([p[1] for p in pts])
            ax.plot(x, y, ".", ms=3, alpha=0.35, color="0.4")
            series = [(None, np.ones(len(pts), bool))]
            if split is not None:
                series = [(v, np.array([_key(p[2]) == _key(v) for p in pts])) for v in split.values]
            for label, mask in series:
                if not mask.any():
                    continue
                ux = np.unique(x[mask])
                if len(ux) < len(x[mask]) or split is not None or ax_spec.kind != "random":
                    my = [np.nanmean(y[mask][x[mask] == u]) if np.any(np.isfinite(y[mask][x[mask] == u]))
                          else np.nan for u in ux]
                    ax.plot(ux, my, ".-" if len(ux) <= 30 else "-", lw=1.2, ms=4, label=None if label is None else f"{split.name} = {label}")
            unit = RECORDERS[pan].unit if pan in RECORDERS else ""
            ax.set(xlabel=name, ylabel=f"{pan} [{unit}]" if unit else pan)
            if ax_spec.kind == "grid" and numeric_axis and len(cats) > 2:
                vals = np.asarray(cats, float)
                if np.all(vals > 0) and np.allclose(np.diff(np.log(vals)), np.log(vals[1] / vals[0])) \
                        and not np.allclose(np.diff(vals), vals[1] - vals[0]):
                    ax.set_xscale("log")
            if not numeric_axis:
                ax.set_xticks(range(len(cats)), [str(c) for c in cats])
            if split is not None:
                ax.legend(fontsize=7)
        for ax in axs[len(panels):]:
            ax.set_visible(False)
        fig.suptitle(f"{spec.name}: against {name} ({len(rows)} runs)")
        path = folder / f"{_safe(name)}.png"
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=110)
        paths.append(path)
    return paths


def _key(v):
    return tuple(v) if isinstance(v, list) else v


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


# =============================================================================================
# Command line
# =============================================================================================
def build_sweep_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """The arguments of ``rsip sweep`` (added to ``parser``, e.g. a subparser, or a new one)."""
    ap = parser if parser is not None else argparse.ArgumentParser(
        prog="rsip sweep", description="run a parameter sweep described by a TOML file")
    ap.add_argument("spec", metavar="SPEC", nargs="?", help="the sweep file (TOML)")
    ap.add_argument("--list", action="store_true", help="list the recorders, options and Params fields")
    ap.add_argument("--out", default=None, help="output folder (default out/sweep_<name>); re-running into it "
                    "resumes")
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="Dask scheduler address (tcp://host:port): run on that cluster")
    ap.add_argument("--executor", choices=("processes", "dask"), default="processes",
                    help="local processes (default) or Dask (a LocalCluster unless --scheduler)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    ap.add_argument("--retries", type=int, default=2, help="retries of a run whose worker died (default 2)")
    ap.add_argument("--retry-errors", action="store_true", help="run again the runs that recorded an error")
    ap.add_argument("--check", action="store_true", help="validate the file and print the number of runs")
    ap.add_argument("--no-plots", action="store_true", help="skip the per-axis plots")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return ap


def sweep_command(args: argparse.Namespace) -> int:
    """Run ``rsip sweep`` from parsed arguments (ValueError propagates: bad input)."""
    if args.list:
        print(describe())
        return 0
    if args.spec is None:
        raise ValueError("give a sweep file (SPEC), or --list")
    spec = load_spec(args.spec)
    if args.check:
        print(f"{spec.source}: valid; {len(spec.runs)} runs over " + ", ".join(
            f"{a.name} ({len(a)})" for a in spec.axes) + f"; recording {', '.join(spec.record)}")
        return 0
    res = run_sweep(spec, out=args.out, executor=args.executor, scheduler=args.scheduler, workers=args.workers,
                    progress=not args.quiet, retries=args.retries, retry_errors=args.retry_errors,
                    plots=not args.no_plots)
    print(f"wrote {res.csv_path} ({len(res.rows)} rows, {res.n_error} with errors"
          + (f", {res.n_missing} missing" if res.n_missing else "") + ")"
          + (f" and {len(res.plots)} plots in {res.out / 'plots'}" if res.plots else ""))
    return 0 if res.complete else 1


def describe() -> str:
    """The recorders, options and Params fields a sweep file can use (``rsip sweep --list``)."""
    lines = ["recorders (record = [...]; kinds: the base models they work on):"]
    for r in RECORDERS.values():
        unit = f" [{r.unit}]" if r.unit else ""
        lines.append(f"  {r.name}{unit} ({'/'.join(r.kinds)}): {' '.join(r.doc.split())}")
    lines.append("options ([base.options] or axes):")
    for o in OPTIONS.values():
        lines.append(f"  {o.name} = {o.default!r} ({o.type}): {o.doc}")
    lines.append("Params fields ([base.params] or axes): " + ", ".join(PARAM_FIELDS))
    lines.append(f"models (base.model or a 'model' axis): {', '.join(MODEL_KINDS)}")
    return "\n".join(lines)


def sweep_status(args: argparse.Namespace) -> int:
    """:func:`sweep_command` with the statuses of a sweep that stopped short: 1 (the cluster went
    away: :class:`RsipError`), 130 (interrupted); the rows so far are kept either way. Bad input
    (``ValueError``) propagates."""
    try:
        return sweep_command(args)
    except RsipError as exc:
        print(f"rsip sweep: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rsip sweep: interrupted; the rows written so far are kept (re-run to resume)", file=sys.stderr)
        return 130


def sweep_main(argv: Sequence[str] | None = None) -> int:
    """``rsip sweep SPEC [--scheduler tcp://...] [--out DIR] [--workers N] ...``; returns the exit
    status (0 done, 1 runs missing, 2 bad input, 130 interrupted: SIGINT, or SIGTERM, which stops
    the workers and writes the table of the rows so far as Ctrl-C does)."""
    from rsip.io import sigterm_as_interrupt

    args = build_sweep_parser().parse_args(argv)
    with sigterm_as_interrupt():
        try:
            return sweep_status(args)
        except ValueError as exc:
            print(f"rsip sweep: error: {exc}", file=sys.stderr)
            return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(sweep_main())
