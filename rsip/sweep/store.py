"""Result storage: one record per run (``runs/<run_id>.json``), the tidy table (``results.csv``)
and :class:`SweepResult`.

* ``runs/<run_id>.json``: one file per finished run, written by the driver as each run comes back
  (temporary file, flush, fsync, ``os.replace``): a file is either complete or absent, and names
  starting with ``.`` (temporaries) are never read. A file that does not parse, whose ``run_id``
  differs from its name, or that is not a complete row (an ``ok`` row needs a value for every
  recorder) is reported by name and ignored, and that run done again (resumption).
* ``results.csv``: the tidy table, one row per run, in sweep order: ``run_id``, ``index``, one
  column per axis, one per recorder, ``status`` (``ok`` / ``error``), ``error`` (the text of every
  recorder that raised, ``name: Type: message``; its column is empty), ``wall_s``. Floats are
  written with ``repr`` (round trip).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rsip.io import atomic_write_csv, atomic_write_json
from rsip.sweep.spec import SweepSpec, _is_int, _is_num

__all__ = ["SweepResult", "read_table"]


# =============================================================================================
# Result storage
# =============================================================================================
def _write_row(runs_dir: Path, row: Mapping[str, Any]) -> Path:
    """Write ``runs/<run_id>.json`` atomically (temporary file, fsync, rename)."""
    return atomic_write_json(runs_dir / f"{row['run_id']}.json", row, default=None, fsync=True)


def _row_problem(row, stem: str, record: Sequence[str] | None) -> str | None:
    """What is wrong with a row read from ``runs/<stem>.json`` (None: a valid row). With
    ``record`` (the sweep's recorders), an ``ok`` row must hold a number or string for each."""
    if not isinstance(row, dict):
        return f"not a JSON object ({type(row).__name__})"
    if row.get("run_id") != stem:
        return f"run_id {row.get('run_id')!r} differs from the file name"
    if row.get("status") not in ("ok", "error"):
        return f"status {row.get('status')!r} is neither 'ok' nor 'error'"
    rec = row.get("record")
    if not isinstance(rec, dict):
        return f"record is {type(rec).__name__}, not an object"
    if not _is_int(row.get("index")) or not isinstance(row.get("values"), dict):
        return "index or values missing"
    if not isinstance(row.get("error"), str) or not _is_num(row.get("wall_s")):
        return "error or wall_s missing"
    if record is not None:
        missing = [r for r in record if r not in rec]
        extra = sorted(set(rec) - set(record))
        if missing or extra:
            return f"record lacks {missing}" if missing else f"record has recorders not in the sweep: {extra}"
    if row["status"] == "ok":
        if not rec:
            return "status 'ok' with an empty record"
        bad = [k for k, v in rec.items() if not (_is_num(v) or isinstance(v, str))]
        if bad:
            return f"status 'ok' but no value for {bad}"
        if row["error"]:
            return "status 'ok' with an error text"
    return None


def _read_rows(runs_dir: Path, record: Sequence[str] | None = None) -> tuple[dict[str, dict], list[str]]:
    """Every valid row in ``runs_dir`` by run_id, and ``"NAME: why"`` for each file that is not
    one (unreadable, truncated, or a row that fails :func:`_row_problem` against ``record``)."""
    rows: dict[str, dict] = {}
    bad: list[str] = []
    if not runs_dir.is_dir():
        return rows, bad
    for p in sorted(runs_dir.glob("*.json")):
        if p.name.startswith("."):
            continue
        try:
            row = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            bad.append(f"{p.name}: unreadable ({type(exc).__name__})")
            continue
        why = _row_problem(row, p.stem, record)
        if why is not None:
            bad.append(f"{p.name}: {why}")
            continue
        rows[p.stem] = row
    return rows, bad


def _write_csv(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    """``results.csv`` (cells: :func:`rsip.io.format_cell`; CRLF line ends, the csv module's)."""
    atomic_write_csv(path, columns, ([row.get(c) for c in columns] for row in rows), lineterminator="\r\n",
                     fsync=True)


def _flat(row: Mapping[str, Any]) -> dict:
    out = {"run_id": row["run_id"], "index": row["index"]}
    out.update(row["values"])
    out.update(row["record"])
    out.update(status=row["status"], error=row["error"], wall_s=row["wall_s"])
    return out


def _parse_cell(s: str):
    if s == "":
        return None
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        pass
    if s.startswith("["):
        with contextlib.suppress(ValueError):
            return json.loads(s)
    return s


def read_table(path: str | os.PathLike) -> list[dict]:
    """Read a ``results.csv`` back as a list of row dicts (numbers parsed, empty cells None)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: (v if k in ("run_id", "status", "error") else _parse_cell(v)) for k, v in r.items()}
                for r in csv.DictReader(fh)]


@dataclass
class SweepResult:
    """The outcome of :func:`run_sweep`.

    Attributes:
      spec; out: the output folder; rows: one dict per run in sweep order (the CSV's columns;
      recorded values that failed are None); columns; csv_path; plots: the per-axis PNGs;
      n_total: runs in the sweep; n_done_now: runs executed by this call; n_skipped: runs found
      already done; n_error: rows with status 'error'; n_missing: runs without a row (interrupted);
      wall_s: wall time of this call.
    """

    spec: SweepSpec
    out: Path
    rows: list[dict]
    columns: tuple[str, ...]
    csv_path: Path
    plots: list[Path]
    n_total: int
    n_done_now: int
    n_skipped: int
    n_error: int
    n_missing: int
    wall_s: float

    @property
    def complete(self) -> bool:
        return self.n_missing == 0

    def column(self, name: str) -> np.ndarray:
        """One column as an array (floats where possible; None -> nan)."""
        vals = [r.get(name) for r in self.rows]
        try:
            return np.array([math.nan if v is None else v for v in vals], dtype=float)
        except (TypeError, ValueError):
            return np.array(vals, dtype=object)

    def to_pandas(self):  # pragma: no cover - optional dependency
        import pandas as pd

        return pd.DataFrame(self.rows, columns=list(self.columns))


