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

* ``model.compiled_form() -> (kind, data)``: ``kind`` the kernel group (0 CP, 1 SP) and ``data``
  the model's constants as one numba-typable tuple ``(F, I, A0, A1, A2, A3, A4, A5)``: ``F``
  float64 1-D, ``I`` int64 1-D, ``A0..A5`` float64 2-D C-contiguous (unused ones
  ``np.zeros((1, 1))``). The hub (rotor) inertia ``params.J_r`` rides in a slot the kernel does
  not read (CP ``F[7]``, SP ``data[5] = A3 = [[J_r]]``): the kernels' ``terms`` leave it out and
  :func:`rsip.fast.closed_loop.model_terms` adds it to ``M[0, 0]``
  (:func:`~rsip.fast.closed_loop.hub_inertia`), so every compiled caller of the model terms
  sees it. It packs exactly the model it is given (callers pass
  ``model.regularized`` for forward dynamics) and raises :class:`UnsupportedModel` naming what
  the kernel does not cover. ``pack(model)`` in each kernel module asks the model for it.
* ``terms(q, qd, dm, data, M, c, G)``: fills ``M (nq, nq)`` (without ``J_r``), ``c = C(q, qd) qd
  (nq,)`` and ``G (nq,)`` for one state (``q, qd`` float64 1-D; ``dm`` the payload [kg]).
* ``gravity_potential(q, dm, data) -> float``: ``U_g(q)`` [J].

:mod:`rsip.fast.dispatch` runs the compiled forward dynamics for :mod:`rsip.models.base`;
:mod:`rsip.fast.engine` is the compiled simulation backend of :func:`rsip.simulate`, which asks the
plant, the controller, its reference and the payload for their compiled forms.

The uniform tuple type lets one compiled closed-loop right-hand side
(:mod:`rsip.fast.closed_loop`) dispatch on the model kind without recompiling.

First use. A fresh install (or any edit of these sources) compiles the kernels on the first
compiled call, which takes about a minute on two cores; the machine code is then cached
(:func:`cache_dir`). Such a compile announces itself on stderr (:func:`compile_notice`: numba
reports every real compile, so a warm cache prints nothing); ``python -m rsip.fast.warmup``
(:mod:`rsip.fast.warmup`) compiles everything ahead of time.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from pathlib import Path

from rsip.errors import UnsupportedModel

__all__ = ["UnsupportedModel", "available", "cache_dir", "compile_notice", "run_noticed", "GROUP_NAMES"]


def cache_dir() -> Path:
    """Where numba caches the compiled kernels: one folder per version of this package's kernel
    sources (``$NUMBA_CACHE_DIR`` or ``$XDG_CACHE_HOME/rsip``, default ``~/.cache/rsip``).

    Numba's own cache is keyed on each function's file only: a cached closed loop would keep the
    machine code of an older kernel it inlined from another module. Keying the folder on a hash
    of every kernel source (and numba's version) makes any edit start a fresh cache.
    """
    h = hashlib.sha1()
    for f in sorted(Path(__file__).parent.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    try:
        import numba

        h.update(numba.__version__.encode())
    except Exception:  # pragma: no cover - guarded by available()
        pass
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "rsip")
    return Path(base) / f"kernels-{h.hexdigest()[:16]}"


def _configure_cache() -> None:
    try:
        import numba
    except Exception:  # pragma: no cover
        return
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError:  # unwritable home: a per-user temporary folder (compiles once per boot)
        import tempfile

        path = Path(tempfile.gettempdir()) / f"rsip-{os.getuid() if hasattr(os, 'getuid') else 0}" / path.name
    numba.config.CACHE_DIR = str(path)


_configure_cache()


def available() -> bool:
    """True when numba imports (the compiled path can run)."""
    try:
        import numba  # noqa: F401
    except Exception:  # pragma: no cover - numba is a dependency; this guards broken installs
        return False
    return True


GROUP_NAMES = {0: "CP", 1: "SP"}
"""Kernel groups by model kind (the ``kinds[0]`` of :mod:`rsip.fast.closed_loop`)."""

COMPILE_ESTIMATE_S = {"CP": 75, "SP": 40}
"""Rough cold-compile wall time of each group's first compiled run on two cores [s]."""

_warm: set = set()  # (group, entry) whose compiled code this process has already run
_state = {"active": False, "quiet": False}


class compile_notice:  # noqa: N801 (a context manager used like a function)
    """Announce on stderr a compile the user did not ask for, around one compiled entry point.

    ``with compile_notice(kind, "integrate"): ...``: if numba compiles anything inside the block
    (a cold cache: numba fires its ``numba:compile`` event only when no cached machine code fits),
    prints ``rsip: compiling the CP kernels (once per install, ~75 s on 2 cores)...`` when the
    compile starts and ``rsip: ...done in 71 s`` at the end of the block. A warm cache prints
    nothing; after the first pass a block costs one set lookup. Nested blocks and
    :mod:`rsip.fast.warmup` (which reports on its own) stay silent.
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
                    print(f"rsip: compiling the {group} kernels (once per install{hint}; "
                          "`python -m rsip.fast.warmup` does it ahead of time)...", file=sys.stderr, flush=True)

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
            print(f"rsip: ...{status} in {time.perf_counter() - self.t0:.0f} s", file=sys.stderr, flush=True)
        if exc_type is None:
            _warm.add(self.key)
        return False


def run_noticed(kind, entry: str, fn, *args):
    """``fn(*args)`` inside :class:`compile_notice` ``(kind, entry)`` (a set lookup once warm)."""
    if (GROUP_NAMES.get(kind), entry) in _warm:
        return fn(*args)
    with compile_notice(kind, entry):
        return fn(*args)
