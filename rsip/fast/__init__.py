"""Compiled (numba) kernels and the compiled stiff integrator: rsip's fast path.

Why numba: the R-SIP models are small (``nq = 3``) but evaluated 10^4-10^6 times per run;
with numpy every evaluation pays ~100 array-call overheads (~100 us) for ~2 us of arithmetic,
and scipy's Radau pays a comparable Python cost per step. Numba compiles plain loops over the
same formulas to machine code (cached on disk after the first call), which removes both costs
without a C toolchain at install time. The numpy implementations in :mod:`rsip.models` stay the
reference: every kernel is tested against them (``tests/test_fast_*.py``).

Kernel interface (one module per model kind: :mod:`rsip.fast.cp`, :mod:`rsip.fast.sp`). The
kernels are pure: they import numpy, numba, :mod:`rsip.fast.mathx` and low-level constants
(:mod:`rsip._numerics`), never a model. Each model packs itself (``model.compiled_form()``, the
packing code beside the model: :mod:`rsip.models.cp_kernel`, :mod:`rsip.models.sp_kernel`):

* ``model.compiled_form() -> KernelForm(kind, data)`` (:mod:`rsip.fast.layout`): ``kind`` the
  kernel group (0 CP, 1 SP) and ``data`` the model's constants as one numba-typable
  :class:`~rsip.fast.layout.KernelData` ``(F, I, A0 .. A5, hub_inertia)``: ``F`` float64 1-D,
  ``I`` int64 1-D, ``A0..A5`` float64 2-D C-contiguous (unused ones ``np.zeros((1, 1))``) and
  the hub (rotor) inertia ``params.J_r``, which the kernels' ``terms`` leave out and
  :func:`rsip.fast.closed_loop.model_terms` adds to ``M[0, 0]``, so every compiled caller of
  the model terms sees it. It packs exactly the model it is given (callers pass
  ``model.regularized`` for forward dynamics) and raises :class:`UnsupportedModel` naming what
  the kernel does not cover. ``pack(model)`` in each kernel module asks the model for it.
* ``terms(q, qd, dm, data, M, c, G)``: fills ``M (nq, nq)`` (without ``J_r``), ``c = C(q, qd) qd
  (nq,)`` and ``G (nq,)`` for one state (``q, qd`` float64 1-D; ``dm`` the payload [kg]).
* ``gravity_potential(q, dm, data) -> float``: ``U_g(q)`` [J].

:mod:`rsip.fast.dispatch` runs the compiled forward dynamics for :mod:`rsip.models.base`;
:mod:`rsip.sim.compiled` is the compiled simulation backend of :func:`rsip.simulate`, which asks the
plant, the controller, its reference and the payload for their compiled forms.

The uniform data type lets one compiled closed-loop right-hand side
(:mod:`rsip.fast.closed_loop`) dispatch on the model kind without recompiling.

First use. A fresh install (or any edit of the compiled sources, :data:`COMPILED_SOURCES`)
compiles the kernels on the first compiled call; the machine code is then cached
(:func:`cache_dir`, made by numba when it first saves a kernel: importing rsip writes nothing).
Such a compile announces itself on stderr (:func:`compile_notice`: numba reports every real
compile, so a warm cache prints nothing); ``python -m rsip.sim.warmup`` (:mod:`rsip.sim.warmup`,
run by ``make setup``) compiles everything the public API runs ahead of time, in about a minute
on two cores.

Large batches run in threads (:func:`run_rows_in_threads`) over serial kernels that release the
GIL, not through numba's ``parallel=True``: a threaded entry point would be a compile of its own.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import time
from pathlib import Path

from rsip.errors import UnsupportedModel

__all__ = ["COMPILED_CONSTANTS", "COMPILED_SOURCES", "GROUP_NAMES", "UnsupportedModel", "available", "cache_dir",
           "compile_notice", "run_noticed", "run_rows_in_threads", "worker_count"]

_log = logging.getLogger(__name__)

COMPILED_SOURCES: tuple[str, ...] = (
    "fast/chain_loop.py", "fast/closed_loop.py", "fast/cp.py", "fast/layout.py", "fast/linalg.py", "fast/mathx.py",
    "fast/radau.py", "fast/sp.py", "fast/statics.py",
)
"""The files of :mod:`rsip` (paths relative to the package folder) that hold numba-compiled code:
their functions are cached in :func:`cache_dir`, whose name is a hash of them. A new file with
``@njit`` code, or the named layouts that such code takes (:mod:`rsip.fast.layout`), belongs
here (``tests/test_warmup.py`` fails on a compiled one that is missing)."""

COMPILED_CONSTANTS: tuple[str, ...] = ("_numerics.py",)
"""Modules whose constants the compiled code reads as globals: numba freezes a global's value
into the machine code, so these are part of the cache key too."""

_PKG = Path(__file__).resolve().parent.parent
_resolved: dict = {}  # "dir": the kernel folder of this process, "files": the compiled sources' real paths


def _source_key(root: Path) -> str:
    """The hash of the compiled sources and their constants under the package folder ``root``
    (and of numba's version): 16 hex digits."""
    h = hashlib.sha1()
    for rel in COMPILED_SOURCES + COMPILED_CONSTANTS:
        f = root / rel
        h.update(rel.encode())
        h.update(f.read_bytes() if f.is_file() else b"(missing)")
    try:
        import numba

        h.update(numba.__version__.encode())
    except Exception:  # pragma: no cover - guarded by available()
        pass
    return h.hexdigest()[:16]


def _can_create(path: Path) -> bool:
    """Whether ``path`` is, or could be made as, a writable folder (checked without writing)."""
    p = path
    while not p.exists():
        if p.parent == p:
            return False
        p = p.parent
    return p.is_dir() and os.access(p, os.W_OK | os.X_OK)


def cache_dir() -> Path:
    """Where numba caches the compiled kernels: one folder per version of the compiled sources
    (:data:`COMPILED_SOURCES`, :data:`COMPILED_CONSTANTS`), ``kernels-<hash>`` under
    ``$NUMBA_CACHE_DIR`` or ``$XDG_CACHE_HOME/rsip`` (default ``~/.cache/rsip``); where that cannot
    be written, under a per-user temporary folder (compiled once per boot).

    Numba's own cache is keyed on each function's file only: a cached closed loop would keep the
    machine code of an older kernel it inlined from another module. Keying the folder on a hash
    of every compiled source makes any edit of compiled code start a fresh cache, and only such
    an edit: the drivers around it (:mod:`rsip.sim.compiled`, :mod:`rsip.sim.warmup`, ...) are not
    part of the key. Nothing is written here: numba makes the folder when it first saves a kernel.
    """
    path = _resolved.get("dir")
    if path is None:
        base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
            os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "rsip")
        path = Path(base) / f"kernels-{_source_key(_PKG)}"
        if not _can_create(path):  # an unwritable home
            uid = os.getuid() if hasattr(os, "getuid") else 0
            path = Path(tempfile.gettempdir()) / f"rsip-{uid}" / path.name
        _resolved["dir"] = path
    return path


def _compiled_files() -> frozenset:
    files = _resolved.get("files")
    if files is None:
        files = _resolved["files"] = frozenset(os.path.realpath(_PKG / rel) for rel in COMPILED_SOURCES)
    return files


def _install_locator() -> None:
    """Make numba cache the functions of :data:`COMPILED_SOURCES` in :func:`cache_dir`, lazily.

    numba picks a cache locator for each ``cache=True`` function when it is decorated; its own
    locators make the cache folder right then (at import). This one, tried first and only for
    rsip's compiled files, leaves the folder to numba's first save, so importing rsip writes
    nothing, and leaves every other package's numba cache where numba puts it. Without numba's
    locator API (another numba version) the folder is numba's ``CACHE_DIR`` instead, as numba
    makes it."""
    try:
        import numba
        from numba.core import caching
    except Exception:  # pragma: no cover - numba missing: nothing compiles
        return
    base = getattr(caching, "UserProvidedCacheLocator", None) or getattr(caching, "_UserProvidedCacheLocator", None)
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    classes = getattr(impl, "_locator_classes", None)
    if base is None or not isinstance(classes, list) or not hasattr(base, "get_suitable_cache_subpath"):
        numba.config.CACHE_DIR = str(cache_dir())  # pragma: no cover - another numba's internals
        return
    if any(getattr(c, "_rsip_kernels", False) for c in classes):
        return

    class KernelCacheLocator(base):
        """numba's locator for a user cache folder, in :func:`cache_dir`, made on the first save."""

        _rsip_kernels = True

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = os.path.join(str(cache_dir()), self.get_suitable_cache_subpath(py_file))

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.realpath(py_file) not in _compiled_files():
                return None
            return cls(py_func, py_file)  # no ensure_cache_path here: numba calls it before each save

    classes.insert(0, KernelCacheLocator)


_install_locator()


def available() -> bool:
    """True when numba imports (the compiled path can run)."""
    try:
        import numba  # noqa: F401
    except Exception:  # pragma: no cover - numba is a dependency; this guards broken installs
        return False
    return True


def worker_count() -> int:
    """Threads a large compiled batch runs in: the cores this process may use, at most
    ``$NUMBA_NUM_THREADS`` when set."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    cap = os.environ.get("NUMBA_NUM_THREADS", "")
    return max(1, min(n, int(cap))) if cap.isdigit() and int(cap) > 0 else max(1, n)


_pool: dict = {}


def run_rows_in_threads(fn, n: int, block: int) -> int:
    """``fn(s0, s1)`` over the rows ``0 <= s < n`` in contiguous ranges (multiples of ``block``
    rows), one per thread of :func:`worker_count`; ``fn`` runs a compiled batch kernel that
    releases the GIL (``nogil=True``) and returns the first failing row of its range (counted
    from ``s0``) or -1. Returns the first failing row of all, or -1.

    Threads instead of numba's ``parallel=True``: a threaded (parfor) entry point is a compile
    of its own that re-optimises the whole kernel it calls, twice; here the serial kernel is the
    only one compiled."""
    blocks = -(-n // block)
    k = min(worker_count(), blocks)
    if k <= 1:
        return fn(0, n)
    per = -(-blocks // k) * block  # rows per thread: whole blocks
    ranges = [(s0, min(n, s0 + per)) for s0 in range(0, n, per)]
    pool = _pool.get("pool")
    # a forked child inherits the pool without its threads: it makes its own
    if pool is None or _pool["pid"] != os.getpid() or _pool["size"] < len(ranges) - 1:
        from concurrent.futures import ThreadPoolExecutor

        if pool is not None and _pool["pid"] == os.getpid():
            pool.shutdown(wait=False)
        pool = ThreadPoolExecutor(max_workers=len(ranges) - 1, thread_name_prefix="rsip-batch")
        _pool.update(pool=pool, pid=os.getpid(), size=len(ranges) - 1)
    futures = [pool.submit(fn, s0, s1) for s0, s1 in ranges[1:]]
    first = fn(*ranges[0])
    results = [first] + [f.result() for f in futures]
    for (s0, _), bad in zip(ranges, results):
        if bad >= 0:
            return s0 + bad
    return -1


GROUP_NAMES = {0: "CP", 1: "SP"}
"""Kernel groups by model kind (``Kinds.plant`` of :mod:`rsip.fast.layout`)."""

COMPILE_ESTIMATE_S = {"CP": 50, "SP": 50}
"""Rough cold-compile time of a group's first compiled run (the kernels of both groups, which
every closed-loop entry point links, and the integrator) on an idle core [s]."""

_warm: set = set()  # (group, entry) whose compiled code this process has already run
_state = {"active": False, "quiet": False}


class compile_notice:  # noqa: N801 (a context manager used like a function)
    """Announce a compile the user did not ask for, around one compiled entry point: a warning of
    the logger ``rsip.fast`` (on stderr where logging is not configured, Python's last-resort
    handler; the ``rsip`` command shows it too).

    ``with compile_notice(kind, "integrate"): ...``: if numba compiles anything inside the block
    (a cold cache: numba fires its ``numba:compile`` event only when no cached machine code fits),
    says ``rsip: compiling the CP kernels (once per install, ~75 s on 2 cores)...`` when the
    compile starts and ``rsip: ...done in 71 s`` at the end of the block. A warm cache says
    nothing; after the first pass a block costs one set lookup. Nested blocks and
    :mod:`rsip.sim.warmup` (which reports on its own) stay silent.
    """

    __slots__ = ("key", "listener", "t0")

    def __init__(self, kind, entry: str):
        self.key = (GROUP_NAMES.get(int(kind), str(kind)), entry)
        self.listener = None
        self.t0 = None

    def __enter__(self):
        if self.key in _warm or _state["active"] or _state["quiet"]:
            return self
        try:
            from numba.core import event
        except Exception:  # pragma: no cover - numba without the event API: no notice
            return self
        notice = self
        group = self.key[0]

        class _Listener(event.Listener):
            def on_start(self, ev):
                if notice.t0 is None:
                    notice.t0 = time.perf_counter()
                    est = COMPILE_ESTIMATE_S.get(group)
                    hint = f", ~{est} s on 2 cores" if est else ""
                    _log.warning("rsip: compiling the %s kernels (once per install%s; `python -m rsip.sim.warmup` "
                                 "does it ahead of time)...", group, hint)

            def on_end(self, ev):
                pass

        self.listener = _Listener()
        event.register("numba:compile", self.listener)
        _state["active"] = True
        return self

    def __exit__(self, exc_type, exc, tb):
        if self.listener is None:
            if exc_type is None:
                _warm.add(self.key)
            return False
        from numba.core import event

        event.unregister("numba:compile", self.listener)
        self.listener = None
        _state["active"] = False
        if self.t0 is not None:
            status = "done" if exc_type is None else "stopped"
            _log.warning("rsip: ...%s in %.0f s", status, time.perf_counter() - self.t0)
        if exc_type is None:
            _warm.add(self.key)
        return False


def run_noticed(kind, entry: str, fn, *args):
    """``fn(*args)`` inside :class:`compile_notice` ``(kind, entry)`` (a set lookup once warm)."""
    if (GROUP_NAMES.get(kind), entry) in _warm:
        return fn(*args)
    with compile_notice(kind, entry):
        return fn(*args)
