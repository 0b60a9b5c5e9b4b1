"""Monte Carlo transfer: one fixed design run on many plants drawn from a tolerance.

A transfer study (:mod:`rsip.transfer.study`) answers "this design, on this plant". Before building
an R-SIP the question is the distribution: does a CP-designed controller still track, snap and
place when the real rod's mass, stiffness, damping and hub inertia are known only within a
tolerance? :func:`monte_carlo` answers it:

1. The design is fixed: the design model (``design``, on the scenario's parameters), the
   reference or plan, gains and initial state of ``scenario``, the controller ``controller``. The
   designer knows none of a sample's values (the study's ``known`` is empty).
2. The plant ``plant`` (a spec of :mod:`rsip.transfer.plants`: ``"chain:21"``, ``"CP"``, ...) with
   the design's parameters and the spec's overrides is the *nominal* plant.
3. Sample ``i`` draws the uncertain values from its own Generator,
   ``numpy.random.default_rng(sample_seed)``, where ``sample_seed`` comes from the ``i``-th child
   of ``numpy.random.SeedSequence(seed).spawn(samples)`` (:func:`rsip.sweep.spec.sample_seeds`,
   :func:`rsip.sweep.spec.draw_sample`: the distribution code of the sweep engine's random axes).
   The seed alone reproduces the sample (:meth:`MonteCarloStudy.rerun`), and a larger study
   starts with the samples of a smaller one.
4. Each sample is one :func:`rsip.transfer.transfer_study` row (:data:`rsip.transfer.ROW_KEYS`)
   of the nominal plant with the drawn values, plus ``sample``, ``sample_seed`` and the drawn
   values. A run that diverges is a failed row, never an exception.

``uncertainty`` maps :class:`rsip.Params` fields (all but ``n``: the design's order is fixed) to
distributions, written as tuples ``(kind, p1, p2)`` of :data:`rsip.sweep.spec.DISTRIBUTIONS`::

    {"J_r": ("uniform", 0.005, 0.02), "k": ("normal", 1.0, 0.05), "beta": ("lognormal", -2.3, 0.2)}

or as text (:func:`rsip.sweep.spec.parse_distribution`): ``"0.005..0.02"`` (uniform),
``"+-10%"`` (uniform within 10 % of the nominal value), ``"~5%"`` (normal, std 5 % of the nominal
value), ``"normal(1, 0.05)"``; or the whole mapping as ``"J_r=0.005..0.02,k=+-10%"``. The
``lognormal`` parameters are numpy's: the mean and standard deviation of the value's logarithm.
The hardware-like effects of :class:`rsip.control.Hardware` are uncertain quantities too
(:data:`HARDWARE_AXES`): ``actuator_delay`` and ``sensor_delay`` in control periods (integers,
e.g. ``"0..3"``, or ``("integers", 0, 3)``), ``slew_rate`` [N m/s] and ``counts_per_rev`` (an
integer, on the base angle). A sample that draws any of them runs its controller wrapped in
:class:`~rsip.control.Hardware` at the study's control period (or the controller's own), the
same on every plant; a continuous controller (``"paper"``) then needs ``control_period``. Their
nominal values are no effect, so only absolute distributions apply to them.

Files: with ``out``, every finished sample is written at once to
``out/monte_carlo_samples/<key>-<i>.json`` (atomically; ``key`` hashes the study's whole
configuration), and a later call with the same configuration resumes from them; at the end
:meth:`MonteCarloStudy.save` writes ``monte_carlo.json`` (meta, configuration and rows, strict
JSON) and ``monte_carlo.csv`` together (:func:`rsip.transfer.staged_outputs`).

The same runs on the sweep engine: a sweep file with a ``[monte_carlo]`` table, the option
``controller`` and the transfer recorders (:mod:`rsip.sweep.spec`) runs the samples of the same
seed on local processes or a Dask cluster; :func:`transfer_row` computes a row for both.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import logging
import math
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rsip.params import Params, validate_range
from rsip.progress import ProgressArg, Reporter, check_progress, reporter
from rsip.transfer.plants import PlantSpec, parse_plant
from rsip.transfer.study import (
    DEFAULT_TRACKING_TOL,
    ROW_KEYS,
    _json_safe,
    _number_back,
    _row_problem,
    _save_figure,
    staged_outputs,
)

__all__ = [
    "DATA_FILES",
    "DEFAULT_QUANTILES",
    "FIGURE_FILES",
    "HARDWARE_AXES",
    "QUANTITY_KEYS",
    "SAMPLES_DIR",
    "MonteCarloStudy",
    "monte_carlo",
    "run_sample",
    "transfer_row",
]

_log = logging.getLogger(__name__)

DATA_FILES = ("monte_carlo.json", "monte_carlo.csv")
"""The files :meth:`MonteCarloStudy.save` writes (together)."""

FIGURE_FILES = ("monte_carlo_success.png", "monte_carlo_success.pdf", "monte_carlo_errors.png",
                "monte_carlo_errors.pdf")
"""The figure files of ``rsip transfer --samples``."""

SAMPLES_DIR = "monte_carlo_samples"
"""The folder (inside ``out``) of the per-sample records a study resumes from."""

QUANTITY_KEYS = ("base_error_max", "base_error_final", "snap_time", "place_error")
"""The row quantities :meth:`MonteCarloStudy.quantiles` summarises."""

DEFAULT_QUANTILES = (0.05, 0.5, 0.95)

SAMPLE_KEYS = ("sample", "sample_seed")

HARDWARE_AXES = ("actuator_delay", "counts_per_rev", "sensor_delay", "slew_rate")
"""The uncertain quantities that are not Params fields: the options of :class:`rsip.control.Hardware`
(delays in control periods, the slew-rate limit [N m/s], encoder counts per revolution)."""

_UNITS = {"L": "m", "D": "m", "m": "kg", "k": "N m/rad", "k_r": "N m/rad", "beta": "N m s/rad",
          "beta_r": "N m s/rad", "g": "m/s$^2$", "phi": "rad", "rho": "kg/m", "dm": "kg", "J_r": "kg m$^2$",
          "tau_max": "N m", "actuator_delay": "periods", "sensor_delay": "periods", "slew_rate": "N m/s",
          "counts_per_rev": "counts"}


# --- the configuration ------------------------------------------------------------------------
def _scenario_dict(scn) -> dict:
    """A :class:`rsip.scenario.Scenario` as the mapping it is read from (JSON-able: the study
    keeps it, so that a loaded study re-runs its samples without the scenario file)."""
    out: dict[str, Any] = {"name": scn.name, "kind": scn.kind, "model": scn.model, "params": scn.params.to_dict()}
    if scn.description:
        out["description"] = scn.description
    for sec in ("reference", "controller", "initial", "simulation", "task"):
        table = getattr(scn, sec)
        if table:
            out[sec] = {k: (np.asarray(v).tolist() if isinstance(v, (np.ndarray, tuple)) else v)
                        for k, v in table.items()}
    return out


def _resolve_scenario(scenario):
    """A :class:`rsip.scenario.Scenario` from a name, a path, a Scenario or its mapping."""
    from rsip.scenario import Scenario, load_scenario, scenario_from_dict

    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, Mapping):
        return scenario_from_dict(_params_back(dict(scenario)), where="scenario")
    if isinstance(scenario, (str, Path)):
        return load_scenario(scenario)
    raise ValueError(f"scenario must be a scenario name or TOML path, a Scenario or its mapping, got "
                     f"{type(scenario).__name__}")


def _params_back(d: dict) -> dict:
    """``d`` with the numbers of its ``params`` table as written by :func:`_json_safe` read back."""
    if isinstance(d.get("params"), Mapping):
        d["params"] = {k: _number_back(v) for k, v in d["params"].items()}
    return d


def _design_entry(design, scn) -> dict:
    """The design model as ``{"model", "params", "basis"}``: a name (``"CP"``, ``"SP"``) on the
    scenario's parameters, or a CP/SP model object as it is."""
    from rsip.registry import model_kind

    if isinstance(design, str):
        kind = model_kind(design.strip(), what="design", contract=True)
        return {"model": kind, "params": scn.params.to_dict(), "basis": None}
    if hasattr(design, "dynamics_terms") and isinstance(getattr(design, "params", None), Params):
        try:
            kind = model_kind(getattr(design, "name", None), what="design", contract=True)
        except ValueError:
            raise ValueError(f"design must be 'CP', 'SP' or a CP/SP model, got a {type(design).__name__} named "
                             f"{getattr(design, 'name', None)!r}") from None
        basis = getattr(design, "basis", None)
        return {"model": kind, "params": design.params.to_dict(),
                "basis": None if basis in (None, "monomial") else str(basis)}
    raise ValueError(f"design must be 'CP', 'SP' or a CP/SP model (dynamics contract), got {type(design).__name__}")


def _build_design(entry: Mapping) -> Any:
    from rsip.registry import model_class

    cls = model_class(entry["model"])
    params = Params(**{k: _number_back(v) for k, v in entry["params"].items()})
    return cls(params, basis=entry["basis"]) if entry.get("basis") else cls(params)


# --- one plant: the transfer row ----------------------------------------------------------------
@dataclass(frozen=True)
class _Setup:
    """The fixed design, prepared once per process: the design model, the controller's builder,
    the plans, the reference, ``x0``, ``t_final``, gains and the simulation options."""

    model: Any
    ctrls: list
    plans: list
    reference: Any
    x0: Any
    t_final: float | None
    kp: float
    kd: float
    control_period: float | None
    dt_out: float
    tracking_tol: float


_SETUP_KEYS = ("design", "scenario", "controller", "t_final", "control_period", "kp", "kd", "dt_out", "tracking_tol")
_SETUPS: OrderedDict[str, _Setup] = OrderedDict()


def _setup(config: Mapping) -> _Setup:
    """The design of ``config`` (keys :data:`_SETUP_KEYS`), built once per process and kept (the
    last few): the initial state of a reference scenario costs a statics solve, a plan a planner run."""
    key = json.dumps(_json_safe({k: config[k] for k in _SETUP_KEYS}), sort_keys=True)
    if key in _SETUPS:
        _SETUPS.move_to_end(key)
        return _SETUPS[key]
    from rsip.transfer.controllers import resolve_controllers
    from rsip.transfer.study import _gains, _resolve_plans

    scn = _resolve_scenario(config["scenario"])
    model = _build_design(config["design"])
    kp, kd = _gains(config["kp"], config["kd"], scn)
    plans = _resolve_plans("model", scn, model) if scn.kind == "pick_place" else []
    reference = None if plans else scn.build_reference()
    x0 = None if plans else scn.initial_state(model, reference)
    t_final = config["t_final"]
    if t_final is None and not plans:
        t_final = scn.simulation.get("t_final")
        if t_final is None:
            raise ValueError(f"t_final: give it ({scn.source} has no simulation.t_final)")
    setup = _Setup(model=model, ctrls=resolve_controllers([config["controller"]]), plans=plans, reference=reference,
                   x0=x0, t_final=None if t_final is None else float(t_final), kp=kp, kd=kd,
                   control_period=config["control_period"], dt_out=float(config["dt_out"]),
                   tracking_tol=float(config["tracking_tol"]))
    _SETUPS[key] = setup
    while len(_SETUPS) > 4:
        _SETUPS.popitem(last=False)
    return setup


def _overrides(params: Params, base: Params) -> tuple[tuple[str, float], ...]:
    return tuple((k, v) for k, v in params.to_dict().items() if v != getattr(base, k))


def _prepare(config: Mapping, params: Params):
    """The one job (:func:`rsip.transfer.study._prepare_runs`) of the plant ``config["plant"]``
    with ``params``: built, its task made, the controller built and checked against it."""
    from rsip.registry import build_model
    from rsip.transfer.study import _prepare_runs

    setup = _setup(config)
    plant = config["plant"]
    kind, chain = plant["kind"], plant["kind"] == "chain"
    spec = PlantSpec(kind, int(plant["n_links"]) if chain else None, _overrides(params, setup.model.params))

    def build(spec_, base):
        if not chain:
            return build_model(kind, params)
        kw = {} if plant.get("timestep") is None else {"timestep": float(plant["timestep"])}
        return build_model("chain", params, n_links=int(plant["n_links"]), **kw)

    extra = {} if setup.control_period is None else {"control_period": setup.control_period}
    (job,) = _prepare_runs([spec], setup.ctrls, setup.plans, setup.model, known=(), reference=setup.reference,
                           x0=setup.x0, t_final=setup.t_final, dt_out=setup.dt_out,
                           control_period=setup.control_period, measurement=None, kp=setup.kp, kd=setup.kd,
                           sim_extra=extra, build_plant=build)
    return setup, spec, job


def transfer_row(config: Mapping, params: Params, hardware: Mapping | None = None) -> dict:
    """The transfer row (keys :data:`rsip.transfer.ROW_KEYS`) of one plant: the design of
    ``config`` (:data:`_SETUP_KEYS`: ``design``, ``scenario``, ``controller``, ``t_final``,
    ``control_period``, ``kp``, ``kd``, ``dt_out``, ``tracking_tol``) run on the plant
    ``config["plant"]`` (``kind``, ``n_links``, ``timestep``, ``spec``: its label) with the
    parameters ``params``, as :func:`rsip.transfer.transfer_study` runs it with ``known = ()``;
    ``hardware``: options of :class:`rsip.control.Hardware` around the controller (none by default).
    Bad input raises ``ValueError`` (naming the plant); a diverged run is a failed row."""
    from rsip.transfer.study import _execute

    setup, spec, job = _prepare(config, params)
    job = _with_hardware(job, hardware or {}, setup.control_period)
    row, _ = _execute(job, dt_out=setup.dt_out, tracking_tol=setup.tracking_tol)
    row["plant"] = config["plant"].get("spec") or str(spec)
    return row


def _refused_row(config: Mapping, params: Params, exc: BaseException) -> dict:
    """The failed row of a sample whose plant or task was refused (e.g. a plan that its rod cannot
    start): no run, the reason."""
    row = dict.fromkeys(ROW_KEYS)
    plant = config["plant"]
    row.update(plant=plant.get("spec") or plant["kind"], controller=config["controller"], known=[],
               n_links=int(plant["n_links"]) if plant["kind"] == "chain" else None, J_r=params.J_r, rho=params.rho,
               dm=params.dm, tracked=False, snapped=False, snap_times=[], failed=True, wall_s=0.0,
               failure_reason=" ".join(f"refused: {type(exc).__name__}: {exc}".split())[:2000])
    return row


def _sample_params(config: Mapping, values: Mapping[str, float]) -> Params:
    nominal = Params(**{k: _number_back(v) for k, v in config["nominal"].items()})
    return nominal.replace(**{k: v for k, v in values.items() if k not in HARDWARE_AXES})


def _hardware(values: Mapping[str, float]) -> dict:
    """The :class:`rsip.control.Hardware` options among a sample's drawn values (delays as whole
    periods, counts on the base angle only)."""
    hw = {}
    for k in ("actuator_delay", "sensor_delay"):
        if k in values:
            hw[k] = int(values[k])
            if hw[k] < 0:
                raise ValueError(f"{k} = {hw[k]} control periods is negative")
    if "slew_rate" in values:
        hw["slew_rate"] = float(values["slew_rate"])
        if not hw["slew_rate"] > 0.0:
            raise ValueError(f"slew_rate = {hw['slew_rate']:g} N m/s is not > 0")
    if "counts_per_rev" in values:
        hw["counts_per_rev"] = int(values["counts_per_rev"])
        if hw["counts_per_rev"] < 1:
            raise ValueError(f"counts_per_rev = {hw['counts_per_rev']} is not >= 1")
    return hw


def _with_hardware(job, hardware: Mapping, control_period: float | None):
    """``job`` with its controller wrapped in :class:`rsip.control.Hardware` (``hardware`` its options)."""
    import dataclasses

    from rsip.control.hardware import Hardware

    if not hardware:
        return job
    period = control_period if control_period is not None else getattr(job.controller, "control_period", None)
    if period is None:
        raise ValueError("hardware effects (" + ", ".join(sorted(hardware)) + ") need a sampled controller: give "
                         "control_period")
    ctrl = Hardware(job.controller, control_period=period, **hardware)
    return dataclasses.replace(job, controller=ctrl, extra={**job.extra, "control_period": period})


def _distributions(config: Mapping) -> dict[str, tuple[str, float, float]]:
    return {k: (v[0], float(v[1]), float(v[2])) for k, v in config["uncertainty"].items()}


def run_sample(config: Mapping, sample: int, sample_seed: int) -> dict:
    """One sample's row: its values drawn again from ``sample_seed``
    (:func:`rsip.sweep.spec.draw_sample`), the nominal plant of ``config`` with them, its transfer
    row (:func:`transfer_row`) and ``sample``, ``sample_seed`` and the values. A plant that is
    refused is a failed row (``failure_reason`` says why)."""
    from rsip.sweep.spec import draw_sample

    values = draw_sample(_distributions(config), int(sample_seed))
    params = _sample_params(config, values)
    try:
        row = transfer_row(config, params, _hardware(values))
    except ValueError as exc:
        row = _refused_row(config, params, exc)
    return {"sample": int(sample), "sample_seed": int(sample_seed), **values,
            **{k: v for k, v in row.items() if k not in values}}


# --- the result -----------------------------------------------------------------------------------
def _defined(rows, key) -> np.ndarray:
    return np.array([r[key] for r in rows if isinstance(r.get(key), (int, float)) and r.get(key) is not None
                     and not isinstance(r.get(key), bool) and math.isfinite(r[key])], dtype=float)


def _qname(q: float) -> str:
    return f"q{100 * q:g}"


@dataclass(frozen=True, eq=False)
class MonteCarloStudy:
    """The result of :func:`monte_carlo`.

    Attributes:
      rows: one dict per sample, in sample order: ``sample`` (its index), ``sample_seed`` (its
        Generator's seed), the drawn values (one key per uncertain name) and the transfer row's
        keys (:data:`rsip.transfer.ROW_KEYS`; ``plant`` is the nominal plant's spec, ``J_r``,
        ``rho``, ``dm`` the sample's).
      meta: the study: ``config`` (everything a sample needs to run again: design, scenario,
        controller, plant, nominal parameters, distributions, seed), ``samples``, ``uncertain``,
        wall times.
    """

    rows: list[dict]
    meta: dict = field(default_factory=dict)

    # --- numbers ----------------------------------------------------------------------------
    @property
    def uncertain(self) -> tuple[str, ...]:
        """The uncertain names (sorted)."""
        return tuple(self.meta.get("uncertain") or sorted(self.meta.get("config", {}).get("uncertainty", {})))

    @property
    def columns(self) -> tuple[str, ...]:
        """The CSV columns: ``sample``, ``sample_seed``, the drawn values not among the row keys,
        then :data:`rsip.transfer.ROW_KEYS`."""
        return SAMPLE_KEYS + tuple(k for k in self.uncertain if k not in ROW_KEYS) + ROW_KEYS

    @property
    def success_rate(self) -> float:
        """The fraction of the samples that were ``tracked`` (nan without samples)."""
        return float(np.mean([bool(r["tracked"]) for r in self.rows])) if self.rows else math.nan

    @property
    def n_failed(self) -> int:
        """The samples whose run diverged (or whose plant was refused)."""
        return sum(bool(r["failed"]) for r in self.rows)

    def quantiles(self, q: Sequence[float] = DEFAULT_QUANTILES) -> dict[str, dict]:
        """Per quantity of :data:`QUANTITY_KEYS`: ``{"n": samples where it is defined, "q5": ...,
        "q50": ..., "q95": ..., "max": ...}`` (the quantile ``q`` as ``"q" + 100 q``; None where no
        sample defines it: ``snap_time`` without a snap, ``place_error`` without a plan). A failed
        run's value is that of its part before the failure, as in its row."""
        qs = [validate_range("q", v, lo=0.0, hi=1.0) for v in q]
        out = {}
        for key in QUANTITY_KEYS:
            v = _defined(self.rows, key)
            ent: dict[str, Any] = {"n": int(v.size)}
            for qq in qs:
                ent[_qname(qq)] = float(np.quantile(v, qq)) if v.size else None
            ent["max"] = float(v.max()) if v.size else None
            out[key] = ent
        return out

    def worst(self, k: int = 5, *, by: str = "base_error_max") -> list[dict]:
        """The ``k`` worst samples: the failed ones first (earliest failure first), then those not
        tracked, each group by ``by`` (a row quantity, largest first). Each row's ``sample_seed``
        reproduces it (:meth:`rerun`)."""
        if by not in self.columns:
            raise ValueError(f"by must be a row quantity ({', '.join(QUANTITY_KEYS)}, ...), got {by!r}")
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"k must be a non-negative integer, got {k!r}")

        def badness(r):
            v = r.get(by)
            v = v if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else -math.inf
            ft = r.get("failure_time")
            return (not r["failed"], bool(r["tracked"]), ft if ft is not None else -math.inf, -v, r["sample"])

        return [dict(r) for r in sorted(self.rows, key=badness)[:k]]

    def rerun(self, sample: int | Mapping) -> dict:
        """Run one sample again from its seed (``sample``: its index or its row); the row it gives
        equals the stored one but for ``wall_s``."""
        if isinstance(sample, Mapping):
            sample = sample["sample"]
        found = [r for r in self.rows if r["sample"] == sample]
        if not found:
            raise ValueError(f"sample {sample!r} is not in the study (samples 0 to {len(self.rows) - 1})")
        return run_sample(self.meta["config"], found[0]["sample"], found[0]["sample_seed"])

    def summary(self, *, worst: int = 3) -> dict:
        """A JSON-able summary: samples, success rate, failures, quantiles, the worst samples."""
        keep = SAMPLE_KEYS + self.uncertain + ("tracked", "failed", "failure_reason") + QUANTITY_KEYS
        return {"samples": len(self.rows), "success_rate": self.success_rate, "n_failed": self.n_failed,
                "uncertain": list(self.uncertain), "quantiles": self.quantiles(),
                "worst": [{k: r.get(k) for k in keep} for r in self.worst(worst)]}

    def table(self) -> str:
        """Plain text for the command line: the success rate, the quantiles, the worst samples."""
        cfg = self.meta.get("config", {})
        tol = cfg.get("tracking_tol")
        lines = [(f"Monte Carlo transfer: {cfg.get('controller')} controller of {cfg.get('design', {}).get('model')} "
                  f"on {cfg.get('plant', {}).get('spec')}, {len(self.rows)} samples (seed {cfg.get('seed')})"),
                 "uncertain: " + ", ".join(f"{k} ~ {v[0]}({v[1]:g}, {v[2]:g})"
                                           for k, v in cfg.get("uncertainty", {}).items()),
                 f"tracked (did not fail, final base error <= {tol:g} rad): {self.success_rate:.1%}; "
                 f"failed: {self.n_failed}" if isinstance(tol, (int, float)) else
                 f"tracked: {self.success_rate:.1%}; failed: {self.n_failed}"]
        qs = self.quantiles()
        names = [_qname(q) for q in DEFAULT_QUANTILES]
        lines.append("quantity                n  " + "  ".join(f"{n:>10}" for n in names + ["max"]))
        for key, ent in qs.items():
            lines.append(f"{key:<22}{ent['n']:>3}  " + "  ".join(
                f"{_g(ent[n]):>10}" for n in names + ["max"]))
        lines.append("worst samples (each re-run by its sample_seed):")
        for r in self.worst(5):
            vals = ", ".join(f"{k} = {r[k]:.4g}" for k in self.uncertain)
            state = ("FAILED" + (f" at {r['failure_time']:.3g} s" if r["failure_time"] is not None else "")
                     if r["failed"] else ("tracked" if r["tracked"] else "NOT tracked"))
            lines.append(f"  sample {r['sample']} (sample_seed {r['sample_seed']}): {vals}: {state}, "
                         f"err max {_g(r['base_error_max'])} rad, final {_g(r['base_error_final'])} rad")
        return "\n".join(lines)

    # --- files ------------------------------------------------------------------------------
    def to_csv(self, path) -> Path:
        """The rows as CSV (columns :attr:`columns`), written atomically."""
        from rsip.io import atomic_write_csv

        cols = self.columns
        return atomic_write_csv(path, cols, ([r.get(k) for k in cols] for r in self.rows))

    def save(self, folder) -> list[Path]:
        """Write ``monte_carlo.json`` (meta and rows, strict JSON: non-finite numbers as the strings
        ``"inf"``, ``"-inf"``, ``"nan"``) and ``monte_carlo.csv`` into ``folder`` together
        (:func:`rsip.transfer.staged_outputs`: a save that fails leaves it as it was)."""
        from rsip.io import atomic_write_text, json_default

        out = Path(folder)
        text = json.dumps(_json_safe({"meta": self.meta, "rows": self.rows}), indent=1, allow_nan=False,
                          default=json_default)
        with staged_outputs(out, DATA_FILES) as stage:
            atomic_write_text(stage / "monte_carlo.json", text + "\n")
            self.to_csv(stage / "monte_carlo.csv")
        return [out / n for n in DATA_FILES]

    @classmethod
    def load(cls, folder) -> MonteCarloStudy:
        """Read a study written by :meth:`save`; ``ValueError`` names the file and the row for a
        missing, corrupt or foreign file."""
        path = Path(folder) / "monte_carlo.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"cannot read Monte Carlo study {path}: {exc}") from None
        if not isinstance(data, dict) or not isinstance(data.get("rows"), list) \
                or not isinstance(data.get("meta"), dict) or not isinstance(data["meta"].get("config"), dict):
            raise ValueError(f"{path} is not a Monte Carlo study (no 'meta.config' and 'rows')")  # noqa: TRY004
        meta = data["meta"]
        meta["config"] = _config_back(meta["config"])
        names = tuple(sorted(meta["config"].get("uncertainty", {})))
        rows = []
        for i, r in enumerate(data["rows"]):
            problem = _sample_problem(r, i, names)
            if problem is not None:
                raise ValueError(f"{path}: {problem}")
            rows.append(_row_back(r, names))
        return cls(rows=rows, meta=meta)

    # --- figures ----------------------------------------------------------------------------
    def plot_success(self, x: str | None = None, y: str | None = None, *, path=None, ax=None,
                     bins: int | None = None):
        """The tracked fraction over two uncertain quantities ``x``, ``y`` (default the first two;
        with one uncertain quantity, over it alone): the samples binned on a ``bins x bins`` grid
        (default from the number of samples, 2 to 8), each cell coloured by its fraction tracked
        and labelled ``tracked/samples``, every sample a marker (dot: tracked, cross: not). Returns
        the figure (``path``: also saved, ``.png`` and ``.pdf`` without a suffix)."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        names = self.uncertain
        x = names[0] if x is None else x
        y = (names[1] if len(names) > 1 else None) if y is None else y
        for nm in (x, y):
            if nm is not None and nm not in names:
                raise ValueError(f"x, y must be uncertain quantities of the study ({', '.join(names)}), got {nm!r}")
        if x == y:
            raise ValueError(f"x and y must differ, got {x!r} twice")
        n = len(self.rows)
        if bins is None:
            bins = int(min(8, max(2, round(math.sqrt(n / 3.0)))))
        if isinstance(bins, bool) or not isinstance(bins, int) or not 1 <= bins <= 100:
            raise ValueError(f"bins must be an integer in [1, 100], got {bins!r}")
        ok = np.array([bool(r["tracked"]) for r in self.rows])
        xs = np.array([float(r[x]) for r in self.rows])
        with plt.rc_context({"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 7}):
            if ax is None:
                fig, ax = plt.subplots(figsize=(4.6, 3.6), constrained_layout=True)
            else:
                fig = ax.figure
            ex = _edges(xs, bins)
            ix = np.clip(np.searchsorted(ex, xs, side="right") - 1, 0, bins - 1)
            if y is None:
                cnt = np.bincount(ix, minlength=bins)
                suc = np.bincount(ix, weights=ok.astype(float), minlength=bins)
                with np.errstate(invalid="ignore", divide="ignore"):
                    rate = np.where(cnt > 0, suc / np.maximum(cnt, 1), np.nan)
                ax.bar(0.5 * (ex[:-1] + ex[1:]), rate, width=np.diff(ex) * 0.9,
                       color=plt.get_cmap("RdYlGn")(np.nan_to_num(rate)), edgecolor="k", lw=0.5)
                for j in range(bins):
                    if cnt[j]:
                        ax.text(0.5 * (ex[j] + ex[j + 1]), min(rate[j], 0.92) + 0.03, f"{int(suc[j])}/{cnt[j]}",
                                ha="center", fontsize=6.5)
                ax.plot(xs[ok], np.full(ok.sum(), -0.04), "|", color="k", ms=6, label="tracked")
                ax.plot(xs[~ok], np.full((~ok).sum(), -0.04), "|", color="C3", ms=6, label="not tracked")
                ax.set_ylim(-0.08, 1.05)
                ax.set_ylabel("tracked fraction")
            else:
                ys = np.array([float(r[y]) for r in self.rows])
                ey = _edges(ys, bins)
                iy = np.clip(np.searchsorted(ey, ys, side="right") - 1, 0, bins - 1)
                cnt = np.zeros((bins, bins))
                suc = np.zeros((bins, bins))
                np.add.at(cnt, (ix, iy), 1.0)
                np.add.at(suc, (ix, iy), ok.astype(float))
                with np.errstate(invalid="ignore", divide="ignore"):
                    rate = np.where(cnt > 0, suc / np.maximum(cnt, 1), np.nan)
                mesh = ax.pcolormesh(ex, ey, rate.T, cmap="RdYlGn", vmin=0.0, vmax=1.0, alpha=0.85)
                fig.colorbar(mesh, ax=ax, label="tracked fraction per cell")
                if bins <= 8:
                    for i in range(bins):
                        for j in range(bins):
                            if cnt[i, j]:
                                ax.text(0.5 * (ex[i] + ex[i + 1]), 0.5 * (ey[j] + ey[j + 1]),
                                        f"{int(suc[i, j])}/{int(cnt[i, j])}", ha="center", va="center",
                                        fontsize=6, color="0.15")
                ax.plot(xs[ok], ys[ok], "o", ms=2.2, mfc="k", mec="none", label="tracked")
                ax.plot(xs[~ok], ys[~ok], "x", ms=3.5, color="k", mew=0.8, label="not tracked")
                ax.set_ylim(ey[0], ey[-1])
                ax.set_ylabel(_label(y))
            ax.set_xlim(ex[0], ex[-1])
            ax.set_xlabel(_label(x))
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False, fontsize=6.5)
            ax.set_title(f"tracked: {self.success_rate:.0%} of {n} samples ({self._what()})")
        if path is not None:
            _save_figure(fig, Path(path))
        return fig

    def plot_errors(self, *, path=None):
        """The distributions of :data:`QUANTITY_KEYS` over the samples (those a sample defines):
        one histogram each (the base errors on a log axis), the 5 %, 50 % and 95 % quantiles as
        dashed lines, the tracking tolerance on the final error as a red line. Returns the figure."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        keys = [k for k in QUANTITY_KEYS if _defined(self.rows, k).size or k in ("base_error_max", "base_error_final")]
        qs = self.quantiles()
        tol = self.meta.get("config", {}).get("tracking_tol")
        with plt.rc_context({"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 6.5}):
            fig, axs = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 2.8), constrained_layout=True,
                                    squeeze=False)
            for ax, key in zip(axs[0], keys):
                v = _defined(self.rows, key)
                scale = 1e3 if key == "place_error" else 1.0
                unit = {"snap_time": "s", "place_error": "mm"}.get(key, "rad")
                v = v * scale
                # a log axis where the values (and the tracking tolerance beside the final error)
                # span decades, else a linear one
                top = max(float(v.max()), float(tol)) if key == "base_error_final" and v.size and \
                    isinstance(tol, (int, float)) and tol > 0 else (float(v.max()) if v.size else 0.0)
                log = bool(key.startswith("base_error") and v.size and np.all(v > 0) and top > 20.0 * v.min())
                if v.size:
                    lo, hi = float(v.min()), float(v.max())
                    if log:
                        edges = np.geomspace(lo / 1.1, hi * 1.1, 25)
                        ax.set_xscale("log")
                    else:
                        pad = 0.02 * (hi - lo) if hi > lo else max(0.05 * abs(lo), 1e-9)
                        edges = np.linspace(lo - pad, hi + pad, 25)
                    ax.hist(v, bins=edges, color="C0", alpha=0.75)
                    for j, qq in enumerate(DEFAULT_QUANTILES):
                        ax.axvline(qs[key][_qname(qq)] * scale, color="k", ls="--", lw=0.8,
                                   label="5, 50, 95 % quantiles" if j == 0 else None)
                    ax.text(0.02, 0.97, "\n".join(f"{100 * qq:g} %: {qs[key][_qname(qq)] * scale:.3g} {unit}"
                                                  for qq in DEFAULT_QUANTILES),
                            transform=ax.transAxes, va="top", fontsize=6.5,
                            bbox={"fc": "white", "ec": "0.7", "alpha": 0.85})
                    if key == "base_error_final" and isinstance(tol, (int, float)) and tol > 0:
                        ax.axvline(tol, color="C3", lw=1.2, label=f"tracking tol {tol:g} rad")
                    ax.legend(loc="upper right")
                    if log:
                        from matplotlib.ticker import NullFormatter

                        ax.xaxis.set_minor_formatter(NullFormatter())
                else:
                    ax.text(0.5, 0.5, "no sample defines it", transform=ax.transAxes, ha="center", va="center")
                missing = len(self.rows) - v.size
                ax.set_title(f"{key} ({v.size} samples" + (f", {missing} without a value)" if missing else ")"))
                ax.set_xlabel(f"{key} [{unit}]")
                ax.set_ylabel("samples")
            fig.suptitle(f"Monte Carlo transfer: {self._what()}, {len(self.rows)} samples, "
                         f"{self.n_failed} failed", fontsize=8)
        if path is not None:
            _save_figure(fig, Path(path))
        return fig

    def _what(self) -> str:
        cfg = self.meta.get("config", {})
        return (f"{cfg.get('controller')} of {cfg.get('design', {}).get('model')} on "
                f"{cfg.get('plant', {}).get('spec')}")


def _edges(v: np.ndarray, bins: int) -> np.ndarray:
    """``bins`` equal cells over the values, 2 % wider on each side (no sample on the frame)."""
    lo, hi = (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)
    if hi <= lo:
        pad = 0.5 * abs(lo) if lo else 0.5
    else:
        pad = 0.02 * (hi - lo)
    return np.linspace(lo - pad, hi + pad, bins + 1)


def _label(name: str) -> str:
    unit = _UNITS.get(name)
    tex = {"J_r": "$J_r$", "beta": r"$\beta$", "beta_r": r"$\beta_r$", "k_r": "$k_r$", "tau_max": r"$\tau_{max}$",
           "rho": r"$\rho$", "phi": r"$\phi$"}.get(name, f"${name}$" if len(name) == 1 else name)
    return f"{tex} [{unit}]" if unit else tex


def _g(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def _config_back(cfg: dict) -> dict:
    """A configuration read from JSON, its non-finite numbers (``"inf"``) back as floats."""
    cfg = dict(cfg)
    for key in ("design", "scenario"):
        if isinstance(cfg.get(key), dict):
            cfg[key] = _params_back(dict(cfg[key]))
    if isinstance(cfg.get("nominal"), dict):
        cfg["nominal"] = {k: _number_back(v) for k, v in cfg["nominal"].items()}
    return cfg


_NUMBER_KEYS = ("J_r", "rho", "dm", "error_window_start", "base_error_max", "base_error_final", "base_error_rms",
                "snap_time", "place_error", "peak_torque", "failure_time", "wall_s")


def _row_back(r: dict, names: Sequence[str]) -> dict:
    return {k: (_number_back(v) if k in _NUMBER_KEYS or k in names else v) for k, v in r.items()}


def _sample_problem(r, i: int, names: Sequence[str]) -> str | None:
    """Why row ``i`` is not a Monte Carlo row (None: it is)."""
    problem = _row_problem(r, i)
    if problem is not None:
        return problem
    for k in SAMPLE_KEYS:
        if not isinstance(r.get(k), int) or isinstance(r.get(k), bool) or r[k] < 0:
            return f"row {i}: {k} must be a non-negative integer, got {r.get(k)!r}"
    for k in names:
        v = _number_back(r.get(k))
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            return f"row {i}: the drawn value {k} must be a number, got {r.get(k)!r}"
    return None


# --- the store a study resumes from ---------------------------------------------------------------
def _study_key(config: Mapping) -> str:
    from rsip.sweep.spec import run_key

    return run_key(_json_safe(config))


def _sample_path(folder: Path, key: str, i: int) -> Path:
    return folder / f"{key}-{i}.json"


def _read_done(folder: Path, key: str, seeds: Sequence[int], names: Sequence[str]) -> tuple[dict[int, dict], list]:
    """The rows already in ``folder`` for this configuration, by sample; ``"NAME: why"`` for each
    file of it that is not a valid row (that sample runs again)."""
    done: dict[int, dict] = {}
    bad: list[str] = []
    if not folder.is_dir():
        return done, bad
    for i, s in enumerate(seeds):
        p = _sample_path(folder, key, i)
        if not p.is_file():
            continue
        try:
            r = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            bad.append(f"{p.name}: unreadable ({type(exc).__name__})")
            continue
        why = _sample_problem(r, i, names)
        if why is None and (r["sample"] != i or r["sample_seed"] != s):
            why = f"sample {r['sample']} / sample_seed {r['sample_seed']} is not sample {i} of this study"
        if why is not None:
            bad.append(f"{p.name}: {why}")
            continue
        done[i] = _row_back(r, names)
    return done, bad


# --- the study ------------------------------------------------------------------------------------
def _pool(workers: int):
    """A process pool whose workers end with this process (the sweep engine's lifeline,
    :mod:`rsip.sweep.lifeline`), forked from a forkserver with rsip imported."""
    import multiprocessing

    from rsip.sweep.lifeline import worker_init

    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["rsip.sweep.lifeline", "rsip.transfer.monte_carlo"])
    else:  # pragma: no cover - not Linux
        ctx = multiprocessing.get_context("spawn")
    life_r, life_w = ctx.Pipe(duplex=False)
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=worker_init, initargs=(life_r,))
    return pool, (life_r, life_w)


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    m, sec = divmod(round(s), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def monte_carlo(
    *,
    design="CP",
    plant: str | PlantSpec = "chain:21",
    uncertainty: Mapping[str, Any] | str,
    samples: int,
    seed: int,
    controller: str = "robust",
    scenario="fig5_step",
    t_final: float | None = None,
    control_period: float | None = None,
    kp: float | None = None,
    kd: float | None = None,
    tracking_tol: float = DEFAULT_TRACKING_TOL,
    dt_out: float = 0.01,
    workers: int = 1,
    out=None,
    progress: ProgressArg = False,
) -> MonteCarloStudy:
    """Run one fixed design on ``samples`` plants drawn from ``uncertainty`` (module documentation).

    Args:
      design: the design model: ``"CP"`` or ``"SP"`` on the scenario's parameters, or a CP/SP
        model object (its parameters and curvature basis).
      plant: the nominal plant, a spec of :mod:`rsip.transfer.plants` (``"chain:21"``, ``"CP"``,
        ``"SP:rho=0.1"``): the design's parameters with the spec's overrides.
      uncertainty: ``{Params field: distribution}`` or ``"NAME=DIST,..."`` (module documentation;
        relative forms are relative to the nominal plant's value).
      samples: the number of samples (>= 1); seed: the study's seed (a non-negative integer).
      controller: a name of :data:`rsip.transfer.CONTROLLERS` (``"robust"``, ``"paper"``,
        ``"exact"``).
      scenario: a scenario name or TOML path, a :class:`rsip.scenario.Scenario` or its mapping:
        the design's parameters, the reference (or the pick-and-place plan, whose ``place_error``
        the rows then carry), gains, ``x0`` and ``t_final``.
      t_final: end time [s] (default the scenario's or the plan's); control_period: the zero-order
        hold [s] (the robust controller is built for it; default the plant's own); kp, kd: the
        outer-loop gains (both or neither; default the scenario's).
      tracking_tol: [rad] a sample is ``tracked`` if its run did not fail and its final base error
        is at most this; dt_out: the output interval [s].
      workers: local worker processes (1: in this process); the rows do not depend on it.
      out: a folder: each finished sample is written to ``out/monte_carlo_samples`` as it comes,
        a call with the same configuration resumes from them, and the study is saved there at the
        end (:meth:`MonteCarloStudy.save`).
      progress: the protocol of :mod:`rsip.progress`, in samples: False / None (default): silent;
        True: a bar of the samples on stderr when it is a terminal; a callable ``progress(done,
        total, what)`` gets the samples done of ``samples`` (those read back from ``out``
        included) after each sample, ``what`` its draw, outcome and the time left, and a message
        first (how many samples are already done). Sample files in ``out`` that are not valid
        rows are a warning of the ``rsip.transfer.monte_carlo`` logger (and run again).

    Returns:
      :class:`MonteCarloStudy`, rows in sample order. Bad arguments (an unknown name, a bad
      distribution, a draw outside a field's range) raise ``ValueError`` before any run, and so
      does a nominal plant the design cannot run on.
    """
    from rsip.sweep.spec import sample_seeds

    check_progress(progress)
    config, nominal, dists = _study_config(
        design=design, plant=plant, uncertainty=uncertainty, samples=samples, seed=seed, controller=controller,
        scenario=scenario, t_final=t_final, control_period=control_period, kp=kp, kd=kd,
        tracking_tol=tracking_tol, dt_out=dt_out, workers=workers)
    seeds = sample_seeds(int(seed), int(samples))
    _check_draws(config, dists, seeds)
    _check_nominal(config, nominal)
    names = tuple(sorted(dists))
    meta = {"config": config, "samples": int(samples), "uncertain": list(names),
            "what": "one fixed design on plants drawn from the uncertainty: sample i draws from "
                    "default_rng(sample_seed), sample_seed from the i-th child of SeedSequence(seed)"}
    key = _study_key(config)
    store = None if out is None else Path(out) / SAMPLES_DIR
    done, bad = _read_done(store, key, seeds, names) if store is not None else ({}, [])
    if bad:
        _log.warning("monte carlo: %d sample file(s) in %s are not valid rows, run again: %s", len(bad), store,
                     "; ".join(bad[:5]))
    todo = [i for i in range(len(seeds)) if i not in done]
    t0 = time.perf_counter()
    with reporter(progress, len(seeds), desc="monte carlo", unit="sample", counts=True) as rep:
        rep.note(f"monte carlo: {len(seeds)} samples, {len(done)} already done, {len(todo)} to run"
                 + (f" ({workers} processes)" if workers > 1 and len(todo) > 1 else ""))
        if done:
            rep.update(len(done))
        rows = _run_samples(config, seeds, todo, done=done, names=names, store=store, key=key, workers=workers,
                            rep=rep, t0=t0)
    meta["wall_s"] = time.perf_counter() - t0
    meta["samples_run"] = len(todo)
    study = MonteCarloStudy(rows=[rows[i] for i in range(len(seeds))], meta=meta)
    if out is not None:
        study.save(out)
    return study


def _study_config(*, design, plant, uncertainty, samples, seed, controller, scenario, t_final, control_period, kp,
                  kd, tracking_tol, dt_out, workers) -> tuple[dict, Params, dict]:
    """The arguments of :func:`monte_carlo` (of these names) checked (``ValueError``): ``(the
    study's configuration, the nominal plant's parameters, the distributions)``."""
    from rsip.mujoco.chain import DEFAULT_N_LINKS, DEFAULT_TIMESTEP
    from rsip.sweep.spec import parse_uncertainty
    from rsip.transfer.controllers import resolve_controllers

    scn = _resolve_scenario(scenario)
    spec = parse_plant(plant)
    if not isinstance(controller, str):
        raise ValueError(f"controller must be a name of rsip.transfer.CONTROLLERS, got {type(controller).__name__} "  # noqa: TRY004
                         "(a Monte Carlo study re-runs its samples from its configuration, which names the design)")
    resolve_controllers([controller])
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 256:
        raise ValueError(f"workers must be an integer in [1, 256], got {workers!r}")
    tracking_tol = validate_range("tracking_tol", tracking_tol, lo=0.0)
    dt_out = validate_range("dt_out", dt_out, lo=0.0, lo_open=True, hi=1e3)
    if t_final is not None:
        t_final = validate_range("t_final", t_final, lo=0.0, lo_open=True, hi=1e7)
    if control_period is not None:
        control_period = validate_range("control_period", control_period, lo=0.0, lo_open=True, hi=1e3)
    if (kp is None) != (kd is None):
        raise ValueError("give both kp and kd, or neither (then the scenario's gains)")
    entry = _design_entry(design, scn)
    design_params = Params(**entry["params"])
    nominal = spec.params(design_params)
    dists = parse_uncertainty(uncertainty, nominal=nominal.to_dict(), types=_uncertain_types())
    if any(k in dists for k in HARDWARE_AXES) and control_period is None and controller == "paper":
        raise ValueError("uncertainty: the hardware effects (" + ", ".join(k for k in HARDWARE_AXES if k in dists)
                         + ") wrap a sampled controller; the 'paper' controller is continuous: give control_period")
    chain = spec.is_chain
    config = {
        "design": entry, "scenario": _scenario_dict(scn), "controller": controller, "t_final": t_final,
        "control_period": control_period, "kp": None if kp is None else float(kp),
        "kd": None if kd is None else float(kd), "dt_out": dt_out, "tracking_tol": tracking_tol,
        "plant": {"spec": str(spec), "kind": spec.kind,
                  "n_links": (spec.n_links or DEFAULT_N_LINKS) if chain else None,
                  "timestep": DEFAULT_TIMESTEP if chain else None},
        "nominal": nominal.to_dict(), "uncertainty": {k: list(v) for k, v in dists.items()}, "seed": int(seed),
    }
    return config, nominal, dists


def _uncertain_types() -> dict[str, str]:
    """The names :func:`monte_carlo` may draw and their types: the Params fields but ``n``, and
    :data:`HARDWARE_AXES`."""
    from rsip.sweep.spec import _FLOAT, _INT, PARAM_FIELDS

    types = {k: t for k, t in PARAM_FIELDS.items() if k != "n"}
    types.update(actuator_delay=_INT, sensor_delay=_INT, counts_per_rev=_INT, slew_rate=_FLOAT)
    return types


def _check_draws(config: Mapping, dists: Mapping, seeds: Sequence[int]) -> None:
    """Every sample's draw a valid plant (``ValueError`` naming the first that is not), checked
    before any run, as a sweep's runs are."""
    from rsip.sweep.spec import draw_sample

    for i, s in enumerate(seeds):
        values = draw_sample(dists, s)
        try:
            _sample_params(config, values)
            _hardware(values)
        except ValueError as exc:
            raise ValueError(f"uncertainty: sample {i} (sample_seed {s}) draws "
                             + ", ".join(f"{k} = {v:.6g}" for k, v in values.items())
                             + f", which is not a valid plant: {exc}; narrow the distribution") from None


def _run_samples(config: Mapping, seeds: Sequence[int], todo: Sequence[int], *, done: Mapping[int, dict],
                 names: Sequence[str], store: Path | None, key: str, workers: int, rep: Reporter,
                 t0: float) -> dict[int, dict]:
    """Run the samples ``todo`` (on ``workers`` processes), each row written to ``store`` as it
    comes and reported to ``rep``: every row by sample, those of ``done`` included."""
    from rsip.io import atomic_write_json

    rows: dict[int, dict] = dict(done)

    def finish(i: int, row: dict, k: int) -> None:
        rows[i] = row
        if store is not None:
            atomic_write_json(_sample_path(store, key, i), _json_safe(row), default=None, fsync=True)
        el = time.perf_counter() - t0
        eta = el / k * (len(todo) - k)
        vals = ", ".join(f"{n} = {row[n]:.4g}" for n in names)
        state = ("FAILED" + (f" at {row['failure_time']:.3g} s" if row["failure_time"] is not None else "")
                 if row["failed"] else ("tracked" if row["tracked"] else "NOT tracked"))
        rep.advance(1, f"sample {i} ({vals}): {state}, err max {_g(row['base_error_max'])} rad "
                    f"({row['wall_s']:.1f} s; {_hms(eta)} left)")

    if store is not None and todo:
        store.mkdir(parents=True, exist_ok=True)
    if workers > 1 and len(todo) > 1:
        pool, pipes = _pool(min(workers, len(todo)))
        try:
            futs = {pool.submit(run_sample, config, i, seeds[i]): i for i in todo}
            for k, fut in enumerate(cf.as_completed(futs), 1):
                finish(futs[fut], fut.result(), k)
        except BaseException:
            from rsip.sweep.lifeline import terminate_pool

            terminate_pool(pool)
            raise
        finally:
            for p in pipes:
                p.close()
        pool.shutdown(wait=True)
    else:
        for k, i in enumerate(todo, 1):
            finish(i, run_sample(config, i, seeds[i]), k)
    return rows


def _check_nominal(config: Mapping, nominal: Params) -> None:
    """The nominal plant prepared (built, its task made, the controller built and checked) without
    a run: a design that cannot run on it is refused before any sample."""
    try:
        _prepare(config, nominal)
    except ValueError as exc:
        raise ValueError(f"the nominal plant {config['plant']['spec']!r}: {exc}") from None
