"""Parameter sweeps: a sweep described as data (TOML), run on local processes or a Dask cluster,
with resumable, tidy results.

The parts, each in a module of its own:

* :mod:`rsip.sweep.spec`: the sweep file (its format is documented there), the options
  (:data:`OPTIONS`), the recorder registry (:data:`RECORDERS`, :func:`register_recorder`), the
  validation (:func:`load_spec`, :func:`parse_spec`) and the expansion into runs keyed by
  :func:`run_key`.
* :mod:`rsip.sweep.recorders`: :class:`RunContext` (what a recorder sees of a run) and the
  built-in recorders.
* :mod:`rsip.sweep.run`: :func:`execute_run` (one run, in a worker), the executors (local
  processes, Dask) and :func:`run_sweep`.
* :mod:`rsip.sweep.lifeline`: the ties that end the pool's workers, its forkserver and the
  resource tracker with the sweep's process (even when it is killed by SIGKILL).
* :mod:`rsip.sweep.store`: the per-run records, ``results.csv``, resumption, :class:`SweepResult`.
* :mod:`rsip.sweep.plots`: the per-axis summary plots.
* :mod:`rsip.sweep.cli`: ``rsip sweep`` (:func:`sweep_main`, :func:`sweep_command`,
  :func:`sweep_status`).

Results in ``out``: ``runs/<run_id>.json`` (one record per finished run, written atomically),
``results.csv`` (the tidy table, merged from ``runs/`` at the end of every :func:`run_sweep`),
``plots/<axis>.png`` and ``sweep.json`` (the validated sweep: base scenario, axis values,
recorders). ``rsip sweep --list`` prints every recorder, option (with its default) and Params field.
"""

from __future__ import annotations

# the recorders module registers the built-in recorders: import it before anything reads RECORDERS
from rsip.sweep import recorders as recorders
from rsip.sweep.cli import build_sweep_parser, describe, sweep_command, sweep_main, sweep_status
from rsip.sweep.recorders import RunContext
from rsip.sweep.run import execute_run, run_sweep
from rsip.sweep.spec import (
    MODEL_KINDS,
    OPTIONS,
    RECORDERS,
    Axis,
    Recorder,
    Run,
    SweepSpec,
    load_spec,
    parse_spec,
    register_recorder,
    run_key,
)
from rsip.sweep.store import SweepResult, read_table
from rsip.sweep.store import _read_rows as _read_rows  # tests read the runs folder directly

__all__ = [
    "MODEL_KINDS",
    "OPTIONS",
    "RECORDERS",
    "Axis",
    "Recorder",
    "Run",
    "RunContext",
    "SweepResult",
    "SweepSpec",
    "build_sweep_parser",
    "describe",
    "execute_run",
    "load_spec",
    "parse_spec",
    "read_table",
    "register_recorder",
    "run_key",
    "run_sweep",
    "sweep_command",
    "sweep_main",
    "sweep_status",
]
