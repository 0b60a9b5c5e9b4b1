"""Benchmarks: one table of per-call costs, simulation real-time factors and peers, in one run.

``rsip bench`` (and ``scripts/bench.py``) measure, in one process and one run:

* microseconds per call of ``M``, ``C``, ``G`` and the forward dynamics of CP (quadrature and
  closed-form routes) and SP, one state and batched;
* wall time, real-time factor and peak memory of the Fig. 5 step run (60 s, the packaged scenario
  ``fig5_step``: collocated PFL, ``theta_rd = pi/2 step(t - 15)``) for CP, SP and the MuJoCo chain
  (``N = 20, 50`` links, its exact PFL with the scenario's gains), and of a 60 s open-loop run from
  ``theta_r = 0.3`` at rest;
* the zero-dynamics sweep (:func:`rsip.analysis.zero_dynamics_sweep`, 721 angles) and the quick
  reproduction (``rsip reproduce --quick`` in a subprocess);
* peers side by side (``scripts/peers/``, run as subprocesses with a separate interpreter, never
  imported): PyElastica on the clamped rod against the MuJoCo chain at matched accuracy (tip error
  against the exact elastica, :mod:`rsip.elastica`), SoRoMoX's GVS on the same open-loop run, jsrm.
  Ratios are ``rsip time / peer time`` (below 1: rsip is faster).

Each figure is the median of ``repeat`` runs with min and max (peers: the runs stated in the note).
Peak memory is the peak resident set size of the run above the RSS before it (Linux ``VmHWM``,
reset through ``/proc/self/clear_refs``; it includes MuJoCo's and BLAS's C allocations), or the
``tracemalloc`` peak where ``/proc`` is not available. Nothing here is asserted in tests: the
machines are shared and noisy, so the table's metadata records the load average before and after.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rsip.io import atomic_write_text

__all__ = ["BenchRow", "BenchTable", "format_markdown", "format_table", "peers_python", "run_benchmarks", "time_call",
           "write_results"]

NAN = math.nan
# The folder above the imported package: a checkout (pyproject.toml and scripts/ beside rsip/), or
# site-packages when rsip is installed from a wheel, which carries neither scripts/ nor models/.
REPO = Path(__file__).resolve().parent.parent
PEERS_DIR = REPO / "scripts" / "peers"
PEERS_VENV_DEFAULT = REPO / ".peers-venv"
SETTLE_THETA = 1.0  # base angle of the clamped-rod settle [rad]
SETTLE_TOL = 1e-4  # m: settled once the tip stays this close to its final position


@dataclass(frozen=True)
class BenchRow:
    """One measurement: ``value`` (median) with ``lo``/``hi`` (min/max) in ``unit``.

    ``value`` is NaN for a row that reports a state (``not available: ...``) in ``note``."""

    name: str
    value: float
    lo: float
    hi: float
    unit: str
    note: str = ""
    group: str = ""


class BenchTable(list):
    """The rows of one run, with its metadata in :attr:`meta` (machine, load, versions)."""

    def __init__(self, rows=(), meta: dict | None = None):
        super().__init__(rows)
        self.meta: dict[str, Any] = dict(meta or {})


def _row(name, values, unit, note="", group="", scale=1.0) -> BenchRow:
    """A row from a list of samples (median, min, max), scaled."""
    v = [float(x) * scale for x in values]
    if not v:
        return BenchRow(name, NAN, NAN, NAN, unit, note, group)
    return BenchRow(name, statistics.median(v), min(v), max(v), unit, note, group)


def _na(name, reason, group="", unit="-") -> BenchRow:
    return BenchRow(name, NAN, NAN, NAN, unit, reason, group)


def time_call(fn: Callable[[], object], *, repeat: int = 7, min_time: float = 0.05) -> tuple[float, float, float]:
    """Seconds per call of ``fn``: (median, min, max) over ``repeat`` batches of auto-sized loops."""
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt >= min_time or n >= 1 << 20:
            break
        n *= 2
    per = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        per.append((time.perf_counter() - t0) / n)
    return statistics.median(per), min(per), max(per)


# --------------------------------------------------------------------------------------------
# memory
# --------------------------------------------------------------------------------------------
def _status_kib(key: str) -> float | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return float(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return _status_kib("VmHWM") is not None
    except OSError:
        return False


class _PeakMemory:
    """Peak memory of a block [MiB] above the resident size at its start (see module docs)."""

    def __enter__(self):
        self.proc = _reset_peak()
        if self.proc:
            self.base = _status_kib("VmRSS") or 0.0
        else:
            tracemalloc.start()
        return self

    def __exit__(self, *exc):
        if self.proc:
            self.mib = max((_status_kib("VmHWM") or 0.0) - self.base, 0.0) / 1024.0
        else:
            self.mib = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
        return False

    @property
    def how(self) -> str:
        return "peak RSS above start" if self.proc else "tracemalloc peak"


def _measure(run: Callable[[], Any], repeat: int):
    """``(walls [s], peak memory [MiB], how, last result)`` of ``repeat`` runs."""
    walls, peaks, out, how = [], [], None, ""
    for _ in range(max(1, repeat)):
        with _PeakMemory() as pm:
            t0 = time.perf_counter()
            out = run()
            walls.append(time.perf_counter() - t0)
        peaks.append(pm.mib)
        how = pm.how
    return walls, max(peaks), how, out


def _sim_rows(name: str, walls, peak, how, t_sim: float, group: str, note: str = "") -> list[BenchRow]:
    n = len(walls)
    runs = f"{n} run{'s' if n > 1 else ''}"
    return [
        _row(f"{name}: wall time", walls, "s", f"{t_sim:g} s simulated, {runs}" + (f"; {note}" if note else ""),
             group),
        BenchRow(f"{name}: real-time factor", t_sim / statistics.median(walls), t_sim / max(walls),
                 t_sim / min(walls), "x", "simulated s per wall s", group),
        BenchRow(f"{name}: peak memory", peak, peak, peak, "MiB", how, group),
    ]


# --------------------------------------------------------------------------------------------
# per-call costs
# --------------------------------------------------------------------------------------------
def _us_rows(prefix: str, model, q, qd, *, batch: int, rng, group: str, repeat: int = 7) -> list[BenchRow]:
    rows = []
    qb = rng.uniform(-2, 2, (batch, model.nq))
    qdb = rng.normal(size=(batch, model.nq))
    taub = rng.normal(size=batch)
    # forward_dynamics memoizes the terms of the last state (DynamicsModel.cached_terms): alternate
    # between two states (two batches) so that every timed call evaluates them
    qds = [np.asarray(qd, dtype=float), np.asarray(qd, dtype=float) * 1.01]
    qdbs = [qdb, qdb * 1.01]
    k = [0]

    def fd_one():
        k[0] ^= 1
        return model.forward_dynamics(q, qds[k[0]], 0.1)

    def fd_batch():
        k[0] ^= 1
        return model.forward_dynamics(qb, qdbs[k[0]], taub)

    def fd_one_np():
        k[0] ^= 1
        return model.forward_dynamics(q, qds[k[0]], 0.1, engine="numpy")

    def fd_batch_np():
        k[0] ^= 1
        return model.forward_dynamics(qb, qdbs[k[0]], taub, engine="numpy")

    compiled = model.regularized._has_kernel()
    calls = {
        "M": (lambda: model.mass_matrix(q), lambda: model.mass_matrix(qb)),
        "C": (lambda: model.coriolis_matrix(q, qd), lambda: model.coriolis_matrix(qb, qdb)),
        "G": (lambda: model.gravity(q), lambda: model.gravity(qb)),
        "forward dynamics": (fd_one, fd_batch),
    }
    if compiled:
        calls["forward dynamics (numpy)"] = (fd_one_np, fd_batch_np)
        fd_one(), fd_batch()  # compile / load the kernels outside the timing
    for name, (single, batched) in calls.items():
        note = ("compiled kernel (rsip.fast), the default" if compiled and name == "forward dynamics" else
                "numpy terms" if compiled and name.startswith("forward") else "")
        med, lo, hi = time_call(single, repeat=repeat)
        rows.append(BenchRow(f"{prefix}: {name}, one state", med * 1e6, lo * 1e6, hi * 1e6, "us", note, group))
        med, lo, hi = time_call(batched, repeat=max(3, repeat // 2))
        rows.append(BenchRow(f"{prefix}: {name}, batch of {batch}, per state", med * 1e6 / batch,
                             lo * 1e6 / batch, hi * 1e6 / batch, "us", note, group))
    return rows


# --------------------------------------------------------------------------------------------
# peers (subprocesses of a separate interpreter)
# --------------------------------------------------------------------------------------------
def checkout() -> Path | None:
    """The source checkout rsip runs from (with ``scripts/``), or None for an installed wheel."""
    return REPO if (REPO / "pyproject.toml").is_file() and PEERS_DIR.is_dir() else None


def _peers_python() -> tuple[str | None, str]:
    """``(interpreter, "")``, or ``(None, why not)`` for the note of the peers' rows."""
    if checkout() is None:
        return None, (f"not available: the peer scripts (scripts/peers/) are not installed with the package "
                      f"(rsip runs from {REPO}); run rsip bench from a source checkout")
    env = os.environ.get("RSIP_PEERS_PYTHON")
    if env:
        if Path(env).is_file():
            return env, ""
        return None, f"not available: RSIP_PEERS_PYTHON={env} is not a file"
    env = os.environ.get("RSIP_PEERS_VENV")
    venv = Path(env) if env else PEERS_VENV_DEFAULT
    py = venv / "bin" / "python"
    if py.is_file():
        return str(py), ""
    where = f"RSIP_PEERS_VENV={env}" if env else f"the default {PEERS_VENV_DEFAULT}"
    return None, (f"not available: no peers interpreter at {py} ({where}); make one with "
                  f"bash scripts/peers/setup_peers.sh {venv}, or point RSIP_PEERS_VENV at a virtual environment "
                  f"or RSIP_PEERS_PYTHON at an interpreter")


def peers_python() -> str | None:
    """The peers' interpreter, or None if there is none.

    ``$RSIP_PEERS_PYTHON`` (an interpreter), else ``$RSIP_PEERS_VENV/bin/python`` (a virtual
    environment made by ``scripts/peers/setup_peers.sh VENV``), else the checkout's
    ``.peers-venv``. None from an installed wheel: the peer scripts live in the checkout only.
    """
    return _peers_python()[0]


def _run_child(cmd: list[str], timeout: float) -> dict:
    """Run ``cmd``; ``{rc, wall_s, maxrss_mib, stdout, stderr, timed_out}`` (rusage of that child)."""
    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL, cwd=str(REPO))
        timed_out = threading.Event()

        def kill():
            timed_out.set()
            proc.kill()

        timer = threading.Timer(timeout, kill)
        timer.start()
        try:
            _, status, ru = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        fo.seek(0)
        fe.seek(0)
        return {"rc": proc.returncode, "wall_s": wall, "maxrss_mib": ru.ru_maxrss / 1024.0,
                "stdout": fo.read().decode(errors="replace"), "stderr": fe.read().decode(errors="replace"),
                "timed_out": timed_out.is_set()}


def _err_text(res: dict) -> str:
    if res.get("timed_out"):
        return f"timed out after {res['wall_s']:.0f} s"
    lines = [ln for ln in (res.get("stderr") or "").strip().splitlines() if ln.strip()]
    return (lines[-1] if lines else f"exit status {res.get('rc')}")[:300]


def _peer_json(py: str, script: str, args: list[str], timeout: float) -> tuple[dict | None, dict]:
    """Run ``scripts/peers/<script>`` with ``args`` and ``--out``; ``(result or None, child info)``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "res.json"
        res = _run_child([py, str(PEERS_DIR / script), *args, "--out", str(out)], timeout)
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
    res = _run_child([py, "-c", code], 120)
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

    def run():
        return ch.simulate(t_final=t_final, reference=ref, kp=400.0, kd=40.0,
                           qpos0=[SETTLE_THETA] + [0.0] * (n_links - 1))

    walls, peak, how, tr = _measure(run, repeat)
    med, lo, hi = time_call(lambda: ch.static_equilibria(SETTLE_THETA), repeat=3, min_time=0.02)
    return {"walls": walls, "peak": peak, "how": how, "t": np.asarray(tr.t), "tips": np.asarray(tr.tip),
            "t_final": t_final, "tip": tr.tip[-1], "static_s": (med, lo, hi), "rho": ch.rho,
            "static_tip": min((e.tip for e in ch.static_equilibria(SETTLE_THETA) if e.stable),
                              key=lambda tip: float(np.linalg.norm(tip - tr.tip[-1])))}


# PyElastica settle runs (scripts/peers/pyelastica_settle.py): mass-scaled rod inertia 1 kg/m,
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
    from rsip.simulate import simulate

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


def _peer_rows(models, params, *, quick, repeat, log, t_sim: float = 60.0) -> list[BenchRow]:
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


# --------------------------------------------------------------------------------------------
# the table
# --------------------------------------------------------------------------------------------
def _meta(quick: bool) -> dict:
    import scipy

    meta = {
        "started": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "quick": quick,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu": _cpu_name(),
        "loadavg_start": list(os.getloadavg()),
    }
    try:
        import mujoco

        meta["mujoco"] = mujoco.__version__
    except ImportError:  # pragma: no cover - a hard dependency
        pass
    try:  # only for a checkout: site-packages may lie inside some other repository
        if checkout() is not None:
            meta["git"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                                         text=True, timeout=10, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return meta


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def run_benchmarks(*, quick: bool = False, batch: int = 10_000, t_sim: float = 60.0,
                   repeat: int = 3, progress: bool = True, peers: bool = True) -> BenchTable:
    """Measure the table (see the module docstring). ``quick``: small batches, 2 s runs, one
    repetition, the slow rows and the peer runs reported as not run (for the command's test)."""
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params
    from rsip.simulate import simulate

    rng = np.random.default_rng(0)
    p = Params()
    q = np.array([0.3, 0.8, -0.6])
    qd = np.array([0.2, -0.4, 0.5])
    sp_batch = 1000
    if quick:
        batch, sp_batch, t_sim, repeat = 500, 100, 2.0, 1
    table = BenchTable(meta=_meta(quick))
    t_start = time.perf_counter()

    def log(msg):
        if progress:
            print(f"  bench [{time.perf_counter() - t_start:6.0f} s]: {msg}", file=sys.stderr, flush=True)

    def guarded(name, group, fn):
        """Rows of ``fn()``, or one 'failed' row naming the exception (never a silent skip)."""
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - reported in the table
            return [_na(name, f"failed: {type(exc).__name__}: {exc}"[:300], group)]

    # --- per-call costs ----------------------------------------------------------------------
    g_calls = "per call"
    rep_calls = 3 if quick else 7
    cp = CurvatureModel(p)
    log("CP per-call costs")
    table += _us_rows("CP quadrature", cp, q, qd, batch=batch, rng=rng, group=g_calls, repeat=rep_calls)
    table += _us_rows("CP closed form", CurvatureModel(p, route="closed_form"), q, qd, batch=batch, rng=rng,
                      group=g_calls, repeat=rep_calls)
    try:
        from rsip.models.sp import StrainModel
    except ImportError as exc:  # reported, not hidden
        table.append(_na("SP", f"not available: {exc}", g_calls))
        sp = None
    else:
        sp = StrainModel(p)
        log("SP per-call costs")
        table += _us_rows("SP", sp, q.copy(), qd, batch=sp_batch, rng=rng, group=g_calls, repeat=rep_calls)

    # --- Fig. 5 step run ---------------------------------------------------------------------
    g_step = f"Fig. 5 step run ({t_sim:g} s, collocated PFL)"
    try:
        from rsip.control import CollocatedPFL  # noqa: F401
        from rsip.references import step_reference  # noqa: F401
        from rsip.scenario import load_scenario

        scn = load_scenario("fig5_step")
        pfl_err = None
    except ImportError as exc:
        pfl_err = f"not available: {exc}"
    x0_cache = []

    def x0_step():
        # the scenario's initial equilibrium, from CP (SP has the same statics: eq. 42, L = 1)
        if not x0_cache:
            x0_cache.append(scn.initial_state(cp, scn.build_reference()))
        return x0_cache[0]

    for name, model in (("CP", cp), ("SP", sp)):
        label = f"Fig. 5 step {t_sim:g} s, {name}"
        if pfl_err is not None or model is None:
            table.append(_na(label, pfl_err or "not available: SP model", g_step))
            continue
        log(f"{label} ({repeat} runs)")

        def step_rows(model=model, label=label, name=name):
            outs = []

            def run():
                outs.append(_step_run(scn, model, x0_step(), t_sim))

            _step_run(scn, model, x0_step(), min(t_sim, 1.0))  # compile / load the kernels first
            _, peak, how, _ = _measure(run, repeat)
            walls = [o[0] for o in outs]  # the simulation alone (not the initial equilibrium)
            meta = outs[-1][2]
            rows = _sim_rows(label, walls, peak, how, t_sim, g_step,
                             note=f"scenario fig5_step (x0: its CP equilibrium), {meta.get('engine')} Radau rtol "
                                  f"{meta.get('rtol'):g}, {meta.get('steps', '?')} steps; {outs[-1][1]} snap(s)")
            if meta.get("engine") == "compiled" and not quick:
                log(f"{label} on the scipy engine (1 run)")
                w_s, n_s, meta_s = _step_run(scn, model, x0_step(), t_sim, engine="scipy")
                dq = float(np.max(np.abs(np.subtract(meta_s["q_final"], meta["q_final"]))))
                rows.append(BenchRow(f"{label}, scipy engine: wall time", w_s, w_s, w_s, "s",
                                     f"1 run; scipy Radau around the numpy terms; {n_s} snap(s); final state "
                                     f"differs from the compiled run by {dq:.1e} rad", g_step))
                r = w_s / statistics.median(walls)
                rows.append(BenchRow(f"ratio {name} scipy / compiled (Fig. 5 step)", r, w_s / max(walls),
                                     w_s / min(walls), "x", "speed-up of the compiled path", g_step))
            return rows

        table += guarded(label, g_step, step_rows)
    chain_ns = (20,) if quick else (20, 50)
    for n in chain_ns:
        label = f"Fig. 5 step {t_sim:g} s, chain N={n}"
        if pfl_err is not None:
            table.append(_na(label, pfl_err, g_step))
            continue
        log(f"{label} ({repeat} runs)")
        table += guarded(label, g_step, lambda n=n, label=label: _chain_step_rows(n, p, scn, t_sim, repeat,
                                                                                     label, g_step))

    # --- open loop ---------------------------------------------------------------------------
    g_open = f"open loop ({t_sim:g} s from theta_r = 0.3 at rest)"
    x0 = np.zeros(6)
    x0[0] = 0.3
    for name, model in (("CP", cp), ("SP", sp)):
        label = f"open loop {t_sim:g} s, {name}"
        if model is None:
            table.append(_na(label, "not available: SP model", g_open))
            continue
        log(f"{label} ({repeat} runs)")

        def open_rows(model=model, label=label):
            simulate(model, t_final=min(t_sim, 0.5), x0=x0)  # compile / load the kernels first
            walls, peak, how, tr = _measure(lambda: simulate(model, t_final=t_sim, x0=x0), repeat)
            return _sim_rows(label, walls, peak, how, t_sim, g_open,
                             note=f"{tr.meta.get('engine')} Radau, rtol {tr.meta.get('rtol'):g}")

        table += guarded(label, g_open, open_rows)
    for n in chain_ns:
        label = f"open loop {t_sim:g} s, chain N={n}"
        log(f"{label} ({repeat} runs)")

        def chain_open(n=n, label=label):
            from rsip.mujoco.chain import Chain

            ch = Chain(p, n)
            walls, peak, how, _ = _measure(lambda: ch.simulate(t_final=t_sim, q0=[0.3, 0.0, 0.0]), repeat)
            return _sim_rows(label, walls, peak, how, t_sim, g_open, note="MuJoCo implicitfast, 1 ms")

        table += guarded(label, g_open, chain_open)

    # --- analysis and the reproduction ---------------------------------------------------------
    g_ana = "analysis and reproduction"
    try:
        from rsip.analysis import zero_dynamics_sweep
    except ImportError as exc:
        table.append(_na("zero-dynamics sweep", f"not available: {exc}", g_ana))
    else:
        for name, model in (("CP", cp), ("SP", sp)):
            label = f"zero-dynamics sweep (721 angles), {name}"
            if model is None:
                table.append(_na(label, "not available: SP model", g_ana))
                continue
            if quick and name == "SP":
                table.append(_na(label, "not run in --quick (about a minute)", g_ana))
                continue
            log(label)

            def zd_rows(model=model, label=label):
                walls, peak, how, out = _measure(lambda: zero_dynamics_sweep(model, n_angles=721), repeat)
                return [_row(f"{label}: wall time", walls, "s", f"{len(walls)} runs; folds {len(out.meta['folds'])}",
                             g_ana),
                        BenchRow(f"{label}: peak memory", peak, peak, peak, "MiB", how, g_ana)]

            table += guarded(label, g_ana, zd_rows)
    if quick:
        table.append(_na("quick reproduction (rsip reproduce --quick)", "not run in --quick", g_ana))
    else:
        log("quick reproduction (subprocess)")
        table += guarded("quick reproduction", g_ana, lambda: _reproduce_rows(g_ana))

    # --- peers -------------------------------------------------------------------------------
    if peers:
        models = [(n, m) for n, m in (("CP", cp), ("SP", sp)) if m is not None]
        table += guarded("peers", "peers", lambda: _peer_rows(models, p, quick=quick, repeat=repeat, log=log,
                                                              t_sim=t_sim))
    else:
        table.append(_na("peers", "not run (peers=False)", "peers"))
    table.meta["loadavg_end"] = list(os.getloadavg())
    table.meta["wall_s"] = time.perf_counter() - t_start
    return table


def _step_run(scn, model, x0, t_sim: float, engine: str = "auto") -> tuple[float, int, dict]:
    """:func:`rsip.scenario.run_scenario` with a given ``x0``: ``(simulation wall [s], snaps, meta)``."""
    from rsip.planning import detect_snaps
    from rsip.simulate import simulate

    ref = scn.build_reference()
    ctrl = scn.build_controller(model, ref)
    sim = dict(scn.simulation, t_final=t_sim)
    t0 = time.perf_counter()
    traj = simulate(model, x0=x0, controller=ctrl, engine=engine, **sim)
    return time.perf_counter() - t0, len(detect_snaps(traj)), dict(traj.meta, q_final=traj.q[-1].tolist())


def _chain_step_rows(n: int, p, scn, t_sim: float, repeat: int, label: str, group: str) -> list[BenchRow]:
    """The chain on the Fig. 5 step: its exact PFL with the scenario's gains, from the stable
    ``theta_0 < 0`` equilibrium at ``theta_rd = 0`` (the scenario's initial state)."""
    from rsip.control import lqr_gains
    from rsip.mujoco.chain import Chain

    ctrl = scn.controller_options()
    if "kp" in ctrl:
        kp, kd = ctrl["kp"], ctrl["kd"]
    else:
        kp, kd = lqr_gains(ctrl.get("Q"), ctrl.get("R", 1.0))
    ref = scn.build_reference()
    ch = Chain(p, n)
    th0 = float(ref(0.0)[0])
    eqs = [e for e in ch.static_equilibria(th0) if e.stable and e.reduced[1] < 0.0]
    if not eqs:
        raise RuntimeError("no stable theta_0 < 0 chain equilibrium at theta_rd(0)")
    qpos0 = eqs[0].qpos
    walls, peak, how, tr = _measure(lambda: ch.simulate(t_final=t_sim, reference=ref, kp=kp, kd=kd,
                                                        qpos0=qpos0), repeat)
    return _sim_rows(label, walls, peak, how, t_sim, group,
                     note=f"exact PFL kp = {kp:.3g}, kd = {kd:.3g}; theta_r end {tr.q[-1, 0]:.4f}")


def _reproduce_rows(group: str) -> list[BenchRow]:
    with tempfile.TemporaryDirectory() as tmp:
        res = _run_child([sys.executable, "-m", "rsip.cli", "reproduce", "--quick", "--out", tmp], 1800)
    label = "quick reproduction (rsip reproduce --quick)"
    if res["rc"] != 0:
        return [_na(label, f"failed: {_err_text(res)}", group)]
    return [BenchRow(f"{label}: wall time", res["wall_s"], res["wall_s"], res["wall_s"], "s",
                     "1 run, subprocess incl. start-up", group),
            BenchRow(f"{label}: peak memory", res["maxrss_mib"], res["maxrss_mib"], res["maxrss_mib"], "MiB",
                     "peak RSS of the subprocess", group)]


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else f"{x:.4g}"


def format_table(rows: list[BenchRow]) -> str:
    """The table as text: metadata lines, then one block per group."""
    meta = getattr(rows, "meta", {}) or {}
    w = max([len(r.name) for r in rows] + [20])
    lines = []
    if meta:
        la0 = ", ".join(f"{x:.2f}" for x in meta.get("loadavg_start", []))
        la1 = ", ".join(f"{x:.2f}" for x in meta.get("loadavg_end", []))
        lines.append(f"# rsip bench {'--quick ' if meta.get('quick') else ''}{meta.get('started', '')}"
                     f"  git {meta.get('git', '?')}")
        lines.append(f"# {meta.get('cpu', '?')}, {meta.get('cpu_count', '?')} cores; Python {meta.get('python')}, "
                     f"numpy {meta.get('numpy')}, scipy {meta.get('scipy')}, mujoco {meta.get('mujoco', '?')}")
        lines.append(f"# load average (1, 5, 15 min): start {la0}; end {la1}"
                     + (f"; total {meta['wall_s']:.0f} s" if "wall_s" in meta else ""))
    lines.append(f"{'benchmark':<{w}}  {'median':>10}  {'min':>10}  {'max':>10}  {'unit':<4}  note")
    lines.append("-" * (w + 52))
    group = None
    for r in rows:
        if r.group != group:
            group = r.group
            if group:
                lines.append(f"[{group}]")
        lines.append(f"{r.name:<{w}}  {_fmt(r.value):>10}  {_fmt(r.lo):>10}  {_fmt(r.hi):>10}  {r.unit:<4}  {r.note}")
    return "\n".join(lines)


def format_markdown(rows: list[BenchRow]) -> str:
    """The table as Markdown (for the README): a metadata line, then one table per group."""
    meta = getattr(rows, "meta", {}) or {}
    lines = []
    if meta:
        la0 = ", ".join(f"{x:.2f}" for x in meta.get("loadavg_start", []))
        la1 = ", ".join(f"{x:.2f}" for x in meta.get("loadavg_end", []))
        lines.append(f"Measured {meta.get('started', '')} (git {meta.get('git', '?')}) on {meta.get('cpu', '?')}, "
                     f"{meta.get('cpu_count', '?')} cores, shared: load average {la0} at the start, {la1} at "
                     f"the end; Python {meta.get('python')}, numpy {meta.get('numpy')}, mujoco "
                     f"{meta.get('mujoco', '?')}. Median (min - max) of the runs in the note.")
    group = None
    for r in rows:
        if r.group != group:
            group = r.group
            lines += ["", f"**{group}**", "", "| benchmark | median | min - max | unit | note |",
                      "| --- | ---: | ---: | --- | --- |"]
        rng = "" if not math.isfinite(r.lo) else (_fmt(r.lo) if r.lo == r.hi else f"{_fmt(r.lo)} - {_fmt(r.hi)}")
        note = r.note.replace("|", "/")
        lines.append(f"| {r.name} | {_fmt(r.value) or 'n/a'} | {rng} | {r.unit} | {note} |")
    return "\n".join(lines) + "\n"


def write_results(rows: list[BenchRow], out: Path) -> None:
    """``bench.json`` (``{"meta": ..., "rows": [...]}``), ``bench.csv`` and ``bench.md`` in ``out``
    (atomically)."""
    out = Path(out)
    meta = getattr(rows, "meta", {}) or {}

    def clean(x):
        return None if isinstance(x, float) and not math.isfinite(x) else x

    data = {"meta": meta, "rows": [{k: clean(v) for k, v in asdict(r).items()} for r in rows]}
    atomic_write_text(out / "bench.json", json.dumps(data, indent=2))
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["group", "name", "value", "min", "max", "unit", "note"])
    for r in rows:
        wr.writerow([r.group, r.name, _fmt(r.value), _fmt(r.lo), _fmt(r.hi), r.unit, r.note])
    atomic_write_text(out / "bench.csv", buf.getvalue())
    atomic_write_text(out / "bench.md", format_markdown(rows))
