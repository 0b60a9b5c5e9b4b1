"""Scenario files (TOML) for the paper's Section V experiments, and running them.

A scenario is a data file (``rsip/scenarios/<name>.toml``; :func:`scenario_names` lists them)
with these tables; every key is optional unless marked, defaults are the paper's values:

* top level: ``name`` (str, required), ``description`` (str), ``kind`` (``"reference"``: a
  reference-tracking run, Fig. 5; ``"pick_place"``: Section V-A), ``model`` (``"CP"`` / ``"SP"``,
  the models of :mod:`rsip.registry` that follow the dynamics contract; ``"cp"``, ``"sp"``: aliases).
* ``[params]``: any :class:`rsip.Params` field.
* ``[reference]`` (kind ``reference``): ``kind`` = one of the ``<kind>_reference`` functions of
  :mod:`rsip.references` (``arctan``, ``constant``, ``ramp``, ``sine``, ``step``) and that
  function's arguments (those without a default are required).
* ``[controller]``: ``Q`` (2 diagonal entries or a 2x2 array), ``R``, or ``kp`` and ``kd``;
  ``torque_limit``, ``use_regularized``, ``rcond_warn``, ``rcond_tol`` (:class:`rsip.control.CollocatedPFL`).
* ``[initial]`` (kind ``reference``): ``kind = "equilibrium"`` with ``branch`` (+1/-1, the sign
  of ``theta_0``), optional ``theta_r`` (default ``theta_rd(t0)``) and ``dm`` [kg] (default: the
  model's ``params.dm``, i.e. ``[params] dm``); or
  ``kind = "state"`` with ``x0 = [q..., qd...]``.
* ``[simulation]``: ``t_final``, ``t0``, ``dt_out``, ``rtol``, ``atol``, ``method``.
* ``[task]`` (kind ``pick_place``): the arguments of
  :func:`rsip.planning.plan_pick_and_place` (``pick``, ``place`` or ``theta_rd1``, ``theta_rd2``,
  ``m_obj``, ``a``, ``t_act``, ``rate``, ``t_hold``, ``reach_tol``, ``margin``, ``theta_max``).

Loading checks every key against this schema: an unknown key or a value of the wrong type raises
``ValueError`` naming the file and the key (``controller.kpp``); values are then range-checked by
the objects they build (whose messages name the field).
"""

from __future__ import annotations

import dataclasses
import inspect
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rsip import references
from rsip.params import Params
from rsip.progress import ProgressArg
from rsip.registry import build_model, model_kind, model_names

__all__ = ["SCENARIO_DIR", "Scenario", "ScenarioRun", "load_scenario", "run_scenario", "scenario_names"]

SCENARIO_DIR = Path(__file__).with_name("scenarios")

_NUM = "a number"
_INT = "an integer"
_STR = "a string"
_BOOL = "a boolean"
_VEC = "a list of numbers"
_MAT = "a list of numbers or a list of lists of numbers"

_PARAM_TYPES = {f.name: (_INT if f.name == "n" else _NUM) for f in dataclasses.fields(Params)}
# the reference kinds: the <kind>_reference functions of rsip.references, with their signatures
_REFERENCES: dict[str, inspect.Signature] = {
    name.removesuffix("_reference"): inspect.signature(getattr(references, name))
    for name in references.__all__ if name.endswith("_reference")
}
_REFERENCE_ARGS: dict[str, tuple[str, ...]] = {k: tuple(sig.parameters) for k, sig in _REFERENCES.items()}
_SCHEMA: dict[str, Any] = {
    "name": _STR,
    "description": _STR,
    "kind": _STR,
    "model": _STR,
    "params": _PARAM_TYPES,
    "reference": {"kind": _STR, **{k: _NUM for ks in _REFERENCE_ARGS.values() for k in ks}},
    "controller": {"Q": _MAT, "R": _NUM, "kp": _NUM, "kd": _NUM, "torque_limit": _NUM,
                   "use_regularized": _BOOL, "rcond_warn": _NUM, "rcond_tol": _NUM},
    "initial": {"kind": _STR, "branch": _INT, "theta_r": _NUM, "dm": _NUM, "x0": _VEC},
    "simulation": {"t_final": _NUM, "t0": _NUM, "dt_out": _NUM, "rtol": _NUM, "atol": _NUM,
                   "method": _STR},
    "task": {"pick": _VEC, "place": _VEC, "theta_rd1": _NUM, "theta_rd2": _NUM, "m_obj": _NUM,
             "a": _NUM, "t_act": _NUM, "rate": _NUM, "t_hold": _NUM, "reach_tol": _NUM,
             "margin": _NUM, "theta_max": _NUM},
}
_KINDS = ("reference", "pick_place")
_MODELS = model_names(contract=True)  # a scenario runs the controller or the planner on its model


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_type(where: str, key: str, v, typ: str) -> None:
    ok = {
        _NUM: _is_num(v),
        _INT: isinstance(v, int) and not isinstance(v, bool),
        _STR: isinstance(v, str),
        _BOOL: isinstance(v, bool),
        _VEC: isinstance(v, list) and all(_is_num(x) for x in v),
        _MAT: isinstance(v, list) and (all(_is_num(x) for x in v)
                                       or all(isinstance(r, list) and all(_is_num(x) for x in r) for r in v)),
    }[typ]
    if not ok:
        raise ValueError(f"{where}: '{key}' must be {typ}, got {v!r} ({type(v).__name__})")


def _validate(where: str, data: dict, schema: dict, prefix: str = "") -> None:
    for key, v in data.items():
        full = f"{prefix}{key}"
        if key not in schema:
            raise ValueError(f"{where}: unknown key '{full}' (allowed: {', '.join(sorted(schema))})")
        typ = schema[key]
        if isinstance(typ, dict):
            if not isinstance(v, dict):
                raise ValueError(f"{where}: '{full}' must be a table, got {v!r}")  # noqa: TRY004 (bad input: ValueError)
            _validate(where, v, typ, prefix=f"{full}.")
        else:
            _check_type(where, full, v, typ)


def _simulate_default(name: str):
    """The default of :func:`rsip.simulate`'s ``name`` (a scenario leaves out what it does not set)."""
    from rsip.sim import simulate

    return inspect.signature(simulate).parameters[name].default


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module documentation for the tables); ``source`` names it
    in error messages, ``path`` is the file it came from."""

    name: str
    kind: str
    model: str
    params: Params
    description: str = ""
    reference: dict = field(default_factory=dict)
    controller: dict = field(default_factory=dict)
    initial: dict = field(default_factory=dict)
    simulation: dict = field(default_factory=dict)
    task: dict = field(default_factory=dict)
    source: str = "scenario"
    path: str = ""

    # --- builders -----------------------------------------------------------------------------
    def build_model(self, model: str | None = None):
        """The model named by ``model`` (default the scenario's): ``"CP"`` or ``"SP"`` (aliases:
        :mod:`rsip.registry`)."""
        name = self.model if model is None else model
        return build_model(model_kind(name, what=f"{self.source}: 'model'", contract=True), self.params)

    def build_reference(self):
        """The reference of a ``kind = "reference"`` scenario."""
        from rsip import references

        r = dict(self.reference)
        kind = r.pop("kind", None)
        if kind not in _REFERENCE_ARGS:
            raise ValueError(f"{self.source}: 'reference.kind' must be one of "
                             f"{tuple(_REFERENCE_ARGS)}, got {kind!r}")
        bad = sorted(set(r) - set(_REFERENCE_ARGS[kind]))
        if bad:
            raise ValueError(f"{self.source}: 'reference.{bad[0]}' is not an argument of a {kind} "
                             f"reference (allowed: {', '.join(_REFERENCE_ARGS[kind])})")
        missing = [n for n, p in _REFERENCES[kind].parameters.items() if p.default is p.empty and n not in r]
        if missing:
            raise ValueError(f"{self.source}: a {kind} reference needs 'reference.{missing[0]}' "
                             f"(required: {', '.join(missing)})")
        return getattr(references, f"{kind}_reference")(**r)

    def controller_options(self) -> dict:
        c = dict(self.controller)
        if "Q" in c:
            c["Q"] = np.asarray(c["Q"], dtype=float)
        return c

    def build_controller(self, model, reference=None):
        from rsip.control import CollocatedPFL

        ref = self.build_reference() if reference is None else reference
        return CollocatedPFL(model, reference=ref, **self.controller_options())

    def initial_state(self, model, reference=None) -> np.ndarray:
        """``x0`` ``(2 nq,)`` from the ``[initial]`` table."""
        from rsip.planning.pick_place import equilibrium_state

        ini = dict(self.initial)
        kind = ini.pop("kind", "equilibrium")
        if kind == "state":
            if set(ini) - {"x0"} or "x0" not in ini:
                raise ValueError(f"{self.source}: initial kind 'state' takes exactly 'initial.x0'")
            return np.asarray(ini["x0"], dtype=float)
        if kind != "equilibrium":
            raise ValueError(f"{self.source}: 'initial.kind' must be 'equilibrium' or 'state', got {kind!r}")
        if "x0" in ini:
            raise ValueError(f"{self.source}: 'initial.x0' needs initial.kind = 'state'")
        ref = self.build_reference() if reference is None else reference
        theta = ini.get("theta_r", ref(self.simulation.get("t0", _simulate_default("t0")))[0])
        return equilibrium_state(model, theta, dm=ini.get("dm"), branch=ini.get("branch"))

    def plan(self, model=None):
        """The pick-and-place plan of a ``kind = "pick_place"`` scenario."""
        from rsip.planning import plan_pick_and_place

        task = {k: (np.asarray(v, dtype=float) if k in ("pick", "place") else v) for k, v in self.task.items()}
        return plan_pick_and_place(self.build_model() if model is None else model, **task)


@dataclass(frozen=True, eq=False)
class ScenarioRun:
    """The result of :func:`run_scenario` for a ``reference`` scenario."""

    scenario: Scenario
    trajectory: Any
    snaps: list
    controller: dict
    wall_s: float

    def summary(self) -> dict:
        tr = self.trajectory
        return {"name": self.scenario.name, "model": tr.meta.get("model"), "t_final": float(tr.t[-1]),
                "q_final": tr.q[-1].tolist(), "tip_final": tr.tip[-1].tolist(),
                "snap_times": [e.time for e in self.snaps], "controller": self.controller,
                "wall_s": self.wall_s}


_KIND_WHAT = {"reference": "a reference-tracking run, Fig. 5", "pick_place": "a pick and place, Section V-A"}


def scenario_names(*, kind: str | None = None) -> list[str]:
    """Names of the packaged scenarios (of ``kind`` only, if given)."""
    names = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    if kind is None:
        return names
    if kind not in _KINDS:
        raise ValueError(f"kind must be one of {_KINDS}, got {kind!r}")
    return [n for n in names if load_scenario(n).kind == kind]


def load_scenario(path_or_name, *, kind: str | None = None, command: str | None = None) -> Scenario:
    """Read and validate a scenario file (a path, or the name of a packaged scenario).

    ``kind``: the kind the caller needs (``"reference"`` / ``"pick_place"``); a scenario of another
    kind raises ``ValueError`` naming the scenario, its kind, what is needed (by ``command``, if
    given) and the packaged scenarios that fit, before anything runs.
    """
    if kind is not None and kind not in _KINDS:
        raise ValueError(f"kind must be one of {_KINDS}, got {kind!r}")
    scn = _load_scenario(path_or_name)
    if kind is not None and scn.kind != kind:
        who = command or "this"
        raise ValueError(f"{scn.source} is a '{scn.kind}' scenario ({_KIND_WHAT[scn.kind]}); {who} needs "
                         f"a '{kind}' scenario ({_KIND_WHAT[kind]}), e.g. "
                         + ", ".join(scenario_names(kind=kind)))
    return scn


def _load_scenario(path_or_name) -> Scenario:
    p = Path(path_or_name)
    if not p.suffix and not p.exists():
        p = SCENARIO_DIR / f"{path_or_name}.toml"
    if not p.is_file():
        raise ValueError(f"scenario {path_or_name!r} not found (packaged: {', '.join(scenario_names())})")
    where = f"scenario {p.name}"
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{where}: not valid TOML ({exc})") from None
    return scenario_from_dict(data, where=where, path=str(p))


def scenario_from_dict(data: dict, *, where: str = "scenario", path: str = "") -> Scenario:
    """Validate a scenario given as a dict (the parsed TOML)."""
    _validate(where, data, _SCHEMA)
    if "name" not in data:
        raise ValueError(f"{where}: missing key 'name'")
    kind = data.get("kind", "reference")
    if kind not in _KINDS:
        raise ValueError(f"{where}: 'kind' must be one of {_KINDS}, got {kind!r}")
    model = model_kind(data.get("model", "CP"), what=f"{where}: 'model'", contract=True)
    for sec, kinds in (("reference", ("reference",)), ("initial", ("reference",)), ("task", ("pick_place",))):
        if sec in data and kind not in kinds:
            raise ValueError(f"{where}: table '{sec}' does not belong to a '{kind}' scenario")
    if kind == "reference" and "reference" not in data:
        raise ValueError(f"{where}: a 'reference' scenario needs a [reference] table")
    try:
        params = Params(**data.get("params", {}))
    except ValueError as exc:
        raise ValueError(f"{where}: params: {exc}") from None
    ini = data.get("initial", {})
    if "branch" in ini and ini["branch"] not in (-1, 1):
        raise ValueError(f"{where}: 'initial.branch' must be +1 or -1, got {ini['branch']}")
    ini_kind = ini.get("kind", "equilibrium")
    if ini_kind not in ("equilibrium", "state"):
        raise ValueError(f"{where}: 'initial.kind' must be 'equilibrium' or 'state', got {ini_kind!r}")
    if (ini_kind == "state") != ("x0" in ini) or (ini_kind == "state" and len(ini) > 2):
        raise ValueError(f"{where}: 'initial.x0' goes with initial.kind = 'state' (and nothing else), "
                         "'initial.branch' / 'theta_r' / 'dm' with kind = 'equilibrium'")
    scn = Scenario(name=data["name"], kind=kind, model=model, params=params,
                   description=data.get("description", ""), reference=data.get("reference", {}),
                   controller=data.get("controller", {}), initial=ini,
                   simulation=data.get("simulation", {}), task=data.get("task", {}),
                   source=where, path=path)
    if kind == "reference":
        try:
            scn.build_reference()
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith(where) else f"{where}: {msg}") from None
    return scn


def run_scenario(scn: Scenario | str, *, model=None, t_final: float | None = None,
                 progress: ProgressArg = False):
    """Run a scenario: a :class:`ScenarioRun` (``reference``) or a
    :class:`rsip.planning.PickPlaceResult` (``pick_place``).

    ``model``: ``"CP"`` / ``"SP"`` (or an alias) or a model object overriding the scenario's; ``t_final``
    overrides the horizon; ``progress``: :func:`rsip.simulate`'s (:mod:`rsip.progress`, seconds simulated).
    """
    from rsip.planning import detect_snaps, run_pick_and_place
    from rsip.sim import simulate

    if not isinstance(scn, Scenario):
        scn = load_scenario(scn)
    mdl = scn.build_model(model) if (model is None or isinstance(model, str)) else model
    sim = dict(scn.simulation)
    if t_final is not None:
        sim["t_final"] = t_final
    if scn.kind == "pick_place":
        plan = scn.plan(mdl)
        opts = {k: sim[k] for k in ("dt_out", "rtol", "atol") if k in sim}
        return run_pick_and_place(plan, t_final=sim.get("t_final"), progress=progress,
                                  **opts, **scn.controller_options())
    ref = scn.build_reference()
    ctrl = scn.build_controller(mdl, ref)
    x0 = scn.initial_state(mdl, ref)
    if "t_final" not in sim:
        raise ValueError(f"{scn.source}: 'simulation.t_final' is required")
    wall = time.perf_counter()
    traj = simulate(mdl, x0=x0, controller=ctrl, progress=progress, **sim)
    wall = time.perf_counter() - wall
    return ScenarioRun(scenario=scn, trajectory=traj, snaps=detect_snaps(traj),
                       controller=ctrl.log.summary(), wall_s=wall)

