"""Speed-up of a sweep with 2 workers against 1 (rsip.sweep).

The sweep: ``theta_rd*(dm)`` of the CP model (critical_angle: a fresh branch trace per payload,
~0.5 s a run on one core) on ``--runs`` payloads (default 40). Each configuration runs into a
fresh output folder (nothing resumed); the wall time includes starting the workers (and the
LocalCluster for ``--executor dask``) and writing the table and plots, as a user sees it.

    python -m benchmarks.sweep_speedup [--runs 40] [--executor processes|dask|both] [--workers 1 2]

Prints one line per configuration and the speed-up ``T(1) / T(n)``. The machine's load average is
printed too: on a machine shared with other jobs the speed-up is smaller than the core count.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from rsip.sweep import parse_spec, run_sweep


def spec(runs: int):
    return parse_spec({
        "name": f"speedup_{runs}",
        "record": ["theta_star"],
        "base": {"model": "cp"},
        "axes": [{"name": "dm", "start": 0.0, "stop": 0.02 * (runs - 1), "num": runs}],
    }, source="speedup")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40, help="runs in the sweep (default 40)")
    ap.add_argument("--executor", choices=("processes", "dask", "both"), default="processes")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    args = ap.parse_args(argv)
    if args.runs < 40:
        print(f"note: {args.runs} runs (the README's number uses >= 40)", file=sys.stderr)
    s = spec(args.runs)
    executors = ("processes", "dask") if args.executor == "both" else (args.executor,)
    print(f"sweep: {len(s.runs)} runs of theta_star on CP; {os.cpu_count()} CPUs; "
          f"load average {os.getloadavg()[0]:.2f}")
    ok = True
    for ex in executors:
        times = {}
        for w in args.workers:
            with tempfile.TemporaryDirectory(prefix="rsip_speedup_") as tmp:
                t0 = time.perf_counter()
                res = run_sweep(s, out=Path(tmp), executor=ex, workers=w, progress=False)
                times[w] = time.perf_counter() - t0
                run_s = sum(r["wall_s"] for r in res.rows) / len(res.rows)
                ok &= res.complete and res.n_error == 0
            print(f"{ex:9s} workers = {w}: {times[w]:7.2f} s wall ({len(s.runs) / times[w]:.2f} runs/s, "
                  f"{run_s:.3f} s per run inside the worker)")
        base = times[args.workers[0]]
        for w in args.workers[1:]:
            print(f"{ex:9s} speed-up {w} workers / {args.workers[0]}: {base / times[w]:.2f}x")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
