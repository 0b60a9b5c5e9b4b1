"""``rsip sweep``: its arguments, ``--list`` and the exit statuses (also ``python -m rsip.sweep``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rsip.errors import RsipError
from rsip.io import sigterm_as_interrupt
from rsip.registry import ALIASES, describe_models
from rsip.sweep.run import DEFAULT_CONNECT_TIMEOUT, MAX_CONNECT_TIMEOUT, MAX_RETRIES, MAX_WORKERS, run_sweep
from rsip.sweep.spec import _FLOAT, OPTIONS, PARAM_FIELDS, RECORDERS, load_spec

__all__ = ["build_sweep_parser", "describe", "sweep_command", "sweep_main", "sweep_status"]


# =============================================================================================
# Command line
# =============================================================================================
def build_sweep_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """The arguments of ``rsip sweep`` (added to ``parser``, e.g. a subparser, or a new one)."""
    ap = parser if parser is not None else argparse.ArgumentParser(
        prog="rsip sweep", description="run a parameter sweep described by a TOML file")
    ap.add_argument("spec", metavar="SPEC", nargs="?", help="the sweep file (TOML)")
    ap.add_argument("--list", action="store_true", help="list the recorders, options and Params fields")
    ap.add_argument("--out", default=None, help="output folder (default out/sweep_<name>); re-running into it "
                    "resumes")
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="Dask scheduler address (tcp://host:port): run on that cluster")
    ap.add_argument("--connect-timeout", type=float, default=DEFAULT_CONNECT_TIMEOUT, metavar="SECONDS",
                    help=f"how long to wait for the --scheduler (default {DEFAULT_CONNECT_TIMEOUT:g} s, at most "
                    f"{MAX_CONNECT_TIMEOUT:g}); if it does not answer, nothing is written")
    ap.add_argument("--executor", choices=("processes", "dask"), default="processes",
                    help="local processes (default) or Dask (a LocalCluster unless --scheduler)")
    ap.add_argument("--workers", type=int, default=None,
                    help=f"worker processes, at most {MAX_WORKERS} (default: all cores)")
    ap.add_argument("--retries", type=int, default=2,
                    help=f"retries of a run whose worker died (default 2, at most {MAX_RETRIES})")
    ap.add_argument("--retry-errors", action="store_true", help="run again the runs that recorded an error")
    ap.add_argument("--check", action="store_true", help="validate the file and print the number of runs")
    ap.add_argument("--no-plots", action="store_true", help="skip the per-axis plots")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return ap


def sweep_command(args: argparse.Namespace) -> int:
    """Run ``rsip sweep`` from parsed arguments (ValueError propagates: bad input)."""
    if args.list:
        print(describe())
        return 0
    if args.spec is None:
        raise ValueError("give a sweep file (SPEC), or --list")
    spec = load_spec(args.spec)
    if args.check:
        print(f"{spec.source}: valid; {len(spec.runs)} runs over " + ", ".join(
            f"{a.name} ({len(a)})" for a in spec.axes) + f"; recording {', '.join(spec.record)}")
        return 0
    res = run_sweep(spec, out=args.out, executor=args.executor, scheduler=args.scheduler, workers=args.workers,
                    progress=not args.quiet, retries=args.retries, retry_errors=args.retry_errors,
                    plots=not args.no_plots, connect_timeout=args.connect_timeout)
    print(f"wrote {res.csv_path} ({len(res.rows)} rows, {res.n_error} with errors"
          + (f", {res.n_missing} missing" if res.n_missing else "") + ")"
          + (f" and {len(res.plots)} plots in {res.out / 'plots'}" if res.plots else ""))
    return 0 if res.complete else 1


def describe() -> str:
    """The recorders, options and Params fields a sweep file can use (``rsip sweep --list``)."""
    lines = ["recorders (record = [...]; kinds: the base models they work on):"]
    for r in RECORDERS.values():
        unit = f" [{r.unit}]" if r.unit else ""
        lines.append(f"  {r.name}{unit} ({'/'.join(r.kinds)}): {' '.join(r.doc.split())}")
    lines.append("options ([base.options] or axes):")
    for o in OPTIONS.values():
        lines.append(f"  {o.name} = {o.default!r} ({o.type}): {o.doc}")
    lines.append("Params fields ([base.params] or axes; numbers unless said): " + ", ".join(
        name if typ == _FLOAT else f"{name} ({typ})" for name, typ in PARAM_FIELDS.items()))
    lines.append("models (base.model or a 'model' axis; rsip.registry; aliases: "
                 + ", ".join(f"{a} = {n}" for a, n in ALIASES.items()) + "):")
    lines.extend(f"  {line}" for line in describe_models().splitlines())
    return "\n".join(lines)


def sweep_status(args: argparse.Namespace) -> int:
    """:func:`sweep_command` with the statuses of a sweep that stopped short: 1 (the cluster went
    away: :class:`RsipError`), 130 (interrupted); the rows so far are kept either way. Bad input
    (``ValueError``) propagates."""
    try:
        return sweep_command(args)
    except RsipError as exc:
        print(f"rsip sweep: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rsip sweep: interrupted; the rows written so far are kept (re-run to resume)", file=sys.stderr)
        return 130


def sweep_main(argv: Sequence[str] | None = None) -> int:
    """``rsip sweep SPEC [--scheduler tcp://...] [--out DIR] [--workers N] ...``; returns the exit
    status (0 done, 1 runs missing, 2 bad input, 130 interrupted: SIGINT, or SIGTERM, which stops
    the workers and writes the table of the rows so far as Ctrl-C does)."""
    args = build_sweep_parser().parse_args(argv)
    with sigterm_as_interrupt():
        try:
            return sweep_status(args)
        except ValueError as exc:
            print(f"rsip sweep: error: {exc}", file=sys.stderr)
            return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(sweep_main())
