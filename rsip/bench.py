"""Benchmarks: one table of per-call costs and simulation real-time factors, measured in one run.

Each figure is the median of repeated timings with min and max. Nothing here is asserted in
tests: the machines are shared and noisy.
"""

from __future__ import annotations

import json
import math
import statistics
import time
import tracemalloc
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rsip.io import atomic_write_text

__all__ = ["BenchRow", "time_call", "run_benchmarks", "format_table"]


@dataclass(frozen=True)
class BenchRow:
    """One measurement: ``value`` (median) with ``lo``/``hi`` (min/max) in ``unit``."""

    name: str
    value: float
    lo: float
    hi: float
    unit: str
    note: str = ""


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


def _us_rows(prefix: str, model, q, qd, *, batch: int, rng) -> list[BenchRow]:
    rows = []
    qb = rng.uniform(-2, 2, (batch, model.nq))
    qdb = rng.normal(size=(batch, model.nq))
    taub = rng.normal(size=batch)
    calls = {
        "M": (lambda: model.mass_matrix(q), lambda: model.mass_matrix(qb)),
        "C": (lambda: model.coriolis_matrix(q, qd), lambda: model.coriolis_matrix(qb, qdb)),
        "G": (lambda: model.gravity(q), lambda: model.gravity(qb)),
        "forward dynamics": (lambda: model.forward_dynamics(q, qd, 0.1),
                             lambda: model.forward_dynamics(qb, qdb, taub)),
    }
    for name, (single, batched) in calls.items():
        med, lo, hi = time_call(single)
        rows.append(BenchRow(f"{prefix} {name}, one state", med * 1e6, lo * 1e6, hi * 1e6, "us"))
        med, lo, hi = time_call(batched, repeat=5)
        rows.append(BenchRow(f"{prefix} {name}, batch of {batch}, per state", med * 1e6 / batch,
                             lo * 1e6 / batch, hi * 1e6 / batch, "us"))
    return rows


def _sim_row(name: str, run: Callable[[], object], t_sim: float, *, repeat: int) -> list[BenchRow]:
    walls = []
    peak = 0
    for i in range(repeat):
        if i == 0:
            tracemalloc.start()
        t0 = time.perf_counter()
        run()
        walls.append(time.perf_counter() - t0)
        if i == 0:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
    walls.sort()
    med = statistics.median(walls)
    # the traced run is slower; report the untraced ones where there are any
    untraced = walls if repeat == 1 else sorted(walls[1:] if len(walls) > 1 else walls)
    med = statistics.median(untraced)
    return [
        BenchRow(f"{name}: wall time", med, min(untraced), max(untraced), "s", f"{t_sim:g} s simulated"),
        BenchRow(f"{name}: real-time factor", t_sim / med, t_sim / max(untraced), t_sim / min(untraced), "x"),
        BenchRow(f"{name}: peak Python memory", peak / 2**20, peak / 2**20, peak / 2**20, "MiB", "tracemalloc"),
    ]


def run_benchmarks(*, quick: bool = False, batch: int = 10_000, t_sim: float = 60.0,
                   repeat: int = 3, progress: bool = True) -> list[BenchRow]:
    """Measure the table. ``quick`` shortens the simulation rows (for tests of the command)."""
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params
    from rsip.simulate import simulate

    rng = np.random.default_rng(0)
    p = Params()
    q = np.array([0.3, 0.8, -0.6])
    qd = np.array([0.2, -0.4, 0.5])
    if quick:
        batch, t_sim, repeat = 500, 2.0, 1
    rows: list[BenchRow] = []

    def log(msg):
        if progress:
            print(f"  bench: {msg}", flush=True)

    cp = CurvatureModel(p)
    log("CP per-call costs")
    rows += _us_rows("CP quadrature", cp, q, qd, batch=batch, rng=rng)
    rows += _us_rows("CP closed form", CurvatureModel(p, route="closed_form"), q, qd, batch=batch, rng=rng)
    try:
        from rsip.models.sp import StrainModel
    except ImportError as exc:  # reported, not hidden
        rows.append(BenchRow("SP", math.nan, math.nan, math.nan, "-", f"not available: {exc}"))
        sp = None
    else:
        sp = StrainModel(p)
        log("SP per-call costs")
        qs = q.copy()
        rows += _us_rows("SP", sp, qs, qd, batch=batch, rng=rng)
    x0 = np.zeros(6)
    x0[0] = 0.3
    log(f"CP open-loop {t_sim:g} s run")
    rows += _sim_row(f"CP open loop {t_sim:g} s", lambda: simulate(cp, t_final=t_sim, x0=x0), t_sim,
                     repeat=repeat)
    if sp is not None:
        log(f"SP open-loop {t_sim:g} s run")
        rows += _sim_row(f"SP open loop {t_sim:g} s", lambda: simulate(sp, t_final=t_sim, x0=x0), t_sim,
                         repeat=repeat)
    return rows


def format_table(rows: list[BenchRow]) -> str:
    w = max(len(r.name) for r in rows)
    lines = [f"{'benchmark':<{w}}  {'median':>11}  {'min':>11}  {'max':>11}  unit  note",
             "-" * (w + 50)]
    for r in rows:
        lines.append(f"{r.name:<{w}}  {r.value:11.4g}  {r.lo:11.4g}  {r.hi:11.4g}  {r.unit:<4}  {r.note}")
    return "\n".join(lines)


def write_results(rows: list[BenchRow], out: Path) -> None:
    """``bench.json`` and ``bench.csv`` in ``out`` (atomically)."""
    out = Path(out)
    atomic_write_text(out / "bench.json", json.dumps([asdict(r) for r in rows], indent=2))
    csv = ["name,value,min,max,unit,note"] + [
        f'"{r.name}",{r.value:.6g},{r.lo:.6g},{r.hi:.6g},{r.unit},"{r.note}"' for r in rows
    ]
    atomic_write_text(out / "bench.csv", "\n".join(csv) + "\n")
