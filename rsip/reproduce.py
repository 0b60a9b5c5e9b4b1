"""The main job: reproduce the paper's results (Figs. 2-7, cross-checks, videos, report).

``reproduce(out=..., quick=...)`` runs the stages in order and writes everything into ``out``;
every file is written atomically, so an interrupted run leaves no half-written file, and a stage's
files stay only if the stage finishes (an interrupted run: no half stage, and ``summary.json``
says where it stopped). A stage that fails is reported (in the log, ``summary.json`` and the
report) and the job returns a non-zero status at the end; the other stages still run.

With two workers the :data:`DETACHED` stages (those that share no trajectories with the others)
run in a second process beside the rest. The log, ``summary.json``, the report and the files are
the same as from one process: every stage's log lines, summary entries, figures and videos are
put in the stages' order (a stage's lines are held back until the stages before it have been
printed), and an interrupt stops both processes, each removing the files of its unfinished stage.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["reproduce", "STAGES", "ReproduceInterrupted", "check_stages"]

M_OBJ = 0.3


@dataclass
class _Ctx:
    out: Path
    quick: bool
    t0: float
    summary: dict = field(default_factory=dict)
    figures: list = field(default_factory=list)  # (stem, caption)
    videos: list = field(default_factory=list)  # (path, caption)
    runs: dict = field(default_factory=dict)  # shared trajectories between stages
    failures: dict = field(default_factory=dict)
    held: list | None = None  # log lines held back until their turn (None: printed at once)
    stage_out: dict = field(default_factory=dict)  # finished stage -> (summary keys, figures, videos)
    beside: tuple = ()  # the stages a second process runs beside this one's (reproduce(workers=2))
    in_side: bool = False  # this is that second process: its stages start no process pools of their own

    def log(self, msg: str) -> None:
        self.emit(f"[{time.perf_counter() - self.t0:7.1f} s] {msg}")

    def emit(self, text: str) -> None:
        if self.held is not None:
            self.held.append(text)
        else:
            print(text, file=sys.stderr, flush=True)

    def save(self, fig, data, stem: str, caption: str) -> None:
        from rsip.figures import save_data, save_figure

        save_figure(fig, self.out / stem)
        if data:
            save_data(data, self.out / f"{stem}_data.npz")
        self.figures.append((stem, caption))


def _models(quick: bool):
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params

    p = Params()
    models = {"CP": CurvatureModel(p)}
    try:
        from rsip.models.sp import StrainModel
    except ImportError:  # pragma: no cover - reported in the summary
        pass
    else:
        models["SP"] = StrainModel(p)
    return p, models


# --- stages ------------------------------------------------------------------------------------
def stage_fig2(ctx: _Ctx) -> None:
    from rsip.analysis import trace_torque_equilibria

    p, models = _models(ctx.quick)
    emap = trace_torque_equilibria(models["CP"], tau_range=(-5.0, 5.0))
    emap.save(ctx.out / "fig2_torque_equilibria.npz")
    emap.to_csv(ctx.out / "fig2_torque_equilibria.csv")
    fig = emap.plot()
    ctx.save(fig, None, "fig2_torque_equilibria",
             "Fig. 2: equilibria of eq. (31) for constant torque in [-5, 5] N m (CP), stable and unstable.")
    wide = trace_torque_equilibria(models["CP"], tau_range=(-8.0, 8.0))
    ctx.summary["fig2"] = {
        "n_branches": len(emap.branches),
        "folds_in_window": [f.value for f in emap.folds],
        "fold_torques_wide_window": sorted(f.value for f in wide.folds),
    }


def stage_fig3(ctx: _Ctx) -> None:
    from rsip.analysis import evaluation_cost, fig3a_study
    from rsip.models.cp import CurvatureModel

    p, models = _models(ctx.quick)
    grid = fig3a_study(p, n=41 if ctx.quick else 201, include_sp="SP" in models)
    grid.save(ctx.out / "fig3a_condition.npz")
    ctx.save(grid.plot(), None, "fig3a_condition",
             "Fig. 3(a): condition number of M over (theta_0, theta_1), CP closed form / CP default / SP, "
             "tip mass (top) and rod density 0.1 kg/m (bottom).")
    cost_models = {"CP default": models["CP"], "CP closed form": CurvatureModel(p, route="closed_form")}
    if "SP" in models:
        cost_models["SP"] = models["SP"]
    from rsip.analysis.conditioning import FORWARD_BACKENDS
    from rsip.figures import fig3b_cost
    from rsip.report import PAPER

    # forward dynamics by backend for the models whose forward_dynamics is their own formulation (the
    # closed form's integrates the regularized quadrature route)
    backends = {lab: FORWARD_BACKENDS for lab in cost_models if lab != "CP closed form"}
    cost = evaluation_cost(cost_models, n_configs=30 if ctx.quick else 200, repeat=3 if ctx.quick else 5,
                           backends=backends)
    cost.save(ctx.out / "fig3b_cost.npz")
    cost.to_csv(ctx.out / "fig3b_cost.csv")
    paper = {"SP": {"M": PAPER["sp_cost_ratio_M"].value, "G": PAPER["sp_cost_ratio_G"].value}}
    fig, _ = fig3b_cost(cost, paper_ratios=paper, paper_note="paper, SP / CP (MATLAB tic/toc, Sec. III-D)")
    ctx.save(fig, None, "fig3b_cost",
             "Fig. 3(b): time per call of M, G, C (numpy terms) and of the forward dynamics with the numpy and "
             "the compiled engine (one configuration per call), and each model's ratio to CP default; stars: the "
             "paper's SP / CP ratios (M +86.49 %, G +138.25 %, MATLAB), which give no absolute times in the text."
             + (f" Measured while a second process ran {' and '.join(ctx.beside)} (models interleaved, median of "
                "rounds: the ratios hold, the absolute times read high; `rsip reproduce --workers 1` measures "
                "alone)." if ctx.beside else ""))

    def finite(v):
        return float(v) if np.isfinite(v) else None

    ctx.summary["fig3"] = {"cost_beside": list(ctx.beside), "cond_max": grid.maxima(), "cost_us": {
        name: {t: finite(1e6 * v) for t, v in zip(cost.terms, cost.seconds[i])} for i, name in enumerate(cost.labels)},
        "cost_ratio_to_cp": {name: {t: finite(v) for t, v in zip(cost.terms, cost.ratio[i])}
                             for i, name in enumerate(cost.labels)}}


FOLD_OFFSET = 1e-4  # [rad] inside the fold: the merging pair is resolved by the root bracketing


def _merging_pair(theta: np.ndarray, coords: np.ndarray) -> np.ndarray | None:
    """Midpoint of the two equilibria closest in tip angle ``theta (n,)`` (coordinates
    ``coords (n, d)``): just inside a fold they are the pair about to merge, and their midpoint is
    the fold point to ``O(FOLD_OFFSET)``. ``None`` with fewer than two equilibria."""
    if len(theta) < 2:
        return None
    order = np.argsort(theta)
    j = int(np.argmin(np.diff(theta[order])))
    return 0.5 * (coords[order[j]] + coords[order[j + 1]])


def _fold_points_chain(chain, theta_star: float, dm: float) -> list[tuple[float, float, float]]:
    """The chain's two folds ``(+-theta_rd*, theta_0, theta_1)`` in its fitted CP coordinates."""
    out = []
    for sgn in (1.0, -1.0):
        eqs = chain.static_equilibria(sgn * (theta_star - FOLD_OFFSET), dm)
        mid = _merging_pair(np.array([e.tip_angle for e in eqs]), np.array([e.reduced[1:3] for e in eqs]))
        if mid is not None:
            out.append((sgn * theta_star, float(mid[0]), float(mid[1])))
    return out


def _fold_points_elastica(params, theta_star: float, dm: float, chain) -> list[tuple[float, float, float]]:
    """The exact elastica's folds ``(+-theta_rd*, theta_0, theta_1)`` in the chain's fitted CP
    coordinates (the same fit as the chain's, of the section angles at the chain's nodes)."""
    from rsip.elastica import elastica_equilibria

    nodes = np.arange(chain.n_links) / (chain.n_links - 1) * params.L

    def fitted(e):
        a = np.interp(nodes, e.X, e.alpha)
        return chain.reduced_coordinates(np.concatenate([a[:1], np.diff(a)]))[1:3]

    out = []
    for sgn in (1.0, -1.0):
        eqs = elastica_equilibria(params, sgn * (theta_star - FOLD_OFFSET), dm=dm)
        mid = _merging_pair(np.array([e.tip_angle for e in eqs]), np.array([fitted(e) for e in eqs]))
        if mid is not None:
            out.append((sgn * theta_star, float(mid[0]), float(mid[1])))
    return out


def stage_fig4(ctx: _Ctx) -> None:
    from rsip.analysis import critical_angle, trace_zero_dynamics
    from rsip.figures import fig4_zero_dynamics
    from rsip.mujoco import Chain

    p, models = _models(ctx.quick)
    dms = [0.0, M_OBJ] if ctx.quick else [0.0, 0.1, M_OBJ, 0.5]
    maps = {dm: trace_zero_dynamics(models["CP"], dm=dm) for dm in dms}
    ctx.runs["zd_maps"] = maps
    critical: dict[str, dict[float, float]] = {"CP": {dm: critical_angle(models["CP"], dm=dm) for dm in dms}}
    # each fold where it lies: (theta_rd*, theta_0, theta_1) in CP coordinates (fitted ones for the
    # chain and the elastica, whose shapes are not affine-curvature)
    folds: dict[str, dict[float, list]] = {
        "CP": {dm: [(float(f.value), float(f.q[1]), float(f.q[2])) for f in maps[dm].folds] for dm in dms}}
    if "SP" in models:
        # SP's fold by Newton on its own extended system (F = 0, det dF/dq = 0), started from CP's
        # fold mapped by q_i = theta_i / L^(i+1): an independent solve, not a copy of CP's number
        from rsip.analysis import solve_fold
        from rsip.models.sp import cp_from_sp, sp_from_cp

        critical["SP"], folds["SP"] = {}, {}
        for dm in (0.0, M_OBJ):
            sp_folds = [solve_fold(models["SP"], sp_from_cp(f.q, p.L), dm=dm) for f in maps[dm].folds]
            critical["SP"][dm] = max(f.value for f in sp_folds)
            folds["SP"][dm] = [(float(f.value), *map(float, cp_from_sp(f.q, p.L)[1:3])) for f in sp_folds]
    chain = Chain(p, n_links=21 if ctx.quick else 51)
    critical["chain"] = {dm: chain.blue_sky_angle(dm) for dm in (0.0, M_OBJ)}
    folds["chain"] = {dm: _fold_points_chain(chain, th, dm) for dm, th in critical["chain"].items() if np.isfinite(th)}
    try:
        from rsip.elastica import blue_sky_angle as elastica_bsa
    except ImportError:
        elastica_bsa = None
    if elastica_bsa is not None:
        critical["elastica"] = {dm: float(elastica_bsa(p, dm=dm)) for dm in (0.0, M_OBJ)}
        folds["elastica"] = {dm: _fold_points_elastica(p, th, dm, chain) for dm, th in critical["elastica"].items()
                             if np.isfinite(th)}
    fig, data = fig4_zero_dynamics(maps, critical=critical, folds=folds)
    ctx.save(fig, data, "fig4_zero_dynamics",
             "Fig. 4: zero-dynamics equilibria (eq. 46 at rest) vs theta_rd for the payloads dm = "
             + ", ".join(f"{dm:g}" for dm in dms) + " kg; markers: the folds (blue-sky points, theta_rd*) of CP, SP "
             "(with and without the 0.3 kg object), the MuJoCo chain and the exact elastica (0 and 0.3 kg), each at "
             "its own (theta_rd*, theta_0, theta_1); the chain's and the elastica's in affine-curvature coordinates "
             "fitted to their shapes (the same least-squares fit for both).")
    ctx.summary["fig4"] = {"theta_star": {lab: {f"{dm:g}": v for dm, v in d.items()} for lab, d in critical.items()},
                           "paper_claim_theta_star_0": math.pi / 2, "chain_links": chain.n_links,
                           "fold_points": {lab: {f"{dm:g}": pts for dm, pts in d.items()} for lab, d in folds.items()}}


def _final_backbone(model, q):
    return model.backbone(q, np.linspace(0, 1, 41))


def _sample_at(t: np.ndarray, t_want: float) -> int:
    """Index of the last sample of ``t`` at or before ``t_want`` (all of Fig. 5's runs share the
    output grid, so this is ``t_want`` itself whenever a run reached it)."""
    i = int(np.searchsorted(t, t_want + 1e-9 * max(1.0, abs(t_want)), side="right")) - 1
    return max(i, 0)


def _common_shapes(runs: dict, models: dict, chain) -> tuple[dict, dict]:
    """Fig. 5's shapes compared at one time per reference: the latest that every run of that
    reference reached (the quick job runs SP for 20 s only, the others for 24 s).

    Returns ``({(reference, label): backbone (ns, 2)}, {reference: t})``; the chain's backbone from
    its joint angles, the models' from their coordinates at that sample."""
    finals, shape_t = {}, {}
    for ref in sorted({r for r, _ in runs}):
        t_c = min(float(tr.t[-1]) for (r, _), tr in runs.items() if r == ref)
        shape_t[ref] = t_c
        for (r, lab), tr in runs.items():
            if r == ref:
                i = _sample_at(tr.t, t_c)
                finals[(r, lab)] = (chain.backbone(tr.qpos[i]) if lab == "chain"
                                    else _final_backbone(models[lab], tr.q[i]))
    return finals, shape_t


def stage_fig5(ctx: _Ctx) -> None:
    from rsip.figures import fig5_closed_loop
    from rsip.mujoco import Chain
    from rsip.scenario import load_scenario, run_scenario

    p, models = _models(ctx.quick)
    t_final = 24.0 if ctx.quick else 60.0
    runs, info = {}, {}
    chain = Chain(p, n_links=21)
    for ref in ("arctan", "step"):
        scn = load_scenario(f"fig5_{ref}")
        for lab, model in models.items():
            if ctx.quick and lab == "SP" and ref == "arctan":
                continue
            ctx.log(f"  fig5 {ref} on {lab}")
            res = run_scenario(scn, model=model, t_final=t_final if not (ctx.quick and lab == "SP") else 20.0)
            tr = res.trajectory
            tr.save(ctx.out / f"fig5_{ref}_{lab}.npz")
            runs[(ref, lab)] = tr
            info[f"{ref}/{lab}"] = {"t_final": float(tr.t[-1]), "q_final": tr.q[-1].tolist(),
                                    "tip_final": tr.tip[-1].tolist(), "snap_times": [s.time for s in res.snaps],
                                    "wall_s": res.wall_s}
        ctx.log(f"  fig5 {ref} on the chain (N = {chain.n_links}, exact PFL)")
        ctrl = scn.build_controller(models["CP"], scn.build_reference())
        x0 = scn.initial_state(models["CP"], scn.build_reference())
        ct = chain.simulate(t_final=t_final, reference=scn.build_reference(), kp=ctrl.kp, kd=ctrl.kd, q0=x0[:3])
        ct.save(ctx.out / f"fig5_{ref}_chain.npz")
        runs[(ref, "chain")] = ct
        from rsip.planning import detect_snaps

        info[f"{ref}/chain"] = {"t_final": float(ct.t[-1]), "q_final": ct.q[-1].tolist(),
                                "tip_final": ct.tip[-1].tolist(), "snap_times": [s.time for s in detect_snaps(ct)]}
    ctx.runs["fig5"] = runs
    ctx.runs["fig5_chain"] = chain
    finals, shape_t = _common_shapes(runs, models, chain)
    fig, data = fig5_closed_loop(runs, finals=finals, final_times=shape_t)
    ctx.save(fig, data, "fig5_closed_loop",
             f"Fig. 5: collocated PFL (eq. 44, LQR gains kp = {ctrl.kp:.3g}, kd = {ctrl.kd:.3g}) with the arctan "
             "and the step reference on CP, SP and the MuJoCo chain (N = 21), and the shapes of all models at one "
             "time per reference, the latest that all its runs reached ("
             + ", ".join(f"{ref}: t = {t:g} s" for ref, t in sorted(shape_t.items())) + ").")
    info["shapes_t"] = dict(sorted(shape_t.items()))
    if ("step", "SP") in runs:
        a, b = runs[("step", "CP")], runs[("step", "SP")]
        t_common = min(a.t[-1], b.t[-1])
        ia, ib = int(np.argmin(np.abs(a.t - t_common))), int(np.argmin(np.abs(b.t - t_common)))
        info["step CP-SP state difference"] = {"t": float(t_common),
                                               "max_abs": float(np.max(np.abs(a.q[ia] - b.q[ib])))}
    ctx.summary["fig5"] = info


def stage_pick_place(ctx: _Ctx) -> None:
    from rsip.analysis import trace_zero_dynamics
    from rsip.figures import fig6_pick_place, fig7_phase_space
    from rsip.scenario import load_scenario, run_scenario

    p, models = _models(ctx.quick)
    scn = load_scenario("pick_place")
    if ctx.quick:
        # same task, earlier grasp and shorter holds, looser integration: CI-sized
        import tomllib
        from importlib.resources import files

        from rsip.scenario import scenario_from_dict

        data = tomllib.loads((files("rsip") / "scenarios" / "pick_place.toml").read_text())
        data["task"].update(t_act=8.0, t_hold=15.0)
        data["simulation"].update(rtol=1e-6, atol=1e-8)
        scn = scenario_from_dict(data, where="pick_place (quick)")
    results = {}
    info = {}
    # CP plans and runs; SP equals CP on this task to ~1e-12 (tests/test_planning.py) at 2.5x the
    # cost, so the main job runs the plan on the MuJoCo chain instead, as the independent check.
    ctx.log("  pick and place on CP")
    res = run_scenario(scn, model=models["CP"])
    results["CP"] = res
    res.trajectory.save(ctx.out / "pick_place_CP.npz")
    info["CP"] = res.summary()
    ctx.runs["pick_place"] = results
    cp_res = results["CP"]
    plan = cp_res.plan
    from rsip.control.pfl import lqr_gains
    from rsip.mujoco import Chain
    from rsip.planning import detect_snaps

    chain = Chain(p, n_links=21)
    kp, kd = lqr_gains()
    ctx.log(f"  the same plan on the MuJoCo chain (N = {chain.n_links}, exact PFL, kp = {kp:.3g}, kd = {kd:.3g})")
    ct = chain.simulate(t_final=round(float(cp_res.trajectory.t[-1]), 2), reference=plan.reference, kp=kp, kd=kd,
                        payload=plan.payload, q0=plan.x0[:3], dt_out=0.01)
    ct.save(ctx.out / "pick_place_chain.npz")
    chain_snaps = detect_snaps(ct)
    ctx.runs["pick_place_chain"] = (chain, ct)
    info["chain"] = {"snap_times": [s.time for s in chain_snaps],
                     "place_error": float(np.linalg.norm(ct.tip[-1] - np.asarray(plan.place))),
                     "final_tip": ct.tip[-1].tolist()}
    tr = cp_res.trajectory
    t_snap = cp_res.snap_time
    model = models["CP"]
    times = [max(0.0, plan.t_act - 5.0), t_snap if np.isfinite(t_snap) else plan.t_act + 10, tr.t[-1]]
    snaps = []
    for t in times:
        i = int(np.argmin(np.abs(tr.t - t)))
        snaps.append((float(tr.t[i]), model.backbone(tr.q[i], np.linspace(0, 1, 41)), tr.tip[i]))
    events = {"pick": tuple(plan.pick), "place": tuple(plan.place), "t_act": plan.t_act, "snap": t_snap}
    fig, data = fig6_pick_place({"CP": tr, "chain": ct}, snapshots={"CP": snaps},
                                events=events)
    ctx.save(fig, data, "fig6_pick_place",
             f"Fig. 6: snap pick and place (m_obj = {plan.m_obj} kg, a = {plan.a}, t_act = {plan.t_act} s): "
             "(a) pick, (b) snap, (c) place, (d) q(t).")
    maps = ctx.runs.get("zd_maps") or {}
    maps = {dm: maps.get(dm) or trace_zero_dynamics(model, dm=dm) for dm in (0.0, plan.m_obj)}
    fig, data = fig7_phase_space(tr, maps, m_obj=plan.m_obj)
    ctx.save(fig, data, "fig7_phase_space",
             "Fig. 7: the pick-and-place run in (theta_r, theta_0) over the zero-dynamics equilibria "
             "without and with the object.")
    ctx.summary["pick_place"] = info


def stage_convergence(ctx: _Ctx) -> None:
    """The model hierarchy against the exact rod (:func:`_convergence_study`), and from its statics
    the chain-vs-elastica figure and summary entry ``convergence`` (rows, observed order)."""
    from rsip.figures import convergence_plot

    study = _convergence_study(ctx)
    cp_err = {r["theta_rd"]: r["tip_error"] for r in study.statics if r["model"] == "CP" and r["resolution"] == 2}
    rows = [{"theta_rd": r["theta_rd"], "n": r["resolution"], "err": r["tip_error"],
             "cp_err": cp_err.get(r["theta_rd"], float("nan"))}
            for r in study.statics if r["model"] == "chain" and r["theta_rd"] in (0.5, 2.0)]
    fig, data = convergence_plot(rows)
    ctx.save(fig, data, "convergence_chain_elastica",
             "Statics: tip error of the MuJoCo chain (all equilibria, base held at theta_rd) against the exact "
             "elastica vs the number of links, and the affine-curvature (CP) error at the same angle.")
    e = {th: sorted((r for r in rows if r["theta_rd"] == th), key=lambda r: r["n"]) for th in (0.5, 2.0)}
    ctx.summary["convergence"] = {
        "rows": rows,
        "observed_order": {f"{th:g}": float(np.log(rr[-2]["err"] / rr[-1]["err"]) / np.log(rr[-1]["n"] / rr[-2]["n"]))
                           for th, rr in e.items() if len(rr) >= 2},
    }


# the model-hierarchy study of the convergence stage (rsip.convergence): CP(n), SP(n), the chain(N)
CONVERGENCE_FULL = dict(orders=(2, 3, 4, 5, 6, 7, 8), chain_links=(11, 21, 41, 81, 161), dms=(0.0, 0.3, 1.0),
                        static_angles=(0.5, 1.0, 2.0), dynamics_orders=(2, 3, 4, 5, 6),
                        dynamics_links=(11, 21, 41, 81, 161),  # the reference: N = 161, timestep-corrected
                        t_step=20.0, t_fall=3.0)
CONVERGENCE_QUICK = dict(orders=(2,), chain_links=(11, 21, 41, 81, 161), dms=(0.0, 0.3), static_angles=(0.5, 2.0),
                         static_links=(11, 21, 41), dynamics_orders=(2, 3), dynamics_links=(11, 21, 41),
                         timestep_links=(11, 21), t_step=20.0,
                         t_fall=3.0)  # the blue-sky angle at n = 2 only: CP(3)'s costs more than the rest


def _convergence_study(ctx: _Ctx):
    """CP(n), SP(n) and the chain(N) against the exact elastica (:func:`rsip.convergence.convergence_study`):
    its JSON, CSV tables, four figures and the summary entry ``convergence_study``."""
    from rsip.convergence import convergence_study

    study = convergence_study(**(CONVERGENCE_QUICK if ctx.quick else CONVERGENCE_FULL), log=ctx.log)
    study.save(ctx.out / "convergence_study.json")
    study.to_csv(ctx.out)
    captions = {
        "convergence_bluesky": "Blue-sky angle theta_rd*(dm) against the exact elastica: CP(n) and SP(n) (open "
                               "markers; an independent Newton solve on SP's own equations) vs the order n, the chain "
                               "vs its links N (against the elastica of its light rod); dashed: 1e-3 rad.",
        "convergence_statics": "Statics: largest tip distance to the exact elastica over all equilibria with the base "
                               "held at theta_rd, CP(n) vs n and the chain vs N; dashed: 1 mm.",
        "convergence_dynamics": "Dynamics: tip error before the snap and snap-time error against the reference run ("
                                + "; ".join(f"{sc}: {v.get('model')}({v.get('resolution')})"
                                            + ("" if v.get("converged") else ", not converged")
                                            for sc, v in study.reference.items()) + ").",
        "convergence_pareto": "Error vs cost (solve time for theta_rd* and the statics, wall time per simulated "
                              "second for the runs); black line: the Pareto front, dashed: the tolerance.",
    }
    for stem, (fig, data) in study.plot().items():
        ctx.save(fig, data, stem, captions[stem])
    ctx.summary["convergence_study"] = {
        "orders": list(study.orders), "pareto": list(study.pareto), "reference": study.reference,
        "selection": study.selection, "sentences": study.sentences(), "elastica": study.elastica,
        "bluesky": list(study.bluesky), "dynamics": list(study.dynamics), "failures": study.meta["failures"],
        "wall_s": study.meta["wall_s"]}
    return study


def stage_videos(ctx: _Ctx) -> None:
    from rsip.render import PickPlace, Track, render_tracks, track_from_model

    p, models = _models(ctx.quick)
    fps = 10 if ctx.quick else 24
    quality = "draft" if ctx.quick else "normal"
    size = dict(width=640, height=300) if ctx.quick else dict(width=960, height=400)
    runs = ctx.runs.get("fig5")
    if runs:
        chain = ctx.runs["fig5_chain"]
        t0, t1 = (12.0, 30.0) if ctx.quick else (10.0, 40.0)
        times = np.arange(t0, t1, 1.0 / fps * (2.0 if ctx.quick else 1.0))
        tracks = [track_from_model(models[lab], runs[("step", lab)], label=f"{lab}", times=times)
                  for lab in models if ("step", lab) in runs]
        ct = runs[("step", "chain")]
        pts = chain.backbone(ct.qpos)
        tracks.append(Track("MuJoCo chain", ct.t, pts))
        path = ctx.out / "video_step.mp4"
        res = render_tracks(tracks, path=path, fps=fps, speed=2.0 if ctx.quick else 1.0, t=times,
                            title="step reference pi/2 at t = 15 s", quality=quality, **size)
        ctx.videos.append((path.name, f"Step reference (Fig. 5b): CP, SP and the MuJoCo chain side by side "
                                      f"({res.n_frames} frames)."))
        ctx.summary.setdefault("videos", {})["video_step.mp4"] = {"frames": res.n_frames, "ms_per_frame": res.ms_per_frame}
    pp = ctx.runs.get("pick_place")
    if pp:
        plan = pp["CP"].plan
        t_end = pp["CP"].trajectory.t[-1]
        speed = 8.0 if ctx.quick else 4.0
        times = np.arange(max(0.0, plan.t_act - 8.0), t_end, speed / fps)
        tracks = [track_from_model(models[lab], r.trajectory, label=lab, times=times) for lab, r in pp.items()]
        if "pick_place_chain" in ctx.runs:
            chain, ct = ctx.runs["pick_place_chain"]
            tracks.append(Track("MuJoCo chain", ct.t, chain.backbone(ct.qpos), dm=ct.dm))
        release = float(pp["CP"].trajectory.t[-1] - 1.0)
        obj = PickPlace(release_time=release, pick=tuple(plan.pick), place=tuple(plan.place))
        path = ctx.out / "video_pick_place.mp4"
        res = render_tracks(tracks, path=path, fps=fps, t=times, object_=obj, quality=quality,
                            title=f"snap pick and place, m_obj = {plan.m_obj} kg", **size)
        ctx.videos.append((path.name, f"Pick and place (Fig. 6): the object is picked at t_act, carried by the snap "
                                      f"and released at the place point ({res.n_frames} frames, {speed:g}x speed)."))
        ctx.summary.setdefault("videos", {})["video_pick_place.mp4"] = {"frames": res.n_frames}


# --- transfer: the paper's design on the chain ------------------------------------------------
def _transfer_runs(quick: bool) -> dict:
    """What the ``transfer`` stage runs (sized to stay under 2 minutes on 2 cores): the Fig. 5 step
    (pi/2, from rest on the theta_0 < 0 branch) moved earlier, so that a run is short, on CP, SP
    and the chain at several N (the N study) and on the 21-link chain with several hub inertias
    (the J_r study), every registered controller on every plant."""
    n_links = [6, 11, 21, 41] if quick else [6, 11, 21, 41, 81]
    j_r = [0.01, 0.1] if quick else [0.001, 0.01, 0.1]
    # control_period None: the chain holds the torque over its 1 ms step, CP and SP run continuous
    # control as in the paper (a 1 kHz hold on CP costs ~10x the run)
    return {"t_step": 3.0 if quick else 5.0, "t_final": 8.0 if quick else 20.0,
            "plants_n": ["CP"] + ([] if quick else ["SP"]) + [f"chain:{n}" for n in n_links],
            "plants_jr": [f"chain:21:J_r={j:g}" for j in j_r], "n_links": n_links, "j_r": [0.0] + j_r, "jr_links": 21,
            "control_period": None, "diagnosis_period": 1e-3}


def _transfer_mc_runs(quick: bool, runs: dict) -> dict:
    """The stage's Monte Carlo study (:func:`rsip.transfer.monte_carlo`): the robust controller of
    CP on the 11-link chain, on the stage's step, over tolerances of the hub inertia, tip mass,
    stiffness and damping (a few samples: the success-rate map and the error distributions of a
    small study; ``scripts/sweep_transfer_mc.toml`` is the 200-sample one). Each run ends 5 s after
    the step (the error window is its last 4 s), which keeps the study within the stage's budget."""
    return {"samples": 6 if quick else 16, "seed": 2024, "plant": "chain:11", "controller": "robust",
            "control_period": 1e-3, "workers": 2,
            "uncertainty": {"J_r": ("uniform", 0.0, 0.02), "m": "+-10%", "k": "~10%",
                            "beta": ("lognormal", math.log(0.1), 0.3)},
            "t_step": runs["t_step"], "t_final": min(runs["t_final"], runs["t_step"] + 5.0)}


def _step_scenario(t_step: float, t_final: float) -> dict:
    """``fig5_step`` with its step of pi/2 at ``t_step`` and ``t_final`` (the transfer stage's)."""
    from rsip.scenario import load_scenario
    from rsip.transfer.monte_carlo import _scenario_dict

    d = _scenario_dict(load_scenario("fig5_step"))
    d["reference"] = {**d["reference"], "t_step": float(t_step)}
    d["simulation"] = {**d.get("simulation", {}), "t_final": float(t_final)}
    return d


def _jsonable(v):
    """A diagnosis value as JSON: numbers, lists, dicts (dataclasses as dicts), else its text."""
    import dataclasses

    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        v = dataclasses.asdict(v)
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in np.asarray(v, dtype=object).tolist()] if np.ndim(v) else _jsonable(
            np.asarray(v).item())
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, float, np.integer, np.floating)):
        return float(v)
    return None if v is None else str(v)


def _records(items, plant: str, **extra) -> list[dict]:
    """Diagnosis results (dataclasses or dicts) as JSON records with ``plant`` and ``extra`` first."""
    return [{"plant": plant, **extra, **_jsonable(it)} for it in (items if isinstance(items, (list, tuple)) else [items])]


def _transfer_diagnosis(runs: dict, x0: np.ndarray, kp: float, kd: float) -> dict:
    """Why the design does or does not transfer, side by side at the same configurations, from
    :mod:`rsip.analysis.actuation` (each function where this version has it; ``available`` lists
    which):

    * ``effective_base_inertia``: ``{J_r: {"CP": J, "SP": J, "chain:N": J}}`` [kg m^2] at the initial
      state (the chain at the same shape), for each J_r of the study;
    * ``static_torque_error``: one record per stable equilibrium of each chain (theta_rd = 0 and
      pi/2): CP's static base torque there minus the chain's;
    * ``discrete_stability_limit``: one record per chain at J_r = 0 and per J_r of the study on its
      chain: the sampled collocated loop with CP's
      effective inertia on the chain's at the diagnosis period (the paper's law, no observer), with
      the smallest stabilising hub inertia and the longest stable period.
    """
    import importlib
    import importlib.util

    if importlib.util.find_spec("rsip.analysis.actuation") is None:
        return {"available": []}
    act = importlib.import_module("rsip.analysis.actuation")
    from rsip.models.cp import CurvatureModel
    from rsip.models.sp import StrainModel
    from rsip.mujoco import Chain
    from rsip.params import Params

    names = [n for n in ("effective_base_inertia", "static_torque_error", "discrete_stability_limit")
             if hasattr(act, n)]
    period = runs["diagnosis_period"]
    q0 = x0[:3]
    out: dict = {"available": names, "q": q0.tolist(), "period": period}
    if "effective_base_inertia" in names:
        eff: dict = {}
        for j in runs["j_r"]:
            p = Params(J_r=j)
            col = {"CP": act.effective_base_inertia(CurvatureModel(p), q=q0),
                   "SP": act.effective_base_inertia(StrainModel(p), q=q0)}
            for n in runs["n_links"]:
                ch = Chain(p, n_links=n)
                col[f"chain:{n}"] = act.effective_base_inertia(ch, qpos=ch.qpos_from_reduced(q0))
            eff[f"{j:g}"] = _jsonable(col)
        out["effective_base_inertia"] = eff
        if "discrete_stability_limit" in names:
            # every chain at the paper's J_r = 0, the J_r study's chain at the other hub inertias
            out["discrete_stability_limit"] = [
                rec for j, col in eff.items() for n in runs["n_links"] if float(j) == 0.0 or n == runs["jr_links"]
                for rec in _records(act.discrete_stability_limit(col["CP"], col[f"chain:{n}"], kp, kd, period),
                                    f"chain:{n}", J_r=float(j))]
    if "static_torque_error" in names:
        cp = CurvatureModel(Params())
        out["static_torque_error"] = [  # the stable equilibria (where a controller holds the rod)
            rec for n in runs["n_links"] for th in (0.0, math.pi / 2)
            for rec in _records(act.static_torque_error(cp, Chain(Params(), n_links=n), th), f"chain:{n}")
            if rec.get("stable", True)]
    return out


def stage_transfer(ctx: _Ctx) -> None:
    from rsip.progress import as_lines
    from rsip.references import step_reference
    from rsip.transfer import controller_names, transfer_study

    runs = _transfer_runs(ctx.quick)
    ref = step_reference(math.pi / 2, runs["t_step"])
    extra = {} if runs["control_period"] is None else {"control_period": runs["control_period"]}
    study = transfer_study(runs["plants_n"] + runs["plants_jr"], controllers=list(controller_names()),
                           scenario="fig5_step", reference=ref, t_final=runs["t_final"],
                           progress=as_lines(lambda msg: ctx.log("  " + msg), "transfer"), **extra)
    study.save(ctx.out)
    what = (f"the Fig. 5 step (pi/2 at t = {runs['t_step']:g} s, from rest on the theta_0 < 0 branch, "
            f"{runs['t_final']:g} s), kp = {study.meta['kp']:.3g}, kd = {study.meta['kd']:.3g}; controllers: "
            + ", ".join(study.meta["controllers"]) + " (exact: the plant's own exact PFL; paper: CP's collocated PFL)")
    ctx.save(study.plot(x="n_links"), None, "transfer_error_vs_N",
             "Transfer: largest base error |theta_r - theta_rd| from 1 s after the step to the end, on the chain "
             f"vs its number of links N (CP{'' if ctx.quick else ', SP'}: horizontal lines), for {what}; crosses: "
             "runs that diverged, with the time.")
    ctx.save(study.plot(x="J_r"), None, "transfer_error_vs_J_r",
             "Transfer: the same base error on the 21-link chain vs the hub inertia J_r (known to the design: "
             f"the CP controller's M11 includes it), for {what}.")
    x0 = np.asarray(study.meta["x0"], dtype=float)
    ctx.summary["transfer"] = {
        "rows": study.rows,
        "reference": {"kind": "step", "amplitude": math.pi / 2, "t_step": runs["t_step"]},
        "t_final": runs["t_final"], "kp": study.meta["kp"], "kd": study.meta["kd"],
        "control_period": runs["control_period"], "controllers": study.meta["controllers"],
        "tracking_tol": study.meta["tracking_tol"],
        "diagnosis": _transfer_diagnosis(runs, x0, study.meta["kp"], study.meta["kd"]),
    }
    ctx.summary["transfer"]["monte_carlo"] = _stage_monte_carlo(ctx, _transfer_mc_runs(ctx.quick, runs))


def _stage_monte_carlo(ctx: _Ctx, mc: dict) -> dict:
    """The transfer stage's Monte Carlo study: its files (``monte_carlo.json``, ``.csv``), the
    success-rate map and the error distributions; returns its summary."""
    from rsip.progress import as_lines
    from rsip.transfer.monte_carlo import monte_carlo

    t0 = time.perf_counter()
    study = monte_carlo(design="CP", plant=mc["plant"], uncertainty=mc["uncertainty"], samples=mc["samples"],
                        seed=mc["seed"], controller=mc["controller"],
                        scenario=_step_scenario(mc["t_step"], mc["t_final"]), control_period=mc["control_period"],
                        workers=1 if ctx.in_side else mc["workers"],
                        progress=as_lines(lambda msg: ctx.log("  " + msg), "monte carlo"))
    wall = time.perf_counter() - t0
    study.save(ctx.out)
    cfg = study.meta["config"]
    unc = ", ".join(f"{k} ~ {v[0]}({v[1]:.3g}, {v[2]:.3g})" for k, v in cfg["uncertainty"].items())
    what = (f"the robust controller of CP (fixed design, {1e3 * mc['control_period']:g} ms hold) on "
            f"{mc['samples']} chains of {cfg['plant']['n_links']} links drawn from {unc} (lognormal: numpy's mean "
            f"and sigma of the log), the step of pi/2 at t = {mc['t_step']:g} s, {mc['t_final']:g} s each, seed "
            f"{mc['seed']}")
    ctx.save(study.plot_success("J_r", "k"), None, "transfer_mc_success",
             f"Monte Carlo transfer: the fraction of samples tracked (final base error <= {cfg['tracking_tol']:g} rad, "
             f"no divergence) over the hub inertia J_r and the stiffness k, per cell (tracked/samples), for {what}; "
             "dots: tracked samples, crosses: not tracked.")
    ctx.save(study.plot_errors(), None, "transfer_mc_errors",
             f"Monte Carlo transfer: the distributions of the largest base error (from 1 s after the step), the "
             f"final base error and, where a sample snapped, the snap time over the samples, with the 5, 50 and "
             f"95 % quantiles, for {what}.")
    return {**study.summary(), "plant": cfg["plant"]["spec"], "controller": cfg["controller"], "design": "CP",
            "uncertainty": cfg["uncertainty"], "seed": mc["seed"], "t_step": mc["t_step"], "t_final": mc["t_final"],
            "control_period": mc["control_period"], "tracking_tol": cfg["tracking_tol"], "wall_s": wall}


STAGES: dict[str, Callable[[_Ctx], None]] = {
    "fig2": stage_fig2,
    "fig3": stage_fig3,
    "fig4": stage_fig4,
    "fig5": stage_fig5,
    "pick_place": stage_pick_place,
    "convergence": stage_convergence,
    "transfer": stage_transfer,
    "videos": stage_videos,
}


class ReproduceInterrupted(KeyboardInterrupt):
    """:func:`reproduce` was interrupted (SIGINT, or SIGTERM); ``summary.json`` says which stages
    finished. Attributes: ``stage`` (the one interrupted, or ``"report"``), ``done`` (the stages
    finished), ``signal`` (``"SIGINT"`` / ``"SIGTERM"``), ``summary_path``."""

    def __init__(self, *, stage: str, done: list[str], signal: str, summary_path: Path | None):
        where = f"in stage {stage}" if stage in STAGES else "while writing the report"
        saved = (f"; the finished stages ({', '.join(done) or 'none'}) are in {summary_path}"
                 if summary_path else "")
        super().__init__(f"interrupted ({signal}) {where}{saved}")
        self.stage, self.done, self.signal, self.summary_path = stage, done, signal, summary_path


def check_stages(only, *, what: str = "only") -> list[str]:
    """The stages to run: all for ``None``, else ``only`` (names of :data:`STAGES`, in order).
    Raises ``ValueError`` naming an empty, unknown or repeated name and the valid ones."""
    if only is None:
        return list(STAGES)
    if isinstance(only, str):
        raise ValueError(f"{what} must be a list of stage names, got the string {only!r}; "
                         f"valid: {list(STAGES)}")
    names = list(only)
    valid = ", ".join(STAGES)
    if not names or any(not isinstance(n, str) or not n.strip() for n in names):
        raise ValueError(f"{what}: empty stage name in {names!r}; give one or more of {valid} (or leave "
                         f"{what} out for all)")
    bad = [n for n in names if n not in STAGES]
    if bad:
        raise ValueError(f"{what}: unknown stage(s) {bad}; valid: {valid}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{what}: stage(s) {dup} given more than once")
    return names


def _run_stage(ctx: _Ctx, name: str) -> bool:
    """Run one stage; its files, figures, videos and summary entries are kept only if it
    finishes. A failure is recorded in ``ctx.failures`` (False returned); an interrupt removes
    the stage's files and propagates."""
    from rsip.io import interrupt_in_chain, interrupts_ignored, recording_writes, remove_files

    n_fig, n_vid, keys, run_keys = len(ctx.figures), len(ctx.videos), set(ctx.summary), set(ctx.runs)

    def undo(written):
        with interrupts_ignored():
            removed = remove_files(written)
            del ctx.figures[n_fig:], ctx.videos[n_vid:]
            for k in set(ctx.summary) - keys:
                del ctx.summary[k]
            for k in set(ctx.runs) - run_keys:  # later stages do not build on a failed one
                del ctx.runs[k]
        if removed:
            ctx.log(f"stage {name}: removed its {len(removed)} file(s) "
                    f"({', '.join(p.name for p in removed)})")

    with recording_writes() as written:
        try:
            try:
                STAGES[name](ctx)
            except Exception as exc:  # noqa: BLE001 - every failure is reported and fails the job
                interrupt = interrupt_in_chain(exc)
                if interrupt is not None:  # a clean-up error on the way out of an interrupt
                    raise interrupt from None
                ctx.failures[name] = f"{type(exc).__name__}: {exc}"
                ctx.log(f"stage {name} FAILED: {ctx.failures[name]}")
                ctx.emit(traceback.format_exc().rstrip("\n"))
                undo(written)
                return False
        except KeyboardInterrupt:  # also one that lands in the failure handling above
            undo(written)
            raise
    ctx.stage_out[name] = ([k for k in ctx.summary if k not in keys], ctx.figures[n_fig:], ctx.videos[n_vid:])
    return True


def _run_in_slot(ctx: _Ctx, name: str, names: list[str]) -> tuple[bool, float]:
    """:func:`_run_stage` between its log lines ``stage i/n`` and ``done``/``failed``;
    ``(finished, seconds)``."""
    ctx.log(f"stage {names.index(name) + 1}/{len(names)}: {name}")
    t = time.perf_counter()
    ok = _run_stage(ctx, name)
    seconds = time.perf_counter() - t
    ctx.log(f"stage {name} {'done' if ok else 'failed'} in {seconds:.1f} s")
    return ok, seconds


# --- a second process for the stages that share nothing -------------------------------------
DETACHED = ("convergence", "transfer")
"""Stages that neither read nor write ``_Ctx.runs`` (the trajectories other stages build on):
with two workers they run in a second process beside the others (:func:`reproduce`)."""

SIDE_STOP_S = 60.0  # [s] how long an interrupted job waits for its second process to clean up


def _lanes(names: list[str], workers: int) -> tuple[list[str], list[str]]:
    """``(here, side)``: the stages this process runs and those a second process runs (the
    :data:`DETACHED` ones, when other stages are left here; with only detached stages, all but
    the last). ``side`` is empty for one worker or when nothing would run beside it."""
    side = [n for n in names if n in DETACHED]
    here = [n for n in names if n not in DETACHED]
    if not here:
        here, side = side[-1:], side[:-1]
    if workers < 2 or not side:
        return list(names), []
    return here, side


def _side_lane(ctx: _Ctx, lane: list[str], names: list[str], conn) -> None:
    """The second process: run ``lane`` in order and send each stage's outcome, ``("stage",
    name, outcome)``, then ``("end", None, None)``; on an interrupt (its stage's files removed by
    :func:`_run_stage`) ``("interrupted", name, {"log": ...})``.

    Its stages start no process pool (the Monte Carlo study runs its samples here): a forked
    process cannot use the forkserver of the process it was forked from, which the pools of
    earlier work may have started (``ChildProcessError``), and the two processes already take
    the two cores."""
    from rsip.io import interrupts_ignored

    ctx.in_side = True
    name = None
    try:
        for name in lane:
            ctx.held = []
            ok, seconds = _run_in_slot(ctx, name, names)
            keys, figures, videos = ctx.stage_out.get(name, ([], [], []))
            conn.send(("stage", name, {"ok": ok, "seconds": seconds, "summary": {k: ctx.summary[k] for k in keys},
                                       "figures": figures, "videos": videos, "failure": ctx.failures.get(name),
                                       "log": ctx.held}))
        name = None
        conn.send(("end", None, None))
    except KeyboardInterrupt:
        with interrupts_ignored():
            conn.send(("interrupted", name, {"log": ctx.held or []}))
    finally:
        conn.close()


class _SideLane:
    """The second process of :func:`reproduce` (forked, so that it shares this one's imports,
    caches and signal handlers) and its outcomes. A reader thread takes each message as it comes,
    so that the process never waits for this one to finish a stage before it goes on."""

    def __init__(self, ctx: _Ctx, lane: list[str], names: list[str]) -> None:
        import multiprocessing
        import threading

        mp = multiprocessing.get_context("fork")
        self.lane = lane
        self.outcomes: dict[str, dict] = {}
        self.interrupted: str | None = None
        self.ended = False
        self._inbox: list = []
        self._cv = threading.Condition()
        self._conn, child = mp.Pipe(duplex=False)
        self._proc = mp.Process(target=_side_lane, args=(ctx, lane, names, child), daemon=False,
                                name="rsip-reproduce-side")
        self._proc.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name="rsip-reproduce-side-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):  # the lane ended, or its process died without a word
                msg = None
            with self._cv:
                self._inbox.append(msg)
                self._cv.notify_all()
            if msg is None or msg[0] != "stage":
                return

    def in_flight(self) -> str | None:
        """The side stage running now (the first without an outcome), None when all are done."""
        return None if self.ended else next((n for n in self.lane if n not in self.outcomes), None)

    def receive(self, *, timeout: float | None = 0.0) -> None:
        """Take the outcomes that have arrived, waiting up to ``timeout`` s (None: as long as it
        takes) for one when none has."""
        with self._cv:
            if not self._inbox and not self.ended and timeout != 0.0:
                self._cv.wait(timeout)
            msgs, self._inbox = self._inbox, []
        for msg in msgs:
            if self.ended:
                break
            if msg is None:
                self._died()
                continue
            kind, name, data = msg
            if kind == "stage":
                self.outcomes[name] = data
                continue
            self.ended = True
            if kind == "interrupted" and name is not None:
                self.interrupted = name
                self.outcomes[name] = {"interrupted": True, "log": data["log"]}

    def _died(self) -> None:
        self._proc.join(timeout=10.0)
        code = self._proc.exitcode
        for n in self.lane:
            if n not in self.outcomes:
                self.outcomes[n] = {"ok": False, "seconds": math.nan, "summary": {}, "figures": [], "videos": [],
                                    "failure": f"its process ended (exit status {code}) before the stage finished",
                                    "log": []}
        self.ended = True

    def stop(self) -> None:
        """After an interrupt of this process: interrupt the side process unless the same signal
        reached it (a Ctrl-C reaches the whole process group), take what it finished and wait (up
        to :data:`SIDE_STOP_S`) for it to remove the files of its unfinished stage."""
        self.receive(timeout=1.0)
        if not self.ended and self._proc.is_alive():
            os.kill(self._proc.pid, signal.SIGINT)
        deadline = time.monotonic() + SIDE_STOP_S
        while not self.ended and time.monotonic() < deadline:
            self.receive(timeout=max(0.01, deadline - time.monotonic()))
        self.close()

    def close(self) -> None:
        self._proc.join(timeout=10.0)
        if self._proc.is_alive():  # pragma: no cover - a side process that ignores the interrupt
            self._proc.kill()
            self._proc.join()
        self._reader.join(timeout=1.0)
        self._conn.close()


def reproduce(*, out: Path, quick: bool = False, json_summary: bool = False,
              only: list[str] | None = None, workers: int | None = None) -> dict:
    """Run the stages (all, or ``only``) and write figures, data, videos and the report into ``out``.

    A stage's files stay only if the stage finishes: a stage that fails is reported (log,
    ``summary.json``, report) and its files are removed, the other stages still run. Temporary
    files a killed earlier run left in ``out`` are removed first. On SIGINT or SIGTERM the files of
    the interrupted stage are removed, ``summary.json`` records the finished stages and
    ``interrupted`` (the stage, the signal), and :class:`ReproduceInterrupted` (a
    ``KeyboardInterrupt``) is raised.

    ``workers``: processes to run the stages in, 1 or 2 (``None``: 2 where this process may use
    two cores, :func:`rsip.fast.worker_count`). With 2 the :data:`DETACHED` stages run in a second
    process beside the others (see the module notes); the outputs are those of one process, and an
    interrupt stops both (each stage it cut short is ``"interrupted"`` in ``summary.json``'s
    ``stages``; ``interrupted["stage"]`` is the first of them in the stages' order).

    Returns the summary dict (also written to ``out/summary.json``). Raises ``ValueError`` for an
    empty or unknown stage name or a bad ``workers``; :class:`rsip.errors.RsipError` at the end if
    any stage failed.
    """
    from rsip.errors import RsipError
    from rsip.io import json_default, remove_stale_temp_files, sigterm_as_interrupt

    names = check_stages(only)
    if workers is None:
        from rsip.fast import worker_count

        workers = min(2, worker_count())
    elif isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (1: one process, 2: a second one for {DETACHED}), "
                         f"got {workers!r}")
    here, side_names = _lanes(names, workers)
    ctx = _Ctx(out=Path(out), quick=quick, t0=time.perf_counter())
    ctx.log(f"rsip reproduce {'(quick) ' if quick else ''}-> {ctx.out}  stages: {', '.join(names)}")
    stale = remove_stale_temp_files(ctx.out)
    if stale:
        ctx.log(f"removed {len(stale)} temporary file(s) of an interrupted earlier run: "
                + ", ".join(p.name for p in stale))
    job = _Job(ctx=ctx, names=names, here=here, side_names=side_names, current=names[0])
    with sigterm_as_interrupt():
        try:
            job.run()
        except KeyboardInterrupt as exc:
            job.interrupted("SIGTERM" if str(exc) == "SIGTERM" else "SIGINT")
    ctx.log(f"done in {time.perf_counter() - ctx.t0:.1f} s; wrote {ctx.out}")
    if json_summary:
        print(json.dumps(ctx.summary, default=json_default))
    if ctx.failures:
        raise RsipError(f"stages failed: {ctx.failures}")
    return ctx.summary


@dataclass
class _Job:
    """One run of :func:`reproduce`: the stages of this process (``here``) and of the second one
    (``side_names``), what finished, and the log lines held back until their turn."""

    ctx: _Ctx
    names: list
    here: list
    side_names: list
    current: str | None
    timings: dict = field(default_factory=dict)
    done: list = field(default_factory=list)
    stopped: list = field(default_factory=list)  # the stages an interrupt cut short
    side: _SideLane | None = None
    held: dict = field(default_factory=dict)  # finished stage -> its log lines not printed yet (None: printed)
    printed: int = 0  # names[:printed] have had their log lines printed

    def flush(self, *, all_held: bool = False) -> None:
        """Print the held lines of the finished stages in the stages' order, up to the first one
        not finished (``all_held``: every stage's, at an interrupt)."""
        names = self.names
        while self.printed < len(names) and (names[self.printed] in self.held or all_held):
            for line in self.held.get(names[self.printed]) or ():
                print(line, file=sys.stderr, flush=True)
            self.printed += 1

    def take_side(self, *, interrupted: bool = False) -> None:
        """The side stages' outcomes that have arrived, as if this process had run them."""
        ctx = self.ctx
        for n, res in self.side.outcomes.items():
            if n in self.held:
                continue
            self.held[n] = res["log"]
            if res.get("interrupted"):
                if interrupted:
                    self.stopped.append(n)
                else:  # its process alone was signalled: this job goes on
                    ctx.failures[n] = "interrupted (its process was signalled)"
                continue
            self.timings[n] = res["seconds"]
            ctx.summary.update(res["summary"])
            ctx.stage_out[n] = (list(res["summary"]), res["figures"], res["videos"])
            if res["ok"]:
                self.done.append(n)
            else:
                ctx.failures[n] = res["failure"]

    def in_stage_order(self) -> None:
        """The summary's entries, figures, videos, timings and failures in the stages' order (the
        side process's arrive out of it)."""
        if not self.side_names:
            return
        ctx, names = self.ctx, self.names
        keys = [k for n in names for k in ctx.stage_out.get(n, ([],))[0]]
        entries = {k: ctx.summary[k] for k in keys} | {k: v for k, v in ctx.summary.items() if k not in keys}
        ctx.summary.clear()
        ctx.summary.update(entries)
        ctx.figures[:] = [f for n in names for f in ctx.stage_out.get(n, ([], [], []))[1]]
        ctx.videos[:] = [v for n in names for v in ctx.stage_out.get(n, ([], [], []))[2]]
        for d in (self.timings, ctx.failures):
            items = sorted(d.items(), key=lambda kv: names.index(kv[0]) if kv[0] in names else len(names))
            d.clear()
            d.update(items)
        self.done.sort(key=names.index)

    def write_summary(self, interrupted: dict | None) -> None:
        from rsip.io import atomic_write_text, json_default

        ctx = self.ctx
        ctx.summary["timings_s"] = self.timings
        ctx.summary["failures"] = ctx.failures
        ctx.summary["quick"] = ctx.quick
        ctx.summary["stages"] = {n: ("done" if n in self.done else "interrupted" if n in self.stopped
                                     else "failed" if n in ctx.failures else "not run") for n in self.names}
        ctx.summary["interrupted"] = interrupted
        atomic_write_text(ctx.out / "summary.json", json.dumps(ctx.summary, indent=2, default=json_default))

    def write_report(self) -> None:
        from rsip.io import atomic_write_text

        atomic_write_text(self.ctx.out / "report.md", _report_md(self.ctx))
        atomic_write_text(self.ctx.out / "index.html", _report_html(self.ctx))

    def run(self) -> None:
        """Every stage (this process's in order, the side process's as they arrive), then the
        summary and the report."""
        ctx, names, here = self.ctx, self.names, self.here
        if self.side_names:
            ctx.beside = tuple(self.side_names)
            self.side = _SideLane(ctx, self.side_names, names)
        side = self.side
        for j, name in enumerate(here, 1):
            self.current = name
            if side is not None:
                side.receive()
                self.take_side()
                self.flush()
            ctx.held = None if self.printed == names.index(name) else []  # its turn to print, or later
            ok, self.timings[name] = _run_in_slot(ctx, name, names)
            if ok:
                self.done.append(name)
            self.held[name], ctx.held = ctx.held, None
            # an interrupt from here on stops the next stage (or, after the last, the report)
            self.current = here[j] if j < len(here) else (side.in_flight() if side is not None else None) or "report"
            self.flush()
        if side is not None:
            while not side.ended:
                self.current = side.in_flight() or self.current
                side.receive(timeout=None)
                self.take_side()
                self.flush()
            side.close()
            self.take_side()
            self.flush(all_held=True)
        self.in_stage_order()
        self.current = "report"
        self.write_summary(None)
        self.write_report()

    def interrupted(self, sig: str) -> None:
        """After SIGINT / SIGTERM: stop the side process, write what finished and raise
        :class:`ReproduceInterrupted`."""
        from rsip.io import interrupts_ignored

        ctx, current = self.ctx, self.current
        with interrupts_ignored():  # a second Ctrl-C must not cut the summary short
            if current in self.here:
                self.stopped.append(current)
            if ctx.held is not None:  # the lines of this process's stage, held back
                self.held.setdefault(current, ctx.held)
                ctx.held = None
            if self.side is not None:
                self.side.stop()
                self.take_side(interrupted=True)
            self.flush(all_held=True)
            self.stopped.sort(key=self.names.index)
            where = ", ".join(self.stopped) or current
            ctx.log(f"interrupted ({sig}) in {where}; writing {ctx.out / 'summary.json'}")
            for n in self.stopped:
                ctx.failures[n] = f"interrupted ({sig})"  # the report lists it
            self.in_stage_order()
            first = self.stopped[0] if self.stopped else current
            path = None
            try:
                self.write_summary({"stage": first, "signal": sig})
                path = ctx.out / "summary.json"
                self.write_report()
            except Exception as err:  # noqa: BLE001 - stopping anyway: say what was not written
                what = "report" if path else "summary"
                ctx.log(f"could not write the {what}: {type(err).__name__}: {err}")
        raise ReproduceInterrupted(stage=first, done=list(self.done), signal=sig, summary_path=path) from None


def _findings(ctx: _Ctx) -> list:
    """The key numbers beside the paper's: :func:`rsip.report.key_numbers` of the summary."""
    from rsip.report import key_numbers

    return key_numbers(ctx.summary)


def _report_md(ctx: _Ctx) -> str:
    from rsip.report import report_md

    return report_md(summary=ctx.summary, quick=ctx.quick, failures=ctx.failures, figures=ctx.figures,
                     videos=ctx.videos)


def _report_html(ctx: _Ctx) -> str:
    from rsip.report import report_html

    return report_html(summary=ctx.summary, quick=ctx.quick, failures=ctx.failures, figures=ctx.figures,
                       videos=ctx.videos, out=ctx.out)
