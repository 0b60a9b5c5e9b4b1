"""Atomic file writing: a reader never sees a half-written file.

Also what a writer needs to leave nothing behind when it fails or is interrupted: the record of
the files a job put in place, to remove them (:func:`recording_writes`, :func:`remove_files`), the
removal of the temporary files a killed writer left
(:func:`remove_stale_temp_files`), and SIGTERM turned into ``KeyboardInterrupt`` so that clean-up
code runs on ``kill`` as on Ctrl-C (:func:`sigterm_as_interrupt`).
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import re
import signal
import tempfile
import threading
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "atomic_write_text", "atomic_write_bytes", "current_umask", "recording_writes",
           "remove_files", "remove_stale_temp_files", "sigterm_as_interrupt", "interrupts_ignored",
           "interrupt_in_chain"]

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


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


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
