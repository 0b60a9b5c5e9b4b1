"""The ``rsip`` command line: thin wrappers that parse arguments, call one library function and
write files. ``main(argv) -> int``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

__all__ = ["main", "build_parser"]


def _out_dir(path: str) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create output folder {out}: {exc}") from None
    import os

    if not os.access(out, os.W_OK):
        raise ValueError(f"output folder {out} is not writable")
    return out


def _cmd_simulate(args) -> int:
    import numpy as np

    from rsip.figures import save_figure
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params
    from rsip.simulate import simulate

    out = _out_dir(args.out)
    p = Params()
    model = CurvatureModel(p)
    x0 = np.zeros(2 * model.nq)
    x0[0] = args.theta_r0
    t_start = time.perf_counter()
    traj = simulate(model, t_final=args.t_final, x0=x0, dt_out=args.dt, progress=not args.json)
    traj.save(out / "open_loop_cp.npz")
    save_figure(traj.plot(), out / "open_loop_cp")
    summary = {
        "t_final": float(traj.t[-1]),
        "q_final": traj.q[-1].tolist(),
        "tip_final": traj.tip[-1].tolist(),
        "energy_balance_error_J": float(np.max(np.abs(traj.energy - traj.energy[0]
                                                      - (traj.work_in - traj.dissipated)))),
        "wall_s": time.perf_counter() - t_start,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {out / 'open_loop_cp.npz'} and {out / 'open_loop_cp.png'}")
    return 0


def _cmd_reproduce(args) -> int:
    from rsip.reproduce import reproduce

    from rsip.errors import RsipError

    only = [s.strip() for s in args.only.split(",")] if args.only else None
    try:
        reproduce(out=_out_dir(args.out), quick=args.quick, json_summary=args.json, only=only)
    except RsipError as exc:
        print(f"rsip reproduce: {exc}", file=sys.stderr)
        return 1
    return 0


def _cmd_bench(args) -> int:
    from rsip.bench import format_table, run_benchmarks, write_results

    out = _out_dir(args.out)
    rows = run_benchmarks(quick=args.quick, progress=not args.json)
    write_results(rows, out)
    if args.json:
        import dataclasses

        print(json.dumps([dataclasses.asdict(r) for r in rows]))
    else:
        print(format_table(rows))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rsip", description="R-Soft Inverted Pendulum toolkit")
    sub = ap.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("simulate", help="open-loop CP run from a tilted rest state")
    sp.add_argument("--t-final", type=float, default=10.0, help="end time [s] (default 10)")
    sp.add_argument("--theta-r0", type=float, default=0.3, help="initial base angle [rad]")
    sp.add_argument("--dt", type=float, default=0.01, help="output interval [s]")
    sp.add_argument("--out", default="out", help="output folder (default out/)")
    sp.add_argument("--json", action="store_true", help="print key numbers as JSON")
    sp.set_defaults(func=_cmd_simulate)

    rp = sub.add_parser("reproduce", help="run the paper's experiments and write out/")
    rp.add_argument("--out", default="out", help="output folder (default out/)")
    rp.add_argument("--quick", action="store_true", help="coarser grids, shorter runs (CI)")
    rp.add_argument("--json", action="store_true", help="print key numbers as JSON")
    rp.add_argument("--only", default="", help="comma-separated stages (fig2,fig3,fig4,fig5,pick_place,"
                    "convergence,videos); default all")
    rp.set_defaults(func=_cmd_reproduce)
    sw = sub.add_parser("sweep", help="run a parameter sweep (TOML) on local processes or a Dask cluster",
                        add_help=False)
    sw.set_defaults(func=None)
    bp = sub.add_parser("bench", help="print the benchmark table; write bench.json/bench.csv")
    bp.add_argument("--out", default="out", help="output folder (default out/)")
    bp.add_argument("--quick", action="store_true", help="tiny batch and a 2 s run (for tests)")
    bp.add_argument("--json", action="store_true", help="print the rows as JSON")
    bp.set_defaults(func=_cmd_bench)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "sweep":
        # the sweep command owns its arguments, exit codes and interrupt handling
        from rsip.sweep import sweep_main

        return int(sweep_main(argv[1:]))
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"rsip {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
