"""Benchmarks: one table of per-call costs, simulation real-time factors and peers, in one run.

``rsip bench`` (and ``python -m benchmarks.bench`` in a checkout) measure, in one run:

* microseconds per call of ``M``, ``C``, ``G`` and the forward dynamics of CP (quadrature and
  closed-form routes) and SP, one state and batched;
* wall time, real-time factor and peak memory of the Fig. 5 step run (60 s, the packaged scenario
  ``fig5_step``: collocated PFL, ``theta_rd = pi/2 step(t - 15)``) for CP, SP and the MuJoCo chain
  (``N = 20, 50`` links, its exact PFL with the scenario's gains), and of a 60 s open-loop run from
  ``theta_r = 0.3`` at rest;
* the zero-dynamics sweep (:func:`rsip.analysis.zero_dynamics_sweep`, 721 angles) and the quick
  reproduction (``rsip reproduce --quick`` in a subprocess);
* the kernel warm-up (``python -m rsip.sim.warmup`` in a subprocess, as ``make setup`` runs it)
  on an empty kernel cache and again on the cache it made: wall and CPU time;
* a Monte Carlo transfer (:func:`rsip.transfer.monte_carlo`: the robust controller of CP on 200
  chains of 21 links drawn from tolerances of ``J_r``, ``m``, ``k``, ``beta``, 20 s each at a 1 kHz
  hold) on one local process per core: its wall time and its cost per sample;
* peers side by side: PyElastica on the clamped rod against the MuJoCo chain at matched accuracy,
  SoRoMoX's GVS on the same open-loop run, jsrm. Their harness is not part of the package: it is
  ``benchmarks/peers/`` of a source checkout (the folder ``benchmarks/`` beside ``rsip/``), which
  ``rsip bench`` runs as a program, ``python -m benchmarks.peers.bench_peers`` in the checkout, and
  whose rows it reads back (:func:`checkout`); the peers themselves run as subprocesses of their own
  interpreter (:func:`peers_python`). The package never imports or loads a file from outside itself.
  From an installed package (no ``benchmarks/`` beside it) the peers' group is one row saying that
  they need a source checkout.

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

__all__ = ["BenchRow", "BenchTable", "checkout", "format_markdown", "format_table", "peers_python",
           "run_benchmarks", "time_call", "write_results"]

NAN = math.nan
# The folder above the imported package: a checkout (pyproject.toml and benchmarks/ beside rsip/), or
# site-packages when rsip is installed from a wheel, which carries neither benchmarks/ nor models/.
REPO = Path(__file__).resolve().parent.parent
BENCHMARKS = REPO / "benchmarks"  # the peers' harness and the benchmark programs, in a checkout only
PEERS_PROGRAM = "benchmarks.peers.bench_peers"  # run with ``python -m`` in the checkout
PEERS_VENV_DEFAULT = REPO / ".peers-venv"  # the peers' interpreter in a checkout (setup_peers.sh)
PEERS_TIMEOUT_S = 6 * 3600.0  # the whole peers' group (the harness bounds each peer run itself)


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
        return model.forward_dynamics(q, qds[k[0]], 0.1, backend="numpy")

    def fd_batch_np():
        k[0] ^= 1
        return model.forward_dynamics(qb, qdbs[k[0]], taub, backend="numpy")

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
# child processes (the quick reproduction; the peers' harness runs its peers with these too)
# --------------------------------------------------------------------------------------------
def _run_child(cmd: list[str], timeout: float, *, cwd: Path | None = None, env: dict | None = None) -> dict:
    """Run ``cmd`` in ``cwd`` (default: the folder above the package) with the environment ``env``
    (default: this one); ``{rc, wall_s, cpu_s, maxrss_mib, stdout, stderr, timed_out}`` (rusage
    of that child, ``cpu_s`` user + system including the processes it waited for)."""
    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL, cwd=str(cwd or REPO), env=env)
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
        return {"rc": proc.returncode, "wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime,
                "maxrss_mib": ru.ru_maxrss / 1024.0,
                "stdout": fo.read().decode(errors="replace"), "stderr": fe.read().decode(errors="replace"),
                "timed_out": timed_out.is_set()}


def _err_text(res: dict) -> str:
    if res.get("timed_out"):
        return f"timed out after {res['wall_s']:.0f} s"
    lines = [ln for ln in (res.get("stderr") or "").strip().splitlines() if ln.strip()]
    return (lines[-1] if lines else f"exit status {res.get('rc')}")[:300]


# --------------------------------------------------------------------------------------------
# the peers' group: a program of the checkout (benchmarks/peers), run as a child process
# --------------------------------------------------------------------------------------------
def checkout() -> Path | None:
    """The source checkout rsip runs from (``pyproject.toml`` and ``benchmarks/`` beside ``rsip/``),
    or None for an installed package."""
    return REPO if (REPO / "pyproject.toml").is_file() and BENCHMARKS.is_dir() else None


def _no_checkout_note() -> str:
    return (f"not available: the peers' harness (benchmarks/peers/) is not installed with the package "
            f"(rsip runs from {REPO}); run rsip bench from a source checkout")


def _peers_python() -> tuple[str | None, str]:
    """``(interpreter, "")``, or ``(None, why not)`` for the note of the peers' rows."""
    if checkout() is None:
        return None, _no_checkout_note()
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
                  f"bash benchmarks/peers/setup_peers.sh {venv}, or point RSIP_PEERS_VENV at a virtual environment "
                  f"or RSIP_PEERS_PYTHON at an interpreter")


def peers_python() -> str | None:
    """The peers' interpreter, or None if there is none.

    ``$RSIP_PEERS_PYTHON`` (an interpreter), else ``$RSIP_PEERS_VENV/bin/python`` (a virtual
    environment made by ``bash benchmarks/peers/setup_peers.sh VENV``), else the checkout's
    ``.peers-venv``. None from an installed package: the peers' harness lives in the checkout only.
    """
    return _peers_python()[0]


def _row_from_json(r: dict) -> BenchRow:
    """A row of the peers' program's JSON (NaN written as null)."""
    nums = {k: NAN if r.get(k) is None else float(r[k]) for k in ("value", "lo", "hi")}
    return BenchRow(name=str(r["name"]), unit=str(r["unit"]), note=str(r.get("note", "")),
                    group=str(r.get("group", "")), **nums)


def _stream_child(cmd: list[str], cwd: Path, log: Callable[[str], None], timeout: float) -> tuple[int, list[str]]:
    """Run ``cmd`` in ``cwd``, its stdout discarded, each stderr line passed to ``log`` as it comes;
    ``(exit status, the last 20 stderr lines)``. Killed after ``timeout`` seconds (status -9) or
    when the caller is interrupted."""
    proc = subprocess.Popen(cmd, cwd=str(cwd), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, errors="replace")
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    tail: list[str] = []
    try:
        for line in proc.stderr:
            line = line.rstrip()
            if line.strip():
                log(line.strip())
                tail = (tail + [line])[-20:]
        return proc.wait(), tail
    finally:
        timer.cancel()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()


def _peer_group_rows(*, quick: bool, repeat: int, log: Callable[[str], None], t_sim: float) -> list[BenchRow]:
    """The peers' rows from the checkout's program (:data:`PEERS_PROGRAM`, run with this
    interpreter in the checkout), or one row saying that they need a checkout.

    The program measures the chain and the models at the paper's parameters against each peer
    and writes its rows as JSON; its progress lines go to ``log``. A program that fails gives one
    'failed' row with the end of its error output."""
    root = checkout()
    if root is None:
        return [_na("peers", _no_checkout_note(), "peers")]
    with tempfile.TemporaryDirectory(prefix="rsip-bench-peers-") as tmp:
        out = Path(tmp) / "peers"
        cmd = [sys.executable, "-m", PEERS_PROGRAM, "--out", str(out), "--repeat", str(repeat),
               "--t-sim", f"{t_sim:g}"] + (["--quick"] if quick else [])
        rc, tail = _stream_child(cmd, root, log, PEERS_TIMEOUT_S)
        res = out.with_suffix(".json")
        if rc != 0 or not res.is_file():
            why = tail[-1] if tail else f"exit status {rc}"
            return [_na("peers", f"failed: python -m {PEERS_PROGRAM} in {root}: {why}"[:300], "peers")]
        return [_row_from_json(r) for r in json.loads(res.read_text())["rows"]]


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


@dataclass(frozen=True)
class _Run:
    """The settings one :func:`run_benchmarks` call shares with its groups: the paper's parameters,
    ``quick``, the simulated horizon [s] and repetitions, the progress log and the guard that turns an
    exception into a 'failed' row."""

    p: Any
    quick: bool
    t_sim: float
    repeat: int
    log: Callable[[str], None]
    guarded: Callable[[str, str, Callable[[], list]], list]

    @property
    def chain_ns(self) -> tuple[int, ...]:
        return (20,) if self.quick else (20, 50)


def run_benchmarks(*, quick: bool = False, batch: int = 10_000, t_sim: float = 60.0,
                   repeat: int = 3, progress: bool = True, peers: bool = True) -> BenchTable:
    """Measure the table (see the module docstring). ``quick``: small batches, 2 s runs, one
    repetition, the slow rows and the peer runs reported as not run (for the command's test)."""
    from rsip.params import Params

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

    run = _Run(p=Params(), quick=quick, t_sim=t_sim, repeat=repeat, log=log, guarded=guarded)
    rows, cp, sp = _per_call_group(run, batch=batch, sp_batch=sp_batch)
    table += rows
    table += _step_group(run, cp, sp)
    table += guarded("native chain loop", "native chain loop against mj_step(nstep)",
                     lambda: _native_loop_rows(run))
    table += guarded("simulate_batch", "native chain loop against mj_step(nstep)", lambda: _batch_rows(run))
    table += guarded("Monte Carlo transfer", "Monte Carlo transfer", lambda: _monte_carlo_rows(run))
    table += _open_loop_group(run, cp, sp)
    table += _analysis_group(run, cp, sp)
    table += guarded("kernel warm-up", "kernel warm-up", lambda: _warmup_rows(run))
    if peers:
        table += guarded("peers", "peers", lambda: _peer_group_rows(quick=quick, repeat=repeat, log=log,
                                                                    t_sim=t_sim))
    else:
        table.append(_na("peers", "not run (peers=False)", "peers"))
    table.meta["loadavg_end"] = list(os.getloadavg())
    table.meta["wall_s"] = time.perf_counter() - t_start
    return table


def _per_call_group(run: _Run, *, batch: int, sp_batch: int) -> tuple[list[BenchRow], Any, Any]:
    """The per-call costs of CP (both routes) and SP; ``(rows, cp, sp)``, ``sp`` None when SP does
    not import (its row says why)."""
    from rsip.models.cp import CurvatureModel

    rng = np.random.default_rng(0)
    q = np.array([0.3, 0.8, -0.6])
    qd = np.array([0.2, -0.4, 0.5])
    g_calls = "per call"
    rep_calls = 3 if run.quick else 7
    p = run.p
    rows: list[BenchRow] = []
    cp = CurvatureModel(p)
    run.log("CP per-call costs")
    rows += _us_rows("CP quadrature", cp, q, qd, batch=batch, rng=rng, group=g_calls, repeat=rep_calls)
    rows += _us_rows("CP closed form", CurvatureModel(p, route="closed_form"), q, qd, batch=batch, rng=rng,
                     group=g_calls, repeat=rep_calls)
    try:
        from rsip.models.sp import StrainModel
    except ImportError as exc:  # reported, not hidden
        rows.append(_na("SP", f"not available: {exc}", g_calls))
        sp = None
    else:
        sp = StrainModel(p)
        run.log("SP per-call costs")
        rows += _us_rows("SP", sp, q.copy(), qd, batch=sp_batch, rng=rng, group=g_calls, repeat=rep_calls)
    return rows, cp, sp


def _model_step_rows(run: _Run, scn, model, name: str, label: str, x0_step, group: str) -> list[BenchRow]:
    """The Fig. 5 step rows of one analytic model (``repeat`` compiled runs; outside ``quick``, one
    scipy run and the ratio)."""
    outs = []

    def once():
        outs.append(_step_run(scn, model, x0_step(), run.t_sim))

    _step_run(scn, model, x0_step(), min(run.t_sim, 1.0))  # compile / load the kernels first
    _, peak, how, _ = _measure(once, run.repeat)
    walls = [o[0] for o in outs]  # the simulation alone (not the initial equilibrium)
    meta = outs[-1][2]
    rows = _sim_rows(label, walls, peak, how, run.t_sim, group,
                     note=f"scenario fig5_step (x0: its CP equilibrium), {meta.get('engine')} Radau rtol "
                          f"{meta.get('rtol'):g}, {meta.get('steps', '?')} steps; {outs[-1][1]} snap(s)")
    if meta.get("engine") == "compiled" and not run.quick:
        run.log(f"{label} on the scipy engine (1 run)")
        w_s, n_s, meta_s = _step_run(scn, model, x0_step(), run.t_sim, backend="reference")
        dq = float(np.max(np.abs(np.subtract(meta_s["q_final"], meta["q_final"]))))
        rows.append(BenchRow(f"{label}, scipy engine: wall time", w_s, w_s, w_s, "s",
                             f"1 run; scipy Radau around the numpy terms; {n_s} snap(s); final state "
                             f"differs from the compiled run by {dq:.1e} rad", group))
        r = w_s / statistics.median(walls)
        rows.append(BenchRow(f"ratio {name} scipy / compiled (Fig. 5 step)", r, w_s / max(walls),
                             w_s / min(walls), "x", "speed-up of the compiled path", group))
    return rows


def _step_group(run: _Run, cp, sp) -> list[BenchRow]:
    """The Fig. 5 step run of CP, SP, the chain (its exact PFL, then CP's collocated PFL and robust
    controller on N = 21) and CP(n) at higher orders."""
    t_sim, repeat, p, log, guarded = run.t_sim, run.repeat, run.p, run.log, run.guarded
    g_step = f"Fig. 5 step run ({t_sim:g} s, collocated PFL)"
    rows: list[BenchRow] = []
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
            rows.append(_na(label, pfl_err or "not available: SP model", g_step))
            continue
        log(f"{label} ({repeat} runs)")
        rows += guarded(label, g_step, lambda model=model, name=name, label=label: _model_step_rows(
            run, scn, model, name, label, x0_step, g_step))
    for n in run.chain_ns:
        label = f"Fig. 5 step {t_sim:g} s, chain N={n}"
        if pfl_err is not None:
            rows.append(_na(label, pfl_err, g_step))
            continue
        log(f"{label} ({repeat} runs)")
        rows += guarded(label, g_step, lambda n=n, label=label: _chain_step_rows(n, p, scn, t_sim, repeat,
                                                                                    label, g_step))
    t_cp = min(t_sim, 10.0)
    for label, rows_of in ((f"Fig. 5 step {t_cp:g} s, chain N=21, CP CollocatedPFL", _chain_cp_rows),
                           (f"Fig. 5 step {t_cp:g} s, chain N=21, CP robust_controller", _chain_robust_rows)):
        if pfl_err is not None:
            rows.append(_na(label, pfl_err, g_step))
            continue
        log(f"{label} ({repeat} runs compiled, 1 Python)")
        rows += guarded(label, g_step, lambda label=label, rows_of=rows_of: rows_of(21, p, scn, t_cp, repeat, label,
                                                                                   g_step))
    rows += _higher_order_step_rows(scn if pfl_err is None else None, p, t_sim=t_sim, quick=run.quick, log=log,
                                    guarded=guarded, group=g_step)
    return rows


def _open_loop_group(run: _Run, cp, sp) -> list[BenchRow]:
    """The open-loop run from ``theta_r = 0.3`` at rest: CP, SP and the chain."""
    from rsip.sim import simulate

    t_sim, repeat, log, guarded = run.t_sim, run.repeat, run.log, run.guarded
    g_open = f"open loop ({t_sim:g} s from theta_r = 0.3 at rest)"
    rows: list[BenchRow] = []
    x0 = np.zeros(6)
    x0[0] = 0.3
    for name, model in (("CP", cp), ("SP", sp)):
        label = f"open loop {t_sim:g} s, {name}"
        if model is None:
            rows.append(_na(label, "not available: SP model", g_open))
            continue
        log(f"{label} ({repeat} runs)")

        def open_rows(model=model, label=label):
            simulate(model, t_final=min(t_sim, 0.5), x0=x0)  # compile / load the kernels first
            walls, peak, how, tr = _measure(lambda: simulate(model, t_final=t_sim, x0=x0), repeat)
            return _sim_rows(label, walls, peak, how, t_sim, g_open,
                             note=f"{tr.meta.get('engine')} Radau, rtol {tr.meta.get('rtol'):g}")

        rows += guarded(label, g_open, open_rows)
    for n in run.chain_ns:
        label = f"open loop {t_sim:g} s, chain N={n}"
        log(f"{label} ({repeat} runs)")

        def chain_open(n=n, label=label):
            from rsip.mujoco.chain import Chain

            ch = Chain(run.p, n)
            walls, peak, how, _ = _measure(lambda: ch.simulate(t_final=t_sim, q0=[0.3, 0.0, 0.0]), repeat)
            return _sim_rows(label, walls, peak, how, t_sim, g_open, note="MuJoCo implicitfast, 1 ms")

        rows += guarded(label, g_open, chain_open)
    return rows


def _analysis_group(run: _Run, cp, sp) -> list[BenchRow]:
    """The zero-dynamics sweeps, the analysis at higher orders and the quick reproduction."""
    quick, repeat, log, guarded = run.quick, run.repeat, run.log, run.guarded
    g_ana = "analysis and reproduction"
    rows: list[BenchRow] = []
    try:
        from rsip.analysis import zero_dynamics_sweep
    except ImportError as exc:
        rows.append(_na("zero-dynamics sweep", f"not available: {exc}", g_ana))
    else:
        for name, model in (("CP", cp), ("SP", sp)):
            label = f"zero-dynamics sweep (721 angles), {name}"
            if model is None:
                rows.append(_na(label, "not available: SP model", g_ana))
                continue
            if quick and name == "SP":
                rows.append(_na(label, "not run in --quick (about a minute)", g_ana))
                continue
            log(label)

            def zd_rows(model=model, label=label):
                walls, peak, how, out = _measure(lambda: zero_dynamics_sweep(model, n_angles=721), repeat)
                return [_row(f"{label}: wall time", walls, "s", f"{len(walls)} runs; folds {len(out.meta['folds'])}",
                             g_ana),
                        BenchRow(f"{label}: peak memory", peak, peak, peak, "MiB", how, g_ana)]

            rows += guarded(label, g_ana, zd_rows)
    rows += guarded("analysis at higher orders", g_ana, lambda: _order_rows(quick=quick, repeat=repeat, log=log))
    if quick:
        rows.append(_na("quick reproduction (rsip reproduce --quick)", "not run in --quick", g_ana))
    else:
        log("quick reproduction (subprocess)")
        rows += guarded("quick reproduction", g_ana, lambda: _reproduce_rows(g_ana))
    return rows


HIGHER_ORDERS = (3, 4, 6)  # CP(n) of the Fig. 5 step rows beyond the paper's n = 2


def _higher_order_step_rows(scn, p, *, t_sim: float, quick: bool, log, guarded, group: str) -> list[BenchRow]:
    """The Fig. 5 step on CP(n), n in :data:`HIGHER_ORDERS` (``--quick``: n = 3 only), in the
    monomial and the Legendre curvature basis, one run each
    (the kernels loaded by a 1 s run first), from CP(n)'s own rest on the ``theta_0 < 0`` branch;
    the real-time factor in the note. A model that cannot be simulated gets a 'failed' row."""
    from dataclasses import replace

    from rsip.models.cp import CurvatureModel

    rows: list[BenchRow] = []
    for n, basis in [(n, b) for n in (HIGHER_ORDERS[:1] if quick else HIGHER_ORDERS) for b in ("monomial", "legendre")]:
        label = f"Fig. 5 step {t_sim:g} s, CP({n})" + ("" if basis == "monomial" else " Legendre basis")
        if scn is None:
            rows.append(_na(label, "not available: the PFL or the scenarios", group))
            continue
        log(f"{label} (1 run)")

        def run(n=n, label=label, basis=basis):
            model = CurvatureModel(replace(p, n=n), basis=basis)
            x0 = scn.initial_state(model, scn.build_reference())
            _step_run(scn, model, x0, min(t_sim, 1.0))
            wall, snaps, meta = _step_run(scn, model, x0, t_sim)
            rows = [BenchRow(f"{label}: wall time", wall, wall, wall, "s",
                             f"1 run, {t_sim / wall:.0f}x real time; {meta.get('engine')} Radau rtol "
                             f"{meta.get('rtol'):g}, {meta.get('steps', '?')} steps, {meta.get('rejected', '?')} "
                             f"rejected; {snaps} snap(s)", group)]
            if meta.get("steps"):  # the step control: rejected (Newton or error test) per accepted step
                r = meta.get("rejected", 0) / meta["steps"]
                rows.append(BenchRow(f"{label}: rejected / accepted steps", r, r, r, "-",
                                     f"{meta.get('rejected', 0)} / {meta['steps']}", group))
            return rows

        rows += guarded(label, group, run)
    return rows


def _order_rows(*, quick: bool, repeat: int, log) -> list[BenchRow]:
    """Analysis at higher orders: ``critical_angle`` of CP(n) for n = 2 and 8
    (a fresh model per run, so nothing is cached), their ratio (target: at most 5), and the
    721-angle zero-dynamics sweep of CP(8) (target: under 10 s; not run in --quick)."""
    from dataclasses import replace

    from rsip.analysis import critical_angle, zero_dynamics_sweep
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params

    group = "analysis at higher orders"
    rows: list[BenchRow] = []
    runs = 1 if quick else max(1, repeat)
    med = {}
    for n in (2, 8):
        label = f"critical_angle, CP(n = {n})"
        log(label)
        walls, val = [], float("nan")
        for _ in range(runs):
            model = CurvatureModel(replace(Params(), n=n))
            t0 = time.perf_counter()
            val = critical_angle(model, dm=0.0)
            walls.append(time.perf_counter() - t0)
        med[n] = float(np.median(walls))
        rows.append(_row(f"{label}: wall time", walls, "s", f"{len(walls)} runs; theta_rd* = {val:.10f} rad", group))
    rows.append(BenchRow("ratio critical_angle CP(8) / CP(2)", med[8] / med[2], med[8] / med[2], med[8] / med[2],
                         "x", "target <= 5", group))
    label = "zero-dynamics sweep (721 angles), CP(n = 8)"
    if quick:
        rows.append(_na(label, "not run in --quick", group))
        return rows
    log(label)
    model8 = CurvatureModel(replace(Params(), n=8))
    walls, _, _, out = _measure(lambda: zero_dynamics_sweep(model8, n_angles=721), repeat)
    rows.append(_row(f"{label}: wall time", walls, "s",
                     f"{len(walls)} runs; folds {len(out.meta['folds'])}; target < 10 s", group))
    return rows


def _step_run(scn, model, x0, t_sim: float, backend: str = "auto") -> tuple[float, int, dict]:
    """:func:`rsip.scenario.run_scenario` with a given ``x0``: ``(simulation wall [s], snaps, meta)``."""
    from rsip.planning import detect_snaps
    from rsip.sim import simulate

    ref = scn.build_reference()
    ctrl = scn.build_controller(model, ref)
    sim = dict(scn.simulation, t_final=t_sim)
    t0 = time.perf_counter()
    traj = simulate(model, x0=x0, controller=ctrl, backend=backend, **sim)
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


def _chain_cp_rows(n: int, p, scn, t_sim: float, repeat: int, label: str, group: str) -> list[BenchRow]:
    """The paper's controller designed on CP (the scenario's CollocatedPFL of a CurvatureModel)
    driving the chain, its step moved to ``t = 1 s`` so that the run takes it, from the chain's
    stable ``theta_0 < 0`` equilibrium at ``theta_rd = 0``: the compiled controller path
    (:mod:`rsip.fast.chain_loop`) against the Python law (``backend="reference"``, one run)."""
    return _chain_controller_rows(n, p, scn, t_sim, repeat, label, group, robust=False)


def _chain_robust_rows(n: int, p, scn, t_sim: float, repeat: int, label: str, group: str) -> list[BenchRow]:
    """:func:`rsip.control.robust_controller` designed on CP (the scenario's gains, 1 kHz) driving
    the chain as in :func:`_chain_cp_rows`: its compiled law (:mod:`rsip.fast.chain_loop`, the
    sampled robust PFL) against its Python law (``backend="reference"``, one run)."""
    return _chain_controller_rows(n, p, scn, t_sim, repeat, label, group, robust=True)


def _chain_controller_rows(n: int, p, scn, t_sim: float, repeat: int, label: str, group: str, *,
                           robust: bool) -> list[BenchRow]:
    """The rows of :func:`_chain_cp_rows` (``robust=False``) and :func:`_chain_robust_rows`."""
    from rsip.control.robust import robust_controller
    from rsip.models.cp import CurvatureModel
    from rsip.mujoco.chain import Chain
    from rsip.references import step_reference

    r = dict(scn.reference)
    ref = step_reference(float(r.get("amplitude", math.pi / 2)), 1.0)
    ch = Chain(p, n)
    eqs = [e for e in ch.static_equilibria(0.0) if e.stable and e.reduced[1] < 0.0]
    if not eqs:
        raise RuntimeError("no stable theta_0 < 0 chain equilibrium at theta_rd = 0")
    qpos0 = eqs[0].qpos
    cp = CurvatureModel(p)

    def build():
        pfl = scn.build_controller(cp, ref)  # the scenario's gains (its LQR weights)
        if not robust:
            return pfl
        return robust_controller(cp, reference=ref, kp=pfl.kp, kd=pfl.kd,
                                 control_period=float(ch.model.opt.timestep))

    def run(backend: str):
        return ch.simulate(t_final=t_sim, controller=build(), qpos0=qpos0, backend=backend)

    ch.simulate(t_final=0.01, controller=build(), qpos0=qpos0)  # load the kernels first
    walls, peak, how, tr = _measure(lambda: run("compiled"), repeat)
    law = "robust_pfl" if robust else "CollocatedPFL"
    rows = _sim_rows(f"{label}, compiled", walls, peak, how, t_sim, group,
                     note=f"rsip.fast.chain_loop {law} per 1 ms sample; theta_r end {tr.q[-1, 0]:.4f}")
    w_py, _, _, tr_py = _measure(lambda: run("reference"), 1)
    dq = float(np.max(np.abs(tr_py.qpos - tr.qpos)))
    rtf_py = t_sim / w_py[0]
    rows.append(BenchRow(f"{label}, Python law: real-time factor", rtf_py, rtf_py, rtf_py, "x",
                         f"1 run; simulated s per wall s; joint angles differ from the compiled run by "
                         f"{dq:.1e} rad", group))
    r = w_py[0] / statistics.median(walls)
    what = "robust controller" if robust else "CP controller"
    rows.append(BenchRow(f"ratio chain N={n} {what} Python / compiled", r, w_py[0] / max(walls),
                         w_py[0] / min(walls), "x", f"speed-up of the compiled {law} path", group))
    return rows


def _native_loop_rows(run: _Run) -> list[BenchRow]:
    """The chain's native closed loop (:func:`rsip.fast.chain_loop.run_steps`) against MuJoCo
    alone: ``mujoco.mj_step(model, data, nstep)`` for the same number of 1 ms steps on the same
    model, from the same state, without input. Chains of 21, 41 and 81 links (quick: 21), the Fig. 5
    step at ``t = 1 s``; CP's ``CollocatedPFL``, CP's ``robust_controller`` (1 kHz) and the chain's
    ``ExactPFL`` (``mj_factorM`` / ``mj_solveM`` per step). Best of ``repeat`` each; the ratio is the
    loop's wall time (``meta["wall_s"]``: stepping, law, hold, checks, records) over
    ``mj_step``'s, both from one process, interleaved. The whole call (set-up and the energies of
    the output samples included) is the second number of each note."""
    import mujoco

    from rsip.control import CollocatedPFL, robust_controller
    from rsip.models.cp import CurvatureModel
    from rsip.mujoco import Chain, ExactPFL
    from rsip.references import step_reference

    group = "native chain loop against mj_step(nstep)"
    t_sim = 2.0 if run.quick else 20.0
    ns = (21,) if run.quick else (21, 41, 81)
    repeat = max(run.repeat, 3)
    ref = step_reference(math.pi / 2, 1.0)
    p = run.p.replace(J_r=0.01)
    cp = CurvatureModel(p)
    kp, kd = 10.0, math.sqrt(21.0)
    rows: list[BenchRow] = []
    for n in ns:
        ch = Chain(p, n)
        qpos0 = next(e for e in ch.static_equilibria(0.0) if e.stable and e.reduced[1] < 0.0).qpos
        n_steps = round(t_sim / ch.model.opt.timestep)
        d = mujoco.MjData(ch.model)

        def bare(ch=ch, d=d, qpos0=qpos0, n_steps=n_steps):
            mujoco.mj_resetData(ch.model, d)
            d.qpos[:] = qpos0
            t0 = time.perf_counter()
            mujoco.mj_step(ch.model, d, nstep=n_steps)
            return time.perf_counter() - t0

        laws = {"CollocatedPFL": lambda: CollocatedPFL(cp, reference=ref, kp=kp, kd=kd),
                "robust_controller": lambda: robust_controller(cp, reference=ref, kp=kp, kd=kd, control_period=1e-3),
                "ExactPFL": lambda ch=ch: ExactPFL(ch, reference=ref, kp=kp, kd=kd)}
        for name, make in laws.items():
            run.log(f"native loop, chain N={n}, {name}")
            ch.simulate(t_final=0.01, controller=make(), qpos0=qpos0)  # load the kernels first
            base, loop, call = [], [], []
            for _ in range(repeat):
                base.append(bare())
                t0 = time.perf_counter()
                tr = ch.simulate(t_final=t_sim, controller=make(), qpos0=qpos0)
                call.append(time.perf_counter() - t0)
                loop.append(tr.meta["wall_s"])
            if tr.meta["loop"] != "native":
                rows.append(_na(f"chain N={n} {name}", f"the {tr.meta['loop']} loop ran, not the native one", group))
                continue
            b, lo, c = min(base), min(loop), min(call)
            rows.append(BenchRow(f"chain N={n} {name}: native loop / mj_step(nstep)", lo / b, lo / b, lo / b, "x",
                                 f"best of {repeat}: loop {lo * 1e3:.1f} ms, mj_step {b * 1e3:.1f} ms for "
                                 f"{n_steps} steps ({t_sim:g} s); whole call {c * 1e3:.1f} ms ({c / b:.2f}x); "
                                 f"{t_sim / lo:.0f}x real time", group))
    return rows


def _batch_rows(run: _Run) -> list[BenchRow]:
    """:func:`rsip.mujoco.simulate_batch` against the same runs one after another: 8 chains of 21
    links (quick: 2 of 6) whose ``J_r``, ``k`` and ``beta`` differ, each driven by CP's
    ``robust_controller`` (1 kHz) on the Fig. 5 step at ``t = 1 s``; one batch on a thread per
    usable core. One run each way (the single runs first, on the loaded kernels)."""
    from rsip.control import robust_controller
    from rsip.models.cp import CurvatureModel
    from rsip.mujoco import Chain, simulate_batch
    from rsip.references import step_reference

    group = "native chain loop against mj_step(nstep)"
    n_runs, n, t_sim = (2, 6, run.t_sim) if run.quick else (8, 21, 20.0)
    ref = step_reference(math.pi / 2, 1.0)
    cp = CurvatureModel(run.p.replace(J_r=0.01))
    params = [run.p.replace(J_r=0.005 + 0.002 * i, k=run.p.k * (0.95 + 0.0125 * i), beta=run.p.beta * (1.1 - 0.025 * i))
              for i in range(n_runs)]

    def ctrls():
        return [robust_controller(cp, reference=ref, kp=10.0, kd=math.sqrt(21.0), control_period=1e-3)
                for _ in range(n_runs)]

    Chain(params[0], n).simulate(t_final=0.01, controller=ctrls()[0])  # load the kernels first
    run.log(f"{n_runs} chains N={n} one after another, then as one batch")
    chains = [Chain(p, n) for p in params]
    t0 = time.perf_counter()
    single = [c.simulate(t_final=t_sim, controller=k) for c, k in zip(chains, ctrls(), strict=True)]
    w_single = time.perf_counter() - t0
    chains = [Chain(p, n) for p in params]
    from rsip.fast import worker_count

    workers = min(n_runs, worker_count())
    t0 = time.perf_counter()
    batch = simulate_batch(chains, t_final=t_sim, controllers=ctrls(), workers=workers)
    w_batch = time.perf_counter() - t0
    same = all(np.array_equal(a.qpos, b.qpos) for a, b in zip(single, batch, strict=True))
    label = f"simulate_batch {n_runs} chains N={n}, robust_controller, {t_sim:g} s"
    return [BenchRow(f"{label}: wall time per run", w_batch / n_runs, w_batch / n_runs, w_batch / n_runs, "s",
                     f"1 batch on {workers} threads; the same runs one after another: {w_single / n_runs:.3f} s "
                     f"per run ({w_single / w_batch:.2f}x the batch's wall time); results identical: {same}", group)]


def _monte_carlo_rows(run: _Run) -> list[BenchRow]:
    """A Monte Carlo transfer (:func:`rsip.transfer.monte_carlo`): the robust controller of CP on
    200 chains of 21 links drawn from ``scripts/sweep_transfer_mc.toml``'s tolerances (J_r, m, k,
    beta), the Fig. 5 step, 20 s each at a 1 kHz hold, on local processes (one per core); quick:
    2 samples of a 6-link chain for ``t_sim``. One run: its wall time and the cost per sample."""
    import math as _math

    from rsip.transfer.monte_carlo import monte_carlo

    samples, n, t_final = (2, 6, run.t_sim) if run.quick else (200, 21, 20.0)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    workers = 1 if run.quick else max(1, min(cores, samples))  # quick: no pool to start
    group = "Monte Carlo transfer"
    label = f"Monte Carlo transfer {samples} samples, chain N={n}, CP robust_controller, {t_final:g} s at 1 kHz"
    procs = f"{workers} process{'es' if workers > 1 else ''}"
    run.log(f"{label} ({procs})")
    unc = {"J_r": ("uniform", 0.005, 0.02), "m": "+-10%", "k": "~10%", "beta": ("lognormal", _math.log(0.1), 0.3)}
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    st = monte_carlo(design="CP", plant=f"chain:{n}", uncertainty=unc, samples=samples, seed=2024,
                     controller="robust", scenario="fig5_step", t_final=t_final, control_period=1e-3,
                     workers=workers)
    wall = time.perf_counter() - t0
    runs = [r["wall_s"] for r in st.rows]
    note = (f"1 run, {procs} (start-up and design included), load {load0:.1f}; tracked "
            f"{st.success_rate:.0%}, {st.n_failed} diverged")
    return [BenchRow(f"{label}: wall time", wall, wall, wall, "s", note, group),
            BenchRow(f"{label}: wall time per sample", wall / samples, wall / samples, wall / samples, "s",
                     f"the study's wall time / {samples}", group),
            _row(f"{label}: one sample's run", runs, "s", "median (min, max) of the samples' own run times "
                 "(one process each)", group)]


def _warmup_rows(run: _Run) -> list[BenchRow]:
    """The kernel warm-up as ``make setup`` runs it (``python -m rsip.sim.warmup``, two processes),
    in a child process on an empty kernel cache (every kernel compiled), then again on the cache it
    made (loads only): wall time and CPU time (user + system, its worker processes included)."""
    group = "kernel warm-up"
    label = "kernel warm-up (python -m rsip.sim.warmup)"
    if run.quick:
        return [_na(label, "not run in --quick (a minute or more on two cores)", group)]
    rows: list[BenchRow] = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for state in ("empty cache", "warm cache"):
            run.log(f"{label}, {state} (subprocess)")
            load = os.getloadavg()[0]
            res = _run_child([sys.executable, "-m", "rsip.sim.warmup", "--quiet"], 3600, env=env)
            if res["rc"] != 0:
                rows.append(_na(f"{label}, {state}", f"failed: {_err_text(res)}", group))
                break
            wall, cpu = res["wall_s"], res["cpu_s"]
            rows += [BenchRow(f"{label}, {state}: wall time", wall, wall, wall, "s",
                              f"1 run, subprocess incl. start-up, load {load:.1f}", group),
                     BenchRow(f"{label}, {state}: CPU time", cpu, cpu, cpu, "s",
                              "user + system of the warm-up and its worker processes", group)]
    return rows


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
