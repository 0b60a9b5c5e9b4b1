"""Print the benchmark table and write bench.json / bench.csv / bench.md (``rsip bench`` with more knobs).

    python -m benchmarks.bench [--out out] [--quick] [--repeat 3] [--t-sim 60] [--no-peers] [--json]

(from the checkout's top folder). The peers' rows come from ``python -m benchmarks.peers.bench_peers``,
which :func:`rsip.bench.run_benchmarks` runs as a child process; the peers run in their own
interpreter (``bash benchmarks/peers/setup_peers.sh`` makes ``.peers-venv`` in the checkout;
``$RSIP_PEERS_VENV`` / ``$RSIP_PEERS_PYTHON`` point elsewhere); without it their rows say so.
"""

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from rsip.bench import format_table, run_benchmarks, write_results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out", help="output folder (default out/)")
    ap.add_argument("--quick", action="store_true", help="tiny batches and 2 s runs (for tests)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per simulation figure (default 3)")
    ap.add_argument("--t-sim", type=float, default=60.0, help="simulated seconds of the runs (default 60)")
    ap.add_argument("--no-peers", action="store_true", help="leave the peers out (reported as not run)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args(argv)
    if a.repeat < 1 or a.t_sim <= 0:
        ap.error("--repeat must be >= 1 and --t-sim > 0")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = run_benchmarks(quick=a.quick, repeat=a.repeat, t_sim=a.t_sim, peers=not a.no_peers,
                          progress=not a.json)
    write_results(rows, out)
    if a.json:
        print(json.dumps({"meta": rows.meta, "rows": [dataclasses.asdict(r) for r in rows]}))
    else:
        print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
