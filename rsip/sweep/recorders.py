"""What a run computes: :class:`RunContext` (the run's models, built lazily and cached per
thread) and the built-in recorders, registered in :data:`rsip.sweep.spec.RECORDERS`.

Inside a worker, models are cached per thread (the last few parameter sets), so runs that differ
only in the payload or held angle share a model and its traced equilibrium branches; open-loop
chain batches (``chain_drift``) go through ``mujoco.rollout`` on ``rollout_threads`` threads.

A transfer run (the option ``controller`` set) runs the design once per run
(:meth:`RunContext.transfer`, :func:`rsip.transfer.monte_carlo.transfer_row`): the design model
``design_model`` of order ``design_n`` on the parameters of the scenario ``scenario``, with its
reference (or plan), gains and initial state, the controller ``controller`` built for
``control_period``, run on the run's model with the run's params for ``t_final`` (sampled every
``dt_out``; ``tracked``: final base error at most ``tracking_tol``). The transfer
recorders (``base_error_max``, ``base_error_final``, ``tracked``, ``snap_time``,
``place_error``, ``peak_torque``) read that one row; a quantity the row leaves undefined (no snap,
no plan) is nan. The design is prepared once per worker process.

A recorder of one's own: decorate ``func(ctx)`` with :func:`register_recorder` in an importable
module (the workers import it by name).
"""

from __future__ import annotations

import collections
import math
import threading
from collections.abc import Mapping
from typing import Any

import numpy as np

from rsip.params import Params
from rsip.registry import build_model, model_kind, model_names
from rsip.sweep.spec import OPTIONS, RECORDERS, TRANSFER_OPTIONS, Recorder, register_recorder

__all__ = ["RECORDERS", "Recorder", "RunContext", "register_recorder"]

_CONTRACT_MODELS = model_names(contract=True)  # the CP/SP models of a run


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
      kind: ``'CP'``, ``'SP'`` or ``'chain'`` (:mod:`rsip.registry`'s names); params: the run's :class:`Params` (``params.dm``
        is the payload); options: every option (defaults filled in); dm: ``params.dm``.
    Lazily built (shared by the recorders of the run): :attr:`model` (CP/SP, built with
    ``dm = 0``; pass ``dm`` explicitly), :attr:`chain` (MuJoCo chain, ``dm = 0``),
    :meth:`plan` and :meth:`pick_place` (the planner and its simulation), :meth:`transfer` (a
    transfer run's row).
    """

    def __init__(self, scenario: Mapping[str, Any]):
        self.kind = model_kind(scenario["model"])
        self.params = Params(**scenario["params"])
        # a run that is not a transfer run has no transfer options in its scenario
        self.options = {**{k: OPTIONS[k].default for k in TRANSFER_OPTIONS}, **scenario["options"]}
        self.dm = self.params.dm
        self._bare = self.params.replace(dm=0.0)
        self._plan = _Lazy(self._make_plan)
        self._result = _Lazy(self._make_result)
        self._transfer = _Lazy(self._make_transfer)

    @property
    def is_transfer(self) -> bool:
        """Whether this is a transfer run (the option ``controller`` set)."""
        return self.options["controller"] is not None

    def transfer(self) -> dict:
        """The transfer row (:data:`rsip.transfer.ROW_KEYS`) of this run's plant (module documentation)."""
        return self._transfer.get()

    def transfer_config(self) -> tuple[dict, Params]:
        """``(configuration, plant params)`` of :func:`rsip.transfer.monte_carlo.transfer_row` for
        this run: the same as :func:`rsip.transfer.monte_carlo` makes for the same design and plant."""
        from rsip.sweep.spec import _transfer_scenario
        from rsip.transfer.monte_carlo import _scenario_dict

        o = self.options
        if not self.is_transfer:
            raise ValueError("not a transfer run: set the option 'controller'")
        scn = _transfer_scenario(o["scenario"])
        n = self.params.n if o["design_n"] is None else int(o["design_n"])
        chain = self.kind == "chain"
        params = self.params.replace(n=n) if chain else self.params
        config = {
            "design": {"model": o["design_model"], "params": scn.params.replace(n=n).to_dict(), "basis": None},
            "scenario": _scenario_dict(scn), "controller": o["controller"], "t_final": o["t_final"],
            "control_period": o["control_period"], "kp": None, "kd": None, "dt_out": o["dt_out"],
            "tracking_tol": o["tracking_tol"],
            "plant": {"spec": f"chain:{o['n_links']}" if chain else self.kind, "kind": self.kind,
                      "n_links": o["n_links"] if chain else None, "timestep": o["chain_timestep"] if chain else None},
        }
        return config, params

    def _make_transfer(self) -> dict:
        from rsip.transfer.monte_carlo import transfer_row

        config, params = self.transfer_config()
        return transfer_row(config, params)

    def option(self, name: str):
        return self.options[name]

    @property
    def model(self):
        """The CP or SP model of the run (``kind`` CP/SP), built on the params with ``dm = 0``."""
        if self.kind not in _CONTRACT_MODELS:
            raise ValueError(f"model kind {self.kind!r} has no CP/SP model")
        return _cached_object((self.kind, self._bare), lambda: build_model(self.kind, self._bare))

    @property
    def chain(self):
        """The MuJoCo chain (``n_links``, ``chain_timestep``) on the params with ``dm = 0``."""
        n, h = self.options["n_links"], self.options["chain_timestep"]
        return _cached_object(("chain", self._bare, n, h),
                              lambda: build_model("chain", self._bare, n_links=n, timestep=h))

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


@register_recorder("theta_star_negative", kinds=("CP", "SP"), unit="rad")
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


@register_recorder("chain_theta_star_error", kinds=("CP", "SP"), unit="rad")
def _rec_chain_theta_star_error(ctx: RunContext) -> float:
    """``theta_star(model) - theta_star(chain)``."""
    return _rec_theta_star(ctx) - ctx.chain.blue_sky_angle(ctx.dm)


@register_recorder("chain_tip_error", kinds=("CP", "SP"), unit="m")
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


@register_recorder("plan_ok", kinds=("CP", "SP"), planner=True)
def _rec_plan_ok(ctx: RunContext) -> int:
    """1 if the planner accepts the task (points reachable, a snap on the loaded branch), else 0."""
    try:
        ctx.plan()
    except ValueError:
        return 0
    return 1


@register_recorder("planner_success", kinds=("CP", "SP"), planner=True)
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


@register_recorder("predicted_snap_time", kinds=("CP", "SP"), unit="s", planner=True)
def _rec_predicted_snap(ctx: RunContext) -> float:
    """The plan's ``t_fold + predicted_delay`` (no simulation)."""
    return ctx.plan().predicted_snap_time


@register_recorder("snap_time", kinds=("CP", "SP"), unit="s", planner=True, transfer=True)
def _rec_snap_time(ctx: RunContext) -> float:
    """Simulated time of the first snap after the grasp [s] (nan without one); on a transfer run the
    row's ``snap_time`` (any plant)."""
    if ctx.is_transfer:
        return _transfer_value(ctx, "snap_time")
    return ctx.pick_place().snap_time


@register_recorder("snap_lag", kinds=("CP", "SP"), unit="s", planner=True)
def _rec_snap_lag(ctx: RunContext) -> float:
    """``snap_time - t_fold`` [s]."""
    return ctx.pick_place().snap_lag


@register_recorder("n_snaps", kinds=("CP", "SP"), planner=True)
def _rec_n_snaps(ctx: RunContext) -> int:
    """Number of snaps detected in the simulated run."""
    return len(ctx.pick_place().snaps)


@register_recorder("place_error", kinds=("CP", "SP"), unit="m", planner=True, transfer=True)
def _rec_place_error(ctx: RunContext) -> float:
    """Final tip distance to the planned place point [m]; on a transfer run the row's
    ``place_error`` (a pick_place scenario's plan; nan for a reference)."""
    if ctx.is_transfer:
        return _transfer_value(ctx, "place_error")
    return ctx.pick_place().place_error


@register_recorder("final_branch", kinds=("CP", "SP"), planner=True)
def _rec_final_branch(ctx: RunContext) -> int:
    """Branch label (``sign(theta_0)`` with hysteresis, :func:`rsip.planning.branch_labels`) at the
    end of the simulated run: +1, -1 (0: undecided)."""
    from rsip.planning import branch_labels

    return int(branch_labels(ctx.pick_place().trajectory.q[:, 1])[-1])


# --- transfer runs (the option controller set) ------------------------------------------------------
def _transfer_value(ctx: RunContext, key: str) -> float:
    v = ctx.transfer()[key]
    return math.nan if v is None else float(v)


@register_recorder("base_error_max", unit="rad", transfer_only=True)
def _rec_base_error_max(ctx: RunContext) -> float:
    """Transfer run: the largest ``|theta_r - theta_rd|`` from 1 s after the reference's last jump
    to the end [rad] (nan if the run ended before)."""
    return _transfer_value(ctx, "base_error_max")


@register_recorder("base_error_final", unit="rad", transfer_only=True)
def _rec_base_error_final(ctx: RunContext) -> float:
    """Transfer run: ``|theta_r - theta_rd|`` at the end [rad]."""
    return _transfer_value(ctx, "base_error_final")


@register_recorder("tracked", transfer_only=True)
def _rec_tracked(ctx: RunContext) -> int:
    """Transfer run: 1 if the run did not fail and its final base error is at most ``tracking_tol``."""
    return int(bool(ctx.transfer()["tracked"]))


@register_recorder("peak_torque", unit="N m", transfer_only=True)
def _rec_peak_torque(ctx: RunContext) -> float:
    """Transfer run: the largest applied ``|tau|`` [N m]."""
    return _transfer_value(ctx, "peak_torque")

