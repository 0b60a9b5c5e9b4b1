"""Running a sweep: one run in a worker (:func:`execute_run`), the executors (local processes,
Dask) and :func:`run_sweep`, which resumes from the rows already written.

Executors: ``"processes"`` (default) is a :class:`concurrent.futures.ProcessPoolExecutor` with
``workers`` processes (default: all cores); a crashed worker process breaks the pool, which is
restarted and the runs in flight submitted again (at most ``retries`` times each).
``"dask"`` submits every run to a ``dask.distributed`` cluster: the scheduler at ``scheduler``
(``tcp://host:port``; the workers need rsip installed) or, without one, a ``LocalCluster`` of
``workers`` single-threaded processes. Tasks have ``retries=retries``; the scheduler reschedules
the tasks of a lost worker; a task that kills its workers repeatedly (``KilledWorker``) becomes an
error row. Rows are identical (up to order and ``wall_s``) whichever executor runs them.

Nothing outlives the sweep: the pool's workers, its forkserver and the resource tracker end when
the sweep's process ends, even by SIGKILL (:mod:`rsip.sweep.lifeline`). The executor is set up
(the scheduler reached, within ``connect_timeout`` seconds) before the output folder is made, so a
scheduler that cannot be reached leaves nothing behind.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import math
import multiprocessing
import os
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rsip.errors import RsipError
from rsip.io import atomic_write_json
from rsip.progress import ProgressArg, check_progress, reporter
from rsip.sweep import recorders as _recorders
from rsip.sweep.lifeline import terminate_pool, worker_init
from rsip.sweep.plots import _plot_axes
from rsip.sweep.recorders import RunContext
from rsip.sweep.spec import RECORDERS, Run, SweepSpec, load_spec, parse_spec
from rsip.sweep.store import SweepResult, _flat, _read_rows, _write_csv, _write_row

__all__ = ["DEFAULT_CONNECT_TIMEOUT", "MAX_CONNECT_TIMEOUT", "MAX_RETRIES", "MAX_WORKERS", "execute_run",
           "run_sweep"]

_log = logging.getLogger(__name__)

DEFAULT_CONNECT_TIMEOUT = 30.0
"""Seconds :func:`run_sweep` waits for a Dask scheduler by default (``--connect-timeout``)."""
MAX_CONNECT_TIMEOUT = 3600.0
"""Longest accepted wait for a Dask scheduler [s]."""
MAX_WORKERS = 256
"""Most worker processes of one sweep (each holds rsip, about 200 MB; more than the cores only costs
memory)."""
MAX_RETRIES = 100
"""Most retries of one run (Dask task retries, or process-pool restarts after a worker died)."""


# =============================================================================================
# Executing one run (in a worker)
# =============================================================================================
def _scalar(name: str, v):
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, str):
        return v
    raise TypeError(f"recorder {name!r} returned {type(v).__name__}, not a number or string")


def execute_run(task: Mapping[str, Any]) -> dict:
    """Run the recorders of one run (``task``: ``run_id``, ``index``, ``values``, ``scenario``) and
    return its row. Exceptions of recorders are caught into the row; nothing here writes files."""
    t0 = time.perf_counter()
    scenario = task["scenario"]
    record: dict[str, Any] = {}
    # the recorders that failed, grouped by the exception (one failed plan fails several)
    errors: dict[int, tuple[list[str], BaseException]] = {}
    funcs = task.get("funcs") or {}
    names = task["record"] if "record" in task else scenario["record"]
    try:
        ctx = RunContext(scenario)
    except Exception as exc:  # noqa: BLE001 - any failure is the run's error
        ctx = None
        errors[id(exc)] = (["scenario"], exc)
    for name in names:
        record[name] = None
        if ctx is None:
            continue
        try:
            func = funcs.get(name) or RECORDERS[name].func
            record[name] = _scalar(name, func(ctx))
        except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
            errors.setdefault(id(exc), ([], exc))[0].append(name)
    text = "; ".join(f"{', '.join(who)}: {type(exc).__name__}: {_one_line(str(exc))}"
                     for who, exc in errors.values())
    return {
        "run_id": task["run_id"],
        "index": task["index"],
        "values": task["values"],
        "record": record,
        "status": "error" if errors else "ok",
        "error": text,
        "wall_s": time.perf_counter() - t0,
    }


def _one_line(s: str) -> str:
    return " ".join(s.split())[:2000]


def _task(run: Run, record: Sequence[str]) -> dict:
    # recorders registered outside rsip.sweep.recorders travel as references (pickled by module and
    # name: the worker imports their module, which must be importable there)
    funcs = {r: RECORDERS[r].func for r in record if RECORDERS[r].func.__module__ != _recorders.__name__}
    return {"run_id": run.run_id, "index": run.index, "values": run.values, "scenario": run.scenario,
            "record": list(record), "funcs": funcs}


# =============================================================================================
# Progress
# =============================================================================================
# =============================================================================================
# Executors
# =============================================================================================
def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _mp_context():
    """forkserver where there is one (a clean single-threaded parent for the workers, which are
    forked from it with rsip already imported), else spawn. The forkserver imports
    :mod:`rsip.sweep.lifeline` first, which ends it when the sweep's process ends."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["rsip.sweep.lifeline", "rsip.sweep"])
        return ctx
    return multiprocessing.get_context("spawn")


def _lost_row(task: Mapping[str, Any], why: str) -> dict:
    return {"run_id": task["run_id"], "index": task["index"], "values": task["values"],
            "record": {r: None for r in task["record"]}, "status": "error", "error": _one_line(why),
            "wall_s": math.nan}


def _run_processes(tasks: list[dict], workers: int, retries: int, sink: Callable[[dict], None]) -> None:
    """ProcessPoolExecutor. A worker that dies (segfault, OOM kill) breaks the pool: the runs in
    flight then are each run alone in a one-process pool (so a crash is that run's own), up to
    ``retries + 1`` times, before the others go on in a new pool."""
    pending = {t["run_id"]: t for t in tasks}
    while pending:
        nproc = min(workers, len(pending))
        broken = _pool_pass(pending, nproc, sink)
        # the pool hands out work in submission order: the runs in flight when it broke are among
        # the first nproc + 1 of those left
        for rid in [rid for rid in pending if rid in broken][: nproc + 1]:
            task = pending.pop(rid)
            for _ in range(retries + 1):
                if not _pool_pass({rid: task}, 1, sink):
                    break
            else:
                sink(_lost_row(task, f"its worker process died each of {retries + 1} times it ran alone"))


def _pool_pass(pending: dict[str, dict], nproc: int, sink: Callable[[dict], None]) -> set[str]:
    """Run ``pending`` in one pool; finished runs are sunk and removed; returns the ids whose
    futures failed with a broken pool (still in ``pending``)."""
    ctx = _mp_context()
    # the lifeline: this process holds the only write end; the workers exit when it closes, i.e.
    # when this process dies, even by SIGKILL (rsip.sweep.lifeline)
    life_r, life_w = ctx.Pipe(duplex=False)
    try:
        pool = cf.ProcessPoolExecutor(max_workers=nproc, mp_context=ctx, initializer=worker_init,
                                      initargs=(life_r,))
        return _pool_run(pool, pending, sink)
    finally:
        life_w.close()
        life_r.close()


def _pool_run(pool: cf.ProcessPoolExecutor, pending: dict[str, dict], sink: Callable[[dict], None]) -> set[str]:
    broken: set[str] = set()
    try:
        futs = {pool.submit(execute_run, t): rid for rid, t in pending.items()}
        for fut in cf.as_completed(futs):
            rid = futs[fut]
            try:
                row = fut.result()
            except cf.process.BrokenProcessPool:
                broken.add(rid)
                continue
            except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                row = _lost_row(pending[rid], f"{type(exc).__name__}: {exc}")
            pending.pop(rid, None)
            sink(row)
    except BaseException:
        terminate_pool(pool)
        raise
    pool.shutdown(wait=not broken, cancel_futures=True)
    return broken


def _probe_scheduler(scheduler: str, connect_timeout: float) -> None:
    """Refuse a plain-TCP scheduler address where nothing accepts a connection within
    ``connect_timeout`` seconds, before ``distributed`` starts its event-loop thread (whose own start
    has a fixed 10 s limit that a busy machine can exceed, turning "nobody listens" into an
    ``AssertionError``). Other schemes (tls://, inproc://, ...) are left to ``distributed``."""
    import socket
    from urllib.parse import urlsplit

    text = scheduler if "://" in scheduler else f"tcp://{scheduler}"
    parts = urlsplit(text)
    if parts.scheme != "tcp":
        return
    try:
        host, port = parts.hostname, parts.port
    except ValueError:  # a port that is not a number: distributed names the problem
        return
    if not host or port is None:
        return
    try:
        with socket.create_connection((host, port), timeout=connect_timeout):
            pass
    except OSError as exc:
        raise ValueError(f"cannot connect to the Dask scheduler at {scheduler} within {connect_timeout:g} s "
                         f"(connect_timeout): {type(exc).__name__}: {_one_line(str(exc))}") from None


def _dask_client(stack: contextlib.ExitStack, *, scheduler: str | None, workers: int,
                 connect_timeout: float):
    """A ``distributed.Client`` entered on ``stack``: connected to ``scheduler`` within
    ``connect_timeout`` seconds, or to a new ``LocalCluster`` of ``workers`` processes. Raises
    ``ValueError`` (naming the address) when it cannot connect; called before the sweep writes
    anything, so that a cluster it cannot reach leaves no output behind."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - optional dependency
        raise ValueError(f"executor 'dask' needs dask[distributed] installed ({exc})") from None
    if scheduler is None:
        cluster = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                   dashboard_address=":0", silence_logs=logging.ERROR))
        return stack.enter_context(Client(cluster))
    _probe_scheduler(scheduler, connect_timeout)
    try:
        client = Client(scheduler, timeout=connect_timeout)
    except OSError as exc:  # nothing answered in time
        raise ValueError(f"cannot connect to the Dask scheduler at {scheduler} within {connect_timeout:g} s "
                         f"(connect_timeout): {type(exc).__name__}: {_one_line(str(exc))}") from None
    except (ValueError, TypeError) as exc:  # an address (or TLS set-up) that distributed cannot use
        raise ValueError(f"cannot connect to the Dask scheduler at {scheduler}: not a usable scheduler address "
                         f"(tcp://host:port): {type(exc).__name__}: {_one_line(str(exc))}") from None
    return stack.enter_context(client)


def _run_dask(client, tasks: list[dict], *, retries: int, sink: Callable[[dict], None]) -> None:
    """Submit every run to ``client``'s cluster and sink the rows as they come back."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futs = {}
    for t in tasks:
        f = client.submit(execute_run, t, key=f"rsip-run-{t['run_id']}-{token}", pure=False, retries=retries)
        futs[f] = t
    try:
        for fut in as_completed(list(futs)):
            t = futs.pop(fut)
            try:
                row = fut.result()
            except (cf.CancelledError, OSError) as exc:
                # the cluster went away (not the run's fault): no row, a re-run resumes
                raise RsipError(f"the Dask cluster lost run {t['run_id']} ({type(exc).__name__}: {exc}); "
                                "the rows so far are kept, re-run to resume") from exc
            except Exception as exc:  # noqa: BLE001 - KilledWorker (it killed its workers): the run's error
                row = _lost_row(t, f"{type(exc).__name__}: {exc}")
            fut.release()
            sink(row)
    finally:
        if futs:
            client.cancel(list(futs))


# =============================================================================================
# run_sweep
# =============================================================================================
def run_sweep(
    spec: SweepSpec | str | os.PathLike | Mapping[str, Any],
    *,
    out: str | os.PathLike | None = None,
    executor: str = "processes",
    scheduler: str | None = None,
    workers: int | None = None,
    progress: ProgressArg = True,
    retries: int = 2,
    retry_errors: bool = False,
    plots: bool = True,
    connect_timeout: float = DEFAULT_CONNECT_TIMEOUT,
) -> SweepResult:
    """Run a sweep; resume from the rows already in ``out``.

    Args:
      spec: a :class:`SweepSpec`, a path to a sweep file, or the parsed mapping.
      out: output folder (default ``out/sweep_<name>``); created if needed, once the executor is
        up: a scheduler that cannot be reached leaves no folder (nor any file in an existing one).
      executor: ``"processes"`` (ProcessPoolExecutor, default) or ``"dask"``; a ``scheduler``
        address implies ``"dask"``.
      scheduler: Dask scheduler address (``tcp://host:port``); None with ``"dask"``: a LocalCluster.
      workers: worker processes, 1 to :data:`MAX_WORKERS` (default: all cores; ignored with a
        scheduler address).
      progress: True (default): a bar of the runs done, with the rate, the time left and the
        errors so far, on stderr when it is a terminal; False / None: none; a callable
        ``progress(done, total, what)`` (:mod:`rsip.progress`) gets the rows done (those of a
        previous call included) after each run, and the sweep's messages.
      retries: Dask task retries / process-pool restarts per run, 0 to :data:`MAX_RETRIES`.
      retry_errors: run again the runs whose rows have status 'error'.
      plots: write the per-axis summary plots.
      connect_timeout: seconds to wait for the scheduler at ``scheduler`` (default 30, at most
        :data:`MAX_CONNECT_TIMEOUT`); then ``ValueError``.
    """
    t0 = time.perf_counter()
    check_progress(progress)
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec) if isinstance(spec, (str, os.PathLike)) else parse_spec(spec)
    if executor not in ("processes", "dask"):
        raise ValueError(f"executor must be 'processes' or 'dask', got {executor!r}")
    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler:
            raise ValueError(f"scheduler must be an address string, got {scheduler!r}")
        executor = "dask"
    if workers is None:
        workers = min(_default_workers(), MAX_WORKERS)
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_WORKERS:
        raise ValueError(f"workers must be an integer in [1, {MAX_WORKERS}], got {workers!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or not 0 <= retries <= MAX_RETRIES:
        raise ValueError(f"retries must be an integer in [0, {MAX_RETRIES}], got {retries!r}")
    if (isinstance(connect_timeout, bool) or not isinstance(connect_timeout, (int, float))
            or not 0.0 < connect_timeout <= MAX_CONNECT_TIMEOUT):
        raise ValueError(f"connect_timeout must be a number of seconds in (0, {MAX_CONNECT_TIMEOUT:g}], "
                         f"got {connect_timeout!r}")
    out = Path(out) if out is not None else Path("out") / f"sweep_{spec.name}"
    runs_dir = out / "runs"
    # checks that write nothing come first; the folder is made once the executor is up
    for p in (out, runs_dir):
        if p.exists() and not p.is_dir():
            raise ValueError(f"cannot use output folder {out}: {p} is not a folder")
    if runs_dir.is_dir() and not os.access(runs_dir, os.W_OK):
        raise ValueError(f"output folder {runs_dir} is not writable")

    existing, bad = _read_rows(runs_dir, spec.record)
    by_id = {r.run_id: r for r in spec.runs}
    have = {rid: row for rid, row in existing.items() if rid in by_id}
    if retry_errors:
        have = {rid: row for rid, row in have.items() if row["status"] == "ok"}
    stale = len(existing) - len({rid for rid in existing if rid in by_id})
    notes = [f"sweep: {stale} row file(s) in {runs_dir} are not runs of this sweep (ignored)"] if stale else []
    if bad:  # a warning even when quiet: a bad row is never counted as done
        more = f"; ... ({len(bad) - 10} more)" if len(bad) > 10 else ""
        _log.warning("sweep: %d row file(s) in %s are not valid rows, those runs are done again: %s%s", len(bad),
                     runs_dir, "; ".join(bad[:10]), more)
    todo = [_task(r, spec.record) for r in spec.runs if r.run_id not in have]
    with contextlib.ExitStack() as stack:
        client = None
        if todo and executor == "dask":
            client = _dask_client(stack, scheduler=scheduler, workers=workers, connect_timeout=connect_timeout)
        try:
            runs_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"cannot create output folder {out}: {exc}") from None
        if not os.access(runs_dir, os.W_OK):
            raise ValueError(f"output folder {runs_dir} is not writable")
        atomic_write_json(out / "sweep.json", spec.to_dict(), indent=1, default=None)
        return _run_todo(spec, todo, out=out, client=client, executor=executor, scheduler=scheduler,
                         workers=workers, retries=retries, progress=progress, plots=plots, t0=t0, notes=notes)


def _run_todo(spec: SweepSpec, todo: list[dict], *, out: Path, client, executor: str, scheduler: str | None,
              workers: int, retries: int, progress: ProgressArg, plots: bool, t0: float, notes: Sequence[str] = ()) -> SweepResult:
    """The second half of :func:`run_sweep`: run ``todo`` (the output folder exists), write the
    table and the plots; ``notes``: messages for ``progress`` first."""
    runs_dir = out / "runs"
    n_total, n_skipped = len(spec.runs), len(spec.runs) - len(todo)
    done_now = errors = 0
    with reporter(progress, n_total, desc="sweep", unit="run", counts=True) as rep:
        for msg in notes:
            rep.note(msg)
        rep.note(f"sweep: {n_total} runs, {n_skipped} already done, {len(todo)} to run "
                 f"({executor if scheduler is None else f'dask at {scheduler}'})")
        if n_skipped:
            rep.update(n_skipped)

        def sink(row: dict) -> None:
            nonlocal done_now, errors
            _write_row(runs_dir, row)
            done_now += 1
            errors += row.get("status") == "error"
            rep.advance(1, f"{errors} errors")

        try:
            if todo:
                if executor == "processes":
                    _run_processes(todo, workers, retries, sink)
                else:
                    _run_dask(client, todo, retries=retries, sink=sink)
        finally:
            rows_all, _ = _read_rows(runs_dir, spec.record)
            rows = [_flat(rows_all[r.run_id]) for r in spec.runs if r.run_id in rows_all]
            csv_path = out / "results.csv"
            _write_csv(csv_path, spec.columns, rows)
        plot_paths = _plot_axes(spec, rows, out / "plots") if plots and rows else []
        n_err = sum(r["status"] == "error" for r in rows)
        res = SweepResult(spec=spec, out=out, rows=rows, columns=spec.columns, csv_path=csv_path, plots=plot_paths,
                          n_total=n_total, n_done_now=done_now, n_skipped=n_skipped, n_error=n_err,
                          n_missing=n_total - len(rows), wall_s=time.perf_counter() - t0)
        rep.note(f"sweep: {len(rows)}/{n_total} rows ({n_err} errors) in {csv_path}; "
                 f"{done_now} run now in {res.wall_s:.1f} s")
    return res


