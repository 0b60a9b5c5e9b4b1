"""Pick-and-place plans made on CP(n) of increasing order, each run on the MuJoCo chain.

A plan (:func:`rsip.planning.plan_pick_and_place`) chooses the hold angles so that the *model's*
rest tips land on the pick and place points; the plan is only as good as the model's statics and
its fold. :func:`plan_orders_on_chain` makes the same task's plan on CP(n) for each ``n``, runs it
on one chain (the plant standing in for the real rod) with the chain's exact collocated PFL, and
returns the place error per order, so that the gain of a higher order over the paper's CP(2) is a
measured number. The transfer study (:mod:`rsip.transfer`) takes its rows as they are.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from rsip.params import PAPER, Params
from rsip.progress import ProgressArg, Reporter, check_progress, reporter

__all__ = ["plan_orders_on_chain", "PLAN_ORDER_KEYS"]

PLAN_ORDER_KEYS = ("n", "theta_rd1", "theta_rd2", "critical_unloaded", "critical_loaded", "pick_offset",
                   "place_offset", "predicted_place", "chain_final_tip", "place_error", "prediction_error", "place_error_vs_cp2",
                   "snapped", "snap_time", "n_links", "t_final", "plan_wall_s", "run_wall_s", "failed")


def plan_orders_on_chain(
    orders: Sequence[int] = (2, 3, 4),
    *,
    params: Params = PAPER,
    n_links: int = 21,
    task: Mapping[str, Any] | None = None,
    kp: float | None = None,
    kd: float | None = None,
    progress: ProgressArg = False,
) -> list[dict]:
    """The pick-and-place task planned on CP(n) for each ``n`` in ``orders`` and run on the chain.

    Args:
      orders: CP orders (integers >= 2; 2 is the paper's model and the baseline).
      params: the robot; n_links: the chain's links.
      task: :func:`~rsip.planning.plan_pick_and_place` keywords (default: the ``pick_place``
        scenario's task: points, m_obj, a, t_act, rate, t_hold, reach_tol).
      kp, kd: the chain's PFL gains (default: :func:`rsip.control.lqr_gains` with the scenario's
        weights Q = diag(1, 1), R = 1).
      progress: the protocol of :mod:`rsip.progress`, in orders: False / None (default): silent;
        True: a bar on stderr when it is a terminal; a callable ``progress(done, total, what)``
        gets the orders done after each (``what``: its place error or why it failed) and a
        message as each plan and each run starts.

    Returns one dict per order with the keys :data:`PLAN_ORDER_KEYS`: the plan's hold angles and
    folds [rad], its offsets from the user's points and predicted place tip [m], the chain's final
    tip and ``place_error`` = its distance to the place point (the user's, else the plan's) [m],
    ``prediction_error`` = its distance to the place tip the plan predicts (the model's own
    error, without the plan's offset from an unreachable point) [m],
    ``place_error_vs_cp2`` (this order's error minus CP(2)'s; NaN without CP(2)), whether and when
    the chain snapped (:func:`rsip.planning.detect_snaps`), the wall times, and ``failed`` (None,
    or the reason: the plan or the run raised; the other keys are then NaN).

    Each run starts from the chain's own rest at the plan's ``theta_rd1`` (the unique equilibrium
    there, since ``|theta_rd1| > theta_rd*``), so every order is judged from the same kind of start.
    """
    from rsip.control import lqr_gains
    from rsip.mujoco import Chain

    check_progress(progress)
    orders = tuple(orders)
    bad = [n for n in orders if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 2 <= n <= 12]
    if not orders or bad or len(set(orders)) != len(orders):
        raise ValueError(f"orders must be distinct integers in [2, 12], got {list(orders)}")
    if not isinstance(params, Params):
        raise ValueError(f"params must be an rsip.params.Params, got {type(params).__name__}")
    if task is None:
        from rsip.scenario import load_scenario

        task = dict(load_scenario("pick_place").task)
    task = {k: (np.asarray(v, dtype=float) if k in ("pick", "place") else v) for k, v in dict(task).items()}
    if kp is None or kd is None:
        gp, gd = lqr_gains()
        kp = gp if kp is None else kp
        kd = gd if kd is None else kd
    chain = Chain(params, n_links=n_links)
    rows: list[dict] = []
    with reporter(progress, len(orders), desc="plan orders", unit="order", counts=True) as rep:
        for n in orders:
            rows.append(_order_row(n, chain, params=params, task=task, kp=kp, kd=kd, rep=rep))
    base = next((r["place_error"] for r in rows if r["n"] == 2), math.nan)
    for r in rows:
        r["place_error_vs_cp2"] = r["place_error"] - base
    return rows


def _order_row(n: int, chain, *, params: Params, task: Mapping[str, Any], kp: float, kd: float,
               rep: Reporter) -> dict:
    """The row of order ``n`` (:func:`plan_orders_on_chain`), reported to ``rep`` when done."""
    from rsip.models.cp import CurvatureModel
    from rsip.planning import detect_snaps, plan_pick_and_place

    row = dict.fromkeys(PLAN_ORDER_KEYS, math.nan)
    row.update(n=int(n), n_links=chain.n_links, failed=None, snapped=False)
    try:
        rep.note(f"plan on CP({n})")
        t0 = time.perf_counter()
        plan = plan_pick_and_place(CurvatureModel(replace(params, n=int(n))), **task)
        row["plan_wall_s"] = time.perf_counter() - t0
        target = plan.place_target if plan.place_target is not None else plan.place_point
        row.update(theta_rd1=plan.theta_rd1, theta_rd2=plan.theta_rd2, critical_unloaded=plan.critical_unloaded,
                   critical_loaded=plan.critical_loaded, pick_offset=plan.pick_offset,
                   place_offset=plan.place_offset, predicted_place=np.asarray(plan.place_point).tolist(),
                   t_final=plan.t_final)
        # the pick rest is unloaded, as the planner's (theta*(0), the payload ramps from 0)
        eqs = [e for e in chain.static_equilibria(plan.theta_rd1, 0.0) if e.stable]
        if len(eqs) != 1:
            raise ValueError(f"the chain has {len(eqs)} stable rests at theta_rd1 = {plan.theta_rd1:.4f}, "
                             "not one")
        rep.note(f"CP({n})'s plan on the chain (N = {chain.n_links}, {plan.t_final:g} s)")
        t0 = time.perf_counter()
        tr = chain.simulate(t_final=round(float(plan.t_final), 2), reference=plan.reference, kp=kp, kd=kd,
                            payload=plan.payload, qpos0=eqs[0].qpos, dt_out=0.01)
        row["run_wall_s"] = time.perf_counter() - t0
        snaps = detect_snaps(tr)
        row.update(chain_final_tip=np.asarray(tr.tip[-1]).tolist(),
                   place_error=float(np.linalg.norm(np.asarray(tr.tip[-1]) - np.asarray(target))),
                   prediction_error=float(np.linalg.norm(np.asarray(tr.tip[-1]) - np.asarray(plan.place_point))),
                   snapped=bool(snaps), snap_time=snaps[0].time if snaps else math.nan)
    except Exception as exc:  # noqa: BLE001 - the row says why; the other orders still run
        row["failed"] = f"{type(exc).__name__}: {exc}"[:300]
    rep.advance(1, f"CP({n}) FAILED: {row['failed']}" if row["failed"] else
                f"CP({n}): place error {1e3 * row['place_error']:.3g} mm")
    return row
