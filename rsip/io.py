"""Atomic file writing: a reader never sees a half-written file.

The writers: :func:`atomic_path` (any writer, through a temporary path), :func:`atomic_write_bytes`,
:func:`atomic_write_text`, :func:`atomic_write_json` (with :func:`json_default` for numpy values)
and :func:`atomic_write_csv` (cells by :func:`format_cell`: floats with ``repr``, a round trip);
:func:`save_npz` / :func:`load_npz`: arrays with a JSON ``meta`` (the result objects' files).
``fsync=True`` makes the file durable (flushed to the disk) before it is put in place.

Also what a writer needs to leave nothing behind when it fails or is interrupted: the record of
the files a job put in place, to remove them (:func:`recording_writes`, :func:`remove_files`), the
removal of the temporary files a killed writer left
(:func:`remove_stale_temp_files`), and SIGTERM turned into ``KeyboardInterrupt`` so that clean-up
code runs on ``kill`` as on Ctrl-C (:func:`sigterm_as_interrupt`).
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import io
import json
import os
import re
import signal
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_csv",
    "atomic_write_json",
    "atomic_write_text",
    "current_umask",
    "format_cell",
    "interrupt_in_chain",
    "interrupts_ignored",
    "json_default",
    "load_npz",
    "recording_writes",
    "remove_files",
    "remove_stale_temp_files",
    "save_npz",
    "sigterm_as_interrupt",
]

# mkstemp's random part: 8 characters of [a-z0-9_]
_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}(?P<suffix>\.[^.]*)?$")
# the lists of the active recording_writes() blocks
_JOURNALS: contextvars.ContextVar[tuple[list[Path], ...]] = contextvars.ContextVar("rsip_io_journals",
                                                                                   default=())


def current_umask() -> int:
    """The process's file-mode creation mask (read without changing it where the OS allows)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # no read-only query elsewhere: set and restore at once
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``.

    On an exception (``KeyboardInterrupt`` included) the temporary file is removed and ``path`` is
    untouched. The file gets the mode ``open()`` would give a new file (``0o666 & ~umask``), not
    ``mkstemp``'s private 0600. The temporary name is ``.NAME.XXXXXXXXSUFFIX``
    (:func:`remove_stale_temp_files` recognises it).
    """
    path = Path(path)
    if not path.parent.exists():
        raise ValueError(f"output folder {path.parent} does not exist")
    if not os.access(path.parent, os.W_OK):
        raise ValueError(f"output folder {path.parent} is not writable")
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix, dir=path.parent
    )
    os.close(fd)
    tmp = Path(tmp)
    try:
        os.chmod(tmp, 0o666 & ~current_umask())
        yield tmp
        os.replace(tmp, path)
        for journal in _JOURNALS.get():
            journal.append(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`); ``fsync``: flushed to the disk
    before the rename (the file survives a power loss once it is there)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, *, fsync: bool = False) -> Path:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)


def json_default(o: Any):
    """``default=`` for :func:`json.dumps`: numpy arrays as lists, numpy scalars as Python numbers,
    anything else as its ``str`` (paths, for example)."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def atomic_write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = None,
                      default: Callable[[Any], Any] | None = json_default, fsync: bool = False) -> Path:
    """Write ``obj`` as JSON (and a final newline) to ``path`` atomically. Non-finite floats are
    written as ``NaN`` / ``Infinity`` (what :func:`json.loads` reads back); ``default``: how other
    objects are written (:func:`json_default`; None: they raise ``TypeError``)."""
    return atomic_write_text(path, json.dumps(obj, indent=indent, default=default, allow_nan=True) + "\n",
                             fsync=fsync)


def format_cell(v: Any) -> str:
    """One CSV cell: None is empty, floats (numpy's too) ``repr`` (a round trip), integers and
    booleans (numpy's too) as Python writes them (``True``), lists and tuples as JSON, the rest ``str``."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (list, tuple)):
        return json.dumps(v)
    return str(v)


def atomic_write_csv(path: str | os.PathLike, header: Sequence[str], rows: Iterable[Sequence[Any]], *,
                     lineterminator: str = "\n", fsync: bool = False) -> Path:
    """Write a CSV table (``header``, then one line per row, cells by :func:`format_cell`) to
    ``path`` atomically."""
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator=lineterminator)
    wr.writerow(list(header))
    for row in rows:
        wr.writerow([format_cell(x) for x in row])
    return atomic_write_text(path, buf.getvalue(), fsync=fsync)


def save_npz(path: str | os.PathLike, arrays: dict[str, Any], meta: dict[str, Any]) -> Path:
    """Write ``arrays`` and ``meta`` (JSON in the entry ``meta_json``, numpy values by
    :func:`json_default`) to the compressed ``.npz`` ``path`` atomically (:func:`atomic_path`)."""
    out = {k: np.asarray(v) for k, v in arrays.items()}
    out["meta_json"] = np.array(json.dumps(meta, default=json_default))
    with atomic_path(path, suffix=".npz") as tmp:  # the .npz suffix: numpy would append one
        np.savez_compressed(tmp, **out)
    return Path(path)


def load_npz(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``(arrays, meta)`` of a file written by :func:`save_npz` (``meta`` is ``{}`` without a
    ``meta_json`` entry). No pickles are loaded."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta_json"}
        meta = json.loads(str(z["meta_json"])) if "meta_json" in z.files else {}
    return arrays, meta


def remove_stale_temp_files(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary files of :func:`atomic_path` left in ``folder`` (top level only) by a
    writer that was killed before it could clean up (``.NAME.XXXXXXXXSUFFIX`` where ``NAME`` ends
    in ``SUFFIX``). Returns the removed paths. Do not call it while another process writes there."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        m = _TEMP_NAME.match(p.name)
        if m is None or not m["name"].endswith(m["suffix"] or "") or not p.is_file() or p.is_symlink():
            continue
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            removed.append(p)
    return removed


@contextlib.contextmanager
def recording_writes() -> Iterator[list[Path]]:
    """Within the block, every file :func:`atomic_path` puts in place (in this thread or task) is
    appended to the yielded list, so that a caller can undo a failed or interrupted job exactly
    (:func:`remove_files`). Blocks nest: each records the writes made inside it."""
    written: list[Path] = []
    token = _JOURNALS.set((*_JOURNALS.get(), written))
    try:
        yield written
    finally:
        _JOURNALS.reset(token)


def remove_files(paths) -> list[Path]:
    """Remove ``paths`` that exist (files only); returns those removed."""
    removed = []
    for p in dict.fromkeys(Path(p) for p in paths):
        with contextlib.suppress(FileNotFoundError):
            if not p.is_dir():
                p.unlink()
                removed.append(p)
    return removed


def interrupt_in_chain(exc: BaseException) -> KeyboardInterrupt | None:
    """The ``KeyboardInterrupt`` that ``exc`` was raised while handling, if any (e.g. a video
    writer whose ffmpeg died of the same Ctrl-C raises ``RuntimeError`` from its clean-up)."""
    seen = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises ``KeyboardInterrupt("SIGTERM")`` as SIGINT raises
    ``KeyboardInterrupt``, so ``finally`` blocks (temporary files, partial outputs) run on ``kill``
    too. Does nothing outside the main thread (signal handlers live there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def interrupts_ignored() -> Iterator[None]:
    """Within the block SIGINT and SIGTERM are ignored (main thread only): for the clean-up after
    an interrupt, which a second Ctrl-C must not cut in half."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
