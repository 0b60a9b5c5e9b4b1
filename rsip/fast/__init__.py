"""Compiled (numba) kernels and the compiled stiff integrator: rsip's fast path.

Why numba: the R-SIP models are small (``nq = 3``) but evaluated 10^4-10^6 times per run;
with numpy every evaluation pays ~100 array-call overheads (~100 us) for ~2 us of arithmetic,
and scipy's Radau pays a comparable Python cost per step. Numba compiles plain loops over the
same formulas to machine code (cached on disk after the first call), which removes both costs
without a C toolchain at install time. The numpy implementations in :mod:`rsip.models` stay the
reference: every kernel is tested against them (``tests/test_fast_*.py``).

Kernel interface (one module per model kind: :mod:`rsip.fast.cp`, :mod:`rsip.fast.sp`):

* ``pack(model) -> data``: the model's constants as one numba-typable tuple
  ``(F, I, A0, A1, A2, A3, A4, A5)``: ``F`` float64 1-D, ``I`` int64 1-D, ``A0..A5`` float64
  2-D C-contiguous (unused ones ``np.zeros((1, 1))``). It packs exactly the model it is given
  (callers pass ``model.regularized`` for forward dynamics) and raises
  :class:`UnsupportedModel` naming what the kernel does not cover.
* ``terms(q, qd, dm, data, M, c, G)``: fills ``M (nq, nq)``, ``c = C(q, qd) qd (nq,)`` and
  ``G (nq,)`` for one state (``q, qd`` float64 1-D; ``dm`` the payload [kg]).
* ``gravity_potential(q, dm, data) -> float``: ``U_g(q)`` [J].

The uniform tuple type lets one compiled closed-loop right-hand side
(:mod:`rsip.fast.closed_loop`) dispatch on the model kind without recompiling.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["UnsupportedModel", "available", "cache_dir"]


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


class UnsupportedModel(ValueError):
    """The compiled path does not cover this model/controller/option (the message says which)."""


def available() -> bool:
    """True when numba imports (the compiled path can run)."""
    try:
        import numba  # noqa: F401
    except Exception:  # pragma: no cover - numba is a dependency; this guards broken installs
        return False
    return True
