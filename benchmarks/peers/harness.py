"""The peers of ``rsip bench``: PyElastica, SoRoMoX and jsrm against rsip, side by side.

This module belongs to the source checkout, not to the installed package. ``rsip bench`` runs
``python -m benchmarks.peers.bench_peers`` in the checkout (:func:`rsip.bench.checkout`), which
calls :func:`peer_rows` and writes the rows as JSON for it. It runs with rsip's interpreter; each
peer runs as a subprocess of the *peers'* interpreter (a virtual environment of its own, made by
``bash benchmarks/peers/setup_peers.sh``; :func:`rsip.bench.peers_python`), never imported here:

* ``pyelastica_settle.py``: PyElastica on the clamped rod against the MuJoCo chain at matched
  accuracy (tip error against the exact elastica, :mod:`rsip.elastica`);
* ``soromox_rsip.py``: SoRoMoX's GVS on the open-loop run of ``rsip bench``;
* jsrm: installed and imported only (it cannot pose the R-SIP; its row says why).

Ratios are ``rsip time / peer time`` (below 1: rsip is faster).
"""

from __future__ import annotations

import json
import math
import os
import statistics
import tempfile
from pathlib import Path

import numpy as np

from rsip.bench import NAN, BenchRow, _err_text, _measure, _na, _peers_python, _row, _run_child, time_call

__all__ = ["CHECKOUT", "PEERS_DIR", "peer_rows"]

PEERS_DIR = Path(__file__).resolve().parent  # this folder: the peer scripts
CHECKOUT = PEERS_DIR.parents[1]  # the source checkout that holds benchmarks/
SETTLE_THETA = 1.0  # base angle of the clamped-rod settle [rad]
SETTLE_TOL = 1e-4  # m: settled once the tip stays this close to its final position


def _peer_json(py: str, script: str, args: list[str], timeout: float) -> tuple[dict | None, dict]:
    """Run ``benchmarks/peers/<script>`` with ``args`` and ``--out``; ``(result or None, child info)``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "res.json"
        res = _run_child([py, str(PEERS_DIR / script), *args, "--out", str(out)], timeout, cwd=CHECKOUT)
        data = None
        if res["rc"] == 0 and out.exists():
            try:
                data = json.loads(out.read_text())
            except ValueError as exc:
                res["stderr"] += f"\nunparseable peer output: {exc}"
        return data, res


def _peer_version(py: str, dist: str, module: str) -> tuple[str | None, str]:
    """``(version, "")`` if ``module`` imports in the peers' interpreter, else ``(None, error)``."""
    code = (f"import importlib.metadata as m, importlib.util as u\n"
            f"assert u.find_spec({module!r}) is not None, 'No module named {module}'\n"
            f"print(m.version({dist!r}))")
    res = _run_child([py, "-c", code], 120, cwd=CHECKOUT)
    if res["rc"] != 0:
        return None, _err_text(res)
    return res["stdout"].strip(), ""


def _settle_time(t: np.ndarray, tip: np.ndarray, tol: float) -> float:
    """First sample time after which the tip stays within ``tol`` of its final position (NaN if
    the last second still moves by more)."""
    d = np.linalg.norm(tip - tip[-1], axis=1)
    out = np.nonzero(d > tol)[0]
    if len(out) == 0:
        return float(t[0])
    k = out[-1] + 1
    if k >= len(t) or t[-1] - t[k] < 1.0 - 1e-9:
        return NAN
    return float(t[k])


def _elastica_error(tip, sols) -> float:
    return float(min(np.linalg.norm(np.asarray(tip) - s.tip) for s in sols if s.stable))


def _settle_tol(err: float) -> float:
    """The settle tolerance of a comparison at tip error ``err``: ``SETTLE_TOL`` or 10 % of the error,
    whichever is smaller (so that 'settled' means settled at the accuracy being matched)."""
    return min(SETTLE_TOL, 0.1 * err) if math.isfinite(err) and err > 0.0 else SETTLE_TOL


def _chain_settle(n_links: int, *, t_final: float, repeat: int, params) -> dict:
    """The chain clamped at ``SETTLE_THETA`` by its exact PFL, settling from straight (damping
    ``params.beta``); statics do not depend on the damping. Returns the wall times of the whole
    run, its tip trajectory (``t``, ``tips``) and final tip, and the static solve's cost and tip."""
    from rsip.mujoco.chain import Chain
    from rsip.references import constant_reference

    ch = Chain(params, n_links)
    ref = constant_reference(SETTLE_THETA)

    def run(t=t_final):
        return ch.simulate(t_final=t, reference=ref, kp=400.0, kd=40.0,
                           qpos0=[SETTLE_THETA] + [0.0] * (n_links - 1))

    run(min(t_final, 0.5))  # compile / load the kernels first: this runs in a process of its own
    walls, peak, how, tr = _measure(run, repeat)
    med, lo, hi = time_call(lambda: ch.static_equilibria(SETTLE_THETA), repeat=3, min_time=0.02)
    return {"walls": walls, "peak": peak, "how": how, "t": np.asarray(tr.t), "tips": np.asarray(tr.tip),
            "t_final": t_final, "tip": tr.tip[-1], "static_s": (med, lo, hi), "rho": ch.rho,
            "static_tip": min((e.tip for e in ch.static_equilibria(SETTLE_THETA) if e.stable),
                              key=lambda tip: float(np.linalg.norm(tip - tr.tip[-1])))}


# PyElastica settle runs (pyelastica_settle.py): mass-scaled rod inertia 1 kg/m,
# uniform damping 6/s, dt = the wave estimate (cfl 1; 2 is unstable), tip sampled every 10 ms.
# For each chain N the search runs these (elements, shear/stretch stiffness factor) in order of
# cost (steps x elements ~ n^2 sqrt(factor)) and stops at the first whose tip error is equal to or
# better than the chain's. The factor stiffens the extensible, shearable Cosserat rod towards the
# inextensible elastica; a low one leaves a stretch error that partly cancels the discretisation
# error (the search takes that as it comes: it is the cheapest run at the accuracy, in the peer's favour).
_PE_COMMON = ("--t-final", "6", "--inertia-density", "1", "--damping", "6", "--cfl", "1", "--sample-dt", "0.01")
_PE_SEARCH = {20: ((16, 10.0), (17, 10.0), (18, 10.0), (20, 10.0), (24, 10.0), (30, 30.0), (40, 100.0)),
              50: ((40, 50.0), (45, 50.0), (40, 100.0), (50, 50.0), (45, 100.0), (50, 100.0), (60, 100.0),
                   (80, 100.0))}
_PE_RUN_TIMEOUT = 300.0  # s per PyElastica subprocess
_PE_BUDGET = 1500.0  # s of PyElastica subprocess wall time in one bench run (later runs: 'budget spent')


def _pe_settle(data: dict, sols, tol: float) -> tuple[float, float, float]:
    """``(settle time [s simulated], wall time to it [s], tip error vs the elastica [m])`` of one
    PyElastica run (its time loop has a fixed step, so its wall time scales with simulated time)."""
    arr = np.asarray(data["samples"])
    ts = _settle_time(arr[:, 0], arr[:, 1:], tol)
    return ts, data["wall_s"] * ts / data["t_final"], _elastica_error(data["tip"], sols)


def _pyelastica_rows(py, version, params, quick, repeat, log) -> list[BenchRow]:
    from rsip.elastica import elastica_equilibria

    grp = "peers: clamped rod settle vs exact elastica"
    rows: list[BenchRow] = []
    settle_params = params.replace(beta=1.0)  # chain: 10x the bending damping, to settle quickly
    chain_ns = (20,) if quick else (20, 50)
    chain_res = {}
    for n in chain_ns:
        log(f"chain N={n} clamped settle")
        chain_res[n] = _chain_settle(n, t_final=12.0, repeat=repeat, params=settle_params)
    rho = next(iter(chain_res.values()))["rho"]
    sols = elastica_equilibria(params, SETTLE_THETA, rho=rho)
    desc = (f"base clamped at {SETTLE_THETA:g} rad, settle from straight until the tip stays within tol of "
            f"its final position (tol = min({SETTLE_TOL:g} m, 10 % of the chain's error)); error vs the exact "
            f"elastica (rho = {rho:g} kg/m)")
    targets = {}
    for n, c in chain_res.items():
        e = _elastica_error(c["tip"], sols)
        tol = _settle_tol(e)
        ts = _settle_time(c["t"], c["tips"], tol)
        per_s = np.asarray(c["walls"]) / c["t_final"]
        name = f"chain N={n} settle"
        if math.isfinite(ts):
            rows.append(_row(f"{name}: wall time to settle", per_s * ts, "s",
                             f"{ts:.2f} s simulated (tol {tol:.2g} m; beta = 1: 10x damping; MuJoCo implicitfast "
                             f"1 ms), {len(per_s)} runs; {desc}", grp))
        else:
            rows.append(_na(f"{name}: wall time to settle", f"not settled within {c['t_final']:g} s (tol {tol:.2g} m)",
                            grp))
        rows.append(BenchRow(f"{name}: tip error vs elastica", *(3 * [e * 1e3]), "mm", "end of the settle run", grp))
        s_med, s_lo, s_hi = c["static_s"]
        rows.append(BenchRow(f"chain N={n} static solve: wall time", s_med, s_lo, s_hi, "s",
                             "Chain.static_equilibria (all equilibria, exact chain statics)", grp))
        rows.append(BenchRow(f"chain N={n} static solve: tip error vs elastica",
                             *(3 * [_elastica_error(c["static_tip"], sols) * 1e3]), "mm",
                             "the stable equilibrium nearest the settle's end", grp))
        targets[n] = (e, tol, ts, per_s, c)
    if py is None or version is None:
        return rows
    if quick:
        rows.append(_na("peer PyElastica settle", f"pyelastica {version} installed; not run in --quick", grp))
        return rows
    spent = [0.0]

    def run(n_el: int, sf: float, clamp: str = "centred"):
        if spent[0] > _PE_BUDGET:
            return None, {"rc": None, "stderr": f"not run: the PyElastica budget of {_PE_BUDGET:g} s is spent"}
        log(f"PyElastica n={n_el}, shear/stretch x{sf:g}, clamp {clamp} (subprocess)")
        data, res = _peer_json(py, "pyelastica_settle.py",
                               ["--n-elems", str(n_el), "--theta", str(SETTLE_THETA), "--stretch-factor", f"{sf:g}",
                                "--clamp", clamp, *_PE_COMMON], timeout=_PE_RUN_TIMEOUT)
        spent[0] += res["wall_s"]
        if data is not None and not data.get("finite", True):
            res["stderr"] += "\nthe rod's positions diverged (non-finite)"
            data = None
        return data, res

    how_pe = (f"pyelastica {version}, PositionVerlet, mass-scaled rod inertia 1 kg/m (statics do not depend on "
              "it), uniform damping 6/s; time loop only (no imports, JIT, set-up)")
    # the usual cantilever set-up: the rod starts at the clamp, OneEndFixedBC holds its first element
    data, res = run(20, 10.0, "plain")
    label = "peer PyElastica n=20, rod starting at the clamp: tip error vs elastica"
    if data is None:
        rows.append(_na(label, f"failed: {_err_text(res)}", grp, "mm"))
    else:
        _, _, err = _pe_settle(data, sols, SETTLE_TOL)
        rows.append(BenchRow(label, *(3 * [err * 1e3]), "mm",
                             "the usual set-up: OneEndFixedBC holds the whole first element, so the clamp acts "
                             "dl/2 out (first-order error in dl); the runs below centre the first element on the "
                             "clamp (second order)", grp))
    for n, (e, tol, ts, per_s, c) in targets.items():
        matched = None
        for n_el, sf in _PE_SEARCH[n]:
            data, res = run(n_el, sf)
            label = f"peer PyElastica n={n_el}, EA x{sf:g} (search vs chain N={n})"
            if data is None:
                rows.append(_na(f"{label}: tip error vs elastica", f"failed: {_err_text(res)}", grp, "mm"))
                break
            if abs(data["stretch"]) > 0.05:  # the explicit step blew up (finite, but meaningless)
                rows.append(_na(f"{label}: tip error vs elastica", f"unstable: mean stretch {data['stretch']:.2g} "
                                f"at dt {data['dt']:.2g} s", grp, "mm"))
                continue
            ts_p, w_p, err_p = _pe_settle(data, sols, tol)
            ok = err_p <= e and math.isfinite(ts_p)
            verdict = "equal or better than" if err_p <= e else "worse than"
            settled = (f"wall to settle {w_p:.3g} s ({ts_p:.2f} s simulated)" if math.isfinite(ts_p)
                       else f"not settled to {tol:.2g} m in {data['t_final']:.1f} s")
            rows.append(BenchRow(f"{label}: tip error vs elastica", *(3 * [err_p * 1e3]), "mm",
                                 f"{verdict} chain N={n} ({e * 1e3:.3g} mm); dt {data['dt']:.2g} s, {settled}, "
                                 f"stretch {data['stretch']:.1e}; 1 run", grp))
            if ok:
                matched = (n_el, sf, data, res, ts_p, err_p)
                break
        ratio_name = f"ratio chain N={n} / PyElastica (settle at matched accuracy)"
        if matched is None:
            rows.append(_na(ratio_name, f"no PyElastica run of the search reached the chain's {e * 1e3:.3g} mm "
                            "(rows above)", grp, "x"))
            continue
        n_el, sf, data, res, ts_p, err_p = matched
        walls, peaks = [data["wall_s"] * ts_p / data["t_final"]], [res["maxrss_mib"]]
        fails = []
        for _ in range(max(1, repeat) - 1):
            d2, r2 = run(n_el, sf)
            if d2 is None:
                fails.append(_err_text(r2))
                break
            walls.append(d2["wall_s"] * ts_p / d2["t_final"])  # the same trajectory: deterministic
            peaks.append(r2["maxrss_mib"])
        name = f"peer PyElastica n={n_el}, EA x{sf:g} (matched to chain N={n})"
        rows.append(_row(f"{name}: wall time to settle", walls, "s",
                         f"{ts_p:.2f} s simulated (tol {tol:.2g} m), dt {data['dt']:.2g} s, {len(walls)} runs"
                         + (f" (a repeat failed: {fails[0]})" if fails else "") + f"; tip error {err_p * 1e3:.3g} mm; "
                         + how_pe + "; shear/stretch stiffness x" + f"{sf:g} towards the inextensible elastica", grp))
        rows.append(BenchRow(f"{name}: peak memory", max(peaks), min(peaks), max(peaks), "MiB",
                             "peak RSS of the subprocess (interpreter, numba)", grp))
        if not math.isfinite(ts):
            rows.append(_na(ratio_name, "the chain did not settle", grp, "x"))
            continue
        t_chain = per_s * ts
        p_med = statistics.median(walls)
        r = float(np.median(t_chain)) / p_med
        rows.append(BenchRow(ratio_name, r, float(np.min(t_chain)) / max(walls), float(np.max(t_chain)) / min(walls),
                             "x", f"chain N={n} ({e * 1e3:.3g} mm) / PyElastica n={n_el} ({err_p * 1e3:.3g} mm), "
                             "medians (min - max: the extreme pairings); below 1: the chain is faster", grp))
        s_med = c["static_s"][0]
        r_s = s_med / p_med
        rows.append(BenchRow(f"ratio chain N={n} static solve / PyElastica settle (matched accuracy)", r_s,
                             c["static_s"][1] / max(walls), c["static_s"][2] / min(walls), "x",
                             "the chain's static solver against PyElastica's dynamic settle (PyElastica has no "
                             "static solver)", grp))
    return rows


# SoRoMoX open-loop run: the peer's wall budget [s] (it stops after the chunk that passes it; the
# comparison is then on the horizon it reached). $RSIP_BENCH_SOROMOX_WALL overrides it.
_SOROMOX_WALL = 600.0


def _soromox_rows(py, version, models, quick, log, t_peer: float) -> list[BenchRow]:
    """SoRoMoX's GVS on the open-loop run against rsip's ``models`` (``[(name, model)]``, CP first)
    at the peer's tolerances, over the horizon the peer reached within its wall budget; errors are
    the largest tip distance from CP at ``rtol = 1e-11`` over that horizon."""
    from rsip.sim import simulate

    grp = "peers: SoRoMoX GVS (JAX, CPU), same open-loop run"
    if quick:
        return [_na("peer SoRoMoX open loop", f"soromox {version} installed; not run in --quick", grp)]
    try:
        budget = float(os.environ.get("RSIP_BENCH_SOROMOX_WALL", _SOROMOX_WALL))
    except ValueError:
        budget = _SOROMOX_WALL
    log(f"SoRoMoX open loop {t_peer:g} s, wall budget {budget:g} s (subprocess; build and JIT first)")
    data, res = _peer_json(py, "soromox_rsip.py", ["--t-final", f"{t_peer:g}", "--max-wall", f"{budget:g}"],
                           timeout=budget + 1200.0)
    if data is None:
        return [_na("peer SoRoMoX open loop", f"failed: {_err_text(res)}", grp)]
    rows = []
    med, lo, hi = data["fd_one_us"]
    rows.append(BenchRow("peer SoRoMoX: forward dynamics, one state", med, lo, hi, "us",
                         f"soromox {version}, jax {data['jax']} (CPU, x64), jit (compile {data['fd_compile_s']:.1f} s; "
                         f"model build {data['build_s']:.0f} s)", grp))
    med, lo, hi = data["fd_batch_us_per_state"]
    rows.append(BenchRow(f"peer SoRoMoX: forward dynamics, batch of {data['fd_batch']}, per state",
                         med, lo, hi, "us", "jit(vmap)", grp))
    x0 = np.zeros(6)
    x0[0] = 0.3
    t_r = float(data.get("t_reached", t_peer))
    partial = t_r < t_peer - 1e-9
    hz = f"{t_r:g} s"
    log(f"reference CP open loop {hz} at rtol 1e-11")
    ref = simulate(models[0][1], t_final=t_r, x0=x0, rtol=1e-11, atol=1e-13)
    # the peer's tip at the reference's sample times
    tp, tip_p = np.asarray(data["t"]), np.asarray(data["tip"])
    inside = ref.t <= tp[-1] + 1e-9
    tip_i = np.stack([np.interp(ref.t[inside], tp, tip_p[:, j]) for j in range(2)], axis=-1)
    e_peer = float(np.max(np.linalg.norm(tip_i - ref.tip[inside], axis=1)))
    # how much of that is the mass model: CP with the peer's uniform light rod (rho distributed)
    from rsip.models.cp import CurvatureModel

    rho_p = float(data.get("rho_line", 1e-3))
    cp_u = CurvatureModel(models[0][1].params.replace(rho=rho_p))
    ref_u = simulate(cp_u, t_final=t_r, x0=x0, rtol=1e-11, atol=1e-13)
    e_peer_u = float(np.max(np.linalg.norm(tip_i - ref_u.tip[inside], axis=1)))
    e_models = float(np.max(np.linalg.norm(ref_u.tip - ref.tip, axis=1)))
    m_note = ""
    if "M0" in data:
        try:
            m_rsip = models[0][1].regularized.mass_matrix(np.zeros(3))
            dm = float(np.max(np.abs(np.asarray(data["M0"]) - m_rsip)) / np.max(np.abs(m_rsip)))
            m_note = f"; M(0) within {dm:.1e} (relative) of CP's regularized M"
        except (AttributeError, ValueError) as exc:  # reported, not hidden
            m_note = f"; M(0) not compared ({exc})"
    peer_s = float(data["run_s"])
    cw = data.get("chunk_walls") or []
    rates = (f"; wall per simulated s: {cw[0] / data['chunk']:.3g} s in the first chunk, "
             f"{cw[-1] / data['chunk']:.3g} s in the last" if len(cw) > 1 else "")
    stop = (f"stopped at its wall budget ({budget:g} s) after {t_r:g} s of the {t_peer:g} s run: compared on "
            f"the first {hz}; " if partial else "")
    rows.append(BenchRow(f"peer SoRoMoX open loop (first {hz}): wall time", peer_s, peer_s, peer_s, "s",
                         f"{stop}diffrax {data['solver']} rtol {data['rtol']:g} atol {data['atol']:g} in "
                         f"{data['chunk']:g} s solves, 1 run after a compiling warm-up ({data['warmup_s']:.0f} s)"
                         f"{rates}; max tip difference {e_peer * 1e3:.3g} mm from the reference, "
                         f"{e_peer_u * 1e3:.3g} mm from CP with the peer's uniform rod (rho = {rho_p:g} kg/m "
                         f"distributed; it differs from the reference by {e_models * 1e3:.3g} mm). Model: "
                         f"{data.get('model', 'GVS')}, light rod {data.get('rho_line', 1e-3):g} kg/m uniform "
                         f"(rsip: lumped at 4 points){m_note}", grp))
    rows.append(BenchRow(f"peer SoRoMoX open loop (first {hz}): real-time factor", t_r / peer_s, t_r / peer_s,
                         t_r / peer_s, "x", "", grp))
    if partial:
        ext = peer_s * t_peer / t_r
        rows.append(BenchRow(f"peer SoRoMoX open loop {t_peer:g} s: wall time, extrapolated", ext, ext, ext, "s",
                             f"linear extrapolation of the first {hz} at its average rate: an estimate, not a "
                             "measurement (the rate per simulated second varies along the run)", grp))
    rows.append(BenchRow("peer SoRoMoX: peak memory", res["maxrss_mib"], res["maxrss_mib"], res["maxrss_mib"],
                         "MiB", "peak RSS of the subprocess", grp))
    for name, model in models:
        log(f"{name} open loop {hz} at the peer's tolerances (a warm-up, then 3 runs)")
        simulate(model, t_final=min(t_r, 0.1), x0=x0, rtol=data["rtol"], atol=data["atol"])  # as the peer's
        walls, _, _, tr = _measure(lambda model=model: simulate(model, t_final=t_r, x0=x0, rtol=data["rtol"],
                                                                atol=data["atol"]), 3)
        e_rsip = float(np.max(np.linalg.norm(tr.tip - ref.tip, axis=1)))
        rows.append(_row(f"{name} open loop {hz} (rtol {data['rtol']:g}): wall time", walls, "s",
                         f"3 runs after a warm-up, Radau; max tip error {e_rsip * 1e3:.2g} mm from the reference",
                         grp))
        r = statistics.median(walls) / peer_s
        rows.append(BenchRow(f"ratio {name} / SoRoMoX (open loop, first {hz})", r, min(walls) / peer_s,
                             max(walls) / peer_s, "x",
                             f"the same run and horizon; rsip at {e_rsip * 1e3:.2g} mm, SoRoMoX at "
                             f"{e_peer * 1e3:.2g} mm from the reference; below 1: rsip is faster", grp))
    return rows


def _jsrm_row(version) -> BenchRow:
    return _na("peer jsrm", f"jsrm {version} installs and imports; not run: its nearest planar model, planar_pcs "
               "(piecewise-constant strain segments with a fixed base angle th0 as a parameter, a uniform rod of "
               "density rho, no point mass), has no revolute base joint, no tip mass and no affine curvature, "
               "and pendulum is rigid links; posing the R-SIP would need a zero-stiffness stub segment as the joint "
               "and a dense stub as the tip mass, a different model from the paper's, not the same run",
               "peers: jsrm")


def peer_rows(models, params, *, quick: bool, repeat: int, log, t_sim: float = 60.0) -> list[BenchRow]:
    """The peers' rows of ``rsip bench``: rsip's ``models`` (``[(name, model)]``, CP first) with
    ``params`` against each peer; a peer that is missing, or ``quick``, gives a row that says so.
    ``log(msg)`` reports progress; ``t_sim``: the open-loop horizon [s] of the SoRoMoX run."""
    py, why = _peers_python()
    rows: list[BenchRow] = []
    versions: dict[str, str | None] = {}
    if py is None:
        for dist in ("pyelastica", "soromox", "jsrm"):
            rows.append(_na(f"peer {dist}", why, "peers"))
            versions[dist] = None
    else:
        for dist, module in (("pyelastica", "elastica"), ("soromox", "soromox"), ("jsrm", "jsrm")):
            v, err = _peer_version(py, dist, module)
            versions[dist] = v
            if v is None:
                rows.append(_na(f"peer {dist}", f"not available: {err}", "peers"))
    rows += _pyelastica_rows(py, versions["pyelastica"], params, quick, repeat, log)
    if versions["soromox"] is not None:
        rows += _soromox_rows(py, versions["soromox"], models, quick, log, t_peer=t_sim)
    if versions["jsrm"] is not None:
        rows.append(_jsrm_row(versions["jsrm"]))
    return rows

