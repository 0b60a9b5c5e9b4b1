"""The sweep file: its schema (options, Params fields, the recorder registry), its validation and
its expansion into runs.

A sweep file has these parts (every key is checked before anything runs; a bad key, type or range
raises ``ValueError`` naming it)::

    name = "fig4_payload"                  # required: names the sweep (and the default out folder)
    description = "theta_rd*(dm) for CP"   # optional
    seed = 7                               # optional: default seed of the random axes
    record = ["theta_star", "n_equilibria_at"]   # required: recorders (see RECORDERS)

    [base]                                 # the scenario every run starts from
    model = "CP"                           # a name of rsip.registry: "CP" (CurvatureModel), "SP"
                                           # (StrainModel), "chain" (MuJoCo); "cp", "sp": aliases
    [base.params]                          # any rsip.Params field
    k = 1.0
    tau_max = inf                          # inf (or "inf"): no torque limit, the Params default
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

    [monte_carlo]                          # optional: a Monte Carlo block of `samples` runs
    samples = 200                          # (:func:`sample_seeds`, :func:`draw_sample`): sample i
    seed = 7                               # draws every value from its own Generator, seeded by
    [monte_carlo.uncertainty]              # the i-th child of SeedSequence(seed) (else the file's
    J_r = ["uniform", 0.005, 0.02]         # seed); a distribution is [kind, p1, p2] (the kinds
    k = "+-10%"                            # of the random axes) or the text of
    beta = "lognormal(-2.3, 0.2)"          # :func:`parse_distribution` ("LO..HI", "+-10%", ...)

The Monte Carlo block is one zipped group of axes named ``"monte_carlo"``: the option ``seed`` (the
sample's own seed, from which its values are drawn again) and one axis per uncertain name; with
other axes it forms a Cartesian product as a group does. ``[[axes]]`` may then be left out.
:func:`rsip.transfer.monte_carlo` draws its samples with the same functions, so a sweep and a
study of the same uncertainty and seed run the same plants.

A *transfer run* is a run whose option ``controller`` is set (``"exact"``, ``"paper"``,
``"robust"``): the design model ``design_model`` (order ``design_n``, on the parameters of the
scenario ``scenario``) is fixed, the run's ``model`` and params are the plant, and the transfer
recorders (``base_error_max``, ``base_error_final``, ``tracked``, ``snap_time``, ``place_error``,
``peak_torque``) record one :func:`rsip.transfer.transfer_study` row of it. Without ``controller``
the transfer options are not part of the run (nor of its key), and ``snap_time`` and
``place_error`` are the planner's.


Each run is the base scenario with one value per axis; it is keyed by a hash of its *full* scenario
(model kind, every Params field, every option, the recorders: :func:`run_key`), so a re-run into
the same output folder skips the runs already done and a changed base gives new runs.

A recorder is a function ``func(ctx) -> float | int | str`` of a
:class:`rsip.sweep.recorders.RunContext`, added to :data:`RECORDERS` by :func:`register_recorder`
(the built-in ones live in :mod:`rsip.sweep.recorders`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import itertools
import json
import math
import os
import re
import tomllib
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rsip._check import MAX_VALUES
from rsip.params import Params
from rsip.registry import model_class, model_kind, model_names

if TYPE_CHECKING:
    from rsip.sweep.recorders import RunContext

__all__ = [
    "DISTRIBUTIONS",
    "FIXED_COLUMNS_HEAD",
    "FIXED_COLUMNS_TAIL",
    "MAX_RUNS",
    "MODEL_KINDS",
    "MONTE_CARLO_GROUP",
    "OPTIONS",
    "PARAM_FIELDS",
    "RECORDERS",
    "SCHEMA_VERSION",
    "TRANSFER_OPTIONS",
    "Axis",
    "Option",
    "Recorder",
    "Run",
    "SweepSpec",
    "check_distribution",
    "draw",
    "draw_sample",
    "load_spec",
    "parse_distribution",
    "parse_spec",
    "parse_uncertainty",
    "register_recorder",
    "run_key",
    "sample_seeds",
]

SCHEMA_VERSION = 1
MODEL_KINDS = model_names()  # rsip.registry's names
FIXED_COLUMNS_HEAD = ("run_id", "index")
FIXED_COLUMNS_TAIL = ("status", "error", "wall_s")
MAX_RUNS = 10_000_000

# =============================================================================================
# Options and parameter fields
# =============================================================================================
_FLOAT, _INT, _VEC2, _OPT_FLOAT = "a number", "an integer", "a point [x, y] (two numbers)", "a number"
# a number that may be +inf: a Params field whose own default is inf ("no limit", e.g. tau_max)
_INF_FLOAT = "a number or inf"
_INF_WORDS = ("inf", "+inf", "infinity", "+infinity")
_TEXT = "a string"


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
    choices: tuple[str, ...] = ()  # a string option: its valid values (empty: any non-empty string)


def _default(func: Callable, name: str):
    """The default of ``func``'s argument ``name``: the sweep restates no library default."""
    value = inspect.signature(func).parameters[name].default
    if value is inspect.Parameter.empty:  # pragma: no cover - schema error
        raise AssertionError(f"{func.__qualname__}({name}) has no default")
    return value


def _options() -> dict[str, Option]:
    """The options; their defaults are those of the library functions that take them: the chain
    (:mod:`rsip.mujoco.chain`), the planner (:func:`rsip.planning.plan_pick_and_place`), its
    simulation (:func:`rsip.planning.run_pick_and_place`), and the paper's pick and place points
    of the packaged scenario ``pick_place`` (``rsip/scenarios/pick_place.toml``)."""
    from rsip.mujoco.chain import DEFAULT_N_LINKS, DEFAULT_TIMESTEP
    from rsip.planning import plan_pick_and_place, run_pick_and_place
    from rsip.scenario import load_scenario

    task = load_scenario("pick_place").task
    pick, place = (tuple(float(x) for x in task[k]) for k in ("pick", "place"))

    def plan(name):
        return _default(plan_pick_and_place, name)

    def sim(name):
        return _default(run_pick_and_place, name)

    pi = math.pi
    opts = [
        Option("theta_rd", _FLOAT, 1.0, -pi, pi, "held base angle [rad] of the *_at recorders and the chain "
               "comparisons"),
        Option("n_links", _INT, DEFAULT_N_LINKS, 2, 2000, "links of the MuJoCo chain"),
        Option("chain_timestep", _FLOAT, DEFAULT_TIMESTEP, 1e-7, 0.1, "MuJoCo time step [s]"),
        # the pick-and-place planner (rsip.planning.plan_pick_and_place), Section V-A
        Option("pick", _VEC2, pick, doc="pick point [m] (unless theta_rd1 is given)"),
        Option("place", _VEC2, place, doc="place point [m] (unless theta_rd2 is given)"),
        Option("theta_rd1", _OPT_FLOAT, None, -pi, pi, "pick hold angle [rad] instead of the pick point",
               optional=True),
        Option("theta_rd2", _OPT_FLOAT, None, -pi, pi, "place hold angle [rad] instead of the place point",
               optional=True),
        Option("m_obj", _FLOAT, plan("m_obj"), 0.0, 1e3, "object mass [kg] of the planner"),
        Option("a", _FLOAT, plan("a"), 0.0, 1e6, "payload sigmoid steepness [1/s]"),
        Option("t_act", _FLOAT, plan("t_act"), 0.0, 1e6, "grasp time [s]"),
        Option("rate", _FLOAT, plan("rate"), 0.0, 100.0, "ramp speed [rad/s]"),
        Option("t_hold", _FLOAT, plan("t_hold"), 0.0, 1e6, "simulated place phase after the ramp [s]"),
        Option("reach_tol", _FLOAT, plan("reach_tol"), 0.0, 10.0, "largest pick/place point offset [m]"),
        Option("margin", _FLOAT, plan("margin"), 0.0, 1.0, "hold angles keep |theta_rd| >= theta_rd* + margin [rad]"),
        Option("lead_time", _FLOAT, 3.0, 0.0, 1e6, "simulate from lead_time before the fold, from the "
               "quasi-static state [s]; 0: the whole run from t = 0"),
        Option("rtol", _FLOAT, sim("rtol"), 1e-14, 1e-2, "integrator relative tolerance"),
        Option("atol", _FLOAT, sim("atol"), 1e-16, 1e-2, "integrator absolute tolerance"),
        Option("dt_out", _FLOAT, sim("dt_out"), 1e-5, 10.0, "trajectory output interval [s]"),
        Option("place_tol", _FLOAT, 0.05, 0.0, 10.0, "planner success: final tip within place_tol of the "
               "place point [m]"),
        # open-loop chain batches through mujoco.rollout
        Option("rollout_batch", _INT, 8, 1, 100000, "chain rollouts per run"),
        Option("rollout_steps", _INT, 1000, 1, 10_000_000, "steps per chain rollout"),
        Option("rollout_threads", _INT, 1, 1, 256, "mujoco.rollout threads inside the task"),
        Option("rollout_perturbation", _FLOAT, 0.01, 0.0, 10.0, "std of the joint perturbations [rad]"),
        Option("seed", _INT, 0, 0, 2**63 - 1, "seed of the per-run random numbers (rollout perturbations; "
               "a Monte Carlo sample's own seed)"),
        *_transfer_options(),
    ]
    return {o.name: o for o in opts}


def _transfer_options() -> list[Option]:
    """The options of a transfer run (:func:`rsip.transfer.transfer_study` on the run's plant):
    set ``controller`` to make a run one."""
    from rsip.registry import model_names as names
    from rsip.transfer.controllers import CONTROLLERS
    from rsip.transfer.study import DEFAULT_TRACKING_TOL

    return [
        Option("controller", _TEXT, None, doc="a transfer run: the controller designed on design_model and run "
               "on the run's model (exact, paper, robust; rsip.transfer.CONTROLLERS)", optional=True,
               choices=tuple(CONTROLLERS)),
        Option("design_model", _TEXT, "CP", doc="the design model of a transfer run (its parameters: the "
               "scenario's)", choices=names(contract=True)),
        Option("design_n", _INT, None, 1, 8, "the design model's order (default: the run's n; a CP/SP plant "
               "has the design's order, a chain fits its reduced view to it)", optional=True),
        Option("scenario", _TEXT, "fig5_step", doc="a scenario name or TOML path: the reference (or the "
               "pick-and-place plan), gains, initial state and t_final of a transfer run"),
        Option("t_final", _OPT_FLOAT, None, 1e-6, 1e7, "end time of a transfer run [s] (default the scenario's)",
               optional=True),
        Option("control_period", _OPT_FLOAT, None, 1e-7, 1e3, "zero-order hold of the controller output [s], a "
               "multiple of the chain's timestep; the robust controller is built for it (default: the "
               "plant's own)", optional=True),
        Option("tracking_tol", _FLOAT, DEFAULT_TRACKING_TOL, 0.0, 10.0, "a transfer run is tracked if it did "
               "not fail and its final base error is at most this [rad]"),
    ]


OPTIONS: dict[str, Option] = _options()


def _param_type(f: dataclasses.Field) -> str:
    """The sweep type of a Params field: ``n`` an integer; a field whose default is +inf (its "no
    limit") accepts inf too; the others finite numbers."""
    if f.name == "n":
        return _INT
    if isinstance(f.default, float) and math.isinf(f.default) and f.default > 0:
        return _INF_FLOAT
    return _FLOAT


PARAM_FIELDS: dict[str, str] = {f.name: _param_type(f) for f in dataclasses.fields(Params)}
assert not set(OPTIONS) & set(PARAM_FIELDS)
TRANSFER_OPTIONS = tuple(o.name for o in _transfer_options())
"""The options of a transfer run; a run without ``controller`` leaves them out of its scenario."""
MONTE_CARLO_GROUP = "monte_carlo"
"""The group name of the axes a ``[monte_carlo]`` table makes."""


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check_value(where: str, v, typ: str, *, lo=None, hi=None, choices: Sequence[str] = ()):
    """Type (and range, or choice) check of one value; returns it normalised (float, int, str or tuple)."""
    if typ == _TEXT:
        if not isinstance(v, str) or not v.strip():
            raise ValueError(f"{where} must be a non-empty string, got {v!r}")
        if choices and v not in choices:
            raise ValueError(f"{where} must be one of {', '.join(choices)}, got {v!r}")
        return v
    if typ == _INF_FLOAT:
        # TOML writes inf natively (tau_max = inf); the string "inf" is accepted too
        if isinstance(v, str) and v.strip().lower() in _INF_WORDS:
            v = math.inf
        if not _is_num(v):
            raise ValueError(f"{where} must be {typ}, got {v!r} ({type(v).__name__})")
        v = float(v)
        if math.isnan(v) or v == -math.inf:
            raise ValueError(f"{where} must be a finite number or inf, got {v}")
    elif typ == _FLOAT:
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
    transfer: bool = False  # on a transfer run (option controller set) it records the transfer row, any plant
    transfer_only: bool = False  # it has no meaning outside a transfer run


RECORDERS: dict[str, Recorder] = {}


def register_recorder(name: str, *, kinds: Sequence[str] = MODEL_KINDS, unit: str = "", doc: str = "",
                      planner: bool = False, transfer: bool = False, transfer_only: bool = False):
    """Decorator adding ``func(ctx)`` to :data:`RECORDERS` as ``name``. The function must live in
    an importable module (the workers import it by name). ``transfer``: on a transfer run (the
    option ``controller`` set) the recorder gives the transfer row's quantity, on every model kind
    (``kinds`` and ``planner`` then do not apply); ``transfer_only``: it works on transfer runs only."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"recorder name must be an identifier, got {name!r}")
    if name in OPTIONS or name in PARAM_FIELDS or name in FIXED_COLUMNS_HEAD + FIXED_COLUMNS_TAIL + ("model",):
        raise ValueError(f"recorder name {name!r} clashes with a parameter, option or column")
    kinds = tuple(model_kind(k, what=f"recorder {name!r}: a model kind") for k in kinds)

    def deco(func):
        RECORDERS[name] = Recorder(name, func, tuple(kinds), unit, doc or (func.__doc__ or "").strip(), planner,
                                   transfer or transfer_only, transfer_only)
        return func

    return deco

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
    monte_carlo: dict | None = None  # the [monte_carlo] table: samples, seed, uncertainty (absolute)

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
            "monte_carlo": self.monte_carlo,
            "n_runs": len(self.runs),
        }


_TOP_KEYS = {"name": "a string", "description": "a string", "seed": "an integer", "record": "a list of strings",
             "base": "a table", "axes": "an array of tables ([[axes]])", "monte_carlo": "a table"}
_BASE_KEYS = {"model", "params", "options"}
_AXIS_KEYS = {"name", "group", "values", "start", "stop", "num", "step", "spacing", "random", "low", "high",
              "mean", "std", "sigma", "seed"}
DISTRIBUTIONS: dict[str, tuple[str, str]] = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                                             "lognormal": ("mean", "sigma"), "integers": ("low", "high")}
"""The distributions of random draws and their two parameters: ``uniform`` on ``[low, high)``,
``normal`` (``mean``, ``std``), ``lognormal`` (``exp`` of a normal of ``mean`` and ``sigma``: numpy's
convention, so its median is ``exp(mean)``), ``integers`` on ``[low, high]`` (inclusive)."""
_RANDOM = DISTRIBUTIONS


# =============================================================================================
# Distributions (the random axes, the Monte Carlo block, rsip.transfer.monte_carlo)
# =============================================================================================
def check_distribution(where: str, dist: str, p1: float, p2: float, *, typ: str = _FLOAT, name: str = "the value",
                       key: str = "the distribution") -> tuple[str, float, float]:
    """``(dist, p1, p2)`` checked (:data:`DISTRIBUTIONS`): finite parameters, ``low < high`` for
    ``uniform``, ``std, sigma >= 0``, integer ``low <= high`` for ``integers``, which is for integer
    fields (``typ``) only and the only one they take. ``ValueError`` names ``where``."""
    if dist not in DISTRIBUTIONS:
        raise ValueError(f"{where}: {key} must be one of {tuple(DISTRIBUTIONS)}, got {dist!r}")
    k1, k2 = DISTRIBUTIONS[dist]
    for k, v in ((k1, p1), (k2, p2)):
        if not _is_num(v) or not math.isfinite(v):
            raise ValueError(f"{where}: '{k}' must be a finite number, got {v!r}")
    p1, p2 = float(p1), float(p2)
    if dist == "uniform" and not p1 < p2:
        raise ValueError(f"{where}: empty range: low = {p1} must be < high = {p2}")
    if dist in ("normal", "lognormal") and p2 < 0:
        raise ValueError(f"{where}: '{k2}' must be >= 0, got {p2}")
    if dist == "integers":
        if typ != _INT:
            raise ValueError(f"{where}: 'integers' draws are for integer fields; '{name}' is {typ}")
        if not (p1.is_integer() and p2.is_integer()) or p1 > p2:
            raise ValueError(f"{where}: 'integers' needs integer low <= high, got {p1}, {p2}")
    elif typ == _INT:
        raise ValueError(f"{where}: '{name}' is an integer: use {key} = 'integers'")
    return dist, p1, p2


def draw(dist: str, p1: float, p2: float, rng: np.random.Generator, size: int | None = None):
    """Draws of a checked distribution (:func:`check_distribution`) from ``rng``: a float (an int
    for ``integers``) for ``size=None``, else an array ``(size,)``."""
    if dist == "uniform":
        return rng.uniform(p1, p2, size)
    if dist == "normal":
        return rng.normal(p1, p2, size)
    if dist == "lognormal":
        return rng.lognormal(p1, p2, size)
    if dist == "integers":
        return rng.integers(int(p1), int(p2), size, endpoint=True)
    raise ValueError(f"unknown distribution {dist!r}; valid: {', '.join(DISTRIBUTIONS)}")


def _number(where: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{where}: {text.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: {text.strip()!r} is not a finite number")
    return v


def parse_distribution(where: str, value, *, nominal: float | None = None, typ: str = _FLOAT,
                       name: str = "the value") -> tuple[str, float, float]:
    """One distribution ``(kind, p1, p2)`` (absolute, checked) from ``value``:

    * a sequence ``(kind, p1, p2)`` of :data:`DISTRIBUTIONS`, e.g. ``("uniform", 0.005, 0.02)``,
      ``("normal", 1.0, 0.05)``, ``("lognormal", -2.3, 0.2)``;
    * the text ``"LO..HI"``: uniform on ``[LO, HI]`` (``integers`` for an integer field);
    * ``"+-P%"``: uniform on ``[v (1 - P/100), v (1 + P/100)]``, ``v`` the ``nominal`` value (the
      plant's without uncertainty); ``"+-X"``: uniform on ``[v - X, v + X]``;
    * ``"~P%"``: normal of mean ``v`` and standard deviation ``P/100 |v|``; ``"~X"``: std ``X``;
    * ``"KIND(P1, P2)"``: e.g. ``"normal(1, 0.05)"``, ``"lognormal(-2.3, 0.2)"``.

    A relative form needs a non-zero ``nominal``. ``ValueError`` names ``where`` and the form."""
    forms = "'LO..HI', '+-P%', '+-X', '~P%', '~X', 'KIND(P1, P2)' or [KIND, P1, P2]"
    if isinstance(value, (list, tuple)):
        if len(value) != 3 or not isinstance(value[0], str):
            raise ValueError(f"{where}: a distribution is [KIND, P1, P2] with KIND one of "
                             f"{', '.join(DISTRIBUTIONS)}, got {list(value)!r}")
        return check_distribution(where, value[0].strip(), value[1], value[2], typ=typ, name=name)
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{where}: a distribution is {forms}; got {value!r}")
    text = "".join(value.split())
    m = re.fullmatch(r"([a-z]+)\((.*),(.*)\)", text)
    if m:
        return check_distribution(where, m[1], _number(where, m[2]), _number(where, m[3]), typ=typ, name=name)
    if ".." in text and not text.startswith(("+-", "~")):
        lo, _, hi = text.partition("..")
        lo_v, hi_v = _number(where, lo), _number(where, hi)
        if typ == _INT:
            return check_distribution(where, "integers", lo_v, hi_v, typ=typ, name=name)
        return check_distribution(where, "uniform", lo_v, hi_v, typ=typ, name=name)
    for prefix, kind in (("+-", "uniform"), ("±", "uniform"), ("~", "normal")):
        if text.startswith(prefix):
            body = text[len(prefix):]
            rel = body.endswith("%")
            spread = _number(where, body[:-1] if rel else body)
            if spread < 0:
                raise ValueError(f"{where}: the spread in {value!r} must be >= 0")
            if nominal is None or not math.isfinite(nominal) or (rel and nominal == 0.0):
                raise ValueError(f"{where}: {value!r} is relative to the nominal value, which is "
                                 f"{nominal!r}; give an absolute range 'LO..HI' or [KIND, P1, P2]")
            width = spread / 100.0 * abs(nominal) if rel else spread
            if kind == "uniform":
                return check_distribution(where, kind, nominal - width, nominal + width, typ=typ, name=name)
            return check_distribution(where, kind, nominal, width, typ=typ, name=name)
    raise ValueError(f"{where}: a distribution is {forms}; got {value!r}")


def _split_top(text: str) -> list[str]:
    """``text`` split at the commas outside parentheses."""
    parts, depth, cur = [], 0, []
    for c in text:
        depth += (c == "(") - (c == ")")
        if c == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(c)
    parts.append("".join(cur))
    return parts


def parse_uncertainty(uncertainty, *, nominal: Mapping[str, float], types: Mapping[str, str] | None = None,
                      where: str = "uncertainty") -> dict[str, tuple[str, float, float]]:
    """The distributions ``{name: (kind, p1, p2)}`` (absolute, checked, sorted by name) of
    ``uncertainty``: a mapping ``{name: distribution}`` (:func:`parse_distribution`) or the text
    ``"NAME=DIST,NAME=DIST"`` (e.g. ``"J_r=0.005..0.02,k=+-10%"``). ``nominal``: the value of each
    name without uncertainty (the relative forms' reference); ``types``: the valid names and their
    types (default: the Params fields but ``n``). ``ValueError`` names a bad name or distribution."""
    if types is None:
        types = {k: t for k, t in PARAM_FIELDS.items() if k != "n"}
    if isinstance(uncertainty, str):
        items = {}
        for part in _split_top(uncertainty):
            if not part.strip():
                raise ValueError(f"{where}: empty entry in {uncertainty!r} (write NAME=DIST,NAME=DIST)")
            if "=" not in part:
                raise ValueError(f"{where}: {part.strip()!r} is not NAME=DIST (e.g. 'J_r=0.005..0.02,k=+-10%')")
            key, _, val = part.partition("=")
            key = key.strip()
            if key in items:
                raise ValueError(f"{where}: {key!r} given twice")
            items[key] = val
        uncertainty = items
    if not isinstance(uncertainty, Mapping) or not uncertainty:
        raise ValueError(f"{where}: give at least one uncertain quantity, as {{name: distribution}} or "
                         f"'NAME=DIST,...' (e.g. 'J_r=0.005..0.02,k=+-10%'), got {uncertainty!r}")
    out = {}
    for key in sorted(uncertainty):
        if key not in types:
            raise ValueError(f"{where}: {key!r} cannot be uncertain; valid: {', '.join(types)}")
        out[key] = parse_distribution(f"{where}: {key}", uncertainty[key], nominal=nominal.get(key),
                                      typ=types[key], name=key)
    return out


def sample_seeds(seed: int, samples: int) -> list[int]:
    """The seed of each of ``samples`` Monte Carlo samples: sample ``i`` has the ``i``-th child of
    ``numpy.random.SeedSequence(seed).spawn(samples)`` (independent of ``samples``: the first
    samples of a larger study are the same), as a 63-bit integer (its first 64-bit state word
    shifted right by one), so that ``numpy.random.default_rng(sample_seed)`` is that sample's
    Generator and the seed alone reproduces it."""
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not _is_int(samples) or not 1 <= samples <= MAX_RUNS:
        raise ValueError(f"samples must be an integer in [1, {MAX_RUNS}], got {samples!r}")
    return [int(c.generate_state(1, np.uint64)[0] >> np.uint64(1)) for c in np.random.SeedSequence(seed).spawn(samples)]


def draw_sample(distributions: Mapping[str, tuple[str, float, float]], sample_seed: int) -> dict[str, float | int]:
    """One sample's values: ``numpy.random.default_rng(sample_seed)`` draws one value of each
    distribution (:func:`parse_uncertainty`'s), in the order of the names sorted."""
    rng = np.random.default_rng(sample_seed)
    out: dict[str, float | int] = {}
    for name in sorted(distributions):
        dist, p1, p2 = distributions[name]
        v = draw(dist, p1, p2, rng)
        out[name] = int(v) if dist == "integers" else float(v)
    return out


def _field_type(name: str) -> tuple[str, float | None, float | None, tuple[str, ...]]:
    """``(type, lo, hi, choices)`` of a Params field or an option."""
    if name in PARAM_FIELDS:
        return PARAM_FIELDS[name], None, None, ()
    o = OPTIONS[name]
    return o.type, o.lo, o.hi, o.choices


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
    model = model_kind(base.get("model", "CP"), what=f"{w}: 'base.model'")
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
        options[key] = _check_value(f"{w}: 'base.options.{key}'", v, o.type, lo=o.lo, hi=o.hi, choices=o.choices)

    # --- axes (and the Monte Carlo block's)
    mc_table, mc_axes = None, ()
    if "monte_carlo" in data:
        mc_table, mc_axes = _parse_monte_carlo(w, data["monte_carlo"], seed, params, options)
    raw_axes = data.get("axes")
    if raw_axes is None and not mc_axes:
        raise ValueError(f"{w}: at least one axis is required ([[axes]] tables, or a [monte_carlo] table)")
    if raw_axes is None:
        raw_axes = []
    elif not isinstance(raw_axes, list) or not raw_axes or not all(isinstance(a, Mapping) for a in raw_axes):
        raise ValueError(f"{w}: 'axes' must be a non-empty array of tables ([[axes]]), got {raw_axes!r}")
    axes = tuple(_parse_axis(w, i, a, seed) for i, a in enumerate(raw_axes)) + mc_axes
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
                     description=description, seed=seed, source=source, monte_carlo=mc_table)
    return dataclasses.replace(spec, runs=tuple(_expand(spec)))


_MC_KEYS = {"samples": "an integer >= 1", "seed": "a non-negative integer",
            "uncertainty": "a table {name = distribution}"}


def _uncertain_types() -> dict[str, str]:
    """What a sweep's Monte Carlo block may draw: the Params fields and the numeric options (not
    ``seed``, which is the sample's own)."""
    opts = {k: o.type for k, o in OPTIONS.items() if o.type in (_FLOAT, _INT, _INF_FLOAT) and k != "seed"}
    return {**PARAM_FIELDS, **opts}


def _parse_monte_carlo(w: str, mc, seed: int | None, params: Mapping[str, Any],
                       options: Mapping[str, Any]) -> tuple[dict, tuple[Axis, ...]]:
    """The ``[monte_carlo]`` table: ``(its normalised form, its axes)``: the option ``seed`` (each
    sample's seed, :func:`sample_seeds`) and one axis per uncertain name (:func:`draw_sample`),
    zipped in the group :data:`MONTE_CARLO_GROUP`. The relative forms (``"+-10%"``) are relative
    to the base's value (params, options, else the option's default)."""
    where = f"{w}: monte_carlo"
    if not isinstance(mc, Mapping):
        raise ValueError(f"{where} must be a table ([monte_carlo]), got {mc!r}")  # noqa: TRY004 (bad input: ValueError)
    for key in mc:
        if key not in _MC_KEYS:
            raise ValueError(f"{where}: unknown key '{key}' (allowed: {', '.join(_MC_KEYS)})")
    samples = mc.get("samples")
    if not _is_int(samples) or not 1 <= samples <= MAX_RUNS:
        raise ValueError(f"{where}: 'samples' must be an integer in [1, {MAX_RUNS}], got {samples!r}")
    mseed = mc.get("seed", seed)
    if mseed is None:
        raise ValueError(f"{where}: the samples need a 'seed' (here or at the top of the file)")
    if not _is_int(mseed) or mseed < 0:
        raise ValueError(f"{where}: 'seed' must be a non-negative integer, got {mseed!r}")
    unc = mc.get("uncertainty")
    if not isinstance(unc, Mapping) or not unc:
        raise ValueError(f"{where}: 'uncertainty' must be a non-empty table {{name = distribution}} "
                         f"([monte_carlo.uncertainty]), got {unc!r}")
    nominal = {**{k: o.default for k, o in OPTIONS.items()}, **Params(**params).to_dict(), **options}
    types = _uncertain_types()
    dists = parse_uncertainty(unc, nominal=nominal, types=types, where=f"{where}.uncertainty")
    seeds = sample_seeds(mseed, samples)
    draws = [draw_sample(dists, s) for s in seeds]
    axes = [Axis("seed", tuple(seeds), "monte_carlo", MONTE_CARLO_GROUP)]
    for name in dists:
        typ, lo, hi, _ = _field_type(name)
        vals = tuple(d[name] for d in draws)
        for j, v in enumerate(vals):
            _check_value(f"{where}: sample {j} ({name})", v, typ, lo=lo, hi=hi)
        axes.append(Axis(name, vals, "monte_carlo", MONTE_CARLO_GROUP))
    table = {"samples": samples, "seed": mseed, "uncertainty": {k: list(v) for k, v in dists.items()}}
    return table, tuple(axes)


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
            raise ValueError(f"{where}: the 'model' axis must be a list of {', '.join(MODEL_KINDS)}")
        vals = a["values"]
        if not isinstance(vals, list) or not vals:
            raise ValueError(f"{where}: 'values' must be a non-empty list, got {vals!r}")
        vals = [model_kind(v, what=f"{where}: 'values': a model") for v in vals]
        return _checked_axis(where, Axis(name, tuple(vals), mode, group))
    typ, lo, hi, choices = _field_type(name)
    if mode == "list":
        vals = a["values"]
        if not isinstance(vals, list):
            raise ValueError(f"{where}: 'values' must be a list, got {vals!r}")
        if not vals:
            raise ValueError(f"{where}: empty range: 'values' is an empty list")
        out = tuple(_check_value(f"{where}: values[{j}]", v, typ, lo=lo, hi=hi, choices=choices)
                    for j, v in enumerate(vals))
        return _checked_axis(where, Axis(name, out, mode, group))
    if typ == _VEC2:
        raise ValueError(f"{where}: '{name}' is a point: give it as 'values' (a list of [x, y])")
    if typ == _TEXT:
        raise ValueError(f"{where}: '{name}' is a string: give it as 'values' (a list)")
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
        p1, p2 = (float(a[k]) for k in _RANDOM[dist])
        check_distribution(where, dist, p1, p2, typ=typ, name=name, key="random")
        draws = draw(dist, p1, p2, np.random.default_rng(aseed), num)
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
    if len(set(ax.values)) != len(ax.values) and ax.kind not in ("random", "monte_carlo"):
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
    importable: set[str] = set()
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
        transfer = opts["controller"] is not None
        for r in spec.record:
            rec = RECORDERS[r]
            if transfer and rec.transfer:
                continue  # a transfer recorder of a transfer run: any plant, any payload
            if rec.transfer_only:
                raise ValueError(f"{w}: record: '{r}' is a transfer recorder: it needs a transfer run, the "
                                 f"option 'controller' set to one of {', '.join(OPTIONS['controller'].choices)} "
                                 f"(run {index})")
            if model not in rec.kinds:
                raise ValueError(f"{w}: record: '{r}' does not work on model '{model}' (run {index}); "
                                 f"it needs one of {rec.kinds}")
            if rec.planner and params.dm != 0.0:
                raise ValueError(f"{w}: record: '{r}' (the planner) needs dm = 0, got dm = {params.dm} "
                                 f"(run {index}); the planner's payload is the option 'm_obj'")
        if transfer:
            _check_transfer_run(f"{w}: run {index} ({what})", model, params, opts)
        else:
            given = sorted((set(spec.options) | set(values)) & set(TRANSFER_OPTIONS))
            if given:
                raise ValueError(f"{w}: option(s) {given} belong to a transfer run: set the option 'controller' "
                                 f"({', '.join(OPTIONS['controller'].choices)}) too (run {index})")
            # not a transfer run: its scenario (and key) is that of a sweep without the transfer options
            opts = {k: v for k, v in opts.items() if k not in TRANSFER_OPTIONS}
        _check_run_size(f"{w}: run {index} ({what})", model, opts, spec.record)
        if model not in importable:
            try:
                model_class(model)  # imports it: a missing module is reported before anything runs
            except ValueError as exc:
                raise ValueError(f"{w}: {exc}") from None
            importable.add(model)
        scenario = {"schema": SCHEMA_VERSION, "model": model, "params": params.to_dict(), "options": opts,
                    "record": sorted(spec.record)}
        key = run_key(scenario)
        if key in seen:
            raise ValueError(f"{w}: runs {seen[key]} and {index} ({what}) are the same scenario "
                             "(repeated axis values?)")
        seen[key] = index
        runs.append(Run(index=index, run_id=key, values=_jsonable(values), scenario=scenario))
    return runs


_SCENARIOS: dict[str, Any] = {}


def _transfer_scenario(name: str):
    """The scenario of a transfer run, read once per process."""
    if name not in _SCENARIOS:
        from rsip.scenario import load_scenario

        _SCENARIOS[name] = load_scenario(name)
    return _SCENARIOS[name]


def _check_transfer_run(where: str, model: str, params: Params, opts: Mapping[str, Any]) -> None:
    """What a transfer run would refuse at its start, asked before anything runs: its scenario,
    the design's order on a CP/SP plant, the control period on the chain's time grid."""
    try:
        _transfer_scenario(opts["scenario"])
    except ValueError as exc:
        raise ValueError(f"{where}: option 'scenario': {exc}") from None
    n = opts["design_n"]
    if n is not None and model != "chain" and n != params.n:
        raise ValueError(f"{where}: design_n = {n} but the {model} plant has n = {params.n}: a CP/SP plant "
                         "has the design's order (set n, or leave design_n out)")
    cp = opts["control_period"]
    if cp is not None and model == "chain":
        h = opts["chain_timestep"]
        k = round(cp / h)
        if k < 1 or abs(k * h - cp) > 1e-9 * max(cp, h):
            raise ValueError(f"{where}: control_period = {cp:g} s must be a positive multiple of the chain's "
                             f"timestep chain_timestep = {h:g} s")


def _check_run_size(where: str, model: str, opts: Mapping[str, Any], record: Sequence[str]) -> None:
    """Refuse a run whose arrays would exceed :data:`rsip._check.MAX_VALUES` before anything runs:
    the chain batch of ``chain_drift`` records ``rollout_batch * rollout_steps`` states of at
    least ``2 n_links + 1`` values each (time, joint angles and velocities)."""
    if model == "chain" and "chain_drift" in record:
        size = opts["rollout_batch"] * opts["rollout_steps"] * (2 * opts["n_links"] + 1)
        if size > MAX_VALUES:
            raise ValueError(f"{where}: the chain_drift batch records rollout_batch * rollout_steps * "
                             f"(2 n_links + 1) = {opts['rollout_batch']} * {opts['rollout_steps']} * "
                             f"{2 * opts['n_links'] + 1} = {size:.3g} values, more than {MAX_VALUES:.3g}; "
                             "lower rollout_batch or rollout_steps")


def _jsonable(values: Mapping[str, Any]) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in values.items()}

