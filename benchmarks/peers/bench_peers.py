"""Run the peer group of ``rsip bench`` (with rsip's interpreter) and write its table.

    python -m benchmarks.peers.bench_peers [--out out/bench_peers] [--repeat 3] [--t-sim 60] [--quick]

(from the checkout's top folder). Prints the text table and writes ``<out>.md`` (Markdown, as in
``bench.md``) and ``<out>.json`` (atomically; NaN as null). ``rsip bench`` runs this program in the
checkout and reads its rows from the JSON. The rows come from :mod:`benchmarks.peers.harness`; the
peers run as subprocesses of the peers' interpreter (:func:`rsip.bench.peers_python`: the
checkout's ``.peers-venv``, or ``$RSIP_PEERS_VENV`` / ``$RSIP_PEERS_PYTHON``); the SoRoMoX wall
budget is ``$RSIP_BENCH_SOROMOX_WALL`` (default ``harness._SOROMOX_WALL``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.peers.bench_peers", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/bench_peers", help="output files without suffix (default out/bench_peers)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement (default 3)")
    ap.add_argument("--t-sim", type=float, default=60.0, help="open-loop horizon of the SoRoMoX run [s]")
    ap.add_argument("--quick", action="store_true", help="the chain's rows only, peers reported as not run")
    a = ap.parse_args(argv)
    if a.repeat < 1 or not a.t_sim > 0:
        ap.error("--repeat must be >= 1 and --t-sim > 0")

    from benchmarks.peers import harness
    from rsip import bench
    from rsip.io import atomic_write_text
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params

    p = Params()
    models = [("CP", CurvatureModel(p))]
    try:
        from rsip.models.sp import StrainModel

        models.append(("SP", StrainModel(p)))
    except ImportError as exc:  # reported, not hidden
        print(f"bench_peers: SP not available: {exc}", file=sys.stderr)
    table = bench.BenchTable(meta=bench._meta(a.quick))
    t0 = time.perf_counter()

    def log(msg):
        print(f"peers [{time.perf_counter() - t0:6.0f} s]: {msg}", file=sys.stderr, flush=True)

    try:
        table += harness.peer_rows(models, p, quick=a.quick, repeat=a.repeat, log=log, t_sim=a.t_sim)
    except Exception as exc:  # noqa: BLE001 - reported in the table, as run_benchmarks does
        table.append(bench._na("peers", f"failed: {type(exc).__name__}: {exc}"[:300], "peers"))
    table.meta["loadavg_end"] = list(os.getloadavg())
    table.meta["wall_s"] = time.perf_counter() - t0
    print(bench.format_table(table))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out.with_suffix(".md"), bench.format_markdown(table))

    def clean(x):
        return None if isinstance(x, float) and not math.isfinite(x) else x

    rows = [{k: clean(v) for k, v in asdict(r).items()} for r in table]
    atomic_write_text(out.with_suffix(".json"), json.dumps({"meta": table.meta, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
