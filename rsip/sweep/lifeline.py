"""Worker processes that end with the sweep that started them.

A process-pool sweep runs its runs in worker processes forked from CPython's forkserver (a clean,
single-threaded process with rsip already imported, see :func:`rsip.sweep.run._mp_context`), and
the multiprocessing resource tracker watches the pool's semaphores. Left to themselves none of them
notices a parent killed by SIGKILL: every worker holds the forkserver's "alive" pipe and the
tracker's pipe open, and a worker blocks on its task queue, of which it holds both ends, so all of
them would stay, orphaned, for as long as the machine runs. Three ties end them instead:

1. **The workers watch a pipe** (:func:`worker_init`, the pool's initializer): the sweep keeps the
   only write end of a pipe whose read end each worker holds; when the sweep dies, however it dies,
   the kernel closes that end and a daemon thread of the worker, blocked reading, exits the
   process. Portable; it runs as soon as the worker's main thread lets go of the GIL (a compiled
   kernel that holds it delays the exit until it returns).
2. **The workers die with the forkserver** (Linux): :func:`worker_init` sets the parent-death
   signal ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, so the kernel kills a worker the moment its parent,
   the forkserver, ends, whatever the worker is doing.
3. **The forkserver dies with the sweep** (Linux): the forkserver imports this module first (its
   preload list); importing it there sets its own parent-death signal to ``SIGUSR1`` with a
   handler that ends the forkserver once its parent *process* is gone. (The kernel sends that
   signal when the parent *thread* that started the forkserver ends, too, e.g. a sweep run from a
   short-lived thread; the handler then finds the parent process alive and does nothing.)

Once the workers and the forkserver are gone, nothing holds the resource tracker's pipe and it
exits as well (it frees the semaphores the sweep left behind). Apart from
:func:`terminate_pool` (the sweep's own way to stop its pool at once), nothing here runs in the
sweep process itself, nor in any process other than the forkserver and the pool's workers.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from multiprocessing.connection import Connection

__all__ = ["ORPHAN_EXIT_STATUS", "PR_SET_PDEATHSIG", "set_parent_death_signal", "watch_parent_pipe",
           "worker_init"]

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
ORPHAN_EXIT_STATUS = 137
"""The exit status of a worker or forkserver that ends because the sweep is gone (128 + SIGKILL,
as if the signal had reached it too)."""
_FORKSERVER_COMMAND = "from multiprocessing.forkserver import main"
_FORKSERVER_SIGNAL = getattr(signal, "SIGUSR1", None)  # POSIX only, as the forkserver is


def set_parent_death_signal(sig: int) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent ends (Linux
    ``prctl(PR_SET_PDEATHSIG)``). Returns False where there is no such call (not Linux, or the C
    library refuses), True when it is set."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, ctypes.c_ulong(int(sig)), ctypes.c_ulong(0), ctypes.c_ulong(0),
                          ctypes.c_ulong(0)) == 0
    except (OSError, AttributeError):  # pragma: no cover - a C library without prctl
        return False


def watch_parent_pipe(conn: Connection) -> threading.Thread:
    """Start a daemon thread that ends this process (``os._exit``) when the other end of ``conn``
    closes: the sweep holds the only write end, so this is the sweep's death (or the end of the
    pool, after its workers were told to stop). Returns the thread."""

    def watch() -> None:
        while True:
            try:
                conn.recv_bytes()
            except (EOFError, OSError):
                os._exit(ORPHAN_EXIT_STATUS)

    th = threading.Thread(target=watch, name="rsip-sweep-lifeline", daemon=True)
    th.start()
    return th


def worker_init(conn: Connection) -> None:
    """The process pool's initializer: tie this worker's life to the sweep (ties 1 and 2 of the
    module documentation). ``conn``: the read end of the sweep's lifeline pipe."""
    # a worker forked from the forkserver inherits its handler of tie 3: give the signal back
    if _FORKSERVER_SIGNAL is not None:
        with contextlib.suppress(ValueError, OSError):
            signal.signal(_FORKSERVER_SIGNAL, signal.SIG_DFL)
    set_parent_death_signal(getattr(signal, "SIGKILL", 9))
    # if the sweep died before this point the pipe is already closed: the thread exits at once
    watch_parent_pipe(conn)


def _in_forkserver() -> bool:
    """Whether this process is CPython's forkserver (its command line is the ``-c`` program that
    ``multiprocessing.forkserver`` starts it with). A worker forked from a forkserver started
    without this module shares that command line; :func:`worker_init` then replaces what tie 3
    set there."""
    argv = getattr(sys, "orig_argv", None) or []
    return bool(argv) and argv[-1].startswith(_FORKSERVER_COMMAND) and "-c" in argv


def _tie_forkserver() -> None:
    """Tie 3: in the forkserver only, end it when its parent process ends."""
    if (_FORKSERVER_SIGNAL is None or not _in_forkserver()
            or threading.current_thread() is not threading.main_thread()):
        return
    parent = os.getppid()

    def on_parent_death(signum, frame) -> None:
        if os.getppid() != parent:  # the process is gone (not only the thread that started us)
            os._exit(ORPHAN_EXIT_STATUS)

    signal.signal(_FORKSERVER_SIGNAL, on_parent_death)
    # a parent that died before the signal was set leaves the "alive" pipe closed with no client:
    # the forkserver then exits by itself
    set_parent_death_signal(_FORKSERVER_SIGNAL)
    if os.getppid() != parent:  # pragma: no cover - a race with the parent's death
        os._exit(ORPHAN_EXIT_STATUS)


_tie_forkserver()


def terminate_pool(pool) -> None:
    """Stop a ``concurrent.futures.ProcessPoolExecutor`` now (an interrupted sweep or study):
    cancel its queue and end its workers, which would otherwise finish the task they run first."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(timeout=5)
