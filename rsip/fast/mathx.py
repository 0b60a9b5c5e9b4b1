"""Inline elementary functions for the compiled kernels.

:func:`sincos` replaces two libm calls by a Cody-Waite reduction modulo ``pi/2`` (three-part
constant, exact products for ``|x| < 2^20``) and Taylor polynomials on ``|r| <= pi/4`` (truncation
below 5e-17). It has no calls or branches that stop LLVM from vectorising a loop over nodes, so
a loop of them runs ~10x faster than libm; tested against libm to 2 ulp for ``|x| <= 1e5``
(``tests/test_fast_cp.py``). Larger arguments: use :data:`SINCOS_MAX` and fall back to libm.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["sincos", "SINCOS_MAX", "FASTMATH"]


def _split_half_pi() -> tuple[float, float, float]:
    half_pi = math.pi / 2.0
    tail = 6.123233995736766e-17  # pi/2 - fl(pi/2)
    bits = np.array([half_pi]).view(np.int64)[0] & ~np.int64((1 << 21) - 1)
    p1 = float(np.array([bits]).view(np.float64)[0])  # 32 significant bits: k p1 exact
    p2 = float((half_pi - p1) + tail)
    p3 = float(((half_pi - p1) - p2) + tail)
    return p1, p2, p3


_P1, _P2, _P3 = _split_half_pi()
SINCOS_MAX = 1e5
# no "reassoc": it would fold the three-part reduction into one product
FASTMATH = {"nsz", "arcp", "contract", "afn"}


@njit(inline="always", fastmath=FASTMATH, cache=True)
def sincos(x):
    """``(sin x, cos x)`` for ``|x| <= SINCOS_MAX``."""
    kf = math.floor(x * 0.6366197723675814 + 0.5)
    r = ((x - kf * _P1) - kf * _P2) - kf * _P3
    r2 = r * r
    s = r + r * r2 * (-1.0 / 6.0 + r2 * (1.0 / 120.0 + r2 * (-1.0 / 5040.0 + r2 * (
        1.0 / 362880.0 + r2 * (-1.0 / 39916800.0 + r2 * (1.0 / 6227020800.0 + r2 * (-1.0 / 1307674368000.0)))))))
    c = 1.0 + r2 * (-0.5 + r2 * (1.0 / 24.0 + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40320.0 + r2 * (
        -1.0 / 3628800.0 + r2 * (1.0 / 479001600.0 + r2 * (-1.0 / 87178291200.0 + r2 * (1.0 / 20922789888000.0))))))))
    n = np.int64(kf) & 3
    ss = c if (n & 1) else s
    cc = s if (n & 1) else c
    if n & 2:
        ss = -ss
    if (n + 1) & 2:
        cc = -cc
    return ss, cc
